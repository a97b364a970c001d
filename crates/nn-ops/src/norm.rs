//! Batch normalisation over 5D (and 4D) inputs with running statistics.
//!
//! candle-nn's `BatchNorm` already normalises any `(N, C, ...)` tensor, keeps
//! its running statistics in `Var`s that share storage with a `VarMap` (so
//! they are saved in checkpoints under `running_mean` / `running_var`), and
//! updates them PyTorch-style (momentum 0.1, unbiased variance). These
//! wrappers pin the rank, so that a wrong input is an error naming the
//! module and the shape rather than a silently wrong normalisation.

use crate::error::bail_shape;
use crate::eval::{is_cpu_f32, with_f32};
use candle_core::{Module, ModuleT, Result, Tensor};
use candle_nn::{BatchNormConfig, VarBuilder};
use rayon::prelude::*;

/// `Σ f(x)` over `xs` in f64, in eight lanes (element `i` to lane `i mod
/// 8`, then the lanes in order), so that the sum vectorises instead of
/// waiting on one running total.
#[inline]
fn lane_sum(xs: &[f32], f: impl Fn(f64) -> f64) -> f64 {
    let mut lanes = [0f64; 8];
    let chunks = xs.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for t in 0..8 {
            lanes[t] += f(f64::from(c[t]));
        }
    }
    for (t, &v) in rest.iter().enumerate() {
        lanes[t] += f(f64::from(v));
    }
    lanes.iter().sum()
}

/// GroupNorm for inference, fused with what follows it in a residual
/// network: `relu?(gn(x) + residual?)` in one pass over `x`.
///
/// `gn` is candle-nn's (and PyTorch's) `GroupNorm`: each sample's channels
/// split into `groups` groups, each group normalised by its own mean and
/// (biased) variance, `eps` added to the variance, then the per-channel
/// affine `weight`, `bias`. The statistics are summed in f64 by one task
/// per (sample, group), so the result does not depend on the thread
/// count; it agrees with `candle_nn::GroupNorm` to float rounding. Records
/// no gradient. Operands that are not f32 on the CPU go through
/// `candle_nn::GroupNorm` and candle ops, detached.
///
/// # Shapes
/// `x`: `(N, C, ...)` (rank ≥ 3), `weight`, `bias`: `(C)`, `residual`: as
/// `x`; output as `x`.
pub fn group_norm_eval(
    x: &Tensor,
    groups: usize,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    residual: Option<&Tensor>,
    relu: bool,
) -> Result<Tensor> {
    const OP: &str = "group_norm_eval";
    let dims = x.dims();
    if dims.len() < 3 || groups == 0 || dims[1] % groups != 0 {
        bail_shape!(
            OP,
            "expects (N, C, ...) with C divisible by {groups} groups, got {:?}",
            x.shape()
        );
    }
    let (n, c) = (dims[0], dims[1]);
    if weight.dims() != [c] || bias.dims() != [c] {
        bail_shape!(
            OP,
            "weight {:?} and bias {:?} must be ({c})",
            weight.shape(),
            bias.shape()
        );
    }
    if let Some(r) = residual {
        if r.dims() != dims {
            bail_shape!(OP, "residual {:?} must match x {:?}", r.shape(), x.shape());
        }
    }
    let cpu = [x, weight, bias]
        .into_iter()
        .chain(residual)
        .all(is_cpu_f32);
    if !cpu {
        let gn = candle_nn::GroupNorm::new(weight.detach(), bias.detach(), c, groups, eps)?;
        let mut y = gn.forward(&x.detach())?;
        if let Some(r) = residual {
            y = (y + r.detach())?;
        }
        return if relu { y.relu() } else { Ok(y) };
    }
    let spatial = x.elem_count() / (n * c);
    let cg = c / groups;
    let glen = cg * spatial;
    let (w, b) = (weight.to_vec1::<f32>()?, bias.to_vec1::<f32>()?);
    let mut y = vec![0f32; x.elem_count()];
    if y.is_empty() {
        return Tensor::from_vec(y, dims, x.device());
    }
    let run = |xv: &[f32], rv: Option<&[f32]>, y: &mut [f32]| {
        y.par_chunks_mut(glen)
            .zip(xv.par_chunks(glen))
            .enumerate()
            .for_each(|(i, (yg, xg))| {
                let len = xg.len() as f64;
                let mean = lane_sum(xg, |v| v) / len;
                let var = lane_sum(xg, |v| (v - mean) * (v - mean)) / len;
                let inv = 1.0 / (var + eps).sqrt();
                let first = (i % groups) * cg;
                let rg = rv.map(|r| &r[i * glen..][..glen]);
                for ch in 0..cg {
                    let scale = f64::from(w[first + ch]) * inv;
                    let (a, s) = (
                        scale as f32,
                        (f64::from(b[first + ch]) - mean * scale) as f32,
                    );
                    let span = ch * spatial..(ch + 1) * spatial;
                    let (yc, xc) = (&mut yg[span.clone()], &xg[span.clone()]);
                    match rg {
                        Some(r) => {
                            for ((d, &v), &r) in yc.iter_mut().zip(xc).zip(&r[span]) {
                                *d = v * a + s + r;
                            }
                        }
                        None => {
                            for (d, &v) in yc.iter_mut().zip(xc) {
                                *d = v * a + s;
                            }
                        }
                    }
                    if relu {
                        yc.iter_mut().for_each(|v| *v = v.max(0.0));
                    }
                }
            });
    };
    with_f32(OP, x, |xv| match residual {
        Some(r) => with_f32(OP, r, |rv| run(xv, Some(rv), &mut y)),
        None => {
            run(xv, None, &mut y);
            Ok(())
        }
    })??;
    Tensor::from_vec(y, dims, x.device())
}

