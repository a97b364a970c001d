//! Learned correction of a posed detection's centre (`CentreRefiner`).
//!
//! The pose stage places a detection where its NOCS patch says: the
//! centre is the visible points' centroid minus the scaled, rotated mean
//! of their predicted NOCS coordinates. This detector's NOCS maps are
//! coarse and pulled toward the object's centre, so for large objects
//! (sofas, beds) that centre lands on the visible surface, about half the
//! object's depth in front of the true one, and often more than the 0.4 m
//! that tracking's metric allows (`docs/pose.md`).
//!
//! The refiner predicts the true centre from cues of the fit: where the
//! fitted centre, the NOCS mean and the fitted axes lie relative to the
//! visible points, how those points spread, the view ray, the box, the
//! scale and the score ([`centre_cues`], [`CENTRE_FEATURES`] numbers).
//! Per class and per axis of a view frame (horizontal view direction,
//! its horizontal normal, world up) one gradient-boosted tree ensemble
//! under the absolute-error loss ([`crate::gbdt`]) gives the offset of the
//! true centre from the visible points' centroid. It is fitted on the
//! detector's true positives in scenes it never trained on
//! ([`collect`], `mot train centre-refiner`), needs a Z-up world (the
//! dataset format's convention, as the upright pose fit does), and reads
//! no ground truth at inference.
//!
//! Stored in the model folder as [`CENTRE_FILE`]; `Detector::load` reads
//! it when present.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use motfront::{Camera, Class, Detection, Pose};
use pose::{Correspondences, PoseConfig, PoseInput};

use crate::data::OpenScene;
use crate::gbdt::{Gbdt, GbdtConfig};
use crate::tensor_file::{save_tensors, TensorFile};
use crate::{Detector, Error, FrameInput, Result};

/// The refiner's file in a model folder.
pub const CENTRE_FILE: &str = "centre_refiner.safetensors";

/// Numbers per detection that the refiner reads (see [`centre_cues`]).
pub const CENTRE_FEATURES: usize = 37;

/// The frame a centre offset is expressed in: `origin` is the centroid of
/// the detection's visible points (world), `forward` the horizontal
/// direction from the camera to it, `left = up × forward`, `up` the
/// world's +Z.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewFrame {
    /// Centroid of the visible points that pass the outlier removal.
    pub origin: Point3<f64>,
    /// Horizontal view direction (unit).
    pub forward: Vector3<f64>,
    /// Horizontal, to the left of `forward` (unit).
    pub left: Vector3<f64>,
    /// World +Z.
    pub up: Vector3<f64>,
}

impl ViewFrame {
    /// `v` in (forward, left, up) coordinates.
    pub fn coords(&self, v: &Vector3<f64>) -> [f64; 3] {
        [v.dot(&self.forward), v.dot(&self.left), v.dot(&self.up)]
    }

    /// The world point at offset `c` (forward, left, up) from the origin.
    pub fn point(&self, c: [f64; 3]) -> Point3<f64> {
        self.origin + self.forward * c[0] + self.left * c[1] + self.up * c[2]
    }
}

/// A detection's view frame and the refiner's features.
#[derive(Clone, Debug, PartialEq)]
pub struct CentreCues {
    /// Where offsets are measured from.
    pub frame: ViewFrame,
    /// The features, in the order documented at [`centre_cues`].
    pub features: [f32; CENTRE_FEATURES],
}

