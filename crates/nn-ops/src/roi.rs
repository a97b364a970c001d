//! RoIAlign (Mask R-CNN) and its multi-level FPN wrapper.
//!
//! RoIAlign is linear in the feature map: every output bin is a weighted sum
//! of feature pixels (bilinear corners of the sampling points, divided by
//! the sample count). The weights and pixel indices depend only on the
//! boxes, so they are computed on the CPU in f64 (exactly as torchvision's
//! kernel does), and the sum runs on `(pixels, C)` rows: on the CPU one
//! `CustomOp1` (a weighted row gather into the bins, whose backward is the
//! transposed scatter), elsewhere an `index_select` of the corner rows and an
//! `index_add` into the bins. Gradients flow to the feature map (not to the
//! boxes, as in torchvision).

use crate::error::bail_shape;
use crate::eval::{is_cpu_f32, with_f32};
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// RoIAlign parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoiAlignConfig {
    /// Output bins `(h, w)`. Default `(7, 7)`.
    pub output_size: (usize, usize),
    /// Feature-map pixels per image pixel (`1/stride`, e.g. 0.25 for P2).
    /// Default 1.
    pub spatial_scale: f64,
    /// Sampling points per bin along each axis; 0 means adaptive
    /// (`ceil(roi_size / output_size)`), as in torchvision. Default 2.
    pub sampling_ratio: usize,
    /// Shift box coordinates by −0.5 pixel (Detectron2's `aligned = True`,
    /// the correct pixel model). Default true.
    pub aligned: bool,
}

impl Default for RoiAlignConfig {
    fn default() -> Self {
        Self {
            output_size: (7, 7),
            spatial_scale: 1.0,
            sampling_ratio: 2,
            aligned: true,
        }
    }
}

/// Boxes as `(batch index, x1, y1, x2, y2)` rows, from a `(K, 5)` tensor or,
/// for a single image, a `(K, 4)` one.
fn read_rois(op: &'static str, boxes: &Tensor, n: usize) -> Result<Vec<[f64; 5]>> {
    let rows = boxes.to_dtype(DType::F64)?;
    let rois: Vec<[f64; 5]> = match boxes.dims() {
        [_, 5] => rows
            .to_vec2::<f64>()?
            .into_iter()
            .map(|r| [r[0], r[1], r[2], r[3], r[4]])
            .collect(),
        [_, 4] if n == 1 => rows
            .to_vec2::<f64>()?
            .into_iter()
            .map(|r| [0.0, r[0], r[1], r[2], r[3]])
            .collect(),
        _ => bail_shape!(
            op,
            "expects boxes (K, 5) as (batch, x1, y1, x2, y2), or (K, 4) for a batch of one; \
             got {:?} for features with batch {n}",
            boxes.shape()
        ),
    };
    for (k, r) in rois.iter().enumerate() {
        if !(r[0] >= 0.0 && r[0] < n as f64 && r[0].fract() == 0.0) {
            bail_shape!(op, "box {k} has batch index {} outside 0..{n}", r[0]);
        }
        if r[1..].iter().any(|c| !c.is_finite()) {
            bail_shape!(op, "box {k} has a non-finite coordinate: {:?}", &r[1..]);
        }
    }
    Ok(rois)
}

/// The sparse linear map of RoIAlign: `out[tgt[j]] += w[j] · in[src[j]]`.
struct Taps {
    src: Vec<u32>,
    tgt: Vec<u32>,
    w: Vec<f64>,
}

/// The CPU op `out[tgt[j]] += w[j] · in[src[j]]` on `(rows, C)` matrices
/// (or, transposed, `out[src[j]] += w[j] · in[tgt[j]]`); each is the other's
/// backward. Taps are visited in a fixed order, so results are deterministic.
struct TapSum {
    taps: std::sync::Arc<Taps>,
    rows_in: usize,
    rows_out: usize,
    transpose: bool,
}

fn tap_sum<T>(inp: &[T], c: usize, rows_out: usize, taps: &Taps, transpose: bool) -> Vec<T>
where
    T: Copy + Default + std::ops::AddAssign + std::ops::Mul<Output = T> + FromF64,
{
    let mut out = vec![T::default(); rows_out * c];
    for j in 0..taps.src.len() {
        let (from, to) = if transpose {
            (taps.tgt[j] as usize, taps.src[j] as usize)
        } else {
            (taps.src[j] as usize, taps.tgt[j] as usize)
        };
        let wt = T::from_f64(taps.w[j]);
        let src = &inp[from * c..(from + 1) * c];
        for (d, s) in out[to * c..(to + 1) * c].iter_mut().zip(src) {
            *d += wt * *s;
        }
    }
    out
}

