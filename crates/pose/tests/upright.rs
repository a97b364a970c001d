//! The upright fit: exact recovery of upright objects seen by tilted
//! cameras, its invariants on arbitrary data, least-squares optimality
//! within its family, and its errors.

use std::f64::consts::FRAC_PI_2;

use motfront::Pose;
use nalgebra::{Point3, Unit, UnitQuaternion, Vector3};
use pose::{
    fit_correspondences_upright, ransac_upright, umeyama, umeyama_upright, Error, PoseConfig,
    RansacConfig,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{nocs_box_surface, nocs_cube, rotation};

/// An upright object in a Z-up world: `R = Rz(yaw) · Rx(90°)`.
fn upright(yaw: f64, t: Vector3<f64>, scale: f64) -> Pose {
    let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
    Pose::new(t, rot, scale)
}

fn residual(p: &Pose, nocs: &[Point3<f64>], obs: &[Point3<f64>]) -> f64 {
    nocs.iter()
        .zip(obs)
        .map(|(n, o)| (p.transform_point(n) - o).norm_squared())
        .sum()
}

/// World-to-camera of a random camera: tilted, rolled and placed anywhere.
fn camera(rng: &mut impl Rng) -> nalgebra::Isometry3<f64> {
    let t = Vector3::new(
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
        rng.random_range(0.5..2.0),
    );
    nalgebra::Isometry3::from_parts(t.into(), rotation(rng))
}

#[test]
fn recovers_upright_objects_seen_by_tilted_cameras() -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for case in 0..300 {
        let truth = upright(
            rng.random_range(-3.1..3.1),
            Vector3::new(
                rng.random_range(-4.0..4.0),
                rng.random_range(-4.0..4.0),
                0.4,
            ),
            rng.random_range(0.3..2.5),
        );
        let cam_to_world = camera(&mut rng);
        let nocs = if case % 2 == 0 {
            nocs_box_surface(&mut rng, 3 + case % 40, [1.0, 0.6, 0.8])
        } else {
            nocs_cube(&mut rng, 300)
        };
        // Camera-frame points, and the world's up as the camera sees it.
        let obs: Vec<_> = nocs
            .iter()
            .map(|p| cam_to_world.inverse_transform_point(&truth.transform_point(p)))
            .collect();
        let up = Unit::new_normalize(cam_to_world.rotation.inverse() * Vector3::z());
        let est = umeyama_upright(&nocs, &obs, &up)?.transformed_by(&cam_to_world);
        assert!(
            est.rotation.angle_to(&truth.rotation) < 1e-9,
            "case {case}: {}",
            est.rotation.angle_to(&truth.rotation)
        );
        assert!((est.scale - truth.scale).abs() < 1e-9 * truth.scale);
        assert!((est.translation - truth.translation).norm() < 1e-9);
        // The free fit agrees on exact upright data.
        if nocs.len() >= 4 {
            let free = umeyama(&nocs, &obs)?.transformed_by(&cam_to_world);
            assert!(free.rotation.angle_to(&est.rotation) < 1e-8);
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// On arbitrary (not upright) data the fit still keeps NOCS +Y along
    /// `up`, has a positive scale, and is a least-squares optimum of its
    /// family: no nearby yaw, scale or translation does better, and the
    /// free fit does at least as well.
    #[test]
    fn stays_upright_and_is_optimal(seed in 0u64..10_000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nocs = nocs_cube(&mut rng, 50);
        let truth = Pose::new(
            Vector3::new(rng.random_range(-2.0..2.0), 0.0, rng.random_range(-5.0..-1.0)),
            rotation(&mut rng),
            rng.random_range(0.5..2.0),
        );
        let obs: Vec<_> = nocs
            .iter()
            .map(|p| {
                let noise = Vector3::new(
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.05..0.05),
                );
                truth.transform_point(p) + noise
            })
            .collect();
        let up = Unit::new_normalize(Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ));
        let est = match umeyama_upright(&nocs, &obs, &up) {
            Ok(p) => p,
            // Anti-correlated along `up`: no positive scale. Not a failure.
            Err(Error::NoUprightRotation { .. }) => return Ok(()),
            Err(e) => return Err(TestCaseError::fail(e.to_string())),
        };
        prop_assert!((est.rotation * Vector3::y() - up.into_inner()).norm() < 1e-9);
        prop_assert!(est.scale > 0.0);
        let best = residual(&est, &nocs, &obs);
        for d in [-1e-3, 1e-3] {
            let yawed = Pose::new(
                est.translation,
                UnitQuaternion::from_axis_angle(&up, d) * est.rotation,
                est.scale,
            );
            // A yaw about the centroid's axis, the translation refitted.
            let c_n = nocs.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nocs.len() as f64;
            let c_o = obs.iter().map(|p| p.coords).sum::<Vector3<f64>>() / obs.len() as f64;
            let yawed = Pose::new(c_o - yawed.rotation * c_n * yawed.scale, yawed.rotation, yawed.scale);
            prop_assert!(residual(&yawed, &nocs, &obs) >= best - 1e-9);
            let scaled = Pose::new(est.translation, est.rotation, est.scale * (1.0 + d));
            prop_assert!(residual(&scaled, &nocs, &obs) >= best - 1e-9);
            let moved = Pose::new(est.translation + up.into_inner() * d, est.rotation, est.scale);
            prop_assert!(residual(&moved, &nocs, &obs) >= best - 1e-9);
        }
        let free = umeyama(&nocs, &obs).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert!(residual(&free, &nocs, &obs) <= best + 1e-9);
    }
}

