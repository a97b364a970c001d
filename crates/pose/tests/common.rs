//! Seeded helpers shared by the tests.

use motfront::Pose;
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;

/// A standard normal sample (Box–Muller).
pub fn normal(rng: &mut impl Rng) -> f64 {
    let u: f64 = rng.random_range(f64::EPSILON..1.0);
    let v: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// A uniformly random rotation.
pub fn rotation(rng: &mut impl Rng) -> UnitQuaternion<f64> {
    let q = nalgebra::Quaternion::new(normal(rng), normal(rng), normal(rng), normal(rng));
    UnitQuaternion::from_quaternion(q)
}

/// A random similarity: scale in `[0.1, 5]`, any rotation, translation in ±10 m.
pub fn similarity(rng: &mut impl Rng) -> Pose {
    let t = Vector3::new(
        rng.random_range(-10.0..10.0),
        rng.random_range(-10.0..10.0),
        rng.random_range(-10.0..10.0),
    );
    Pose::new(t, rotation(rng), rng.random_range(0.1..5.0))
}

/// `n` points uniform in the NOCS cube.
pub fn nocs_cube(rng: &mut impl Rng, n: usize) -> Vec<Point3<f64>> {
    (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
            )
        })
        .collect()
}

/// `n` points on the surface of a NOCS box of size `ext`, as a camera sees
/// it: on its three faces with positive normals.
pub fn nocs_box_surface(rng: &mut impl Rng, n: usize, ext: [f64; 3]) -> Vec<Point3<f64>> {
    let h = ext.map(|e| e / 2.0);
    (0..n)
        .map(|_| {
            let mut p = [
                rng.random_range(-h[0]..h[0]),
                rng.random_range(-h[1]..h[1]),
                rng.random_range(-h[2]..h[2]),
            ];
            let face = rng.random_range(0..3);
            p[face] = h[face];
            Point3::from(p)
        })
        .collect()
}

/// Rotation angle between two poses in degrees, and translation distance.
pub fn pose_error(a: &Pose, b: &Pose) -> (f64, f64) {
    (
        a.rotation.angle_to(&b.rotation).to_degrees(),
        (a.translation - b.translation).norm(),
    )
}
