//! Extent regression for the shape prior's retrieval.
//!
//! The prior's nearest training shapes are ranked by IoU with the head's
//! own grid ([`crate::prior`]). The head's grid misses the object's
//! extents (the occupied span along each NOCS axis, in voxels) by several
//! voxels, and those extents decide most of the IoU. An
//! [`ExtentRegressor`] predicts them per class with ridge regression from
//! a summary of the head's probabilities ([`extent_features`]: the grid
//! mean-pooled to 8³ and its three axis profiles), fitted on the true
//! positives of fresh scenes ([`crate::prior::fit_extents`]). With
//! `roi.voxel_prior_extent_weight = α > 0` the ranking score becomes
//! `IoU − α·|extents(shape) − predicted|₁`.

use motfront::Class;

use crate::{Error, Result};

const RES: usize = 32;
const CELLS: usize = RES * RES * RES;
const CLASSES: usize = Class::ALL.len();
/// Pooled cells: the 32³ grid in 4³ blocks.
const POOLED: usize = 8 * 8 * 8;
/// Features per detection: the 8³ block means, then the mean occupancy
/// of each of the 32 slices along x, y and z (scaled by 4, so both parts
/// have similar ranges).
pub const EXTENT_FEATURES: usize = POOLED + 3 * RES;
/// Weights per class: the features and an intercept, times 3 outputs.
const PER_CLASS: usize = (EXTENT_FEATURES + 1) * 3;

/// Writes the regression features of the head's own 32³ probability grid
/// ([`motfront::VoxelGrid`] order, `[x, y, z]`) into `out`, given `p`, its
/// probabilities after a logit shift `shift` (0 = the head's own). The
/// shift is undone per cell without a logarithm:
/// `sigmoid(logit(v) + s) = v·eˢ / (v·eˢ + 1 − v)`.
pub fn extent_features(p: &[f32], shift: f32, out: &mut [f32]) {
    debug_assert_eq!(p.len(), CELLS);
    debug_assert_eq!(out.len(), EXTENT_FEATURES);
    if shift == 0.0 {
        features_of(p, |v| v, out);
    } else {
        let g = shift.exp();
        features_of(p, |v| v * g / (v * g + 1.0 - v), out);
    }
}

fn features_of(p: &[f32], map: impl Fn(f32) -> f32, out: &mut [f32]) {
    out.fill(0.0);
    let (pooled, profiles) = out.split_at_mut(POOLED);
    let (px, rest) = profiles.split_at_mut(RES);
    let (py, pz) = rest.split_at_mut(RES);
    for x in 0..RES {
        for y in 0..RES {
            let row = &p[(x * RES + y) * RES..(x * RES + y + 1) * RES];
            let mut sum = 0f32;
            for (z, &v) in row.iter().enumerate() {
                let v = map(v);
                pooled[((x / 4) * 8 + y / 4) * 8 + z / 4] += v;
                pz[z] += v;
                sum += v;
            }
            px[x] += sum;
            py[y] += sum;
        }
    }
    for v in pooled.iter_mut() {
        *v /= 64.0;
    }
    let slice = 4.0 / (RES * RES) as f32;
    for v in profiles.iter_mut() {
        *v *= slice;
    }
}

/// The occupied span of a grid along x, y and z, in voxels (0 when the
/// grid is empty); `on` says whether cell `i` is occupied.
pub fn grid_extents(on: impl Fn(usize) -> bool) -> [u8; 3] {
    let mut lo = [RES; 3];
    let mut hi = [0usize; 3];
    for i in 0..CELLS {
        if on(i) {
            let c = [i / (RES * RES), (i / RES) % RES, i % RES];
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a] + 1);
            }
        }
    }
    std::array::from_fn(|a| hi[a].saturating_sub(lo[a]) as u8)
}

