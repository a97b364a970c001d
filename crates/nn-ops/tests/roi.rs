//! RoIAlign against a naive f64 loop, exact values on linear maps,
//! gradients, FPN level assignment and the multi-level wrapper.

use crate::common::{grad_check, max_abs_diff, project, rand_t};
use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use nn_ops::{
    multi_level_roi_align, multi_level_roi_align_eval, roi_align, FpnLevels, RoiAlignConfig,
};

/// torchvision's bilinear_interpolate.
fn bilinear(f: &[f64], h: usize, w: usize, y: f64, x: f64) -> f64 {
    if y < -1.0 || y > h as f64 || x < -1.0 || x > w as f64 {
        return 0.0;
    }
    let y = y.max(0.0);
    let x = x.max(0.0);
    let (y0, y1, y) = if y as usize >= h - 1 {
        (h - 1, h - 1, (h - 1) as f64)
    } else {
        (y as usize, y as usize + 1, y)
    };
    let (x0, x1, x) = if x as usize >= w - 1 {
        (w - 1, w - 1, (w - 1) as f64)
    } else {
        (x as usize, x as usize + 1, x)
    };
    let (ly, lx) = (y - y0 as f64, x - x0 as f64);
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    hy * hx * f[y0 * w + x0]
        + hy * lx * f[y0 * w + x1]
        + ly * hx * f[y1 * w + x0]
        + ly * lx * f[y1 * w + x1]
}

/// Naive RoIAlign, one output value at a time.
fn roi_align_ref(feat: &Tensor, rois: &[[f64; 5]], cfg: &RoiAlignConfig) -> Result<Tensor> {
    let (n, c, h, w) = feat.dims4()?;
    let fv = feat.flatten_all()?.to_vec1::<f64>()?;
    let (oh, ow) = cfg.output_size;
    let off = if cfg.aligned { 0.5 } else { 0.0 };
    let mut out = Vec::new();
    for r in rois {
        let b = r[0] as usize;
        assert!(b < n);
        let (x0, y0) = (
            r[1] * cfg.spatial_scale - off,
            r[2] * cfg.spatial_scale - off,
        );
        let (mut rw, mut rh) = (
            r[3] * cfg.spatial_scale - off - x0,
            r[4] * cfg.spatial_scale - off - y0,
        );
        if !cfg.aligned {
            rw = rw.max(1.0);
            rh = rh.max(1.0);
        }
        let (bh, bw) = (rh / oh as f64, rw / ow as f64);
        let gh = if cfg.sampling_ratio > 0 {
            cfg.sampling_ratio
        } else {
            bh.ceil() as usize
        };
        let gw = if cfg.sampling_ratio > 0 {
            cfg.sampling_ratio
        } else {
            bw.ceil() as usize
        };
        let count = (gh * gw).max(1) as f64;
        for ch in 0..c {
            let plane = &fv[(b * c + ch) * h * w..][..h * w];
            for py in 0..oh {
                for px in 0..ow {
                    let mut acc = 0.0;
                    for iy in 0..gh {
                        let y = y0 + py as f64 * bh + (iy as f64 + 0.5) * bh / gh as f64;
                        for ix in 0..gw {
                            let x = x0 + px as f64 * bw + (ix as f64 + 0.5) * bw / gw as f64;
                            acc += bilinear(plane, h, w, y, x);
                        }
                    }
                    out.push(acc / count);
                }
            }
        }
    }
    Ok(Tensor::from_vec(
        out,
        (rois.len(), c, oh, ow),
        feat.device(),
    )?)
}

fn some_rois() -> Vec<[f64; 5]> {
    vec![
        [0.0, 1.0, 2.0, 20.0, 14.0],
        [1.0, -3.0, -2.0, 9.5, 7.25],  // partly outside
        [0.0, 25.0, 10.0, 40.0, 31.0], // right/bottom edge
        [1.0, 5.0, 5.0, 5.0, 5.0],     // degenerate
        [0.0, 0.0, 0.0, 39.9, 31.9],   // whole image
        [1.0, 60.0, 60.0, 80.0, 90.0], // fully outside
    ]
}

