//! Pose error breakdown of a model's true positives: for every detection
//! matched to a ground-truth object (same class, box IoU ≥ 0.5), the
//! translation, rotation and scale errors of the pose pipeline as `mot
//! track --detections model` runs it (RANSAC, then a plain fit when RANSAC
//! finds too few agreeing pairs), free (the paper's 7-DoF) and upright
//! (`PoseConfig::upright`), and two references: the visible centroid as
//! the centre, and the upright rotation with the true scale; with a model
//! that has one, the upright fit with the centre refiner's centre.
//!
//! Per class, it also reports the upright fit with its rotation replaced
//! by the true one (the centre recomputed from the same visible points
//! and NOCS mean), with and without the true scale: how much of the
//! centre error the rotation explains.
//!
//! `cargo run --release -p detector --example pose_diag -- MODEL_DIR DATA_DIR [MAX_FRAMES] [FRAME_STRIDE] [SPLIT]`
//!
//! It reads the dataset's SPLIT (default val), or every scene when that is empty.

use std::path::PathBuf;

use candle_core::Device;
use detector::centre::centre_cues;
use detector::data::OpenScene;
use detector::{Detector, FrameInput};
use motfront::Pose;
use nalgebra::{Point3, Vector3};
use pose::{PoseConfig, PoseInput, SymmetryTable};

#[derive(Default)]
struct Errs {
    t: Vec<f64>,
    r: Vec<f64>,
    s: Vec<f64>,
    /// Signed error along the camera ray (positive: too far).
    ray: Vec<f64>,
    /// Horizontal (world xy) and vertical (z) error.
    xy: Vec<f64>,
    z: Vec<f64>,
}

