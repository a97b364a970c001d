//! Box utilities and NMS: known values, round trips, NaN safety, gradients
//! and property tests.

use crate::common::{grad_check, max_abs_diff, project, rand_t};
use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use nn_ops::boxes::{
    batched_nms_tensor, box_centers, boxes_from_tensor, clip_boxes, iou, remove_small_boxes,
};
use nn_ops::{batched_nms, box_iou, decode_boxes, encode_boxes, nms};
use proptest::prelude::*;

fn t(v: &[[f64; 4]]) -> Result<Tensor> {
    Ok(Tensor::from_vec(v.concat(), (v.len(), 4), &Device::Cpu)?)
}

#[test]
fn iou_known_values() -> Result<()> {
    assert_eq!(iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 1.0, 3.0, 3.0]), 1.0 / 7.0);
    assert_eq!(iou(&[0.0, 0.0, 2.0, 2.0], &[0.0, 0.0, 2.0, 2.0]), 1.0);
    assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
    assert_eq!(iou(&[0.0, 0.0, 0.0, 0.0], &[0.0, 0.0, 0.0, 0.0]), 0.0);
    assert_eq!(iou(&[f32::NAN, 0.0, 1.0, 1.0], &[0.0, 0.0, 1.0, 1.0]), 0.0);
    let a = [
        [0.0, 0.0, 2.0, 2.0],
        [1.0, 1.0, 3.0, 3.0],
        [5.0, 5.0, 5.0, 5.0],
    ];
    let b = [[1.0, 1.0, 3.0, 3.0], [0.0, 0.0, 4.0, 4.0]];
    let m = box_iou(&t(&a)?, &t(&b)?)?.to_vec2::<f64>()?;
    for (i, ra) in a.iter().enumerate() {
        for (j, rb) in b.iter().enumerate() {
            let f = |r: &[f64; 4]| [r[0] as f32, r[1] as f32, r[2] as f32, r[3] as f32];
            assert!(
                (m[i][j] - f64::from(iou(&f(ra), &f(rb)))).abs() < 1e-6,
                "{i},{j}"
            );
        }
    }
    assert_eq!(m[0][1], 0.25);
    assert_eq!(m[2][0], 0.0);
    let e = box_iou(&Tensor::zeros((2, 3), DType::F32, &Device::Cpu)?, &t(&b)?)
        .unwrap_err()
        .to_string();
    assert!(e.contains("box_iou") && e.contains("[2, 3]"), "{e}");
    Ok(())
}

#[test]
fn encode_decode_round_trip_and_clip() -> Result<()> {
    let refs = [
        [0.0, 0.0, 10.0, 20.0],
        [5.0, 5.0, 6.0, 9.0],
        [-3.0, 2.0, 30.0, 4.0],
    ];
    let tgts = [
        [1.0, 2.0, 12.0, 18.0],
        [4.0, 4.5, 8.0, 12.0],
        [0.0, 0.0, 20.0, 5.0],
    ];
    let w = [10.0, 10.0, 5.0, 5.0];
    let d = encode_boxes(&t(&refs)?, &t(&tgts)?, w)?;
    // dx of the first pair: (6.5 − 5) / 10 · 10.
    assert!((d.to_vec2::<f64>()?[0][0] - 1.5).abs() < 1e-12);
    let back = decode_boxes(&d, &t(&refs)?, w)?;
    assert!(max_abs_diff(&back, &t(&tgts)?)? < 1e-9);
    // Huge dw is clamped, not infinite.
    let wild = t(&[[0.0, 0.0, 1e6, 1e6]])?;
    let dec = decode_boxes(&wild, &t(&[[0.0, 0.0, 1.0, 1.0]])?, [1.0; 4])?.to_vec2::<f64>()?;
    assert!(dec[0].iter().all(|v| v.is_finite()));
    let c = clip_boxes(&t(&[[-5.0, 3.0, 400.0, 250.0]])?, 240.0, 320.0)?.to_vec2::<f64>()?;
    assert_eq!(c[0], vec![0.0, 3.0, 320.0, 240.0]);
    assert_eq!(
        box_centers(&t(&refs)?)?.to_vec2::<f64>()?[0],
        vec![5.0, 10.0]
    );
    assert_eq!(
        remove_small_boxes(&[[0.0, 0.0, 1.0, 5.0], [0.0, 0.0, 2.0, 2.0]], 1.5),
        vec![1]
    );
    Ok(())
}

#[test]
fn box_ops_grad_check() -> Result<()> {
    let dev = Device::Cpu;
    // Well-formed overlapping boxes: x1 < x2, y1 < y2.
    let base = t(&[
        [0.0, 0.0, 4.0, 3.0],
        [1.0, 0.5, 5.0, 6.0],
        [2.0, 1.0, 3.0, 2.5],
    ])?;
    let a = (&base + rand_t(&[3, 4], 1, &dev)?.affine(0.2, 0.0)?)?;
    let b = (&base.flip(&[0])? + rand_t(&[3, 4], 2, &dev)?.affine(0.2, 0.0)?)?;
    grad_check(
        &[a.clone(), b.clone()],
        &|x| project(&box_iou(&x[0], &x[1])?, 3),
        100,
    )?;
    let deltas = rand_t(&[3, 4], 4, &dev)?;
    let w = [10.0, 10.0, 5.0, 5.0];
    grad_check(
        &[deltas, a.clone()],
        &|x| project(&decode_boxes(&x[0], &x[1], w)?, 5),
        100,
    )?;
    grad_check(
        &[a, b],
        &|x| project(&encode_boxes(&x[0], &x[1], w)?, 6),
        100,
    )?;
    Ok(())
}

