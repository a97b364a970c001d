//! Model configuration: every width and depth, with named presets.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Number of object classes (MOTFront's seven); the box head adds background.
pub const NUM_CLASSES: usize = 7;

/// What the network sees.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputKind {
    /// RGB only (3 channels). The default.
    #[default]
    Rgb,
    /// RGB plus depth as a fourth channel.
    Rgbd,
}

impl InputKind {
    /// Input channels.
    pub fn channels(self) -> usize {
        match self {
            InputKind::Rgb => 3,
            InputKind::Rgbd => 4,
        }
    }
}

/// Residual block kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BlockKind {
    /// Two 3×3 convolutions (ResNet-18/34).
    Basic,
    /// 1×1, 3×3, 1×1 with expansion 4 (ResNet-50).
    Bottleneck,
}

/// ResNet-like backbone. Normalisation is GroupNorm (see `docs/detector.md`:
/// the model trains from scratch with one or two images per step, where
/// batch statistics are useless).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BackboneConfig {
    /// Stem width (two 3×3 stride-2 convs, stride 4 overall).
    pub stem: usize,
    /// Base width of the four stages (C2..C5); bottleneck stages output 4×.
    pub widths: [usize; 4],
    /// Blocks per stage.
    pub blocks: [usize; 4],
    /// Block kind.
    pub block: BlockKind,
}

impl BackboneConfig {
    /// Output channels of stage `i` (0..4).
    pub fn out_channels(&self, i: usize) -> usize {
        match self.block {
            BlockKind::Basic => self.widths[i],
            BlockKind::Bottleneck => self.widths[i] * 4,
        }
    }
}

/// Region proposal network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RpnConfig {
    /// Anchor side (pixels) per FPN level P2..P5.
    pub anchor_sizes: [f32; 4],
    /// Anchor aspect ratios `h / w`.
    pub aspect_ratios: Vec<f32>,
    /// IoU at or above which an anchor is positive. Default 0.7.
    pub fg_iou: f32,
    /// IoU below which an anchor is negative. Default 0.3.
    pub bg_iou: f32,
    /// Anchors sampled per image for the loss. Default 256.
    pub batch_per_image: usize,
    /// Largest positive share of the sample. Default 0.5.
    pub positive_fraction: f32,
    /// Top-scoring anchors per level kept before NMS, training.
    pub pre_nms_train: usize,
    /// Proposals kept after NMS, training.
    pub post_nms_train: usize,
    /// Top-scoring anchors per level kept before NMS, inference.
    pub pre_nms_test: usize,
    /// Proposals kept after NMS, inference.
    pub post_nms_test: usize,
    /// Proposal NMS IoU. Default 0.7.
    pub nms_iou: f32,
}

/// RoI heads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoiConfig {
    /// Hidden width of the two box-head fully connected layers.
    pub box_hidden: usize,
    /// 3×3 convs of the mask and NOCS heads (each) on 14×14 RoI features.
    pub mask_convs: usize,
    /// Channels of the 1×1 reduction before the voxel reshape; a multiple
    /// of 16, so that `reduce·14·14 = C·4³`. With `voxel_fc > 0` it is the
    /// channel count `C` of the `C×4³` volume itself.
    pub voxel_reduce: usize,
    /// Width of the voxel head's global path; 0 = none (the paper's design,
    /// the default). With `w > 0` the 14×14 features go through two
    /// stride-2 3×3 convs to 4×4, then fully connected layers of width `w`
    /// and `voxel_reduce·4³`, and are reshaped to `voxel_reduce×4³`: every
    /// voxel then sees the whole RoI, where the reshape ties each 4³ cell
    /// to a fixed set of feature positions.
    #[serde(default)]
    pub voxel_fc: usize,
    /// Output channels of the two hidden transposed 3D convs (4³→8³→16³);
    /// the last one goes to one channel at 32³.
    pub voxel_channels: [usize; 2],
    /// IoU at or above which a proposal is foreground. Default 0.5.
    pub fg_iou: f32,
    /// RoIs sampled per image. Default 128.
    pub batch_per_image: usize,
    /// Largest foreground share. Default 0.25.
    pub positive_fraction: f32,
    /// At most this many foreground RoIs per image feed the mask, NOCS and
    /// voxel heads in training (the voxel head is the costly one).
    pub max_mask_rois: usize,
    /// Subtracted from the voxel logits before the sigmoid at inference.
    /// The balanced voxel loss weighs occupied and free voxels equally,
    /// which biases the logits toward "occupied" by about
    /// ln(free / occupied); this shift, chosen on the validation split
    /// (`examples/voxel_calibration.rs`), undoes it. 0 = none (default).
    #[serde(default)]
    pub voxel_logit_shift: f32,
    /// Weight `w` of the shape prior in the shipped voxel probabilities,
    /// `(1 − w)·head + w·prior` ([`crate::ShapePrior`], computed from the
    /// training split). Chosen on the validation split with the shift and
    /// the neighbours (`examples/voxel_calibration.rs`); 0 = the head alone
    /// (default). A model with `w > 0` needs its `voxel_prior.safetensors`.
    #[serde(default)]
    pub voxel_prior_weight: f32,
    /// The prior grid is the mean of this many training shapes of the
    /// predicted class, those nearest (voxel IoU) to the head's own
    /// `p ≥ 0.5`; 0 = all of them, the class mean (default). `k > 0` needs
    /// the prior's shape library.
    #[serde(default)]
    pub voxel_prior_neighbours: usize,
    /// Extent weight `α` of the neighbours' ranking: the score is
    /// `IoU − α·|extents(shape) − predicted extents|₁`, the extents (in
    /// voxels) predicted from the head's grid by the prior's extent
    /// regressor ([`crate::extents`]). 0 = by IoU alone (default); above 0
    /// needs the regressor. Chosen on the validation split with the rest.
    #[serde(default)]
    pub voxel_prior_extent_weight: f32,
    /// Per-class values of the three settings above, in
    /// [`motfront::Class::ALL`] order: empty (default: every class uses
    /// them) or 7 entries, which replace them. Chosen per class on the
    /// validation split (`examples/voxel_calibration.rs --per-class`);
    /// the same requirements apply to every entry.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub voxel_prior_per_class: Vec<PriorSettings>,
}