fn rois_tensor(rois: &[[f64; 5]], dev: &Device) -> Result<Tensor> {
    Ok(Tensor::from_vec(rois.concat(), (rois.len(), 5), dev)?)
}

#[test]
fn roi_align_matches_naive_loop() -> Result<()> {
    let dev = Device::Cpu;
    let feat = rand_t(&[2, 3, 8, 10], 1, &dev)?;
    let rois = some_rois();
    let boxes = rois_tensor(&rois, &dev)?;
    for aligned in [true, false] {
        for sampling_ratio in [0, 1, 2] {
            for output_size in [(7, 7), (2, 3)] {
                let cfg = RoiAlignConfig {
                    output_size,
                    spatial_scale: 0.25,
                    sampling_ratio,
                    aligned,
                };
                let got = roi_align(&feat, &boxes, &cfg)?;
                let want = roi_align_ref(&feat, &rois, &cfg)?;
                let err = max_abs_diff(&got, &want)?;
                assert!(err < 1e-12, "{cfg:?}: {err}");
                let got32 = roi_align(
                    &feat.to_dtype(DType::F32)?,
                    &boxes.to_dtype(DType::F32)?,
                    &cfg,
                )?;
                assert!(max_abs_diff(&got32, &want)? < 1e-5);
            }
        }
    }
    Ok(())
}

#[test]
fn roi_align_is_exact_on_linear_maps() -> Result<()> {
    // f(y, x) = 2x − 3y + 1 at pixel centres; bilinear sampling reproduces it
    // and the bin average is its value at the bin centre.
    let dev = Device::Cpu;
    let (h, w) = (30, 40);
    let v: Vec<f64> = (0..h * w)
        .map(|i| 2.0 * (i % w) as f64 - 3.0 * (i / w) as f64 + 1.0)
        .collect();
    let feat = Tensor::from_vec(v, (1, 1, h, w), &dev)?;
    let b = [8.0, 12.0, 72.0, 100.0]; // image coords; at scale 1/4 well inside the map
    let boxes = Tensor::from_vec(b.to_vec(), (1, 4), &dev)?;
    let cfg = RoiAlignConfig {
        output_size: (4, 5),
        spatial_scale: 0.25,
        ..Default::default()
    };
    let out = roi_align(&feat, &boxes, &cfg)?
        .flatten_all()?
        .to_vec1::<f64>()?;
    let (x0, y0) = (b[0] * 0.25 - 0.5, b[1] * 0.25 - 0.5);
    let (bw, bh) = ((b[2] - b[0]) * 0.25 / 5.0, (b[3] - b[1]) * 0.25 / 4.0);
    for py in 0..4 {
        for px in 0..5 {
            let cx = x0 + (px as f64 + 0.5) * bw;
            let cy = y0 + (py as f64 + 0.5) * bh;
            let want = 2.0 * cx - 3.0 * cy + 1.0;
            assert!(
                (out[py * 5 + px] - want).abs() < 1e-9,
                "bin ({py},{px}): {} vs {want}",
                out[py * 5 + px]
            );
        }
    }
    Ok(())
}

#[test]
fn roi_align_grad_check() -> Result<()> {
    let dev = Device::Cpu;
    let feat = rand_t(&[2, 2, 6, 7], 2, &dev)?;
    let rois = vec![
        [0.0, 1.0, 2.0, 17.0, 13.0],
        [1.0, -3.0, 4.0, 9.5, 25.0],
        [1.0, 10.0, 3.0, 27.0, 22.0],
    ];
    let boxes = rois_tensor(&rois, &dev)?;
    for sampling_ratio in [0, 2] {
        let cfg = RoiAlignConfig {
            output_size: (3, 3),
            spatial_scale: 0.25,
            sampling_ratio,
            aligned: true,
        };
        grad_check(
            std::slice::from_ref(&feat),
            &|t| project(&roi_align(&t[0], &boxes, &cfg)?, 5),
            1000,
        )?;
    }
    Ok(())
}

