//! Noise and gross outliers: RANSAC is what makes the pose right.

use motfront::Pose;
use nalgebra::{Point3, Vector3};
use pose::{
    fit_correspondences, fit_for_camera, fit_with_fallback, fit_with_fallback_kept, umeyama, Error,
    PoseConfig, RansacConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{nocs_box_surface, normal, pose_error, rotation};

const N: usize = 2000;
const NOISE: f64 = 0.005;

/// A 1 m object 2.5 m in front of the camera, 5 mm Gaussian noise per axis,
/// and the last 30 % of the pairs replaced by gross outliers.
fn scene(seed: u64, clustered: bool) -> (Pose, Vec<Point3<f64>>, Vec<Point3<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = Pose::new(Vector3::new(0.3, -0.2, -2.5), rotation(&mut rng), 1.0);
    let nocs = nocs_box_surface(&mut rng, N, [1.0, 0.7, 0.5]);
    let mut obs: Vec<Point3<f64>> = nocs
        .iter()
        .map(|p| {
            let e = Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * NOISE;
            truth.transform_point(p) + e
        })
        .collect();
    let offset = Vector3::new(0.9, 0.4, -0.6);
    for o in obs.iter_mut().skip(N * 7 / 10) {
        if clustered {
            // A dense far-off patch (a mask leaking onto the wall behind):
            // outlier removal keeps it, only RANSAC rejects it.
            *o += offset;
        } else {
            // Scattered far off, 1–3 m away in a random direction.
            let d = rotation(&mut rng) * Vector3::x() * rng.random_range(1.0..3.0);
            *o += d;
        }
    }
    (truth, nocs, obs)
}

fn ok(truth: &Pose, est: &Pose) -> bool {
    let (deg, m) = pose_error(truth, est);
    deg < 2.0 && m < 0.02
}

#[test]
fn ransac_is_within_2deg_2cm_and_plain_umeyama_is_not() -> anyhow::Result<()> {
    for seed in 0..4 {
        for clustered in [false, true] {
            let (truth, nocs, obs) = scene(seed, clustered);
            let plain = umeyama(&nocs, &obs)?;
            assert!(
                !ok(&truth, &plain),
                "seed {seed}: plain Umeyama {:?}",
                pose_error(&truth, &plain)
            );
            let (est, inliers, ratio) = fit_correspondences(&nocs, &obs, &PoseConfig::default())?;
            let (deg, m) = pose_error(&truth, &est);
            assert!(
                deg < 2.0 && m < 0.02,
                "seed {seed} clustered {clustered}: {deg}° {m} m"
            );
            assert!((est.scale - 1.0).abs() < 0.02, "scale {}", est.scale);
            // Every reported inlier is a true inlier, and most true inliers are kept.
            assert!(inliers.iter().all(|&i| i < N * 7 / 10));
            assert!(
                inliers.len() > N * 6 / 10 && ratio > 0.6 && ratio < 0.75,
                "{ratio}"
            );
        }
    }
    Ok(())
}

#[test]
fn outlier_removal_alone_does_not_save_a_clustered_outlier_patch() -> anyhow::Result<()> {
    let (truth, nocs, obs) = scene(7, true);
    let no_ransac = PoseConfig {
        ransac: None,
        ..Default::default()
    };
    let (est, kept, _) = fit_correspondences(&nocs, &obs, &no_ransac)?;
    assert!(
        kept.iter().any(|&i| i >= N * 7 / 10),
        "the patch survives outlier removal"
    );
    assert!(!ok(&truth, &est), "{:?}", pose_error(&truth, &est));
    let (est, _, _) = fit_correspondences(&nocs, &obs, &PoseConfig::default())?;
    assert!(ok(&truth, &est), "{:?}", pose_error(&truth, &est));
    Ok(())
}

#[test]
fn below_a_tenth_of_inliers_there_is_no_pose() {
    let (_, nocs, mut obs) = scene(3, false);
    // Shuffle the observed cloud: pairs now agree only by chance.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for i in (1..obs.len()).rev() {
        obs.swap(i, rng.random_range(0..=i));
    }
    match fit_correspondences(&nocs, &obs, &PoseConfig::default()) {
        Err(Error::NoPose {
            inlier_ratio,
            min_ratio,
            ..
        }) => {
            assert!(inlier_ratio < 0.1 && min_ratio == 0.1, "{inlier_ratio}")
        }
        other => panic!("expected NoPose, got {other:?}"),
    }
    // A lower bar accepts the same data.
    let cfg = PoseConfig {
        ransac: Some(RansacConfig {
            min_inlier_ratio: 0.0,
            ..Default::default()
        }),
        ..Default::default()
    };
    assert!(fit_correspondences(&nocs, &obs, &cfg).is_ok());
}

