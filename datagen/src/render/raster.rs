//! Triangle setup, clipping and edge-function rasterization.
//!
//! Screen positions are snapped to 1/256 pixel (fixed point, `i64` edge
//! functions), samples sit at integer pixel coordinates (pixel `(i, j)` has
//! its centre at `(u, v) = (i, j)`), and the top-left fill rule decides
//! samples that lie exactly on an edge. Two triangles sharing an edge
//! therefore cover every sample along it exactly once: no cracks, no double
//! coverage.

/// Sub-pixel bits of the fixed-point screen coordinates.
pub(crate) const SUB_BITS: u32 = 8;
const SUB: f64 = (1u32 << SUB_BITS) as f64;

/// A pinhole projection: camera frame (OpenGL axes, looking down −z) to
/// pixels, with the sample grid shifted by `offset` pixels (supersampling).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Projection {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: usize,
    pub height: usize,
    /// Near plane distance (z-distance), metres.
    pub near: f64,
    /// Sample offset `(du, dv)` in pixels: pixel `(i, j)` samples `(i + du, j + dv)`.
    pub offset: (f64, f64),
}

/// A clipping plane `a·x + b·y + c·z + d ≥ 0` (inside).
type Plane = [f32; 4];

/// The clip planes of a projection: near plane and a guard band of twice
/// the image size around the image, so that screen coordinates stay small.
pub(crate) fn clip_planes(p: &Projection) -> [Plane; 5] {
    let g = 2.0 * p.width.max(p.height) as f64;
    let (w, h) = (p.width as f64, p.height as f64);
    let f = |v: f64| v as f32;
    [
        [0.0, 0.0, -1.0, f(-p.near)],
        // u >= -g:  fx·x + (cx + g)·d >= 0 with d = −z.
        [f(p.fx), 0.0, f(-(p.cx + g)), 0.0],
        // u <= w + g.
        [f(-p.fx), 0.0, f(-(w + g - p.cx)), 0.0],
        // v >= -g:  (cy + g)·d − fy·y >= 0.
        [0.0, f(-p.fy), f(-(p.cy + g)), 0.0],
        // v <= h + g.
        [0.0, f(p.fy), f(-(h + g - p.cy)), 0.0],
    ]
}

#[inline]
fn dist(pl: &Plane, v: &[f32; 3]) -> f32 {
    pl[0] * v[0] + pl[1] * v[1] + pl[2] * v[2] + pl[3]
}

/// Clips a camera-frame triangle against `planes` (Sutherland–Hodgman).
/// Writes the polygon into `out` and returns its vertex count (0 when
/// nothing remains).
pub(crate) fn clip_triangle(
    tri: &[[f32; 3]; 3],
    planes: &[Plane; 5],
    out: &mut [[f32; 3]; 9],
) -> usize {
    let mut mask_all_in = true;
    for pl in planes {
        let d = [dist(pl, &tri[0]), dist(pl, &tri[1]), dist(pl, &tri[2])];
        if d[0] < 0.0 && d[1] < 0.0 && d[2] < 0.0 {
            return 0;
        }
        if d[0] < 0.0 || d[1] < 0.0 || d[2] < 0.0 {
            mask_all_in = false;
        }
    }
    out[..3].copy_from_slice(tri);
    if mask_all_in {
        return 3;
    }
    let mut n = 3;
    let mut tmp = [[0.0f32; 3]; 9];
    for pl in planes {
        let mut m = 0;
        for i in 0..n {
            let a = out[i];
            let b = out[(i + 1) % n];
            let (da, db) = (dist(pl, &a), dist(pl, &b));
            if da >= 0.0 {
                tmp[m] = a;
                m += 1;
            }
            if (da >= 0.0) != (db >= 0.0) {
                let t = da / (da - db);
                tmp[m] = [
                    a[0] + t * (b[0] - a[0]),
                    a[1] + t * (b[1] - a[1]),
                    a[2] + t * (b[2] - a[2]),
                ];
                m += 1;
            }
        }
        n = m.min(9);
        out[..n].copy_from_slice(&tmp[..n]);
        if n < 3 {
            return 0;
        }
    }
    n
}

