//! The network: ResNet-like backbone, FPN, RPN head and the four RoI heads.

use candle_core::{Module, Result, Tensor, D};
use candle_nn::{BatchNormConfig, GroupNorm, Linear, VarBuilder};
use nn_ops::{
    BatchNorm3d, Conv2d, ConvConfig, ConvTranspose2d, ConvTranspose3d, FpnLevels, RoiAlignConfig,
};

use crate::config::{BlockKind, Config, NUM_CLASSES};

fn conv(
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    bias: bool,
    vb: VarBuilder,
) -> Result<Conv2d> {
    let cfg = ConvConfig {
        padding: k / 2,
        stride,
        bias,
        ..Default::default()
    };
    Conv2d::new(cin, cout, k, cfg, vb)
}

fn groups(c: usize) -> usize {
    [8, 4, 2, 1].into_iter().find(|g| c % g == 0).unwrap_or(1)
}

const GN_EPS: f64 = 1e-5;

/// GroupNorm (candle-nn's, for training) with its parameters kept for the
/// fused inference op (`nn_ops::group_norm_eval`).
struct Gn {
    inner: GroupNorm,
    weight: Tensor,
    bias: Tensor,
    groups: usize,
}

/// The same parameters and keys (`weight`, `bias`) as `candle_nn::group_norm`.
fn gn(c: usize, vb: VarBuilder) -> Result<Gn> {
    let weight = vb.get_with_hints(c, "weight", candle_nn::Init::Const(1.))?;
    let bias = vb.get_with_hints(c, "bias", candle_nn::Init::Const(0.))?;
    let groups = groups(c);
    Ok(Gn {
        inner: GroupNorm::new(weight.clone(), bias.clone(), c, groups, GN_EPS)?,
        weight,
        bias,
        groups,
    })
}

impl Gn {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.inner.forward(x)
    }

    /// `relu?(gn(x) + residual?)` in one pass, no gradient.
    fn forward_eval(&self, x: &Tensor, residual: Option<&Tensor>, relu: bool) -> Result<Tensor> {
        nn_ops::group_norm_eval(
            x,
            self.groups,
            &self.weight,
            &self.bias,
            GN_EPS,
            residual,
            relu,
        )
    }
}

/// Convolution, GroupNorm, optional ReLU.
struct ConvGn {
    conv: Conv2d,
    norm: Gn,
}

impl ConvGn {
    fn new(cin: usize, cout: usize, k: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv: conv(cin, cout, k, stride, false, vb.pp("conv"))?,
            norm: gn(cout, vb.pp("norm"))?,
        })
    }
    fn forward(&self, x: &Tensor, relu: bool) -> Result<Tensor> {
        let y = self.norm.forward(&self.conv.forward(x)?)?;
        if relu {
            y.relu()
        } else {
            Ok(y)
        }
    }

    /// [`Self::forward`] through the inference kernels, with `residual`
    /// added before the ReLU.
    fn forward_eval(&self, x: &Tensor, residual: Option<&Tensor>, relu: bool) -> Result<Tensor> {
        self.norm
            .forward_eval(&self.conv.forward_image_eval(x)?, residual, relu)
    }
}

struct Block {
    convs: Vec<ConvGn>,
    shortcut: Option<ConvGn>,
}

