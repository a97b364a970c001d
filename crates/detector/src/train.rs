//! Training: seeded data order and augmentation, AdamW with linear warmup
//! and cosine decay, gradient clipping, atomic checkpoints that resume
//! exactly, and validation at the end of every epoch.
//!
//! Determinism: the epoch's frame order is a permutation seeded by
//! `(seed, epoch)`; augmentation and RoI sampling draw from a stream seeded
//! by `(seed, global step)`. A checkpoint holds the weights, the AdamW
//! moments and the step counters, so resuming replays exactly the steps an
//! uninterrupted run would take.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::data::{
    augment, check_frames, check_open_frames, split_dirs, targets, AugmentConfig, FrameReads,
    OpenScene,
};
use crate::eval::{evaluate, EvalConfig, ValMetrics};
use crate::forward::{training_losses, LossValues};
use crate::prior::ShapePrior;
use crate::tensor_file::{save_tensors, TensorFile};
use crate::{Config, Detector, Error, Result};

/// Optimizer state file in a model folder.
pub const OPTIM_FILE: &str = "optimizer.safetensors";
/// Training state file in a model folder.
pub const STATE_FILE: &str = "train_state.json";
pub use crate::checkpoint::STAGING_DIR;
/// The tensor of an [`AdamW`] file that holds its step count.
const OPTIM_STEP: &str = "step";

/// Training hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Epochs. Default 10.
    pub epochs: usize,
    /// Images per step. Default 1.
    pub batch_size: usize,
    /// Peak learning rate (AdamW). Default 1e-3.
    pub lr: f64,
    /// Decoupled weight decay on weights of rank ≥ 2. Default 1e-4.
    pub weight_decay: f64,
    /// Linear warmup steps from lr/100 to lr. Default 200.
    pub warmup_steps: u64,
    /// Cosine decay floor as a share of lr. Default 0.05.
    pub final_lr_fraction: f64,
    /// Global gradient-norm clip. Default 10.
    pub grad_clip: f64,
    /// Use every `frame_stride`-th frame of each training scene. Default 1.
    pub frame_stride: usize,
    /// Use at most this many training scenes (all when `None`).
    pub max_scenes: Option<usize>,
    /// Ground-truth objects need at least this many visible pixels. Default 30.
    pub min_gt_pixels: usize,
    /// Augmentation.
    pub augment: AugmentConfig,
    /// Checkpoint every this many steps (and at every epoch end). Default 200.
    pub checkpoint_every: u64,
    /// Validation settings (run at every epoch end on the val split).
    pub eval: EvalConfig,
    /// Seed of the weights, data order, augmentation and sampling. Default 0.
    pub seed: u64,
    /// Start from this trained model folder (its config and weights; a
    /// fresh optimizer and schedule) instead of random weights: fine-tuning,
    /// e.g. on new data. `None` (default): random initialisation.
    pub init: Option<PathBuf>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 10,
            batch_size: 1,
            lr: 1e-3,
            weight_decay: 1e-4,
            warmup_steps: 200,
            final_lr_fraction: 0.05,
            grad_clip: 10.0,
            frame_stride: 1,
            max_scenes: None,
            min_gt_pixels: 30,
            augment: AugmentConfig::default(),
            checkpoint_every: 200,
            eval: EvalConfig::default(),
            seed: 0,
            init: None,
        }
    }
}

/// One epoch's record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch (0-based).
    pub epoch: usize,
    /// Mean training losses.
    pub losses: LossValues,
    /// Validation metrics.
    pub val: Option<ValMetrics>,
}

/// Where training stands; saved as `train_state.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Hyper-parameters of the run.
    pub config: TrainConfig,
    /// Current epoch.
    pub epoch: usize,
    /// Steps done in the current epoch.
    pub step_in_epoch: usize,
    /// Steps done overall (also AdamW's step count).
    pub global_step: u64,
    /// Running loss sums of the current epoch (for its mean).
    pub epoch_loss_sum: LossValues,
    /// Steps of the current epoch skipped for a non-finite loss or
    /// gradient (left out of its mean).
    #[serde(default)]
    pub epoch_skipped: usize,
    /// Training wall time so far, seconds.
    pub elapsed_s: f64,
    /// Finished epochs.
    pub history: Vec<EpochRecord>,
    /// Whether every epoch is done.
    pub finished: bool,
    /// The dataset root trained on (absent in states written before
    /// 2026-12-21): a resume must read the same data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<PathBuf>,
}

