//! 3D convolution, transposed 3D convolution and a gemm-based 2D convolution.
//!
//! All three are one `vol2col`/`col2vol` (see [`crate::col`]) plus one
//! candle matmul, so autodiff gives the backward pass: the input gradient is
//! `col2vol(Wᵀ·g)`, the weight gradient `g·colsᵀ`, both single gemms.

use crate::col::{col2vol, vol2col, ColGeom};
use crate::error::bail_shape;
use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

/// `W (C_out, C·K)` times `cols (N, C·K, L)` → `(N, C_out, L)`.
fn weight_matmul(w2: &Tensor, cols: &Tensor) -> Result<Tensor> {
    if cols.dim(0)? == 1 {
        w2.matmul(&cols.squeeze(0)?)?.unsqueeze(0)
    } else {
        w2.broadcast_matmul(cols)
    }
}

/// For a 1×1×1 kernel with stride 1 and no padding the columns are the
/// input itself: `(N, C, L)` without a copy.
fn pointwise_cols(x: &Tensor, g: &ColGeom) -> Result<Option<Tensor>> {
    if g.is_pointwise() {
        let n = x.dim(0)?;
        Ok(Some(x.reshape((n, g.c, g.lvol()))?))
    } else {
        Ok(None)
    }
}

fn add_channel_bias(op: &'static str, y: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let Some(b) = bias else {
        return Ok(y.clone());
    };
    let c = y.dim(1)?;
    if b.dims() != [c] {
        bail_shape!(
            op,
            "bias shape {:?} does not match the {c} output channels",
            b.shape()
        );
    }
    let mut shape = vec![1; y.rank()];
    shape[1] = c;
    y.broadcast_add(&b.reshape(shape)?)
}

/// 3D convolution (cross-correlation, as in PyTorch's `conv3d`).
///
/// # Shapes
/// - `x`: `(N, C_in, D, H, W)`
/// - `w`: `(C_out, C_in, kD, kH, kW)`
/// - `bias`: `(C_out)`
/// - output: `(N, C_out, D_o, H_o, W_o)` with
///   `D_o = (D + 2·padding − dilation·(kD − 1) − 1) / stride + 1`, likewise H, W.
///
/// Differentiable in `x`, `w` and `bias`. Shape mismatches are errors that
/// name `conv3d` and the shapes.
pub fn conv3d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    const OP: &str = "conv3d";
    let (Ok((n, c, d, h, wd)), Ok((co, ci, kd, kh, kw))) = (x.dims5(), w.dims5()) else {
        bail_shape!(
            OP,
            "expects input (N, C_in, D, H, W) and weight (C_out, C_in, kD, kH, kW), got {:?} and {:?}",
            x.shape(),
            w.shape()
        );
    };
    if ci != c {
        bail_shape!(
            OP,
            "input {:?} has {c} channels but weight {:?} expects {ci}",
            x.shape(),
            w.shape()
        );
    }
    let g = ColGeom::new(
        OP,
        c,
        [d, h, wd],
        [kd, kh, kw],
        [stride; 3],
        [padding; 3],
        [dilation; 3],
    )
    .map_err(|e| e.context(format!("input {:?}, weight {:?}", x.shape(), w.shape())))?;
    let cols = pointwise_cols(x, &g)?.map_or_else(|| vol2col(x, &g), Ok)?;
    let w2 = w.reshape((co, c * g.kvol()))?;
    let [od, oh, ow] = g.out;
    let y = weight_matmul(&w2, &cols)?.reshape((n, co, od, oh, ow))?;
    add_channel_bias(OP, &y, bias)
}