/// The shape prior's settings for one class (see [`RoiConfig`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PriorSettings {
    /// Prior weight `w` ([`RoiConfig::voxel_prior_weight`]).
    pub weight: f32,
    /// Nearest training shapes `k` ([`RoiConfig::voxel_prior_neighbours`]).
    pub neighbours: usize,
    /// Extent weight `α` ([`RoiConfig::voxel_prior_extent_weight`]).
    pub extent_weight: f32,
}

impl RoiConfig {
    /// The prior settings a detection of `class` uses: its entry of
    /// [`RoiConfig::voxel_prior_per_class`], else the shared ones.
    pub fn prior_settings(&self, class: motfront::Class) -> PriorSettings {
        self.voxel_prior_per_class
            .get(class.index())
            .copied()
            .unwrap_or(PriorSettings {
                weight: self.voxel_prior_weight,
                neighbours: self.voxel_prior_neighbours,
                extent_weight: self.voxel_prior_extent_weight,
            })
    }

    /// The largest prior weight, neighbour count and extent weight any
    /// class uses (what the prior file must support).
    pub fn prior_needs(&self) -> PriorSettings {
        motfront::Class::ALL
            .iter()
            .map(|&c| self.prior_settings(c))
            .fold(
                PriorSettings {
                    weight: 0.0,
                    neighbours: 0,
                    extent_weight: 0.0,
                },
                |a, b| PriorSettings {
                    weight: a.weight.max(b.weight),
                    neighbours: a.neighbours.max(b.neighbours),
                    extent_weight: a.extent_weight.max(b.extent_weight),
                },
            )
    }
}

/// Loss weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    /// RPN objectness. Default 1.
    pub rpn_cls: f64,
    /// RPN box regression. Default 1.
    pub rpn_box: f64,
    /// RoI classification. Default 1.
    pub cls: f64,
    /// RoI box regression. Default 1.
    pub box_reg: f64,
    /// Mask BCE. Default 1.
    pub mask: f64,
    /// NOCS Smooth-L1 (the paper's 3).
    pub nocs: f64,
    /// Smooth-L1 β of the NOCS loss (the paper's 0.1).
    pub nocs_beta: f64,
    /// Balanced voxel BCE (the paper's 0.75).
    pub voxel: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            rpn_cls: 1.0,
            rpn_box: 1.0,
            cls: 1.0,
            box_reg: 1.0,
            mask: 1.0,
            nocs: 3.0,
            nocs_beta: 0.1,
            voxel: 0.75,
        }
    }
}

/// The whole detector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Preset name this config started from (informational).
    pub preset: String,
    /// Input channels.
    pub input: InputKind,
    /// Backbone.
    pub backbone: BackboneConfig,
    /// FPN channels (all levels P2..P5).
    pub fpn_channels: usize,
    /// RPN.
    pub rpn: RpnConfig,
    /// RoI heads.
    pub roi: RoiConfig,
    /// Loss weights.
    pub loss: LossWeights,
}

