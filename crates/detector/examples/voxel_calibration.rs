//! Chooses the voxel calibration shift on a validation split: evaluates the
//! voxel IoU of the true-positive detections for each candidate shift and,
//! with `--write`, saves the best one into the model's `config.json`.
//!
//! `cargo run --release -p detector --example voxel_calibration -- MODEL_DIR DATA_ROOT SPLIT [MAX_FRAMES] [--write]`
//!
//! Use the validation split, never the test split.

use std::path::PathBuf;

use candle_core::Device;
use detector::data::split_dirs;
use detector::eval::{evaluate, EvalConfig};
use detector::Detector;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(data), Some(split)) = (args.get(1), args.get(2), args.get(3)) else {
        anyhow::bail!("usage: voxel_calibration MODEL_DIR DATA_ROOT SPLIT [MAX_FRAMES] [--write]");
    };
    let max_frames: usize = args
        .get(4)
        .filter(|a| !a.starts_with("--"))
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(40);
    let write = args.iter().any(|a| a == "--write");
    let dirs = split_dirs(&PathBuf::from(data), split)?;
    let cfg = EvalConfig {
        max_frames,
        frame_stride: 5,
        pose: false,
        ..Default::default()
    };
    let mut det = Detector::load(&PathBuf::from(model), &Device::Cpu)?;
    let mut best = (f64::NEG_INFINITY, 0f32);
    for shift in [0.0f32, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0] {
        det.set_voxel_logit_shift(shift);
        let m = evaluate(&det, &dirs, &cfg)?;
        let iou = m.voxel_iou.unwrap_or(f64::NAN);
        println!(
            "shift {shift:.1}: voxel IoU {iou:.4} ({} detections)",
            m.detections
        );
        if iou > best.0 {
            best = (iou, shift);
        }
    }
    println!(
        "best shift {:.1} (voxel IoU {:.4} on {split})",
        best.1, best.0
    );
    if write {
        det.set_voxel_logit_shift(best.1);
        det.save(&PathBuf::from(model))?;
        println!("saved into {model}");
    }
    Ok(())
}
