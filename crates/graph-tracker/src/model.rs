//! The message passing network, in candle.
//!
//! - Node encoder ([`VoxelEncoder`]): a 32³ occupancy grid through strided
//!   3D convolutions (32³ → 16³ → 8³ → 4³ with the default three layers of
//!   kernel 4, stride 2, padding 1), flattened, then two linear layers with
//!   leaky ReLU: a 16-d embedding.
//! - Edge encoder: an MLP from the 8 edge input features
//!   ([`crate::graph::EDGE_FEATURES`]) to a 12-d embedding `h_ij⁰`.
//! - `mp_steps` (4) message passing steps. Edge update:
//!   `h_ij ← MLP([h_i, h_j, h_ij⁰, h_ij])`. Node update:
//!   `h_i ← MLP([mean of h_ij over the edges incident to i (both directions), h_i])`.
//! - Edge classifier: an MLP from `h_ij` to one active/inactive logit,
//!   applied after every step from `classify_from` (2) on; training sums
//!   the loss over those steps, inference uses the last.
//!
//! Ablations: `use_geometry = false` replaces the node embeddings by zeros
//! (edge features only); `use_pose = false` zeroes the 7 pose components of
//! the edge input, keeping only Δframe (node features only).
//!
//! Every size is configurable; checkpoint keys follow the `pp` names
//! (`voxel.conv0.weight`, `edge_enc.0.weight`, `mp.2.edge.1.bias`, …).

use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{Linear, VarBuilder};
use motfront::VOXEL_RES;
use nn_ops::{Conv3d, ConvConfig};
use serde::{Deserialize, Serialize};

use crate::encoder_eval::{PackedConv, PackedEncoder};
use crate::graph::{BatchGraph, EDGE_FEATURES};

/// Network sizes. Defaults are the paper's: a 16-d node embedding, a 12-d
/// edge embedding, 4 message passing steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Output channels of the strided conv3d layers ([4, 8, 16]); each
    /// halves the resolution, so three layers give 4³.
    pub voxel_channels: Vec<usize>,
    /// Conv kernel size (4; stride 2, padding 1).
    pub voxel_kernel: usize,
    /// Hidden width of the voxel encoder's first linear layer (64).
    pub voxel_hidden: usize,
    /// Node embedding size (16).
    pub node_dim: usize,
    /// Hidden width of the edge encoder (32).
    pub edge_hidden: usize,
    /// Edge embedding size (12).
    pub edge_dim: usize,
    /// Message passing steps (4).
    pub mp_steps: usize,
    /// Hidden width of the edge and node update MLPs (32).
    pub mp_hidden: usize,
    /// Hidden width of the edge classifier (16).
    pub classifier_hidden: usize,
    /// First step (1-based) whose edges are classified (2).
    pub classify_from: usize,
    /// Negative slope of the leaky ReLUs (0.01).
    pub leaky_slope: f64,
    /// Use the voxel node features (true; false is `--no-geometry`).
    pub use_geometry: bool,
    /// Use the relative pose edge features (true; false is `--no-pose`).
    pub use_pose: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            voxel_channels: vec![4, 8, 16],
            voxel_kernel: 4,
            voxel_hidden: 64,
            node_dim: 16,
            edge_hidden: 32,
            edge_dim: 12,
            mp_steps: 4,
            mp_hidden: 32,
            classifier_hidden: 16,
            classify_from: 2,
            leaky_slope: 0.01,
            use_geometry: true,
            use_pose: true,
        }
    }
}

impl ModelConfig {
    /// The smallest useful network: two conv layers of 4 channels and
    /// narrow MLPs (for tests).
    pub fn tiny() -> Self {
        Self {
            voxel_channels: vec![2, 4, 4],
            voxel_hidden: 16,
            edge_hidden: 16,
            mp_hidden: 16,
            classifier_hidden: 8,
            ..Self::default()
        }
    }

    /// Number of classified steps.
    pub fn num_outputs(&self) -> usize {
        (self.mp_steps + 1).saturating_sub(self.classify_from.max(1))
    }
}

