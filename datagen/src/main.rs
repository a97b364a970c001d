//! The `motfront-gen` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use motfront_gen::assets::AssetLibrary;
use motfront_gen::config::GenConfig;
use rayon::prelude::*;

mod index_cli;

/// Synthetic MOTFront-style RGB-D multi-object tracking sequences.
#[derive(Parser)]
#[command(name = "motfront-gen", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Generate a rendered dataset: sample, render and write every scene.
    ///
    /// Running the same command again resumes an interrupted run, with the
    /// bytes of an uninterrupted one. Ctrl-C or SIGTERM finishes the scenes
    /// in progress and exits with code 130; a second one quits at once.
    Generate(GenerateArgs),
    /// Write a PNG contact sheet of a generated scene (RGB, depth,
    /// instances, NOCS, with boxes).
    #[command(allow_negative_numbers = true)]
    Preview {
        /// The scene folder.
        scene: PathBuf,
        /// Output PNG file (`.png`).
        #[arg(long)]
        out: PathBuf,
        /// Number of frames in the sheet.
        #[arg(long, default_value_t = 4, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        frames: usize,
    },
    /// Sample scenes (Algorithm 1) and write only their scene.json files,
    /// without rendering: for inspecting the sampler. Not a dataset.
    Sample(SampleArgs),
    /// Print the paper's Table 1 statistics of a generated set.
    Stats {
        /// Dataset root, folder of scene folders, or one scene folder.
        dir: PathBuf,
    },
    /// Print the effective configuration as TOML.
    Config(ConfigArgs),
    /// Rebuild dataset.json from the complete scenes (after sharded runs).
    Index(index_cli::IndexArgs),
}

/// Configuration sources shared by the subcommands.
#[derive(Args, Clone)]
struct ConfigArgs {
    /// TOML config file (missing fields take their defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one parameter, `key=value` with a dotted key and a TOML
    /// value, e.g. `--set motion.sigma=0.2 --set placement.num_moving=[3,3]`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

impl ConfigArgs {
    fn load(&self) -> anyhow::Result<GenConfig> {
        let mut cfg = match &self.config {
            Some(p) => GenConfig::from_toml_file(p)?,
            None => GenConfig::default(),
        };
        for s in &self.set {
            cfg.set(s).with_context(|| format!("--set {s}"))?;
        }
        Ok(cfg)
    }
}

#[derive(Args)]
#[command(allow_negative_numbers = true)]
struct GenerateArgs {
    /// Dataset root.
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    out: PathBuf,
    /// Number of scenes of the dataset (all shards together).
    #[arg(long, value_parser = whole::<usize>)]
    scenes: usize,
    /// Dataset seed: scene k's content depends only on (seed, k).
    #[arg(long, value_parser = whole::<u64>, default_value_t = 0)]
    seed: u64,
    /// Folder with user assets and an `assets.toml` mapping.
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Generate only shard K of N (scenes with index mod N = K), `K/N`.
    #[arg(long)]
    shard: Option<String>,
    /// No progress bar or summary.
    #[arg(long)]
    quiet: bool,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = whole::<usize>)]
    threads: Option<usize>,
    #[command(flatten)]
    cfg: ConfigArgs,
}

