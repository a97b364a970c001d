/// Everything that can go wrong estimating a pose.
///
/// Degenerate geometry has its own variants, so that callers can tell "this
/// detection has no usable pose" from a programming error. No function of
/// this crate returns a NaN pose: it returns one of these instead.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Fewer correspondences than the fit needs.
    #[error("{stage}: {got} point pairs, at least {min} needed")]
    TooFewPoints {
        /// Which step ran out of points (`umeyama`, `outlier removal`, ...).
        stage: &'static str,
        /// Points available.
        got: usize,
        /// Points needed.
        min: usize,
    },
    /// All points of one cloud coincide: no scale or rotation is defined.
    #[error("{cloud} cloud has zero variance ({variance:.3e}): all points coincide")]
    ZeroVariance {
        /// `"nocs"` or `"observed"`.
        cloud: &'static str,
        /// Mean squared distance to the centroid.
        variance: f64,
    },
    /// The points lie on a line: the rotation about that line is free.
    #[error("points are collinear (singular values {singular_values:?}): rotation is not unique")]
    Collinear {
        /// Singular values of the cross-covariance, decreasing.
        singular_values: [f64; 3],
    },
    /// The best proper rotation is not unique: the cross-covariance has a
    /// negative determinant and its two smallest singular values are equal
    /// (for example the mirror image of an isotropic pattern, which only a
    /// reflection would fit). Coplanar sets never land here: with the
    /// determinant correction their rotation is unique.
    #[error(
        "rotation is not unique: reflected data with equal smallest singular values \
         {singular_values:?}"
    )]
    AmbiguousRotation {
        /// Singular values of the cross-covariance, decreasing.
        singular_values: [f64; 3],
    },
    /// The upright fit ([`crate::umeyama_upright`]) has no rotation about
    /// the up axis: the centred points have no spread across it in one of
    /// the clouds, or the clouds' spreads along it are anti-correlated so
    /// that no positive scale fits.
    #[error(
        "no upright rotation: horizontal cross term {horizontal:.3e}, vertical {vertical:.3e}"
    )]
    NoUprightRotation {
        /// Magnitude of the cross-covariance across the up axis.
        horizontal: f64,
        /// Cross-covariance along the up axis.
        vertical: f64,
    },
    /// A non-finite coordinate in the input.
    #[error("{cloud} point {index} is not finite")]
    NonFinite {
        /// `"nocs"` or `"observed"`.
        cloud: &'static str,
        /// Index of the point.
        index: usize,
    },
    /// The two clouds have different lengths.
    #[error("{nocs} NOCS points but {observed} observed points")]
    LengthMismatch {
        /// NOCS points.
        nocs: usize,
        /// Observed points.
        observed: usize,
    },
    /// RANSAC found too small a consensus: the detection has no pose.
    #[error(
        "no pose: inlier ratio {inlier_ratio:.3} ({inliers} of {points}) is below the minimum \
         {min_ratio}"
    )]
    NoPose {
        /// Fraction of points that agree with the best model.
        inlier_ratio: f64,
        /// Number of inliers.
        inliers: usize,
        /// Number of points after outlier removal.
        points: usize,
        /// The configured minimum ratio.
        min_ratio: f64,
    },
    /// Input buffers whose sizes disagree with the camera or the mask.
    #[error("input field `{field}`: {message}")]
    BadInput {
        /// The offending field of [`crate::PoseInput`] or of a tensor argument.
        field: &'static str,
        /// What was wrong.
        message: String,
    },
    /// A configuration value out of range.
    #[error("config field `{field}`: {message}")]
    BadConfig {
        /// The offending field.
        field: &'static str,
        /// What was wrong.
        message: String,
    },
    /// A tensor operation failed (differentiable path).
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn bad_input(field: &'static str, message: impl Into<String>) -> Self {
        Self::BadInput {
            field,
            message: message.into(),
        }
    }
    pub(crate) fn bad_config(field: &'static str, message: impl Into<String>) -> Self {
        Self::BadConfig {
            field,
            message: message.into(),
        }
    }
}
