//! Contact sheets: a quick look at a generated scene.
//!
//! One row per selected frame, four tiles per row: RGB, depth
//! (colour-mapped, turbo, near = blue, far = red, black = no depth), NOCS
//! (as 8-bit RGB), and the instance mask (one colour per instance) with the
//! annotated 2D boxes drawn in white.

use std::path::Path;

use motfront::draw::{palette, Canvas};
use motfront::io::{encode_rgb8, write_atomic, SceneDir};

use crate::Result;

/// Gap between tiles, pixels.
const GAP: usize = 4;

/// Renders the contact sheet of the scene folder `scene` over `frames`
/// evenly spaced frames (at least 1). Returns `(width, height, rgb8)`.
pub fn contact_sheet(scene: &Path, frames: usize) -> Result<(u32, u32, Vec<u8>)> {
    let sd = SceneDir::new(scene);
    let seq = sd.read_sequence()?;
    let (w, h) = (
        seq.intrinsics.width as usize,
        seq.intrinsics.height as usize,
    );
    let n = frames.max(1).min(seq.num_frames.max(1));
    let picks: Vec<usize> = if seq.num_frames == 0 {
        Vec::new()
    } else {
        (0..n)
            .map(|k| {
                if n == 1 {
                    0
                } else {
                    k * (seq.num_frames - 1) / (n - 1)
                }
            })
            .collect()
    };
    let sw = 4 * w + 5 * GAP;
    let sh = picks.len().max(1) * (h + GAP) + GAP;
    let mut sheet = vec![24u8; sw * sh * 3];
    let loaded: Vec<_> = picks
        .iter()
        .map(|&f| sd.read_frame(&seq, f))
        .collect::<std::result::Result<_, _>>()?;
    // One depth range for the whole sheet.
    let (mut dmin, mut dmax) = (f32::MAX, 0.0f32);
    for im in &loaded {
        for &d in im.depth.iter().filter(|d| **d > 0.0) {
            dmin = dmin.min(d);
            dmax = dmax.max(d);
        }
    }
    if dmin > dmax {
        (dmin, dmax) = (0.0, 1.0);
    }
    for (row, (im, &fi)) in loaded.iter().zip(&picks).enumerate() {
        let y0 = GAP + row * (h + GAP);
        let mut tiles: [Vec<u8>; 4] = [
            im.rgb.clone(),
            vec![0; 3 * w * h],
            vec![0; 3 * w * h],
            vec![0; 3 * w * h],
        ];
        for p in 0..w * h {
            let d = im.depth[p];
            if d > 0.0 {
                let c = turbo((d - dmin) / (dmax - dmin).max(1e-6));
                tiles[1][3 * p..3 * p + 3].copy_from_slice(&c);
            }
            if im.instance[p] != 0 {
                for ch in 0..3 {
                    tiles[2][3 * p + ch] = (im.nocs[3 * p + ch] >> 8) as u8;
                }
            }
            let c = id_colour(im.instance[p]);
            tiles[3][3 * p..3 * p + 3].copy_from_slice(&c);
        }
        if let Some(mut canvas) = Canvas::new(w as u32, h as u32, &mut tiles[3]) {
            for o in &seq.frames[fi].objects {
                if let Some(bb) = o.bbox_2d {
                    canvas.rect(bb, [255, 255, 255]);
                }
            }
        }
        for (t, tile) in tiles.iter().enumerate() {
            let x0 = GAP + t * (w + GAP);
            for y in 0..h {
                let src = &tile[3 * y * w..3 * (y + 1) * w];
                let o = 3 * ((y0 + y) * sw + x0);
                sheet[o..o + 3 * w].copy_from_slice(src);
            }
        }
    }
    Ok((sw as u32, sh as u32, sheet))
}

/// Writes the contact sheet of `scene` to the PNG file `out`.
pub fn write_preview(scene: &Path, out: &Path, frames: usize) -> Result<()> {
    let (w, h, rgb) = contact_sheet(scene, frames)?;
    let png = encode_rgb8(out, w, h, &rgb)?;
    write_atomic(out, &png)?;
    Ok(())
}

/// A distinct colour per instance id (`motfront::draw::palette`, the
/// colours `mot overlay` gives track ids); background and room are dark
/// grey.
fn id_colour(id: u16) -> [u8; 3] {
    if id == 0 {
        return [40, 40, 40];
    }
    palette(u64::from(id))
}

/// The turbo colour map (Mikhailov 2019), piecewise linear through nine
/// of its colours; `t` in [0, 1].
fn turbo(t: f32) -> [u8; 3] {
    const KEYS: [[f32; 3]; 9] = [
        [48.0, 18.0, 59.0],
        [70.0, 107.0, 227.0],
        [40.0, 187.0, 235.0],
        [50.0, 241.0, 153.0],
        [164.0, 252.0, 60.0],
        [225.0, 220.0, 55.0],
        [251.0, 155.0, 33.0],
        [219.0, 56.0, 8.0],
        [122.0, 4.0, 3.0],
    ];
    let x = t.clamp(0.0, 1.0) * 8.0;
    let i = (x as usize).min(7);
    let f = x - i as f32;
    let (a, b) = (KEYS[i], KEYS[i + 1]);
    [0, 1, 2].map(|c| (a[c] + (b[c] - a[c]) * f).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_runs_blue_to_red() {
        let (a, b) = (turbo(0.0), turbo(1.0));
        assert!(a[2] > a[0] && b[0] > b[2], "{a:?} {b:?}");
        for a in 1..8u16 {
            for b in a + 1..8 {
                assert_ne!(id_colour(a), id_colour(b));
            }
        }
    }
}