/// 3D transposed convolution, the exact adjoint of [`conv3d`] in its input
/// (PyTorch's `conv_transpose3d`, groups = 1, dilation 1 or more).
///
/// # Shapes
/// - `x`: `(N, C_in, D, H, W)`
/// - `w`: `(C_in, C_out, kD, kH, kW)` (PyTorch's layout)
/// - `bias`: `(C_out)`
/// - output: `(N, C_out, D_o, H_o, W_o)` with
///   `D_o = (D − 1)·stride − 2·padding + dilation·(kD − 1) + output_padding + 1`.
///
/// `output_padding` must be smaller than `stride`. Without bias,
/// `⟨conv3d(y, w), x⟩ = ⟨y, conv_transpose3d(x, w)⟩` for every `y` of the
/// output's shape. E.g. kernel 4, stride 2, padding 1 doubles each side
/// (4³ → 8³ → 16³ → 32³).
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose3d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    output_padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    const OP: &str = "conv_transpose3d";
    let (n, c, g) = transposed3d_geom(OP, x, w, padding, output_padding, stride, dilation)?;
    let (co, [d, h, wd]) = (g.c, g.out);
    // cols (N, C_out·K, L) = W2ᵀ (C_out·K, C_in) · x (N, C_in, L)
    let w2t = w.reshape((c, co * g.kvol()))?.t()?;
    let xs = x.reshape((n, c, d * h * wd))?;
    let cols = weight_matmul(&w2t, &xs)?;
    let y = col2vol(&cols, &g)?;
    add_channel_bias(OP, &y, bias)
}