/// The refiner's cues for one detection, from the correspondences its pose
/// was fitted on (`corr`, camera frame, as `pose::backproject` and
/// `thinned` give them), the indices of those that survived the
/// statistical outlier removal (`kept`, as `pose::fit_with_fallback_kept`
/// returns them), that camera-frame pose, the camera, and the detection's
/// score and box in an image of `image` (width, height) pixels.
///
/// Features: 0 score; 1–3 the fitted centre minus the origin; 4–5 the
/// origin minus the camera centre (forward and up; left is 0 by
/// construction); 6 the fitted scale; 7–9 the mean NOCS of the kept pairs;
/// 10–12 that mean rotated by the fit; 13–15 and 16–18 the fitted NOCS x
/// and z axes; 19–30 the 5, 25, 75 and 95 % quantiles of the kept points
/// minus the origin along forward, left and up; 31–34 the box over the
/// image size; 35–36 ln(1 + pairs kept by the outlier removal) and ln(1 +
/// pairs). Vectors are in view-frame coordinates, lengths in metres.
///
/// Errors: fewer than 2 kept pairs, a kept index out of range, or a view
/// ray with no horizontal part (a camera looking straight down on the
/// object).
pub fn centre_cues(
    corr: &Correspondences,
    kept: &[usize],
    cam_pose: &Pose,
    camera: &Camera,
    score: f32,
    bbox: [f32; 4],
    image: (u32, u32),
) -> Result<CentreCues> {
    if let Some(&i) = kept.iter().find(|&&i| i >= corr.len()) {
        return Err(Error::input(
            "kept",
            format!("pair {i} is not among the {} correspondences", corr.len()),
        ));
    }
    if kept.len() < 2 {
        return Err(Error::input(
            "correspondences",
            format!(
                "{} of {} pairs kept; the centre refiner needs 2 kept pairs",
                kept.len(),
                corr.len()
            ),
        ));
    }
    let to_world = &camera.cam_to_world;
    let inv = 1.0 / kept.len() as f64;
    // The kept points in the world, transformed once.
    let points: Vec<Vector3<f64>> = kept
        .iter()
        .map(|&i| (to_world * corr.observed[i]).coords)
        .collect();
    let (mut pbar, mut nbar) = (Vector3::zeros(), Vector3::zeros());
    for (p, &i) in points.iter().zip(kept) {
        pbar += p;
        nbar += corr.nocs[i].coords;
    }
    pbar *= inv;
    nbar *= inv;
    let cam_c = to_world.translation.vector;
    let ray = pbar - cam_c;
    let horiz = Vector3::new(ray.x, ray.y, 0.0);
    if horiz.norm() < 1e-6 {
        return Err(Error::input(
            "camera",
            "the view ray to the detection is vertical; the centre refiner needs a horizontal part",
        ));
    }
    let up = Vector3::z();
    let forward = horiz.normalize();
    let frame = ViewFrame {
        origin: Point3::from(pbar),
        forward,
        left: up.cross(&forward),
        up,
    };
    let world = cam_pose.transformed_by(to_world);
    let mut f = [0f32; CENTRE_FEATURES];
    let mut put = |at: usize, v: &[f64]| {
        for (k, x) in v.iter().enumerate() {
            f[at + k] = *x as f32;
        }
    };
    put(0, &[f64::from(score)]);
    put(1, &frame.coords(&(world.translation - pbar)));
    let r = frame.coords(&ray);
    put(4, &[r[0], r[2]]);
    put(6, &[world.scale]);
    put(7, nbar.as_slice());
    put(10, &frame.coords(&(world.rotation * nbar)));
    put(13, &frame.coords(&(world.rotation * Vector3::x())));
    put(16, &frame.coords(&(world.rotation * Vector3::z())));
    let rel: Vec<[f64; 3]> = points.iter().map(|p| frame.coords(&(p - pbar))).collect();
    let mut along = Vec::with_capacity(kept.len());
    for axis in 0..3 {
        along.clear();
        along.extend(rel.iter().map(|c| c[axis]));
        along.sort_by(f64::total_cmp);
        let q = |x: f64| along[((along.len() - 1) as f64 * x).round() as usize];
        put(19 + 4 * axis, &[q(0.05), q(0.25), q(0.75), q(0.95)]);
    }
    let (w, h) = (f64::from(image.0.max(1)), f64::from(image.1.max(1)));
    put(
        31,
        &[
            f64::from(bbox[0]) / w,
            f64::from(bbox[1]) / h,
            f64::from(bbox[2]) / w,
            f64::from(bbox[3]) / h,
        ],
    );
    put(
        35,
        &[(kept.len() as f64).ln_1p(), (corr.len() as f64).ln_1p()],
    );
    if let Some(k) = f.iter().position(|v| !v.is_finite()) {
        return Err(Error::input(
            "correspondences",
            format!("centre feature {k} is not finite"),
        ));
    }
    Ok(CentreCues { frame, features: f })
}

/// One training example: a true positive's class, cues and the offset of
/// its true centre from the cues' origin (view frame).
#[derive(Clone, Debug, PartialEq)]
pub struct CentreSample {
    /// The detection's (and the object's) class.
    pub class: Class,
    /// [`centre_cues`]' features.
    pub features: [f32; CENTRE_FEATURES],
    /// True centre minus origin, (forward, left, up), metres.
    pub target: [f32; 3],
    /// The fitted centre's error, metres (for reports).
    pub fitted_error: f32,
}

