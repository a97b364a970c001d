//! Box utilities and non-maximum suppression.
//!
//! Boxes are `(x1, y1, x2, y2)` in continuous pixel coordinates, with width
//! `x2 − x1` (torchvision's convention, no `+ 1`). The tensor functions take
//! `(N, 4)` tensors and are differentiable where that makes sense (IoU in
//! both inputs, decoding in the deltas); the slice functions serve NMS and
//! target assignment on plain data.

use crate::error::bail_shape;
use candle_core::{DType, Result, Tensor, D};

/// Default clamp on the `dw`, `dh` deltas before `exp`: `ln(1000 / 16)`, as in
/// Detectron, so that a wild prediction cannot overflow.
pub const BBOX_XFORM_CLIP: f64 = 4.135_166_556_742_356;

/// Area of a box; zero for empty or inverted boxes.
pub fn box_area(b: &[f32; 4]) -> f32 {
    (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0)
}

/// Intersection over union of two boxes; 0 when the union is empty or any
/// coordinate is NaN.
pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let union = box_area(a) + box_area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

fn dims_n4(op: &'static str, t: &Tensor) -> Result<usize> {
    match t.dims() {
        [n, 4] => Ok(*n),
        _ => bail_shape!(op, "expects boxes of shape (N, 4), got {:?}", t.shape()),
    }
}

fn coords(t: &Tensor) -> Result<[Tensor; 4]> {
    Ok([
        t.narrow(1, 0, 1)?,
        t.narrow(1, 1, 1)?,
        t.narrow(1, 2, 1)?,
        t.narrow(1, 3, 1)?,
    ])
}

/// Pairwise IoU matrix.
///
/// # Shapes
/// `a`: `(N, 4)`, `b`: `(M, 4)` → `(N, M)`. Differentiable in both; pairs
/// with an empty union give 0.
pub fn box_iou(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    dims_n4("box_iou", a)?;
    dims_n4("box_iou", b)?;
    let [ax1, ay1, ax2, ay2] = coords(a)?;
    let [bx1, by1, bx2, by2] = coords(b)?;
    let (bx1, by1, bx2, by2) = (bx1.t()?, by1.t()?, bx2.t()?, by2.t()?);
    let area = |x1: &Tensor, y1: &Tensor, x2: &Tensor, y2: &Tensor| -> Result<Tensor> {
        (x2 - x1)?.relu()?.mul(&(y2 - y1)?.relu()?)
    };
    let area_a = area(&ax1, &ay1, &ax2, &ay2)?;
    let area_b = area(&bx1, &by1, &bx2, &by2)?;
    let iw = ax2
        .broadcast_minimum(&bx2)?
        .broadcast_sub(&ax1.broadcast_maximum(&bx1)?)?
        .relu()?;
    let ih = ay2
        .broadcast_minimum(&by2)?
        .broadcast_sub(&ay1.broadcast_maximum(&by1)?)?
        .relu()?;
    let inter = (iw * ih)?;
    let union = area_a.broadcast_add(&area_b)?.sub(&inter)?;
    let positive = union.gt(0.0)?;
    let safe_union = positive.where_cond(&union, &union.ones_like()?)?;
    positive.where_cond(&(inter / safe_union)?, &union.zeros_like()?)
}

/// Clips boxes to an image of `height` × `width` pixels.
///
/// # Shapes
/// `(N, 4)` → `(N, 4)`.
pub fn clip_boxes(boxes: &Tensor, height: f64, width: f64) -> Result<Tensor> {
    dims_n4("clip_boxes", boxes)?;
    let [x1, y1, x2, y2] = coords(boxes)?;
    Tensor::cat(
        &[
            x1.clamp(0.0, width)?,
            y1.clamp(0.0, height)?,
            x2.clamp(0.0, width)?,
            y2.clamp(0.0, height)?,
        ],
        1,
    )
}

fn center_size(b: &Tensor) -> Result<[Tensor; 4]> {
    let [x1, y1, x2, y2] = coords(b)?;
    let w = (&x2 - &x1)?;
    let h = (&y2 - &y1)?;
    let cx = (x1 + (&w * 0.5)?)?;
    let cy = (y1 + (&h * 0.5)?)?;
    Ok([cx, cy, w, h])
}

