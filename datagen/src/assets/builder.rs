//! A mesh builder for furniture: a union of closed convex parts.
//!
//! Every part (box, cylinder, wedge) is a closed, outward-oriented convex
//! solid with its own vertices, so the whole mesh is watertight (every edge
//! is shared by exactly two triangles) and the parts double as the
//! object's convex decomposition for collision checks. Parts may overlap;
//! inside tests on such a mesh should use "inside any part" or the winding
//! number, not ray parity.

use nalgebra::{Point3, Vector3};

use crate::spec::Mesh;

/// One convex part: its corner points (metric, builder frame).
pub type Part = Vec<Point3<f64>>;

/// Accumulates parts in a metric, Y-up frame (front is +Z).
#[derive(Clone, Debug, Default)]
pub struct MeshBuilder {
    positions: Vec<Point3<f64>>,
    indices: Vec<[u32; 3]>,
    material: Vec<u16>,
    parts: Vec<Part>,
}

impl MeshBuilder {
    /// An empty builder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of parts added so far.
    pub fn num_parts(&self) -> usize {
        self.parts.len()
    }

    fn push_part(&mut self, pts: &[Point3<f64>], faces: &[Vec<u32>], mat: u16) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(pts);
        for f in faces {
            for k in 1..f.len() - 1 {
                self.indices
                    .push([base + f[0], base + f[k], base + f[k + 1]]);
                self.material.push(mat);
            }
        }
        self.parts.push(pts.to_vec());
    }

    /// An axis-aligned box from its centre and half-extents.
    pub fn cuboid(&mut self, centre: [f64; 3], half: [f64; 3], mat: u16) {
        self.oriented_box(centre, half, 0.0, mat);
    }

    /// A box rotated by `tilt` radians about the X axis (a reclined back).
    pub fn oriented_box(&mut self, centre: [f64; 3], half: [f64; 3], tilt: f64, mat: u16) {
        let c = Vector3::from(centre);
        let (s, co) = tilt.sin_cos();
        let mut pts = Vec::with_capacity(8);
        for k in 0..8u32 {
            let sx = if k & 1 == 1 { 1.0 } else { -1.0 };
            let sy = if k & 2 == 2 { 1.0 } else { -1.0 };
            let sz = if k & 4 == 4 { 1.0 } else { -1.0 };
            let (x, y, z) = (sx * half[0], sy * half[1], sz * half[2]);
            // Rotation about X: y' = y cos − z sin, z' = y sin + z cos.
            pts.push(Point3::from(
                c + Vector3::new(x, y * co - z * s, y * s + z * co),
            ));
        }
        // Faces counter-clockwise seen from outside.
        let faces = vec![
            vec![0, 4, 6, 2], // −x
            vec![1, 3, 7, 5], // +x
            vec![0, 1, 5, 4], // −y
            vec![2, 6, 7, 3], // +y
            vec![0, 2, 3, 1], // −z
            vec![4, 5, 7, 6], // +z
        ];
        self.push_part(&pts, &faces, mat);
    }

    /// A prism with a regular `n`-gon section along `axis` (0 = x, 1 = y,
    /// 2 = z): a cylinder for large `n`.
    pub fn prism(
        &mut self,
        centre: [f64; 3],
        radius: f64,
        half_len: f64,
        axis: usize,
        n: u32,
        mat: u16,
    ) {
        self.frustum(centre, radius, radius, half_len, axis, n, mat);
    }

    /// A truncated cone along `axis`: radius `r0` at the negative end,
    /// `r1` at the positive end.
    #[allow(clippy::too_many_arguments)]
    pub fn frustum(
        &mut self,
        centre: [f64; 3],
        r0: f64,
        r1: f64,
        half_len: f64,
        axis: usize,
        n: u32,
        mat: u16,
    ) {
        let n = n.max(3);
        let c = Vector3::from(centre);
        let (a, b) = match axis {
            0 => (1, 2),
            1 => (2, 0),
            _ => (0, 1),
        };
        let mut pts = Vec::with_capacity(2 * n as usize);
        for (end, r) in [(-1.0, r0), (1.0, r1)] {
            for i in 0..n {
                let t = std::f64::consts::TAU * f64::from(i) / f64::from(n);
                let mut v = Vector3::zeros();
                v[axis] = end * half_len;
                v[a] = r * t.cos();
                v[b] = r * t.sin();
                pts.push(Point3::from(c + v));
            }
        }
        // (a, b, axis) is right-handed, so increasing t is counter-clockwise
        // seen from the +axis end.
        let bottom: Vec<u32> = (0..n).rev().collect();
        let top: Vec<u32> = (n..2 * n).collect();
        let mut faces = vec![bottom, top];
        for i in 0..n {
            let j = (i + 1) % n;
            faces.push(vec![i, j, n + j, n + i]);
        }
        self.push_part(&pts, &faces, mat);
    }

    /// Finishes: fits the parts into the NOCS frame (tight box centred at
    /// the origin, longest side 1). Returns the NOCS mesh, the NOCS parts,
    /// the NOCS box size and the metric length of the longest side.
    pub fn finish(self) -> (Mesh, Vec<Part>, [f64; 3], f64) {
        let (lo, hi) = bounds(&self.positions);
        let size = hi - lo;
        let longest = size.x.max(size.y).max(size.z).max(1e-9);
        let centre = (lo.coords + hi.coords) * 0.5;
        let map = |p: &Point3<f64>| Point3::from((p.coords - centre) / longest);
        let positions = self
            .positions
            .iter()
            .map(|p| {
                let q = map(p);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .map(|q| q.map(|v| v.clamp(-0.5, 0.5)))
            .collect();
        let parts = self
            .parts
            .iter()
            .map(|part| part.iter().map(map).collect())
            .collect();
        let mesh = Mesh {
            positions,
            indices: self.indices,
            material: self.material,
            uvs: None,
        };
        let ext = size / longest;
        (mesh, parts, [ext.x, ext.y, ext.z], longest)
    }
}

/// Axis-aligned bounds of points.
pub fn bounds(pts: &[Point3<f64>]) -> (Point3<f64>, Point3<f64>) {
    let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut hi = Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for p in pts {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if pts.is_empty() {
        return (Point3::origin(), Point3::origin());
    }
    (lo, hi)
}

/// Signed volume of a triangle mesh (positive for outward normals).
pub fn signed_volume(mesh: &Mesh) -> f64 {
    mesh.indices
        .iter()
        .map(|t| {
            let p = |i: u32| Vector3::from(mesh.positions[i as usize].map(f64::from));
            p(t[0]).dot(&p(t[1]).cross(&p(t[2]))) / 6.0
        })
        .sum()
}

/// Whether every undirected edge is shared by exactly two triangles, each
/// using it once in each direction (closed and consistently oriented).
pub fn is_watertight(mesh: &Mesh) -> bool {
    use std::collections::HashMap;
    let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
    for t in &mesh.indices {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if a == b {
                return false;
            }
            let e = edges.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                e.0 += 1;
            } else {
                e.1 += 1;
            }
        }
    }
    !edges.is_empty() && edges.values().all(|&(f, b)| f == 1 && b == 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_cube_has_volume_one_and_is_closed() {
        let mut b = MeshBuilder::new();
        b.cuboid([0.0; 3], [0.5; 3], 0);
        let (m, parts, ext, s) = b.finish();
        assert!(is_watertight(&m));
        assert!((signed_volume(&m) - 1.0).abs() < 1e-6);
        assert_eq!(parts.len(), 1);
        assert_eq!(ext, [1.0; 3]);
        assert!((s - 1.0).abs() < 1e-12);
    }

    #[test]
    fn prisms_and_tilted_boxes_are_outward() {
        for axis in 0..3 {
            let mut b = MeshBuilder::new();
            b.prism([0.1, 0.2, 0.3], 0.5, 0.25, axis, 16, 0);
            b.frustum([0.0; 3], 0.3, 0.1, 0.4, axis, 5, 1);
            b.oriented_box([0.0; 3], [0.2, 0.3, 0.1], 0.3, 2);
            let (m, _, ext, _) = b.finish();
            assert!(is_watertight(&m));
            assert!(signed_volume(&m) > 0.0);
            assert!((ext.iter().copied().fold(0.0, f64::max) - 1.0).abs() < 1e-9);
        }
        // A 64-gon prism of radius 1, length 2 approaches 2π.
        let mut b = MeshBuilder::new();
        b.prism([0.0; 3], 1.0, 1.0, 1, 64, 0);
        let (m, _, _, s) = b.finish();
        let v = signed_volume(&m) * s.powi(3);
        let exact = 64.0 / 2.0 * (std::f64::consts::TAU / 64.0).sin() * 2.0;
        assert!((v - exact).abs() < 1e-4, "{v} vs {exact}");
    }

    #[test]
    fn an_open_mesh_is_not_watertight() {
        let mut b = MeshBuilder::new();
        b.cuboid([0.0; 3], [0.5; 3], 0);
        let (mut m, _, _, _) = b.finish();
        m.indices.pop();
        assert!(!is_watertight(&m));
    }
}
