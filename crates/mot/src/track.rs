//! `mot track`: run a tracker over a dataset or one scene and write the
//! tracks CSV (with pose and score columns).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use graph_tracker::oracle::OracleConfig;
use graph_tracker::post::PostConfig;
use graph_tracker::source::{DetectionSource, SceneData};
use graph_tracker::{GraphTracker, Tracker, TrackerKind};
use motfront::io::is_dataset_root;

/// Where detections come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DetectionsArg {
    /// Ground truth with corruption (`--oracle-noise`).
    Oracle,
    /// The detector (`--detector-model`, default $MOT_DETECTOR_MODEL when
    /// set, else models/default/detector) on the RGB and depth images, with poses from the `pose` stage. No
    /// ground truth is read.
    Model,
}

/// The rotation model of the pose fit for model detections.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseRotationArg {
    /// NOCS +Y stays along the world's +Z and only the yaw is free
    /// (`pose::PoseConfig::upright`): furniture in a Z-up world, the
    /// dataset format's convention.
    Upright,
    /// The paper's free 7-DoF similarity.
    Free,
}

/// Oracle corruption presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseArg {
    /// ~10% misses, 0.1 false positives per frame, 3 cm / 3° / 3% pose
    /// noise, voxel noise (see docs/tracker.md).
    Moderate,
    /// Exact ground truth.
    None,
}

impl NoiseArg {
    /// The flag's spelling (`moderate`, `none`).
    pub fn name(self) -> &'static str {
        match self {
            NoiseArg::Moderate => "moderate",
            NoiseArg::None => "none",
        }
    }

    /// The oracle settings of the preset.
    pub fn config(self) -> OracleConfig {
        match self {
            NoiseArg::Moderate => OracleConfig::default(),
            NoiseArg::None => OracleConfig::none(),
        }
    }
}

/// Where detections come from, for `mot track` and `mot train tracker`.
#[derive(Debug, Clone, clap::Args)]
pub struct DetectionArgs {
    /// Detection source.
    #[arg(long, value_enum, default_value = "oracle")]
    pub detections: DetectionsArg,
    /// The sources' settings.
    #[command(flatten)]
    pub settings: SourceSettings,
}

/// The detector score threshold for tracking (`--detector-threshold`):
/// chosen on the val split of the tracker's training data for MOTA,
/// where the paper's ν = 0.35 keeps mostly false positives
/// (docs/results.md).
pub const TRACKING_SCORE_THRESHOLD: f32 = 0.65;

/// The RPN proposals per frame that tracking keeps (`--detector-proposals`):
/// the operating point the shipped on-model tracker was trained on.
pub const TRACKING_PROPOSALS: usize = 100;

/// The shortest track kept with model detections (`--min-track-len`),
/// in detections: chosen with [`TRACKING_SCORE_THRESHOLD`] on the same
/// val split for MOTA (docs/results.md). The detector's spurious
/// detections seldom persist for five frames; the objects do.
pub const TRACKING_MIN_TRACK_LEN: usize = 5;

/// The shortest track kept: `flag` when given, else
/// [`TRACKING_MIN_TRACK_LEN`] for model detections and 1 (every track)
/// for oracle ones, whose corruption draws false positives independently
/// per frame, so that any pruning would remove all of them by
/// construction.
pub fn min_track_len(flag: Option<usize>, detections: DetectionsArg) -> usize {
    flag.unwrap_or(match detections {
        DetectionsArg::Model => TRACKING_MIN_TRACK_LEN,
        DetectionsArg::Oracle => 1,
    })
}

