//! Shape priors for the voxel head, and the calibration of the shipped
//! voxel probabilities on a validation split.
//!
//! A [`ShapePrior`] holds, per class, the 32³ NOCS occupancy grids of the
//! training split's objects (each object once, bit-packed: the shape
//! library) and their mean. At inference the detector blends a prior grid
//! with the head's output,
//! `p = (1 − w)·sigmoid(logit − shift) + w·prior`, where the prior is
//! either the class mean (`k = 0`) or the mean of the `k` library shapes of
//! the predicted class nearest to the head's own shape (by IoU of
//! `p_head ≥ 0.5`): retrieval from the training shapes, as in
//! retrieval-based shape completion. The shift
//! ([`crate::RoiConfig::voxel_logit_shift`]), the weight
//! ([`crate::RoiConfig::voxel_prior_weight`]) and `k`
//! ([`crate::RoiConfig::voxel_prior_neighbours`]) are chosen together by
//! [`calibrate`] on the validation split. `w = 0` is the head alone.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use motfront::{Class, VoxelGrid};

use crate::data::OpenScene;
use crate::detector::Detector;
use crate::eval::{evaluate_with, EvalConfig};
use crate::extents::{extent_features, grid_extents, ExtentRegressor, EXTENT_FEATURES};
use crate::tensor_file::{save_tensors, TensorFile};
use crate::{Error, Result};

/// Prior file name in a model folder.
pub const PRIOR_FILE: &str = "voxel_prior.safetensors";

const CELLS: usize = 32 * 32 * 32;
const CLASSES: usize = Class::ALL.len();
/// `u64` words of one bit-packed grid (cell `i` is bit `i % 64` of word
/// `i / 64`).
const WORDS: usize = CELLS / 64;

/// Per-class training shapes (bit-packed) and their mean occupancy.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapePrior {
    /// `7 × 32768` means in [0, 1], [`Class::ALL`] order.
    mean: Vec<f32>,
    /// Objects averaged per class.
    counts: [u32; CLASSES],
    /// Per class, `counts[c] × WORDS` words: every shape, in input order.
    /// Empty for priors saved before the library existed (mean only).
    library: Vec<Vec<u64>>,
    /// Per class, the extents of each library shape (derived from
    /// `library`, not stored).
    extents: Vec<Vec<[u8; 3]>>,
    /// Per class, the number of occupied cells of each library shape (derived from
    /// `library`, not stored), so that a union costs one popcount less.
    ones: Vec<Vec<u64>>,
    /// The extent regressor of extent-guided retrieval, once fitted.
    regressor: Option<ExtentRegressor>,
}

/// The extents of every shape of a library (per class, in order).
fn library_extents(library: &[Vec<u64>]) -> Vec<Vec<[u8; 3]>> {
    library
        .iter()
        .map(|lib| {
            lib.chunks_exact(WORDS)
                .map(|shape| grid_extents(|i| shape[i / 64] >> (i % 64) & 1 == 1))
                .collect()
        })
        .collect()
}

/// The number of occupied cells of every shape of a library (per class, in order).
fn library_ones(library: &[Vec<u64>]) -> Vec<Vec<u64>> {
    library
        .iter()
        .map(|lib| lib.chunks_exact(WORDS).map(ones).collect())
        .collect()
}

/// Set bits of a packed grid.
#[inline(always)]
fn ones(bits: &[u64]) -> u64 {
    let mut n = 0u64;
    for w in bits {
        n += u64::from(w.count_ones());
    }
    n
}

/// [`ShapePrior::overlaps`] of the packed shapes `lib` (with their set
/// bits `lib_ones`) against `query`. Integer counts, so the versions
/// compiled for the CPU's popcount instructions below give the same
/// results; they only count faster (the portable one has no popcount
/// instruction to use).
#[inline(always)]
fn overlaps_of(lib: &[u64], lib_ones: &[u64], query: &[u64]) -> Vec<(u64, u64)> {
    let q = ones(query);
    // A plain loop, not an iterator chain: a generic `collect` would be
    // compiled outside the callers' target features.
    let mut out = Vec::with_capacity(lib_ones.len());
    for (shape, &n) in lib.chunks_exact(WORDS).zip(lib_ones) {
        out.push(overlap(shape, n, query, q));
    }
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vpopcntdq")]
fn overlaps_avx512(lib: &[u64], lib_ones: &[u64], query: &[u64]) -> Vec<(u64, u64)> {
    overlaps_of(lib, lib_ones, query)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "popcnt")]
fn overlaps_popcnt(lib: &[u64], lib_ones: &[u64], query: &[u64]) -> Vec<(u64, u64)> {
    overlaps_of(lib, lib_ones, query)
}

/// Intersection and union (at least 1) of two packed grids, in cells,
/// given the set bits of each: `|a ∪ b| = |a| + |b| − |a ∩ b|`.
#[inline(always)]
fn overlap(shape: &[u64], shape_ones: u64, query: &[u64], query_ones: u64) -> (u64, u64) {
    let mut inter = 0u64;
    for (a, b) in shape.iter().zip(query) {
        inter += u64::from((a & b).count_ones());
    }
    (inter, (shape_ones + query_ones - inter).max(1))
}

