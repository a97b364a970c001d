//! Statistical outlier removal on paired clouds.
//!
//! For each point, the mean distance to its `k` nearest neighbours (the
//! point itself excluded, as in PCL; Open3D counts the point itself among
//! its `k`). A point is an outlier when that mean exceeds `μ + std_ratio·σ`
//! of all points' means (σ: sample standard deviation). The nearest
//! neighbours come from a uniform grid: exact, not O(n²) (see
//! [`knn_mean_distances`]).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Parameters of statistical outlier removal (the paper's defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutlierConfig {
    /// Neighbours per point, the point itself excluded. Default 20.
    pub k: usize,
    /// Points whose mean neighbour distance exceeds the mean of all by more
    /// than `std_ratio` standard deviations are removed. Default 2.
    pub std_ratio: f64,
}

impl Default for OutlierConfig {
    fn default() -> Self {
        Self {
            k: 20,
            std_ratio: 2.0,
        }
    }
}

impl OutlierConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.k == 0 {
            return Err(Error::bad_config("outliers.k", "must be at least 1"));
        }
        if !(self.std_ratio.is_finite() && self.std_ratio > 0.0) {
            return Err(Error::bad_config(
                "outliers.std_ratio",
                format!("{} is not a positive number", self.std_ratio),
            ));
        }
        Ok(())
    }
}

/// Mean distance from each point to its `k` nearest other points (fewer
/// when the cloud has fewer than `k + 1` points; 0 for a single point).
///
/// Exact. Points are bucketed in a uniform grid whose cell size is the
/// median `k`-th neighbour distance of a few sample points, so that a
/// point's neighbours usually lie in the 3×3×3 cells around it. A point
/// whose `k`-th candidate is farther than that block's boundary (an
/// isolated outlier, say) searches wider blocks, then falls back to a
/// linear scan. Cost is about `27·n·k` for surface clouds, `n²` at worst.
pub fn knn_mean_distances(pts: &[Point3<f64>], k: usize) -> Vec<f64> {
    let n = pts.len();
    let k = k.min(n.saturating_sub(1));
    if k == 0 {
        return vec![0.0; n];
    }
    let grid = Grid::new(pts, k);
    let mut out = vec![0.0; n];
    let mut dist: Vec<f64> = Vec::with_capacity(n);
    let mut cand: Vec<(u32, [f64; 3])> = Vec::with_capacity(512);
    let [dx, dy, dz] = grid.dims;
    for cz in 0..dz {
        for cy in 0..dy {
            for cx in 0..dx {
                let c = grid.cell_index(cx, cy, cz);
                let (s, e) = (grid.start[c] as usize, grid.start[c + 1] as usize);
                if s == e {
                    continue;
                }
                // Candidates: every point of the (clipped) 3×3×3 block.
                let cell = [cx, cy, cz];
                let (lo, hi) = grid.block(cell, 1);
                cand.clear();
                cand.extend(grid.outside.iter().map(|&j| {
                    let p = &pts[j as usize];
                    (j, [p.x, p.y, p.z])
                }));
                grid.for_rows(lo, hi, |a, b| {
                    cand.extend(grid.order[a..b].iter().map(|&j| {
                        let p = &pts[j as usize];
                        (j, [p.x, p.y, p.z])
                    }))
                });
                let bounds = grid.block_bounds(lo, hi);
                for &i in &grid.order[s..e] {
                    let p = &pts[i as usize];
                    dist.clear();
                    dist.extend(cand.iter().filter(|(j, _)| *j != i).map(|(_, q)| {
                        (p.x - q[0]).powi(2) + (p.y - q[1]).powi(2) + (p.z - q[2]).powi(2)
                    }));
                    out[i as usize] = match kth_within(&mut dist, k, p, &bounds) {
                        Some(m) => m,
                        None => grid.wide_search(pts, i as usize, cell, k, &mut dist),
                    };
                }
            }
        }
    }
    for &i in &grid.outside {
        out[i as usize] = brute_force(pts, i as usize, k, &mut dist);
    }
    out
}