/// Batch size, input channels and geometry (`g.c` = C_out) of a 3D
/// transposed convolution of `x` `(N, C_in, D, H, W)` by `w`
/// `(C_in, C_out, kD, kH, kW)`.
pub(crate) fn transposed3d_geom(
    op: &'static str,
    x: &Tensor,
    w: &Tensor,
    padding: usize,
    output_padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<(usize, usize, ColGeom)> {
    let (Ok((n, c, d, h, wd)), Ok((ci, co, kd, kh, kw))) = (x.dims5(), w.dims5()) else {
        bail_shape!(
            op,
            "expects input (N, C_in, D, H, W) and weight (C_in, C_out, kD, kH, kW), got {:?} and {:?}",
            x.shape(),
            w.shape()
        );
    };
    if ci != c {
        bail_shape!(
            op,
            "input {:?} has {c} channels but weight {:?} expects {ci}",
            x.shape(),
            w.shape()
        );
    }
    let g = transposed_geom(
        op,
        x,
        w,
        co,
        [d, h, wd],
        [kd, kh, kw],
        [stride; 3],
        [padding; 3],
        [dilation; 3],
        [output_padding; 3],
    )?;
    Ok((n, c, g))
}

/// The geometry of a transposed convolution of `x` `(N, C_in, inp)` by `w`
/// `(C_in, co, k)`: the convolution of the `(·, co, out)` volume it is the
/// adjoint of. Errors name `op` and both shapes.
#[allow(clippy::too_many_arguments)]
fn transposed_geom(
    op: &'static str,
    x: &Tensor,
    w: &Tensor,
    co: usize,
    inp: [usize; 3],
    k: [usize; 3],
    stride: [usize; 3],
    padding: [usize; 3],
    dilation: [usize; 3],
    output_padding: [usize; 3],
) -> Result<ColGeom> {
    let mut vol = [0; 3];
    for ax in 0..3 {
        if stride[ax] == 0 || dilation[ax] == 0 {
            bail_shape!(
                op,
                "stride {stride:?} and dilation {dilation:?} must be positive"
            );
        }
        if output_padding[ax] >= stride[ax] {
            bail_shape!(
                op,
                "output_padding {output_padding:?} must be smaller than stride {stride:?}"
            );
        }
        if inp[ax] == 0 || k[ax] == 0 {
            bail_shape!(
                op,
                "input {:?} and weight {:?} must have non-empty spatial dims",
                x.shape(),
                w.shape()
            );
        }
        let full = (inp[ax] - 1) * stride[ax] + dilation[ax] * (k[ax] - 1) + output_padding[ax] + 1;
        if full <= 2 * padding[ax] {
            bail_shape!(
                op,
                "input {:?} with weight {:?}, stride {stride:?}, padding {padding:?} gives an empty output",
                x.shape(),
                w.shape()
            );
        }
        vol[ax] = full - 2 * padding[ax];
    }
    let g = ColGeom::new(op, co, vol, k, stride, padding, dilation)?;
    if g.out != inp {
        bail_shape!(
            op,
            "input {:?} and weight {:?} (stride {stride:?}, padding {padding:?}, output_padding \
             {output_padding:?}) are not the adjoint of a convolution",
            x.shape(),
            w.shape()
        );
    }
    Ok(g)
}

/// The dims of a 2D (transposed) convolution's input `(N, C_in, H, W)` and
/// 4D weight, whose axis `in_axis` (1 for a convolution's `(C_out, C_in,
/// kH, kW)`, 0 for a transposed one's `(C_in, C_out, kH, kW)`) must be
/// `C_in`; shape errors name `op` and both shapes.
fn dims_2d(
    op: &'static str,
    x: &Tensor,
    w: &Tensor,
    in_axis: usize,
) -> Result<([usize; 4], [usize; 4])> {
    let (Ok(xd), Ok(wd)) = (x.dims4(), w.dims4()) else {
        bail_shape!(
            op,
            "expects input (N, C_in, H, W) and a 4D weight, got {:?} and {:?}",
            x.shape(),
            w.shape()
        );
    };
    let (xd, wd) = (<[usize; 4]>::from(xd), <[usize; 4]>::from(wd));
    if wd[in_axis] != xd[1] {
        bail_shape!(
            op,
            "input {:?} has {} channels but weight {:?} expects {}",
            x.shape(),
            xd[1],
            w.shape(),
            wd[in_axis]
        );
    }
    Ok((xd, wd))
}

/// Batch size, output channels and geometry (depth 1) of a 2D convolution
/// of `x` `(N, C_in, H, W)` by `w` `(C_out, C_in, kH, kW)`.
pub(crate) fn conv2d_geom(
    op: &'static str,
    x: &Tensor,
    w: &Tensor,
    padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<(usize, usize, ColGeom)> {
    let ([n, c, h, wd], [co, _, kh, kw]) = dims_2d(op, x, w, 1)?;
    let g = ColGeom::new(
        op,
        c,
        [1, h, wd],
        [1, kh, kw],
        [1, stride, stride],
        [0, padding, padding],
        [1, dilation, dilation],
    )
    .map_err(|e| e.context(format!("input {:?}, weight {:?}", x.shape(), w.shape())))?;
    Ok((n, co, g))
}

/// Batch size, input channels and geometry (depth 1, `g.c` = C_out) of a
/// 2D transposed convolution of `x` `(N, C_in, H, W)` by `w`
/// `(C_in, C_out, kH, kW)`.
pub(crate) fn transposed2d_geom(
    op: &'static str,
    x: &Tensor,
    w: &Tensor,
    padding: usize,
    output_padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<(usize, usize, ColGeom)> {
    let ([n, c, h, wd], [_, co, kh, kw]) = dims_2d(op, x, w, 0)?;
    let g = transposed_geom(
        op,
        x,
        w,
        co,
        [1, h, wd],
        [1, kh, kw],
        [1, stride, stride],
        [0, padding, padding],
        [1, dilation, dilation],
        [0, output_padding, output_padding],
    )?;
    Ok((n, c, g))
}

/// 2D convolution as one full im2col and one gemm per layer.
///
/// Same semantics as candle's `Tensor::conv2d` with groups = 1 (and agrees
/// with it to float rounding), differentiable in `x`, `w` and `bias`.
///
/// # Shapes
/// - `x`: `(N, C_in, H, W)`, `w`: `(C_out, C_in, kH, kW)`, `bias`: `(C_out)`
/// - output: `(N, C_out, H_o, W_o)`
pub fn conv2d_im2col(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    const OP: &str = "conv2d";
    let (n, co, g) = conv2d_geom(OP, x, w, padding, stride, dilation)?;
    let (c, [_, h, wd]) = (g.c, g.inp);
    let x5 = x.reshape((n, c, 1, h, wd))?;
    let cols = pointwise_cols(&x5, &g)?.map_or_else(|| vol2col(&x5, &g), Ok)?;
    let w2 = w.reshape((co, c * g.kvol()))?;
    let [_, oh, ow] = g.out;
    let y = weight_matmul(&w2, &cols)?.reshape((n, co, oh, ow))?;
    add_channel_bias(OP, &y, bias)
}

/// 2D transposed convolution (PyTorch's `conv_transpose2d`, groups = 1).
///
/// When the kernel equals the stride and there is no padding, output
/// padding or dilation (the 2× upsampling in Mask R-CNN's mask head), every
/// input pixel writes its own `k×k` output block, so the op is one gemm and
/// a pixel shuffle: `(C_out·k·k, C_in) · (C_in, H·W)`, then a permutation.
/// Every other configuration goes to candle's `conv_transpose2d`. On the
/// mask head's shape the gemm path takes 1.45 ms forward against candle's
/// 1.71, and 4.1 ms forward plus backward against 8.7
/// (`cargo bench -p nn-ops --bench nn_ops -- conv_transpose2d`). Both agree
/// to float rounding and are differentiable in `x`, `w` and `bias`.
///
/// # Shapes
/// - `x`: `(N, C_in, H, W)`, `w`: `(C_in, C_out, kH, kW)` (PyTorch's layout),
///   `bias`: `(C_out)`
/// - output: `(N, C_out, H_o, W_o)`, `H_o = (H − 1)·stride − 2·padding +
///   dilation·(kH − 1) + output_padding + 1`, likewise `W_o`.
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    output_padding: usize,
    stride: usize,
    dilation: usize,
) -> Result<Tensor> {
    const OP: &str = "conv_transpose2d";
    let ([n, c, h, wd], [_, co, kh, kw]) = dims_2d(OP, x, w, 0)?;
    let patch = kh == stride && kw == stride && padding == 0 && output_padding == 0;
    let y = if patch && dilation == 1 {
        let wt = w.reshape((c, co * kh * kw))?.t()?;
        let cols = weight_matmul(&wt, &x.reshape((n, c, h * wd))?)?;
        cols.reshape((n, co, kh, kw, h, wd))?
            .permute((0, 1, 4, 2, 5, 3))?
            .reshape((n, co, h * kh, wd * kw))?
    } else {
        x.conv_transpose2d(w, padding, output_padding, stride, dilation)?
    };
    add_channel_bias(OP, &y, bias)
}

/// Which implementation [`conv2d`] uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Conv2dAlgo {
    /// Full im2col plus one gemm ([`conv2d_im2col`]) on the CPU, candle's
    /// conv2d elsewhere. The default: in the benchmark in `docs/nn-ops.md`
    /// its forward beats candle 0.11's CPU conv2d at every detector layer
    /// shape (4× over the backbone), its forward+backward wins or ties at
    /// every layer but the 7×7 stem, and candle's backward fails outright
    /// on shapes whose H and W need different output paddings.
    #[default]
    Auto,
    /// Always [`conv2d_im2col`].
    Im2col,
    /// Always candle's `Tensor::conv2d`.
    Candle,
}

/// 2D convolution that picks the faster implementation (see [`Conv2dAlgo`]).
///
/// # Shapes
/// As [`conv2d_im2col`].
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
    dilation: usize,
    algo: Conv2dAlgo,
) -> Result<Tensor> {
    let im2col = match algo {
        Conv2dAlgo::Auto => x.device().is_cpu(),
        Conv2dAlgo::Im2col => true,
        Conv2dAlgo::Candle => false,
    };
    if im2col {
        conv2d_im2col(x, w, bias, padding, stride, dilation)
    } else {
        let y = x.conv2d(w, padding, stride, dilation, 1)?;
        add_channel_bias("conv2d", &y, bias)
    }
}