impl Config {
    /// For the CPU: a ResNet-18-like backbone (2 basic blocks per stage) of
    /// reduced width (16..128) and 64-channel FPN levels.
    pub fn small() -> Self {
        Self {
            preset: "small".into(),
            input: InputKind::Rgb,
            backbone: BackboneConfig {
                stem: 16,
                widths: [16, 32, 64, 128],
                blocks: [2, 2, 2, 2],
                block: BlockKind::Basic,
            },
            fpn_channels: 64,
            rpn: RpnConfig {
                anchor_sizes: [16.0, 32.0, 64.0, 128.0],
                aspect_ratios: vec![0.5, 1.0, 2.0],
                fg_iou: 0.7,
                bg_iou: 0.3,
                batch_per_image: 256,
                positive_fraction: 0.5,
                pre_nms_train: 1000,
                post_nms_train: 300,
                // 200 since 2026-12-14 (was 100): the smallest count that
                // reached recall 0.8 on validation (docs/detector.md).
                pre_nms_test: 600,
                post_nms_test: 200,
                nms_iou: 0.7,
            },
            roi: RoiConfig {
                box_hidden: 256,
                mask_convs: 2,
                voxel_reduce: 16,
                voxel_channels: [32, 16],
                fg_iou: 0.5,
                batch_per_image: 128,
                positive_fraction: 0.25,
                max_mask_rois: 8,
                voxel_fc: 0,
                voxel_logit_shift: 0.0,
                voxel_prior_weight: 0.0,
                voxel_prior_neighbours: 0,
                voxel_prior_extent_weight: 0.0,
                voxel_prior_per_class: Vec::new(),
            },
            loss: LossWeights::default(),
        }
    }

    /// For a GPU: ResNet-50 (bottleneck blocks 3, 4, 6, 3) with 256-channel
    /// FPN levels and Mask R-CNN's head sizes.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            input: InputKind::Rgb,
            backbone: BackboneConfig {
                stem: 64,
                widths: [64, 128, 256, 512],
                blocks: [3, 4, 6, 3],
                block: BlockKind::Bottleneck,
            },
            fpn_channels: 256,
            rpn: RpnConfig {
                anchor_sizes: [32.0, 64.0, 128.0, 256.0],
                pre_nms_train: 2000,
                post_nms_train: 1000,
                pre_nms_test: 1000,
                post_nms_test: 1000,
                ..Self::small().rpn
            },
            roi: RoiConfig {
                box_hidden: 1024,
                mask_convs: 4,
                voxel_reduce: 32,
                voxel_channels: [64, 32],
                batch_per_image: 512,
                max_mask_rois: 32,
                ..Self::small().roi
            },
            loss: LossWeights::default(),
        }
    }

    /// A very small network for tests (fast on any machine, not useful).
    pub fn tiny() -> Self {
        let mut c = Self::small();
        c.preset = "tiny".into();
        c.backbone = BackboneConfig {
            stem: 8,
            widths: [8, 8, 16, 16],
            blocks: [1, 1, 1, 1],
            block: BlockKind::Basic,
        };
        c.fpn_channels = 16;
        c.rpn.anchor_sizes = [8.0, 16.0, 32.0, 64.0];
        c.rpn.pre_nms_train = 200;
        c.rpn.post_nms_train = 64;
        c.roi.box_hidden = 32;
        c.roi.mask_convs = 1;
        c.roi.voxel_channels = [8, 4];
        c.roi.batch_per_image = 32;
        c.roi.max_mask_rois = 4;
        c
    }

    /// The preset called `name` (`small`, `paper`, `tiny`).
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "small" => Ok(Self::small()),
            "paper" => Ok(Self::paper()),
            "tiny" => Ok(Self::tiny()),
            _ => Err(Error::config(
                "preset",
                format!("unknown preset {name:?} (small, paper, tiny)"),
            )),
        }
    }

    /// The voxel head's channels after the reshape to `C×4³`.
    pub fn voxel_embed_channels(&self) -> usize {
        if self.roi.voxel_fc > 0 {
            self.roi.voxel_reduce
        } else {
            self.roi.voxel_reduce * 14 * 14 / 64
        }
    }

    /// Checks ranges and consistency.
    pub fn validate(&self) -> Result<()> {
        let pos = |field: &str, v: usize| {
            if v == 0 {
                Err(Error::config(field, "must be positive"))
            } else {
                Ok(())
            }
        };
        pos("backbone.stem", self.backbone.stem)?;
        for i in 0..4 {
            pos(&format!("backbone.widths[{i}]"), self.backbone.widths[i])?;
            pos(&format!("backbone.blocks[{i}]"), self.backbone.blocks[i])?;
        }
        pos("fpn_channels", self.fpn_channels)?;
        pos("roi.box_hidden", self.roi.box_hidden)?;
        pos("roi.voxel_reduce", self.roi.voxel_reduce)?;
        for (i, &c) in self.roi.voxel_channels.iter().enumerate() {
            pos(&format!("roi.voxel_channels[{i}]"), c)?;
        }
        if self.roi.voxel_fc == 0 && self.roi.voxel_reduce % 16 != 0 {
            return Err(Error::config(
                "roi.voxel_reduce",
                format!(
                    "{} is not a multiple of 16 (needed for the reshape when roi.voxel_fc is 0)",
                    self.roi.voxel_reduce
                ),
            ));
        }
        if !self.roi.voxel_logit_shift.is_finite() {
            return Err(Error::config("roi.voxel_logit_shift", "must be finite"));
        }
        check_prior_weight("roi.voxel_prior_weight", self.roi.voxel_prior_weight)?;
        check_extent_weight(
            "roi.voxel_prior_extent_weight",
            self.roi.voxel_prior_extent_weight,
        )?;
        check_per_class(&self.roi.voxel_prior_per_class)?;
        if self.rpn.aspect_ratios.is_empty()
            || self
                .rpn
                .aspect_ratios
                .iter()
                .any(|r| r.is_nan() || *r <= 0.0)
        {
            return Err(Error::config(
                "rpn.aspect_ratios",
                "needs at least one positive ratio",
            ));
        }
        if self
            .rpn
            .anchor_sizes
            .iter()
            .any(|s| s.is_nan() || *s <= 0.0)
        {
            return Err(Error::config("rpn.anchor_sizes", "sizes must be positive"));
        }
        if self.rpn.bg_iou.is_nan() || self.rpn.fg_iou.is_nan() || self.rpn.bg_iou > self.rpn.fg_iou
        {
            return Err(Error::config("rpn.bg_iou", "must not exceed rpn.fg_iou"));
        }
        Ok(())
    }
}

