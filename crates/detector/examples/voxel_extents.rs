//! Fits the shape prior's extent regressor (`detector::extents`) on the
//! true positives of fresh scenes: ridge regression, per class, from the
//! voxel head's own probabilities to the extents of each object's grid.
//! Prints the mean absolute error per axis on those true positives, and
//! that of their class-mean extents; with `--write`, stores the regressor in the model's
//! `voxel_prior.safetensors`. Then run `examples/voxel_calibration.rs` on
//! the validation split to choose the extent weight.
//!
//! `cargo run --release -p detector --example voxel_extents -- MODEL_DIR DATA_ROOT SPLIT [MAX_FRAMES] [FRAME_STRIDE] [--lambda L] [--write]`
//!
//! Fit on scenes that are neither validation nor test scenes.

use std::path::PathBuf;

use candle_core::Device;
use detector::data::split_dirs;
use detector::eval::EvalConfig;
use detector::prior::fit_extents;
use detector::Detector;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(data), Some(split)) = (args.get(1), args.get(2), args.get(3)) else {
        anyhow::bail!(
            "usage: voxel_extents MODEL_DIR DATA_ROOT SPLIT [MAX_FRAMES] [FRAME_STRIDE] \
             [--lambda L] [--write]"
        );
    };
    let positional: Vec<&String> = args[4..]
        .iter()
        .take_while(|a| !a.starts_with("--"))
        .collect();
    let max_frames: usize = positional
        .first()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(1000);
    let frame_stride: usize = positional
        .get(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(5);
    let lambda: f64 = match args.iter().position(|a| a == "--lambda") {
        Some(i) => args
            .get(i + 1)
            .ok_or_else(|| anyhow::anyhow!("--lambda needs a value"))?
            .parse()?,
        None => 10.0,
    };
    let write = args.iter().any(|a| a == "--write");
    let model = PathBuf::from(model);
    let mut det = Detector::load(&model, &Device::Cpu)?;
    let Some(mut prior) = det.voxel_prior().cloned() else {
        anyhow::bail!("{} has no shape prior", model.display());
    };
    let dirs = split_dirs(&PathBuf::from(data), split)?;
    let cfg = EvalConfig {
        max_frames,
        frame_stride,
        pose: false,
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    let fit = fit_extents(&mut det, &dirs, &cfg, lambda)?;
    println!(
        "fitted on {} true positives of {} scenes ({split}, lambda {lambda}) in {:.1} s",
        fit.samples,
        dirs.len(),
        t0.elapsed().as_secs_f64()
    );
    let [x, y, z] = fit.error;
    let [mx, my, mz] = fit.class_mean_error;
    println!(
        "in-sample extent error (voxels, x y z): regressor {x:.2} {y:.2} {z:.2}, \
         class mean {mx:.2} {my:.2} {mz:.2}"
    );
    prior.set_extent_regressor(Some(fit.regressor));
    if write {
        det.set_voxel_prior(Some(prior));
        det.save(&model)?;
        println!("saved into {}", model.display());
    }
    Ok(())
}
