//! The CPU renderer: a deterministic z-buffer rasterizer that turns a
//! [`SceneSpec`] into MOTFront's per-frame images and visibility
//! annotations.
//!
//! One geometry pass per frame rasterizes every triangle (room first, then
//! the objects in `sequence.objects` order) into an inverse-depth buffer and
//! a triangle-id buffer, with near-plane and guard-band clipping, 1/256
//! pixel snapping and the top-left fill rule. A resolve pass then casts the
//! pixel-centre ray against the winning triangle (exact, perspective-correct
//! depth and barycentrics) and writes
//! - depth: z-distance in metres (0 = nothing),
//! - instance id: 0 for background and room, else the object's id,
//! - NOCS: the mesh-frame point, interpolated,
//! - RGB: procedural or image textures, Lambert plus Blinn–Phong specular
//!   from point and area lights, with shadow maps, tone-mapped to sRGB.
//!
//! During the same geometry pass every object's coverage is counted
//! regardless of the depth test, which is exactly the pixel count of an
//! unoccluded render of that object alone (the denominator of
//! `visible_fraction`).
//!
//! Conventions are motfront's (see `motfront::geometry`). Output is a pure
//! function of the spec and the config: no global state, no thread-count
//! dependence.
//!
//! ```
//! use motfront_gen::render::{demo::demo_scene, render_scene, RenderConfig};
//! let spec = demo_scene(3, 2, 7);
//! let out = render_scene(&spec, &RenderConfig::default()).unwrap();
//! assert_eq!(out.frames.len(), 2);
//! assert!(out.sequence.frames[0].objects.iter().any(|o| o.visible));
//! ```

mod raster;
mod shade;

pub mod demo;

use nalgebra::{Matrix4, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use motfront::io::{nocs_to_u16, FrameImages};
use motfront::{rows_to_mat4, Sequence};

use crate::spec::{Light, Material, SceneSpec};
use crate::{Error, Result};
use raster::{clip_planes, draw_triangle, Projection};
use shade::{albedo, mix64, pow_fast, srgb_to_linear_table, unit, ToneMap};

/// Renderer settings. Every field has a documented default
/// ([`RenderConfig::default`]); in TOML they live under `[render]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Supersampling factor per axis for RGB anti-aliasing (1 = off,
    /// 2 = 4 samples per pixel, up to 4). Depth, instance and NOCS are
    /// always sampled at the pixel centre. Default 1.
    pub supersample: u32,
    /// Whether lights cast shadow-mapped shadows (point lights with
    /// `shadows: true`, and area lights). Default true.
    pub shadows: bool,
    /// Shadow map resolution (square), texels. Default 512.
    pub shadow_map_size: u32,
    /// Shadow map field of view in degrees (each light's map looks straight
    /// down from the light). Default 140.
    pub shadow_fov_deg: f64,
    /// Area lights are sampled on an `n × n` grid of point lights. Default 2.
    pub area_samples: u32,
    /// Exposure of the tone curve `1 − exp(−exposure · radiance)`. Default 1.
    pub exposure: f32,
    /// Near clipping plane, metres of z-distance. Default 0.05.
    pub near: f64,
    /// Linear RGB seen where no surface is hit (open windows). Default
    /// `[0.02, 0.025, 0.03]`.
    pub background: [f32; 3],
    /// Depth-sensor noise (off by default).
    pub depth_noise: DepthNoiseConfig,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            supersample: 1,
            shadows: true,
            shadow_map_size: 512,
            shadow_fov_deg: 140.0,
            area_samples: 2,
            exposure: 1.0,
            near: 0.05,
            background: [0.02, 0.025, 0.03],
            depth_noise: DepthNoiseConfig::default(),
        }
    }
}

/// A Kinect/RealSense-like depth noise model. When enabled, `depth/` holds
/// the noisy depth and the clean depth is kept in
/// [`FrameRender::clean_depth`] (and written to `depth_clean/`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthNoiseConfig {
    /// Whether to add noise. Default false.
    pub enabled: bool,
    /// Axial noise σ(z) = `axial_base + axial_quad · (z − axial_offset)²`
    /// metres (Nguyen et al. 2012, Kinect). Default 0.0012.
    pub axial_base: f32,
    /// See `axial_base`. Default 0.0019.
    pub axial_quad: f32,
    /// See `axial_base`, metres. Default 0.4.
    pub axial_offset: f32,
    /// Disparity quantization: inverse depth is rounded to multiples of
    /// this step (1/m), so the depth step grows as `step · z²`. 0 = off.
    /// Default 0.0029 (about 1.2 cm at 2 m).
    pub quant_step: f32,
    /// A pixel is at a depth edge when a 4-neighbour differs by more than
    /// this, metres (or has no depth). Default 0.05.
    pub edge_threshold: f32,
    /// Dropout probability at depth edges. Default 0.5.
    pub edge_dropout: f32,
    /// Pixels darker than this (tone-mapped luminance in [0, 1]) on
    /// specular surfaces (specular ≥ 0.5 or glass) may drop out. Default 0.1.
    pub dark_threshold: f32,
    /// Dropout probability on dark specular pixels. Default 0.4.
    pub dark_dropout: f32,
}

impl Default for DepthNoiseConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            axial_base: 0.0012,
            axial_quad: 0.0019,
            axial_offset: 0.4,
            quant_step: 0.0029,
            edge_threshold: 0.05,
            edge_dropout: 0.5,
            dark_threshold: 0.1,
            dark_dropout: 0.4,
        }
    }
}

