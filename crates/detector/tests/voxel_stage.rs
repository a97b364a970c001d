//! The voxel stage on motfront's tiny fixture dataset: only the voxel head
//! changes, its loss falls on the cached RoIs, and an interrupted run
//! resumed from its checkpoint ends with exactly the weights of an
//! uninterrupted one.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{Device, Tensor};
use detector::voxel_stage::{VoxelStage, VoxelStageConfig};
use detector::{Config, Detector, VOXEL_HEAD_PREFIX};

fn tensors(dir: &Path) -> anyhow::Result<HashMap<String, Tensor>> {
    Ok(candle_core::safetensors::load(
        dir.join(detector::WEIGHTS_FILE),
        &Device::Cpu,
    )?)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> anyhow::Result<f32> {
    Ok((a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?)
}

/// Small steps on every frame of the fixture, no checkpoints or validation.
fn fixture_settings(cfg: &mut VoxelStageConfig, epochs: usize) {
    let t = &mut cfg.train;
    t.epochs = epochs;
    t.batch_size = 3;
    t.lr = 1e-2;
    t.warmup_steps = 2;
    t.frame_stride = 1;
    t.min_gt_pixels = 10;
    t.checkpoint_every = 0;
    t.eval.max_frames = 0;
}

#[test]
fn voxel_stage_trains_only_the_head_and_resumes_exactly() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 2, 3)?;
    let init = tempfile::tempdir()?;
    Detector::new(Config::tiny(), 1, &dev)?.save(init.path())?;
    let mut cfg = VoxelStageConfig {
        voxel_reduce: 8,
        voxel_fc: 16,
        voxel_channels: [8, 4],
        ..Default::default()
    };
    fixture_settings(&mut cfg, 12);
    let never = AtomicBool::new(false);

    let full = tempfile::tempdir()?;
    let mut cached = 0;
    let mut s = VoxelStage::new(
        data.path(),
        init.path(),
        cfg.clone(),
        full.path(),
        false,
        &dev,
        &mut |done, total| {
            assert!(done <= total);
            cached = total;
        },
    )?;
    assert_eq!(cached, 3, "one scene of 3 frames in the train split");
    let spe = s.steps_per_epoch();
    assert!(
        s.rois() >= 9 && spe == s.rois().div_ceil(3),
        "{} RoIs",
        s.rois()
    );
    let state = s.run(&never, &mut |_| {}, &mut |_| {})?;
    assert!(state.finished && state.global_step == 12 * spe as u64);
    let first = state.history[0].losses.voxel;
    let last = state.history[11].losses.voxel;
    assert!(last < 0.5 * first, "voxel loss {first} -> {last}");

    // Every weight outside the voxel head is the initial model's; the head
    // has the new widths and a calibration reset to the head alone.
    let (a, b) = (tensors(init.path())?, tensors(full.path())?);
    for (name, t) in &b {
        if name.starts_with(VOXEL_HEAD_PREFIX) {
            continue;
        }
        assert_eq!(max_abs_diff(t, &a[name])?, 0.0, "{name} changed");
    }
    assert!(b.contains_key("voxel_head.fc1.weight"));
    assert!(!a.contains_key("voxel_head.fc1.weight"));
    let det = Detector::load(full.path(), &dev)?;
    assert_eq!(det.config().roi.voxel_fc, 16);
    assert_eq!(det.config().roi.voxel_prior_weight, 0.0);

    // Stop inside the second epoch, then resume.
    let part = tempfile::tempdir()?;
    let stop_at = spe as u64 + 1;
    let stop = AtomicBool::new(false);
    let mut s = VoxelStage::new(
        data.path(),
        init.path(),
        cfg.clone(),
        part.path(),
        false,
        &dev,
        &mut |_, _| {},
    )?;
    let r = s.run(
        &stop,
        &mut |r| {
            if r.global_step == stop_at {
                stop.store(true, Ordering::SeqCst);
            }
        },
        &mut |_| {},
    );
    assert!(
        matches!(r, Err(detector::Error::Interrupted { step }) if step == stop_at),
        "{r:?}"
    );
    drop(s);
    let mut s = VoxelStage::new(
        data.path(),
        init.path(),
        cfg,
        part.path(),
        true,
        &dev,
        &mut |_, _| {},
    )?;
    assert_eq!((s.state.epoch, s.state.step_in_epoch), (1, 1));
    let state2 = s.run(&never, &mut |_| {}, &mut |_| {})?;
    assert_eq!(state2.global_step, state.global_step);
    assert_eq!(
        std::fs::read(full.path().join(detector::WEIGHTS_FILE))?,
        std::fs::read(part.path().join(detector::WEIGHTS_FILE))?,
        "resumed weights differ"
    );
    assert_eq!(state.history, state2.history);
    // A resume on other data (whose RoIs the cache would hold) is refused.
    let other = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(other.path(), 2, 3)?;
    let mut cfg2 = VoxelStageConfig {
        voxel_reduce: 8,
        voxel_fc: 16,
        voxel_channels: [8, 4],
        ..Default::default()
    };
    fixture_settings(&mut cfg2, 12);
    let err = VoxelStage::new(
        other.path(),
        init.path(),
        cfg2,
        part.path(),
        true,
        &dev,
        &mut |_, _| {},
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(err.contains("was started on"), "{err}");
    Ok(())
}

#[test]
fn warm_started_voxel_stage_continues_the_init_models_head() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let data = tempfile::tempdir()?;
    motfront::fixture::write_tiny_dataset(data.path(), 2, 3)?;
    let init = tempfile::tempdir()?;
    let mut tiny = Config::tiny();
    tiny.roi.voxel_logit_shift = 1.0;
    Detector::new(tiny, 2, &dev)?.save(init.path())?;
    // Widths that differ from the init model's are overridden by it.
    let mut cfg = VoxelStageConfig {
        voxel_fc: 16,
        warm_start: true,
        iou_loss_weight: 1.0,
        ..Default::default()
    };
    fixture_settings(&mut cfg, 2);
    let out = tempfile::tempdir()?;
    let mut bad = cfg.clone();
    bad.iou_loss_weight = f64::NAN;
    let err = VoxelStage::new(
        data.path(),
        init.path(),
        bad,
        out.path(),
        false,
        &dev,
        &mut |_, _| {},
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(err.contains("iou_loss_weight"), "{err}");
    let mut s = VoxelStage::new(
        data.path(),
        init.path(),
        cfg,
        out.path(),
        false,
        &dev,
        &mut |_, _| {},
    )?;
    let roi = &Config::tiny().roi;
    assert_eq!(
        (
            s.state.config.voxel_reduce,
            s.state.config.voxel_fc,
            s.state.config.voxel_channels
        ),
        (roi.voxel_reduce, roi.voxel_fc, roi.voxel_channels)
    );
    // Before any step the head is the init model's, BatchNorm statistics
    // included, and the calibration is reset to the head alone.
    s.checkpoint()?;
    let (a, b) = (tensors(init.path())?, tensors(out.path())?);
    assert_eq!(a.len(), b.len());
    for (name, t) in &b {
        assert_eq!(
            max_abs_diff(t, &a[name])?,
            0.0,
            "{name} differs before training"
        );
    }
    let det = Detector::load(out.path(), &dev)?;
    assert_eq!(det.config().roi.voxel_logit_shift, 0.0);

    // Training (with the soft-IoU term) moves the head only, and leaves
    // the init model's files alone.
    let before = std::fs::read(init.path().join(detector::WEIGHTS_FILE))?;
    s.run(&AtomicBool::new(false), &mut |_| {}, &mut |_| {})?;
    assert_eq!(
        before,
        std::fs::read(init.path().join(detector::WEIGHTS_FILE))?
    );
    let b = tensors(out.path())?;
    let mut moved = false;
    for (name, t) in &b {
        let d = max_abs_diff(t, &a[name])?;
        if name.starts_with(VOXEL_HEAD_PREFIX) {
            moved |= d > 0.0;
        } else {
            assert_eq!(d, 0.0, "{name} changed");
        }
    }
    assert!(moved, "the voxel head did not train");
    Ok(())
}