/// A stack of linear layers with leaky ReLU between them (none after the
/// last). Shapes: `(n, dims[0])` → `(n, dims.last())`.
pub struct Mlp {
    layers: Vec<Linear>,
    slope: f64,
}

impl Mlp {
    /// Layers `dims[0] → dims[1] → …`, named `0`, `1`, … under `vb`.
    pub fn new(dims: &[usize], slope: f64, vb: VarBuilder) -> candle_core::Result<Self> {
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(k, w)| candle_nn::linear(w[0], w[1], vb.pp(k)))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { layers, slope })
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = xs.clone();
        for (k, l) in self.layers.iter().enumerate() {
            x = l.forward(&x)?;
            if k + 1 < self.layers.len() {
                x = candle_nn::ops::leaky_relu(&x, self.slope)?;
            }
        }
        Ok(x)
    }
}

/// The voxel encoder. Shapes: `(n, 1, 32, 32, 32)` → `(n, node_dim)`.
pub struct VoxelEncoder {
    convs: Vec<Conv3d>,
    fc1: Linear,
    fc2: Linear,
    slope: f64,
}

impl VoxelEncoder {
    /// Builds the encoder of `cfg`.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let mut convs = Vec::new();
        let mut c_in = 1;
        let mut res = VOXEL_RES;
        let conv = ConvConfig {
            stride: 2,
            padding: 1,
            ..Default::default()
        };
        for (k, &c) in cfg.voxel_channels.iter().enumerate() {
            convs.push(Conv3d::new(
                c_in,
                c,
                cfg.voxel_kernel,
                conv,
                vb.pp(format!("conv{k}")),
            )?);
            c_in = c;
            res = (res + 2 - cfg.voxel_kernel) / 2 + 1;
        }
        let flat = c_in * res * res * res;
        Ok(Self {
            convs,
            fc1: candle_nn::linear(flat, cfg.voxel_hidden, vb.pp("fc1"))?,
            fc2: candle_nn::linear(cfg.voxel_hidden, cfg.node_dim, vb.pp("fc2"))?,
            slope: cfg.leaky_slope,
        })
    }
}

impl VoxelEncoder {
    /// The encoder's weights packed for [`crate::encoder_eval`]: read once
    /// per call of [`Self::encode_grids`], so they always match the
    /// variables (which training changes).
    fn packed(&self) -> candle_core::Result<PackedEncoder> {
        let vals = |t: &Tensor| -> candle_core::Result<Vec<f32>> {
            t.flatten_all()?.to_dtype(DType::F32)?.to_vec1()
        };
        let mut convs = Vec::with_capacity(self.convs.len());
        let mut res = VOXEL_RES;
        let mut c_in = 1;
        for c in &self.convs {
            let cfg = c.config();
            let (co, ci, k, _, _) = c.weight().dims5()?;
            if cfg.dilation != 1 || ci != c_in {
                candle_core::bail!(
                    "voxel encoder: the inference kernel needs dilation 1 and chained channels, got dilation {} and {ci} input channels after {c_in}",
                    cfg.dilation
                );
            }
            let b = c.bias().map(vals).transpose()?;
            let l = PackedConv::new(
                &vals(c.weight())?,
                b,
                co,
                ci,
                k,
                cfg.stride,
                cfg.padding,
                res,
            );
            res = l.out;
            c_in = co;
            convs.push(l);
        }
        let (hidden, flat) = self.fc1.weight().dims2()?;
        if flat != c_in * res * res * res {
            candle_core::bail!(
                "voxel encoder: fc1 takes {flat} inputs, the convs give {}",
                c_in * res.pow(3)
            );
        }
        // A linear layer's bias, or zeros where it has none.
        let bias = |l: &Linear, n: usize| -> candle_core::Result<Vec<f32>> {
            Ok(l.bias()
                .map(vals)
                .transpose()?
                .unwrap_or_else(|| vec![0f32; n]))
        };
        let node_dim = self.fc2.weight().dim(0)?;
        Ok(PackedEncoder {
            fc1_w: PackedEncoder::permute_fc1(&vals(self.fc1.weight())?, hidden, c_in, res),
            fc1_b: bias(&self.fc1, hidden)?,
            fc2_w: vals(self.fc2.weight())?,
            fc2_b: bias(&self.fc2, node_dim)?,
            convs,
            slope: self.slope as f32,
        })
    }

