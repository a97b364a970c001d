//! BatchNorm3d / BatchNorm2d: train and eval semantics, running statistics,
//! checkpoints and gradients.

use crate::common::{grad_check, max_abs_diff, project, rand_t};
use anyhow::Result;
use candle_core::{DType, Device, ModuleT, Tensor};
use candle_nn::{BatchNormConfig, VarBuilder, VarMap};
use nn_ops::{BatchNorm2d, BatchNorm3d};

/// Per-channel mean and biased variance of an `(N, C, ...)` tensor.
fn channel_stats(x: &Tensor) -> Result<(Vec<f64>, Vec<f64>)> {
    let c = x.dim(1)?;
    let v = x
        .transpose(0, 1)?
        .contiguous()?
        .reshape((c, ()))?
        .to_vec2::<f64>()?;
    let mut mean = Vec::new();
    let mut var = Vec::new();
    for row in v {
        let m = row.iter().sum::<f64>() / row.len() as f64;
        mean.push(m);
        var.push(row.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / row.len() as f64);
    }
    Ok((mean, var))
}

#[test]
fn train_normalises_and_updates_running_stats() -> Result<()> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F64, &dev);
    let bn = BatchNorm3d::new(3, BatchNormConfig::default(), vb.pp("bn"))?;
    let x = (rand_t(&[2, 3, 3, 4, 2], 1, &dev)? * 2.0)?.affine(1.0, 0.5)?;
    let (mean, var) = channel_stats(&x)?;
    let y = bn.forward_train(&x)?;
    let (ym, yv) = channel_stats(&y)?;
    for c in 0..3 {
        assert!(ym[c].abs() < 1e-12, "mean {}", ym[c]);
        assert!(
            (yv[c] - var[c] / (var[c] + 1e-5)).abs() < 1e-9,
            "var {}",
            yv[c]
        );
    }
    let n = (2 * 3 * 4 * 2) as f64;
    let rm = bn.running_mean().to_vec1::<f64>()?;
    let rv = bn.running_var().to_vec1::<f64>()?;
    for c in 0..3 {
        assert!((rm[c] - 0.1 * mean[c]).abs() < 1e-12);
        assert!((rv[c] - (0.9 + 0.1 * var[c] * n / (n - 1.0))).abs() < 1e-12);
    }
    // Eval uses the running statistics.
    let e = bn.forward_t(&x, false)?;
    let want = x
        .broadcast_sub(&bn.running_mean().reshape((1, 3, 1, 1, 1))?)?
        .broadcast_div(
            &(bn.running_var() + 1e-5)?
                .sqrt()?
                .reshape((1, 3, 1, 1, 1))?,
        )?;
    assert!(max_abs_diff(&e, &want)? < 1e-12);
    Ok(())
}

#[test]
fn running_stats_are_saved_in_checkpoints() -> Result<()> {
    let dev = Device::Cpu;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("bn.safetensors");
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let bn = BatchNorm3d::new(4, BatchNormConfig::default(), vb.pp("voxel.bn1"))?;
    let x = rand_t(&[3, 4, 2, 2, 2], 2, &dev)?
        .to_dtype(DType::F32)?
        .affine(3.0, 1.0)?;
    for _ in 0..5 {
        bn.forward_train(&x)?;
    }
    let before = bn.forward_eval(&x)?;
    varmap.save(&path)?;
    let names: Vec<String> = varmap.data().lock().unwrap().keys().cloned().collect();
    for k in ["running_mean", "running_var", "weight", "bias"] {
        assert!(names.contains(&format!("voxel.bn1.{k}")), "{names:?}");
    }
    let loaded = VarBuilder::from_tensors(
        candle_core::safetensors::load(&path, &dev)?,
        DType::F32,
        &dev,
    );
    let bn2 = BatchNorm3d::new(4, BatchNormConfig::default(), loaded.pp("voxel.bn1"))?;
    let after = bn2.forward_eval(&x)?;
    assert_eq!(max_abs_diff(&before, &after)?, 0.0);
    let rm = bn2.running_mean().to_vec1::<f32>()?;
    assert!(
        rm.iter().any(|v| v.abs() > 0.1),
        "running mean not saved: {rm:?}"
    );
    Ok(())
}