impl CentreSample {
    /// The sample of a detection whose object's true centre is `truth`.
    pub fn new(class: Class, cues: &CentreCues, truth: &Point3<f64>) -> Self {
        let t = cues.frame.coords(&(truth - cues.frame.origin));
        let f = &cues.features;
        let fitted = Vector3::new(f64::from(f[1]), f64::from(f[2]), f64::from(f[3]));
        let fitted_error = (fitted - Vector3::new(t[0], t[1], t[2])).norm() as f32;
        Self {
            class,
            features: cues.features,
            target: t.map(|v| v as f32),
            fitted_error,
        }
    }
}

/// How [`CentreRefiner::fit`] runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CentreFitConfig {
    /// The tree ensembles.
    pub gbdt: GbdtConfig,
    /// A class with fewer samples gets no model (its fitted centres stay).
    pub min_samples: usize,
}

impl Default for CentreFitConfig {
    fn default() -> Self {
        Self {
            gbdt: GbdtConfig::default(),
            min_samples: 100,
        }
    }
}

/// Per class, three tree ensembles (forward, left, up) giving the true
/// centre's offset from the visible points' centroid.
#[derive(Clone, Debug, PartialEq)]
pub struct CentreRefiner {
    models: Vec<Option<[Gbdt; 3]>>,
}

impl CentreRefiner {
    /// Fits a model for every class with at least `cfg.min_samples`
    /// samples (the classes and axes in parallel; the result does not
    /// depend on the thread count).
    pub fn fit(samples: &[CentreSample], cfg: &CentreFitConfig) -> Result<Self> {
        cfg.gbdt
            .validate()
            .map_err(|m| Error::config("centre refiner", m))?;
        let jobs: Vec<(usize, usize)> = (0..Class::ALL.len())
            .flat_map(|c| (0..3).map(move |k| (c, k)))
            .collect();
        let fitted: Vec<Option<Gbdt>> = jobs
            .par_iter()
            .map(|&(c, k)| {
                let rows: Vec<&CentreSample> =
                    samples.iter().filter(|s| s.class.index() == c).collect();
                if rows.len() < cfg.min_samples.max(1) {
                    return None;
                }
                let x: Vec<f32> = rows.iter().flat_map(|s| s.features).collect();
                let y: Vec<f32> = rows.iter().map(|s| s.target[k]).collect();
                Some(Gbdt::fit(&x, CENTRE_FEATURES, &y, &cfg.gbdt))
            })
            .collect();
        let mut it = fitted.into_iter();
        let models = (0..Class::ALL.len())
            .map(|_| match (it.next(), it.next(), it.next()) {
                (Some(Some(a)), Some(Some(b)), Some(Some(c))) => Some([a, b, c]),
                _ => None,
            })
            .collect();
        Ok(Self { models })
    }

    /// Whether `class` has a model.
    pub fn covers(&self, class: Class) -> bool {
        self.models[class.index()].is_some()
    }

    /// The predicted offset of the true centre from the origin (view
    /// frame), if `class` has a model.
    pub fn offset(&self, class: Class, features: &[f32; CENTRE_FEATURES]) -> Option<[f64; 3]> {
        let m = self.models[class.index()].as_ref()?;
        Some([0, 1, 2].map(|k| f64::from(m[k].predict(features))))
    }

    /// The refined world centre, if `class` has a model.
    pub fn centre(&self, class: Class, cues: &CentreCues) -> Option<Point3<f64>> {
        self.offset(class, &cues.features)
            .map(|o| cues.frame.point(o))
    }