impl RenderConfig {
    /// Checks ranges; errors name the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, message: String| {
            Err(Error::Config {
                field: format!("render.{field}"),
                message,
            })
        };
        if !(1..=4).contains(&self.supersample) {
            return bad(
                "supersample",
                format!("{} is outside 1..=4", self.supersample),
            );
        }
        if !(16..=4096).contains(&self.shadow_map_size) {
            return bad(
                "shadow_map_size",
                format!("{} is outside 16..=4096", self.shadow_map_size),
            );
        }
        if !(self.shadow_fov_deg > 10.0 && self.shadow_fov_deg < 170.0) {
            return bad(
                "shadow_fov_deg",
                format!("{} is outside (10, 170)", self.shadow_fov_deg),
            );
        }
        if !(1..=4).contains(&self.area_samples) {
            return bad(
                "area_samples",
                format!("{} is outside 1..=4", self.area_samples),
            );
        }
        if !(self.exposure.is_finite() && self.exposure > 0.0) {
            return bad(
                "exposure",
                format!("{} is not a positive number", self.exposure),
            );
        }
        if !(self.near.is_finite() && self.near > 1e-4) {
            return bad("near", format!("{} must be above 1e-4 m", self.near));
        }
        if self.background.iter().any(|c| !c.is_finite() || *c < 0.0) {
            return bad(
                "background",
                format!("{:?} must be finite and non-negative", self.background),
            );
        }
        let n = &self.depth_noise;
        for (f, v) in [
            ("axial_base", n.axial_base),
            ("axial_quad", n.axial_quad),
            ("quant_step", n.quant_step),
            ("edge_threshold", n.edge_threshold),
            ("dark_threshold", n.dark_threshold),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(
                    &format!("depth_noise.{f}"),
                    format!("{v} must be finite and non-negative"),
                );
            }
        }
        for (f, v) in [
            ("edge_dropout", n.edge_dropout),
            ("dark_dropout", n.dark_dropout),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(
                    &format!("depth_noise.{f}"),
                    format!("{v} is not a probability"),
                );
            }
        }
        Ok(())
    }
}

/// The visibility of one object in one frame, as measured by the renderer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ObjectVisibility {
    /// Pixels of the instance mask.
    pub visible_pixels: u64,
    /// Box of the mask `[x_min, y_min, x_max, y_max]`, max exclusive.
    pub bbox_2d: Option<[u32; 4]>,
    /// Pixels of an unoccluded render of the object alone.
    pub unoccluded_pixels: u64,
}

impl ObjectVisibility {
    /// `visible_pixels / unoccluded_pixels`, 0 when out of view.
    pub fn fraction(&self) -> f64 {
        if self.unoccluded_pixels == 0 {
            0.0
        } else {
            self.visible_pixels as f64 / self.unoccluded_pixels as f64
        }
    }
}

/// One rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRender {
    /// The four images (depth is the noisy one when noise is enabled).
    pub images: FrameImages,
    /// The clean depth when depth noise is enabled (else `images.depth` is clean).
    pub clean_depth: Option<Vec<f32>>,
    /// Per object, in `sequence.objects` order.
    pub objects: Vec<ObjectVisibility>,
}

/// A fully rendered scene: the annotated sequence and every frame.
#[derive(Clone, Debug)]
pub struct RenderedScene {
    /// The sequence with its visibility fields filled.
    pub sequence: Sequence,
    /// The frames, in order.
    pub frames: Vec<FrameRender>,
}

/// Writes a frame's measured visibility into the sequence's annotations.
/// Objects that are not visible are kept and marked not visible.
pub fn annotate(seq: &mut Sequence, frame: usize, vis: &[ObjectVisibility]) {
    if let Some(f) = seq.frames.get_mut(frame) {
        for (o, v) in f.objects.iter_mut().zip(vis) {
            o.visible_pixels = v.visible_pixels;
            o.bbox_2d = v.bbox_2d;
            o.visible = v.visible_pixels > 0;
            o.visible_fraction = v.fraction();
        }
    }
}

/// Renders every frame of a scene in parallel (rayon) and annotates the
/// sequence. The result does not depend on the number of threads.
pub fn render_scene(spec: &SceneSpec, cfg: &RenderConfig) -> Result<RenderedScene> {
    let r = Renderer::new(spec, cfg)?;
    let frames: Vec<FrameRender> = (0..spec.sequence.frames.len())
        .into_par_iter()
        .map_init(|| r.scratch(), |s, i| r.render_frame(i, s))
        .collect::<Result<_>>()?;
    let mut sequence = spec.sequence.clone();
    for (i, f) in frames.iter().enumerate() {
        annotate(&mut sequence, i, &f.objects);
    }
    Ok(RenderedScene { sequence, frames })
}

const NO_TRI: u32 = u32::MAX;

/// A group of point samples sharing one shadow map (a point light, or the
/// samples of one area light).
#[derive(Clone, Debug)]
struct LightGroup {
    samples: Vec<([f32; 3], [f32; 3])>,
    /// Emits downwards only (ceiling panel), with a cosine falloff.
    downward: bool,
    /// Shadow map origin, when this light casts shadows.
    shadow_at: Option<[f32; 3]>,
}

/// Per-thread buffers, reused across frames. Create with
/// [`Renderer::scratch`].
#[derive(Clone, Debug)]
pub struct Scratch {
    inv_z: Vec<f32>,
    tri: Vec<u32>,
    stamp: Vec<u32>,
    stamp_gen: u32,
    cam: Vec<[f32; 3]>,
    world: Vec<[f32; 3]>,
    /// Unit camera-frame face normal per triangle.
    tri_n: Vec<[f32; 3]>,
    shadow: Vec<Vec<f32>>,
    accum: Vec<[f32; 3]>,
    dark_spec: Vec<bool>,
}

