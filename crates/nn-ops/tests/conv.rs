//! conv3d, conv_transpose3d, conv2d and conv_transpose2d against naive loops, autodiff against
//! finite differences, adjointness, modules and error messages.

use crate::common::{grad_check, max_abs_diff, project, rand_t};
use anyhow::Result;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use nn_ops::{
    conv2d, conv2d_im2col, conv3d, conv_transpose2d, conv_transpose3d, Conv2dAlgo, Conv3d,
    ConvConfig, ConvTranspose2d, ConvTranspose3d,
};

/// Naive f64 conv3d (cross-correlation).
fn conv3d_ref(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: usize,
    s: usize,
    dil: usize,
) -> Result<Tensor> {
    let (n, c, d, h, wd) = x.dims5()?;
    let (co, _, kd, kh, kw) = w.dims5()?;
    let xv = x.flatten_all()?.to_vec1::<f64>()?;
    let wv = w.flatten_all()?.to_vec1::<f64>()?;
    let bv = match b {
        Some(b) => b.to_vec1::<f64>()?,
        None => vec![0.0; co],
    };
    let o = |i: usize, k: usize| (i + 2 * p - dil * (k - 1) - 1) / s + 1;
    let (od, oh, ow) = (o(d, kd), o(h, kh), o(wd, kw));
    let mut y = vec![0.0; n * co * od * oh * ow];
    for ni in 0..n {
        for oc in 0..co {
            for z in 0..od {
                for yy in 0..oh {
                    for xx in 0..ow {
                        let mut acc = bv[oc];
                        for ic in 0..c {
                            for a in 0..kd {
                                for bb in 0..kh {
                                    for e in 0..kw {
                                        let iz = (z * s + a * dil) as isize - p as isize;
                                        let iy = (yy * s + bb * dil) as isize - p as isize;
                                        let ix = (xx * s + e * dil) as isize - p as isize;
                                        if iz < 0
                                            || iy < 0
                                            || ix < 0
                                            || iz >= d as isize
                                            || iy >= h as isize
                                            || ix >= wd as isize
                                        {
                                            continue;
                                        }
                                        let (iz, iy, ix) = (iz as usize, iy as usize, ix as usize);
                                        acc += xv[(((ni * c + ic) * d + iz) * h + iy) * wd + ix]
                                            * wv[(((oc * c + ic) * kd + a) * kh + bb) * kw + e];
                                    }
                                }
                            }
                        }
                        y[(((ni * co + oc) * od + z) * oh + yy) * ow + xx] = acc;
                    }
                }
            }
        }
    }
    Ok(Tensor::from_vec(y, (n, co, od, oh, ow), x.device())?)
}

