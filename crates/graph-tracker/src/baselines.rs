//! The baselines the graph tracker is compared with, on the same inputs.
//!
//! - [`L2Config`] (`l2`): the paper's "no graph" ablation. Each track is
//!   extended by the nearest detection of the same class (centre distance,
//!   Hungarian), within a gate.
//! - [`F2fConfig`] (`f2f`): frame-to-frame association by ICP, after the
//!   paper's F2F-MaskRCNN. The point clouds are the centres of the occupied
//!   voxels of each detection's 32³ grid placed in the world by its pose
//!   (not the segmented depth points: oracle detections have no masks).
//!   The track's last cloud is aligned to each candidate's cloud by
//!   point-to-point ICP (nearest neighbours + Kabsch), and the association
//!   cost is the RMS residual after alignment.
//! - [`KalmanConfig`] (`kalman`): AB3DMOT-style. A constant-velocity Kalman
//!   filter per track on the box centre, Hungarian association of the
//!   predicted centres with the detections on centre distance within a
//!   gate, birth on every unmatched detection, death after `max_age`
//!   frames without a match.

use motfront::Detection;
use nalgebra::{Matrix3, Matrix6, Point3, SMatrix, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::assemble::assemble_with;
use crate::assign::hungarian;
use crate::geom::voxel_points;
use crate::graph::Nodes;

/// `l2` settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct L2Config {
    /// Largest centre distance of an association, metres (1.0).
    pub gate: f64,
    /// Largest frame difference bridged (4, as the graph tracker).
    pub max_gap: usize,
}

impl Default for L2Config {
    fn default() -> Self {
        Self {
            gate: 1.0,
            max_gap: 4,
        }
    }
}

/// Nearest-centre association.
pub fn track_l2(nodes: &Nodes, cfg: &L2Config) -> Vec<u64> {
    assemble_with(nodes, cfg.max_gap, |i, j| {
        let d = (nodes.centre[j] - nodes.centre[i]).norm();
        (nodes.class[i] == nodes.class[j] && d <= cfg.gate).then_some(d)
    })
}

/// `f2f` settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct F2fConfig {
    /// Candidates must have centres closer than this, metres (1.0).
    pub gate: f64,
    /// Largest RMS residual after ICP, metres (0.1).
    pub max_residual: f64,
    /// ICP iterations (10).
    pub iterations: usize,
    /// At most this many points per cloud (150; subsampled evenly).
    pub max_points: usize,
    /// Largest frame difference bridged (1: frame to frame).
    pub max_gap: usize,
}

impl Default for F2fConfig {
    fn default() -> Self {
        Self {
            gate: 1.0,
            max_residual: 0.1,
            iterations: 10,
            max_points: 150,
            max_gap: 1,
        }
    }
}

fn subsample(p: Vec<Point3<f64>>, n: usize) -> Vec<Point3<f64>> {
    if p.len() <= n || n == 0 {
        return p;
    }
    (0..n).map(|k| p[k * p.len() / n]).collect()
}

/// The rigid transform `(R, t)` minimising `Σ |R a_k + t − b_k|²` (Kabsch).
pub fn kabsch(a: &[Point3<f64>], b: &[Point3<f64>]) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    if a.len() != b.len() || a.is_empty() {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let cb = b.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (p.coords - ca) * (q.coords - cb).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    Some((r, cb - r * ca))
}

fn nearest(p: &Point3<f64>, cloud: &[Point3<f64>]) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (k, q) in cloud.iter().enumerate() {
        let d = (q - p).norm_squared();
        if d < best.1 {
            best = (k, d);
        }
    }
    best
}

/// Point-to-point ICP of `src` onto `dst`, started from the translation
/// that aligns the two centroids; returns the RMS nearest-neighbour
/// distance after `iterations` steps (`None` for an empty cloud).
pub fn icp_residual(src: &[Point3<f64>], dst: &[Point3<f64>], iterations: usize) -> Option<f64> {
    if src.is_empty() || dst.is_empty() {
        return None;
    }
    let centroid =
        |c: &[Point3<f64>]| c.iter().map(|p| p.coords).sum::<Vector3<f64>>() / c.len() as f64;
    let shift = centroid(dst) - centroid(src);
    let mut cur: Vec<Point3<f64>> = src.iter().map(|p| p + shift).collect();
    for _ in 0..iterations {
        let matched: Vec<Point3<f64>> = cur.iter().map(|p| dst[nearest(p, dst).0]).collect();
        let Some((r, t)) = kabsch(&cur, &matched) else {
            break;
        };
        for p in &mut cur {
            *p = Point3::from(r * p.coords + t);
        }
    }
    let ss: f64 = cur.iter().map(|p| nearest(p, dst).1).sum();
    Some((ss / cur.len() as f64).sqrt())
}

/// Frame-to-frame ICP association. `frames` must be the detections `nodes`
/// was built from; detections without voxels are never associated.
pub fn track_f2f(nodes: &Nodes, frames: &[Vec<Detection>], cfg: &F2fConfig) -> Vec<u64> {
    let clouds: Vec<Vec<Point3<f64>>> = frames
        .iter()
        .flatten()
        .map(|d| match (&d.voxels, &d.pose) {
            (Some(v), Some(p)) => subsample(voxel_points(v, p, 1), cfg.max_points),
            _ => Vec::new(),
        })
        .collect();
    assemble_with(nodes, cfg.max_gap, |i, j| {
        let d = (nodes.centre[j] - nodes.centre[i]).norm();
        if nodes.class[i] != nodes.class[j] || d > cfg.gate {
            return None;
        }
        let r = icp_residual(&clouds[i], &clouds[j], cfg.iterations)?;
        (r <= cfg.max_residual).then_some(r)
    })
}