/// The mean of the `k` smallest distances if the `k`-th is provably the
/// true one (within the searched block's boundary).
fn kth_within(d2: &mut [f64], k: usize, p: &Point3<f64>, b: &([f64; 3], [f64; 3])) -> Option<f64> {
    if d2.len() < k {
        return None;
    }
    d2.select_nth_unstable_by(k - 1, f64::total_cmp);
    let mut bound = f64::INFINITY;
    for a in 0..3 {
        bound = bound.min(p[a] - b.0[a]).min(b.1[a] - p[a]);
    }
    (d2[k - 1] <= bound * bound).then(|| mean_sqrt(&d2[..k]))
}

fn mean_sqrt(d2: &[f64]) -> f64 {
    d2.iter().map(|d| d.sqrt()).sum::<f64>() / d2.len() as f64
}

fn brute_force(pts: &[Point3<f64>], i: usize, k: usize, dist: &mut Vec<f64>) -> f64 {
    let p = &pts[i];
    dist.clear();
    dist.extend(
        pts.iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, q)| (p - q).norm_squared()),
    );
    dist.select_nth_unstable_by(k - 1, f64::total_cmp);
    mean_sqrt(&dist[..k])
}

/// Points bucketed by cell, cells in x-fastest order.
struct Grid {
    origin: [f64; 3],
    h: f64,
    dims: [usize; 3],
    /// `start[c]..start[c+1]` indexes `order` for cell `c`.
    start: Vec<u32>,
    order: Vec<u32>,
    /// Points outside the grid's box.
    outside: Vec<u32>,
}

/// Most cells in a grid (the count array is zeroed per call).
const MAX_CELLS: usize = 1 << 16;
/// Points whose `k`-th neighbour is sampled to size the cells.
const SIZE_SAMPLES: usize = 24;