/// Writes into `counts` (one per cell) how many of the packed shapes
/// `indices` of `lib` occupy each cell.
///
/// Bit-sliced: per 64-cell word, the shapes' words are added into a
/// binary counter held as bit planes (plane `j` holds bit `j` of all 64
/// counts; adding a word is a ripple of ANDs and XORs), and the planes are
/// expanded into the counts once per word. This replaces one increment per
/// occupied cell and shape (about 13,000 per shape) with a few word
/// operations, and gives the same integers.
fn count_bits(lib: &[u64], indices: &[u32], counts: &mut [u32]) {
    debug_assert_eq!(counts.len(), WORDS * 64);
    // Planes needed to count to indices.len().
    let planes = (usize::BITS - indices.len().leading_zeros()) as usize;
    let mut acc = [0u64; usize::BITS as usize];
    let acc = &mut acc[..planes];
    for (w, cells) in counts.chunks_exact_mut(64).enumerate() {
        acc.fill(0);
        for &i in indices {
            let mut carry = lib[i as usize * WORDS + w];
            for plane in acc.iter_mut() {
                if carry == 0 {
                    break;
                }
                let both = *plane & carry;
                *plane ^= carry;
                carry = both;
            }
        }
        cells.fill(0);
        for (j, &plane) in acc.iter().enumerate() {
            if plane == 0 {
                continue;
            }
            for (b, c) in cells.iter_mut().enumerate() {
                *c |= (((plane >> b) & 1) as u32) << j;
            }
        }
    }
}

/// Packs a cell-by-cell occupancy (`p ≥ 0.5`, a grid's nonzero cells)
/// into bits.
fn pack(bits: &mut [u64], on: impl Iterator<Item = bool>) {
    bits.fill(0);
    for (i, v) in on.enumerate() {
        bits[i / 64] |= u64::from(v) << (i % 64);
    }
}

