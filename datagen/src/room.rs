//! Rectangular rooms: floor, four walls with a door and a window opening,
//! a ceiling, materials and lights.
//!
//! The room spans `x ∈ [−W/2, W/2]`, `y ∈ [−D/2, D/2]`, `z ∈ [0, H]` in
//! world coordinates (Z up, metres). Its surfaces face into the room. Each
//! opening is a recess through a wall of thickness [`WALL_THICKNESS`]: four
//! reveal quads and a back panel (a closed door, or a bright "sky" pane
//! for the window), so that no ray leaves the room.

use rand::Rng;
use serde::Serialize;

use crate::assets::materials;
use crate::config::RoomConfig;
use crate::spec::{Light, Material, Mesh, Room, Texture};

/// Wall thickness, metres (the depth of the openings).
pub const WALL_THICKNESS: f64 = 0.15;

/// Material slots of the room mesh.
pub mod slot {
    /// Floor.
    pub const FLOOR: u16 = 0;
    /// Walls and reveals.
    pub const WALL: u16 = 1;
    /// Ceiling.
    pub const CEILING: u16 = 2;
    /// Door leaf.
    pub const DOOR: u16 = 3;
    /// Window pane (sky).
    pub const WINDOW: u16 = 4;
}

/// An opening in a wall.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Opening {
    /// Which wall: 0 = y min (south), 1 = x max (east), 2 = y max (north),
    /// 3 = x min (west).
    pub wall: usize,
    /// Start and end along the wall, metres from its first corner.
    pub along: [f64; 2],
    /// Bottom and top height, metres.
    pub height: [f64; 2],
}

/// A sampled room and where its openings are.
#[derive(Clone, Debug)]
pub struct RoomSample {
    /// The room.
    pub room: Room,
    /// The door opening.
    pub door: Opening,
    /// The window opening.
    pub window: Opening,
}

/// Corner, along-wall unit vector and inward normal of wall `w` of a
/// `wx × wy` room.
fn wall_frame(w: usize, wx: f64, wy: f64) -> ([f64; 3], [f64; 3], [f64; 3], f64) {
    let (hx, hy) = (wx / 2.0, wy / 2.0);
    match w {
        0 => ([-hx, -hy, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], wx),
        1 => ([hx, -hy, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], wy),
        2 => ([hx, hy, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], wx),
        _ => ([-hx, hy, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], wy),
    }
}

fn add(a: [f64; 3], b: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] + b[0] * s, a[1] + b[1] * s, a[2] + b[2] * s]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Adds the rectangle `o + s·u + t·v` for `s, t ∈ [0, 1]`, facing `normal`.
fn rect(mesh: &mut Mesh, o: [f64; 3], u: [f64; 3], v: [f64; 3], normal: [f64; 3], m: u16) {
    let base = mesh.positions.len() as u32;
    let pts = [
        o,
        add(o, u, 1.0),
        add(add(o, u, 1.0), v, 1.0),
        add(o, v, 1.0),
    ];
    for p in pts {
        mesh.positions.push(p.map(|x| x as f32));
    }
    let n = cross(u, v);
    let facing = n[0] * normal[0] + n[1] * normal[1] + n[2] * normal[2] > 0.0;
    let tris = if facing {
        [[0, 1, 2], [0, 2, 3]]
    } else {
        [[0, 2, 1], [0, 3, 2]]
    };
    for t in tris {
        mesh.indices.push([base + t[0], base + t[1], base + t[2]]);
        mesh.material.push(m);
    }
}

