//! The inference-only kernels (`conv2d_eval`, `conv_transpose2d_eval`,
//! `conv_transpose3d_eval`) against the autodiff ops they replace at eval
//! time, over the head's parameter grid; thread-count independence; the
//! f64 fallback; shape errors.

use crate::common::{max_abs_diff, rand_t};
use anyhow::Result;
use candle_core::Module;
use candle_core::{DType, Device, Tensor};
use nn_ops::{
    conv2d_eval, conv2d_im2col, conv2d_image_eval, conv_transpose2d, conv_transpose2d_eval,
    conv_transpose3d, conv_transpose3d_eval, group_norm_eval,
};

fn f32_t(shape: &[usize], seed: u64) -> Result<Tensor> {
    Ok(rand_t(shape, seed, &Device::Cpu)?.to_dtype(DType::F32)?)
}

/// Relative max error of `got` against `want`.
fn rel_err(got: &Tensor, want: &Tensor) -> Result<f64> {
    let scale = want.abs()?.flatten_all()?.max(0)?.to_dtype(DType::F64)?;
    Ok(max_abs_diff(got, want)? / scale.to_scalar::<f64>()?.max(1.0))
}

#[test]
fn conv2d_eval_equals_conv2d_im2col() -> Result<()> {
    let mut seed = 900;
    // (kernel, stride, padding, dilation), the 3×3 and 1×1 of the heads first.
    for (k, s, p, d) in [
        (3, 1, 1, 1),
        (1, 1, 0, 1),
        (3, 2, 1, 1),
        (4, 2, 1, 1),
        (1, 2, 0, 1),
        (3, 1, 2, 2),
        (7, 2, 3, 1),
    ] {
        for n in [1, 3, 7] {
            let x = f32_t(&[n, 5, 13, 11], seed)?;
            let w = f32_t(&[6, 5, k, k], seed + 1)?;
            let b = f32_t(&[6], seed + 2)?;
            seed += 3;
            let want = conv2d_im2col(&x, &w, Some(&b), p, s, d)?;
            let got = conv2d_eval(&x, &w, Some(&b), p, s, d)?;
            assert_eq!(got.dims(), want.dims(), "k{k} s{s} p{p} d{d} n{n}");
            let err = rel_err(&got, &want)?;
            assert!(err < 1e-5, "k{k} s{s} p{p} d{d} n{n}: {err}");
            // Without bias, and on a non-contiguous input.
            let xt = x.transpose(2, 3)?;
            let want = conv2d_im2col(&xt.contiguous()?, &w, None, p, s, d)?;
            let got = conv2d_eval(&xt, &w, None, p, s, d)?;
            assert!(rel_err(&got, &want)? < 1e-5, "transposed input k{k}");
        }
    }
    Ok(())
}

/// The banded image kernel: one band, several bands with a short last
/// one, rows wider than a band, pointwise and strided kernels.
#[test]
fn conv2d_image_eval_equals_conv2d_im2col() -> Result<()> {
    let mut seed = 1200;
    for (k, s, p, d) in [
        (3, 1, 1, 1),
        (1, 1, 0, 1),
        (3, 2, 1, 1),
        (1, 2, 0, 1),
        (3, 1, 2, 2),
        (7, 2, 3, 1),
    ] {
        // (H, W): a single band, 60×80 (6 rows a band, 10 bands), a row
        // wider than a band, and an odd size.
        for (n, h, w) in [(1, 5, 7), (1, 60, 80), (2, 3, 700), (2, 41, 33)] {
            let x = f32_t(&[n, 5, h, w], seed)?;
            let wt = f32_t(&[6, 5, k, k], seed + 1)?;
            let b = f32_t(&[6], seed + 2)?;
            seed += 3;
            let want = conv2d_im2col(&x, &wt, Some(&b), p, s, d)?;
            let got = conv2d_image_eval(&x, &wt, Some(&b), p, s, d)?;
            assert_eq!(got.dims(), want.dims(), "k{k} s{s} p{p} d{d} {n}×{h}×{w}");
            let err = rel_err(&got, &want)?;
            assert!(err < 1e-5, "k{k} s{s} p{p} d{d} {n}×{h}×{w}: {err}");
            let got = conv2d_image_eval(&x.transpose(2, 3)?, &wt, None, p, s, d)?;
            let want = conv2d_im2col(&x.transpose(2, 3)?.contiguous()?, &wt, None, p, s, d)?;
            assert!(rel_err(&got, &want)? < 1e-5, "transposed input k{k}");
        }
    }
    // No input channels: the bias alone, not a panic.
    let x0 = Tensor::zeros((1, 0, 30, 40), DType::F32, &Device::Cpu)?;
    let w0 = Tensor::zeros((2, 0, 1, 1), DType::F32, &Device::Cpu)?;
    let b0 = Tensor::new(&[1.5f32, -2.0], &Device::Cpu)?;
    let got = conv2d_image_eval(&x0, &w0, Some(&b0), 0, 1, 1)?;
    assert_eq!(got.dims(), &[1, 2, 30, 40]);
    assert_eq!(
        max_abs_diff(&got, &conv2d_im2col(&x0, &w0, Some(&b0), 0, 1, 1)?)?,
        0.0
    );
    let e = conv2d_image_eval(
        &f32_t(&[1, 3, 4, 4], 1)?,
        &f32_t(&[2, 4, 3, 3], 2)?,
        None,
        1,
        1,
        1,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("conv2d_image_eval") && e.contains("[2, 4, 3, 3]"),
        "{e}"
    );
    Ok(())
}

