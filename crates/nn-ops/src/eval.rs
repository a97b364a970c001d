//! Inference-only CPU kernels for batches of small inputs (the per-RoI
//! heads): 2D convolution, 2D and 3D transposed convolution.
//!
//! The autodiff versions ([`conv2d`](crate::conv2d),
//! [`conv_transpose3d`](crate::conv_transpose3d), …) build the columns of
//! the whole batch and call one candle matmul per sample, each split over
//! the threads. On a batch of RoIs every such gemm is small (14×14 or 8³
//! positions), so the threads synchronise more than they compute, and the
//! batch's columns (tens of MB for the voxel head) go through memory
//! twice. Here each rayon task takes whole samples: it builds one sample's
//! columns in a buffer it reuses (a few hundred kB, cache-resident), runs a
//! single-threaded gemm (the `gemm` crate, AVX-512 where the CPU has it)
//! and scatters or copies the result into the output.
//!
//! Same functions as the autodiff versions (to float rounding: the sums
//! are taken in another order), but **no gradient** is recorded: the output
//! is a fresh tensor. Each output element is computed by one task in a fixed
//! order, so the result does not depend on the thread count. Inputs that
//! are not f32 on the CPU go to the autodiff version, detached.

use candle_core::{CpuStorage, DType, Result, Storage, Tensor};
use rayon::prelude::*;

use crate::col::{col2vol_slab, contiguous_slice, im2col_band_row, vol2col_row, ColGeom};
use crate::conv::{
    conv2d_geom, conv2d_im2col, conv_transpose2d, conv_transpose3d, transposed2d_geom,
    transposed3d_geom,
};
use crate::error::bail_shape;

/// `c (m×n, row-major) = a · b` on the calling thread, where `a` is `m×k`
/// with row stride `a_rs` and column stride `a_cs`, and `b` is `k×n`
/// row-major.
#[allow(clippy::too_many_arguments)]
fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_rs: usize,
    a_cs: usize,
    b: &[f32],
    c: &mut [f32],
) {
    sgemm_strided(m, n, k, a, a_rs, a_cs, b, n, c);
}

/// [`sgemm`] with `b`'s rows `b_rs ≥ n` apart.
#[allow(clippy::too_many_arguments)]
fn sgemm_strided(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_rs: usize,
    a_cs: usize,
    b: &[f32],
    b_rs: usize,
    c: &mut [f32],
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c[..m * n].fill(0.0);
        return;
    }
    // The bounds that the raw call below relies on.
    assert!(c.len() >= m * n, "sgemm: c holds {} < {m}×{n}", c.len());
    assert!(
        b_rs >= n && b.len() >= (k - 1) * b_rs + n,
        "sgemm: b holds {} values, too few for {k}×{n} with row stride {b_rs}",
        b.len()
    );
    assert!(
        (m - 1) * a_rs + (k - 1) * a_cs < a.len(),
        "sgemm: a holds {} values, too few for {m}×{k} with strides {a_rs}, {a_cs}",
        a.len()
    );
    let isize_of = |v: usize| isize::try_from(v).expect("stride fits isize");
    #[allow(unsafe_code)]
    // SAFETY: every element gemm reads is a[i·a_rs + j·a_cs] (i < m, j < k),
    // b[j·b_rs + l] (l < n) or writes c[i·n + l]; the asserts above keep all of
    // them inside the slices, and `c` is borrowed mutably, so it aliases
    // neither input. With `read_dst = false` the prior contents of `c` are
    // not read.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            isize_of(n),
            false,
            a.as_ptr(),
            isize_of(a_cs),
            isize_of(a_rs),
            b.as_ptr(),
            1,
            isize_of(b_rs),
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// The f32 CPU data of `x` and `w` (made contiguous), handed to `f`.
fn with_f32_pair<R>(
    op: &'static str,
    x: &Tensor,
    w: &Tensor,
    f: impl FnOnce(&[f32], &[f32]) -> R,
) -> Result<R> {
    with_f32(op, x, |xv| with_f32(op, w, |wv| f(xv, wv)))?
}