    /// Node embeddings of `grids` (each `32³` values, `z` slowest), as
    /// [`Module::forward`] computes them but without autograd and without
    /// building a batch tensor: each grid goes through the whole encoder
    /// in one rayon task ([`crate::encoder_eval`]). Returns `(n, node_dim)`
    /// f32 on the CPU. For inference only.
    pub fn encode_grids(&self, grids: &[&[f32]]) -> candle_core::Result<Tensor> {
        let cells = VOXEL_RES.pow(3);
        if let Some((i, g)) = grids.iter().enumerate().find(|(_, g)| g.len() != cells) {
            candle_core::bail!("voxel grid {i} holds {} values, expected {cells}", g.len());
        }
        let enc = self.packed()?;
        let d = enc.out_dim();
        Tensor::from_vec(enc.encode(grids), (grids.len(), d), &Device::Cpu)
    }

    /// [`Module::forward`] without autograd, through
    /// [`Self::encode_grids`]: `(n, 1, 32, 32, 32)` → `(n, node_dim)`. For
    /// inference only.
    pub fn forward_inference(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let n = xs.dim(0)?;
        let v: Vec<f32> = xs.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?;
        let cells = v.len() / n.max(1);
        let grids: Vec<&[f32]> = v.chunks(cells.max(1)).take(n).collect();
        self.encode_grids(&grids)?.to_device(xs.device())
    }
}

impl Module for VoxelEncoder {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = xs.clone();
        for c in &self.convs {
            x = candle_nn::ops::leaky_relu(&c.forward(&x)?, self.slope)?;
        }
        let x = x.flatten_from(1)?;
        let x = candle_nn::ops::leaky_relu(&self.fc1.forward(&x)?, self.slope)?;
        candle_nn::ops::leaky_relu(&self.fc2.forward(&x)?, self.slope)
    }
}

struct Step {
    edge: Mlp,
    node: Mlp,
}

/// The tracking network: node and edge encoders, message passing, and the
/// edge classifier.
pub struct TrackerNet {
    cfg: ModelConfig,
    voxel: Option<VoxelEncoder>,
    edge_enc: Mlp,
    steps: Vec<Step>,
    classifier: Mlp,
}

/// The tensors of a [`BatchGraph`] on a device.
pub struct GraphTensors {
    /// Detection index of each graph node, `(N,)` u32.
    pub node_det: Tensor,
    /// Source node of each edge, `(E,)` u32.
    pub src: Tensor,
    /// Destination node of each edge, `(E,)` u32.
    pub dst: Tensor,
    /// Edge input features, `(E, 8)`.
    pub features: Tensor,
    /// `1 / max(1, degree)` of each node, `(N, 1)`.
    pub inv_degree: Tensor,
    /// Number of nodes.
    pub num_nodes: usize,
}

impl GraphTensors {
    /// Uploads a batch graph; `use_pose = false` zeroes the pose features.
    pub fn new(
        g: &BatchGraph,
        use_pose: bool,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let n = g.num_nodes();
        let e = g.num_edges();
        let mut deg = vec![0f32; n];
        for (&s, &d) in g.src.iter().zip(&g.dst) {
            deg[s as usize] += 1.0;
            deg[d as usize] += 1.0;
        }
        let inv: Vec<f32> = deg.iter().map(|&d| 1.0 / d.max(1.0)).collect();
        let mut feats = g.features.clone();
        if !use_pose {
            for row in feats.chunks_mut(EDGE_FEATURES) {
                row[..EDGE_FEATURES - 1].fill(0.0);
            }
        }
        Ok(Self {
            node_det: Tensor::from_slice(&g.node_det, n, dev)?,
            src: Tensor::from_slice(&g.src, e, dev)?,
            dst: Tensor::from_slice(&g.dst, e, dev)?,
            features: Tensor::from_slice(&feats, (e, EDGE_FEATURES), dev)?.to_dtype(dtype)?,
            inv_degree: Tensor::from_slice(&inv, (n, 1), dev)?.to_dtype(dtype)?,
            num_nodes: n,
        })
    }
}