impl Errs {
    fn push(&mut self, est: &Pose, gt: &Pose, sym: pose::Symmetry, cam: &Point3<f64>) {
        self.t.push((est.translation - gt.translation).norm());
        self.r
            .push(sym.rotation_error(&est.rotation, &gt.rotation).to_degrees());
        self.s.push((est.scale / gt.scale).ln());
        let dir = (gt.translation - cam.coords).normalize();
        self.ray.push((est.translation - gt.translation).dot(&dir));
        let e = est.translation - gt.translation;
        self.xy.push(e.xy().norm());
        self.z.push(e.z.abs());
    }
    fn report(&self, name: &str) {
        let q = |v: &[f64], p: f64| {
            let mut v = v.to_vec();
            v.sort_by(f64::total_cmp);
            v.get(((v.len().max(1) - 1) as f64 * p).round() as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        let share = |f: &dyn Fn(usize) -> bool| {
            (0..self.t.len()).filter(|&i| f(i)).count() as f64 / self.t.len().max(1) as f64
        };
        println!(
            "{name:<22} n {:5}  t med {:.3} p75 {:.3}  <0.4m {:.3}  ray med {:+.3}  rot med {:5.1}  \
             logscale med {:+.3} |med| {:.3}  10deg10cm {:.3}  <0.2m {:.3}  xy med {:.3} z med {:.3}",
            self.t.len(),
            q(&self.t, 0.5),
            q(&self.t, 0.75),
            share(&|i| self.t[i] < 0.4),
            q(&self.ray, 0.5),
            q(&self.r, 0.5),
            q(&self.s, 0.5),
            q(&self.s.iter().map(|x| x.abs()).collect::<Vec<_>>(), 0.5),
            share(&|i| self.t[i] <= 0.1 && self.r[i] <= 10.0),
            share(&|i| self.t[i] < 0.2),
            q(&self.xy, 0.5),
            q(&self.z, 0.5),
        );
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(data)) = (args.get(1), args.get(2)) else {
        anyhow::bail!("usage: pose_diag MODEL_DIR DATA_DIR [MAX_FRAMES] [FRAME_STRIDE] [SPLIT]");
    };
    let max_frames: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(200);
    let stride: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let det = Detector::load(&PathBuf::from(model), &Device::Cpu)?;
    // The val split when the dataset has one, else every scene.
    let root = PathBuf::from(data);
    let split = args.get(5).map(String::as_str).unwrap_or("val");
    let mut dirs = detector::data::split_dirs(&root, split)?;
    if dirs.is_empty() {
        let idx = motfront::io::read_dataset_index(&root)?;
        dirs = idx.scenes.iter().map(|s| root.join(s)).collect();
    }
    let sym = SymmetryTable::default();
    let free_cfg = PoseConfig::default();
    let upright_cfg = PoseConfig {
        upright: true,
        ..PoseConfig::default()
    };
    let (mut pipe, mut upright, mut centroid, mut upright_gt_scale) = (
        Errs::default(),
        Errs::default(),
        Errs::default(),
        Errs::default(),
    );
    let mut refined = Errs::default();
    let mut per_class: Vec<[Errs; 3]> = (0..7).map(|_| Default::default()).collect();
    let mut frames = 0usize;
    'scenes: for dir in &dirs {
        let scene = OpenScene::open(dir)?;
        for f in (0..scene.seq.num_frames).step_by(stride.max(1)) {
            if frames >= max_frames {
                break 'scenes;
            }
            frames += 1;
            let a = scene.frame(f)?;
            let camera = scene.seq.camera(f)?;
            let cam_c = Point3::from(camera.cam_to_world.translation.vector);
            let input = FrameInput::from_images(f, &a.images, Some(scene.seq.intrinsics));
            let dets = det.detect_frame(&input)?;
            for d in &dets {
                let best = scene.seq.frames[f]
                    .objects
                    .iter()
                    .filter(|o| o.visible && o.class == d.class)
                    .filter_map(|o| {
                        let b = o.bbox_2d?;
                        let b = [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32];
                        let iou = nn_ops::boxes::iou(&d.bbox_2d, &b);
                        (iou >= 0.5).then_some((o, iou))
                    })
                    .max_by(|x, y| x.1.total_cmp(&y.1));
                let Some((o, _)) = best else { continue };
                let gt = o.pose();
                let s = sym.get(d.class);
                let Ok(inp) = PoseInput::from_detection(d, &a.images.depth, camera) else {
                    continue;
                };
                let Ok(corr) = pose::backproject(&inp) else {
                    continue;
                };
                let corr = corr.thinned(pose::FIT_PAIRS);
                let (nocs, obs) = (&corr.nocs, &corr.observed);
                // As `mot track --detections model` fits them; `kept`: the
                // pairs the outlier filter keeps (the same for both fits).
                let run = |cfg: &PoseConfig| pose::fit_with_fallback_kept(nocs, obs, &camera, cfg);
                let (Ok((free, _, _)), Ok((upr, _, kept))) = (run(&free_cfg), run(&upright_cfg))
                else {
                    continue;
                };
                let free = free.transformed_by(&camera.cam_to_world);
                let cues = det.centre_refiner().and_then(|_| {
                    let image = (a.images.width, a.images.height);
                    centre_cues(&corr, &kept, &upr, &camera, d.score, d.bbox_2d, image).ok()
                });
                let upr = upr.transformed_by(&camera.cam_to_world);
                if let (Some(r), Some(c)) = (det.centre_refiner(), &cues) {
                    if let Some(p) = r.centre(d.class, c) {
                        let moved = Pose {
                            translation: p.coords,
                            ..upr
                        };
                        refined.push(&moved, &gt, s, &cam_c);
                    }
                }
                pipe.push(&free, &gt, s, &cam_c);
                upright.push(&upr, &gt, s, &cam_c);
                // The centroid of the pairs the outlier filter keeps.
                let wn: Vec<_> = kept.iter().map(|&i| nocs[i].coords).collect();
                let wp: Vec<_> = kept
                    .iter()
                    .map(|&i| (camera.cam_to_world * obs[i]).coords)
                    .collect();
                let mean =
                    |v: &[Vector3<f64>]| v.iter().sum::<Vector3<f64>>() / v.len().max(1) as f64;
                let (nbar, pbar) = (mean(&wn), mean(&wp));
                centroid.push(
                    &Pose {
                        translation: pbar,
                        ..upr
                    },
                    &gt,
                    s,
                    &cam_c,
                );
                // The upright rotation with the true scale: the scale's share.
                let v = Pose {
                    translation: pbar - gt.scale * (upr.rotation * nbar),
                    rotation: upr.rotation,
                    scale: gt.scale,
                };
                upright_gt_scale.push(&v, &gt, s, &cam_c);
                let pc = &mut per_class[d.class.index()];
                pc[0].push(&upr, &gt, s, &cam_c);
                let tr = Pose {
                    translation: pbar - upr.scale * (gt.rotation * nbar),
                    rotation: gt.rotation,
                    scale: upr.scale,
                };
                pc[1].push(&tr, &gt, s, &cam_c);
                let trs = Pose {
                    translation: pbar - gt.scale * (gt.rotation * nbar),
                    rotation: gt.rotation,
                    scale: gt.scale,
                };
                pc[2].push(&trs, &gt, s, &cam_c);
            }
        }
    }
    println!("{frames} frames");
    pipe.report("free 7-DoF (paper)");
    upright.report("upright");
    centroid.report("visible centroid");
    upright_gt_scale.report("upright, true scale");
    if det.centre_refiner().is_some() {
        refined.report("upright, refined centre");
    }
    for (c, pc) in motfront::Class::ALL.iter().zip(&per_class) {
        pc[0].report(&format!("{} upright", c.name()));
        pc[1].report(&format!("{} true rot", c.name()));
        pc[2].report(&format!("{} true rot+scale", c.name()));
    }
    Ok(())
}
