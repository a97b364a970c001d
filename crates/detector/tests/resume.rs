//! Training end to end on motfront's tiny fixture dataset: an interrupted
//! run resumed from its checkpoint ends with exactly the weights of an
//! uninterrupted one; validation metrics come out in range.

use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::Device;
use detector::eval::{evaluate, EvalConfig};
use detector::train::{TrainConfig, Trainer};
use detector::{Config, Detector};

fn weights(dir: &std::path::Path) -> anyhow::Result<Vec<u8>> {
    Ok(std::fs::read(dir.join(detector::WEIGHTS_FILE))?)
}

#[test]
fn resume_continues_exactly_and_eval_runs() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 2, 3)?;
    let tc = TrainConfig {
        epochs: 2,
        warmup_steps: 2,
        checkpoint_every: 0,
        min_gt_pixels: 10,
        ..Default::default()
    };
    let never = AtomicBool::new(false);
    // A trainer on the fixture with these settings, into `out`.
    let trainer = |out: &std::path::Path, resume: bool| {
        Trainer::new(data.path(), Config::tiny(), tc.clone(), out, resume, &dev)
    };

    let full = tempfile::tempdir()?;
    let mut t = trainer(full.path(), false)?;
    assert_eq!(t.steps_per_epoch(), 3);
    let state = t.run(&never, &mut |_| {}, &mut |_| {})?;
    assert!(state.finished && state.global_step == 6 && state.history.len() == 2);
    // A new run into the finished one's folder is refused, and nothing
    // there changes.
    let before = weights(full.path())?;
    let err = trainer(full.path(), false)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("already exists") && err.contains("--resume"),
        "{err}"
    );
    assert_eq!(weights(full.path())?, before);

    // Stop after step 4 (inside the second epoch), then resume.
    let part = tempfile::tempdir()?;
    let stop = AtomicBool::new(false);
    let mut t = trainer(part.path(), false)?;
    let r = t.run(
        &stop,
        &mut |s| {
            if s.global_step == 4 {
                stop.store(true, Ordering::SeqCst);
            }
        },
        &mut |_| {},
    );
    assert!(
        matches!(r, Err(detector::Error::Interrupted { step: 4 })),
        "{r:?}"
    );
    drop(t);
    // Make the step-4 checkpoint look cut short while its files were
    // being moved into place: weights and moments moved, the rest still
    // in the staging folder, and the folder's state file an older one.
    // The resume finishes moving it and goes on from step 4.
    let staging = part.path().join(detector::train::STAGING_DIR);
    std::fs::create_dir_all(&staging)?;
    for name in [
        detector::CONFIG_FILE,
        detector::PRIOR_FILE,
        detector::train::STATE_FILE,
    ] {
        std::fs::copy(part.path().join(name), staging.join(name))?;
    }
    let state_path = part.path().join(detector::train::STATE_FILE);
    let mut old: serde_json::Value = serde_json::from_slice(&std::fs::read(&state_path)?)?;
    old["global_step"] = serde_json::json!(2);
    old["step_in_epoch"] = serde_json::json!(2);
    old["epoch"] = serde_json::json!(0);
    std::fs::write(&state_path, serde_json::to_vec(&old)?)?;
    let mut t = trainer(part.path(), true)?;
    assert!(!staging.exists());
    assert_eq!(
        (t.state.epoch, t.state.step_in_epoch, t.state.global_step),
        (1, 1, 4)
    );
    let state2 = t.run(&never, &mut |_| {}, &mut |_| {})?;
    assert_eq!(state2.global_step, 6);
    assert_eq!(
        weights(full.path())?,
        weights(part.path())?,
        "resumed weights differ"
    );
    assert_eq!(state.history[1].losses, state2.history[1].losses);

    // Moments (and weights) from step 6 beside a state from step 5, as a
    // folder from before the staged checkpoints could be left: resume
    // refuses it, naming the optimizer file.
    let state_path = part.path().join(detector::train::STATE_FILE);
    let mut json: serde_json::Value = serde_json::from_slice(&std::fs::read(&state_path)?)?;
    json["global_step"] = serde_json::json!(5);
    json["finished"] = serde_json::json!(false);
    std::fs::write(&state_path, serde_json::to_vec(&json)?)?;
    let err = trainer(part.path(), true)
        .err()
        .expect("moments from another step than the state");
    let msg = err.to_string();
    assert!(
        msg.contains(detector::train::OPTIM_FILE)
            && msg.contains("from step 6")
            && msg.contains("at step 5")
            && msg.contains("interrupted"),
        "{msg}"
    );

    // Validation on the fixture's test scene: metrics are shares in [0, 1].
    let det = Detector::load(full.path(), &dev)?;
    let test = vec![data.path().join("scene_00001")];
    let m = evaluate(
        &det,
        &test,
        &EvalConfig {
            max_frames: 2,
            frame_stride: 1,
            min_gt_pixels: 10,
            ..Default::default()
        },
    )?;
    assert_eq!(m.frames, 2);
    assert!(m.gt_objects >= 2);
    for v in [
        m.box_ap50,
        m.mask_ap50,
        m.recall50_visible,
        m.recall50_visible_any_class,
    ] {
        assert!((0.0..=1.0).contains(&v));
    }
    Ok(())
}

