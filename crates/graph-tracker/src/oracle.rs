//! Oracle detections: per-frame detections derived from ground truth, with
//! configurable corruption that resembles a real detector's errors.
//!
//! The defaults ([`OracleConfig::default`]) are "moderate" corruption:
//!
//! | effect | default |
//! |---|---|
//! | missed detections (`miss_rate`) | 10% of visible objects, independently per frame |
//! | false positives (`fp_per_frame`) | 0.1 per frame on average (≈2.5 per 25-frame sequence) |
//! | translation noise (`trans_sigma`) | 3 cm standard deviation per axis |
//! | rotation noise (`rot_sigma_deg`) | 3° standard deviation of the angle about a random axis |
//! | scale noise (`scale_sigma`) | 3% (log-normal) |
//! | voxel noise (`voxel_jitter`, `voxel_drop`) | probabilities moved by up to 0.3 toward 0.5; 5% of occupied voxels dropped |
//!
//! [`OracleConfig::none`] gives exact ground truth: every visible object,
//! its true pose, its true voxels, score 1, no false positives.
//!
//! Oracle detections carry `gt_instance` for training targets only: no
//! tracker in this crate reads it.

use std::collections::HashMap;
use std::path::Path;

use motfront::io::SceneDir;
use motfront::{Class, Detection, Pose, Sequence, VoxelGrid};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::geom::box_voxels;
use crate::Result;

/// Corruption applied by the oracle. Every field defaults to the moderate
/// setting in the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OracleConfig {
    /// Probability that a visible object is not detected in a frame (0.1).
    pub miss_rate: f64,
    /// Mean number of false positives per frame (0.1).
    pub fp_per_frame: f64,
    /// Standard deviation of the translation noise per axis, metres (0.03).
    pub trans_sigma: f64,
    /// Standard deviation of the rotation noise angle, degrees (3).
    pub rot_sigma_deg: f64,
    /// Standard deviation of the log scale noise (0.03).
    pub scale_sigma: f64,
    /// Maximum shift of voxel probabilities toward 0.5 (0.3; stays on the
    /// same side of the 0.5 threshold).
    pub voxel_jitter: f64,
    /// Probability of dropping an occupied voxel (0.05).
    pub voxel_drop: f64,
    /// Objects with a visible fraction below this are not detected (0.0:
    /// every object with `visible == true`).
    pub min_visible_fraction: f64,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            miss_rate: 0.1,
            fp_per_frame: 0.1,
            trans_sigma: 0.03,
            rot_sigma_deg: 3.0,
            scale_sigma: 0.03,
            voxel_jitter: 0.3,
            voxel_drop: 0.05,
            min_visible_fraction: 0.0,
        }
    }
}

impl OracleConfig {
    /// Exact ground truth: no misses, no false positives, no noise.
    pub fn none() -> Self {
        Self {
            miss_rate: 0.0,
            fp_per_frame: 0.0,
            trans_sigma: 0.0,
            rot_sigma_deg: 0.0,
            scale_sigma: 0.0,
            voxel_jitter: 0.0,
            voxel_drop: 0.0,
            min_visible_fraction: 0.0,
        }
    }

    /// Whether this config applies no corruption at all.
    pub fn is_exact(&self) -> bool {
        let z = Self {
            min_visible_fraction: self.min_visible_fraction,
            ..Self::none()
        };
        *self == z
    }
}

/// Reads the voxel grid of every object of a scene from its folder. A
/// missing voxel file is an error naming it: the dataset format requires
/// one per object, and a stand-in grid would change the oracle's output
/// unseen. (Hand-made sequences without a folder use
/// [`fixture_voxels`].)
pub fn scene_voxels(dir: &Path, seq: &Sequence) -> Result<HashMap<u32, VoxelGrid>> {
    let sd = SceneDir::new(dir);
    let mut out = HashMap::new();
    for o in &seq.objects {
        let path = sd.voxels(o.instance_id);
        if !path.is_file() {
            return Err(crate::Error::invalid(
                path.display().to_string(),
                "voxels",
                format!(
                    "missing: object {} needs its voxel grid for oracle detections \
                     (docs/dataset-format.md); `--detections model` reads none",
                    o.instance_id
                ),
            ));
        }
        out.insert(o.instance_id, sd.read_voxels(o.instance_id)?);
    }
    Ok(out)
}

