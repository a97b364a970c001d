//! The shipped default weights load without setup and detect the objects
//! of a freshly generated scene (a seed never used for training) at the
//! default threshold ν = 0.35.

use candle_core::Device;
use std::path::PathBuf;

use detector::data::OpenScene;
use detector::eval::{evaluate, EvalConfig};
use detector::prior::{calibrate, fit_extents, per_class_points};
use detector::{Detector, Image, ShapePrior};
use motfront::io::SceneDir;
use motfront::{Class, VoxelGrid};
use motfront_gen::assets::AssetLibrary;
use motfront_gen::config::GenConfig;

/// Share of well-visible objects the shipped weights must find.
const MIN_HIT_SHARE: f64 = 0.5;

/// A freshly generated 3-frame scene (seed 424242, never used for
/// training) in a temporary folder.
fn fresh_scene() -> anyhow::Result<(tempfile::TempDir, PathBuf)> {
    let cfg = GenConfig {
        num_frames: 3,
        ..Default::default()
    };
    let spec = motfront_gen::sample::sample_scene(&cfg, &AssetLibrary::procedural(), 424_242, 0)?;
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path().join("scene");
    let sd = SceneDir::new(&dir);
    let (seq, _) = motfront_gen::dataset::render_and_write(&spec, &cfg.render, &sd, None)?;
    sd.write_sequence(&seq)?;
    Ok((tmp, dir))
}

#[test]
fn default_weights_load_and_run_on_a_fresh_scene() -> anyhow::Result<()> {
    let det = Detector::load_default(&Device::Cpu)?;
    assert_eq!(det.config().preset, "small");
    let (_tmp, dir) = fresh_scene()?;
    let scene = OpenScene::open(&dir)?;
    let (mut hits, mut visible, mut total_dets) = (0usize, 0usize, 0usize);
    for f in 0..scene.seq.num_frames {
        let a = scene.frame(f)?;
        let dets = det.detect(
            &Image {
                width: a.images.width,
                height: a.images.height,
                rgb: &a.images.rgb,
            },
            Some(&a.images.depth),
        )?;
        total_dets += dets.len();
        for d in &dets {
            assert!(d.score >= det.options.score_threshold);
            assert_eq!(d.voxels.as_ref().map(Vec::len), Some(32 * 32 * 32));
            let m = d.mask.as_ref().map(|m| (m.width * m.height) as usize);
            assert_eq!(m, d.nocs.as_ref().map(Vec::len));
        }
        for o in &scene.seq.frames[f].objects {
            let Some(b) = o.bbox_2d else { continue };
            if o.visible_fraction < 0.3 || o.visible_pixels < 200 {
                continue;
            }
            visible += 1;
            let g = [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32];
            hits += usize::from(dets.iter().any(|d| nn_ops_iou(&d.bbox_2d, &g) >= 0.5));
        }
    }
    eprintln!("{hits} of {visible} well-visible objects found, {total_dets} detections");
    assert!(visible > 0, "the fresh scene shows no object");
    // Most well-visible objects are found (2D IoU ≥ 0.5).
    assert!(
        hits as f64 >= MIN_HIT_SHARE * visible as f64,
        "{hits} of {visible} found"
    );
    // Batched inference over the scene's frames gives one result per frame.
    let frames: Vec<_> = (0..scene.seq.num_frames)
        .map(|f| scene.frame(f))
        .collect::<Result<_, _>>()?;
    let inputs: Vec<detector::FrameInput> = frames
        .iter()
        .enumerate()
        .map(|(i, a)| detector::FrameInput::from_images(i, &a.images, None))
        .collect();
    let out = det.detect_batch(&inputs)?;
    assert_eq!(out.len(), frames.len());
    assert!(out.iter().all(|f| f.detections.len() == f.embeddings.len()));
    // Batching changes nothing: a frame's detections in the batch are its
    // own pass's (the first four frames, to keep the test short).
    for (input, fd) in inputs.iter().zip(&out).take(4) {
        let single = det.detect_frame(input)?;
        assert_eq!(single.len(), fd.detections.len(), "frame {}", input.frame);
        for (a, b) in single.iter().zip(&fd.detections) {
            assert_eq!(a.class, b.class);
            assert!(
                (a.score - b.score).abs() < 1e-4,
                "{} vs {}",
                a.score,
                b.score
            );
            for k in 0..4 {
                assert!(
                    (a.bbox_2d[k] - b.bbox_2d[k]).abs() < 1e-2,
                    "{:?} vs {:?}",
                    a.bbox_2d,
                    b.bbox_2d
                );
            }
        }
    }
    Ok(())
}

