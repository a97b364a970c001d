use std::path::PathBuf;

/// Everything that can go wrong in this crate.
///
/// Input errors name the file and, for CSV files, the 1-based line and the
/// column, so that a user can find the problem without a debugger.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An I/O failure on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A malformed tracks CSV file.
    #[error("{path}:{line}: column {column}: {message}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: usize,
        /// The column, as `N (name)` with a 1-based `N`, or the header.
        column: String,
        /// What was wrong.
        message: String,
    },
    /// An error from the dataset layer (reading ground truth from a dataset).
    #[error(transparent)]
    Dataset(#[from] motfront::Error),
    /// An evaluation setting out of range.
    #[error("invalid setting `{name}`: {message}")]
    Config {
        /// The setting.
        name: &'static str,
        /// What was wrong.
        message: String,
    },
    /// Inputs whose sizes do not agree (voxel grids of the wrong size, ...).
    #[error("{what}: {message}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// What was wrong.
        message: String,
    },
}

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
