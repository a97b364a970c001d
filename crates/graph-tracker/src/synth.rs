//! Hand-made sequences for tests and benchmarks: objects moving along
//! straight lines (some crossing), with every object visible in every frame
//! unless occluded on purpose. No rendering involved.

use motfront::geometry::upright_pose;
use motfront::{Class, Frame, Intrinsics, ObjectInfo, ObjectState, Sequence, FORMAT_VERSION};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One object's straight-line trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearObject {
    /// Class.
    pub class: Class,
    /// Centre at frame 0, metres.
    pub start: Vector3<f64>,
    /// Centre displacement per frame, metres.
    pub velocity: Vector3<f64>,
    /// Yaw at frame 0 and per-frame yaw rate, radians.
    pub yaw: (f64, f64),
    /// Longest side, metres.
    pub scale: f64,
    /// NOCS-space box size (longest side 1).
    pub nocs_extent: [f64; 3],
    /// Frames in which the object is hidden (`visible == false`).
    pub hidden: Vec<usize>,
}

/// Builds a sequence from straight-line objects. Instance ids are `1..`.
pub fn linear_sequence(
    name: &str,
    seed: u64,
    num_frames: usize,
    objects: &[LinearObject],
) -> Sequence {
    let infos: Vec<ObjectInfo> = objects
        .iter()
        .enumerate()
        .map(|(k, o)| ObjectInfo {
            instance_id: k as u32 + 1,
            class: o.class,
            moving: o.velocity.norm() > 0.0,
            mesh: format!("procedural:{}:{k}", o.class),
            nocs_extent: o.nocs_extent,
        })
        .collect();
    let frames = (0..num_frames)
        .map(|t| Frame {
            index: t,
            camera_to_world: motfront::mat4_to_rows(&Isometry3::identity().to_homogeneous()),
            objects: objects
                .iter()
                .enumerate()
                .map(|(k, o)| {
                    let c = o.start + o.velocity * t as f64;
                    let pose = upright_pose(c, o.yaw.0 + o.yaw.1 * t as f64, o.scale);
                    let mut s = ObjectState::from_pose(k as u32 + 1, o.class, &pose, o.nocs_extent);
                    let vis = !o.hidden.contains(&t);
                    s.visible = vis;
                    s.visible_fraction = if vis { 1.0 } else { 0.0 };
                    s.visible_pixels = if vis { 1000 } else { 0 };
                    s
                })
                .collect(),
        })
        .collect();
    Sequence {
        format_version: FORMAT_VERSION,
        name: name.to_string(),
        seed,
        intrinsics: Intrinsics::default(),
        num_frames,
        objects: infos,
        frames,
        generator: serde_json::Value::Null,
        description: serde_json::Value::Null,
    }
}

/// Two chairs whose paths cross at mid-sequence, and a static table.
pub fn crossing_sequence(num_frames: usize, seed: u64) -> Sequence {
    let half = num_frames as f64 / 2.0;
    let v = 0.04;
    let chair = |start: Vector3<f64>, vel: Vector3<f64>| LinearObject {
        class: Class::Chair,
        start,
        velocity: vel,
        yaw: (0.3, 0.0),
        scale: 0.8,
        nocs_extent: [0.7, 1.0, 0.7],
        hidden: vec![],
    };
    let objects = vec![
        chair(
            Vector3::new(-v * half, -v * half, 0.4),
            Vector3::new(v, v, 0.0),
        ),
        chair(
            Vector3::new(v * half, -v * half, 0.4),
            Vector3::new(-v, v, 0.0),
        ),
        LinearObject {
            class: Class::Table,
            start: Vector3::new(1.5, 1.0, 0.4),
            velocity: Vector3::zeros(),
            yaw: (0.0, 0.0),
            scale: 1.2,
            nocs_extent: [1.0, 0.6, 0.8],
            hidden: vec![],
        },
    ];
    linear_sequence(&format!("crossing-{seed}"), seed, num_frames, &objects)
}

/// `num_objects` random objects moving along straight lines inside a
/// 5 m × 5 m room at up to `max_speed` metres per frame.
pub fn random_sequence(
    num_objects: usize,
    num_frames: usize,
    max_speed: f64,
    seed: u64,
) -> Sequence {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let objects: Vec<LinearObject> = (0..num_objects)
        .map(|_| {
            let class = Class::ALL[rng.random_range(0..Class::ALL.len())];
            let dir = rng.random::<f64>() * std::f64::consts::TAU;
            let speed = if rng.random::<f64>() < 0.5 {
                0.0
            } else {
                max_speed * rng.random::<f64>()
            };
            let vel = Vector3::new(dir.cos(), dir.sin(), 0.0) * speed;
            let mid = Vector3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                0.4,
            );
            LinearObject {
                class,
                start: mid - vel * (num_frames as f64 / 2.0),
                velocity: vel,
                yaw: (rng.random_range(-3.0..3.0), rng.random_range(-0.02..0.02)),
                scale: rng.random_range(0.5..1.8),
                nocs_extent: [rng.random_range(0.4..1.0), 1.0, rng.random_range(0.4..1.0)],
                hidden: vec![],
            }
        })
        .collect();
    linear_sequence(&format!("random-{seed}"), seed, num_frames, &objects)
}
