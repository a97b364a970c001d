//! RANSAC over small samples with Umeyama as the model.

use nalgebra::{Matrix3, Point3, Unit, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::umeyama::{check_pairs, check_up, fit_subset, Similarity, MIN_POINTS};
use crate::{Error, Result};

/// Parameters of [`ransac`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RansacConfig {
    /// Pairs per hypothesis (≥ 3). Default 4: one more than the minimum
    /// damps the noise of each hypothesis at little cost in all-inlier odds.
    pub sample_size: usize,
    /// Most hypotheses tried. Default 256.
    pub max_iterations: usize,
    /// Early stop: stop once the probability that an all-inlier sample has
    /// been drawn reaches this, given the best inlier ratio so far
    /// (`N = log(1 − p) / log(1 − wˢ)`). Default 0.999.
    pub confidence: f64,
    /// Inlier threshold as a fraction of the observed cloud's spread
    /// ([`robust_spread`]), so that it scales with the object's size and
    /// distance.
    /// A pair is an inlier when `‖o − (c R n + t)‖ ≤ threshold_ratio ·
    /// spread`. Default 0.1 (3.5 cm for a 1 m object).
    pub threshold_ratio: f64,
    /// Below this final inlier ratio the estimate is [`Error::NoPose`].
    /// Default 0.1.
    pub min_inlier_ratio: f64,
    /// Refit-and-reclassify rounds on the inliers after the search.
    /// Default 2.
    pub refine_iterations: usize,
    /// Seed of the sampler (ChaCha8). Default 0.
    pub seed: u64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            sample_size: 4,
            max_iterations: 256,
            confidence: 0.999,
            threshold_ratio: 0.1,
            min_inlier_ratio: 0.1,
            refine_iterations: 2,
            seed: 0,
        }
    }
}

impl RansacConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.sample_size < MIN_POINTS {
            return Err(Error::bad_config(
                "ransac.sample_size",
                format!("{} is below the minimum of {MIN_POINTS}", self.sample_size),
            ));
        }
        if self.max_iterations == 0 {
            return Err(Error::bad_config(
                "ransac.max_iterations",
                "must be at least 1",
            ));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(Error::bad_config(
                "ransac.confidence",
                format!("{} is not in (0, 1)", self.confidence),
            ));
        }
        if !(self.threshold_ratio.is_finite() && self.threshold_ratio > 0.0) {
            return Err(Error::bad_config(
                "ransac.threshold_ratio",
                format!("{} is not a positive number", self.threshold_ratio),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_inlier_ratio) {
            return Err(Error::bad_config(
                "ransac.min_inlier_ratio",
                format!("{} is not in [0, 1]", self.min_inlier_ratio),
            ));
        }
        Ok(())
    }
}

/// What [`ransac`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacResult {
    /// The similarity refitted on the final inliers.
    pub model: Similarity,
    /// Indices of the inlier pairs, increasing.
    pub inliers: Vec<usize>,
    /// `inliers.len() / n`.
    pub inlier_ratio: f64,
    /// The inlier threshold used, in the observed cloud's units (metres).
    pub threshold: f64,
    /// Hypotheses drawn before stopping.
    pub iterations: usize,
}

/// Robust spread of a cloud: the median distance to its geometric median
/// (a few Weiszfeld steps from the centroid). It ignores a minority of
/// gross outliers, unlike the standard deviation, and it is equivariant
/// under similarities (so is the threshold built from it).
pub fn robust_spread(pts: &[Point3<f64>]) -> f64 {
    if pts.is_empty() {
        return 0.0;
    }
    let n = pts.len() as f64;
    let mut c = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    for _ in 0..WEISZFELD_STEPS {
        let (mut num, mut den) = (Vector3::zeros(), 0.0);
        for p in pts {
            let w = 1.0 / (p.coords - c).norm().max(1e-12);
            num += p.coords * w;
            den += w;
        }
        c = num / den;
    }
    let mut v: Vec<f64> = pts.iter().map(|p| (p.coords - c).norm()).collect();
    median(&mut v)
}

const WEISZFELD_STEPS: usize = 10;

fn median(v: &mut [f64]) -> f64 {
    let m = v.len() / 2;
    v.select_nth_unstable_by(m, f64::total_cmp);
    v[m]
}

/// Inliers of a model: `‖o − (c R n + t)‖² ≤ thr²`. Returns the count and
/// the sum of inlier squared residuals (the tie-breaker between models).
fn score(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    m: &Similarity,
    thr2: f64,
    out: Option<&mut Vec<usize>>,
) -> (usize, f64) {
    let a: Matrix3<f64> = m.rotation * m.scale;
    let t = m.translation;
    let mut count = 0;
    let mut sum = 0.0;
    let mut out = out;
    if let Some(o) = out.as_deref_mut() {
        o.clear();
    }
    for (i, (n, o)) in nocs.iter().zip(observed).enumerate() {
        let r2 = (o.coords - a * n.coords - t).norm_squared();
        if r2 <= thr2 {
            count += 1;
            sum += r2;
            if let Some(v) = out.as_deref_mut() {
                v.push(i);
            }
        }
    }
    (count, sum)
}

/// RANSAC with Umeyama hypotheses on random `sample_size` subsets, an
/// adaptive threshold ([`RansacConfig::threshold_ratio`]), the standard
/// early stop, then [`RansacConfig::refine_iterations`] rounds of refitting
/// on the inliers and reclassifying.
///
/// Deterministic for a given seed and input.
///
/// Errors: [`Error::NoPose`] when the final inlier ratio is below
/// [`RansacConfig::min_inlier_ratio`] (or no sample gave a model); the
/// typed degeneracy errors of [`crate::umeyama`] when the whole input is
/// degenerate.
pub fn ransac(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    cfg: &RansacConfig,
) -> Result<RansacResult> {
    search(nocs, observed, cfg, None)
}

