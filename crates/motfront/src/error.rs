use std::path::PathBuf;

/// Everything that can go wrong reading or writing the dataset format.
///
/// Every variant names the file, and where it applies the field, so that a
/// user can find the problem without a debugger.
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
    /// A JSON document that does not parse or does not match the schema.
    #[error("{path}: field `{field}`: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON path of the offending field (`frames[3].objects[0].location`).
        field: String,
        /// What was wrong.
        message: String,
    },
    /// An image (PNG or EXR) that cannot be decoded or has the wrong layout.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// Data that parses but violates the format's rules.
    #[error("{path}: field `{field}`: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The offending field, or pixel, or entry.
        field: String,
        /// What was wrong.
        message: String,
    },
    /// An unknown class name.
    #[error("unknown class `{name}`; valid classes are: {valid}")]
    UnknownClass {
        /// The name given.
        name: String,
        /// The valid names, comma separated.
        valid: String,
    },
    /// A 4x4 matrix that is not a similarity transform.
    #[error("matrix is not a similarity transform: {0}")]
    NotSimilarity(String),
}

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn invalid(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            path: path.into(),
            field: field.into(),
            message: message.into(),
        }
    }
    pub(crate) fn image(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Image {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// An error and its causes on one line, joined by `": "`, for a binary's
/// final message.
///
/// The crates' errors print their source in their own message (`{path}:
/// {source}`), so that `to_string()` alone is complete, and also return it
/// from `source()`. Walking the chain as anyhow's `{:#}` does would then
/// print each such cause twice; here a cause is left out when the message
/// so far already ends with it.
///
/// `mot` and `motfront-gen` print their errors with it.
pub fn error_report(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let msg = c.to_string();
        if !msg.is_empty() && !out.ends_with(&msg) {
            out.push_str(": ");
            out.push_str(&msg);
        }
        cause = c.source();
    }
    out
}

/// Whether `e` or one of its causes is [`crate::io::print`]'s closed
/// standard output: its reader went away (`mot eval | head`). The binaries
/// then end quietly with the exit code the command had come to, as `head`'s
/// writers expect, instead of panicking (`println!`) or reporting an
/// error. Any other broken pipe is an ordinary error.
pub fn is_closed_stdout(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cause = Some(e);
    while let Some(c) = cause {
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::BrokenPipe
                && io
                    .get_ref()
                    .is_some_and(|i| i.downcast_ref::<crate::io::StdoutClosed>().is_some())
            {
                return true;
            }
        }
        cause = c.source();
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_closed_stdout_is_found_through_the_causes_and_no_other_pipe_is() {
        use std::io::ErrorKind::BrokenPipe;
        let closed = || std::io::Error::new(BrokenPipe, crate::io::StdoutClosed);
        assert!(is_closed_stdout(&closed()));
        assert!(is_closed_stdout(&Error::io("stdout", closed())));
        let other_pipe = Error::io("fifo", std::io::Error::new(BrokenPipe, "Broken pipe"));
        assert!(!is_closed_stdout(&other_pipe));
        let other = Error::io(
            "x",
            std::io::Error::new(std::io::ErrorKind::NotFound, "gone"),
        );
        assert!(!is_closed_stdout(&other));
        assert!(!is_closed_stdout(&Error::invalid("a", "b", "c")));
    }

    #[test]
    fn report_prints_each_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let e = Error::io("/tmp/x.csv", io);
        assert_eq!(e.to_string(), "/tmp/x.csv: No such file");
        assert_eq!(error_report(&e), "/tmp/x.csv: No such file");
        // A wrapper whose message does not include its cause keeps it.
        #[derive(Debug)]
        struct Ctx(Error);
        impl std::fmt::Display for Ctx {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("reading predictions")
            }
        }
        impl std::error::Error for Ctx {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.0)
            }
        }
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let c = Ctx(Error::io("/tmp/x.csv", io));
        assert_eq!(
            error_report(&c),
            "reading predictions: /tmp/x.csv: No such file"
        );
    }
}
