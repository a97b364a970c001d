//! Umeyama's closed-form 7-DoF similarity (f64, nalgebra).
//!
//! Finds `argmin_{c,R,t} Σ ‖oᵢ − (c R nᵢ + t)‖²` for paired NOCS points
//! `nᵢ` and observed points `oᵢ` (S. Umeyama, "Least-squares estimation of
//! transformation parameters between two point patterns", PAMI 1991), with
//! the determinant correction that keeps `R` a proper rotation.
//!
//! [`umeyama_upright`] is the same least-squares problem with the rotation
//! constrained to keep NOCS +Y (the object's up) along a given direction:
//! furniture stands upright, and with a gravity-aligned world the only
//! free rotation is the yaw about the up axis (5 DoF in all).

use motfront::Pose;
use nalgebra::{Matrix3, Point3, Rotation3, Unit, UnitQuaternion, Vector3};

use crate::{Error, Result};

/// Relative tolerance on singular values below which the rotation is
/// declared not unique (collinear points, or an ambiguous reflection).
pub const SINGULAR_TOL: f64 = 1e-9;

/// Fewest point pairs that define a similarity.
pub const MIN_POINTS: usize = 3;

/// A similarity as a matrix: `p ↦ a p + t` with `a = c R`. Cheap to apply
/// in inner loops; convert with [`Similarity::to_pose`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// Rotation `R`.
    pub rotation: Matrix3<f64>,
    /// Scale `c > 0`.
    pub scale: f64,
    /// Translation `t`.
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// Applies the similarity to a point.
    #[inline]
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * p.coords * self.scale + self.translation)
    }

    /// As a [`Pose`].
    pub fn to_pose(&self) -> Pose {
        let rot = Rotation3::from_matrix_unchecked(self.rotation);
        Pose::new(
            self.translation,
            UnitQuaternion::from_rotation_matrix(&rot),
            self.scale,
        )
    }

    /// From a [`Pose`].
    pub fn from_pose(pose: &Pose) -> Self {
        Self {
            rotation: pose.rotation.to_rotation_matrix().into_inner(),
            scale: pose.scale,
            translation: pose.translation,
        }
    }
}

/// Umeyama on all pairs. See [`umeyama_subset`].
///
/// ```
/// use nalgebra::{Point3, UnitQuaternion, Vector3};
/// let n = [[0.1, 0.2, 0.3], [-0.4, 0.1, 0.0], [0.2, -0.3, 0.1], [0.0, 0.0, -0.5]]
///     .map(|p| Point3::from(p));
/// let truth = motfront::Pose::new(Vector3::new(1.0, 2.0, -3.0), UnitQuaternion::new(Vector3::new(0.3, -1.0, 2.0)), 0.7);
/// let o = n.map(|p| truth.transform_point(&p));
/// let est = pose::umeyama(&n, &o).unwrap();
/// assert!((est.scale - 0.7).abs() < 1e-12);
/// assert!(est.rotation.angle_to(&truth.rotation) < 1e-12);
/// ```
pub fn umeyama(nocs: &[Point3<f64>], observed: &[Point3<f64>]) -> Result<Pose> {
    check_pairs(nocs, observed)?;
    fit(nocs, observed, 0..nocs.len()).map(|s| s.to_pose())
}

/// Umeyama on the pairs with indices `idx` (as a [`Similarity`], for
/// inner loops). Inputs must be finite and of equal length (not checked
/// beyond indexing).
///
/// Errors: [`Error::TooFewPoints`] below 3 pairs, [`Error::ZeroVariance`]
/// when either cloud collapses to a point, [`Error::Collinear`] when the
/// points lie on a line, [`Error::AmbiguousRotation`] when only a
/// reflection fits and two singular values tie. Coplanar sets are fine:
/// with the determinant correction their rotation is unique.
pub fn umeyama_subset(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    idx: &[usize],
) -> Result<Similarity> {
    fit(nocs, observed, idx.iter().copied())
}

