//! vol2col / col2vol: the data movement behind the gemm convolutions.
//!
//! `vol2col` turns a volume `(N, C, D, H, W)` into columns
//! `(N, C·kd·kh·kw, Do·Ho·Wo)`, row `((c·kd + a)·kh + b)·kw + e` holding the
//! input sample under kernel tap `(a, b, e)` for every output position, so a
//! convolution is one matmul with the weight reshaped to `(C_out, C·K)`.
//! `col2vol` is its exact adjoint (scatter-add back into the volume); each is
//! the other's backward pass. 2D convolutions use the same code with `D = 1`.
//!
//! On the CPU both are `CustomOp1`s written in plain Rust and parallelised
//! with rayon over output rows (vol2col) or output depth slices (col2vol):
//! every output element is written by exactly one task in a fixed order, so
//! the results do not depend on the thread count. On other devices they are
//! composed from candle ops (`narrow`, `reshape`, `stack`, `pad_with_zeros`),
//! which autodiff handles on its own.

use crate::error::bail_shape;
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// The geometry shared by a convolution and its transposed twin.
///
/// `inp` is the volume side (the conv input, the transposed conv output),
/// `out` the column side (the conv output, the transposed conv input).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ColGeom {
    pub c: usize,
    pub inp: [usize; 3],
    pub k: [usize; 3],
    pub stride: [usize; 3],
    pub pad: [usize; 3],
    pub dil: [usize; 3],
    pub out: [usize; 3],
}

impl ColGeom {
    /// Geometry of a convolution of a `(·, c, inp)` volume; `op` names the
    /// caller in errors.
    pub fn new(
        op: &'static str,
        c: usize,
        inp: [usize; 3],
        k: [usize; 3],
        stride: [usize; 3],
        pad: [usize; 3],
        dil: [usize; 3],
    ) -> Result<Self> {
        let mut out = [0; 3];
        for ax in 0..3 {
            if k[ax] == 0 || stride[ax] == 0 || dil[ax] == 0 {
                bail_shape!(
                    op,
                    "kernel {k:?}, stride {stride:?} and dilation {dil:?} must be positive"
                );
            }
            let extent = dil[ax] * (k[ax] - 1) + 1;
            let padded = inp[ax] + 2 * pad[ax];
            if padded < extent {
                bail_shape!(
                    op,
                    "input spatial size {inp:?} with padding {pad:?} is smaller than the \
                     dilated kernel {k:?} (dilation {dil:?})"
                );
            }
            out[ax] = (padded - extent) / stride[ax] + 1;
        }
        Ok(Self {
            c,
            inp,
            k,
            stride,
            pad,
            dil,
            out,
        })
    }

    /// Kernel taps per channel.
    pub fn kvol(&self) -> usize {
        self.k.iter().product()
    }

    /// Output positions.
    pub fn lvol(&self) -> usize {
        self.out.iter().product()
    }

    /// Volume voxels per channel.
    pub fn ivol(&self) -> usize {
        self.inp.iter().product()
    }

    /// Whether the columns are the volume itself (a 1×1×1 kernel, stride 1,
    /// no padding): `C·K = C` rows and `L` = the volume's voxels.
    pub fn is_pointwise(&self) -> bool {
        self.k == [1; 3] && self.stride == [1; 3] && self.pad == [0; 3]
    }
}

/// Output indices `o` in `lo..hi` whose input index `o·s + off − p` lies in
/// `0..len`.
fn valid_range(out_len: usize, s: usize, p: usize, off: usize, len: usize) -> (usize, usize) {
    let lo = if off >= p { 0 } else { (p - off).div_ceil(s) };
    if len + p <= off {
        return (0, 0);
    }
    let hi = ((len - 1 + p - off) / s + 1).min(out_len);
    (lo.min(hi), hi)
}

/// Input index for output index `o` and kernel offset `off`, if in range.
#[inline]
fn in_index(o: usize, s: usize, p: usize, off: usize, len: usize) -> Option<usize> {
    let i = (o * s + off).checked_sub(p)?;
    (i < len).then_some(i)
}

