//! `--detections model`: the detector plus the `pose` stage, per scene.
//!
//! For every frame the RGB image and the depth map are read (never the
//! instance or NOCS ground truth), the detector runs on batches of frames,
//! and each detection's 7-DoF pose is solved from its NOCS patch, its mask
//! and the depth map (`pose::backproject`, then `pose::fit_correspondences`:
//! statistical and RANSAC outlier removal, Umeyama) and placed in the world with the
//! frame's camera; large masks are subsampled evenly to at most 2,000
//! pairs first. When RANSAC finds too few pairs that agree (noisy
//! predicted NOCS: the paper's inlier threshold is 10% of the object's
//! spread), the pose is fitted by Umeyama on every pair that survived the
//! statistical outlier removal instead, and counted as a fallback.
//! With `PoseConfig::upright` (the CLI's default, `--pose-rotation
//! upright`) every fit keeps NOCS +Y along the world's +Z
//! (`pose::fit_correspondences_upright`). The fit and its fallback are
//! `pose::fit_with_fallback_kept`, which also returns the pairs the
//! outlier removal kept (it runs once per detection).
//! Detections whose pose cannot be solved at all (too few valid depth
//! pixels under the mask, a degenerate point set) are dropped and counted.
//! When the detector's model has a centre refiner (`detector::centre`,
//! fitted by `mot train centre-refiner`) and the fit is upright, each
//! pose's centre is then replaced by the refiner's (rotation and scale
//! stay); `--no-centre-refiner` keeps the fitted centres. The whole pose
//! path is `detector::centre::tracking_pose`, which `mot eval-detector`
//! also scores.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use detector::centre::{tracking_pose, TrackingPose};
use detector::{Detector, FrameInput, Image};
use graph_tracker::post::SceneViews;
use graph_tracker::source::{DetectionSource, PrecomputedDetections, SceneData};
use indicatif::{ProgressBar, ProgressFinish, ProgressStyle};
use motfront::io::SceneDir;
use motfront::Detection;
use pose::PoseConfig;
use rayon::prelude::*;

/// Counts of a detection run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DetectStats {
    /// Frames run through the detector.
    pub frames: usize,
    /// Detections with a pose.
    pub kept: usize,
    /// Of those, poses fitted without RANSAC because RANSAC found too few
    /// agreeing pairs (see the module docs).
    pub fallback: usize,
    /// Detections dropped because their pose could not be solved.
    pub pose_failures: usize,
    /// Detections whose centre the detector's centre refiner moved.
    pub refined: usize,
    /// Depth pixels read, and those without a measurement (0).
    pub depth_pixels: usize,
    /// See `depth_pixels`.
    pub depth_missing: usize,
}

impl DetectStats {
    /// The share of the depth pixels without a measurement (0 when none
    /// was read).
    pub fn missing_depth(&self) -> f64 {
        self.depth_missing as f64 / self.depth_pixels.max(1) as f64
    }
}

impl std::ops::AddAssign for DetectStats {
    fn add_assign(&mut self, o: Self) {
        self.frames += o.frames;
        self.kept += o.kept;
        self.fallback += o.fallback;
        self.pose_failures += o.pose_failures;
        self.refined += o.refined;
        self.depth_pixels += o.depth_pixels;
        self.depth_missing += o.depth_missing;
    }
}

/// Frames per detector forward pass.
const BATCH: usize = 4;

