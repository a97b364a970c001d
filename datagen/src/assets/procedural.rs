//! Parametric furniture for the seven MOTFront classes.
//!
//! Each generator builds a metric mesh (Y up, front facing +Z) out of
//! closed convex parts, with dimensions, part counts and styles drawn from
//! the seed: chairs with or without arms, slatted or solid backs, four legs
//! or a pedestal; rectangular or round tables on legs, trestles or a
//! pedestal; two- or three-seat sofas with or without arms, some L-shaped;
//! single or double beds with or without head- and footboards; tv stands
//! with shelves and doors; tall wine coolers with a glass door; nightstands
//! with drawers.

use motfront::Class;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::builder::{MeshBuilder, Part};
use super::materials as mat;
use crate::spec::{Asset, Material};

/// A generated asset and its convex parts (NOCS frame).
pub struct Generated {
    /// The asset.
    pub asset: Asset,
    /// Convex decomposition in NOCS coordinates.
    pub parts: Vec<Part>,
    /// A short style summary (for scene descriptions).
    pub style: String,
}

fn class_salt(class: Class) -> u64 {
    0x9E37_79B9_7F4A_7C15u64.wrapping_mul(u64::from(class.id()) + 1)
}

/// Generates the procedural asset of `class` for `seed`.
pub fn generate(class: Class, seed: u64) -> Generated {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ class_salt(class));
    let mut b = MeshBuilder::new();
    let (materials, style) = match class {
        Class::Chair => chair(&mut rng, &mut b),
        Class::Table => table(&mut rng, &mut b),
        Class::Sofa => sofa(&mut rng, &mut b),
        Class::Bed => bed(&mut rng, &mut b),
        Class::TvStand => tv_stand(&mut rng, &mut b),
        Class::WineCooler => wine_cooler(&mut rng, &mut b),
        Class::Nightstand => nightstand(&mut rng, &mut b),
    };
    let (mesh, parts, nocs_extent, scale) = b.finish();
    Generated {
        asset: Asset {
            class,
            mesh,
            materials,
            nocs_extent,
            scale,
            source: format!("procedural:{}:{seed}", class.name()),
        },
        parts,
        style,
    }
}

fn u<R: Rng>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

/// Four legs under a `w × d` footprint, from y = 0 to `h`.
#[allow(clippy::too_many_arguments)]
fn four_legs<R: Rng>(
    rng: &mut R,
    b: &mut MeshBuilder,
    w: f64,
    d: f64,
    h: f64,
    inset: f64,
    t: f64,
    m: u16,
) {
    let round = rng.random_bool(0.4);
    for sx in [-1.0, 1.0] {
        for sz in [-1.0, 1.0] {
            let c = [
                sx * (w / 2.0 - inset - t),
                h / 2.0,
                sz * (d / 2.0 - inset - t),
            ];
            if round {
                b.frustum(c, t * 0.8, t, h / 2.0, 1, 10, m);
            } else {
                b.cuboid(c, [t, h / 2.0, t], m);
            }
        }
    }
}