/// A prior weight (`field`) must lie in [0, 1].
pub(crate) fn check_prior_weight(field: &str, w: f32) -> Result<()> {
    if (0.0..=1.0).contains(&w) {
        Ok(())
    } else {
        Err(Error::config(field, format!("{w} is not in [0, 1]")))
    }
}

/// An extent weight (`field`) must be finite and ≥ 0.
pub(crate) fn check_extent_weight(field: &str, a: f32) -> Result<()> {
    if a.is_finite() && a >= 0.0 {
        Ok(())
    } else {
        Err(Error::config(
            field,
            format!("{a} is not a finite weight ≥ 0"),
        ))
    }
}

/// `roi.voxel_prior_per_class`: empty or one valid entry per class.
pub(crate) fn check_per_class(entries: &[PriorSettings]) -> Result<()> {
    let n = motfront::Class::ALL.len();
    if !entries.is_empty() && entries.len() != n {
        return Err(Error::config(
            "roi.voxel_prior_per_class",
            format!(
                "{} entries, expected none or {n} (one per class)",
                entries.len()
            ),
        ));
    }
    for (i, e) in entries.iter().enumerate() {
        check_prior_weight(&format!("roi.voxel_prior_per_class[{i}].weight"), e.weight)?;
        check_extent_weight(
            &format!("roi.voxel_prior_per_class[{i}].extent_weight"),
            e.extent_weight,
        )?;
    }
    Ok(())
}

impl Default for Config {
    /// [`Config::small`].
    fn default() -> Self {
        Self::small()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_roundtrip() -> anyhow::Result<()> {
        for name in ["small", "paper", "tiny"] {
            let c = Config::preset(name)?;
            c.validate()?;
            let back: Config = serde_json::from_str(&serde_json::to_string(&c)?)?;
            assert_eq!(back, c);
        }
        assert_eq!(Config::small().voxel_embed_channels(), 49);
        assert_eq!(Config::paper().backbone.out_channels(3), 2048);
        assert!(Config::preset("huge").is_err());
        let mut bad = Config::small();
        bad.roi.voxel_reduce = 10;
        assert!(bad.validate().is_err());
        // The global path has no reshape constraint, only a positive width.
        bad.roi.voxel_fc = 64;
        assert!(bad.validate().is_ok());
        assert_eq!(bad.voxel_embed_channels(), 10);
        bad.roi.voxel_reduce = 0;
        assert!(bad.validate().is_err());
        // A zero-width transposed conv is a config error, not a failure
        // deep in candle.
        let mut bad = Config::small();
        bad.roi.voxel_channels = [32, 0];
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("roi.voxel_channels[1]"), "{e}");
        Ok(())
    }
}
