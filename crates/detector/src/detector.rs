//! The [`Detector`]: a network with its weights, loading, saving and
//! inference into [`motfront::Detection`]s.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use motfront::io::FrameImages;
use motfront::{Class, Detection, Intrinsics, Mask};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::centre::{CentreRefiner, CENTRE_FILE};
use crate::config::Config;
use crate::data::input_tensor;
use crate::forward::{infer, DetectOptions, RawDetection};
use crate::model::DetectorNet;
use crate::prior::{ShapePrior, PRIOR_FILE};
use crate::rescore::{roi_features, ClassRescorer, FEATURES, LEGACY_RESCORER_FILE, RESCORER_FILE};
use crate::rpn::Box4;
use crate::{Error, Result};

/// Weights file name in a model folder.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// Config file name in a model folder.
pub const CONFIG_FILE: &str = "config.json";

/// An RGB image, row-major `3·w·h` bytes.
#[derive(Clone, Copy, Debug)]
pub struct Image<'a> {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Pixels.
    pub rgb: &'a [u8],
}

/// One frame of a batch.
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    /// Frame index written into the detections.
    pub frame: usize,
    /// The image.
    pub image: Image<'a>,
    /// Depth (m), `w·h`; required by RGB-D models, ignored by RGB ones.
    pub depth: Option<&'a [f32]>,
    /// The camera. Only the class rescorer reads it; without it the
    /// rescorer assumes the camera of its training scenes.
    pub intrinsics: Option<Intrinsics>,
}

impl<'a> FrameInput<'a> {
    /// Frame `frame` of a dataset: its RGB and depth images, seen through
    /// `intrinsics` (`None`: the rescorer assumes its training camera).
    pub fn from_images(
        frame: usize,
        images: &'a FrameImages,
        intrinsics: Option<Intrinsics>,
    ) -> Self {
        Self {
            frame,
            image: Image {
                width: images.width,
                height: images.height,
                rgb: &images.rgb,
            },
            depth: Some(&images.depth),
            intrinsics,
        }
    }
}

/// Detections of one frame with their RoI embeddings (same order): the
/// box head's 256-d feature of each, for an appearance term. `mot`'s
/// trackers read the voxel grids and the fitted poses instead.
#[derive(Clone, Debug)]
pub struct FrameDetections {
    /// Detections by descending score.
    pub detections: Vec<Detection>,
    /// One box-head embedding per detection.
    pub embeddings: Vec<Vec<f32>>,
}

/// A Mask R-CNN with NOCS and voxel heads, ready to run.
pub struct Detector {
    cfg: Config,
    net: DetectorNet,
    varmap: VarMap,
    device: Device,
    prior: Option<ShapePrior>,
    rescorer: Option<ClassRescorer>,
    centre: Option<CentreRefiner>,
    /// Inference thresholds (ν = 0.35 by default).
    pub options: DetectOptions,
}

