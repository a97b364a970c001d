//! Small geometric helpers: angle wrapping, detection boxes and voxel points.

use motfront::{Detection, Pose, VoxelGrid, VOXEL_RES};
use nalgebra::{Point3, Vector3};

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut x = a.rem_euclid(2.0 * PI); // [0, 2π)
    if x > PI {
        x -= 2.0 * PI;
    }
    x
}

/// Voxel occupancy threshold on a detection's probabilities.
pub const OCCUPIED: f32 = 0.5;

/// The NOCS-space half extents of the occupied voxels of a 32³ grid, or a
/// full cube (`0.5` each) when nothing is occupied or no grid is given.
pub fn nocs_half_extent(voxels: Option<&[f32]>) -> Vector3<f64> {
    let full = Vector3::new(0.5, 0.5, 0.5);
    let Some(v) = voxels.filter(|v| v.len() == VOXEL_RES.pow(3)) else {
        return full;
    };
    let mut lo = [usize::MAX; 3];
    let mut hi = [0usize; 3];
    let mut any = false;
    for i in 0..VOXEL_RES {
        for j in 0..VOXEL_RES {
            for k in 0..VOXEL_RES {
                if v[VoxelGrid::index(i, j, k)] >= OCCUPIED {
                    any = true;
                    for (a, x) in [i, j, k].into_iter().enumerate() {
                        lo[a] = lo[a].min(x);
                        hi[a] = hi[a].max(x);
                    }
                }
            }
        }
    }
    if !any {
        return full;
    }
    // Boxes are centred on the NOCS origin: take the larger side.
    let half = |a: usize| {
        let a0 = (-0.5 + lo[a] as f64 / VOXEL_RES as f64).abs();
        let a1 = (-0.5 + (hi[a] + 1) as f64 / VOXEL_RES as f64).abs();
        a0.max(a1)
    };
    Vector3::new(half(0), half(1), half(2))
}

/// An oriented box: a NOCS-to-world pose and NOCS-space half extents.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Box3 {
    /// NOCS-to-world pose.
    pub pose: Pose,
    /// Half extents in the NOCS frame (before scaling).
    pub half: Vector3<f64>,
}

impl Box3 {
    /// The box of a detection: its pose and the extent of its voxels.
    /// `None` without a pose.
    pub fn of_detection(d: &Detection) -> Option<Self> {
        Some(Self {
            pose: d.pose?,
            half: nocs_half_extent(d.voxels.as_deref()),
        })
    }

    /// Metric volume.
    pub fn volume(&self) -> f64 {
        8.0 * self.half.x * self.half.y * self.half.z * self.pose.scale.powi(3)
    }

    /// Whether a world point lies inside.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let q = self.pose.inverse_transform_point(p);
        q.x.abs() <= self.half.x && q.y.abs() <= self.half.y && q.z.abs() <= self.half.z
    }
}

/// World points at the centres of a detection's occupied voxels, placed by
/// its pose; every `stride`-th voxel along each axis.
pub fn voxel_points(voxels: &[f32], pose: &Pose, stride: usize) -> Vec<Point3<f64>> {
    let stride = stride.max(1);
    let mut out = Vec::new();
    if voxels.len() != VOXEL_RES.pow(3) {
        return out;
    }
    for i in (0..VOXEL_RES).step_by(stride) {
        for j in (0..VOXEL_RES).step_by(stride) {
            for k in (0..VOXEL_RES).step_by(stride) {
                if voxels[VoxelGrid::index(i, j, k)] >= OCCUPIED {
                    let q = Point3::new(
                        VoxelGrid::center(i),
                        VoxelGrid::center(j),
                        VoxelGrid::center(k),
                    );
                    out.push(pose.transform_point(&q));
                }
            }
        }
    }
    out
}

/// A 32³ grid filling the NOCS box of half extents `half` (the fixture used
/// when a scene has no voxel files).
pub fn box_voxels(nocs_extent: [f64; 3]) -> VoxelGrid {
    let mut g = VoxelGrid::default();
    for i in 0..VOXEL_RES {
        for j in 0..VOXEL_RES {
            for k in 0..VOXEL_RES {
                let inside = [i, j, k]
                    .iter()
                    .zip(nocs_extent)
                    .all(|(&t, e)| VoxelGrid::center(t).abs() <= 0.5 * e + 1e-9);
                if inside {
                    g.data[VoxelGrid::index(i, j, k)] = 1;
                }
            }
        }
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wrap_angle_range() {
        use std::f64::consts::PI;
        assert!((wrap_angle(PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(0.3) - 0.3).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn wrap_angle_is_in_range_and_equivalent(a in -50.0f64..50.0) {
            use std::f64::consts::PI;
            let w = wrap_angle(a);
            prop_assert!(w > -PI && w <= PI + 1e-12);
            prop_assert!(((a - w) / (2.0 * PI) - ((a - w) / (2.0 * PI)).round()).abs() < 1e-9);
        }
    }

    #[test]
    fn box_voxel_extent_roundtrip() {
        let g = box_voxels([1.0, 0.5, 0.25]);
        let v: Vec<f32> = g.data.iter().map(|&x| f32::from(x)).collect();
        let h = nocs_half_extent(Some(&v));
        assert!((h - Vector3::new(0.5, 0.25, 0.125)).norm() < 1e-9, "{h}");
        let pts = voxel_points(&v, &Pose::identity(), 1);
        assert_eq!(pts.len(), g.count());
    }
}
