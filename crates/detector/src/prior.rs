//! Class-mean shape priors for the voxel head, and the calibration of the
//! shipped voxel probabilities on a validation split.
//!
//! A [`ShapePrior`] holds, per class, the mean 32³ NOCS occupancy of the
//! training split's objects (each object once): a learned per-class,
//! per-voxel bias, as in the mean-shape priors of category-level pose
//! methods. At inference the detector blends it with the head's output,
//! `p = (1 − w)·sigmoid(logit − shift) + w·prior[class]`, where the shift
//! ([`crate::RoiConfig::voxel_logit_shift`]) and the weight
//! ([`crate::RoiConfig::voxel_prior_weight`]) are chosen by [`calibrate`]
//! on the validation split. `w = 0` is the head alone.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use motfront::{Class, VoxelGrid};

use crate::data::OpenScene;
use crate::detector::Detector;
use crate::eval::{evaluate_with, EvalConfig};
use crate::{Error, Result};

/// Prior file name in a model folder.
pub const PRIOR_FILE: &str = "voxel_prior.safetensors";

const CELLS: usize = 32 * 32 * 32;
const CLASSES: usize = Class::ALL.len();

/// Per-class mean occupancy of 32³ voxel grids.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapePrior {
    /// `7 × 32768` means in [0, 1], [`Class::ALL`] order.
    mean: Vec<f32>,
    /// Objects averaged per class.
    counts: [u32; CLASSES],
}

impl ShapePrior {
    /// The mean grid of each class over `grids`.
    pub fn from_grids<'a>(grids: impl IntoIterator<Item = (Class, &'a VoxelGrid)>) -> Self {
        let mut sums = vec![0u32; CLASSES * CELLS];
        let mut counts = [0u32; CLASSES];
        for (class, grid) in grids {
            let c = class.index();
            counts[c] += 1;
            for (s, &v) in sums[c * CELLS..(c + 1) * CELLS].iter_mut().zip(&grid.data) {
                *s += u32::from(v != 0);
            }
        }
        let mean = sums
            .chunks_exact(CELLS)
            .zip(counts)
            .flat_map(|(s, n)| s.iter().map(move |&v| v as f32 / n.max(1) as f32))
            .collect();
        Self { mean, counts }
    }

    /// The mean grid of each class over every object of `scenes` (each
    /// object once, in scene order).
    pub fn from_scenes(scenes: &[OpenScene]) -> Self {
        Self::from_grids(scenes.iter().flat_map(|s| {
            s.seq
                .objects
                .iter()
                .filter_map(|o| s.voxels(o.instance_id).map(|g| (o.class, g.as_ref())))
        }))
    }

    /// The mean grid of `class` (32³, [`VoxelGrid`] order), or `None` when
    /// no training object had that class.
    pub fn mean(&self, class: Class) -> Option<&[f32]> {
        let c = class.index();
        (self.counts[c] > 0).then(|| &self.mean[c * CELLS..(c + 1) * CELLS])
    }

    /// Objects averaged per class ([`Class::ALL`] order).
    pub fn counts(&self) -> [u32; CLASSES] {
        self.counts
    }

    /// Writes the prior as safetensors (`mean` `(7, 32768)` f32, `counts`
    /// `(7)` u32) through a temporary file and a rename.
    pub fn save(&self, path: &Path) -> Result<()> {
        let dev = Device::Cpu;
        let map = HashMap::from([
            (
                "mean".to_string(),
                Tensor::from_vec(self.mean.clone(), (CLASSES, CELLS), &dev)?,
            ),
            (
                "counts".to_string(),
                Tensor::from_vec(self.counts.to_vec(), CLASSES, &dev)?,
            ),
        ]);
        let tmp = path.with_extension("safetensors.tmp");
        candle_core::safetensors::save(&map, &tmp)?;
        std::fs::rename(&tmp, path).map_err(|source| Error::Io {
            path: path.into(),
            source,
        })
    }

    /// Reads a prior written by [`ShapePrior::save`]; a missing tensor, a
    /// wrong shape or a mean outside [0, 1] is an error naming the file and
    /// the tensor.
    pub fn load(path: &Path) -> Result<Self> {
        let bad = |message: String| Error::Model {
            path: path.into(),
            message,
        };
        let map = candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let get = |name: &str, dims: &[usize], dtype: DType| -> Result<Tensor> {
            let t = map
                .get(name)
                .ok_or_else(|| bad(format!("no tensor `{name}`")))?;
            if t.dims() != dims || t.dtype() != dtype {
                return Err(bad(format!(
                    "tensor `{name}` is {:?} {:?}, want {dims:?} {dtype:?}",
                    t.dtype(),
                    t.dims()
                )));
            }
            Ok(t.clone())
        };
        let mean = get("mean", &[CLASSES, CELLS], DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        if let Some(i) = mean.iter().position(|v| !(0.0..=1.0).contains(v)) {
            return Err(bad(format!(
                "tensor `mean` has {} at index {i}, outside [0, 1]",
                mean[i]
            )));
        }
        let c = get("counts", &[CLASSES], DType::U32)?.to_vec1::<u32>()?;
        let mut counts = [0u32; CLASSES];
        counts.copy_from_slice(&c);
        Ok(Self { mean, counts })
    }
}

