//! Scene sampling: room, furniture placement (settled with rapier3d), and
//! the paper's Algorithm 1 for object and camera motion.
//!
//! # Algorithm
//!
//! 1. Draw a room ([`crate::room::sample_room`]) and 5 or more furniture
//!    objects; place each upright at a random collision-free position
//!    (parry3d checks on the objects' convex decompositions and the wall
//!    boxes), then drop and settle all of them with rapier3d (rotations
//!    locked except yaw, so furniture stays upright).
//! 2. Choose `N_obj` of them to move. For every frame `f = 1..F` and every
//!    moving object, up to `N_max` proposals: draw `x_obj ~ U([−σ, σ]³)`
//!    and `θ_obj ~ U([−φ_obj, φ_obj]³)`. Upright furniture uses the x and y
//!    components of `x_obj` as a floor-plane step and the z component of
//!    `θ_obj` as a yaw step (the other components are drawn, to keep the
//!    paper's draw, and dropped). When the parry3d distance `d` to the
//!    nearest obstacle is below `d*`, the step is reflected to point away
//!    from that obstacle and scaled by eq. (1)'s `σ(n, d)` (capped at
//!    `max_weight`). The first collision-free proposal (with `clearance`)
//!    is accepted; if none is, the object keeps its pose for that frame.
//! 3. Smooth each moving object's keyframes `(x, y, yaw)` with one Bezier
//!    curve of degree `F − 1` whose control points are the keyframes,
//!    evaluated at `t = f / (F − 1)` (end points are kept). Re-check every
//!    frame for collisions; a colliding (or too static) result is
//!    re-sampled from step 2, up to `resamples` times.
//! 4. Camera: a frame-0 pose looking at the moving objects from inside the
//!    room; then for every frame, tries `i = 1..N_max` of
//!    `ε_i = ε₀ · [1 + ln(i + 1)]`, `x_cam ~ U([−ε_i, ε_i]³)`,
//!    `θ_cam ~ U([−φ_cam, φ_cam]³)`, `T ← T · T(x_cam, θ_cam)` (camera
//!    frame). A proposal is accepted when it is inside the room at a
//!    plausible height, roll and pitch, free of the objects, and its
//!    interest score ([`interest_score`]) reaches the threshold. The camera
//!    is sampled after the object trajectories are final, so every accepted
//!    score holds for the frames as written.
//!
//! Any failure (no placement, no settle, no collision-free smoothed
//! trajectory, no camera view) skips the room with a reason and draws a
//! new one, up to `max_room_tries` rooms. Every random draw comes from a
//! ChaCha8 stream seeded from `(seed, index, attempt)` only.

use std::f64::consts::{FRAC_PI_2, PI};
use std::sync::Arc;

use motfront::geometry::{nocs_to_z_up, upright_pose};
use motfront::{
    mat4_to_rows, Camera, Class, Frame, ObjectInfo, ObjectState, Pose, Sequence, FORMAT_VERSION,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::query::{self, Ray};
use parry3d::shape::SharedShape;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use crate::assets::{AssetLibrary, LibAsset};
use crate::config::GenConfig;
use crate::room::{sample_room, RoomSample};
use crate::spec::{Room, SceneSpec};
use crate::{Error, Result};

/// Eq. (1): the repulsive weight `σ(n, d)` of a step at try `n` when the
/// nearest obstacle is at distance `d`:
/// `½ σ₀ (1/d − 1/d*)²` if `d < d*` and `n < N_max`, else 1.
pub fn repulsive_weight(n: u32, d: f64, sigma0: f64, d_star: f64, n_max: u32) -> f64 {
    if d < d_star && n < n_max {
        let d = d.max(1e-6);
        0.5 * sigma0 * (1.0 / d - 1.0 / d_star).powi(2)
    } else {
        1.0
    }
}

/// The camera step schedule `ε_i = ε₀ · [1 + ln(i + 1)]` (natural log).
pub fn epsilon(i: u32, eps0: f64) -> f64 {
    eps0 * (1.0 + (f64::from(i) + 1.0).ln())
}

/// Evaluates the Bezier curve with control points `ctrl` at `t ∈ [0, 1]`
/// (de Casteljau, numerically stable for any degree).
pub fn bezier(ctrl: &[f64], t: f64) -> f64 {
    let mut b = ctrl.to_vec();
    let n = b.len();
    for r in 1..n {
        for i in 0..n - r {
            b[i] = (1.0 - t) * b[i] + t * b[i + 1];
        }
    }
    b.first().copied().unwrap_or(0.0)
}

/// Smooths keyframes into `ctrl.len()` samples of their Bezier curve,
/// sample `f` at `t = f / (len − 1)`.
pub fn bezier_smooth(ctrl: &[f64]) -> Vec<f64> {
    let n = ctrl.len();
    if n < 2 {
        return ctrl.to_vec();
    }
    (0..n)
        .map(|f| bezier(ctrl, f as f64 / (n - 1) as f64))
        .collect()
}

/// The rotation of an upright object with yaw `yaw` (NOCS Y to world Z).
pub fn upright_rotation(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * nocs_to_z_up()
}

/// The parry3d isometry (f32) of an object pose (its metric, NOCS-aligned
/// collision frame).
pub fn pose_isometry(pose: &Pose) -> Isometry3<f32> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.cast::<f32>()),
        pose.rotation.cast::<f32>(),
    )
}

