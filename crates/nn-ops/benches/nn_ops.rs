//! Criterion benches of nn-ops at the sizes the models use (f32, CPU):
//!
//! - the voxel encoder's first layer, `(8, 1, 32³)` → `(8, 16, 16³)`, conv3d
//!   k4 s2 p1, against the alternative of summing candle conv2d calls over
//!   the depth taps;
//! - the voxel decoder 4³ → 32³: three transposed conv3d layers k4 s2 p1,
//!   64 → 32 → 16 → 1 channels, batch 8 RoIs;
//! - RoIAlign of 100 boxes on a `(1, 64, 60, 80)` map to 7×7, sampling 2;
//! - the mask head's 2× upsampling, a transposed conv2d k2 s2 on 5 RoIs
//!   `(5, 64, 14, 14)` → `(5, 64, 28, 28)`: [`nn_ops::conv_transpose2d`]
//!   (gemm and pixel shuffle) against candle's CPU `conv_transpose2d`.
//!
//! - the inference-only kernels against the autodiff ops at the shipped
//!   detector's per-RoI head shapes, 10 RoIs: the mask/NOCS head's 3×3
//!   conv `(10, 64, 14, 14)`, its 2× upsampling, and the voxel decoder
//!   `(10, 49, 4³)` → `(10, 1, 32³)` (49 → 32 → 16 → 1 channels).
//! - the image kernels against the autodiff path at the detector's P2
//!   level, `(1, 64, 60, 80)`: the FPN's 3×3 output conv, a GroupNorm of
//!   layer 1 `(1, 16, 80, 60)` with residual and ReLU, and RoIAlign of 200
//!   proposals over four FPN levels to 7×7.
//!
//! Each forward, and forward plus backward of `sum(y · r)` for a fixed random
//! `r` (a dense output gradient, as a real loss gives; `sum(y)` alone would
//! hand candle a stride-0 gradient, which takes its slow strided paths).
//! Run with `cargo bench -p nn-ops --bench nn_ops -- --warm-up-time 1 --measurement-time 3`.

#![allow(clippy::unwrap_used)] // a bench aborts on a broken setup
#![allow(missing_docs)] // criterion_group! defines an undocumented pub fn

use candle_core::{Device, Result, Tensor, Var};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nn_ops::{
    conv2d_eval, conv2d_im2col, conv2d_image_eval, conv3d, conv_transpose2d, conv_transpose2d_eval,
    conv_transpose3d, conv_transpose3d_eval, group_norm_eval, multi_level_roi_align,
    multi_level_roi_align_eval, roi_align, FpnLevels, RoiAlignConfig,
};

/// conv3d as a sum over depth taps of candle conv2d calls (the alternative
/// the issue names), for comparison.
fn conv3d_via_conv2d(x: &Tensor, w: &Tensor, p: usize, s: usize) -> Result<Tensor> {
    let (n, c, d, h, wd) = x.dims5()?;
    let (co, _, kd, _, _) = w.dims5()?;
    let od = (d + 2 * p - kd) / s + 1;
    let xp = x.pad_with_zeros(2, p, p + s)?;
    let mut acc: Option<Tensor> = None;
    for a in 0..kd {
        let slab = xp.narrow(2, a, od * s)?;
        let slab = if s > 1 {
            slab.reshape((n, c, od, s, h, wd))?
                .narrow(3, 0, 1)?
                .squeeze(3)?
        } else {
            slab
        };
        let slab = slab.permute((0, 2, 1, 3, 4))?.reshape((n * od, c, h, wd))?;
        let wa = w.narrow(2, a, 1)?.squeeze(2)?.contiguous()?;
        let y = slab.conv2d(&wa, p, s, 1, 1)?;
        acc = Some(match acc {
            None => y,
            Some(acc) => (acc + y)?,
        });
    }
    let y = acc.unwrap();
    let (_, _, oh, ow) = y.dims4()?;
    y.reshape((n, od, co, oh, ow))?
        .permute((0, 2, 1, 3, 4))?
        .contiguous()
}

