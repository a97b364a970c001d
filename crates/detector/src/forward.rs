//! The training forward pass (targets, sampling, losses) and the inference
//! forward pass (proposals, scoring, NMS, per-detection heads).

use candle_core::{DType, Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::{Config, NUM_CLASSES};
use crate::data::Targets;
use crate::losses;
use crate::model::{softmax_last, DetectorNet};
use crate::rpn::{self, Box4};
use crate::Result;

const RPN_W: [f64; 4] = [1.0, 1.0, 1.0, 1.0];
const ROI_W: [f64; 4] = [10.0, 10.0, 5.0, 5.0];

/// The value of every loss term (unweighted) and the weighted total.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossValues {
    /// RPN objectness BCE.
    pub rpn_cls: f64,
    /// RPN box Smooth-L1.
    pub rpn_box: f64,
    /// RoI classification cross-entropy.
    pub cls: f64,
    /// RoI box Smooth-L1.
    pub box_reg: f64,
    /// Mask BCE.
    pub mask: f64,
    /// NOCS Smooth-L1 (symmetric minimum for tables).
    pub nocs: f64,
    /// Balanced voxel BCE.
    pub voxel: f64,
    /// Weighted sum.
    pub total: f64,
}

impl LossValues {
    /// Elementwise `self + o·k`.
    pub fn add_scaled(&mut self, o: &LossValues, k: f64) {
        self.rpn_cls += o.rpn_cls * k;
        self.rpn_box += o.rpn_box * k;
        self.cls += o.cls * k;
        self.box_reg += o.box_reg * k;
        self.mask += o.mask * k;
        self.nocs += o.nocs * k;
        self.voxel += o.voxel * k;
        self.total += o.total * k;
    }
}

/// Anchors of every level for the feature maps `feats`, concatenated, and
/// the anchor count of each level.
pub fn anchors_for(cfg: &Config, feats: &[Tensor]) -> Result<(Vec<Box4>, Vec<usize>)> {
    let mut all = Vec::new();
    let mut counts = Vec::new();
    for (l, f) in feats.iter().enumerate() {
        let (_, _, h, w) = f.dims4()?;
        let a = rpn::level_anchors(
            h,
            w,
            2f32.powi(l as i32 + 2),
            cfg.rpn.anchor_sizes[l],
            &cfg.rpn.aspect_ratios,
        );
        counts.push(a.len());
        all.extend(a);
    }
    Ok((all, counts))
}

fn boxes_tensor(b: &[Box4], dev: &Device) -> Result<Tensor> {
    Ok(Tensor::from_vec(b.concat(), (b.len(), 4), dev)?)
}

fn idx_tensor(i: &[usize], dev: &Device) -> Result<Tensor> {
    Ok(Tensor::from_vec(
        i.iter().map(|&v| v as u32).collect::<Vec<_>>(),
        i.len(),
        dev,
    )?)
}

pub(crate) fn rois_tensor(rows: &[(usize, Box4)], dev: &Device) -> Result<Tensor> {
    let v: Vec<f32> = rows
        .iter()
        .flat_map(|(b, x)| [*b as f32, x[0], x[1], x[2], x[3]])
        .collect();
    Ok(Tensor::from_vec(v, (rows.len(), 5), dev)?)
}

/// RPN outputs over all levels: objectness `(N, T)`, deltas `(N, T, 4)`;
/// `eval` runs the inference kernels.
fn rpn_outputs(net: &DetectorNet, feats: &[Tensor], eval: bool) -> Result<(Tensor, Tensor)> {
    let mut objs = Vec::new();
    let mut dels = Vec::new();
    for f in feats {
        let (o, d) = if eval {
            net.rpn.forward_eval(f)?
        } else {
            net.rpn.forward(f)?
        };
        objs.push(o);
        dels.push(d);
    }
    Ok((Tensor::cat(&objs, 1)?, Tensor::cat(&dels, 1)?))
}