fn chair<R: Rng>(rng: &mut R, b: &mut MeshBuilder) -> (Vec<Material>, String) {
    let frame = if rng.random_bool(0.7) {
        mat::wood(rng, 1)
    } else {
        mat::metal(rng)
    };
    let seat_mat = if rng.random_bool(0.6) {
        mat::fabric(rng)
    } else {
        mat::wood(rng, 2)
    };
    let (w, d) = (u(rng, 0.40, 0.56), u(rng, 0.40, 0.55));
    let sh = u(rng, 0.42, 0.50);
    let st = u(rng, 0.03, 0.08);
    b.cuboid([0.0, sh - st / 2.0, 0.0], [w / 2.0, st / 2.0, d / 2.0], 1);
    let pedestal = rng.random_bool(0.25);
    if pedestal {
        b.prism(
            [0.0, (sh - st) / 2.0 + 0.02, 0.0],
            0.03,
            (sh - st) / 2.0 - 0.02,
            1,
            12,
            0,
        );
        let r = u(rng, 0.22, 0.3);
        b.frustum([0.0, 0.025, 0.0], r, r * 0.8, 0.025, 1, 5, 0);
    } else {
        let t = u(rng, 0.012, 0.025);
        four_legs(rng, b, w, d, sh - st, 0.01, t, 0);
        if rng.random_bool(0.4) {
            let y = u(rng, 0.1, 0.2);
            for sx in [-1.0, 1.0] {
                b.cuboid(
                    [sx * (w / 2.0 - 0.01 - t), y, 0.0],
                    [t * 0.6, t * 0.6, d / 2.0 - 0.01 - t],
                    0,
                );
            }
        }
    }
    let bh = u(rng, 0.32, 0.55);
    let bt = u(rng, 0.02, 0.05);
    let tilt = -u(rng, 0.0, 0.22);
    let slatted = rng.random_bool(0.45);
    let zb = -d / 2.0 + bt / 2.0;
    let yb = sh + bh / 2.0;
    let dz = (bh / 2.0) * tilt.sin(); // the back's centre shifts back with the tilt
    if slatted {
        let post = 0.02;
        for sx in [-1.0, 1.0] {
            b.oriented_box(
                [sx * (w / 2.0 - post), yb, zb + dz],
                [post, bh / 2.0, bt / 2.0],
                tilt,
                0,
            );
        }
        let rail = u(rng, 0.03, 0.07);
        let top_y = sh + bh - rail / 2.0;
        let dz_top = (bh / 2.0 - rail / 2.0) * tilt.sin();
        b.oriented_box(
            [0.0, top_y, zb + dz + dz_top],
            [w / 2.0 - post, rail / 2.0, bt / 2.0 * 0.8],
            tilt,
            0,
        );
        let n = rng.random_range(2..=5);
        let sw = u(rng, 0.015, 0.035);
        for i in 0..n {
            let x = -w / 2.0 + 2.0 * post + (w - 4.0 * post) * (f64::from(i) + 0.5) / f64::from(n);
            b.oriented_box(
                [x, yb - rail / 2.0, zb + dz],
                [sw, bh / 2.0 - rail / 2.0, bt / 3.0],
                tilt,
                0,
            );
        }
    } else {
        b.oriented_box([0.0, yb, zb + dz], [w / 2.0, bh / 2.0, bt / 2.0], tilt, 1);
    }
    let arms = rng.random_bool(0.35);
    if arms {
        let ah = u(rng, 0.18, 0.26);
        let at = 0.025;
        for sx in [-1.0, 1.0] {
            let x = sx * (w / 2.0 - at);
            b.cuboid(
                [x, sh + ah / 2.0, d / 2.0 - at * 2.0],
                [at * 0.8, ah / 2.0, at * 0.8],
                0,
            );
            b.cuboid(
                [x, sh + ah + at / 2.0, 0.0],
                [at, at / 2.0, d / 2.0 - at],
                0,
            );
        }
    }
    let style = format!(
        "chair: {} back, {}, {}",
        if slatted { "slatted" } else { "solid" },
        if pedestal { "pedestal" } else { "4 legs" },
        if arms { "armrests" } else { "no armrests" }
    );
    (vec![frame, seat_mat], style)
}