/// Conversion of the tap weights.
trait FromF64 {
    fn from_f64(v: f64) -> Self;
}
impl FromF64 for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}
impl FromF64 for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
}

impl CustomOp1 for TapSum {
    fn name(&self) -> &'static str {
        "roi_align_taps"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let dims = l.dims();
        let expect = if self.transpose {
            self.rows_out
        } else {
            self.rows_in
        };
        if dims.len() != 2 || dims[0] != expect {
            bail_shape!(
                "roi_align",
                "internal: tap input {dims:?}, expected ({expect}, C)"
            );
        }
        let c = dims[1];
        let out_rows = if self.transpose {
            self.rows_in
        } else {
            self.rows_out
        };
        let Some((start, end)) = l.contiguous_offsets() else {
            bail_shape!("roi_align", "internal: non-contiguous tap input");
        };
        let out = match s {
            CpuStorage::F32(v) => CpuStorage::F32(tap_sum(
                &v[start..end],
                c,
                out_rows,
                &self.taps,
                self.transpose,
            )),
            CpuStorage::F64(v) => CpuStorage::F64(tap_sum(
                &v[start..end],
                c,
                out_rows,
                &self.taps,
                self.transpose,
            )),
            other => bail_shape!("roi_align", "unsupported dtype {:?}", other.dtype()),
        };
        Ok((out, Shape::from((out_rows, c))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let op = TapSum {
            taps: self.taps.clone(),
            rows_in: self.rows_in,
            rows_out: self.rows_out,
            transpose: !self.transpose,
        };
        grad_res.contiguous()?.apply_op1(op).map(Some)
    }
}

/// torchvision's `roi_align_forward_kernel`, recording the taps instead of
/// summing them.
fn taps(rois: &[[f64; 5]], h: usize, w: usize, cfg: &RoiAlignConfig) -> Taps {
    let mut t = Taps {
        src: Vec::new(),
        tgt: Vec::new(),
        w: Vec::new(),
    };
    let bins = cfg.output_size.0 * cfg.output_size.1;
    for (k, r) in rois.iter().enumerate() {
        for_each_tap(r, h, w, cfg, |bin, src, wt| {
            t.src.push(src as u32);
            t.tgt.push((k * bins + bin) as u32);
            t.w.push(wt);
        });
    }
    t
}

/// The taps of one box `r` (batch, x1, y1, x2, y2) over an `h`×`w` map, in
/// torchvision's order: `emit(bin, source pixel, weight)` with the bin
/// row-major in the output and the pixel `(batch·h + y)·w + x`. Every
/// caller visits them in this order, so they all sum alike.
fn for_each_tap(
    r: &[f64; 5],
    h: usize,
    w: usize,
    cfg: &RoiAlignConfig,
    mut emit: impl FnMut(usize, usize, f64),
) {
    let (ph_n, pw_n) = cfg.output_size;
    let offset = if cfg.aligned { 0.5 } else { 0.0 };
    let (hf, wf) = (h as f64, w as f64);
    let batch = r[0] as usize;
    let x0 = r[1] * cfg.spatial_scale - offset;
    let y0 = r[2] * cfg.spatial_scale - offset;
    let mut roi_w = r[3] * cfg.spatial_scale - offset - x0;
    let mut roi_h = r[4] * cfg.spatial_scale - offset - y0;
    if !cfg.aligned {
        roi_w = roi_w.max(1.0);
        roi_h = roi_h.max(1.0);
    }
    let bin_h = roi_h / ph_n as f64;
    let bin_w = roi_w / pw_n as f64;
    let (gh, gw) = if cfg.sampling_ratio > 0 {
        (cfg.sampling_ratio, cfg.sampling_ratio)
    } else {
        (
            (roi_h / ph_n as f64).ceil().max(0.0) as usize,
            (roi_w / pw_n as f64).ceil().max(0.0) as usize,
        )
    };
    let count = (gh * gw).max(1) as f64;
    for ph in 0..ph_n {
        for pw in 0..pw_n {
            let bin = ph * pw_n + pw;
            for iy in 0..gh {
                let y = y0 + ph as f64 * bin_h + (iy as f64 + 0.5) * bin_h / gh as f64;
                for ix in 0..gw {
                    let x = x0 + pw as f64 * bin_w + (ix as f64 + 0.5) * bin_w / gw as f64;
                    if y < -1.0 || y > hf || x < -1.0 || x > wf {
                        continue;
                    }
                    let (y_lo, y_hi, ly) = bilinear_axis(y, h);
                    let (x_lo, x_hi, lx) = bilinear_axis(x, w);
                    let (hy, hx) = (1.0 - ly, 1.0 - lx);
                    let base = batch * h * w;
                    for (yy, xx, wt) in [
                        (y_lo, x_lo, hy * hx),
                        (y_lo, x_hi, hy * lx),
                        (y_hi, x_lo, ly * hx),
                        (y_hi, x_hi, ly * lx),
                    ] {
                        if wt != 0.0 {
                            emit(bin, base + yy * w + xx, wt / count);
                        }
                    }
                }
            }
        }
    }
}

/// One axis of a bilinear sample at `p` (already inside `[−1, n]`) over
/// `n ≥ 1` cells, with RoIAlign's border rules: `p` below 0 reads cell 0,
/// and from cell `n − 1` on both taps are the last cell with weight 0 on
/// the second. Returns the two cell indices and the second's weight.
///
/// ```
/// assert_eq!(nn_ops::bilinear_axis(2.25, 5), (2, 3, 0.25));
/// assert_eq!(nn_ops::bilinear_axis(-0.5, 5), (0, 1, 0.0));
/// assert_eq!(nn_ops::bilinear_axis(4.5, 5), (4, 4, 0.0));
/// ```
#[inline]
pub fn bilinear_axis(p: f64, n: usize) -> (usize, usize, f64) {
    let p = p.max(0.0);
    let lo = p.floor() as usize;
    if lo >= n - 1 {
        (n - 1, n - 1, 0.0)
    } else {
        (lo, lo + 1, p - lo as f64)
    }
}

/// An error unless the output bins and the feature map `(N, C, H, W)`
/// are non-empty.
fn check_sizes(op: &'static str, cfg: &RoiAlignConfig, features: &Tensor) -> Result<()> {
    let (_, _, h, w) = features.dims4()?;
    let (oh, ow) = cfg.output_size;
    if oh == 0 || ow == 0 || h == 0 || w == 0 {
        bail_shape!(
            op,
            "output size {:?} and feature size {:?} must be non-empty",
            cfg.output_size,
            features.shape()
        );
    }
    Ok(())
}

/// RoIAlign: bilinearly sampled, bin-averaged features of each box.
///
/// # Shapes
/// - `features`: `(N, C, H, W)`
/// - `boxes`: `(K, 5)` rows `(batch index, x1, y1, x2, y2)` in image
///   coordinates, or `(K, 4)` rows `(x1, y1, x2, y2)` when `N = 1`
/// - output: `(K, C, h, w)` with `(h, w) = cfg.output_size`
///
/// Matches torchvision's `roi_align`. Differentiable in `features`; the
/// boxes are read as constants.
pub fn roi_align(features: &Tensor, boxes: &Tensor, cfg: &RoiAlignConfig) -> Result<Tensor> {
    const OP: &str = "roi_align";
    let Ok((n, c, h, w)) = features.dims4() else {
        bail_shape!(
            OP,
            "expects features (N, C, H, W), got {:?}",
            features.shape()
        );
    };
    let (oh, ow) = cfg.output_size;
    check_sizes(OP, cfg, features)?;
    if n * h * w > u32::MAX as usize {
        bail_shape!(OP, "feature map {:?} too large", features.shape());
    }
    let rois = read_rois(OP, boxes, n)?;
    let k = rois.len();
    let t = taps(&rois, h, w, cfg);
    let dev = features.device();
    let dtype = features.dtype();
    if t.src.is_empty() {
        // No box samples the map (or there are no boxes): all bins are 0.
        return Tensor::zeros((k, c, oh, ow), dtype, dev);
    }
    // (N, C, H, W) → (N·H·W, C): each tap moves one contiguous row of C.
    let rows = features.permute((0, 2, 3, 1))?.reshape((n * h * w, c))?;
    let bins = if dev.is_cpu() {
        rows.contiguous()?.apply_op1(TapSum {
            taps: std::sync::Arc::new(t),
            rows_in: n * h * w,
            rows_out: k * oh * ow,
            transpose: false,
        })?
    } else {
        let m = t.src.len();
        let src = Tensor::from_vec(t.src, m, dev)?;
        let tgt = Tensor::from_vec(t.tgt, m, dev)?;
        let wts = Tensor::from_vec(t.w, (m, 1), dev)?.to_dtype(dtype)?;
        let picked = rows.index_select(&src, 0)?.broadcast_mul(&wts)?;
        Tensor::zeros((k * oh * ow, c), dtype, dev)?.index_add(&tgt, &picked, 0)?
    };
    bins.reshape((k, oh, ow, c))?
        .permute((0, 3, 1, 2))?
        .contiguous()
}

/// Mask R-CNN's FPN level assignment (the FPN paper's eq. 1):
/// `level = floor(canonical_level + log2(sqrt(area) / canonical_size))`,
/// clamped to `min_level..=max_level`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FpnLevels {
    /// Finest level, e.g. 2 for P2 (stride 4). Default 2.
    pub min_level: u32,
    /// Coarsest level, e.g. 5 for P5 (stride 32). Default 5.
    pub max_level: u32,
    /// Box side (pixels) that maps to `canonical_level`. Default 224.
    pub canonical_size: f64,
    /// Level of a `canonical_size` box. Default 4.
    pub canonical_level: u32,
}