/// The upright similarity: `argmin Σ ‖oᵢ − (c R nᵢ + t)‖²` over scale,
/// translation and the rotations `R` that map NOCS +Y onto `up` (a unit
/// vector in the observed points' frame, e.g. the world's +Z seen from the
/// camera). Closed form: with `R = Rot(up, ψ)·R₀`, where `R₀` is the
/// shortest rotation from +Y to `up`, and centred points `a = R₀(n − n̄)`,
/// `b = o − ō` split into their parts along `up` (`∥`) and across it
/// (`⊥`), `ψ = atan2(Σ b⊥·(up × a⊥), Σ b⊥·a⊥)`,
/// `c = (Σ a∥·b∥ + |(Σ b⊥·a⊥, Σ b⊥·(up × a⊥))|) / Σ ‖a‖²` and
/// `t = ō − c R n̄`.
///
/// ```
/// use nalgebra::{Point3, Unit, UnitQuaternion, Vector3};
/// let n = [[0.1, 0.2, 0.3], [-0.4, 0.1, 0.0], [0.2, -0.3, 0.1], [0.0, 0.0, -0.5]]
///     .map(|p| Point3::from(p));
/// // An upright object in a Z-up world: R = Rz(yaw) · Rx(90°).
/// let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.8)
///     * UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
/// let truth = motfront::Pose::new(Vector3::new(1.0, 2.0, 0.4), rot, 0.7);
/// let o = n.map(|p| truth.transform_point(&p));
/// let est = pose::umeyama_upright(&n, &o, &Vector3::z_axis()).unwrap();
/// assert!((est.scale - 0.7).abs() < 1e-12);
/// assert!(est.rotation.angle_to(&truth.rotation) < 1e-12);
/// ```
///
/// Errors: as [`umeyama`] for mismatched, non-finite or too few pairs and
/// coinciding points; [`Error::BadInput`] when `up` is not a finite unit
/// vector; [`Error::NoUprightRotation`] when no rotation about `up` or no
/// positive scale is defined.
pub fn umeyama_upright(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    up: &Unit<Vector3<f64>>,
) -> Result<Pose> {
    check_pairs(nocs, observed)?;
    check_up(up)?;
    fit_upright(nocs, observed, 0..nocs.len(), up).map(|s| s.to_pose())
}

/// [`umeyama_upright`] on the pairs with indices `idx`, for inner loops
/// (inputs checked as in [`umeyama_subset`]; `up` is not checked).
pub fn umeyama_upright_subset(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    idx: &[usize],
    up: &Unit<Vector3<f64>>,
) -> Result<Similarity> {
    fit_upright(nocs, observed, idx.iter().copied(), up)
}

/// [`umeyama_upright_subset`] about `up` when given, else
/// [`umeyama_subset`]: the one place the pipeline picks its model.
pub(crate) fn fit_subset(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    idx: &[usize],
    up: Option<&Unit<Vector3<f64>>>,
) -> Result<Similarity> {
    match up {
        Some(u) => umeyama_upright_subset(nocs, observed, idx, u),
        None => umeyama_subset(nocs, observed, idx),
    }
}

/// Errors unless `up` is a finite unit vector.
pub(crate) fn check_up(up: &Unit<Vector3<f64>>) -> Result<()> {
    let n = up.norm();
    if up.iter().all(|v| v.is_finite()) && (n - 1.0).abs() < 1e-9 {
        Ok(())
    } else {
        Err(Error::bad_input(
            "up",
            format!("{:?} is not a finite unit vector", up.as_ref()),
        ))
    }
}

/// The shortest rotation taking NOCS +Y to `up` (a half turn about X when
/// `up` is −Y).
fn align_y(up: &Unit<Vector3<f64>>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::y(), up).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    })
}