/// Settings of the two detection sources, shared by `mot track`, `mot
/// train tracker` and `mot demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct SourceSettings {
    /// Oracle corruption.
    #[arg(long, value_enum, default_value = "moderate")]
    pub oracle_noise: NoiseArg,
    /// Seed of the oracle corruption of `mot track` and `mot demo`
    /// [default: 0]. Training draws each epoch's corruption from its
    /// `--seed` instead
    #[arg(long)]
    pub oracle_seed: Option<u64>,
    /// Detector model folder for `--detections model` [default:
    /// $MOT_DETECTOR_MODEL when set, else models/default/detector].
    #[arg(long)]
    pub detector_model: Option<PathBuf>,
    /// Detector score threshold for `--detections model`. The default,
    /// 0.65, is the tracking operating point chosen on validation scenes
    /// for MOTA (docs/results.md); the detector's own ν (its
    /// `config.json`, the paper's 0.35, what `mot eval-detector` scores)
    /// keeps more detections, most of them false positives to tracking.
    #[arg(long, default_value_t = TRACKING_SCORE_THRESHOLD)]
    pub detector_threshold: f32,
    /// With `--detections model`, also suppress detections of different
    /// classes that overlap a higher-scoring one above this box IoU
    /// (1: per-class NMS only, as Mask R-CNN).
    #[arg(long, default_value_t = 1.0)]
    pub detector_cross_class_nms: f32,
    /// With `--detections model`, the RPN proposals the detector keeps per
    /// frame after the proposal NMS (from the 3·N best anchors per FPN
    /// level before it). Default 100: the operating point the shipped
    /// tracker was trained on. The detector's own default (its
    /// `config.json`, what `mot eval-detector` scores) keeps 200, for 2D
    /// recall; for tracking their extra detections are mostly false
    /// positives (docs/detector.md).
    #[arg(long, default_value_t = TRACKING_PROPOSALS)]
    pub detector_proposals: usize,
    /// With `--detections model`, keep the detector's class rescorer. Off
    /// by default for tracking: it raises 2D recall, but its extra
    /// detections are false positives to the class-agnostic 3D matching
    /// (docs/results.md).
    #[arg(long)]
    pub detector_rescorer: bool,
    /// With `--detections model`, keep each pose's fitted centre instead of
    /// the detector's centre refiner (when its model has one; it applies to
    /// upright poses only, docs/pose.md).
    #[arg(long)]
    pub no_centre_refiner: bool,
    /// With `--detections model`, the rotation model of the pose fit.
    /// `upright` needs a gravity-aligned (Z-up) world frame; `free` fits
    /// any world (docs/pose.md).
    #[arg(long, value_enum, default_value = "upright")]
    pub pose_rotation: PoseRotationArg,
}

impl SourceSettings {
    /// The pose stage's settings for model detections.
    pub fn pose_config(&self) -> pose::PoseConfig {
        pose::PoseConfig {
            upright: self.pose_rotation == PoseRotationArg::Upright,
            ..pose::PoseConfig::default()
        }
    }
}

/// Detections for tracking: ready-made per scene, or the detector run
/// scene by scene (so that each scene's depth maps are read once, for the
/// poses and the tracker's gap filling alike).
pub enum SceneSource {
    /// Oracle or precomputed detections.
    Ready(DetectionSource),
    /// The detector with the `pose` stage.
    Model {
        /// The detector.
        detector: Box<detector::Detector>,
        /// The pose stage's settings.
        pose: pose::PoseConfig,
    },
}

/// The detector's `(pre-NMS per level, post-NMS)` proposal counts for
/// `N` proposals given with `flag`: `(3·N, N)`, the ratio of both shipped
/// settings.
pub fn proposal_counts(flag: &str, n: usize) -> anyhow::Result<(usize, usize)> {
    if n == 0 || n > 10_000 {
        bail!("{flag} {n}: expected 1 to 10000 proposals per frame");
    }
    Ok((3 * n, n))
}

impl DetectionArgs {
    fn detector(&self) -> anyhow::Result<detector::Detector> {
        let mut det = crate::detect::load_detector(
            self.settings.detector_model.as_deref(),
            &candle_core::Device::Cpu,
        )?;
        let t = self.settings.detector_threshold;
        if !(0.0..=1.0).contains(&t) {
            bail!("--detector-threshold {t}: expected a score in [0, 1]");
        }
        det.options.score_threshold = t;
        let c = self.settings.detector_cross_class_nms;
        if !(c > 0.0 && c <= 1.0) {
            bail!("--detector-cross-class-nms {c}: expected a box IoU in (0, 1]");
        }
        det.options.cross_class_nms_iou = c;
        det.options.rpn_proposals = Some(proposal_counts(
            "--detector-proposals",
            self.settings.detector_proposals,
        )?);
        if !self.settings.detector_rescorer {
            det.set_rescorer(None);
        }
        if self.settings.no_centre_refiner {
            det.set_centre_refiner(None);
        }
        Ok(det)
    }

    /// The detection source for these scenes as one [`DetectionSource`]
    /// (`dirs[i]` holds `scenes[i]`). With `--detections model` this runs
    /// the detector and the pose stage over every frame first.
    pub fn source(
        &self,
        dirs: &[PathBuf],
        scenes: &[&SceneData],
    ) -> anyhow::Result<DetectionSource> {
        match self.detections {
            DetectionsArg::Oracle => {
                Ok(DetectionSource::Oracle(self.settings.oracle_noise.config()))
            }
            DetectionsArg::Model => {
                let pose = self.settings.pose_config();
                Ok(crate::detect::model_source(&self.detector()?, dirs, scenes, &pose, false)?.0)
            }
        }
    }

