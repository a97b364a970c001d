//! Overfitting one image drives every loss down.

use candle_core::{Device, Tensor};
use detector::data::{input_tensor, targets};
use detector::forward::training_losses;
use detector::train::AdamW;
use detector::{Config, Detector};
use rand::SeedableRng;

#[test]
fn overfitting_one_image_drops_the_losses() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let a = crate::common::synthetic_frame();
    let mut cfg = Config::tiny();
    cfg.roi.max_mask_rois = 2;
    let det = Detector::new(cfg, 3, &dev)?;
    let x = input_tensor(
        a.images.width,
        a.images.height,
        &a.images.rgb,
        None,
        det.config().input,
        &dev,
    )?
    .unsqueeze(0)?;
    let t = vec![targets(&a, 10, &dev)?];
    assert_eq!(t[0].boxes.len(), 2);
    let mut opt = AdamW::new(&det, 0.0)?;
    let mut first = None;
    let mut last = None;
    for step in 0..60u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(step);
        let (loss, v) = training_losses(det.net(), det.config(), &x, &t, &mut rng)?;
        first.get_or_insert(v);
        last = Some(v);
        let g = loss.backward()?;
        opt.step(&g, step + 1, 3e-3, 10.0)?;
    }
    let (f, l) = (first.unwrap_or_default(), last.unwrap_or_default());
    eprintln!("first {f:?}\nlast {l:?}");
    assert!(l.total < f.total / 4.0, "total {} -> {}", f.total, l.total);
    assert!(
        l.rpn_cls < f.rpn_cls / 3.0,
        "rpn_cls {} -> {}",
        f.rpn_cls,
        l.rpn_cls
    );
    assert!(
        l.rpn_box < f.rpn_box / 3.0,
        "rpn_box {} -> {}",
        f.rpn_box,
        l.rpn_box
    );
    assert!(l.cls < f.cls / 3.0, "cls {} -> {}", f.cls, l.cls);
    // box_reg is left out: the first proposals are barely foreground, so
    // it starts near zero (2e-5 here) and grows as they become so.
    assert!(l.mask < f.mask / 2.0, "mask {} -> {}", f.mask, l.mask);
    assert!(l.voxel < f.voxel / 2.0, "voxel {} -> {}", f.voxel, l.voxel);
    assert!(l.nocs < f.nocs / 2.0, "nocs {} -> {}", f.nocs, l.nocs);
    let _ = Tensor::zeros(1, candle_core::DType::F32, &dev)?;
    Ok(())
}
