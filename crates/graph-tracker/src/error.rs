use std::path::PathBuf;

/// Everything that can go wrong in the tracker.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A dataset or model file failed to read or parse.
    #[error(transparent)]
    Format(#[from] motfront::Error),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// An I/O failure on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A configuration or input value that cannot be used.
    #[error("{context}: field `{field}`: {message}")]
    Invalid {
        /// The file or object the value came from.
        context: String,
        /// The offending field.
        field: String,
        /// What was wrong.
        message: String,
    },
    /// Training was stopped by the caller (e.g. Ctrl-C) before finishing;
    /// the checkpoint of the last completed epoch is kept.
    #[error("training interrupted after {completed} completed epoch(s), whose checkpoint (if any) is kept")]
    Interrupted {
        /// Epochs completed and saved (0: none).
        completed: usize,
    },
    /// The training loss, or a weight, became NaN or infinite (a learning
    /// rate too high for the data, say). Nothing of the diverging epoch was
    /// saved: the output folder keeps the last completed epoch's
    /// checkpoint and model, if any.
    #[error(
        "training diverged in epoch {epoch} (step {step}): {what}; nothing of this epoch was \
         saved, the folder keeps {completed} completed epoch(s) (a lower learning rate may \
         help, in a new folder: a resume would repeat the same steps)"
    )]
    Diverged {
        /// The epoch that diverged (1-based).
        epoch: usize,
        /// Optimiser steps taken before the non-finite value.
        step: usize,
        /// What became non-finite (`loss NaN`, `weight conv1.weight`).
        what: String,
        /// Epochs completed and saved (0: none).
        completed: usize,
    },
    /// A detection lacks an input the tracker needs.
    #[error("sequence `{sequence}`, frame {frame}, detection {index}: {message}")]
    Detection {
        /// Sequence name.
        sequence: String,
        /// Frame index.
        frame: usize,
        /// Position of the detection in the frame's list.
        index: usize,
        /// What was missing or wrong.
        message: String,
    },
}

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn invalid(
        context: impl Into<String>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            context: context.into(),
            field: field.into(),
            message: message.into(),
        }
    }
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