impl ShapePrior {
    /// The shapes of each class in `grids` (in order) and their means.
    pub fn from_grids<'a>(grids: impl IntoIterator<Item = (Class, &'a VoxelGrid)>) -> Self {
        let mut sums = vec![0u32; CLASSES * CELLS];
        let mut counts = [0u32; CLASSES];
        let mut library = vec![Vec::new(); CLASSES];
        let mut bits = [0u64; WORDS];
        for (class, grid) in grids {
            let c = class.index();
            counts[c] += 1;
            for (s, &v) in sums[c * CELLS..(c + 1) * CELLS].iter_mut().zip(&grid.data) {
                *s += u32::from(v != 0);
            }
            pack(&mut bits, grid.data.iter().map(|&v| v != 0));
            library[c].extend_from_slice(&bits);
        }
        let mean = sums
            .chunks_exact(CELLS)
            .zip(counts)
            .flat_map(|(s, n)| s.iter().map(move |&v| v as f32 / n.max(1) as f32))
            .collect();
        Self {
            mean,
            counts,
            extents: library_extents(&library),
            ones: library_ones(&library),
            library,
            regressor: None,
        }
    }

    /// The shapes of every object of `scenes` (each object once, in scene
    /// order) and their class means.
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

    /// Whether the individual shapes are stored (needed for `k > 0`
    /// neighbours); priors written before the library existed hold only
    /// the means.
    pub fn has_library(&self) -> bool {
        self.library
            .iter()
            .zip(self.counts)
            .all(|(l, n)| l.len() == n as usize * WORDS)
    }

    /// Library shapes of `class` ranked by IoU with the packed query, best
    /// first; equal IoUs keep library order. With `guide = (extents, α)`
    /// and `α > 0` the score is `IoU − α·|shape extents − extents|₁`.
    fn ranking(&self, class: Class, query: &[u64], guide: Option<([f32; 3], f32)>) -> Vec<u32> {
        self.order(class, &self.overlaps(class, query), guide)
    }

    /// Intersection and union with the packed query of every library shape
    /// of `class`, in library order.
    fn overlaps(&self, class: Class, query: &[u64]) -> Vec<(u64, u64)> {
        let (lib, lib_ones) = (&self.library[class.index()], &self.ones[class.index()]);
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512vpopcntdq")
                && std::arch::is_x86_feature_detected!("avx512f")
            {
                #[allow(unsafe_code)]
                // SAFETY: the CPU has AVX-512F and VPOPCNTDQ (checked just
                // above), all that calling a function compiled for them needs.
                return unsafe { overlaps_avx512(lib, lib_ones, query) };
            }
            if std::arch::is_x86_feature_detected!("popcnt") {
                #[allow(unsafe_code)]
                // SAFETY: the CPU has POPCNT (checked just above).
                return unsafe { overlaps_popcnt(lib, lib_ones, query) };
            }
        }
        overlaps_of(lib, lib_ones, query)
    }

    /// The shapes ranked from their [`ShapePrior::overlaps`], as
    /// [`ShapePrior::ranking`] describes.
    fn order(
        &self,
        class: Class,
        overlaps: &[(u64, u64)],
        guide: Option<([f32; 3], f32)>,
    ) -> Vec<u32> {
        let mut order: Vec<u32> = (0..overlaps.len() as u32).collect();
        if let Some((target, alpha)) = guide.filter(|g| g.1 > 0.0) {
            let scores: Vec<f64> = overlaps
                .iter()
                .zip(&self.extents[class.index()])
                .map(|(&(inter, union), e)| {
                    let d: f32 = (0..3).map(|a| (f32::from(e[a]) - target[a]).abs()).sum();
                    inter as f64 / union as f64 - f64::from(alpha * d)
                })
                .collect();
            order.sort_by(|&i, &j| {
                scores[j as usize]
                    .total_cmp(&scores[i as usize])
                    .then(i.cmp(&j))
            });
        } else {
            // inter_i / union_i > inter_j / union_j, compared exactly.
            order.sort_by(|&i, &j| {
                let ((ni, ui), (nj, uj)) = (overlaps[i as usize], overlaps[j as usize]);
                (nj * ui).cmp(&(ni * uj)).then(i.cmp(&j))
            });
        }
        order
    }

    /// Writes into `out` the mean of library shapes `indices` of `class`,
    /// counting occupied cells in `counts` (overwritten).
    fn mean_of(&self, class: Class, indices: &[u32], counts: &mut [u32], out: &mut [f32]) {
        let lib = &self.library[class.index()];
        count_bits(lib, indices, counts);
        let n = indices.len().max(1) as f32;
        for (o, &c) in out.iter_mut().zip(counts.iter()) {
            *o = c as f32 / n;
        }
    }

    /// Writes into `out` the prior grid for a detection of `class` whose
    /// head probabilities are `p`: the class mean for `k = 0` (or when the
    /// class has at most `k` shapes), else the mean of the `k` library
    /// shapes nearest to `p ≥ 0.5` by IoU. Returns `false`, leaving `out`
    /// as it was, when the class has no shapes or `k > 0` and the library
    /// is missing.
    pub fn prior_for(&self, class: Class, p: &[f32], k: usize, out: &mut [f32]) -> bool {
        self.guided_prior_for(class, p, k, None, out)
    }

    /// [`ShapePrior::prior_for`], ranking with the extent term when
    /// `guide = (predicted extents, α)` has `α > 0`.
    pub fn guided_prior_for(
        &self,
        class: Class,
        p: &[f32],
        k: usize,
        guide: Option<([f32; 3], f32)>,
        out: &mut [f32],
    ) -> bool {
        let ranked = k > 0 && k < self.counts[class.index()] as usize;
        if ranked && !self.has_library() {
            return false;
        }
        let ranking = if ranked {
            let mut query = vec![0u64; WORDS];
            pack(&mut query, p.iter().map(|&v| v >= 0.5));
            self.ranking(class, &query, guide)
        } else {
            Vec::new()
        };
        self.prior_from_ranking(class, &ranking, k, &mut vec![0u32; CELLS], out)
    }

    /// [`ShapePrior::prior_for`] given the class's library ranking (any,
    /// even empty, when `k = 0` or `k` is at least the class's count);
    /// `counts` is scratch.
    fn prior_from_ranking(
        &self,
        class: Class,
        ranking: &[u32],
        k: usize,
        counts: &mut [u32],
        out: &mut [f32],
    ) -> bool {
        let Some(mean) = self.mean(class) else {
            return false;
        };
        if k == 0 || k >= self.counts[class.index()] as usize {
            out.copy_from_slice(mean);
        } else {
            self.mean_of(class, &ranking[..k], counts, out);
        }
        true
    }

    /// Blends `p` in place with [`ShapePrior::prior_for`]:
    /// `p ← (1 − w)·p + w·prior`. `w = 0` or no prior leaves `p` as it was.
    pub fn blend(&self, class: Class, p: &mut [f32], weight: f32, k: usize) {
        self.guided_blend(class, p, weight, k, 0.0, 0.0);
    }

    /// [`ShapePrior::blend`] with extent-guided ranking: `p` holds the
    /// probabilities after the logit `shift`; the regressor reads the
    /// head's own (`shift` undone) and the ranking weighs its extents by
    /// `extent_weight` (0, or no regressor, is [`ShapePrior::blend`]).
    pub fn guided_blend(
        &self,
        class: Class,
        p: &mut [f32],
        weight: f32,
        k: usize,
        extent_weight: f32,
        shift: f32,
    ) {
        if weight <= 0.0 {
            return;
        }
        let guide = if extent_weight > 0.0 {
            self.predicted_extents(class, p, shift)
                .map(|e| (e, extent_weight))
        } else {
            None
        };
        let mut prior = vec![0f32; CELLS];
        if self.guided_prior_for(class, p, k, guide, &mut prior) {
            blend_prior(p, Some(&prior), weight);
        }
    }

    /// Writes the prior as safetensors (`mean` `(7, 32768)` f32, `counts`
    /// `(7)` u32 and, when any object was seen, `library`
    /// `(Σ counts, 4096)` u8: each shape's bits, class by class, little
    /// endian) through a temporary file and a rename.
    pub fn save(&self, path: &Path) -> Result<()> {
        let dev = Device::Cpu;
        let mut map = HashMap::from([
            (
                "mean".to_string(),
                Tensor::from_vec(self.mean.clone(), (CLASSES, CELLS), &dev)?,
            ),
            (
                "counts".to_string(),
                Tensor::from_vec(self.counts.to_vec(), CLASSES, &dev)?,
            ),
        ]);
        let shapes: usize = self.library.iter().map(|l| l.len() / WORDS).sum();
        if shapes > 0 {
            let bytes: Vec<u8> = self
                .library
                .iter()
                .flatten()
                .flat_map(|w| w.to_le_bytes())
                .collect();
            map.insert(
                "library".to_string(),
                Tensor::from_vec(bytes, (shapes, WORDS * 8), &dev)?,
            );
        }
        if let Some(r) = &self.regressor {
            let (w, fitted) = r.parts();
            map.insert(
                "extent_regressor".to_string(),
                Tensor::from_vec(w.to_vec(), (CLASSES, EXTENT_FEATURES + 1, 3), &dev)?,
            );
            map.insert(
                "extent_fitted".to_string(),
                Tensor::from_vec(fitted.map(u8::from).to_vec(), CLASSES, &dev)?,
            );
        }
        save_tensors(&map, path)
    }

    /// Reads a prior written by [`ShapePrior::save`]; a missing tensor, a
    /// wrong shape, a mean outside [0, 1] or a library whose rows do not
    /// match `counts` is an error naming the file and the tensor. A file
    /// without `library` loads with the means only.
    pub fn load(path: &Path) -> Result<Self> {
        let file = TensorFile::load(path, &Device::Cpu)?;
        let bad = |message: String| file.bad(message);
        let get = |name: &str, dims: &[usize], dtype: DType| file.shaped(name, dims, dtype);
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
        let mut library = vec![Vec::new(); CLASSES];
        if let Some(t) = file.optional("library") {
            let shapes: usize = counts.iter().map(|&n| n as usize).sum();
            file.check("library", t, &[shapes, WORDS * 8], DType::U8)?;
            let bytes = t.flatten_all()?.to_vec1::<u8>()?;
            let mut words = bytes
                .chunks_exact(8)
                .map(|b| b.iter().rev().fold(0u64, |w, &x| (w << 8) | u64::from(x)));
            for (lib, &n) in library.iter_mut().zip(&counts) {
                lib.extend(words.by_ref().take(n as usize * WORDS));
            }
        }
        let regressor = match file.optional("extent_regressor") {
            None => None,
            Some(t) => {
                file.check(
                    "extent_regressor",
                    t,
                    &[CLASSES, EXTENT_FEATURES + 1, 3],
                    DType::F32,
                )?;
                let w = t.flatten_all()?.to_vec1::<f32>()?;
                if let Some(i) = w.iter().position(|v| !v.is_finite()) {
                    return Err(bad(format!(
                        "tensor `extent_regressor` has {} at index {i}",
                        w[i]
                    )));
                }
                let f = get("extent_fitted", &[CLASSES], DType::U8)?.to_vec1::<u8>()?;
                let fitted = std::array::from_fn(|c| f[c] != 0);
                ExtentRegressor::from_parts(w, fitted)
            }
        };
        Ok(Self {
            mean,
            counts,
            extents: library_extents(&library),
            ones: library_ones(&library),
            library,
            regressor,
        })
    }

    /// Whether the extent regressor is there (needed for an extent weight
    /// above 0).
    pub fn has_extent_regressor(&self) -> bool {
        self.regressor.is_some()
    }

    /// The extent regressor, if fitted ([`fit_extents`]).
    pub fn extent_regressor(&self) -> Option<&ExtentRegressor> {
        self.regressor.as_ref()
    }

    /// Sets the extent regressor (saved with the prior).
    pub fn set_extent_regressor(&mut self, regressor: Option<ExtentRegressor>) {
        self.regressor = regressor;
    }

    /// The extents the regressor predicts for a detection of `class` from
    /// its probabilities `p` after the logit `shift` (0 = the head's own;
    /// the regressor reads the head's own); `None` without a regressor or
    /// when it has no fit for the class.
    pub fn predicted_extents(&self, class: Class, p: &[f32], shift: f32) -> Option<[f32; 3]> {
        let r = self.regressor.as_ref()?;
        let mut f = vec![0f32; EXTENT_FEATURES];
        extent_features(p, shift, &mut f);
        r.predict(class, &f)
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
    /// Library neighbours `k` (0 = the class mean).
    pub neighbours: usize,
    /// Extent weight `α` of the ranking (0 = by IoU alone).
    pub extent_weight: f32,
    /// Prior weight.
    pub weight: f32,
    /// Mean voxel IoU (probability ≥ 0.5) of the true positives.
    pub iou: f64,
    /// The same per predicted class ([`Class::ALL`] order), `None` for a
    /// class without true positives.
    pub per_class: [Option<f64>; CLASSES],
    /// The true positives of each class in those means.
    pub per_class_tps: [usize; CLASSES],
}