fn table<R: Rng>(rng: &mut R, b: &mut MeshBuilder) -> (Vec<Material>, String) {
    let top = mat::wood(rng, 0);
    let legs = if rng.random_bool(0.6) {
        mat::wood(rng, 1)
    } else {
        mat::metal(rng)
    };
    let h = u(rng, 0.70, 0.78);
    let tt = u(rng, 0.025, 0.05);
    let round = rng.random_bool(0.35);
    let style;
    if round {
        let r = u(rng, 0.4, 0.65);
        b.prism([0.0, h - tt / 2.0, 0.0], r, tt / 2.0, 1, 32, 0);
        if rng.random_bool(0.5) {
            b.prism(
                [0.0, (h - tt) / 2.0, 0.0],
                u(rng, 0.04, 0.08),
                (h - tt) / 2.0,
                1,
                16,
                1,
            );
            let fr = u(rng, 0.22, r * 0.8);
            b.frustum([0.0, 0.02, 0.0], fr, fr * 0.9, 0.02, 1, 24, 1);
            style = "table: round, pedestal".to_string();
        } else {
            let s = r * std::f64::consts::FRAC_1_SQRT_2 * 1.6;
            let t = u(rng, 0.015, 0.03);
            four_legs(rng, b, s, s, h - tt, 0.0, t, 1);
            style = "table: round, 4 legs".to_string();
        }
    } else {
        let w = u(rng, 0.8, 1.8);
        let d = u(rng, 0.6, 1.0_f64.min(w));
        b.cuboid([0.0, h - tt / 2.0, 0.0], [w / 2.0, tt / 2.0, d / 2.0], 0);
        if rng.random_bool(0.65) {
            let t = u(rng, 0.02, 0.04);
            let inset = u(rng, 0.02, 0.08);
            four_legs(rng, b, w, d, h - tt, inset, t, 1);
            if rng.random_bool(0.5) {
                let ah = u(rng, 0.05, 0.1);
                let y = h - tt - ah / 2.0;
                let (ix, iz) = (w / 2.0 - inset - t, d / 2.0 - inset - t);
                b.cuboid([0.0, y, iz], [ix, ah / 2.0, 0.01], 1);
                b.cuboid([0.0, y, -iz], [ix, ah / 2.0, 0.01], 1);
                b.cuboid([ix, y, 0.0], [0.01, ah / 2.0, iz], 1);
                b.cuboid([-ix, y, 0.0], [0.01, ah / 2.0, iz], 1);
                style = "table: rectangular, 4 legs, apron".to_string();
            } else {
                style = "table: rectangular, 4 legs".to_string();
            }
        } else {
            let x = w / 2.0 - u(rng, 0.1, 0.25);
            let pt = u(rng, 0.025, 0.05);
            let ph = h - tt - 0.04;
            for sx in [-1.0, 1.0] {
                b.cuboid([sx * x, 0.04 + ph / 2.0, 0.0], [pt, ph / 2.0, d * 0.3], 1);
                b.cuboid([sx * x, 0.02, 0.0], [pt * 1.5, 0.02, d * 0.42], 1);
            }
            b.cuboid([0.0, u(rng, 0.15, 0.4), 0.0], [x, 0.03, 0.02], 1);
            style = "table: rectangular, trestle".to_string();
        }
    }
    (vec![top, legs], style)
}

