//! Class re-scoring from depth geometry.
//!
//! The box head classifies a RoI from its 7×7 RoIAlign feature, which is
//! normalised to the box: the object's metric size, which tells a bed
//! from a table or a TV stand from a sofa, is lost on the way. The
//! [`ClassRescorer`] puts it back. For every RoI it samples the depth
//! inside the box on a fixed grid, back-projects the samples with the
//! camera intrinsics and summarises them in [`FEATURES`] numbers (depth
//! percentiles, metric extents, box truncation, the box head's log
//! probabilities). A small MLP adds a correction to the box head's log
//! probabilities: `logits = ln p + MLP(features)`, so a rescorer whose
//! last layer is zero leaves the scores unchanged.
//!
//! It runs on every RoI before the score threshold and the NMS, so it can
//! change a RoI's class and raise or lower its score. It is trained by
//! [`train`] on [`collect`]ed RoIs of scenes the detector never trained on
//! (on its own training scenes the box head is over-confident, and the
//! rescorer would learn to trust it too much), with the labels of the
//! Fast R-CNN recipe: a RoI whose box overlaps a visible object at IoU ≥
//! 0.5 takes its class, every other RoI is background.
//!
//! Determinism: the collection visits scenes and frames in order, the
//! validation scenes are every `1/val_fraction`-th scene, and the weights
//! and batch order come from ChaCha streams seeded by `seed`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::ops::log_softmax;
use motfront::hash::{fnv1a, FNV1A_OFFSET};
use motfront::io::SceneDir;
use motfront::Intrinsics;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::detector::{Detector, FrameInput, Image};
use crate::rpn::{iou, Box4};
use crate::tensor_file::{intrinsics_tensors, save_tensors, TensorFile};
use crate::{Error, Result, NUM_CLASSES};

/// File name of the rescorer in a model folder.
pub const RESCORER_FILE: &str = "class_rescorer.safetensors";
/// The rescorer file of model folders written before 2026-12-14 (JSON),
/// still read when [`RESCORER_FILE`] is absent.
pub const LEGACY_RESCORER_FILE: &str = "class_rescorer.json";

/// Classes with background.
pub const OUTPUTS: usize = NUM_CLASSES + 1;

/// Features per RoI: 16 geometric ones, then the box head's
/// log probabilities (background first). A rescorer may append the box
/// head's RoI embedding ([`ClassRescorer::embedding`] values).
pub const FEATURES: usize = 16 + OUTPUTS;

/// Largest hidden width [`ClassRescorer::apply`] supports.
pub const MAX_HIDDEN: usize = 256;

/// Largest embedding width a rescorer may read.
pub const MAX_EMBEDDING: usize = 1024;

/// Depth samples per box side (the grid has `GRID²` samples).
const GRID: usize = 12;

/// Floor of the probabilities before the logarithm.
const P_FLOOR: f32 = 1e-6;

/// Computes the [`FEATURES`] of a RoI with box `bbox` (pixels) in a
/// `width × height` depth image (metres; non-finite or non-positive
/// values count as missing) seen through `intr`, whose box head gave
/// `probs` ([`OUTPUTS`] values, background first). No allocation.
pub fn roi_features(
    bbox: &Box4,
    depth: &[f32],
    width: u32,
    height: u32,
    intr: &Intrinsics,
    probs: &[f32],
    out: &mut [f32; FEATURES],
) {
    let (w, h) = (width as usize, height as usize);
    let (bw, bh) = ((bbox[2] - bbox[0]).max(1.0), (bbox[3] - bbox[1]).max(1.0));
    let (fx, fy) = (intr.fx as f32, intr.fy as f32);
    let (cx, cy) = (intr.cx as f32, intr.cy as f32);
    let mut pts = [[0f32; 3]; GRID * GRID];
    let mut n = 0usize;
    for gy in 0..GRID {
        let v = bbox[1] + (gy as f32 + 0.5) / GRID as f32 * bh;
        let row = (v.floor().max(0.0) as usize).min(h.saturating_sub(1));
        for gx in 0..GRID {
            let u = bbox[0] + (gx as f32 + 0.5) / GRID as f32 * bw;
            let col = (u.floor().max(0.0) as usize).min(w.saturating_sub(1));
            let d = depth.get(row * w + col).copied().unwrap_or(f32::NAN);
            if d.is_finite() && d > 0.0 {
                pts[n] = [(u - cx) * d / fx, (v - cy) * d / fy, d];
                n += 1;
            }
        }
    }
    out.fill(0.0);
    out[0] = n as f32 / (GRID * GRID) as f32;
    if n > 0 {
        let mut z = [0f32; GRID * GRID];
        for (zi, p) in z.iter_mut().zip(&pts[..n]) {
            *zi = p[2];
        }
        let z = &mut z[..n];
        z.sort_unstable_by(f32::total_cmp);
        let (z10, z50, z90) = (pct(z, 0.1), pct(z, 0.5), pct(z, 0.9));
        out[1] = z10.max(0.05).ln();
        out[2] = z50.max(0.05).ln();
        out[3] = z90.max(0.05).ln();
        out[4] = z90 - z10;
        // The near points: the object rather than what is behind it.
        let mut xs = [0f32; GRID * GRID];
        let mut ys = [0f32; GRID * GRID];
        let mut m = 0usize;
        for p in &pts[..n] {
            if p[2] <= z50 + 0.3 {
                xs[m] = p[0];
                ys[m] = p[1];
                m += 1;
            }
        }
        let (xs, ys) = (&mut xs[..m], &mut ys[..m]);
        xs.sort_unstable_by(f32::total_cmp);
        ys.sort_unstable_by(f32::total_cmp);
        out[5] = pct(xs, 0.1);
        out[6] = pct(xs, 0.9);
        out[7] = pct(ys, 0.1);
        out[8] = pct(ys, 0.9);
        out[9] = (bw * z50 / fx).max(0.01).ln();
        out[10] = (bh * z50 / fy).max(0.01).ln();
    }
    out[11] = f32::from(u8::from(bbox[0] < 2.0));
    out[12] = f32::from(u8::from(bbox[1] < 2.0));
    out[13] = f32::from(u8::from(bbox[2] > width as f32 - 2.0));
    out[14] = f32::from(u8::from(bbox[3] > height as f32 - 2.0));
    out[15] = (bw / bh).ln();
    for (o, &p) in out[16..].iter_mut().zip(probs) {
        *o = p.max(P_FLOOR).ln();
    }
}

