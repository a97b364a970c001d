//! Shapes of every head.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use detector::model::DetectorNet;
use detector::Config;

#[test]
fn every_head_has_the_documented_shape() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let cfg = Config::tiny();
    let vm = VarMap::new();
    let net = DetectorNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let x = Tensor::randn(0f32, 1.0, (2, 3, 48, 64), &dev)?;
    let feats = net.backbone.forward(&x)?;
    let sizes: Vec<_> = feats.iter().map(|f| f.dims().to_vec()).collect();
    assert_eq!(
        sizes,
        vec![
            vec![2, 16, 12, 16],
            vec![2, 16, 6, 8],
            vec![2, 16, 3, 4],
            vec![2, 16, 2, 2]
        ]
    );
    let (obj, del) = net.rpn.forward(&feats[0])?;
    assert_eq!(obj.dims(), &[2, 12 * 16 * 3]);
    assert_eq!(del.dims(), &[2, 12 * 16 * 3, 4]);
    let rois = Tensor::new(
        &[
            [0f32, 2.0, 3.0, 30.0, 40.0],
            [1.0, 10.0, 10.0, 20.0, 14.0],
            [1.0, 0.0, 0.0, 64.0, 48.0],
        ],
        &dev,
    )?;
    let (logits, deltas, emb) = net.box_head.forward(&net.pool(&feats, &rois, 7)?)?;
    assert_eq!(logits.dims(), &[3, 8]);
    assert_eq!(deltas.dims(), &[3, 4]);
    assert_eq!(emb.dims(), &[3, cfg.roi.box_hidden]);
    let m = net.mask_heads(&feats, &rois, true)?;
    assert_eq!(m.mask_logits.dims(), &[3, 1, 28, 28]);
    assert_eq!(m.nocs.dims(), &[3, 3, 28, 28]);
    assert_eq!(m.voxel_logits.dims(), &[3, 32 * 32 * 32]);
    let nocs = m.nocs.flatten_all()?.to_vec1::<f32>()?;
    assert!(
        nocs.iter().all(|v| (0.0..=1.0).contains(v)),
        "NOCS goes through a sigmoid"
    );
    // Eval mode (running BatchNorm statistics) keeps the shapes.
    assert_eq!(
        net.mask_heads(&feats, &rois, false)?.voxel_logits.dims(),
        &[3, 32768]
    );
    Ok(())
}

#[test]
fn rgbd_input_adds_a_channel() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let mut cfg = Config::tiny();
    cfg.input = detector::InputKind::Rgbd;
    let det = detector::Detector::new(cfg, 1, &dev)?;
    let rgb = vec![100u8; 3 * 64 * 48];
    let depth = vec![2.0f32; 64 * 48];
    let img = detector::Image {
        width: 64,
        height: 48,
        rgb: &rgb,
    };
    det.detect(&img, Some(&depth))?;
    assert!(
        det.detect(&img, None).is_err(),
        "an RGB-D model needs depth"
    );
    Ok(())
}

/// The `paper` preset (R50-FPN, 256 channels, Bottleneck blocks) builds
/// and runs: FPN widths, RPN and every head's shapes on a small input.
#[test]
fn the_paper_preset_builds_and_runs() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let cfg = Config::paper();
    cfg.validate()?;
    let vm = VarMap::new();
    let net = DetectorNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    // ResNet-50's stages: 3, 4, 6, 3 Bottleneck blocks of three convs.
    let names: Vec<String> = vm
        .data()
        .lock()
        .map_err(|_| anyhow::anyhow!("varmap lock"))?
        .keys()
        .cloned()
        .collect();
    for (stage, blocks) in [3usize, 4, 6, 3].into_iter().enumerate() {
        let prefix = format!("backbone.layer{}.", stage + 1);
        let c3 = names
            .iter()
            .filter(|n| n.starts_with(&prefix) && n.ends_with(".c3.conv.weight"))
            .count();
        assert_eq!(c3, blocks, "stage {stage}: {names:?}");
    }
    let x = Tensor::randn(0f32, 1.0, (1, 3, 64, 96), &dev)?;
    let feats = net.backbone.forward(&x)?;
    let sizes: Vec<_> = feats.iter().map(|f| f.dims().to_vec()).collect();
    assert_eq!(
        sizes,
        vec![
            vec![1, 256, 16, 24],
            vec![1, 256, 8, 12],
            vec![1, 256, 4, 6],
            vec![1, 256, 2, 3]
        ]
    );
    let (obj, del) = net.rpn.forward(&feats[0])?;
    assert_eq!(obj.dims(), &[1, 16 * 24 * 3]);
    assert_eq!(del.dims(), &[1, 16 * 24 * 3, 4]);
    let rois = Tensor::new(
        &[[0f32, 2.0, 3.0, 60.0, 40.0], [0.0, 10.0, 10.0, 30.0, 24.0]],
        &dev,
    )?;
    let (logits, deltas, emb) = net.box_head.forward(&net.pool(&feats, &rois, 7)?)?;
    assert_eq!(logits.dims(), &[2, 8]);
    assert_eq!(deltas.dims(), &[2, 4]);
    assert_eq!(emb.dims(), &[2, 1024]);
    let m = net.mask_heads(&feats, &rois, true)?;
    assert_eq!(m.mask_logits.dims(), &[2, 1, 28, 28]);
    assert_eq!(m.nocs.dims(), &[2, 3, 28, 28]);
    assert_eq!(m.voxel_logits.dims(), &[2, 32 * 32 * 32]);
    Ok(())
}
