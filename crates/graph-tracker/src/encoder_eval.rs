//! The voxel encoder for inference, as plain loops over one grid at a time.
//!
//! [`VoxelEncoder`](crate::model::VoxelEncoder)'s candle path runs each
//! layer over a batch: im2col columns (1 MB per grid for the first conv),
//! one matmul per layer, and a tensor per activation. The grids are small
//! and the layers narrow (1→4→8→16 channels), so most of that time is data
//! movement and dispatch, not arithmetic. Here every grid goes through the
//! whole encoder in one rayon task, in buffers the task reuses:
//!
//! - activations are stored channels-last (`z, y, x, c`) with the next
//!   layer's zero padding around them, so an output voxel reads, for each
//!   of the `k²` kernel rows, one contiguous run of `k·C_in` inputs;
//! - each output voxel accumulates all its output channels at once in a
//!   fixed-size array (`C_out` of 4, 8, 16 or 32), which the compiler
//!   keeps in vector registers;
//! - the first linear layer's weights are permuted once to the
//!   channels-last flattening, so no transpose is needed.
//!
//! Same function as the candle path (to float rounding: the sums are taken
//! in another order), no gradient. Each grid is computed by one task in a
//! fixed order, so the result does not depend on the thread count.

use rayon::prelude::*;

/// One strided 3D convolution, weights packed as `[a][b][e][c_in][c_out]`.
#[derive(Clone, Debug)]
pub(crate) struct PackedConv {
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    pub cin: usize,
    pub cout: usize,
    /// Input side (cubic), before padding.
    pub inp: usize,
    /// Output side.
    pub out: usize,
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

impl PackedConv {
    /// Packs a candle-layout weight `(c_out, c_in, k, k, k)` (row-major).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        w: &[f32],
        b: Option<Vec<f32>>,
        cout: usize,
        cin: usize,
        k: usize,
        stride: usize,
        pad: usize,
        inp: usize,
    ) -> Self {
        let mut packed = vec![0f32; w.len()];
        for o in 0..cout {
            for c in 0..cin {
                for t in 0..k * k * k {
                    packed[(t * cin + c) * cout + o] = w[(o * cin + c) * k * k * k + t];
                }
            }
        }
        Self {
            k,
            stride,
            pad,
            cin,
            cout,
            inp,
            out: (inp + 2 * pad - k) / stride + 1,
            w: packed,
            b: b.unwrap_or_else(|| vec![0.0; cout]),
        }
    }

    /// Side of this layer's padded input buffer.
    fn padded(&self) -> usize {
        self.inp + 2 * self.pad
    }
}

/// The whole encoder, packed for [`PackedEncoder::encode`].
#[derive(Clone, Debug)]
pub(crate) struct PackedEncoder {
    pub convs: Vec<PackedConv>,
    /// First linear layer, `(hidden, flat)` with the columns permuted to
    /// the channels-last flattening of the last conv's output.
    pub fc1_w: Vec<f32>,
    pub fc1_b: Vec<f32>,
    /// Second linear layer, `(node_dim, hidden)`.
    pub fc2_w: Vec<f32>,
    pub fc2_b: Vec<f32>,
    pub slope: f32,
}

impl PackedEncoder {
    /// Permutes candle's `(hidden, C·R³)` channels-first columns of the
    /// first linear layer to channels-last.
    pub fn permute_fc1(w: &[f32], hidden: usize, c: usize, r: usize) -> Vec<f32> {
        let flat = c * r * r * r;
        let mut out = vec![0f32; w.len()];
        for h in 0..hidden {
            for ch in 0..c {
                for v in 0..r * r * r {
                    out[h * flat + v * c + ch] = w[h * flat + ch * r * r * r + v];
                }
            }
        }
        out
    }

    fn hidden(&self) -> usize {
        self.fc1_b.len()
    }

    /// Output width (node_dim).
    pub fn out_dim(&self) -> usize {
        self.fc2_b.len()
    }

    /// Embeddings of `grids` (each the first layer's `inp³` values, `z`
    /// slowest; with no conv layer, fc1's inputs), row-major
    /// `(grids.len(), out_dim)`. Callers check the grid lengths.
    pub fn encode(&self, grids: &[&[f32]]) -> Vec<f32> {
        let d = self.out_dim();
        let mut out = vec![0f32; grids.len() * d];
        out.par_chunks_mut(d.max(1))
            .zip(grids.par_iter())
            .for_each_init(|| self.scratch(), |s, (o, g)| self.encode_one(g, s, o));
        out
    }