fn encoder(c: &mut Criterion) {
    let dev = Device::Cpu;
    let x = Var::randn(0f32, 1., (8, 1, 32, 32, 32), &dev).unwrap();
    let w = Var::randn(0f32, 0.1, (16, 1, 4, 4, 4), &dev).unwrap();
    let flop = 2 * 8 * 16 * 16 * 16 * 16 * 64;
    let ours = conv3d(x.as_tensor(), w.as_tensor(), None, 1, 2, 1).unwrap();
    let alt = conv3d_via_conv2d(x.as_tensor(), w.as_tensor(), 1, 2).unwrap();
    let diff = (ours - alt).unwrap().abs().unwrap().max_all().unwrap();
    assert!(diff.to_scalar::<f32>().unwrap() < 1e-4);
    let r = Tensor::randn(0f32, 1., (8, 16, 16, 16, 16), &dev).unwrap();
    let mut g = c.benchmark_group("conv3d_b8_1to16_32cube_k4s2p1");
    g.throughput(Throughput::Elements(flop));
    g.bench_function("vol2col_gemm/forward", |b| {
        b.iter(|| conv3d(x.as_tensor(), w.as_tensor(), None, 1, 2, 1).unwrap())
    });
    g.bench_function("conv2d_sum/forward", |b| {
        b.iter(|| conv3d_via_conv2d(x.as_tensor(), w.as_tensor(), 1, 2).unwrap())
    });
    g.bench_function("vol2col_gemm/forward_backward", |b| {
        b.iter(|| {
            let y = conv3d(x.as_tensor(), w.as_tensor(), None, 1, 2, 1).unwrap();
            (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
        })
    });
    g.bench_function("conv2d_sum/forward_backward", |b| {
        b.iter(|| {
            let y = conv3d_via_conv2d(x.as_tensor(), w.as_tensor(), 1, 2).unwrap();
            (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
        })
    });
    g.finish();
}

fn decoder(c: &mut Criterion) {
    let dev = Device::Cpu;
    let x = Var::randn(0f32, 1., (8, 64, 4, 4, 4), &dev).unwrap();
    let chans = [(64, 32), (32, 16), (16, 1)];
    let ws: Vec<Var> = chans
        .iter()
        .map(|&(ci, co)| Var::randn(0f32, 0.1, (ci, co, 4, 4, 4), &dev).unwrap())
        .collect();
    // Each layer: 2 · N · C_in · C_out · 64 · (input voxels).
    let flop: u64 = [(64u64, 32u64, 64u64), (32, 16, 512), (16, 1, 4096)]
        .iter()
        .map(|&(ci, co, v)| 2 * 8 * ci * co * 64 * v)
        .sum();
    let run = || {
        let mut y = x.as_tensor().clone();
        for w in &ws {
            y = conv_transpose3d(&y, w.as_tensor(), None, 1, 0, 2, 1).unwrap();
        }
        assert_eq!(y.dims(), &[8, 1, 32, 32, 32]);
        y
    };
    let r = Tensor::randn(0f32, 1., (8, 1, 32, 32, 32), &dev).unwrap();
    let mut g = c.benchmark_group("conv_transpose3d_b8_4cube_to_32cube_64_32_16_1");
    g.throughput(Throughput::Elements(flop));
    g.bench_function("forward", |b| b.iter(run));
    g.bench_function("forward_backward", |b| {
        b.iter(|| (run() * &r).unwrap().sum_all().unwrap().backward().unwrap())
    });
    g.finish();
}

fn roi(c: &mut Criterion) {
    let dev = Device::Cpu;
    let feat = Var::randn(0f32, 1., (1, 64, 60, 80), &dev).unwrap();
    // 100 seeded boxes inside a 320×240 image (stride 4 → 80×60 map).
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) as f32) / (1u64 << 31) as f32
    };
    let boxes: Vec<f32> = (0..100)
        .flat_map(|_| {
            let (x, y) = (next() * 280.0, next() * 200.0);
            let (w, h) = (8.0 + next() * 120.0, 8.0 + next() * 100.0);
            [x, y, (x + w).min(320.0), (y + h).min(240.0)]
        })
        .collect();
    let boxes = Tensor::from_vec(boxes, (100, 4), &dev).unwrap();
    let cfg = RoiAlignConfig {
        output_size: (7, 7),
        spatial_scale: 0.25,
        sampling_ratio: 2,
        aligned: true,
    };
    let r = Tensor::randn(0f32, 1., (100, 64, 7, 7), &dev).unwrap();
    let mut g = c.benchmark_group("roi_align_100_boxes_1x64x60x80_to_7x7");
    g.bench_function("forward", |b| {
        b.iter(|| roi_align(feat.as_tensor(), &boxes, &cfg).unwrap())
    });
    g.bench_function("forward_backward", |b| {
        b.iter(|| {
            let y = roi_align(feat.as_tensor(), &boxes, &cfg).unwrap();
            (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
        })
    });
    g.finish();
}

