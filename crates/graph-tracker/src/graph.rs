//! The tracking graph: detections of a sliding window of frames as nodes,
//! candidate associations between them as edges.
//!
//! # Window rule
//!
//! A window of `W` frames (default 5) starting at frame `s` holds every
//! detection of frames `s, …, s + W − 1`. An edge joins detection `i` of
//! frame `t` and detection `j` of frame `t'` when `t < t' ≤ t + W − 1`
//! (so from every frame to the next `W − 1`, i.e. `t+1 … t+4` for W = 5),
//! both inside the window. Edges are stored once, from the earlier to the
//! later detection, and carry messages both ways. Two optional gates
//! prune edges that cannot be associations: both detections must have the
//! same class (`same_class_only`, default on) and centres closer than
//! `max_speed · Δframe` metres (default 1.0 m per frame). Windows start at `s = 0, 1, …,
//! T − W` (stride 1); a sequence shorter than `W` frames is one window.

use std::collections::HashMap;

use motfront::{Class, Detection};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::geom::wrap_angle;
use crate::{Error, Result};

/// Graph construction settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// Window length in frames (5).
    pub window: usize,
    /// Window stride in frames (1).
    pub stride: usize,
    /// Only connect detections of the same class (true).
    pub same_class_only: bool,
    /// Only connect detections whose centres are closer than this many
    /// metres per frame of time difference (1.0 m/frame); `None` connects all.
    pub max_speed: Option<f64>,
    /// Multipliers applied to the 8 edge input features before the network
    /// (input normalisation): `[10, 10, 10, 5, 5, 5, 10, 0.5]`, i.e.
    /// translation in decimetres, angles in units of ~11°, log scale ×10
    /// and Δframe halved.
    pub feature_scale: [f32; EDGE_FEATURES],
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            window: 5,
            stride: 1,
            same_class_only: true,
            max_speed: Some(1.0),
            feature_scale: [10.0, 10.0, 10.0, 5.0, 5.0, 5.0, 10.0, 0.5],
        }
    }
}

/// Number of edge input features: Δt (3), ΔEuler (3), log scale ratio, Δframe.
pub const EDGE_FEATURES: usize = 8;

/// The per-detection quantities the graph needs, flattened over a sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Nodes {
    /// Frame of each detection.
    pub frame: Vec<usize>,
    /// Class of each detection.
    pub class: Vec<Class>,
    /// World centre.
    pub centre: Vec<Vector3<f64>>,
    /// Euler angles (see [`motfront::Pose::euler_xyz`]).
    pub euler: Vec<Vector3<f64>>,
    /// Scale (longest side, metres).
    pub scale: Vec<f64>,
    /// First flat index of each frame's detections (`frames + 1` entries).
    pub frame_start: Vec<usize>,
}

impl Nodes {
    /// Flattens per-frame detections. Every detection needs a pose with a
    /// positive scale; `name` names the sequence in errors.
    pub fn new(name: &str, frames: &[Vec<Detection>]) -> Result<Self> {
        let mut n = Nodes {
            frame: vec![],
            class: vec![],
            centre: vec![],
            euler: vec![],
            scale: vec![],
            frame_start: vec![0],
        };
        for (t, dets) in frames.iter().enumerate() {
            for (i, d) in dets.iter().enumerate() {
                let err = |m: &str| Error::Detection {
                    sequence: name.to_string(),
                    frame: t,
                    index: i,
                    message: m.to_string(),
                };
                let p = d.pose.ok_or_else(|| err("has no pose"))?;
                if !(p.scale > 0.0
                    && p.scale.is_finite()
                    && p.translation.iter().all(|v| v.is_finite()))
                {
                    return Err(err("pose has a non-finite value or a non-positive scale"));
                }
                n.frame.push(t);
                n.class.push(d.class);
                n.centre.push(p.translation);
                n.euler.push(p.euler_xyz());
                n.scale.push(p.scale);
            }
            n.frame_start.push(n.frame.len());
        }
        Ok(n)
    }