    /// The source for [`track_scenes`].
    pub fn scene_source(&self) -> anyhow::Result<SceneSource> {
        match self.detections {
            DetectionsArg::Oracle => Ok(SceneSource::Ready(DetectionSource::Oracle(
                self.settings.oracle_noise.config(),
            ))),
            DetectionsArg::Model => Ok(SceneSource::Model {
                detector: Box::new(self.detector()?),
                pose: self.settings.pose_config(),
            }),
        }
    }
}

/// Arguments of `mot track`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A dataset root (with `dataset.json`), one scene folder, or a folder
    /// of scene folders (imported captures, `mot import`).
    pub path: PathBuf,
    /// Graph tracker model folder [default: $MOT_TRACKER_MODEL when set,
    /// else models/default/tracker (found as the detector's is); its
    /// on-model-detections/ subfolder with --detections model; its
    /// ablations/ subfolders with --no-geometry / --no-pose].
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Detection source settings.
    #[command(flatten)]
    pub det: DetectionArgs,
    /// Tracker: graph, l2, f2f or kalman.
    #[arg(long, default_value = "graph", value_parser = tracker_names())]
    pub tracker: String,
    /// Graph ablation: edge features only (a model trained without geometry).
    #[arg(long)]
    pub no_geometry: bool,
    /// Graph ablation: node features only (a model trained without pose).
    #[arg(long)]
    pub no_pose: bool,
    /// With a dataset root: only the scenes of this split.
    #[arg(long, value_parser = ["train", "val", "test"])]
    pub split: Option<String>,
    /// Post-association settings.
    #[command(flatten)]
    pub post: PostArgs,
    /// Output tracks CSV; `-` writes it to standard output (and the
    /// messages to standard error)
    #[arg(long)]
    pub out: PathBuf,
    /// Also write each track's reconstruction into this folder: the mean
    /// of its detections' 32³ voxel grids, as `SEQUENCE/ID.npy` (occupancy
    /// at 0.5, the dataset's voxel format) and `SEQUENCE/ID.obj` (its
    /// surface in NOCS units; a CSV row's pose places it in the world),
    /// listed in `shapes.json` (docs/dataset-format.md). A new or empty
    /// folder, or an earlier --shapes output, which is replaced. `mot eval
    /// --shapes` scores them
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    pub shapes: Option<PathBuf>,
}

/// The values of `--tracker`: every [`TrackerKind`]'s name.
fn tracker_names() -> clap::builder::PossibleValuesParser {
    TrackerKind::ALL
        .iter()
        .map(|k| k.name())
        .collect::<Vec<_>>()
        .into()
}

/// Overrides of a tracker's post-association steps (docs/tracker.md).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PostArgs {
    /// Do not re-identify tracks across gaps longer than the tracker's reach.
    #[arg(long)]
    pub no_reid: bool,
    /// Fill bridged gaps with interpolated poses where the depth maps show
    /// the object should have been visible (the default of the graph
    /// tracker's model for oracle detections; the one for model detections,
    /// on-model-detections/, leaves it off).
    #[arg(long, conflicts_with = "no_fill_gaps")]
    pub fill_gaps: bool,
    /// Do not fill gaps.
    #[arg(long)]
    pub no_fill_gaps: bool,
    /// Smooth each track's centres with a Gaussian-weighted local linear
    /// fit of this standard deviation, in frames (the default of the graph
    /// tracker trained on model detections: 8; docs/tracker.md); 0 for
    /// none, as in `mot train tracker --smooth`.
    #[arg(long, value_name = "SIGMA", conflicts_with = "no_smooth", value_parser = crate::non_negative_finite)]
    pub smooth: Option<f64>,
    /// Do not smooth.
    #[arg(long)]
    pub no_smooth: bool,
    /// Drop every track with fewer than N detections (1 keeps all).
    /// Default: 5 with `--detections model`, chosen on validation scenes
    /// for MOTA (docs/results.md); 1 with oracle detections.
    #[arg(long, value_name = "N", value_parser = crate::at_least_one)]
    pub min_track_len: Option<usize>,
}

impl PostArgs {
    /// The tracker's defaults with these overrides, for tracking
    /// `detections` (which sets the default `--min-track-len`).
    pub fn apply(
        &self,
        tracker: &Tracker,
        detections: DetectionsArg,
    ) -> anyhow::Result<PostConfig> {
        let mut p = tracker.default_post();
        p.prune.min_len = min_track_len(self.min_track_len, detections);
        if self.no_reid {
            p.reid.enabled = false;
        }
        if self.fill_gaps {
            p.fill.enabled = true;
        }
        if self.no_fill_gaps {
            p.fill.enabled = false;
        }
        if let Some(sigma) = self.smooth {
            p.smooth = graph_tracker::post::SmoothConfig::with_sigma(sigma);
            // 0 is none, as for `mot train tracker --smooth`.
            p.smooth.enabled = sigma != 0.0;
            p.smooth.validate(&format!("--smooth {sigma}"))?;
        }
        if self.no_smooth {
            p.smooth.enabled = false;
        }
        Ok(p)
    }
}