/// [`ransac`] with [`crate::umeyama_upright`] as the model: every
/// hypothesis and refit keeps NOCS +Y along `up` (a unit vector in the
/// observed points' frame).
///
/// Errors: as [`ransac`], and [`Error::BadInput`] when `up` is not a
/// finite unit vector.
pub fn ransac_upright(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    up: &Unit<Vector3<f64>>,
    cfg: &RansacConfig,
) -> Result<RansacResult> {
    check_up(up)?;
    search(nocs, observed, cfg, Some(up))
}

/// The search of [`ransac`] (free, `up` = `None`) and [`ransac_upright`]
/// (`up` already checked).
pub(crate) fn search(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    cfg: &RansacConfig,
    up: Option<&Unit<Vector3<f64>>>,
) -> Result<RansacResult> {
    let fit = |idx: &[usize]| fit_subset(nocs, observed, idx, up);
    cfg.validate()?;
    check_pairs(nocs, observed)?;
    let n = nocs.len();
    if n < MIN_POINTS {
        return Err(Error::TooFewPoints {
            stage: "ransac",
            got: n,
            min: MIN_POINTS,
        });
    }
    let threshold = cfg.threshold_ratio * robust_spread(observed);
    let thr2 = threshold * threshold;
    let s = cfg.sample_size.min(n);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut best: Option<(usize, f64, Similarity)> = None;
    let mut last_err = None;
    let mut needed = cfg.max_iterations;
    let mut iterations = 0;
    let mut sample = Vec::with_capacity(s);
    while iterations < needed.min(cfg.max_iterations) {
        iterations += 1;
        sample.clear();
        sample.extend(rand::seq::index::sample(&mut rng, n, s).iter());
        let m = match fit(&sample) {
            Ok(m) => m,
            Err(e) => {
                last_err = Some(e);
                continue;
            }
        };
        let (count, sum) = score(nocs, observed, &m, thr2, None);
        let better = match &best {
            None => true,
            Some((bc, bs, _)) => count > *bc || (count == *bc && sum < *bs),
        };
        if better {
            best = Some((count, sum, m));
            let w = count as f64 / n as f64;
            let p_all = w.powi(s as i32);
            needed = if p_all >= 1.0 {
                iterations
            } else if p_all <= 0.0 {
                cfg.max_iterations
            } else {
                let k = (1.0 - cfg.confidence).ln() / (1.0 - p_all).ln();
                (k.ceil() as usize).max(1)
            };
        }
    }
    let Some((_, _, mut model)) = best else {
        // Every sample was degenerate: report why if the whole set is.
        fit(&(0..n).collect::<Vec<_>>())?;
        return Err(last_err.unwrap_or(Error::NoPose {
            inlier_ratio: 0.0,
            inliers: 0,
            points: n,
            min_ratio: cfg.min_inlier_ratio,
        }));
    };
    let mut inliers = Vec::with_capacity(n);
    score(nocs, observed, &model, thr2, Some(&mut inliers));
    for _ in 0..cfg.refine_iterations {
        if inliers.len() < MIN_POINTS {
            break;
        }
        let Ok(refit) = fit(&inliers) else {
            break;
        };
        let mut next = Vec::with_capacity(n);
        score(nocs, observed, &refit, thr2, Some(&mut next));
        if next.len() < MIN_POINTS {
            break;
        }
        model = refit;
        let same = next == inliers;
        inliers = next;
        if same {
            break;
        }
    }
    // The model is always the fit on exactly the reported inliers.
    if inliers.len() >= MIN_POINTS {
        if let Ok(m) = fit(&inliers) {
            model = m;
        }
    }
    let inlier_ratio = inliers.len() as f64 / n as f64;
    if inlier_ratio < cfg.min_inlier_ratio || inliers.len() < MIN_POINTS {
        return Err(Error::NoPose {
            inlier_ratio,
            inliers: inliers.len(),
            points: n,
            min_ratio: cfg.min_inlier_ratio,
        });
    }
    Ok(RansacResult {
        model,
        inliers,
        inlier_ratio,
        threshold,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn random_pairs_give_no_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut r = |s: f64| {
            Point3::new(
                rng.random_range(-s..s),
                rng.random_range(-s..s),
                rng.random_range(-s..s),
            )
        };
        let nocs: Vec<_> = (0..500).map(|_| r(0.5)).collect();
        let obs: Vec<_> = (0..500).map(|_| r(1.0)).collect();
        match ransac(&nocs, &obs, &RansacConfig::default()) {
            Err(Error::NoPose {
                inlier_ratio,
                points: 500,
                ..
            }) => assert!(inlier_ratio < 0.1),
            other => panic!("expected NoPose, got {other:?}"),
        }
    }

    #[test]
    fn deterministic_for_a_seed() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let nocs: Vec<_> = (0..300)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    0.1,
                )
            })
            .collect();
        let mut obs: Vec<_> = nocs
            .iter()
            .map(|p| Point3::new(p.x * 2.0, p.z, -p.y * 2.0 + 1.0))
            .collect();
        for o in obs.iter_mut().take(100) {
            o.x += rng.random_range(1.0..3.0);
        }
        let a = ransac(&nocs, &obs, &RansacConfig::default()).unwrap();
        let b = ransac(&nocs, &obs, &RansacConfig::default()).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.inliers.len(), 200);
        assert!((a.model.scale - 2.0).abs() < 1e-9);
        let bad = RansacConfig {
            sample_size: 2,
            ..Default::default()
        };
        assert!(matches!(
            ransac(&nocs, &obs, &bad),
            Err(Error::BadConfig { .. })
        ));
    }
}