/// A true positive's class, head probabilities and object grid.
type HeadTruePositive = (Class, Vec<f32>, std::sync::Arc<VoxelGrid>);

/// The true positives of a detection pass with the head alone (shift 0,
/// prior weight 0): class, head probabilities and the object's grid. The
/// detector's own settings are restored afterwards.
fn head_true_positives(
    detector: &mut Detector,
    dirs: &[PathBuf],
    cfg: &EvalConfig,
) -> Result<Vec<HeadTruePositive>> {
    let saved = (
        detector.config().roi.voxel_logit_shift,
        detector.config().roi.voxel_prior_weight,
        detector.config().roi.voxel_prior_per_class.clone(),
    );
    detector.set_voxel_logit_shift(0.0);
    detector.set_voxel_prior_weight(0.0)?;
    detector.restore_voxel_prior_per_class(Vec::new());
    let cfg = EvalConfig {
        pose: false,
        ..cfg.clone()
    };
    let mut pairs = Vec::new();
    let run = evaluate_with(detector, dirs, &cfg, &mut |d, gt| {
        if let Some(v) = &d.voxels {
            pairs.push((d.class, v.clone(), gt));
        }
    });
    detector.set_voxel_logit_shift(saved.0);
    detector.set_voxel_prior_weight(saved.1)?;
    detector.restore_voxel_prior_per_class(saved.2);
    run?;
    Ok(pairs)
}

