//! The trackers behind one interface: the graph tracker and the baselines.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;
use std::str::FromStr;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use motfront::{Detection, Track};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::assemble::{assemble, AssemblyConfig};
use crate::baselines::{track_f2f, track_kalman, track_l2, F2fConfig, KalmanConfig, L2Config};
use crate::graph::{combine_probabilities, BatchGraph, GraphConfig, Nodes};
use crate::model::{voxel_tensor, GraphTensors, ModelConfig, TrackerNet};
use crate::post::{
    build_tracks, prune_tracks, reidentify, smooth_tracks, steady_extents, track_shapes,
    FillConfig, PostConfig, SceneViews, TrackShape,
};
use crate::{Error, Result};

/// Which tracker.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackerKind {
    /// The message passing graph tracker.
    Graph,
    /// Nearest centre with a gate.
    L2,
    /// Frame-to-frame ICP.
    F2f,
    /// Constant-velocity Kalman filter (AB3DMOT-style).
    Kalman,
}

impl TrackerKind {
    /// All kinds.
    pub const ALL: [TrackerKind; 4] = [
        TrackerKind::Graph,
        TrackerKind::L2,
        TrackerKind::F2f,
        TrackerKind::Kalman,
    ];
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            TrackerKind::Graph => "graph",
            TrackerKind::L2 => "l2",
            TrackerKind::F2f => "f2f",
            TrackerKind::Kalman => "kalman",
        }
    }
}

impl fmt::Display for TrackerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TrackerKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .iter()
            .copied()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                Error::invalid(
                    "tracker",
                    "name",
                    format!("unknown tracker `{s}`; valid: graph, l2, f2f, kalman"),
                )
            })
    }
}

/// `config.json` of a saved graph tracker: everything needed to rebuild it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ModelFile {
    /// Network sizes.
    pub model: ModelConfig,
    /// Graph construction.
    pub graph: GraphConfig,
    /// Trajectory assembly.
    pub assembly: AssemblyConfig,
    /// Re-identification and gap filling after assembly.
    pub post: PostConfig,
    /// Free-form training provenance.
    pub info: serde_json::Value,
}

impl ModelFile {
    /// Errors on a setting that would make tracking meaningless rather than
    /// fail (a window of one frame has no edge, a negative speed gate
    /// connects nothing), naming `context` (the file) and the field.
    pub fn validate(&self, context: &str) -> Result<()> {
        let bad = |field: &str, message: String| Err(Error::invalid(context, field, message));
        let g = &self.graph;
        if g.window < 2 {
            return bad(
                "graph.window",
                format!("{} frames: a window needs at least 2", g.window),
            );
        }
        if g.stride == 0 || g.stride > g.window {
            return bad(
                "graph.stride",
                format!(
                    "{}: 1 to the window's {} frames (a longer stride skips frames)",
                    g.stride, g.window
                ),
            );
        }
        if let Some(v) = g.max_speed.filter(|v| !(v.is_finite() && *v > 0.0)) {
            return bad(
                "graph.max_speed",
                format!("{v} is not a positive number of metres per frame (null: no gate)"),
            );
        }
        if let Some(v) = g.feature_scale.iter().find(|v| !v.is_finite()) {
            return bad("graph.feature_scale", format!("{v} is not finite"));
        }
        let m = &self.model;
        if m.mp_steps == 0 {
            return bad(
                "model.mp_steps",
                "0: the edges need at least one message passing step".into(),
            );
        }
        // 0 counts as 1 (the network's own reading).
        if m.classify_from > m.mp_steps {
            return bad(
                "model.classify_from",
                format!(
                    "{}: the first classified step is one of the {} message passing steps",
                    m.classify_from, m.mp_steps
                ),
            );
        }
        if !m.leaky_slope.is_finite() {
            return bad(
                "model.leaky_slope",
                format!("{} is not finite", m.leaky_slope),
            );
        }
        let a = &self.assembly;
        if !(0.0..=1.0).contains(&a.threshold) {
            return bad(
                "assembly.threshold",
                format!("{} is not a probability (0 to 1)", a.threshold),
            );
        }
        if a.max_gap == 0 {
            return bad(
                "assembly.max_gap",
                "0 frames bridges nothing: at least 1".into(),
            );
        }
        if !(a.tie_weight.is_finite() && a.tie_weight >= 0.0) {
            return bad(
                "assembly.tie_weight",
                format!("{} is not a finite weight of at least 0", a.tie_weight),
            );
        }
        self.post.smooth.validate(context)
    }
}

