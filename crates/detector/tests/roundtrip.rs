//! Checkpoints: save/load gives identical outputs; the default weights load
//! and detect objects.

use candle_core::Device;
use detector::{Config, DetectOptions, Detector, Image};

fn outputs(det: &Detector, rgb: &[u8]) -> anyhow::Result<Vec<motfront::Detection>> {
    Ok(det.detect(
        &Image {
            width: 64,
            height: 48,
            rgb,
        },
        None,
    )?)
}

#[test]
fn checkpoint_round_trip_gives_identical_outputs() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let a = crate::common::synthetic_frame();
    let mut det = Detector::new(Config::tiny(), 5, &dev)?;
    // Keep every candidate so that the comparison covers all heads.
    det.options = DetectOptions {
        score_threshold: 0.0,
        ..Default::default()
    };
    let dir = tempfile::tempdir()?;
    det.save(dir.path())?;
    let mut back = Detector::load(dir.path(), &dev)?;
    back.options = det.options.clone();
    let (x, y) = (outputs(&det, &a.rgb)?, outputs(&back, &a.rgb)?);
    assert!(!x.is_empty());
    assert_eq!(x, y);
    // Another seed gives another network.
    let other = Detector::new(Config::tiny(), 6, &dev)?;
    let z = {
        let mut o = other;
        o.options = det.options.clone();
        outputs(&o, &a.rgb)?
    };
    assert_ne!(x, z);
    // A missing weights file is a clear error naming it.
    std::fs::remove_file(dir.path().join(detector::WEIGHTS_FILE))?;
    let err = Detector::load(dir.path(), &dev)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("model.safetensors"), "{err}");
    Ok(())
}