/// Regression targets `(dx, dy, dw, dh)` that take `reference` boxes to
/// `target` boxes, scaled by `weights` (Faster R-CNN uses `[10, 10, 5, 5]`
/// for the RoI heads, `[1, 1, 1, 1]` for the RPN).
///
/// # Shapes
/// `reference`, `target`: `(N, 4)` → `(N, 4)`. Reference boxes need a positive
/// width and height.
pub fn encode_boxes(reference: &Tensor, target: &Tensor, weights: [f64; 4]) -> Result<Tensor> {
    let n = dims_n4("encode_boxes", reference)?;
    if dims_n4("encode_boxes", target)? != n {
        bail_shape!(
            "encode_boxes",
            "reference {:?} and target {:?} differ in length",
            reference.shape(),
            target.shape()
        );
    }
    let [rx, ry, rw, rh] = center_size(reference)?;
    let [tx, ty, tw, th] = center_size(target)?;
    let dx = ((tx - rx)? / &rw)?.affine(weights[0], 0.0)?;
    let dy = ((ty - ry)? / &rh)?.affine(weights[1], 0.0)?;
    let dw = (tw / rw)?.log()?.affine(weights[2], 0.0)?;
    let dh = (th / rh)?.log()?.affine(weights[3], 0.0)?;
    Tensor::cat(&[dx, dy, dw, dh], 1)
}

/// Applies deltas from [`encode_boxes`] to `reference` boxes; `dw`, `dh`
/// are clamped to [`BBOX_XFORM_CLIP`] first. The inverse of
/// [`encode_boxes`] within the clamp.
///
/// # Shapes
/// `deltas`, `reference`: `(N, 4)` → `(N, 4)`. Differentiable in both.
pub fn decode_boxes(deltas: &Tensor, reference: &Tensor, weights: [f64; 4]) -> Result<Tensor> {
    let n = dims_n4("decode_boxes", deltas)?;
    if dims_n4("decode_boxes", reference)? != n {
        bail_shape!(
            "decode_boxes",
            "deltas {:?} and reference {:?} differ in length",
            deltas.shape(),
            reference.shape()
        );
    }
    let [rx, ry, rw, rh] = center_size(reference)?;
    let [dx, dy, dw, dh] = coords(deltas)?;
    let dx = dx.affine(1.0 / weights[0], 0.0)?;
    let dy = dy.affine(1.0 / weights[1], 0.0)?;
    let dw = dw.affine(1.0 / weights[2], 0.0)?.minimum(BBOX_XFORM_CLIP)?;
    let dh = dh.affine(1.0 / weights[3], 0.0)?.minimum(BBOX_XFORM_CLIP)?;
    let cx = (dx.mul(&rw)? + rx)?;
    let cy = (dy.mul(&rh)? + ry)?;
    let half_w = (dw.exp()? * rw)?.affine(0.5, 0.0)?;
    let half_h = (dh.exp()? * rh)?.affine(0.5, 0.0)?;
    Tensor::cat(
        &[
            (&cx - &half_w)?,
            (&cy - &half_h)?,
            (cx + half_w)?,
            (cy + half_h)?,
        ],
        1,
    )
}

/// Reads an `(N, 4)` tensor into boxes.
pub fn boxes_from_tensor(t: &Tensor) -> Result<Vec<[f32; 4]>> {
    dims_n4("boxes_from_tensor", t)?;
    let v = t.to_dtype(DType::F32)?.to_vec2::<f32>()?;
    Ok(v.into_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect())
}

/// Indices of the boxes with both sides at least `min_size`.
pub fn remove_small_boxes(boxes: &[[f32; 4]], min_size: f32) -> Vec<usize> {
    boxes
        .iter()
        .enumerate()
        .filter(|(_, b)| b[2] - b[0] >= min_size && b[3] - b[1] >= min_size)
        .map(|(i, _)| i)
        .collect()
}