impl TrackerNet {
    /// Builds the network of `cfg`.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let s = cfg.leaky_slope;
        let voxel = if cfg.use_geometry {
            Some(VoxelEncoder::new(cfg, vb.pp("voxel"))?)
        } else {
            None
        };
        let edge_enc = Mlp::new(
            &[EDGE_FEATURES, cfg.edge_hidden, cfg.edge_dim],
            s,
            vb.pp("edge_enc"),
        )?;
        let steps = (0..cfg.mp_steps)
            .map(|k| {
                let vb = vb.pp("mp").pp(k);
                Ok(Step {
                    edge: Mlp::new(
                        &[
                            2 * cfg.node_dim + 2 * cfg.edge_dim,
                            cfg.mp_hidden,
                            cfg.edge_dim,
                        ],
                        s,
                        vb.pp("edge"),
                    )?,
                    node: Mlp::new(
                        &[cfg.edge_dim + cfg.node_dim, cfg.mp_hidden, cfg.node_dim],
                        s,
                        vb.pp("node"),
                    )?,
                })
            })
            .collect::<candle_core::Result<_>>()?;
        let classifier = Mlp::new(
            &[cfg.edge_dim, cfg.classifier_hidden, 1],
            s,
            vb.pp("classifier"),
        )?;
        Ok(Self {
            cfg: cfg.clone(),
            voxel,
            edge_enc,
            steps,
            classifier,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// Node embeddings of `n` detections from their voxel grids
    /// `(n, 1, 32, 32, 32)`; zeros without geometry (then `voxels` may be
    /// `None`). Shapes: `(n, node_dim)`.
    pub fn embed_nodes(
        &self,
        voxels: Option<&Tensor>,
        n: usize,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        match (&self.voxel, voxels) {
            (Some(enc), Some(v)) => enc.forward(v),
            (Some(_), None) => candle_core::bail!("the voxel encoder needs voxel grids"),
            (None, _) => Tensor::zeros((n, self.cfg.node_dim), dtype, dev),
        }
    }

    /// [`Self::embed_nodes`] without autograd, from the grids themselves
    /// (each `32³` values), through [`VoxelEncoder::encode_grids`] when
    /// the network is f32 on the CPU (else the autograd path, detached);
    /// for inference only. Shapes: `(grids.len(), node_dim)`.
    pub fn embed_grids_inference(
        &self,
        grids: &[&[f32]],
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        match &self.voxel {
            Some(enc) if dtype == DType::F32 && dev.is_cpu() => enc.encode_grids(grids),
            Some(_) => {
                let v = voxel_tensor(grids, dtype, dev)?;
                Ok(self
                    .embed_nodes(Some(&v), grids.len(), dtype, dev)?
                    .detach())
            }
            None => Tensor::zeros((grids.len(), self.cfg.node_dim), dtype, dev),
        }
    }

    /// Edge logits after each classified step, from node embeddings
    /// `(detections, node_dim)` (see [`Self::embed_nodes`]). Each output is `(E,)`.
    pub fn forward(&self, node_emb: &Tensor, g: &GraphTensors) -> candle_core::Result<Vec<Tensor>> {
        let e_count = g.src.dim(0)?;
        if e_count == 0 {
            return Ok(Vec::new());
        }
        let mut h = node_emb.index_select(&g.node_det, 0)?;
        let e0 = self.edge_enc.forward(&g.features)?;
        let mut e = e0.clone();
        let mut out = Vec::new();
        for (k, step) in self.steps.iter().enumerate() {
            let hi = h.index_select(&g.src, 0)?;
            let hj = h.index_select(&g.dst, 0)?;
            e = step.edge.forward(&Tensor::cat(&[&hi, &hj, &e0, &e], 1)?)?;
            let zeros = Tensor::zeros((g.num_nodes, self.cfg.edge_dim), e.dtype(), e.device())?;
            let agg = zeros.index_add(&g.src, &e, 0)?.index_add(&g.dst, &e, 0)?;
            let agg = agg.broadcast_mul(&g.inv_degree)?;
            h = step.node.forward(&Tensor::cat(&[&agg, &h], 1)?)?;
            if k + 1 >= self.cfg.classify_from.max(1) {
                out.push(self.classifier.forward(&e)?.squeeze(D::Minus1)?);
            }
        }
        Ok(out)
    }
}

/// Weighted binary cross-entropy on logits: `Σ w_k · BCE(x_k, y_k) / Σ w_k`.
/// Weights are `w_act` on active edges, 1 on inactive ones and 0 on
/// ignored ones. Numerically stable form:
/// `max(x, 0) − x·y + ln(1 + e^{−|x|})`.
pub fn weighted_bce(
    logits: &Tensor,
    targets: &Tensor,
    weights: &Tensor,
) -> candle_core::Result<Tensor> {
    let pos = logits.relu()?;
    let xy = logits.mul(targets)?;
    let soft = logits.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?;
    let per = ((pos - xy)? + soft)?;
    let wsum = weights.sum_all()?;
    let denom = wsum.maximum(&wsum.ones_like()?.affine(1e-12, 0.0)?)?;
    per.mul(weights)?.sum_all()?.div(&denom)
}

/// Stacks detection voxel grids into `(n, 1, 32, 32, 32)`.
pub fn voxel_tensor(grids: &[&[f32]], dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
    let n = VOXEL_RES.pow(3);
    let mut flat = Vec::with_capacity(grids.len() * n);
    for g in grids {
        if g.len() != n {
            candle_core::bail!("voxel grid has {} values, expected {n}", g.len());
        }
        flat.extend_from_slice(g);
    }
    Tensor::from_vec(flat, (grids.len(), 1, VOXEL_RES, VOXEL_RES, VOXEL_RES), dev)?.to_dtype(dtype)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{BatchGraph, GraphConfig, Nodes};
    use crate::oracle::{fixture_voxels, oracle_detections, OracleConfig};
    use crate::synth::crossing_sequence;
    use candle_nn::VarMap;

    const EPS: f64 = 1e-6;

    fn fd_check(f: &dyn Fn(&[f64]) -> candle_core::Result<f64>, x: &[f64], g: &[f64]) {
        for i in 0..x.len() {
            let (mut hi, mut lo) = (x.to_vec(), x.to_vec());
            hi[i] += EPS;
            lo[i] -= EPS;
            let fd = (f(&hi).unwrap() - f(&lo).unwrap()) / (2.0 * EPS);
            assert!(
                (fd - g[i]).abs() <= 1e-6 + 1e-4 * fd.abs(),
                "d/dx{i}: fd {fd}, autodiff {}",
                g[i]
            );
        }
    }

    fn bce_body(dev: &Device) {
        let x = vec![-3.0, -0.5, 0.0, 0.7, 12.0, -40.0];
        let y = Tensor::new(&[1.0f64, 0.0, 1.0, 0.0, 1.0, 0.0], dev).unwrap();
        let w = Tensor::new(&[3.0f64, 1.0, 3.0, 1.0, 0.0, 1.0], dev).unwrap();
        let f = |v: &[f64]| {
            let t = Tensor::new(v, dev)?;
            weighted_bce(&t, &y, &w)?.to_scalar::<f64>()
        };
        let var = candle_core::Var::new(x.as_slice(), dev).unwrap();
        let loss = weighted_bce(var.as_tensor(), &y, &w).unwrap();
        // Against the direct formula.
        let direct: f64 = {
            let yv = [1.0, 0.0, 1.0, 0.0, 1.0, 0.0];
            let wv = [3.0, 1.0, 3.0, 1.0, 0.0, 1.0];
            let s: f64 = x
                .iter()
                .zip(yv.iter().zip(wv))
                .map(|(&x, (&y, w)): (&f64, (&f64, f64))| {
                    let p: f64 = 1.0 / (1.0 + (-x).exp());
                    -w * (y * p.max(1e-300).ln() + (1.0 - y) * (1.0 - p).max(1e-300).ln())
                })
                .sum();
            s / 9.0
        };
        assert!((loss.to_scalar::<f64>().unwrap() - direct).abs() < 1e-9);
        let g = loss.backward().unwrap();
        let gv: Vec<f64> = g.get(var.as_tensor()).unwrap().to_vec1().unwrap();
        fd_check(&f, &x, &gv);
    }

    #[test]
    fn weighted_bce_gradient_matches_finite_differences_cpu() {
        bce_body(&Device::Cpu);
    }

    /// The whole network, f64: gradient of the mean logit with respect to
    /// the edge features and the node embeddings.
    fn net_body(dev: &Device) {
        let cfg = ModelConfig {
            use_geometry: false,
            ..ModelConfig::tiny()
        };
        let vm = VarMap::new();
        let net = TrackerNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F64, dev)).unwrap();
        let seq = crossing_sequence(4, 0);
        let frames = oracle_detections(&seq, &fixture_voxels(&seq), &OracleConfig::default(), 3);
        let nodes = Nodes::new(&seq.name, &frames).unwrap();
        let g = BatchGraph::sequence(&nodes, &GraphConfig::default());
        let gt = GraphTensors::new(&g, true, DType::F64, dev).unwrap();
        let n = nodes.len();
        let emb0: Vec<f64> = (0..n * cfg.node_dim)
            .map(|k| ((k as f64) * 0.37).sin() * 0.5)
            .collect();
        let feats: Vec<f64> = gt.features.flatten_all().unwrap().to_vec1().unwrap();
        let e = g.num_edges();
        let run = |emb: &Tensor, f: &Tensor| -> candle_core::Result<Tensor> {
            let gt2 = GraphTensors {
                features: f.clone(),
                ..GraphTensors::new(&g, true, DType::F64, dev)?
            };
            let out = net.forward(emb, &gt2)?;
            let last = out
                .last()
                .cloned()
                .ok_or_else(|| candle_core::Error::Msg("no output".into()))?;
            last.tanh()?.mean_all()
        };
        let ev = candle_core::Var::from_tensor(
            &Tensor::from_vec(emb0.clone(), (n, cfg.node_dim), dev).unwrap(),
        )
        .unwrap();
        let fv = candle_core::Var::from_tensor(
            &Tensor::from_vec(feats.clone(), (e, EDGE_FEATURES), dev).unwrap(),
        )
        .unwrap();
        let grads = run(ev.as_tensor(), fv.as_tensor())
            .unwrap()
            .backward()
            .unwrap();
        let ge: Vec<f64> = grads
            .get(ev.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let gf: Vec<f64> = grads
            .get(fv.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let fe = |v: &[f64]| {
            run(
                &Tensor::from_vec(v.to_vec(), (n, cfg.node_dim), dev)?,
                fv.as_tensor(),
            )?
            .to_scalar::<f64>()
        };
        fd_check(&fe, &emb0, &ge);
        let ff = |v: &[f64]| {
            run(
                ev.as_tensor(),
                &Tensor::from_vec(v.to_vec(), (e, EDGE_FEATURES), dev)?,
            )?
            .to_scalar::<f64>()
        };
        fd_check(&ff, &feats, &gf);
    }

    #[test]
    fn network_gradient_matches_finite_differences_cpu() {
        net_body(&Device::Cpu);
    }

    #[test]
    fn voxel_encoder_shapes() {
        let cfg = ModelConfig::default();
        let vm = VarMap::new();
        let enc = VoxelEncoder::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))
            .unwrap();
        let x = Tensor::zeros((3, 1, 32, 32, 32), DType::F32, &Device::Cpu).unwrap();
        assert_eq!(enc.forward(&x).unwrap().dims(), &[3, 16]);
        assert_eq!(cfg.num_outputs(), 3);
    }