fn sofa<R: Rng>(rng: &mut R, b: &mut MeshBuilder) -> (Vec<Material>, String) {
    let body = mat::fabric(rng);
    let cushion = if rng.random_bool(0.5) {
        body.clone()
    } else {
        mat::fabric(rng)
    };
    let legs = if rng.random_bool(0.5) {
        mat::wood(rng, 1)
    } else {
        mat::metal(rng)
    };
    let n: u32 = rng.random_range(2..=3);
    let sw = u(rng, 0.55, 0.7);
    let arms = rng.random_bool(0.7);
    let aw = if arms { u(rng, 0.1, 0.22) } else { 0.0 };
    let inner = f64::from(n) * sw;
    let w = inner + 2.0 * aw;
    let d = u(rng, 0.82, 1.0);
    let lh = if rng.random_bool(0.6) {
        u(rng, 0.04, 0.12)
    } else {
        0.0
    };
    let base_top = lh + u(rng, 0.12, 0.22);
    let sh = base_top + u(rng, 0.1, 0.16);
    let back_t = u(rng, 0.15, 0.25);
    let back_h = u(rng, 0.72, 0.95);
    let z_front = d / 2.0;
    let z_back = -d / 2.0;
    // Base.
    b.cuboid(
        [0.0, (lh + base_top) / 2.0, 0.0],
        [w / 2.0, (base_top - lh) / 2.0, d / 2.0],
        0,
    );
    // Seat cushions.
    let cz = (z_front + z_back + back_t) / 2.0;
    let cd = (z_front - z_back - back_t) / 2.0;
    for i in 0..n {
        let x = -inner / 2.0 + sw * (f64::from(i) + 0.5);
        b.cuboid(
            [x, (base_top + sh) / 2.0, cz],
            [sw / 2.0 - 0.005, (sh - base_top) / 2.0, cd - 0.005],
            1,
        );
    }
    // Back.
    b.cuboid(
        [0.0, (base_top + back_h) / 2.0, z_back + back_t / 2.0],
        [w / 2.0, (back_h - base_top) / 2.0, back_t / 2.0],
        0,
    );
    let back_cushions = rng.random_bool(0.5);
    if back_cushions {
        let ch = (back_h - sh) * 0.85;
        for i in 0..n {
            let x = -inner / 2.0 + sw * (f64::from(i) + 0.5);
            b.oriented_box(
                [x, sh + ch / 2.0, z_back + back_t + 0.06],
                [sw / 2.0 - 0.01, ch / 2.0, 0.06],
                -0.12,
                1,
            );
        }
    }
    if arms {
        let ah = u(rng, 0.55, 0.68).min(back_h - 0.05);
        for sx in [-1.0, 1.0] {
            b.cuboid(
                [sx * (w / 2.0 - aw / 2.0), (lh + ah) / 2.0, 0.0],
                [aw / 2.0, (ah - lh) / 2.0, d / 2.0],
                0,
            );
        }
    }
    let l_shape = rng.random_bool(0.3);
    let mut depth_front = z_front;
    if l_shape {
        let ext = u(rng, 0.5, 0.85);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let x = side * (inner / 2.0 - sw / 2.0);
        b.cuboid(
            [x, (lh + base_top) / 2.0, z_front + ext / 2.0 - 0.01],
            [sw / 2.0, (base_top - lh) / 2.0, ext / 2.0 + 0.01],
            0,
        );
        b.cuboid(
            [x, (base_top + sh) / 2.0, z_front + ext / 2.0 - 0.01],
            [sw / 2.0 - 0.005, (sh - base_top) / 2.0, ext / 2.0],
            1,
        );
        depth_front += ext;
    }
    if lh > 0.0 {
        let t = 0.02;
        let inset = 0.04;
        for sx in [-1.0, 1.0] {
            for z in [z_back + inset + t, depth_front - inset - t] {
                b.frustum(
                    [sx * (w / 2.0 - inset - t), lh / 2.0, z],
                    t * 0.7,
                    t,
                    lh / 2.0,
                    1,
                    8,
                    2,
                );
            }
        }
    }
    let style = format!(
        "sofa: {n} seats, {}, {}{}",
        if arms { "arms" } else { "armless" },
        if l_shape { "L-shape" } else { "straight" },
        if back_cushions { ", back cushions" } else { "" }
    );
    (vec![body, cushion, legs], style)
}