impl Block {
    fn new(
        kind: BlockKind,
        cin: usize,
        width: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let (convs, cout) = match kind {
            BlockKind::Basic => (
                vec![
                    ConvGn::new(cin, width, 3, stride, vb.pp("c1"))?,
                    ConvGn::new(width, width, 3, 1, vb.pp("c2"))?,
                ],
                width,
            ),
            BlockKind::Bottleneck => (
                vec![
                    ConvGn::new(cin, width, 1, 1, vb.pp("c1"))?,
                    ConvGn::new(width, width, 3, stride, vb.pp("c2"))?,
                    ConvGn::new(width, width * 4, 1, 1, vb.pp("c3"))?,
                ],
                width * 4,
            ),
        };
        let shortcut = if stride != 1 || cin != cout {
            Some(ConvGn::new(cin, cout, 1, stride, vb.pp("down"))?)
        } else {
            None
        };
        Ok(Self { convs, shortcut })
    }
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut y = x.clone();
        let last = self.convs.len() - 1;
        for (i, c) in self.convs.iter().enumerate() {
            y = c.forward(&y, i != last)?;
        }
        let s = match &self.shortcut {
            Some(d) => d.forward(x, false)?,
            None => x.clone(),
        };
        (y + s)?.relu()
    }

    /// [`Self::forward`] through the inference kernels: the last
    /// GroupNorm, the shortcut's addition and the ReLU in one pass.
    fn forward_eval(&self, x: &Tensor) -> Result<Tensor> {
        let s = match &self.shortcut {
            Some(d) => d.forward_eval(x, None, false)?,
            None => x.clone(),
        };
        let Some((last, inner)) = self.convs.split_last() else {
            candle_core::bail!("internal: a residual block without convolutions");
        };
        let mut y = x.clone();
        for c in inner {
            y = c.forward_eval(&y, None, true)?;
        }
        last.forward_eval(&y, Some(&s), true)
    }
}

/// Backbone plus FPN. `(N, C_in, H, W)` → P2..P5, each `(N, F, ⌈H/2^l⌉, ⌈W/2^l⌉)`.
pub struct Backbone {
    stem: [ConvGn; 2],
    stages: Vec<Vec<Block>>,
    lateral: Vec<Conv2d>,
    output: Vec<Conv2d>,
}

impl Backbone {
    /// Builds the backbone and FPN under `vb` (`backbone.*`, `fpn.*`).
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let b = &cfg.backbone;
        let vbb = vb.pp("backbone");
        let stem = [
            ConvGn::new(cfg.input.channels(), b.stem, 3, 2, vbb.pp("stem0"))?,
            ConvGn::new(b.stem, b.stem, 3, 2, vbb.pp("stem1"))?,
        ];
        let mut cin = b.stem;
        let mut stages = Vec::new();
        for s in 0..4 {
            let mut blocks = Vec::new();
            for k in 0..b.blocks[s] {
                let stride = if s > 0 && k == 0 { 2 } else { 1 };
                blocks.push(Block::new(
                    b.block,
                    cin,
                    b.widths[s],
                    stride,
                    vbb.pp(format!("layer{}.{k}", s + 1)),
                )?);
                cin = b.out_channels(s);
            }
            stages.push(blocks);
        }
        let f = cfg.fpn_channels;
        let vbf = vb.pp("fpn");
        let mut lateral = Vec::new();
        let mut output = Vec::new();
        for s in 0..4 {
            lateral.push(conv(
                b.out_channels(s),
                f,
                1,
                1,
                true,
                vbf.pp(format!("lateral{}", s + 2)),
            )?);
            output.push(conv(f, f, 3, 1, true, vbf.pp(format!("output{}", s + 2)))?);
        }
        Ok(Self {
            stem,
            stages,
            lateral,
            output,
        })
    }

    /// The FPN levels P2..P5 of a batch.
    pub fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        self.run(x, false)
    }

    /// The same map as [`Self::forward`] through inference-only kernels
    /// (`nn_ops::conv2d_image_eval`: each image's convolutions split into
    /// bands of rows over the threads, no image-sized column buffers;
    /// `nn_ops::group_norm_eval`: GroupNorm, residual and ReLU in one
    /// pass). Equal to float rounding, no gradient.
    pub fn forward_eval(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        self.run(x, true)
    }

    fn run(&self, x: &Tensor, eval: bool) -> Result<Vec<Tensor>> {
        let conv = |c: &Conv2d, x: &Tensor| {
            if eval {
                c.forward_image_eval(x)
            } else {
                c.forward(x)
            }
        };
        let mut y = if eval {
            let y = self.stem[0].forward_eval(x, None, true)?;
            self.stem[1].forward_eval(&y, None, true)?
        } else {
            self.stem[1].forward(&self.stem[0].forward(x, true)?, true)?
        };
        let mut cs = Vec::with_capacity(4);
        for stage in &self.stages {
            for b in stage {
                y = if eval {
                    b.forward_eval(&y)?
                } else {
                    b.forward(&y)?
                };
            }
            cs.push(y.clone());
        }
        let mut ps: Vec<Tensor> = vec![Tensor::zeros(1, x.dtype(), x.device())?; 4];
        let mut top = conv(&self.lateral[3], &cs[3])?;
        ps[3] = conv(&self.output[3], &top)?;
        for l in (0..3).rev() {
            let lat = conv(&self.lateral[l], &cs[l])?;
            let (_, _, h, w) = lat.dims4()?;
            // 2× nearest upsampling (integer factor, so it has a backward),
            // cropped to the finer level (⌈h/2⌉·2 ≥ h).
            let (_, _, th, tw) = top.dims4()?;
            let up = top
                .upsample_nearest2d(2 * th, 2 * tw)?
                .narrow(2, 0, h)?
                .narrow(3, 0, w)?;
            top = (lat + up)?;
            ps[l] = conv(&self.output[l], &top)?;
        }
        Ok(ps)
    }
}

