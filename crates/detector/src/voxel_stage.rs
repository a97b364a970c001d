//! Retraining the voxel head alone on a trained detector's frozen features.
//!
//! In the joint training the backbone takes most of the compute, and the
//! voxel head sees at most `roi.max_mask_rois` RoIs per image. Here every
//! other weight is frozen: the 14×14 RoI features of each visible training
//! object (its ground-truth box plus jittered copies, on augmented frames)
//! are computed once and held in memory, and a voxel head, possibly of new
//! widths (e.g. the global path of `roi.voxel_fc`), is trained on them for
//! many epochs at a small share of the joint training's cost per epoch.
//!
//! Determinism: each frame's augmentation and box jitter draw from a stream
//! seeded by `(seed, scene, frame)`, the epoch's RoI order is a permutation
//! seeded by `(seed, epoch)`, and the new head's weights come from `seed`.
//! A checkpoint holds the detector, the AdamW moments of the head and the
//! step counters; resuming rebuilds the same feature cache and replays the
//! steps an uninterrupted run would take.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::data::{augment, check_frames, split_dirs, visible_objects, FrameReads, OpenScene};
use crate::detector::VOXEL_HEAD_PREFIX;
use crate::eval::evaluate;
use crate::forward::{rois_tensor, LossValues};
use crate::rpn::{iou, Box4};
use crate::train::{
    learning_rate, mix, AdamW, DivergenceGuard, EpochRecord, StepReport, TrainConfig,
};
use crate::{losses, Detector, Error, Result};

/// Optimizer state file of a voxel-stage checkpoint.
pub const STAGE_OPTIM_FILE: &str = "voxel_stage_optimizer.safetensors";
/// Training state file of a voxel-stage checkpoint.
pub const STAGE_STATE_FILE: &str = "voxel_stage_state.json";

/// Settings of the voxel stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VoxelStageConfig {
    /// Optimisation and data settings; `batch_size` counts RoIs per step,
    /// `checkpoint_every` steps.
    pub train: TrainConfig,
    /// Jittered copies of each object's box besides the box itself. Default 2.
    pub jitter_boxes: usize,
    /// Each jittered box overlaps the object's box by at least this IoU
    /// (the foreground RoIs of the joint training need 0.5). Default 0.6.
    pub jitter_min_iou: f32,
    /// The new head's `roi.voxel_reduce`. Default 32.
    pub voxel_reduce: usize,
    /// The new head's `roi.voxel_fc`. Default 256.
    pub voxel_fc: usize,
    /// The new head's `roi.voxel_channels`. Default [32, 16].
    pub voxel_channels: [usize; 2],
    /// Train the init model's own voxel head further instead of a new one:
    /// its widths replace `voxel_reduce`, `voxel_fc` and `voxel_channels`.
    /// Default false.
    pub warm_start: bool,
    /// Weight of [`losses::soft_iou_loss`] added to the balanced voxel BCE.
    /// Default 0 (the paper's loss alone).
    pub iou_loss_weight: f64,
}

impl Default for VoxelStageConfig {
    fn default() -> Self {
        Self {
            train: TrainConfig {
                epochs: 8,
                batch_size: 32,
                warmup_steps: 100,
                frame_stride: 2,
                checkpoint_every: 500,
                ..TrainConfig::default()
            },
            jitter_boxes: 2,
            jitter_min_iou: 0.6,
            voxel_reduce: 32,
            voxel_fc: 256,
            voxel_channels: [32, 16],
            warm_start: false,
            iou_loss_weight: 0.0,
        }
    }
}

/// Where the voxel stage stands; saved as [`STAGE_STATE_FILE`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VoxelStageState {
    /// Settings of the run.
    pub config: VoxelStageConfig,
    /// Current epoch.
    pub epoch: usize,
    /// Steps done in the current epoch.
    pub step_in_epoch: usize,
    /// Steps done overall (also AdamW's step count).
    pub global_step: u64,
    /// Sum of the current epoch's step losses.
    pub epoch_loss_sum: f64,
    /// Steps of the current epoch skipped for a non-finite loss or
    /// gradient (left out of its mean).
    #[serde(default)]
    pub epoch_skipped: usize,
    /// Training wall time so far (feature caching excluded), seconds.
    pub elapsed_s: f64,
    /// Finished epochs (only `losses.voxel` and `losses.total` are set).
    pub history: Vec<EpochRecord>,
    /// Whether every epoch is done.
    pub finished: bool,
    /// The dataset root the RoIs are cached from (absent in states written
    /// before 2026-12-15): a resume must read the same data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<PathBuf>,
}