/// `Σ a·b` over eight independent partial sums (which the compiler turns
/// into SIMD lanes; a single running sum cannot be reordered).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// The `q`-quantile of sorted, non-empty `v` (nearest rank); 0 when empty.
fn pct(v: &[f32], q: f32) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let i = ((v.len() - 1) as f32 * q).round() as usize;
    v[i.min(v.len() - 1)]
}

/// The trained re-scorer: feature standardisation and a one-hidden-layer
/// MLP whose output corrects the box head's log probabilities.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassRescorer {
    /// The camera of the training scenes, used for frames that bring no
    /// intrinsics of their own.
    pub intrinsics: Intrinsics,
    /// Hidden width.
    pub hidden: usize,
    /// How many values of the box head's RoI embedding follow the
    /// [`FEATURES`] (0: none, else the embedding's width).
    #[serde(default)]
    pub embedding: usize,
    /// Input means ([`Self::inputs`]).
    pub mean: Vec<f32>,
    /// Input standard deviations ([`Self::inputs`], positive).
    pub std: Vec<f32>,
    /// First layer, `hidden × inputs`, row-major.
    pub w1: Vec<f32>,
    /// First bias, `hidden`.
    pub b1: Vec<f32>,
    /// Second layer, `OUTPUTS × hidden`, row-major.
    pub w2: Vec<f32>,
    /// Second bias, `OUTPUTS`.
    pub b2: Vec<f32>,
}

impl ClassRescorer {
    /// Inputs per RoI: the [`FEATURES`] and the embedding.
    pub fn inputs(&self) -> usize {
        FEATURES + self.embedding
    }

