//! Every degenerate input gives its typed error, never NaN.

use nalgebra::{Point3, Vector3};
use pose::{fit_correspondences, umeyama, Error, PoseConfig};

fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
    Point3::new(x, y, z)
}

#[test]
fn fewer_than_three_points() {
    let a = [p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0)];
    assert!(matches!(
        umeyama(&a, &a),
        Err(Error::TooFewPoints { got: 2, min: 3, .. })
    ));
    assert!(matches!(
        umeyama(&[], &[]),
        Err(Error::TooFewPoints { got: 0, .. })
    ));
    assert!(matches!(
        fit_correspondences(&a, &a, &PoseConfig::default()),
        Err(Error::TooFewPoints { got: 2, .. })
    ));
}

#[test]
fn zero_variance() {
    let same = vec![p(0.1, 0.2, 0.3); 10];
    let spread: Vec<_> = (0..10)
        .map(|i| p(i as f64, (i * i) as f64, 1.0 / (1.0 + i as f64)))
        .collect();
    assert!(matches!(
        umeyama(&same, &spread),
        Err(Error::ZeroVariance { cloud: "nocs", .. })
    ));
    assert!(matches!(
        umeyama(&spread, &same),
        Err(Error::ZeroVariance {
            cloud: "observed",
            ..
        })
    ));
    // Far from the origin, rounding of the centroid is not mistaken for spread.
    let far = vec![p(1e4 + 0.1, -3e3, 7e3); 50];
    assert!(matches!(
        umeyama(&spread[..3], &far[..3]),
        Err(Error::ZeroVariance { .. })
    ));
    assert!(matches!(
        fit_correspondences(&same, &spread, &PoseConfig::default()),
        Err(Error::ZeroVariance { cloud: "nocs", .. })
    ));
}

#[test]
fn collinear() {
    let line: Vec<_> = (0..20)
        .map(|i| p(0.01 * i as f64, 0.02 * i as f64, -0.03 * i as f64))
        .collect();
    let obs: Vec<_> = line
        .iter()
        .map(|q| p(q.x + 1.0, 2.0 * q.y, q.z * 0.5 + 3.0))
        .collect();
    assert!(matches!(umeyama(&line, &obs), Err(Error::Collinear { .. })));
    // A collinear observed cloud (every depth pixel on one ray) too.
    let cube: Vec<_> = (0..20)
        .map(|i| p((i % 3) as f64, (i % 5) as f64, (i % 7) as f64))
        .collect();
    let ray: Vec<_> = (0..20)
        .map(|i| p(0.0, 0.0, -1.0 - i as f64 * 0.1))
        .collect();
    assert!(matches!(umeyama(&cube, &ray), Err(Error::Collinear { .. })));
}

#[test]
fn mirrored_isotropic_sets_are_ambiguous_but_coplanar_ones_are_not() {
    // An isotropic set (octahedron) and its mirror image: only a reflection
    // fits, and every rotation about the mirror normal fits equally badly.
    let oct = [
        p(1.0, 0.0, 0.0),
        p(-1.0, 0.0, 0.0),
        p(0.0, 1.0, 0.0),
        p(0.0, -1.0, 0.0),
        p(0.0, 0.0, 1.0),
        p(0.0, 0.0, -1.0),
    ];
    let mirror: Vec<_> = oct.iter().map(|q| p(-q.x, q.y, q.z)).collect();
    assert!(matches!(
        umeyama(&oct, &mirror),
        Err(Error::AmbiguousRotation { .. })
    ));
    // A coplanar set is never ambiguous: its mirror image across an
    // in-plane line is a 180° rotation about that line, found exactly.
    let square = [
        p(1.0, 0.0, 0.0),
        p(0.0, 1.0, 0.0),
        p(-1.0, 0.0, 0.0),
        p(0.0, -1.0, 0.0),
    ];
    let flipped: Vec<_> = square.iter().map(|q| p(q.x, -q.y, q.z)).collect();
    let est = umeyama(&square, &flipped).unwrap();
    for (a, b) in square.iter().zip(&flipped) {
        assert!((est.transform_point(a) - b).norm() < 1e-12);
    }
}

#[test]
fn non_finite_and_mismatched_input() {
    let mut a: Vec<_> = (0..5).map(|i| p(i as f64, (i * i) as f64, 1.0)).collect();
    let b = a.clone();
    a[3].y = f64::NAN;
    assert!(matches!(
        umeyama(&a, &b),
        Err(Error::NonFinite {
            cloud: "nocs",
            index: 3
        })
    ));
    assert!(matches!(
        umeyama(&b, &a),
        Err(Error::NonFinite {
            cloud: "observed",
            index: 3
        })
    ));
    assert!(matches!(
        umeyama(&b, &b[1..]),
        Err(Error::LengthMismatch {
            nocs: 5,
            observed: 4
        })
    ));
}

#[test]
fn near_degenerate_input_never_gives_nan() {
    // Points ever closer to a line: either a typed error or a finite pose.
    for k in 1..16 {
        let e = 10f64.powi(-k);
        let n: Vec<_> = (0..10)
            .map(|i| {
                p(
                    0.1 * i as f64,
                    e * ((i * 7) % 3) as f64,
                    e * ((i * 5) % 4) as f64,
                )
            })
            .collect();
        let o: Vec<_> = n.iter().map(|q| q + Vector3::new(1.0, 2.0, 3.0)).collect();
        match umeyama(&n, &o) {
            Ok(pose) => {
                assert!(pose.scale.is_finite() && pose.translation.iter().all(|v| v.is_finite()));
                assert!(pose.rotation.coords.iter().all(|v| v.is_finite()));
            }
            Err(Error::Collinear { .. } | Error::AmbiguousRotation { .. }) => {}
            Err(other) => panic!("1e-{k}: unexpected {other}"),
        }
    }
}

#[test]
fn non_finite_input_to_the_robust_pipeline() {
    let mut a: Vec<_> = (0..50)
        .map(|i| p(i as f64, (i * i) as f64, (i % 7) as f64))
        .collect();
    let b = a.clone();
    a[9].z = f64::INFINITY;
    assert!(matches!(
        fit_correspondences(&a, &b, &PoseConfig::default()),
        Err(Error::NonFinite {
            cloud: "nocs",
            index: 9
        })
    ));
    assert!(matches!(
        pose::ransac(&b, &a, &pose::RansacConfig::default()),
        Err(Error::NonFinite {
            cloud: "observed",
            index: 9
        })
    ));
}