/// Combined edge probabilities keyed by `(earlier, later)` flat detection indices.
pub type EdgeProbs = HashMap<(usize, usize), f64>;

/// Name of the weights file in a model folder.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// Name of the configuration file in a model folder.
pub const CONFIG_FILE: &str = "config.json";

/// Voxel grids per encoder forward pass.
const ENCODE_CHUNK: usize = 8;

/// The graph tracker: a network and its graph and assembly settings.
pub struct GraphTracker {
    /// The configuration it was built from.
    pub file: ModelFile,
    net: TrackerNet,
    device: Device,
    dtype: DType,
}

impl GraphTracker {
    /// A fresh network with weights drawn from `seed` (uniform in
    /// `±1/√fan_in`, biases included), and the variables to train.
    pub fn init(
        file: ModelFile,
        seed: u64,
        dtype: DType,
        device: &Device,
    ) -> Result<(Self, VarMap)> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, dtype, device);
        let net = TrackerNet::new(&file.model, vb)?;
        let mut vars: Vec<(String, candle_core::Var)> = varmap
            .data()
            .lock()
            .map_err(|_| Error::invalid("varmap", "lock", "poisoned"))?
            .clone()
            .into_iter()
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Weights are `(out, in, …)`; a bias shares its weight's fan-in.
        let fan_in: HashMap<String, usize> = vars
            .iter()
            .filter(|(n, _)| n.ends_with(".weight"))
            .map(|(n, v)| {
                (
                    n.trim_end_matches(".weight").to_string(),
                    v.elem_count() / v.dims()[0].max(1),
                )
            })
            .collect();
        for (name, var) in &vars {
            let stem = name.trim_end_matches(".weight").trim_end_matches(".bias");
            let bound = 1.0 / (fan_in.get(stem).copied().unwrap_or(1).max(1) as f64).sqrt();
            let vals: Vec<f64> = (0..var.elem_count())
                .map(|_| (rng.random::<f64>() * 2.0 - 1.0) * bound)
                .collect();
            var.set(&Tensor::from_vec(vals, var.shape(), device)?.to_dtype(dtype)?)?;
        }
        Ok((
            Self {
                file,
                net,
                device: device.clone(),
                dtype,
            },
            varmap,
        ))
    }

    /// Loads `config.json` and `model.safetensors` from a model folder.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let path = dir.join(CONFIG_FILE);
        let file: ModelFile = motfront::io::read_json(&path).map_err(|e| {
            // A detector's folder holds the same two file names.
            let is_detector = motfront::io::read_json::<serde_json::Value>(&path)
                .is_ok_and(|v| v.get("preset").is_some() && v.get("graph").is_none());
            if is_detector {
                Error::invalid(
                    dir.display().to_string(),
                    "config.json",
                    "is a detector's model folder (its config.json has `preset`), not a graph \
                     tracker's",
                )
            } else {
                e.into()
            }
        })?;
        file.validate(&path.display().to_string())?;
        let weights = dir.join(WEIGHTS_FILE);
        let bytes = std::fs::read(&weights).map_err(|e| Error::io(&weights, e))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, device).map_err(|e| {
            Error::invalid(
                weights.display().to_string(),
                "safetensors",
                format!("not a readable weights file: {e}"),
            )
        })?;
        let mut named: Vec<(&str, &candle_core::Tensor)> =
            tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
        named.sort_by_key(|&(k, _)| k);
        if let Some(name) = nn_ops::first_non_finite(named)? {
            return Err(Error::invalid(
                weights.display().to_string(),
                name,
                "holds NaN or infinite values (a diverged or corrupted model)",
            ));
        }
        let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
        let net = TrackerNet::new(&file.model, vb).map_err(|e| {
            Error::invalid(
                weights.display().to_string(),
                "weights",
                format!("do not match {}: {e}", CONFIG_FILE),
            )
        })?;
        Ok(Self {
            file,
            net,
            device: device.clone(),
            dtype: DType::F32,
        })
    }

    /// Saves weights (atomically) and `config.json` into `dir`.
    pub fn save(dir: &Path, file: &ModelFile, varmap: &VarMap) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        motfront::io::write_atomic_via(&dir.join(WEIGHTS_FILE), |tmp| {
            varmap.save(tmp).map_err(Error::from)
        })?;
        motfront::io::write_json(&dir.join(CONFIG_FILE), file)?;
        Ok(())
    }

    /// The network.
    pub fn net(&self) -> &TrackerNet {
        &self.net
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The float type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Node embeddings of every detection, `(D, node_dim)`, differentiable
    /// in the network's weights (training).
    pub fn node_embeddings(&self, name: &str, frames: &[Vec<Detection>]) -> Result<Tensor> {
        self.node_embeddings_with(name, frames, true)
    }

    fn node_embeddings_with(
        &self,
        name: &str,
        frames: &[Vec<Detection>],
        grad: bool,
    ) -> Result<Tensor> {
        let n: usize = frames.iter().map(Vec::len).sum();
        if !self.file.model.use_geometry {
            return Ok(self.net.embed_nodes(None, n, self.dtype, &self.device)?);
        }
        let mut grids = Vec::with_capacity(n);
        for (t, dets) in frames.iter().enumerate() {
            for (i, d) in dets.iter().enumerate() {
                let v = d.voxels.as_deref().ok_or_else(|| Error::Detection {
                    sequence: name.to_string(),
                    frame: t,
                    index: i,
                    message: "has no voxel grid (the graph tracker needs one unless --no-geometry)"
                        .into(),
                })?;
                grids.push(v);
            }
        }
        if grids.is_empty() {
            return Ok(Tensor::zeros(
                (0, self.file.model.node_dim),
                self.dtype,
                &self.device,
            )?);
        }
        if !grad {
            // Each grid through the whole encoder in one task, no columns.
            return Ok(self
                .net
                .embed_grids_inference(&grids, self.dtype, &self.device)?);
        }
        // Training: in small chunks, as the first conv's columns take 1 MB
        // per grid, and a chunk that stays in cache is several times faster
        // than one large batch (docs/tracker.md).
        let mut parts = Vec::new();
        for chunk in grids.chunks(ENCODE_CHUNK) {
            let v = voxel_tensor(chunk, self.dtype, &self.device)?;
            parts.push(
                self.net
                    .embed_nodes(Some(&v), chunk.len(), self.dtype, &self.device)?,
            );
        }
        Ok(Tensor::cat(&parts, 0)?)
    }

    /// Combined edge probabilities of a sequence (mean over the windows
    /// holding each edge), keyed by flat detection indices.
    pub fn edge_probabilities(
        &self,
        name: &str,
        frames: &[Vec<Detection>],
    ) -> Result<(Nodes, EdgeProbs)> {
        let nodes = Nodes::new(name, frames)?;
        let g = BatchGraph::sequence(&nodes, &self.file.graph);
        if g.num_edges() == 0 {
            return Ok((nodes, HashMap::new()));
        }
        let emb = self.node_embeddings_with(name, frames, false)?;
        let gt = GraphTensors::new(&g, self.file.model.use_pose, self.dtype, &self.device)?;
        let logits = self.net.forward(&emb, &gt)?;
        let last = logits
            .last()
            .ok_or_else(|| Error::invalid("model", "classify_from", "no step is classified"))?;
        let probs: Vec<f32> = candle_nn::ops::sigmoid(last)?
            .to_dtype(DType::F32)?
            .to_vec1()?;
        Ok((nodes, combine_probabilities(&g, &probs)))
    }
}