fn upsample(c: &mut Criterion) {
    let dev = Device::Cpu;
    let x = Var::randn(0f32, 1., (5, 64, 14, 14), &dev).unwrap();
    let w = Var::randn(0f32, 0.1, (64, 64, 2, 2), &dev).unwrap();
    let (xt, wt) = (x.as_tensor(), w.as_tensor());
    let ours = conv_transpose2d(xt, wt, None, 0, 0, 2, 1).unwrap();
    let theirs = xt.conv_transpose2d(wt, 0, 0, 2, 1).unwrap();
    let diff = (&ours - &theirs).unwrap().abs().unwrap().max_all().unwrap();
    assert!(diff.to_scalar::<f32>().unwrap() < 1e-4);
    let r = Tensor::randn(0f32, 1., ours.shape(), &dev).unwrap();
    let mut g = c.benchmark_group("conv_transpose2d_5x64x14x14_k2s2");
    g.throughput(Throughput::Elements(2 * 5 * 64 * 64 * 4 * 196));
    g.bench_function("gemm_shuffle/forward", |b| {
        b.iter(|| conv_transpose2d(xt, wt, None, 0, 0, 2, 1).unwrap())
    });
    g.bench_function("candle/forward", |b| {
        b.iter(|| xt.conv_transpose2d(wt, 0, 0, 2, 1).unwrap())
    });
    g.bench_function("gemm_shuffle/forward_backward", |b| {
        b.iter(|| {
            let y = conv_transpose2d(xt, wt, None, 0, 0, 2, 1).unwrap();
            (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
        })
    });
    g.bench_function("candle/forward_backward", |b| {
        b.iter(|| {
            let y = xt.conv_transpose2d(wt, 0, 0, 2, 1).unwrap();
            (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
        })
    });
    g.finish();
}

fn eval_heads(c: &mut Criterion) {
    let dev = Device::Cpu;
    let x = Tensor::randn(0f32, 1., (10, 64, 14, 14), &dev).unwrap();
    let w = Tensor::randn(0f32, 0.1, (64, 64, 3, 3), &dev).unwrap();
    let b = Tensor::randn(0f32, 0.1, 64, &dev).unwrap();
    let mut g = c.benchmark_group("eval_10_rois");
    g.bench_function("conv2d_3x3_64_14x14/autodiff", |bn| {
        bn.iter(|| conv2d_im2col(&x, &w, Some(&b), 1, 1, 1).unwrap())
    });
    g.bench_function("conv2d_3x3_64_14x14/eval", |bn| {
        bn.iter(|| conv2d_eval(&x, &w, Some(&b), 1, 1, 1).unwrap())
    });
    let wu = Tensor::randn(0f32, 0.1, (64, 64, 2, 2), &dev).unwrap();
    g.bench_function("conv_transpose2d_k2s2_64_14x14/autodiff", |bn| {
        bn.iter(|| conv_transpose2d(&x, &wu, Some(&b), 0, 0, 2, 1).unwrap())
    });
    g.bench_function("conv_transpose2d_k2s2_64_14x14/eval", |bn| {
        bn.iter(|| conv_transpose2d_eval(&x, &wu, Some(&b), 0, 0, 2, 1).unwrap())
    });
    let v = Tensor::randn(0f32, 1., (10, 49, 4, 4, 4), &dev).unwrap();
    let layers: Vec<(Tensor, Tensor)> = [(49, 32), (32, 16), (16, 1)]
        .iter()
        .map(|&(ci, co)| {
            (
                Tensor::randn(0f32, 0.1, (ci, co, 4, 4, 4), &dev).unwrap(),
                Tensor::randn(0f32, 0.1, co, &dev).unwrap(),
            )
        })
        .collect();
    let decode = |eval: bool| {
        let mut y = v.clone();
        for (w, b) in &layers {
            y = if eval {
                conv_transpose3d_eval(&y, w, Some(b), 1, 0, 2, 1).unwrap()
            } else {
                conv_transpose3d(&y, w, Some(b), 1, 0, 2, 1).unwrap()
            };
        }
        assert_eq!(y.dims(), &[10, 1, 32, 32, 32]);
        y
    };
    g.bench_function("voxel_decoder_49_32_16_1/autodiff", |bn| {
        bn.iter(|| decode(false))
    });
    g.bench_function("voxel_decoder_49_32_16_1/eval", |bn| {
        bn.iter(|| decode(true))
    });
    g.finish();
}

fn eval_image(c: &mut Criterion) {
    let dev = Device::Cpu;
    let mut g = c.benchmark_group("eval_image");
    let x = Tensor::randn(0f32, 1., (1, 64, 60, 80), &dev).unwrap();
    let w = Tensor::randn(0f32, 0.05, (64, 64, 3, 3), &dev).unwrap();
    let b = Tensor::randn(0f32, 0.1, 64, &dev).unwrap();
    g.bench_function("conv2d_3x3_64_60x80/autodiff", |bn| {
        bn.iter(|| conv2d_im2col(&x, &w, Some(&b), 1, 1, 1).unwrap())
    });
    g.bench_function("conv2d_3x3_64_60x80/image_eval", |bn| {
        bn.iter(|| conv2d_image_eval(&x, &w, Some(&b), 1, 1, 1).unwrap())
    });
    let xg = Tensor::randn(0f32, 1., (1, 16, 60, 80), &dev).unwrap();
    let res = Tensor::randn(0f32, 1., (1, 16, 60, 80), &dev).unwrap();
    let (gw, gb) = (
        Tensor::randn(0f32, 1., 16, &dev).unwrap(),
        Tensor::randn(0f32, 1., 16, &dev).unwrap(),
    );
    let gn = candle_nn::GroupNorm::new(gw.clone(), gb.clone(), 16, 8, 1e-5).unwrap();
    g.bench_function("group_norm_16_60x80_residual_relu/candle_nn", |bn| {
        bn.iter(|| {
            use candle_core::Module;
            (gn.forward(&xg).unwrap() + &res).unwrap().relu().unwrap()
        })
    });
    g.bench_function("group_norm_16_60x80_residual_relu/eval", |bn| {
        bn.iter(|| group_norm_eval(&xg, 8, &gw, &gb, 1e-5, Some(&res), true).unwrap())
    });
    let feats: Vec<Tensor> = (0..4)
        .map(|l| Tensor::randn(0f32, 1., (1, 64, 60usize.div_ceil(1 << l), 80 >> l), &dev).unwrap())
        .collect();
    let mut seed = 7u64;
    let mut next = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 40) as f32 / (1u64 << 24) as f32
    };
    let boxes: Vec<f32> = (0..200)
        .flat_map(|_| {
            let (x, y) = (next() * 280.0, next() * 200.0);
            let (w, h) = (8.0 + next() * 150.0, 8.0 + next() * 120.0);
            [0.0, x, y, (x + w).min(320.0), (y + h).min(240.0)]
        })
        .collect();
    let boxes = Tensor::from_vec(boxes, (200, 5), &dev).unwrap();
    let levels = FpnLevels {
        canonical_size: 112.0,
        ..FpnLevels::default()
    };
    let cfg = RoiAlignConfig {
        output_size: (7, 7),
        spatial_scale: 1.0,
        sampling_ratio: 2,
        aligned: true,
    };
    g.bench_function("multi_level_roi_align_200_boxes_7x7/autodiff", |bn| {
        bn.iter(|| multi_level_roi_align(&feats, &boxes, &levels, &cfg).unwrap())
    });
    g.bench_function("multi_level_roi_align_200_boxes_7x7/eval", |bn| {
        bn.iter(|| multi_level_roi_align_eval(&feats, &boxes, &levels, &cfg).unwrap())
    });
    g.finish();
}

criterion_group!(benches, encoder, decoder, roi, upsample, eval_heads, eval_image);
criterion_main!(benches);
