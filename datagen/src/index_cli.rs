//! The `index` subcommand of `motfront-gen`.

use std::path::PathBuf;

use clap::Args;
use motfront_gen::dataset;

/// Arguments of `motfront-gen index`.
#[derive(Args)]
pub struct IndexArgs {
    /// Dataset root.
    #[arg(long)]
    out: PathBuf,
    /// Total number of scenes of the dataset.
    #[arg(long)]
    scenes: usize,
    /// Dataset seed (it offsets the split sequence).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Fraction of scenes in the validation split.
    #[arg(long, default_value_t = 0.1)]
    val_fraction: f64,
    /// Fraction of scenes in the test split.
    #[arg(long, default_value_t = 0.1)]
    test_fraction: f64,
}

/// Rebuilds `dataset.json` from the complete scenes (after sharded runs).
pub fn index(a: &IndexArgs) -> anyhow::Result<()> {
    let idx = dataset::write_index(&a.out, a.scenes, a.seed, a.val_fraction, a.test_fraction)?;
    eprintln!(
        "motfront-gen: dataset.json lists {} of {} scenes (train {}, val {}, test {})",
        idx.scenes.len(),
        a.scenes,
        idx.splits.train.len(),
        idx.splits.val.len(),
        idx.splits.test.len()
    );
    Ok(())
}