/// The voxel stage: frozen detector, feature cache, optimizer of the head.
pub struct VoxelStage {
    /// The detector (only its voxel head changes).
    pub detector: Detector,
    /// Where it stands.
    pub state: VoxelStageState,
    opt: AdamW,
    /// `(N, F, 14, 14)` RoI features.
    features: Tensor,
    /// Row of `grids` for each RoI.
    targets: Vec<u32>,
    /// `(G, 32768)` occupancy of every training object.
    grids: Tensor,
    val_dirs: Vec<PathBuf>,
    out: PathBuf,
    guard: DivergenceGuard,
}

impl VoxelStage {
    /// A new stage on the model in `init` (or, with `resume`, the
    /// checkpoint in `out`: its settings win over `cfg`, except for more
    /// epochs; `resume` without a checkpoint is an error naming `out`). `progress` sees (frames cached, frames)
    /// while the feature cache is built.
    pub fn new(
        data: &Path,
        init: &Path,
        cfg: VoxelStageConfig,
        out: &Path,
        resume: bool,
        device: &Device,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self> {
        let state_path = out.join(STAGE_STATE_FILE);
        if resume {
            crate::checkpoint::prepare_resume(out, STAGE_STATE_FILE, "voxel-stage checkpoint")?;
        }
        let (detector, state) = if resume {
            let text = std::fs::read_to_string(&state_path).map_err(|source| Error::Io {
                path: state_path.clone(),
                source,
            })?;
            let mut state: VoxelStageState =
                serde_json::from_str(&text).map_err(|source| Error::Json {
                    path: state_path.clone(),
                    source,
                })?;
            // The cache is rebuilt from `data`: other data would change
            // the run halfway.
            crate::checkpoint::check_same_data(&state_path, state.data.as_deref(), data)?;
            if cfg.train.epochs > state.config.train.epochs {
                state.config.train.epochs = cfg.train.epochs;
                state.finished = false;
            }
            (Detector::load(out, device)?, state)
        } else {
            crate::checkpoint::refuse_overwrite(out, STAGE_STATE_FILE)?;
            let mut cfg = cfg;
            let loaded = Detector::load(init, device)?;
            let detector = if cfg.warm_start {
                let roi = &loaded.config().roi;
                cfg.voxel_reduce = roi.voxel_reduce;
                cfg.voxel_fc = roi.voxel_fc;
                cfg.voxel_channels = roi.voxel_channels;
                loaded.with_voxel_head_to_retrain()?
            } else {
                loaded.with_new_voxel_head(
                    cfg.voxel_reduce,
                    cfg.voxel_fc,
                    cfg.voxel_channels,
                    cfg.train.seed,
                )?
            };
            let state = VoxelStageState {
                config: cfg,
                epoch: 0,
                step_in_epoch: 0,
                global_step: 0,
                epoch_loss_sum: 0.0,
                epoch_skipped: 0,
                elapsed_s: 0.0,
                history: Vec::new(),
                finished: false,
                data: Some(data.canonicalize().unwrap_or_else(|_| data.to_path_buf())),
            };
            (detector, state)
        };
        let cfg = &state.config;
        if cfg.train.batch_size == 0 {
            return Err(Error::config("train.batch_size", "must be positive"));
        }
        if !(cfg.iou_loss_weight >= 0.0 && cfg.iou_loss_weight.is_finite()) {
            return Err(Error::config(
                "iou_loss_weight",
                format!("must be a finite number ≥ 0, got {}", cfg.iou_loss_weight),
            ));
        }
        if !(0.0..1.0).contains(&cfg.jitter_min_iou) {
            return Err(Error::config("jitter_min_iou", "must be in [0, 1)"));
        }
        let mut opt = AdamW::with_prefix(&detector, cfg.train.weight_decay, VOXEL_HEAD_PREFIX)?;
        if resume && state.global_step > 0 {
            opt.load(&out.join(STAGE_OPTIM_FILE), device, state.global_step)?;
        }
        let mut train_dirs = split_dirs(data, "train")?;
        if let Some(m) = cfg.train.max_scenes {
            train_dirs.truncate(m);
        }
        let scenes = train_dirs
            .iter()
            .map(|d| OpenScene::open(d))
            .collect::<Result<Vec<_>>>()?;
        // The cache below reads every training frame; the validation
        // frames are read once now, so that a corrupt one stops the stage
        // here rather than at the end of its first epoch.
        let val_dirs = split_dirs(data, "val")?;
        if cfg.train.eval.max_frames > 0 {
            check_frames(
                &val_dirs,
                cfg.train.eval.frame_stride,
                Some(cfg.train.eval.max_frames),
                FrameReads::Annotated,
            )?;
        }
        let (features, targets, grids) = build_cache(&detector, &scenes, cfg, progress)?;
        Ok(Self {
            detector,
            state,
            opt,
            features,
            targets,
            grids,
            val_dirs,
            out: out.to_path_buf(),
            guard: DivergenceGuard::default(),
        })
    }

    /// RoIs in the feature cache.
    pub fn rois(&self) -> usize {
        self.targets.len()
    }

    /// Steps per epoch.
    pub fn steps_per_epoch(&self) -> usize {
        self.rois().div_ceil(self.state.config.train.batch_size)
    }

    /// Saves the head's AdamW moments (with their step), the detector (a
    /// complete model folder) and the state as one checkpoint, crash-safe
    /// as [`Trainer::checkpoint`](crate::train::Trainer::checkpoint)'s.
    pub fn checkpoint(&self) -> Result<()> {
        crate::train::check_finite(&self.detector, self.state.global_step)?;
        let json = serde_json::to_vec_pretty(&self.state).map_err(|source| Error::Json {
            path: self.out.join(STAGE_STATE_FILE),
            source,
        })?;
        crate::checkpoint::commit(&self.out, STAGE_STATE_FILE, &json, |dir| {
            self.opt
                .save(&dir.join(STAGE_OPTIM_FILE), self.state.global_step)?;
            self.detector.save(dir)
        })
    }

    fn order(&self, epoch: usize) -> Vec<u32> {
        let mut order: Vec<u32> = (0..self.rois() as u32).collect();
        order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(mix(
            self.state.config.train.seed,
            1,
            epoch as u64,
        )));
        order
    }