    /// Checks the sizes and that every number is finite.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.hidden == 0 || self.hidden > MAX_HIDDEN {
            return Err(format!("hidden = {} outside 1..={MAX_HIDDEN}", self.hidden));
        }
        if self.embedding > MAX_EMBEDDING {
            return Err(format!(
                "embedding = {} above {MAX_EMBEDDING}",
                self.embedding
            ));
        }
        let n = self.inputs();
        let sizes = [
            ("mean", self.mean.len(), n),
            ("std", self.std.len(), n),
            ("w1", self.w1.len(), self.hidden * n),
            ("b1", self.b1.len(), self.hidden),
            ("w2", self.w2.len(), OUTPUTS * self.hidden),
            ("b2", self.b2.len(), OUTPUTS),
        ];
        for (name, got, want) in sizes {
            if got != want {
                return Err(format!("{name} has {got} values, expected {want}"));
            }
        }
        for (name, v) in [
            ("mean", &self.mean),
            ("std", &self.std),
            ("w1", &self.w1),
            ("b1", &self.b1),
            ("w2", &self.w2),
            ("b2", &self.b2),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("{name}[{i}] is not finite"));
            }
        }
        if let Some(i) = self.std.iter().position(|&s| s <= 0.0) {
            return Err(format!("std[{i}] is not positive"));
        }
        if !(self.intrinsics.fx > 0.0 && self.intrinsics.fy > 0.0) {
            return Err("intrinsics.fx and fy must be positive".into());
        }
        Ok(())
    }

    /// Replaces `probs` ([`OUTPUTS`], background first) by the re-scored
    /// class probabilities of a RoI with features `x` and embedding
    /// `embedding` (at least [`Self::embedding`] values; the rest is
    /// ignored).
    pub fn apply(&self, x: &[f32; FEATURES], embedding: &[f32], probs: &mut [f32]) {
        let n = self.inputs();
        let mut z = [0f32; FEATURES + MAX_EMBEDDING];
        for (i, zi) in z[..n].iter_mut().enumerate() {
            let v = if i < FEATURES {
                x[i]
            } else {
                embedding.get(i - FEATURES).copied().unwrap_or(0.0)
            };
            *zi = (v - self.mean[i]) / self.std[i];
        }
        let z = &z[..n];
        let mut hid = [0f32; MAX_HIDDEN];
        for (j, hj) in hid[..self.hidden].iter_mut().enumerate() {
            let row = &self.w1[j * n..(j + 1) * n];
            *hj = (self.b1[j] + dot(row, z)).max(0.0);
        }
        let mut logits = [0f32; OUTPUTS];
        for (c, l) in logits.iter_mut().enumerate() {
            let row = &self.w2[c * self.hidden..(c + 1) * self.hidden];
            *l = x[16 + c]
                + self.b2[c]
                + row
                    .iter()
                    .zip(&hid[..self.hidden])
                    .map(|(a, b)| a * b)
                    .sum::<f32>();
        }
        let mx = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0f32;
        for l in &mut logits {
            *l = (*l - mx).exp();
            sum += *l;
        }
        for (p, l) in probs.iter_mut().zip(&logits) {
            *p = l / sum;
        }
    }

    /// Reads a rescorer file: safetensors ([`RESCORER_FILE`], written by
    /// [`ClassRescorer::save`]) or, for a path ending in `.json`, the JSON
    /// of model folders written before 2026-12-14 ([`LEGACY_RESCORER_FILE`]).
    ///
    /// Errors name the file and the tensor or field that is missing,
    /// mis-shaped or not finite.
    pub fn load(path: &Path) -> Result<Self> {
        let r = if path.extension().is_some_and(|e| e == "json") {
            let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
                path: path.into(),
                source,
            })?;
            serde_json::from_str(&text).map_err(|source| Error::Json {
                path: path.into(),
                source,
            })?
        } else {
            Self::from_tensors(path)?
        };
        r.validate().map_err(|message| Error::Model {
            path: path.into(),
            message,
        })?;
        Ok(r)
    }

    fn from_tensors(path: &Path) -> Result<Self> {
        let file = TensorFile::load(path, &Device::Cpu)?;
        let mean = file.values::<f32>("mean")?;
        let b1 = file.values::<f32>("b1")?;
        let embedding = mean.len().checked_sub(FEATURES).ok_or_else(|| {
            file.bad(format!(
                "tensor `mean` holds {} values, fewer than the {FEATURES} features",
                mean.len()
            ))
        })?;
        Ok(Self {
            intrinsics: file.intrinsics()?,
            hidden: b1.len(),
            embedding,
            mean,
            std: file.values("std")?,
            w1: file.values("w1")?,
            b1,
            w2: file.values("w2")?,
            b2: file.values("b2")?,
        })
    }

    /// Writes the rescorer atomically as safetensors: f32 `mean`, `std`
    /// (inputs), `w1` (hidden × inputs), `b1` (hidden), `w2` (outputs ×
    /// hidden), `b2` (outputs), and the camera as f64 `intrinsics` (fx, fy,
    /// cx, cy) and u32 `size` (width, height), as [`Samples::save`] writes
    /// it. The hidden and embedding widths follow from the shapes.
    pub fn save(&self, path: &Path) -> Result<()> {
        let dev = Device::Cpu;
        let flat = |v: &[f32]| Tensor::from_slice(v, v.len(), &dev);
        let mut map: HashMap<String, Tensor> = [
            ("mean", flat(&self.mean)?),
            ("std", flat(&self.std)?),
            ("w1", flat(&self.w1)?),
            ("b1", flat(&self.b1)?),
            ("w2", flat(&self.w2)?),
            ("b2", flat(&self.b2)?),
        ]
        .into_iter()
        .map(|(n, t)| (n.to_string(), t))
        .collect();
        map.extend(intrinsics_tensors(&self.intrinsics)?);
        save_tensors(&map, path)
    }
}

/// RoIs gathered for training: features (and embeddings), labels (0
/// background, `c + 1` class `c`) and the index of the scene each came
/// from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    /// Embedding values per row after the [`FEATURES`].
    pub embedding: usize,
    /// `len × (FEATURES + embedding)`, row-major.
    pub x: Vec<f32>,
    /// Labels.
    pub y: Vec<u32>,
    /// Scene index (position in the folder list).
    pub scene: Vec<u32>,
    /// The scenes' intrinsics (all equal).
    pub intrinsics: Option<Intrinsics>,
}

impl Samples {
    /// Values per row.
    pub fn width(&self) -> usize {
        FEATURES + self.embedding
    }

    /// Number of RoIs.
    pub fn len(&self) -> usize {
        self.y.len()
    }

