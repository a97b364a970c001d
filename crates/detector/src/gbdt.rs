//! Gradient-boosted regression trees under the absolute-error loss
//! (Friedman's LAD-TreeBoost), for the centre refiner ([`crate::centre`]).
//!
//! Each round fits a tree of fixed depth to the signs of the residuals by
//! least squares, on features cut into quantile bins, and then sets every
//! leaf to the median residual of its rows, times the learning rate. The
//! median makes the fit robust to the few detections whose pose is far
//! off. There is no row or feature sampling, and ties go to the lowest
//! feature and bin, so a fit depends on its inputs only.
//!
//! Trees are stored complete, in heap order (node `i` has children `2i + 1`
//! and `2i + 2`): a node that could not be split sends every row left
//! (threshold `+∞`), and the leaves under its right child are 0 and never
//! reached.

/// How a [`Gbdt`] is fitted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GbdtConfig {
    /// Boosting rounds (trees).
    pub trees: usize,
    /// Depth of every tree (`2^depth` leaves), 1 to 8.
    pub depth: usize,
    /// Shrinkage of every leaf.
    pub learning_rate: f64,
    /// Fewest rows a leaf may hold.
    pub min_leaf: usize,
    /// Quantile bins per feature, 2 to 256.
    pub bins: usize,
}

impl Default for GbdtConfig {
    fn default() -> Self {
        Self {
            trees: 300,
            depth: 4,
            learning_rate: 0.05,
            min_leaf: 20,
            bins: 64,
        }
    }
}

impl GbdtConfig {
    /// Checks the ranges; `Err` says which field is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=8).contains(&self.depth) {
            return Err(format!("depth {} is outside 1..=8", self.depth));
        }
        if !(2..=256).contains(&self.bins) {
            return Err(format!("bins {} is outside 2..=256", self.bins));
        }
        if self.min_leaf == 0 {
            return Err("min_leaf must be at least 1".into());
        }
        if !(self.learning_rate > 0.0 && self.learning_rate <= 1.0) {
            return Err(format!(
                "learning_rate {} is outside (0, 1]",
                self.learning_rate
            ));
        }
        Ok(())
    }
}

/// A fitted ensemble: `base + Σ leaf(tree, x)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Gbdt {
    /// Starting value: the median target.
    pub(crate) base: f32,
    /// Depth of every tree.
    pub(crate) depth: usize,
    /// Per tree, the feature index of each of its `2^depth − 1` nodes.
    pub(crate) features: Vec<u32>,
    /// Per tree, each node's threshold: rows with `x ≤ threshold` go left.
    pub(crate) thresholds: Vec<f32>,
    /// Per tree, its `2^depth` leaf values (learning rate applied).
    pub(crate) leaves: Vec<f32>,
}

impl Gbdt {
    /// Split nodes per tree.
    pub(crate) fn nodes_per_tree(depth: usize) -> usize {
        (1 << depth) - 1
    }

    /// Number of trees.
    pub fn trees(&self) -> usize {
        self.leaves.len() >> self.depth
    }

    /// The prediction for one row of features.
    pub fn predict(&self, x: &[f32]) -> f32 {
        let ni = Self::nodes_per_tree(self.depth);
        let nl = ni + 1;
        let mut y = self.base;
        for t in 0..self.trees() {
            let mut node = 0;
            for _ in 0..self.depth {
                let k = t * ni + node;
                let go_right = x[self.features[k] as usize] > self.thresholds[k];
                node = 2 * node + 1 + usize::from(go_right);
            }
            y += self.leaves[t * nl + node - ni];
        }
        y
    }

