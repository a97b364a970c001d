//! Differentiable, batched 7-DoF Umeyama on candle tensors.
//!
//! candle has no SVD, so the rotation comes from Horn's quaternion method:
//! the best rotation `R` maximises `tr(R M)` for the weighted
//! cross-covariance `M = Σ wᵢ aᵢ bᵢᵀ` of the centred NOCS points `aᵢ` and
//! observed points `bᵢ`, and its quaternion `q` is the top eigenvector of a
//! 4×4 symmetric matrix `N(M)` (Horn 1987). We never form `q` itself: `R` is
//! linear in the projector `q qᵀ`, which we reach by **repeated squaring**
//! of the shifted, normalised matrix `X₀ = (I + N/s)/4`
//! (`s = √3 ‖M‖_F ≥ |λ|`, so `X₀` is positive semi-definite with trace 1):
//! `X ← X² / tr(X²)`, `K` times. After `K` squarings `X ≈ X₀^(2^K)/tr`,
//! which converges to `q qᵀ` with error `ρ^(2^K)`, where `ρ < 1` is the
//! ratio of the two largest eigenvalues of `X₀`. The default `K = 20`
//! drives any relative eigengap above about 1e-5 to machine precision.
//!
//! Why this method (see also `docs/pose.md`):
//! - it is a fixed chain of 4×4 products, sums and one square root,
//!   all of which candle differentiates, on every device and dtype;
//! - it always yields a proper rotation: the reflection case of Umeyama's
//!   SVD (the determinant correction) is built in, because Horn's method
//!   maximises over rotations only, whereas polar iteration returns the
//!   orthogonal factor and needs a separate, non-smooth fix when
//!   `det M < 0`;
//! - `q qᵀ` is sign-free, so there is no eigenvector sign or pivot choice
//!   to break the gradient;
//! - it degrades gracefully: at a vanishing eigengap (collinear points)
//!   the truncated iteration stays finite, where an analytic SVD backward
//!   divides by `σᵢ − σⱼ`.
//!
//! Weights `wᵢ ≥ 0` select points: padding and RANSAC outliers get 0, so
//! detections with different numbers of points share one batch and the
//! gradient flows only through the inliers chosen by the non-differentiable
//! pipeline ([`crate::estimate`]).

use candle_core::{DType, Device, Tensor};
use motfront::Pose;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use crate::symmetry::Symmetry;
use crate::{Error, Result};

/// Parameters of [`umeyama_batched_with`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiffConfig {
    /// Repeated squarings of the 4×4 matrix (effective power `2^K`).
    /// Default 20.
    pub squarings: usize,
    /// Regulariser added to the weight sum, the NOCS variance and the
    /// squared shift, so that empty rows and collapsed clouds give finite
    /// values and gradients. Default 1e-12.
    pub eps: f64,
}

impl Default for DiffConfig {
    fn default() -> Self {
        Self {
            squarings: 20,
            eps: 1e-12,
        }
    }
}

/// A batch of similarities `o ≈ c R n + t`.
///
/// # Shapes
/// - `rotation`: `(B, 3, 3)`
/// - `scale`: `(B,)`
/// - `translation`: `(B, 3)`
#[derive(Clone, Debug)]
pub struct DiffPose {
    /// Rotations `R`.
    pub rotation: Tensor,
    /// Scales `c`.
    pub scale: Tensor,
    /// Translations `t`.
    pub translation: Tensor,
}

impl DiffPose {
    /// The poses as f64 [`Pose`]s (detached; the rotation is projected to
    /// the nearest rotation, a no-op once the iteration has converged).
    pub fn to_poses(&self) -> Result<Vec<Pose>> {
        let r: Vec<Vec<Vec<f64>>> = self.rotation.to_dtype(DType::F64)?.to_vec3()?;
        let c: Vec<f64> = self.scale.to_dtype(DType::F64)?.to_vec1()?;
        let t: Vec<Vec<f64>> = self.translation.to_dtype(DType::F64)?.to_vec2()?;
        Ok((0..c.len())
            .map(|b| {
                let m = Matrix3::from_fn(|i, j| r[b][i][j]);
                let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m));
                Pose::new(Vector3::new(t[b][0], t[b][1], t[b][2]), q, c[b])
            })
            .collect())
    }
}

/// Padded point pairs ready for [`umeyama_batched`].
///
/// # Shapes
/// - `nocs`, `observed`: `(B, N, 3)`, `N` the longest detection's count
/// - `weights`: `(B, N)`, 1 for real pairs, 0 for padding
#[derive(Clone, Debug)]
pub struct PackedBatch {
    /// NOCS points.
    pub nocs: Tensor,
    /// Observed (camera) points.
    pub observed: Tensor,
    /// Point weights.
    pub weights: Tensor,
}