/// What a progress callback sees after each step.
#[derive(Clone, Debug)]
pub struct StepReport {
    /// Epoch.
    pub epoch: usize,
    /// Step in the epoch (1-based after the step).
    pub step: usize,
    /// Steps per epoch.
    pub steps_per_epoch: usize,
    /// Global step.
    pub global_step: u64,
    /// Losses of this step.
    pub losses: LossValues,
    /// Learning rate used.
    pub lr: f64,
    /// Images per second over this session.
    pub images_per_s: f64,
}

/// AdamW (decoupled weight decay) over named variables; its moments are
/// saved with the checkpoint.
pub struct AdamW {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    beta1: f64,
    beta2: f64,
    eps: f64,
    weight_decay: f64,
}

impl AdamW {
    /// An optimizer over every variable of `detector` that gets gradients
    /// (BatchNorm running statistics never do).
    pub fn new(detector: &Detector, weight_decay: f64) -> Result<Self> {
        Self::with_prefix(detector, weight_decay, "")
    }

    /// An optimizer over the variables whose names start with `prefix`
    /// (e.g. `voxel_head.`); the others stay as they are.
    pub fn with_prefix(detector: &Detector, weight_decay: f64, prefix: &str) -> Result<Self> {
        let data = detector
            .varmap()
            .data()
            .lock()
            .map_err(|_| Error::config("varmap", "lock poisoned"))?;
        let mut vars: Vec<(String, Var)> = data
            .iter()
            .filter(|(k, _)| {
                k.starts_with(prefix) && !k.ends_with("running_mean") && !k.ends_with("running_var")
            })
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars
            .iter()
            .map(|(_, v)| v.zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| v.zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self {
            vars,
            m,
            v,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay,
        })
    }