/// Box-filling voxel grids for every object of a sequence (for hand-made
/// sequences without a scene folder).
pub fn fixture_voxels(seq: &Sequence) -> HashMap<u32, VoxelGrid> {
    seq.objects
        .iter()
        .map(|o| (o.instance_id, box_voxels(o.nocs_extent)))
        .collect()
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller; `1 - u` keeps the logarithm finite.
    let u: f64 = rng.random();
    let v: f64 = rng.random();
    (-2.0 * (1.0 - u).ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(normal(rng), normal(rng), normal(rng));
        if let Some(u) = v.try_normalize(1e-9) {
            return u;
        }
    }
}

fn noisy_voxels(g: &VoxelGrid, cfg: &OracleConfig, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let exact = cfg.voxel_jitter == 0.0 && cfg.voxel_drop == 0.0;
    g.data
        .iter()
        .map(|&v| {
            if exact {
                return f32::from(v);
            }
            let occ = v != 0 && !(cfg.voxel_drop > 0.0 && rng.random::<f64>() < cfg.voxel_drop);
            let j = rng.random::<f64>() * cfg.voxel_jitter.clamp(0.0, 0.49);
            (if occ { 1.0 - j } else { j }) as f32
        })
        .collect()
}

/// Oracle detections for every frame of `seq`, `out[t]` being frame `t`'s.
///
/// `voxels` gives each object's true grid (see [`scene_voxels`]). The
/// random stream depends only on `seed` and the sequence's own seed and
/// name, so the output is reproducible.
pub fn oracle_detections(
    seq: &Sequence,
    voxels: &HashMap<u32, VoxelGrid>,
    cfg: &OracleConfig,
    seed: u64,
) -> Vec<Vec<Detection>> {
    let name_hash = motfront::hash::fnv1a(motfront::hash::FNV1A_OFFSET, seq.name.as_bytes());
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ seq.seed.rotate_left(17) ^ name_hash);
    let empty = VoxelGrid::default();
    let exact = cfg.is_exact();
    let mut out = Vec::with_capacity(seq.frames.len());
    for frame in &seq.frames {
        let mut dets = Vec::new();
        for o in &frame.objects {
            if !o.visible || o.visible_fraction < cfg.min_visible_fraction {
                continue;
            }
            if cfg.miss_rate > 0.0 && rng.random::<f64>() < cfg.miss_rate {
                continue;
            }
            let true_pose = o.pose();
            let pose = if exact {
                true_pose
            } else {
                let dt = Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng))
                    * cfg.trans_sigma;
                let axis = random_unit(&mut rng);
                let angle = normal(&mut rng) * cfg.rot_sigma_deg.to_radians();
                let dr = UnitQuaternion::from_scaled_axis(axis * angle);
                let ds = (normal(&mut rng) * cfg.scale_sigma).exp();
                Pose::new(
                    true_pose.translation + dt,
                    dr * true_pose.rotation,
                    true_pose.scale * ds,
                )
            };
            let grid = voxels.get(&o.instance_id).unwrap_or(&empty);
            let score = if exact {
                1.0
            } else {
                0.7 + 0.3 * rng.random::<f32>()
            };
            dets.push(Detection {
                frame: frame.index,
                class: o.class,
                score,
                bbox_2d: o.bbox_2d.map_or([0.0; 4], |b| b.map(|v| v as f32)),
                mask: None,
                nocs: None,
                voxels: Some(noisy_voxels(grid, cfg, &mut rng)),
                pose: Some(pose),
                gt_instance: Some(o.instance_id),
            });
        }
        // False positives: Poisson-like count (floor plus a Bernoulli).
        let lambda = cfg.fp_per_frame.max(0.0);
        let mut n_fp = lambda.floor() as usize;
        if rng.random::<f64>() < lambda.fract() {
            n_fp += 1;
        }
        let anchors: Vec<&motfront::ObjectState> = frame.objects.iter().collect();
        for _ in 0..n_fp {
            if anchors.is_empty() {
                break;
            }
            let a = anchors[rng.random_range(0..anchors.len())];
            let dir = rng.random::<f64>() * 2.0 * std::f64::consts::PI;
            let dist = 0.6 + 1.4 * rng.random::<f64>();
            let centre =
                Vector3::from(a.location) + Vector3::new(dir.cos() * dist, dir.sin() * dist, 0.0);
            let yaw = (rng.random::<f64>() - 0.5) * 2.0 * std::f64::consts::PI;
            let scale = 0.4 + 1.2 * rng.random::<f64>();
            let class = Class::ALL[rng.random_range(0..Class::ALL.len())];
            let extent = [
                0.4 + 0.6 * rng.random::<f64>(),
                0.4 + 0.6 * rng.random::<f64>(),
                1.0,
            ];
            let grid = box_voxels(extent);
            dets.push(Detection {
                frame: frame.index,
                class,
                score: 0.35 + 0.35 * rng.random::<f32>(),
                bbox_2d: [0.0; 4],
                mask: None,
                nocs: None,
                voxels: Some(noisy_voxels(&grid, cfg, &mut rng)),
                pose: Some(motfront::geometry::upright_pose(centre, yaw, scale)),
                gt_instance: None,
            });
        }
        out.push(dets);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::crossing_sequence;

    #[test]
    fn exact_oracle_is_ground_truth() {
        let seq = crossing_sequence(12, 0);
        let vox = fixture_voxels(&seq);
        let d = oracle_detections(&seq, &vox, &OracleConfig::none(), 1);
        assert_eq!(d.len(), seq.frames.len());
        for (f, dets) in seq.frames.iter().zip(&d) {
            assert_eq!(dets.len(), f.objects.len());
            for (o, det) in f.objects.iter().zip(dets) {
                assert_eq!(det.pose, Some(o.pose()));
                assert_eq!(det.class, o.class);
                assert_eq!(det.gt_instance, Some(o.instance_id));
            }
        }
    }

    #[test]
    fn default_oracle_corrupts_at_the_documented_rates() {
        let seq = crossing_sequence(400, 3);
        let vox = fixture_voxels(&seq);
        let cfg = OracleConfig::default();
        let d = oracle_detections(&seq, &vox, &cfg, 7);
        let visible: usize = seq.frames.iter().map(|f| f.objects.len()).sum();
        let tp: Vec<&Detection> = d
            .iter()
            .flatten()
            .filter(|x| x.gt_instance.is_some())
            .collect();
        let fp = d.iter().flatten().count() - tp.len();
        let miss = 1.0 - tp.len() as f64 / visible as f64;
        assert!((miss - 0.1).abs() < 0.03, "miss rate {miss}");
        let fp_rate = fp as f64 / seq.frames.len() as f64;
        assert!((fp_rate - 0.1).abs() < 0.05, "fp rate {fp_rate}");
        let mut err = 0.0;
        for det in &tp {
            let f = &seq.frames[det.frame];
            let o = f.object(det.gt_instance.unwrap_or(0)).unwrap();
            err += (det.pose.unwrap().translation - o.pose().translation).norm_squared();
        }
        let rms = (err / (3.0 * tp.len() as f64)).sqrt();
        assert!((rms - 0.03).abs() < 0.005, "translation rms per axis {rms}");
        // Same seed, same output.
        assert_eq!(d, oracle_detections(&seq, &vox, &cfg, 7));
    }
}