    /// Writes the refiner to `path` (safetensors, temporary file and rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let first = self.models.iter().flatten().next();
        let (trees, depth) = first.map_or((0, 1), |m| (m[0].trees(), m[0].depth));
        if self
            .models
            .iter()
            .flatten()
            .flatten()
            .any(|g| g.trees() != trees || g.depth != depth)
        {
            return Err(Error::config(
                "centre refiner",
                "every ensemble must have the same trees and depth to be saved",
            ));
        }
        let (ni, nl, nc) = (
            Gbdt::nodes_per_tree(depth),
            Gbdt::nodes_per_tree(depth) + 1,
            Class::ALL.len(),
        );
        let mut present = vec![0u8; nc];
        let mut base = vec![0f32; nc * 3];
        let mut feats = vec![0u32; nc * 3 * trees * ni];
        let mut thr = vec![0f32; nc * 3 * trees * ni];
        let mut leaves = vec![0f32; nc * 3 * trees * nl];
        for (c, m) in self.models.iter().enumerate() {
            let Some(m) = m else { continue };
            present[c] = 1;
            for (k, g) in m.iter().enumerate() {
                let e = c * 3 + k;
                base[e] = g.base;
                feats[e * trees * ni..(e + 1) * trees * ni].copy_from_slice(&g.features);
                thr[e * trees * ni..(e + 1) * trees * ni].copy_from_slice(&g.thresholds);
                leaves[e * trees * nl..(e + 1) * trees * nl].copy_from_slice(&g.leaves);
            }
        }
        let dev = Device::Cpu;
        let mut map = HashMap::new();
        let meta = [CENTRE_FEATURES as u32, trees as u32, depth as u32];
        map.insert("meta".to_string(), Tensor::new(&meta, &dev)?);
        map.insert("present".to_string(), Tensor::new(present, &dev)?);
        map.insert("base".to_string(), Tensor::from_vec(base, (nc, 3), &dev)?);
        let shape = (nc, 3, trees, ni);
        map.insert(
            "features".to_string(),
            Tensor::from_vec(feats, shape, &dev)?,
        );
        map.insert(
            "thresholds".to_string(),
            Tensor::from_vec(thr, shape, &dev)?,
        );
        let shape = (nc, 3, trees, nl);
        map.insert("leaves".to_string(), Tensor::from_vec(leaves, shape, &dev)?);
        save_tensors(&map, path)
    }

    /// Reads a file written by [`Self::save`]; errors name the file and the
    /// tensor.
    pub fn load(path: &Path) -> Result<Self> {
        let tf = TensorFile::load(path, &Device::Cpu)?;
        let meta = tf.values::<u32>("meta")?;
        let &[nf, trees, depth] = &meta[..] else {
            return Err(tf.bad("tensor `meta` must hold 3 values (features, trees, depth)"));
        };
        if nf as usize != CENTRE_FEATURES {
            return Err(tf.bad(format!(
                "tensor `meta`: {nf} features, this build reads {CENTRE_FEATURES}"
            )));
        }
        let (trees, depth) = (trees as usize, depth as usize);
        if !(1..=8).contains(&depth) {
            return Err(tf.bad(format!("tensor `meta`: depth {depth} is outside 1..=8")));
        }
        let (ni, nc) = (Gbdt::nodes_per_tree(depth), Class::ALL.len());
        let nl = ni + 1;
        tf.shaped("present", &[nc], DType::U8)?;
        tf.shaped("base", &[nc, 3], DType::F32)?;
        tf.shaped("features", &[nc, 3, trees, ni], DType::U32)?;
        tf.shaped("thresholds", &[nc, 3, trees, ni], DType::F32)?;
        tf.shaped("leaves", &[nc, 3, trees, nl], DType::F32)?;
        let present = tf.values::<u8>("present")?;
        let base = tf.values::<f32>("base")?;
        let feats = tf.values::<u32>("features")?;
        let thr = tf.values::<f32>("thresholds")?;
        let leaves = tf.values::<f32>("leaves")?;
        if let Some(v) = feats.iter().find(|&&v| v as usize >= CENTRE_FEATURES) {
            return Err(tf.bad(format!(
                "tensor `features`: index {v} is not below {CENTRE_FEATURES}"
            )));
        }
        if thr.iter().any(|v| v.is_nan()) || leaves.iter().chain(&base).any(|v| !v.is_finite()) {
            return Err(tf.bad("tensors `thresholds`, `leaves` and `base` must be finite numbers"));
        }
        let models = (0..nc)
            .map(|c| {
                (present[c] != 0).then(|| {
                    [0, 1, 2].map(|k| {
                        let e = c * 3 + k;
                        Gbdt {
                            base: base[e],
                            depth,
                            features: feats[e * trees * ni..(e + 1) * trees * ni].to_vec(),
                            thresholds: thr[e * trees * ni..(e + 1) * trees * ni].to_vec(),
                            leaves: leaves[e * trees * nl..(e + 1) * trees * nl].to_vec(),
                        }
                    })
                })
            })
            .collect();
        Ok(Self { models })
    }
}