fn bed<R: Rng>(rng: &mut R, b: &mut MeshBuilder) -> (Vec<Material>, String) {
    let frame = if rng.random_bool(0.6) {
        mat::wood(rng, 2)
    } else {
        mat::fabric(rng)
    };
    let mut mattress = mat::fabric(rng);
    mattress.base = [0.85, 0.85, 0.83];
    let blanket = mat::fabric(rng);
    let pillow = mat::fabric(rng);
    let double = rng.random_bool(0.6);
    let w = if double {
        u(rng, 1.4, 1.9)
    } else {
        u(rng, 0.9, 1.2)
    };
    let l = u(rng, 1.95, 2.15);
    let lh = if rng.random_bool(0.6) {
        u(rng, 0.06, 0.2)
    } else {
        0.0
    };
    let ft = lh + u(rng, 0.15, 0.3);
    b.cuboid(
        [0.0, (lh + ft) / 2.0, 0.0],
        [w / 2.0, (ft - lh) / 2.0, l / 2.0],
        0,
    );
    let mt = u(rng, 0.18, 0.28);
    let inset = 0.02;
    b.cuboid(
        [0.0, ft + mt / 2.0, 0.0],
        [w / 2.0 - inset, mt / 2.0, l / 2.0 - inset],
        1,
    );
    let cover = u(rng, 0.55, 0.75);
    let bz = l / 2.0 - inset - l * cover / 2.0;
    b.cuboid(
        [0.0, ft + mt + 0.015, bz],
        [w / 2.0 - inset + 0.01, 0.02, l * cover / 2.0],
        2,
    );
    let np = if double { 2 } else { 1 };
    for i in 0..np {
        let x = if np == 1 {
            0.0
        } else {
            (f64::from(i) - 0.5) * w / 2.0
        };
        b.cuboid(
            [x, ft + mt + 0.06, -l / 2.0 + 0.25],
            [w / (2.0 * f64::from(np)) - 0.08, 0.06, 0.17],
            3,
        );
    }
    let head = rng.random_bool(0.75);
    if head {
        let hh = u(rng, 0.9, 1.3);
        b.cuboid(
            [0.0, hh / 2.0, -l / 2.0 - 0.03],
            [w / 2.0 + 0.02, hh / 2.0, 0.03],
            0,
        );
    }
    let foot = rng.random_bool(0.3);
    if foot {
        let fh = ft + u(rng, 0.1, 0.3);
        b.cuboid(
            [0.0, fh / 2.0, l / 2.0 + 0.025],
            [w / 2.0 + 0.02, fh / 2.0, 0.025],
            0,
        );
    }
    if lh > 0.0 {
        four_legs(rng, b, w, l, lh, 0.03, 0.03, 0);
    }
    let style = format!(
        "bed: {}, {}{}",
        if double { "double" } else { "single" },
        if head { "headboard" } else { "no headboard" },
        if foot { ", footboard" } else { "" }
    );
    (vec![frame, mattress, blanket, pillow], style)
}

fn tv_stand<R: Rng>(rng: &mut R, b: &mut MeshBuilder) -> (Vec<Material>, String) {
    let body = mat::case_material(rng, 0);
    let door = if rng.random_bool(0.5) {
        body.clone()
    } else {
        mat::lacquer(rng)
    };
    let handle = mat::metal(rng);
    let w = u(rng, 1.0, 1.9);
    let h = u(rng, 0.4, 0.65);
    let d = u(rng, 0.35, 0.5);
    let t = u(rng, 0.018, 0.03);
    let legs = rng.random_bool(0.5);
    let y0 = if legs { u(rng, 0.06, 0.15) } else { 0.04 };
    let y1 = h;
    // Carcass: top, bottom, sides, back.
    b.cuboid([0.0, y1 - t / 2.0, 0.0], [w / 2.0, t / 2.0, d / 2.0], 0);
    b.cuboid([0.0, y0 + t / 2.0, 0.0], [w / 2.0, t / 2.0, d / 2.0], 0);
    for sx in [-1.0, 1.0] {
        b.cuboid(
            [sx * (w / 2.0 - t / 2.0), (y0 + y1) / 2.0, 0.0],
            [t / 2.0, (y1 - y0) / 2.0, d / 2.0],
            0,
        );
    }
    b.cuboid(
        [0.0, (y0 + y1) / 2.0, -d / 2.0 + t / 2.0],
        [w / 2.0, (y1 - y0) / 2.0, t / 2.0],
        0,
    );
    let ncomp: u32 = rng.random_range(2..=4);
    let cw = w / f64::from(ncomp);
    for i in 1..ncomp {
        let x = -w / 2.0 + cw * f64::from(i);
        b.cuboid(
            [x, (y0 + y1) / 2.0, 0.0],
            [t / 2.0, (y1 - y0) / 2.0 - t, d / 2.0 - t],
            0,
        );
    }
    let mut doors = 0;
    let mut shelves = 0;
    for i in 0..ncomp {
        let xc = -w / 2.0 + cw * (f64::from(i) + 0.5);
        if rng.random_bool(0.5) {
            b.cuboid(
                [xc, (y0 + y1) / 2.0, d / 2.0 + t / 2.0],
                [cw / 2.0 - 0.004, (y1 - y0) / 2.0 - 0.004, t / 2.0],
                1,
            );
            let hx = xc
                + if i % 2 == 0 {
                    cw / 2.0 - 0.05
                } else {
                    -cw / 2.0 + 0.05
                };
            b.cuboid(
                [hx, (y0 + y1) / 2.0, d / 2.0 + t + 0.01],
                [0.008, 0.05, 0.01],
                2,
            );
            doors += 1;
        } else {
            let ns = rng.random_range(0..=2);
            for s in 0..ns {
                let y = y0 + (y1 - y0) * f64::from(s + 1) / f64::from(ns + 1);
                b.cuboid([xc, y, 0.0], [cw / 2.0 - t, t / 2.0, d / 2.0 - t], 0);
            }
            shelves += ns;
        }
    }
    if legs {
        four_legs(rng, b, w, d, y0, 0.02, 0.02, 2);
    } else {
        b.cuboid([0.0, 0.02, 0.0], [w / 2.0 - 0.03, 0.02, d / 2.0 - 0.03], 0);
    }
    let style = format!(
        "tv_stand: {ncomp} compartments, {doors} doors, {shelves} shelves, {}",
        if legs { "legs" } else { "plinth" }
    );
    (vec![body, door, handle], style)
}