/// The voxel calibration's grid predicts exactly what the detector gives
/// once those settings are written into it.
#[test]
fn voxel_calibration_predicts_the_configured_detector() -> anyhow::Result<()> {
    let mut det = Detector::load_default(&Device::Cpu)?;
    let (_tmp, dir) = fresh_scene()?;
    let dirs = [dir.clone()];
    // The scene's own shapes plus three made-up ones for every class, so
    // that k = 1 and 2 are true neighbour retrievals, not the class mean.
    let scene = OpenScene::open(&dir)?;
    let made_up: Vec<(Class, VoxelGrid)> = Class::ALL
        .iter()
        .flat_map(|&c| {
            [0usize, 8, 16].map(|half| {
                let mut g = VoxelGrid::default();
                for (i, v) in g.data.iter_mut().enumerate() {
                    *v = u8::from((i / 32) % 32 >= half);
                }
                (c, g)
            })
        })
        .collect();
    let own = scene
        .seq
        .objects
        .iter()
        .filter_map(|o| scene.voxels(o.instance_id).map(|g| (o.class, g.as_ref())));
    det.set_voxel_prior(Some(ShapePrior::from_grids(
        own.chain(made_up.iter().map(|(c, g)| (*c, g))),
    )));
    let cfg = EvalConfig {
        max_frames: 3,
        frame_stride: 1,
        pose: false,
        ..Default::default()
    };
    // An extent regressor fitted on the same frames (a test of the
    // plumbing, not of generalisation).
    let fit = fit_extents(&mut det, &dirs, &cfg, 10.0)?;
    assert!(fit.samples > 0);
    let mut prior = det.voxel_prior().expect("prior").clone();
    prior.set_extent_regressor(Some(fit.regressor));
    det.set_voxel_prior(Some(prior));
    let (shifts, neighbours, alphas, weights) =
        ([0.0, 0.5], [0, 1, 2], [0.0, 0.05], [0.0, 0.5, 1.0]);
    let (grid, tps) = calibrate(
        &mut det,
        &dirs,
        &cfg,
        &shifts,
        &neighbours,
        &alphas,
        &weights,
    )?;
    assert!(tps > 0, "no true positive to calibrate on");
    assert_eq!(
        grid.len(),
        shifts.len() * neighbours.len() * alphas.len() * weights.len()
    );
    // Nesting order: shift, neighbours, extent weight, weight.
    assert_eq!(
        (
            grid[7].shift,
            grid[7].neighbours,
            grid[7].extent_weight,
            grid[7].weight
        ),
        (0.0, 1, 0.0, 0.5)
    );
    // The shared settings first: the shipped per-class ones would
    // override them.
    det.set_voxel_prior_per_class(Vec::new())?;
    for p in [grid[0], grid[7], grid[11], grid[17], grid[29], grid[35]] {
        det.set_voxel_logit_shift(p.shift);
        det.set_voxel_prior_weight(p.weight)?;
        det.set_voxel_prior_neighbours(p.neighbours)?;
        det.set_voxel_prior_extent_weight(p.extent_weight)?;
        let iou = evaluate(&det, &dirs, &cfg)?
            .voxel_iou
            .expect("true positives");
        // The shift is applied to logits in the network and to
        // probabilities in the calibration: a voxel on the 0.5 boundary
        // may round either way.
        let tol = if p.shift == 0.0 { 1e-9 } else { 2e-3 };
        assert!((iou - p.iou).abs() <= tol, "{p:?}: detector gives {iou}");
    }
    // Per-class settings: each class takes its best point at shift 0, and
    // the detector configured with them gives exactly those points' IoU
    // on each class's true positives.
    det.set_voxel_logit_shift(0.0);
    let points = per_class_points(&grid, 0.0, &grid[0]);
    assert_eq!(points.len(), Class::ALL.len());
    let entries: Vec<_> = points.iter().map(|p| p.settings()).collect();
    det.set_voxel_prior_per_class(entries.clone())?;
    let m = evaluate(&det, &dirs, &cfg)?;
    let mut checked = 0;
    for (c, point) in Class::ALL.iter().zip(&points) {
        assert_eq!(point.shift, 0.0);
        assert!(grid.contains(point));
        // The class's best is at least as good as any shared setting.
        if let Some(v) = point.per_class[c.index()] {
            for q in grid.iter().filter(|q| q.shift == 0.0) {
                assert!(v >= q.per_class[c.index()].unwrap_or(f64::MIN));
            }
            let got = m.voxel_iou_per_class[c.index()].expect("true positives of the class");
            assert!((got - v).abs() <= 1e-9, "{c:?}: {got} against {v}");
            checked += 1;
        } else {
            assert!(m.voxel_iou_per_class[c.index()].is_none());
        }
    }
    assert!(checked > 0);
    // Saved and loaded with the model; the --init reset clears them.
    let tmp = tempfile::tempdir()?;
    det.save(tmp.path())?;
    let back = Detector::load(tmp.path(), &Device::Cpu)?;
    assert_eq!(back.config().roi.voxel_prior_per_class, entries);
    let mut reset = back;
    reset.reset_voxel_calibration();
    assert!(reset.config().roi.voxel_prior_per_class.is_empty());
    Ok(())
}

