//! Per-sequence CLEAR-MOT and identity accumulation, event for event as
//! py-motmetrics 1.4's `MOTAccumulator` and `metrics.create()` define them.

use crate::hash::FxMap;

use serde::{Deserialize, Serialize};

use crate::lap::LapSolver;

/// One object or hypothesis in one frame, as the accumulator sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Id, unique in its frame.
    pub id: u64,
    /// Class index (only compared for equality, when class-aware).
    pub class: u8,
    /// Centre.
    pub position: [f64; 3],
}

/// How pair costs are computed and gated.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Distance {
    /// Euclidean centre distance, metres; pairs farther than the gate are not
    /// allowed. MOTP is a mean distance in metres.
    Euclidean,
    /// Squared Euclidean distance, m² (py-motmetrics' `norm2squared_matrix`);
    /// the gate is on the squared distance and MOTP is a mean in m².
    SquaredEuclidean,
}

impl Distance {
    /// The cost of a pair, computed as `sqrt((dx² + dy²) + dz²)` (or without
    /// the root), in that order, so that scripts can reproduce it exactly.
    pub fn cost(self, a: &[f64; 3], b: &[f64; 3]) -> f64 {
        let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
        let d2 = dx * dx + dy * dy + dz * dz;
        match self {
            Distance::Euclidean => d2.sqrt(),
            Distance::SquaredEuclidean => d2,
        }
    }
}

/// The raw counts of one evaluated sequence (or a sum of them).
///
/// Field names follow py-motmetrics where it has one.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    /// Frames with at least one object or hypothesis (`num_frames`).
    pub num_frames: u64,
    /// Ground-truth object occurrences (`num_objects`).
    pub gt: u64,
    /// Hypothesis occurrences (`num_predictions`).
    pub predictions: u64,
    /// Distinct ground-truth objects (`num_unique_objects`).
    pub unique_objects: u64,
    /// Matches that are not switches (`num_matches`).
    pub matches: u64,
    /// ID switches (`num_switches`): a new hypothesis for an object.
    pub id_switches: u64,
    /// Misses (`num_misses`).
    pub misses: u64,
    /// False positives (`num_false_positives`).
    pub false_positives: u64,
    /// Fragmentations (`num_fragmentations`).
    pub fragmentations: u64,
    /// Transfers (`num_transfer`): a hypothesis moving to another object.
    pub transfers: u64,
    /// Ascends (`num_ascend`): switches to a hypothesis never matched before.
    pub ascends: u64,
    /// Migrates (`num_migrate`): transfers to an object never matched before.
    pub migrates: u64,
    /// Objects tracked in ≥ 80% of their frames (`mostly_tracked`).
    pub mostly_tracked: u64,
    /// Objects tracked in [20%, 80%) of their frames (`partially_tracked`).
    pub partially_tracked: u64,
    /// Objects tracked in < 20% of their frames (`mostly_lost`).
    pub mostly_lost: u64,
    /// Sum of the costs of matches and switches (MOTP's numerator).
    pub sum_distance: f64,
    /// Identity true positives of the global identity matching (`idtp`).
    pub idtp: u64,
    /// Identity false positives (`idfp`).
    pub idfp: u64,
    /// Identity false negatives (`idfn`).
    pub idfn: u64,
}

impl Counts {
    /// Matches plus switches (`num_detections`).
    pub fn detections(&self) -> u64 {
        self.matches + self.id_switches
    }

    /// Adds another sequence's counts.
    pub fn add(&mut self, o: &Counts) {
        self.num_frames += o.num_frames;
        self.gt += o.gt;
        self.predictions += o.predictions;
        self.unique_objects += o.unique_objects;
        self.matches += o.matches;
        self.id_switches += o.id_switches;
        self.misses += o.misses;
        self.false_positives += o.false_positives;
        self.fragmentations += o.fragmentations;
        self.transfers += o.transfers;
        self.ascends += o.ascends;
        self.migrates += o.migrates;
        self.mostly_tracked += o.mostly_tracked;
        self.partially_tracked += o.partially_tracked;
        self.mostly_lost += o.mostly_lost;
        self.sum_distance += o.sum_distance;
        self.idtp += o.idtp;
        self.idfp += o.idfp;
        self.idfn += o.idfn;
    }
}