/// Any tracker.
pub enum Tracker {
    /// The graph tracker.
    Graph(Box<GraphTracker>),
    /// `l2`.
    L2(L2Config),
    /// `f2f`.
    F2f(F2fConfig),
    /// `kalman`.
    Kalman(KalmanConfig),
}

impl Tracker {
    /// A baseline with its default settings (the graph tracker needs weights).
    pub fn baseline(kind: TrackerKind) -> Result<Self> {
        match kind {
            TrackerKind::Graph => Err(Error::invalid(
                "tracker",
                "graph",
                "the graph tracker needs a model; use GraphTracker::load",
            )),
            TrackerKind::L2 => Ok(Self::L2(L2Config::default())),
            TrackerKind::F2f => Ok(Self::F2f(F2fConfig::default())),
            TrackerKind::Kalman => Ok(Self::Kalman(KalmanConfig::default())),
        }
    }

    /// Which kind this is.
    pub fn kind(&self) -> TrackerKind {
        match self {
            Tracker::Graph(_) => TrackerKind::Graph,
            Tracker::L2(_) => TrackerKind::L2,
            Tracker::F2f(_) => TrackerKind::F2f,
            Tracker::Kalman(_) => TrackerKind::Kalman,
        }
    }

    /// How far back this tracker's own association reaches, in frames: the
    /// longest gap it can bridge before [`reidentify`] takes over.
    pub fn reach(&self) -> usize {
        match self {
            Tracker::Graph(g) => g.file.assembly.max_gap,
            Tracker::L2(c) => c.max_gap,
            Tracker::F2f(c) => c.max_gap,
            // A coasting track is matched against an extrapolation that
            // grows less reliable with every unmatched frame, so any gap of
            // two frames or more is also offered to re-identification.
            Tracker::Kalman(_) => 1,
        }
    }