/// A projected vertex: fixed-point pixel coordinates and inverse depth.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ScreenVert {
    x: i64,
    y: i64,
    inv_z: f64,
}

/// Projects a camera-frame point that passed the near-plane clip.
#[inline]
pub(crate) fn project(p: &Projection, v: &[f32; 3]) -> ScreenVert {
    let d = -(v[2] as f64);
    let u = p.cx + p.fx * v[0] as f64 / d - p.offset.0;
    let w = p.cy - p.fy * v[1] as f64 / d - p.offset.1;
    ScreenVert {
        x: (u * SUB).round() as i64,
        y: (w * SUB).round() as i64,
        inv_z: 1.0 / d,
    }
}

#[inline]
fn is_top_left(a: &ScreenVert, b: &ScreenVert) -> bool {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    (dy == 0 && dx > 0) || dy < 0
}

/// Rasterizes one screen triangle. `visit(pixel_index, inv_z)` is called
/// for every covered sample, row by row, left to right.
#[inline]
pub(crate) fn raster_triangle<F: FnMut(usize, f32)>(
    width: usize,
    height: usize,
    v: [ScreenVert; 3],
    mut visit: F,
) {
    let [v0, mut v1, mut v2] = v;
    let orient = |a: &ScreenVert, b: &ScreenVert, c: &ScreenVert| {
        (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x)
    };
    let mut area = orient(&v0, &v1, &v2);
    if area == 0 {
        return;
    }
    if area < 0 {
        std::mem::swap(&mut v1, &mut v2);
        area = -area;
    }
    let s = 1i64 << SUB_BITS;
    let min_x = v0.x.min(v1.x).min(v2.x);
    let max_x = v0.x.max(v1.x).max(v2.x);
    let min_y = v0.y.min(v1.y).min(v2.y);
    let max_y = v0.y.max(v1.y).max(v2.y);
    // Samples at integer pixel positions k·s.
    let i0 = div_ceil(min_x, s).max(0);
    let i1 = max_x.div_euclid(s).min(width as i64 - 1);
    let j0 = div_ceil(min_y, s).max(0);
    let j1 = max_y.div_euclid(s).min(height as i64 - 1);
    if i0 > i1 || j0 > j1 {
        return;
    }
    // Edge k is opposite vertex k.
    let edges = [(v1, v2), (v2, v0), (v0, v1)];
    let mut a = [0i64; 3]; // d/dx per pixel
    let mut b = [0i64; 3]; // d/dy per pixel
    let mut row = [0i64; 3]; // value at (i0, j), bias included
    let (px, py) = (i0 * s, j0 * s);
    for (k, (p, q)) in edges.iter().enumerate() {
        a[k] = -(q.y - p.y) * s;
        b[k] = (q.x - p.x) * s;
        let bias = if is_top_left(p, q) { 0 } else { -1 };
        row[k] = (q.x - p.x) * (py - p.y) - (q.y - p.y) * (px - p.x) + bias;
    }
    // Inverse depth as a plane over pixel coordinates: the barycentric
    // weights are the edge values over the doubled area.
    let inv_area = 1.0 / area as f64;
    let iz = [v0.inv_z, v1.inv_z, v2.inv_z];
    let dzdx = (0..3).map(|k| iz[k] * a[k] as f64).sum::<f64>() * inv_area;
    let dzdy = (0..3).map(|k| iz[k] * b[k] as f64).sum::<f64>() * inv_area;
    let z00 = {
        // Unbiased edge values at (i0, j0).
        let mut z = 0.0;
        for (k, (p, q)) in edges.iter().enumerate() {
            let e = (q.x - p.x) * (py - p.y) - (q.y - p.y) * (px - p.x);
            z += iz[k] * e as f64;
        }
        z * inv_area
    };
    for j in j0..=j1 {
        let mut e = row;
        let zrow = z00 + dzdy * (j - j0) as f64;
        let base = j as usize * width;
        let mut i = i0;
        // Skip to the first covered sample of the row, then run until the
        // first uncovered one after it (triangles are convex).
        let mut entered = false;
        while i <= i1 {
            if (e[0] | e[1] | e[2]) >= 0 {
                entered = true;
                let z = zrow + dzdx * (i - i0) as f64;
                visit(base + i as usize, z as f32);
            } else if entered {
                break;
            }
            e[0] += a[0];
            e[1] += a[1];
            e[2] += a[2];
            i += 1;
        }
        row[0] += b[0];
        row[1] += b[1];
        row[2] += b[2];
    }
}

