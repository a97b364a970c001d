//! `mot inspect`.

use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `mot inspect`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A dataset root (with `dataset.json`), one scene folder, or a folder of scene folders.
    pub path: PathBuf,
}

/// Validates and prints the report; fails (exit 1) on any problem.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let report = motfront::validate::inspect(&a.path);
    let code = if report.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    };
    crate::finish(&report.to_string(), code)
}