    /// Fits `y` from the rows of `x` (`y.len()` rows of `dim` features,
    /// row-major; every value finite). Needs at least one row.
    pub fn fit(x: &[f32], dim: usize, y: &[f32], cfg: &GbdtConfig) -> Self {
        let n = y.len();
        assert!(
            n > 0 && x.len() == n * dim,
            "gbdt: {n} targets, {} features",
            x.len()
        );
        let (cuts, bins) = quantize(x, dim, n, cfg.bins);
        let base = median(&mut y.to_vec());
        let mut f = vec![base; n];
        let ni = Self::nodes_per_tree(cfg.depth);
        let nl = ni + 1;
        let mut out = Self {
            base,
            depth: cfg.depth,
            features: Vec::with_capacity(cfg.trees * ni),
            thresholds: Vec::with_capacity(cfg.trees * ni),
            leaves: Vec::with_capacity(cfg.trees * nl),
        };
        let mut grad = vec![0f64; n];
        let mut resid = vec![0f32; n];
        let mut hist = Hist::new(cfg.bins);
        for _ in 0..cfg.trees {
            for i in 0..n {
                resid[i] = y[i] - f[i];
                grad[i] = f64::from(resid[i].signum()) * f64::from(u8::from(resid[i] != 0.0));
            }
            // Level by level: each node's rows, in row order.
            let mut level: Vec<Vec<u32>> = vec![(0..n as u32).collect()];
            for _ in 0..cfg.depth {
                let mut next = Vec::with_capacity(level.len() * 2);
                for rows in level {
                    let split = best_split(&rows, &bins, n, &grad, cfg.min_leaf, &mut hist);
                    let (feat, thr, left, right) = match split {
                        Some((j, b)) => {
                            let col = &bins[j * n..(j + 1) * n];
                            let (l, r): (Vec<u32>, Vec<u32>) =
                                rows.iter().partition(|&&i| col[i as usize] as usize <= b);
                            (j as u32, cuts[j][b], l, r)
                        }
                        None => (0, f32::INFINITY, rows, Vec::new()),
                    };
                    out.features.push(feat);
                    out.thresholds.push(thr);
                    next.push(left);
                    next.push(right);
                }
                level = next;
            }
            let lr = cfg.learning_rate as f32;
            let mut buf = Vec::new();
            for rows in &level {
                let v = if rows.is_empty() {
                    0.0
                } else {
                    buf.clear();
                    buf.extend(rows.iter().map(|&i| resid[i as usize]));
                    lr * median(&mut buf)
                };
                for &i in rows {
                    f[i as usize] += v;
                }
                out.leaves.push(v);
            }
        }
        out
    }
}

/// Per-feature bin sums and counts, reused across nodes.
struct Hist {
    sum: Vec<f64>,
    count: Vec<u32>,
}

impl Hist {
    fn new(bins: usize) -> Self {
        Self {
            sum: vec![0.0; bins],
            count: vec![0; bins],
        }
    }
}

/// The (feature, bin) split of `rows` that most reduces the squared error
/// of `grad`, with at least `min_leaf` rows on each side; `None` if there
/// is none.
fn best_split(
    rows: &[u32],
    bins: &[u8],
    n: usize,
    grad: &[f64],
    min_leaf: usize,
    hist: &mut Hist,
) -> Option<(usize, usize)> {
    let m = rows.len();
    if m < 2 * min_leaf {
        return None;
    }
    let total: f64 = rows.iter().map(|&i| grad[i as usize]).sum();
    let dim = bins.len() / n;
    let nb = hist.sum.len();
    let mut best: Option<(f64, usize, usize)> = None;
    for j in 0..dim {
        let col = &bins[j * n..(j + 1) * n];
        hist.sum.fill(0.0);
        hist.count.fill(0);
        for &i in rows {
            let b = col[i as usize] as usize;
            hist.sum[b] += grad[i as usize];
            hist.count[b] += 1;
        }
        let (mut sl, mut cl) = (0.0, 0usize);
        for b in 0..nb - 1 {
            sl += hist.sum[b];
            cl += hist.count[b] as usize;
            let cr = m - cl;
            if cl < min_leaf {
                continue;
            }
            if cr < min_leaf {
                break;
            }
            let sr = total - sl;
            let gain = sl * sl / cl as f64 + sr * sr / cr as f64;
            if best.is_none_or(|(g, _, _)| gain > g + 1e-12) {
                best = Some((gain, j, b));
            }
        }
    }
    let (gain, j, b) = best?;
    // A split that does not reduce the error is no split.
    (gain > total * total / m as f64 + 1e-9).then_some((j, b))
}

/// Per feature, up to `bins − 1` increasing cut values (quantiles of the
/// column), and every value's bin (the number of cuts below it), column
/// by column.
fn quantize(x: &[f32], dim: usize, n: usize, bins: usize) -> (Vec<Vec<f32>>, Vec<u8>) {
    let mut cuts = Vec::with_capacity(dim);
    let mut out = vec![0u8; dim * n];
    let mut col = Vec::with_capacity(n);
    for j in 0..dim {
        col.clear();
        col.extend((0..n).map(|i| x[i * dim + j]));
        col.sort_by(f32::total_cmp);
        let mut c: Vec<f32> = (1..bins).map(|q| col[q * n / bins]).collect();
        c.dedup();
        // A cut at the largest value would send every row left.
        c.retain(|&v| v < col[n - 1]);
        for i in 0..n {
            out[j * n + i] = c.partition_point(|&v| v < x[i * dim + j]) as u8;
        }
        cuts.push(c);
    }
    (cuts, out)
}