/// The f32 CPU data of `t` (made contiguous), handed to `f`.
pub(crate) fn with_f32<R>(op: &'static str, t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (ts, tl) = t.storage_and_layout();
    match &*ts {
        Storage::Cpu(CpuStorage::F32(v)) => Ok(f(contiguous_slice(op, v, tl)?)),
        _ => bail_shape!(op, "expects f32 CPU tensors"),
    }
}

/// Whether `t` is f32 on the CPU, which the CPU kernels read directly.
pub(crate) fn is_cpu_f32(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

/// Whether every operand is f32 on the CPU.
pub(crate) fn cpu_f32(x: &Tensor, w: &Tensor, bias: Option<&Tensor>) -> bool {
    [Some(x), Some(w), bias]
        .into_iter()
        .flatten()
        .all(is_cpu_f32)
}

/// The bias values, checked against `c` output channels (zeros if none).
fn bias_values(op: &'static str, bias: Option<&Tensor>, c: usize) -> Result<Vec<f32>> {
    match bias {
        None => Ok(vec![0.0; c]),
        Some(b) if b.dims() == [c] => b.to_vec1(),
        Some(b) => bail_shape!(
            op,
            "bias shape {:?} does not match the {c} output channels",
            b.shape()
        ),
    }
}

/// Adds `bias[ch]` to each of the `bias.len()` channel blocks of `y`.
fn add_bias(y: &mut [f32], bias: &[f32]) {
    let per = y.len() / bias.len().max(1);
    for (block, &b) in y.chunks_mut(per.max(1)).zip(bias) {
        if b != 0.0 {
            block.iter_mut().for_each(|v| *v += b);
        }
    }
}

/// Convolution of `n` samples `x` `(n, g.c, inp)` by `w` `(co, g.c·K)`.
fn conv_cpu(x: &[f32], n: usize, w: &[f32], co: usize, bias: &[f32], g: &ColGeom) -> Vec<f32> {
    let (kv, l, iv) = (g.kvol(), g.lvol(), g.ivol());
    let ck = g.c * kv;
    let pointwise = g.is_pointwise();
    let mut y = vec![0f32; n * co * l];
    if y.is_empty() {
        return y;
    }
    y.par_chunks_mut(co * l)
        .zip(x.par_chunks(g.c * iv))
        .for_each_init(Vec::new, |cols: &mut Vec<f32>, (yn, xn)| {
            if pointwise {
                sgemm(co, l, ck, w, ck, 1, xn, yn);
            } else {
                cols.clear();
                cols.resize(ck * l, 0.0);
                for (r, row) in cols.chunks_mut(l).enumerate() {
                    vol2col_row(row, &xn[(r / kv) * iv..][..iv], r % kv, g);
                }
                sgemm(co, l, ck, w, ck, 1, cols, yn);
            }
            add_bias(yn, bias);
        });
    y
}

/// Output positions per task of [`conv2d_image_eval`]: whole output rows,
/// about this many positions. It depends on the shape alone, so the
/// result does not depend on the thread count.
const BAND_POSITIONS: usize = 480;

/// Convolution of `n` samples by bands of output rows, one band per task.
fn conv_bands_cpu(
    x: &[f32],
    n: usize,
    w: &[f32],
    co: usize,
    bias: &[f32],
    g: &ColGeom,
) -> Vec<f32> {
    let [_, oh, ow] = g.out;
    let (kv, l, iv) = (g.kvol(), g.lvol(), g.ivol());
    let ck = g.c * kv;
    let pointwise = g.is_pointwise();
    let rows = (BAND_POSITIONS / ow.max(1)).clamp(1, oh.max(1));
    let bands = oh.div_ceil(rows);
    let band_len = co * rows * ow;
    if n * co * l == 0 {
        return vec![0f32; n * co * l];
    }
    if ck == 0 {
        // No input channels: every output is its channel's bias.
        let mut y = vec![0f32; n * co * l];
        for (i, block) in y.chunks_mut(l).enumerate() {
            block.fill(bias[i % co]);
        }
        return y;
    }
    // Each band's output channels, `(co, rows·W_o)`, band after band.
    let mut tmp = vec![0f32; n * bands * band_len];
    tmp.par_chunks_mut(band_len).enumerate().for_each_init(
        Vec::new,
        |cols: &mut Vec<f32>, (bi, out)| {
            let (s, band) = (bi / bands, bi % bands);
            let (r0, r1) = (band * rows, ((band + 1) * rows).min(oh));
            let bl = (r1 - r0) * ow;
            let xn = &x[s * g.c * iv..][..g.c * iv];
            if pointwise {
                sgemm_strided(co, bl, ck, w, ck, 1, &xn[r0 * ow..], l, out);
            } else {
                cols.clear();
                cols.resize(ck * bl, 0.0);
                for (r, row) in cols.chunks_mut(bl).enumerate() {
                    im2col_band_row(row, &xn[(r / kv) * iv..][..iv], r % kv, g, (r0, r1));
                }
                sgemm(co, bl, ck, w, ck, 1, cols, out);
            }
        },
    );
    let mut y = vec![0f32; n * co * l];
    y.par_chunks_mut(l).enumerate().for_each(|(sc, yrow)| {
        let (s, c) = (sc / co, sc % co);
        for band in 0..bands {
            let (r0, r1) = (band * rows, ((band + 1) * rows).min(oh));
            let bl = (r1 - r0) * ow;
            let src = &tmp[(s * bands + band) * band_len + c * bl..][..bl];
            let b = bias[c];
            for (d, v) in yrow[r0 * ow..r1 * ow].iter_mut().zip(src) {
                *d = *v + b;
            }
        }
    });
    y
}

/// Transposed convolution of `n` samples `x` `(n, ci, L)` by `w`
/// `(ci, g.c·K)` into `(n, g.c, inp)`.
fn conv_transpose_cpu(
    x: &[f32],
    n: usize,
    ci: usize,
    w: &[f32],
    bias: &[f32],
    g: &ColGeom,
) -> Vec<f32> {
    let (kv, l, iv) = (g.kvol(), g.lvol(), g.ivol());
    let cok = g.c * kv;
    let slab = g.inp[1] * g.inp[2];
    let mut y = vec![0f32; n * g.c * iv];
    if y.is_empty() || slab == 0 {
        return y;
    }
    y.par_chunks_mut(g.c * iv)
        .zip(x.par_chunks(ci * l))
        .for_each_init(Vec::new, |cols: &mut Vec<f32>, (yn, xn)| {
            cols.resize(kv * l, 0.0);
            // One output channel at a time, so that its columns stay in
            // cache: cols (K, L) = W2ᵀ[ch·K .., :] · x_n, W2 = w read as
            // (ci, C_out·K).
            for (ch, out) in yn.chunks_mut(g.inp[0] * slab).enumerate() {
                sgemm(kv, l, ci, &w[ch * kv..], 1, cok, xn, cols);
                for (id, out) in out.chunks_mut(slab).enumerate() {
                    col2vol_slab(out, cols, id, g);
                }
            }
            add_bias(yn, bias);
        });
    y
}

/// [`conv2d_im2col`] without autograd, one sample per task.
///
/// # Shapes
/// `x`: `(N, C_in, H, W)`, `w`: `(C_out, C_in, kH, kW)`, `bias`: `(C_out)`;
/// output `(N, C_out, H_o, W_o)`.
pub fn conv2d_eval(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    conv2d_eval_with(
        "conv2d_eval",
        conv_cpu,
        x,
        w,
        bias,
        [padding, stride, dilation],
    )
}

/// The signature of the CPU kernels behind the 2D eval convolutions:
/// `(x, n, w, C_out, bias, geometry) → y`.
type Conv2dKernel = fn(&[f32], usize, &[f32], usize, &[f32], &ColGeom) -> Vec<f32>;

/// A 2D eval convolution through `kernel`, or the autodiff op (detached)
/// when an operand is not f32 on the CPU.
fn conv2d_eval_with(
    op: &'static str,
    kernel: Conv2dKernel,
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    [padding, stride, dilation]: [usize; 3],
) -> Result<Tensor> {
    let (n, co, g) = conv2d_geom(op, x, w, padding, stride, dilation)?;
    if !cpu_f32(x, w, bias) {
        return Ok(conv2d_im2col(x, w, bias, padding, stride, dilation)?.detach());
    }
    let b = bias_values(op, bias, co)?;
    let y = with_f32_pair(op, x, w, |xv, wv| kernel(xv, n, wv, co, &b, &g))?;
    let [_, oh, ow] = g.out;
    Tensor::from_vec(y, (n, co, oh, ow), x.device())
}

/// [`conv2d_im2col`] without autograd, for whole images: each sample's
/// output rows are split into bands of about 480 positions, one band per
/// rayon task (columns built in a buffer the task reuses, a
/// single-threaded gemm), so one large image uses every thread and no
/// image-sized column buffer is allocated. [`conv2d_eval`] (one sample
/// per task) suits batches of small inputs instead.
///
/// The bands depend on the shape alone and each output element is summed
/// by one gemm call, so the result does not depend on the thread count.
/// Inputs that are not f32 on the CPU go to [`conv2d_im2col`], detached.
///
/// # Shapes
/// `x`: `(N, C_in, H, W)`, `w`: `(C_out, C_in, kH, kW)`, `bias`: `(C_out)`;
/// output `(N, C_out, H_o, W_o)`.
pub fn conv2d_image_eval(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    conv2d_eval_with(
        "conv2d_image_eval",
        conv_bands_cpu,
        x,
        w,
        bias,
        [padding, stride, dilation],
    )
}

/// [`conv_transpose2d`] without autograd, one sample per task.
///
/// # Shapes
/// `x`: `(N, C_in, H, W)`, `w`: `(C_in, C_out, kH, kW)`, `bias`: `(C_out)`;
/// output as [`conv_transpose2d`].
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2d_eval(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    output_padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    const OP: &str = "conv_transpose2d_eval";
    let (n, ci, g) = transposed2d_geom(OP, x, w, padding, output_padding, stride, dilation)?;
    match transposed_values(OP, x, w, bias, n, ci, &g)? {
        Some(y) => {
            let [_, h, wd] = g.inp;
            Tensor::from_vec(y, (n, g.c, h, wd), x.device())
        }
        None => {
            Ok(conv_transpose2d(x, w, bias, padding, output_padding, stride, dilation)?.detach())
        }
    }
}

/// [`conv_transpose3d`] without autograd, one sample per task.
///
/// # Shapes
/// `x`: `(N, C_in, D, H, W)`, `w`: `(C_in, C_out, kD, kH, kW)`, `bias`:
/// `(C_out)`; output as [`conv_transpose3d`].
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose3d_eval(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    output_padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    const OP: &str = "conv_transpose3d_eval";
    let (n, ci, g) = transposed3d_geom(OP, x, w, padding, output_padding, stride, dilation)?;
    match transposed_values(OP, x, w, bias, n, ci, &g)? {
        Some(y) => {
            let [d, h, wd] = g.inp;
            Tensor::from_vec(y, (n, g.c, d, h, wd), x.device())
        }
        None => {
            Ok(conv_transpose3d(x, w, bias, padding, output_padding, stride, dilation)?.detach())
        }
    }
}

/// The output values of a transposed eval kernel, or `None` when an operand
/// is not f32 on the CPU (the caller then falls back to the autodiff op).
fn transposed_values(
    op: &'static str,
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    n: usize,
    ci: usize,
    g: &ColGeom,
) -> Result<Option<Vec<f32>>> {
    if !cpu_f32(x, w, bias) {
        return Ok(None);
    }
    let b = bias_values(op, bias, g.c)?;
    with_f32_pair(op, x, w, |xv, wv| conv_transpose_cpu(xv, n, ci, wv, &b, g)).map(Some)
}