impl Default for FpnLevels {
    fn default() -> Self {
        Self {
            min_level: 2,
            max_level: 5,
            canonical_size: 224.0,
            canonical_level: 4,
        }
    }
}

impl FpnLevels {
    /// The level of a box `(x1, y1, x2, y2)`. Empty or NaN boxes go to
    /// `min_level`.
    pub fn level(&self, b: &[f32; 4]) -> u32 {
        let area = (f64::from(b[2] - b[0]).max(0.0)) * (f64::from(b[3] - b[1]).max(0.0));
        let lvl = (f64::from(self.canonical_level)
            + (area.sqrt() / self.canonical_size + 1e-6).log2())
        .floor();
        if lvl.is_nan() {
            return self.min_level;
        }
        lvl.clamp(f64::from(self.min_level), f64::from(self.max_level)) as u32
    }
}

/// RoIAlign over FPN levels: each box is pooled from the level
/// [`FpnLevels::level`] picks, with spatial scale `2^-level`.
///
/// # Shapes
/// - `features[i]`: `(N, C, H_i, W_i)`, level `levels.min_level + i`
///   (stride `2^level`); one per level from `min_level` to `max_level`
/// - `boxes`: as in [`roi_align`]
/// - output: `(K, C, h, w)`, in the order of `boxes`
///
/// `cfg.spatial_scale` is ignored (each level has its own). Differentiable
/// in every level's features.
pub fn multi_level_roi_align(
    features: &[Tensor],
    boxes: &Tensor,
    levels: &FpnLevels,
    cfg: &RoiAlignConfig,
) -> Result<Tensor> {
    const OP: &str = "multi_level_roi_align";
    let (n, c) = check_levels(OP, features, levels)?;
    let rois = read_rois(OP, boxes, n)?;
    let boxes5 = Tensor::from_vec(rois.concat(), (rois.len(), 5), boxes.device())?;
    let mut order: Vec<u32> = Vec::with_capacity(rois.len());
    let mut pooled = Vec::new();
    for (i, f) in features.iter().enumerate() {
        let level = levels.min_level + i as u32;
        let idx: Vec<u32> = rois
            .iter()
            .enumerate()
            .filter(|(_, r)| box_level(levels, r) == level)
            .map(|(k, _)| k as u32)
            .collect();
        if idx.is_empty() {
            continue;
        }
        let sel = Tensor::from_vec(idx.clone(), idx.len(), boxes.device())?;
        let level_cfg = at_level(cfg, level);
        pooled.push(roi_align(f, &boxes5.index_select(&sel, 0)?, &level_cfg)?);
        order.extend(idx);
    }
    let (oh, ow) = cfg.output_size;
    if pooled.is_empty() {
        return Tensor::zeros((0, c, oh, ow), features[0].dtype(), features[0].device());
    }
    let stacked = Tensor::cat(&pooled, 0)?;
    // Position of each box in `stacked`, to restore the input order.
    let mut inverse = vec![0u32; order.len()];
    for (pos, &k) in order.iter().enumerate() {
        inverse[k as usize] = pos as u32;
    }
    let inv = Tensor::from_vec(inverse, order.len(), boxes.device())?;
    stacked.index_select(&inv, 0)
}

