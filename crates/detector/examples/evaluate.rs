//! Evaluates a model folder on every scene of a dataset (e.g. one generated
//! with a seed never used for training) and prints the metrics as JSON.
//!
//! `cargo run --release -p detector --example evaluate -- MODEL_DIR DATA_DIR [MAX_FRAMES] [FRAME_STRIDE] [SCORE_THRESHOLD] [CROSS_CLASS_NMS_IOU]`
//!
//! The score threshold defaults to the detector's ν = 0.35; a lower one is a
//! diagnostic of an under-trained model, not the shipped behaviour.

use std::path::PathBuf;

use candle_core::Device;
use detector::eval::{evaluate, EvalConfig};
use detector::Detector;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(data)) = (args.get(1), args.get(2)) else {
        anyhow::bail!(
            "usage: evaluate MODEL_DIR DATA_DIR [MAX_FRAMES] [FRAME_STRIDE] [SCORE_THRESHOLD] \
             [CROSS_CLASS_NMS_IOU]"
        );
    };
    let max_frames = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(200);
    let frame_stride = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let mut det = Detector::load(&PathBuf::from(model), &Device::Cpu)?;
    if let Some(t) = args.get(5) {
        det.options.score_threshold = t.parse()?;
    }
    if let Some(t) = args.get(6) {
        det.options.cross_class_nms_iou = t.parse()?;
    }
    eprintln!(
        "score threshold {}, cross-class NMS IoU {}",
        det.options.score_threshold, det.options.cross_class_nms_iou
    );
    let idx = motfront::io::read_dataset_index(&PathBuf::from(data))?;
    let dirs: Vec<PathBuf> = idx
        .scenes
        .iter()
        .map(|s| PathBuf::from(data).join(s))
        .collect();
    let cfg = EvalConfig {
        max_frames,
        frame_stride,
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    let m = evaluate(&det, &dirs, &cfg)?;
    eprintln!("{} frames in {:.1} s", m.frames, t0.elapsed().as_secs_f64());
    println!("{}", serde_json::to_string_pretty(&m)?);
    Ok(())
}