/// Builds the room mesh for size `[W, D, H]` and the two openings.
pub fn build_mesh(size: [f64; 3], openings: &[&Opening]) -> Mesh {
    let [wx, wy, h] = size;
    let mut mesh = Mesh::default();
    let (hx, hy) = (wx / 2.0, wy / 2.0);
    rect(
        &mut mesh,
        [-hx, -hy, 0.0],
        [wx, 0.0, 0.0],
        [0.0, wy, 0.0],
        [0.0, 0.0, 1.0],
        slot::FLOOR,
    );
    rect(
        &mut mesh,
        [-hx, -hy, h],
        [wx, 0.0, 0.0],
        [0.0, wy, 0.0],
        [0.0, 0.0, -1.0],
        slot::CEILING,
    );
    let up = [0.0, 0.0, 1.0];
    for w in 0..4 {
        let (c, t, n, len) = wall_frame(w, wx, wy);
        let at = |s: f64, z: f64| add(add(c, t, s), up, z);
        let wall_rect = |mesh: &mut Mesh, s0: f64, s1: f64, z0: f64, z1: f64| {
            if s1 - s0 > 1e-9 && z1 - z0 > 1e-9 {
                rect(
                    mesh,
                    at(s0, z0),
                    add([0.0; 3], t, s1 - s0),
                    [0.0, 0.0, z1 - z0],
                    n,
                    slot::WALL,
                );
            }
        };
        match openings.iter().find(|o| o.wall == w) {
            None => wall_rect(&mut mesh, 0.0, len, 0.0, h),
            Some(o) => {
                let ([s0, s1], [z0, z1]) = (o.along, o.height);
                wall_rect(&mut mesh, 0.0, s0, 0.0, h);
                wall_rect(&mut mesh, s1, len, 0.0, h);
                wall_rect(&mut mesh, s0, s1, 0.0, z0);
                wall_rect(&mut mesh, s0, s1, z1, h);
                // Reveals: the opening's sides, going out by the wall thickness.
                let out = [-n[0] * WALL_THICKNESS, -n[1] * WALL_THICKNESS, 0.0];
                let tv = add([0.0; 3], t, 1.0);
                rect(
                    &mut mesh,
                    at(s0, z0),
                    out,
                    [0.0, 0.0, z1 - z0],
                    tv,
                    slot::WALL,
                );
                rect(
                    &mut mesh,
                    at(s1, z0),
                    out,
                    [0.0, 0.0, z1 - z0],
                    [-t[0], -t[1], 0.0],
                    slot::WALL,
                );
                // The sill, or for a door the threshold (floor material), so
                // that the recess has no hole at the bottom.
                let sill = if z0 > 1e-9 { slot::WALL } else { slot::FLOOR };
                rect(
                    &mut mesh,
                    at(s0, z0),
                    out,
                    add([0.0; 3], t, s1 - s0),
                    up,
                    sill,
                );
                rect(
                    &mut mesh,
                    at(s0, z1),
                    out,
                    add([0.0; 3], t, s1 - s0),
                    [0.0, 0.0, -1.0],
                    slot::WALL,
                );
                let back = add(at(s0, z0), out, 1.0);
                let m = if z0 > 1e-9 { slot::WINDOW } else { slot::DOOR };
                rect(
                    &mut mesh,
                    back,
                    add([0.0; 3], t, s1 - s0),
                    [0.0, 0.0, z1 - z0],
                    n,
                    m,
                );
            }
        }
    }
    mesh
}