/// Convolution hyper-parameters shared by [`Conv3d`], [`ConvTranspose3d`] and [`Conv2d`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvConfig {
    /// Zero padding on every side of every spatial axis. Default 0.
    pub padding: usize,
    /// Stride along every spatial axis. Default 1.
    pub stride: usize,
    /// Dilation along every spatial axis. Default 1.
    pub dilation: usize,
    /// Extra size on one side of the output (transposed convs only; must be
    /// below `stride`). Default 0.
    pub output_padding: usize,
    /// Whether the layer has a bias. Default true.
    pub bias: bool,
}

impl Default for ConvConfig {
    fn default() -> Self {
        Self {
            padding: 0,
            stride: 1,
            dilation: 1,
            output_padding: 0,
            bias: true,
        }
    }
}

/// Weight (Kaiming-normal, as candle-nn's convs) and optional bias
/// (uniform ±1/√fan_in) from `vb` under the names `weight` and `bias`.
fn weight_and_bias(
    shape: Vec<usize>,
    fan_in: usize,
    out_channels: usize,
    with_bias: bool,
    vb: &VarBuilder,
) -> Result<(Tensor, Option<Tensor>)> {
    let w = vb.get_with_hints(shape, "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
    let b = if with_bias {
        let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
        Some(vb.get_with_hints(
            out_channels,
            "bias",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?)
    } else {
        None
    };
    Ok((w, b))
}

/// A 3D convolution layer.
///
/// # Shapes
/// `(N, in_channels, D, H, W)` → `(N, out_channels, D_o, H_o, W_o)`, see [`conv3d`].
/// Checkpoint keys: `weight` `(out, in, k, k, k)` and `bias` `(out)`.
#[derive(Clone, Debug)]
pub struct Conv3d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: ConvConfig,
}

impl Conv3d {
    /// A layer with a cubic `kernel`, its parameters from `vb`.
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        cfg: ConvConfig,
        vb: VarBuilder,
    ) -> Result<Self> {
        let fan_in = in_channels * kernel.pow(3);
        let (weight, bias) = weight_and_bias(
            vec![out_channels, in_channels, kernel, kernel, kernel],
            fan_in,
            out_channels,
            cfg.bias,
            &vb,
        )?;
        Ok(Self { weight, bias, cfg })
    }

    /// A layer from explicit tensors (weight `(out, in, kD, kH, kW)`).
    pub fn from_tensors(weight: Tensor, bias: Option<Tensor>, cfg: ConvConfig) -> Self {
        Self { weight, bias, cfg }
    }

    /// The weight `(out, in, kD, kH, kW)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `(out)`, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &ConvConfig {
        &self.cfg
    }
}

