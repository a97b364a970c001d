//! Rectangular linear assignment (minimum-cost bipartite matching).
//!
//! The solver is the shortest augmenting path method of Crouse (2016), "On
//! implementing 2D rectangular assignment algorithms", IEEE TAES 52(4),
//! pp. 1685–1686. It is exact: it returns a minimum-cost assignment of
//! `min(rows, cols)` pairs. Its tie-breaking follows the same conventions as
//! SciPy's `linear_sum_assignment` (columns scanned in reverse index order; on
//! equal reduced costs an unassigned column wins; wide orientation, a tall
//! matrix is transposed first), which is the solver py-motmetrics 1.4 uses by
//! default, so that even on exact ties both pick the same assignment.
//!
//! [`assign_with_gaps`] adds py-motmetrics' treatment of forbidden pairs
//! (`NaN` or infinite costs): they are replaced by a cost large enough that
//! a maximum number of allowed pairs is matched first, and the total cost
//! of those is minimal, and forbidden pairs are dropped from the result.

/// Solves the rectangular assignment problem on a dense row-major
/// `rows × cols` matrix of finite costs.
///
/// Returns `(row, col)` pairs sorted by row, `min(rows, cols)` of them, whose
/// total cost is minimal. Returns `None` if a cost is not finite.
///
/// ```
/// let cost = [4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
/// let pairs = metrics::lap::assign(&cost, 3, 3).unwrap();
/// assert_eq!(pairs, vec![(0, 1), (1, 0), (2, 2)]);
/// ```
pub fn assign(cost: &[f64], rows: usize, cols: usize) -> Option<Vec<(usize, usize)>> {
    LapSolver::default()
        .assign(cost, rows, cols)
        .map(<[_]>::to_vec)
}

/// Minimum-cost assignment where non-finite costs mark forbidden pairs, with
/// py-motmetrics' semantics: among assignments using the most allowed pairs,
/// one of minimal total cost. Returns the allowed `(row, col)` pairs, sorted
/// by row.
///
/// Costs must be non-negative where finite (distances are).
///
/// ```
/// let nan = f64::NAN;
/// // Row 0 could take col 0 cheaply, but then row 1 gets nothing.
/// let cost = [0.1, 0.3, 0.2, nan];
/// assert_eq!(metrics::lap::assign_with_gaps(&cost, 2, 2), vec![(0, 1), (1, 0)]);
/// ```
pub fn assign_with_gaps(cost: &[f64], rows: usize, cols: usize) -> Vec<(usize, usize)> {
    LapSolver::default()
        .assign_with_gaps(cost, rows, cols)
        .to_vec()
}

const NONE: usize = usize::MAX;

/// The assignment solver with its work buffers, reusable across calls to
/// avoid allocations (the free functions [`assign`] and
/// [`assign_with_gaps`] make a fresh one).
#[derive(Clone, Debug, Default)]
pub struct LapSolver {
    m: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    spc: Vec<f64>,
    path: Vec<usize>,
    col4row: Vec<usize>,
    row4col: Vec<usize>,
    in_sr: Vec<bool>,
    in_sc: Vec<bool>,
    remaining: Vec<usize>,
    finite: Vec<f64>,
    pairs: Vec<(usize, usize)>,
}

impl LapSolver {
    /// As [`assign`], reusing this solver's buffers.
    pub fn assign(&mut self, cost: &[f64], rows: usize, cols: usize) -> Option<&[(usize, usize)]> {
        debug_assert_eq!(cost.len(), rows * cols);
        self.pairs.clear();
        if rows == 0 || cols == 0 {
            return Some(&self.pairs);
        }
        if cost.iter().any(|c| !c.is_finite()) {
            return None;
        }
        let transpose = cols < rows;
        let (nr, nc) = if transpose {
            (cols, rows)
        } else {
            (rows, cols)
        };
        let mut m = std::mem::take(&mut self.m);
        m.clear();
        if transpose {
            m.resize(rows * cols, 0.0);
            for i in 0..rows {
                for j in 0..cols {
                    m[j * rows + i] = cost[i * cols + j];
                }
            }
        } else {
            m.extend_from_slice(cost);
        }
        let ok = self.solve_wide(&m, nr, nc);
        self.m = m;
        if !ok {
            return None;
        }
        for (i, &j) in self.col4row[..nr].iter().enumerate() {
            self.pairs.push(if transpose { (j, i) } else { (i, j) });
        }
        self.pairs.sort_unstable();
        Some(&self.pairs)
    }