/// Per-class ridge regressions from [`extent_features`] to the extents.
#[derive(Clone, Debug, PartialEq)]
pub struct ExtentRegressor {
    /// `CLASSES × (EXTENT_FEATURES + 1) × 3`, [`Class::ALL`] order; row
    /// `EXTENT_FEATURES` of each class is the intercept.
    weights: Vec<f32>,
    /// Classes that had training samples; the others predict nothing.
    fitted: [bool; CLASSES],
}

impl ExtentRegressor {
    /// Fits each class's regression on its samples `(class, features,
    /// extents)`: least squares with penalty `lambda·|W|²` on the
    /// features' weights and the intercept, after centring the targets
    /// on the class's mean extents. A class without samples is left
    /// unfitted. `lambda` must be positive.
    pub fn fit(samples: &[(Class, Vec<f32>, [u8; 3])], lambda: f64) -> Result<Self> {
        if !(lambda.is_finite() && lambda > 0.0) {
            return Err(Error::config("lambda", format!("{lambda} is not positive")));
        }
        const D: usize = EXTENT_FEATURES + 1;
        let mut weights = vec![0f32; CLASSES * PER_CLASS];
        let mut fitted = [false; CLASSES];
        for class in Class::ALL {
            let rows: Vec<&(Class, Vec<f32>, [u8; 3])> =
                samples.iter().filter(|s| s.0 == class).collect();
            if rows.is_empty() {
                continue;
            }
            if let Some(r) = rows.iter().find(|r| r.1.len() != EXTENT_FEATURES) {
                return Err(Error::config(
                    "features",
                    format!("{} features, want {EXTENT_FEATURES}", r.1.len()),
                ));
            }
            let n = rows.len() as f64;
            let mean: [f64; 3] =
                std::array::from_fn(|a| rows.iter().map(|r| f64::from(r.2[a])).sum::<f64>() / n);
            let mut xtx = nalgebra::DMatrix::<f64>::zeros(D, D);
            let mut xty = nalgebra::DMatrix::<f64>::zeros(D, 3);
            let mut x = vec![0f64; D];
            for r in &rows {
                for (d, &s) in x.iter_mut().zip(&r.1) {
                    *d = f64::from(s);
                }
                x[EXTENT_FEATURES] = 1.0;
                // Upper triangle only, mirrored below.
                for i in 0..D {
                    let xi = x[i];
                    if xi == 0.0 {
                        continue;
                    }
                    for j in i..D {
                        xtx[(i, j)] += xi * x[j];
                    }
                    for a in 0..3 {
                        xty[(i, a)] += xi * (f64::from(r.2[a]) - mean[a]);
                    }
                }
            }
            for i in 0..D {
                for j in 0..i {
                    xtx[(i, j)] = xtx[(j, i)];
                }
                xtx[(i, i)] += lambda;
            }
            let chol = xtx.cholesky().ok_or_else(|| {
                Error::config("lambda", "the regularised normal equations are singular")
            })?;
            let w = chol.solve(&xty);
            let out = &mut weights[class.index() * PER_CLASS..(class.index() + 1) * PER_CLASS];
            for i in 0..D {
                for a in 0..3 {
                    let intercept = if i == EXTENT_FEATURES { mean[a] } else { 0.0 };
                    out[i * 3 + a] = (w[(i, a)] + intercept) as f32;
                }
            }
            fitted[class.index()] = true;
        }
        Ok(Self { weights, fitted })
    }

    /// The regressor from stored weights (`CLASSES × (EXTENT_FEATURES +
    /// 1) × 3`) and the fitted classes; `None` when the length is wrong.
    pub fn from_parts(weights: Vec<f32>, fitted: [bool; CLASSES]) -> Option<Self> {
        (weights.len() == CLASSES * PER_CLASS).then_some(Self { weights, fitted })
    }

    /// The stored weights and the fitted classes ([`Self::from_parts`]).
    pub fn parts(&self) -> (&[f32], [bool; CLASSES]) {
        (&self.weights, self.fitted)
    }

