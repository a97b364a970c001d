//! The crate's error type.

/// Everything that can go wrong in this crate.
///
/// Tensor ops return [`candle_core::Result`] so that they compose with
/// candle code; their shape errors wrap an [`Error::Shape`], whose message
/// names the op and the offending shapes.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Tensor shapes or op parameters that do not fit together.
    #[error("{op}: {msg}")]
    Shape {
        /// The op that rejected its input (`conv3d`, `roi_align`, ...).
        op: &'static str,
        /// What was wrong, with the shapes involved.
        msg: String,
    },
    /// An error from candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// A candle error wrapping an [`Error::Shape`] for `op`.
pub(crate) fn shape_err(op: &'static str, msg: impl Into<String>) -> candle_core::Error {
    candle_core::Error::wrap(Error::Shape {
        op,
        msg: msg.into(),
    })
}

/// Returns early with a shape error for `op`: `bail_shape!("conv3d", "...", args)`.
macro_rules! bail_shape {
    ($op:expr, $($arg:tt)*) => {
        return Err($crate::error::shape_err($op, format!($($arg)*)))
    };
}
pub(crate) use bail_shape;