/// The default tracker folder, found as the detector's is
/// (`detector::default_model_dir`), so that both come from one `models/`
/// folder and the tracker trained on the detector's output meets that
/// detector: `$MOT_TRACKER_MODEL` when set, else `models/default/tracker`
/// up to four folders above the executable, else in the source checkout.
/// (Before 2026-12-22 the current directory came first, which from
/// another checkout paired its tracker with this build's detector.)
pub fn default_model_dir() -> PathBuf {
    model_dir_from(
        std::env::var_os("MOT_TRACKER_MODEL"),
        std::env::current_exe().ok().as_deref(),
    )
}

/// [`default_model_dir`] with `env` for the variable's value and `exe` for
/// the executable's path. A folder counts when it holds a model's
/// configuration and weights, as for the detector.
fn model_dir_from(env: Option<std::ffi::OsString>, exe: Option<&Path>) -> PathBuf {
    if let Some(p) = env.filter(|v| !v.is_empty()) {
        return PathBuf::from(p);
    }
    let rel = Path::new("models").join("default").join("tracker");
    let ok = |p: &Path| {
        p.join(graph_tracker::CONFIG_FILE).is_file()
            && p.join(graph_tracker::WEIGHTS_FILE).is_file()
    };
    if let Some(p) = exe.and_then(|exe| {
        exe.ancestors()
            .skip(1)
            .take(4)
            .map(|a| a.join(&rel))
            .find(|p| ok(p))
    }) {
        return p;
    }
    // The source checkout's, spelled without `crates/mot/../..` when it
    // exists (messages name it).
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(&rel);
    src.canonicalize().unwrap_or(src)
}

/// Subfolder of the default tracker holding the model trained on the
/// detector's output, the default for `--detections model`.
pub const ON_MODEL_DETECTIONS: &str = "on-model-detections";

/// The model folder for the graph tracker and its ablations. Without
/// `--model`, model detections get the tracker trained on detector output
/// (`models/default/tracker/on-model-detections`) when it is there; the
/// ablations are trained on oracle detections only.
pub fn model_dir(
    model: Option<&Path>,
    no_geometry: bool,
    no_pose: bool,
    detections: DetectionsArg,
) -> anyhow::Result<PathBuf> {
    if no_geometry && no_pose {
        bail!("--no-geometry and --no-pose together leave the graph tracker no features");
    }
    Ok(match model {
        Some(m) => m.to_path_buf(),
        None if no_geometry => default_model_dir().join("ablations/no-geometry"),
        None if no_pose => default_model_dir().join("ablations/no-pose"),
        None if detections == DetectionsArg::Model
            && default_model_dir()
                .join(ON_MODEL_DETECTIONS)
                .join(graph_tracker::CONFIG_FILE)
                .is_file() =>
        {
            default_model_dir().join(ON_MODEL_DETECTIONS)
        }
        None => default_model_dir(),
    })
}

/// Builds a tracker; the graph tracker loads its model and checks that it
/// matches the requested ablation.
pub fn load_tracker(
    kind: TrackerKind,
    model: Option<&Path>,
    no_geometry: bool,
    no_pose: bool,
    detections: DetectionsArg,
) -> anyhow::Result<Tracker> {
    if kind != TrackerKind::Graph {
        if no_geometry || no_pose {
            bail!("--no-geometry / --no-pose apply to --tracker graph only");
        }
        if let Some(m) = model {
            bail!(
                "--model {} applies to --tracker graph only; the {} baseline has no model",
                m.display(),
                kind
            );
        }
        return Ok(Tracker::baseline(kind)?);
    }
    let dir = model_dir(model, no_geometry, no_pose, detections)?;
    let g = GraphTracker::load(&dir, &candle_core::Device::Cpu)
        .with_context(|| format!("loading the graph tracker from {}", dir.display()))?;
    let m = &g.file.model;
    if m.use_geometry == no_geometry || m.use_pose == no_pose {
        bail!(
            "{}: model has use_geometry = {}, use_pose = {}, which does not match --no-geometry = {no_geometry}, --no-pose = {no_pose}",
            dir.display(),
            m.use_geometry,
            m.use_pose
        );
    }
    Ok(Tracker::Graph(Box::new(g)))
}