#[test]
fn init_starts_from_the_given_model() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 2, 2)?;
    // A model whose config differs from the one passed to the trainer.
    let init = tempfile::tempdir()?;
    let mut cfg = Config::tiny();
    cfg.roi.box_hidden = 24;
    let mut base = Detector::new(cfg.clone(), 7, &dev)?;
    // Calibrated as the shipped model is: a prior with its library and an
    // extent regressor, neighbours and an extent weight.
    let mut prior = detector::ShapePrior::from_scenes(
        &detector::data::split_dirs(data.path(), "train")?
            .iter()
            .map(|d| detector::data::OpenScene::open(d))
            .collect::<detector::Result<Vec<_>>>()?,
    );
    let dim = detector::extents::EXTENT_FEATURES + 1;
    prior.set_extent_regressor(detector::extents::ExtentRegressor::from_parts(
        vec![0.0; 7 * dim * 3],
        [true; 7],
    ));
    base.set_voxel_prior(Some(prior));
    base.set_voxel_logit_shift(0.5);
    base.set_voxel_prior_weight(0.7)?;
    base.set_voxel_prior_neighbours(1)?;
    base.set_voxel_prior_extent_weight(0.04)?;
    // And a centre refiner, fitted on the init model's detections.
    let samples: Vec<detector::centre::CentreSample> = (0..4)
        .map(|k| detector::centre::CentreSample {
            class: motfront::Class::Chair,
            features: [k as f32; detector::centre::CENTRE_FEATURES],
            target: [k as f32, 0.0, 0.0],
            fitted_error: 0.0,
        })
        .collect();
    let fit = detector::centre::CentreFitConfig {
        gbdt: detector::GbdtConfig {
            trees: 2,
            ..Default::default()
        },
        min_samples: 1,
    };
    base.set_centre_refiner(Some(detector::CentreRefiner::fit(&samples, &fit)?));
    base.save(init.path())?;
    assert!(init.path().join(detector::CENTRE_FILE).is_file());
    let tc = TrainConfig {
        epochs: 1,
        checkpoint_every: 0,
        min_gt_pixels: 10,
        init: Some(init.path().to_path_buf()),
        ..Default::default()
    };
    let out = tempfile::tempdir()?;
    let t = Trainer::new(data.path(), Config::tiny(), tc, out.path(), false, &dev)?;
    assert_eq!(
        t.detector.config().roi.box_hidden,
        24,
        "the init model's config wins"
    );
    let a = base.varmap().data().lock().expect("lock").clone();
    let b = t.detector.varmap().data().lock().expect("lock").clone();
    assert_eq!(a.len(), b.len());
    for (name, v) in &a {
        let d = (v.as_tensor() - b[name].as_tensor())?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f32>()?;
        assert_eq!(d, 0.0, "{name} differs from the init model");
    }
    // The calibration belonged to the init model's head and prior (the
    // prior is rebuilt from this run's train split, without a
    // regressor): reset, so that training runs and checkpoints.
    let roi = &t.detector.config().roi;
    assert_eq!(
        (
            roi.voxel_logit_shift,
            roi.voxel_prior_weight,
            roi.voxel_prior_neighbours,
            roi.voxel_prior_extent_weight
        ),
        (0.0, 0.0, 0, 0.0)
    );
    let mut t = t;
    let state = t.run(&AtomicBool::new(false), &mut |_| {}, &mut |_| {})?;
    assert!(state.finished);
    let back = Detector::load(out.path(), &dev)?;
    assert_eq!(back.config().roi.voxel_prior_extent_weight, 0.0);
    // The rescorer and the centre refiner belonged to the init model's
    // heads: neither is carried over.
    assert!(back.rescorer().is_none() && back.centre_refiner().is_none());
    assert!(!out.path().join(detector::CENTRE_FILE).exists());
    assert!(back
        .voxel_prior()
        .is_some_and(|p| !p.has_extent_regressor()));
    // A missing init folder is an error naming it.
    let tc = TrainConfig {
        init: Some(data.path().join("nope")),
        ..Default::default()
    };
    let fresh = tempfile::tempdir()?;
    let err = Trainer::new(data.path(), Config::tiny(), tc, fresh.path(), false, &dev)
        .err()
        .expect("missing init model");
    assert!(err.to_string().contains("nope"), "{err}");
    Ok(())
}