    /// Number of detections.
    pub fn len(&self) -> usize {
        self.frame.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.frame.is_empty()
    }

    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.frame_start.len() - 1
    }

    /// Flat indices of frame `t`'s detections.
    pub fn in_frame(&self, t: usize) -> std::ops::Range<usize> {
        self.frame_start[t]..self.frame_start[t + 1]
    }

    /// Edge input features from detection `i` to the later detection `j`:
    /// `[t_j − t_i (3), wrap(euler_j − euler_i) (3), ln(c_j / c_i), frame_j − frame_i]`.
    pub fn edge_features(&self, i: usize, j: usize) -> [f32; EDGE_FEATURES] {
        let dt = self.centre[j] - self.centre[i];
        let de = self.euler[j] - self.euler[i];
        [
            dt.x as f32,
            dt.y as f32,
            dt.z as f32,
            wrap_angle(de.x) as f32,
            wrap_angle(de.y) as f32,
            wrap_angle(de.z) as f32,
            (self.scale[j] / self.scale[i]).ln() as f32,
            (self.frame[j] as f32) - (self.frame[i] as f32),
        ]
    }
}

/// The windows of a sequence, batched as one disjoint graph.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct BatchGraph {
    /// For each graph node, the flat detection index it stands for.
    pub node_det: Vec<u32>,
    /// Source (earlier) graph node of each edge.
    pub src: Vec<u32>,
    /// Destination (later) graph node of each edge.
    pub dst: Vec<u32>,
    /// The detection pair `(earlier, later)` of each edge.
    pub pair: Vec<(usize, usize)>,
    /// Edge input features, `EDGE_FEATURES` per edge, row-major.
    pub features: Vec<f32>,
    /// Number of windows.
    pub num_windows: usize,
}

impl BatchGraph {
    /// Number of graph nodes.
    pub fn num_nodes(&self) -> usize {
        self.node_det.len()
    }
    /// Number of edges.
    pub fn num_edges(&self) -> usize {
        self.src.len()
    }

    /// Appends the window of frames `[start, start + window)`.
    pub fn push_window(&mut self, nodes: &Nodes, cfg: &GraphConfig, start: usize) {
        let end = (start + cfg.window.max(1)).min(nodes.num_frames());
        if start >= end {
            return;
        }
        let base = self.node_det.len() as u32;
        let first = nodes.frame_start[start];
        let last = nodes.frame_start[end];
        self.node_det.extend((first..last).map(|d| d as u32));
        for i in first..last {
            for j in nodes.frame_start[nodes.frame[i] + 1]..last {
                if cfg.same_class_only && nodes.class[i] != nodes.class[j] {
                    continue;
                }
                if let Some(v) = cfg.max_speed {
                    let df = (nodes.frame[j] - nodes.frame[i]) as f64;
                    if (nodes.centre[j] - nodes.centre[i]).norm() > v * df {
                        continue;
                    }
                }
                self.src.push(base + (i - first) as u32);
                self.dst.push(base + (j - first) as u32);
                self.pair.push((i, j));
                let f = nodes.edge_features(i, j);
                self.features
                    .extend(f.iter().zip(&cfg.feature_scale).map(|(a, b)| a * b));
            }
        }
        self.num_windows += 1;
    }

    /// Every window of a sequence (see the module docs for the rule).
    pub fn sequence(nodes: &Nodes, cfg: &GraphConfig) -> Self {
        let mut g = Self::default();
        for s in window_starts(nodes.num_frames(), cfg) {
            g.push_window(nodes, cfg, s);
        }
        g
    }
}

/// Start frames of the sliding windows over `num_frames` frames: `0, stride,
/// …`, plus `T − W` so that the last frames are covered.
pub fn window_starts(num_frames: usize, cfg: &GraphConfig) -> Vec<usize> {
    let w = cfg.window.max(1);
    if num_frames == 0 {
        return vec![];
    }
    if num_frames <= w {
        return vec![0];
    }
    let last = num_frames - w;
    let mut v: Vec<usize> = (0..=last).step_by(cfg.stride.max(1)).collect();
    if v.last() != Some(&last) {
        v.push(last);
    }
    v
}

