//! Invariants of the CLEAR and identity metrics.

use metrics::{evaluate, EvalConfig, TrackRecord};
use motfront::Class;
use proptest::prelude::*;

/// Random ground truth: up to 3 sequences, 1..10 frames, objects with
/// random lifespans and continuous random positions (no exact ties).
fn gt_strategy() -> impl Strategy<Value = Vec<TrackRecord>> {
    proptest::collection::vec(
        (
            0usize..3,
            0u32..10,
            1u64..8,
            0usize..7,
            proptest::array::uniform3(0.0f64..3.0),
        ),
        1..80,
    )
    .prop_map(|rows| {
        let mut seen = std::collections::HashSet::new();
        rows.into_iter()
            .filter(|(s, f, id, _, _)| seen.insert((*s, *f, *id)))
            .map(|(s, f, id, c, p)| TrackRecord::new(format!("s{s}"), f, id, Class::ALL[c], p))
            .collect()
    })
}

fn noisy(
    gt: &[TrackRecord],
    noise: &[[f64; 3]],
    drop: &[bool],
    id_map: impl Fn(u32, u64) -> u64,
) -> Vec<TrackRecord> {
    gt.iter()
        .enumerate()
        .filter(|(i, _)| !drop[i % drop.len()])
        .map(|(i, r)| {
            let n = noise[i % noise.len()];
            let mut p = r.clone();
            p.id = id_map(r.frame, r.id);
            p.position = [
                r.position[0] + n[0],
                r.position[1] + n[1],
                r.position[2] + n[2],
            ];
            p
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn perfect_tracker_has_mota_one(gt in gt_strategy(), offset in 0u64..1000) {
        // Same positions, ids renamed: still perfect.
        let pred: Vec<TrackRecord> = gt.iter().map(|r| TrackRecord { id: r.id * 3 + offset, ..r.clone() }).collect();
        for cfg in [EvalConfig::default(), EvalConfig::paper(), EvalConfig { class_aware: true, ..Default::default() }] {
            let rep = evaluate(&gt, &pred, &cfg).unwrap();
            let o = &rep.overall;
            prop_assert_eq!(o.mota, 1.0);
            prop_assert_eq!(o.counts.matches, gt.len() as u64);
            prop_assert_eq!((o.counts.misses, o.counts.false_positives, o.counts.id_switches), (0, 0, 0));
            prop_assert_eq!((o.precision, o.recall, o.idf1, o.motp), (1.0, 1.0, 1.0, 0.0));
            for s in rep.per_class.values() {
                prop_assert_eq!(s.mota, 1.0);
            }
        }
    }

    #[test]
    fn permuting_hypothesis_ids_changes_nothing(
        gt in gt_strategy(),
        noise in proptest::collection::vec(proptest::array::uniform3(-0.3f64..0.3), 1..40),
        drop in proptest::collection::vec(proptest::bool::weighted(0.2), 1..20),
        swap_from in 0u32..10,
        perm in Just(()).prop_perturb(|_, mut rng| {
            let mut p: Vec<u64> = (0..1000).collect();
            for i in (1..p.len()).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                p.swap(i, j);
            }
            p
        }),
    ) {
        // A tracker with noise, drops and id mix-ups (ids 2k and 2k+1 trade
        // places from frame `swap_from` on).
        let base = noisy(&gt, &noise, &drop, |f, id| if f >= swap_from { id ^ 1 } else { id });
        let permuted: Vec<TrackRecord> =
            base.iter().map(|r| TrackRecord { id: perm[r.id as usize] + 5000, ..r.clone() }).collect();
        for cfg in [EvalConfig::default(), EvalConfig::paper()] {
            let a = evaluate(&gt, &base, &cfg).unwrap();
            let b = evaluate(&gt, &permuted, &cfg).unwrap();
            prop_assert_eq!(&a.overall.counts.matches, &b.overall.counts.matches);
            prop_assert_eq!(serde_json::to_string(&a.overall).unwrap(), serde_json::to_string(&b.overall).unwrap());
            prop_assert_eq!(serde_json::to_string(&a.per_class).unwrap(), serde_json::to_string(&b.per_class).unwrap());
            prop_assert_eq!(serde_json::to_string(&a.per_sequence).unwrap(), serde_json::to_string(&b.per_sequence).unwrap());
        }
    }

    #[test]
    fn one_more_false_positive_adds_exactly_one(
        gt in gt_strategy(),
        noise in proptest::collection::vec(proptest::array::uniform3(-0.3f64..0.3), 1..40),
        drop in proptest::collection::vec(proptest::bool::weighted(0.2), 1..20),
        pick in any::<proptest::sample::Index>(),
    ) {
        let pred = noisy(&gt, &noise, &drop, |_, id| id);
        // A hypothesis far from everything, in the frame of a random row.
        let at = &gt[pick.index(gt.len())];
        let mut more = pred.clone();
        more.push(TrackRecord::new(at.sequence.clone(), at.frame, 999_999, at.class, [100.0, 100.0, 100.0]));
        let a = evaluate(&gt, &pred, &EvalConfig::default()).unwrap().overall.counts;
        let b = evaluate(&gt, &more, &EvalConfig::default()).unwrap().overall.counts;
        prop_assert_eq!(b.false_positives, a.false_positives + 1);
        prop_assert_eq!((b.matches, b.misses, b.id_switches, b.gt), (a.matches, a.misses, a.id_switches, a.gt));
        prop_assert_eq!(b.predictions, a.predictions + 1);
    }
}
