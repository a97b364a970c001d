//! Random procedural materials: wood, fabric, metal, glass, lacquer.

use rand::Rng;

use crate::spec::{Material, Texture};

fn jitter<R: Rng>(rng: &mut R, c: [f32; 3], amount: f32) -> [f32; 3] {
    c.map(|v| (v * (1.0 + rng.random_range(-amount..=amount))).clamp(0.0, 1.0))
}

fn pick<R: Rng>(rng: &mut R, palette: &[[f32; 3]]) -> [f32; 3] {
    palette[rng.random_range(0..palette.len())]
}

/// A wood material with grain along `axis` (0 = x, 1 = y, 2 = z of the
/// mesh frame).
pub fn wood<R: Rng>(rng: &mut R, axis: u8) -> Material {
    const WOODS: [[f32; 3]; 6] = [
        [0.45, 0.28, 0.14], // walnut-ish
        [0.62, 0.44, 0.25], // oak
        [0.76, 0.60, 0.40], // beech
        [0.30, 0.17, 0.09], // dark stain
        [0.55, 0.30, 0.18], // cherry
        [0.82, 0.70, 0.52], // birch
    ];
    let base = {
        let c = pick(rng, &WOODS);
        jitter(rng, c, 0.1)
    };
    Material {
        base,
        texture: Texture::Wood {
            rings: rng.random_range(6.0..24.0),
            axis,
            dark: base.map(|v| v * rng.random_range(0.55..0.8)),
            seed: rng.random(),
        },
        specular: rng.random_range(0.05..0.3),
        shininess: rng.random_range(10.0..40.0),
        glass: false,
    }
}

/// A fabric (upholstery) material.
pub fn fabric<R: Rng>(rng: &mut R) -> Material {
    const FABRICS: [[f32; 3]; 9] = [
        [0.55, 0.55, 0.57], // grey
        [0.25, 0.27, 0.32], // charcoal
        [0.70, 0.64, 0.55], // beige
        [0.20, 0.30, 0.50], // navy
        [0.55, 0.18, 0.15], // red
        [0.30, 0.45, 0.30], // green
        [0.80, 0.78, 0.74], // off-white
        [0.60, 0.45, 0.20], // mustard
        [0.45, 0.32, 0.42], // plum
    ];
    Material {
        base: {
            let c = pick(rng, &FABRICS);
            jitter(rng, c, 0.12)
        },
        texture: Texture::Fabric {
            freq: rng.random_range(40.0..120.0),
            noise: rng.random_range(0.05..0.3),
            seed: rng.random(),
        },
        specular: rng.random_range(0.0..0.08),
        shininess: 4.0,
        glass: false,
    }
}

/// A brushed or painted metal material.
pub fn metal<R: Rng>(rng: &mut R) -> Material {
    const METALS: [[f32; 3]; 5] = [
        [0.75, 0.75, 0.77], // steel
        [0.12, 0.12, 0.13], // black
        [0.72, 0.58, 0.32], // brass
        [0.55, 0.56, 0.58], // aluminium
        [0.90, 0.90, 0.88], // white enamel
    ];
    Material {
        base: {
            let c = pick(rng, &METALS);
            jitter(rng, c, 0.05)
        },
        texture: Texture::Metal {
            freq: rng.random_range(50.0..200.0),
            seed: rng.random(),
        },
        specular: rng.random_range(0.5..0.9),
        shininess: rng.random_range(40.0..120.0),
        glass: false,
    }
}

/// A lacquered or laminated panel (cabinet bodies).
pub fn lacquer<R: Rng>(rng: &mut R) -> Material {
    const PANELS: [[f32; 3]; 6] = [
        [0.92, 0.92, 0.90],
        [0.10, 0.10, 0.11],
        [0.60, 0.62, 0.64],
        [0.35, 0.40, 0.45],
        [0.78, 0.72, 0.62],
        [0.45, 0.25, 0.20],
    ];
    Material {
        base: {
            let c = pick(rng, &PANELS);
            jitter(rng, c, 0.05)
        },
        texture: Texture::Plain,
        specular: rng.random_range(0.2..0.6),
        shininess: rng.random_range(30.0..80.0),
        glass: false,
    }
}

/// Tinted glass (wine cooler doors).
pub fn glass<R: Rng>(rng: &mut R) -> Material {
    Material {
        base: jitter(rng, [0.08, 0.10, 0.12], 0.2),
        texture: Texture::Plain,
        specular: 0.9,
        shininess: 150.0,
        glass: true,
    }
}

/// Wood or lacquer with equal odds (case goods).
pub fn case_material<R: Rng>(rng: &mut R, axis: u8) -> Material {
    if rng.random_bool(0.6) {
        wood(rng, axis)
    } else {
        lacquer(rng)
    }
}