/// `sigmoid(logit(p) − shift)`: the probability `p` of a shift-0 head
/// after a logit shift (saturated probabilities stay saturated).
pub fn shift_probability(p: f32, shift: f32) -> f32 {
    if shift == 0.0 {
        return p;
    }
    let logit = (p / (1.0 - p)).ln();
    1.0 / (1.0 + (shift - logit).exp())
}

/// Blends head probabilities with a prior grid in place:
/// `p ← (1 − w)·p + w·prior`. No prior or `w = 0` leaves `p` unchanged.
pub fn blend_prior(p: &mut [f32], prior: Option<&[f32]>, weight: f32) {
    let Some(prior) = prior.filter(|_| weight > 0.0) else {
        return;
    };
    for (v, &q) in p.iter_mut().zip(prior) {
        *v = (1.0 - weight) * *v + weight * q;
    }
}

/// One point of a calibration grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalibrationPoint {
    /// Logit shift.
    pub shift: f32,
    /// Prior weight.
    pub weight: f32,
    /// Mean voxel IoU (probability ≥ 0.5) of the true positives.
    pub iou: f64,
}

/// Voxel IoU of the true-positive detections on `dirs` for every
/// `(shift, weight)` pair, from one detection pass (run with shift 0 and
/// weight 0, then re-mapped with [`shift_probability`] and
/// [`blend_prior`]). Also returns the number of true positives. The
/// detector's own shift and weight are left as they were.
pub fn calibrate(
    detector: &mut Detector,
    dirs: &[PathBuf],
    cfg: &EvalConfig,
    shifts: &[f32],
    weights: &[f32],
) -> Result<(Vec<CalibrationPoint>, usize)> {
    let saved = (
        detector.config().roi.voxel_logit_shift,
        detector.config().roi.voxel_prior_weight,
    );
    detector.set_voxel_logit_shift(0.0);
    detector.set_voxel_prior_weight(0.0)?;
    let cfg = EvalConfig {
        pose: false,
        ..cfg.clone()
    };
    let mut pairs: Vec<(Class, Vec<f32>, std::sync::Arc<VoxelGrid>)> = Vec::new();
    let run = evaluate_with(detector, dirs, &cfg, &mut |class, probs, gt| {
        pairs.push((class, probs.to_vec(), gt));
    });
    detector.set_voxel_logit_shift(saved.0);
    detector.set_voxel_prior_weight(saved.1)?;
    run?;
    let prior = detector.voxel_prior();
    let mut out = Vec::new();
    let mut shifted = vec![0f32; CELLS];
    let mut p = vec![0f32; CELLS];
    for &shift in shifts {
        // Per weight: the IoU sum and count. The shift is applied once per
        // pair, then each weight blends a copy.
        let mut acc = vec![(0f64, 0usize); weights.len()];
        for (class, probs, gt) in &pairs {
            for (d, &s) in shifted.iter_mut().zip(probs) {
                *d = shift_probability(s, shift);
            }
            let mean = prior.and_then(|pr| pr.mean(*class));
            for (&weight, (sum, n)) in weights.iter().zip(acc.iter_mut()) {
                p.copy_from_slice(&shifted);
                blend_prior(&mut p, mean, weight);
                if let Some(iou) = voxel_iou(&p, gt) {
                    *sum += iou;
                    *n += 1;
                }
            }
        }
        for (&weight, &(sum, n)) in weights.iter().zip(&acc) {
            out.push(CalibrationPoint {
                shift,
                weight,
                iou: if n > 0 { sum / n as f64 } else { f64::NAN },
            });
        }
    }
    Ok((out, pairs.len()))
}