    /// As [`assign_with_gaps`], reusing this solver's buffers.
    pub fn assign_with_gaps(
        &mut self,
        cost: &[f64],
        rows: usize,
        cols: usize,
    ) -> &[(usize, usize)] {
        debug_assert_eq!(cost.len(), rows * cols);
        self.pairs.clear();
        if rows == 0 || cols == 0 {
            return &self.pairs;
        }
        let mut max_abs = f64::NEG_INFINITY;
        let mut all_valid = true;
        for &c in cost {
            if c.is_finite() {
                max_abs = max_abs.max(c.abs());
            } else {
                all_valid = false;
            }
        }
        if max_abs == f64::NEG_INFINITY {
            return &self.pairs; // nothing allowed
        }
        let mut finite = std::mem::take(&mut self.finite);
        finite.clear();
        if all_valid {
            finite.extend_from_slice(cost);
        } else {
            // The same constant as py-motmetrics' `add_expensive_edges`: using
            // one forbidden pair costs more than any change in allowed costs.
            let r = rows.min(cols) as f64;
            let c = max_abs + 1.0;
            let large = 2.0 * r * c + 1.0;
            finite.extend(cost.iter().map(|&x| if x.is_finite() { x } else { large }));
        }
        let solved = self.assign(&finite, rows, cols).is_some();
        self.finite = finite;
        if !solved {
            self.pairs.clear(); // unreachable: `finite` has only finite entries
        }
        self.pairs.retain(|&(i, j)| cost[i * cols + j].is_finite());
        &self.pairs
    }