/// Naive f64 transposed conv3d (scatter form), weight (C_in, C_out, k, k, k).
#[allow(clippy::too_many_arguments)]
fn conv_transpose3d_ref(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: usize,
    op: usize,
    s: usize,
    dil: usize,
) -> Result<Tensor> {
    let (n, c, d, h, wd) = x.dims5()?;
    let (_, co, kd, kh, kw) = w.dims5()?;
    let xv = x.flatten_all()?.to_vec1::<f64>()?;
    let wv = w.flatten_all()?.to_vec1::<f64>()?;
    let o = |i: usize, k: usize| (i - 1) * s + dil * (k - 1) + op + 1 - 2 * p;
    let (od, oh, ow) = (o(d, kd), o(h, kh), o(wd, kw));
    let mut y = vec![0.0; n * co * od * oh * ow];
    for ni in 0..n {
        for ic in 0..c {
            for z in 0..d {
                for yy in 0..h {
                    for xx in 0..wd {
                        let v = xv[(((ni * c + ic) * d + z) * h + yy) * wd + xx];
                        for oc in 0..co {
                            for a in 0..kd {
                                for bb in 0..kh {
                                    for e in 0..kw {
                                        let tz = (z * s + a * dil) as isize - p as isize;
                                        let ty = (yy * s + bb * dil) as isize - p as isize;
                                        let tx = (xx * s + e * dil) as isize - p as isize;
                                        if tz < 0
                                            || ty < 0
                                            || tx < 0
                                            || tz >= od as isize
                                            || ty >= oh as isize
                                            || tx >= ow as isize
                                        {
                                            continue;
                                        }
                                        let (tz, ty, tx) = (tz as usize, ty as usize, tx as usize);
                                        y[(((ni * co + oc) * od + tz) * oh + ty) * ow + tx] +=
                                            v * wv[(((ic * co + oc) * kd + a) * kh + bb) * kw + e];
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    let y = Tensor::from_vec(y, (n, co, od, oh, ow), x.device())?;
    Ok(match b {
        Some(b) => y.broadcast_add(&b.reshape((1, co, 1, 1, 1))?)?,
        None => y,
    })
}

/// The parameter grid the heads use: kernel 1, 3, 4 × stride 1, 2 × padding 0, 1.
fn grid() -> Vec<(usize, usize, usize)> {
    let mut v = Vec::new();
    for k in [1, 3, 4] {
        for s in [1, 2] {
            for p in [0, 1] {
                v.push((k, s, p));
            }
        }
    }
    v
}

fn conv3d_forward_body(dev: &Device) -> Result<()> {
    let mut seed = 1;
    for (k, s, p) in grid() {
        for dil in [1, 2] {
            let x = rand_t(&[2, 3, 6, 7, 5], seed, dev)?;
            let w = rand_t(&[4, 3, k, k, k], seed + 1, dev)?;
            let b = rand_t(&[4], seed + 2, dev)?;
            seed += 3;
            if dil * (k - 1) + 1 > 5 + 2 * p {
                continue;
            }
            let got = conv3d(&x, &w, Some(&b), p, s, dil)?;
            let want = conv3d_ref(&x, &w, Some(&b), p, s, dil)?;
            let err = max_abs_diff(&got, &want)?;
            assert!(err < 1e-5, "k{k} s{s} p{p} d{dil}: {err}");
            // f32 agrees with the f64 reference too.
            let got32 = conv3d(
                &x.to_dtype(DType::F32)?,
                &w.to_dtype(DType::F32)?,
                Some(&b.to_dtype(DType::F32)?),
                p,
                s,
                dil,
            )?;
            let err = max_abs_diff(&got32, &want)?;
            assert!(err < 1e-4, "f32 k{k} s{s} p{p} d{dil}: {err}");
        }
    }
    Ok(())
}

#[test]
fn conv3d_matches_naive_loop() -> Result<()> {
    conv3d_forward_body(&Device::Cpu)
}

#[test]
fn conv3d_grad_check() -> Result<()> {
    let dev = Device::Cpu;
    let mut seed = 100;
    for (k, s, p) in grid() {
        let x = rand_t(&[2, 2, 5, 4, 5], seed, &dev)?;
        let w = rand_t(&[3, 2, k, k, k], seed + 1, &dev)?;
        let b = rand_t(&[3], seed + 2, &dev)?;
        seed += 3;
        grad_check(
            &[x, w, b],
            &|t| project(&conv3d(&t[0], &t[1], Some(&t[2]), p, s, 1)?, 7),
            200,
        )
        .map_err(|e| e.context(format!("conv3d k{k} s{s} p{p}")))?;
    }
    Ok(())
}

#[test]
fn conv_transpose3d_matches_naive_loop_and_grad_check() -> Result<()> {
    let dev = Device::Cpu;
    let mut seed = 200;
    for (k, s, p) in grid() {
        for op in 0..s {
            let x = rand_t(&[2, 3, 3, 4, 2], seed, &dev)?;
            let w = rand_t(&[3, 2, k, k, k], seed + 1, &dev)?;
            let b = rand_t(&[2], seed + 2, &dev)?;
            seed += 3;
            if s + k + op <= 2 * p {
                continue;
            }
            let got = conv_transpose3d(&x, &w, Some(&b), p, op, s, 1)?;
            let want = conv_transpose3d_ref(&x, &w, Some(&b), p, op, s, 1)?;
            let err = max_abs_diff(&got, &want)?;
            assert!(err < 1e-5, "k{k} s{s} p{p} op{op}: {err}");
            grad_check(
                &[x, w, b],
                &|t| {
                    project(
                        &conv_transpose3d(&t[0], &t[1], Some(&t[2]), p, op, s, 1)?,
                        8,
                    )
                },
                150,
            )
            .map_err(|e| e.context(format!("conv_transpose3d k{k} s{s} p{p} op{op}")))?;
        }
    }
    Ok(())
}

#[test]
fn conv_transpose3d_is_adjoint_of_conv3d() -> Result<()> {
    let dev = Device::Cpu;
    // The decoder's layer shape: k4 s2 p1 doubles each side.
    for (k, s, p, dil) in [(4, 2, 1, 1), (3, 2, 1, 1), (3, 1, 1, 2), (1, 1, 0, 1)] {
        let x = rand_t(&[2, 3, 4, 4, 4], 1, &dev)?;
        let w = rand_t(&[3, 5, k, k, k], 2, &dev)?;
        let y = conv_transpose3d(&x, &w, None, p, 0, s, dil)?;
        let v = rand_t(y.dims(), 3, &dev)?;
        let cv = conv3d(&v, &w, None, p, s, dil)?;
        assert_eq!(cv.dims(), x.dims());
        let lhs = cv.mul(&x)?.sum_all()?.to_scalar::<f64>()?;
        let rhs = v.mul(&y)?.sum_all()?.to_scalar::<f64>()?;
        assert!(
            (lhs - rhs).abs() < 1e-9 * (1.0 + lhs.abs()),
            "{lhs} vs {rhs}"
        );
    }
    Ok(())
}

#[test]
fn decoder_4_to_32_and_encoder_32_to_4() -> Result<()> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let cfg = ConvConfig {
        stride: 2,
        padding: 1,
        ..Default::default()
    };
    let mut x = Tensor::zeros((2, 8, 4, 4, 4), DType::F32, &dev)?;
    for (i, (ci, co)) in [(8, 4), (4, 2), (2, 1)].into_iter().enumerate() {
        x = ConvTranspose3d::new(ci, co, 4, cfg, vb.pp(format!("dec{i}")))?.forward(&x)?;
    }
    assert_eq!(x.dims(), &[2, 1, 32, 32, 32]);
    for (i, (ci, co)) in [(1, 4), (4, 8), (8, 8)].into_iter().enumerate() {
        x = Conv3d::new(ci, co, 4, cfg, vb.pp(format!("enc{i}")))?.forward(&x)?;
    }
    assert_eq!(x.dims(), &[2, 8, 4, 4, 4]);
    let names: Vec<String> = varmap.data().lock().unwrap().keys().cloned().collect();
    assert!(names.contains(&"enc0.weight".to_string()), "{names:?}");
    assert!(names.contains(&"dec2.bias".to_string()), "{names:?}");
    Ok(())
}

#[test]
fn conv2d_im2col_agrees_with_candle() -> Result<()> {
    let dev = Device::Cpu;
    let mut seed = 300;
    for (k, s, p) in grid().into_iter().chain([(7, 2, 3)]) {
        for dil in [1, 2] {
            let x = rand_t(&[2, 3, 13, 11], seed, &dev)?.to_dtype(DType::F32)?;
            let w = rand_t(&[5, 3, k, k], seed + 1, &dev)?.to_dtype(DType::F32)?;
            seed += 2;
            let want = x.conv2d(&w, p, s, dil, 1)?;
            let got = conv2d_im2col(&x, &w, None, p, s, dil)?;
            let err = max_abs_diff(&got, &want)?;
            assert!(err < 1e-5, "k{k} s{s} p{p} d{dil}: {err}");
            let got = conv2d(&x, &w, None, p, s, dil, Conv2dAlgo::Auto)?;
            assert!(max_abs_diff(&got, &want)? < 1e-5);
        }
    }
    Ok(())
}

#[test]
fn conv2d_im2col_grad_check() -> Result<()> {
    let dev = Device::Cpu;
    let mut seed = 400;
    for (k, s, p) in grid() {
        let x = rand_t(&[2, 2, 6, 7], seed, &dev)?;
        let w = rand_t(&[3, 2, k, k], seed + 1, &dev)?;
        let b = rand_t(&[3], seed + 2, &dev)?;
        seed += 3;
        grad_check(
            &[x, w, b],
            &|t| project(&conv2d_im2col(&t[0], &t[1], Some(&t[2]), p, s, 1)?, 9),
            200,
        )
        .map_err(|e| e.context(format!("conv2d k{k} s{s} p{p}")))?;
    }
    Ok(())
}

/// (kernel, stride, padding, output_padding, dilation): the gemm path
/// (kernel = stride) and the candle fallback.
const TRANSPOSED_2D: [(usize, usize, usize, usize, usize); 6] = [
    (2, 2, 0, 0, 1),
    (3, 3, 0, 0, 1),
    (1, 1, 0, 0, 1),
    (4, 2, 1, 0, 1),
    (3, 2, 1, 1, 1),
    (2, 2, 0, 0, 2),
];

#[test]
fn conv_transpose2d_agrees_with_candle() -> Result<()> {
    let dev = Device::Cpu;
    let mut seed = 500;
    for (k, s, p, op, d) in TRANSPOSED_2D {
        let x = rand_t(&[2, 3, 5, 6], seed, &dev)?.to_dtype(DType::F32)?;
        let w = rand_t(&[3, 4, k, k], seed + 1, &dev)?.to_dtype(DType::F32)?;
        let b = rand_t(&[4], seed + 2, &dev)?.to_dtype(DType::F32)?;
        seed += 3;
        let want = x
            .conv_transpose2d(&w, p, op, s, d)?
            .broadcast_add(&b.reshape((1, 4, 1, 1))?)?;
        let got = conv_transpose2d(&x, &w, Some(&b), p, op, s, d)?;
        assert_eq!(got.dims(), want.dims(), "k{k} s{s} p{p} op{op} d{d}");
        let err = max_abs_diff(&got, &want)?;
        assert!(err < 1e-5, "k{k} s{s} p{p} op{op} d{d}: {err}");
    }
    Ok(())
}

#[test]
fn conv_transpose2d_grad_check() -> Result<()> {
    let dev = Device::Cpu;
    let mut seed = 600;
    for (k, s, p, op, d) in TRANSPOSED_2D.into_iter().take(3) {
        let x = rand_t(&[2, 2, 4, 3], seed, &dev)?;
        let w = rand_t(&[2, 3, k, k], seed + 1, &dev)?;
        let b = rand_t(&[3], seed + 2, &dev)?;
        seed += 3;
        grad_check(
            &[x, w, b],
            &|t| {
                project(
                    &conv_transpose2d(&t[0], &t[1], Some(&t[2]), p, op, s, d)?,
                    11,
                )
            },
            200,
        )
        .map_err(|e| e.context(format!("conv_transpose2d k{k} s{s}")))?;
    }
    Ok(())
}

#[test]
fn conv_transpose2d_module_keys_and_shape() -> Result<()> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let cfg = ConvConfig {
        stride: 2,
        ..Default::default()
    };
    let up = ConvTranspose2d::new(8, 4, 2, cfg, vb.pp("up"))?;
    assert_eq!(up.weight().dims(), &[8, 4, 2, 2]);
    assert_eq!(up.bias().map(|b| b.dims().to_vec()), Some(vec![4]));
    let y = up.forward(&Tensor::zeros((3, 8, 14, 14), DType::F32, &dev)?)?;
    assert_eq!(y.dims(), &[3, 4, 28, 28]);
    let mut names: Vec<String> = varmap.data().lock().unwrap().keys().cloned().collect();
    names.sort();
    assert_eq!(names, ["up.bias", "up.weight"]);
    let bad = conv_transpose2d(
        &Tensor::zeros((1, 3, 4, 4), DType::F32, &dev)?,
        &Tensor::zeros((2, 4, 2, 2), DType::F32, &dev)?,
        None,
        0,
        0,
        2,
        1,
    );
    let msg = bad.expect_err("channel mismatch").to_string();
    assert!(msg.contains("conv_transpose2d"), "{msg}");
    Ok(())
}

#[test]
fn shape_errors_name_op_and_shapes() -> Result<()> {
    let dev = Device::Cpu;
    let x = Tensor::zeros((1, 3, 4, 4, 4), DType::F32, &dev)?;
    let w = Tensor::zeros((2, 2, 3, 3, 3), DType::F32, &dev)?;
    let e = conv3d(&x, &w, None, 0, 1, 1).unwrap_err().to_string();
    assert!(e.contains("conv3d") && e.contains("[1, 3, 4, 4, 4]"), "{e}");
    let w = Tensor::zeros((2, 3, 5, 5, 5), DType::F32, &dev)?;
    let e = conv3d(&x, &w, None, 0, 1, 1).unwrap_err().to_string();
    assert!(e.contains("conv3d") && e.contains("smaller than"), "{e}");
    let e = conv3d(&x.squeeze(0)?, &w, None, 0, 1, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("conv3d") && e.contains("[3, 4, 4, 4]"), "{e}");
    let w = Tensor::zeros((3, 2, 3, 3, 3), DType::F32, &dev)?;
    let b = Tensor::zeros(5, DType::F32, &dev)?;
    let e = conv_transpose3d(&x, &w, Some(&b), 0, 0, 1, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("conv_transpose3d") && e.contains("bias"), "{e}");
    let e = conv_transpose3d(&x, &w, None, 0, 2, 2, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("output_padding"), "{e}");
    let e = conv_transpose3d(&x, &w, None, 0, 0, 0, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("stride"), "{e}");
    let x2 = Tensor::zeros((1, 3, 4, 4), DType::F32, &dev)?;
    let w2 = Tensor::zeros((2, 4, 3, 3), DType::F32, &dev)?;
    let e = conv2d_im2col(&x2, &w2, None, 0, 1, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("conv2d") && e.contains("[2, 4, 3, 3]"), "{e}");
    Ok(())
}

#[test]
fn conv3d_is_deterministic_across_thread_counts() -> Result<()> {
    let dev = Device::Cpu;
    let x = rand_t(&[2, 3, 9, 9, 9], 5, &dev)?.to_dtype(DType::F32)?;
    let w = rand_t(&[4, 3, 3, 3, 3], 6, &dev)?.to_dtype(DType::F32)?;
    let run = || -> Result<Vec<f32>> {
        Ok(conv3d(&x, &w, None, 1, 2, 1)?
            .flatten_all()?
            .to_vec1::<f32>()?)
    };
    let a = run()?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let b = pool.install(run)?;
    assert_eq!(a, b);
    Ok(())
}