/// Indices by descending score (ties by index), without NaN scores or
/// non-finite boxes.
fn sorted_candidates(boxes: &[[f32; 4]], scores: &[f32], subset: &[usize]) -> Vec<usize> {
    let mut idx: Vec<usize> = subset
        .iter()
        .copied()
        .filter(|&i| !scores[i].is_nan() && boxes[i].iter().all(|c| c.is_finite()))
        .collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    idx
}

fn greedy(boxes: &[[f32; 4]], order: &[usize], iou_threshold: f32) -> Vec<usize> {
    let mut keep: Vec<usize> = Vec::new();
    for &i in order {
        if keep
            .iter()
            .all(|&k| iou(&boxes[k], &boxes[i]) <= iou_threshold)
        {
            keep.push(i);
        }
    }
    keep
}

fn check_lengths(op: &'static str, boxes: usize, scores: usize) -> Result<()> {
    if boxes != scores {
        bail_shape!(op, "{boxes} boxes but {scores} scores");
    }
    Ok(())
}

/// Greedy non-maximum suppression: keeps the highest-scoring box, drops
/// every box whose IoU with a kept one exceeds `iou_threshold`, repeats.
///
/// Returns the kept indices by descending score (ties: lower index first).
/// Boxes with a NaN score or a non-finite coordinate are never kept.
pub fn nms(boxes: &[[f32; 4]], scores: &[f32], iou_threshold: f32) -> Result<Vec<usize>> {
    check_lengths("nms", boxes.len(), scores.len())?;
    let all: Vec<usize> = (0..boxes.len()).collect();
    Ok(greedy(
        boxes,
        &sorted_candidates(boxes, scores, &all),
        iou_threshold,
    ))
}

/// Per-class NMS: boxes only suppress boxes of the same class.
///
/// Returns the kept indices of all classes merged by descending score (ties:
/// lower index first). Boxes with a NaN score or a non-finite coordinate are
/// never kept.
pub fn batched_nms(
    boxes: &[[f32; 4]],
    scores: &[f32],
    classes: &[usize],
    iou_threshold: f32,
) -> Result<Vec<usize>> {
    check_lengths("batched_nms", boxes.len(), scores.len())?;
    if classes.len() != boxes.len() {
        bail_shape!(
            "batched_nms",
            "{} boxes but {} classes",
            boxes.len(),
            classes.len()
        );
    }
    let mut by_class: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (i, &c) in classes.iter().enumerate() {
        by_class.entry(c).or_default().push(i);
    }
    let mut keep = Vec::new();
    for subset in by_class.values() {
        keep.extend(greedy(
            boxes,
            &sorted_candidates(boxes, scores, subset),
            iou_threshold,
        ));
    }
    keep.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    Ok(keep)
}

/// [`batched_nms`] on tensors: `boxes (N, 4)`, `scores (N)`, `classes (N)`
/// (any integer or float dtype) → kept indices as a `u32` tensor `(K)` on the
/// boxes' device.
pub fn batched_nms_tensor(
    boxes: &Tensor,
    scores: &Tensor,
    classes: &Tensor,
    iou_threshold: f32,
) -> Result<Tensor> {
    let b = boxes_from_tensor(boxes)?;
    let s = scores.to_dtype(DType::F32)?.to_vec1::<f32>()?;
    let c: Vec<usize> = classes
        .to_dtype(DType::U32)?
        .to_vec1::<u32>()?
        .into_iter()
        .map(|v| v as usize)
        .collect();
    let keep = batched_nms(&b, &s, &c, iou_threshold)?;
    let keep: Vec<u32> = keep.into_iter().map(|i| i as u32).collect();
    let n = keep.len();
    Tensor::from_vec(keep, n, boxes.device())
}

/// The centres `(cx, cy)` of boxes.
///
/// # Shapes
/// `(N, 4)` → `(N, 2)`.
pub fn box_centers(boxes: &Tensor) -> Result<Tensor> {
    dims_n4("box_centers", boxes)?;
    let xy1 = boxes.narrow(D::Minus1, 0, 2)?;
    let xy2 = boxes.narrow(D::Minus1, 2, 2)?;
    (xy1 + xy2)? * 0.5
}