#[test]
fn nms_known_case() -> Result<()> {
    let boxes = [
        [0.0, 0.0, 10.0, 10.0],
        [1.0, 1.0, 11.0, 11.0], // IoU 0.68 with 0
        [20.0, 20.0, 30.0, 30.0],
        [0.0, 0.0, 10.0, 10.0], // duplicate of 0, same score
    ];
    let scores = [0.9, 0.95, 0.5, 0.9];
    assert_eq!(nms(&boxes, &scores, 0.5)?, vec![1, 2]);
    assert_eq!(nms(&boxes, &scores, 0.7)?, vec![1, 0, 2]);
    // Per class: box 0 is another class than 1, so it survives; 3 still dies.
    assert_eq!(
        batched_nms(&boxes, &scores, &[0, 1, 0, 0], 0.5)?,
        vec![1, 0, 2]
    );
    let e = nms(&boxes, &scores[..3], 0.5).unwrap_err().to_string();
    assert!(
        e.contains("nms") && e.contains("4 boxes but 3 scores"),
        "{e}"
    );
    assert!(batched_nms(&boxes, &scores, &[0], 0.5).is_err());
    let kept = batched_nms_tensor(
        &Tensor::from_vec(boxes.concat(), (4, 4), &Device::Cpu)?,
        &Tensor::new(&scores, &Device::Cpu)?,
        &Tensor::new(&[0u32, 1, 0, 0], &Device::Cpu)?,
        0.5,
    )?;
    assert_eq!(kept.to_vec1::<u32>()?, vec![1, 0, 2]);
    assert_eq!(
        boxes_from_tensor(&Tensor::from_vec(boxes.concat(), (4, 4), &Device::Cpu)?)?,
        boxes.to_vec()
    );
    Ok(())
}

#[test]
fn nms_is_nan_safe() -> Result<()> {
    let boxes = [
        [0.0, 0.0, 10.0, 10.0],
        [0.0, 0.0, 10.0, 10.0],
        [f32::NAN, 0.0, 10.0, 10.0],
        [0.0, 0.0, f32::INFINITY, 10.0],
        [50.0, 50.0, 60.0, 60.0],
    ];
    let scores = [f32::NAN, 0.3, 0.99, 0.98, -f32::NAN];
    assert_eq!(nms(&boxes, &scores, 0.5)?, vec![1]);
    assert_eq!(
        batched_nms(&boxes, &scores, &[0, 0, 0, 1, 2], 0.5)?,
        vec![1]
    );
    Ok(())
}

fn arb_box() -> impl Strategy<Value = [f32; 4]> {
    (0f32..50.0, 0f32..50.0, 0.5f32..30.0, 0.5f32..30.0)
        .prop_map(|(x, y, w, h)| [x, y, x + w, y + h])
}

proptest! {
    #[test]
    fn nms_invariants(
        items in proptest::collection::vec((arb_box(), 0f32..1.0, 0usize..3), 0..40),
        thr in 0.1f32..0.9,
    ) {
        let boxes: Vec<[f32; 4]> = items.iter().map(|i| i.0).collect();
        let scores: Vec<f32> = items.iter().map(|i| i.1).collect();
        let classes: Vec<usize> = items.iter().map(|i| i.2).collect();
        let keep = batched_nms(&boxes, &scores, &classes, thr).unwrap();
        // Sorted by score, no duplicates.
        for w in keep.windows(2) {
            prop_assert!(scores[w[0]] >= scores[w[1]]);
        }
        // Kept boxes of one class do not overlap beyond the threshold.
        for (a, &i) in keep.iter().enumerate() {
            for &j in &keep[a + 1..] {
                prop_assert!(i != j);
                if classes[i] == classes[j] {
                    prop_assert!(iou(&boxes[i], &boxes[j]) <= thr);
                }
            }
        }
        // Every dropped box is suppressed by a kept box of its class scoring at least as high.
        for d in (0..boxes.len()).filter(|d| !keep.contains(d)) {
            prop_assert!(keep.iter().any(|&k| classes[k] == classes[d]
                && scores[k] >= scores[d] && iou(&boxes[k], &boxes[d]) > thr));
        }
        // Single-class NMS on one class equals batched NMS restricted to it.
        let c0: Vec<usize> = (0..boxes.len()).filter(|&i| classes[i] == 0).collect();
        let sub_b: Vec<[f32; 4]> = c0.iter().map(|&i| boxes[i]).collect();
        let sub_s: Vec<f32> = c0.iter().map(|&i| scores[i]).collect();
        let sub: Vec<usize> = nms(&sub_b, &sub_s, thr).unwrap().into_iter().map(|i| c0[i]).collect();
        let from_batched: Vec<usize> = keep.iter().copied().filter(|&i| classes[i] == 0).collect();
        prop_assert_eq!(sub, from_batched);
    }

    #[test]
    fn encode_decode_inverse(r in arb_box(), g in arb_box()) {
        let rt = Tensor::from_vec(r.to_vec(), (1, 4), &Device::Cpu).unwrap();
        let gt = Tensor::from_vec(g.to_vec(), (1, 4), &Device::Cpu).unwrap();
        let w = [10.0, 10.0, 5.0, 5.0];
        let back = decode_boxes(&encode_boxes(&rt, &gt, w).unwrap(), &rt, w).unwrap();
        let back = back.to_vec2::<f32>().unwrap();
        for k in 0..4 {
            prop_assert!((back[0][k] - g[k]).abs() < 1e-3, "{:?} vs {:?}", back, g);
        }
    }
}
