//! Anchors, anchor and proposal matching and sampling, proposal generation.

use rand::seq::SliceRandom;
use rand::Rng;

use crate::config::RpnConfig;

/// A box `[x1, y1, x2, y2]` in pixels.
pub type Box4 = [f32; 4];

/// Anchors of one FPN level of stride `stride` over an `h`×`w` feature map,
/// in `(y, x, aspect)` order, centred on the stride cells.
pub fn level_anchors(h: usize, w: usize, stride: f32, size: f32, ratios: &[f32]) -> Vec<Box4> {
    let mut out = Vec::with_capacity(h * w * ratios.len());
    for y in 0..h {
        for x in 0..w {
            let (cx, cy) = ((x as f32 + 0.5) * stride, (y as f32 + 0.5) * stride);
            for &r in ratios {
                let aw = size / r.sqrt();
                let ah = size * r.sqrt();
                out.push([cx - aw / 2.0, cy - ah / 2.0, cx + aw / 2.0, cy + ah / 2.0]);
            }
        }
    }
    out
}

/// IoU of two boxes (nn-ops' NaN-safe version).
pub fn iou(a: &Box4, b: &Box4) -> f32 {
    nn_ops::boxes::iou(a, b)
}

/// For each box, the best-matching ground truth and its IoU (`None`
/// without ground truth).
pub fn best_match(boxes: &[Box4], gts: &[Box4]) -> Vec<Option<(usize, f32)>> {
    boxes
        .iter()
        .map(|b| {
            gts.iter()
                .enumerate()
                .map(|(g, t)| (g, iou(b, t)))
                .max_by(|x, y| x.1.total_cmp(&y.1).then(y.0.cmp(&x.0)))
        })
        .collect()
}

/// RPN anchor labels: 1 positive, 0 negative, −1 ignored, with the matched
/// ground truth per anchor. Positive: IoU ≥ `fg_iou`, or the (tied) best
/// anchor of some ground truth with IoU > 0; negative: IoU < `bg_iou`.
pub fn label_anchors(anchors: &[Box4], gts: &[Box4], cfg: &RpnConfig) -> (Vec<i8>, Vec<usize>) {
    let m = best_match(anchors, gts);
    let mut labels: Vec<i8> = m
        .iter()
        .map(|b| match b {
            None => 0,
            Some((_, v)) if *v >= cfg.fg_iou => 1,
            Some((_, v)) if *v < cfg.bg_iou => 0,
            _ => -1,
        })
        .collect();
    let matched: Vec<usize> = m.iter().map(|b| b.map_or(0, |x| x.0)).collect();
    let mut matched = matched;
    for (g, gt) in gts.iter().enumerate() {
        let ious: Vec<f32> = anchors.iter().map(|a| iou(a, gt)).collect();
        let best = ious.iter().copied().fold(0.0f32, f32::max);
        if best > 0.0 {
            for (i, v) in ious.iter().enumerate() {
                if *v == best {
                    labels[i] = 1;
                    matched[i] = g;
                }
            }
        }
    }
    (labels, matched)
}

/// Samples up to `batch` labelled indices with at most `fraction` positives;
/// returns `(positives, negatives)`. Labels other than 0 and 1 are skipped.
pub fn sample_labels<R: Rng>(
    labels: &[i8],
    batch: usize,
    fraction: f32,
    rng: &mut R,
) -> (Vec<usize>, Vec<usize>) {
    let mut pos: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == 1).collect();
    let mut neg: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == 0).collect();
    let n_pos = pos.len().min((batch as f32 * fraction) as usize);
    let n_neg = neg.len().min(batch - n_pos);
    pos.shuffle(rng);
    neg.shuffle(rng);
    pos.truncate(n_pos);
    neg.truncate(n_neg);
    pos.sort_unstable();
    neg.sort_unstable();
    (pos, neg)
}

/// Clips a box to a `w`×`h` image.
pub fn clip(b: &Box4, w: f32, h: f32) -> Box4 {
    [
        b[0].clamp(0.0, w),
        b[1].clamp(0.0, h),
        b[2].clamp(0.0, w),
        b[3].clamp(0.0, h),
    ]
}