#[test]
fn roi_align_shape_errors() -> Result<()> {
    let dev = Device::Cpu;
    let feat = Tensor::zeros((2, 3, 8, 8), DType::F32, &dev)?;
    let cfg = RoiAlignConfig::default();
    let e = roi_align(&feat, &Tensor::zeros((4, 4), DType::F32, &dev)?, &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("roi_align") && e.contains("[4, 4]"), "{e}");
    let bad = Tensor::from_vec(vec![2f32, 0., 0., 1., 1.], (1, 5), &dev)?;
    let e = roi_align(&feat, &bad, &cfg).unwrap_err().to_string();
    assert!(e.contains("batch index"), "{e}");
    let nan = Tensor::from_vec(vec![0f32, 0., f32::NAN, 1., 1.], (1, 5), &dev)?;
    assert!(roi_align(&feat, &nan, &cfg).is_err());
    let e = roi_align(&feat.get(0)?, &bad, &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("[3, 8, 8]"), "{e}");
    // No boxes: an empty result, not an error.
    let none = Tensor::zeros((0, 5), DType::F32, &dev)?;
    assert_eq!(roi_align(&feat, &none, &cfg)?.dims(), &[0, 3, 7, 7]);
    Ok(())
}

#[test]
fn fpn_levels() {
    let l = FpnLevels::default();
    assert_eq!(l.level(&[0.0, 0.0, 224.0, 224.0]), 4);
    assert_eq!(l.level(&[0.0, 0.0, 112.0, 112.0]), 3);
    assert_eq!(l.level(&[0.0, 0.0, 111.0, 111.0]), 2);
    assert_eq!(l.level(&[0.0, 0.0, 448.0, 448.0]), 5);
    assert_eq!(l.level(&[0.0, 0.0, 5000.0, 5000.0]), 5);
    assert_eq!(l.level(&[0.0, 0.0, 1.0, 1.0]), 2);
    assert_eq!(l.level(&[5.0, 5.0, 1.0, 1.0]), 2);
    assert_eq!(l.level(&[f32::NAN, 0.0, 1.0, 1.0]), 2);
}

/// Levels P2–P4 of canonical size 32, and random f64 maps `(n, c)` of
/// 24×32, 12×16 and 6×8 for them (seeds `seed`, `seed + 1`, `seed + 2`).
fn three_levels(n: usize, c: usize, seed: u64, dev: &Device) -> Result<(FpnLevels, Vec<Tensor>)> {
    let levels = FpnLevels {
        min_level: 2,
        max_level: 4,
        canonical_size: 32.0,
        canonical_level: 3,
    };
    let feats = (0..3)
        .map(|i| rand_t(&[n, c, 24 >> i, 32 >> i], seed + i as u64, dev))
        .collect::<Result<_>>()?;
    Ok((levels, feats))
}

