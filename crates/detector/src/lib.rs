//! Mask R-CNN with NOCS and voxel heads, after the paper's detection stage:
//! a ResNet-like backbone with an FPN, an RPN, and RoI heads for boxes and
//! classes, 28×28 masks, 28×28 NOCS maps and 32³ voxel occupancy, all in
//! candle, sized by [`Config`] presets (`small` for the CPU, `paper` for a
//! GPU).
//!
//! ```
//! use candle_core::Device;
//! use detector::{Config, Detector, Image};
//!
//! let det = Detector::new(Config::tiny(), 0, &Device::Cpu)?;
//! let rgb = vec![128u8; 3 * 64 * 48];
//! let dets = det.detect(&Image { width: 64, height: 48, rgb: &rgb }, None)?;
//! assert!(dets.iter().all(|d| d.score > 0.35 && d.mask.is_some()));
//! # Ok::<(), detector::Error>(())
//! ```

mod checkpoint;
mod config;
mod detector;
mod error;
mod gbdt;
mod tensor_file;

pub mod centre;
pub mod data;
pub mod eval;
pub mod extents;
pub mod forward;
pub mod losses;
pub mod model;
pub mod prior;
pub mod rescore;
pub mod rpn;
pub mod train;
pub mod voxel_stage;

pub use centre::{CentreRefiner, CENTRE_FILE};
pub use config::{
    BackboneConfig, BlockKind, Config, InputKind, LossWeights, PriorSettings, RoiConfig, RpnConfig,
    NUM_CLASSES,
};
pub use detector::{
    default_model_dir, evaluation_only_gt_iou_filter, on_pool, save_varmap_atomic, seeded_init,
    Detector, FrameDetections, FrameInput, Image, RoiScores, CONFIG_FILE, VOXEL_HEAD_PREFIX,
    WEIGHTS_FILE,
};
pub use error::{Error, Result};
pub use forward::{DetectOptions, LossValues};
pub use gbdt::GbdtConfig;
pub use prior::{ShapePrior, PRIOR_FILE};
pub use rescore::{ClassRescorer, LEGACY_RESCORER_FILE, RESCORER_FILE};