    /// No RoIs.
    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }

    /// Writes the samples and `key` (what they were collected from, see
    /// [`collection_key`]) as safetensors, through a temporary file and a
    /// rename.
    pub fn save(&self, path: &Path, key: &str) -> Result<()> {
        let dev = Device::Cpu;
        let intr = self
            .intrinsics
            .ok_or_else(|| Error::input("samples", "nothing collected"))?;
        let mut map = HashMap::from([
            (
                "x".to_string(),
                Tensor::from_slice(&self.x, (self.len(), self.width()), &dev)?,
            ),
            (
                "y".to_string(),
                Tensor::from_slice(&self.y, self.len(), &dev)?,
            ),
            (
                "scene".to_string(),
                Tensor::from_slice(&self.scene, self.len(), &dev)?,
            ),
            (
                "key".to_string(),
                Tensor::from_slice(key.as_bytes(), key.len(), &dev)?,
            ),
        ]);
        map.extend(intrinsics_tensors(&intr)?);
        save_tensors(&map, path)
    }

    /// Reads samples written by [`Samples::save`] and their key.
    pub fn load(path: &Path) -> Result<(Self, String)> {
        let file = TensorFile::load(path, &Device::Cpu)?;
        let bad = |message: String| file.bad(message);
        let x = file.get("x")?;
        let (n, width) = x.dims2().map_err(|e| bad(format!("x: {e}")))?;
        if width < FEATURES || width - FEATURES > MAX_EMBEDDING {
            return Err(bad(format!("x has {width} columns")));
        }
        let (y, scene) = (file.values::<u32>("y")?, file.values::<u32>("scene")?);
        let intrinsics = file.intrinsics()?;
        if y.len() != n || scene.len() != n {
            return Err(bad("tensor lengths disagree".into()));
        }
        if let Some(&l) = y.iter().find(|&&l| l as usize >= OUTPUTS) {
            return Err(bad(format!("label {l} out of range")));
        }
        let key = file.values::<u8>("key")?;
        let s = Self {
            embedding: width - FEATURES,
            x: x.flatten_all()?.to_vec1()?,
            y,
            scene,
            intrinsics: Some(intrinsics),
        };
        Ok((s, String::from_utf8_lossy(&key).into_owned()))
    }
}

/// What a collection depends on, as one line: the detector's weights and
/// config (FNV-1a hashes of the files in `model_dir`), the scene folders
/// and the settings.
pub fn collection_key(
    model_dir: &Path,
    dirs: &[PathBuf],
    frame_stride: usize,
    min_gt_pixels: usize,
    embedding: bool,
) -> Result<String> {
    let hash = |name: &str| -> Result<u64> {
        let p = model_dir.join(name);
        let bytes = std::fs::read(&p).map_err(|source| Error::Io { path: p, source })?;
        Ok(fnv1a(FNV1A_OFFSET, &bytes))
    };
    let mut scenes = FNV1A_OFFSET;
    for d in dirs {
        scenes = fnv1a(fnv1a(scenes, d.to_string_lossy().as_bytes()), &[0]);
    }
    Ok(format!(
        "weights {:016x} config {:016x} scenes {} ({scenes:016x}) stride {frame_stride} \
         min_gt_pixels {min_gt_pixels} embedding {embedding}",
        hash(crate::WEIGHTS_FILE)?,
        hash(crate::CONFIG_FILE)?,
        dirs.len()
    ))
}

/// Runs `detector`'s RPN and box head (not its rescorer, nor the mask
/// heads) on every `frame_stride`-th frame of the scenes in `dirs` and
/// labels each RoI against the objects with at least `min_gt_pixels`
/// visible pixels; with `embedding`, each row also holds the RoI's
/// box-head embedding. `progress` sees the frames done. Scenes must share
/// one camera.
pub fn collect(
    detector: &Detector,
    dirs: &[PathBuf],
    frame_stride: usize,
    min_gt_pixels: usize,
    embedding: bool,
    progress: &mut dyn FnMut(usize),
) -> Result<Samples> {
    let mut s = Samples {
        embedding: if embedding {
            detector.config().roi.box_hidden
        } else {
            0
        },
        ..Default::default()
    };
    if s.embedding > MAX_EMBEDDING {
        return Err(Error::config(
            "roi.box_hidden",
            format!("embedding of {} above {MAX_EMBEDDING}", s.embedding),
        ));
    }
    // Every frame first (a fraction of the detector's time), so that a
    // bad one stops the collection before it starts.
    crate::data::check_frames(dirs, frame_stride, None, crate::data::FrameReads::Rgbd)?;
    let mut feat = [0f32; FEATURES];
    let mut frames = 0usize;
    for (si, dir) in dirs.iter().enumerate() {
        // Only the annotations, RGB and depth: no voxel grids, instance or
        // NOCS images.
        let sd = SceneDir::new(dir);
        let seq = sd.read_sequence()?;
        let intr = seq.intrinsics;
        match s.intrinsics {
            None => s.intrinsics = Some(intr),
            Some(i) if i == intr => {}
            Some(_) => {
                return Err(Error::input(
                    format!("{}: intrinsics", dir.display()),
                    "differ from the first scene's; collect scenes of one camera",
                ))
            }
        }
        for f in (0..seq.num_frames).step_by(frame_stride.max(1)) {
            let (rgb, depth) = sd.read_rgbd(&seq, f)?;
            let (width, height) = (intr.width, intr.height);
            let gts: Vec<(Box4, usize)> = seq.frames[f]
                .objects
                .iter()
                .filter(|o| o.visible && o.visible_pixels as usize >= min_gt_pixels)
                .filter_map(|o| {
                    let b = o.bbox_2d?;
                    Some((
                        [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32],
                        o.class.index(),
                    ))
                })
                .collect();
            let input = FrameInput {
                frame: f,
                image: Image {
                    width,
                    height,
                    rgb: &rgb,
                },
                depth: Some(&depth),
                intrinsics: Some(intr),
            };
            for roi in detector.roi_class_scores(&input)? {
                let b = roi.bbox;
                roi_features(&b, &depth, width, height, &intr, &roi.probs, &mut feat);
                let best = gts
                    .iter()
                    .map(|(g, c)| (iou(&b, g), *c))
                    .max_by(|a, b| a.0.total_cmp(&b.0));
                let label = match best {
                    Some((v, c)) if v >= 0.5 => c as u32 + 1,
                    _ => 0,
                };
                s.x.extend_from_slice(&feat);
                s.x.extend_from_slice(&roi.embedding[..s.embedding]);
                s.y.push(label);
                s.scene.push(si as u32);
            }
            frames += 1;
            progress(frames);
        }
    }
    Ok(s)
}