/// What [`fit_extents`] fitted, with its in-sample errors.
#[derive(Clone, Debug)]
pub struct ExtentFit {
    /// The regressor.
    pub regressor: ExtentRegressor,
    /// True positives it was fitted on.
    pub samples: usize,
    /// Its mean absolute error per axis (voxels) on them.
    pub error: [f64; 3],
    /// The same for each class's mean extents of those samples.
    pub class_mean_error: [f64; 3],
}

/// Fits the prior's [`ExtentRegressor`] on the true positives of `dirs`
/// (fresh scenes, not the validation or test split): the head's own
/// probabilities against the extents of each object's grid, ridge penalty
/// `lambda`. The detector is unchanged.
pub fn fit_extents(
    detector: &mut Detector,
    dirs: &[PathBuf],
    cfg: &EvalConfig,
    lambda: f64,
) -> Result<ExtentFit> {
    let pairs = head_true_positives(detector, dirs, cfg)?;
    let samples: Vec<(Class, Vec<f32>, [u8; 3])> = pairs
        .iter()
        .map(|(class, p, gt)| {
            let mut f = vec![0f32; EXTENT_FEATURES];
            extent_features(p, 0.0, &mut f);
            (*class, f, grid_extents(|i| gt.data[i] != 0))
        })
        .collect();
    let regressor = ExtentRegressor::fit(&samples, lambda)?;
    let mut sum = [[0f64; 3]; CLASSES];
    let mut count = [0usize; CLASSES];
    for (c, _, t) in &samples {
        count[c.index()] += 1;
        for a in 0..3 {
            sum[c.index()][a] += f64::from(t[a]);
        }
    }
    let (mut error, mut class_mean_error) = ([0f64; 3], [0f64; 3]);
    for (c, f, t) in &samples {
        let e = regressor.predict(*c, f).unwrap_or([0.0; 3]);
        for a in 0..3 {
            let t = f64::from(t[a]);
            error[a] += (f64::from(e[a]) - t).abs();
            class_mean_error[a] += (sum[c.index()][a] / count[c.index()] as f64 - t).abs();
        }
    }
    let n = samples.len().max(1) as f64;
    Ok(ExtentFit {
        regressor,
        samples: samples.len(),
        error: error.map(|v| v / n),
        class_mean_error: class_mean_error.map(|v| v / n),
    })
}