#[inline]
fn div_ceil(a: i64, b: i64) -> i64 {
    -((-a).div_euclid(b))
}

/// Clips, projects and rasterizes a camera-frame triangle (fanning the
/// clipped polygon). `visit` as in [`raster_triangle`].
#[inline]
pub(crate) fn draw_triangle<F: FnMut(usize, f32)>(
    p: &Projection,
    planes: &[Plane; 5],
    tri: &[[f32; 3]; 3],
    mut visit: F,
) {
    let mut poly = [[0.0f32; 3]; 9];
    let n = clip_triangle(tri, planes, &mut poly);
    if n < 3 {
        return;
    }
    let s0 = project(p, &poly[0]);
    let mut prev = project(p, &poly[1]);
    for v in poly.iter().take(n).skip(2) {
        let cur = project(p, v);
        raster_triangle(p.width, p.height, [s0, prev, cur], &mut visit);
        prev = cur;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn proj(w: usize, h: usize) -> Projection {
        Projection {
            fx: 100.0,
            fy: 100.0,
            cx: w as f64 / 2.0 - 0.5,
            cy: h as f64 / 2.0 - 0.5,
            width: w,
            height: h,
            near: 0.05,
            offset: (0.0, 0.0),
        }
    }

    fn sv(x: f64, y: f64) -> ScreenVert {
        ScreenVert {
            x: (x * SUB).round() as i64,
            y: (y * SUB).round() as i64,
            inv_z: 1.0,
        }
    }

    #[test]
    fn shared_edges_cover_each_sample_once() {
        // A fan of triangles around a centre with vertices on exact sample
        // positions and at odd sub-pixel positions.
        let (w, h) = (40, 30);
        let mut count = vec![0u32; w * h];
        let c = (19.0, 14.0);
        let ring: Vec<(f64, f64)> = (0..13)
            .map(|k| {
                let a = k as f64 / 13.0 * std::f64::consts::TAU;
                (c.0 + 30.0 * a.cos(), c.1 + 30.0 * a.sin())
            })
            .collect();
        for k in 0..ring.len() {
            let (p, q) = (ring[k], ring[(k + 1) % ring.len()]);
            raster_triangle(w, h, [sv(c.0, c.1), sv(p.0, p.1), sv(q.0, q.1)], |i, _| {
                count[i] += 1
            });
        }
        assert!(
            count.iter().all(|&n| n == 1),
            "coverage counts {:?}",
            count.iter().filter(|&&n| n != 1).count()
        );
        // A square split along its diagonal, corners on sample positions.
        let mut count = vec![0u32; w * h];
        let (a, b, cc, d) = (sv(2.0, 2.0), sv(12.0, 2.0), sv(12.0, 9.0), sv(2.0, 9.0));
        raster_triangle(w, h, [a, b, cc], |i, _| count[i] += 1);
        raster_triangle(w, h, [a, cc, d], |i, _| count[i] += 1);
        // Top-left rule: columns 2..12 (right edge excluded), rows 2..9.
        for j in 0..h {
            for i in 0..w {
                let inside = (2..12).contains(&i) && (2..9).contains(&j);
                assert_eq!(count[j * w + i], u32::from(inside), "pixel ({i}, {j})");
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn random_quads_split_on_a_diagonal_have_no_cracks(
            pts in proptest::array::uniform4((-5.0f64..45.0, -5.0f64..35.0)),
        ) {
            // Any quad split along a diagonal (convex or not, either
            // winding): the two halves cover each sample at most once, and
            // exactly once when the quad is convex.
            let (w, h) = (40, 30);
            let v = pts.map(|(x, y)| sv(x, y));
            let mut count = vec![0u32; w * h];
            raster_triangle(w, h, [v[0], v[1], v[2]], |i, _| count[i] += 1);
            raster_triangle(w, h, [v[0], v[2], v[3]], |i, _| count[i] += 1);
            let o = |a: &ScreenVert, b: &ScreenVert, c: &ScreenVert| (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
            let s1 = o(&v[0], &v[1], &v[2]).signum();
            let s2 = o(&v[0], &v[2], &v[3]).signum();
            if s1 != 0 && s1 == s2 {
                // Same orientation on both sides of the diagonal: the
                // halves do not overlap.
                proptest::prop_assert!(count.iter().all(|&n| n <= 1));
                let convex = o(&v[1], &v[2], &v[3]).signum() == s1 && o(&v[3], &v[0], &v[1]).signum() == s1;
                if convex {
                    // Samples strictly inside the quad are covered.
                    for j in 0..h {
                        for i in 0..w {
                            let p = ScreenVert { x: (i as i64) << SUB_BITS, y: (j as i64) << SUB_BITS, inv_z: 1.0 };
                            let inside = (0..4).all(|k| o(&v[k], &v[(k + 1) % 4], &p).signum() == s1);
                            if inside {
                                proptest::prop_assert_eq!(count[j * w + i], 1, "crack at ({}, {})", i, j);
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn inverse_depth_is_interpolated_linearly_in_screen_space() {
        let (w, h) = (20, 20);
        let mk = |x: f64, y: f64, iz: f64| ScreenVert {
            x: (x * SUB) as i64,
            y: (y * SUB) as i64,
            inv_z: iz,
        };
        let mut got = vec![f32::NAN; w * h];
        raster_triangle(
            w,
            h,
            [mk(0.0, 0.0, 1.0), mk(16.0, 0.0, 0.5), mk(0.0, 16.0, 0.25)],
            |i, z| got[i] = z,
        );
        let (i, j) = (4usize, 4usize);
        let want = 1.0 + (0.5 - 1.0) * (i as f64 / 16.0) + (0.25 - 1.0) * (j as f64 / 16.0);
        assert!(
            (got[j * w + i] as f64 - want).abs() < 1e-6,
            "{} vs {want}",
            got[j * w + i]
        );
    }

    #[test]
    fn near_plane_clipping_keeps_the_visible_part() {
        let p = proj(64, 48);
        let planes = clip_planes(&p);
        // A triangle that passes behind the camera.
        let tri = [[-1.0, -0.1, -2.0], [1.0, -0.1, -2.0], [0.0, -0.1, 3.0]];
        let mut out = [[0.0; 3]; 9];
        let n = clip_triangle(&tri, &planes, &mut out);
        assert!(n >= 3);
        for v in &out[..n] {
            assert!(-v[2] >= p.near as f32 - 1e-6, "{v:?}");
        }
        let mut covered = 0;
        draw_triangle(&p, &planes, &tri, |_, z| {
            assert!(z.is_finite() && z > 0.0 && z <= 1.0 / p.near as f32 * 1.001);
            covered += 1;
        });
        assert!(covered > 0);
        // Entirely behind: nothing.
        let behind = [[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 2.0]];
        draw_triangle(&p, &planes, &behind, |_, _| {
            panic!("drew a triangle behind the camera")
        });
    }
}
