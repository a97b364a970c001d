//! Neural building blocks that candle 0.11 lacks, for the detector and the
//! graph tracker: 3D convolution and its transpose, BatchNorm3d, RoIAlign
//! with FPN level assignment, NMS and box utilities, and a gemm-based 2D
//! convolution that is faster than candle's on the CPU.
//!
//! Every op is differentiable through candle's autodiff, works on f32 and
//! f64, and reports shape errors as candle errors naming the op and the
//! shapes.
//!
//! ```
//! use candle_core::{Device, Module, Tensor};
//! use candle_nn::VarBuilder;
//! use nn_ops::{Conv3d, ConvConfig};
//!
//! let vb = VarBuilder::zeros(candle_core::DType::F32, &Device::Cpu);
//! let cfg = ConvConfig { stride: 2, padding: 1, ..Default::default() };
//! let enc = Conv3d::new(1, 8, 4, cfg, vb.pp("enc"))?;
//! let x = Tensor::zeros((2, 1, 32, 32, 32), candle_core::DType::F32, &Device::Cpu)?;
//! assert_eq!(enc.forward(&x)?.dims(), &[2, 8, 16, 16, 16]);
//! # Ok::<(), candle_core::Error>(())
//! ```

pub mod boxes;
mod col;
mod conv;
mod direct;
mod error;
mod eval;
mod norm;
mod roi;

pub use boxes::{batched_nms, box_iou, decode_boxes, encode_boxes, nms};

pub use conv::{
    conv2d, conv2d_im2col, conv3d, conv_transpose2d, conv_transpose3d, Conv2d, Conv2dAlgo, Conv3d,
    ConvConfig, ConvTranspose2d, ConvTranspose3d,
};
pub use direct::conv3d_direct;
pub use error::{Error, Result};
pub use eval::{conv2d_eval, conv2d_image_eval, conv_transpose2d_eval, conv_transpose3d_eval};
pub use norm::{group_norm_eval, BatchNorm2d, BatchNorm3d};
pub use roi::{
    bilinear_axis, multi_level_roi_align, multi_level_roi_align_eval, roi_align, FpnLevels,
    RoiAlignConfig,
};