    /// The post-association settings this tracker uses by default: the
    /// graph tracker's from its model file; for the baselines
    /// re-identification on and gap filling off (they are frame-by-frame
    /// methods, as in the paper).
    pub fn default_post(&self) -> PostConfig {
        match self {
            Tracker::Graph(g) => g.file.post.clone(),
            _ => PostConfig {
                fill: FillConfig::off(),
                ..PostConfig::default()
            },
        }
    }

    /// Track ids for every detection, `ids[t][i]` for `frames[t][i]`, with
    /// the default post-association settings. Never reads `gt_instance`.
    pub fn associate(&self, name: &str, frames: &[Vec<Detection>]) -> Result<Vec<Vec<u64>>> {
        self.associate_with(name, frames, &self.default_post())
    }

    /// [`Tracker::associate`] with explicit re-identification settings.
    pub fn associate_with(
        &self,
        name: &str,
        frames: &[Vec<Detection>],
        post: &PostConfig,
    ) -> Result<Vec<Vec<u64>>> {
        let (nodes, mut flat) = match self {
            Tracker::Graph(g) => {
                let (nodes, probs) = g.edge_probabilities(name, frames)?;
                let ids = assemble(&nodes, &probs, &g.file.assembly);
                (nodes, ids)
            }
            Tracker::L2(c) => {
                let nodes = Nodes::new(name, frames)?;
                let ids = track_l2(&nodes, c);
                (nodes, ids)
            }
            Tracker::F2f(c) => {
                let nodes = Nodes::new(name, frames)?;
                let ids = track_f2f(&nodes, frames, c);
                (nodes, ids)
            }
            Tracker::Kalman(c) => {
                let nodes = Nodes::new(name, frames)?;
                let ids = track_kalman(&nodes, c);
                (nodes, ids)
            }
        };
        reidentify(&nodes, &mut flat, self.reach(), &post.reid);
        Ok((0..nodes.num_frames())
            .map(|t| nodes.in_frame(t).map(|d| flat[d]).collect())
            .collect())
    }