#[test]
fn ransac_and_the_pipeline_reject_outliers_upright() -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let truth = upright(0.7, Vector3::new(1.0, -2.0, 0.5), 1.3);
    let nocs = nocs_box_surface(&mut rng, 600, [1.0, 0.5, 0.7]);
    let mut obs: Vec<_> = nocs.iter().map(|p| truth.transform_point(p)).collect();
    for o in obs.iter_mut().step_by(4) {
        o.x += rng.random_range(0.5..2.0);
    }
    let up = Vector3::z_axis();
    let r = ransac_upright(&nocs, &obs, &up, &RansacConfig::default())?;
    assert_eq!(r.inliers.len(), 450);
    let est = r.model.to_pose();
    assert!(est.rotation.angle_to(&truth.rotation) < 1e-9);
    let (p, inliers, _) = fit_correspondences_upright(&nocs, &obs, &up, &PoseConfig::default())?;
    assert!(inliers.len() >= 420, "{}", inliers.len());
    assert!(p.rotation.angle_to(&truth.rotation) < 1e-9);
    assert!((p.translation - truth.translation).norm() < 1e-9);
    Ok(())
}

#[test]
fn degenerate_inputs_are_typed_errors() {
    let up = Vector3::z_axis();
    // Every point on the up axis: the yaw is free.
    let nocs: Vec<_> = (0..10)
        .map(|i| Point3::new(0.0, i as f64 * 0.1, 0.0))
        .collect();
    let obs: Vec<_> = (0..10)
        .map(|i| Point3::new(1.0, 2.0, i as f64 * 0.1))
        .collect();
    assert!(matches!(
        umeyama_upright(&nocs, &obs, &up),
        Err(Error::NoUprightRotation { .. })
    ));
    // Upside down along the axis and nothing across it: no positive scale.
    let flipped: Vec<_> = obs.iter().map(|p| Point3::new(p.x, p.y, -p.z)).collect();
    assert!(matches!(
        umeyama_upright(&nocs, &flipped, &up),
        Err(Error::NoUprightRotation { .. })
    ));
    assert!(matches!(
        umeyama_upright(&nocs[..2], &obs[..2], &up),
        Err(Error::TooFewPoints { got: 2, .. })
    ));
    let bad = Unit::new_unchecked(Vector3::new(0.0, 0.0, 2.0));
    match umeyama_upright(&nocs, &obs, &bad) {
        Err(Error::BadInput { field: "up", .. }) => {}
        other => panic!("expected BadInput(up), got {other:?}"),
    }
    let nan = Unit::new_unchecked(Vector3::new(f64::NAN, 0.0, 1.0));
    assert!(matches!(
        fit_correspondences_upright(&nocs, &obs, &nan, &PoseConfig::default()),
        Err(Error::BadInput { field: "up", .. })
    ));
    let same = vec![Point3::new(1.0, 1.0, 1.0); 5];
    assert!(matches!(
        umeyama_upright(&same, &same, &up),
        Err(Error::ZeroVariance { cloud: "nocs", .. })
    ));
}