    /// One update at step `t` (1-based) with learning rate `lr`; gradients
    /// are scaled by `grad_scale` (clipping). Returns the gradient norm
    /// before scaling; a non-finite one leaves every weight and moment as
    /// it was.
    pub fn step(
        &mut self,
        grads: &candle_core::backprop::GradStore,
        t: u64,
        lr: f64,
        clip: f64,
    ) -> Result<f64> {
        let mut sq = 0f64;
        for (_, var) in &self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g
                    .sqr()?
                    .sum_all()?
                    .to_dtype(DType::F64)?
                    .to_scalar::<f64>()?;
            }
        }
        let norm = sq.sqrt();
        let scale = if norm.is_finite() && norm > clip && clip > 0.0 {
            clip / norm
        } else {
            1.0
        };
        if !norm.is_finite() {
            // Skip a non-finite step rather than corrupt the weights.
            return Ok(norm);
        }
        let (b1, b2) = (self.beta1, self.beta2);
        let c1 = 1.0 - b1.powi(t as i32);
        let c2 = 1.0 - b2.powi(t as i32);
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Detached: gradients carry the step's graph, and moments that
            // kept it would hold every past step's graph alive.
            let g = (g.detach() * scale)?;
            self.m[i] = ((&self.m[i] * b1)? + (&g * (1.0 - b1))?)?.detach();
            self.v[i] = ((&self.v[i] * b2)? + (g.sqr()? * (1.0 - b2))?)?.detach();
            let upd = ((&self.m[i] / c1)? / ((&self.v[i] / c2)?.sqrt()? + self.eps)?)?;
            let decay = if var.rank() >= 2 {
                1.0 - lr * self.weight_decay
            } else {
                1.0
            };
            let new = ((var.as_tensor().detach() * decay)? - (upd * lr)?)?.detach();
            var.set(&new)?;
        }
        Ok(norm)
    }

    /// Saves the moments (`m.<name>`, `v.<name>`) atomically, with the
    /// number of steps they have seen (`step`, one i64), so that a resume
    /// can check them against the training state ([`AdamW::load`]).
    pub fn save(&self, path: &Path, step: u64) -> Result<()> {
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            map.insert(format!("m.{name}"), self.m[i].clone());
            map.insert(format!("v.{name}"), self.v[i].clone());
        }
        let step = i64::try_from(step).map_err(|_| Error::config("step", "exceeds i64"))?;
        map.insert(OPTIM_STEP.to_string(), Tensor::new(&[step], &Device::Cpu)?);
        save_tensors(&map, path)
    }

    /// Loads moments saved by [`AdamW::save`] for a run whose state says
    /// it has taken `expected_step` steps.
    ///
    /// Errors: [`Error::Model`] naming the file when a tensor is missing,
    /// or when the moments are from another step than the state's. Staged
    /// checkpoints (`checkpoint::commit`) keep the two together; this
    /// catches folders mixed by hand or left by a crash of a version
    /// without them. Files written before the step was stored are not
    /// checked.
    pub fn load(&mut self, path: &Path, device: &Device, expected_step: u64) -> Result<()> {
        let file = TensorFile::load(path, device)?;
        if file.optional(OPTIM_STEP).is_some() {
            let saved = match file.values::<i64>(OPTIM_STEP)?[..] {
                [v] => v,
                _ => return Err(file.bad(format!("tensor `{OPTIM_STEP}` is not one i64"))),
            };
            if u64::try_from(saved).ok() != Some(expected_step) {
                return Err(file.bad(format!(
                    "the optimizer moments are from step {saved} but the training state is at \
                         step {expected_step}: the files are from different checkpoints (one \
                         interrupted while it was being written by a version before staged \
                         checkpoints, or files mixed by hand), so the run cannot resume exactly; \
                         start a new run, with --init on this folder to keep its weights"
                )));
            }
        }
        for (i, (name, _)) in self.vars.iter().enumerate() {
            self.m[i] = file.get(&format!("m.{name}"))?.clone();
            self.v[i] = file.get(&format!("v.{name}"))?.clone();
        }
        Ok(())
    }
}