    /// A task's buffers, zeroed once: the paddings are never written.
    fn scratch(&self) -> Scratch {
        Scratch {
            inputs: self
                .convs
                .iter()
                .map(|l| vec![0f32; l.padded().pow(3) * l.cin])
                .collect(),
            last: vec![0f32; self.convs.last().map_or(0, |l| l.out.pow(3) * l.cout)],
            hidden: vec![0f32; self.hidden()],
        }
    }

    /// One grid through the encoder, compiled for AVX2 where the CPU has
    /// it. Both versions take the same operations in the same order (no
    /// fused multiply-add), so they give the same bits.
    fn encode_one(&self, grid: &[f32], s: &mut Scratch, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            #[allow(unsafe_code)]
            // SAFETY: the CPU supports AVX2 (checked just above), which is
            // all that calling a function compiled for it requires.
            unsafe {
                self.encode_one_avx2(grid, s, out);
            }
            return;
        }
        self.encode_one_body(grid, s, out);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn encode_one_avx2(&self, grid: &[f32], s: &mut Scratch, out: &mut [f32]) {
        self.encode_one_body(grid, s, out);
    }

    #[inline(always)]
    fn encode_one_body(&self, grid: &[f32], s: &mut Scratch, out: &mut [f32]) {
        // The grid into the first buffer's interior (its border stays 0).
        if let (Some(l), Some(buf)) = (self.convs.first(), s.inputs.first_mut()) {
            let (p, n, pad) = (l.padded(), l.inp, l.pad);
            // One channel (checked when packing), so rows are contiguous.
            for z in 0..n {
                for y in 0..n {
                    let src = &grid[(z * n + y) * n..][..n];
                    let row = ((z + pad) * p + y + pad) * p + pad;
                    buf[row..row + n].copy_from_slice(src);
                }
            }
        }
        for (i, l) in self.convs.iter().enumerate() {
            let (head, tail) = s.inputs.split_at_mut(i + 1);
            match (tail.first_mut(), self.convs.get(i + 1)) {
                (Some(next), Some(n)) => conv(l, &head[i], next, n.pad, self.slope),
                _ => conv(l, &head[i], &mut s.last, 0, self.slope),
            }
        }
        // Without conv layers the grid itself is fc1's input (one channel,
        // so channels-last is the grid's own order).
        let x = if self.convs.is_empty() { grid } else { &s.last };
        dense(&self.fc1_w, &self.fc1_b, x, &mut s.hidden, self.slope);
        dense(&self.fc2_w, &self.fc2_b, &s.hidden, out, self.slope);
    }
}

/// A rayon task's buffers for [`PackedEncoder::encode`]: each conv's
/// padded channels-last input, the last conv's output, fc1's output.
struct Scratch {
    inputs: Vec<Vec<f32>>,
    last: Vec<f32>,
    hidden: Vec<f32>,
}

#[inline(always)]
fn leaky(v: f32, slope: f32) -> f32 {
    if v < 0.0 {
        v * slope
    } else {
        v
    }
}

/// `y = leaky(W x + b)`, `W` `(y.len(), x.len())` row-major; each dot
/// product in eight partial sums, so that it vectorises.
#[inline(always)]
fn dense(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32], slope: f32) {
    let n = x.len();
    for (j, yv) in y.iter_mut().enumerate() {
        let row = &w[j * n..][..n];
        let mut acc = [0f32; 8];
        let (rc, xc) = (row.chunks_exact(8), x.chunks_exact(8));
        let (rr, xr) = (rc.remainder(), xc.remainder());
        for (r, v) in rc.zip(xc) {
            for t in 0..8 {
                acc[t] += r[t] * v[t];
            }
        }
        let mut s = acc.iter().sum::<f32>();
        for (r, v) in rr.iter().zip(xr) {
            s += r * v;
        }
        *yv = leaky(s + b[j], slope);
    }
}

