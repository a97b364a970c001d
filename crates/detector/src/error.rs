//! The crate's error type.

use std::path::PathBuf;

/// Errors of the detector crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration value is out of range or inconsistent.
    #[error("config field `{field}`: {message}")]
    Config {
        /// The offending field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// An input image or buffer has the wrong size.
    #[error("input `{field}`: {message}")]
    Input {
        /// The offending input.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A model folder is missing or incomplete.
    #[error("model {path:?}: {message}")]
    Model {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Reading or writing a file failed.
    #[error("{path:?}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file does not parse.
    #[error("{path:?}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// A dataset file is invalid.
    #[error(transparent)]
    Data(#[from] motfront::Error),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A pose-stage failure (the centre refiner's cues).
    #[error(transparent)]
    Pose(#[from] pose::Error),
    /// Training diverged: the loss or its gradient was NaN or infinite at
    /// [`crate::train::MAX_NON_FINITE_STEPS`] steps in a row (each was
    /// skipped, leaving the weights and BatchNorm statistics as they were),
    /// or a weight was found non-finite before a checkpoint. The output
    /// folder keeps its last checkpoint from before the error: none with a
    /// non-finite value is written.
    #[error(
        "training diverged at step {step}: {what}; nothing after the last checkpoint was saved \
         (a lower learning rate may help)"
    )]
    Diverged {
        /// The global step.
        step: u64,
        /// What was not finite.
        what: String,
    },
    /// Training was stopped by the caller (e.g. Ctrl-C); a checkpoint was saved.
    #[error("training interrupted at step {step}; checkpoint saved")]
    Interrupted {
        /// The global step of the saved checkpoint.
        step: u64,
    },
}

impl Error {
    pub(crate) fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Config {
            field: field.into(),
            message: message.into(),
        }
    }
    pub(crate) fn input(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Input {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