    /// Shortest augmenting paths on a wide (`nr ≤ nc`) matrix: for each row
    /// in turn, a Dijkstra-like search over reduced costs finds the cheapest
    /// path to an unassigned column, then the duals and the assignment are
    /// updated. Leaves the result in `col4row`.
    fn solve_wide(&mut self, cost: &[f64], nr: usize, nc: usize) -> bool {
        let reset = |v: &mut Vec<f64>, n: usize, x: f64| {
            v.clear();
            v.resize(n, x);
        };
        reset(&mut self.u, nr, 0.0);
        reset(&mut self.v, nc, 0.0);
        reset(&mut self.spc, nc, f64::INFINITY);
        for (buf, n) in [
            (&mut self.path, nc),
            (&mut self.col4row, nr),
            (&mut self.row4col, nc),
        ] {
            buf.clear();
            buf.resize(n, NONE);
        }
        self.in_sr.clear();
        self.in_sr.resize(nr, false);
        self.in_sc.clear();
        self.in_sc.resize(nc, false);
        self.remaining.clear();
        self.remaining.resize(nc, 0);
        let Self {
            u,
            v,
            spc,
            path,
            col4row,
            row4col,
            in_sr,
            in_sc,
            remaining,
            ..
        } = self;

        for cur in 0..nr {
            // Search for the shortest augmenting path from row `cur`.
            let mut num_remaining = nc;
            for (it, r) in remaining.iter_mut().enumerate() {
                *r = nc - it - 1;
            }
            in_sr.iter_mut().for_each(|x| *x = false);
            in_sc.iter_mut().for_each(|x| *x = false);
            spc.iter_mut().for_each(|x| *x = f64::INFINITY);
            let mut min_val = 0.0f64;
            let mut i = cur;
            let sink = loop {
                let mut index = NONE;
                let mut lowest = f64::INFINITY;
                in_sr[i] = true;
                for (it, &j) in remaining[..num_remaining].iter().enumerate() {
                    let r = min_val + cost[i * nc + j] - u[i] - v[j];
                    if r < spc[j] {
                        path[j] = i;
                        spc[j] = r;
                    }
                    if spc[j] < lowest || (spc[j] == lowest && row4col[j] == NONE) {
                        lowest = spc[j];
                        index = it;
                    }
                }
                min_val = lowest;
                if min_val == f64::INFINITY || index == NONE {
                    return false;
                }
                let j = remaining[index];
                in_sc[j] = true;
                num_remaining -= 1;
                remaining[index] = remaining[num_remaining];
                if row4col[j] == NONE {
                    break j;
                }
                i = row4col[j];
            };

            // Update the dual variables.
            u[cur] += min_val;
            for r in 0..nr {
                if in_sr[r] && r != cur {
                    u[r] += min_val - spc[col4row[r]];
                }
            }
            for c in 0..nc {
                if in_sc[c] {
                    v[c] -= min_val - spc[c];
                }
            }

            // Augment along the path.
            let mut j = sink;
            loop {
                let r = path[j];
                row4col[j] = r;
                std::mem::swap(&mut col4row[r], &mut j);
                if r == cur {
                    break;
                }
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Exhaustive minimum over all injective maps of the smaller side.
    fn brute(cost: &[f64], rows: usize, cols: usize) -> f64 {
        fn rec(cost: &[f64], rows: usize, cols: usize, i: usize, used: &mut Vec<bool>) -> f64 {
            if i == rows {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..cols {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[i * cols + j] + rec(cost, rows, cols, i + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        if rows <= cols {
            rec(cost, rows, cols, 0, &mut vec![false; cols])
        } else {
            let mut t = vec![0.0; rows * cols];
            for i in 0..rows {
                for j in 0..cols {
                    t[j * rows + i] = cost[i * cols + j];
                }
            }
            rec(&t, cols, rows, 0, &mut vec![false; rows])
        }
    }

    #[test]
    fn empty_and_trivial() {
        assert_eq!(assign(&[], 0, 3), Some(vec![]));
        assert_eq!(assign(&[2.5], 1, 1), Some(vec![(0, 0)]));
        assert_eq!(assign(&[f64::NAN], 1, 1), None);
        assert_eq!(assign_with_gaps(&[f64::NAN, f64::INFINITY], 1, 2), vec![]);
    }

    #[test]
    fn constant_matrix_gives_identity_like_scipy() {
        let pairs = assign(&[1.0; 9], 3, 3).unwrap();
        assert_eq!(pairs, vec![(0, 0), (1, 1), (2, 2)]);
    }

    #[test]
    fn tall_matrix() {
        // 3 rows, 2 cols: row 1 must stay unassigned.
        let cost = [1.0, 9.0, 9.0, 9.0, 9.0, 1.0];
        assert_eq!(assign(&cost, 3, 2).unwrap(), vec![(0, 0), (2, 1)]);
    }

    #[test]
    fn gaps_prefer_more_matches() {
        let nan = f64::NAN;
        // Matching (0,0) alone costs 0.0 but blocks both others.
        let cost = [0.0, 0.5, 0.5, nan];
        assert_eq!(assign_with_gaps(&cost, 2, 2), vec![(0, 1), (1, 0)]);
    }

    proptest! {
        #[test]
        fn optimal_against_brute_force(
            rows in 1usize..6, cols in 1usize..6,
            seed in proptest::collection::vec(0u32..1000, 36),
        ) {
            let cost: Vec<f64> = seed[..rows * cols].iter().map(|&s| f64::from(s) / 100.0).collect();
            let pairs = assign(&cost, rows, cols).unwrap();
            prop_assert_eq!(pairs.len(), rows.min(cols));
            let mut ru = vec![false; rows];
            let mut cu = vec![false; cols];
            for &(i, j) in &pairs {
                prop_assert!(!ru[i] && !cu[j]);
                ru[i] = true;
                cu[j] = true;
            }
            let total: f64 = pairs.iter().map(|&(i, j)| cost[i * cols + j]).sum();
            let best = brute(&cost, rows, cols);
            prop_assert!((total - best).abs() < 1e-9, "total {} brute {}", total, best);
        }
    }
}