    /// The tracker's output for a sequence with the default settings and
    /// no views (so no gap filling): one [`Track`] per detection.
    pub fn track(&self, name: &str, frames: &[Vec<Detection>]) -> Result<Vec<Track>> {
        self.track_with(name, frames, None, &self.default_post())
    }

    /// The tracker's output for a sequence: one [`Track`] per detection,
    /// plus the filled gaps when `post.fill` is on and `views` are given,
    /// without the tracks shorter than `post.prune.min_len` detections,
    /// with centres smoothed when `post.smooth` is on, and with each
    /// track's median box size and scale on all its rows (see
    /// [`crate::post`]). Rows are ordered by frame, then track id.
    pub fn track_with(
        &self,
        name: &str,
        frames: &[Vec<Detection>],
        views: Option<&SceneViews>,
        post: &PostConfig,
    ) -> Result<Vec<Track>> {
        Ok(self.track_inner(name, frames, views, post, false)?.0)
    }

    /// [`Tracker::track_with`], plus the shape of every track it outputs
    /// ([`crate::post::track_shapes`]: the mean of its detections' voxel
    /// grids), in track id order. The rows are exactly `track_with`'s.
    pub fn track_and_reconstruct(
        &self,
        name: &str,
        frames: &[Vec<Detection>],
        views: Option<&SceneViews>,
        post: &PostConfig,
    ) -> Result<(Vec<Track>, Vec<TrackShape>)> {
        self.track_inner(name, frames, views, post, true)
    }