impl Detector {
    /// A freshly initialised network, deterministic in `seed`.
    pub fn new(cfg: Config, seed: u64, device: &Device) -> Result<Self> {
        cfg.validate()?;
        let varmap = VarMap::new();
        let net = DetectorNet::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, device))?;
        seeded_init(&varmap, seed)?;
        Ok(Self {
            cfg,
            net,
            varmap,
            device: device.clone(),
            prior: None,
            rescorer: None,
            centre: None,
            options: DetectOptions::default(),
        })
    }

    /// Loads `config.json`, `model.safetensors` and, when present,
    /// `voxel_prior.safetensors`, `class_rescorer.safetensors` (or the
    /// older `class_rescorer.json`) and `centre_refiner.safetensors` from a model
    /// folder (a config with
    /// `roi.voxel_prior_weight > 0` requires the prior, one with
    /// `roi.voxel_prior_neighbours > 0` the prior with its shape library).
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let cfg_path = dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&cfg_path).map_err(|source| Error::Io {
            path: cfg_path.clone(),
            source,
        })?;
        let cfg: Config = serde_json::from_str(&text).map_err(|source| {
            // A graph tracker's folder holds the same two file names.
            let keys = serde_json::from_str::<serde_json::Value>(&text).ok();
            let has = |k: &str| keys.as_ref().and_then(|v| v.get(k)).is_some();
            if has("graph") && has("assembly") && !has("preset") {
                Error::Model {
                    path: dir.to_path_buf(),
                    message: "is a graph tracker's model folder (its config.json has `graph` and \
                              `assembly`), not a detector's"
                        .into(),
                }
            } else {
                Error::Json {
                    path: cfg_path.clone(),
                    source,
                }
            }
        })?;
        cfg.validate()?;
        let mut varmap = VarMap::new();
        let net = DetectorNet::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, device))?;
        let w = dir.join(WEIGHTS_FILE);
        if !w.is_file() {
            return Err(Error::Model {
                path: w,
                message: "no weights file".into(),
            });
        }
        varmap.load(&w).map_err(|e| Error::Model {
            path: w.clone(),
            message: e.to_string(),
        })?;
        if let Some(name) = first_non_finite_var(&varmap)? {
            return Err(Error::Model {
                path: w,
                message: format!(
                    "tensor `{name}` holds NaN or infinite values (a diverged or corrupted model)"
                ),
            });
        }
        let prior_path = dir.join(PRIOR_FILE);
        // The largest settings of any class (the shared ones, or the
        // per-class entries that replace them).
        let needs = cfg.roi.prior_needs();
        let fields = if cfg.roi.voxel_prior_per_class.is_empty() {
            ""
        } else {
            " (largest of roi.voxel_prior_per_class)"
        };
        let prior = if prior_path.is_file() {
            let prior = ShapePrior::load(&prior_path)?;
            if needs.neighbours > 0 && !prior.has_library() {
                return Err(Error::Model {
                    path: prior_path,
                    message: format!(
                        "holds no shape library, but {} sets roi.voxel_prior_neighbours = {}{fields}",
                        CONFIG_FILE, needs.neighbours
                    ),
                });
            }
            if needs.extent_weight > 0.0 && !prior.has_extent_regressor() {
                return Err(Error::Model {
                    path: prior_path,
                    message: format!(
                        "holds no extent regressor, but {} sets \
                         roi.voxel_prior_extent_weight = {}{fields}",
                        CONFIG_FILE, needs.extent_weight
                    ),
                });
            }
            Some(prior)
        } else if needs.weight > 0.0 || needs.neighbours > 0 || needs.extent_weight > 0.0 {
            return Err(Error::Model {
                path: prior_path,
                message: format!(
                    "missing, but {} sets roi.voxel_prior_weight = {}, \
                     roi.voxel_prior_neighbours = {} and roi.voxel_prior_extent_weight = {}{fields}",
                    CONFIG_FILE, needs.weight, needs.neighbours, needs.extent_weight
                ),
            });
        } else {
            None
        };
        let (r, legacy) = (dir.join(RESCORER_FILE), dir.join(LEGACY_RESCORER_FILE));
        let rescorer = if r.is_file() {
            Some(ClassRescorer::load(&r)?)
        } else if legacy.is_file() {
            Some(ClassRescorer::load(&legacy)?)
        } else {
            None
        };
        let c = dir.join(CENTRE_FILE);
        let centre = if c.is_file() {
            Some(CentreRefiner::load(&c)?)
        } else {
            None
        };
        Ok(Self {
            cfg,
            net,
            varmap,
            device: device.clone(),
            prior,
            rescorer,
            centre,
            options: DetectOptions::default(),
        })
    }

    /// This detector with its voxel head replaced by a freshly initialised
    /// one (deterministic in `seed`) of the given widths
    /// ([`crate::RoiConfig`]'s `voxel_reduce`, `voxel_fc` and
    /// `voxel_channels`). Every other weight is copied, the shape prior is
    /// kept, and the calibration (logit shift, prior weight and neighbours)
    /// is reset to the head alone, since it belonged to the old head.
    pub fn with_new_voxel_head(
        &self,
        voxel_reduce: usize,
        voxel_fc: usize,
        voxel_channels: [usize; 2],
        seed: u64,
    ) -> Result<Self> {
        let mut cfg = self.cfg.clone();
        cfg.roi.voxel_reduce = voxel_reduce;
        cfg.roi.voxel_fc = voxel_fc;
        cfg.roi.voxel_channels = voxel_channels;
        self.rebuilt_for_voxel_training(cfg, seed, false)
    }

    /// A copy of this detector whose voxel head is to be trained further:
    /// every weight (the voxel head's and its BatchNorm3d statistics
    /// included) is copied into new variables, so training the copy leaves
    /// this one as it is, and the calibration is reset to the head alone,
    /// as in [`Detector::with_new_voxel_head`].
    pub fn with_voxel_head_to_retrain(&self) -> Result<Self> {
        self.rebuilt_for_voxel_training(self.cfg.clone(), 0, true)
    }

    fn rebuilt_for_voxel_training(
        &self,
        mut cfg: Config,
        seed: u64,
        keep_voxel_head: bool,
    ) -> Result<Self> {
        reset_calibration(&mut cfg.roi);
        let mut out = Self::new(cfg, seed, &self.device)?;
        {
            let src = self
                .varmap
                .data()
                .lock()
                .map_err(|_| Error::config("varmap", "lock poisoned"))?;
            let dst = out
                .varmap
                .data()
                .lock()
                .map_err(|_| Error::config("varmap", "lock poisoned"))?;
            for (name, var) in dst.iter() {
                if !keep_voxel_head && name.starts_with(VOXEL_HEAD_PREFIX) {
                    continue;
                }
                let from = src.get(name).ok_or_else(|| {
                    Error::config("varmap", format!("{name} missing from the source model"))
                })?;
                var.set(from.as_tensor())?;
            }
        }
        out.prior = self.prior.clone();
        out.rescorer = self.rescorer.clone();
        out.centre = self.centre.clone();
        out.options = self.options.clone();
        Ok(out)
    }

    /// The shipped default model (`models/default/detector`), looked up at
    /// `$MOT_DETECTOR_MODEL`, then next to the executable's workspace, then in
    /// the source tree this crate was built from. No network access.
    pub fn load_default(device: &Device) -> Result<Self> {
        let dir = default_model_dir().ok_or_else(|| Error::Model {
            path: PathBuf::from("models/default/detector"),
            message: "default model not found".into(),
        })?;
        Self::load(&dir, device)
    }

    /// Writes `config.json`, `model.safetensors`, the shape prior, the
    /// class rescorer and the centre refiner (those the model has)
    /// atomically into `dir`; a rescorer or refiner file already there is
    /// removed when the model has none.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.into(),
            source,
        })?;
        let json = serde_json::to_vec_pretty(&self.cfg).map_err(|source| Error::Json {
            path: dir.join(CONFIG_FILE),
            source,
        })?;
        // Checked before anything is written.
        let needs = self.cfg.roi.prior_needs();
        self.check_library("roi.voxel_prior_neighbours", needs.neighbours)?;
        self.check_regressor("roi.voxel_prior_extent_weight", needs.extent_weight)?;
        match &self.prior {
            Some(p) => p.save(&dir.join(PRIOR_FILE))?,
            None if needs.weight > 0.0 => {
                return Err(Error::config(
                    "roi.voxel_prior_weight",
                    "is above 0 but the model has no shape prior",
                ))
            }
            None => {}
        }
        save_or_remove(
            self.rescorer.as_ref(),
            &dir.join(RESCORER_FILE),
            ClassRescorer::save,
        )?;
        save_or_remove(
            self.centre.as_ref(),
            &dir.join(CENTRE_FILE),
            CentreRefiner::save,
        )?;
        // A JSON rescorer of an older folder would be stale now (or, with
        // no rescorer, resurrected on load): it goes.
        save_or_remove(None, &dir.join(LEGACY_RESCORER_FILE), ClassRescorer::save)?;
        motfront::io::write_atomic(&dir.join(CONFIG_FILE), &json)?;
        save_varmap_atomic(&self.varmap, &dir.join(WEIGHTS_FILE))
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Resets the voxel calibration to the head alone: logit shift 0, prior
    /// weight 0, no neighbours, extent weight 0 (saved with the model).
    /// What training a head, or replacing the prior it was chosen with,
    /// makes stale; `examples/voxel_calibration` chooses it again.
    pub fn reset_voxel_calibration(&mut self) {
        reset_calibration(&mut self.cfg.roi);
    }

    /// Sets the voxel calibration shift ([`crate::config::RoiConfig::voxel_logit_shift`]);
    /// it is saved with the model.
    pub fn set_voxel_logit_shift(&mut self, shift: f32) {
        self.cfg.roi.voxel_logit_shift = shift;
    }

    /// Sets the shape prior (saved with the model).
    pub fn set_voxel_prior(&mut self, prior: Option<ShapePrior>) {
        self.prior = prior;
    }

    /// Sets the class rescorer (saved with the model); `None` removes it.
    pub fn set_rescorer(&mut self, rescorer: Option<ClassRescorer>) {
        self.rescorer = rescorer;
    }

    /// The class rescorer, if the model has one.
    pub fn rescorer(&self) -> Option<&ClassRescorer> {
        self.rescorer.as_ref()
    }

    /// Sets the centre refiner (saved with the model); `None` removes it.
    pub fn set_centre_refiner(&mut self, centre: Option<CentreRefiner>) {
        self.centre = centre;
    }

    /// The centre refiner of this detector's posed detections
    /// ([`crate::centre`]), if the model has one.
    pub fn centre_refiner(&self) -> Option<&CentreRefiner> {
        self.centre.as_ref()
    }

    /// The shape prior, if the model has one.
    pub fn voxel_prior(&self) -> Option<&ShapePrior> {
        self.prior.as_ref()
    }

    /// Whether the model's shape prior has its extent regressor.
    fn has_extent_regressor(&self) -> bool {
        self.prior
            .as_ref()
            .is_some_and(ShapePrior::has_extent_regressor)
    }

    /// Sets the prior's weight in the voxel probabilities
    /// ([`crate::config::RoiConfig::voxel_prior_weight`]); saved with the
    /// model. Outside [0, 1] is an error.
    pub fn set_voxel_prior_weight(&mut self, weight: f32) -> Result<()> {
        crate::config::check_prior_weight("roi.voxel_prior_weight", weight)?;
        self.cfg.roi.voxel_prior_weight = weight;
        Ok(())
    }

    /// Sets how many nearest training shapes make up the prior grid
    /// ([`crate::config::RoiConfig::voxel_prior_neighbours`], 0 = the class
    /// mean); saved with the model. `k > 0` with a prior that has no
    /// library is an error.
    pub fn set_voxel_prior_neighbours(&mut self, k: usize) -> Result<()> {
        self.check_library("roi.voxel_prior_neighbours", k)?;
        self.cfg.roi.voxel_prior_neighbours = k;
        Ok(())
    }

    /// Sets the extent weight of the neighbours' ranking
    /// ([`crate::config::RoiConfig::voxel_prior_extent_weight`]); saved
    /// with the model. Above 0 needs a prior with its extent regressor;
    /// negative or not finite is an error.
    pub fn set_voxel_prior_extent_weight(&mut self, alpha: f32) -> Result<()> {
        crate::config::check_extent_weight("roi.voxel_prior_extent_weight", alpha)?;
        self.check_regressor("roi.voxel_prior_extent_weight", alpha)?;
        self.cfg.roi.voxel_prior_extent_weight = alpha;
        Ok(())
    }

    /// Sets per-class prior settings
    /// ([`crate::config::RoiConfig::voxel_prior_per_class`], in
    /// [`motfront::Class::ALL`] order; empty = the shared settings for
    /// every class); saved with the model. Other than 0 or 7 entries, a
    /// weight outside [0, 1], a negative or non-finite extent weight, or an
    /// entry the prior cannot serve (neighbours without the library, an
    /// extent weight without the regressor) is an error.
    pub fn set_voxel_prior_per_class(
        &mut self,
        entries: Vec<crate::config::PriorSettings>,
    ) -> Result<()> {
        crate::config::check_per_class(&entries)?;
        for (i, e) in entries.iter().enumerate() {
            self.check_library(
                &format!("roi.voxel_prior_per_class[{i}].neighbours"),
                e.neighbours,
            )?;
            self.check_regressor(
                &format!("roi.voxel_prior_per_class[{i}].extent_weight"),
                e.extent_weight,
            )?;
        }
        self.cfg.roi.voxel_prior_per_class = entries;
        Ok(())
    }

    /// `k > 0` neighbours (set through `field`) need a prior with its
    /// shape library.
    fn check_library(&self, field: &str, k: usize) -> Result<()> {
        if k > 0 && !self.prior.as_ref().is_some_and(ShapePrior::has_library) {
            return Err(Error::config(
                field,
                format!("{k} needs a shape prior with its library"),
            ));
        }
        Ok(())
    }

    /// An extent weight `alpha > 0` (set through `field`) needs a prior
    /// with its extent regressor.
    fn check_regressor(&self, field: &str, alpha: f32) -> Result<()> {
        if alpha > 0.0 && !self.has_extent_regressor() {
            return Err(Error::config(
                field,
                format!("{alpha} needs a shape prior with its extent regressor"),
            ));
        }
        Ok(())
    }

    /// Puts back per-class prior settings this crate took out (unchecked:
    /// they were the detector's own, whatever prior it holds now).
    pub(crate) fn restore_voxel_prior_per_class(
        &mut self,
        entries: Vec<crate::config::PriorSettings>,
    ) {
        self.cfg.roi.voxel_prior_per_class = entries;
    }

    /// The network.
    pub fn net(&self) -> &DetectorNet {
        &self.net
    }

    /// The weights (trainable parameters and BatchNorm statistics).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// The name of the first (by name) weight or BatchNorm statistic that
    /// holds a NaN or an infinity; `None` when all are finite.
    pub fn first_non_finite_weight(&self) -> Result<Option<String>> {
        first_non_finite_var(&self.varmap)
    }

    /// A copy of every BatchNorm running statistic, for
    /// [`Self::restore_running_stats`]: a training forward pass updates
    /// them whatever the optimiser then does with its gradients.
    pub(crate) fn running_stats(&self) -> Result<Vec<(candle_core::Var, Tensor)>> {
        let data = self
            .varmap
            .data()
            .lock()
            .map_err(|_| Error::config("varmap", "lock poisoned"))?;
        let mut out = Vec::new();
        for (name, var) in data.iter() {
            if name.ends_with("running_mean") || name.ends_with("running_var") {
                out.push((var.clone(), var.as_tensor().copy()?));
            }
        }
        Ok(out)
    }

    /// Puts back statistics taken by [`Self::running_stats`].
    pub(crate) fn restore_running_stats(stats: &[(candle_core::Var, Tensor)]) -> Result<()> {
        for (var, value) in stats {
            var.set(value)?;
        }
        Ok(())
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Detects objects in one image (depth only for RGB-D models). No
    /// ground truth is used.
    pub fn detect(&self, rgb: &Image<'_>, depth: Option<&[f32]>) -> Result<Vec<Detection>> {
        self.detect_frame(&FrameInput {
            frame: 0,
            image: *rgb,
            depth,
            intrinsics: None,
        })
    }

    /// The detections of one frame: [`Self::detect_batch`] on a batch of
    /// one.
    pub fn detect_frame(&self, frame: &FrameInput<'_>) -> Result<Vec<Detection>> {
        let mut out = self.detect_batch(std::slice::from_ref(frame))?;
        Ok(out.pop().map(|f| f.detections).unwrap_or_default())
    }

    /// Detects objects in a batch of same-size frames (one forward pass).
    /// It runs on a worker of rayon's global pool ([`on_pool`]).
    pub fn detect_batch(&self, frames: &[FrameInput<'_>]) -> Result<Vec<FrameDetections>> {
        on_pool(|| self.detect_batch_on_pool(frames))
    }

    fn detect_batch_on_pool(&self, frames: &[FrameInput<'_>]) -> Result<Vec<FrameDetections>> {
        let Some(first) = frames.first() else {
            return Ok(Vec::new());
        };
        let (w, h) = (first.image.width, first.image.height);
        let mut ts = Vec::with_capacity(frames.len());
        for (i, f) in frames.iter().enumerate() {
            if (f.image.width, f.image.height) != (w, h) {
                return Err(Error::input(
                    format!("frames[{i}]"),
                    format!(
                        "{}×{} differs from the batch's {w}×{h}",
                        f.image.width, f.image.height
                    ),
                ));
            }
            ts.push(input_tensor(
                w,
                h,
                f.image.rgb,
                f.depth,
                self.cfg.input,
                &self.device,
            )?);
        }
        // What the rescorer reads of each frame, checked before the network runs.
        let mut views: Vec<(&[f32], Intrinsics)> = Vec::new();
        if let Some(r) = &self.rescorer {
            for (i, f) in frames.iter().enumerate() {
                let depth = f.depth.ok_or_else(|| {
                    Error::input(
                        format!("frames[{i}].depth"),
                        "the class rescorer needs depth",
                    )
                })?;
                let intr = match f.intrinsics {
                    Some(k) => k,
                    None if (r.intrinsics.width, r.intrinsics.height) == (w, h) => r.intrinsics,
                    None => {
                        return Err(Error::input(
                            format!("frames[{i}].intrinsics"),
                            format!(
                                "missing, and the rescorer's training camera is {}×{}, not {w}×{h}",
                                r.intrinsics.width, r.intrinsics.height
                            ),
                        ))
                    }
                };
                views.push((depth, intr));
            }
        }
        let mut feat = [0f32; FEATURES];
        let mut rescore = |i: usize, b: &Box4, probs: &mut [f32], emb: &[f32]| -> Result<()> {
            if let (Some(r), Some((depth, intr))) = (&self.rescorer, views.get(i)) {
                roi_features(b, depth, w, h, intr, probs, &mut feat);
                r.apply(&feat, emb, probs);
            }
            Ok(())
        };
        let raw = infer(
            &self.net,
            &self.cfg,
            &Tensor::stack(&ts, 0)?,
            &self.options,
            &mut rescore,
        )?;
        // Each detection's paste and shape-prior retrieval is independent
        // of the others: in parallel, collected in score order.
        let (prior, roi, mask_threshold) =
            (&self.prior, &self.cfg.roi, self.options.mask_threshold);
        raw.into_iter()
            .zip(frames)
            .map(|(dets, f)| {
                let pairs = dets
                    .into_par_iter()
                    .map(|mut d| -> Result<(Detection, Vec<f32>)> {
                        let embedding = std::mem::take(&mut d.embedding);
                        let mut det = to_detection(d, f.frame, w, h, mask_threshold)?;
                        if let (Some(v), Some(p)) = (det.voxels.as_mut(), prior) {
                            let s = roi.prior_settings(det.class);
                            p.guided_blend(
                                det.class,
                                v,
                                s.weight,
                                s.neighbours,
                                s.extent_weight,
                                roi.voxel_logit_shift,
                            );
                        }
                        Ok((det, embedding))
                    })
                    .collect::<Result<Vec<_>>>()?;
                let (detections, embeddings) = pairs.into_iter().unzip();
                Ok(FrameDetections {
                    detections,
                    embeddings,
                })
            })
            .collect()
    }
}

impl Detector {
    /// The RPN's RoIs of one frame after the box head: each decoded,
    /// clipped box with its class probabilities (background first) and its
    /// embedding, before the rescorer, the score threshold and the NMS.
    /// What [`crate::rescore::collect`] trains the rescorer on. It runs
    /// on a worker of rayon's global pool ([`on_pool`]).
    pub fn roi_class_scores(&self, frame: &FrameInput<'_>) -> Result<Vec<RoiScores>> {
        on_pool(|| self.roi_class_scores_on_pool(frame))
    }

    fn roi_class_scores_on_pool(&self, frame: &FrameInput<'_>) -> Result<Vec<RoiScores>> {
        let t = input_tensor(
            frame.image.width,
            frame.image.height,
            frame.image.rgb,
            frame.depth,
            self.cfg.input,
            &self.device,
        )?;
        let mut out = Vec::new();
        let opts = DetectOptions {
            // Nothing passes: the mask heads are skipped.
            score_threshold: f32::INFINITY,
            ..self.options.clone()
        };
        infer(
            &self.net,
            &self.cfg,
            &t.unsqueeze(0)?,
            &opts,
            &mut |_, b, p, e| {
                out.push(RoiScores {
                    bbox: *b,
                    probs: p.to_vec(),
                    embedding: e.to_vec(),
                });
                Ok(())
            },
        )?;
        Ok(out)
    }
}

/// One RoI of [`Detector::roi_class_scores`].
#[derive(Clone, Debug, PartialEq)]
pub struct RoiScores {
    /// Decoded, clipped box (pixels).
    pub bbox: Box4,
    /// Class probabilities, background first.
    pub probs: Vec<f32>,
    /// Box-head embedding.
    pub embedding: Vec<f32>,
}

fn reset_calibration(roi: &mut crate::config::RoiConfig) {
    roi.voxel_logit_shift = 0.0;
    roi.voxel_prior_weight = 0.0;
    roi.voxel_prior_neighbours = 0;
    roi.voxel_prior_extent_weight = 0.0;
    roi.voxel_prior_per_class.clear();
}

/// Runs `f` on a worker thread of rayon's global pool, the calling thread
/// waiting asleep, or directly when already on one. candle's CPU kernels
/// and the per-detection work run on that pool. Computed from a thread
/// outside it, the caller and every worker compete for the cores (the
/// workers spin for a while after each parallel section): on the 2-core
/// VM a frame with 10 detections took 122–129 ms from the main thread
/// against 88–93 ms on a worker (`examples/profile MODEL 10 40`, three
/// alternating runs each). The result is the same: only which thread
/// starts the work changes.
pub fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        f()
    } else {
        // From outside the pool, `scope` queues its body on a worker and
        // blocks until it is done.
        rayon::scope(|_| f())
    }
}

