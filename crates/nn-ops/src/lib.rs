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

/// The name of the first of `tensors` (in the order given) that holds a NaN
/// or an infinity, for model loaders: a diverged or corrupted weights file
/// parses, and then every output would be NaN.
///
/// Each tensor costs one multiplication and one sum: `0·t` is 0 for every
/// finite value and NaN for a NaN or an infinity, and a sum of zeros stays
/// exactly 0 whatever the magnitudes (no overflow).
pub fn first_non_finite<'a>(
    tensors: impl IntoIterator<Item = (&'a str, &'a candle_core::Tensor)>,
) -> candle_core::Result<Option<&'a str>> {
    for (name, t) in tensors {
        let t = t.to_dtype(candle_core::DType::F64)?;
        let s = t.affine(0.0, 0.0)?.sum_all()?.to_scalar::<f64>()?;
        if s != 0.0 {
            return Ok(Some(name));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    #[test]
    fn first_non_finite_names_the_first_tensor_with_a_nan_or_an_infinity() {
        let dev = Device::Cpu;
        let big = Tensor::new(&[3e38f32, 3e38, -3e38], &dev).unwrap();
        let nan = Tensor::new(&[0f32, f32::NAN], &dev).unwrap();
        let inf = Tensor::new(&[[1f64], [f64::NEG_INFINITY]], &dev).unwrap();
        let ok = [("big", &big)];
        assert_eq!(super::first_non_finite(ok).unwrap(), None);
        let all = [("big", &big), ("inf", &inf), ("nan", &nan)];
        assert_eq!(super::first_non_finite(all).unwrap(), Some("inf"));
        assert_eq!(
            super::first_non_finite([("nan", &nan)]).unwrap(),
            Some("nan")
        );
    }
}