/// RPN head, shared over levels: per level `(N, F, H, W)` → objectness
/// logits `(N, H·W·A)` and deltas `(N, H·W·A, 4)`, anchors in `(y, x, a)` order.
pub struct RpnHead {
    conv: Conv2d,
    objectness: Conv2d,
    deltas: Conv2d,
    anchors_per_loc: usize,
}

impl RpnHead {
    /// Builds the head under `vb` (`rpn.*`).
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let f = cfg.fpn_channels;
        let a = cfg.rpn.aspect_ratios.len();
        Ok(Self {
            conv: conv(f, f, 3, 1, true, vb.pp("conv"))?,
            objectness: conv(f, a, 1, 1, true, vb.pp("objectness"))?,
            deltas: conv(f, 4 * a, 1, 1, true, vb.pp("deltas"))?,
            anchors_per_loc: a,
        })
    }

    /// Objectness logits and deltas of one level.
    pub fn forward(&self, p: &Tensor) -> Result<(Tensor, Tensor)> {
        self.run(p, false)
    }

    /// [`Self::forward`] through `nn_ops::conv2d_image_eval`, no gradient.
    pub fn forward_eval(&self, p: &Tensor) -> Result<(Tensor, Tensor)> {
        self.run(p, true)
    }

    fn run(&self, p: &Tensor, eval: bool) -> Result<(Tensor, Tensor)> {
        let conv = |c: &Conv2d, x: &Tensor| {
            if eval {
                c.forward_image_eval(x)
            } else {
                c.forward(x)
            }
        };
        let (n, _, h, w) = p.dims4()?;
        let a = self.anchors_per_loc;
        let t = conv(&self.conv, p)?.relu()?;
        let obj = conv(&self.objectness, &t)?
            .permute((0, 2, 3, 1))?
            .reshape((n, h * w * a))?;
        let del = conv(&self.deltas, &t)?
            .reshape((n, a, 4, h, w))?
            .permute((0, 3, 4, 1, 2))?
            .reshape((n, h * w * a, 4))?;
        Ok((obj, del))
    }
}

/// Box and class head on 7×7 RoI features.
///
/// # Shapes
/// `(K, F, 7, 7)` → class logits `(K, 8)` (0 = background), class-agnostic
/// deltas `(K, 4)` (weights `[10, 10, 5, 5]`), embedding `(K, box_hidden)`.
pub struct BoxHead {
    fc1: Linear,
    fc2: Linear,
    cls: Linear,
    bbox: Linear,
}

