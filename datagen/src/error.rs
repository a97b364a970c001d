use std::path::PathBuf;

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A dataset-format error (reading or writing scene files).
    #[error(transparent)]
    Format(#[from] motfront::Error),
    /// An I/O failure on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The run was stopped ([`crate::dataset::GenerateOptions::stop`])
    /// before every scene was written. The complete scenes are kept, and
    /// the same command generates the rest; `dataset.json` is written
    /// once all are complete.
    #[error(
        "interrupted: {complete} of {total} scenes are complete and kept; run the same \
         command again to generate the rest (dataset.json is written once all are)"
    )]
    Interrupted {
        /// Complete scenes of this run's shard, in the output folder.
        complete: usize,
        /// Scenes of this run's shard.
        total: usize,
    },
    /// A run option (a command-line flag: `--out`, `--scenes`, ...) that
    /// is out of range, or an output folder the run would damage.
    #[error("{flag}: {message}")]
    Option {
        /// The flag, as typed (`--out`).
        flag: String,
        /// What was wrong.
        message: String,
    },
    /// A configuration value that is out of range or malformed.
    #[error("config field `{field}`: {message}")]
    Config {
        /// The offending field.
        field: String,
        /// What was wrong.
        message: String,
    },
    /// An asset file that cannot be loaded.
    #[error("asset {path}: {message}")]
    Asset {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// A scene for which no room could be completed.
    #[error("scene {scene}: no complete scene after {attempts} rooms; last reason: {reason}")]
    Sampling {
        /// The scene index.
        scene: u64,
        /// Rooms tried.
        attempts: u32,
        /// Why the last room failed.
        reason: String,
    },
    /// A scene spec that cannot be rendered (inconsistent sizes, bad indices).
    #[error("scene spec field `{field}`: {message}")]
    Spec {
        /// The offending field (`assets[2].mesh.indices[17]`).
        field: String,
        /// What was wrong.
        message: String,
    },
}

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