#[test]
fn a_diverging_run_stops_without_saving_the_diverged_steps() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 2, 3)?;
    // A learning rate that overflows the weights' activations at once.
    let tc = TrainConfig {
        epochs: 8,
        lr: 1e30,
        warmup_steps: 0,
        checkpoint_every: 0,
        min_gt_pixels: 10,
        ..Default::default()
    };
    let out = tempfile::tempdir()?;
    let mut t = Trainer::new(data.path(), Config::tiny(), tc, out.path(), false, &dev)?;
    let spe = t.steps_per_epoch() as u64;
    let mut last = 0;
    let r = t.run(
        &AtomicBool::new(false),
        &mut |s| last = s.global_step,
        &mut |_| {},
    );
    let Err(detector::Error::Diverged { step, what }) = r else {
        panic!("{:?}", r.map(|s| s.global_step));
    };
    let n = detector::train::MAX_NON_FINITE_STEPS;
    assert!(what.contains(&format!("at {n} steps in a row")), "{what}");
    assert!(step < 8 * spe, "stopped at step {step} of {}", 8 * spe);
    assert_eq!(last, step - 1, "the diverging step reports nothing");
    // The folder keeps the last checkpoint before the error, unfinished.
    // Skipped steps leave the weights and the BatchNorm statistics as they
    // were, so it loads: its tensors are finite (a load checks).
    let saved: serde_json::Value = serde_json::from_slice(&std::fs::read(
        out.path().join(detector::train::STATE_FILE),
    )?)?;
    let at = saved["global_step"].as_u64().expect("global_step");
    assert!(at < step, "{at} vs {step}");
    assert!(!saved["finished"].as_bool().expect("finished"));
    Detector::load(out.path(), &dev)?;
    Ok(())
}

#[test]
fn resume_without_a_checkpoint_is_an_error() -> anyhow::Result<()> {
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 2, 3)?;
    let out = tempfile::tempdir()?;
    let err = Trainer::new(
        data.path(),
        Config::tiny(),
        TrainConfig::default(),
        out.path(),
        true,
        &Device::Cpu,
    )
    .err()
    .expect("nothing to resume");
    let msg = err.to_string();
    assert!(
        msg.contains("no checkpoint to resume")
            && msg.contains(detector::train::STATE_FILE)
            && msg.contains(&format!("{:?}", out.path())),
        "{msg}"
    );
    Ok(())
}

#[test]
fn a_corrupt_frame_stops_the_setup_not_the_run() -> anyhow::Result<()> {
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 3, 4)?;
    // The last train scene's last frame (the last one a run would read).
    let depth = motfront::io::SceneDir::new(data.path().join("scene_00001")).depth(3);
    std::fs::write(&depth, b"not an exr")?;
    let out = tempfile::tempdir()?;
    let err = Trainer::new(
        data.path(),
        Config::tiny(),
        TrainConfig::default(),
        out.path(),
        false,
        &Device::Cpu,
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(err.contains(&depth.display().to_string()), "{err}");
    // Nothing was written.
    assert_eq!(std::fs::read_dir(out.path())?.count(), 0);
    Ok(())
}

#[test]
fn recall_counts_only_objects_visible_enough() -> anyhow::Result<()> {
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 2, 3)?;
    // The fixture's objects are all fully visible: give them fractions
    // from 0.1 to 0.9 in the annotation.
    let scene_dir = data.path().join("scene_00001");
    let path = scene_dir.join("scene.json");
    let mut json: serde_json::Value = serde_json::from_slice(&std::fs::read(&path)?)?;
    let mut fractions = Vec::new();
    let mut i = 0usize;
    for frame in json["frames"].as_array_mut().expect("frames") {
        for o in frame["objects"].as_array_mut().expect("objects") {
            let counted = o["bbox_2d"].is_array()
                && o["visible"].as_bool() == Some(true)
                && o["visible_pixels"].as_u64().is_some_and(|n| n >= 10);
            let v = 0.1 + 0.2 * (i % 5) as f64;
            i += 1;
            o["visible_fraction"] = serde_json::json!(v);
            if counted {
                fractions.push(v);
            }
        }
    }
    std::fs::write(&path, serde_json::to_vec(&json)?)?;
    let det = Detector::new(Config::tiny(), 0, &Device::Cpu)?;
    for t in [0.0, 0.3, 0.6, 0.95] {
        let m = evaluate(
            &det,
            std::slice::from_ref(&scene_dir),
            &EvalConfig {
                max_frames: 3,
                frame_stride: 1,
                min_gt_pixels: 10,
                min_visible_fraction: t,
                pose: false,
                ..Default::default()
            },
        )?;
        let counted: usize = m.recall_confusion.iter().flatten().sum();
        let expected = fractions.iter().filter(|&&v| v >= t).count();
        assert_eq!(counted, expected, "threshold {t}");
        assert_eq!(m.gt_objects, fractions.len());
    }
    assert!(fractions.iter().any(|&v| v < 0.3) && fractions.iter().any(|&v| v >= 0.6));
    Ok(())
}