fn fit_upright<I>(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    idx: I,
    up: &Unit<Vector3<f64>>,
) -> Result<Similarity>
where
    I: Iterator<Item = usize> + Clone,
{
    let mo = moments(nocs, observed, idx, "umeyama (upright)")?;
    let r0 = align_y(up).to_rotation_matrix().into_inner();
    let u = up.into_inner();
    // With M = S R₀ᵀ (= mean of b aᵀ), the sums along and across `up` are
    // Σ a∥b∥ = uᵀMu, Σ b·a⊥ = tr M − uᵀMu and Σ b·(u × a⊥) = tr([u]ₓ Mᵀ).
    let m = mo.sigma * r0.transpose();
    let par = u.dot(&(m * u));
    let cos_t = m.trace() - par;
    let sin_t = (u.cross_matrix() * m.transpose()).trace();
    let horizontal = cos_t.hypot(sin_t);
    let scale = (par + horizontal) / mo.var_n;
    if horizontal <= SINGULAR_TOL * (mo.var_n * mo.var_o).sqrt()
        || scale <= 0.0
        || !scale.is_finite()
    {
        return Err(Error::NoUprightRotation {
            horizontal,
            vertical: par,
        });
    }
    let yaw = Rotation3::from_axis_angle(up, sin_t.atan2(cos_t)).into_inner();
    let rotation = yaw * r0;
    let translation = mo.mu_o - rotation * mo.mu_n * scale;
    Ok(Similarity {
        rotation,
        scale,
        translation,
    })
}

/// Errors unless the two clouds have the same length and finite points.
pub(crate) fn check_pairs(nocs: &[Point3<f64>], observed: &[Point3<f64>]) -> Result<()> {
    if nocs.len() != observed.len() {
        return Err(Error::LengthMismatch {
            nocs: nocs.len(),
            observed: observed.len(),
        });
    }
    check_finite(nocs, "nocs")?;
    check_finite(observed, "observed")
}

fn check_finite(pts: &[Point3<f64>], cloud: &'static str) -> Result<()> {
    match pts
        .iter()
        .position(|p| !p.coords.iter().all(|v| v.is_finite()))
    {
        Some(index) => Err(Error::NonFinite { cloud, index }),
        None => Ok(()),
    }
}

/// Means, mean squared spreads and the mean cross-covariance
/// `S = mean of (o − ō)(n − n̄)ᵀ` of the pairs `idx`, shared by both fits.
struct Moments {
    mu_n: Vector3<f64>,
    mu_o: Vector3<f64>,
    var_n: f64,
    var_o: f64,
    sigma: Matrix3<f64>,
}

/// The [`Moments`] of the pairs `idx`; errors on fewer than [`MIN_POINTS`]
/// pairs (naming `stage`) and on a cloud whose points all coincide.
fn moments<I>(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    idx: I,
    stage: &'static str,
) -> Result<Moments>
where
    I: Iterator<Item = usize> + Clone,
{
    let n = idx.clone().count();
    if n < MIN_POINTS {
        return Err(Error::TooFewPoints {
            stage,
            got: n,
            min: MIN_POINTS,
        });
    }
    let inv_n = 1.0 / n as f64;
    let (mut mu_n, mut mu_o) = (Vector3::zeros(), Vector3::zeros());
    for i in idx.clone() {
        mu_n += nocs[i].coords;
        mu_o += observed[i].coords;
    }
    mu_n *= inv_n;
    mu_o *= inv_n;
    let (mut var_n, mut var_o) = (0.0, 0.0);
    let mut sigma = Matrix3::zeros();
    for i in idx {
        let a = nocs[i].coords - mu_n;
        let b = observed[i].coords - mu_o;
        var_n += a.norm_squared();
        var_o += b.norm_squared();
        sigma += b * a.transpose();
    }
    var_n *= inv_n;
    var_o *= inv_n;
    sigma *= inv_n;
    // Identical points leave only rounding noise of the centroid.
    let zero_var = |var: f64, mu: &Vector3<f64>| var <= (1e-12 * (1.0 + mu.norm())).powi(2);
    if zero_var(var_n, &mu_n) {
        return Err(Error::ZeroVariance {
            cloud: "nocs",
            variance: var_n,
        });
    }
    if zero_var(var_o, &mu_o) {
        return Err(Error::ZeroVariance {
            cloud: "observed",
            variance: var_o,
        });
    }
    Ok(Moments {
        mu_n,
        mu_o,
        var_n,
        var_o,
        sigma,
    })
}