macro_rules! batch_norm_nd {
    ($name:ident, $op:literal, $rank:literal, $layout:literal) => {
        #[doc = concat!("Batch normalisation of ", $layout, " inputs (PyTorch's `", stringify!($name), "`).")]
        ///
        /// # Shapes
        #[doc = concat!("`", $layout, "` → the same shape.")]
        ///
        /// Checkpoint keys: `weight`, `bias` (when affine), `running_mean` and
        /// `running_var`, each `(C)`. In training mode ([`Self::forward_train`],
        /// or `forward_t(x, true)`) the batch statistics normalise and the
        /// running statistics move by `momentum`; in eval mode the running
        /// statistics normalise.
        #[derive(Clone, Debug)]
        pub struct $name {
            inner: candle_nn::BatchNorm,
            num_features: usize,
        }

        impl $name {
            /// A layer over `num_features` channels, parameters and running
            /// statistics from `vb` (fresh ones start at mean 0, variance 1,
            /// weight 1, bias 0).
            pub fn new(num_features: usize, cfg: BatchNormConfig, vb: VarBuilder) -> Result<Self> {
                Ok(Self {
                    inner: candle_nn::batch_norm(num_features, cfg, vb)?,
                    num_features,
                })
            }

            fn check(&self, x: &Tensor) -> Result<()> {
                if x.rank() != $rank || x.dim(1)? != self.num_features {
                    bail_shape!(
                        $op,
                        "expects {} with C = {}, got {:?}",
                        $layout,
                        self.num_features,
                        x.shape()
                    );
                }
                Ok(())
            }

            /// Normalises with the batch statistics and updates the running ones.
            pub fn forward_train(&self, x: &Tensor) -> Result<Tensor> {
                self.check(x)?;
                self.inner.forward_t(x, true)
            }

            /// Normalises with the running statistics.
            pub fn forward_eval(&self, x: &Tensor) -> Result<Tensor> {
                self.check(x)?;
                self.inner.forward_t(x, false)
            }

            /// The running mean `(C)`.
            pub fn running_mean(&self) -> &Tensor {
                self.inner.running_mean()
            }

            /// The running (unbiased) variance `(C)`.
            pub fn running_var(&self) -> &Tensor {
                self.inner.running_var()
            }

            /// The eval-mode normalisation as a per-channel affine map:
            /// `(scale, shift)`, each `(C)` and detached, with
            /// `forward_eval(x) = x · scale + shift` along axis 1. A
            /// preceding linear layer can absorb it (folding its weights
            /// and bias), which saves four passes over the activations.
            pub fn eval_affine(&self) -> Result<(Tensor, Tensor)> {
                let inv_std = (self.running_var().detach() + self.inner.eps())?
                    .sqrt()?
                    .recip()?;
                let mean = self.running_mean().detach();
                let (scale, shift) = match self.inner.weight_and_bias() {
                    Some((w, b)) => (w.detach(), b.detach()),
                    None => (inv_std.ones_like()?, inv_std.zeros_like()?),
                };
                let scale = (scale * inv_std)?;
                let shift = (shift - (mean * &scale)?)?;
                Ok((scale, shift))
            }
        }

        impl ModuleT for $name {
            fn forward_t(&self, xs: &Tensor, train: bool) -> Result<Tensor> {
                if train {
                    self.forward_train(xs)
                } else {
                    self.forward_eval(xs)
                }
            }
        }
    };
}

batch_norm_nd!(BatchNorm3d, "batch_norm3d", 5, "(N, C, D, H, W)");
batch_norm_nd!(BatchNorm2d, "batch_norm2d", 4, "(N, C, H, W)");