/// Voxel IoU of the true-positive detections on `dirs` for every
/// `(shift, neighbours, extent weight, weight)` point, from one detection
/// pass (run with shift 0 and weight 0, then re-mapped with
/// [`shift_probability`], the prior's ranking and [`blend_prior`]), in
/// the order shift, neighbours, extent weight, weight. The prior grid is
/// the predicted class's, as at inference. Also returns the number of true
/// positives. The detector's own settings are left as they were.
/// Neighbours other than 0 need the prior's library, extent weights above
/// 0 its extent regressor.
pub fn calibrate(
    detector: &mut Detector,
    dirs: &[PathBuf],
    cfg: &EvalConfig,
    shifts: &[f32],
    neighbours: &[usize],
    extent_weights: &[f32],
    weights: &[f32],
) -> Result<(Vec<CalibrationPoint>, usize)> {
    // Checked before the detection pass.
    let ranked = neighbours.iter().any(|&k| k > 0);
    if ranked && !detector.voxel_prior().is_some_and(ShapePrior::has_library) {
        return Err(Error::config(
            "neighbours",
            "calibrating k > 0 needs a shape prior with its library",
        ));
    }
    if extent_weights.iter().any(|&a| a > 0.0)
        && !detector
            .voxel_prior()
            .is_some_and(ShapePrior::has_extent_regressor)
    {
        return Err(Error::config(
            "extent_weights",
            "calibrating an extent weight above 0 needs a prior with its extent regressor",
        ));
    }
    let pairs = head_true_positives(detector, dirs, cfg)?;
    let prior = detector.voxel_prior();
    let (nk, na, nw) = (neighbours.len(), extent_weights.len(), weights.len());
    // Per point and class: the IoU sum and count.
    let mut acc = vec![[(0f64, 0usize); CLASSES]; shifts.len() * nk * na * nw];
    let mut shifted = vec![0f32; CELLS];
    let mut q = vec![0f32; CELLS];
    let mut p = vec![0f32; CELLS];
    let mut counts = vec![0u32; CELLS];
    let mut query = vec![0u64; WORDS];
    for (class, probs, gt) in &pairs {
        // The regressor reads the head's own probabilities.
        let extents = prior.and_then(|pr| pr.predicted_extents(*class, probs, 0.0));
        for (si, &shift) in shifts.iter().enumerate() {
            // The shift is applied once per pair, the overlaps counted once
            // per shift, the library ranked once per shift and extent
            // weight, and each weight blends a copy.
            for (d, &s) in shifted.iter_mut().zip(probs) {
                *d = shift_probability(s, shift);
            }
            // Only k > 0 needs the ranking (the library is there then);
            // the overlaps do not depend on the extent weight.
            pack(&mut query, shifted.iter().map(|&v| v >= 0.5));
            let overlaps = match prior {
                Some(pr) if ranked => pr.overlaps(*class, &query),
                _ => Vec::new(),
            };
            for (ai, &alpha) in extent_weights.iter().enumerate() {
                let ranking = match prior {
                    Some(pr) if ranked => pr.order(*class, &overlaps, extents.map(|e| (e, alpha))),
                    _ => Vec::new(),
                };
                for (ki, &k) in neighbours.iter().enumerate() {
                    let has_prior = prior.is_some_and(|pr| {
                        pr.prior_from_ranking(*class, &ranking, k, &mut counts, &mut q)
                    });
                    for (wi, &weight) in weights.iter().enumerate() {
                        p.copy_from_slice(&shifted);
                        blend_prior(&mut p, has_prior.then_some(q.as_slice()), weight);
                        if let Some(iou) = voxel_iou(&p, gt) {
                            let a = &mut acc[((si * nk + ki) * na + ai) * nw + wi][class.index()];
                            a.0 += iou;
                            a.1 += 1;
                        }
                    }
                }
            }
        }
    }
    let mut out = Vec::with_capacity(acc.len());
    for (si, &shift) in shifts.iter().enumerate() {
        for (ki, &k) in neighbours.iter().enumerate() {
            for (ai, &extent_weight) in extent_weights.iter().enumerate() {
                for (wi, &weight) in weights.iter().enumerate() {
                    let per = &acc[((si * nk + ki) * na + ai) * nw + wi];
                    let (sum, n) = per
                        .iter()
                        .fold((0f64, 0usize), |(s, c), &(a, b)| (s + a, c + b));
                    out.push(CalibrationPoint {
                        shift,
                        neighbours: k,
                        extent_weight,
                        weight,
                        iou: if n > 0 { sum / n as f64 } else { f64::NAN },
                        per_class: per.map(|(s, c)| (c > 0).then(|| s / c as f64)),
                        per_class_tps: per.map(|(_, c)| c),
                    });
                }
            }
        }
    }
    Ok((out, pairs.len()))
}

impl CalibrationPoint {
    /// This point's prior settings (its shift aside).
    pub fn settings(&self) -> crate::config::PriorSettings {
        crate::config::PriorSettings {
            weight: self.weight,
            neighbours: self.neighbours,
            extent_weight: self.extent_weight,
        }
    }
}