/// The four wall boxes of a room (0.5 m thick, outside the room, floor to
/// ceiling), for collision checks.
pub fn wall_shapes(room: &Room) -> Vec<(Isometry3<f32>, SharedShape)> {
    let [wx, wy, h] = room.size.map(|v| v as f32);
    let t = 0.25f32;
    let (hx, hy) = (wx / 2.0, wy / 2.0);
    vec![
        (
            Isometry3::translation(0.0, -hy - t, h / 2.0),
            SharedShape::cuboid(hx + 2.0 * t, t, h / 2.0),
        ),
        (
            Isometry3::translation(0.0, hy + t, h / 2.0),
            SharedShape::cuboid(hx + 2.0 * t, t, h / 2.0),
        ),
        (
            Isometry3::translation(-hx - t, 0.0, h / 2.0),
            SharedShape::cuboid(t, hy + 2.0 * t, h / 2.0),
        ),
        (
            Isometry3::translation(hx + t, 0.0, h / 2.0),
            SharedShape::cuboid(t, hy + 2.0 * t, h / 2.0),
        ),
    ]
}

/// The metric collision shape of every object of a scene spec (in
/// `sequence.objects` order), from its asset's mesh: one convex hull per
/// connected component (the procedural parts) at the object's scale.
pub fn object_shapes(spec: &SceneSpec) -> Vec<SharedShape> {
    spec.assets
        .iter()
        .zip(&spec.sequence.frames[0].objects)
        .map(|(a, o)| crate::assets::collision_shape(&mesh_components(&a.mesh), o.scale))
        .collect()
}