impl BoxHead {
    /// Builds the head under `vb` (`box_head.*`).
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let f = cfg.fpn_channels;
        let h = cfg.roi.box_hidden;
        Ok(Self {
            fc1: candle_nn::linear(f * 49, h, vb.pp("fc1"))?,
            fc2: candle_nn::linear(h, h, vb.pp("fc2"))?,
            cls: candle_nn::linear(h, NUM_CLASSES + 1, vb.pp("cls_logits"))?,
            bbox: candle_nn::linear(h, 4, vb.pp("bbox_pred"))?,
        })
    }

    /// Logits, deltas and the embedding.
    pub fn forward(&self, x: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let e = x
            .flatten_from(1)?
            .apply(&self.fc1)?
            .relu()?
            .apply(&self.fc2)?
            .relu()?;
        Ok((e.apply(&self.cls)?, e.apply(&self.bbox)?, e))
    }
}

/// A mask-style head: 3×3 convs on 14×14, a 2× transposed conv, a 1×1
/// predictor. `(K, F, 14, 14)` → `(K, out, 28, 28)` (raw, no activation).
pub struct MaskLikeHead {
    convs: Vec<Conv2d>,
    up: ConvTranspose2d,
    pred: Conv2d,
}

impl MaskLikeHead {
    /// Builds a head with `out` output channels under `vb`.
    pub fn new(cfg: &Config, out: usize, vb: VarBuilder) -> Result<Self> {
        let f = cfg.fpn_channels;
        let convs = (0..cfg.roi.mask_convs)
            .map(|i| conv(f, f, 3, 1, true, vb.pp(format!("conv{i}"))))
            .collect::<Result<Vec<_>>>()?;
        let up = ConvTranspose2d::new(
            f,
            f,
            2,
            ConvConfig {
                stride: 2,
                ..Default::default()
            },
            vb.pp("up"),
        )?;
        Ok(Self {
            convs,
            up,
            pred: conv(f, out, 1, 1, true, vb.pp("pred"))?,
        })
    }

    /// Raw 28×28 outputs. With `train` false the layers run the
    /// inference-only kernels (`forward_eval`: one RoI per task, no
    /// gradient); the map is the same to float rounding.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut y = x.clone();
        if train {
            for c in &self.convs {
                y = c.forward(&y)?.relu()?;
            }
            return self.pred.forward(&self.up.forward(&y)?.relu()?);
        }
        for c in &self.convs {
            y = c.forward_eval(&y)?.relu()?;
        }
        self.pred.forward_eval(&self.up.forward_eval(&y)?.relu()?)
    }
}

/// Voxel head: 14×14 RoI features → `C×4³` → transposed 3D convs with
/// BatchNorm3d → 32³ occupancy logits. The paper's path to `C×4³` is a 1×1
/// reduction and a reshape; with `roi.voxel_fc > 0` it is a global path
/// (stride-2 convs to 4×4, two fully connected layers, a reshape).
///
/// # Shapes
/// `(K, F, 14, 14)` → `(K, 32·32·32)` in [`motfront::VoxelGrid`] order.
pub struct VoxelHead {
    embedding: VoxelEmbedding,
    up: [ConvTranspose3d; 3],
    bn: [BatchNorm3d; 2],
    embed: usize,
}

/// How the 14×14 features become the `C×4³` volume.
enum VoxelEmbedding {
    /// 1×1 reduction, then a reshape (the paper).
    Reshape { reduce: Conv2d },
    /// Two stride-2 3×3 convs (14→7→4), then two fully connected layers.
    Global {
        down: [Conv2d; 2],
        fc1: Linear,
        fc2: Linear,
    },
}