fn nn_ops_iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    detector::rpn::iou(a, b)
}

/// The shipped centre refiner loads and covers every class; on a fresh
/// scene's true positives it moves the fitted centres closer to the truth,
/// and `collect` plus `fit` run end to end (and deterministically) on them.
#[test]
fn centre_refiner_moves_fresh_centres_closer() -> anyhow::Result<()> {
    use detector::centre::{collect, report, CentreFitConfig, CollectConfig};
    let det = Detector::load_default(&Device::Cpu)?;
    let Some(r) = det.centre_refiner() else {
        anyhow::bail!("the shipped model has no centre refiner");
    };
    assert!(Class::ALL.iter().all(|c| r.covers(*c)));
    let (_tmp, dir) = fresh_scene()?;
    let cfg = CollectConfig {
        frame_stride: 1,
        ..CollectConfig::default()
    };
    let samples = collect(&det, &[dir], &cfg, |_| {})?;
    assert!(samples.len() >= 3, "{} true positives", samples.len());
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let fitted: Vec<f64> = samples.iter().map(|s| f64::from(s.fitted_error)).collect();
    let refined: Vec<f64> = samples
        .iter()
        .map(|s| {
            let o = r.offset(s.class, &s.features).unwrap_or_default();
            (0..3)
                .map(|k| (o[k] - f64::from(s.target[k])).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    eprintln!(
        "{} true positives: mean centre error {:.3} m fitted, {:.3} m refined",
        samples.len(),
        mean(&fitted),
        mean(&refined)
    );
    assert!(mean(&refined) < mean(&fitted));
    let rep = report(r, &samples);
    assert_eq!(rep.n, samples.len());
    let fit_cfg = CentreFitConfig {
        min_samples: 1,
        gbdt: detector::GbdtConfig {
            trees: 10,
            min_leaf: 1,
            ..detector::GbdtConfig::default()
        },
    };
    let a = detector::CentreRefiner::fit(&samples, &fit_cfg)?;
    assert!(a.covers(samples[0].class));
    assert_eq!(a, detector::CentreRefiner::fit(&samples, &fit_cfg)?);
    Ok(())
}