/// A scene prepared for rendering: flattened geometry and lights.
#[derive(Debug)]
pub struct Renderer<'a> {
    spec: &'a SceneSpec,
    cfg: RenderConfig,
    /// Mesh-frame vertex positions (NOCS for objects, world for the room).
    local: Vec<[f32; 3]>,
    uv: Vec<[f32; 2]>,
    tris: Vec<[u32; 3]>,
    tri_mat: Vec<u16>,
    /// Owner 0 is the room, owner `k + 1` is object `k`.
    tri_owner: Vec<u16>,
    /// Mesh-frame face normal per triangle (unnormalized).
    tri_nl: Vec<[f32; 3]>,
    owner_verts: Vec<(usize, usize)>,
    owner_tris: Vec<(usize, usize)>,
    instance_ids: Vec<u16>,
    lights: Vec<LightGroup>,
    tone: ToneMap,
    lut: [f32; 256],
}

fn spec_err(field: impl Into<String>, message: impl Into<String>) -> Error {
    Error::Spec {
        field: field.into(),
        message: message.into(),
    }
}

fn check_mesh(name: &str, mesh: &crate::spec::Mesh, n_materials: usize) -> Result<()> {
    let nv = mesh.positions.len();
    if mesh.material.len() != mesh.indices.len() {
        return Err(spec_err(
            format!("{name}.mesh.material"),
            format!(
                "{} entries for {} triangles",
                mesh.material.len(),
                mesh.indices.len()
            ),
        ));
    }
    if let Some((i, p)) = mesh
        .positions
        .iter()
        .enumerate()
        .find(|(_, p)| p.iter().any(|v| !v.is_finite()))
    {
        return Err(spec_err(
            format!("{name}.mesh.positions[{i}]"),
            format!("{p:?} is not finite"),
        ));
    }
    if let Some((i, t)) = mesh
        .indices
        .iter()
        .enumerate()
        .find(|(_, t)| t.iter().any(|&v| v as usize >= nv))
    {
        return Err(spec_err(
            format!("{name}.mesh.indices[{i}]"),
            format!("{t:?} indexes past {nv} vertices"),
        ));
    }
    if let Some((i, m)) = mesh
        .material
        .iter()
        .enumerate()
        .find(|(_, &m)| usize::from(m) >= n_materials)
    {
        return Err(spec_err(
            format!("{name}.mesh.material[{i}]"),
            format!("{m} but there are {n_materials} materials"),
        ));
    }
    if let Some(uv) = &mesh.uvs {
        if uv.len() != nv {
            return Err(spec_err(
                format!("{name}.mesh.uvs"),
                format!("{} uvs for {nv} vertices", uv.len()),
            ));
        }
    }
    Ok(())
}

/// Converts the top 3×4 of a matrix to f32 rows.
fn affine_f32(m: &Matrix4<f64>) -> [[f32; 4]; 3] {
    let mut out = [[0.0; 4]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)] as f32;
        }
    }
    out
}

#[inline]
fn apply(m: &[[f32; 4]; 3], p: &[f32; 3]) -> [f32; 3] {
    let f = |r: &[f32; 4]| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3];
    [f(&m[0]), f(&m[1]), f(&m[2])]
}

#[inline]
fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 {
        [a[0] / n, a[1] / n, a[2] / n]
    } else {
        [0.0, 0.0, 1.0]
    }
}
#[inline]
fn lerp_bary(a: [f32; 3], b: [f32; 3], c: [f32; 3], b1: f32, b2: f32) -> [f32; 3] {
    [
        a[0] + b1 * (b[0] - a[0]) + b2 * (c[0] - a[0]),
        a[1] + b1 * (b[1] - a[1]) + b2 * (c[1] - a[1]),
        a[2] + b1 * (b[2] - a[2]) + b2 * (c[2] - a[2]),
    ]
}

/// Ray (origin 0, direction `d` with `d.z = −1`) against the triangle
/// `(a, b, c)`: `(t, b1, b2)` with the hit at `t·d` (so `t` is the
/// z-distance) and barycentrics `b1`, `b2` of `b` and `c`. `None` when the
/// ray is parallel to the triangle's plane.
#[inline]
fn ray_triangle(a: [f32; 3], b: [f32; 3], c: [f32; 3], d: [f32; 3]) -> Option<(f32, f32, f32)> {
    let e1 = sub(b, a);
    let e2 = sub(c, a);
    let p = cross(d, e2);
    let det = dot(e1, p);
    let scale = dot(e1, e1).max(dot(e2, e2)) * dot(d, d).sqrt();
    if det.abs() <= 1e-9 * scale.max(1e-30) {
        return None;
    }
    let inv = 1.0 / det;
    let tv = [-a[0], -a[1], -a[2]];
    let b1 = dot(tv, p) * inv;
    let q = cross(tv, e1);
    let b2 = dot(d, q) * inv;
    let t = dot(e2, q) * inv;
    Some((t, b1, b2))
}