fn wine_cooler<R: Rng>(rng: &mut R, b: &mut MeshBuilder) -> (Vec<Material>, String) {
    let body = if rng.random_bool(0.5) {
        mat::metal(rng)
    } else {
        mat::lacquer(rng)
    };
    let glass = mat::glass(rng);
    let handle = mat::metal(rng);
    let frame = if rng.random_bool(0.5) {
        body.clone()
    } else {
        mat::metal(rng)
    };
    let h = u(rng, 0.85, 1.8);
    let w = u(rng, 0.45, 0.62);
    let d = u(rng, 0.5, 0.62);
    let plinth = u(rng, 0.05, 0.1);
    b.cuboid(
        [0.0, plinth / 2.0, -0.02],
        [w / 2.0 - 0.01, plinth / 2.0, d / 2.0 - 0.02],
        0,
    );
    b.cuboid(
        [0.0, (plinth + h) / 2.0, 0.0],
        [w / 2.0, (h - plinth) / 2.0, d / 2.0],
        0,
    );
    let fw = u(rng, 0.03, 0.06);
    let zf = d / 2.0 + 0.015;
    let (y0, y1) = (plinth + 0.01, h - 0.01);
    b.cuboid(
        [0.0, (y0 + y1) / 2.0, d / 2.0 + 0.005],
        [w / 2.0 - fw, (y1 - y0) / 2.0 - fw, 0.006],
        1,
    );
    b.cuboid([0.0, y1 - fw / 2.0, zf], [w / 2.0, fw / 2.0, 0.015], 3);
    b.cuboid([0.0, y0 + fw / 2.0, zf], [w / 2.0, fw / 2.0, 0.015], 3);
    for sx in [-1.0, 1.0] {
        b.cuboid(
            [sx * (w / 2.0 - fw / 2.0), (y0 + y1) / 2.0, zf],
            [fw / 2.0, (y1 - y0) / 2.0 - fw, 0.015],
            3,
        );
    }
    let hx = w / 2.0 - fw / 2.0;
    let hl = (h - plinth) * u(rng, 0.25, 0.5);
    b.prism([hx, (y0 + y1) / 2.0, zf + 0.04], 0.01, hl / 2.0, 1, 8, 2);
    for sy in [-1.0, 1.0] {
        b.cuboid(
            [hx, (y0 + y1) / 2.0 + sy * (hl / 2.0 - 0.01), zf + 0.025],
            [0.008, 0.008, 0.015],
            2,
        );
    }
    let dual = h > 1.3 && rng.random_bool(0.4);
    if dual {
        b.cuboid(
            [0.0, (y0 + y1) / 2.0, zf],
            [w / 2.0 - fw, fw / 3.0, 0.012],
            3,
        );
    }
    let style = format!(
        "wine_cooler: {:.2} m tall, glass door{}",
        h,
        if dual { ", dual zone" } else { "" }
    );
    (vec![body, glass, handle, frame], style)
}