impl Grid {
    fn new(pts: &[Point3<f64>], k: usize) -> Self {
        let n = pts.len();
        // Cell size: the median k-th neighbour distance of evenly spaced samples.
        let m = n.min(SIZE_SAMPLES);
        let mut dist = Vec::with_capacity(n);
        let mut kth: Vec<f64> = (0..m)
            .map(|s| {
                let p = &pts[s * n / m];
                dist.clear();
                dist.extend(pts.iter().map(|q| (p - q).norm_squared()));
                // Index k: the point itself is among the distances (as 0).
                let k = k.min(n - 1);
                dist.select_nth_unstable_by(k, f64::total_cmp);
                dist[k].sqrt()
            })
            .collect();
        let mid = m / 2;
        kth.select_nth_unstable_by(mid, f64::total_cmp);
        let mut h = 1.05 * kth[mid];
        // Box: all points if that fits the cell budget, else the 1st to 99th
        // percentile on each axis (the rest are scanned linearly).
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in pts {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if !(h.is_finite() && h > 0.0) {
            let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
            h = if ext > 0.0 { ext / 16.0 } else { 1.0 };
        }
        let cells = |lo: &[f64; 3], hi: &[f64; 3], h: f64| -> f64 {
            (0..3)
                .map(|a| ((hi[a] - lo[a]) / h).floor() + 1.0)
                .product()
        };
        if cells(&lo, &hi, h) > MAX_CELLS as f64 {
            let mut vals: Vec<f64> = Vec::with_capacity(n);
            for a in 0..3 {
                vals.clear();
                vals.extend(pts.iter().map(|p| p[a]));
                let (il, ih) = (n / 100, n - 1 - n / 100);
                vals.select_nth_unstable_by(ih, f64::total_cmp);
                hi[a] = vals[ih];
                vals[..=ih].select_nth_unstable_by(il, f64::total_cmp);
                lo[a] = vals[il];
            }
            let c = cells(&lo, &hi, h);
            if c > MAX_CELLS as f64 {
                h *= (c / MAX_CELLS as f64).cbrt() * 1.01;
            }
        }
        let origin = lo;
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / h).floor() as usize + 1).max(1));
        let ncells = dims[0] * dims[1] * dims[2];
        let mut cell_of = vec![u32::MAX; n];
        let mut count = vec![0u32; ncells + 1];
        let mut outside = Vec::new();
        for (i, p) in pts.iter().enumerate() {
            let mut idx = [0usize; 3];
            let mut inside = true;
            for a in 0..3 {
                let f = (p[a] - origin[a]) / h;
                if !(f >= 0.0 && f < dims[a] as f64) {
                    inside = false;
                    break;
                }
                idx[a] = f as usize;
            }
            if inside {
                let c = idx[0] + dims[0] * (idx[1] + dims[1] * idx[2]);
                cell_of[i] = c as u32;
                count[c + 1] += 1;
            } else {
                outside.push(i as u32);
            }
        }
        for c in 0..ncells {
            count[c + 1] += count[c];
        }
        let start = count.clone();
        let mut fill = count;
        let mut order = vec![0u32; n - outside.len()];
        for (i, &c) in cell_of.iter().enumerate() {
            if c != u32::MAX {
                let slot = &mut fill[c as usize];
                order[*slot as usize] = i as u32;
                *slot += 1;
            }
        }
        Self {
            origin,
            h,
            dims,
            start,
            order,
            outside,
        }
    }

    #[inline]
    fn cell_index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }

    /// The cells within `r` of `cell`, clipped to the grid.
    fn block(&self, cell: [usize; 3], r: usize) -> ([usize; 3], [usize; 3]) {
        (
            cell.map(|c| c.saturating_sub(r)),
            [0, 1, 2].map(|a| (cell[a] + r).min(self.dims[a] - 1)),
        )
    }

    /// World bounds of a block: points not in the block (nor in `outside`,
    /// which every search scans too) lie beyond them. A face clipped by the
    /// grid's box bounds nothing, since every other point is in `outside`.
    fn block_bounds(&self, lo: [usize; 3], hi: [usize; 3]) -> ([f64; 3], [f64; 3]) {
        (
            [0, 1, 2].map(|a| {
                if lo[a] == 0 {
                    f64::NEG_INFINITY
                } else {
                    self.origin[a] + lo[a] as f64 * self.h
                }
            }),
            [0, 1, 2].map(|a| {
                if hi[a] + 1 >= self.dims[a] {
                    f64::INFINITY
                } else {
                    self.origin[a] + (hi[a] + 1) as f64 * self.h
                }
            }),
        )
    }

    /// Calls `f(start, end)` with the `order` range of each x-row of a block.
    fn for_rows(&self, lo: [usize; 3], hi: [usize; 3], mut f: impl FnMut(usize, usize)) {
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                let a = self.start[self.cell_index(lo[0], y, z)] as usize;
                let b = self.start[self.cell_index(hi[0], y, z) + 1] as usize;
                if a < b {
                    f(a, b);
                }
            }
        }
    }

    /// Exact k-NN mean for point `i` of `cell` through blocks of growing
    /// radius, then a linear scan.
    fn wide_search(
        &self,
        pts: &[Point3<f64>],
        i: usize,
        cell: [usize; 3],
        k: usize,
        dist: &mut Vec<f64>,
    ) -> f64 {
        let p = &pts[i];
        for r in [2, 4, 8] {
            let (lo, hi) = self.block(cell, r);
            dist.clear();
            dist.extend(
                self.outside
                    .iter()
                    .map(|&j| (p - pts[j as usize]).norm_squared()),
            );
            self.for_rows(lo, hi, |a, b| {
                dist.extend(
                    self.order[a..b]
                        .iter()
                        .filter(|&&j| j as usize != i)
                        .map(|&j| (p - pts[j as usize]).norm_squared()),
                )
            });
            if let Some(m) = kth_within(dist, k, p, &self.block_bounds(lo, hi)) {
                return m;
            }
        }
        brute_force(pts, i, k, dist)
    }
}

/// Which points of one cloud pass statistical outlier removal.
pub fn statistical_inliers(pts: &[Point3<f64>], cfg: &OutlierConfig) -> Vec<bool> {
    let n = pts.len();
    if n < 2 {
        return vec![true; n];
    }
    let d = knn_mean_distances(pts, cfg.k);
    let mean = d.iter().sum::<f64>() / n as f64;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let limit = mean + cfg.std_ratio * var.sqrt();
    d.iter().map(|&x| x <= limit).collect()
}

