//! Exact recovery of known similarities, and composition invariants.

use motfront::Pose;
use nalgebra::{Point3, UnitQuaternion, Vector3};
use pose::{fit_correspondences, umeyama, PoseConfig};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::common::{nocs_box_surface, nocs_cube, similarity};

#[test]
fn recovers_random_similarities_to_1e9() -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut worst = (0.0f64, 0.0f64, 0.0f64);
    for case in 0..500 {
        let truth = similarity(&mut rng);
        let n = if case % 2 == 0 { 3 + case % 50 } else { 500 };
        let nocs = if case % 3 == 0 {
            nocs_box_surface(&mut rng, n, [1.0, 0.5, 0.7])
        } else {
            nocs_cube(&mut rng, n)
        };
        let obs: Vec<_> = nocs.iter().map(|p| truth.transform_point(p)).collect();
        let est = umeyama(&nocs, &obs)?;
        let ds = (est.scale - truth.scale).abs() / truth.scale;
        let dr = est.rotation.angle_to(&truth.rotation);
        let dt = (est.translation - truth.translation).norm();
        worst = (worst.0.max(ds), worst.1.max(dr), worst.2.max(dt));
        assert!(
            ds < 1e-9 && dr < 1e-9 && dt < 1e-9,
            "case {case}: scale {ds:e} rot {dr:e} t {dt:e}"
        );
    }
    eprintln!("worst relative scale, angle (rad), translation (m): {worst:?}");
    Ok(())
}

#[test]
fn the_full_pipeline_recovers_exact_data() -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..20 {
        let truth = similarity(&mut rng);
        let nocs = nocs_box_surface(&mut rng, 800, [0.6, 1.0, 0.8]);
        let obs: Vec<_> = nocs.iter().map(|p| truth.transform_point(p)).collect();
        let (est, inliers, ratio) = fit_correspondences(&nocs, &obs, &PoseConfig::default())?;
        assert!(ratio > 0.95, "{ratio}");
        assert!(inliers.len() >= 760, "{}", inliers.len());
        assert!(est.rotation.angle_to(&truth.rotation) < 1e-9);
        assert!((est.scale - truth.scale).abs() < 1e-9 * truth.scale);
        assert!((est.translation - truth.translation).norm() < 1e-9);
    }
    Ok(())
}

fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

fn sim() -> impl Strategy<Value = Pose> {
    (vec3(10.0), vec3(3.0), 0.1f64..5.0)
        .prop_map(|(t, r, s)| Pose::new(t, UnitQuaternion::new(r), s))
}

fn close(a: &Pose, b: &Pose, tol: f64) -> bool {
    a.rotation.angle_to(&b.rotation) < tol
        && (a.scale - b.scale).abs() < tol * b.scale
        && (a.translation - b.translation).norm() < tol * (1.0 + b.translation.norm())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Noisy data: transforming the observed cloud by `T` composes the
    /// estimate with `T`; transforming the NOCS cloud by `S` composes it
    /// with `S⁻¹`.
    #[test]
    fn umeyama_composes_with_similarities(truth in sim(), t in sim(), s in sim(), seed in 0u64..1000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nocs = nocs_cube(&mut rng, 40);
        let obs: Vec<_> = nocs.iter().map(|p| {
            truth.transform_point(p) + crate::common::rotation(&mut rng) * Vector3::new(0.02, 0.0, 0.0)
        }).collect();
        let base = umeyama(&nocs, &obs).unwrap();
        let obs_t: Vec<_> = obs.iter().map(|p| t.transform_point(p)).collect();
        prop_assert!(close(&umeyama(&nocs, &obs_t).unwrap(), &t.compose(&base), 1e-8));
        let nocs_s: Vec<_> = nocs.iter().map(|p| s.transform_point(p)).collect();
        prop_assert!(close(&umeyama(&nocs_s, &obs).unwrap(), &base.compose(&s.inverse()), 1e-8));
    }

    /// The whole robust pipeline (outlier removal, RANSAC) is equivariant
    /// too: its thresholds scale with the clouds.
    #[test]
    fn pipeline_composes_with_similarities(truth in sim(), t in sim(), seed in 0u64..1000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nocs = nocs_box_surface(&mut rng, 300, [1.0, 0.6, 0.4]);
        let mut obs: Vec<Point3<f64>> = nocs.iter().map(|p| truth.transform_point(p)).collect();
        for o in obs.iter_mut().take(60) {
            *o += Vector3::new(1.0, -0.5, 0.3) * truth.scale;
        }
        let cfg = PoseConfig::default();
        let (base, inl, _) = fit_correspondences(&nocs, &obs, &cfg).unwrap();
        let obs_t: Vec<_> = obs.iter().map(|p| t.transform_point(p)).collect();
        let (moved, inl_t, _) = fit_correspondences(&nocs, &obs_t, &cfg).unwrap();
        prop_assert_eq!(inl, inl_t);
        prop_assert!(close(&moved, &t.compose(&base), 1e-7));
        prop_assert!(close(&base, &truth, 1e-7));
    }
}