#[test]
fn grad_check_train_and_eval() -> Result<()> {
    let dev = Device::Cpu;
    for train in [true, false] {
        let x = rand_t(&[2, 2, 2, 3, 2], 3, &dev)?;
        let g = rand_t(&[2], 4, &dev)?.affine(0.5, 1.0)?;
        let b = rand_t(&[2], 5, &dev)?;
        let rm = rand_t(&[2], 6, &dev)?;
        let rv = rand_t(&[2], 7, &dev)?.affine(0.2, 1.0)?;
        grad_check(
            &[x, g, b],
            &|t| {
                // Build from tensors so that weight and bias are the checked inputs.
                let inner = candle_nn::BatchNorm::new(
                    2,
                    rm.clone(),
                    rv.clone(),
                    t[1].clone(),
                    t[2].clone(),
                    1e-5,
                )?;
                let y = inner.forward_t(&t[0], train)?;
                project(&y, 11)
            },
            100,
        )?;
    }
    // And through the wrapper (weight 1, bias 0 from a zero VarBuilder).
    let vb = VarBuilder::zeros(DType::F64, &dev);
    let bn = BatchNorm3d::new(
        2,
        BatchNormConfig {
            affine: false,
            ..Default::default()
        },
        vb,
    )?;
    let x = rand_t(&[2, 2, 2, 2, 3], 8, &dev)?;
    grad_check(&[x], &|t| project(&bn.forward_train(&t[0])?, 12), 100)?;
    Ok(())
}

#[test]
fn batch_norm2d_and_shape_errors() -> Result<()> {
    let dev = Device::Cpu;
    let vb = VarBuilder::zeros(DType::F32, &dev);
    let bn2 = BatchNorm2d::new(3, BatchNormConfig::default(), vb.pp("a"))?;
    let x4 = Tensor::ones((2, 3, 4, 4), DType::F32, &dev)?;
    assert_eq!(bn2.forward_eval(&x4)?.dims(), &[2, 3, 4, 4]);
    let e = bn2
        .forward_train(&x4.unsqueeze(2)?)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("batch_norm2d") && e.contains("[2, 3, 1, 4, 4]"),
        "{e}"
    );
    let bn3 = BatchNorm3d::new(3, BatchNormConfig::default(), vb.pp("b"))?;
    let e = bn3.forward_eval(&x4).unwrap_err().to_string();
    assert!(
        e.contains("batch_norm3d") && e.contains("[2, 3, 4, 4]"),
        "{e}"
    );
    let x5 = Tensor::ones((2, 4, 1, 1, 1), DType::F32, &dev)?;
    let e = bn3.forward_t(&x5, true).unwrap_err().to_string();
    assert!(e.contains("C = 3"), "{e}");
    Ok(())
}

#[test]
fn eval_affine_reproduces_forward_eval() -> Result<()> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let bn = BatchNorm3d::new(3, BatchNormConfig::default(), vb.pp("bn"))?;
    // Move the running statistics and the affine parameters off their defaults.
    for seed in 0..3 {
        let x = rand_t(&[2, 3, 2, 3, 2], 20 + seed, &dev)?
            .affine(2.0, 0.7)?
            .to_dtype(DType::F32)?;
        bn.forward_train(&x)?;
    }
    {
        let data = varmap.data().lock().unwrap();
        data["bn.weight"].set(&rand_t(&[3], 30, &dev)?.to_dtype(DType::F32)?)?;
        data["bn.bias"].set(&rand_t(&[3], 31, &dev)?.to_dtype(DType::F32)?)?;
    }
    let x = rand_t(&[2, 3, 3, 2, 2], 32, &dev)?.to_dtype(DType::F32)?;
    let (scale, shift) = bn.eval_affine()?;
    let folded = x
        .broadcast_mul(&scale.reshape((1, 3, 1, 1, 1))?)?
        .broadcast_add(&shift.reshape((1, 3, 1, 1, 1))?)?;
    let err = max_abs_diff(&folded, &bn.forward_eval(&x)?)?;
    assert!(err < 1e-5, "{err}");
    assert!(
        max_abs_diff(&bn.forward_eval(&x)?, &x)? > 0.1,
        "stats unchanged"
    );
    Ok(())
}