/// `kalman` settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KalmanConfig {
    /// Largest distance between a predicted centre and a detection, metres (1.0).
    pub gate: f64,
    /// Frames a track survives without a match (4).
    pub max_age: usize,
    /// Measurement noise standard deviation, metres (0.03).
    pub meas_sigma: f64,
    /// Process noise standard deviation of the velocity per frame, m/frame (0.01).
    pub accel_sigma: f64,
    /// Initial velocity standard deviation, m/frame (0.1).
    pub init_vel_sigma: f64,
}

impl Default for KalmanConfig {
    fn default() -> Self {
        Self {
            gate: 1.0,
            max_age: 4,
            meas_sigma: 0.03,
            accel_sigma: 0.01,
            init_vel_sigma: 0.1,
        }
    }
}

struct KTrack {
    id: u64,
    class: motfront::Class,
    x: Vector6<f64>,
    p: Matrix6<f64>,
    age: usize,
}

/// AB3DMOT-style constant-velocity Kalman tracking.
pub fn track_kalman(nodes: &Nodes, cfg: &KalmanConfig) -> Vec<u64> {
    let mut f = Matrix6::identity();
    f.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    let mut h = SMatrix::<f64, 3, 6>::zeros();
    h.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    let r = Matrix3::identity() * cfg.meas_sigma.powi(2);
    let mut q = Matrix6::zeros();
    q.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(Matrix3::identity() * cfg.accel_sigma.powi(2)));
    let mut ids = vec![0u64; nodes.len()];
    let mut tracks: Vec<KTrack> = Vec::new();
    let mut next = 1u64;
    for t in 0..nodes.num_frames() {
        for tr in &mut tracks {
            tr.x = f * tr.x;
            tr.p = f * tr.p * f.transpose() + q;
        }
        let dets: Vec<usize> = nodes.in_frame(t).collect();
        let m: Vec<Vec<Option<f64>>> = tracks
            .iter()
            .map(|tr| {
                dets.iter()
                    .map(|&d| {
                        let dist = (nodes.centre[d] - tr.x.fixed_rows::<3>(0)).norm();
                        (nodes.class[d] == tr.class && dist <= cfg.gate).then_some(dist)
                    })
                    .collect()
            })
            .collect();
        let mut taken = vec![false; dets.len()];
        let mut matched = vec![false; tracks.len()];
        for (ti, c) in hungarian(&m) {
            let tr = &mut tracks[ti];
            let z = nodes.centre[dets[c]];
            let y = z - h * tr.x;
            let s = h * tr.p * h.transpose() + r;
            if let Some(si) = s.try_inverse() {
                let k = tr.p * h.transpose() * si;
                tr.x += k * y;
                tr.p = (Matrix6::identity() - k * h) * tr.p;
            }
            tr.age = 0;
            ids[dets[c]] = tr.id;
            taken[c] = true;
            matched[ti] = true;
        }
        for (tr, m) in tracks.iter_mut().zip(&matched) {
            if !m {
                tr.age += 1;
            }
        }
        tracks.retain(|tr| tr.age <= cfg.max_age);
        for (c, &d) in dets.iter().enumerate() {
            if !taken[c] {
                let mut x = Vector6::zeros();
                x.fixed_rows_mut::<3>(0).copy_from(&nodes.centre[d]);
                let mut p = Matrix6::zeros();
                p.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
                p.fixed_view_mut::<3, 3>(3, 3)
                    .copy_from(&(Matrix3::identity() * cfg.init_vel_sigma.powi(2)));
                ids[d] = next;
                tracks.push(KTrack {
                    id: next,
                    class: nodes.class[d],
                    x,
                    p,
                    age: 0,
                });
                next += 1;
            }
        }
    }
    ids
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, UnitQuaternion};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn kabsch_recovers_known_transforms(
            axis in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0), t in (-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0),
        ) {
            let r = Rotation3::from_scaled_axis(Vector3::new(axis.0, axis.1, axis.2)).into_inner();
            let t = Vector3::new(t.0, t.1, t.2);
            let a: Vec<Point3<f64>> = (0..20)
                .map(|k| Point3::new((k as f64 * 0.37).sin(), (k as f64 * 0.91).cos(), k as f64 * 0.05))
                .collect();
            let b: Vec<Point3<f64>> = a.iter().map(|p| Point3::from(r * p.coords + t)).collect();
            let (r2, t2) = kabsch(&a, &b).unwrap();
            prop_assert!((r2 - r).norm() < 1e-9 && (t2 - t).norm() < 1e-9);
        }
    }

    #[test]
    fn icp_aligns_a_shifted_cloud() {
        let grid = crate::geom::box_voxels([1.0, 0.6, 0.4]);
        let v: Vec<f32> = grid.data.iter().map(|&x| f32::from(x)).collect();
        let p0 = motfront::Pose::new(Vector3::zeros(), UnitQuaternion::identity(), 1.0);
        let p1 = motfront::Pose::new(
            Vector3::new(0.03, -0.02, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.05),
            1.0,
        );
        let a = subsample(voxel_points(&v, &p0, 1), 150);
        let b = subsample(voxel_points(&v, &p1, 1), 400);
        let before: f64 = (a.iter().map(|p| nearest(p, &b).1).sum::<f64>() / a.len() as f64).sqrt();
        let after = icp_residual(&a, &b, 10).unwrap();
        assert!(after < before, "{after} !< {before}");
        assert!(after < 0.05, "{after}");
    }
}