    #[test]
    fn inference_encoder_matches_the_autograd_one() {
        let cfg = ModelConfig::default();
        let vm = VarMap::new();
        let enc = VoxelEncoder::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))
            .unwrap();
        let x = Tensor::rand(0f32, 1f32, (5, 1, 32, 32, 32), &Device::Cpu).unwrap();
        let a = enc.forward(&x).unwrap();
        let b = enc.forward_inference(&x).unwrap();
        let err = (a - &b).unwrap().abs().unwrap().max_all().unwrap();
        assert!(err.to_scalar::<f32>().unwrap() < 1e-5);
    }

    /// Random weights in `±scale` for every variable of `vm` (the default
    /// init leaves biases at zero, which would hide a misplaced bias).
    fn randomise(vm: &VarMap, scale: f32) {
        for (i, v) in vm.all_vars().iter().enumerate() {
            let t = Tensor::rand(-scale, scale, v.shape(), &Device::Cpu).unwrap();
            let t = (t + 0.01 * i as f64).unwrap();
            v.set(&t).unwrap();
        }
    }

    #[test]
    fn inference_kernel_matches_the_autograd_encoder_for_other_widths() {
        // Widths through every kernel path: 4, 8, 16 and 32 channels take
        // the fixed-width loops, 3 and 5 the general one; kernel 3 and a
        // fourth layer change the geometry; no conv layer at all feeds the
        // grid to fc1.
        for (channels, kernel) in [
            (vec![], 4),
            (vec![4, 8, 16], 4),
            (vec![3, 5, 32], 4),
            (vec![4, 8, 16, 8], 4),
            (vec![8, 16], 3),
        ] {
            let cfg = ModelConfig {
                voxel_channels: channels.clone(),
                voxel_kernel: kernel,
                ..ModelConfig::default()
            };
            let vm = VarMap::new();
            let enc =
                VoxelEncoder::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))
                    .unwrap();
            randomise(&vm, 0.3);
            // Sparse occupancy plus soft values, as detector grids have.
            let occ = Tensor::rand(0f32, 1f32, (4, 1, 32, 32, 32), &Device::Cpu).unwrap();
            let x = occ.ge(0.8).unwrap().to_dtype(DType::F32).unwrap();
            let x = (x + (occ * 0.1).unwrap()).unwrap();
            let want = enc.forward(&x).unwrap();
            let got = enc.forward_inference(&x).unwrap();
            assert_eq!(got.dims(), want.dims());
            let err = (&got - &want).unwrap().abs().unwrap().max_all().unwrap();
            let scale = want.abs().unwrap().max_all().unwrap();
            let (err, scale) = (
                err.to_scalar::<f32>().unwrap(),
                scale.to_scalar::<f32>().unwrap(),
            );
            assert!(scale > 1e-3, "{channels:?}: degenerate output");
            assert!(
                err <= 1e-5 * scale.max(1.0),
                "{channels:?} k{kernel}: {err} (scale {scale})"
            );
        }
    }

    #[test]
    fn inference_kernel_is_thread_count_independent_and_checks_grids() {
        let cfg = ModelConfig::default();
        let vm = VarMap::new();
        let enc = VoxelEncoder::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))
            .unwrap();
        randomise(&vm, 0.3);
        let vals: Vec<Vec<f32>> = (0..7)
            .map(|i| {
                Tensor::rand(0f32, 1f32, 32 * 32 * 32, &Device::Cpu)
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
                    .into_iter()
                    .map(|v| if v > 0.7 + 0.02 * i as f32 { 1.0 } else { 0.0 })
                    .collect()
            })
            .collect();
        let grids: Vec<&[f32]> = vals.iter().map(Vec::as_slice).collect();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let a: Vec<f32> = one
            .install(|| enc.encode_grids(&grids))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let b: Vec<f32> = enc
            .encode_grids(&grids)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(a, b);
        assert_eq!(enc.encode_grids(&[]).unwrap().dims(), &[0, 16]);
        let short = vec![0f32; 100];
        let e = enc
            .encode_grids(&[grids[0], &short])
            .unwrap_err()
            .to_string();
        assert!(e.contains("voxel grid 1") && e.contains("100"), "{e}");
    }
}
