//! Drawing on 8-bit RGB images: lines, rectangles, text and a palette,
//! for overlays (`mot overlay`) and contact sheets. Nothing here
//! allocates per pixel; every primitive clips to the image, whatever its
//! coordinates.
//!
//! ```
//! use motfront::draw::Canvas;
//! let mut px = vec![0u8; 3 * 8 * 6];
//! let mut c = Canvas::new(8, 6, &mut px).unwrap();
//! c.line((-10.0, 2.0), (100.0, 2.0), [255, 0, 0]);
//! assert_eq!(c.get(0, 2), [255, 0, 0]);
//! assert_eq!(c.get(7, 2), [255, 0, 0]);
//! ```

use nalgebra::Point3;

use crate::Intrinsics;

/// An RGB8 image to draw on, row-major, `3·width·height` bytes.
pub struct Canvas<'a> {
    width: usize,
    height: usize,
    px: &'a mut [u8],
}

/// 3×5 glyphs, one row per entry, bit 2 the left column: the digits, then
/// the letters (drawn as capitals, lower and upper case alike), then the
/// punctuation of [`PUNCT`]. Any other character is drawn as [`UNKNOWN`].
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

/// A to Z.
const LETTERS: [[u8; 5]; 26] = [
    [0b010, 0b101, 0b111, 0b101, 0b101],
    [0b110, 0b101, 0b110, 0b101, 0b110],
    [0b011, 0b100, 0b100, 0b100, 0b011],
    [0b110, 0b101, 0b101, 0b101, 0b110],
    [0b111, 0b100, 0b110, 0b100, 0b111],
    [0b111, 0b100, 0b110, 0b100, 0b100],
    [0b011, 0b100, 0b101, 0b101, 0b011],
    [0b101, 0b101, 0b111, 0b101, 0b101],
    [0b111, 0b010, 0b010, 0b010, 0b111],
    [0b001, 0b001, 0b001, 0b101, 0b010],
    [0b101, 0b101, 0b110, 0b101, 0b101],
    [0b100, 0b100, 0b100, 0b100, 0b111],
    [0b101, 0b111, 0b111, 0b101, 0b101],
    [0b110, 0b101, 0b101, 0b101, 0b101],
    [0b010, 0b101, 0b101, 0b101, 0b010],
    [0b110, 0b101, 0b110, 0b100, 0b100],
    [0b010, 0b101, 0b101, 0b110, 0b011],
    [0b110, 0b101, 0b110, 0b101, 0b101],
    [0b011, 0b100, 0b010, 0b001, 0b110],
    [0b111, 0b010, 0b010, 0b010, 0b010],
    [0b101, 0b101, 0b101, 0b101, 0b111],
    [0b101, 0b101, 0b101, 0b101, 0b010],
    [0b101, 0b101, 0b111, 0b111, 0b101],
    [0b101, 0b101, 0b010, 0b101, 0b101],
    [0b101, 0b101, 0b010, 0b010, 0b010],
    [0b111, 0b001, 0b010, 0b100, 0b111],
];

/// The punctuation with glyphs of its own, in the order of [`PUNCT_GLYPHS`].
const PUNCT: &[u8] = b" _.-:/%#()";
const PUNCT_GLYPHS: [[u8; 5]; 10] = [
    [0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0b111],
    [0, 0, 0, 0, 0b010],
    [0, 0, 0b111, 0, 0],
    [0, 0b010, 0, 0b010, 0],
    [0b001, 0b001, 0b010, 0b100, 0b100],
    [0b101, 0b001, 0b010, 0b100, 0b101],
    [0b101, 0b111, 0b101, 0b111, 0b101],
    [0b001, 0b010, 0b010, 0b010, 0b001],
    [0b100, 0b010, 0b010, 0b010, 0b100],
];

/// The glyph of a character without one of its own: a question mark.
const UNKNOWN: [u8; 5] = [0b111, 0b001, 0b010, 0b000, 0b010];

/// The glyph of `ch`.
fn glyph(ch: char) -> &'static [u8; 5] {
    match ch {
        '0'..='9' => &DIGITS[ch as usize - '0' as usize],
        'a'..='z' => &LETTERS[ch as usize - 'a' as usize],
        'A'..='Z' => &LETTERS[ch as usize - 'A' as usize],
        _ => u8::try_from(ch)
            .ok()
            .and_then(|b| PUNCT.iter().position(|&p| p == b))
            .map_or(&UNKNOWN, |i| &PUNCT_GLYPHS[i]),
    }
}

impl<'a> Canvas<'a> {
    /// A canvas over `px`; `None` when its length is not `3·width·height`.
    pub fn new(width: u32, height: u32, px: &'a mut [u8]) -> Option<Self> {
        let (width, height) = (width as usize, height as usize);
        (px.len() == 3 * width * height).then_some(Self { width, height, px })
    }