/// Scene folders of a dataset root (all scenes or one split), a single
/// scene, or a folder of scene folders without `dataset.json` (imported
/// captures; no splits).
pub fn scene_dirs(path: &Path, split: Option<&str>) -> anyhow::Result<Vec<PathBuf>> {
    let dirs = motfront::io::scene_folders(path, split)?;
    if !is_dataset_root(path) && !path.join("scene.json").is_file() {
        let others: Vec<String> = std::fs::read_dir(path)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter(|e| e.path().is_dir() && !e.path().join("scene.json").is_file())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| !n.starts_with('.'))
                    .collect()
            })
            .unwrap_or_default();
        if !others.is_empty() {
            let mut names = others.clone();
            names.sort_by(|a, b| motfront::import::natural_cmp(a, b));
            errln!(
                "note: {}: {} without scene.json left out (unfinished?): {}{}",
                path.display(),
                crate::count(others.len(), "folder"),
                names.iter().take(5).cloned().collect::<Vec<_>>().join(", "),
                if names.len() > 5 {
                    format!(" and {} more", names.len() - 5)
                } else {
                    String::new()
                }
            );
        }
    }
    Ok(dirs)
}

/// [`scene_dirs`], but an empty selection (a split that lists no scene, a
/// dataset of none) is an error naming it: tracking or scoring nothing
/// would otherwise succeed with an empty output.
pub fn some_scene_dirs(path: &Path, split: Option<&str>) -> anyhow::Result<Vec<PathBuf>> {
    let dirs = scene_dirs(path, split)?;
    if dirs.is_empty() {
        match split {
            Some(s) => bail!("{}: the {s} split lists no scenes", path.display()),
            None => bail!("{}: the dataset lists no scenes", path.display()),
        }
    }
    Ok(dirs)
}

/// Reads scene folders; with `detections` model, without their
/// ground-truth voxel grids, which only oracle detections use. Each
/// scene's name must be its folder's (`motfront::validate::check_scene_name`):
/// the tracks would otherwise carry another scene's name, and a copied
/// folder would give duplicate rows.
pub fn read_scenes(dirs: &[PathBuf], detections: DetectionsArg) -> anyhow::Result<Vec<SceneData>> {
    dirs.iter()
        .map(|d| {
            let s = match detections {
                DetectionsArg::Oracle => SceneData::read(d),
                DetectionsArg::Model => SceneData::read_without_voxels(d),
            }
            .with_context(|| format!("reading {}", d.display()))?;
            motfront::validate::check_scene_name(d, &s.seq)?;
            Ok(s)
        })
        .collect()
}

/// Tracks every scene. With gap filling on, each scene's depth maps are
/// the tracker's views. With `shapes`, also each scene's track shapes
/// (`Tracker::track_and_reconstruct`); else that list is empty.
pub fn track_scenes(
    tracker: &Tracker,
    scenes: &[SceneData],
    source: &SceneSource,
    seed: u64,
    post: &PostConfig,
    shapes: bool,
) -> anyhow::Result<(Vec<motfront::Track>, crate::shapes::SceneShapes)> {
    let mut out = Vec::new();
    let mut all_shapes = Vec::new();
    let mut stats = crate::detect::DetectStats::default();
    let t0 = std::time::Instant::now();
    let bar = match source {
        SceneSource::Model { .. } => {
            crate::detect::frames_bar(scenes.iter().map(|s| s.seq.frames.len()).sum(), false)
        }
        SceneSource::Ready(_) => indicatif::ProgressBar::hidden(),
    };
    for s in scenes {
        let (frames, views) = match source {
            SceneSource::Ready(src) => {
                let frames = src.detections(s, seed)?;
                let views = if post.fill.enabled {
                    s.views()
                        .with_context(|| format!("reading the depth maps of {}", s.seq.name))?
                } else {
                    None
                };
                (frames, views)
            }
            SceneSource::Model {
                detector: det,
                pose: pose_cfg,
            } => {
                let dir = s.dir.as_deref().with_context(|| {
                    format!("{}: model detections need the scene folder", s.seq.name)
                })?;
                let (frames, views, st) = crate::detect::detect_scene(det, dir, s, pose_cfg, &bar)?;
                bar.suspend(|| crate::detect::note_missing_depth(dir, &st));
                stats += st;
                (frames, Some(views))
            }
        };
        let (rows, sh) = if shapes {
            tracker.track_and_reconstruct(&s.seq.name, &frames, views.as_ref(), post)
        } else {
            tracker
                .track_with(&s.seq.name, &frames, views.as_ref(), post)
                .map(|r| (r, Vec::new()))
        }
        .with_context(|| format!("tracking {}", s.seq.name))?;
        out.extend(rows);
        if shapes {
            all_shapes.push((s.seq.name.clone(), sh));
        }
    }
    bar.finish_and_clear();
    if matches!(source, SceneSource::Model { .. }) {
        crate::detect::report(&stats, t0.elapsed().as_secs_f64());
    }
    Ok((out, all_shapes))
}