/// Where [`collect`] takes its samples.
#[derive(Clone, Debug)]
pub struct CollectConfig {
    /// Every `frame_stride`-th frame of each scene.
    pub frame_stride: usize,
    /// At most this many frames in all.
    pub max_frames: Option<usize>,
    /// The pose fit (upright, as `mot track --detections model` runs it).
    pub pose: PoseConfig,
    /// A ground-truth object needs this many visible pixels to be matched.
    pub min_gt_pixels: u64,
}

impl Default for CollectConfig {
    fn default() -> Self {
        Self {
            frame_stride: 5,
            max_frames: None,
            pose: PoseConfig {
                upright: true,
                ..PoseConfig::default()
            },
            min_gt_pixels: 30,
        }
    }
}

/// Runs `det` on the scenes in `dirs`, fits each detection's pose as `mot
/// track --detections model` does, and returns a sample for every true
/// positive: matched, in score order, to the unmatched visible object of
/// its class with the highest box IoU, at least 0.5. `progress` is called
/// after each frame.
pub fn collect(
    det: &Detector,
    dirs: &[PathBuf],
    cfg: &CollectConfig,
    mut progress: impl FnMut(usize),
) -> Result<Vec<CentreSample>> {
    // Every frame first (a fraction of the detector's time), so that a
    // bad one stops the collection before it starts.
    crate::data::check_frames(
        dirs,
        cfg.frame_stride,
        cfg.max_frames,
        crate::data::FrameReads::Annotated,
    )?;
    let mut out = Vec::new();
    let mut frames = 0usize;
    'scenes: for dir in dirs {
        let scene = OpenScene::open(dir)?;
        for t in (0..scene.seq.num_frames).step_by(cfg.frame_stride.max(1)) {
            if cfg.max_frames.is_some_and(|m| frames >= m) {
                break 'scenes;
            }
            frames += 1;
            let a = scene.frame(t)?;
            let camera = scene.seq.camera(t)?;
            let input = FrameInput::from_images(t, &a.images, Some(scene.seq.intrinsics));
            let dets = det.detect_frame(&input)?;
            let objects = &scene.seq.frames[t].objects;
            let mut used = vec![false; objects.len()];
            let image = (a.images.width, a.images.height);
            for d in &dets {
                let best = objects
                    .iter()
                    .enumerate()
                    .filter(|(j, o)| {
                        !used[*j]
                            && o.visible
                            && o.class == d.class
                            && o.visible_pixels >= cfg.min_gt_pixels
                    })
                    .filter_map(|(j, o)| {
                        let b = o.bbox_2d?;
                        let b = b.map(|v| v as f32);
                        let iou = nn_ops::boxes::iou(&d.bbox_2d, &b);
                        (iou >= 0.5).then_some((j, iou))
                    })
                    .max_by(|x, y| x.1.total_cmp(&y.1).then(y.0.cmp(&x.0)));
                let Some((j, _)) = best else { continue };
                used[j] = true;
                let Some(cues) = posed_cues(d, &a.images.depth, camera, &cfg.pose, image) else {
                    continue;
                };
                let truth = Point3::from(objects[j].pose().translation);
                out.push(CentreSample::new(d.class, &cues, &truth));
            }
            progress(frames);
        }
    }
    Ok(out)
}

/// A detection posed as for tracking ([`tracking_pose`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackingPose {
    /// The pose in the world.
    pub world: Pose,
    /// The fit fell back to Umeyama without RANSAC (too few agreeing pairs).
    pub fallback: bool,
    /// The centre refiner moved the centre.
    pub refined: bool,
}

/// The pairs, camera-frame fit and kept pairs of the tracking pose fit.
fn tracking_fit(
    d: &Detection,
    depth: &[f32],
    camera: Camera,
    cfg: &PoseConfig,
) -> Option<(Correspondences, Pose, bool, Vec<usize>)> {
    let inp = PoseInput::from_detection(d, depth, camera).ok()?;
    let corr = pose::backproject(&inp).ok()?.thinned(pose::FIT_PAIRS);
    let (p, fallback, kept) =
        pose::fit_with_fallback_kept(&corr.nocs, &corr.observed, &camera, cfg).ok()?;
    Some((corr, p, fallback, kept))
}