/// The fused GroupNorm against candle-nn's, alone, with a residual, with
/// a ReLU; on f64 it takes the candle-op path.
#[test]
fn group_norm_eval_equals_candle_nn() -> Result<()> {
    let mut seed = 1300;
    for (shape, groups) in [
        (vec![1, 16, 60, 80], 8),
        (vec![2, 6, 5, 7], 3),
        (vec![3, 4, 9], 1),
        (vec![1, 8, 2, 3, 4], 4),
    ] {
        let c = shape[1];
        let x = ((f32_t(&shape, seed)? * 3.0)? + 1.5)?;
        let r = f32_t(&shape, seed + 1)?;
        let w = f32_t(&[c], seed + 2)?;
        let b = f32_t(&[c], seed + 3)?;
        seed += 4;
        let gn = candle_nn::GroupNorm::new(w.clone(), b.clone(), c, groups, 1e-5)?;
        let base = gn.forward(&x)?;
        for (res, relu) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut want = base.clone();
            if res {
                want = (want + &r)?;
            }
            if relu {
                want = want.relu()?;
            }
            let got = group_norm_eval(&x, groups, &w, &b, 1e-5, res.then_some(&r), relu)?;
            let err = rel_err(&got, &want)?;
            assert!(
                err < 1e-5,
                "{shape:?} g{groups} res {res} relu {relu}: {err}"
            );
            let x64 = x.to_dtype(DType::F64)?;
            let r64 = r.to_dtype(DType::F64)?;
            let (w64, b64) = (w.to_dtype(DType::F64)?, b.to_dtype(DType::F64)?);
            let got = group_norm_eval(&x64, groups, &w64, &b64, 1e-5, res.then_some(&r64), relu)?;
            assert_eq!(got.dtype(), DType::F64);
            assert!(
                rel_err(&got.to_dtype(DType::F32)?, &want)? < 1e-5,
                "f64 {shape:?}"
            );
        }
    }
    let x = f32_t(&[1, 6, 4, 4], 1)?;
    let w = f32_t(&[6], 2)?;
    for (groups, wt, res) in [
        (4, w.clone(), None),
        (3, f32_t(&[5], 3)?, None),
        (3, w.clone(), Some(f32_t(&[1, 6, 4, 3], 4)?)),
    ] {
        let e = group_norm_eval(&x, groups, &wt, &w, 1e-5, res.as_ref(), false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("group_norm_eval"), "{e}");
    }
    Ok(())
}

#[test]
fn conv_transpose_eval_equals_autodiff_ops() -> Result<()> {
    let mut seed = 950;
    // (kernel, stride, padding, output_padding, dilation): the voxel head's
    // 4/2/1, the mask head's 2/2/0, and others.
    for (k, s, p, op, d) in [
        (4, 2, 1, 0, 1),
        (2, 2, 0, 0, 1),
        (3, 2, 1, 1, 1),
        (1, 1, 0, 0, 1),
        (3, 1, 1, 0, 2),
        (3, 3, 0, 2, 1),
    ] {
        for n in [1, 4] {
            let x = f32_t(&[n, 3, 4, 5, 3], seed)?;
            let w = f32_t(&[3, 2, k, k, k], seed + 1)?;
            let b = f32_t(&[2], seed + 2)?;
            seed += 3;
            let want = conv_transpose3d(&x, &w, Some(&b), p, op, s, d)?;
            let got = conv_transpose3d_eval(&x, &w, Some(&b), p, op, s, d)?;
            assert_eq!(got.dims(), want.dims(), "3d k{k} s{s} p{p} op{op} d{d}");
            let err = rel_err(&got, &want)?;
            assert!(err < 1e-5, "3d k{k} s{s} p{p} op{op} d{d} n{n}: {err}");

            let x = f32_t(&[n, 3, 6, 5], seed)?;
            let w = f32_t(&[3, 4, k, k], seed + 1)?;
            let b = f32_t(&[4], seed + 2)?;
            seed += 3;
            let want = conv_transpose2d(&x, &w, Some(&b), p, op, s, d)?;
            let got = conv_transpose2d_eval(&x, &w, Some(&b), p, op, s, d)?;
            assert_eq!(got.dims(), want.dims(), "2d k{k} s{s} p{p} op{op} d{d}");
            let err = rel_err(&got, &want)?;
            assert!(err < 1e-5, "2d k{k} s{s} p{p} op{op} d{d} n{n}: {err}");
        }
    }
    Ok(())
}