/// `n` and the noun, plural unless `n` is 1 ("1 scene", "2 scenes").
fn count(n: u64, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

/// A flag that the first Ctrl-C or SIGTERM sets (the scenes in progress
/// are then finished, so that none is left half-written); a second one
/// quits at once (the next run removes the partial scenes).
fn stop_on_interrupt() -> Arc<AtomicBool> {
    let (stop, missing) = motfront::interrupt::stop_flag(
        "motfront-gen: stopping after the scenes in progress (Ctrl-C again to quit now)",
        "motfront-gen: quitting now; the next run redoes the unfinished scenes",
    );
    if let Some(m) = missing {
        motfront::io::eprint_line(&format!("motfront-gen: {m}; that signal will quit at once"));
    }
    stop
}

fn generate(a: &GenerateArgs) -> anyhow::Result<()> {
    let mut opts = motfront_gen::dataset::GenerateOptions::new(&a.out, a.scenes, a.seed);
    opts.shard = a
        .shard
        .as_deref()
        .map(motfront_gen::dataset::parse_shard)
        .transpose()?;
    opts.quiet = a.quiet;
    opts.threads = a.threads;
    opts.stop = Some(stop_on_interrupt());
    // The run's options before the config and the assets are loaded.
    opts.validate()?;
    let cfg = a.cfg.load()?;
    let assets = load_assets(&a.assets, a.quiet)?;
    let summary = motfront_gen::dataset::generate(&cfg, &assets, &opts)
        .with_context(|| format!("generating into {}", a.out.display()))?;
    if !a.quiet {
        motfront::io::eprint_line(&format!(
            "motfront-gen: {} ({} generated, {} already complete), {} in {:.1} s ({:.1} frames/s)",
            count(summary.scenes as u64, "scene"),
            summary.generated,
            summary.skipped,
            count(summary.frames as u64, "frame"),
            summary.elapsed.as_secs_f64(),
            summary.frames_per_second()
        ));
    }
    Ok(())
}

#[derive(Args)]
#[command(allow_negative_numbers = true)]
struct SampleArgs {
    /// Output folder (one `scene_NNNNN/scene.json` per scene).
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    out: PathBuf,
    /// Number of scenes.
    #[arg(long, value_parser = whole::<u64>, default_value_t = 10)]
    scenes: u64,
    /// Index of the first scene.
    #[arg(long, value_parser = whole::<u64>, default_value_t = 0)]
    first: u64,
    /// Dataset seed.
    #[arg(long, value_parser = whole::<u64>, default_value_t = 0)]
    seed: u64,
    /// Folder with user assets and an `assets.toml` mapping.
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Worker threads (0 = all cores).
    #[arg(long, value_parser = whole::<usize>, default_value_t = 0)]
    threads: usize,
    /// Print nothing but errors.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    cfg: ConfigArgs,
}

fn load_assets(dir: &Option<PathBuf>, quiet: bool) -> anyhow::Result<AssetLibrary> {
    let Some(dir) = dir else {
        return Ok(AssetLibrary::procedural());
    };
    let (lib, warnings) = AssetLibrary::load_dir(dir)?;
    for w in &warnings {
        motfront::io::eprint_line(&format!("motfront-gen: warning: {w}"));
    }
    if !quiet {
        motfront::io::eprint_line(&format!(
            "motfront-gen: {} user assets from {}",
            lib.user_assets().len(),
            dir.display()
        ));
    }
    Ok(lib)
}

fn sample(a: &SampleArgs) -> anyhow::Result<()> {
    let max = motfront_gen::dataset::MAX_SCENES as u64;
    if a.first.checked_add(a.scenes).is_none_or(|end| end > max) {
        anyhow::bail!(
            "--first {} --scenes {}: scene indices run from 0 to {} (a dataset holds at most {max} \
             scenes)",
            a.first,
            a.scenes,
            max - 1
        );
    }
    if let Some(d) = motfront::io::enclosing_scene(&a.out, true) {
        anyhow::bail!(
            "--out {} is or lies in the scene folder {}, whose files the sampled scenes would \
             mix with; give a folder outside it",
            a.out.display(),
            d.display()
        );
    }
    let cfg = a.cfg.load()?;
    let assets = load_assets(&a.assets, a.quiet)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build()?;
    let t0 = std::time::Instant::now();
    let results: Vec<anyhow::Result<()>> = pool.install(|| {
        (a.first..a.first + a.scenes)
            .into_par_iter()
            .map(|i| {
                let s = motfront_gen::sample::sample_scene_detailed(&cfg, &assets, a.seed, i)?;
                if !a.quiet {
                    s.log_skipped();
                }
                let dir = motfront::io::SceneDir::new(a.out.join(&s.spec.sequence.name));
                // scene.json alone: a rendered scene's would no longer
                // match its images.
                let rgb = dir.rgb(0);
                if rgb.parent().is_some_and(Path::exists) {
                    anyhow::bail!(
                        "{} holds rendered frames; `sample` writes scene.json alone and would \
                         overwrite their annotations: sample into another folder",
                        a.out.join(&s.spec.sequence.name).display()
                    );
                }
                dir.write_sequence(&s.spec.sequence)?;
                Ok(())
            })
            .collect()
    });
    let mut failed = 0;
    for r in results {
        if let Err(e) = r {
            motfront::io::eprint_line(&format!(
                "motfront-gen: {}",
                motfront::error_report(e.as_ref())
            ));
            failed += 1;
        }
    }
    if !a.quiet {
        let dt = t0.elapsed().as_secs_f64();
        motfront::io::eprint_line(&format!(
            "motfront-gen: sampled {} in {dt:.2} s ({:.1} scenes/s)",
            count(a.scenes - failed, "scene"),
            (a.scenes - failed) as f64 / dt.max(1e-9)
        ));
    }
    if failed > 0 {
        anyhow::bail!("{} failed", count(failed, "scene"));
    }
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Generate(a) => generate(&a),
        Cmd::Preview { scene, out, frames } => {
            // The sheet is PNG data; another extension would mislabel it.
            if !out
                .extension()
                .is_some_and(|x| x.eq_ignore_ascii_case("png"))
            {
                anyhow::bail!(
                    "--out {}: the contact sheet is a PNG image; give a .png file name",
                    out.display()
                );
            }
            if !scene.join("scene.json").is_file() && motfront::io::is_dataset_root(&scene) {
                anyhow::bail!(
                    "{} is a dataset root; give one of its scene folders (e.g. {})",
                    scene.display(),
                    scene.join(motfront_gen::dataset::scene_name(0)).display()
                );
            }
            if let Some(d) = motfront::io::enclosing_scene(&out, false) {
                anyhow::bail!(
                    "--out {} lies in the scene folder {}, whose files it would replace or mix \
                     with; write it elsewhere",
                    out.display(),
                    d.display()
                );
            }
            motfront_gen::preview::write_preview(&scene, &out, frames)
                .with_context(|| format!("previewing {}", scene.display()))?;
            Ok(())
        }
        Cmd::Sample(a) => sample(&a),
        Cmd::Stats { dir } => {
            let st = motfront_gen::stats::dataset_stats(&dir)
                .with_context(|| format!("reading {}", dir.display()))?;
            motfront::io::print(&st.to_string())?;
            Ok(())
        }
        Cmd::Index(a) => index_cli::index(&a),
        Cmd::Config(c) => {
            motfront::io::print(&c.load()?.to_toml_string()?)?;
            Ok(())
        }
    }
}