/// Proposals of image `i` from detached RPN outputs.
#[allow(clippy::too_many_arguments)]
fn proposals(
    obj: &Tensor,
    del: &Tensor,
    anchors_t: &Tensor,
    counts: &[usize],
    i: usize,
    (w, h): (f32, f32),
    pre: usize,
    post: usize,
    nms: f32,
) -> Result<Vec<(Box4, f32)>> {
    let scores = obj
        .get(i)?
        .detach()
        .to_dtype(DType::F32)?
        .to_vec1::<f32>()?;
    let decoded = nn_ops::decode_boxes(&del.get(i)?.detach(), anchors_t, RPN_W)?;
    let decoded = nn_ops::boxes::boxes_from_tensor(&decoded)?;
    let mut levels = Vec::new();
    let mut start = 0;
    for &c in counts {
        levels.push((
            scores[start..start + c].to_vec(),
            decoded[start..start + c].to_vec(),
        ));
        start += c;
    }
    rpn::select_proposals(&levels, w, h, pre, post, nms)
}

/// Training losses of a batch `(N, C, H, W)` with one [`Targets`] per image.
/// `train_bn` selects batch statistics in the voxel head's BatchNorm3d.
pub fn training_losses<R: Rng>(
    net: &DetectorNet,
    cfg: &Config,
    images: &Tensor,
    targets: &[Targets],
    rng: &mut R,
) -> Result<(Tensor, LossValues)> {
    let dev = images.device().clone();
    let (n, _, h, w) = images.dims4()?;
    let feats = net.backbone.forward(images)?;
    let (anchors, counts) = anchors_for(cfg, &feats)?;
    let anchors_t = boxes_tensor(&anchors, &dev)?;
    let (obj, del) = rpn_outputs(net, &feats, false)?;

    // RPN losses.
    let mut rpn_cls = Vec::new();
    let mut rpn_box = Vec::new();
    let mut roi_rows: Vec<(usize, Box4)> = Vec::new();
    let mut roi_labels: Vec<u32> = Vec::new();
    let mut fg_rows: Vec<usize> = Vec::new(); // rows of roi_rows that are foreground
    let mut fg_gt: Vec<(usize, usize)> = Vec::new(); // (image, gt)
    let mut fg_box_targets: Vec<Tensor> = Vec::new();
    for (i, t) in targets.iter().enumerate() {
        let (labels, matched) = rpn::label_anchors(&anchors, &t.boxes, &cfg.rpn);
        let (pos, neg) = rpn::sample_labels(
            &labels,
            cfg.rpn.batch_per_image,
            cfg.rpn.positive_fraction,
            rng,
        );
        let sampled: Vec<usize> = pos.iter().chain(neg.iter()).copied().collect();
        let lab: Vec<f32> = sampled.iter().map(|&k| f32::from(labels[k] == 1)).collect();
        let logits = obj.get(i)?.index_select(&idx_tensor(&sampled, &dev)?, 0)?;
        rpn_cls.push(losses::bce_with_logits(
            &logits,
            &Tensor::from_vec(lab, sampled.len(), &dev)?,
        )?);
        if !pos.is_empty() {
            let pi = idx_tensor(&pos, &dev)?;
            let gt_b: Vec<Box4> = pos.iter().map(|&k| t.boxes[matched[k]]).collect();
            let tgt = nn_ops::encode_boxes(
                &anchors_t.index_select(&pi, 0)?,
                &boxes_tensor(&gt_b, &dev)?,
                RPN_W,
            )?;
            let pred = del.get(i)?.index_select(&pi, 0)?;
            rpn_box.push(losses::box_loss(&pred, &tgt, 1.0 / 9.0, sampled.len())?);
        }

        // Proposals plus ground truth, matched and sampled.
        let mut cand: Vec<Box4> = proposals(
            &obj,
            &del,
            &anchors_t,
            &counts,
            i,
            (w as f32, h as f32),
            cfg.rpn.pre_nms_train,
            cfg.rpn.post_nms_train,
            cfg.rpn.nms_iou,
        )?
        .into_iter()
        .map(|p| p.0)
        .collect();
        cand.extend(t.boxes.iter().copied());
        let m = rpn::best_match(&cand, &t.boxes);
        let lab: Vec<i8> = m
            .iter()
            .map(|b| matches!(b, Some((_, v)) if *v >= cfg.roi.fg_iou) as i8)
            .collect();
        let (pos, neg) = rpn::sample_labels(
            &lab,
            cfg.roi.batch_per_image,
            cfg.roi.positive_fraction,
            rng,
        );
        for &k in &pos {
            let Some((g, _)) = m[k] else { continue };
            fg_rows.push(roi_rows.len());
            fg_gt.push((i, g));
            roi_rows.push((i, cand[k]));
            roi_labels.push(t.classes[g] as u32 + 1);
        }
        if !pos.is_empty() {
            let pb: Vec<Box4> = pos.iter().map(|&k| cand[k]).collect();
            let gb: Vec<Box4> = pos
                .iter()
                .filter_map(|&k| m[k].map(|(g, _)| t.boxes[g]))
                .collect();
            fg_box_targets.push(nn_ops::encode_boxes(
                &boxes_tensor(&pb, &dev)?,
                &boxes_tensor(&gb, &dev)?,
                ROI_W,
            )?);
        }
        for &k in &neg {
            roi_rows.push((i, cand[k]));
            roi_labels.push(0);
        }
    }
    let mean = |v: &[Tensor]| -> Result<Tensor> {
        if v.is_empty() {
            return Ok(Tensor::zeros((), DType::F32, &dev)?);
        }
        Ok((Tensor::stack(v, 0)?.sum_all()? / n as f64)?)
    };
    let l_rpn_cls = mean(&rpn_cls)?;
    let l_rpn_box = mean(&rpn_box)?;

    // Box head.
    let rois = rois_tensor(&roi_rows, &dev)?;
    let (logits, deltas, _) = net.box_head.forward(&net.pool(&feats, &rois, 7)?)?;
    let l_cls = losses::cross_entropy(
        &logits,
        &Tensor::from_vec(roi_labels.clone(), roi_labels.len(), &dev)?,
    )?;
    let l_box = if fg_rows.is_empty() {
        Tensor::zeros((), DType::F32, &dev)?
    } else {
        let pred = deltas.index_select(&idx_tensor(&fg_rows, &dev)?, 0)?;
        losses::box_loss(
            &pred,
            &Tensor::cat(&fg_box_targets, 0)?,
            1.0,
            roi_rows.len(),
        )?
    };

    // Mask, NOCS and voxel heads on (a cap of) the foreground RoIs.
    let mut per_image = vec![0usize; n];
    let mut sel = Vec::new();
    for (j, &(i, _)) in fg_gt.iter().enumerate() {
        if per_image[i] < cfg.roi.max_mask_rois {
            per_image[i] += 1;
            sel.push(j);
        }
    }
    let zero = Tensor::zeros((), DType::F32, &dev)?;
    let (l_mask, l_nocs, l_vox) = if sel.is_empty() {
        (zero.clone(), zero.clone(), zero)
    } else {
        let mrows: Vec<(usize, Box4)> = sel.iter().map(|&j| roi_rows[fg_rows[j]]).collect();
        let out = net.mask_heads(&feats, &rois_tensor(&mrows, &dev)?, true)?;
        // Targets: RoIAlign the stacked ground-truth maps with each RoI's box.
        let mut offsets = vec![0usize; n + 1];
        for (i, t) in targets.iter().enumerate() {
            offsets[i + 1] = offsets[i] + t.boxes.len();
        }
        let stack = Tensor::cat(
            &targets.iter().map(|t| t.stack.clone()).collect::<Vec<_>>(),
            0,
        )?;
        let voxels = Tensor::cat(
            &targets.iter().map(|t| t.voxels.clone()).collect::<Vec<_>>(),
            0,
        )?;
        let trows: Vec<(usize, Box4)> = sel
            .iter()
            .map(|&j| (offsets[fg_gt[j].0] + fg_gt[j].1, roi_rows[fg_rows[j]].1))
            .collect();
        let rcfg = nn_ops::RoiAlignConfig {
            output_size: (28, 28),
            spatial_scale: 1.0,
            sampling_ratio: 2,
            aligned: true,
        };
        let crop = nn_ops::roi_align(&stack, &rois_tensor(&trows, &dev)?, &rcfg)?;
        let m = crop.narrow(1, 0, 1)?;
        let mask_t = m.ge(0.5)?.to_dtype(DType::F32)?;
        let nocs_t = crop
            .narrow(1, 1, 3)?
            .broadcast_div(&m.clamp(1e-6, f64::INFINITY)?)?
            .clamp(0.0, 1.0)?;
        let sym: Vec<bool> = sel
            .iter()
            .map(|&j| targets[fg_gt[j].0].symmetric[fg_gt[j].1])
            .collect();
        let gidx: Vec<usize> = sel
            .iter()
            .map(|&j| offsets[fg_gt[j].0] + fg_gt[j].1)
            .collect();
        let vox_t = voxels.index_select(&idx_tensor(&gidx, &dev)?, 0)?;
        (
            losses::bce_with_logits(&out.mask_logits, &mask_t)?,
            losses::nocs_loss(&out.nocs, &nocs_t, &mask_t, &sym, cfg.loss.nocs_beta)?,
            losses::voxel_loss(&out.voxel_logits, &vox_t)?,
        )
    };

    let lw = &cfg.loss;
    let total = ((&l_rpn_cls * lw.rpn_cls)?
        + (&l_rpn_box * lw.rpn_box)?
        + (&l_cls * lw.cls)?
        + (&l_box * lw.box_reg)?
        + (&l_mask * lw.mask)?
        + (&l_nocs * lw.nocs)?
        + (&l_vox * lw.voxel)?)?;
    let s = losses::scalar;
    let values = LossValues {
        rpn_cls: s(&l_rpn_cls)?,
        rpn_box: s(&l_rpn_box)?,
        cls: s(&l_cls)?,
        box_reg: s(&l_box)?,
        mask: s(&l_mask)?,
        nocs: s(&l_nocs)?,
        voxel: s(&l_vox)?,
        total: s(&total)?,
    };
    Ok((total, values))
}

