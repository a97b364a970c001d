//! Trajectory assembly from edge probabilities.
//!
//! Frames are visited in order. At frame `t`, every track whose last
//! detection lies in frames `t − max_gap … t − 1` competes for the
//! detections of frame `t`: a (track, detection) pair is allowed when the
//! combined probability of the edge from the track's last detection to the
//! detection exceeds `threshold` (0.5), and the one-to-one assignment
//! maximising the summed probability is taken (Hungarian); ties are broken
//! by the smaller centre distance. With the default `max_gap` of 4 (the
//! longest edge of a 5-frame window), an object missed in up to 3
//! consecutive frames keeps its track. Detections left unmatched start new
//! tracks, numbered `1, 2, …` in order of appearance: the ids are the
//! tracker's own.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::assign::hungarian;
use crate::graph::Nodes;

/// Assembly settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssemblyConfig {
    /// Minimum edge probability for an association (0.5).
    pub threshold: f64,
    /// Largest frame difference bridged (4: the window's longest edge).
    pub max_gap: usize,
    /// Weight of the centre distance (metres) in the assignment cost
    /// `−p + tie_weight · distance`, small enough to only break ties (1e-4).
    pub tie_weight: f64,
}

impl Default for AssemblyConfig {
    fn default() -> Self {
        Self {
            threshold: 0.5,
            max_gap: 4,
            tie_weight: 1e-4,
        }
    }
}

/// Assigns a track id (≥ 1) to every detection of `nodes` from the edge
/// probabilities `probs[(earlier, later)]` (flat detection indices).
pub fn assemble(
    nodes: &Nodes,
    probs: &HashMap<(usize, usize), f64>,
    cfg: &AssemblyConfig,
) -> Vec<u64> {
    assemble_with(nodes, cfg.max_gap, |i, j| {
        let p = probs.get(&(i, j)).copied().unwrap_or(0.0);
        (p > cfg.threshold)
            .then(|| -p + cfg.tie_weight * (nodes.centre[j] - nodes.centre[i]).norm())
    })
}

/// The assembly loop shared with the baselines: `cost(last, det)` gives the
/// cost of extending the track ending at detection `last` with `det`, or
/// `None` when not allowed. Tracks whose last detection is more than
/// `max_gap` frames old are closed.
pub fn assemble_with<F>(nodes: &Nodes, max_gap: usize, mut cost: F) -> Vec<u64>
where
    F: FnMut(usize, usize) -> Option<f64>,
{
    let mut ids = vec![0u64; nodes.len()];
    // (track id, last detection)
    let mut tracks: Vec<(u64, usize)> = Vec::new();
    let mut next = 1u64;
    for t in 0..nodes.num_frames() {
        let dets: Vec<usize> = nodes.in_frame(t).collect();
        tracks.retain(|&(_, last)| t - nodes.frame[last] <= max_gap);
        let m: Vec<Vec<Option<f64>>> = tracks
            .iter()
            .map(|&(_, last)| dets.iter().map(|&d| cost(last, d)).collect())
            .collect();
        let mut taken = vec![false; dets.len()];
        for (r, c) in hungarian(&m) {
            ids[dets[c]] = tracks[r].0;
            tracks[r].1 = dets[c];
            taken[c] = true;
        }
        for (c, &d) in dets.iter().enumerate() {
            if !taken[c] {
                ids[d] = next;
                tracks.push((next, d));
                next += 1;
            }
        }
    }
    ids
}

#[cfg(test)]
mod tests {
    use super::*;
    use motfront::{Class, Detection, Pose};
    use nalgebra::{UnitQuaternion, Vector3};

    fn det(frame: usize, x: f64, y: f64) -> Detection {
        Detection {
            frame,
            class: Class::Chair,
            score: 1.0,
            bbox_2d: [0.0; 4],
            mask: None,
            nocs: None,
            voxels: None,
            pose: Some(Pose::new(
                Vector3::new(x, y, 0.0),
                UnitQuaternion::identity(),
                1.0,
            )),
            gt_instance: None,
        }
    }

