//! A direct (no im2col) 3D convolution for inference on the CPU.
//!
//! [`conv3d`](crate::conv3d) materialises the columns of every output
//! position and kernel tap: for a one-channel 32³ grid with a 4³ kernel at
//! stride 2 that is 64 values per output voxel, 1 MB per grid, and the data
//! movement costs more than the arithmetic. This version reads each input
//! row once per kernel tap from a *phase-split* padded copy of the input
//! (for stride `s`, the `s` interleaved phases of every padded row stored
//! apart), so the innermost loop is a contiguous multiply-add over an
//! output row that the compiler vectorises.
//!
//! It computes the same function as `conv3d` (to float rounding; the sums
//! are taken in a different order) but records **no gradient**: use it for
//! inference only. Work is split over the batch with rayon; each output
//! element is computed by one task in a fixed order, so the result does not
//! depend on the thread count.

use candle_core::{DType, Result, Tensor};
use rayon::prelude::*;

use crate::error::bail_shape;

/// `conv3d(x, w, bias, padding, stride, dilation = 1)` without autograd.
///
/// # Shapes
/// `x`: `(N, C_in, D, H, W)`, `w`: `(C_out, C_in, k, k, k)` (cubic kernel),
/// `bias`: `(C_out)`; output `(N, C_out, D_o, H_o, W_o)` with
/// `D_o = (D + 2·padding − k) / stride + 1`. f32 only.
pub fn conv3d_direct(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
) -> Result<Tensor> {
    const OP: &str = "conv3d_direct";
    let (Ok((n, c, d, h, wd)), Ok((co, ci, kd, kh, kw))) = (x.dims5(), w.dims5()) else {
        bail_shape!(
            OP,
            "expects input (N, C_in, D, H, W) and weight (C_out, C_in, k, k, k), got {:?} and {:?}",
            x.shape(),
            w.shape()
        );
    };
    if ci != c || kd != kh || kh != kw || stride == 0 {
        bail_shape!(
            OP,
            "input {:?} and weight {:?} (stride {stride}) need matching channels, a cubic kernel and a positive stride",
            x.shape(),
            w.shape()
        );
    }
    if x.dtype() != DType::F32 || w.dtype() != DType::F32 {
        bail_shape!(OP, "f32 only, got {:?} and {:?}", x.dtype(), w.dtype());
    }
    let k = kd;
    let dims = [d, h, wd];
    let mut out = [0usize; 3];
    for ax in 0..3 {
        if dims[ax] + 2 * padding < k {
            bail_shape!(
                OP,
                "input {:?} is smaller than the kernel {k} with padding {padding}",
                x.shape()
            );
        }
        out[ax] = (dims[ax] + 2 * padding - k) / stride + 1;
    }
    let [od, oh, ow] = out;
    let b: Vec<f32> = match bias {
        Some(b) => {
            if b.dims() != [co] {
                bail_shape!(
                    OP,
                    "bias {:?} does not match {co} output channels",
                    b.shape()
                );
            }
            b.to_vec1()?
        }
        None => vec![0.0; co],
    };
    let xs: Vec<f32> = x.flatten_all()?.to_vec1()?;
    let ws: Vec<f32> = w.flatten_all()?.to_vec1()?;
    // Phase-split padded rows: for padded row p (length wp), phase q holds
    // p[q], p[q + s], p[q + 2s], …, each phase `pl` long.
    let (dp, hp, wp) = (d + 2 * padding, h + 2 * padding, wd + 2 * padding);
    let pl = wp.div_ceil(stride);
    let in_vol = c * d * h * wd;
    let out_vol = co * od * oh * ow;
    let mut y = vec![0f32; n * out_vol];
    y.par_chunks_mut(out_vol)
        .zip(xs.par_chunks(in_vol))
        .for_each(|(yn, xn)| {
            let mut split = vec![0f32; c * dp * hp * stride * pl];
            for cc in 0..c {
                for z in 0..d {
                    for r in 0..h {
                        let src = &xn[((cc * d + z) * h + r) * wd..][..wd];
                        let row = (cc * dp + z + padding) * hp + r + padding;
                        let dst = &mut split[row * stride * pl..][..stride * pl];
                        for (j, &v) in src.iter().enumerate() {
                            let jp = j + padding;
                            dst[(jp % stride) * pl + jp / stride] = v;
                        }
                    }
                }
            }
            let mut acc = vec![0f32; ow];
            for o in 0..co {
                for z in 0..od {
                    for r in 0..oh {
                        acc.fill(b[o]);
                        for cc in 0..c {
                            for a in 0..k {
                                for e in 0..k {
                                    let row = (cc * dp + z * stride + a) * hp + r * stride + e;
                                    let prow = &split[row * stride * pl..][..stride * pl];
                                    let wrow = &ws[(((o * c + cc) * k + a) * k + e) * k..][..k];
                                    for (t, &wv) in wrow.iter().enumerate() {
                                        // Input column ow·s + t: phase t % s, offset t / s.
                                        let seg = &prow[(t % stride) * pl + t / stride..][..ow];
                                        for (av, &xv) in acc.iter_mut().zip(seg) {
                                            *av += wv * xv;
                                        }
                                    }
                                }
                            }
                        }
                        yn[((o * od + z) * oh + r) * ow..][..ow].copy_from_slice(&acc);
                    }
                }
            }
        });
    Tensor::from_vec(y, (n, co, od, oh, ow), x.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matches_the_im2col_conv3d() -> anyhow::Result<()> {
        let dev = Device::Cpu;
        for (n, c, co, s, k, p, size) in [
            (2, 1, 4, 2, 4, 1, 32),
            (3, 4, 8, 2, 4, 1, 16),
            (1, 8, 16, 2, 4, 1, 8),
            (2, 3, 2, 1, 3, 1, 7),
            (1, 2, 3, 3, 3, 0, 10),
        ] {
            let x = Tensor::randn(0f32, 1f32, (n, c, size, size + 1, size + 2), &dev)?;
            let w = Tensor::randn(0f32, 0.3f32, (co, c, k, k, k), &dev)?;
            let b = Tensor::randn(0f32, 1f32, co, &dev)?;
            let want = crate::conv3d(&x, &w, Some(&b), p, s, 1)?;
            let got = conv3d_direct(&x, &w, Some(&b), p, s)?;
            assert_eq!(got.dims(), want.dims());
            let err = (got - &want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            let scale = want.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(
                err <= 1e-5 * scale.max(1.0),
                "{n} {c} {co} {s} {k} {p}: {err}"
            );
        }
        let x = Tensor::zeros((1, 2, 4, 4, 4), DType::F32, &dev)?;
        let w = Tensor::zeros((3, 1, 3, 3, 3), DType::F32, &dev)?;
        assert!(conv3d_direct(&x, &w, None, 1, 1).is_err());
        Ok(())
    }

    #[test]
    fn does_not_depend_on_the_thread_count() -> anyhow::Result<()> {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1f32, (6, 1, 16, 16, 16), &dev)?;
        let w = Tensor::randn(0f32, 0.3f32, (4, 1, 4, 4, 4), &dev)?;
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
        let a: Vec<f32> = one
            .install(|| conv3d_direct(&x, &w, None, 1, 2))?
            .flatten_all()?
            .to_vec1()?;
        let b: Vec<f32> = conv3d_direct(&x, &w, None, 1, 2)?
            .flatten_all()?
            .to_vec1()?;
        assert_eq!(a, b);
        Ok(())
    }
}
