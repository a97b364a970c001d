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

    let full = tempfile::tempdir()?;
    let mut t = Trainer::new(
        data.path(),
        Config::tiny(),
        tc.clone(),
        full.path(),
        false,
        &dev,
    )?;
    assert_eq!(t.steps_per_epoch(), 3);
    let state = t.run(&never, &mut |_| {}, &mut |_| {})?;
    assert!(state.finished && state.global_step == 6 && state.history.len() == 2);

    // Stop after step 4 (inside the second epoch), then resume.
    let part = tempfile::tempdir()?;
    let stop = AtomicBool::new(false);
    let mut t = Trainer::new(
        data.path(),
        Config::tiny(),
        tc.clone(),
        part.path(),
        false,
        &dev,
    )?;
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
    let mut t = Trainer::new(data.path(), Config::tiny(), tc, part.path(), true, &dev)?;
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
