//! Inference speed of the `small` preset at 320×240 (one frame, and a
//! batch of 4), with the default weights when present (their detection
//! count drives the per-detection heads), else a seeded random network.

#![allow(missing_docs)] // criterion_group! defines an undocumented pub fn

use candle_core::Device;
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use detector::{Config, Detector, FrameInput, Image};

// As in the `mot` binary (see its main.rs).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn frame(seed: u32) -> Vec<u8> {
    // A deterministic textured frame: gradients and blocks.
    let (w, h) = (320usize, 240usize);
    let mut v = vec![0u8; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let i = 3 * (y * w + x);
            let block = ((x / 40 + y / 40) as u32 + seed) % 5;
            v[i] = (x * 255 / w) as u8 ^ (block * 40) as u8;
            v[i + 1] = (y * 255 / h) as u8;
            v[i + 2] = (block * 50) as u8;
        }
    }
    v
}

fn inference(c: &mut Criterion) {
    let dev = Device::Cpu;
    let mut det = match Detector::load_default(&dev) {
        Ok(d) => d,
        Err(_) => match Detector::new(Config::small(), 0, &dev) {
            Ok(d) => d,
            Err(e) => panic!("building the small detector: {e}"),
        },
    };
    let frames: Vec<Vec<u8>> = (0..4).map(frame).collect();
    // RGB-D models need a depth map: a plane 2.5 m away.
    let depth = vec![2.5f32; 320 * 240];
    let mut g = c.benchmark_group("detect_small_320x240");
    g.sample_size(10);
    for n in [1usize, 4] {
        let inputs: Vec<FrameInput> = frames[..n]
            .iter()
            .enumerate()
            .map(|(i, f)| FrameInput {
                frame: i,
                image: Image {
                    width: 320,
                    height: 240,
                    rgb: f,
                },
                depth: Some(&depth),
            })
            .collect();
        g.bench_with_input(BenchmarkId::new("frames", n), &inputs, |b, inp| {
            b.iter(|| match det.detect_batch(black_box(inp)) {
                Ok(r) => r.len(),
                Err(e) => panic!("detect_batch: {e}"),
            })
        });
    }
    g.finish();
    // Worst case for the per-detection heads: threshold 0, so every frame
    // keeps the maximum of 20 detections through the mask, NOCS and voxel heads.
    det.options.score_threshold = 0.0;
    let mut g = c.benchmark_group("detect_small_320x240_20dets");
    g.sample_size(10);
    let one = [FrameInput {
        frame: 0,
        image: Image {
            width: 320,
            height: 240,
            rgb: &frames[0],
        },
        depth: Some(&depth),
    }];
    g.bench_function("frames/1", |b| {
        b.iter(|| match det.detect_batch(black_box(&one)) {
            Ok(r) => r.len(),
            Err(e) => panic!("detect_batch: {e}"),
        })
    });
    g.finish();
}

criterion_group!(benches, inference);
criterion_main!(benches);