fn fit<I>(nocs: &[Point3<f64>], observed: &[Point3<f64>], idx: I) -> Result<Similarity>
where
    I: Iterator<Item = usize> + Clone,
{
    let Moments {
        mu_n,
        mu_o,
        var_n,
        var_o,
        sigma,
    } = moments(nocs, observed, idx, "umeyama")?;
    let svd = sigma.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(Error::Collinear {
            singular_values: [0.0; 3],
        });
    };
    // Sort singular values (and vectors) in decreasing order.
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let d = Vector3::new(
        svd.singular_values[order[0]],
        svd.singular_values[order[1]],
        svd.singular_values[order[2]],
    );
    let u = Matrix3::from_columns(&[u.column(order[0]), u.column(order[1]), u.column(order[2])]);
    let v_t = Matrix3::from_rows(&[v_t.row(order[0]), v_t.row(order[1]), v_t.row(order[2])]);
    let singular_values = [d.x, d.y, d.z];
    if d.x.is_nan() || d.x <= 0.0 || d.y <= SINGULAR_TOL * d.x {
        return Err(Error::Collinear { singular_values });
    }
    let reflect = u.determinant() * v_t.determinant() < 0.0;
    if reflect && d.y - d.z <= SINGULAR_TOL * d.x {
        return Err(Error::AmbiguousRotation { singular_values });
    }
    let s = if reflect { -1.0 } else { 1.0 };
    let rotation = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, s)) * v_t;
    let scale = (d.x + d.y + s * d.z) / var_n;
    let translation = mu_o - rotation * mu_n * scale;
    if !scale.is_finite() || scale <= 0.0 || !translation.iter().all(|v| v.is_finite()) {
        return Err(Error::ZeroVariance {
            cloud: "observed",
            variance: var_o,
        });
    }
    Ok(Similarity {
        rotation,
        scale,
        translation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pts(v: &[[f64; 3]]) -> Vec<Point3<f64>> {
        v.iter().map(|p| Point3::from(*p)).collect()
    }

    #[test]
    fn coplanar_sets_have_a_unique_rotation() {
        // A front face of a box: every NOCS point has z = 0.5.
        let n = pts(&[
            [0.1, 0.2, 0.5],
            [-0.3, 0.1, 0.5],
            [0.2, -0.4, 0.5],
            [-0.1, -0.1, 0.5],
        ]);
        let truth = Pose::new(
            Vector3::new(0.5, -1.0, 2.0),
            UnitQuaternion::new(Vector3::new(0.4, 2.0, -0.3)),
            1.7,
        );
        let o: Vec<_> = n.iter().map(|p| truth.transform_point(p)).collect();
        let est = umeyama(&n, &o).unwrap();
        assert!(est.rotation.angle_to(&truth.rotation) < 1e-10);
        assert!((est.scale - 1.7).abs() < 1e-10);
        assert!((est.translation - truth.translation).norm() < 1e-10);
    }

    #[test]
    fn singular_values_are_reported_sorted() {
        let n = pts(&[
            [0.0, 0.0, 0.0],
            [0.1, 0.0, 0.0],
            [0.2, 0.0, 0.0],
            [0.3, 0.0, 0.0],
        ]);
        let o: Vec<_> = n.iter().map(|p| Point3::new(p.x, p.x * 2.0, 1.0)).collect();
        match umeyama(&n, &o) {
            Err(Error::Collinear {
                singular_values: [a, b, c],
            }) => {
                assert!(a >= b && b >= c && a > 0.0, "{a} {b} {c}")
            }
            other => panic!("expected Collinear, got {other:?}"),
        }
    }
}