/// Oracle detections come from the annotations: a scene without any
/// annotated object (a user's own sequence, say) would silently give no
/// tracks, so it is an error that points to the detector.
fn check_annotated(scenes: &[SceneData]) -> anyhow::Result<()> {
    for s in scenes {
        if s.seq.frames.iter().all(|f| f.objects.is_empty()) {
            anyhow::bail!(
                "{}: --detections oracle (the default) builds detections from the ground-truth \
                 objects, and this scene annotates none in any frame; track it with the \
                 detector instead: --detections model",
                s.dir
                    .as_deref()
                    .map_or_else(|| s.seq.name.clone(), |d| d.display().to_string())
            );
        }
    }
    Ok(())
}

/// Runs `mot track`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    // Before minutes of detection, not after.
    crate::claim_stdout(&a.out);
    let to_file = !crate::is_stdout(&a.out);
    if to_file {
        crate::check_output_file("--out", &a.out, &[])?;
    }
    if let Some(d) = &a.shapes {
        let out: &[(&str, &Path)] = if to_file {
            &[("--out", a.out.as_path())]
        } else {
            &[]
        };
        crate::shapes::check_folder(d, out)?;
    }

    let kind: TrackerKind = a.tracker.parse()?;
    let tracker = load_tracker(
        kind,
        a.model.as_deref(),
        a.no_geometry,
        a.no_pose,
        a.det.detections,
    )?;
    // Which weights: --model is the folder itself, the default (or
    // $MOT_TRACKER_MODEL) a folder whose subfolders serve model detections
    // and the ablations.
    let graph_dir = if kind == TrackerKind::Graph {
        Some(model_dir(
            a.model.as_deref(),
            a.no_geometry,
            a.no_pose,
            a.det.detections,
        )?)
    } else {
        None
    };
    if let Some(dir) = &graph_dir {
        let what = match (&a.model, std::env::var_os("MOT_TRACKER_MODEL")) {
            (Some(_), _) => "--model",
            (None, Some(v)) if !v.is_empty() => "from $MOT_TRACKER_MODEL",
            _ => "the default",
        };
        errln!("graph tracker: {} ({what})", dir.display());
        let sub = dir.join(ON_MODEL_DETECTIONS);
        if a.model.is_some()
            && a.det.detections == DetectionsArg::Model
            && sub.join(graph_tracker::CONFIG_FILE).is_file()
        {
            errln!(
                "note: {} also holds {ON_MODEL_DETECTIONS}/, the tracker trained on the \
                 detector's output, which the default uses with --detections model; \
                 --model {} selects it",
                dir.display(),
                sub.display()
            );
        }
    }
    let dirs = some_scene_dirs(&a.path, a.split.as_deref())?;
    let scenes = read_scenes(&dirs, a.det.detections)?;
    if a.det.detections == DetectionsArg::Oracle {
        check_annotated(&scenes)?;
    }
    let t0 = std::time::Instant::now();
    // After the dataset is read, as they create folders; before the
    // detector is loaded (seconds) and run (minutes).
    if to_file {
        motfront::io::check_writable(&a.out).context("--out")?;
    }
    if let Some(d) = &a.shapes {
        crate::shapes::check_writable(d)?;
    }
    let source = a.det.scene_source()?;
    let post = a.post.apply(&tracker, a.det.detections)?;
    let (tracks, shapes) = track_scenes(
        &tracker,
        &scenes,
        &source,
        a.det.settings.oracle_seed.unwrap_or(0),
        &post,
        a.shapes.is_some(),
    )?;
    let frames: usize = scenes.iter().map(|s| s.seq.frames.len()).sum();
    let records: Vec<metrics::TrackRecord> = tracks
        .iter()
        .map(metrics::TrackRecord::from_track)
        .collect();
    crate::write_output(&a.out, &metrics::format_tracks(&records)?)
        .with_context(|| format!("writing {}", crate::shown(&a.out)))?;
    errln!(
        "{kind}: {}, {}, {} track rows in {:.2} s -> {}",
        crate::count(scenes.len(), "scene"),
        crate::count(frames, "frame"),
        tracks.len(),
        t0.elapsed().as_secs_f64(),
        crate::shown(&a.out)
    );
    if let Some(d) = &a.shapes {
        let made_by = match a.det.detections {
            DetectionsArg::Oracle => format!(
                "mot track --tracker {kind} --detections oracle --oracle-noise {} --oracle-seed {}",
                a.det.settings.oracle_noise.name(),
                a.det.settings.oracle_seed.unwrap_or(0)
            ),
            DetectionsArg::Model => format!(
                "mot track --tracker {kind} --detections model --detector-model {}",
                a.det
                    .settings
                    .detector_model
                    .clone()
                    .or_else(detector::default_model_dir)
                    .map_or_else(|| "(the default)".to_string(), |p| p.display().to_string())
            ),
        };
        let made_by = match &graph_dir {
            Some(dir) => format!("{made_by} --model {}", dir.display()),
            None => made_by,
        };
        let n = crate::shapes::write(d, &shapes, &made_by)
            .with_context(|| format!("writing the track shapes into {}", d.display()))?;
        errln!("{} -> {}", crate::count(n, "track shape"), d.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Wrap {
        #[command(flatten)]
        det: DetectionArgs,
    }

    #[test]
    fn a_folder_of_scene_folders_is_its_scenes_in_numeric_order() -> anyhow::Result<()> {
        let tmp = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(tmp.path(), 2, 1)?;
        let caps = tmp.path().join("captures");
        for (from, to) in [("scene_00000", "cap10"), ("scene_00001", "cap2")] {
            std::fs::create_dir_all(caps.join(to))?;
            std::fs::copy(
                tmp.path().join(from).join("scene.json"),
                caps.join(to).join("scene.json"),
            )?;
        }
        // An unfinished import (no scene.json) and a staging folder are not scenes.
        std::fs::create_dir_all(caps.join("cap3"))?;
        std::fs::create_dir_all(caps.join(".cap4.import-x"))?;
        std::fs::copy(
            caps.join("cap2/scene.json"),
            caps.join(".cap4.import-x/scene.json"),
        )?;
        let dirs = scene_dirs(&caps, None)?;
        assert_eq!(dirs, vec![caps.join("cap2"), caps.join("cap10")]);
        let e = scene_dirs(&caps, Some("test")).unwrap_err().to_string();
        assert!(e.contains("--split needs a dataset root"), "{e}");
        let e = scene_dirs(&caps.join("cap3"), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nor a folder of scene folders"), "{e}");
        Ok(())
    }

    #[test]
    fn the_rescorer_is_dropped_for_tracking_unless_asked_for() -> anyhow::Result<()> {
        use detector::rescore::{ClassRescorer, FEATURES, OUTPUTS};
        let dir = tempfile::tempdir()?;
        let mut det =
            detector::Detector::new(detector::Config::tiny(), 0, &candle_core::Device::Cpu)?;
        det.set_rescorer(Some(ClassRescorer {
            intrinsics: motfront::Intrinsics::default(),
            hidden: 1,
            embedding: 0,
            mean: vec![0.0; FEATURES],
            std: vec![1.0; FEATURES],
            w1: vec![0.0; FEATURES],
            b1: vec![0.0],
            w2: vec![0.0; OUTPUTS],
            b2: vec![0.0; OUTPUTS],
        }));
        det.save(dir.path())?;
        let path = dir.path().to_str().unwrap_or_default();
        let base = ["x", "--detections", "model", "--detector-model", path];
        let plain = Wrap::try_parse_from(base)?.det.detector()?;
        assert!(plain.rescorer().is_none());
        let kept = Wrap::try_parse_from(base.iter().chain(&["--detector-rescorer"]))?
            .det
            .detector()?;
        assert!(kept.rescorer().is_some());
        let cc = Wrap::try_parse_from(base.iter().chain(&["--detector-cross-class-nms", "0.7"]))?
            .det
            .detector()?;
        assert_eq!(cc.options.cross_class_nms_iou, 0.7);
        let bad = Wrap::try_parse_from(base.iter().chain(&["--detector-cross-class-nms", "0"]))?;
        assert!(bad.det.detector().is_err());
        // Tracking pins the proposals at 100 (3 × 100 before the NMS),
        // whatever the model's config says, unless told otherwise.
        assert_eq!(plain.options.rpn_proposals, Some((300, 100)));
        let more = Wrap::try_parse_from(base.iter().chain(&["--detector-proposals", "200"]))?
            .det
            .detector()?;
        assert_eq!(more.options.rpn_proposals, Some((600, 200)));
        let none = Wrap::try_parse_from(base.iter().chain(&["--detector-proposals", "0"]))?;
        let err = none.det.detector().err().map(|e| e.to_string());
        assert!(
            err.as_deref()
                .is_some_and(|e| e.contains("--detector-proposals")),
            "{err:?}"
        );
        // Tracking's score threshold, not the model's ν = 0.35, unless
        // told otherwise; the centre refiner can be switched off.
        assert_eq!(det.options.score_threshold, 0.35);
        assert_eq!(plain.options.score_threshold, TRACKING_SCORE_THRESHOLD);
        let paper = Wrap::try_parse_from(base.iter().chain(&["--detector-threshold", "0.35"]))?
            .det
            .detector()?;
        assert_eq!(paper.options.score_threshold, 0.35);
        let shipped = detector::default_model_dir().context("the shipped detector")?;
        let r = detector::CentreRefiner::load(&shipped.join(detector::CENTRE_FILE))?;
        det.set_centre_refiner(Some(r));
        det.save(dir.path())?;
        assert!(Wrap::try_parse_from(base)?
            .det
            .detector()?
            .centre_refiner()
            .is_some());
        let off = Wrap::try_parse_from(base.iter().chain(&["--no-centre-refiner"]))?
            .det
            .detector()?;
        assert!(off.centre_refiner().is_none());
        Ok(())
    }

    #[test]
    fn smoothing_and_pruning_overrides_are_checked() -> anyhow::Result<()> {
        #[derive(clap::Parser)]
        struct P {
            #[command(flatten)]
            post: PostArgs,
        }
        let l2 = Tracker::baseline(TrackerKind::L2)?;
        let parse = |a: &[&str], d: DetectionsArg| {
            P::try_parse_from(a)
                .map_err(anyhow::Error::from)?
                .post
                .apply(&l2, d)
        };
        let apply = |a: &[&str]| parse(a, DetectionsArg::Oracle);
        // Pruning: off for oracle detections, the tracking operating point
        // for model detections, and the flag wins over both.
        assert_eq!(apply(&["x"])?.prune.min_len, 1);
        let model = parse(&["x"], DetectionsArg::Model)?.prune.min_len;
        assert_eq!(model, TRACKING_MIN_TRACK_LEN);
        for d in [DetectionsArg::Oracle, DetectionsArg::Model] {
            assert_eq!(parse(&["x", "--min-track-len", "3"], d)?.prune.min_len, 3);
        }
        assert!(!apply(&["x"])?.smooth.enabled);
        let s = apply(&["x", "--smooth", "5"])?.smooth;
        assert!(s.enabled && s.sigma == 5.0);
        assert!(!apply(&["x", "--smooth", "0"])?.smooth.enabled);
        let e = format!("{:#}", apply(&["x", "--smooth=-1"]).unwrap_err());
        assert!(
            e.contains("'--smooth <SIGMA>'")
                && e.contains("-1 is not a finite number of at least 0"),
            "{e}"
        );
        assert!(apply(&["x", "--smooth", "5", "--no-smooth"]).is_err());
        Ok(())
    }

    #[test]
    fn the_default_tracker_is_found_as_the_detectors_is() -> anyhow::Result<()> {
        let tmp = tempfile::tempdir()?;
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/default/tracker")
            .canonicalize()?;
        // The variable wins, whatever it names.
        assert_eq!(
            model_dir_from(Some("/elsewhere".into()), None),
            Path::new("/elsewhere")
        );
        // Beside an executable in CHECKOUT/target/release/: that checkout's,
        // once it holds both the configuration and the weights.
        let exe = tmp.path().join("target/release/mot");
        let local = tmp.path().join("models/default/tracker");
        std::fs::create_dir_all(&local)?;
        std::fs::write(local.join(graph_tracker::CONFIG_FILE), "{}")?;
        assert_eq!(model_dir_from(Some("".into()), Some(&exe)), shipped);
        std::fs::write(local.join(graph_tracker::WEIGHTS_FILE), "")?;
        assert_eq!(model_dir_from(None, Some(&exe)), local);
        // Elsewhere: the source checkout's.
        assert_eq!(
            model_dir_from(None, Some(Path::new("/usr/bin/mot"))),
            shipped
        );
        Ok(())
    }

    #[test]
    fn oracle_detections_need_annotated_objects() -> anyhow::Result<()> {
        let tmp = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(tmp.path(), 1, 2)?;
        let mut scenes = read_scenes(&[tmp.path().join("scene_00000")], DetectionsArg::Oracle)?;
        check_annotated(&scenes)?;
        for f in &mut scenes[0].seq.frames {
            f.objects.clear();
        }
        let e = check_annotated(&scenes).unwrap_err().to_string();
        assert!(
            e.contains("scene_00000") && e.contains("--detections model"),
            "{e}"
        );
        Ok(())
    }

    #[test]
    fn poses_are_upright_unless_asked_for_free() -> anyhow::Result<()> {
        let base = ["x", "--detections", "model"];
        assert!(
            Wrap::try_parse_from(base)?
                .det
                .settings
                .pose_config()
                .upright
        );
        let free = Wrap::try_parse_from(base.iter().chain(&["--pose-rotation", "free"]))?;
        assert_eq!(free.det.settings.pose_config(), pose::PoseConfig::default());
        assert!(Wrap::try_parse_from(base.iter().chain(&["--pose-rotation", "tilted"])).is_err());
        Ok(())
    }
}