impl VoxelHead {
    /// Builds the head under `vb` (`voxel_head.*`).
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let f = cfg.fpn_channels;
        let embed = cfg.voxel_embed_channels();
        let [c1, c2] = cfg.roi.voxel_channels;
        let t = ConvConfig {
            stride: 2,
            padding: 1,
            ..Default::default()
        };
        let bn = BatchNormConfig::default();
        let embedding = match cfg.roi.voxel_fc {
            0 => VoxelEmbedding::Reshape {
                reduce: conv(f, cfg.roi.voxel_reduce, 1, 1, true, vb.pp("reduce"))?,
            },
            w => VoxelEmbedding::Global {
                down: [
                    conv(f, f, 3, 2, true, vb.pp("down0"))?,
                    conv(f, f, 3, 2, true, vb.pp("down1"))?,
                ],
                fc1: candle_nn::linear(f * 16, w, vb.pp("fc1"))?,
                fc2: candle_nn::linear(w, embed * 64, vb.pp("fc2"))?,
            },
        };
        Ok(Self {
            embedding,
            up: [
                ConvTranspose3d::new(embed, c1, 4, t, vb.pp("up0"))?,
                ConvTranspose3d::new(c1, c2, 4, t, vb.pp("up1"))?,
                ConvTranspose3d::new(c2, 1, 4, t, vb.pp("up2"))?,
            ],
            bn: [
                BatchNorm3d::new(c1, bn, vb.pp("bn0"))?,
                BatchNorm3d::new(c2, bn, vb.pp("bn1"))?,
            ],
            embed,
        })
    }

    /// Logits; `train` selects batch statistics in the BatchNorm3d layers
    /// (and updates their running statistics). In eval mode each BatchNorm3d
    /// is folded into the transposed conv before it (the same map, to float
    /// rounding, in one pass instead of five), and the convolutions run the
    /// inference-only kernels (`forward_eval`: one RoI per task, no
    /// gradient).
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let k = x.dim(0)?;
        let mut y = self.volume(x, train)?;
        for (up, bn) in self.up.iter().zip(&self.bn) {
            y = if train {
                bn.forward_train(&up.forward(&y)?)?
            } else {
                fold_batch_norm(up, bn)?.forward_eval(&y)?
            }
            .relu()?;
        }
        let y = if train {
            self.up[2].forward(&y)?
        } else {
            self.up[2].forward_eval(&y)?
        };
        y.reshape((k, 32 * 32 * 32))
    }

    /// The `(K, C, 4, 4, 4)` volume the transposed convs start from.
    fn volume(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let k = x.dim(0)?;
        let conv = |c: &Conv2d, x: &Tensor| {
            if train {
                c.forward(x)
            } else {
                c.forward_eval(x)
            }
        };
        let y = match &self.embedding {
            VoxelEmbedding::Reshape { reduce } => conv(reduce, x)?.relu()?,
            VoxelEmbedding::Global { down, fc1, fc2 } => {
                let mut y = x.clone();
                for d in down {
                    y = conv(d, &y)?.relu()?;
                }
                let y = fc1.forward(&y.flatten_from(1)?)?.relu()?;
                fc2.forward(&y)?.relu()?
            }
        };
        y.reshape((k, self.embed, 4, 4, 4))
    }
}

/// `bn(up(x))` in eval mode as one transposed conv: the weight `(in, out,
/// k, k, k)` scaled per output channel, the bias `b·scale + shift`.
fn fold_batch_norm(up: &ConvTranspose3d, bn: &BatchNorm3d) -> Result<ConvTranspose3d> {
    let (scale, shift) = bn.eval_affine()?;
    let out = scale.dim(0)?;
    let w = up
        .weight()
        .detach()
        .broadcast_mul(&scale.reshape((1, out, 1, 1, 1))?)?;
    let b = match up.bias() {
        Some(b) => ((b.detach() * &scale)? + shift)?,
        None => shift,
    };
    Ok(ConvTranspose3d::from_tensors(w, Some(b), *up.config()))
}

/// The outputs of the per-RoI heads that need 14×14 features.
pub struct MaskOutputs {
    /// Mask logits `(K, 1, 28, 28)`.
    pub mask_logits: Tensor,
    /// NOCS in [0, 1] (sigmoid) `(K, 3, 28, 28)`; subtract 0.5 for NOCS.
    pub nocs: Tensor,
    /// Voxel logits `(K, 32768)`.
    pub voxel_logits: Tensor,
}