    fn track_inner(
        &self,
        name: &str,
        frames: &[Vec<Detection>],
        views: Option<&SceneViews>,
        post: &PostConfig,
        shapes: bool,
    ) -> Result<(Vec<Track>, Vec<TrackShape>)> {
        post.smooth.validate("post-association settings")?;
        let ids = self.associate_with(name, frames, post)?;
        let mut rows = build_tracks(name, frames, &ids, views, &post.fill);
        prune_tracks(&mut rows, frames, &ids, &post.prune);
        smooth_tracks(&mut rows, &post.smooth);
        steady_extents(&mut rows);
        let shapes = if shapes {
            let kept = rows.iter().map(|r| r.track_id).collect();
            track_shapes(frames, &ids, &kept)
        } else {
            Vec::new()
        };
        Ok((rows, shapes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::oracle::OracleConfig;

    /// A config.json edited into nonsense is refused, naming the field.
    #[test]
    fn nonsense_settings_are_refused_naming_the_field() {
        ModelFile::default().validate("c.json").unwrap();
        type Edit = fn(&mut ModelFile);
        let cases: [(&str, Edit); 7] = [
            ("graph.window", |f| f.graph.window = 0),
            ("graph.stride", |f| f.graph.stride = 0),
            ("graph.max_speed", |f| f.graph.max_speed = Some(-1.0)),
            ("model.classify_from", |f| f.model.classify_from = 9),
            ("assembly.threshold", |f| f.assembly.threshold = 1.5),
            ("assembly.max_gap", |f| f.assembly.max_gap = 0),
            ("post.smooth.sigma", |f| {
                f.post.smooth = crate::post::SmoothConfig::with_sigma(0.0)
            }),
        ];
        for (field, edit) in cases {
            let mut f = ModelFile::default();
            edit(&mut f);
            let e = f.validate("c.json").unwrap_err().to_string();
            assert!(e.contains("c.json") && e.contains(field), "{field}: {e}");
        }
        // No speed gate is a setting, not an error.
        let mut f = ModelFile::default();
        f.graph.max_speed = None;
        f.validate("c.json").unwrap();
    }
    use crate::source::{DetectionSource, SceneData};
    use crate::synth::random_sequence;

    /// MOTA of a tracker over scenes, with the metrics crate's standard protocol.
    pub(crate) fn mota(
        tracker: &Tracker,
        scenes: &[SceneData],
        src: &DetectionSource,
        seed: u64,
    ) -> f64 {
        let mut gt = Vec::new();
        let mut pred = Vec::new();
        for s in scenes {
            let frames = src.detections(s, seed).unwrap();
            for t in tracker.track(&s.seq.name, &frames).unwrap() {
                pred.push(metrics::TrackRecord::from_track(&t));
            }
            gt.extend(metrics::gt_from_sequence(&s.seq));
        }
        metrics::evaluate(&gt, &pred, &metrics::EvalConfig::default())
            .unwrap()
            .overall
            .mota
    }

    fn scenes(n: usize, seed: u64) -> Vec<SceneData> {
        (0..n)
            .map(|k| SceneData::from_sequence(random_sequence(5, 25, 0.05, seed + k as u64)))
            .collect()
    }

    #[test]
    fn baselines_are_perfect_on_exact_detections() {
        let sc = scenes(4, 100);
        let src = DetectionSource::Oracle(OracleConfig::none());
        for kind in [TrackerKind::L2, TrackerKind::F2f, TrackerKind::Kalman] {
            let m = mota(&Tracker::baseline(kind).unwrap(), &sc, &src, 0);
            assert_eq!(m, 1.0, "{kind}");
        }
    }

    #[test]
    fn tracker_kind_names_roundtrip() {
        for k in TrackerKind::ALL {
            assert_eq!(k.name().parse::<TrackerKind>().unwrap(), k);
        }
        assert!("nope"
            .parse::<TrackerKind>()
            .unwrap_err()
            .to_string()
            .contains("graph, l2"));
        assert!(Tracker::baseline(TrackerKind::Graph).is_err());
    }

    #[test]
    fn weights_with_an_infinity_are_a_load_error_naming_the_tensor() {
        let dir = tempfile::tempdir().unwrap();
        let file = file_with_model();
        let (_, varmap) = GraphTracker::init(file.clone(), 3, DType::F32, &Device::Cpu).unwrap();
        GraphTracker::save(dir.path(), &file, &varmap).unwrap();
        assert!(GraphTracker::load(dir.path(), &Device::Cpu).is_ok());
        let w = dir.path().join(WEIGHTS_FILE);
        let mut map = candle_core::safetensors::load(&w, &Device::Cpu).unwrap();
        let name = map.keys().min().unwrap().clone();
        let t = &map[&name];
        let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        v[0] = f32::INFINITY;
        let bad = candle_core::Tensor::from_vec(v, t.shape(), &Device::Cpu).unwrap();
        map.insert(name.clone(), bad);
        candle_core::safetensors::save(&map, &w).unwrap();
        let err = GraphTracker::load(dir.path(), &Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains(&format!("`{name}`")) && err.contains("NaN or infinite"),
            "{err}"
        );
    }

    #[test]
    fn a_diverging_run_stops_with_an_error_and_saves_nothing_of_it() {
        let dir = tempfile::tempdir().unwrap();
        let train_sc = scenes(2, 1000);
        let src = DetectionSource::Oracle(OracleConfig::default());
        let tc = crate::train::TrainConfig {
            epochs: 2,
            lr: 1e30,
            ..Default::default()
        };
        let never = std::sync::atomic::AtomicBool::new(false);
        let train_into = |out: &std::path::Path| {
            crate::train::train(
                file_with_model(),
                &tc,
                &src,
                &train_sc,
                &[],
                out,
                false,
                &mut |_| {},
                &never,
            )
        };
        let r = train_into(dir.path());
        let Err(crate::Error::Diverged {
            epoch, completed, ..
        }) = r
        else {
            panic!("{r:?}")
        };
        assert_eq!(completed, epoch - 1);
        // The folder holds what the completed epochs saved, nothing more:
        // no model at all when the first epoch diverged.
        assert_eq!(dir.path().join(WEIGHTS_FILE).exists(), completed > 0);
        // A folder the run created is not left behind empty.
        let fresh = dir.path().join("new");
        let r = train_into(&fresh);
        assert!(matches!(r, Err(crate::Error::Diverged { .. })), "{r:?}");
        assert_eq!(fresh.exists(), completed > 0);
    }

    #[test]
    fn training_lowers_the_loss_and_resumes() {
        let dir = tempfile::tempdir().unwrap();
        let train_sc = scenes(6, 1000);
        let val_sc = scenes(1, 2000);
        let src = DetectionSource::Oracle(OracleConfig::default());
        let train_into = |f: ModelFile, t: &crate::train::TrainConfig, d: &std::path::Path| {
            let never = std::sync::atomic::AtomicBool::new(false);
            crate::train::train(
                f,
                t,
                &src,
                &train_sc,
                &val_sc,
                d,
                false,
                &mut |_| {},
                &never,
            )
        };
        let model = crate::model::ModelConfig {
            use_geometry: false,
            ..crate::model::ModelConfig::tiny()
        };
        let file = ModelFile {
            model,
            ..Default::default()
        };
        let tc = crate::train::TrainConfig {
            epochs: 3,
            lr: 3e-3,
            ..Default::default()
        };
        let state = train_into(file.clone(), &tc, dir.path()).unwrap();
        assert_eq!(state.epoch, 3);
        let (first, last) = (state.history[0].train_loss, state.history[2].train_loss);
        assert!(last < first, "loss {first} -> {last}");
        assert!(state.history.iter().all(|h| h.val_mota.is_some()));
        // The saved model loads and tracks.
        let g = Tracker::Graph(Box::new(
            GraphTracker::load(dir.path(), &Device::Cpu).unwrap(),
        ));
        assert!(mota(&g, &val_sc, &src, 1).is_finite());
        // Resuming continues from the checkpoint and keeps the history.
        let tc4 = crate::train::TrainConfig {
            epochs: 4,
            ..tc.clone()
        };
        let s2 = train_into(file.clone(), &tc4, dir.path()).unwrap();
        assert_eq!(s2.epoch, 4);
        assert_eq!(s2.history[..3], state.history[..]);
        // Resuming gives the same weights as an uninterrupted run.
        let dir2 = tempfile::tempdir().unwrap();
        let s3 = train_into(file, &tc4, dir2.path()).unwrap();
        assert_eq!(
            s3.history.last().map(|h| h.train_loss),
            s2.history.last().map(|h| h.train_loss)
        );
        let w1 = std::fs::read(dir.path().join(WEIGHTS_FILE)).unwrap();
        let w2 = std::fs::read(dir2.path().join(WEIGHTS_FILE)).unwrap();
        assert_eq!(w1, w2);

        // Stopped (Ctrl-C) during epoch 2: the epoch-1 checkpoint is kept,
        // and running again ends with the uninterrupted run's weights.
        let dir3 = tempfile::tempdir().unwrap();
        let stop = std::sync::atomic::AtomicBool::new(false);
        let r = crate::train::train(
            file_with_model(),
            &tc4,
            &src,
            &train_sc,
            &val_sc,
            dir3.path(),
            false,
            &mut |l| {
                if l.starts_with("epoch 1/") {
                    stop.store(true, std::sync::atomic::Ordering::SeqCst);
                }
            },
            &stop,
        );
        assert!(
            matches!(r, Err(crate::Error::Interrupted { completed: 1 })),
            "{r:?}"
        );
        train_into(file_with_model(), &tc4, dir3.path()).unwrap();
        assert_eq!(std::fs::read(dir3.path().join(WEIGHTS_FILE)).unwrap(), w1);
        // The model's config carries no wall times (state.json does), so
        // the two runs' model folders are byte-identical.
        let config = std::fs::read(dir3.path().join(CONFIG_FILE)).unwrap();
        assert_eq!(config, std::fs::read(dir.path().join(CONFIG_FILE)).unwrap());
        assert!(!String::from_utf8_lossy(&config).contains("\"seconds\""));
        let state = std::fs::read_to_string(dir3.path().join("state.json")).unwrap();
        assert!(state.contains("\"seconds\""));

        // Resuming with other settings is refused, naming each with both
        // values, and changes nothing.
        let geometry = ModelFile {
            model: crate::model::ModelConfig {
                use_geometry: true,
                ..file_model()
            },
            ..Default::default()
        };
        let lr = crate::train::TrainConfig {
            lr: 0.5,
            ..tc4.clone()
        };
        for (f, t, want) in [
            (
                &geometry,
                &tc4,
                "run.model.use_geometry: false in the run, true now",
            ),
            (
                &file_with_model(),
                &lr,
                "run.train.lr: 0.003 in the run, 0.5 now",
            ),
        ] {
            let e = train_into(f.clone(), t, dir.path())
                .unwrap_err()
                .to_string();
            assert!(e.contains(want) && e.contains("state.json"), "{e}");
        }
        // A state written before the settings were recorded in it is
        // checked against the run's config.json.
        let state_path = dir.path().join("state.json");
        let mut v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&state_path).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("run");
        std::fs::write(&state_path, serde_json::to_vec(&v).unwrap()).unwrap();
        let e = train_into(file_with_model(), &lr, dir.path())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("train.lr: 0.003 in the run, 0.5 now") && e.contains("config.json"),
            "{e}"
        );
        assert_eq!(std::fs::read(dir.path().join(WEIGHTS_FILE)).unwrap(), w1);
        // A folder with a model but no run to resume (a finished or
        // shipped model, another stage's folder) is not overwritten.
        std::fs::remove_file(dir2.path().join("checkpoint.safetensors")).unwrap();
        let e = train_into(file_with_model(), &tc4, dir2.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("would overwrite"), "{e}");
        assert_eq!(std::fs::read(dir2.path().join(WEIGHTS_FILE)).unwrap(), w1);
    }

    /// The tiny network of [`training_lowers_the_loss_and_resumes`].
    fn file_model() -> crate::model::ModelConfig {
        crate::model::ModelConfig {
            use_geometry: false,
            ..crate::model::ModelConfig::tiny()
        }
    }

    fn file_with_model() -> ModelFile {
        ModelFile {
            model: file_model(),
            ..Default::default()
        }
    }

    #[test]
    fn shipped_model_is_perfect_on_exact_detections_and_compared_with_l2_under_noise() {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default/tracker");
        let g = Tracker::Graph(Box::new(GraphTracker::load(&dir, &Device::Cpu).unwrap()));
        // Fast objects (up to 0.3 m/frame), crossing paths: synthetic, not the test set.
        let sc: Vec<SceneData> = (0..6)
            .map(|k| SceneData::from_sequence(random_sequence(6, 25, 0.3, 500 + k)))
            .collect();
        let exact = DetectionSource::Oracle(OracleConfig::none());
        assert_eq!(mota(&g, &sc, &exact, 0), 1.0);
        let noisy = DetectionSource::Oracle(OracleConfig::default());
        let mg = mota(&g, &sc, &noisy, 11);
        let ml = mota(
            &Tracker::baseline(TrackerKind::L2).unwrap(),
            &sc,
            &noisy,
            11,
        );
        eprintln!("synthetic noisy MOTA: graph {mg:.4}, l2 {ml:.4}");
        assert!(mg >= ml, "graph {mg} < l2 {ml}");
    }
}