/// The detector's detections, with world poses (and without the mask and
/// NOCS patches the poses were fitted from), for every frame of a scene,
/// and the views (cameras and depth maps) they were computed from.
pub fn detect_scene(
    det: &Detector,
    dir: &Path,
    scene: &SceneData,
    pose_cfg: &PoseConfig,
    bar: &ProgressBar,
) -> anyhow::Result<(Vec<Vec<Detection>>, SceneViews, DetectStats)> {
    let sd = SceneDir::new(dir);
    let seq = &scene.seq;
    let mut out = Vec::with_capacity(seq.frames.len());
    let mut stats = DetectStats::default();
    let mut views = SceneViews {
        cameras: Vec::with_capacity(seq.frames.len()),
        depth: Vec::with_capacity(seq.frames.len()),
    };
    let frames: Vec<usize> = (0..seq.frames.len()).collect();
    let refiner = det.centre_refiner();
    let image = (seq.intrinsics.width, seq.intrinsics.height);
    for chunk in frames.chunks(BATCH) {
        // Read the chunk's images in parallel.
        let images = chunk
            .par_iter()
            .map(|&t| -> anyhow::Result<_> {
                let (rgb, depth) = sd.read_rgbd(seq, t)?;
                Ok((seq.intrinsics.width, seq.intrinsics.height, rgb, depth))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let inputs: Vec<FrameInput> = chunk
            .iter()
            .zip(&images)
            .map(|(&t, (w, h, rgb, depth))| FrameInput {
                frame: t,
                image: Image {
                    width: *w,
                    height: *h,
                    rgb,
                },
                depth: Some(depth),
                intrinsics: Some(seq.intrinsics),
            })
            .collect();
        let results = det
            .detect_batch(&inputs)
            .with_context(|| format!("{}: running the detector", dir.display()))?;
        for ((&t, (_, _, _, depth)), fd) in chunk.iter().zip(&images).zip(results) {
            let camera = seq.camera(t)?;
            views.cameras.push(camera);
            let posed: Vec<Option<(Detection, bool, bool)>> = fd
                .detections
                .into_par_iter()
                .map(|mut d| {
                    let TrackingPose {
                        world,
                        fallback,
                        refined,
                    } = tracking_pose(&d, depth, camera, pose_cfg, refiner, image)?;
                    d.pose = Some(world);
                    // Trackers read class, score, pose and voxels (oracle
                    // detections have neither mask nor NOCS patch): the
                    // patches, larger than the voxels for a big box, go
                    // once the pose is fitted, so that many scenes'
                    // detections fit in memory.
                    d.mask = None;
                    d.nocs = None;
                    Some((d, fallback, refined))
                })
                .collect();
            let n = posed.len();
            let kept: Vec<(Detection, bool, bool)> = posed.into_iter().flatten().collect();
            stats.frames += 1;
            stats.depth_pixels += depth.len();
            stats.depth_missing += depth.iter().filter(|&&v| v == 0.0).count();
            stats.kept += kept.len();
            stats.fallback += kept.iter().filter(|k| k.1).count();
            stats.refined += kept.iter().filter(|k| k.2).count();
            stats.pose_failures += n - kept.len();
            out.push(kept.into_iter().map(|k| k.0).collect());
        }
        views
            .depth
            .extend(images.into_iter().map(|(_, _, _, depth)| depth));
        bar.inc(chunk.len() as u64);
    }
    Ok((out, views, stats))
}

/// A progress bar over `frames` detector frames, on standard error when
/// it is a terminal (hidden otherwise, and when `quiet`), cleared when it
/// is dropped.
pub fn frames_bar(frames: usize, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    // Cleared also when an error returns before the end.
    let bar = ProgressBar::new(frames as u64).with_finish(ProgressFinish::AndClear);
    if let Ok(style) = ProgressStyle::with_template(
        "detector [{bar:30}] {pos}/{len} frames, {elapsed} (eta {eta})",
    ) {
        bar.set_style(style);
    }
    bar
}

/// Runs the detector over every scene and returns the detections as a
/// [`DetectionSource::Precomputed`].
pub fn model_source(
    det: &Detector,
    dirs: &[PathBuf],
    scenes: &[&SceneData],
    pose_cfg: &PoseConfig,
    quiet: bool,
) -> anyhow::Result<(DetectionSource, DetectStats)> {
    let mut map = PrecomputedDetections::new();
    let mut total = DetectStats::default();
    let t0 = std::time::Instant::now();
    let bar = frames_bar(scenes.iter().map(|s| s.seq.frames.len()).sum(), quiet);
    for (dir, scene) in dirs.iter().zip(scenes) {
        let (frames, _, st) = detect_scene(det, dir, scene, pose_cfg, &bar)?;
        bar.suspend(|| note_missing_depth(dir, &st));
        total += st;
        map.insert(scene.seq.name.clone(), frames);
    }
    bar.finish_and_clear();
    if !quiet {
        report(&total, t0.elapsed().as_secs_f64());
    }
    Ok((DetectionSource::Precomputed(Arc::new(map)), total))
}

/// Notes a scene whose depth maps are mostly without measurements: the
/// detector reads depth and every pose is fitted to it, so such a scene
/// gives few detections, which would otherwise pass for one without
/// objects.
pub fn note_missing_depth(dir: &Path, st: &DetectStats) {
    if st.missing_depth() > 0.5 {
        errln!(
            "note: {}: {:.0}% of the depth pixels have no measurement; the detector and the \
             pose fits need depth (check the depth maps: the sensor's range, their registration to \
             the colour camera)",
            dir.display(),
            100.0 * st.missing_depth()
        );
    }
}

/// Prints a detection run's summary to stderr.
pub fn report(total: &DetectStats, seconds: f64) {
    errln!(
        "detector: {} frames in {seconds:.1} s ({:.1} frames/s including reading and poses), {} detections ({} posed without RANSAC, {} centres refined), {} dropped (pose failed)",
        total.frames,
        total.frames as f64 / seconds.max(1e-9),
        total.kept,
        total.fallback,
        total.refined,
        total.pose_failures
    );
}

/// Loads the detector from `dir`, or the shipped default model, onto `dev`.
/// It names the folder on stderr.
pub fn load_detector(dir: Option<&Path>, dev: &candle_core::Device) -> anyhow::Result<Detector> {
    let (d, what) = match dir {
        Some(d) => (d.to_path_buf(), "--detector-model"),
        // detector::default_model_dir takes the variable first.
        None => (
            detector::default_model_dir().context(
                "the default detector (models/default/detector) was not found; \
                 set $MOT_DETECTOR_MODEL or pass --detector-model",
            )?,
            match std::env::var_os("MOT_DETECTOR_MODEL") {
                Some(v) if !v.is_empty() => "$MOT_DETECTOR_MODEL",
                _ => "the default",
            },
        ),
    };
    let det = Detector::load(&d, dev)
        .with_context(|| format!("loading the detector from {} ({what})", d.display()))?;
    errln!("detector: {} ({what})", d.display());
    Ok(det)
}