/// Settings of [`train`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RescoreTrainConfig {
    /// Hidden width. Default 64.
    pub hidden: usize,
    /// Passes over the training RoIs. Default 30.
    pub epochs: usize,
    /// RoIs per step. Default 512.
    pub batch_size: usize,
    /// AdamW learning rate. Default 2e-3.
    pub lr: f64,
    /// AdamW weight decay. Default 1e-3.
    pub weight_decay: f64,
    /// Every `1/val_fraction`-th scene validates (picks the epoch). Default 0.2.
    pub val_fraction: f64,
    /// Seed of the weights and the batch order. Default 0.
    pub seed: u64,
}

impl Default for RescoreTrainConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            epochs: 30,
            batch_size: 512,
            lr: 2e-3,
            weight_decay: 1e-3,
            val_fraction: 0.2,
            seed: 0,
        }
    }
}

/// Validation figures of one rescorer on the held-out scenes' RoIs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RescoreScores {
    /// Mean cross-entropy.
    pub loss: f64,
    /// Share of foreground RoIs whose arg-max is their class.
    pub fg_accuracy: f64,
    /// Share of all RoIs whose arg-max is their label.
    pub accuracy: f64,
}

/// What [`train`] did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RescoreReport {
    /// Training RoIs.
    pub train_rois: usize,
    /// Validation RoIs.
    pub val_rois: usize,
    /// The box head alone on the validation RoIs.
    pub before: RescoreScores,
    /// Each epoch's validation figures.
    pub epochs: Vec<RescoreScores>,
    /// The epoch kept (lowest validation loss), 1-based; 0 when none beat
    /// the box head alone (`before`).
    pub best_epoch: usize,
}

/// Scores `r` on the rows `idx` of `s`.
pub fn score(r: &ClassRescorer, s: &Samples, idx: &[usize], identity: bool) -> RescoreScores {
    let (mut loss, mut fg, mut fg_ok, mut ok) = (0f64, 0usize, 0usize, 0usize);
    let mut x = [0f32; FEATURES];
    let mut p = [0f32; OUTPUTS];
    let n = s.width();
    for &i in idx {
        let row = &s.x[i * n..(i + 1) * n];
        x.copy_from_slice(&row[..FEATURES]);
        for (pc, &l) in p.iter_mut().zip(&x[16..]) {
            *pc = l.exp();
        }
        if !identity {
            r.apply(&x, &row[FEATURES..], &mut p);
        }
        let sum: f32 = p.iter().sum();
        let y = s.y[i] as usize;
        loss -= f64::from((p[y] / sum).max(1e-12)).ln();
        let arg = (0..OUTPUTS)
            .max_by(|&a, &b| p[a].total_cmp(&p[b]).then(b.cmp(&a)))
            .unwrap_or(0);
        ok += usize::from(arg == y);
        if y > 0 {
            fg += 1;
            fg_ok += usize::from(arg == y);
        }
    }
    let n = idx.len().max(1) as f64;
    RescoreScores {
        loss: loss / n,
        fg_accuracy: fg_ok as f64 / fg.max(1) as f64,
        accuracy: ok as f64 / n,
    }
}