    /// Hand-made probabilities: `p(i, j) = hi` for pairs with the same
    /// label, `lo` otherwise (labels are per flat index).
    fn probs(nodes: &Nodes, label: &[u32], hi: f64, lo: f64) -> HashMap<(usize, usize), f64> {
        let mut m = HashMap::new();
        for i in 0..nodes.len() {
            for j in 0..nodes.len() {
                let (fi, fj) = (nodes.frame[i], nodes.frame[j]);
                if fi < fj && fj - fi <= 4 {
                    m.insert((i, j), if label[i] == label[j] { hi } else { lo });
                }
            }
        }
        m
    }

    /// Whether two labellings are the same partition.
    fn same_partition(a: &[u64], b: &[u32]) -> bool {
        (0..a.len()).all(|i| (0..a.len()).all(|j| (a[i] == a[j]) == (b[i] == b[j])))
    }

    #[test]
    fn crossing_objects_keep_their_ids() {
        // Two objects cross at frame 2; the probabilities (not the
        // distances) say who is who.
        let mut frames = vec![];
        let mut label = vec![];
        for t in 0..5 {
            let x = -1.0 + 0.5 * t as f64;
            frames.push(vec![det(t, x, x), det(t, -x, x)]);
            label.extend([1, 2]);
        }
        let nodes = Nodes::new("x", &frames).unwrap();
        let ids = assemble(
            &nodes,
            &probs(&nodes, &label, 0.9, 0.2),
            &AssemblyConfig::default(),
        );
        assert!(same_partition(&ids, &label), "{ids:?}");
        assert_eq!(ids[0], 1);
        assert_eq!(ids[1], 2);
    }

    #[test]
    fn three_frame_occlusion_is_bridged() {
        // Object B is missing in frames 2, 3, 4 and reappears in frame 5.
        let mut frames = vec![];
        let mut label = vec![];
        for t in 0..8 {
            let mut f = vec![det(t, 0.1 * t as f64, 0.0)];
            label.push(1);
            if !(2..=4).contains(&t) {
                f.push(det(t, 2.0, 0.1 * t as f64));
                label.push(2);
            }
            frames.push(f);
        }
        let nodes = Nodes::new("x", &frames).unwrap();
        let ids = assemble(
            &nodes,
            &probs(&nodes, &label, 0.8, 0.1),
            &AssemblyConfig::default(),
        );
        assert!(same_partition(&ids, &label), "{ids:?}");
        assert_eq!(ids.iter().max(), Some(&2));
        // With a gap limit of 3 frames, the track breaks.
        let short = AssemblyConfig {
            max_gap: 3,
            ..Default::default()
        };
        let ids = assemble(&nodes, &probs(&nodes, &label, 0.8, 0.1), &short);
        assert_eq!(ids.iter().max(), Some(&3));
    }

    #[test]
    fn false_positive_gets_its_own_short_track() {
        let mut frames = vec![];
        let mut label = vec![];
        for t in 0..6 {
            let mut f = vec![det(t, 0.0, 0.1 * t as f64)];
            label.push(1);
            if t == 3 {
                f.push(det(t, 0.05, 0.3)); // right next to the object
                label.push(99);
            }
            frames.push(f);
        }
        let nodes = Nodes::new("x", &frames).unwrap();
        let ids = assemble(
            &nodes,
            &probs(&nodes, &label, 0.9, 0.05),
            &AssemblyConfig::default(),
        );
        assert!(same_partition(&ids, &label), "{ids:?}");
        let fp = nodes.in_frame(3).start + 1;
        assert_eq!(ids.iter().filter(|&&i| i == ids[fp]).count(), 1);
    }

    #[test]
    fn ties_are_broken_by_centre_distance() {
        // Equal probabilities everywhere: the nearer detection wins.
        let frames = vec![
            vec![det(0, 0.0, 0.0), det(0, 1.0, 0.0)],
            vec![det(1, 1.02, 0.0), det(1, 0.02, 0.0)],
        ];
        let nodes = Nodes::new("x", &frames).unwrap();
        let mut p = HashMap::new();
        for i in 0..2 {
            for j in 2..4 {
                p.insert((i, j), 0.7);
            }
        }
        let ids = assemble(&nodes, &p, &AssemblyConfig::default());
        assert_eq!(ids, vec![1, 2, 2, 1]);
    }
}