/// The per-class choice from a [`calibrate`] grid: for each class, in
/// [`Class::ALL`] order, the point with the grid's `shift` whose IoU on
/// that class's true positives is highest (the first in grid order on a
/// tie), or `fallback` for a class without true positives. Their
/// [`CalibrationPoint::settings`] are the class's entries of
/// [`crate::RoiConfig::voxel_prior_per_class`]. The logit shift stays
/// shared: it corrects the head, not a class.
pub fn per_class_points(
    grid: &[CalibrationPoint],
    shift: f32,
    fallback: &CalibrationPoint,
) -> Vec<CalibrationPoint> {
    (0..CLASSES)
        .map(|c| {
            let mut best: Option<(&CalibrationPoint, f64)> = None;
            for p in grid.iter().filter(|p| p.shift == shift) {
                if let Some(v) = p.per_class[c] {
                    if best.is_none_or(|(_, b)| v > b) {
                        best = Some((p, v));
                    }
                }
            }
            *best.map_or(fallback, |(p, _)| p)
        })
        .collect()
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

    fn tempdir() -> Result<tempfile::TempDir> {
        tempfile::tempdir().map_err(|source| Error::Io {
            path: "tempdir".into(),
            source,
        })
    }

    fn grid(f: impl Fn(usize) -> bool) -> VoxelGrid {
        VoxelGrid {
            data: (0..CELLS).map(|i| u8::from(f(i))).collect(),
        }
    }

    #[test]
    fn bit_sliced_counts_and_unions_equal_counting_each_bit() {
        // Seeded pseudo-random shapes of varied density, and index sets of
        // 0, 1, 63, 64 (a new plane) and 200 entries with repeats.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let shapes = 70;
        let lib: Vec<u64> = (0..shapes * WORDS)
            .map(|k| match k / WORDS % 3 {
                0 => next() & next(),
                1 => next(),
                _ => next() | next(),
            })
            .collect();
        for len in [0usize, 1, 63, 64, 200] {
            let indices: Vec<u32> = (0..len).map(|_| (next() % shapes as u64) as u32).collect();
            let mut want = vec![0u32; CELLS];
            for &i in &indices {
                for cell in 0..CELLS {
                    want[cell] += ((lib[i as usize * WORDS + cell / 64] >> (cell % 64)) & 1) as u32;
                }
            }
            let mut got = vec![7u32; CELLS];
            count_bits(&lib, &indices, &mut got);
            assert_eq!(got, want, "{len} shapes");
        }
        // The union from the set bits equals the union counted directly.
        for (a, b) in lib.chunks_exact(WORDS).zip(lib.chunks_exact(WORDS).skip(1)) {
            let inter: u32 = a.iter().zip(b).map(|(x, y)| (x & y).count_ones()).sum();
            let union: u32 = a.iter().zip(b).map(|(x, y)| (x | y).count_ones()).sum();
            let want = (u64::from(inter), u64::from(union).max(1));
            assert_eq!(overlap(a, ones(a), b, ones(b)), want);
        }
        let empty = [0u64; WORDS];
        assert_eq!(overlap(&empty, 0, &empty, 0), (0, 1));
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
        let dir = tempdir()?;
        let path = dir.path().join(PRIOR_FILE);
        p.save(&path)?;
        assert_eq!(ShapePrior::load(&path)?, p);
        Ok(())
    }

    #[test]
    fn neighbours_are_the_nearest_shapes_by_iou() {
        let a = grid(|i| i < 100);
        let b = grid(|i| i < 50);
        let c = grid(|i| i % 2 == 0);
        let p =
            ShapePrior::from_grids([(Class::Chair, &a), (Class::Chair, &b), (Class::Chair, &c)]);
        assert!(p.has_library());
        // The query is the first 90 cells: IoU 0.9 with a, 0.56 with b.
        let mut query = vec![0f32; CELLS];
        query[..90].fill(0.7);
        let mut out = vec![0f32; CELLS];
        assert!(p.prior_for(Class::Chair, &query, 1, &mut out));
        assert_eq!(
            out,
            a.data.iter().map(|&v| f32::from(v)).collect::<Vec<_>>()
        );
        assert!(p.prior_for(Class::Chair, &query, 2, &mut out));
        assert_eq!(
            (out[10], out[70], out[200], out[1000]),
            (1.0, 0.5, 0.0, 0.0)
        );
        // k = 0, or k at least the number of shapes, is the class mean.
        for k in [0, 3, 7] {
            assert!(p.prior_for(Class::Chair, &query, k, &mut out));
            assert_eq!(out, p.mean(Class::Chair).expect("mean"));
        }
        // No shapes of the class: nothing written.
        out.fill(0.25);
        assert!(!p.prior_for(Class::Sofa, &query, 1, &mut out));
        assert!(out.iter().all(|&v| v == 0.25));
        // Blending with weight 1 and k = 1 gives the nearest shape.
        let mut blended = query.clone();
        p.blend(Class::Chair, &mut blended, 1.0, 1);
        assert_eq!(
            blended,
            a.data.iter().map(|&v| f32::from(v)).collect::<Vec<_>>()
        );
        let mut unchanged = query.clone();
        p.blend(Class::Chair, &mut unchanged, 0.0, 1);
        assert_eq!(unchanged, query);
    }

    #[test]
    fn extent_guided_ranking_weighs_the_predicted_extents() -> Result<()> {
        // Shapes x < 10 and x < 20; the query x < 14 has IoU 10/14 with the
        // first and 14/20 with the second.
        let a = grid(|i| i / 1024 < 10);
        let b = grid(|i| i / 1024 < 20);
        let mut p = ShapePrior::from_grids([(Class::Chair, &a), (Class::Chair, &b)]);
        let mut query = vec![0f32; CELLS];
        query[..14 * 1024].fill(0.7);
        let mut out = vec![0f32; CELLS];
        let as_f32 = |g: &VoxelGrid| g.data.iter().map(|&v| f32::from(v)).collect::<Vec<_>>();
        assert!(p.guided_prior_for(Class::Chair, &query, 1, None, &mut out));
        assert_eq!(out, as_f32(&a));
        // Predicted extents 20 × 32 × 32: with α = 0.05 the second wins
        // (0.7 against 0.714 − 0.5), with α = 0 the IoU decides alone.
        let target = [20.0, 32.0, 32.0];
        assert!(p.guided_prior_for(Class::Chair, &query, 1, Some((target, 0.05)), &mut out));
        assert_eq!(out, as_f32(&b));
        assert!(p.guided_prior_for(Class::Chair, &query, 1, Some((target, 0.0)), &mut out));
        assert_eq!(out, as_f32(&a));
        // Through the regressor (intercept only) and guided_blend; the
        // regressor is saved and loaded with the prior.
        let mut w = vec![0f32; CLASSES * (EXTENT_FEATURES + 1) * 3];
        let c = Class::Chair.index();
        let base = (c * (EXTENT_FEATURES + 1) + EXTENT_FEATURES) * 3;
        w[base..base + 3].copy_from_slice(&target);
        let mut fitted = [false; CLASSES];
        fitted[c] = true;
        p.set_extent_regressor(ExtentRegressor::from_parts(w, fitted));
        assert_eq!(p.predicted_extents(Class::Chair, &query, 0.0), Some(target));
        assert_eq!(p.predicted_extents(Class::Bed, &query, 0.0), None);
        let mut blended = query.clone();
        p.guided_blend(Class::Chair, &mut blended, 1.0, 1, 0.05, 1.0);
        assert_eq!(blended, as_f32(&b));
        let mut plain = query.clone();
        p.guided_blend(Class::Chair, &mut plain, 1.0, 1, 0.0, 1.0);
        assert_eq!(plain, as_f32(&a));
        let dir = tempdir()?;
        let path = dir.path().join(PRIOR_FILE);
        p.save(&path)?;
        assert_eq!(ShapePrior::load(&path)?, p);
        Ok(())
    }

    #[test]
    fn equal_ious_keep_library_order() {
        // Against the first 10 cells both shapes have IoU 5/25.
        let c = grid(|i| (5..15).contains(&i) || (40..50).contains(&i));
        let d = grid(|i| i < 5 || (40..55).contains(&i));
        let mut query = vec![0f32; CELLS];
        query[..10].fill(1.0);
        let mut out = vec![0f32; CELLS];
        let p = ShapePrior::from_grids([(Class::Table, &d), (Class::Table, &c)]);
        assert!(p.prior_for(Class::Table, &query, 1, &mut out));
        assert_eq!((out[0], out[5]), (1.0, 0.0), "d comes first");
        let p = ShapePrior::from_grids([(Class::Table, &c), (Class::Table, &d)]);
        assert!(p.prior_for(Class::Table, &query, 1, &mut out));
        assert_eq!((out[0], out[5]), (0.0, 1.0), "c comes first");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// k = 1 gives a shape of maximal IoU with the query, k = 2 the
        /// mean of two shapes, and k ≥ the count the class mean.
        #[test]
        fn neighbour_priors_are_nearest_shapes(
            shapes in proptest::collection::vec(proptest::collection::vec(proptest::bool::ANY, 256), 2..6),
            query in proptest::collection::vec(0f32..1.0, 256),
        ) {
            let grids: Vec<VoxelGrid> = shapes
                .iter()
                .map(|s| grid(|i| i < 256 && s[i]))
                .collect();
            let p = ShapePrior::from_grids(grids.iter().map(|g| (Class::Sofa, g)));
            let mut q = vec![0f32; CELLS];
            q[..256].copy_from_slice(&query);
            let mut out = vec![0f32; CELLS];
            proptest::prop_assert!(p.prior_for(Class::Sofa, &q, 1, &mut out));
            let iou = |g: &VoxelGrid| voxel_iou(&q, g).unwrap_or(0.0);
            let best = grids.iter().map(iou).fold(0.0, f64::max);
            let hit = grids.iter().find(|g| g.data.iter().zip(&out).all(|(&a, &b)| f32::from(a) == b));
            proptest::prop_assert!(hit.is_some_and(|g| (iou(g) - best).abs() < 1e-12));
            proptest::prop_assert!(p.prior_for(Class::Sofa, &q, 2, &mut out));
            proptest::prop_assert!(out.iter().all(|&v| v == 0.0 || v == 0.5 || v == 1.0));
            proptest::prop_assert!(p.prior_for(Class::Sofa, &q, grids.len(), &mut out));
            proptest::prop_assert_eq!(Some(out.as_slice()), p.mean(Class::Sofa));
        }
    }

    #[test]
    fn mean_only_files_load_without_a_library() -> Result<()> {
        let dir = tempdir()?;
        let path = dir.path().join(PRIOR_FILE);
        let p = ShapePrior::from_grids([(Class::Bed, &grid(|i| i < 64))]);
        // What files written before the library existed hold.
        let means_only = ShapePrior {
            library: vec![Vec::new(); CLASSES],
            ..p.clone()
        };
        means_only.save(&path)?;
        let old = ShapePrior::load(&path)?;
        assert!(!old.has_library());
        assert_eq!(old.mean(Class::Bed), p.mean(Class::Bed));
        let mut out = vec![0f32; CELLS];
        assert!(old.prior_for(Class::Bed, &out.clone(), 0, &mut out));
        // k ≥ 1 below the count needs the library; with one shape k = 1
        // is the mean already.
        assert!(old.prior_for(Class::Bed, &out.clone(), 1, &mut out));
        // A library whose rows do not match the counts is refused.
        let mut map = candle_core::safetensors::load(&path, &Device::Cpu)?;
        map.insert(
            "library".to_string(),
            Tensor::zeros((2, WORDS * 8), DType::U8, &Device::Cpu)?,
        );
        candle_core::safetensors::save(&map, &path)?;
        let e = ShapePrior::load(&path).expect_err("rows").to_string();
        assert!(e.contains("`library`") && e.contains(PRIOR_FILE), "{e}");
        Ok(())
    }

    #[test]
    fn bad_files_name_the_file_and_tensor() -> Result<()> {
        let dir = tempdir()?;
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
