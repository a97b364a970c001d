//! Batch normalisation over 5D (and 4D) inputs with running statistics.
//!
//! candle-nn's `BatchNorm` already normalises any `(N, C, ...)` tensor, keeps
//! its running statistics in `Var`s that share storage with a `VarMap` (so
//! they are saved in checkpoints under `running_mean` / `running_var`), and
//! updates them PyTorch-style (momentum 0.1, unbiased variance). These
//! wrappers pin the rank, so that a wrong input is an error naming the
//! module and the shape rather than a silently wrong normalisation.

use crate::error::bail_shape;
use candle_core::{ModuleT, Result, Tensor};
use candle_nn::{BatchNormConfig, VarBuilder};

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