    /// The colour at `(x, y)`; black outside the image.
    pub fn get(&self, x: usize, y: usize) -> [u8; 3] {
        if x < self.width && y < self.height {
            let i = 3 * (y * self.width + x);
            [self.px[i], self.px[i + 1], self.px[i + 2]]
        } else {
            [0; 3]
        }
    }

    /// Sets the pixel `(x, y)` when it lies in the image.
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = 3 * (y as usize * self.width + x as usize);
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A one-pixel line between two points in pixel coordinates (pixel
    /// centres at integers), clipped to the image first (Liang–Barsky), so
    /// far-away or non-finite endpoints cost nothing.
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
        if self.width == 0 || self.height == 0 {
            return;
        }
        // Clipped to the outermost pixel centres, so the ends round inside.
        let (lo_x, lo_y) = (0.0, 0.0);
        let (hi_x, hi_y) = ((self.width - 1) as f64, (self.height - 1) as f64);
        if ![a.0, a.1, b.0, b.1].iter().all(|v| v.is_finite()) {
            return;
        }
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for (p, q) in [
            (-dx, a.0 - lo_x),
            (dx, hi_x - a.0),
            (-dy, a.1 - lo_y),
            (dy, hi_y - a.1),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    return;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
        if t0 > t1 {
            return;
        }
        let (x0, y0) = (a.0 + t0 * dx, a.1 + t0 * dy);
        let (x1, y1) = (a.0 + t1 * dx, a.1 + t1 * dy);
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (x0 + t * (x1 - x0), y0 + t * (y1 - y0));
            self.put(x.round() as i64, y.round() as i64, c);
        }
    }

    /// The outline of the box `[x0, y0, x1, y1)` (pixel indices, max
    /// exclusive, as `bbox_2d`).
    pub fn rect(&mut self, b: [u32; 4], c: [u8; 3]) {
        let [x0, y0, x1, y1] = b.map(f64::from);
        let (x1, y1) = (x1 - 1.0, y1 - 1.0);
        self.line((x0, y0), (x1, y0), c);
        self.line((x1, y0), (x1, y1), c);
        self.line((x1, y1), (x0, y1), c);
        self.line((x0, y1), (x0, y0), c);
    }

    /// A filled box `[x0, x1) × [y0, y1)`, clipped.
    pub fn fill(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0.max(0)..y1.min(self.height as i64) {
            for x in x0.max(0)..x1.min(self.width as i64) {
                self.put(x, y, c);
            }
        }
    }

    /// The decimal digits of `n`, as [`Canvas::text`] draws them.
    pub fn number(&mut self, x: i64, y: i64, n: u64, scale: i64, c: [u8; 3]) -> i64 {
        self.text(x, y, &n.to_string(), scale, c)
    }

    /// `text` with its top-left corner at `(x, y)`, each glyph 3×5 cells
    /// of `scale` pixels (letters as capitals; a character without a glyph
    /// as `?`), on a black plate one cell wider all round. Returns the
    /// plate's width.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, c: [u8; 3]) -> i64 {
        let s = scale.max(1);
        let n = text.chars().count() as i64;
        let wide = (4 * n + 1) * s;
        self.fill(x, y, x + wide, y + 7 * s, [0, 0, 0]);
        for (k, ch) in text.chars().enumerate() {
            let gx = x + (1 + 4 * k as i64) * s;
            for (row, bits) in glyph(ch).iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        let (px, py) = (gx + col * s, y + (1 + row as i64) * s);
                        self.fill(px, py, px + s, py + s, c);
                    }
                }
            }
        }
        wide
    }
}

/// A colour for an id: hues spread by the golden ratio, full saturation,
/// so that neighbouring ids differ. Deterministic.
pub fn palette(id: u64) -> [u8; 3] {
    let h = (id as f64 * 0.618_033_988_749_895).fract() * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    // Lifted a little so that blue stays readable on dark scenes.
    [r, g, b].map(|v| (55.0 + 200.0 * v) as u8)
}