impl Module for Conv3d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        conv3d(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.stride,
            self.cfg.dilation,
        )
    }
}

/// A 3D transposed convolution layer.
///
/// # Shapes
/// `(N, in_channels, D, H, W)` → `(N, out_channels, D_o, H_o, W_o)`, see
/// [`conv_transpose3d`]. Checkpoint keys: `weight` `(in, out, k, k, k)` and
/// `bias` `(out)`.
#[derive(Clone, Debug)]
pub struct ConvTranspose3d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: ConvConfig,
}

impl ConvTranspose3d {
    /// A layer with a cubic `kernel`, its parameters from `vb`.
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        cfg: ConvConfig,
        vb: VarBuilder,
    ) -> Result<Self> {
        let fan_in = out_channels * kernel.pow(3);
        let (weight, bias) = weight_and_bias(
            vec![in_channels, out_channels, kernel, kernel, kernel],
            fan_in,
            out_channels,
            cfg.bias,
            &vb,
        )?;
        Ok(Self { weight, bias, cfg })
    }

    /// A layer from explicit tensors (weight `(in, out, kD, kH, kW)`).
    pub fn from_tensors(weight: Tensor, bias: Option<Tensor>, cfg: ConvConfig) -> Self {
        Self { weight, bias, cfg }
    }

    /// The weight `(in, out, kD, kH, kW)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `(out)`, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Stride, padding, dilation and output padding.
    pub fn config(&self) -> &ConvConfig {
        &self.cfg
    }
}

impl Module for ConvTranspose3d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        conv_transpose3d(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.output_padding,
            self.cfg.stride,
            self.cfg.dilation,
        )
    }
}