/// The voxel head's chain at its real sizes (49 → 32 → 16 → 1 channels,
/// 4³ → 32³), batched, against the autodiff op.
#[test]
fn voxel_decoder_sizes() -> Result<()> {
    let mut x = f32_t(&[5, 49, 4, 4, 4], 1)?;
    let mut y = x.clone();
    for (i, (ci, co)) in [(49, 32), (32, 16), (16, 1)].into_iter().enumerate() {
        let w = (f32_t(&[ci, co, 4, 4, 4], 10 + i as u64)? * 0.2)?;
        let b = f32_t(&[co], 20 + i as u64)?;
        x = conv_transpose3d(&x, &w, Some(&b), 1, 0, 2, 1)?;
        y = conv_transpose3d_eval(&y, &w, Some(&b), 1, 0, 2, 1)?;
        assert!(rel_err(&y, &x)? < 1e-5, "layer {i}");
    }
    assert_eq!(y.dims(), &[5, 1, 32, 32, 32]);
    Ok(())
}

#[test]
fn eval_kernels_do_not_depend_on_the_thread_count() -> Result<()> {
    let x2 = f32_t(&[7, 8, 14, 14], 3)?;
    let w2 = f32_t(&[8, 8, 3, 3], 4)?;
    let x3 = f32_t(&[5, 6, 4, 4, 4], 5)?;
    let w3 = f32_t(&[6, 4, 4, 4, 4], 6)?;
    let xi = f32_t(&[1, 16, 60, 80], 7)?;
    let wi = f32_t(&[16, 16, 3, 3], 8)?;
    let gw = f32_t(&[16], 9)?;
    type Out = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);
    let run = || -> Result<Out> {
        let a = conv2d_eval(&x2, &w2, None, 1, 1, 1)?;
        let b = conv_transpose3d_eval(&x3, &w3, None, 1, 0, 2, 1)?;
        let c = conv2d_image_eval(&xi, &wi, Some(&gw), 1, 1, 1)?;
        let d = group_norm_eval(&c, 8, &gw, &gw, 1e-5, Some(&xi), true)?;
        let v = |t: Tensor| -> Result<Vec<f32>> { Ok(t.flatten_all()?.to_vec1()?) };
        Ok((v(a)?, v(b)?, v(c)?, v(d)?))
    };
    let many = rayon::ThreadPoolBuilder::new().num_threads(3).build()?;
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    assert_eq!(many.install(run)?, one.install(run)?);
    Ok(())
}

#[test]
fn eval_records_no_gradient_and_falls_back_on_f64() -> Result<()> {
    let dev = Device::Cpu;
    let x = candle_core::Var::from_tensor(&f32_t(&[2, 3, 6, 6], 7)?)?;
    let w = f32_t(&[4, 3, 3, 3], 8)?;
    let y = conv2d_eval(x.as_tensor(), &w, None, 1, 1, 1)?;
    let grads = y.sum_all()?.backward()?;
    assert!(
        grads.get(x.as_tensor()).is_none(),
        "eval output tracks a gradient"
    );
    // f64 goes to the autodiff op, detached.
    let x = rand_t(&[2, 3, 6, 6], 9, &dev)?;
    let w = rand_t(&[4, 3, 3, 3], 10, &dev)?;
    let got = conv2d_eval(&x, &w, None, 1, 1, 1)?;
    assert_eq!(got.dtype(), DType::F64);
    assert!(max_abs_diff(&got, &conv2d_im2col(&x, &w, None, 1, 1, 1)?)? == 0.0);
    Ok(())
}

#[test]
fn eval_shape_errors_name_the_op() -> Result<()> {
    let x = Tensor::zeros((1, 3, 4, 4, 4), DType::F32, &Device::Cpu)?;
    let w = Tensor::zeros((3, 2, 3, 3, 3), DType::F32, &Device::Cpu)?;
    let b = Tensor::zeros(5, DType::F32, &Device::Cpu)?;
    let e = conv_transpose3d_eval(&x, &w, Some(&b), 0, 0, 1, 1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("conv_transpose3d_eval") && e.contains("bias"),
        "{e}"
    );
    let e = conv_transpose3d_eval(&x, &w, None, 0, 2, 2, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("output_padding"), "{e}");
    let x2 = Tensor::zeros((1, 3, 4, 4), DType::F32, &Device::Cpu)?;
    let w2 = Tensor::zeros((2, 4, 3, 3), DType::F32, &Device::Cpu)?;
    let e = conv2d_eval(&x2, &w2, None, 0, 1, 1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("conv2d_eval") && e.contains("[2, 4, 3, 3]"),
        "{e}"
    );
    let e = conv_transpose2d_eval(&x2, &w2, None, 0, 0, 1, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("conv_transpose2d_eval"), "{e}");
    Ok(())
}
