//! The `mot` command line as a library, so that end-to-end tests can drive
//! it without spawning processes. Each subcommand lives in its own module.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod demo;
mod detect;
mod device;
mod eval;
mod eval_detector;
mod export_gt;
mod import;
mod inspect;
mod overlay;
mod track;
mod train;
mod train_centre;
mod train_detector;
mod train_rescorer;
mod train_voxel;

#[cfg(test)]
mod testutil;

/// 3D multi-object tracking of indoor RGB-D sequences.
#[derive(Debug, Parser)]
#[command(name = "mot", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Cmd {
    /// Validate a dataset root or one scene folder and print its statistics.
    Inspect(inspect::Args),
    /// Evaluate predictions: CLEAR-MOT, IDF1, a per-class table (per sequence too with --json).
    Eval(eval::Args),
    /// Score a detector on a generated dataset: box and mask AP50, recall, voxel IoU, NOCS L1, pose accuracy.
    EvalDetector(eval_detector::Args),
    /// Export a dataset's ground truth as a tracks CSV.
    ExportGt(export_gt::Args),
    /// Import a captured RGB-D sequence (TUM RGB-D, or RGB and depth folders) as a scene to track.
    Import(import::Args),
    /// Train a learned stage (`mot train tracker ...`).
    Train(train::Args),
    /// Track a dataset or a scene and write a tracks CSV.
    Track(track::Args),
    /// Draw a tracks CSV onto a scene's RGB frames: 3D boxes, ids and trails, one PNG per frame.
    Overlay(overlay::Args),
    /// Generate 5 scenes, track them with the default model and the baselines, print the MOTA table.
    Demo(demo::Args),
}

/// Runs a parsed command line. Returns the process exit code. The command
/// runs on a worker of rayon's global pool (`detector::on_pool`), where
/// candle's CPU kernels run: computing from the main thread would leave it
/// competing for the cores with the pool's spinning workers.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    detector::on_pool(|| run_here(cli))
}

fn run_here(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Inspect(a) => inspect::run(&a),
        Cmd::Eval(a) => eval::run(&a),
        Cmd::EvalDetector(a) => eval_detector::run(&a),
        Cmd::ExportGt(a) => export_gt::run(&a),
        Cmd::Import(a) => import::run(&a),
        Cmd::Train(a) => train::run(&a),
        Cmd::Track(a) => track::run(&a),
        Cmd::Overlay(a) => overlay::run(&a),
        Cmd::Demo(a) => demo::run(&a),
    }
}

/// `n` and the noun, plural unless `n` is 1: `count(1, "scene")` is
/// "1 scene", `count(2, "scene")` "2 scenes".
pub(crate) fn count(n: usize, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

/// Parses a count that must be at least 1 (`--epochs`): 0 would train
/// nothing and write no model, yet report success.
pub(crate) fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

/// Parses a positive, finite number (`--lr`): NaN, infinite, zero or
/// negative learning rates would train nothing or write NaN weights.
pub(crate) fn positive_finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a positive finite number")),
        Err(e) => Err(e.to_string()),
    }
}

/// Parses a finite number of at least 0 (`--weight-decay`).
pub(crate) fn non_negative_finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a finite number of at least 0")),
        Err(e) => Err(e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn counts_are_singular_only_for_one() {
        assert_eq!(super::count(1, "scene"), "1 scene");
        assert_eq!(super::count(0, "scene"), "0 scenes");
        assert_eq!(super::count(25, "frame"), "25 frames");
    }
}