#[derive(Clone, Default)]
struct ObjState {
    /// Hypothesis of the last match (`m[o]`).
    last_hyp: Option<usize>,
    /// Whether ever matched (`o in last_match`).
    ever_matched: bool,
    frames: u64,
    tracked: u64,
    seen_tracked: bool,
    in_gap: bool,
    fragmentations: u64,
}

#[derive(Clone, Default)]
struct HypState {
    /// Object of the last Hungarian-step match (`res_m[h]`).
    last_obj: Option<usize>,
    /// Whether ever matched (`h in hypHistory`).
    ever_matched: bool,
    frames: u64,
}

/// Accumulates the frames of one sequence.
///
/// Per frame: (1) an object keeps last frame's hypothesis if it is present
/// and within the gate; (2) the remaining pairs within the gate are assigned
/// by [`crate::lap::assign_with_gaps`]; a pair whose object was last matched to a
/// different hypothesis is a switch; (3) unmatched objects are misses and
/// (4) unmatched hypotheses false positives. Objects and hypotheses are
/// processed in the order given; [`crate::evaluate`] sorts them by id.
pub struct Accumulator {
    distance: Distance,
    gate: f64,
    class_aware: bool,
    obj_index: FxMap<u64, usize>,
    hyp_index: FxMap<u64, usize>,
    objs: Vec<ObjState>,
    hyps: Vec<HypState>,
    /// Frames in which each (object, hypothesis) pair was within the gate.
    pair_frames: FxMap<(usize, usize), u64>,
    counts: Counts,
    // Per-frame scratch buffers.
    cost: Vec<f64>,
    oi: Vec<usize>,
    hi: Vec<usize>,
    omask: Vec<bool>,
    hmask: Vec<bool>,
    pairs: Vec<(usize, usize)>,
    lap: LapSolver,
}

impl Accumulator {
    /// An empty accumulator. `gate` is in the units of `distance`; a pair is
    /// allowed when its cost is at most `gate` (and, if `class_aware`, when
    /// the classes are equal).
    pub fn new(distance: Distance, gate: f64, class_aware: bool) -> Self {
        Self {
            distance,
            gate,
            class_aware,
            obj_index: FxMap::default(),
            hyp_index: FxMap::default(),
            objs: Vec::new(),
            hyps: Vec::new(),
            pair_frames: FxMap::default(),
            counts: Counts::default(),
            cost: Vec::new(),
            oi: Vec::new(),
            hi: Vec::new(),
            omask: Vec::new(),
            hmask: Vec::new(),
            pairs: Vec::new(),
            lap: LapSolver::default(),
        }
    }

    fn intern(index: &mut FxMap<u64, usize>, n: &mut usize, id: u64) -> usize {
        *index.entry(id).or_insert_with(|| {
            *n += 1;
            *n - 1
        })
    }

