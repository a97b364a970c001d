//! End-to-end tests of the mot toolchain, on tiny generated datasets.

mod eval_detector;
mod import;
mod inspect;
mod overlay;
mod shapes;
mod track;
mod train_centre;

/// Runs a `mot` command line in this process.
pub(crate) fn mot(args: &[&str]) -> anyhow::Result<std::process::ExitCode> {
    use clap::Parser;
    mot::run(mot::Cli::try_parse_from(args)?)
}