/// One detection's paired points: `(nocs, observed)`, of equal length.
pub type PointPairs<'a> = (&'a [Point3<f64>], &'a [Point3<f64>]);

/// Pads detections of different sizes into one batch (zero weights on the
/// padding). Each item is `(nocs, observed)` of equal length, typically a
/// [`crate::PoseEstimate`]'s inlier pairs.
pub fn pack(items: &[PointPairs<'_>], dtype: DType, device: &Device) -> Result<PackedBatch> {
    let b = items.len();
    let n = items.iter().map(|(a, _)| a.len()).max().unwrap_or(0).max(1);
    let mut nocs = vec![0.0f64; b * n * 3];
    let mut obs = vec![0.0f64; b * n * 3];
    let mut w = vec![0.0f64; b * n];
    for (bi, (a, o)) in items.iter().enumerate() {
        if a.len() != o.len() {
            return Err(Error::LengthMismatch {
                nocs: a.len(),
                observed: o.len(),
            });
        }
        for (i, (p, q)) in a.iter().zip(o.iter()).enumerate() {
            let base = (bi * n + i) * 3;
            nocs[base..base + 3].copy_from_slice(&[p.x, p.y, p.z]);
            obs[base..base + 3].copy_from_slice(&[q.x, q.y, q.z]);
            w[bi * n + i] = 1.0;
        }
    }
    Ok(PackedBatch {
        nocs: Tensor::from_vec(nocs, (b, n, 3), device)?.to_dtype(dtype)?,
        observed: Tensor::from_vec(obs, (b, n, 3), device)?.to_dtype(dtype)?,
        weights: Tensor::from_vec(w, (b, n), device)?.to_dtype(dtype)?,
    })
}

/// [`umeyama_batched_with`] with the default [`DiffConfig`].
pub fn umeyama_batched(nocs: &Tensor, observed: &Tensor, weights: &Tensor) -> Result<DiffPose> {
    umeyama_batched_with(nocs, observed, weights, &DiffConfig::default())
}

/// The weighted similarity `argmin Σ wᵢ ‖oᵢ − (c R nᵢ + t)‖²` for each
/// detection of a batch, differentiable with respect to every input.
///
/// # Shapes
/// - `nocs`, `observed`: `(B, N, 3)`, f32 or f64
/// - `weights`: `(B, N)`, same dtype, ≥ 0 (0 masks a point out)
///
/// With 0/1 weights it equals [`crate::umeyama`] on the selected points.
/// It does not report degeneracy: collinear or collapsed input gives finite
/// but meaningless values (check with the f64 path first).
pub fn umeyama_batched_with(
    nocs: &Tensor,
    observed: &Tensor,
    weights: &Tensor,
    cfg: &DiffConfig,
) -> Result<DiffPose> {
    let (b, n, three) = nocs.dims3().map_err(|_| {
        Error::bad_input(
            "nocs",
            format!("shape {:?}, expected (B, N, 3)", nocs.dims()),
        )
    })?;
    if three != 3 || observed.dims() != nocs.dims() {
        return Err(Error::bad_input(
            "observed",
            format!(
                "nocs {:?} and observed {:?} must both be (B, N, 3)",
                nocs.dims(),
                observed.dims()
            ),
        ));
    }
    if weights.dims() != [b, n] {
        return Err(Error::bad_input(
            "weights",
            format!("shape {:?}, expected ({b}, {n})", weights.dims()),
        ));
    }
    let dtype = nocs.dtype();
    if !matches!(dtype, DType::F32 | DType::F64)
        || observed.dtype() != dtype
        || weights.dtype() != dtype
    {
        return Err(Error::bad_input(
            "nocs",
            "tensors must all be f32 or all f64".to_string(),
        ));
    }
    let dev = nocs.device();
    let eps = cfg.eps;

    let w = weights.unsqueeze(2)?; // (B, N, 1)
    let wsum = w.sum_keepdim(1)?.affine(1.0, eps)?; // (B, 1, 1)
    let wn = w.broadcast_div(&wsum)?;
    let mu_n = nocs.broadcast_mul(&wn)?.sum_keepdim(1)?; // (B, 1, 3)
    let mu_o = observed.broadcast_mul(&wn)?.sum_keepdim(1)?;
    let a = nocs.broadcast_sub(&mu_n)?;
    let bo = observed.broadcast_sub(&mu_o)?;
    let var_n = a.sqr()?.broadcast_mul(&wn)?.sum((1, 2))?; // (B,)
                                                           // (B, 3, 3): Σ w a bᵀ. Batched products of tiny matrices are broadcast
                                                           // multiplies and sums: a batched matmul costs one GEMM call per item.
    let m = a
        .broadcast_mul(&wn)?
        .unsqueeze(3)?
        .broadcast_mul(&bo.unsqueeze(2)?)?
        .sum(1)?;

    // Horn's matrix, linear in M.
    let horn = constant(&HORN, (9, 16), dtype, dev)?;
    let nmat = m.reshape((b, 9))?.matmul(&horn)?.reshape((b, 4, 4))?;
    let s = m
        .sqr()?
        .sum((1, 2))?
        .affine(3.0, eps * eps)?
        .sqrt()?
        .reshape((b, 1, 1))?;
    let eye = Tensor::eye(4, dtype, dev)?.unsqueeze(0)?;
    let mut x = nmat
        .broadcast_div(&s)?
        .broadcast_add(&eye)?
        .affine(0.25, 0.0)?;
    for _ in 0..cfg.squarings {
        let x2 = bmm(&x, &x)?;
        let tr = x2.broadcast_mul(&eye)?.sum_keepdim((1, 2))?;
        x = x2.broadcast_div(&tr)?;
    }
    // R is linear in the projector q qᵀ.
    let quat = constant(&QUAT_TO_R, (16, 9), dtype, dev)?;
    let rotation = x.reshape((b, 16))?.matmul(&quat)?.reshape((b, 3, 3))?;
    // c = tr(R M) / var_n; t = μ_o − c R μ_n.
    let tr_rm = rotation.mul(&m.transpose(1, 2)?)?.sum((1, 2))?;
    let scale = tr_rm.div(&var_n.affine(1.0, eps)?)?;
    let r_mu = rotation.broadcast_mul(&mu_n)?.sum(2)?; // (B, 3)
    let translation = mu_o
        .squeeze(1)?
        .sub(&r_mu.broadcast_mul(&scale.unsqueeze(1)?)?)?;
    Ok(DiffPose {
        rotation,
        scale,
        translation,
    })
}

/// The NOCS-frame symmetry rotations of `symmetry` as a `(K, 3, 3)` tensor,
/// identity first: a rotation loss takes the minimum of
/// `loss(R_pred, R_gt · S_k)` over `k`, as the paper does for tables.
pub fn symmetry_rotations(symmetry: Symmetry, dtype: DType, device: &Device) -> Result<Tensor> {
    let rots = symmetry.rotations();
    let mut v = Vec::with_capacity(rots.len() * 9);
    for r in &rots {
        let m = r.to_rotation_matrix().into_inner();
        for i in 0..3 {
            for j in 0..3 {
                v.push(m[(i, j)]);
            }
        }
    }
    Ok(Tensor::from_vec(v, (rots.len(), 3, 3), device)?.to_dtype(dtype)?)
}

/// Batched `a b` for tiny matrices: `(B, I, K) × (B, K, J) → (B, I, J)`.
fn bmm(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    a.unsqueeze(3)?.broadcast_mul(&b.unsqueeze(1)?)?.sum(2)
}

fn constant(
    entries: &[(usize, usize, f64)],
    shape: (usize, usize),
    dtype: DType,
    dev: &Device,
) -> Result<Tensor> {
    let mut v = vec![0.0f64; shape.0 * shape.1];
    for &(r, c, x) in entries {
        v[r * shape.1 + c] += x;
    }
    Ok(Tensor::from_vec(v, shape, dev)?.to_dtype(dtype)?)
}

// Index helpers: M[i][j] is at 3i + j (x = 0, y = 1, z = 2); a 4×4 entry
// (r, c) is at 4r + c (quaternion order w, x, y, z).
const fn mi(i: usize, j: usize) -> usize {
    3 * i + j
}
const fn ni(r: usize, c: usize) -> usize {
    4 * r + c
}

/// `(M index, N index, coefficient)` of Horn's matrix `N(M)`:
/// `q ᵀ N q = tr(R(q) M)`.
const HORN: [(usize, usize, f64); 36] = {
    const X: usize = 0;
    const Y: usize = 1;
    const Z: usize = 2;
    [
        // N00 = Sxx + Syy + Szz
        (mi(X, X), ni(0, 0), 1.0),
        (mi(Y, Y), ni(0, 0), 1.0),
        (mi(Z, Z), ni(0, 0), 1.0),
        // N11 = Sxx − Syy − Szz
        (mi(X, X), ni(1, 1), 1.0),
        (mi(Y, Y), ni(1, 1), -1.0),
        (mi(Z, Z), ni(1, 1), -1.0),
        // N22 = −Sxx + Syy − Szz
        (mi(X, X), ni(2, 2), -1.0),
        (mi(Y, Y), ni(2, 2), 1.0),
        (mi(Z, Z), ni(2, 2), -1.0),
        // N33 = −Sxx − Syy + Szz
        (mi(X, X), ni(3, 3), -1.0),
        (mi(Y, Y), ni(3, 3), -1.0),
        (mi(Z, Z), ni(3, 3), 1.0),
        // N01 = N10 = Syz − Szy
        (mi(Y, Z), ni(0, 1), 1.0),
        (mi(Z, Y), ni(0, 1), -1.0),
        (mi(Y, Z), ni(1, 0), 1.0),
        (mi(Z, Y), ni(1, 0), -1.0),
        // N02 = N20 = Szx − Sxz
        (mi(Z, X), ni(0, 2), 1.0),
        (mi(X, Z), ni(0, 2), -1.0),
        (mi(Z, X), ni(2, 0), 1.0),
        (mi(X, Z), ni(2, 0), -1.0),
        // N03 = N30 = Sxy − Syx
        (mi(X, Y), ni(0, 3), 1.0),
        (mi(Y, X), ni(0, 3), -1.0),
        (mi(X, Y), ni(3, 0), 1.0),
        (mi(Y, X), ni(3, 0), -1.0),
        // N12 = N21 = Sxy + Syx
        (mi(X, Y), ni(1, 2), 1.0),
        (mi(Y, X), ni(1, 2), 1.0),
        (mi(X, Y), ni(2, 1), 1.0),
        (mi(Y, X), ni(2, 1), 1.0),
        // N13 = N31 = Szx + Sxz
        (mi(Z, X), ni(1, 3), 1.0),
        (mi(X, Z), ni(1, 3), 1.0),
        (mi(Z, X), ni(3, 1), 1.0),
        (mi(X, Z), ni(3, 1), 1.0),
        // N23 = N32 = Syz + Szy
        (mi(Y, Z), ni(2, 3), 1.0),
        (mi(Z, Y), ni(2, 3), 1.0),
        (mi(Y, Z), ni(3, 2), 1.0),
        (mi(Z, Y), ni(3, 2), 1.0),
    ]
};

/// `(P index, R index, coefficient)` of the rotation matrix as a linear
/// function of `P = q qᵀ` (`q = (w, x, y, z)`, `|q| = 1`). Off-diagonal
/// products use both symmetric entries, so the map is symmetric in `P`.
const QUAT_TO_R: [(usize, usize, f64); 36] = {
    const W: usize = 0;
    const X: usize = 1;
    const Y: usize = 2;
    const Z: usize = 3;
    [
        // R00 = ww + xx − yy − zz
        (ni(W, W), mi(0, 0), 1.0),
        (ni(X, X), mi(0, 0), 1.0),
        (ni(Y, Y), mi(0, 0), -1.0),
        (ni(Z, Z), mi(0, 0), -1.0),
        // R11 = ww − xx + yy − zz
        (ni(W, W), mi(1, 1), 1.0),
        (ni(X, X), mi(1, 1), -1.0),
        (ni(Y, Y), mi(1, 1), 1.0),
        (ni(Z, Z), mi(1, 1), -1.0),
        // R22 = ww − xx − yy + zz
        (ni(W, W), mi(2, 2), 1.0),
        (ni(X, X), mi(2, 2), -1.0),
        (ni(Y, Y), mi(2, 2), -1.0),
        (ni(Z, Z), mi(2, 2), 1.0),
        // R01 = 2(xy − wz)
        (ni(X, Y), mi(0, 1), 1.0),
        (ni(Y, X), mi(0, 1), 1.0),
        (ni(W, Z), mi(0, 1), -1.0),
        (ni(Z, W), mi(0, 1), -1.0),
        // R10 = 2(xy + wz)
        (ni(X, Y), mi(1, 0), 1.0),
        (ni(Y, X), mi(1, 0), 1.0),
        (ni(W, Z), mi(1, 0), 1.0),
        (ni(Z, W), mi(1, 0), 1.0),
        // R02 = 2(xz + wy)
        (ni(X, Z), mi(0, 2), 1.0),
        (ni(Z, X), mi(0, 2), 1.0),
        (ni(W, Y), mi(0, 2), 1.0),
        (ni(Y, W), mi(0, 2), 1.0),
        // R20 = 2(xz − wy)
        (ni(X, Z), mi(2, 0), 1.0),
        (ni(Z, X), mi(2, 0), 1.0),
        (ni(W, Y), mi(2, 0), -1.0),
        (ni(Y, W), mi(2, 0), -1.0),
        // R12 = 2(yz − wx)
        (ni(Y, Z), mi(1, 2), 1.0),
        (ni(Z, Y), mi(1, 2), 1.0),
        (ni(W, X), mi(1, 2), -1.0),
        (ni(X, W), mi(1, 2), -1.0),
        // R21 = 2(yz + wx)
        (ni(Y, Z), mi(2, 1), 1.0),
        (ni(Z, Y), mi(2, 1), 1.0),
        (ni(W, X), mi(2, 1), 1.0),
        (ni(X, W), mi(2, 1), 1.0),
    ]
};