/// IoU of `p ≥ 0.5` against the grid, `None` when both are empty.
pub fn voxel_iou(p: &[f32], gt: &VoxelGrid) -> Option<f64> {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&p, &t) in p.iter().zip(&gt.data) {
        let (p, t) = (p >= 0.5, t != 0);
        inter += usize::from(p && t);
        union += usize::from(p || t);
    }
    (union > 0).then(|| inter as f64 / union as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(f: impl Fn(usize) -> bool) -> VoxelGrid {
        VoxelGrid {
            data: (0..CELLS).map(|i| u8::from(f(i))).collect(),
        }
    }

    #[test]
    fn means_counts_and_round_trip() -> Result<()> {
        let a = grid(|i| i < 100);
        let b = grid(|i| i < 50);
        let c = grid(|i| i % 2 == 0);
        let p = ShapePrior::from_grids([(Class::Chair, &a), (Class::Chair, &b), (Class::Bed, &c)]);
        let chair = p.mean(Class::Chair).expect("chair prior");
        assert_eq!(chair[10], 1.0);
        assert_eq!(chair[70], 0.5);
        assert_eq!(chair[200], 0.0);
        assert_eq!(p.mean(Class::Bed).expect("bed prior")[4], 1.0);
        assert!(p.mean(Class::Sofa).is_none());
        assert_eq!(p.counts()[Class::Chair.index()], 2);
        let dir = tempfile::tempdir().map_err(|source| Error::Io {
            path: "tempdir".into(),
            source,
        })?;
        let path = dir.path().join(PRIOR_FILE);
        p.save(&path)?;
        assert_eq!(ShapePrior::load(&path)?, p);
        Ok(())
    }

    #[test]
    fn bad_files_name_the_file_and_tensor() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|source| Error::Io {
            path: "tempdir".into(),
            source,
        })?;
        let path = dir.path().join(PRIOR_FILE);
        std::fs::write(&path, b"not safetensors").map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let e = ShapePrior::load(&path).expect_err("garbage").to_string();
        assert!(e.contains(PRIOR_FILE), "{e}");
        let map = HashMap::from([(
            "mean".to_string(),
            Tensor::zeros((CLASSES, 8), DType::F32, &Device::Cpu)?,
        )]);
        candle_core::safetensors::save(&map, &path)?;
        let e = ShapePrior::load(&path).expect_err("shape").to_string();
        assert!(e.contains("`mean`") && e.contains(PRIOR_FILE), "{e}");
        Ok(())
    }

    #[test]
    fn shift_and_blend() {
        assert_eq!(shift_probability(0.3, 0.0), 0.3);
        let s = shift_probability(0.5, 1.0);
        assert!((s - 1.0 / (1.0 + 1f32.exp())).abs() < 1e-6);
        assert_eq!(shift_probability(1.0, 2.0), 1.0);
        assert_eq!(shift_probability(0.0, -2.0), 0.0);
        let mut p = vec![0.2, 0.8];
        blend_prior(&mut p, Some(&[1.0, 0.0]), 0.25);
        assert!((p[0] - 0.4).abs() < 1e-6 && (p[1] - 0.6).abs() < 1e-6);
        let mut q = vec![0.2];
        blend_prior(&mut q, None, 0.5);
        blend_prior(&mut q, Some(&[1.0]), 0.0);
        assert_eq!(q, [0.2]);
    }

    #[test]
    fn iou_of_grids() {
        let g = grid(|i| i < 10);
        let mut p = vec![0f32; CELLS];
        p[..5].fill(0.9);
        p[10..15].fill(0.6);
        assert_eq!(voxel_iou(&p, &g), Some(5.0 / 15.0));
        assert_eq!(voxel_iou(&vec![0.0; CELLS], &grid(|_| false)), None);
    }
}