fn normal(rng: &mut rand_chacha::ChaCha8Rng) -> f32 {
    use rand::Rng;
    let u1: f64 = rng.random::<f64>().max(1e-12);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Trains a rescorer on `s`: scenes split by `val_fraction`, AdamW (the
/// learning rate decaying linearly to zero) on the cross-entropy of
/// `ln p + MLP(features)`, the epoch with the lowest
/// validation loss kept. `on_epoch` sees each epoch's figures. When no
/// epoch's validation loss is below the box head's own, the rescorer
/// returned is the untrained identity and the report's `best_epoch` is 0.
pub fn train(
    s: &Samples,
    cfg: &RescoreTrainConfig,
    on_epoch: &mut dyn FnMut(usize, &RescoreScores),
) -> Result<(ClassRescorer, RescoreReport)> {
    if cfg.hidden == 0 || cfg.hidden > MAX_HIDDEN {
        return Err(Error::config(
            "hidden",
            format!("{} outside 1..={MAX_HIDDEN}", cfg.hidden),
        ));
    }
    if !(cfg.val_fraction > 0.0 && cfg.val_fraction < 1.0) {
        return Err(Error::config("val_fraction", "must be in (0, 1)"));
    }
    if cfg.batch_size == 0 || cfg.epochs == 0 {
        return Err(Error::config("batch_size, epochs", "must be positive"));
    }
    let intrinsics = s
        .intrinsics
        .ok_or_else(|| Error::input("samples", "no RoIs collected"))?;
    let every = (1.0 / cfg.val_fraction).round().max(2.0) as u32;
    let (mut tr, mut va) = (Vec::new(), Vec::new());
    for i in 0..s.len() {
        if s.scene[i] % every == every - 1 {
            va.push(i);
        } else {
            tr.push(i);
        }
    }
    if tr.is_empty() || va.is_empty() {
        return Err(Error::input(
            "samples",
            format!(
                "{} training and {} validation RoIs; collect more scenes (every {every}th validates)",
                tr.len(),
                va.len()
            ),
        ));
    }
    // Standardisation from the training RoIs (f64 sums, fixed order).
    let nin = s.width();
    let mut mean = vec![0f32; nin];
    let mut std = vec![0f32; nin];
    for k in 0..nin {
        let (mut a, mut b) = (0f64, 0f64);
        for &i in &tr {
            let v = f64::from(s.x[i * nin + k]);
            a += v;
            b += v * v;
        }
        let m = a / tr.len() as f64;
        let var = (b / tr.len() as f64 - m * m).max(0.0);
        mean[k] = m as f32;
        std[k] = var.sqrt().max(1e-3) as f32;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let h = cfg.hidden;
    let scale = (2.0 / nin as f32).sqrt();
    let w1: Vec<f32> = (0..h * nin).map(|_| normal(&mut rng) * scale).collect();
    let dev = Device::Cpu;
    let vw1 = Var::from_vec(w1, (h, nin), &dev)?;
    let vb1 = Var::zeros(h, DType::F32, &dev)?;
    let vw2 = Var::zeros((OUTPUTS, h), DType::F32, &dev)?;
    let vb2 = Var::zeros(OUTPUTS, DType::F32, &dev)?;
    let vars = [&vw1, &vb1, &vw2, &vb2];
    let mut m1: Vec<Tensor> = vars
        .iter()
        .map(|v| v.zeros_like())
        .collect::<candle_core::Result<_>>()?;
    let mut m2 = m1.clone();
    let mean_t = Tensor::from_slice(&mean, nin, &dev)?;
    let std_t = Tensor::from_slice(&std, nin, &dev)?;
    let snapshot = |_: ()| -> Result<ClassRescorer> {
        Ok(ClassRescorer {
            intrinsics,
            hidden: h,
            embedding: s.embedding,
            mean: mean.clone(),
            std: std.clone(),
            w1: vw1.flatten_all()?.to_vec1()?,
            b1: vb1.to_vec1()?,
            w2: vw2.flatten_all()?.to_vec1()?,
            b2: vb2.to_vec1()?,
        })
    };
    let mut report = RescoreReport {
        train_rois: tr.len(),
        val_rois: va.len(),
        ..Default::default()
    };
    let initial = snapshot(())?;
    report.before = score(&initial, s, &va, true);
    // An epoch is kept only if it beats the box head alone (the identity,
    // `best_epoch` 0 when none does).
    let mut best = (report.before.loss, initial);
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
    let mut step = 0i32;
    let mut order = tr.clone();
    let mut xb = Vec::with_capacity(cfg.batch_size * nin);
    let total_steps = (order.len().div_ceil(cfg.batch_size) * cfg.epochs) as f64;
    let mut yb = Vec::with_capacity(cfg.batch_size);
    for epoch in 1..=cfg.epochs {
        order.shuffle(&mut rng);
        for chunk in order.chunks(cfg.batch_size) {
            xb.clear();
            yb.clear();
            for &i in chunk {
                xb.extend_from_slice(&s.x[i * nin..(i + 1) * nin]);
                yb.push(s.y[i]);
            }
            let x = Tensor::from_slice(&xb, (chunk.len(), nin), &dev)?;
            let y = Tensor::from_slice(&yb, chunk.len(), &dev)?;
            let z = x.broadcast_sub(&mean_t)?.broadcast_div(&std_t)?;
            let hid = z
                .matmul(&vw1.as_tensor().t()?)?
                .broadcast_add(vb1.as_tensor())?
                .relu()?;
            let logits = (x.narrow(1, 16, OUTPUTS)?
                + hid
                    .matmul(&vw2.as_tensor().t()?)?
                    .broadcast_add(vb2.as_tensor())?)?;
            let loss = candle_nn::loss::nll(&log_softmax(&logits, 1)?, &y)?;
            let grads = loss.backward()?;
            // Linear decay to zero over the run.
            let lr = cfg.lr * (1.0 - f64::from(step) / total_steps);
            step += 1;
            let (c1, c2) = (1.0 - b1.powi(step), 1.0 - b2.powi(step));
            for (k, v) in vars.iter().enumerate() {
                let Some(g) = grads.get(v.as_tensor()) else {
                    continue;
                };
                m1[k] = ((&m1[k] * b1)? + (g * (1.0 - b1))?)?;
                m2[k] = ((&m2[k] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
                let upd = ((&m1[k] / c1)? / ((&m2[k] / c2)?.sqrt()? + eps)?)?;
                let decayed = (v.as_tensor() * (1.0 - lr * cfg.weight_decay))?;
                v.set(&(decayed - (upd * lr)?)?)?;
            }
        }
        let r = snapshot(())?;
        let sc = score(&r, s, &va, false);
        on_epoch(epoch, &sc);
        report.epochs.push(sc);
        if sc.loss < best.0 {
            best = (sc.loss, r);
            report.best_epoch = epoch;
        }
    }
    Ok((best.1, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intr() -> Intrinsics {
        Intrinsics {
            fx: 200.0,
            fy: 200.0,
            cx: 160.0,
            cy: 120.0,
            width: 320,
            height: 240,
        }
    }

    #[test]
    fn features_of_a_flat_plane_at_known_depth() {
        let depth = vec![2.0f32; 320 * 240];
        let mut probs = [0.0f32; OUTPUTS];
        probs[3] = 1.0;
        let mut f = [0f32; FEATURES];
        // A 100×50 box centred on the principal point.
        roi_features(
            &[110.0, 95.0, 210.0, 145.0],
            &depth,
            320,
            240,
            &intr(),
            &probs,
            &mut f,
        );
        assert_eq!(f[0], 1.0);
        for v in &f[1..=3] {
            assert!((v - 2f32.ln()).abs() < 1e-6);
        }
        assert_eq!(f[4], 0.0);
        // Metric width 100 px · 2 m / 200 px = 1 m, height 0.5 m.
        assert!(f[9].abs() < 1e-5, "{}", f[9]);
        assert!((f[10] - 0.5f32.ln()).abs() < 1e-5);
        // The 10th and 90th percentiles of the 12 sample columns are the
        // second and the eleventh: u = 122.5 and 197.5 px, X = ∓0.375 m;
        // of the rows v = 101.25 and 138.75 px, Y = ∓0.1875 m.
        for (k, want) in [(5, -0.375), (6, 0.375), (7, -0.1875), (8, 0.1875)] {
            assert!((f[k] - want).abs() < 1e-5, "feature {k}: {}", f[k]);
        }
        assert_eq!(&f[11..15], &[0.0; 4]);
        assert!((f[15] - 2f32.ln()).abs() < 1e-6);
        assert_eq!(f[16 + 3], 0.0);
        assert_eq!(f[16], P_FLOOR.ln());
    }

    #[test]
    fn missing_depth_and_truncation() {
        let mut depth = vec![f32::NAN; 320 * 240];
        depth[0] = -1.0;
        let probs = [1.0 / OUTPUTS as f32; OUTPUTS];
        let mut f = [1f32; FEATURES];
        roi_features(
            &[0.0, 0.0, 320.0, 240.0],
            &depth,
            320,
            240,
            &intr(),
            &probs,
            &mut f,
        );
        assert_eq!(&f[..11], &[0.0; 11]);
        assert_eq!(&f[11..15], &[1.0; 4]);
        assert!(f.iter().all(|v| v.is_finite()));
    }

    fn zero_rescorer(hidden: usize) -> ClassRescorer {
        ClassRescorer {
            intrinsics: intr(),
            hidden,
            embedding: 0,
            mean: vec![0.0; FEATURES],
            std: vec![1.0; FEATURES],
            w1: (0..hidden * FEATURES)
                .map(|i| (i as f32 * 0.37).sin())
                .collect(),
            b1: vec![0.1; hidden],
            w2: vec![0.0; OUTPUTS * hidden],
            b2: vec![0.0; OUTPUTS],
        }
    }

    #[test]
    fn a_zero_last_layer_keeps_the_probabilities() {
        let r = zero_rescorer(8);
        let p0 = [0.5f32, 0.2, 0.1, 0.05, 0.05, 0.04, 0.03, 0.03];
        let mut x = [0f32; FEATURES];
        for (xi, p) in x[16..].iter_mut().zip(&p0) {
            *xi = p.ln();
        }
        let mut p = [0f32; OUTPUTS];
        r.apply(&x, &[], &mut p);
        for (a, b) in p.iter().zip(&p0) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    #[test]
    fn save_load_round_trip_and_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(RESCORER_FILE);
        let r = zero_rescorer(4);
        r.save(&path).unwrap();
        assert_eq!(ClassRescorer::load(&path).unwrap(), r);
        let mut bad = r.clone();
        bad.b2.pop();
        bad.save(&path).unwrap();
        let e = ClassRescorer::load(&path).unwrap_err().to_string();
        assert!(e.contains("b2") && e.contains(RESCORER_FILE), "{e}");
        std::fs::write(&path, b"{\"hidden\": ").unwrap();
        let e = ClassRescorer::load(&path).unwrap_err().to_string();
        assert!(e.contains(RESCORER_FILE), "{e}");
        // A file without one of its tensors names it.
        let map: HashMap<String, Tensor> = [(
            "mean".to_string(),
            Tensor::from_slice(&r.mean, r.mean.len(), &Device::Cpu).unwrap(),
        )]
        .into_iter()
        .collect();
        candle_core::safetensors::save(&map, &path).unwrap();
        let e = ClassRescorer::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("no tensor `b1`") && e.contains(RESCORER_FILE),
            "{e}"
        );
        // The JSON of older model folders still loads, to the same values.
        let legacy = dir.path().join(LEGACY_RESCORER_FILE);
        std::fs::write(&legacy, serde_json::to_vec(&r).unwrap()).unwrap();
        assert_eq!(ClassRescorer::load(&legacy).unwrap(), r);
    }

    /// RoIs whose box head always says class 1 while the metric height
    /// (feature 10) tells classes 1 and 2 apart.
    fn synthetic(n: usize) -> Samples {
        let mut s = Samples {
            intrinsics: Some(intr()),
            ..Default::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for i in 0..n {
            let label = 1 + (i % 2) as u32;
            let mut f = [0f32; FEATURES];
            f[10] = if label == 1 { -0.7 } else { 0.3 } + 0.1 * normal(&mut rng);
            for (k, v) in f[16..].iter_mut().enumerate() {
                *v = if k == 1 {
                    0.6f32.ln()
                } else {
                    (0.4f32 / 7.0).ln()
                };
            }
            s.x.extend_from_slice(&f);
            s.y.push(label);
            s.scene.push((i % 10) as u32);
        }
        s
    }

    #[test]
    fn training_learns_what_the_box_head_misses_and_is_deterministic() {
        let s = synthetic(2000);
        let cfg = RescoreTrainConfig {
            hidden: 16,
            epochs: 8,
            batch_size: 64,
            lr: 1e-2,
            ..Default::default()
        };
        let (r, rep) = train(&s, &cfg, &mut |_, _| {}).unwrap();
        assert!((rep.before.fg_accuracy - 0.5).abs() < 0.05, "{rep:?}");
        let best = rep.epochs[rep.best_epoch - 1];
        assert!(best.fg_accuracy > 0.97, "{rep:?}");
        assert!(best.loss < 0.3 * rep.before.loss, "{rep:?}");
        let (r2, _) = train(&s, &cfg, &mut |_, _| {}).unwrap();
        assert_eq!(r, r2);
        // apply() agrees with the validation scores computed in training.
        let va: Vec<usize> = (0..s.len()).filter(|&i| s.scene[i] % 5 == 4).collect();
        assert_eq!(score(&r, &s, &va, false), best);
    }

    #[test]
    fn a_rescorer_no_better_than_the_box_head_is_not_kept() {
        // Labels that are coin flips between two classes the box head
        // already calls 50/50: nothing is left to learn, and a learning rate
        // far too high fits the training RoIs' noise, so every epoch ends
        // worse on validation and the untrained identity comes back.
        let mut s = synthetic(600);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let n = s.width();
        for i in 0..s.len() {
            s.y[i] = 1 + u32::from(rand::Rng::random::<bool>(&mut rng));
            for (k, v) in s.x[i * n + 16..i * n + 16 + OUTPUTS].iter_mut().enumerate() {
                *v = if k == 1 || k == 2 {
                    0.499f32.ln()
                } else {
                    (0.002f32 / 6.0).ln()
                };
            }
        }
        let cfg = RescoreTrainConfig {
            hidden: 8,
            epochs: 3,
            batch_size: 64,
            lr: 1e3,
            ..Default::default()
        };
        let (r, rep) = train(&s, &cfg, &mut |_, _| {}).unwrap();
        assert!(
            rep.epochs.iter().all(|e| e.loss > rep.before.loss),
            "{rep:?}"
        );
        assert_eq!(rep.best_epoch, 0);
        assert!(r.w2.iter().chain(&r.b2).all(|&v| v == 0.0));
    }

    #[test]
    fn samples_round_trip_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rois.safetensors");
        let mut s = synthetic(30);
        s.embedding = 2;
        s.x = (0..30 * s.width()).map(|i| i as f32 * 0.5).collect();
        s.save(&path, "key 1").unwrap();
        let (back, key) = Samples::load(&path).unwrap();
        assert_eq!((back, key.as_str()), (s, "key 1"));
        std::fs::write(&path, b"junk").unwrap();
        let e = Samples::load(&path).unwrap_err().to_string();
        assert!(e.contains("rois.safetensors"), "{e}");
    }

    #[test]
    fn training_refuses_empty_or_unsplittable_samples() {
        let e = train(
            &Samples::default(),
            &RescoreTrainConfig::default(),
            &mut |_, _| {},
        );
        assert!(e.unwrap_err().to_string().contains("no RoIs"));
        let mut s = synthetic(20);
        s.scene.iter_mut().for_each(|v| *v = 0);
        let e = train(&s, &RescoreTrainConfig::default(), &mut |_, _| {});
        assert!(e.unwrap_err().to_string().contains("validation"));
    }
}
