//! A small hand-built scene (a box room, furniture made of boxes, a
//! moving camera) for tests, benchmarks and examples that must not depend
//! on the sampler.

use std::sync::Arc;

use nalgebra::{Point3, Vector3};

use motfront::geometry::upright_pose;
use motfront::{
    mat4_to_rows, Camera, Class, Frame, Intrinsics, ObjectInfo, ObjectState, Sequence,
    FORMAT_VERSION,
};

use crate::spec::{Asset, Light, Material, Mesh, Room, SceneSpec, Texture};

/// Appends an axis-aligned box (12 triangles, outward normals) to `m`.
pub fn push_box(m: &mut Mesh, lo: [f32; 3], hi: [f32; 3], material: u16) {
    let base = m.positions.len() as u32;
    for k in 0..8u32 {
        let pick = |bit: u32, axis: usize| {
            if (k >> bit) & 1 == 1 {
                hi[axis]
            } else {
                lo[axis]
            }
        };
        m.positions.push([pick(0, 0), pick(1, 1), pick(2, 2)]);
    }
    // Faces as corner quads (counter-clockwise seen from outside).
    let faces = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    for f in faces {
        m.indices.push([base + f[0], base + f[1], base + f[2]]);
        m.indices.push([base + f[0], base + f[2], base + f[3]]);
        m.material.push(material);
        m.material.push(material);
    }
    if let Some(uv) = m.uvs.as_mut() {
        uv.extend((0..8).map(|k| [(k & 1) as f32, ((k >> 1) & 1) as f32]));
    }
}