fn nightstand<R: Rng>(rng: &mut R, b: &mut MeshBuilder) -> (Vec<Material>, String) {
    let body = mat::case_material(rng, 0);
    let front = if rng.random_bool(0.5) {
        body.clone()
    } else {
        mat::case_material(rng, 0)
    };
    let knob = mat::metal(rng);
    let w = u(rng, 0.4, 0.6);
    let h = u(rng, 0.45, 0.65);
    let d = u(rng, 0.35, 0.45);
    let legs = rng.random_bool(0.6);
    let y0 = if legs { u(rng, 0.08, 0.2) } else { 0.0 };
    let top_t = u(rng, 0.02, 0.04);
    let over = u(rng, 0.0, 0.02);
    b.cuboid(
        [0.0, (y0 + h - top_t) / 2.0, 0.0],
        [w / 2.0, (h - top_t - y0) / 2.0, d / 2.0],
        0,
    );
    b.cuboid(
        [0.0, h - top_t / 2.0, 0.0],
        [w / 2.0 + over, top_t / 2.0, d / 2.0 + over],
        0,
    );
    let open_shelf = rng.random_bool(0.3);
    let nd: u32 = rng.random_range(1..=3);
    let fy0 = if open_shelf { y0 + (h - y0) * 0.4 } else { y0 };
    let fy1 = h - top_t;
    let dh = (fy1 - fy0) / f64::from(nd);
    let round_knobs = rng.random_bool(0.5);
    for i in 0..nd {
        let yc = fy0 + dh * (f64::from(i) + 0.5);
        b.cuboid(
            [0.0, yc, d / 2.0 + 0.009],
            [w / 2.0 - 0.012, dh / 2.0 - 0.006, 0.009],
            1,
        );
        if round_knobs {
            b.prism([0.0, yc, d / 2.0 + 0.03], 0.012, 0.012, 2, 10, 2);
        } else {
            b.cuboid([0.0, yc, d / 2.0 + 0.026], [w * 0.15, 0.008, 0.008], 2);
        }
    }
    if legs {
        four_legs(rng, b, w, d, y0, 0.01, 0.018, 0);
    }
    let style = format!(
        "nightstand: {nd} drawers{}, {}",
        if open_shelf { ", open shelf" } else { "" },
        if legs { "legs" } else { "plinth" }
    );
    (vec![body, front, knob], style)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assets::builder::{is_watertight, signed_volume};

    #[test]
    fn every_class_is_watertight_and_normalized_over_seeds() {
        for class in Class::ALL {
            let mut styles = std::collections::BTreeSet::new();
            let mut scales = Vec::new();
            for seed in 0..30 {
                let g = generate(class, seed);
                let m = &g.asset.mesh;
                assert!(is_watertight(m), "{class} {seed}");
                assert!(signed_volume(m) > 0.0, "{class} {seed}");
                assert_eq!(m.material.len(), m.indices.len());
                assert!(m
                    .material
                    .iter()
                    .all(|&k| usize::from(k) < g.asset.materials.len()));
                let longest = g.asset.nocs_extent.iter().copied().fold(0.0, f64::max);
                assert!((longest - 1.0).abs() < 1e-9);
                styles.insert(g.style.clone());
                scales.push(g.asset.scale);
            }
            assert!(styles.len() >= 3, "{class}: only {styles:?}");
            let (lo, hi) = scales
                .iter()
                .fold((f64::MAX, 0.0f64), |(a, b), &s| (a.min(s), b.max(s)));
            assert!(hi - lo > 0.05, "{class}: sizes {lo}..{hi}");
        }
    }

    #[test]
    fn same_seed_same_asset() {
        let a = generate(Class::Sofa, 7);
        let b = generate(Class::Sofa, 7);
        assert_eq!(a.asset, b.asset);
        assert_ne!(generate(Class::Sofa, 8).asset, a.asset);
    }
}
