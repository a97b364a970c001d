//! Inference speed of the `small` preset at 320×240, with the default
//! weights when present (their detection count drives the per-detection
//! heads), else a seeded random network:
//!
//! - `detect_small_320x240_scene`: the frames of a freshly generated scene
//!   (seed 424242, never used for training), one frame per iteration in
//!   turn, and batches of 4; the setup prints the mean number of detections
//!   per frame;
//! - `detect_small_320x240`: a synthetic textured frame (few detections),
//!   one frame and a batch of 4;
//! - `detect_small_320x240_20dets`: ν = 0, the worst case of 20 detections
//!   through every head;
//! - `shape_prior_600`: one detection's prior grid from a library of 600
//!   seeded random shapes of one class (the size of the shipped library's
//!   largest class): the class mean (`k = 0`) and the mean of the nearest
//!   `k` shapes;
//! - `class_rescorer_100_rois`: the shipped class rescorer (when present)
//!   on the 100 RoIs of one image, as `infer`'s hook runs it: each RoI's
//!   depth features (`roi_features`) and the MLP (`ClassRescorer::apply`),
//!   on a synthetic depth ramp;
//! - `select_proposals_small_320x240`: the RPN's proposal selection on one
//!   image's four FPN levels (80×60, 40×30, 20×15, 10×8 positions, 3
//!   anchors each, seeded random scores and boxes): the best 600 per
//!   level, then NMS at 0.7, the best 200 kept.
//!
//! `cargo bench -p detector --bench detector -- --warm-up-time 1 --measurement-time 3`

#![allow(missing_docs)] // criterion_group! defines an undocumented pub fn

use std::cell::Cell;

use candle_core::Device;
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use detector::data::OpenScene;
use detector::{Config, Detector, FrameInput, Image};
use motfront::io::SceneDir;
use motfront_gen::assets::AssetLibrary;
use motfront_gen::config::GenConfig;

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

fn detector() -> Detector {
    let dev = Device::Cpu;
    match Detector::load_default(&dev) {
        Ok(d) => d,
        Err(_) => match Detector::new(Config::small(), 0, &dev) {
            Ok(d) => d,
            Err(e) => panic!("building the small detector: {e}"),
        },
    }
}

/// RGB and depth of every frame of a freshly generated 8-frame scene.
fn scene_frames() -> Vec<(Vec<u8>, Vec<f32>)> {
    let cfg = GenConfig {
        num_frames: 8,
        ..Default::default()
    };
    let run = || -> anyhow::Result<Vec<(Vec<u8>, Vec<f32>)>> {
        let spec =
            motfront_gen::sample::sample_scene(&cfg, &AssetLibrary::procedural(), 424_242, 0)?;
        let tmp = tempfile::tempdir()?;
        let dir = tmp.path().join("scene");
        let sd = SceneDir::new(&dir);
        let (seq, _) = motfront_gen::dataset::render_and_write(&spec, &cfg.render, &sd, None)?;
        sd.write_sequence(&seq)?;
        let scene = OpenScene::open(&dir)?;
        (0..scene.seq.num_frames)
            .map(|f| {
                let a = scene.frame(f)?;
                Ok((a.images.rgb, a.images.depth))
            })
            .collect()
    };
    match run() {
        Ok(v) => v,
        Err(e) => panic!("generating the bench scene: {e:#}"),
    }
}

fn input<'a>(i: usize, (rgb, depth): &'a (Vec<u8>, Vec<f32>)) -> FrameInput<'a> {
    FrameInput {
        frame: i,
        image: Image {
            width: 320,
            height: 240,
            rgb,
        },
        depth: Some(depth),
        intrinsics: None,
    }
}

fn scene(c: &mut Criterion) {
    let det = detector();
    let frames = scene_frames();
    let mut dets = 0;
    for (i, f) in frames.iter().enumerate() {
        match det.detect_batch(&[input(i, f)]) {
            Ok(r) => dets += r[0].detections.len(),
            Err(e) => panic!("detect_batch: {e}"),
        }
    }
    println!(
        "generated scene: {} frames, {:.2} detections per frame at ν = {}",
        frames.len(),
        dets as f64 / frames.len() as f64,
        det.options.score_threshold
    );
    let inputs: Vec<FrameInput> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| input(i, f))
        .collect();
    let mut g = c.benchmark_group("detect_small_320x240_scene");
    g.sample_size(10);
    let next = Cell::new(0usize);
    g.bench_function("frames/1", |b| {
        b.iter(|| {
            let i = next.get();
            next.set((i + 1) % inputs.len());
            match det.detect_batch(black_box(&inputs[i..i + 1])) {
                Ok(r) => r.len(),
                Err(e) => panic!("detect_batch: {e}"),
            }
        })
    });
    g.bench_function("frames/4", |b| {
        b.iter(|| {
            let i = 4 * (next.get() % 2);
            next.set(next.get() + 1);
            match det.detect_batch(black_box(&inputs[i..i + 4])) {
                Ok(r) => r.len(),
                Err(e) => panic!("detect_batch: {e}"),
            }
        })
    });
    g.finish();
}

