//! Minimum-cost one-to-one assignment (the Hungarian algorithm).

/// Solves the rectangular assignment problem: each row is matched to at most
/// one column and vice versa, minimising the total cost over the matched
/// pairs. Entries that are `None` (or non-finite) are forbidden and never
/// returned. Pairs come back sorted by row.
///
/// Every row is matched when possible (the assignment is maximum-cardinality
/// over the allowed pairs first only in the sense that forbidden pairs carry
/// a cost larger than any allowed sum); among those, the total cost is
/// minimal. `O(n² m)` for `n ≤ m`.
///
/// ```
/// use graph_tracker::assign::hungarian;
/// let cost = vec![vec![Some(4.0), Some(1.0)], vec![Some(2.0), None]];
/// assert_eq!(hungarian(&cost), vec![(0, 1), (1, 0)]);
/// ```
pub fn hungarian(cost: &[Vec<Option<f64>>]) -> Vec<(usize, usize)> {
    let n = cost.len();
    let m = cost.iter().map(Vec::len).max().unwrap_or(0);
    if n == 0 || m == 0 {
        return Vec::new();
    }
    let get = |r: usize, c: usize| cost.get(r).and_then(|row| row.get(c)).copied().flatten();
    let allowed: Vec<f64> = (0..n)
        .flat_map(|r| (0..m).map(move |c| (r, c)))
        .filter_map(|(r, c)| get(r, c).filter(|v| v.is_finite()))
        .collect();
    if allowed.is_empty() {
        return Vec::new();
    }
    let span = allowed.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    // A forbidden pair costs more than any sum of allowed ones.
    let big = (span + 1.0) * (n.max(m) as f64 + 1.0) * 4.0;
    let transpose = n > m;
    let (rows, cols) = if transpose { (m, n) } else { (n, m) };
    let at = |r: usize, c: usize| {
        let v = if transpose { get(c, r) } else { get(r, c) };
        v.filter(|v| v.is_finite()).unwrap_or(big)
    };
    // e-maxx formulation with potentials, 1-based with a dummy column 0.
    let mut u = vec![0.0; rows + 1];
    let mut v = vec![0.0; cols + 1];
    let mut p = vec![0usize; cols + 1];
    let mut way = vec![0usize; cols + 1];
    for i in 1..=rows {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; cols + 1];
        let mut used = vec![false; cols + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=cols {
                if !used[j] {
                    let cur = at(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=cols {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out: Vec<(usize, usize)> = (1..=cols)
        .filter(|&j| p[j] != 0)
        .map(|j| {
            if transpose {
                (j - 1, p[j] - 1)
            } else {
                (p[j] - 1, j - 1)
            }
        })
        .filter(|&(r, c)| get(r, c).is_some_and(f64::is_finite))
        .collect();
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute(cost: &[Vec<Option<f64>>]) -> (usize, f64) {
        // Best (cardinality, -cost) over all partial matchings, by recursion.
        fn rec(r: usize, cost: &[Vec<Option<f64>>], used: &mut Vec<bool>) -> (usize, f64) {
            if r == cost.len() {
                return (0, 0.0);
            }
            let mut best = rec(r + 1, cost, used);
            for c in 0..used.len() {
                if let Some(v) = cost[r][c] {
                    if !used[c] {
                        used[c] = true;
                        let (k, s) = rec(r + 1, cost, used);
                        used[c] = false;
                        let cand = (k + 1, s + v);
                        if cand.0 > best.0 || (cand.0 == best.0 && cand.1 < best.1 - 1e-9) {
                            best = cand;
                        }
                    }
                }
            }
            best
        }
        let m = cost.first().map_or(0, Vec::len);
        rec(0, cost, &mut vec![false; m])
    }

    #[test]
    fn empty_and_all_forbidden() {
        assert!(hungarian(&[]).is_empty());
        assert!(hungarian(&[vec![None, None]]).is_empty());
    }

    #[test]
    fn rectangular_both_ways() {
        let c = vec![vec![Some(1.0), Some(0.0), Some(5.0)]];
        assert_eq!(hungarian(&c), vec![(0, 1)]);
        let c = vec![vec![Some(3.0)], vec![Some(1.0)], vec![Some(2.0)]];
        assert_eq!(hungarian(&c), vec![(1, 0)]);
    }

    proptest! {
        #[test]
        fn matches_brute_force(
            n in 1usize..5, m in 1usize..5,
            vals in proptest::collection::vec(proptest::option::weighted(0.8, 0.0f64..10.0), 25),
        ) {
            let cost: Vec<Vec<Option<f64>>> =
                (0..n).map(|r| (0..m).map(|c| vals[r * 5 + c]).collect()).collect();
            let sol = hungarian(&cost);
            let mut rs = std::collections::HashSet::new();
            let mut cs = std::collections::HashSet::new();
            for &(r, c) in &sol {
                prop_assert!(rs.insert(r) && cs.insert(c));
                prop_assert!(cost[r][c].is_some());
            }
            let total: f64 = sol.iter().map(|&(r, c)| cost[r][c].unwrap_or(0.0)).sum();
            let (k, best) = brute(&cost);
            prop_assert_eq!(sol.len(), k);
            prop_assert!((total - best).abs() < 1e-6, "{} vs {}", total, best);
        }
    }
}