/// Parses a whole number flag with a message that says what is wrong
/// (clap's own says "invalid digit found in string" for `-2`).
fn whole<T: std::str::FromStr>(s: &str) -> Result<T, String> {
    s.parse::<T>().map_err(|_| {
        if s.strip_prefix('-')
            .is_some_and(|d| d.parse::<u64>().is_ok())
        {
            format!("{s} is negative; expected a whole number of at least 0")
        } else {
            format!("`{s}` is not a whole number")
        }
    })
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of stdout went away (`motfront-gen stats | head`).
        Err(e) if motfront::is_closed_stdout(e.as_ref()) => ExitCode::SUCCESS,
        Err(e) => {
            motfront::io::eprint_line(&format!(
                "motfront-gen: {}",
                motfront::error_report(e.as_ref())
            ));
            let interrupted = e.chain().any(|c| {
                matches!(
                    c.downcast_ref::<motfront_gen::Error>(),
                    Some(motfront_gen::Error::Interrupted { .. })
                )
            });
            // 128 + SIGINT, as a shell reports a process Ctrl-C ended.
            if interrupted {
                ExitCode::from(130)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn whole_number_flags_say_what_is_wrong() {
        use clap::Parser;
        for (args, want) in [
            (
                &["g", "generate", "--out", "d", "--scenes", "-2"][..],
                "-2 is negative",
            ),
            (
                &["g", "generate", "--out", "d", "--scenes", "x"],
                "`x` is not a whole",
            ),
            (
                &[
                    "g", "sample", "--out", "d", "--scenes", "2", "--first", "-1",
                ],
                "-1 is negative",
            ),
        ] {
            let err = super::Cli::try_parse_from(args)
                .err()
                .map(|e| e.to_string());
            assert!(err.as_deref().is_some_and(|e| e.contains(want)), "{err:?}");
        }
    }

    #[test]
    fn every_subcommand_reads_negative_numbers_as_values() {
        for c in super::Cli::command().get_subcommands() {
            // `stats` and `config` take no number.
            if !matches!(c.get_name(), "stats" | "config") {
                assert!(c.is_allow_negative_numbers_set(), "{}", c.get_name());
            }
        }
    }
}