fn vol2col_cpu<T: Copy + Default + Send + Sync>(src: &[T], n: usize, g: &ColGeom) -> Vec<T> {
    let (kv, l, iv) = (g.kvol(), g.lvol(), g.ivol());
    let mut dst = vec![T::default(); n * g.c * kv * l];
    if dst.is_empty() {
        return dst;
    }
    dst.par_chunks_mut(l)
        .enumerate()
        .for_each(|(row_idx, row)| {
            let nc = row_idx / kv;
            vol2col_row(row, &src[nc * iv..(nc + 1) * iv], row_idx % kv, g);
        });
    dst
}

/// One row of the columns: the samples of one channel's volume `plane`
/// under kernel tap `tap`, for every output position. Writes the in-range
/// positions only: `row` must hold zeros (the padding) on entry.
pub(crate) fn vol2col_row<T: Copy>(row: &mut [T], plane: &[T], tap: usize, g: &ColGeom) {
    let [_, ih_len, iw_len] = g.inp;
    let [kd, kh, kw] = g.k;
    let [od_len, oh_len, ow_len] = g.out;
    let (a, b, e) = (tap / (kh * kw), (tap / kw) % kh, tap % kw);
    debug_assert!(a < kd);
    let (off_d, off_h, off_w) = (a * g.dil[0], b * g.dil[1], e * g.dil[2]);
    let (wlo, whi) = valid_range(ow_len, g.stride[2], g.pad[2], off_w, iw_len);
    if wlo >= whi {
        return;
    }
    let sw = g.stride[2];
    for od in 0..od_len {
        let Some(id) = in_index(od, g.stride[0], g.pad[0], off_d, g.inp[0]) else {
            continue;
        };
        for oh in 0..oh_len {
            let Some(ih) = in_index(oh, g.stride[1], g.pad[1], off_h, ih_len) else {
                continue;
            };
            let seg = &mut row[(od * oh_len + oh) * ow_len..][..ow_len];
            let base = (id * ih_len + ih) * iw_len + wlo * sw + off_w - g.pad[2];
            if sw == 1 {
                seg[wlo..whi].copy_from_slice(&plane[base..base + (whi - wlo)]);
            } else {
                for (j, v) in seg[wlo..whi].iter_mut().enumerate() {
                    *v = plane[base + j * sw];
                }
            }
        }
    }
}

/// Like [`vol2col_row`] for a 2D geometry (depth 1), restricted to the
/// output rows `oh0..oh1`: output position `(oh, ow)` goes to
/// `row[(oh − oh0)·W_o + ow]`. Writes the in-range positions only: `row`
/// must hold zeros (the padding) on entry.
pub(crate) fn im2col_band_row<T: Copy>(
    row: &mut [T],
    plane: &[T],
    tap: usize,
    g: &ColGeom,
    (oh0, oh1): (usize, usize),
) {
    let [_, ih_len, iw_len] = g.inp;
    let [_, kh, kw] = g.k;
    let ow_len = g.out[2];
    debug_assert!(g.k[0] == 1 && g.out[0] == 1 && tap < kh * kw);
    let (b, e) = (tap / kw, tap % kw);
    let (off_h, off_w) = (b * g.dil[1], e * g.dil[2]);
    let (wlo, whi) = valid_range(ow_len, g.stride[2], g.pad[2], off_w, iw_len);
    if wlo >= whi {
        return;
    }
    let sw = g.stride[2];
    for oh in oh0..oh1 {
        let Some(ih) = in_index(oh, g.stride[1], g.pad[1], off_h, ih_len) else {
            continue;
        };
        let seg = &mut row[(oh - oh0) * ow_len..][..ow_len];
        let base = ih * iw_len + wlo * sw + off_w - g.pad[2];
        if sw == 1 {
            seg[wlo..whi].copy_from_slice(&plane[base..base + (whi - wlo)]);
        } else {
            for (j, v) in seg[wlo..whi].iter_mut().enumerate() {
                *v = plane[base + j * sw];
            }
        }
    }
}