/// How `mot track --detections model` poses a detection, and what `mot
/// eval-detector` scores as tracking's poses: its mask's pairs of
/// predicted NOCS and depth (`pose::backproject`) thinned to
/// `pose::FIT_PAIRS`, fitted by `pose::fit_with_fallback_kept` (RANSAC,
/// or Umeyama on the outlier-filtered pairs where RANSAC finds too few
/// that agree), placed in the world with `camera`, and for an upright fit
/// given `refiner`'s centre where it has one for the class. `image` is the
/// frame's size. `None` where the pose cannot be solved (too few valid
/// depths under the mask, a degenerate point set).
pub fn tracking_pose(
    d: &Detection,
    depth: &[f32],
    camera: Camera,
    cfg: &PoseConfig,
    refiner: Option<&CentreRefiner>,
    image: (u32, u32),
) -> Option<TrackingPose> {
    let (corr, cam_pose, fallback, kept) = tracking_fit(d, depth, camera, cfg)?;
    let mut world = cam_pose.transformed_by(&camera.cam_to_world);
    // The refiner was fitted on upright fits in a Z-up world.
    let refined = refiner
        .filter(|_| cfg.upright)
        .and_then(|r| {
            let cues =
                centre_cues(&corr, &kept, &cam_pose, &camera, d.score, d.bbox_2d, image).ok()?;
            r.centre(d.class, &cues)
        })
        .map(|c| world.translation = c.coords)
        .is_some();
    Some(TrackingPose {
        world,
        fallback,
        refined,
    })
}

/// The pose fit of `mot track --detections model` and the cues of the
/// result, or `None` where the pose cannot be solved.
fn posed_cues(
    d: &Detection,
    depth: &[f32],
    camera: Camera,
    cfg: &PoseConfig,
    image: (u32, u32),
) -> Option<CentreCues> {
    let (corr, p, _, kept) = tracking_fit(d, depth, camera, cfg)?;
    centre_cues(&corr, &kept, &p, &camera, d.score, d.bbox_2d, image).ok()
}

/// Centre errors of a set of samples: the fitted centres' and, with a
/// refiner, the refined ones, overall and per class.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct CentreReport {
    /// Samples.
    pub n: usize,
    /// Median error of the fitted centres, metres.
    pub fitted_median: f64,
    /// Share of fitted centres within 0.4 m (tracking's gate).
    pub fitted_within_04: f64,
    /// Share of fitted centres within 0.2 m.
    pub fitted_within_02: f64,
    /// The same three for the refined centres.
    pub refined_median: f64,
    /// Refined within 0.4 m.
    pub refined_within_04: f64,
    /// Refined within 0.2 m.
    pub refined_within_02: f64,
    /// Per class (`Class::ALL` order): samples, fitted and refined share
    /// within 0.4 m.
    pub per_class: Vec<(String, usize, f64, f64)>,
}

