//! The `mot` binary: glue over the library crates.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    match mot::run(mot::Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("mot: {e:#}");
            ExitCode::FAILURE
        }
    }
}