fn col2vol_cpu<T>(src: &[T], n: usize, g: &ColGeom) -> Vec<T>
where
    T: Copy + Default + Send + Sync + std::ops::AddAssign,
{
    let (kv, l) = (g.kvol(), g.lvol());
    let id_len = g.inp[0];
    let slab = g.inp[1] * g.inp[2];
    let mut dst = vec![T::default(); n * g.c * id_len * slab];
    if dst.is_empty() {
        return dst;
    }
    dst.par_chunks_mut(slab)
        .enumerate()
        .for_each(|(slab_idx, out)| {
            let nc = slab_idx / id_len;
            let block = &src[nc * kv * l..(nc + 1) * kv * l];
            col2vol_slab(out, block, slab_idx % id_len, g);
        });
    dst
}

/// Adds into `out`, the depth slice `id` of one channel's volume, every
/// column entry of `block` (that channel's `K × L` columns) that lands on it.
pub(crate) fn col2vol_slab<T>(out: &mut [T], block: &[T], id: usize, g: &ColGeom)
where
    T: Copy + std::ops::AddAssign,
{
    let l = g.lvol();
    let [_, ih_len, iw_len] = g.inp;
    let [kd, kh, kw] = g.k;
    let [od_len, oh_len, ow_len] = g.out;
    let sw = g.stride[2];
    for a in 0..kd {
        // Output depth od with od·sd + a·dd − pd = id.
        let Some(t) = (id + g.pad[0]).checked_sub(a * g.dil[0]) else {
            continue;
        };
        if t % g.stride[0] != 0 || t / g.stride[0] >= od_len {
            continue;
        }
        let od = t / g.stride[0];
        for b in 0..kh {
            let off_h = b * g.dil[1];
            for e in 0..kw {
                let off_w = e * g.dil[2];
                let (wlo, whi) = valid_range(ow_len, sw, g.pad[2], off_w, iw_len);
                if wlo >= whi {
                    continue;
                }
                let row = &block[((a * kh + b) * kw + e) * l..][..l];
                for oh in 0..oh_len {
                    let Some(ih) = in_index(oh, g.stride[1], g.pad[1], off_h, ih_len) else {
                        continue;
                    };
                    let seg = &row[(od * oh_len + oh) * ow_len..][..ow_len];
                    let base = ih * iw_len + wlo * sw + off_w - g.pad[2];
                    if sw == 1 {
                        for (d, s) in out[base..base + (whi - wlo)].iter_mut().zip(&seg[wlo..whi]) {
                            *d += *s;
                        }
                    } else {
                        for (j, s) in seg[wlo..whi].iter().enumerate() {
                            out[base + j * sw] += *s;
                        }
                    }
                }
            }
        }
    }
}

pub(crate) fn contiguous_slice<'a, T>(op: &'static str, v: &'a [T], l: &Layout) -> Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((start, end)) => Ok(&v[start..end]),
        None => bail_shape!(op, "expects a contiguous input, got layout {l:?}"),
    }
}

/// The CPU vol2col op: `(N, C, D, H, W)` → `(N, C·K, L)`.
struct Vol2Col(ColGeom);