fn mesh_components(mesh: &crate::spec::Mesh) -> Vec<crate::assets::Part> {
    let n = mesh.positions.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for t in &mesh.indices {
        for k in 1..3 {
            let (a, b) = (
                find(&mut parent, t[0] as usize),
                find(&mut parent, t[k] as usize),
            );
            if a != b {
                parent[a] = b;
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, crate::assets::Part> = Default::default();
    for i in 0..n {
        let r = find(&mut parent, i);
        groups
            .entry(r)
            .or_default()
            .push(Point3::from(mesh.positions[i].map(f64::from)));
    }
    groups.into_values().collect()
}

/// One placed object during sampling.
struct Body {
    lib: LibAsset,
    scale: f64,
    shape: SharedShape,
    /// Metric half height (NOCS y extent · scale / 2): the centre height.
    half_h: f64,
    moving: bool,
}

impl Body {
    fn pose(&self, s: &State) -> Pose {
        upright_pose(
            Vector3::new(s.pos.x, s.pos.y, self.half_h),
            s.yaw,
            self.scale,
        )
    }
    fn iso(&self, s: &State) -> Isometry3<f32> {
        pose_isometry(&self.pose(s))
    }
}

/// Floor-plane position and yaw of an object.
#[derive(Clone, Copy, Debug, PartialEq)]
struct State {
    pos: Vector2<f64>,
    yaw: f64,
}

/// Whether two shapes are closer than `margin` (or intersect, for 0).
/// Unsupported shape pairs count as colliding.
fn too_close(
    i1: &Isometry3<f32>,
    s1: &SharedShape,
    a1: &Aabb,
    i2: &Isometry3<f32>,
    s2: &SharedShape,
    a2: &Aabb,
    margin: f32,
) -> bool {
    if !a1.loosened(margin).intersects(a2) {
        return false;
    }
    if margin <= 0.0 {
        return query::intersection_test(i1, &**s1, i2, &**s2).unwrap_or(true);
    }
    match query::contact(i1, &**s1, i2, &**s2, margin) {
        Ok(c) => c.is_some(),
        Err(_) => true,
    }
}

/// The collision world of one frame: walls plus every object's pose.
struct World<'a> {
    walls: &'a [(Isometry3<f32>, SharedShape, Aabb)],
    bodies: &'a [Body],
}

impl World<'_> {
    /// Whether object `k` at `s` is closer than `margin` to any wall or to
    /// another object in `states`.
    fn collides(&self, k: usize, s: &State, states: &[State], margin: f32) -> bool {
        let b = &self.bodies[k];
        let iso = b.iso(s);
        let aabb = b.shape.compute_aabb(&iso);
        for (wi, ws, wa) in self.walls {
            if too_close(&iso, &b.shape, &aabb, wi, ws, wa, margin) {
                return true;
            }
        }
        for (j, o) in self.bodies.iter().enumerate() {
            if j == k {
                continue;
            }
            let oi = o.iso(&states[j]);
            let oa = o.shape.compute_aabb(&oi);
            if too_close(&iso, &b.shape, &aabb, &oi, &o.shape, &oa, margin) {
                return true;
            }
        }
        false
    }

    /// Distance to the nearest obstacle if below `d_star`, with the
    /// floor-plane unit direction pointing away from it.
    fn nearest(&self, k: usize, states: &[State], d_star: f32) -> Option<(f64, Vector2<f64>)> {
        let b = &self.bodies[k];
        let iso = b.iso(&states[k]);
        let aabb = b.shape.compute_aabb(&iso).loosened(d_star);
        let mut best: Option<(f32, Vector3<f32>)> = None;
        let mut consider = |oi: &Isometry3<f32>, os: &SharedShape, oa: &Aabb| {
            if !aabb.intersects(oa) {
                return;
            }
            if let Ok(Some(c)) = query::contact(&iso, &*b.shape, oi, &**os, d_star) {
                if best.is_none_or(|(d, _)| c.dist < d) {
                    best = Some((c.dist, c.normal1.into_inner()));
                }
            }
        };
        for (wi, ws, wa) in self.walls {
            consider(wi, ws, wa);
        }
        for (j, o) in self.bodies.iter().enumerate() {
            if j != k {
                let oi = o.iso(&states[j]);
                consider(&oi, &o.shape, &o.shape.compute_aabb(&oi));
            }
        }
        let (d, n) = best?;
        let away = -Vector2::new(f64::from(n.x), f64::from(n.y));
        let away = away.try_normalize(1e-9).unwrap_or_else(|| {
            // Straight above/below (cannot happen for upright furniture):
            // push towards the room centre.
            (-states[k].pos).try_normalize(1e-9).unwrap_or(Vector2::x())
        });
        Some((f64::from(d.max(0.0)), away))
    }
}

/// Why a room was skipped.
#[derive(Clone, Debug, PartialEq)]
pub struct SkipReason {
    /// The room attempt (0-based).
    pub attempt: u32,
    /// What failed.
    pub reason: String,
}

/// A sampled scene and the rooms skipped on the way.
#[derive(Clone, Debug)]
pub struct Sampled {
    /// The scene.
    pub spec: SceneSpec,
    /// Rooms that could not be completed, with their reasons.
    pub skipped: Vec<SkipReason>,
}

impl Sampled {
    /// Logs the skipped rooms to stderr, one line each, naming the scene.
    pub fn log_skipped(&self) {
        for r in &self.skipped {
            motfront::io::eprint_line(&format!(
                "motfront-gen: {}: room attempt {} skipped: {}",
                self.spec.sequence.name, r.attempt, r.reason
            ));
        }
    }
}

/// The random stream of room attempt `attempt` of scene `index`.
///
/// Each input passes through the SplitMix64 finalizer before the next one
/// is mixed in. (An earlier version added the inputs before hashing, so
/// scene `k` of seed `s` was scene `k + d` of seed `s − d`: datasets
/// generated with nearby seeds shared most of their scenes.)
pub fn scene_rng(seed: u64, index: u64, attempt: u32) -> ChaCha8Rng {
    let h = |v: u64| {
        let mut x = v.wrapping_add(0x9E37_79B9_7F4A_7C15);
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^ (x >> 31)
    };
    ChaCha8Rng::seed_from_u64(h(h(h(seed) ^ index) ^ u64::from(attempt)))
}

/// Samples scene `index` of the set with seed `seed`. Its randomness
/// derives only from `(seed, index)`. Rooms that cannot be completed are
/// logged to stderr and replaced by new ones.
pub fn sample_scene(
    cfg: &GenConfig,
    assets: &AssetLibrary,
    seed: u64,
    index: u64,
) -> Result<SceneSpec> {
    let s = sample_scene_detailed(cfg, assets, seed, index)?;
    s.log_skipped();
    Ok(s.spec)
}

/// [`sample_scene`] without logging: returns the skipped rooms instead.
pub fn sample_scene_detailed(
    cfg: &GenConfig,
    assets: &AssetLibrary,
    seed: u64,
    index: u64,
) -> Result<Sampled> {
    cfg.validate()?;
    let mut skipped = Vec::new();
    for attempt in 0..cfg.max_room_tries {
        let mut rng = scene_rng(seed, index, attempt);
        match try_room(cfg, assets, &mut rng, seed, index, attempt, &skipped) {
            Ok(spec) => return Ok(Sampled { spec, skipped }),
            Err(reason) => skipped.push(SkipReason { attempt, reason }),
        }
    }
    Err(Error::Sampling {
        scene: index,
        attempts: cfg.max_room_tries,
        reason: skipped.last().map(|s| s.reason.clone()).unwrap_or_default(),
    })
}

fn weighted_class<R: Rng>(rng: &mut R, w: &[f64; 7]) -> Class {
    let total: f64 = w.iter().sum();
    let mut x = rng.random_range(0.0..total);
    for (c, &wi) in Class::ALL.iter().zip(w) {
        if x < wi {
            return *c;
        }
        x -= wi;
    }
    Class::Chair
}

fn range_usize<R: Rng>(rng: &mut R, [lo, hi]: [usize; 2]) -> usize {
    rng.random_range(lo..=hi)
}

fn unif3<R: Rng>(rng: &mut R, h: f64) -> Vector3<f64> {
    if h <= 0.0 {
        return Vector3::zeros();
    }
    Vector3::new(
        rng.random_range(-h..=h),
        rng.random_range(-h..=h),
        rng.random_range(-h..=h),
    )
}

#[allow(clippy::too_many_arguments)]
fn try_room(
    cfg: &GenConfig,
    assets: &AssetLibrary,
    rng: &mut ChaCha8Rng,
    seed: u64,
    index: u64,
    attempt: u32,
    skipped: &[SkipReason],
) -> Result<SceneSpec, String> {
    let rs = sample_room(rng, &cfg.room);
    let [wx, wy, _] = rs.room.size;
    let walls: Vec<(Isometry3<f32>, SharedShape, Aabb)> = wall_shapes(&rs.room)
        .into_iter()
        .map(|(i, s)| {
            let a = s.compute_aabb(&i);
            (i, s, a)
        })
        .collect();

    // Objects: classes, assets and sizes.
    let n = range_usize(rng, cfg.placement.num_objects);
    let n_moving = range_usize(rng, cfg.placement.num_moving).min(n);
    let floor_budget = cfg.placement.max_floor_fill * wx * wy;
    let mut used_area = 0.0;
    let mut bodies: Vec<Body> = Vec::with_capacity(n);
    let mut draws = 0;
    while bodies.len() < n {
        draws += 1;
        if draws > 20 * n {
            return Err(format!(
                "room {wx:.2}×{wy:.2} m cannot hold {n} objects (floor fill {:.2})",
                cfg.placement.max_floor_fill
            ));
        }
        let class = weighted_class(rng, &cfg.placement.class_weights);
        let lib = assets.get(class, rng.random(), rng.random());
        let scale = lib.asset.scale;
        let e = lib.asset.nocs_extent;
        let area = e[0] * e[2] * scale * scale;
        let diag = (e[0] * e[0] + e[2] * e[2]).sqrt() * scale;
        if used_area + area > floor_budget || diag > wx.min(wy) - 0.3 {
            continue;
        }
        used_area += area;
        let shape = lib.collision_shape(scale);
        let half_h = 0.5 * e[1] * scale;
        bodies.push(Body {
            lib,
            scale,
            shape,
            half_h,
            moving: false,
        });
    }
    // Place the largest first.
    bodies.sort_by(|a, b| {
        let fa = a.lib.asset.nocs_extent[0] * a.lib.asset.nocs_extent[2] * a.scale * a.scale;
        let fb = b.lib.asset.nocs_extent[0] * b.lib.asset.nocs_extent[2] * b.scale * b.scale;
        fb.total_cmp(&fa)
    });
    let mut states: Vec<State> = Vec::with_capacity(n);
    let clearance = cfg.placement.clearance as f32;
    for k in 0..n {
        let mut placed = None;
        for _ in 0..cfg.placement.tries {
            let yaw = if rng.random_bool(0.6) {
                f64::from(rng.random_range(0..4u8)) * FRAC_PI_2 + rng.random_range(-0.15..0.15)
            } else {
                rng.random_range(-PI..PI)
            };
            let s = State {
                pos: Vector2::new(
                    rng.random_range(-wx / 2.0..wx / 2.0),
                    rng.random_range(-wy / 2.0..wy / 2.0),
                ),
                yaw,
            };
            let world = World {
                walls: &walls,
                bodies: &bodies[..k + 1],
            };
            let mut tmp = states.clone();
            tmp.push(s);
            if !world.collides(k, &s, &tmp, clearance) {
                placed = Some(s);
                break;
            }
        }
        match placed {
            Some(s) => states.push(s),
            None => {
                return Err(format!(
                    "no collision-free position for object {} ({}) after {} tries",
                    k + 1,
                    bodies[k].lib.asset.class,
                    cfg.placement.tries
                ))
            }
        }
    }
    let settle = settle(cfg, &rs, &bodies, &mut states)?;
    {
        let world = World {
            walls: &walls,
            bodies: &bodies,
        };
        for k in 0..n {
            if world.collides(k, &states[k], &states, 0.0) {
                return Err(format!("object {} interpenetrates after settling", k + 1));
            }
        }
    }
    // Choose the moving objects.
    let mut order: Vec<usize> = (0..n).collect();
    for i in 0..n {
        let j = rng.random_range(i..n);
        order.swap(i, j);
    }
    for &k in &order[..n_moving] {
        bodies[k].moving = true;
    }

    // Object motion (Algorithm 1), Bezier smoothing and re-check.
    let nf = cfg.num_frames;
    let world = World {
        walls: &walls,
        bodies: &bodies,
    };
    let mut traj: Option<Vec<Vec<State>>> = None;
    let mut motion_log = Vec::new();
    for resample in 0..=cfg.motion.resamples {
        let (keys, stuck) = object_keyframes(cfg, &world, &states, rng);
        let smooth = smooth_all(&bodies, &keys);
        match check_trajectories(cfg, &world, &smooth) {
            Ok(()) => {
                motion_log
                    .push(json!({"resample": resample, "stuck_proposals": stuck, "ok": true}));
                traj = Some(smooth);
                break;
            }
            Err(why) => motion_log.push(
                json!({"resample": resample, "stuck_proposals": stuck, "ok": false, "reason": why}),
            ),
        }
    }
    let Some(traj) = traj else {
        return Err(format!(
            "no collision-free smoothed trajectory after {} resamples",
            cfg.motion.resamples + 1
        ));
    };

    // Camera.
    let (cams, scores, cam_tries) = sample_camera(cfg, &rs.room, &world, &traj, rng)?;

    // Assemble the sequence. Instance ids follow placement order.
    let name = format!("scene_{index:05}");
    let objects: Vec<ObjectInfo> = bodies
        .iter()
        .enumerate()
        .map(|(k, b)| ObjectInfo {
            instance_id: k as u32 + 1,
            class: b.lib.asset.class,
            moving: b.moving,
            mesh: b.lib.asset.source.clone(),
            nocs_extent: b.lib.asset.nocs_extent,
        })
        .collect();
    let frames: Vec<Frame> = (0..nf)
        .map(|f| Frame {
            index: f,
            camera_to_world: mat4_to_rows(&cams[f].to_homogeneous()),
            objects: bodies
                .iter()
                .enumerate()
                .map(|(k, b)| {
                    ObjectState::from_pose(
                        k as u32 + 1,
                        b.lib.asset.class,
                        &b.pose(&traj[f][k]),
                        b.lib.asset.nocs_extent,
                    )
                })
                .collect(),
        })
        .collect();
    let description = json!({
        "room": {
            "size": rs.room.size,
            "door": rs.door,
            "window": rs.window,
            "wall_thickness": crate::room::WALL_THICKNESS,
            "materials": rs.room.materials.iter().map(material_summary).collect::<Vec<_>>(),
            "lights": rs.room.lights.len(),
        },
        "objects": bodies.iter().enumerate().map(|(k, b)| json!({
            "instance_id": k + 1,
            "class": b.lib.asset.class.name(),
            "moving": b.moving,
            "style": b.lib.style,
            "mesh": b.lib.asset.source,
            "scale": b.scale,
            "convex_parts": b.lib.parts.len(),
            "triangles": b.lib.asset.mesh.indices.len(),
            "materials": b.lib.asset.materials.iter().map(material_summary).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
        "obstacles": bodies.iter().enumerate().filter(|(_, b)| !b.moving).map(|(k, _)| k + 1).collect::<Vec<_>>(),
        "settle": settle,
        "motion": motion_log,
        "camera": { "interest": scores, "tries": cam_tries },
        "room_attempt": attempt,
        "skipped_rooms": skipped.iter().map(|s| json!({"attempt": s.attempt, "reason": s.reason})).collect::<Vec<_>>(),
    });
    let sequence = Sequence {
        format_version: FORMAT_VERSION,
        name,
        seed,
        intrinsics: cfg.intrinsics,
        num_frames: nf,
        objects,
        frames,
        generator: cfg.to_json(),
        description,
    };
    Ok(SceneSpec {
        sequence,
        assets: bodies.iter().map(|b| Arc::clone(&b.lib.asset)).collect(),
        room: rs.room,
    })
}

fn material_summary(m: &crate::spec::Material) -> serde_json::Value {
    use crate::spec::Texture;
    let tex = match &m.texture {
        Texture::Plain => "plain",
        Texture::Wood { .. } => "wood",
        Texture::Fabric { .. } => "fabric",
        Texture::Metal { .. } => "metal",
        Texture::Tiles { .. } => "tiles",
        Texture::Image(_) => "image",
    };
    json!({"texture": tex, "base": m.base, "glass": m.glass})
}

/// Drops the objects onto the floor with rapier3d and lets them settle
/// (rotations locked except yaw). Updates `states`; returns a summary.
fn settle(
    cfg: &GenConfig,
    rs: &RoomSample,
    bodies: &[Body],
    states: &mut [State],
) -> Result<serde_json::Value, String> {
    use rapier3d::prelude::*;
    let mut rb = RigidBodySet::new();
    let mut co = ColliderSet::new();
    let ground = rb.insert(RigidBodyBuilder::fixed());
    let [wx, wy, h] = rs.room.size.map(|v| v as f32);
    co.insert_with_parent(
        ColliderBuilder::cuboid(wx, wy, 0.5)
            .translation(vector![0.0, 0.0, -0.5])
            .build(),
        ground,
        &mut rb,
    );
    for (iso, s) in wall_shapes(&rs.room) {
        co.insert_with_parent(
            ColliderBuilder::new(s).position(iso).build(),
            ground,
            &mut rb,
        );
    }
    let _ = h;
    let drop = cfg.placement.drop_height;
    let mut handles = Vec::with_capacity(bodies.len());
    for (b, s) in bodies.iter().zip(states.iter()) {
        let mut pose = b.pose(s);
        pose.translation.z += drop;
        let body = RigidBodyBuilder::dynamic()
            .position(pose_isometry(&pose))
            .enabled_rotations(false, false, true)
            .linear_damping(2.0)
            .angular_damping(4.0)
            .build();
        let hnd = rb.insert(body);
        co.insert_with_parent(
            ColliderBuilder::new(b.shape.clone())
                .density(300.0)
                .friction(0.8)
                .build(),
            hnd,
            &mut rb,
        );
        handles.push(hnd);
    }
    let params = IntegrationParameters::default();
    let mut pipeline = PhysicsPipeline::new();
    let mut islands = IslandManager::new();
    let mut broad = DefaultBroadPhase::new();
    let mut narrow = NarrowPhase::new();
    let mut ij = ImpulseJointSet::new();
    let mut mj = MultibodyJointSet::new();
    let mut ccd = CCDSolver::new();
    let gravity = vector![0.0, 0.0, -9.81];
    for _ in 0..cfg.placement.settle_steps {
        pipeline.step(
            &gravity,
            &params,
            &mut islands,
            &mut broad,
            &mut narrow,
            &mut rb,
            &mut co,
            &mut ij,
            &mut mj,
            &mut ccd,
            None,
            &(),
            &(),
        );
    }
    let mut max_drift = 0.0f64;
    let mut max_gap = 0.0f64;
    for ((hnd, b), s) in handles.iter().zip(bodies).zip(states.iter_mut()) {
        let Some(body) = rb.get(*hnd) else {
            return Err("rapier lost a body".into());
        };
        let p = body.position();
        let t = p.translation.vector.cast::<f64>();
        if !t.iter().all(|v| v.is_finite()) {
            return Err("settle diverged".into());
        }
        // Yaw of the settled body: its rotation is yaw ∘ nocs_to_z_up.
        let r = p.rotation.cast::<f64>() * nocs_to_z_up().inverse();
        let fwd = r * Vector3::x();
        let yaw = fwd.y.atan2(fwd.x);
        max_drift = max_drift.max((Vector2::new(t.x, t.y) - s.pos).norm());
        max_gap = max_gap.max((t.z - b.half_h).abs());
        if (t.z - b.half_h).abs() > 0.5 * drop + 0.05 {
            return Err(format!(
                "object did not come to rest on the floor (centre {:.3} m, expected {:.3} m)",
                t.z, b.half_h
            ));
        }
        *s = State {
            pos: Vector2::new(t.x, t.y),
            yaw,
        };
    }
    Ok(
        json!({"steps": cfg.placement.settle_steps, "drop_height": drop, "max_horizontal_drift": max_drift, "max_height_residual": max_gap}),
    )
}

/// Algorithm 1, object part: per-frame keyframes of every object.
fn object_keyframes(
    cfg: &GenConfig,
    world: &World,
    init: &[State],
    rng: &mut ChaCha8Rng,
) -> (Vec<Vec<State>>, u32) {
    let m = &cfg.motion;
    let mut cur = init.to_vec();
    let mut keys = vec![cur.clone()];
    let mut stuck = 0;
    let clearance = m.clearance as f32;
    for _f in 1..cfg.num_frames {
        for k in 0..cur.len() {
            if !world.bodies[k].moving {
                continue;
            }
            let near = world.nearest(k, &cur, m.d_star as f32);
            let mut accepted = false;
            for n in 1..=m.n_max {
                let x = unif3(rng, m.sigma);
                let th = unif3(rng, m.phi_obj);
                let mut step = Vector2::new(x.x, x.y);
                if let Some((d, away)) = near {
                    let w = repulsive_weight(n, d, m.sigma0, m.d_star, m.n_max).min(m.max_weight);
                    if d < m.d_star && n < m.n_max {
                        let along = step.dot(&away);
                        if along < 0.0 {
                            step -= 2.0 * along * away;
                        }
                    }
                    step *= w;
                }
                let cand = State {
                    pos: cur[k].pos + step,
                    yaw: cur[k].yaw + th.z,
                };
                if !world.collides(k, &cand, &cur, clearance) {
                    cur[k] = cand;
                    accepted = true;
                    break;
                }
            }
            if !accepted {
                stuck += 1;
            }
        }
        keys.push(cur.clone());
    }
    (keys, stuck)
}

fn smooth_all(bodies: &[Body], keys: &[Vec<State>]) -> Vec<Vec<State>> {
    let nf = keys.len();
    let mut out = keys.to_vec();
    for (k, b) in bodies.iter().enumerate() {
        if !b.moving {
            continue;
        }
        let xs: Vec<f64> = keys.iter().map(|f| f[k].pos.x).collect();
        let ys: Vec<f64> = keys.iter().map(|f| f[k].pos.y).collect();
        let yaws: Vec<f64> = keys.iter().map(|f| f[k].yaw).collect();
        let (sx, sy, syaw) = (bezier_smooth(&xs), bezier_smooth(&ys), bezier_smooth(&yaws));
        for f in 0..nf {
            out[f][k] = State {
                pos: Vector2::new(sx[f], sy[f]),
                yaw: syaw[f],
            };
        }
    }
    out
}

fn check_trajectories(cfg: &GenConfig, world: &World, traj: &[Vec<State>]) -> Result<(), String> {
    for (f, states) in traj.iter().enumerate() {
        for k in 0..states.len() {
            if world.bodies[k].moving && world.collides(k, &states[k], states, 0.0) {
                return Err(format!("smoothed object {} collides at frame {f}", k + 1));
            }
        }
    }
    for (k, b) in world.bodies.iter().enumerate() {
        if b.moving {
            let p0 = traj[0][k].pos;
            let mean = traj.iter().map(|s| (s[k].pos - p0).norm()).sum::<f64>() / traj.len() as f64;
            if mean < cfg.motion.min_mean_displacement {
                return Err(format!(
                    "moving object {} moves only {mean:.3} m on average",
                    k + 1
                ));
            }
        }
    }
    Ok(())
}

/// The interest score of a view: `Σ_k w_k · v_k`, where `w_k` is
/// `weight_moving` or `weight_static` and `v_k ∈ [0, 1]` is the fraction of
/// the object's 9 probe points (its centre and its 3D box corners pulled
/// halfway to the centre) that project into the image, lie between 0.1 m
/// and 15 m in front of the camera, and are not hidden behind another
/// object (a parry3d ray cast against the others' collision shapes).
pub fn interest_score(
    cfg: &GenConfig,
    camera: &Isometry3<f64>,
    poses: &[Pose],
    extents: &[[f64; 3]],
    moving: &[bool],
    shapes: &[SharedShape],
) -> f64 {
    let cam = Camera {
        intrinsics: cfg.intrinsics,
        cam_to_world: *camera,
    };
    let eye = camera.translation.vector.cast::<f32>();
    let isos: Vec<Isometry3<f32>> = poses.iter().map(pose_isometry).collect();
    let mut score = 0.0;
    for k in 0..poses.len() {
        let half = Vector3::from(extents[k]) * 0.25;
        let mut probes = vec![Point3::origin()];
        for c in 0..8 {
            let s = |bit: usize| if (c >> bit) & 1 == 1 { 1.0 } else { -1.0 };
            probes.push(Point3::new(s(0) * half.x, s(1) * half.y, s(2) * half.z));
        }
        let mut seen = 0;
        for p in &probes {
            let w = poses[k].transform_point(p);
            let Some((u, v, d)) = cam.world_to_pixel(&w) else {
                continue;
            };
            if !cam.intrinsics.contains(u, v) || !(0.1..15.0).contains(&d) {
                continue;
            }
            let dir = w.coords.cast::<f32>() - eye;
            let dist = dir.norm();
            let Some(dir) = dir.try_normalize(1e-6) else {
                continue;
            };
            let ray = Ray::new(Point3::from(eye), dir);
            let blocked = (0..poses.len())
                .any(|j| j != k && shapes[j].cast_ray(&isos[j], &ray, dist, true).is_some());
            if !blocked {
                seen += 1;
            }
        }
        let wk = if moving[k] {
            cfg.camera.weight_moving
        } else {
            cfg.camera.weight_static
        };
        score += wk * f64::from(seen) / probes.len() as f64;
    }
    score
}

/// Roll and pitch of a camera-to-world rotation (OpenGL axes): pitch is
/// the elevation of the view direction, roll the tilt of the image x axis
/// out of the horizontal plane.
pub fn roll_pitch(r: &UnitQuaternion<f64>) -> (f64, f64) {
    let view = r * -Vector3::z();
    let right = r * Vector3::x();
    let up = r * Vector3::y();
    (right.z.atan2(up.z), view.z.clamp(-1.0, 1.0).asin())
}

fn camera_ok(
    cfg: &GenConfig,
    room: &Room,
    world: &World,
    states: &[State],
    iso: &Isometry3<f64>,
) -> bool {
    let c = &cfg.camera;
    let p = iso.translation.vector;
    let [wx, wy, h] = room.size;
    let m = c.radius;
    if p.x.abs() > wx / 2.0 - m
        || p.y.abs() > wy / 2.0 - m
        || p.z < c.height[0]
        || p.z > c.height[1].min(h - m)
    {
        return false;
    }
    let (roll, pitch) = roll_pitch(&iso.rotation);
    if roll.abs() > c.max_roll || pitch < c.pitch[0] || pitch > c.pitch[1] {
        return false;
    }
    let ball = SharedShape::ball(c.radius as f32);
    let bi = Isometry3::translation(p.x as f32, p.y as f32, p.z as f32);
    let ba = ball.compute_aabb(&bi);
    world.bodies.iter().zip(states).all(|(b, s)| {
        let oi = b.iso(s);
        !too_close(
            &bi,
            &ball,
            &ba,
            &oi,
            &b.shape,
            &b.shape.compute_aabb(&oi),
            0.0,
        )
    })
}

type CameraTrack = (Vec<Isometry3<f64>>, Vec<f64>, Vec<u32>);

fn sample_camera(
    cfg: &GenConfig,
    room: &Room,
    world: &World,
    traj: &[Vec<State>],
    rng: &mut ChaCha8Rng,
) -> Result<CameraTrack, String> {
    let c = &cfg.camera;
    let extents: Vec<[f64; 3]> = world
        .bodies
        .iter()
        .map(|b| b.lib.asset.nocs_extent)
        .collect();
    let moving: Vec<bool> = world.bodies.iter().map(|b| b.moving).collect();
    let shapes: Vec<SharedShape> = world.bodies.iter().map(|b| b.shape.clone()).collect();
    let poses_at = |f: usize| -> Vec<Pose> {
        world
            .bodies
            .iter()
            .zip(&traj[f])
            .map(|(b, s)| b.pose(s))
            .collect()
    };
    let score = |iso: &Isometry3<f64>, poses: &[Pose]| {
        interest_score(cfg, iso, poses, &extents, &moving, &shapes)
    };
    let [wx, wy, _] = room.size;
    // Frame 0: look at the moving objects' centroid from a random spot.
    let p0 = poses_at(0);
    let centroid = {
        let (sum, cnt) = p0
            .iter()
            .zip(&moving)
            .filter(|(_, m)| **m)
            .fold((Vector3::zeros(), 0.0), |(s, n), (p, _)| {
                (s + p.translation, n + 1.0)
            });
        if cnt > 0.0 {
            sum / cnt
        } else {
            Vector3::zeros()
        }
    };
    let mut cam = None;
    let mut tries = vec![0u32; traj.len()];
    for t in 0..c.init_tries {
        let m = c.radius + 0.05;
        let eye = Point3::new(
            rng.random_range(-(wx / 2.0 - m)..(wx / 2.0 - m)),
            rng.random_range(-(wy / 2.0 - m)..(wy / 2.0 - m)),
            rng.random_range(c.height[0]..=c.height[1]),
        );
        let target = Point3::from(
            centroid
                + Vector3::new(
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.2..0.2),
                ),
        );
        let Some(view) = Camera::look_at(cfg.intrinsics, eye, target) else {
            continue;
        };
        let iso = view.cam_to_world;
        if !camera_ok(cfg, room, world, &traj[0], &iso) {
            continue;
        }
        let s = score(&iso, &p0);
        if s >= c.interest_threshold {
            cam = Some((iso, s));
            tries[0] = t + 1;
            break;
        }
    }
    let Some((mut cur, s0)) = cam else {
        return Err(format!(
            "no initial camera view with interest >= {} in {} tries",
            c.interest_threshold, c.init_tries
        ));
    };
    let mut cams = vec![cur];
    let mut scores = vec![s0];
    for f in 1..traj.len() {
        let poses = poses_at(f);
        let mut accepted = None;
        for i in 1..=c.n_max {
            let e = epsilon(i, c.eps0);
            let x = unif3(rng, e);
            let th = unif3(rng, c.phi_cam);
            let step = Isometry3::from_parts(
                Translation3::from(x),
                UnitQuaternion::from_euler_angles(th.x, th.y, th.z),
            );
            let cand = cur * step;
            if !camera_ok(cfg, room, world, &traj[f], &cand) {
                continue;
            }
            let s = score(&cand, &poses);
            if s >= c.interest_threshold {
                accepted = Some((cand, s));
                tries[f] = i;
                break;
            }
        }
        let Some((next, s)) = accepted else {
            return Err(format!(
                "no camera pose with interest >= {} at frame {f} in {} tries",
                c.interest_threshold, c.n_max
            ));
        };
        cur = next;
        cams.push(cur);
        scores.push(s);
    }
    Ok((cams, scores, tries))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bezier_keeps_ends_and_matches_bernstein() {
        let c = [0.0, 1.0, 3.0, 2.0];
        assert_eq!(bezier(&c, 0.0), 0.0);
        assert_eq!(bezier(&c, 1.0), 2.0);
        // Cubic Bernstein at t = 0.5: (0 + 3·1 + 3·3 + 2) / 8 = 14/8.
        assert!((bezier(&c, 0.5) - 1.75).abs() < 1e-12);
        let s = bezier_smooth(&c);
        assert_eq!(s.len(), 4);
        // t = 1/3: (8·0 + 12·1 + 6·3 + 1·2) / 27 = 32/27.
        assert!((s[1] - 32.0 / 27.0).abs() < 1e-12);
    }

    #[test]
    fn roll_pitch_of_look_at() {
        let cam = Camera::look_at(
            motfront::Intrinsics::default(),
            Point3::new(0.0, 0.0, 1.5),
            Point3::new(1.0, 0.0, 0.5),
        )
        .unwrap();
        let (roll, pitch) = roll_pitch(&cam.cam_to_world.rotation);
        assert!(roll.abs() < 1e-12);
        assert!((pitch + std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }

    #[test]
    fn scene_rng_depends_on_all_inputs() {
        let a: u64 = scene_rng(1, 2, 0).random();
        assert_eq!(a, scene_rng(1, 2, 0).random::<u64>());
        assert_ne!(a, scene_rng(1, 3, 0).random::<u64>());
        assert_ne!(a, scene_rng(2, 2, 0).random::<u64>());
        assert_ne!(a, scene_rng(1, 2, 1).random::<u64>());
        // Seeds and indices with equal sums give unrelated streams: no two
        // of these 20,000 (seed, index) pairs share a first draw.
        let mut seen = std::collections::HashSet::new();
        for seed in 0..100u64 {
            for index in 0..200u64 {
                assert!(
                    seen.insert(scene_rng(seed, index, 0).random::<u64>()),
                    "seed {seed}, index {index} repeats a stream"
                );
            }
        }
    }
}
