//! The `index` subcommand of `motfront-gen`.

use std::path::PathBuf;

use clap::Args;
use motfront_gen::dataset;

/// Arguments of `motfront-gen index`.
#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct IndexArgs {
    /// Dataset root.
    #[arg(long)]
    out: PathBuf,
    /// Total number of scenes of the dataset.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    scenes: u64,
    /// Dataset seed (it offsets the split sequence) [default: the seed the
    /// scenes were generated with, from their scene.json].
    #[arg(long, value_parser = crate::whole::<u64>)]
    seed: Option<u64>,
    /// Fraction of scenes in the validation split.
    #[arg(long, default_value_t = 0.1)]
    val_fraction: f64,
    /// Fraction of scenes in the test split.
    #[arg(long, default_value_t = 0.1)]
    test_fraction: f64,
}

/// Rebuilds `dataset.json` from the complete scenes (after sharded runs).
pub fn index(a: &IndexArgs) -> anyhow::Result<()> {
    if !a.out.exists() {
        anyhow::bail!("--out {}: no such dataset folder", a.out.display());
    }
    let scenes = usize::try_from(a.scenes)?;
    // The scene count and fractions first: a huge count would scan forever.
    let mut probe = dataset::GenerateOptions::new(&a.out, scenes, 0);
    probe.val_fraction = a.val_fraction;
    probe.test_fraction = a.test_fraction;
    probe.validate()?;
    // What `generate` refuses to index: a file, a scene folder, another
    // tool's dataset.json, complete scenes past --scenes, mixed scenes.
    dataset::check_index_target(&a.out, scenes)?;
    let found = dataset::complete_scenes_agree(&a.out, scenes)?;
    let Some(made_seed) = found.seed else {
        anyhow::bail!(
            "{}: none of its first {scenes} scenes is complete",
            a.out.display()
        );
    };
    let seed = match a.seed {
        // Another seed than the scenes' would give other splits than
        // `generate` wrote.
        Some(s) if s != made_seed => anyhow::bail!(
            "--seed {s}: the scenes in {} were generated with seed {made_seed}",
            a.out.display()
        ),
        _ => made_seed,
    };
    let mut opts = dataset::GenerateOptions::new(&a.out, scenes, seed);
    opts.val_fraction = a.val_fraction;
    opts.test_fraction = a.test_fraction;
    opts.validate()?;
    for l in &found.left_out {
        motfront::io::eprint_line(&format!(
            "motfront-gen: left out, incomplete (generate again to redo it): {l}"
        ));
    }
    let idx = dataset::write_index_of(
        &a.out,
        &found.indices,
        seed,
        a.val_fraction,
        a.test_fraction,
    )?;
    motfront::io::eprint_line(&format!(
        "motfront-gen: dataset.json lists {} of {} scenes (train {}, val {}, test {})",
        idx.scenes.len(),
        a.scenes,
        idx.splits.train.len(),
        idx.splits.val.len(),
        idx.splits.test.len()
    ));
    Ok(())
}