impl CustomOp1 for Vol2Col {
    fn name(&self) -> &'static str {
        "vol2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = &self.0;
        let n = l.dims()[0];
        let shape = Shape::from((n, g.c * g.kvol(), g.lvol()));
        let out = match s {
            CpuStorage::F32(v) => {
                CpuStorage::F32(vol2col_cpu(contiguous_slice("vol2col", v, l)?, n, g))
            }
            CpuStorage::F64(v) => {
                CpuStorage::F64(vol2col_cpu(contiguous_slice("vol2col", v, l)?, n, g))
            }
            other => bail_shape!("vol2col", "unsupported dtype {:?}", other.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        col2vol(grad_res, &self.0).map(Some)
    }
}

/// The CPU col2vol op: `(N, C·K, L)` → `(N, C, D, H, W)`.
struct Col2Vol(ColGeom);

impl CustomOp1 for Col2Vol {
    fn name(&self) -> &'static str {
        "col2vol"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = &self.0;
        let n = l.dims()[0];
        let [d, h, w] = g.inp;
        let shape = Shape::from((n, g.c, d, h, w));
        let out = match s {
            CpuStorage::F32(v) => {
                CpuStorage::F32(col2vol_cpu(contiguous_slice("col2vol", v, l)?, n, g))
            }
            CpuStorage::F64(v) => {
                CpuStorage::F64(col2vol_cpu(contiguous_slice("col2vol", v, l)?, n, g))
            }
            other => bail_shape!("col2vol", "unsupported dtype {:?}", other.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        vol2col(grad_res, &self.0).map(Some)
    }
}

/// `(N, C, D, H, W)` → `(N, C·K, L)`, differentiable, on any device.
pub(crate) fn vol2col(x: &Tensor, g: &ColGeom) -> Result<Tensor> {
    check_dims("vol2col", x, &[g.c, g.inp[0], g.inp[1], g.inp[2]])?;
    if x.device().is_cpu() {
        x.contiguous()?.apply_op1(Vol2Col(*g))
    } else {
        vol2col_generic(x, g)
    }
}

/// `(N, C·K, L)` → `(N, C, D, H, W)`, differentiable, on any device.
pub(crate) fn col2vol(cols: &Tensor, g: &ColGeom) -> Result<Tensor> {
    check_dims("col2vol", cols, &[g.c * g.kvol(), g.lvol()])?;
    if cols.device().is_cpu() {
        cols.contiguous()?.apply_op1(Col2Vol(*g))
    } else {
        col2vol_generic(cols, g)
    }
}

fn check_dims(op: &'static str, x: &Tensor, tail: &[usize]) -> Result<()> {
    let dims = x.dims();
    if dims.len() != tail.len() + 1 || &dims[1..] != tail {
        bail_shape!(op, "expected shape (N, {tail:?}), got {:?}", x.shape());
    }
    Ok(())
}

/// Every `s`-th of the `len` elements of `dim` starting at `start`
/// (the tensor must hold `start + len·s` elements along `dim`).
fn strided_narrow(x: &Tensor, dim: usize, start: usize, len: usize, s: usize) -> Result<Tensor> {
    let t = x.narrow(dim, start, len * s)?;
    if s == 1 {
        return Ok(t);
    }
    let mut dims = t.dims().to_vec();
    dims[dim] = len;
    dims.insert(dim + 1, s);
    t.reshape(dims)?.narrow(dim + 1, 0, 1)?.squeeze(dim + 1)
}

/// vol2col from candle ops (the non-CPU path; also a test oracle).
pub(crate) fn vol2col_generic(x: &Tensor, g: &ColGeom) -> Result<Tensor> {
    let n = x.dim(0)?;
    let mut xp = x.clone();
    for ax in 0..3 {
        xp = xp.pad_with_zeros(2 + ax, g.pad[ax], g.pad[ax] + g.stride[ax])?;
    }
    let [kd, kh, kw] = g.k;
    let mut taps = Vec::with_capacity(g.kvol());
    for a in 0..kd {
        let ta = strided_narrow(&xp, 2, a * g.dil[0], g.out[0], g.stride[0])?;
        for b in 0..kh {
            let tb = strided_narrow(&ta, 3, b * g.dil[1], g.out[1], g.stride[1])?;
            for e in 0..kw {
                taps.push(strided_narrow(&tb, 4, e * g.dil[2], g.out[2], g.stride[2])?);
            }
        }
    }
    Tensor::stack(&taps, 2)?.reshape((n, g.c * g.kvol(), g.lvol()))
}

/// col2vol from candle ops (the non-CPU path; also a test oracle).
pub(crate) fn col2vol_generic(cols: &Tensor, g: &ColGeom) -> Result<Tensor> {
    let n = cols.dim(0)?;
    let [kd, kh, kw] = g.k;
    let [od, oh, ow] = g.out;
    let cols = cols.reshape((n, g.c, g.kvol(), od, oh, ow))?;
    let padded: Vec<usize> = (0..3)
        .map(|ax| g.inp[ax] + 2 * g.pad[ax] + g.stride[ax] + g.dil[ax] * g.k[ax])
        .collect();
    let mut acc: Option<Tensor> = None;
    for a in 0..kd {
        for b in 0..kh {
            for e in 0..kw {
                let tap = (a * kh + b) * kw + e;
                let mut t = cols.narrow(2, tap, 1)?.squeeze(2)?;
                for (ax, off) in [a, b, e].into_iter().enumerate() {
                    let dim = 2 + ax;
                    let s = g.stride[ax];
                    if s > 1 {
                        // Interleave s − 1 zeros after every element.
                        let mut dims = t.dims().to_vec();
                        dims[dim] *= s;
                        t = t
                            .unsqueeze(dim + 1)?
                            .pad_with_zeros(dim + 1, 0, s - 1)?
                            .reshape(dims)?;
                    }
                    let start = off * g.dil[ax];
                    let len = t.dim(dim)?;
                    t = t.pad_with_zeros(dim, start, padded[ax] - start - len)?;
                }
                acc = Some(match acc {
                    None => t,
                    Some(acc) => (acc + t)?,
                });
            }
        }
    }
    let mut v = match acc {
        Some(v) => v,
        None => bail_shape!("col2vol", "empty kernel {:?}", g.k),
    };
    for ax in 0..3 {
        v = v.narrow(2 + ax, g.pad[ax], g.inp[ax])?;
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    fn geoms() -> Vec<ColGeom> {
        let mut v = Vec::new();
        for k in [1, 3, 4] {
            for s in [1, 2] {
                for p in [0, 1] {
                    for dil in [1, 2] {
                        if let Ok(g) =
                            ColGeom::new("test", 2, [5, 6, 7], [k, k, k], [s; 3], [p; 3], [dil; 3])
                        {
                            v.push(g);
                        }
                    }
                }
            }
        }
        // Anisotropic, as used for 2D (D = 1).
        v.push(
            ColGeom::new(
                "test",
                3,
                [1, 6, 5],
                [1, 3, 2],
                [1, 2, 1],
                [0, 1, 0],
                [1, 1, 2],
            )
            .unwrap(),
        );
        v
    }

    #[test]
    fn cpu_matches_generic_and_is_adjoint() -> anyhow::Result<()> {
        let dev = Device::Cpu;
        for g in geoms() {
            let [d, h, w] = g.inp;
            let x = Tensor::randn(0f64, 1., (2, g.c, d, h, w), &dev)?;
            let fast = vol2col(&x, &g)?;
            let slow = vol2col_generic(&x, &g)?;
            let diff = (&fast - &slow)?.abs()?.max_all()?.to_scalar::<f64>()?;
            assert_eq!(diff, 0.0, "vol2col {g:?}");

            let y = Tensor::randn(0f64, 1., fast.shape(), &dev)?;
            let back = col2vol(&y, &g)?;
            let back_slow = col2vol_generic(&y, &g)?;
            let diff = (&back - &back_slow)?.abs()?.max_all()?.to_scalar::<f64>()?;
            assert!(diff < 1e-12, "col2vol {g:?}: {diff}");

            // <vol2col(x), y> = <x, col2vol(y)>
            let lhs = (&fast * &y)?.sum_all()?.to_scalar::<f64>()?;
            let rhs = (&x * &back)?.sum_all()?.to_scalar::<f64>()?;
            assert!(
                (lhs - rhs).abs() < 1e-9 * (1.0 + lhs.abs()),
                "{g:?}: {lhs} vs {rhs}"
            );
        }
        Ok(())
    }

    #[test]
    fn f32_supported_and_other_dtypes_rejected() -> anyhow::Result<()> {
        let g = ColGeom::new("test", 1, [3, 3, 3], [2; 3], [1; 3], [0; 3], [1; 3])?;
        let x = Tensor::ones((1, 1, 3, 3, 3), DType::F32, &Device::Cpu)?;
        assert_eq!(vol2col(&x, &g)?.dims(), &[1, 8, 8]);
        let x = x.to_dtype(DType::U32)?;
        let err = vol2col(&x, &g).unwrap_err().to_string();
        assert!(err.contains("vol2col"), "{err}");
        Ok(())
    }

    #[test]
    fn valid_range_brute_force() {
        for out in 0..6 {
            for s in 1..4 {
                for p in 0..3 {
                    for off in 0..5 {
                        for len in 1..7 {
                            let (lo, hi) = valid_range(out, s, p, off, len);
                            for o in 0..out {
                                let ok = in_index(o, s, p, off, len).is_some();
                                assert_eq!(ok, (lo..hi).contains(&o), "{out} {s} {p} {off} {len}");
                            }
                        }
                    }
                }
            }
        }
    }
}