    /// Adds one frame. Frames must come in increasing order; ids must be
    /// unique within `objects` and within `hypotheses`.
    pub fn update(&mut self, objects: &[Point], hypotheses: &[Point]) {
        let (no, nh) = (objects.len(), hypotheses.len());
        self.counts.num_frames += 1;
        self.pairs.clear();
        self.oi.clear();
        self.hi.clear();
        for o in objects {
            let mut n = self.objs.len();
            let k = Self::intern(&mut self.obj_index, &mut n, o.id);
            if k == self.objs.len() {
                self.objs.push(ObjState::default());
            }
            self.oi.push(k);
        }
        for h in hypotheses {
            let mut n = self.hyps.len();
            let k = Self::intern(&mut self.hyp_index, &mut n, h.id);
            if k == self.hyps.len() {
                self.hyps.push(HypState::default());
            }
            self.hi.push(k);
        }
        self.counts.gt += no as u64;
        self.counts.predictions += nh as u64;
        for &k in &self.oi {
            self.objs[k].frames += 1;
        }
        for &k in &self.hi {
            self.hyps[k].frames += 1;
        }

        // Pair costs, NaN where not allowed.
        self.cost.clear();
        for (i, o) in objects.iter().enumerate() {
            for (j, h) in hypotheses.iter().enumerate() {
                let d = self.distance.cost(&o.position, &h.position);
                let ok = d <= self.gate && (!self.class_aware || o.class == h.class);
                self.cost.push(if ok { d } else { f64::NAN });
                if ok {
                    *self
                        .pair_frames
                        .entry((self.oi[i], self.hi[j]))
                        .or_insert(0) += 1;
                }
            }
        }
        self.omask.clear();
        self.omask.resize(no, false);
        self.hmask.clear();
        self.hmask.resize(nh, false);

        if no > 0 && nh > 0 {
            // 1. Carry over last frame's correspondences still within the gate.
            for i in 0..no {
                let ok = self.oi[i];
                let Some(hprev) = self.objs[ok].last_hyp else {
                    continue;
                };
                let Some(j) = (0..nh).find(|&j| !self.hmask[j] && self.hi[j] == hprev) else {
                    continue;
                };
                let d = self.cost[i * nh + j];
                if d.is_finite() {
                    self.pairs.push((i, j));
                    self.omask[i] = true;
                    self.hmask[j] = true;
                    self.counts.matches += 1;
                    self.counts.sum_distance += d;
                    let os = &mut self.objs[ok];
                    os.ever_matched = true;
                    Self::tracked(os);
                    self.hyps[hprev].ever_matched = true;
                }
            }
            // 2. Minimum-cost assignment of the rest.
            for i in 0..no {
                for j in 0..nh {
                    if self.omask[i] || self.hmask[j] {
                        self.cost[i * nh + j] = f64::NAN;
                    }
                }
            }
            let mut solver = std::mem::take(&mut self.lap);
            for &(i, j) in solver.assign_with_gaps(&self.cost, no, nh) {
                let d = self.cost[i * nh + j];
                let (ok, hk) = (self.oi[i], self.hi[j]);
                let is_switch = self.objs[ok].last_hyp.is_some_and(|h| h != hk);
                if is_switch && !self.hyps[hk].ever_matched {
                    self.counts.ascends += 1;
                }
                let is_transfer = self.hyps[hk].last_obj.is_some_and(|o| o != ok);
                if is_transfer {
                    if !self.objs[ok].ever_matched {
                        self.counts.migrates += 1;
                    }
                    self.counts.transfers += 1;
                }
                if is_switch {
                    self.counts.id_switches += 1;
                } else {
                    self.counts.matches += 1;
                }
                self.counts.sum_distance += d;
                let os = &mut self.objs[ok];
                os.ever_matched = true;
                os.last_hyp = Some(hk);
                Self::tracked(os);
                let hs = &mut self.hyps[hk];
                hs.ever_matched = true;
                hs.last_obj = Some(ok);
                self.pairs.push((i, j));
                self.omask[i] = true;
                self.hmask[j] = true;
            }
            self.lap = solver;
        }
        // 3. Misses, 4. false positives.
        for i in 0..no {
            if !self.omask[i] {
                self.counts.misses += 1;
                let os = &mut self.objs[self.oi[i]];
                if os.seen_tracked {
                    os.in_gap = true;
                }
            }
        }
        self.counts.false_positives += self.hmask.iter().filter(|m| !**m).count() as u64;
    }