impl<'a> Renderer<'a> {
    /// Validates the spec and config and flattens the geometry.
    pub fn new(spec: &'a SceneSpec, cfg: &RenderConfig) -> Result<Self> {
        cfg.validate()?;
        let seq = &spec.sequence;
        let k = &seq.intrinsics;
        if k.width == 0
            || k.height == 0
            || !(k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite())
        {
            return Err(spec_err(
                "sequence.intrinsics",
                format!("{k:?} is not a valid camera"),
            ));
        }
        if spec.assets.len() != seq.objects.len() {
            return Err(spec_err(
                "assets",
                format!(
                    "{} assets for {} objects",
                    spec.assets.len(),
                    seq.objects.len()
                ),
            ));
        }
        if seq.objects.len() >= usize::from(u16::MAX) {
            return Err(spec_err(
                "sequence.objects",
                format!("{} objects is too many", seq.objects.len()),
            ));
        }
        let mut instance_ids = vec![0u16];
        for (i, o) in seq.objects.iter().enumerate() {
            let id = u16::try_from(o.instance_id).ok().filter(|&v| v > 0);
            let Some(id) = id else {
                return Err(spec_err(
                    format!("sequence.objects[{i}].instance_id"),
                    format!("{} is outside 1..=65535", o.instance_id),
                ));
            };
            instance_ids.push(id);
        }
        for (fi, f) in seq.frames.iter().enumerate() {
            if f.objects.len() != seq.objects.len() {
                return Err(spec_err(
                    format!("sequence.frames[{fi}].objects"),
                    format!(
                        "{} states for {} objects",
                        f.objects.len(),
                        seq.objects.len()
                    ),
                ));
            }
            for (oi, (o, info)) in f.objects.iter().zip(&seq.objects).enumerate() {
                if o.instance_id != info.instance_id {
                    return Err(spec_err(
                        format!("sequence.frames[{fi}].objects[{oi}].instance_id"),
                        format!(
                            "{} but objects[{oi}] is {}",
                            o.instance_id, info.instance_id
                        ),
                    ));
                }
            }
            f.cam_to_world().map_err(|e| {
                spec_err(
                    format!("sequence.frames[{fi}].camera_to_world"),
                    e.to_string(),
                )
            })?;
        }
        check_mesh("room", &spec.room.mesh, spec.room.materials.len())?;
        for (i, a) in spec.assets.iter().enumerate() {
            check_mesh(&format!("assets[{i}]"), &a.mesh, a.materials.len())?;
        }

        let meshes = std::iter::once(&spec.room.mesh).chain(spec.assets.iter().map(|a| &a.mesh));
        let (mut local, mut uv, mut tris, mut tri_mat, mut tri_owner) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut owner_verts, mut owner_tris) = (Vec::new(), Vec::new());
        for (owner, m) in meshes.enumerate() {
            let v0 = local.len();
            let t0 = tris.len();
            local.extend_from_slice(&m.positions);
            match &m.uvs {
                Some(u) => uv.extend_from_slice(u),
                None => uv.extend(std::iter::repeat_n([0.0f32; 2], m.positions.len())),
            }
            let base =
                u32::try_from(v0).map_err(|_| spec_err("meshes", "more than 2^32 vertices"))?;
            tris.extend(
                m.indices
                    .iter()
                    .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
            );
            tri_mat.extend_from_slice(&m.material);
            tri_owner.extend(std::iter::repeat_n(owner as u16, m.indices.len()));
            owner_verts.push((v0, local.len()));
            owner_tris.push((t0, tris.len()));
        }
        if tris.len() >= NO_TRI as usize {
            return Err(spec_err(
                "meshes",
                format!("{} triangles is too many", tris.len()),
            ));
        }