/// Writes `item` to `path` with `save`, or, when there is none, removes a
/// file already at `path` (a stale one would be loaded with the model).
fn save_or_remove<T>(
    item: Option<&T>,
    path: &Path,
    save: impl Fn(&T, &Path) -> Result<()>,
) -> Result<()> {
    match item {
        Some(x) => save(x, path),
        None if path.is_file() => std::fs::remove_file(path).map_err(|source| Error::Io {
            path: path.into(),
            source,
        }),
        None => Ok(()),
    }
}

/// Where the default model is, if anywhere: `$MOT_DETECTOR_MODEL` when it
/// is set (as it is, so that loading a folder that holds no model is an
/// error naming it rather than a quiet fall-back to the shipped model),
/// else `models/default/detector` up to four folders above the
/// executable, else in the source tree.
pub fn default_model_dir() -> Option<PathBuf> {
    model_dir_from(std::env::var_os("MOT_DETECTOR_MODEL"))
}

/// [`default_model_dir`] with `env` for the variable's value.
fn model_dir_from(env: Option<std::ffi::OsString>) -> Option<PathBuf> {
    let ok = |p: &Path| p.join(WEIGHTS_FILE).is_file() && p.join(CONFIG_FILE).is_file();
    if let Some(p) = env.filter(|v| !v.is_empty()) {
        return Some(PathBuf::from(p));
    }
    let rel = Path::new("models").join("default").join("detector");
    if let Ok(exe) = std::env::current_exe() {
        for anc in exe.ancestors().skip(1).take(4) {
            let p = anc.join(&rel);
            if ok(&p) {
                return Some(p);
            }
        }
    }
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("..")
        .join(&rel);
    // Spelled without `crates/detector/../..` (messages name it).
    ok(&src).then(|| src.canonicalize().unwrap_or(src))
}

