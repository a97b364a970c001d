//! 7-DoF object pose (scale, rotation, translation) from a detection's NOCS
//! patch, depth and mask, after the paper's pipeline:
//!
//! 1. [`backproject`] the masked depth pixels to camera points `P_o` and
//!    their NOCS values to `P_n` (motfront conventions);
//! 2. statistical outlier removal on both clouds, pairs kept together
//!    ([`outlier`]);
//! 3. [`ransac`] with Umeyama hypotheses, an adaptive threshold, early stop,
//!    refit on the inliers, and [`Error::NoPose`] below an inlier ratio of
//!    0.1;
//! 4. [`umeyama`] with the reflection fix and typed degeneracy errors;
//! 5. the world pose through camera-to-world, with Euler and quaternion
//!    accessors ([`motfront::Pose`]);
//! 6. class [`Symmetry`] about NOCS Y (tables by default): the equivalent
//!    poses.
//!
//! [`diff`] is the same fit on candle tensors, batched and differentiable.
//!
//! ```
//! use motfront::geometry::upright_pose;
//! use nalgebra::{Point3, Vector3};
//!
//! // Corners of a box in NOCS and their observed positions.
//! let truth = upright_pose(Vector3::new(0.2, -0.1, -2.5), 0.4, 0.8);
//! let nocs: Vec<Point3<f64>> = (0..8)
//!     .map(|k| Point3::new(
//!         if k & 1 == 0 { -0.5 } else { 0.5 },
//!         if k & 2 == 0 { -0.3 } else { 0.3 },
//!         if k & 4 == 0 { -0.4 } else { 0.4 },
//!     ))
//!     .collect();
//! let observed: Vec<_> = nocs.iter().map(|p| truth.transform_point(p)).collect();
//! let (est, inliers, ratio) =
//!     pose::fit_correspondences(&nocs, &observed, &pose::PoseConfig::default()).unwrap();
//! assert!((est.scale - 0.8).abs() < 1e-9 && ratio == 1.0 && inliers.len() == 8);
//! ```

mod error;
mod estimate;
mod ransac;
mod symmetry;
mod umeyama;

pub mod diff;
pub mod outlier;

pub use error::{Error, Result};
pub use estimate::{
    backproject, estimate, fit_correspondences, fit_correspondences_upright, fit_for_camera,
    fit_with_fallback, fit_with_fallback_kept, instance_mask, Correspondences, NocsSource,
    PoseConfig, PoseEstimate, PoseInput, FIT_PAIRS,
};
pub use outlier::OutlierConfig;
pub use ransac::{ransac, ransac_upright, robust_spread, RansacConfig, RansacResult};
pub use symmetry::{Symmetry, SymmetryTable};
pub use umeyama::{
    umeyama, umeyama_subset, umeyama_upright, umeyama_upright_subset, Similarity, MIN_POINTS,
    SINGULAR_TOL,
};
