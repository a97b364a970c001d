//! Criterion benches of nn-ops at the sizes the models use.
//!
//! Run with `cargo bench -p nn-ops --bench nn_ops -- --warm-up-time 1 --measurement-time 3`.

#![allow(clippy::unwrap_used)] // a bench aborts on a broken setup
#![allow(missing_docs)] // criterion_group! defines an undocumented pub fn

use candle_core::{DType, Device, Tensor, Var};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nn_ops::conv3d;

fn conv3d_encoder(c: &mut Criterion) {
    let dev = Device::Cpu;
    let mut g = c.benchmark_group("conv3d_b8_1x32c_to_16x16c_k4s2p1");
    let x = Tensor::randn(0f32, 1., (8, 1, 32, 32, 32), &dev).unwrap();
    let w = Var::randn(0f32, 0.1, (16, 1, 4, 4, 4), &dev).unwrap();
    g.bench_function("forward", |b| {
        b.iter(|| conv3d(black_box(&x), w.as_tensor(), None, 1, 2, 1).unwrap())
    });
    let xv = Var::from_tensor(&x).unwrap();
    g.bench_function("forward_backward", |b| {
        b.iter(|| {
            let y = conv3d(xv.as_tensor(), w.as_tensor(), None, 1, 2, 1).unwrap();
            y.sum_all().unwrap().backward().unwrap()
        })
    });
    g.finish();
    let _ = DType::F32;
}

criterion_group!(benches, conv3d_encoder);
criterion_main!(benches);