/// Inference thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DetectOptions {
    /// Score threshold ν (the paper's 0.35).
    pub score_threshold: f32,
    /// Per-class NMS IoU. Default 0.5.
    pub nms_iou: f32,
    /// After the per-class NMS, a detection overlapping a higher-scoring
    /// one of another class above this IoU is dropped too (one class per
    /// object, e.g. for tracking); 1 (default) keeps Mask R-CNN's per-class
    /// behaviour.
    pub cross_class_nms_iou: f32,
    /// At most this many detections per frame. Default 20.
    pub max_detections: usize,
    /// Mask probability threshold. Default 0.5.
    pub mask_threshold: f32,
    /// Test-time RPN proposals, `(top anchors per FPN level before the
    /// proposal NMS, proposals kept after it)`, in place of the model
    /// config's `rpn.pre_nms_test` / `rpn.post_nms_test`. `None` (default)
    /// uses the config's. Fewer proposals give fewer detections and lower
    /// recall (docs/detector.md).
    pub rpn_proposals: Option<(usize, usize)>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            score_threshold: 0.35,
            nms_iou: 0.5,
            cross_class_nms_iou: 1.0,
            max_detections: 20,
            mask_threshold: 0.5,
            rpn_proposals: None,
        }
    }
}

impl DetectOptions {
    /// The test-time RPN proposals `(per level before the NMS, after it)`
    /// these options give with `rpn`: [`DetectOptions::rpn_proposals`],
    /// else the config's.
    pub fn proposals(&self, rpn: &crate::config::RpnConfig) -> (usize, usize) {
        self.rpn_proposals
            .unwrap_or((rpn.pre_nms_test, rpn.post_nms_test))
    }
}