    /// Predicted extents for a detection of `class` with these features;
    /// `None` when the class was not fitted.
    pub fn predict(&self, class: Class, features: &[f32]) -> Option<[f32; 3]> {
        let c = class.index();
        if !self.fitted[c] {
            return None;
        }
        let w = &self.weights[c * PER_CLASS..(c + 1) * PER_CLASS];
        let mut out: [f32; 3] = std::array::from_fn(|a| w[EXTENT_FEATURES * 3 + a]);
        for (i, &f) in features.iter().enumerate().take(EXTENT_FEATURES) {
            for (a, o) in out.iter_mut().enumerate() {
                *o += f * w[i * 3 + a];
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_pool_and_profile() {
        // One occupied block of 4³ at the origin corner.
        let mut p = vec![0f32; CELLS];
        for x in 0..4 {
            for y in 0..4 {
                for z in 0..4 {
                    p[(x * RES + y) * RES + z] = 1.0;
                }
            }
        }
        let mut f = vec![0f32; EXTENT_FEATURES];
        extent_features(&p, 0.0, &mut f);
        assert_eq!(f[0], 1.0);
        assert!(f[1..POOLED].iter().all(|&v| v == 0.0));
        // Slices 0..4 along each axis hold 16 of 1024 cells: 4·16/1024.
        for a in 0..3 {
            let prof = &f[POOLED + a * RES..POOLED + (a + 1) * RES];
            assert!(
                prof[..4].iter().all(|&v| (v - 0.0625).abs() < 1e-7),
                "{prof:?}"
            );
            assert!(prof[4..].iter().all(|&v| v == 0.0));
        }
        // Features of shifted probabilities undo the shift.
        let head: Vec<f32> = (0..CELLS).map(|i| (i % 97) as f32 / 97.0).collect();
        let shifted: Vec<f32> = head
            .iter()
            .map(|&v| crate::prior::shift_probability(v, 1.5))
            .collect();
        let (mut a, mut b) = (vec![0f32; EXTENT_FEATURES], vec![0f32; EXTENT_FEATURES]);
        extent_features(&head, 0.0, &mut a);
        extent_features(&shifted, 1.5, &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
    }

    #[test]
    fn extents_of_a_box() {
        let on = |i: usize| {
            let (x, y, z) = (i / 1024, (i / 32) % 32, i % 32);
            (3..10).contains(&x) && (0..32).contains(&y) && z == 5
        };
        assert_eq!(grid_extents(on), [7, 32, 1]);
        assert_eq!(grid_extents(|_| false), [0, 0, 0]);
    }

    #[test]
    fn fit_recovers_a_linear_map() -> Result<()> {
        // Integer extents linear in two features; a tiny penalty recovers
        // them.
        let mut samples = Vec::new();
        for i in 0..200u32 {
            let a = (i % 11) as f32 / 10.0;
            let b = (i % 5) as f32 / 5.0;
            let mut f = vec![0f32; EXTENT_FEATURES];
            f[3] = a;
            f[POOLED + 7] = b;
            let e = [
                (10.0 + 10.0 * a).round() as u8,
                (20.0 - 5.0 * b).round() as u8,
                32,
            ];
            samples.push((Class::Sofa, f, e));
        }
        let r = ExtentRegressor::fit(&samples, 1e-6)?;
        for (_, f, e) in samples.iter().take(20) {
            let p = r.predict(Class::Sofa, f).expect("fitted");
            for a in 0..3 {
                assert!((p[a] - f32::from(e[a])).abs() < 1e-2, "{p:?} vs {e:?}");
            }
        }
        assert!(r.predict(Class::Bed, &samples[0].1).is_none());
        assert!(ExtentRegressor::fit(&samples, 0.0).is_err());
        let (w, fitted) = r.parts();
        assert_eq!(
            ExtentRegressor::from_parts(w.to_vec(), fitted),
            Some(r.clone())
        );
        assert!(ExtentRegressor::from_parts(vec![0.0; 3], fitted).is_none());
        Ok(())
    }
}