    /// The `(object, hypothesis)` positions, in the slices given to the
    /// last [`Accumulator::update`], of that frame's matches and switches.
    pub fn last_pairs(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    fn tracked(os: &mut ObjState) {
        os.tracked += 1;
        if os.in_gap {
            os.fragmentations += 1;
            os.in_gap = false;
        }
        os.seen_tracked = true;
    }

    /// Finishes the sequence: track ratios, fragmentations and the global
    /// identity matching.
    pub fn finish(self) -> Counts {
        self.finish_with_identities().0
    }

    /// [`Accumulator::finish`], also returning the global identity
    /// matching IDF1 counts: `(object id, hypothesis id, frames)` for each
    /// matched pair, the frames in which the pair was within the gate, in
    /// object id order. Pairs matched with 0 frames are left out.
    pub fn finish_with_identities(mut self) -> (Counts, Vec<(u64, u64, u64)>) {
        let c = &mut self.counts;
        c.unique_objects = self.objs.len() as u64;
        for o in &self.objs {
            c.fragmentations += o.fragmentations;
            let ratio = o.tracked as f64 / o.frames as f64;
            if ratio >= 0.8 {
                c.mostly_tracked += 1;
            } else if ratio >= 0.2 {
                c.partially_tracked += 1;
            } else {
                c.mostly_lost += 1;
            }
        }
        // Identity matching: maximise the frames in which matched
        // (object, hypothesis) pairs are within the gate, over one-to-one
        // maps. Only ids in some such pair matter.
        let mut rows: Vec<usize> = self.pair_frames.keys().map(|k| k.0).collect();
        let mut cols: Vec<usize> = self.pair_frames.keys().map(|k| k.1).collect();
        rows.sort_unstable();
        rows.dedup();
        cols.sort_unstable();
        cols.dedup();
        let (nr, nc) = (rows.len(), cols.len());
        let mut cost = vec![0.0; nr * nc];
        for (&(o, h), &n) in &self.pair_frames {
            let (Ok(r), Ok(q)) = (rows.binary_search(&o), cols.binary_search(&h)) else {
                continue;
            };
            cost[r * nc + q] = -(n as f64);
        }
        let assigned = self.lap.assign(&cost, nr, nc).unwrap_or_default();
        let idtp: f64 = assigned.iter().map(|&(r, q)| -cost[r * nc + q]).sum();
        c.idtp = idtp as u64;
        c.idfn = c.gt - c.idtp;
        c.idfp = c.predictions - c.idtp;
        let ids = |index: &FxMap<u64, usize>, n: usize| {
            let mut v = vec![0u64; n];
            for (&id, &i) in index {
                v[i] = id;
            }
            v
        };
        let (obj_ids, hyp_ids) = (
            ids(&self.obj_index, self.objs.len()),
            ids(&self.hyp_index, self.hyps.len()),
        );
        let mut pairs: Vec<(u64, u64, u64)> = assigned
            .iter()
            .filter(|&&(r, q)| cost[r * nc + q] < 0.0)
            .map(|&(r, q)| {
                (
                    obj_ids[rows[r]],
                    hyp_ids[cols[q]],
                    (-cost[r * nc + q]) as u64,
                )
            })
            .collect();
        pairs.sort_unstable();
        (self.counts, pairs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(id: u64, x: f64) -> Point {
        Point {
            id,
            class: 0,
            position: [x, 0.0, 0.0],
        }
    }

    fn run(frames: &[(Vec<Point>, Vec<Point>)]) -> Counts {
        let mut acc = Accumulator::new(Distance::Euclidean, 0.4, false);
        for (o, h) in frames {
            acc.update(o, h);
        }
        acc.finish()
    }

    #[test]
    fn carry_over_kept_although_another_hypothesis_is_nearer() {
        // Frame 0: object 1 at 0 matched to hyp 10 at 0.1.
        // Frame 1: hyp 10 at 0.3 (still in gate), hyp 11 at 0.0 (nearer).
        let c = run(&[
            (vec![p(1, 0.0)], vec![p(10, 0.1)]),
            (vec![p(1, 0.0)], vec![p(10, 0.3), p(11, 0.0)]),
        ]);
        assert_eq!(
            (c.matches, c.id_switches, c.false_positives, c.misses),
            (2, 0, 1, 0)
        );
        assert!((c.sum_distance - 0.4).abs() < 1e-12);
    }

    #[test]
    fn id_switch_when_the_old_hypothesis_leaves_the_gate() {
        let c = run(&[
            (vec![p(1, 0.0)], vec![p(10, 0.1)]),
            (vec![p(1, 0.0)], vec![p(10, 0.5), p(11, 0.2)]),
            (vec![p(1, 0.0)], vec![p(11, 0.2)]),
        ]);
        assert_eq!(
            (c.matches, c.id_switches, c.false_positives, c.misses),
            (2, 1, 1, 0)
        );
        // Switch to a hypothesis never matched before: an ascend.
        assert_eq!((c.ascends, c.transfers), (1, 0));
        // Identity: object 1 with 11 for 2 frames beats 10 for 1.
        assert_eq!((c.idtp, c.idfn, c.idfp), (2, 1, 2));
    }

    #[test]
    fn identity_pairs_are_the_idf1_matching_by_id() {
        // Object 5 follows hypothesis 11 (2 frames) over 10 (1 frame);
        // object 3 has hypothesis 10 to itself in the last two frames;
        // hypothesis 12 is never within the gate.
        let mut acc = Accumulator::new(Distance::Euclidean, 0.4, false);
        let frames = [
            (vec![p(5, 0.0)], vec![p(10, 0.1), p(12, 9.0)]),
            (vec![p(5, 0.0), p(3, 2.0)], vec![p(11, 0.2), p(10, 2.1)]),
            (vec![p(5, 0.0), p(3, 2.0)], vec![p(11, 0.2), p(10, 2.1)]),
        ];
        for (o, h) in &frames {
            acc.update(o, h);
        }
        let (c, pairs) = acc.finish_with_identities();
        assert_eq!(pairs, vec![(3, 10, 2), (5, 11, 2)]);
        assert_eq!(c.idtp, pairs.iter().map(|p| p.2).sum::<u64>());
    }

    #[test]
    fn miss_fp_and_fragmentation() {
        let c = run(&[
            (vec![p(1, 0.0)], vec![p(10, 0.0)]),
            (vec![p(1, 0.0)], vec![p(10, 5.0)]), // miss + fp
            (vec![p(1, 0.0)], vec![p(10, 0.0)]),
            (vec![p(1, 0.0)], vec![]), // trailing miss: no fragmentation
        ]);
        assert_eq!(
            (c.matches, c.misses, c.false_positives, c.fragmentations),
            (2, 2, 1, 1)
        );
        // 2 of 4 frames tracked: partially tracked.
        assert_eq!(
            (c.mostly_tracked, c.partially_tracked, c.mostly_lost),
            (0, 1, 0)
        );
    }

    #[test]
    fn distance_exactly_at_the_gate_is_a_match() {
        let c = run(&[
            (vec![p(1, 0.0)], vec![p(10, 0.4)]),
            (vec![p(2, 0.0)], vec![p(20, 0.4f64.next_up())]),
        ]);
        assert_eq!((c.matches, c.misses, c.false_positives), (1, 1, 1));
    }

    #[test]
    fn transfer_and_migrate() {
        // Hyp 10 follows object 1, then jumps to object 2 (never matched).
        let c = run(&[
            (vec![p(1, 0.0), p(2, 3.0)], vec![p(10, 0.0)]),
            (vec![p(1, 0.0), p(2, 3.0)], vec![p(10, 3.0)]),
        ]);
        assert_eq!((c.matches, c.transfers, c.migrates, c.misses), (2, 1, 1, 2));
    }

    #[test]
    fn class_aware_blocks_cross_class_pairs() {
        let mut acc = Accumulator::new(Distance::Euclidean, 0.4, true);
        let o = Point {
            id: 1,
            class: 0,
            position: [0.0; 3],
        };
        let h = Point {
            id: 1,
            class: 1,
            position: [0.0; 3],
        };
        acc.update(&[o], &[h]);
        let c = acc.finish();
        assert_eq!(
            (c.matches, c.misses, c.false_positives, c.idtp),
            (0, 1, 1, 0)
        );
    }
}