/// Scales and centres a mesh so that its tight box is centred at the
/// origin with longest side 1; returns the NOCS extent and the factor.
fn normalize_nocs(m: &mut Mesh) -> [f64; 3] {
    let mut lo = [f32::MAX; 3];
    let mut hi = [f32::MIN; 3];
    for p in &m.positions {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let s = ext[0].max(ext[1]).max(ext[2]);
    for p in &mut m.positions {
        for a in 0..3 {
            p[a] = (p[a] - 0.5 * (lo[a] + hi[a])) / s;
        }
    }
    [
        f64::from(ext[0] / s),
        f64::from(ext[1] / s),
        f64::from(ext[2] / s),
    ]
}

fn material(base: [f32; 3], texture: Texture, specular: f32) -> Material {
    Material {
        base,
        texture,
        specular,
        shininess: 24.0,
        glass: false,
    }
}

/// A piece of furniture built from boxes, in NOCS (Y up).
pub fn box_furniture(class: Class, seed: u32, scale: f64) -> Asset {
    let mut m = Mesh::default();
    match class {
        Class::Table | Class::Nightstand | Class::TvStand => {
            // Top and four legs.
            m.positions.reserve(40);
            push_box(&mut m, [-0.6, 0.68, -0.4], [0.6, 0.75, 0.4], 0);
            for (x, z) in [(-0.55, -0.35), (0.5, -0.35), (-0.55, 0.3), (0.5, 0.3)] {
                push_box(&mut m, [x, 0.0, z], [x + 0.05, 0.68, z + 0.05], 1);
            }
        }
        Class::Chair => {
            push_box(&mut m, [-0.25, 0.42, -0.25], [0.25, 0.47, 0.25], 0);
            push_box(&mut m, [-0.25, 0.47, -0.25], [0.25, 0.95, -0.2], 0);
            for (x, z) in [(-0.25, -0.25), (0.21, -0.25), (-0.25, 0.21), (0.21, 0.21)] {
                push_box(&mut m, [x, 0.0, z], [x + 0.04, 0.42, z + 0.04], 1);
            }
        }
        _ => {
            // Sofa / bed / wine cooler: a base block and a back rest.
            push_box(&mut m, [-1.0, 0.0, -0.45], [1.0, 0.45, 0.45], 0);
            push_box(&mut m, [-1.0, 0.45, -0.45], [1.0, 0.85, -0.25], 0);
        }
    }
    let nocs_extent = normalize_nocs(&mut m);
    let tint = (seed % 7) as f32 / 7.0;
    let materials = vec![
        material(
            [0.55 + 0.3 * tint, 0.35, 0.2],
            Texture::Wood {
                rings: 9.0,
                axis: 0,
                dark: [0.25, 0.13, 0.06],
                seed,
            },
            0.25,
        ),
        material(
            [0.6, 0.6, 0.62],
            Texture::Metal {
                freq: 40.0,
                seed: seed + 1,
            },
            0.7,
        ),
    ];
    Asset {
        class,
        mesh: m,
        materials,
        nocs_extent,
        scale,
        source: format!("demo:{}:{seed}", class.name()),
    }
}

/// A closed box room of `size` metres (x, y, height) with tiled floor,
/// fabric walls, one shadowed point light and one area light.
pub fn box_room(size: [f32; 3]) -> Room {
    let mut m = Mesh::default();
    let t = 0.1;
    let [sx, sy, sz] = size;
    push_box(&mut m, [-t, -t, -t], [sx + t, sy + t, 0.0], 0); // floor
    push_box(&mut m, [-t, -t, sz], [sx + t, sy + t, sz + t], 1); // ceiling
    push_box(&mut m, [-t, -t, 0.0], [0.0, sy + t, sz], 1);
    push_box(&mut m, [sx, -t, 0.0], [sx + t, sy + t, sz], 1);
    push_box(&mut m, [0.0, -t, 0.0], [sx, 0.0, sz], 1);
    push_box(&mut m, [0.0, sy, 0.0], [sx, sy + t, sz], 1);
    let materials = vec![
        material(
            [0.7, 0.66, 0.6],
            Texture::Tiles {
                size: 0.5,
                alt: [0.35, 0.3, 0.28],
            },
            0.3,
        ),
        material(
            [0.75, 0.78, 0.8],
            Texture::Fabric {
                freq: 30.0,
                noise: 0.3,
                seed: 9,
            },
            0.05,
        ),
    ];
    let lights = vec![
        Light::Point {
            position: [0.35 * sx, 0.4 * sy, sz - 0.2],
            intensity: [6.0, 5.8, 5.4],
            shadows: true,
        },
        Light::Area {
            centre: [0.7 * sx, 0.6 * sy, sz - 0.05],
            half: [0.4, 0.4],
            intensity: [5.0, 5.0, 5.2],
        },
    ];
    Room {
        size: size.map(f64::from),
        mesh: m,
        materials,
        lights,
        ambient: [0.12, 0.12, 0.13],
    }
}

/// A scene of `num_frames` frames with `num_objects` box-furniture objects
/// in a 5 × 4 m room, the camera orbiting, every other object sliding.
/// Fully determined by `seed`.
pub fn demo_scene(num_objects: usize, num_frames: usize, seed: u64) -> SceneSpec {
    let size = [5.0f32, 4.0, 2.6];
    let room = box_room(size);
    let classes = [
        Class::Chair,
        Class::Table,
        Class::Sofa,
        Class::Nightstand,
        Class::Bed,
        Class::TvStand,
        Class::WineCooler,
    ];
    let mut assets = Vec::new();
    let mut objects = Vec::new();
    let jitter = |k: u64| {
        (crate::render::shade::unit(crate::render::shade::mix64(
            seed.wrapping_mul(31).wrapping_add(k),
        )) as f64)
            - 0.5
    };
    let mut placement = Vec::new();
    for i in 0..num_objects {
        let class = classes[i % classes.len()];
        let scale = match class {
            Class::Chair => 0.9,
            Class::Table | Class::TvStand => 1.2,
            Class::Nightstand => 0.6,
            _ => 1.8,
        } * (1.0 + 0.2 * jitter(100 + i as u64));
        let asset = box_furniture(class, seed as u32 + i as u32, scale);
        let ring = i as f64 / num_objects.max(1) as f64 * std::f64::consts::TAU;
        let centre = Vector3::new(
            2.5 + 1.3 * ring.cos() + 0.3 * jitter(i as u64),
            2.0 + 1.1 * ring.sin() + 0.3 * jitter(50 + i as u64),
            0.0,
        );
        let yaw = std::f64::consts::PI * jitter(200 + i as u64) * 2.0;
        placement.push((centre, yaw, scale, asset.nocs_extent));
        objects.push(ObjectInfo {
            instance_id: i as u32 + 1,
            class,
            moving: i % 2 == 0,
            mesh: asset.source.clone(),
            nocs_extent: asset.nocs_extent,
        });
        assets.push(Arc::new(asset));
    }
    let intrinsics = Intrinsics::default();
    let mut frames = Vec::new();
    for f in 0..num_frames {
        let t = f as f64 / num_frames.max(1) as f64;
        let a = 0.9 * t + std::f64::consts::PI * 1.25 + 0.2 * jitter(999);
        let eye = Point3::new(2.5 + 2.0 * a.cos(), 2.0 + 1.6 * a.sin(), 1.5);
        let target = Point3::new(2.5, 2.0, 0.5);
        let cam = Camera::look_at(intrinsics, eye, target).unwrap_or(Camera {
            intrinsics,
            cam_to_world: nalgebra::Isometry3::identity(),
        });
        let states = placement
            .iter()
            .enumerate()
            .map(|(i, &(c, yaw, scale, ext))| {
                let moving = i % 2 == 0;
                let shift = if moving {
                    Vector3::new(0.25 * t, 0.15 * t, 0.0)
                } else {
                    Vector3::zeros()
                };
                let z = 0.5 * ext[1] * scale; // NOCS y is up: half height above the floor
                let pose = upright_pose(
                    c + shift + Vector3::new(0.0, 0.0, z),
                    yaw + if moving { 0.4 * t } else { 0.0 },
                    scale,
                );
                ObjectState::from_pose(i as u32 + 1, objects[i].class, &pose, ext)
            })
            .collect();
        frames.push(Frame {
            index: f,
            camera_to_world: mat4_to_rows(&cam.cam_to_world.to_homogeneous()),
            objects: states,
        });
    }
    let sequence = Sequence {
        format_version: FORMAT_VERSION,
        name: format!("demo_{seed:05}"),
        seed,
        intrinsics,
        num_frames,
        objects,
        frames,
        generator: serde_json::json!({ "demo": true }),
        description: serde_json::Value::Null,
    };
    SceneSpec {
        sequence,
        assets,
        room,
    }
}