/// Name prefix of the voxel head's variables.
pub const VOXEL_HEAD_PREFIX: &str = "voxel_head.";

/// Saves a VarMap to `path` through a temporary file and a rename.
pub fn save_varmap_atomic(varmap: &VarMap, path: &Path) -> Result<()> {
    motfront::io::write_atomic_via(path, |tmp| varmap.save(tmp).map_err(Error::from))
}

/// The name of the first (by name) variable of `varmap` holding a NaN or
/// an infinity.
fn first_non_finite_var(varmap: &VarMap) -> Result<Option<String>> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::config("varmap", "lock poisoned"))?;
    let mut named: Vec<(&str, &Tensor)> = data
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_tensor()))
        .collect();
    named.sort_by_key(|&(k, _)| k);
    Ok(nn_ops::first_non_finite(named)?.map(str::to_string))
}

/// Re-initialises every variable from a ChaCha stream seeded by `seed`, in
/// name order, so that the same seed gives the same network on any
/// machine: Kaiming-normal weights (std 0.01 for the class and objectness
/// predictors, 0.001 for box deltas), zero biases, unit norm scales,
/// BatchNorm statistics at mean 0, variance 1.
pub fn seeded_init(varmap: &VarMap, seed: u64) -> Result<()> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::config("varmap", "lock poisoned"))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for name in names {
        let var = &data[name];
        let shape = var.shape().clone();
        let n = shape.elem_count();
        let dims = shape.dims().to_vec();
        let leaf = name.rsplit('.').next().unwrap_or("");
        let values: Vec<f32> = if leaf == "running_var" {
            vec![1.0; n]
        } else if leaf == "bias" || leaf == "running_mean" {
            vec![0.0; n]
        } else if dims.len() == 1 {
            vec![1.0; n]
        } else {
            let std = if name.contains("cls_logits") || name.contains("objectness") {
                0.01
            } else if name.contains("bbox_pred") || name.contains("rpn.deltas") {
                0.001
            } else {
                (2.0 / (n / dims[0]).max(1) as f64).sqrt()
            };
            (0..n).map(|_| (normal(&mut rng) * std) as f32).collect()
        };
        var.set(&Tensor::from_vec(values, shape, var.device())?.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

fn normal<R: Rng>(rng: &mut R) -> f64 {
    // Box-Muller.
    let u1: f64 = rng.random::<f64>().max(1e-12);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The integer pixel box covering `b`, clipped to the image: `(x0, y0, x1, y1)`, max exclusive.
pub(crate) fn pixel_box(b: &[f32; 4], w: u32, h: u32) -> (u32, u32, u32, u32) {
    let x0 = b[0].floor().clamp(0.0, w as f32) as u32;
    let y0 = b[1].floor().clamp(0.0, h as f32) as u32;
    let x1 = (b[2].ceil().clamp(0.0, w as f32) as u32).max(x0 + 1).min(w);
    let y1 = (b[3].ceil().clamp(0.0, h as f32) as u32).max(y0 + 1).min(h);
    (x0, y0, x1.max(x0), y1.max(y0))
}

/// Resizes the 28×28 mask and NOCS patches onto the detection's pixel box
/// (one bilinear sample per pixel centre, see [`paste`]) and builds the
/// Detection.
fn to_detection(
    d: RawDetection,
    frame: usize,
    w: u32,
    h: u32,
    mask_threshold: f32,
) -> Result<Detection> {
    let (x0, y0, x1, y1) = pixel_box(&d.bbox, w, h);
    let (pw, ph) = ((x1 - x0) as usize, (y1 - y0) as usize);
    let (bw, bh) = (
        f64::from((d.bbox[2] - d.bbox[0]).max(1e-3)),
        f64::from((d.bbox[3] - d.bbox[1]).max(1e-3)),
    );
    let to_u = |x: u32| (f64::from(x) - f64::from(d.bbox[0])) / bw * 28.0;
    let to_v = |y: u32| (f64::from(y) - f64::from(d.bbox[1])) / bh * 28.0;
    let window = [to_u(x0), to_v(y0), to_u(x1), to_v(y1)];
    let n = pw * ph;
    let mut prob = vec![0f32; n];
    paste(&d.mask28, window, pw, ph, 1, &mut prob);
    let mut nocs = vec![[0f32; 3]; n];
    paste(&d.nocs28, window, pw, ph, 3, nocs.as_flattened_mut());
    for v in nocs.as_flattened_mut() {
        *v -= 0.5;
    }
    let mask = Mask {
        x0,
        y0,
        width: pw as u32,
        height: ph as u32,
        data: prob.iter().map(|&p| p >= mask_threshold).collect(),
    };
    let class = Class::ALL
        .get(d.class)
        .copied()
        .ok_or_else(|| Error::input("class", format!("index {}", d.class)))?;
    Ok(Detection {
        frame,
        class,
        score: d.score,
        bbox_2d: d.bbox,
        mask: Some(mask),
        nocs: Some(nocs),
        voxels: Some(d.voxels),
        pose: None,
        gt_instance: None,
    })
}

/// Samples the `(ch, 28, 28)` planar patch `src` on a `pw×ph` grid over
/// `window` (`[u0, v0, u1, v1]` in patch coordinates): one bilinear sample
/// at each cell centre, with torchvision RoIAlign's border rules (aligned,
/// one sample per bin), written interleaved as `out[(y·pw + x)·ch + c]`.
/// Equal to [`nn_ops::roi_align`] with those settings (tested), without
/// building a tensor per detection.
pub(crate) fn paste(
    src: &[f32],
    window: [f64; 4],
    pw: usize,
    ph: usize,
    ch: usize,
    out: &mut [f32],
) {
    const S: usize = 28;
    // One axis: the two taps and their weights, or None outside the patch.
    let axis = |lo: f64, hi: f64, cells: usize, i: usize| -> Option<(usize, usize, f64)> {
        let p = lo - 0.5 + (i as f64 + 0.5) * (hi - lo) / cells as f64;
        if !(-1.0..=S as f64).contains(&p) {
            return None;
        }
        Some(nn_ops::bilinear_axis(p, S))
    };
    let plane = S * S;
    if pw == 0 || ph == 0 || ch == 0 {
        return;
    }
    // The column taps are the same on every row.
    let columns: Vec<Option<(usize, usize, f64)>> =
        (0..pw).map(|x| axis(window[0], window[2], pw, x)).collect();
    for (y, row) in out[..ph * pw * ch].chunks_exact_mut(pw * ch).enumerate() {
        let Some((y_lo, y_hi, ly)) = axis(window[1], window[3], ph, y) else {
            row.fill(0.0);
            continue;
        };
        for (cell, column) in row.chunks_exact_mut(ch).zip(&columns) {
            let Some((x_lo, x_hi, lx)) = *column else {
                cell.fill(0.0);
                continue;
            };
            let taps = [
                (y_lo * S + x_lo, ((1.0 - ly) * (1.0 - lx)) as f32),
                (y_lo * S + x_hi, ((1.0 - ly) * lx) as f32),
                (y_hi * S + x_lo, (ly * (1.0 - lx)) as f32),
                (y_hi * S + x_hi, (ly * lx) as f32),
            ];
            for (c, v) in cell.iter_mut().enumerate() {
                let p = &src[c * plane..(c + 1) * plane];
                *v = taps.iter().map(|&(i, t)| t * p[i]).sum();
            }
        }
    }
}

/// Evaluation only: the paper's κ filter, which drops detections whose best
/// IoU with a ground-truth box is below `kappa`. It reads ground truth, so
/// it must never run in tracking; it exists for reproducing the paper's
/// evaluation protocol.
pub fn evaluation_only_gt_iou_filter(
    detections: Vec<Detection>,
    gt_boxes: &[[f32; 4]],
    kappa: f32,
) -> Vec<Detection> {
    detections
        .into_iter()
        .filter(|d| {
            gt_boxes
                .iter()
                .any(|g| nn_ops::boxes::iou(&d.bbox_2d, g) >= kappa)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `$MOT_DETECTOR_MODEL`, when set, is taken as it is: a folder that
    /// holds no model is then a load error naming it, not the shipped one.
    #[test]
    fn the_model_variable_is_used_even_when_it_holds_no_model() {
        let bad = PathBuf::from("/nonexistent/detector");
        assert_eq!(model_dir_from(Some(bad.clone().into())), Some(bad.clone()));
        let err = Detector::load(&bad, &Device::Cpu)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("/nonexistent/detector"), "{err}");
        // Unset or empty: the shipped model of this source tree.
        let shipped = model_dir_from(None).expect("the shipped model");
        assert!(shipped.join(WEIGHTS_FILE).is_file());
        assert_eq!(model_dir_from(Some("".into())), Some(shipped));
    }

    #[test]
    fn paste_equals_roi_align_with_one_sample_per_pixel() -> Result<()> {
        let ch = 4;
        let src: Vec<f32> = (0..ch * 784)
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
            .collect();
        let feat = Tensor::from_vec(src.clone(), (1, ch, 28, 28), &Device::Cpu)?;
        // Inside, partly outside on every side, wholly outside, tiny.
        let windows = [
            [0.0, 0.0, 28.0, 28.0],
            [-3.2, 1.5, 20.7, 31.0],
            [10.0, -5.0, 35.0, 12.3],
            [30.0, 30.0, 40.0, 40.0],
            [5.5, 6.5, 5.9, 7.0],
        ];
        // An empty patch writes nothing and does not panic.
        for (pw, ph) in [(0, 5), (5, 0), (0, 0)] {
            paste(&src, windows[0], pw, ph, ch, &mut []);
        }
        for (k, win) in windows.into_iter().enumerate() {
            let (pw, ph) = (13 + 4 * k, 9 + 3 * k);
            let mut got = vec![0f32; pw * ph * ch];
            paste(&src, win, pw, ph, ch, &mut got);
            let roi = Tensor::from_vec(
                vec![
                    0f32,
                    win[0] as f32,
                    win[1] as f32,
                    win[2] as f32,
                    win[3] as f32,
                ],
                (1, 5),
                &Device::Cpu,
            )?;
            let cfg = nn_ops::RoiAlignConfig {
                output_size: (ph, pw),
                spatial_scale: 1.0,
                sampling_ratio: 1,
                aligned: true,
            };
            let want = nn_ops::roi_align(&feat, &roi, &cfg)?
                .flatten_all()?
                .to_vec1::<f32>()?;
            for c in 0..ch {
                for i in 0..pw * ph {
                    let (g, w) = (got[i * ch + c], want[c * pw * ph + i]);
                    assert!((g - w).abs() < 1e-5, "window {k} c{c} i{i}: {g} vs {w}");
                }
            }
        }
        Ok(())
    }
}