/// The part of the camera-frame segment `a`–`b` in front of the plane at
/// z-distance `near` (> 0), projected to pixels; `None` when all of it is
/// behind.
pub fn project_segment(
    k: &Intrinsics,
    a: &Point3<f64>,
    b: &Point3<f64>,
    near: f64,
) -> Option<((f64, f64), (f64, f64))> {
    let (da, db) = (-a.z, -b.z);
    if da < near && db < near {
        return None;
    }
    let cut = |p: &Point3<f64>, q: &Point3<f64>, dp: f64, dq: f64| {
        p + (q - p) * ((near - dp) / (dq - dp))
    };
    let (a2, b2) = match (da < near, db < near) {
        (true, _) => (cut(a, b, da, db), *b),
        (_, true) => (*a, cut(b, a, db, da)),
        _ => (*a, *b),
    };
    let pa = k.project(&a2)?;
    let pb = k.project(&b2)?;
    Some(((pa.0, pa.1), (pb.0, pb.1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_clip_to_the_image_and_ignore_non_finite_points() {
        let mut px = vec![0u8; 3 * 10 * 10];
        let mut c = Canvas::new(10, 10, &mut px).unwrap();
        // A diagonal from far outside: only the pixels on the diagonal.
        c.line((-1e12, -1e12), (1e12, 1e12), [9, 9, 9]);
        for i in 0..10 {
            assert_eq!(c.get(i, i), [9, 9, 9]);
        }
        c.line((f64::NAN, 0.0), (5.0, 5.0), [1, 1, 1]);
        c.line((20.0, 20.0), (30.0, 40.0), [1, 1, 1]);
        let set = px.chunks(3).filter(|p| p[0] != 0).count();
        assert_eq!(set, 10);
        assert!(Canvas::new(10, 10, &mut [0u8; 5]).is_none());
    }

    #[test]
    fn rectangles_and_digits_land_where_asked() {
        let mut px = vec![0u8; 3 * 20 * 12];
        let mut c = Canvas::new(20, 12, &mut px).unwrap();
        c.rect([2, 3, 6, 8], [255, 255, 255]);
        assert_eq!(c.get(2, 3), [255; 3]);
        assert_eq!(c.get(5, 7), [255; 3]);
        assert_eq!(c.get(3, 4), [0; 3], "the inside stays");
        let mut px = vec![7u8; 3 * 20 * 12];
        let mut c = Canvas::new(20, 12, &mut px).unwrap();
        let w = c.number(0, 0, 10, 1, [200, 0, 0]);
        assert_eq!(w, 9);
        // "1" has its middle column lit in row 1; "0" its corners.
        assert_eq!(c.get(2, 1), [200, 0, 0]);
        assert_eq!(c.get(5, 1), [200, 0, 0]);
        assert_eq!(c.get(6, 3), [0; 3], "the hole of the 0 is the plate");
        assert_eq!(c.get(10, 0), [7; 3], "outside the plate");
        // Off the image: nothing, and no panic.
        c.number(-100, 50, 123, 3, [1, 1, 1]);
    }

    #[test]
    fn text_draws_one_distinct_glyph_per_character() {
        // Every character with a glyph of its own looks different from every
        // other (the space and an unknown character aside).
        let chars: Vec<char> = ('0'..='9')
            .chain('a'..='z')
            .chain("_.-:/%#()".chars())
            .collect();
        for (i, a) in chars.iter().enumerate() {
            assert_ne!(glyph(*a), &UNKNOWN, "{a}");
            assert_ne!(glyph(*a), glyph(' '), "{a}");
            for b in &chars[i + 1..] {
                assert_ne!(glyph(*a), glyph(*b), "{a} and {b}");
            }
        }
        let draw = |t: &str| {
            let mut px = vec![9u8; 3 * 40 * 9];
            let mut c = Canvas::new(40, 9, &mut px).unwrap();
            let w = c.text(1, 1, t, 1, [255, 0, 0]);
            (w, px)
        };
        let (w, upper) = draw("TV_STAND");
        assert_eq!(w, 33);
        assert_eq!(draw("tv_stand").1, upper, "letters are capitals either way");
        assert_eq!(draw("é").1, draw("?").1);
        // "A" at (1, 1): its apex in the middle column of glyph row 0, one
        // cell below and right of the plate's corner.
        let (_, px) = draw("A");
        let at = |x: usize, y: usize| &px[3 * (y * 40 + x)..3 * (y * 40 + x) + 3];
        assert_eq!(at(3, 2), [255, 0, 0]);
        assert_eq!(at(2, 2), [0, 0, 0], "plate");
        assert_eq!(at(6, 1), [9, 9, 9], "beyond the plate");
    }

    #[test]
    fn palette_is_deterministic_and_tells_neighbours_apart() {
        assert_eq!(palette(3), palette(3));
        for id in 0..50u64 {
            let (a, b) = (palette(id), palette(id + 1));
            let d: i32 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
                .sum();
            assert!(d > 60, "{id}: {a:?} {b:?}");
        }
    }

    #[test]
    fn segments_are_cut_at_the_near_plane() {
        let k = Intrinsics::default();
        // From 1 m behind the camera to 3 m in front, along the optical axis
        // offset by 0.3 m: the visible part starts at the near plane.
        let a = Point3::new(0.3, 0.0, 1.0);
        let b = Point3::new(0.3, 0.0, -3.0);
        let ((u0, v0), (u1, v1)) = project_segment(&k, &a, &b, 0.1).unwrap();
        assert!((u1 - (k.cx + k.fx * 0.1)).abs() < 1e-9 && (v1 - k.cy).abs() < 1e-9);
        assert!((u0 - (k.cx + k.fx * 3.0)).abs() < 1e-6 && (v0 - k.cy).abs() < 1e-9);
        assert!(project_segment(&k, &a, &Point3::new(0.0, 0.0, 2.0), 0.1).is_none());
    }
}