    /// One step on the `step_in_epoch`-th batch of `order`; returns the
    /// loss and the learning rate.
    fn step(&mut self, order: &[u32]) -> Result<(f64, f64)> {
        let tc = &self.state.config.train;
        let start = self.state.step_in_epoch * tc.batch_size;
        let batch = &order[start..(start + tc.batch_size).min(order.len())];
        let dev = self.detector.device().clone();
        let rows = Tensor::from_slice(batch, batch.len(), &dev)?;
        let grid_rows: Vec<u32> = batch.iter().map(|&r| self.targets[r as usize]).collect();
        let x = self.features.index_select(&rows, 0)?;
        let t = self
            .grids
            .index_select(&Tensor::from_vec(grid_rows, batch.len(), &dev)?, 0)?;
        // The forward pass moves the BatchNorm statistics; a skipped step
        // must not keep what a non-finite pass put there.
        let stats = self.detector.running_stats()?;
        let logits = self.detector.net().voxel_head.forward(&x, true)?;
        let mut loss = losses::voxel_loss(&logits, &t)?;
        let iou_weight = self.state.config.iou_loss_weight;
        if iou_weight > 0.0 {
            loss = (loss + (losses::soft_iou_loss(&logits, &t)? * iou_weight)?)?;
        }
        let total = (tc.epochs * self.steps_per_epoch()) as u64;
        let lr = learning_rate(tc, self.state.global_step, total);
        let l = f64::from(loss.to_scalar::<f32>()?);
        // A non-finite loss is skipped before the optimiser, whose own
        // check sees only the gradient.
        let norm = if l.is_finite() {
            let grads = loss.backward()?;
            self.opt
                .step(&grads, self.state.global_step + 1, lr, tc.grad_clip)?
        } else {
            f64::NAN
        };
        self.state.global_step += 1;
        self.state.step_in_epoch += 1;
        if self.guard.check(l, norm, self.state.global_step)? {
            self.state.epoch_loss_sum += l;
        } else {
            self.state.epoch_skipped += 1;
            Detector::restore_running_stats(&stats)?;
        }
        Ok((l, lr))
    }