        let mut lights = Vec::new();
        let n = cfg.area_samples as usize;
        for (i, l) in spec.room.lights.iter().enumerate() {
            let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
            match l {
                Light::Point {
                    position,
                    intensity,
                    shadows,
                } => {
                    if !finite(position) || !finite(intensity) {
                        return Err(spec_err(format!("room.lights[{i}]"), "non-finite value"));
                    }
                    lights.push(LightGroup {
                        samples: vec![(*position, *intensity)],
                        downward: false,
                        shadow_at: (cfg.shadows && *shadows).then_some(*position),
                    });
                }
                Light::Area {
                    centre,
                    half,
                    intensity,
                } => {
                    if !finite(centre) || !finite(half) || !finite(intensity) {
                        return Err(spec_err(format!("room.lights[{i}]"), "non-finite value"));
                    }
                    let w = 1.0 / (n * n) as f32;
                    let mut samples = Vec::with_capacity(n * n);
                    for a in 0..n {
                        for b in 0..n {
                            let sx = ((a as f32 + 0.5) / n as f32) * 2.0 - 1.0;
                            let sy = ((b as f32 + 0.5) / n as f32) * 2.0 - 1.0;
                            let p = [
                                centre[0] + sx * half[0],
                                centre[1] + sy * half[1],
                                centre[2],
                            ];
                            samples.push((p, intensity.map(|c| c * w)));
                        }
                    }
                    lights.push(LightGroup {
                        samples,
                        downward: true,
                        shadow_at: cfg.shadows.then_some(*centre),
                    });
                }
            }
        }
        let tri_nl = tris
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| local[i as usize]);
                cross(sub(b, a), sub(c, a))
            })
            .collect();
        Ok(Self {
            spec,
            cfg: cfg.clone(),
            tri_nl,
            local,
            uv,
            tris,
            tri_mat,
            tri_owner,
            owner_verts,
            owner_tris,
            instance_ids,
            lights,
            tone: ToneMap::new(cfg.exposure),
            lut: srgb_to_linear_table(),
        })
    }

    /// Buffers for one thread.
    pub fn scratch(&self) -> Scratch {
        let n = self.spec.sequence.intrinsics.num_pixels();
        let sm = (self.cfg.shadow_map_size as usize).pow(2);
        Scratch {
            inv_z: vec![0.0; n],
            tri: vec![NO_TRI; n],
            stamp: vec![0; n],
            stamp_gen: 0,
            cam: vec![[0.0; 3]; self.local.len()],
            world: vec![[0.0; 3]; self.local.len()],
            tri_n: vec![[0.0; 3]; self.tris.len()],
            shadow: self
                .lights
                .iter()
                .filter(|l| l.shadow_at.is_some())
                .map(|_| vec![0.0; sm])
                .collect(),
            accum: vec![[0.0; 3]; n],
            dark_spec: vec![false; n],
        }
    }

    fn projection(&self, offset: (f64, f64)) -> Projection {
        let k = &self.spec.sequence.intrinsics;
        Projection {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            width: k.width as usize,
            height: k.height as usize,
            near: self.cfg.near,
            offset,
        }
    }

    fn material(&self, tri: usize) -> &Material {
        let owner = usize::from(self.tri_owner[tri]);
        let m = usize::from(self.tri_mat[tri]);
        if owner == 0 {
            &self.spec.room.materials[m]
        } else {
            &self.spec.assets[owner - 1].materials[m]
        }
    }

    /// Renders frame `index`.
    pub fn render_frame(&self, index: usize, s: &mut Scratch) -> Result<FrameRender> {
        let seq = &self.spec.sequence;
        let frame = seq.frames.get(index).ok_or_else(|| {
            spec_err(
                "frame",
                format!("{index} is past {} frames", seq.frames.len()),
            )
        })?;
        let c2w = frame.cam_to_world()?;
        let c2w_m = c2w.to_homogeneous();
        let w2c_m = c2w.inverse().to_homogeneous();

        // Vertices to camera (and, for objects, world) coordinates.
        for (owner, &(v0, v1)) in self.owner_verts.iter().enumerate() {
            let to_world = if owner == 0 {
                Matrix4::identity()
            } else {
                rows_to_mat4(&frame.objects[owner - 1].nocs_to_world)
            };
            let cm = affine_f32(&(w2c_m * to_world));
            let wm = affine_f32(&to_world);
            for v in v0..v1 {
                s.cam[v] = apply(&cm, &self.local[v]);
                s.world[v] = apply(&wm, &self.local[v]);
            }
        }
        for (n, t) in s.tri_n.iter_mut().zip(&self.tris) {
            let [a, b, c] = t.map(|i| s.cam[i as usize]);
            *n = normalize(cross(sub(b, a), sub(c, a)));
        }
        self.shadow_maps(s);

        let k = &seq.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let mut images = FrameImages::blank(k.width, k.height);
        let mut vis = vec![ObjectVisibility::default(); seq.objects.len()];
        let c2w_f = affine_f32(&c2w_m);
        let cam_world = [
            c2w_m[(0, 3)] as f32,
            c2w_m[(1, 3)] as f32,
            c2w_m[(2, 3)] as f32,
        ];

        let n = self.cfg.supersample as usize;
        // The centre pass goes last so that `s.tri` holds it afterwards.
        let mut offsets: Vec<(f64, f64)> = Vec::new();
        for a in 0..n {
            for b in 0..n {
                let o = (
                    (b as f64 + 0.5) / n as f64 - 0.5,
                    (a as f64 + 0.5) / n as f64 - 0.5,
                );
                if o != (0.0, 0.0) {
                    offsets.push(o);
                }
            }
        }
        let has_centre_sample = n % 2 == 1;
        let rgb_samples = n * n;
        if n > 1 {
            s.accum.fill([0.0; 3]);
            for &o in &offsets {
                let proj = self.projection(o);
                self.raster_pass(s, &proj, None);
                self.resolve(
                    s,
                    &proj,
                    &c2w_f,
                    cam_world,
                    None,
                    Some(1.0 / rgb_samples as f32),
                );
            }
        }
        let proj = self.projection((0.0, 0.0));
        let mut alone = vec![0u64; seq.objects.len()];
        self.raster_pass(s, &proj, Some(&mut alone));
        let centre_weight = if n == 1 {
            None
        } else if has_centre_sample {
            Some(1.0 / rgb_samples as f32)
        } else {
            Some(0.0)
        };
        self.resolve(
            s,
            &proj,
            &c2w_f,
            cam_world,
            Some((&mut images, &mut vis)),
            centre_weight,
        );
        if n > 1 {
            for (px, a) in images.rgb.chunks_exact_mut(3).zip(&s.accum) {
                for c in 0..3 {
                    px[c] = self.tone.encode(a[c]);
                }
            }
        }
        for (v, a) in vis.iter_mut().zip(&alone) {
            v.unoccluded_pixels = *a;
        }
        let clean_depth = if self.cfg.depth_noise.enabled {
            let clean = images.depth.clone();
            self.depth_noise(s, &clean, &mut images.depth, &images.rgb, w, h, index);
            Some(clean)
        } else {
            None
        };
        Ok(FrameRender {
            images,
            clean_depth,
            objects: vis,
        })
    }

    /// Rasterizes all triangles into `s.inv_z` / `s.tri`. With `alone`,
    /// also counts each object's own coverage (its unoccluded render).
    fn raster_pass(&self, s: &mut Scratch, proj: &Projection, mut alone: Option<&mut [u64]>) {
        let Scratch {
            inv_z,
            tri,
            stamp,
            stamp_gen,
            cam,
            ..
        } = s;
        inv_z.fill(0.0);
        tri.fill(NO_TRI);
        let planes = clip_planes(proj);
        for (owner, &(t0, t1)) in self.owner_tris.iter().enumerate() {
            let counting = owner > 0 && alone.is_some();
            if counting {
                *stamp_gen = stamp_gen.wrapping_add(1);
                if *stamp_gen == 0 {
                    stamp.fill(0);
                    *stamp_gen = 1;
                }
            }
            let gen = *stamp_gen;
            let mut count = 0u64;
            for t in t0..t1 {
                let [a, b, c] = self.tris[t];
                let v = [cam[a as usize], cam[b as usize], cam[c as usize]];
                let id = t as u32;
                if counting {
                    draw_triangle(proj, &planes, &v, |p, z| {
                        if z > inv_z[p] {
                            inv_z[p] = z;
                            tri[p] = id;
                        }
                        if stamp[p] != gen {
                            stamp[p] = gen;
                            count += 1;
                        }
                    });
                } else {
                    draw_triangle(proj, &planes, &v, |p, z| {
                        if z > inv_z[p] {
                            inv_z[p] = z;
                            tri[p] = id;
                        }
                    });
                }
            }
            if let (true, Some(al)) = (counting, alone.as_deref_mut()) {
                al[owner - 1] = count;
            }
        }
    }

    /// Renders the shadow map of every shadow-casting light: object
    /// triangles only (the room's walls and floor bound the lit volume and
    /// cast no shadows into it), seen straight down from the light.
    fn shadow_maps(&self, s: &mut Scratch) {
        let size = self.cfg.shadow_map_size as usize;
        let proj = self.shadow_projection();
        let planes = clip_planes(&proj);
        let Scratch { shadow, world, .. } = s;
        for (map, light) in shadow
            .iter_mut()
            .zip(self.lights.iter().filter_map(|l| l.shadow_at))
        {
            map.fill(0.0);
            debug_assert_eq!(map.len(), size * size);
            for t in self.owner_tris[0].1..self.tris.len() {
                let [a, b, c] = self.tris[t];
                let v = [
                    sub(world[a as usize], light),
                    sub(world[b as usize], light),
                    sub(world[c as usize], light),
                ];
                draw_triangle(&proj, &planes, &v, |p, z| {
                    if z > map[p] {
                        map[p] = z;
                    }
                });
            }
        }
    }

    fn shadow_projection(&self) -> Projection {
        let size = self.cfg.shadow_map_size as usize;
        let f = 0.5 * size as f64 / (0.5 * self.cfg.shadow_fov_deg.to_radians()).tan();
        let c = 0.5 * size as f64 - 0.5;
        Projection {
            fx: f,
            fy: f,
            cx: c,
            cy: c,
            width: size,
            height: size,
            near: 0.02,
            offset: (0.0, 0.0),
        }
    }

    /// Fraction of light from `light` reaching world point `p` with normal `n`
    /// (2×2 percentage-closer filtering).
    fn lit_fraction(
        &self,
        map: &[f32],
        proj: &Projection,
        light: [f32; 3],
        p: [f32; 3],
        n: [f32; 3],
    ) -> f32 {
        let q0 = sub(p, light);
        let d0 = -q0[2];
        if d0 <= proj.near as f32 {
            return 1.0;
        }
        let f = proj.fx as f32;
        // Normal offset of 1.5 texels at this distance, plus a depth bias.
        let off = 1.5 * d0 / f;
        let q = [q0[0] + n[0] * off, q0[1] + n[1] * off, q0[2] + n[2] * off];
        let d = -q[2];
        if d <= proj.near as f32 {
            return 1.0;
        }
        let c = proj.cx as f32;
        let u = c + f * q[0] / d;
        let v = c - f * q[1] / d;
        let size = proj.width;
        if !(u >= 0.0 && v >= 0.0 && u < (size - 1) as f32 && v < (size - 1) as f32) {
            return 1.0;
        }
        let (iu, iv) = (u as usize, v as usize);
        let (tu, tv) = (u - iu as f32, v - iv as f32);
        let bias = 0.01 + 0.01 * d;
        let lit = |x: usize, y: usize| {
            let iz = map[y * size + x];
            if iz <= 0.0 || 1.0 / iz >= d - bias {
                1.0
            } else {
                0.0
            }
        };
        let top = lit(iu, iv) * (1.0 - tu) + lit(iu + 1, iv) * tu;
        let bot = lit(iu, iv + 1) * (1.0 - tu) + lit(iu + 1, iv + 1) * tu;
        top * (1.0 - tv) + bot * tv
    }

    /// Resolves the triangle buffer. With `geometry`, writes depth,
    /// instance, NOCS and visibility (and RGB when `weight` is `None`);
    /// with `weight = Some(w)`, adds `w ×` the tone-mapped colour to
    /// `s.accum` instead of writing RGB.
    fn resolve(
        &self,
        s: &mut Scratch,
        proj: &Projection,
        c2w: &[[f32; 4]; 3],
        cam_world: [f32; 3],
        mut geometry: Option<(&mut FrameImages, &mut [ObjectVisibility])>,
        weight: Option<f32>,
    ) {
        let (w, h) = (proj.width, proj.height);
        let sproj = self.shadow_projection();
        let rot = |v: [f32; 3]| -> [f32; 3] {
            [
                c2w[0][0] * v[0] + c2w[0][1] * v[1] + c2w[0][2] * v[2],
                c2w[1][0] * v[0] + c2w[1][1] * v[1] + c2w[1][2] * v[2],
                c2w[2][0] * v[0] + c2w[2][1] * v[1] + c2w[2][2] * v[2],
            ]
        };
        let shade_rgb =
            geometry.is_none() || weight.is_none_or(|x| x > 0.0) || self.cfg.depth_noise.enabled;
        let bg = self.cfg.background.map(|c| self.tone.curve(c));
        for j in 0..h {
            let dv = -((j as f64 + proj.offset.1 - proj.cy) / proj.fy) as f32;
            for i in 0..w {
                let p = j * w + i;
                let t = s.tri[p];
                let du = ((i as f64 + proj.offset.0 - proj.cx) / proj.fx) as f32;
                let dir = [du, dv, -1.0];
                let mut colour = bg;
                let mut dark_spec = false;
                if t != NO_TRI {
                    let t = t as usize;
                    let [ia, ib, ic] = self.tris[t].map(|v| v as usize);
                    let (a, b, c) = (s.cam[ia], s.cam[ib], s.cam[ic]);
                    let (depth, b1, b2) = match ray_triangle(a, b, c, dir) {
                        Some((d, b1, b2)) if d > 0.0 => (d, b1, b2),
                        // Edge-on: fall back to the rasterized depth at a vertex.
                        _ => (1.0 / s.inv_z[p], 0.0, 0.0),
                    };
                    // Clamp the barycentrics into the triangle (sub-pixel snapping can
                    // put a sample a hair outside it).
                    let (mut c1, mut c2) = (b1.max(0.0), b2.max(0.0));
                    let sum = c1 + c2;
                    if sum > 1.0 {
                        c1 /= sum;
                        c2 /= sum;
                    }
                    let owner = usize::from(self.tri_owner[t]);
                    let lp = lerp_bary(self.local[ia], self.local[ib], self.local[ic], c1, c2);
                    if let Some((im, vis)) = geometry.as_mut() {
                        im.depth[p] = depth;
                        if owner > 0 {
                            im.instance[p] = self.instance_ids[owner];
                            for (dst, &v) in im.nocs[3 * p..3 * p + 3].iter_mut().zip(&lp) {
                                *dst = nocs_to_u16(f64::from(v));
                            }
                            let v = &mut vis[owner - 1];
                            v.visible_pixels += 1;
                            let (x, y) = (i as u32, j as u32);
                            v.bbox_2d = Some(match v.bbox_2d {
                                None => [x, y, x + 1, y + 1],
                                Some(bb) => [
                                    bb[0].min(x),
                                    bb[1].min(y),
                                    bb[2].max(x + 1),
                                    bb[3].max(y + 1),
                                ],
                            });
                        }
                    }
                    if shade_rgb {
                        let mat = self.material(t);
                        // Face normal, facing the camera.
                        let mut n_cam = s.tri_n[t];
                        let hit = [dir[0] * depth, dir[1] * depth, dir[2] * depth];
                        if dot(n_cam, hit) > 0.0 {
                            n_cam = [-n_cam[0], -n_cam[1], -n_cam[2]];
                        }
                        let n = rot(n_cam);
                        let pw = apply(c2w, &hit);
                        let n_local = self.tri_nl[t];
                        let uv = {
                            let (ua, ub, uc) = (self.uv[ia], self.uv[ib], self.uv[ic]);
                            [
                                ua[0] + c1 * (ub[0] - ua[0]) + c2 * (uc[0] - ua[0]),
                                ua[1] + c1 * (ub[1] - ua[1]) + c2 * (uc[1] - ua[1]),
                            ]
                        };
                        let mut alb = albedo(mat, lp, n_local, uv, &self.lut);
                        let (mut ks, mut shin) = (mat.specular, mat.shininess.max(1.0));
                        if mat.glass {
                            alb = alb.map(|c| c * 0.35);
                            ks = ks.max(0.8);
                            shin = shin.max(60.0);
                        }
                        let rad = self.shade(
                            s,
                            &sproj,
                            pw,
                            n,
                            normalize(sub(cam_world, pw)),
                            alb,
                            ks,
                            shin,
                        );
                        colour = rad.map(|c| self.tone.curve(c));
                        dark_spec = (ks >= 0.5 || mat.glass)
                            && (0.2126 * colour[0] + 0.7152 * colour[1] + 0.0722 * colour[2])
                                < self.cfg.depth_noise.dark_threshold;
                    }
                }
                if let Some((im, _)) = geometry.as_mut() {
                    s.dark_spec[p] = dark_spec;
                    if weight.is_none() {
                        for (dst, &c) in im.rgb[3 * p..3 * p + 3].iter_mut().zip(&colour) {
                            *dst = self.tone.encode(c);
                        }
                    }
                }
                if let Some(wt) = weight {
                    if wt > 0.0 {
                        let a = &mut s.accum[p];
                        for ch in 0..3 {
                            a[ch] += wt * colour[ch];
                        }
                    }
                }
            }
        }
    }

    /// Radiance at world point `p` with normal `n`, view direction `v`.
    #[allow(clippy::too_many_arguments)]
    fn shade(
        &self,
        s: &Scratch,
        sproj: &Projection,
        p: [f32; 3],
        n: [f32; 3],
        v: [f32; 3],
        alb: [f32; 3],
        ks: f32,
        shin: f32,
    ) -> [f32; 3] {
        let amb = self.spec.room.ambient;
        // Below this cosine the lobe is under 1/1024 of its peak.
        let spec_cut = shade::exp2_fast(-10.0 / shin);
        let mut diff = [amb[0], amb[1], amb[2]];
        let mut spec = [0.0f32; 3];
        let mut map_i = 0;
        for g in &self.lights {
            let vis = match g.shadow_at {
                Some(at) => {
                    let f = self.lit_fraction(&s.shadow[map_i], sproj, at, p, n);
                    map_i += 1;
                    f
                }
                None => 1.0,
            };
            if vis <= 0.0 {
                continue;
            }
            for &(lp, li) in &g.samples {
                let l = sub(lp, p);
                let d2 = dot(l, l).max(1e-4);
                let inv_d = 1.0 / d2.sqrt();
                let ld = [l[0] * inv_d, l[1] * inv_d, l[2] * inv_d];
                let ndl = dot(n, ld);
                if ndl <= 0.0 {
                    continue;
                }
                let mut e = vis / d2;
                if g.downward {
                    e *= ld[2].max(0.0);
                }
                let hv = normalize([ld[0] + v[0], ld[1] + v[1], ld[2] + v[2]]);
                let ndh = dot(n, hv);
                let sp = if ks > 0.0 && ndh > spec_cut {
                    ks * pow_fast(ndh, shin) * e
                } else {
                    0.0
                };
                for c in 0..3 {
                    diff[c] += li[c] * ndl * e;
                    spec[c] += li[c] * sp;
                }
            }
        }
        [
            alb[0] * diff[0] + spec[0],
            alb[1] * diff[1] + spec[1],
            alb[2] * diff[2] + spec[2],
        ]
    }

    /// Adds sensor noise to `depth` (from `clean`), deterministically per
    /// dataset seed, scene name, frame and pixel.
    #[allow(clippy::too_many_arguments)]
    fn depth_noise(
        &self,
        s: &Scratch,
        clean: &[f32],
        depth: &mut [f32],
        _rgb: &[u8],
        w: usize,
        h: usize,
        frame: usize,
    ) {
        let cfg = &self.cfg.depth_noise;
        // Keyed by the seed and the scene's name: scenes of one dataset get
        // independent noise.
        let name = motfront::hash::fnv1a(
            motfront::hash::FNV1A_OFFSET,
            self.spec.sequence.name.as_bytes(),
        );
        let key = mix64(mix64(self.spec.sequence.seed ^ 0x6e6f_6973_655f_6470) ^ name)
            ^ (frame as u64).wrapping_mul(0x9e37_79b9);
        for j in 0..h {
            for i in 0..w {
                let p = j * w + i;
                let z = clean[p];
                if z <= 0.0 {
                    depth[p] = 0.0;
                    continue;
                }
                let hsh =
                    |salt: u64| mix64(key ^ (p as u64).wrapping_mul(0x2545_f491_4f6c_dd1d) ^ salt);
                let mut edge = false;
                for (di, dj) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (x, y) = (i as i64 + di, j as i64 + dj);
                    if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                        continue;
                    }
                    let zn = clean[y as usize * w + x as usize];
                    if zn <= 0.0 || (zn - z).abs() > cfg.edge_threshold {
                        edge = true;
                    }
                }
                if (edge && unit(hsh(1)) < cfg.edge_dropout)
                    || (s.dark_spec[p] && unit(hsh(2)) < cfg.dark_dropout)
                {
                    depth[p] = 0.0;
                    continue;
                }
                let sigma = cfg.axial_base + cfg.axial_quad * (z - cfg.axial_offset).powi(2);
                let (u1, u2) = (unit(hsh(3)).max(1e-7), unit(hsh(4)));
                let g = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
                let mut zn = z + sigma * g;
                if cfg.quant_step > 0.0 && zn > 0.0 {
                    let q = (1.0 / (zn * cfg.quant_step)).round().max(1.0);
                    zn = 1.0 / (q * cfg.quant_step);
                }
                depth[p] = if zn.is_finite() && zn > 0.0 { zn } else { 0.0 };
            }
        }
    }
}

