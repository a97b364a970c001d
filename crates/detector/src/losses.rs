//! The detector's losses, each on plain tensors so that it can be tested on
//! hand-made cases.

use candle_core::{DType, Result, Tensor, D};

/// Elementwise Smooth-L1 (Huber / β): `0.5·d²/β` for `|d| < β`, else
/// `|d| − 0.5·β`. Written as `0.5·m²/β + (|d| − m)` with `m = min(|d|, β)`,
/// which is exact in both branches and differentiable.
pub fn smooth_l1(pred: &Tensor, target: &Tensor, beta: f64) -> Result<Tensor> {
    let d = (pred - target)?.abs()?;
    let m = d.clamp(0.0, beta)?;
    (m.sqr()? * (0.5 / beta))? + (d - m)?
}

/// `log σ(x)`, stable for any `x`: `−softplus(−x) = min(x, 0) − log(1 + e^{−|x|})`.
pub fn log_sigmoid(x: &Tensor) -> Result<Tensor> {
    let neg_part = x.minimum(0.0)?;
    neg_part - (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// Mean binary cross-entropy on logits against targets in [0, 1].
pub fn bce_with_logits(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    // −[t·log σ(x) + (1 − t)·log σ(−x)]
    let pos = (target * log_sigmoid(logits)?)?;
    let neg = ((1.0 - target)? * log_sigmoid(&logits.neg()?)?)?;
    (pos + neg)?.neg()?.mean_all()
}

/// Cross-entropy of logits `(K, C)` against class indices `(K)` (u32), mean.
pub fn cross_entropy(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    candle_nn::loss::cross_entropy(logits, target)
}

/// NOCS loss of the paper: Smooth-L1 (β) between predicted and target NOCS
/// `(K, 3, h, w)` (both in [0, 1], i.e. NOCS + 0.5) over the pixels where
/// `weight (K, 1, h, w)` is 1, averaged per RoI over its pixels and the
/// three coordinates. For RoIs with `symmetric[k]` (tables, symmetric under
/// a 180° turn about NOCS Y), the loss is the minimum over the target and
/// its turn `(x, y, z) → (−x, y, −z)`, i.e. `(1 − x, y, 1 − z)` in [0, 1].
/// Returns the mean over RoIs (0 for none).
pub fn nocs_loss(
    pred: &Tensor,
    target: &Tensor,
    weight: &Tensor,
    symmetric: &[bool],
    beta: f64,
) -> Result<Tensor> {
    let k = pred.dim(0)?;
    if k == 0 {
        return Tensor::zeros((), pred.dtype(), pred.device());
    }
    let per_roi = |t: &Tensor| -> Result<Tensor> {
        let l = smooth_l1(pred, t, beta)?
            .broadcast_mul(weight)?
            .flatten_from(1)?
            .sum(1)?;
        let n = (weight.flatten_from(1)?.sum(1)? * 3.0)?.clamp(1.0, f64::INFINITY)?;
        l / n
    };
    let plain = per_roi(target)?;
    if !symmetric.iter().any(|&s| s) {
        return plain.mean_all();
    }
    let x = target.narrow(1, 0, 1)?;
    let y = target.narrow(1, 1, 1)?;
    let z = target.narrow(1, 2, 1)?;
    let turned = Tensor::cat(&[(1.0 - x)?, y, (1.0 - z)?], 1)?;
    let alt = per_roi(&turned)?;
    let sym: Vec<f32> = symmetric
        .iter()
        .map(|&s| if s { 1.0 } else { 0.0 })
        .collect();
    let sym = Tensor::from_vec(sym, k, pred.device())?.to_dtype(pred.dtype())?;
    // For symmetric RoIs min(plain, alt); else plain.
    let best = plain.minimum(&alt)?;
    let chosen = ((best * &sym)? + (plain * (1.0 - sym)?)?)?;
    chosen.mean_all()
}

/// Balanced voxel BCE: per RoI, the mean BCE over occupied voxels and the
/// mean over free voxels, averaged (each half weighs 1/2, whatever the
/// occupancy); then the mean over RoIs. `logits`, `target`: `(K, V)`, target
/// in {0, 1}. A grid with no occupied (or no free) voxel uses the other
/// half only.
pub fn voxel_loss(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    if logits.dim(0)? == 0 {
        return Tensor::zeros((), logits.dtype(), logits.device());
    }
    let occ = target;
    let free = (1.0 - target)?;
    let n_occ = occ.sum(D::Minus1)?;
    let n_free = free.sum(D::Minus1)?;
    let l_occ = (occ * log_sigmoid(logits)?)?.sum(D::Minus1)?.neg()?;
    let l_free = (&free * log_sigmoid(&logits.neg()?)?)?
        .sum(D::Minus1)?
        .neg()?;
    let has_occ = n_occ.gt(0.0)?.to_dtype(logits.dtype())?;
    let has_free = n_free.gt(0.0)?.to_dtype(logits.dtype())?;
    let a = (l_occ / n_occ.clamp(1.0, f64::INFINITY)?)?;
    let b = (l_free / n_free.clamp(1.0, f64::INFINITY)?)?;
    let halves = (&has_occ + &has_free)?.clamp(1.0, f64::INFINITY)?;
    (((a * has_occ)? + (b * has_free)?)? / halves)?.mean_all()
}

/// Soft-IoU loss of voxel grids: per RoI `1 − (Σ p·t + 1)/(Σ p + Σ t − Σ p·t + 1)`
/// with `p = σ(logits)`, then the mean over RoIs. It scores the thresholded
/// grids' IoU, the evaluation metric, where the balanced BCE
/// ([`voxel_loss`]) weighs every voxel alone. `logits`, `target`: `(K, V)`,
/// target in {0, 1}; the `+ 1` keeps an empty grid finite.
pub fn soft_iou_loss(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    if logits.dim(0)? == 0 {
        return Tensor::zeros((), logits.dtype(), logits.device());
    }
    let p = candle_nn::ops::sigmoid(logits)?;
    let inter = (&p * target)?.sum(D::Minus1)?;
    let union = ((p.sum(D::Minus1)? + target.sum(D::Minus1)?)? - &inter)?;
    let iou = ((inter + 1.0)? / (union + 1.0)?)?;
    (1.0 - iou)?.mean_all()
}

/// Sum of `smooth_l1` over all elements divided by `norm` (≥ 1).
pub fn box_loss(pred: &Tensor, target: &Tensor, beta: f64, norm: usize) -> Result<Tensor> {
    if pred.dim(0)? == 0 {
        return Tensor::zeros((), pred.dtype(), pred.device());
    }
    smooth_l1(pred, target, beta)?.sum_all()? / norm.max(1) as f64
}

/// A scalar tensor as f64.
pub(crate) fn scalar(t: &Tensor) -> Result<f64> {
    t.to_dtype(DType::F64)?.to_scalar::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn t(v: &[f64], shape: &[usize]) -> Tensor {
        Tensor::from_slice(v, shape, &Device::Cpu).unwrap()
    }

    #[test]
    fn smooth_l1_both_branches() -> anyhow::Result<()> {
        let p = t(&[0.0, 0.05, 0.3, -0.3], &[4]);
        let z = t(&[0.0; 4], &[4]);
        let l = smooth_l1(&p, &z, 0.1)?.to_vec1::<f64>()?;
        let want = [0.0, 0.5 * 0.0025 / 0.1, 0.3 - 0.05, 0.3 - 0.05];
        for (a, b) in l.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{l:?}");
        }
        Ok(())
    }

    #[test]
    fn bce_matches_closed_form_and_is_stable() -> anyhow::Result<()> {
        let x = t(&[0.0, 2.0, -3.0, 800.0], &[4]);
        let y = t(&[1.0, 0.0, 0.0, 1.0], &[4]);
        let l = scalar(&bce_with_logits(&x, &y)?)?;
        let want = (2f64.ln() + (1.0 + 2f64.exp()).ln() + (1.0 + (-3f64).exp()).ln() + 0.0) / 4.0;
        assert!((l - want).abs() < 1e-12, "{l} vs {want}");
        Ok(())
    }

    #[test]
    fn nocs_loss_masked_mean_and_symmetric_minimum() -> anyhow::Result<()> {
        // One RoI, 1×2 pixels; only pixel 0 is weighted.
        let pred = t(&[0.2, 0.0, 0.5, 0.0, 0.7, 0.0], &[1, 3, 1, 2]);
        let target = t(&[0.8, 0.9, 0.5, 0.9, 0.3, 0.9], &[1, 3, 1, 2]);
        let w = t(&[1.0, 0.0], &[1, 1, 1, 2]);
        // Plain: |d| = 0.6, 0, 0.4 → (0.55 + 0 + 0.35) / 3 with β = 0.1.
        let plain = scalar(&nocs_loss(&pred, &target, &w, &[false], 0.1)?)?;
        assert!((plain - 0.9 / 3.0).abs() < 1e-12, "{plain}");
        // Turned target: (1 − 0.8, 0.5, 1 − 0.3) = (0.2, 0.5, 0.7) = pred → 0.
        let sym = scalar(&nocs_loss(&pred, &target, &w, &[true], 0.1)?)?;
        assert!(sym.abs() < 1e-12, "{sym}");
        // The minimum never picks the worse one: symmetric with a matching target stays 0.
        let same = scalar(&nocs_loss(&pred, &pred, &w, &[true], 0.1)?)?;
        assert!(same.abs() < 1e-12);
        // Two RoIs, only the second symmetric: mean of plain and 0.
        let p2 = Tensor::cat(&[&pred, &pred], 0)?;
        let t2 = Tensor::cat(&[&target, &target], 0)?;
        let w2 = Tensor::cat(&[&w, &w], 0)?;
        let mixed = scalar(&nocs_loss(&p2, &t2, &w2, &[false, true], 0.1)?)?;
        assert!((mixed - 0.15).abs() < 1e-12, "{mixed}");
        Ok(())
    }

    #[test]
    fn voxel_loss_balances_occupied_and_free() -> anyhow::Result<()> {
        // 4 voxels, 1 occupied. Logit 0 everywhere → log 2 for both halves.
        let x = t(&[0.0; 4], &[1, 4]);
        let y = t(&[1.0, 0.0, 0.0, 0.0], &[1, 4]);
        let l = scalar(&voxel_loss(&x, &y)?)?;
        assert!((l - 2f64.ln()).abs() < 1e-12);
        // Occupied voxel right, free ones wrong by the same margin: both halves equal.
        let x = t(&[3.0, 3.0, 3.0, 3.0], &[1, 4]);
        let l = scalar(&voxel_loss(&x, &y)?)?;
        let want = 0.5 * ((1.0 + (-3f64).exp()).ln() + (1.0 + 3f64.exp()).ln());
        assert!((l - want).abs() < 1e-12, "{l} vs {want}");
        // An empty grid uses the free half only.
        let x = t(&[-2.0; 4], &[1, 4]);
        let y = t(&[0.0; 4], &[1, 4]);
        let l = scalar(&voxel_loss(&x, &y)?)?;
        assert!((l - (1.0 + (-2f64).exp()).ln()).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn soft_iou_loss_on_hand_made_grids() -> anyhow::Result<()> {
        // Saturated logits: p is the target's 0/1 up to e^-40.
        let y = t(&[1.0, 1.0, 0.0, 0.0], &[1, 4]);
        let right = t(&[40.0, 40.0, -40.0, -40.0], &[1, 4]);
        assert!(scalar(&soft_iou_loss(&right, &y)?)?.abs() < 1e-12);
        // One of two occupied voxels found, one free voxel wrong:
        // intersection 1, union 3 → 1 − 2/4.
        let half = t(&[40.0, -40.0, 40.0, -40.0], &[1, 4]);
        assert!((scalar(&soft_iou_loss(&half, &y)?)? - 0.5).abs() < 1e-12);
        // Logit 0: p = ½ everywhere → intersection 1, union 2 + 2 − 1 = 3.
        let zero = t(&[0.0; 4], &[1, 4]);
        assert!((scalar(&soft_iou_loss(&zero, &y)?)? - 0.5).abs() < 1e-12);
        // Two RoIs average; an empty target with an empty prediction is 0.
        let x = Tensor::cat(&[&half, &t(&[-40.0; 4], &[1, 4])], 0)?;
        let y2 = Tensor::cat(&[&y, &t(&[0.0; 4], &[1, 4])], 0)?;
        assert!((scalar(&soft_iou_loss(&x, &y2)?)? - 0.25).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn losses_have_finite_difference_gradients() -> anyhow::Result<()> {
        let dev = Device::Cpu;
        let x0 = [0.3, -0.7, 1.2, 0.05, -0.02, 0.6];
        let target = t(&[1.0, 0.0, 1.0, 0.0, 1.0, 0.0], &[1, 6]);
        let nt = t(&[0.1, 0.9, 0.4, 0.8, 0.2, 0.5], &[1, 3, 1, 2]);
        let w = t(&[1.0, 1.0], &[1, 1, 1, 2]);
        let f = |v: &[f64]| -> anyhow::Result<(f64, Vec<f64>)> {
            let var = candle_core::Var::from_slice(v, (1, 6), &dev)?;
            let x = var.as_tensor();
            let l = (voxel_loss(x, &target)?
                + soft_iou_loss(x, &target)?
                + nocs_loss(
                    &candle_nn::ops::sigmoid(&x.reshape((1, 3, 1, 2))?)?,
                    &nt,
                    &w,
                    &[true],
                    0.1,
                )?)?;
            let g = l.backward()?;
            let gx = g
                .get(x)
                .map(|g| g.flatten_all()?.to_vec1::<f64>())
                .transpose()?
                .unwrap_or_default();
            Ok((scalar(&l)?, gx))
        };
        let (_, g) = f(&x0)?;
        const EPS: f64 = 1e-6;
        for i in 0..x0.len() {
            let (mut hi, mut lo) = (x0, x0);
            hi[i] += EPS;
            lo[i] -= EPS;
            let fd = (f(&hi)?.0 - f(&lo)?.0) / (2.0 * EPS);
            assert!(
                (fd - g[i]).abs() <= 1e-6 + 1e-4 * fd.abs(),
                "d/dx{i}: fd {fd}, autodiff {}",
                g[i]
            );
        }
        Ok(())
    }
}