/// Scores `refiner` on `samples` (classes without a model keep their
/// fitted centre).
pub fn report(refiner: &CentreRefiner, samples: &[CentreSample]) -> CentreReport {
    let errs: Vec<(usize, f64, f64)> = samples
        .iter()
        .map(|s| {
            let fitted = f64::from(s.fitted_error);
            let refined = refiner.offset(s.class, &s.features).map_or(fitted, |o| {
                let t = s.target.map(f64::from);
                ((o[0] - t[0]).powi(2) + (o[1] - t[1]).powi(2) + (o[2] - t[2]).powi(2)).sqrt()
            });
            (s.class.index(), fitted, refined)
        })
        .collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let share = |v: &[&(usize, f64, f64)], r: bool, lim: f64| {
        v.iter().filter(|e| if r { e.2 } else { e.1 } < lim).count() as f64 / v.len().max(1) as f64
    };
    let all: Vec<&(usize, f64, f64)> = errs.iter().collect();
    CentreReport {
        n: errs.len(),
        fitted_median: median(errs.iter().map(|e| e.1).collect()),
        fitted_within_04: share(&all, false, 0.4),
        fitted_within_02: share(&all, false, 0.2),
        refined_median: median(errs.iter().map(|e| e.2).collect()),
        refined_within_04: share(&all, true, 0.4),
        refined_within_02: share(&all, true, 0.2),
        per_class: Class::ALL
            .iter()
            .map(|c| {
                let v: Vec<&(usize, f64, f64)> = errs.iter().filter(|e| e.0 == c.index()).collect();
                (
                    c.name().to_string(),
                    v.len(),
                    share(&v, false, 0.4),
                    share(&v, true, 0.4),
                )
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A camera at (0, 0, 1.5) looking along world +Y (OpenGL axes: it
    /// looks down its own −Z), and the front face of a box 3 m in front of it.
    fn scene() -> (Camera, Correspondences) {
        // Camera −Z → world +Y, camera +Y → world +Z.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let camera = Camera {
            intrinsics: motfront::Intrinsics::default(),
            cam_to_world: Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.5), rot),
        };
        // A symmetric grid of NOCS points on the face z = 0.3.
        let mut corr = Correspondences::default();
        for i in 0..400 {
            let n = Point3::new(
                -0.475 + 0.05 * (i % 20) as f64,
                -0.19 + 0.02 * (i / 20) as f64,
                0.3,
            );
            let world = Point3::new(n.x * 2.0, 3.0 - n.z * 2.0, 0.5 + n.y * 2.0);
            corr.pixels.push(i);
            corr.nocs.push(n);
            corr.observed
                .push(camera.cam_to_world.inverse_transform_point(&world));
        }
        (camera, corr)
    }

    #[test]
    fn cues_are_measured_in_the_view_frame() -> Result<()> {
        let (camera, corr) = scene();
        // A fitted pose 0.4 m behind the visible points, scale 2.
        let world_pose = Pose::new(Vector3::new(0.0, 3.0, 0.5), UnitQuaternion::identity(), 2.0);
        let cam_pose = world_pose.transformed_by(&camera.cam_to_world.inverse());
        let kept = pose::outlier::remove_outliers_paired(
            &corr.nocs,
            &corr.observed,
            &pose::OutlierConfig::default(),
        )?;
        let cues = centre_cues(
            &corr,
            &kept,
            &cam_pose,
            &camera,
            0.9,
            [32.0, 24.0, 160.0, 120.0],
            (320, 240),
        )?;
        let fr = &cues.frame;
        // The view frame: forward is world +Y, left world −X, up +Z.
        assert!((fr.forward - Vector3::y()).norm() < 1e-9);
        assert!((fr.left + Vector3::x()).norm() < 1e-9);
        // The origin is the visible points' centroid: the face at y = 2.4.
        assert!((fr.origin.y - 2.4).abs() < 1e-9, "{}", fr.origin);
        let f = &cues.features;
        assert_eq!(f[0], 0.9);
        // The fitted centre is 0.6 m forward of the face.
        assert!((f[1] - 0.6).abs() < 1e-5 && f[2].abs() < 0.05 && f[3].abs() < 0.05);
        // Camera to origin: 2.4 m forward, 1 m down.
        assert!((f[4] - 2.4).abs() < 1e-5 && (f[5] + 1.0).abs() < 0.05);
        assert_eq!(f[6], 2.0);
        // The NOCS mean's z is 0.3; the fit's NOCS z axis (identity
        // rotation) is world up, so it has no forward or left part.
        assert!((f[9] - 0.3).abs() < 1e-5);
        assert!((f[16] - 0.0).abs() < 1e-6 && (f[17] - 0.0).abs() < 1e-6);
        assert!((f[31] - 0.1).abs() < 1e-6 && (f[34] - 0.5).abs() < 1e-6);
        // point() inverts coords().
        let p = Point3::new(0.3, 3.1, 0.7);
        let c = fr.coords(&(p - fr.origin));
        assert!((fr.point(c) - p).norm() < 1e-12);
        // The sample's target is the truth in that frame.
        let s = CentreSample::new(Class::Sofa, &cues, &Point3::new(0.0, 3.0, 0.5));
        assert!((s.target[0] - 0.6).abs() < 1e-5);
        assert!(s.fitted_error < 0.1, "{}", s.fitted_error);
        Ok(())
    }

    #[test]
    fn bad_cues_are_errors() {
        let (camera, corr) = scene();
        let pose = Pose::identity();
        let one = Correspondences {
            pixels: vec![0],
            nocs: corr.nocs[..1].to_vec(),
            observed: corr.observed[..1].to_vec(),
        };
        let e = centre_cues(&one, &[0], &pose, &camera, 1.0, [0.0; 4], (1, 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("kept pairs"), "{e}");
        let e = centre_cues(&corr, &[0, 400], &pose, &camera, 1.0, [0.0; 4], (1, 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("pair 400"), "{e}");
        // Straight down onto the points: no horizontal view direction.
        let down = Camera {
            cam_to_world: Isometry3::translation(0.0, 2.4, 10.0),
            ..camera
        };
        let mut above = corr.clone();
        for p in above.observed.iter_mut() {
            let w = camera.cam_to_world * *p;
            *p = down
                .cam_to_world
                .inverse_transform_point(&Point3::new(0.0, 2.4, w.z));
        }
        let all: Vec<usize> = (0..above.len()).collect();
        let e = centre_cues(&above, &all, &pose, &down, 1.0, [0.0; 4], (1, 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("vertical"), "{e}");
    }

    /// Samples whose forward offset is half the scale feature, and whose
    /// other offsets follow the box.
    fn synthetic(n: usize, seed: u64, class: Class) -> Vec<CentreSample> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let mut features = [0f32; CENTRE_FEATURES];
                for v in features.iter_mut() {
                    *v = rng.random_range(-1.0..1.0);
                }
                features[6] = rng.random_range(0.5..3.0);
                let target = [0.5 * features[6], features[31] * 0.3, 0.0];
                CentreSample {
                    class,
                    features,
                    target,
                    fitted_error: 0.5 * features[6],
                }
            })
            .collect()
    }

    fn small() -> CentreFitConfig {
        CentreFitConfig {
            gbdt: GbdtConfig {
                trees: 60,
                depth: 3,
                learning_rate: 0.2,
                ..GbdtConfig::default()
            },
            min_samples: 100,
        }
    }

    #[test]
    fn fits_held_out_offsets_and_skips_small_classes() -> Result<()> {
        let mut train = synthetic(1500, 1, Class::Sofa);
        train.extend(synthetic(50, 2, Class::Bed));
        let r = CentreRefiner::fit(&train, &small())?;
        assert!(r.covers(Class::Sofa));
        assert!(!r.covers(Class::Bed) && !r.covers(Class::Chair));
        let val = synthetic(300, 3, Class::Sofa);
        let rep = report(&r, &val);
        assert_eq!(rep.n, 300);
        assert!(rep.fitted_within_02 < 0.1, "{rep:?}");
        assert!(rep.refined_within_02 > 0.9, "{rep:?}");
        // A class without a model keeps its fitted centre.
        let bed = synthetic(10, 4, Class::Bed);
        assert_eq!(r.offset(Class::Bed, &bed[0].features), None);
        let rb = report(&r, &bed);
        assert_eq!(rb.fitted_median, rb.refined_median);
        Ok(())
    }

    #[test]
    fn save_load_round_trip_and_bad_files() -> Result<()> {
        let r = CentreRefiner::fit(&synthetic(300, 5, Class::Chair), &small())?;
        let dir = tempfile::tempdir().map_err(|source| Error::Io {
            path: "tempdir".into(),
            source,
        })?;
        let path = dir.path().join(CENTRE_FILE);
        r.save(&path)?;
        let back = CentreRefiner::load(&path)?;
        assert_eq!(back, r);
        // A truncated file and a missing tensor name the file.
        std::fs::write(&path, b"not safetensors").unwrap();
        let e = CentreRefiner::load(&path).unwrap_err().to_string();
        assert!(e.contains(CENTRE_FILE), "{e}");
        let mut map = HashMap::new();
        let meta = [CENTRE_FEATURES as u32, 1, 1];
        map.insert("meta".to_string(), Tensor::new(&meta, &Device::Cpu)?);
        save_tensors(&map, &path)?;
        let e = CentreRefiner::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("no tensor `present`") && e.contains(CENTRE_FILE),
            "{e}"
        );
        let meta = [5u32, 1, 1];
        map.insert("meta".to_string(), Tensor::new(&meta, &Device::Cpu)?);
        save_tensors(&map, &path)?;
        let e = CentreRefiner::load(&path).unwrap_err().to_string();
        assert!(e.contains("5 features"), "{e}");
        Ok(())
    }

    #[test]
    fn the_detector_saves_and_loads_its_refiner() -> Result<()> {
        let dev = Device::Cpu;
        let mut det = Detector::new(crate::Config::tiny(), 0, &dev)?;
        let dir = tempfile::tempdir().map_err(|source| Error::Io {
            path: "tempdir".into(),
            source,
        })?;
        let r = CentreRefiner::fit(&synthetic(200, 6, Class::Table), &small())?;
        det.set_centre_refiner(Some(r.clone()));
        det.save(dir.path())?;
        assert_eq!(Detector::load(dir.path(), &dev)?.centre_refiner(), Some(&r));
        // Saving without one removes the file.
        det.set_centre_refiner(None);
        det.save(dir.path())?;
        assert!(!dir.path().join(CENTRE_FILE).exists());
        assert_eq!(Detector::load(dir.path(), &dev)?.centre_refiner(), None);
        Ok(())
    }
}
