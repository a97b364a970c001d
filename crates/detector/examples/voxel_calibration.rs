//! Calibrates the shipped voxel probabilities on a validation split: the
//! logit shift, the number of nearest training shapes that make up the
//! prior grid (0 = the class mean), the extent weight of their ranking
//! (when the prior has an extent regressor, `examples/voxel_extents.rs`)
//! and the prior's weight (`detector::prior`). One detection pass, then the voxel IoU of the true
//! positives for every triple of the grid; with `--write`, the best triple
//! (and the prior, computed from DATA_ROOT's train split if the model has
//! none or one without its shape library) is saved into the model folder.
//! With `--per-class`, each class also gets its own neighbours, extent
//! weight and prior weight: the grid point best on that class's true
//! positives at the best shift (`detector::prior::per_class_points`).
//!
//! `cargo run --release -p detector --example voxel_calibration -- MODEL_DIR DATA_ROOT SPLIT [MAX_FRAMES] [--per-class] [--write]`
//!
//! Use the validation split, never the test split.

use std::path::PathBuf;

use candle_core::Device;
use detector::data::{split_dirs, OpenScene};
use detector::eval::EvalConfig;
use detector::prior::{calibrate, per_class_points};
use detector::{Detector, ShapePrior};
use motfront::Class;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(data), Some(split)) = (args.get(1), args.get(2), args.get(3)) else {
        anyhow::bail!(
            "usage: voxel_calibration MODEL_DIR DATA_ROOT SPLIT [MAX_FRAMES] [--per-class] [--write]"
        );
    };
    let max_frames: usize = args
        .get(4)
        .filter(|a| !a.starts_with("--"))
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(40);
    let write = args.iter().any(|a| a == "--write");
    let per_class = args.iter().any(|a| a == "--per-class");
    let root = PathBuf::from(data);
    let mut det = Detector::load(&PathBuf::from(model), &Device::Cpu)?;
    if !det.voxel_prior().is_some_and(ShapePrior::has_library) {
        let scenes = split_dirs(&root, "train")?
            .iter()
            .map(|d| OpenScene::open(d))
            .collect::<Result<Vec<_>, _>>()?;
        let prior = ShapePrior::from_scenes(&scenes);
        println!(
            "shape prior from {} train scenes, objects per class {:?}",
            scenes.len(),
            prior.counts()
        );
        det.set_voxel_prior(Some(prior));
    }
    let cfg = EvalConfig {
        max_frames,
        frame_stride: 5,
        ..Default::default()
    };
    let shifts = [0.0f32, 0.5, 1.0, 1.5, 2.0, 2.5];
    let neighbours = [0usize, 10, 20, 40, 80, 160];
    let weights = [0.0f32, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0];
    let alphas: &[f32] = if det
        .voxel_prior()
        .is_some_and(ShapePrior::has_extent_regressor)
    {
        &[0.0, 0.02, 0.04, 0.06]
    } else {
        &[0.0]
    };
    let (grid, tps) = calibrate(
        &mut det,
        &split_dirs(&root, split)?,
        &cfg,
        &shifts,
        &neighbours,
        alphas,
        &weights,
    )?;
    println!("voxel IoU of the {tps} true positives on {split} ({max_frames} frames):");
    print!("shift neighbours extent \\ prior weight");
    for w in weights {
        print!(" {w:>6.1}");
    }
    println!();
    let mut best = grid[0];
    for row in grid.chunks(weights.len()) {
        print!(
            "{:>5.1} {:>10} {:>6.2}               ",
            row[0].shift, row[0].neighbours, row[0].extent_weight
        );
        for p in row {
            print!(" {:>6.4}", p.iou);
            if p.iou > best.iou {
                best = *p;
            }
        }
        println!();
    }
    println!(
        "best: shift {:.1}, neighbours {}, extent weight {:.2}, prior weight {:.1} \
         (voxel IoU {:.4} on {split})",
        best.shift, best.neighbours, best.extent_weight, best.weight, best.iou
    );
    let entries = if per_class {
        let points = per_class_points(&grid, best.shift, &best);
        let (mut sum, mut n) = (0f64, 0usize);
        for (c, p) in Class::ALL.iter().zip(&points) {
            let own = p.per_class[c.index()];
            let shared = best.per_class[c.index()];
            println!(
                "  {}: neighbours {}, extent weight {:.2}, prior weight {:.1}: IoU {} (shared settings {})",
                c.name(),
                p.neighbours,
                p.extent_weight,
                p.weight,
                own.map_or("-".into(), |v| format!("{v:.4}")),
                shared.map_or("-".into(), |v| format!("{v:.4}")),
            );
            // Weighted by the class's true positives, as the overall IoU is.
            if let Some(v) = own {
                let count = p.per_class_tps[c.index()];
                sum += v * count as f64;
                n += count;
            }
        }
        println!(
            "per-class settings: voxel IoU {:.4} on {split} (shared {:.4})",
            sum / n.max(1) as f64,
            best.iou
        );
        points.iter().map(|p| p.settings()).collect()
    } else {
        Vec::new()
    };
    if write {
        det.set_voxel_logit_shift(best.shift);
        det.set_voxel_prior_weight(best.weight)?;
        det.set_voxel_prior_neighbours(best.neighbours)?;
        det.set_voxel_prior_extent_weight(best.extent_weight)?;
        det.set_voxel_prior_per_class(entries)?;
        det.save(&PathBuf::from(model))?;
        println!("saved into {model}");
    }
    Ok(())
}