/// Samples a room: size, openings, materials and lights.
pub fn sample_room<R: Rng>(rng: &mut R, cfg: &RoomConfig) -> RoomSample {
    let r = |rng: &mut R, [lo, hi]: [f64; 2]| {
        if hi > lo {
            rng.random_range(lo..hi)
        } else {
            lo
        }
    };
    let size = [r(rng, cfg.size), r(rng, cfg.size), r(rng, cfg.height)];
    let wall_len = |w: usize| if w % 2 == 0 { size[0] } else { size[1] };
    let door_wall = rng.random_range(0..4);
    let window_wall = (door_wall + rng.random_range(1..4)) % 4;
    let opening = |rng: &mut R, wall: usize, width: f64, z: [f64; 2]| {
        let len = wall_len(wall);
        let width = width.min(len - 0.6);
        let s0 = rng.random_range(0.3..(len - width - 0.3).max(0.31));
        Opening {
            wall,
            along: [s0, s0 + width],
            height: z,
        }
    };
    let door_w = rng.random_range(0.8..1.0);
    let door_h = rng.random_range(2.0..2.15_f64).min(size[2] - 0.2);
    let door = opening(rng, door_wall, door_w, [0.0, door_h]);
    let win_w = rng.random_range(0.8..1.8);
    let sill = rng.random_range(0.75..1.0);
    let win_top = (sill + rng.random_range(0.9..1.4_f64)).min(size[2] - 0.2);
    let window = opening(rng, window_wall, win_w, [sill, win_top]);
    let mesh = build_mesh(size, &[&door, &window]);

    let floor = if rng.random_bool(0.6) {
        materials::wood(rng, 0)
    } else {
        let base = [
            rng.random_range(0.4..0.85),
            rng.random_range(0.4..0.8),
            rng.random_range(0.35..0.75),
        ];
        Material {
            base,
            texture: Texture::Tiles {
                size: rng.random_range(0.3..0.8),
                alt: base.map(|v| v * 0.8),
            },
            specular: rng.random_range(0.1..0.4),
            shininess: 30.0,
            glass: false,
        }
    };
    let wall_base = {
        let g = rng.random_range(0.6..0.95);
        [
            g * rng.random_range(0.9..1.05),
            g,
            g * rng.random_range(0.85..1.05),
        ]
        .map(|v: f32| v.min(1.0))
    };
    let wall = Material {
        base: wall_base,
        texture: if rng.random_bool(0.3) {
            Texture::Tiles {
                size: rng.random_range(0.2..0.5),
                alt: wall_base.map(|v| v * 0.92),
            }
        } else {
            Texture::Fabric {
                freq: rng.random_range(5.0..20.0),
                noise: 0.05,
                seed: rng.random(),
            }
        },
        specular: 0.05,
        shininess: 8.0,
        glass: false,
    };
    let ceiling = Material {
        base: [0.92, 0.92, 0.9],
        texture: Texture::Plain,
        specular: 0.0,
        shininess: 1.0,
        glass: false,
    };
    let door_mat = materials::wood(rng, 2);
    let sky = Material {
        base: [0.75, 0.85, 1.0],
        texture: Texture::Plain,
        specular: 0.0,
        shininess: 1.0,
        glass: false,
    };

    let warm = rng.random_range(0.85..1.0_f32);
    let power = rng.random_range(6.0..12.0_f32) * (size[0] * size[1] / 20.0).max(0.6) as f32;
    let mut lights = vec![Light::Area {
        centre: [0.0, 0.0, (size[2] - 0.02) as f32],
        half: [rng.random_range(0.2..0.6), rng.random_range(0.2..0.6)],
        intensity: [power, power * warm, power * warm * warm],
    }];
    let n_points = rng.random_range(1..=2);
    for i in 0..n_points {
        let p = [
            rng.random_range(-0.35..0.35) * size[0],
            rng.random_range(-0.35..0.35) * size[1],
            size[2] - rng.random_range(0.3..0.8),
        ];
        let k = rng.random_range(2.0..5.0_f32);
        lights.push(Light::Point {
            position: p.map(|v| v as f32),
            intensity: [k, k * warm, k * warm],
            shadows: i == 0,
        });
    }
    let a = rng.random_range(0.12..0.3_f32);
    RoomSample {
        room: Room {
            size,
            mesh,
            materials: vec![floor, wall, ceiling, door_mat, sky],
            lights,
            ambient: [a, a, a * rng.random_range(0.9..1.1)],
        },
        door,
        window,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn room_surfaces_face_inward_and_cover_the_box() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let s = sample_room(&mut rng, &RoomConfig::default());
            let [wx, wy, h] = s.room.size;
            assert!((3.0..=8.0).contains(&wx) && (3.0..=8.0).contains(&wy));
            let m = &s.room.mesh;
            assert_eq!(m.indices.len(), m.material.len());
            let centre = [0.0, 0.0, h / 2.0];
            let mut floor_area = 0.0;
            for (t, &mat) in m.indices.iter().zip(&m.material) {
                let p = |k: usize| m.positions[t[k] as usize].map(f64::from);
                let (a, b, c) = (p(0), p(1), p(2));
                let n = cross(
                    [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
                    [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
                );
                // Every surface faces the room centre (reveals and panels too).
                let to_c = [centre[0] - a[0], centre[1] - a[1], centre[2] - a[2]];
                let dot = n[0] * to_c[0] + n[1] * to_c[1] + n[2] * to_c[2];
                assert!(
                    dot > 0.0 || mat == slot::WALL,
                    "triangle of material {mat} faces away"
                );
                if mat == slot::FLOOR {
                    floor_area += 0.5 * n[2];
                }
                for v in [a, b, c] {
                    assert!(v[0].abs() <= wx / 2.0 + WALL_THICKNESS + 1e-4);
                    assert!(v[1].abs() <= wy / 2.0 + WALL_THICKNESS + 1e-4);
                    assert!((-1e-6..=h + 1e-4).contains(&v[2]));
                }
            }
            // The floor plus the door's threshold in the wall recess.
            let threshold = (s.door.along[1] - s.door.along[0]) * WALL_THICKNESS;
            assert!((floor_area - wx * wy - threshold).abs() < 1e-3);
            assert_ne!(s.door.wall, s.window.wall);
            assert!(s.room.materials.len() == 5 && s.room.lights.len() >= 2);
        }
    }
}