/// Proposal selection of one image: per level the `pre_nms` best anchors
/// by objectness, decoded and clipped, boxes under 1 px dropped, NMS per
/// level at `nms_iou`, then the `post_nms` best overall.
///
/// `levels[l] = (scores, decoded boxes)` of level `l`.
pub fn select_proposals(
    levels: &[(Vec<f32>, Vec<Box4>)],
    w: f32,
    h: f32,
    pre_nms: usize,
    post_nms: usize,
    nms_iou: f32,
) -> crate::Result<Vec<(Box4, f32)>> {
    let mut boxes = Vec::new();
    let mut scores = Vec::new();
    let mut lvl = Vec::new();
    for (l, (s, b)) in levels.iter().enumerate() {
        let mut idx: Vec<usize> = (0..s.len()).filter(|&i| s[i].is_finite()).collect();
        // By descending score, ties by index: a total order, so selecting
        // the best `pre_nms` first and sorting only those gives the same
        // list as sorting them all.
        let order = |&a: &usize, &c: &usize| s[c].total_cmp(&s[a]).then(a.cmp(&c));
        if pre_nms == 0 {
            idx.clear();
        } else if idx.len() > pre_nms {
            idx.select_nth_unstable_by(pre_nms - 1, order);
            idx.truncate(pre_nms);
        }
        idx.sort_by(order);
        for i in idx {
            let bb = clip(&b[i], w, h);
            if bb[2] - bb[0] >= 1.0 && bb[3] - bb[1] >= 1.0 {
                boxes.push(bb);
                scores.push(s[i]);
                lvl.push(l);
            }
        }
    }
    let keep = nn_ops::batched_nms(&boxes, &scores, &lvl, nms_iou)?;
    Ok(keep
        .into_iter()
        .take(post_nms)
        .map(|i| (boxes[i], scores[i]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn anchors_are_centred_with_ratios() {
        let a = level_anchors(2, 3, 4.0, 8.0, &[1.0, 4.0]);
        assert_eq!(a.len(), 12);
        assert_eq!(a[0], [-2.0, -2.0, 6.0, 6.0]);
        // Ratio 4 (h / w): w = 4, h = 16, same centre.
        assert_eq!(a[1], [0.0, -6.0, 4.0, 10.0]);
        // Last anchor: y = 1, x = 2 → centre (10, 6).
        let l = a[11];
        assert_eq!(((l[0] + l[2]) / 2.0, (l[1] + l[3]) / 2.0), (10.0, 6.0));
    }

    #[test]
    fn labels_follow_thresholds_and_best_anchor_rule() {
        let cfg = crate::Config::small().rpn;
        let anchors = vec![
            [0.0, 0.0, 10.0, 10.0],
            [0.0, 0.0, 10.0, 8.0],
            [50.0, 50.0, 60.0, 60.0],
            [0.0, 0.0, 10.0, 5.5],
        ];
        // GT at (0,0,10,10): anchor 0 IoU 1, anchor 1 IoU 0.8, anchor 3 IoU 0.55 (ignored).
        let gts = vec![[0.0, 0.0, 10.0, 10.0], [100.0, 100.0, 105.0, 120.0]];
        let (l, m) = label_anchors(&anchors, &gts, &cfg);
        assert_eq!(l, vec![1, 1, 0, -1]);
        assert_eq!(m[0], 0);
        // A GT no anchor overlaps gives nothing positive.
        let (l2, _) = label_anchors(&anchors, &[], &cfg);
        assert_eq!(l2, vec![0, 0, 0, 0]);
        // The best anchor of a poorly covered GT is positive.
        let (l3, m3) = label_anchors(&anchors, &[[50.0, 50.0, 70.0, 70.0]], &cfg);
        assert_eq!(l3[2], 1);
        assert_eq!(m3[2], 0);
    }

    #[test]
    fn sampling_respects_budget_and_fraction() {
        let mut labels = vec![0i8; 100];
        for l in labels.iter_mut().take(30) {
            *l = 1;
        }
        labels[99] = -1;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (p, n) = sample_labels(&labels, 40, 0.25, &mut rng);
        assert_eq!((p.len(), n.len()), (10, 30));
        assert!(p.iter().all(|&i| labels[i] == 1) && n.iter().all(|&i| labels[i] == 0));
        let (p, n) = sample_labels(&labels, 200, 0.5, &mut rng);
        assert_eq!((p.len(), n.len()), (30, 69));
    }

    #[test]
    fn proposals_are_clipped_nmsed_and_capped() -> anyhow::Result<()> {
        let level = (
            vec![0.9, 0.8, 0.1, 0.7],
            vec![
                [-5.0, -5.0, 10.0, 10.0],
                [0.0, 0.0, 10.0, 10.5],
                [20.0, 20.0, 30.0, 30.0],
                [40.0, 40.0, 40.5, 50.0],
            ],
        );
        let p = select_proposals(&[level], 32.0, 32.0, 10, 10, 0.7)?;
        // Box 1 overlaps the clipped box 0 (IoU 0.95) and is suppressed; box 3 is too thin.
        assert_eq!(p.len(), 2);
        assert_eq!(p[0].0, [0.0, 0.0, 10.0, 10.0]);
        assert_eq!(p[1].0, [20.0, 20.0, 30.0, 30.0]);
        Ok(())
    }

    /// The partial selection keeps exactly what sorting every score would:
    /// random scores with many ties and a few NaNs, every cut-off around
    /// the list's length.
    #[test]
    fn top_scores_match_a_full_sort() -> anyhow::Result<()> {
        use rand::Rng;
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let n = 300;
        let scores: Vec<f32> = (0..n)
            .map(|i| {
                if i % 37 == 0 {
                    f32::NAN
                } else {
                    (rng.random_range(0..40) as f32) / 40.0
                }
            })
            .collect();
        let boxes: Vec<Box4> = (0..n)
            .map(|i| {
                let (x, y) = ((i % 20) as f32 * 15.0, (i / 20) as f32 * 15.0);
                [x, y, x + 10.0, y + 10.0]
            })
            .collect();
        for pre in [0, 1, 2, 50, 290, 291, 292, 299, 300, 301, 1000] {
            let got = select_proposals(
                &[(scores.clone(), boxes.clone())],
                400.0,
                400.0,
                pre,
                n,
                0.7,
            )?;
            let mut idx: Vec<usize> = (0..n).filter(|&i| scores[i].is_finite()).collect();
            idx.sort_by(|&a, &c| scores[c].total_cmp(&scores[a]).then(a.cmp(&c)));
            idx.truncate(pre);
            let want: Vec<(Box4, f32)> = idx.iter().map(|&i| (boxes[i], scores[i])).collect();
            assert_eq!(got, want, "pre_nms {pre}");
        }
        Ok(())
    }
}