fn inference(c: &mut Criterion) {
    let mut det = detector();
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
                intrinsics: None,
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
        intrinsics: None,
    }];
    g.bench_function("frames/1", |b| {
        b.iter(|| match det.detect_batch(black_box(&one)) {
            Ok(r) => r.len(),
            Err(e) => panic!("detect_batch: {e}"),
        })
    });
    g.finish();
}

fn shape_prior(c: &mut Criterion) {
    use motfront::{Class, VoxelGrid};
    // Seeded random boxes of occupancy, 600 of one class.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move |n: u64| {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1);
        (state >> 33) % n
    };
    let shapes: Vec<VoxelGrid> = (0..600)
        .map(|_| {
            let (x, y, z) = (8 + next(24), 8 + next(24), 8 + next(24));
            let mut g = VoxelGrid::default();
            for (i, v) in g.data.iter_mut().enumerate() {
                let (a, b, d) = ((i >> 10) as u64, ((i >> 5) & 31) as u64, (i & 31) as u64);
                *v = u8::from(a < x && b < y && d < z);
            }
            g
        })
        .collect();
    let mut prior = detector::ShapePrior::from_grids(shapes.iter().map(|g| (Class::Chair, g)));
    let query: Vec<f32> = (0..32 * 32 * 32)
        .map(|_| next(1000) as f32 / 1000.0)
        .collect();
    let mut out = vec![0f32; query.len()];
    let mut g = c.benchmark_group("shape_prior_600");
    for k in [0usize, 40, 160] {
        g.bench_with_input(BenchmarkId::new("neighbours", k), &k, |b, &k| {
            b.iter(|| prior.prior_for(Class::Chair, black_box(&query), k, &mut out))
        });
    }
    // Extent-guided: the regressor's features of the unshifted head, its
    // prediction, the guided ranking and the blend (weight 1, k = 20,
    // shift 1), as the detector runs it per detection.
    let w: Vec<f32> = (0..7 * (detector::extents::EXTENT_FEATURES + 1) * 3)
        .map(|_| next(1000) as f32 / 1e4)
        .collect();
    prior.set_extent_regressor(detector::extents::ExtentRegressor::from_parts(w, [true; 7]));
    let mut p = query.clone();
    g.bench_function("guided_blend_k20", |b| {
        b.iter(|| {
            p.copy_from_slice(&query);
            prior.guided_blend(Class::Chair, black_box(&mut p), 1.0, 20, 0.04, 1.0)
        })
    });
    g.bench_function("blend_k20", |b| {
        b.iter(|| {
            p.copy_from_slice(&query);
            prior.blend(Class::Chair, black_box(&mut p), 1.0, 20)
        })
    });
    g.finish();
}

fn class_rescorer(c: &mut Criterion) {
    use detector::rescore::{roi_features, FEATURES};
    let Some(r) = detector().rescorer().cloned() else {
        eprintln!("no class rescorer in the default model: class_rescorer_100_rois skipped");
        return;
    };
    let (w, h) = (320u32, 240u32);
    let depth: Vec<f32> = (0..w * h).map(|i| 1.5 + (i % 97) as f32 * 0.01).collect();
    let embedding = vec![0.1f32; 256];
    let boxes: Vec<[f32; 4]> = (0..100)
        .map(|i| {
            let (x, y) = ((i % 10) as f32 * 25.0, (i / 10) as f32 * 18.0);
            [x, y, x + 60.0, y + 50.0]
        })
        .collect();
    let intr = r.intrinsics;
    let mut feat = [0f32; FEATURES];
    let mut probs = vec![0f32; 8];
    c.bench_function("class_rescorer_100_rois", |b| {
        b.iter(|| {
            for bx in &boxes {
                probs.fill(0.125);
                roi_features(bx, black_box(&depth), w, h, &intr, &probs, &mut feat);
                r.apply(&feat, &embedding, &mut probs);
            }
            black_box(&probs);
        })
    });
}

fn proposal_selection(c: &mut Criterion) {
    let mut seed = 11u64;
    let mut next = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 40) as f32 / (1u64 << 24) as f32
    };
    let levels: Vec<(Vec<f32>, Vec<[f32; 4]>)> = [(80usize, 60usize), (40, 30), (20, 15), (10, 8)]
        .iter()
        .map(|&(w, h)| {
            let n = 3 * w * h;
            let scores = (0..n).map(|_| next() * 8.0 - 4.0).collect();
            let boxes = (0..n)
                .map(|_| {
                    let (x, y) = (next() * 300.0, next() * 220.0);
                    [x, y, x + 8.0 + next() * 150.0, y + 8.0 + next() * 120.0]
                })
                .collect();
            (scores, boxes)
        })
        .collect();
    c.bench_function("select_proposals_small_320x240", |b| {
        b.iter(|| {
            detector::rpn::select_proposals(black_box(&levels), 320.0, 240.0, 600, 200, 0.7)
                .expect("finite boxes")
        })
    });
}

criterion_group!(
    benches,
    scene,
    inference,
    shape_prior,
    class_rescorer,
    proposal_selection
);
criterion_main!(benches);