/// One raw detection: what the heads say, before pasting into the image.
#[derive(Clone, Debug)]
pub struct RawDetection {
    /// Class index 0..7.
    pub class: usize,
    /// Score.
    pub score: f32,
    /// Box in pixels.
    pub bbox: Box4,
    /// Mask probabilities 28×28, row-major.
    pub mask28: Vec<f32>,
    /// NOCS in [0, 1], `(3, 28, 28)`.
    pub nocs28: Vec<f32>,
    /// Voxel probabilities, 32³.
    pub voxels: Vec<f32>,
    /// The box head's RoI embedding (the tracker's appearance feature).
    pub embedding: Vec<f32>,
}

/// What [`infer`] calls on every RoI: `(image, box, probs, embedding)`.
pub type RoiHook<'a> = dyn FnMut(usize, &Box4, &mut [f32], &[f32]) -> Result<()> + 'a;

/// Inference on a batch `(N, C, H, W)`: per image, the detections by
/// descending score.
///
/// `rescore(image, box, probs, embedding)` sees every RoI's decoded,
/// clipped box, its class probabilities ([`NUM_CLASSES`] + 1, background
/// first) and its box-head embedding before the score threshold, and may
/// change the probabilities.
pub fn infer(
    net: &DetectorNet,
    cfg: &Config,
    images: &Tensor,
    opts: &DetectOptions,
    rescore: &mut RoiHook<'_>,
) -> Result<Vec<Vec<RawDetection>>> {
    let dev = images.device().clone();
    let (n, _, h, w) = images.dims4()?;
    let feats = net.backbone.forward_eval(images)?;
    let (anchors, counts) = anchors_for(cfg, &feats)?;
    let anchors_t = boxes_tensor(&anchors, &dev)?;
    let (obj, del) = rpn_outputs(net, &feats, true)?;
    let (pre_nms, post_nms) = opts.proposals(&cfg.rpn);
    let mut rows: Vec<(usize, Box4)> = Vec::new();
    for i in 0..n {
        let p = proposals(
            &obj,
            &del,
            &anchors_t,
            &counts,
            i,
            (w as f32, h as f32),
            pre_nms,
            post_nms,
            cfg.rpn.nms_iou,
        )?;
        rows.extend(p.into_iter().map(|(b, _)| (i, b)));
    }
    let mut out: Vec<Vec<RawDetection>> = (0..n).map(|_| Vec::new()).collect();
    if rows.is_empty() {
        return Ok(out);
    }
    let rois = rois_tensor(&rows, &dev)?;
    let (logits, deltas, emb) = net.box_head.forward(&net.pool_eval(&feats, &rois, 7)?)?;
    let mut probs = softmax_last(&logits)?
        .to_dtype(DType::F32)?
        .to_vec2::<f32>()?;
    let embs = emb.to_dtype(DType::F32)?.to_vec2::<f32>()?;
    let props: Vec<Box4> = rows.iter().map(|r| r.1).collect();
    let boxes = nn_ops::boxes::boxes_from_tensor(&nn_ops::decode_boxes(
        &deltas,
        &boxes_tensor(&props, &dev)?,
        ROI_W,
    )?)?;
    // Candidates per image: (row, class) pairs above the threshold.
    let mut finals: Vec<(usize, usize, f32, Box4)> = Vec::new(); // (row, class, score, box)
    for i in 0..n {
        let mut cb = Vec::new();
        let mut cs = Vec::new();
        let mut cc = Vec::new();
        let mut cr = Vec::new();
        for (r, row) in rows.iter().enumerate() {
            if row.0 != i {
                continue;
            }
            let b = rpn::clip(&boxes[r], w as f32, h as f32);
            if b[2] - b[0] < 1.0 || b[3] - b[1] < 1.0 {
                continue;
            }
            rescore(i, &b, &mut probs[r], &embs[r])?;
            for c in 0..NUM_CLASSES {
                let s = probs[r][c + 1];
                if s > opts.score_threshold {
                    cb.push(b);
                    cs.push(s);
                    cc.push(c);
                    cr.push(r);
                }
            }
        }
        let mut keep = nn_ops::batched_nms(&cb, &cs, &cc, opts.nms_iou)?;
        if opts.cross_class_nms_iou < 1.0 {
            let kb: Vec<Box4> = keep.iter().map(|&k| cb[k]).collect();
            let ks: Vec<f32> = keep.iter().map(|&k| cs[k]).collect();
            keep = nn_ops::nms(&kb, &ks, opts.cross_class_nms_iou)?
                .into_iter()
                .map(|j| keep[j])
                .collect();
        }
        for k in keep.into_iter().take(opts.max_detections) {
            finals.push((cr[k], cc[k], cs[k], cb[k]));
        }
    }
    if finals.is_empty() {
        return Ok(out);
    }
    let frows: Vec<(usize, Box4)> = finals.iter().map(|f| (rows[f.0].0, f.3)).collect();
    let heads = net.mask_heads(&feats, &rois_tensor(&frows, &dev)?, false)?;
    let masks = candle_nn::ops::sigmoid(&heads.mask_logits)?
        .flatten_from(1)?
        .to_vec2::<f32>()?;
    let nocs = heads.nocs.flatten_from(1)?.to_vec2::<f32>()?;
    let shift = f64::from(cfg.roi.voxel_logit_shift);
    let vox = candle_nn::ops::sigmoid(&(&heads.voxel_logits - shift)?)?.to_vec2::<f32>()?;
    for (j, f) in finals.iter().enumerate() {
        out[rows[f.0].0].push(RawDetection {
            class: f.1,
            score: f.2,
            bbox: f.3,
            mask28: masks[j].clone(),
            nocs28: nocs[j].clone(),
            voxels: vox[j].clone(),
            embedding: embs[f.0].clone(),
        });
    }
    Ok(out)
}