/// The learning rate at `step` (0-based) of `total`: linear warmup from
/// lr/100, then cosine decay to `final_lr_fraction · lr`.
pub fn learning_rate(cfg: &TrainConfig, step: u64, total: u64) -> f64 {
    if step < cfg.warmup_steps {
        let f = (step + 1) as f64 / cfg.warmup_steps as f64;
        return cfg.lr * (0.01 + 0.99 * f);
    }
    let span = total.saturating_sub(cfg.warmup_steps).max(1) as f64;
    let p = ((step - cfg.warmup_steps) as f64 / span).min(1.0);
    let lo = cfg.final_lr_fraction;
    cfg.lr * (lo + (1.0 - lo) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
}

pub(crate) fn mix(seed: u64, a: u64, b: u64) -> u64 {
    // SplitMix64 over the three words.
    let mut z =
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A training frame: scene index and frame index.
type Item = (usize, usize);

/// Steps in a row whose loss or gradient is NaN or infinite after which a
/// run stops as diverged ([`Error::Diverged`]). A lone one (a bad batch) is
/// skipped: the optimiser leaves the weights as they were.
pub const MAX_NON_FINITE_STEPS: u32 = 10;

/// Counts the non-finite steps in a row (the detector's and the voxel
/// stage's trainers).
#[derive(Debug, Default)]
pub(crate) struct DivergenceGuard {
    in_a_row: u32,
}

impl DivergenceGuard {
    /// Whether the step at `step`, with this loss and gradient norm, counts
    /// (both finite). [`Error::Diverged`] at the
    /// [`MAX_NON_FINITE_STEPS`]-th non-finite step in a row.
    pub(crate) fn check(&mut self, loss: f64, grad_norm: f64, step: u64) -> Result<bool> {
        if loss.is_finite() && grad_norm.is_finite() {
            self.in_a_row = 0;
            return Ok(true);
        }
        self.in_a_row += 1;
        if self.in_a_row >= MAX_NON_FINITE_STEPS {
            return Err(Error::Diverged {
                step,
                what: format!(
                    "the loss or its gradient was NaN or infinite at {} steps in a row",
                    self.in_a_row
                ),
            });
        }
        Ok(false)
    }
}

/// Refuses to checkpoint `detector` at `step` when a weight or a BatchNorm
/// statistic is not finite: the folder keeps its last good checkpoint.
pub(crate) fn check_finite(detector: &Detector, step: u64) -> Result<()> {
    match detector.first_non_finite_weight()? {
        Some(name) => Err(Error::Diverged {
            step,
            what: format!("tensor `{name}` became NaN or infinite"),
        }),
        None => Ok(()),
    }
}

/// The training session: data, model, optimizer.
pub struct Trainer {
    /// Hyper-parameters.
    pub cfg: TrainConfig,
    /// The model being trained.
    pub detector: Detector,
    opt: AdamW,
    /// Where it stands.
    pub state: TrainState,
    scenes: Vec<OpenScene>,
    items: Vec<Item>,
    val_dirs: Vec<PathBuf>,
    out: PathBuf,
    guard: DivergenceGuard,
}

impl Trainer {
    /// A new run (or, with `resume`, the checkpoint in `out`: its model
    /// config and training config win over the arguments, except for more
    /// epochs; `resume` without a checkpoint is an error naming `out`). With
    /// `cfg.init` the run starts from that model, whose config replaces
    /// `model_cfg`, less its class rescorer (fitted on the box head that
    /// training changes).
    pub fn new(
        data: &Path,
        model_cfg: Config,
        cfg: TrainConfig,
        out: &Path,
        resume: bool,
        device: &Device,
    ) -> Result<Self> {
        let state_path = out.join(STATE_FILE);
        if resume {
            crate::checkpoint::prepare_resume(out, STATE_FILE, "checkpoint")?;
        }
        let (mut detector, state, cfg) = if resume {
            let text = std::fs::read_to_string(&state_path).map_err(|source| Error::Io {
                path: state_path.clone(),
                source,
            })?;
            let mut state: TrainState =
                serde_json::from_str(&text).map_err(|source| Error::Json {
                    path: state_path.clone(),
                    source,
                })?;
            // Other data would change the run halfway (and its shape
            // prior, rebuilt from the train split).
            crate::checkpoint::check_same_data(&state_path, state.data.as_deref(), data)?;
            // More epochs may be asked for on resume.
            if cfg.epochs > state.config.epochs {
                state.config.epochs = cfg.epochs;
                state.finished = false;
            }
            let c = state.config.clone();
            (Detector::load(out, device)?, state, c)
        } else {
            crate::checkpoint::refuse_overwrite(out, STATE_FILE)?;
            let state = TrainState {
                config: cfg.clone(),
                epoch: 0,
                step_in_epoch: 0,
                global_step: 0,
                epoch_loss_sum: LossValues::default(),
                epoch_skipped: 0,
                elapsed_s: 0.0,
                history: Vec::new(),
                finished: false,
                data: Some(data.canonicalize().unwrap_or_else(|_| data.to_path_buf())),
            };
            let detector = match &cfg.init {
                Some(init) => {
                    // The class rescorer corrects the box head it was
                    // fitted on, the centre refiner the boxes, masks and
                    // NOCS maps it was fitted on, and the voxel
                    // calibration was chosen for the init model's voxel
                    // head and shape prior (its extent regressor
                    // included); training changes the heads, and the prior
                    // is rebuilt below from this run's train split. All
                    // go: refit and calibrate again afterwards.
                    let mut d = Detector::load(init, device)?;
                    d.set_rescorer(None);
                    d.set_centre_refiner(None);
                    d.reset_voxel_calibration();
                    d
                }
                None => Detector::new(model_cfg, cfg.seed, device)?,
            };
            (detector, state, cfg)
        };
        let mut opt = AdamW::new(&detector, cfg.weight_decay)?;
        if resume && state.global_step > 0 {
            opt.load(&out.join(OPTIM_FILE), device, state.global_step)?;
        }
        let mut train_dirs = split_dirs(data, "train")?;
        if let Some(m) = cfg.max_scenes {
            train_dirs.truncate(m);
        }
        if train_dirs.is_empty() {
            return Err(Error::input(
                "data",
                format!("{}: the train split is empty", data.display()),
            ));
        }
        let scenes = train_dirs
            .iter()
            .map(|d| OpenScene::open(d))
            .collect::<Result<Vec<_>>>()?;
        // The class-mean shapes of the training objects, saved with every
        // checkpoint; their weight is calibrated after training.
        detector.set_voxel_prior(Some(ShapePrior::from_scenes(&scenes)));
        let mut items = Vec::new();
        for (s, sc) in scenes.iter().enumerate() {
            for f in (0..sc.seq.num_frames).step_by(cfg.frame_stride.max(1)) {
                items.push((s, f));
            }
        }
        let val_dirs = split_dirs(data, "val")?;
        // Every frame training and validation will read, read once now: a
        // corrupt file or a contradicting mask stops the run here, not at
        // the step or the validation pass that first reads it.
        check_open_frames(&scenes, cfg.frame_stride)?;
        if cfg.eval.max_frames > 0 {
            check_frames(
                &val_dirs,
                cfg.eval.frame_stride,
                Some(cfg.eval.max_frames),
                FrameReads::Annotated,
            )?;
        }
        Ok(Self {
            cfg,
            detector,
            opt,
            state,
            scenes,
            items,
            val_dirs,
            out: out.to_path_buf(),
            guard: DivergenceGuard::default(),
        })
    }

    /// Whether each epoch ends with a validation pass: the dataset's val
    /// split lists scenes and `eval.max_frames` is not 0.
    pub fn validates(&self) -> bool {
        !self.val_dirs.is_empty() && self.cfg.eval.max_frames > 0
    }

    /// Optimizer steps per epoch.
    pub fn steps_per_epoch(&self) -> usize {
        self.items.len().div_ceil(self.cfg.batch_size.max(1))
    }

    fn order(&self, epoch: usize) -> Vec<Item> {
        let mut items = self.items.clone();
        items.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(mix(
            self.cfg.seed,
            1,
            epoch as u64,
        )));
        items
    }

    /// Saves optimizer moments, weights, config, prior and state as one
    /// checkpoint: written whole into a staging folder, then moved into
    /// the output folder, the state last, so that a crash leaves either
    /// the previous checkpoint or one that a resume finishes
    /// (`checkpoint::recover`). The moments also record their step, and a
    /// resume refuses moments from another step than the state's
    /// ([`AdamW::load`]).
    pub fn checkpoint(&self) -> Result<()> {
        check_finite(&self.detector, self.state.global_step)?;
        let json = serde_json::to_vec_pretty(&self.state).map_err(|source| Error::Json {
            path: self.out.join(STATE_FILE),
            source,
        })?;
        crate::checkpoint::commit(&self.out, STATE_FILE, &json, |dir| {
            self.opt
                .save(&dir.join(OPTIM_FILE), self.state.global_step)?;
            self.detector.save(dir)
        })
    }

    /// One optimisation step on the `step`-th batch of `epoch`'s order.
    fn step(&mut self, order: &[Item]) -> Result<(LossValues, f64)> {
        let bs = self.cfg.batch_size.max(1);
        let start = self.state.step_in_epoch * bs;
        let batch = &order[start..(start + bs).min(order.len())];
        let mut rng =
            rand_chacha::ChaCha8Rng::seed_from_u64(mix(self.cfg.seed, 2, self.state.global_step));
        let dev = self.detector.device().clone();
        let mut images = Vec::new();
        let mut tgts = Vec::new();
        for &(s, f) in batch {
            let a = augment(&self.scenes[s].frame(f)?, &self.cfg.augment, &mut rng);
            images.push(a.input(self.detector.config().input, &dev)?);
            tgts.push(targets(&a, self.cfg.min_gt_pixels, &dev)?);
        }
        let x = Tensor::stack(&images, 0)?;
        // The forward pass moves the BatchNorm statistics; a skipped step
        // must not keep what a non-finite pass put there.
        let stats = self.detector.running_stats()?;
        let (loss, values) = training_losses(
            self.detector.net(),
            self.detector.config(),
            &x,
            &tgts,
            &mut rng,
        )?;
        let total = (self.state.config.epochs * self.steps_per_epoch()) as u64;
        let lr = learning_rate(&self.cfg, self.state.global_step, total);
        // A non-finite loss is skipped before the optimiser, whose own
        // check sees only the gradient.
        let norm = if values.total.is_finite() {
            let grads = loss.backward()?;
            self.opt
                .step(&grads, self.state.global_step + 1, lr, self.cfg.grad_clip)?
        } else {
            f64::NAN
        };
        self.state.global_step += 1;
        self.state.step_in_epoch += 1;
        if self
            .guard
            .check(values.total, norm, self.state.global_step)?
        {
            self.state.epoch_loss_sum.add_scaled(&values, 1.0);
        } else {
            self.state.epoch_skipped += 1;
            Detector::restore_running_stats(&stats)?;
        }
        Ok((values, lr))
    }

    /// Trains until every epoch is done or `stop` is set (then it saves a
    /// checkpoint and returns [`Error::Interrupted`]). `on_step` sees every
    /// step, `on_epoch` every finished epoch.
    pub fn run(
        &mut self,
        stop: &AtomicBool,
        on_step: &mut dyn FnMut(&StepReport),
        on_epoch: &mut dyn FnMut(&EpochRecord),
    ) -> Result<TrainState> {
        let t0 = Instant::now();
        let base_elapsed = self.state.elapsed_s;
        let mut images = 0usize;
        let spe = self.steps_per_epoch();
        while self.state.epoch < self.state.config.epochs {
            let order = self.order(self.state.epoch);
            while self.state.step_in_epoch < spe {
                if stop.load(Ordering::SeqCst) {
                    self.state.elapsed_s = base_elapsed + t0.elapsed().as_secs_f64();
                    self.checkpoint()?;
                    return Err(Error::Interrupted {
                        step: self.state.global_step,
                    });
                }
                let (losses, lr) = self.step(&order)?;
                images += self.cfg.batch_size.max(1);
                on_step(&StepReport {
                    epoch: self.state.epoch,
                    step: self.state.step_in_epoch,
                    steps_per_epoch: spe,
                    global_step: self.state.global_step,
                    losses,
                    lr,
                    images_per_s: images as f64 / t0.elapsed().as_secs_f64().max(1e-9),
                });
                if self.cfg.checkpoint_every > 0
                    && self.state.global_step % self.cfg.checkpoint_every == 0
                {
                    self.state.elapsed_s = base_elapsed + t0.elapsed().as_secs_f64();
                    self.checkpoint()?;
                }
            }
            let mut mean = LossValues::default();
            let kept = spe.saturating_sub(self.state.epoch_skipped).max(1);
            mean.add_scaled(&self.state.epoch_loss_sum, 1.0 / kept as f64);
            let val = if !self.validates() {
                None
            } else {
                Some(evaluate(&self.detector, &self.val_dirs, &self.cfg.eval)?)
            };
            let rec = EpochRecord {
                epoch: self.state.epoch,
                losses: mean,
                val,
            };
            on_epoch(&rec);
            self.state.history.push(rec);
            self.state.epoch += 1;
            self.state.step_in_epoch = 0;
            self.state.epoch_loss_sum = LossValues::default();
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_warms_up_then_decays() {
        let cfg = TrainConfig {
            lr: 1.0,
            warmup_steps: 10,
            final_lr_fraction: 0.1,
            ..Default::default()
        };
        assert!((learning_rate(&cfg, 0, 100) - 0.109).abs() < 1e-12);
        assert!((learning_rate(&cfg, 9, 100) - 1.0).abs() < 1e-12);
        assert!((learning_rate(&cfg, 10, 100) - 1.0).abs() < 1e-12);
        assert!((learning_rate(&cfg, 100, 100) - 0.1).abs() < 1e-12);
        let mid = learning_rate(&cfg, 55, 100);
        assert!((mid - 0.55).abs() < 1e-12, "{mid}");
    }
}