/// The whole network.
pub struct DetectorNet {
    /// Backbone plus FPN.
    pub backbone: Backbone,
    /// RPN head.
    pub rpn: RpnHead,
    /// Box head.
    pub box_head: BoxHead,
    /// Mask head (class-agnostic, 1 channel).
    pub mask_head: MaskLikeHead,
    /// NOCS head (class-agnostic, 3 channels).
    pub nocs_head: MaskLikeHead,
    /// Voxel head.
    pub voxel_head: VoxelHead,
    /// FPN level assignment of RoIs.
    pub levels: FpnLevels,
}

impl DetectorNet {
    /// Builds every module from `vb`; the `pp` names are the checkpoint keys.
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            backbone: Backbone::new(cfg, vb.clone())?,
            rpn: RpnHead::new(cfg, vb.pp("rpn"))?,
            box_head: BoxHead::new(cfg, vb.pp("box_head"))?,
            mask_head: MaskLikeHead::new(cfg, 1, vb.pp("mask_head"))?,
            nocs_head: MaskLikeHead::new(cfg, 3, vb.pp("nocs_head"))?,
            voxel_head: VoxelHead::new(cfg, vb.pp("voxel_head"))?,
            levels: FpnLevels {
                canonical_size: 112.0,
                ..FpnLevels::default()
            },
        })
    }

    /// RoIAlign of `rois` `(K, 5)` over the FPN levels at `size`×`size`.
    pub fn pool(&self, feats: &[Tensor], rois: &Tensor, size: usize) -> Result<Tensor> {
        nn_ops::multi_level_roi_align(feats, rois, &self.levels, &Self::roi_config(size))
    }

    /// [`Self::pool`] through `nn_ops::multi_level_roi_align_eval`: the
    /// same values bit for bit, one box per rayon task, no gradient.
    pub fn pool_eval(&self, feats: &[Tensor], rois: &Tensor, size: usize) -> Result<Tensor> {
        nn_ops::multi_level_roi_align_eval(feats, rois, &self.levels, &Self::roi_config(size))
    }

    fn roi_config(size: usize) -> RoiAlignConfig {
        RoiAlignConfig {
            output_size: (size, size),
            sampling_ratio: 2,
            aligned: true,
            spatial_scale: 1.0,
        }
    }

    /// Mask, NOCS and voxel heads on `rois` `(K, 5)`.
    pub fn mask_heads(&self, feats: &[Tensor], rois: &Tensor, train: bool) -> Result<MaskOutputs> {
        let x = if train {
            self.pool(feats, rois, 14)?
        } else {
            self.pool_eval(feats, rois, 14)?
        };
        Ok(MaskOutputs {
            mask_logits: self.mask_head.forward(&x, train)?,
            nocs: candle_nn::ops::sigmoid(&self.nocs_head.forward(&x, train)?)?,
            voxel_logits: self.voxel_head.forward(&x, train)?,
        })
    }
}