/// Averages the edge probabilities of overlapping windows: every edge of
/// the batch contributes to its detection pair's mean.
pub fn combine_probabilities(g: &BatchGraph, probs: &[f32]) -> HashMap<(usize, usize), f64> {
    let mut acc: HashMap<(usize, usize), (f64, u32)> = HashMap::new();
    for (pair, &p) in g.pair.iter().zip(probs) {
        let e = acc.entry(*pair).or_insert((0.0, 0));
        e.0 += f64::from(p);
        e.1 += 1;
    }
    acc.into_iter()
        .map(|(k, (s, n))| (k, s / f64::from(n)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::oracle::{fixture_voxels, oracle_detections, OracleConfig};
    use crate::synth::crossing_sequence;

    #[test]
    fn window_starts_cover_the_sequence() {
        let cfg = GraphConfig::default();
        assert_eq!(window_starts(0, &cfg), Vec::<usize>::new());
        assert_eq!(window_starts(3, &cfg), vec![0]);
        assert_eq!(window_starts(7, &cfg), vec![0, 1, 2]);
        let c2 = GraphConfig { stride: 2, ..cfg };
        assert_eq!(window_starts(8, &c2), vec![0, 2, 3]);
    }

    #[test]
    fn edges_follow_the_window_rule() {
        let seq = crossing_sequence(9, 0);
        let frames = oracle_detections(&seq, &fixture_voxels(&seq), &OracleConfig::none(), 0);
        let nodes = Nodes::new(&seq.name, &frames).unwrap();
        let cfg = GraphConfig {
            max_speed: None,
            feature_scale: [1.0; 8],
            ..Default::default()
        };
        let mut g = BatchGraph::default();
        g.push_window(&nodes, &cfg, 2);
        // 5 frames x 3 objects; per class: chairs 2 per frame, table 1.
        assert_eq!(g.num_nodes(), 15);
        // Frame pairs (t, t') with t < t' in a window of 5: 10. Chairs: 4
        // edges per frame pair, table: 1.
        assert_eq!(g.num_edges(), 10 * 5);
        for (e, &(i, j)) in g.pair.iter().enumerate() {
            let (fi, fj) = (nodes.frame[i], nodes.frame[j]);
            assert!(fi < fj && fj <= fi + 4 && fi >= 2 && fj <= 6);
            assert_eq!(nodes.class[i], nodes.class[j]);
            assert_eq!(g.features[e * EDGE_FEATURES + 7], (fj - fi) as f32);
            assert_eq!(g.node_det[g.src[e] as usize] as usize, i);
            assert_eq!(g.node_det[g.dst[e] as usize] as usize, j);
        }
        // The whole sequence: 5 windows, and every edge pair of Δf = 1 in
        // the middle appears in 4 windows.
        let all = BatchGraph::sequence(&nodes, &cfg);
        assert_eq!(all.num_windows, 5);
        let probs: Vec<f32> = (0..all.num_edges()).map(|e| e as f32).collect();
        let comb = combine_probabilities(&all, &probs);
        let (a, b) = (nodes.in_frame(4).start, nodes.in_frame(5).start);
        let occurrences: Vec<f32> = all
            .pair
            .iter()
            .zip(&probs)
            .filter(|(p, _)| **p == (a, b))
            .map(|(_, &v)| v)
            .collect();
        assert_eq!(occurrences.len(), 4);
        let mean = occurrences.iter().map(|&v| f64::from(v)).sum::<f64>() / 4.0;
        assert!((comb[&(a, b)] - mean).abs() < 1e-9);
    }

    #[test]
    fn edge_features_are_relative_pose() {
        let seq = crossing_sequence(3, 0);
        let frames = oracle_detections(&seq, &fixture_voxels(&seq), &OracleConfig::none(), 0);
        let nodes = Nodes::new(&seq.name, &frames).unwrap();
        let (i, j) = (nodes.in_frame(0).start, nodes.in_frame(2).start);
        let f = nodes.edge_features(i, j);
        // Chair 1 moves (0.04, 0.04, 0) per frame, no rotation, same scale.
        let want = [0.08, 0.08, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0];
        for (a, b) in f.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{f:?}");
        }
    }

    #[test]
    fn missing_pose_is_a_clear_error() {
        let seq = crossing_sequence(2, 0);
        let mut frames = oracle_detections(&seq, &fixture_voxels(&seq), &OracleConfig::none(), 0);
        frames[1][0].pose = None;
        let e = Nodes::new("s", &frames).unwrap_err().to_string();
        assert!(e.contains("frame 1") && e.contains("no pose"), "{e}");
    }
}