/// One conv layer with the leaky ReLU, from `x` (padded, channels-last)
/// into `y` (channels-last, padded by `out_pad`).
#[inline(always)]
fn conv(l: &PackedConv, x: &[f32], y: &mut [f32], out_pad: usize, slope: f32) {
    match l.cout {
        4 => conv_fixed::<4, 8>(l, x, y, out_pad, slope),
        8 => conv_fixed::<8, 4>(l, x, y, out_pad, slope),
        16 => conv_fixed::<16, 4>(l, x, y, out_pad, slope),
        32 => conv_fixed::<32, 2>(l, x, y, out_pad, slope),
        _ => conv_any(l, x, y, out_pad, slope),
    }
}

/// [`conv`] for `CO` output channels, `B` output voxels along `x` at a
/// time: their accumulators are independent, so the additions overlap
/// instead of waiting on one another, and each weight is loaded once for
/// the `B`. Every output still sums its bias, then its taps in order.
#[inline(always)]
fn conv_fixed<const CO: usize, const B: usize>(
    l: &PackedConv,
    x: &[f32],
    y: &mut [f32],
    out_pad: usize,
    slope: f32,
) {
    let o = l.out;
    let yp = o + 2 * out_pad;
    for oz in 0..o {
        for oy in 0..o {
            let mut ox = 0;
            while ox + B <= o {
                conv_block::<CO, B>(l, x, y, [oz, oy, ox], out_pad, yp, slope);
                ox += B;
            }
            while ox < o {
                conv_block::<CO, 1>(l, x, y, [oz, oy, ox], out_pad, yp, slope);
                ox += 1;
            }
        }
    }
}

/// Outputs `[oz, oy, ox .. ox + B]` of [`conv_fixed`].
#[inline(always)]
fn conv_block<const CO: usize, const B: usize>(
    l: &PackedConv,
    x: &[f32],
    y: &mut [f32],
    [oz, oy, ox]: [usize; 3],
    out_pad: usize,
    yp: usize,
    slope: f32,
) {
    let (k, s, ci) = (l.k, l.stride, l.cin);
    let p = l.padded();
    let seg = k * ci;
    let step = s * ci;
    let mut acc = [[0f32; CO]; B];
    for a in acc.iter_mut() {
        a.copy_from_slice(&l.b[..CO]);
    }
    for a in 0..k {
        for b in 0..k {
            let base = (((s * oz + a) * p + s * oy + b) * p + s * ox) * ci;
            let xs = &x[base..base + (B - 1) * step + seg];
            let ws = &l.w[(a * k + b) * seg * CO..][..seg * CO];
            for (j, wv) in ws.chunks_exact(CO).enumerate() {
                let Ok(wv) = <&[f32; CO]>::try_from(wv) else {
                    continue;
                };
                for (q, aq) in acc.iter_mut().enumerate() {
                    let xv = xs[q * step + j];
                    for c in 0..CO {
                        aq[c] += xv * wv[c];
                    }
                }
            }
        }
    }
    for (q, aq) in acc.iter().enumerate() {
        let at = (((oz + out_pad) * yp + oy + out_pad) * yp + ox + q + out_pad) * CO;
        for (dst, &v) in y[at..at + CO].iter_mut().zip(aq) {
            *dst = leaky(v, slope);
        }
    }
}

#[inline(always)]
fn conv_any(l: &PackedConv, x: &[f32], y: &mut [f32], out_pad: usize, slope: f32) {
    let (k, s, ci, co, o) = (l.k, l.stride, l.cin, l.cout, l.out);
    let p = l.padded();
    let seg = k * ci;
    let yp = o + 2 * out_pad;
    let mut acc = vec![0f32; co];
    for oz in 0..o {
        for oy in 0..o {
            for ox in 0..o {
                acc.copy_from_slice(&l.b);
                for a in 0..k {
                    for b in 0..k {
                        let base = (((s * oz + a) * p + s * oy + b) * p + s * ox) * ci;
                        for (j, &xv) in x[base..base + seg].iter().enumerate() {
                            let wv = &l.w[((a * k + b) * seg + j) * co..][..co];
                            for (av, &w) in acc.iter_mut().zip(wv) {
                                *av += xv * w;
                            }
                        }
                    }
                }
                let at = (((oz + out_pad) * yp + oy + out_pad) * yp + ox + out_pad) * co;
                for (dst, &v) in y[at..at + co].iter_mut().zip(&acc) {
                    *dst = leaky(v, slope);
                }
            }
        }
    }
}