/// Softmax over the last axis.
pub(crate) fn softmax_last(x: &Tensor) -> Result<Tensor> {
    candle_nn::ops::softmax(x, D::Minus1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    /// The mask-like head's eval path (the inference-only kernels) equals
    /// its training path to float rounding.
    #[test]
    fn mask_like_head_eval_equals_train_path() -> Result<()> {
        let cfg = Config::tiny();
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let head = MaskLikeHead::new(&cfg, 3, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
        crate::seeded_init(&varmap, 5).map_err(candle_core::Error::wrap)?;
        let x = Tensor::randn(0f32, 1.0, (3, cfg.fpn_channels, 14, 14), &dev)?;
        let want = head.forward(&x, true)?;
        let got = head.forward(&x, false)?;
        assert_eq!(got.dims(), &[3, 3, 28, 28]);
        let err = (got - &want)?.abs()?.max_all()?.to_scalar::<f32>()?;
        let scale = want.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(err <= 1e-5 * scale.max(1.0), "err {err}, scale {scale}");
        Ok(())
    }

    /// The backbone's and the RPN's inference path (banded convolutions,
    /// fused GroupNorm) equals the autodiff path, for the small preset's
    /// layout at 320×240 RGB-D and a bottleneck backbone on odd sizes, with
    /// GroupNorm parameters away from their defaults.
    #[test]
    fn backbone_and_rpn_eval_equal_train_path() -> Result<()> {
        let mut bottleneck = Config::tiny();
        bottleneck.backbone.block = BlockKind::Bottleneck;
        let mut small = Config::small();
        small.input = crate::config::InputKind::Rgbd;
        for (cfg, (h, w)) in [(small, (240, 320)), (bottleneck, (61, 83))] {
            let dev = Device::Cpu;
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
            let backbone = Backbone::new(&cfg, vb.clone())?;
            let rpn = RpnHead::new(&cfg, vb.pp("rpn"))?;
            crate::seeded_init(&varmap, 11).map_err(candle_core::Error::wrap)?;
            for (name, var) in varmap.data().lock().expect("varmap lock").iter() {
                if name.contains("norm") {
                    let v: Vec<f32> = (0..var.elem_count())
                        .map(|i| 0.3 + ((i * 37) % 11) as f32 / 10.0)
                        .collect();
                    var.set(&Tensor::from_vec(v, var.shape(), &dev)?)?;
                }
            }
            let x = Tensor::randn(0f32, 1.0, (1, cfg.input.channels(), h, w), &dev)?;
            let close = |got: &Tensor, want: &Tensor, what: &str| -> Result<()> {
                assert_eq!(got.dims(), want.dims(), "{what}");
                let err = (got - want)?.abs()?.max_all()?.to_scalar::<f32>()?;
                let scale = want.abs()?.max_all()?.to_scalar::<f32>()?;
                assert!(
                    err <= 1e-4 * scale.max(1.0),
                    "{what}: err {err}, scale {scale}"
                );
                Ok(())
            };
            let (want, got) = (backbone.forward(&x)?, backbone.forward_eval(&x)?);
            for (l, (g, f)) in got.iter().zip(&want).enumerate() {
                close(g, f, &format!("P{}", l + 2))?;
                let (go, gd) = rpn.forward_eval(g)?;
                let (wo, wd) = rpn.forward(f)?;
                close(&go, &wo, &format!("objectness P{}", l + 2))?;
                close(&gd, &wd, &format!("deltas P{}", l + 2))?;
            }
        }
        Ok(())
    }

    /// The eval path with each BatchNorm3d folded into its transposed conv
    /// equals the unfolded composition `relu(bn(up(x)))`.
    #[test]
    fn folded_voxel_head_equals_unfolded() -> Result<()> {
        let mut global = Config::tiny();
        global.roi.voxel_fc = 24;
        for cfg in [Config::tiny(), global] {
            let dev = Device::Cpu;
            let varmap = VarMap::new();
            let head = VoxelHead::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
            crate::seeded_init(&varmap, 3).map_err(candle_core::Error::wrap)?;
            // Running statistics and affine parameters away from their defaults.
            for (name, var) in varmap.data().lock().expect("varmap lock").iter() {
                let n = var.elem_count();
                let v: Vec<f32> = (0..n)
                    .map(|i| 0.5 + ((i * 37) % 11) as f32 / 10.0)
                    .collect();
                if name.contains("bn") {
                    var.set(&Tensor::from_vec(v, var.shape(), &dev)?)?;
                }
            }
            let f = cfg.fpn_channels;
            let x = Tensor::randn(0f32, 1.0, (2, f, 14, 14), &dev)?;
            let got = head.forward(&x, false)?;
            assert_eq!(got.dims(), &[2, 32 * 32 * 32]);
            let mut y = head.volume(&x, true)?;
            assert_eq!(y.dims(), &[2, cfg.voxel_embed_channels(), 4, 4, 4]);
            for (up, bn) in head.up.iter().zip(&head.bn) {
                y = bn.forward_eval(&up.forward(&y)?)?.relu()?;
            }
            let want = head.up[2].forward(&y)?.reshape((2, 32 * 32 * 32))?;
            let err = (got - &want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            let scale = want.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(err <= 1e-5 * scale.max(1.0), "err {err}, scale {scale}");
        }
        Ok(())
    }
}