impl ConvTranspose3d {
    /// The same map as `forward` through [`crate::conv_transpose3d_eval`]: one sample per
    /// task, for inference on batches of small inputs. Records no gradient.
    pub fn forward_eval(&self, xs: &Tensor) -> Result<Tensor> {
        crate::conv_transpose3d_eval(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.output_padding,
            self.cfg.stride,
            self.cfg.dilation,
        )
    }
}

/// A 2D transposed convolution layer ([`conv_transpose2d`]), a drop-in for
/// `candle_nn::ConvTranspose2d` (groups = 1) with the same checkpoint keys:
/// `weight` `(in, out, k, k)` and `bias` `(out)`.
///
/// # Shapes
/// `(N, in_channels, H, W)` → `(N, out_channels, H_o, W_o)`.
#[derive(Clone, Debug)]
pub struct ConvTranspose2d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: ConvConfig,
}

impl ConvTranspose2d {
    /// A layer with a square `kernel`, its parameters from `vb`.
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        cfg: ConvConfig,
        vb: VarBuilder,
    ) -> Result<Self> {
        let (weight, bias) = weight_and_bias(
            vec![in_channels, out_channels, kernel, kernel],
            out_channels * kernel * kernel,
            out_channels,
            cfg.bias,
            &vb,
        )?;
        Ok(Self { weight, bias, cfg })
    }

    /// The weight `(in, out, kH, kW)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `(out)`, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }
}

impl Module for ConvTranspose2d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        conv_transpose2d(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.output_padding,
            self.cfg.stride,
            self.cfg.dilation,
        )
    }
}

impl ConvTranspose2d {
    /// The same map as `forward` through [`crate::conv_transpose2d_eval`]: one sample per
    /// task, for inference on batches of small inputs. Records no gradient.
    pub fn forward_eval(&self, xs: &Tensor) -> Result<Tensor> {
        crate::conv_transpose2d_eval(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.output_padding,
            self.cfg.stride,
            self.cfg.dilation,
        )
    }
}

/// A 2D convolution layer on the fast path ([`conv2d`] with [`Conv2dAlgo::Auto`]).
///
/// A drop-in for `candle_nn::Conv2d` (groups = 1) with the same checkpoint
/// keys: `weight` `(out, in, k, k)` and `bias` `(out)`.
///
/// # Shapes
/// `(N, in_channels, H, W)` → `(N, out_channels, H_o, W_o)`.
#[derive(Clone, Debug)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: ConvConfig,
    algo: Conv2dAlgo,
}

impl Conv2d {
    /// A layer with a square `kernel`, its parameters from `vb`.
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        cfg: ConvConfig,
        vb: VarBuilder,
    ) -> Result<Self> {
        let fan_in = in_channels * kernel * kernel;
        let (weight, bias) = weight_and_bias(
            vec![out_channels, in_channels, kernel, kernel],
            fan_in,
            out_channels,
            cfg.bias,
            &vb,
        )?;
        Ok(Self {
            weight,
            bias,
            cfg,
            algo: Conv2dAlgo::Auto,
        })
    }

    /// The same layer with another implementation.
    pub fn with_algo(mut self, algo: Conv2dAlgo) -> Self {
        self.algo = algo;
        self
    }

    /// The weight `(out, in, kH, kW)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `(out)`, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }
}

impl Module for Conv2d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        conv2d(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.stride,
            self.cfg.dilation,
            self.algo,
        )
    }
}

impl Conv2d {
    /// The same map as `forward` through [`crate::conv2d_image_eval`]: each
    /// image split into bands of rows over the threads, for inference on
    /// whole images. Records no gradient.
    pub fn forward_image_eval(&self, xs: &Tensor) -> Result<Tensor> {
        crate::conv2d_image_eval(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.stride,
            self.cfg.dilation,
        )
    }

    /// The same map as `forward` through [`crate::conv2d_eval`]: one sample per
    /// task, for inference on batches of small inputs. Records no gradient.
    pub fn forward_eval(&self, xs: &Tensor) -> Result<Tensor> {
        crate::conv2d_eval(
            xs,
            &self.weight,
            self.bias.as_ref(),
            self.cfg.padding,
            self.cfg.stride,
            self.cfg.dilation,
        )
    }
}
