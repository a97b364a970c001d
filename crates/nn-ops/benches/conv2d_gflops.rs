//! GFLOP/s of candle's conv2d, nn-ops' im2col conv2d and a plain matmul of
//! the same size, at the detector backbone's layer shapes (a quarter-width
//! ResNet-18 on a 320×240 image, batch 1, f32), forward and forward+backward.
//!
//! Prints a markdown table. Run with
//! `cargo bench -p nn-ops --bench conv2d_gflops` (add `-- --quick` for fewer reps).

#![allow(clippy::unwrap_used)] // a bench aborts on a broken setup

use candle_core::{Device, Tensor, Var};
use nn_ops::conv2d_im2col;
use std::time::Instant;

struct Layer {
    name: &'static str,
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    pad: usize,
    h: usize,
    w: usize,
}

const fn layer(
    name: &'static str,
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    h: usize,
    w: usize,
) -> Layer {
    Layer {
        name,
        c_in,
        c_out,
        k,
        stride,
        pad: k / 2,
        h,
        w,
    }
}

const LAYERS: [Layer; 10] = [
    layer("stem 3→16 7×7 s2", 3, 16, 7, 2, 240, 320),
    layer("16→16 3×3 @160×120", 16, 16, 3, 1, 120, 160),
    layer("16→16 3×3 @80×60", 16, 16, 3, 1, 60, 80),
    layer("16→32 3×3 s2 @80×60", 16, 32, 3, 2, 60, 80),
    layer("32→32 3×3 @40×30", 32, 32, 3, 1, 30, 40),
    layer("32→64 3×3 s2 @40×30", 32, 64, 3, 2, 30, 40),
    layer("64→64 3×3 @20×15", 64, 64, 3, 1, 15, 20),
    layer("64→128 3×3 s2 @20×15", 64, 128, 3, 2, 15, 20),
    layer("128→128 3×3 @10×8", 128, 128, 3, 1, 8, 10),
    layer("FPN 1×1 128→64 @10×8", 128, 64, 1, 1, 8, 10),
];

/// Best (minimum) seconds of `reps` runs of `f` after `warm` warm-up runs:
/// on a shared, loaded machine the minimum is the least disturbed figure.
fn time(reps: usize, warm: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warm {
        f();
    }
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[0]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (reps, warm) = if quick { (5, 1) } else { (21, 3) };
    let dev = Device::Cpu;
    println!(
        "| layer | GFLOP fwd | candle fwd ms (GFLOP/s) | im2col fwd ms (GFLOP/s) | matmul ms (GFLOP/s) | candle fwd+bwd ms (GFLOP/s) | im2col fwd+bwd ms (GFLOP/s) |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut tot = [0.0f64; 5];
    for l in &LAYERS {
        let x = Var::randn(0f32, 1., (1, l.c_in, l.h, l.w), &dev).unwrap();
        let wt = Var::randn(0f32, 0.1, (l.c_out, l.c_in, l.k, l.k), &dev).unwrap();
        let oh = (l.h + 2 * l.pad - l.k) / l.stride + 1;
        let ow = (l.w + 2 * l.pad - l.k) / l.stride + 1;
        let (m, kk, n) = (l.c_out, l.c_in * l.k * l.k, oh * ow);
        let flop = 2.0 * (m * kk * n) as f64;
        let a = Tensor::randn(0f32, 1., (m, kk), &dev).unwrap();
        let b = Tensor::randn(0f32, 1., (kk, n), &dev).unwrap();
        let candle = || {
            x.as_tensor()
                .conv2d(wt.as_tensor(), l.pad, l.stride, 1, 1)
                .unwrap()
        };
        let ours =
            || conv2d_im2col(x.as_tensor(), wt.as_tensor(), None, l.pad, l.stride, 1).unwrap();
        let check = (candle() - ours())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert!(
            check.to_scalar::<f32>().unwrap() < 1e-3,
            "{}: mismatch",
            l.name
        );
        let t_c = time(reps, warm, || {
            candle();
        });
        let t_o = time(reps, warm, || {
            ours();
        });
        let t_m = time(reps, warm, || {
            a.matmul(&b).unwrap();
        });
        // Backward of a projection (a dense output gradient, as a real loss gives).
        let r = Tensor::randn(0f32, 1., (1, l.c_out, oh, ow), &dev).unwrap();
        let candle_bwd = || -> candle_core::Result<()> {
            let y = x
                .as_tensor()
                .conv2d(wt.as_tensor(), l.pad, l.stride, 1, 1)?;
            (y * &r)?.sum_all()?.backward()?;
            Ok(())
        };
        // candle 0.11's conv2d backward fails when H and W need different
        // output paddings (e.g. stride 2 on 20×15); report that as NaN.
        let t_cb = match candle_bwd() {
            Ok(()) => time(reps, warm, || candle_bwd().unwrap()),
            Err(e) => {
                eprintln!("{}: candle conv2d backward fails: {e}", l.name);
                f64::NAN
            }
        };
        let t_ob = time(reps, warm, || {
            (ours() * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
        });
        for (acc, t) in tot.iter_mut().zip([t_c, t_o, t_m, t_cb, t_ob]) {
            if t.is_finite() {
                *acc += t;
            }
        }
        let g = |t: f64| flop / t / 1e9;
        println!(
            "| {} | {:.3} | {:.2} ({:.1}) | {:.2} ({:.1}) | {:.2} ({:.1}) | {:.2} ({:.1}) | {:.2} ({:.1}) |",
            l.name,
            flop / 1e9,
            t_c * 1e3,
            g(t_c),
            t_o * 1e3,
            g(t_o),
            t_m * 1e3,
            g(t_m),
            t_cb * 1e3,
            3.0 * g(t_cb),
            t_ob * 1e3,
            3.0 * g(t_ob),
        );
    }
    println!(
        "| **sum of the layers** (candle bwd: where it runs) | | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
        tot[0] * 1e3,
        tot[1] * 1e3,
        tot[2] * 1e3,
        tot[3] * 1e3,
        tot[4] * 1e3
    );
}