/// The fallback as two whole pipeline calls, each with its own outlier
/// removal (what `fit_with_fallback` did before it removed outliers once).
fn fit_with_fallback_reference(
    nocs: &[nalgebra::Point3<f64>],
    obs: &[nalgebra::Point3<f64>],
    camera: &motfront::Camera,
    cfg: &PoseConfig,
) -> pose::Result<(motfront::Pose, bool)> {
    match fit_for_camera(nocs, obs, camera, cfg) {
        Ok((p, _, _)) => Ok((p, false)),
        Err(Error::NoPose { .. }) => {
            let loose = PoseConfig {
                ransac: None,
                ..cfg.clone()
            };
            fit_for_camera(nocs, obs, camera, &loose).map(|(p, _, _)| (p, true))
        }
        Err(e) => Err(e),
    }
}

#[test]
fn the_fallback_fits_what_ransac_rejects() -> anyhow::Result<()> {
    let camera = motfront::Camera {
        intrinsics: motfront::Intrinsics::default(),
        cam_to_world: nalgebra::Isometry3::identity(),
    };
    let cfg = PoseConfig::default();
    // Clean data: RANSAC succeeds and the fallback is not taken.
    let (truth, nocs, obs) = scene(3, false);
    let (p, fell_back) = fit_with_fallback(&nocs, &obs, &camera, &cfg)?;
    let (deg, m) = pose_error(&p, &truth);
    assert!(!fell_back && deg < 2.0 && m < 0.02, "{deg}° {m} m");
    let (q, _, _) = fit_for_camera(&nocs, &obs, &camera, &cfg)?;
    assert_eq!(p, q);
    // Shuffled pairs: RANSAC gives NoPose, the fallback fits every pair
    // that survives the outlier removal, exactly as without RANSAC.
    let mut shuffled = obs.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for i in (1..shuffled.len()).rev() {
        shuffled.swap(i, rng.random_range(0..=i));
    }
    assert!(matches!(
        fit_for_camera(&nocs, &shuffled, &camera, &cfg),
        Err(Error::NoPose { .. })
    ));
    let (p, fell_back) = fit_with_fallback(&nocs, &shuffled, &camera, &cfg)?;
    let loose = PoseConfig {
        ransac: None,
        ..PoseConfig::default()
    };
    assert!(fell_back);
    assert_eq!(p, fit_correspondences(&nocs, &shuffled, &loose)?.0);
    // The kept variant: the same poses, and the outlier removal's pairs.
    for (o, fb) in [(&obs, false), (&shuffled, true)] {
        let (p, fell_back, kept) = fit_with_fallback_kept(&nocs, o, &camera, &cfg)?;
        assert_eq!(
            (p, fell_back),
            fit_with_fallback_reference(&nocs, o, &camera, &cfg)?
        );
        assert_eq!(fell_back, fb);
        let want =
            pose::outlier::remove_outliers_paired(&nocs, o, &pose::OutlierConfig::default())?;
        assert_eq!(kept, want);
    }
    // Upright, with a tilted camera: the same equality.
    let tilted = motfront::Camera {
        cam_to_world: nalgebra::Isometry3::rotation(nalgebra::Vector3::new(0.3, -0.2, 0.1)),
        ..camera
    };
    let up = PoseConfig {
        upright: true,
        ..PoseConfig::default()
    };
    for o in [&obs, &shuffled] {
        let (p, fell_back, _) = fit_with_fallback_kept(&nocs, o, &tilted, &up)?;
        assert_eq!(
            (p, fell_back),
            fit_with_fallback_reference(&nocs, o, &tilted, &up)?
        );
    }
    // Other errors pass through.
    assert!(matches!(
        fit_with_fallback(&nocs[..2], &obs[..2], &camera, &cfg),
        Err(Error::TooFewPoints { .. })
    ));
    Ok(())
}
