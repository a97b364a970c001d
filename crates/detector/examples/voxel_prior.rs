//! Rebuilds a model's shape prior (the per-class means and the shape
//! library the voxel prior retrieves from) from the objects of one or more
//! datasets, and saves the model with it into a new folder. The prior's
//! calibration (`roi.voxel_*`) is kept; re-run `voxel_calibration` on a
//! validation split that is not in the library.
//!
//! `cargo run --release -p detector --example voxel_prior -- MODEL_DIR OUT_DIR ROOT[:SPLIT,SPLIT] ...`
//!
//! `ROOT` alone takes every split of the dataset.

use std::path::PathBuf;

use candle_core::Device;
use detector::data::{split_dirs, OpenScene};
use detector::{Detector, ShapePrior};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        anyhow::bail!("usage: voxel_prior MODEL_DIR OUT_DIR ROOT[:SPLIT,SPLIT] ...");
    }
    let mut det = Detector::load(&PathBuf::from(&args[1]), &Device::Cpu)?;
    let mut scenes = Vec::new();
    for spec in &args[3..] {
        let (root, splits) = match spec.split_once(':') {
            Some((r, s)) => (r, s.split(',').collect::<Vec<_>>()),
            None => (spec.as_str(), vec!["train", "val", "test"]),
        };
        for s in splits {
            for d in split_dirs(&PathBuf::from(root), s)? {
                scenes.push(OpenScene::open(&d)?);
            }
        }
    }
    let prior = ShapePrior::from_scenes(&scenes);
    println!(
        "shape prior from {} scenes, objects per class {:?}",
        scenes.len(),
        prior.counts()
    );
    det.set_voxel_prior(Some(prior));
    det.save(&PathBuf::from(&args[2]))?;
    println!("saved into {}", args[2]);
    Ok(())
}
