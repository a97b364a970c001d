//! Materials: procedural textures evaluated in the mesh frame, image
//! textures, and the colour pipeline (tone mapping, sRGB encoding).

use crate::spec::{Material, Texture, TextureImage};

/// A 64-bit mix (splitmix64 finalizer): a stateless, platform-independent
/// hash for noise and per-pixel random numbers.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A uniform number in [0, 1) from a hash.
#[inline]
pub(crate) fn unit(h: u64) -> f32 {
    (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

#[inline]
fn lattice(ix: i32, iy: i32, iz: i32, seed: u32) -> f32 {
    let k = (ix as u32 as u64)
        ^ ((iy as u32 as u64) << 21)
        ^ ((iz as u32 as u64) << 42)
        ^ ((seed as u64) << 11);
    unit(mix64(k ^ (iz as u32 as u64).rotate_left(7)))
}

/// `floor` without a libm call (baseline x86-64 has no `roundss`).
#[inline]
pub(crate) fn floor_fast(x: f32) -> f32 {
    let i = x as i32 as f32;
    if i > x {
        i - 1.0
    } else {
        i
    }
}

/// Trilinear value noise in [0, 1] with a smooth fade.
pub(crate) fn value_noise(p: [f32; 3], seed: u32) -> f32 {
    let f = [floor_fast(p[0]), floor_fast(p[1]), floor_fast(p[2])];
    let (ix, iy, iz) = (f[0] as i32, f[1] as i32, f[2] as i32);
    let t = [p[0] - f[0], p[1] - f[1], p[2] - f[2]];
    let s = t.map(|x| x * x * (3.0 - 2.0 * x));
    let l = |dx, dy, dz| lattice(ix + dx, iy + dy, iz + dz, seed);
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let x00 = lerp(l(0, 0, 0), l(1, 0, 0), s[0]);
    let x10 = lerp(l(0, 1, 0), l(1, 1, 0), s[0]);
    let x01 = lerp(l(0, 0, 1), l(1, 0, 1), s[0]);
    let x11 = lerp(l(0, 1, 1), l(1, 1, 1), s[0]);
    lerp(lerp(x00, x10, s[1]), lerp(x01, x11, s[1]), s[2])
}

/// Two-octave value noise in [0, 1].
fn fbm(p: [f32; 3], seed: u32) -> f32 {
    0.67 * value_noise(p, seed)
        + 0.33 * value_noise([p[0] * 2.03, p[1] * 2.03, p[2] * 2.03], seed ^ 0x5bd1)
}

#[inline]
fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale3(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// The two in-plane axes of a surface with normal `n` (the axes other than
/// the dominant normal axis).
#[inline]
fn plane_axes(n: [f32; 3]) -> (usize, usize) {
    let a = [n[0].abs(), n[1].abs(), n[2].abs()];
    if a[0] >= a[1] && a[0] >= a[2] {
        (1, 2)
    } else if a[1] >= a[2] {
        (0, 2)
    } else {
        (0, 1)
    }
}

/// `2^x` to about 1e-5 relative, in plain f32 arithmetic (platform-independent).
#[inline]
pub(crate) fn exp2_fast(x: f32) -> f32 {
    let x = x.clamp(-126.0, 126.0);
    let xi = floor_fast(x);
    let f = x - xi;
    // Minimax-style polynomial for 2^f on [0, 1).
    let p = 1.0
        + f * (std::f32::consts::LN_2
            + f * (0.240_226_5 + f * (0.055_504_1 + f * (0.009_618_1 + f * 0.001_333_6))));
    f32::from_bits(((xi as i32 + 127) as u32) << 23) * p
}

/// `log2(x)` for `x > 0`, to about 1e-4 absolute.
#[inline]
pub(crate) fn log2_fast(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    // Mantissa in [1, 2); log2(m) via the atanh series in t = (m − 1)/(m + 1).
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let l = 2.0
        * std::f32::consts::LOG2_E
        * t
        * (1.0 + t2 * (1.0 / 3.0 + t2 * (0.2 + t2 * (1.0 / 7.0 + t2 * (1.0 / 9.0)))));
    e as f32 + l
}

/// `x^s` for `x` in [0, 1] and `s ≥ 1` (specular lobes).
#[inline]
pub(crate) fn pow_fast(x: f32, s: f32) -> f32 {
    if x <= 0.0 {
        0.0
    } else {
        exp2_fast(s * log2_fast(x))
    }
}

/// sRGB 8-bit to linear, as a table.
pub(crate) fn srgb_to_linear_table() -> [f32; 256] {
    let mut t = [0.0; 256];
    for (i, v) in t.iter_mut().enumerate() {
        let c = i as f32 / 255.0;
        *v = if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        };
    }
    t
}

fn sample_image(img: &TextureImage, uv: [f32; 2], lut: &[f32; 256]) -> [f32; 3] {
    if img.width == 0
        || img.height == 0
        || img.rgb.len() < 3 * img.width as usize * img.height as usize
    {
        return [1.0; 3];
    }
    let (w, h) = (img.width as usize, img.height as usize);
    // Bilinear with wrap-around; v = 0 is the bottom row (OBJ/glTF flip
    // differs, assets are expected to be normalized by the loader).
    let x = (uv[0] - uv[0].floor()) * w as f32 - 0.5;
    let y = (1.0 - (uv[1] - uv[1].floor())) * h as f32 - 0.5;
    let (fx, fy) = (x.floor(), y.floor());
    let (tx, ty) = (x - fx, y - fy);
    let wrap = |v: i64, n: usize| v.rem_euclid(n as i64) as usize;
    let (x0, y0) = (wrap(fx as i64, w), wrap(fy as i64, h));
    let (x1, y1) = ((x0 + 1) % w, (y0 + 1) % h);
    let px = |x: usize, y: usize| {
        let o = 3 * (y * w + x);
        [
            lut[img.rgb[o] as usize],
            lut[img.rgb[o + 1] as usize],
            lut[img.rgb[o + 2] as usize],
        ]
    };
    mix3(
        mix3(px(x0, y0), px(x1, y0), tx),
        mix3(px(x0, y1), px(x1, y1), tx),
        ty,
    )
}

/// The albedo (linear RGB) of `mat` at mesh-frame point `p` with mesh-frame
/// normal `n` and texture coordinate `uv`.
pub(crate) fn albedo(
    mat: &Material,
    p: [f32; 3],
    n: [f32; 3],
    uv: [f32; 2],
    lut: &[f32; 256],
) -> [f32; 3] {
    let base = mat.base;
    match &mat.texture {
        Texture::Plain => base,
        Texture::Wood {
            rings,
            axis,
            dark,
            seed,
        } => {
            let a = usize::from(*axis).min(2);
            let (b, c) = ((a + 1) % 3, (a + 2) % 3);
            let warp =
                0.6 * value_noise([p[a] * 1.5, p[b] * 3.0, p[c] * 3.0], *seed) / rings.max(1e-3);
            let r = (p[b] * p[b] + p[c] * p[c]).sqrt() + warp;
            let ring = 0.5 + 0.5 * (std::f32::consts::TAU * r * rings).sin();
            let grain = value_noise(
                [p[a] * 4.0, p[b] * 120.0, p[c] * 120.0],
                seed.wrapping_add(1),
            );
            let t = (ring * ring * ring * 0.8 + 0.2 * grain).clamp(0.0, 1.0);
            mix3(base, *dark, t)
        }
        Texture::Fabric { freq, noise, seed } => {
            let (a, b) = plane_axes(n);
            let f = freq * std::f32::consts::TAU;
            let weave = 0.5 + 0.5 * (f * p[a]).sin() * (f * p[b]).sin();
            let nz = fbm(
                [p[0] * freq * 0.15, p[1] * freq * 0.15, p[2] * freq * 0.15],
                *seed,
            );
            scale3(
                base,
                (0.82 + 0.18 * weave) * (1.0 - noise.clamp(0.0, 1.0) * (nz - 0.3)),
            )
        }
        Texture::Metal { freq, seed } => {
            let (a, b) = plane_axes(n);
            let mut q = [0.0; 3];
            q[a] = p[a] * 2.0;
            q[b] = p[b] * freq;
            let s = value_noise(q, *seed);
            scale3(base, 0.8 + 0.35 * s)
        }
        Texture::Tiles { size, alt } => {
            let (a, b) = plane_axes(n);
            let sz = size.max(1e-3);
            let (ua, ub) = (p[a] / sz, p[b] / sz);
            let (ia, ib) = (floor_fast(ua), floor_fast(ub));
            let (fa, fb) = (ua - ia, ub - ib);
            let grout = 0.035;
            if fa < grout || fb < grout || fa > 1.0 - grout || fb > 1.0 - grout {
                scale3(*alt, 0.55)
            } else if (ia as i64 + ib as i64) & 1 == 0 {
                base
            } else {
                mix3(base, *alt, 0.35)
            }
        }
        Texture::Image(img) => {
            let t = sample_image(img, uv, lut);
            [base[0] * t[0], base[1] * t[1], base[2] * t[2]]
        }
    }
}

/// Maps linear radiance to display values: exponential tone curve then
/// sRGB encoding, through a 4096-entry table.
#[derive(Debug)]
pub(crate) struct ToneMap {
    table: Vec<u8>,
    exposure: f32,
}

const TONE_N: usize = 4096;

impl ToneMap {
    pub(crate) fn new(exposure: f32) -> Self {
        let table = (0..TONE_N)
            .map(|i| {
                let c = i as f32 / (TONE_N - 1) as f32; // tone-mapped, linear
                let s = if c <= 0.003_130_8 {
                    12.92 * c
                } else {
                    1.055 * c.powf(1.0 / 2.4) - 0.055
                };
                (s * 255.0).round().clamp(0.0, 255.0) as u8
            })
            .collect();
        Self { table, exposure }
    }

    /// Tone-mapped linear value in [0, 1).
    #[inline]
    pub(crate) fn curve(&self, x: f32) -> f32 {
        1.0 - (-self.exposure * x.max(0.0)).exp()
    }

    /// A tone-mapped linear value in [0, 1] to sRGB 8 bits.
    #[inline]
    pub(crate) fn encode(&self, c: f32) -> u8 {
        self.table[((c.clamp(0.0, 1.0) * (TONE_N - 1) as f32) + 0.5) as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn mat(texture: Texture) -> Material {
        Material {
            base: [0.6, 0.4, 0.2],
            texture,
            specular: 0.2,
            shininess: 20.0,
            glass: false,
        }
    }

    #[test]
    fn noise_is_bounded_continuous_and_seeded() {
        let mut prev = value_noise([0.0, 0.3, 0.7], 1);
        for k in 1..2000 {
            let p = [k as f32 * 0.001, 0.3, 0.7];
            let v = value_noise(p, 1);
            assert!((0.0..=1.0).contains(&v));
            assert!((v - prev).abs() < 0.01, "jump at {p:?}");
            prev = v;
        }
        assert_ne!(
            value_noise([0.5, 1.5, 2.5], 1),
            value_noise([0.5, 1.5, 2.5], 2)
        );
    }

    #[test]
    fn textures_vary_over_the_surface() {
        let lut = srgb_to_linear_table();
        for tex in [
            Texture::Wood {
                rings: 12.0,
                axis: 1,
                dark: [0.2, 0.1, 0.05],
                seed: 3,
            },
            Texture::Fabric {
                freq: 80.0,
                noise: 0.3,
                seed: 4,
            },
            Texture::Metal {
                freq: 60.0,
                seed: 5,
            },
            Texture::Tiles {
                size: 0.3,
                alt: [0.9, 0.9, 0.9],
            },
            Texture::Image(Arc::new(TextureImage {
                width: 2,
                height: 1,
                rgb: vec![0, 0, 0, 255, 255, 255],
            })),
        ] {
            let m = mat(tex);
            let vals: Vec<[f32; 3]> = (0..200)
                .map(|k| {
                    let t = k as f32 / 200.0 - 0.5;
                    albedo(
                        &m,
                        [t, 0.1 + 0.3 * t, 0.5],
                        [0.0, 0.0, 1.0],
                        [t + 0.5, 0.5],
                        &lut,
                    )
                })
                .collect();
            let min = vals.iter().map(|v| v[0]).fold(f32::MAX, f32::min);
            let max = vals.iter().map(|v| v[0]).fold(f32::MIN, f32::max);
            assert!(max - min > 0.05, "{:?}: flat ({min}..{max})", m.texture);
            assert!(vals
                .iter()
                .all(|v| v.iter().all(|c| c.is_finite() && *c >= 0.0)));
        }
    }

    #[test]
    fn fast_pow_matches_powf() {
        for k in 1..=1000 {
            let x = k as f32 / 1000.0;
            for s in [1.0f32, 8.0, 24.0, 100.0] {
                let (a, b) = (pow_fast(x, s), x.powf(s));
                assert!((a - b).abs() <= 1e-3 * b + 1e-6, "{x}^{s}: {a} vs {b}");
            }
        }
        assert_eq!(pow_fast(0.0, 5.0), 0.0);
    }

    #[test]
    fn tone_map_is_monotone() {
        let t = ToneMap::new(1.0);
        let mut prev = 0u8;
        for k in 0..1000 {
            let v = t.encode(t.curve(k as f32 * 0.01));
            assert!(v >= prev);
            prev = v;
        }
        assert_eq!(t.encode(t.curve(0.0)), 0);
        assert!(prev > 250);
    }
}