/// The FPN level of box `r` (batch, x1, y1, x2, y2).
fn box_level(levels: &FpnLevels, r: &[f64; 5]) -> u32 {
    levels.level(&[r[1] as f32, r[2] as f32, r[3] as f32, r[4] as f32])
}

/// `cfg` for pooling from FPN level `level` (scale `2^-level`).
fn at_level(cfg: &RoiAlignConfig, level: u32) -> RoiAlignConfig {
    RoiAlignConfig {
        spatial_scale: 0.5f64.powi(level as i32),
        ..*cfg
    }
}

/// Checks that `features` hold one `(N, C, H, W)` map per level of
/// `levels`, all with the same `N` and `C`; returns `(N, C)`.
fn check_levels(
    op: &'static str,
    features: &[Tensor],
    levels: &FpnLevels,
) -> Result<(usize, usize)> {
    let n_levels = (levels.max_level.saturating_sub(levels.min_level) + 1) as usize;
    if levels.max_level < levels.min_level || features.len() != n_levels {
        bail_shape!(
            op,
            "levels {}..={} need {n_levels} feature maps, got {}",
            levels.min_level,
            levels.max_level,
            features.len()
        );
    }
    let Ok((n, c, _, _)) = features[0].dims4() else {
        bail_shape!(
            op,
            "expects features (N, C, H, W), got {:?}",
            features[0].shape()
        );
    };
    for f in features {
        if f.rank() != 4 || f.dim(0)? != n || f.dim(1)? != c {
            bail_shape!(
                op,
                "all levels need the same (N, C): {:?} vs {:?}",
                features[0].shape(),
                f.shape()
            );
        }
    }
    Ok((n, c))
}

