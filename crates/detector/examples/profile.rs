//! Where inference time goes: the image-level part and each per-detection
//! head, on K boxes. Prints milliseconds (median of 5 runs).
//!
//! `cargo run --release -p detector --example profile -- MODEL_DIR [K] [N]`
//!
//! With `N`, it only runs the end-to-end detection with K detections N times
//! (a steady load for `perf record`).

use std::path::PathBuf;
use std::time::Instant;

use candle_core::{Device, Tensor};
use detector::{Detector, FrameInput, Image};

// As in the `mot` binary (see its main.rs).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time<F: FnMut() -> anyhow::Result<()>>(mut f: F) -> anyhow::Result<f64> {
    f()?;
    let mut v = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        f()?;
        v.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(v))
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let Some(model) = args.get(1) else {
        anyhow::bail!("usage: profile MODEL_DIR [K] [N]");
    };
    let k: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let repeat: Option<usize> = args.get(3).map(|s| s.parse()).transpose()?;
    let dev = Device::Cpu;
    let mut det = Detector::load(&PathBuf::from(model), &dev)?;
    let (w, h) = (320usize, 240usize);
    let rgb: Vec<u8> = (0..3 * w * h).map(|i| ((i * 7) % 251) as u8).collect();
    let depth = vec![2.5f32; w * h];
    let one = [FrameInput {
        frame: 0,
        image: Image {
            width: w as u32,
            height: h as u32,
            rgb: &rgb,
        },
        depth: Some(&depth),
        intrinsics: None,
    }];
    if let Some(n) = repeat {
        det.options.score_threshold = 0.0;
        det.options.max_detections = k;
        for _ in 0..3 {
            det.detect_batch(&one)?;
        }
        let mut v = Vec::with_capacity(n);
        for _ in 0..n {
            let t = Instant::now();
            det.detect_batch(&one)?;
            v.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let med = median(v);
        println!("detect with {k} detections, {n} runs: median {med:.1} ms, mean {mean:.1} ms");
        return Ok(());
    }
    det.options.score_threshold = 1.1;
    let image_level = time(|| Ok(det.detect_batch(&one).map(|_| ())?))?;
    let c = det.config().input.channels();
    let x = Tensor::zeros((1, c, h, w), candle_core::DType::F32, &dev)?;
    let net = det.net();
    let backbone = time(|| Ok(net.backbone.forward_eval(&x).map(|_| ())?))?;
    let feats = net.backbone.forward_eval(&x)?;
    let rois: Vec<f32> = (0..k)
        .flat_map(|i| {
            let o = 10.0 * i as f32;
            [0.0, 20.0 + o, 30.0 + o, 120.0 + o, 150.0 + o]
        })
        .collect();
    let rois = Tensor::from_vec(rois, (k, 5), &dev)?;
    let rpn = time(|| {
        for f in &feats {
            net.rpn.forward_eval(f)?;
        }
        Ok(())
    })?;
    let props: Vec<f32> = (0..200)
        .flat_map(|i| {
            let o = (i % 20) as f32 * 8.0;
            let p = (i / 20) as f32 * 6.0;
            [0.0, 10.0 + o, 10.0 + p, 60.0 + 1.5 * o, 80.0 + 1.2 * p]
        })
        .collect();
    let props = Tensor::from_vec(props, (200, 5), &dev)?;
    let pool7 = time(|| Ok(net.pool_eval(&feats, &props, 7).map(|_| ())?))?;
    let x7 = net.pool_eval(&feats, &props, 7)?;
    let box_fc = time(|| Ok(net.box_head.forward(&x7).map(|_| ())?))?;
    let first = rois.narrow(0, 0, 1)?;
    let pool1 = time(|| Ok(net.pool_eval(&feats, &first, 7).map(|_| ())?))?;
    let pool = time(|| Ok(net.pool_eval(&feats, &rois, 14).map(|_| ())?))?;
    let x14 = net.pool_eval(&feats, &rois, 14)?;
    let mask = time(|| Ok(net.mask_head.forward(&x14, false).map(|_| ())?))?;
    let nocs = time(|| Ok(net.nocs_head.forward(&x14, false).map(|_| ())?))?;
    let vox = time(|| Ok(net.voxel_head.forward(&x14, false).map(|_| ())?))?;
    det.options.score_threshold = 0.0;
    det.options.max_detections = k;
    let full = time(|| Ok(det.detect_batch(&one).map(|_| ())?))?;
    println!("image level (backbone+RPN+box head, 0 detections): {image_level:.1} ms");
    println!("  backbone+FPN alone (inference kernels): {backbone:.1} ms");
    println!("  RPN head on every level: {rpn:.1} ms");
    println!("  on 200 proposals: RoIAlign 7x7 {pool7:.1} ms, box head {box_fc:.1} ms");
    println!("  RoIAlign of 1 box (mostly transposing the levels): {pool1:.2} ms");
    println!("per-detection heads on {k} boxes: RoIAlign {pool:.1} ms, mask {mask:.1} ms, NOCS {nocs:.1} ms, voxel {vox:.1} ms");
    println!(
        "detect with {k} detections end to end: {full:.1} ms ({:.1} frames/s)",
        1e3 / full
    );
    Ok(())
}