/// A stateless 64-bit hash (splitmix64 finalizer), the one used for
/// procedural noise; exposed for deterministic per-item choices.
pub fn shade_hash(x: u64) -> u64 {
    mix64(x)
}

/// Camera-frame direction of the ray through pixel coordinates `(u, v)`,
/// scaled so that its z component is −1 (the ray parameter is then the
/// z-distance).
pub fn pixel_ray(k: &motfront::Intrinsics, u: f64, v: f64) -> Vector3<f64> {
    Vector3::new((u - k.cx) / k.fx, -(v - k.cy) / k.fy, -1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_triangle_hits_at_z_distance() {
        let (a, b, c) = ([-1.0, -1.0, -2.0], [1.0, -1.0, -2.0], [0.0, 1.0, -2.0]);
        let (t, b1, b2) = ray_triangle(a, b, c, [0.0, 0.0, -1.0]).unwrap();
        assert!((t - 2.0).abs() < 1e-6);
        assert!(
            (b1 - 0.25).abs() < 1e-6 && (b2 - 0.5).abs() < 1e-6,
            "{b1} {b2}"
        );
        assert!(ray_triangle(a, b, c, [1.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn config_validation_names_the_field() {
        let cfg = RenderConfig {
            supersample: 9,
            ..Default::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("render.supersample"), "{e}");
        let mut cfg = RenderConfig::default();
        cfg.depth_noise.edge_dropout = 2.0;
        assert!(cfg
            .validate()
            .unwrap_err()
            .to_string()
            .contains("depth_noise.edge_dropout"));
        assert!(RenderConfig::default().validate().is_ok());
        let back: RenderConfig =
            toml::from_str(&toml::to_string(&RenderConfig::default()).unwrap()).unwrap();
        assert_eq!(back, RenderConfig::default());
    }
}