#[test]
fn multi_level_matches_per_box_roi_align_and_has_grads() -> Result<()> {
    let dev = Device::Cpu;
    let (levels, feats) = three_levels(1, 2, 10, &dev)?;
    let boxes = vec![
        [0.0, 10.0, 10.0, 90.0, 80.0], // big → level 4
        [0.0, 2.0, 3.0, 10.0, 12.0],   // small → level 2
        [0.0, 20.0, 20.0, 50.0, 52.0], // ~31 → level 2
        [0.0, 30.0, 5.0, 70.0, 50.0],  // ~42 → level 3
    ];
    let bt = rois_tensor(&boxes, &dev)?;
    let cfg = RoiAlignConfig {
        output_size: (3, 3),
        ..Default::default()
    };
    let out = multi_level_roi_align(&feats, &bt, &levels, &cfg)?;
    assert_eq!(out.dims(), &[4, 2, 3, 3]);
    let mut seen = [false; 3];
    for (k, b) in boxes.iter().enumerate() {
        let lvl = levels.level(&[b[1] as f32, b[2] as f32, b[3] as f32, b[4] as f32]);
        seen[(lvl - 2) as usize] = true;
        let one = Tensor::from_vec(b.to_vec(), (1, 5), &dev)?;
        let c = RoiAlignConfig {
            spatial_scale: 0.5f64.powi(lvl as i32),
            ..cfg
        };
        let want = roi_align(&feats[(lvl - 2) as usize], &one, &c)?;
        assert!(
            max_abs_diff(&out.narrow(0, k, 1)?, &want)? < 1e-12,
            "box {k}"
        );
    }
    assert_eq!(seen, [true; 3], "the boxes should cover every level");
    grad_check(
        &feats,
        &|t| project(&multi_level_roi_align(t, &bt, &levels, &cfg)?, 3),
        300,
    )?;
    let e = multi_level_roi_align(&feats[..2], &bt, &levels, &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("multi_level_roi_align"), "{e}");
    Ok(())
}

/// The inference path gives the autodiff path's values bit for bit: two
/// images, boxes on every level, partly and wholly outside, degenerate,
/// two sampling settings; f64 takes the autodiff path; errors name the op.
#[test]
fn multi_level_eval_equals_autodiff_path_bit_for_bit() -> Result<()> {
    let dev = Device::Cpu;
    let (levels, feats64) = three_levels(2, 5, 40, &dev)?;
    let feats: Vec<Tensor> = feats64
        .iter()
        .map(|f| f.to_dtype(candle_core::DType::F32))
        .collect::<candle_core::Result<_>>()?;
    let mut boxes = some_rois();
    boxes.extend([
        [1.0, 10.0, 10.0, 90.0, 80.0],
        [0.0, 30.0, 5.0, 70.0, 50.0],
        [1.0, 2.0, 3.0, 10.0, 12.0],
    ]);
    let bt = rois_tensor(&boxes, &dev)?.to_dtype(candle_core::DType::F32)?;
    for (size, sampling_ratio, aligned) in
        [((7, 7), 2, true), ((14, 14), 2, true), ((3, 4), 0, false)]
    {
        let cfg = RoiAlignConfig {
            output_size: size,
            sampling_ratio,
            aligned,
            ..Default::default()
        };
        let want = multi_level_roi_align(&feats, &bt, &levels, &cfg)?;
        let got = multi_level_roi_align_eval(&feats, &bt, &levels, &cfg)?;
        assert_eq!(got.dims(), want.dims());
        let (g, w): (Vec<f32>, Vec<f32>) = (
            got.flatten_all()?.to_vec1()?,
            want.flatten_all()?.to_vec1()?,
        );
        assert_eq!(g, w, "{size:?} sampling {sampling_ratio}");
        let b64 = rois_tensor(&boxes, &dev)?;
        let got = multi_level_roi_align_eval(&feats64, &b64, &levels, &cfg)?;
        let want = multi_level_roi_align(&feats64, &b64, &levels, &cfg)?;
        assert_eq!(max_abs_diff(&got, &want)?, 0.0);
    }
    // No channels: an empty result, not a panic.
    let empty: Vec<Tensor> = feats
        .iter()
        .map(|f| f.narrow(1, 0, 0))
        .collect::<candle_core::Result<_>>()?;
    let got = multi_level_roi_align_eval(&empty, &bt, &levels, &RoiAlignConfig::default())?;
    assert_eq!(got.dims(), &[boxes.len(), 0, 7, 7]);
    let cfg = RoiAlignConfig::default();
    for bad in [
        &feats[..2],
        &[
            feats[0].clone(),
            feats[1].narrow(1, 0, 2)?,
            feats[2].clone(),
        ][..],
    ] {
        let e = multi_level_roi_align_eval(bad, &bt, &levels, &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("multi_level_roi_align_eval"), "{e}");
    }
    Ok(())
}