/// The median of `v` (mean of the two middle values for an even count);
/// reorders `v`.
fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn data(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = Vec::with_capacity(n * 3);
        let mut y = Vec::with_capacity(n);
        for _ in 0..n {
            let a: f32 = rng.random_range(-1.0..1.0);
            let b: f32 = rng.random_range(-1.0..1.0);
            let noise: f32 = rng.random_range(-1.0..1.0);
            x.extend([a, b, noise]);
            // A step in a, a slope in b; the third feature is noise.
            y.push(if a > 0.2 { 1.0 } else { -0.5 } + 0.5 * b);
        }
        (x, y)
    }

    fn mae(m: &Gbdt, x: &[f32], y: &[f32]) -> f32 {
        let d = x.len() / y.len();
        y.iter()
            .enumerate()
            .map(|(i, t)| (m.predict(&x[i * d..(i + 1) * d]) - t).abs())
            .sum::<f32>()
            / y.len() as f32
    }

    #[test]
    fn learns_a_step_and_a_slope_held_out() {
        let (x, y) = data(2000, 1);
        let (xv, yv) = data(500, 2);
        let m = Gbdt::fit(&x, 3, &y, &GbdtConfig::default());
        assert_eq!(m.trees(), 300);
        let base = yv.iter().map(|t| (t - m.base).abs()).sum::<f32>() / yv.len() as f32;
        let e = mae(&m, &xv, &yv);
        assert!(
            e < 0.1 * base,
            "held-out MAE {e} against {base} for the median"
        );
        // The first split is on the step feature.
        assert_eq!(m.features[0], 0);
        assert!((m.thresholds[0] - 0.2).abs() < 0.05, "{}", m.thresholds[0]);
    }

    #[test]
    fn outliers_do_not_move_the_fit() {
        let (x, mut y) = data(2000, 3);
        let clean = Gbdt::fit(&x, 3, &y, &GbdtConfig::default());
        for v in y.iter_mut().step_by(20) {
            *v += 100.0;
        }
        let dirty = Gbdt::fit(&x, 3, &y, &GbdtConfig::default());
        let (xv, yv) = data(500, 4);
        let (a, b) = (mae(&clean, &xv, &yv), mae(&dirty, &xv, &yv));
        assert!(
            b < a + 0.05,
            "5 % of targets off by 100 moved the MAE {a} -> {b}"
        );
    }

    #[test]
    fn constant_target_and_tiny_sets() {
        let x = vec![0.0f32, 1.0, 2.0, 3.0];
        let m = Gbdt::fit(&x, 1, &[2.0; 4], &GbdtConfig::default());
        assert_eq!(m.predict(&[5.0]), 2.0);
        // Too few rows to split: every node sends everything left.
        assert!(m.thresholds.iter().all(|t| t.is_infinite()));
        let m = Gbdt::fit(&[1.0], 1, &[-3.0], &GbdtConfig::default());
        assert_eq!(m.predict(&[0.0]), -3.0);
    }

    #[test]
    fn the_fit_is_deterministic() {
        let (x, y) = data(800, 5);
        let cfg = GbdtConfig {
            trees: 20,
            ..GbdtConfig::default()
        };
        assert_eq!(Gbdt::fit(&x, 3, &y, &cfg), Gbdt::fit(&x, 3, &y, &cfg));
    }

    #[test]
    fn config_ranges() {
        assert!(GbdtConfig::default().validate().is_ok());
        let bad = |f: fn(&mut GbdtConfig)| {
            let mut c = GbdtConfig::default();
            f(&mut c);
            c.validate().is_err()
        };
        assert!(bad(|c| c.depth = 0));
        assert!(bad(|c| c.depth = 9));
        assert!(bad(|c| c.bins = 1));
        assert!(bad(|c| c.bins = 257));
        assert!(bad(|c| c.min_leaf = 0));
        assert!(bad(|c| c.learning_rate = 0.0));
    }
}