    /// Trains until every epoch is done or `stop` is set (then it saves a
    /// checkpoint and returns [`Error::Interrupted`]). `on_step` sees every
    /// step (its `images_per_s` counts RoIs), `on_epoch` every finished
    /// epoch, validated on the val split with the whole detector.
    pub fn run(
        &mut self,
        stop: &AtomicBool,
        on_step: &mut dyn FnMut(&StepReport),
        on_epoch: &mut dyn FnMut(&EpochRecord),
    ) -> Result<VoxelStageState> {
        let t0 = Instant::now();
        let base_elapsed = self.state.elapsed_s;
        let mut rois = 0usize;
        let spe = self.steps_per_epoch();
        while self.state.epoch < self.state.config.train.epochs {
            let order = self.order(self.state.epoch);
            while self.state.step_in_epoch < spe {
                if stop.load(Ordering::SeqCst) {
                    self.state.elapsed_s = base_elapsed + t0.elapsed().as_secs_f64();
                    self.checkpoint()?;
                    return Err(Error::Interrupted {
                        step: self.state.global_step,
                    });
                }
                let before = self.state.step_in_epoch;
                let (loss, lr) = self.step(&order)?;
                rois += (order.len() - before * self.state.config.train.batch_size)
                    .min(self.state.config.train.batch_size);
                on_step(&StepReport {
                    epoch: self.state.epoch,
                    step: self.state.step_in_epoch,
                    steps_per_epoch: spe,
                    global_step: self.state.global_step,
                    losses: LossValues {
                        total: loss,
                        voxel: loss,
                        ..LossValues::default()
                    },
                    lr,
                    images_per_s: rois as f64 / t0.elapsed().as_secs_f64().max(1e-9),
                });
                let every = self.state.config.train.checkpoint_every;
                if every > 0 && self.state.global_step % every == 0 {
                    self.state.elapsed_s = base_elapsed + t0.elapsed().as_secs_f64();
                    self.checkpoint()?;
                }
            }
            let kept = spe.saturating_sub(self.state.epoch_skipped).max(1);
            let mean = self.state.epoch_loss_sum / kept as f64;
            let eval = &self.state.config.train.eval;
            let val = if self.val_dirs.is_empty() || eval.max_frames == 0 {
                None
            } else {
                Some(evaluate(&self.detector, &self.val_dirs, eval)?)
            };
            let rec = EpochRecord {
                epoch: self.state.epoch,
                losses: LossValues {
                    total: mean,
                    voxel: mean,
                    ..LossValues::default()
                },
                val,
            };
            on_epoch(&rec);
            self.state.history.push(rec);
            self.state.epoch += 1;
            self.state.step_in_epoch = 0;
            self.state.epoch_loss_sum = 0.0;
            self.state.epoch_skipped = 0;
            self.state.elapsed_s = base_elapsed + t0.elapsed().as_secs_f64();
            self.checkpoint()?;
        }
        self.state.finished = true;
        self.state.elapsed_s = base_elapsed + t0.elapsed().as_secs_f64();
        self.checkpoint()?;
        Ok(self.state.clone())
    }
}