/// [`multi_level_roi_align`] for inference: the same values, bit for bit,
/// and no gradient. Each level is transposed once to channels-last, then
/// every box is pooled by one rayon task straight from its level (no tap
/// list, no per-level gather and reordering), its bins summed in the same
/// order as [`roi_align`]'s. Inputs that are not f32 on the CPU go to
/// [`multi_level_roi_align`], detached.
///
/// # Shapes
/// As [`multi_level_roi_align`].
pub fn multi_level_roi_align_eval(
    features: &[Tensor],
    boxes: &Tensor,
    levels: &FpnLevels,
    cfg: &RoiAlignConfig,
) -> Result<Tensor> {
    const OP: &str = "multi_level_roi_align_eval";
    let cpu = features.iter().all(is_cpu_f32);
    if !cpu || !boxes.device().is_cpu() {
        return Ok(multi_level_roi_align(features, boxes, levels, cfg)?.detach());
    }
    let (n, c) = check_levels(OP, features, levels)?;
    let (oh, ow) = cfg.output_size;
    if c == 0 {
        let k = read_rois(OP, boxes, n)?.len();
        return Tensor::zeros((k, 0, oh, ow), DType::F32, features[0].device());
    }
    // Each level as (channels-last values, H, W).
    let mut maps: Vec<(Vec<f32>, usize, usize)> = Vec::with_capacity(features.len());
    for f in features {
        let (_, _, h, w) = f.dims4()?;
        check_sizes(OP, cfg, f)?;
        let hw = h * w;
        let nhwc = with_f32(OP, f, |v| {
            // Blocks of 64 pixels, so that the block's channels-last rows
            // stay in cache while every channel is written into them.
            const BLOCK: usize = 64;
            let mut t = vec![0f32; v.len()];
            for b in 0..n {
                for p0 in (0..hw).step_by(BLOCK) {
                    let p1 = (p0 + BLOCK).min(hw);
                    let rows = &mut t[(b * hw + p0) * c..(b * hw + p1) * c];
                    for ch in 0..c {
                        let plane = &v[(b * c + ch) * hw + p0..(b * c + ch) * hw + p1];
                        for (row, &x) in rows.chunks_exact_mut(c).zip(plane) {
                            row[ch] = x;
                        }
                    }
                }
            }
            t
        })?;
        maps.push((nhwc, h, w));
    }
    let rois = read_rois(OP, boxes, n)?;
    let bins = oh * ow;
    let mut out = vec![0f32; rois.len() * c * bins];
    if !out.is_empty() {
        out.par_chunks_mut(c * bins)
            .zip(rois.par_iter())
            .for_each_init(Vec::new, |acc: &mut Vec<f32>, (o, r)| {
                let level = box_level(levels, r);
                let (map, h, w) = &maps[(level - levels.min_level) as usize];
                let level_cfg = at_level(cfg, level);
                acc.clear();
                acc.resize(bins * c, 0.0);
                for_each_tap(r, *h, *w, &level_cfg, |bin, src, wt| {
                    let wt = wt as f32;
                    let from = &map[src * c..(src + 1) * c];
                    for (d, s) in acc[bin * c..(bin + 1) * c].iter_mut().zip(from) {
                        *d += wt * *s;
                    }
                });
                // (bins, C) → (C, bins).
                for (bin, vals) in acc.chunks_exact(c).enumerate() {
                    for (ch, &v) in vals.iter().enumerate() {
                        o[ch * bins + bin] = v;
                    }
                }
            });
    }
    Tensor::from_vec(out, (rois.len(), c, oh, ow), features[0].device())
}