/// Outlier removal on paired clouds: the indices of the pairs whose two
/// points both pass [`statistical_inliers`] in their own cloud. Removing
/// one point removes its partner, so the pairs stay aligned.
pub fn remove_outliers_paired(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    cfg: &OutlierConfig,
) -> Result<Vec<usize>> {
    if nocs.len() != observed.len() {
        return Err(Error::LengthMismatch {
            nocs: nocs.len(),
            observed: observed.len(),
        });
    }
    cfg.validate()?;
    // The two clouds are independent: filter them on two threads. Each
    // result depends only on its own input, so this stays deterministic.
    let (a, b) = rayon::join(
        || statistical_inliers(nocs, cfg),
        || statistical_inliers(observed, cfg),
    );
    Ok((0..nocs.len()).filter(|&i| a[i] && b[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute(pts: &[Point3<f64>], k: usize) -> Vec<f64> {
        let mut buf = Vec::new();
        let k = k.min(pts.len() - 1);
        (0..pts.len())
            .map(|i| brute_force(pts, i, k, &mut buf))
            .collect()
    }

    #[test]
    fn grid_knn_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // A noisy box surface, a volume blob, a few far outliers and duplicates.
        let mut pts: Vec<Point3<f64>> = (0..1500)
            .map(|_| {
                let (u, v): (f64, f64) = (rng.random_range(-0.5..0.5), rng.random_range(-0.3..0.3));
                match rng.random_range(0..3) {
                    0 => Point3::new(u, v, 0.2),
                    1 => Point3::new(0.5, v, u * 0.4),
                    _ => Point3::new(u, 0.3, v),
                }
            })
            .collect();
        for _ in 0..200 {
            pts.push(Point3::new(
                rng.random_range(1.0..1.2),
                rng.random_range(1.0..1.2),
                rng.random_range(1.0..1.2),
            ));
        }
        for _ in 0..20 {
            pts.push(Point3::new(
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                5.0,
            ));
        }
        pts.push(pts[0]);
        pts.push(pts[0]);
        for k in [1, 5, 20] {
            let fast = knn_mean_distances(&pts, k);
            let slow = brute(&pts, k);
            for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-12 * (1.0 + b),
                    "k {k} point {i}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn tiny_and_flat_clouds() {
        assert_eq!(knn_mean_distances(&[], 20), Vec::<f64>::new());
        assert_eq!(knn_mean_distances(&[Point3::origin()], 20), vec![0.0]);
        let line: Vec<_> = (0..50).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        let d = knn_mean_distances(&line, 2);
        assert_eq!(d[0], 1.5);
        assert_eq!(d[10], 1.0);
        let same = vec![Point3::new(1.0, 2.0, 3.0); 30];
        assert!(knn_mean_distances(&same, 20).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn removes_isolated_points_and_keeps_pairs() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut nocs: Vec<Point3<f64>> = (0..400)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    0.0,
                )
            })
            .collect();
        let mut obs: Vec<Point3<f64>> = nocs.iter().map(|p| Point3::new(p.x, p.y, 2.0)).collect();
        nocs[7] = Point3::new(3.0, 3.0, 3.0); // outlier in NOCS only
        obs[11] = Point3::new(-4.0, 0.0, 9.0); // outlier in the observed cloud only
        let kept = remove_outliers_paired(&nocs, &obs, &OutlierConfig::default()).unwrap();
        assert!(!kept.contains(&7) && !kept.contains(&11));
        assert!(kept.len() >= 380, "kept {}", kept.len());
        assert!(matches!(
            remove_outliers_paired(&nocs, &obs[1..], &OutlierConfig::default()),
            Err(Error::LengthMismatch { .. })
        ));
        let bad = OutlierConfig {
            k: 0,
            ..Default::default()
        };
        assert!(matches!(
            remove_outliers_paired(&nocs, &obs, &bad),
            Err(Error::BadConfig { .. })
        ));
    }
}