/// A copy of `b` moved by up to 15 % of its size and scaled by 0.85–1.15
/// per axis, inside the `w×h` image, overlapping `b` by at least
/// `min_iou`; `b` itself when 20 draws fail.
fn jitter_box<R: Rng>(b: &Box4, min_iou: f32, w: f32, h: f32, rng: &mut R) -> Box4 {
    let (bw, bh) = (b[2] - b[0], b[3] - b[1]);
    let (cx, cy) = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]));
    for _ in 0..20 {
        let nx = cx + bw * rng.random_range(-0.15f32..0.15);
        let ny = cy + bh * rng.random_range(-0.15f32..0.15);
        let nw = bw * rng.random_range(0.85f32..1.15);
        let nh = bh * rng.random_range(0.85f32..1.15);
        let j = [
            (nx - 0.5 * nw).max(0.0),
            (ny - 0.5 * nh).max(0.0),
            (nx + 0.5 * nw).min(w),
            (ny + 0.5 * nh).min(h),
        ];
        if j[2] > j[0] && j[3] > j[1] && iou(&j, b) >= min_iou {
            return j;
        }
    }
    *b
}

/// The RoI features of every visible training object (its box, then its
/// jittered copies), the `grids` row of each, and the grids.
fn build_cache(
    det: &Detector,
    scenes: &[OpenScene],
    cfg: &VoxelStageConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(Tensor, Vec<u32>, Tensor)> {
    let tc = &cfg.train;
    let dev = det.device().clone();
    let frames: Vec<(usize, usize)> = scenes
        .iter()
        .enumerate()
        .flat_map(|(s, sc)| {
            (0..sc.seq.num_frames)
                .step_by(tc.frame_stride.max(1))
                .map(move |f| (s, f))
        })
        .collect();
    let mut chunks = Vec::new();
    let mut targets = Vec::new();
    let mut grid_of: HashMap<(usize, u32), u32> = HashMap::new();
    let mut grids: Vec<f32> = Vec::new();
    for (done, &(s, f)) in frames.iter().enumerate() {
        progress(done, frames.len());
        let mut rng =
            rand_chacha::ChaCha8Rng::seed_from_u64(mix(tc.seed, 3, ((s as u64) << 32) | f as u64));
        let a = augment(&scenes[s].frame(f)?, &tc.augment, &mut rng);
        let visible = visible_objects(&a, tc.min_gt_pixels);
        if visible.is_empty() {
            continue;
        }
        let (w, h) = (a.images.width as f32, a.images.height as f32);
        let mut rows = Vec::with_capacity(visible.len() * (1 + cfg.jitter_boxes));
        for &(j, b) in &visible {
            let o = &a.objects[j];
            let g = *grid_of.entry((s, o.instance_id)).or_insert_with(|| {
                grids.extend(o.voxels.data.iter().map(|&v| f32::from(v.min(1))));
                (grids.len() / (32 * 32 * 32) - 1) as u32
            });
            rows.push((0, b));
            targets.push(g);
            for _ in 0..cfg.jitter_boxes {
                rows.push((0, jitter_box(&b, cfg.jitter_min_iou, w, h, &mut rng)));
                targets.push(g);
            }
        }
        let x = a.input(det.config().input, &dev)?.unsqueeze(0)?;
        let feats: Vec<Tensor> = det
            .net()
            .backbone
            .forward(&x)?
            .into_iter()
            .map(|t| t.detach())
            .collect();
        chunks.push(
            det.net()
                .pool(&feats, &rois_tensor(&rows, &dev)?, 14)?
                .detach(),
        );
    }
    progress(frames.len(), frames.len());
    if chunks.is_empty() {
        return Err(Error::input(
            "data",
            "the train split has no object with enough visible pixels",
        ));
    }
    let g = grids.len() / (32 * 32 * 32);
    Ok((
        Tensor::cat(&chunks, 0)?,
        targets,
        Tensor::from_vec(grids, (g, 32 * 32 * 32), &dev)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jittered_boxes_overlap_enough_and_stay_inside() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let b = [10.0, 20.0, 60.0, 50.0];
        for _ in 0..500 {
            let j = jitter_box(&b, 0.6, 64.0, 48.0, &mut rng);
            assert!(iou(&j, &b) >= 0.6);
            assert!(j[0] >= 0.0 && j[1] >= 0.0 && j[2] <= 64.0 && j[3] <= 48.0);
        }
        // An impossible overlap falls back to the box itself.
        assert_eq!(jitter_box(&b, 1.0, 64.0, 48.0, &mut rng), b);
    }
}
