//! Diagnostic: runs the heads on ground-truth boxes of a few frames and
//! reports class accuracy and mask IoU of the 28×28 maps against the
//! RoIAligned ground-truth masks, also under small shifts of the target
//! (a systematic offset would show as a better shifted IoU).
//!
//! `cargo run --release -p detector --example diag_gt -- MODEL_DIR SCENE_DIR [FRAMES]`

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use detector::data::{targets, OpenScene};
use detector::Detector;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(scene)) = (args.get(1), args.get(2)) else {
        anyhow::bail!("usage: diag_gt MODEL_DIR SCENE_DIR [FRAMES]");
    };
    let nf: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let dev = Device::Cpu;
    let det = Detector::load(&PathBuf::from(model), &dev)?;
    let net = det.net();
    let sc = OpenScene::open(&PathBuf::from(scene))?;
    let (mut correct, mut total) = (0usize, 0usize);
    let shifts: [(i64, i64); 5] = [(0, 0), (3, 0), (-3, 0), (0, 3), (0, -3)];
    let mut iou_sum = [0f64; 5];
    for f in (0..sc.seq.frames.len()).step_by(5).take(nf) {
        let a = sc.frame(f)?;
        let t = targets(&a, 30, &dev)?;
        if t.boxes.is_empty() {
            continue;
        }
        let x = a.input(det.config().input, &dev)?.unsqueeze(0)?;
        let feats = net.backbone.forward(&x)?;
        let rows: Vec<f32> = t
            .boxes
            .iter()
            .flat_map(|b| [0.0, b[0], b[1], b[2], b[3]])
            .collect();
        let rois = Tensor::from_vec(rows, (t.boxes.len(), 5), &dev)?;
        let (logits, _, _) = net.box_head.forward(&net.pool(&feats, &rois, 7)?)?;
        let pred: Vec<u32> = logits.argmax(1)?.to_vec1()?;
        let probs: Vec<Vec<f32>> = candle_nn::ops::softmax(&logits, 1)?.to_vec2()?;
        for ((p, c), pr) in pred.iter().zip(&t.classes).zip(&probs) {
            println!(
                "gt class {} pred {} p(gt) {:.3} p(bg) {:.3}",
                c + 1,
                p,
                pr[c + 1],
                pr[0]
            );
            total += 1;
            correct += usize::from(*p as usize == c + 1);
        }
        let out = net.mask_heads(&feats, &rois, false)?;
        let m: Vec<Vec<f32>> = candle_nn::ops::sigmoid(&out.mask_logits)?
            .flatten_from(1)?
            .to_vec2()?;
        for (si, &(dx, dy)) in shifts.iter().enumerate() {
            let rows: Vec<f32> = t
                .boxes
                .iter()
                .enumerate()
                .flat_map(|(g, b)| {
                    [
                        g as f32,
                        b[0] + dx as f32,
                        b[1] + dy as f32,
                        b[2] + dx as f32,
                        b[3] + dy as f32,
                    ]
                })
                .collect();
            let r = Tensor::from_vec(rows, (t.boxes.len(), 5), &dev)?;
            let cfg = nn_ops::RoiAlignConfig {
                output_size: (28, 28),
                spatial_scale: 1.0,
                sampling_ratio: 2,
                aligned: true,
            };
            let crop = nn_ops::roi_align(&t.stack, &r, &cfg)?
                .narrow(1, 0, 1)?
                .flatten_from(1)?
                .to_dtype(DType::F32)?;
            let g: Vec<Vec<f32>> = crop.to_vec2()?;
            for (pm, gm) in m.iter().zip(&g) {
                let (mut i, mut u) = (0, 0);
                for (p, q) in pm.iter().zip(gm) {
                    let (p, q) = (*p >= 0.5, *q >= 0.5);
                    i += usize::from(p && q);
                    u += usize::from(p || q);
                }
                iou_sum[si] += if u == 0 { 0.0 } else { i as f64 / u as f64 };
            }
        }
    }
    let per: usize = total.max(1);
    println!("class accuracy on GT boxes: {correct}/{total}");
    for (k, s) in shifts.iter().enumerate() {
        println!(
            "mask IoU, target shifted {s:?}: {:.3}",
            iou_sum[k] / per as f64
        );
    }
    Ok(())
}
