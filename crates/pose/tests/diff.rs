//! The differentiable batched Umeyama: forward against the nalgebra path,
//! gradients against central finite differences, batching and masking.

use candle_core::{DType, Device, Tensor, Var};
use motfront::Pose;
use nalgebra::{Point3, Vector3};
use pose::diff::{pack, symmetry_rotations, umeyama_batched, DiffPose, PointPairs};
use pose::{umeyama, Symmetry};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{nocs_box_surface, nocs_cube, normal, similarity};

/// A noisy detection: NOCS points and their observed positions.
fn detection(rng: &mut ChaCha8Rng, n: usize) -> (Pose, Vec<Point3<f64>>, Vec<Point3<f64>>) {
    let truth = similarity(rng);
    let nocs = if rng.random_range(0..2) == 0 {
        nocs_cube(rng, n)
    } else {
        nocs_box_surface(rng, n, [1.0, 0.6, 0.8])
    };
    let obs = nocs
        .iter()
        .map(|p| {
            truth.transform_point(p)
                + Vector3::new(normal(rng), normal(rng), normal(rng)) * 0.01 * truth.scale
        })
        .collect();
    (truth, nocs, obs)
}

fn pose_diff(a: &Pose, b: &Pose) -> f64 {
    let r = (a.rotation.to_rotation_matrix().into_inner()
        - b.rotation.to_rotation_matrix().into_inner())
    .abs()
    .max();
    r.max((a.scale - b.scale).abs() / b.scale)
        .max((a.translation - b.translation).norm() / (1.0 + b.translation.norm()))
}

fn forward_matches_nalgebra(dev: &Device, dtype: DType, tol: f64) -> anyhow::Result<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    // Different point counts batch together through zero-weight padding.
    let dets: Vec<_> = (0..24).map(|i| detection(&mut rng, 5 + 37 * i)).collect();
    let items: Vec<PointPairs> = dets.iter().map(|(_, n, o)| (&n[..], &o[..])).collect();
    let batch = pack(&items, dtype, dev)?;
    let out = umeyama_batched(&batch.nocs, &batch.observed, &batch.weights)?;
    let poses = out.to_poses()?;
    let mut worst = 0.0f64;
    for ((_, n, o), p) in dets.iter().zip(&poses) {
        let reference = umeyama(n, o)?;
        let d = pose_diff(p, &reference);
        worst = worst.max(d);
        assert!(d < tol, "{dtype:?}: {d:e} from the nalgebra path");
    }
    Ok(worst)
}

#[test]
fn forward_matches_the_nalgebra_path_f64_to_1e6() -> anyhow::Result<()> {
    let worst = forward_matches_nalgebra(&Device::Cpu, DType::F64, 1e-6)?;
    eprintln!("f64 worst deviation from nalgebra: {worst:e}");
    Ok(())
}

#[test]
fn forward_matches_the_nalgebra_path_f32() -> anyhow::Result<()> {
    // f32 inputs carry ~1e-7 relative rounding; measured worst ~7e-7.
    let worst = forward_matches_nalgebra(&Device::Cpu, DType::F32, 1e-5)?;
    eprintln!("f32 worst deviation from nalgebra: {worst:e}");
    Ok(())
}

#[cfg(feature = "cuda")]
#[test]
fn forward_matches_the_nalgebra_path_cuda() -> anyhow::Result<()> {
    let dev = Device::new_cuda(0)?;
    forward_matches_nalgebra(&dev, DType::F64, 1e-6)?;
    forward_matches_nalgebra(&dev, DType::F32, 1e-4)?;
    Ok(())
}

#[test]
fn reflection_case_gives_a_proper_rotation() -> anyhow::Result<()> {
    // Observed = a mirror image plus a rotation: Umeyama's determinant
    // correction applies, and Horn's method must agree with it.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let nocs = nocs_cube(&mut rng, 50);
    let obs: Vec<_> = nocs
        .iter()
        .map(|p| Point3::new(-2.0 * p.x, 1.5 * p.y, p.z) + Vector3::new(0.0, 1.0, 2.0))
        .collect();
    let reference = umeyama(&nocs, &obs)?;
    let batch = pack(&[(&nocs[..], &obs[..])], DType::F64, &Device::Cpu)?;
    let out = umeyama_batched(&batch.nocs, &batch.observed, &batch.weights)?;
    let r: Vec<Vec<Vec<f64>>> = out.rotation.to_vec3()?;
    let m = nalgebra::Matrix3::from_fn(|i, j| r[0][i][j]);
    assert!((m.determinant() - 1.0).abs() < 1e-9);
    assert!(pose_diff(&out.to_poses()?[0], &reference) < 1e-8);
    Ok(())
}

/// A fixed random linear functional of all outputs.
fn loss(out: &DiffPose, coef: &[Tensor; 3]) -> candle_core::Result<Tensor> {
    out.rotation
        .mul(&coef[0])?
        .sum_all()?
        .add(&out.scale.mul(&coef[1])?.sum_all()?)?
        .add(&out.translation.mul(&coef[2])?.sum_all()?)
}

fn coefs(rng: &mut ChaCha8Rng, b: usize, dev: &Device) -> anyhow::Result<[Tensor; 3]> {
    let mut r = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    Ok([
        Tensor::from_vec(r(b * 9), (b, 3, 3), dev)?,
        Tensor::from_vec(r(b), b, dev)?,
        Tensor::from_vec(r(b * 3), (b, 3), dev)?,
    ])
}

/// Autodiff gradient w.r.t. the NOCS points, and the loss.
fn grad(
    nocs: &[f64],
    shape: (usize, usize, usize),
    obs: &Tensor,
    w: &Tensor,
    coef: &[Tensor; 3],
) -> anyhow::Result<(f64, Vec<f64>)> {
    let var = Var::from_tensor(&Tensor::from_vec(nocs.to_vec(), shape, obs.device())?)?;
    let out = umeyama_batched(var.as_tensor(), obs, w)?;
    let l = loss(&out, coef)?;
    let g = l.backward()?;
    let gn = g
        .get(var.as_tensor())
        .ok_or_else(|| anyhow::anyhow!("no gradient"))?;
    Ok((l.to_scalar::<f64>()?, gn.flatten_all()?.to_vec1::<f64>()?))
}

fn value(
    nocs: &[f64],
    shape: (usize, usize, usize),
    obs: &Tensor,
    w: &Tensor,
    coef: &[Tensor; 3],
) -> anyhow::Result<f64> {
    let t = Tensor::from_vec(nocs.to_vec(), shape, obs.device())?;
    Ok(loss(&umeyama_batched(&t, obs, w)?, coef)?.to_scalar::<f64>()?)
}

/// The same loss through the nalgebra SVD path (exact Umeyama).
fn value_nalgebra(
    nocs: &[f64],
    obs: &[Vec<Point3<f64>>],
    n: usize,
    coef: &[Tensor; 3],
) -> anyhow::Result<f64> {
    let c0: Vec<f64> = coef[0].flatten_all()?.to_vec1()?;
    let c1: Vec<f64> = coef[1].to_vec1()?;
    let c2: Vec<f64> = coef[2].flatten_all()?.to_vec1()?;
    let mut total = 0.0;
    for (b, o) in obs.iter().enumerate() {
        let pts: Vec<_> = (0..n)
            .map(|i| {
                Point3::new(
                    nocs[(b * n + i) * 3],
                    nocs[(b * n + i) * 3 + 1],
                    nocs[(b * n + i) * 3 + 2],
                )
            })
            .collect();
        let p = umeyama(&pts, o)?;
        let r = p.rotation.to_rotation_matrix().into_inner();
        for i in 0..3 {
            for j in 0..3 {
                total += c0[b * 9 + 3 * i + j] * r[(i, j)];
            }
            total += c2[b * 3 + i] * p.translation[i];
        }
        total += c1[b] * p.scale;
    }
    Ok(total)
}

#[test]
fn gradient_matches_central_differences() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (b, n) = (3, 12);
    let dets: Vec<_> = (0..b).map(|_| detection(&mut rng, n)).collect();
    let nocs: Vec<f64> = dets
        .iter()
        .flat_map(|(_, p, _)| p.iter().flat_map(|q| [q.x, q.y, q.z]))
        .collect();
    let obs_pts: Vec<Vec<Point3<f64>>> = dets.iter().map(|(_, _, o)| o.clone()).collect();
    let obs_v: Vec<f64> = obs_pts
        .iter()
        .flat_map(|o| o.iter().flat_map(|q| [q.x, q.y, q.z]))
        .collect();
    let obs = Tensor::from_vec(obs_v, (b, n, 3), &dev)?;
    let w = Tensor::ones((b, n), DType::F64, &dev)?;
    let coef = coefs(&mut rng, b, &dev)?;
    let shape = (b, n, 3);
    let (_, g) = grad(&nocs, shape, &obs, &w, &coef)?;
    const EPS: f64 = 1e-6;
    let (mut num, mut den, mut num_ref) = (0.0, 0.0, 0.0);
    for i in 0..nocs.len() {
        let (mut hi, mut lo) = (nocs.clone(), nocs.clone());
        hi[i] += EPS;
        lo[i] -= EPS;
        let fd = (value(&hi, shape, &obs, &w, &coef)? - value(&lo, shape, &obs, &w, &coef)?)
            / (2.0 * EPS);
        // Against the exact (SVD) Umeyama too: the truncated iteration's
        // gradient is the true one.
        let fd_ref = (value_nalgebra(&hi, &obs_pts, n, &coef)?
            - value_nalgebra(&lo, &obs_pts, n, &coef)?)
            / (2.0 * EPS);
        assert!(
            (fd - g[i]).abs() <= 1e-6 + 1e-4 * fd.abs(),
            "d/dn{i}: fd {fd}, autodiff {}",
            g[i]
        );
        assert!(
            (fd_ref - g[i]).abs() <= 1e-6 + 1e-4 * fd_ref.abs(),
            "d/dn{i}: svd fd {fd_ref}, autodiff {}",
            g[i]
        );
        num += (fd - g[i]).powi(2);
        num_ref += (fd_ref - g[i]).powi(2);
        den += fd.powi(2);
    }
    let rel = (num / den).sqrt();
    let rel_ref = (num_ref / den).sqrt();
    eprintln!("relative gradient error: {rel:e} (own fd), {rel_ref:e} (svd fd)");
    assert!(rel < 1e-4 && rel_ref < 1e-4);
    Ok(())
}

#[test]
fn gradient_flows_only_through_inliers() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (_, nocs, obs) = detection(&mut rng, 30);
    let batch = pack(&[(&nocs[..], &obs[..])], DType::F64, &dev)?;
    // Outliers (from RANSAC, say): the last 10 points get weight 0.
    let w: Vec<f64> = (0..30).map(|i| if i < 20 { 1.0 } else { 0.0 }).collect();
    let w = Tensor::from_vec(w, (1, 30), &dev)?;
    let var = Var::from_tensor(&batch.nocs)?;
    let out = umeyama_batched(var.as_tensor(), &batch.observed, &w)?;
    let l = out
        .rotation
        .sum_all()?
        .add(&out.translation.sum_all()?)?
        .add(&out.scale.sum_all()?)?;
    let g: Vec<f64> = l
        .backward()?
        .get(var.as_tensor())
        .ok_or_else(|| anyhow::anyhow!("no grad"))?
        .flatten_all()?
        .to_vec1()?;
    assert!(
        g[..60].iter().any(|v| v.abs() > 1e-6),
        "inliers get a gradient"
    );
    assert!(g[60..].iter().all(|&v| v == 0.0), "outliers get none");
    // And the masked fit equals Umeyama on the inliers alone.
    let reference = umeyama(&nocs[..20], &obs[..20])?;
    assert!(pose_diff(&out.to_poses()?[0], &reference) < 1e-8);
    Ok(())
}

#[test]
fn near_degenerate_inputs_give_finite_values_and_gradients() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let n = 16;
    let mut rows: Vec<Vec<[f64; 3]>> = Vec::new();
    // Nearly collinear, exactly collinear, all identical, tiny, and a row of zero weights.
    rows.push(
        (0..n)
            .map(|i| [0.05 * i as f64, 1e-9 * (i % 3) as f64, 0.0])
            .collect(),
    );
    rows.push((0..n).map(|i| [0.05 * i as f64, 0.0, 0.0]).collect());
    rows.push(vec![[0.1, 0.2, 0.3]; n]);
    rows.push(
        (0..n)
            .map(|i| {
                [
                    1e-12 * i as f64,
                    1e-12 * (i % 2) as f64,
                    1e-12 * (i % 5) as f64,
                ]
            })
            .collect(),
    );
    rows.push(
        (0..n)
            .map(|i| {
                [
                    0.1 * (i % 4) as f64,
                    0.1 * (i % 3) as f64,
                    0.1 * (i % 7) as f64,
                ]
            })
            .collect(),
    );
    let b = rows.len();
    let nocs: Vec<f64> = rows.iter().flatten().flatten().copied().collect();
    let obs: Vec<f64> = nocs
        .iter()
        .enumerate()
        .map(|(i, v)| v * 2.0 + (i % 3) as f64)
        .collect();
    let mut w = vec![1.0f64; b * n];
    for v in w.iter_mut().skip((b - 1) * n) {
        *v = 0.0;
    }
    for dtype in [DType::F64, DType::F32] {
        let var =
            Var::from_tensor(&Tensor::from_vec(nocs.clone(), (b, n, 3), &dev)?.to_dtype(dtype)?)?;
        let obs_t = Tensor::from_vec(obs.clone(), (b, n, 3), &dev)?.to_dtype(dtype)?;
        let w_t = Tensor::from_vec(w.clone(), (b, n), &dev)?.to_dtype(dtype)?;
        let out = umeyama_batched(var.as_tensor(), &obs_t, &w_t)?;
        let l = out
            .rotation
            .sum_all()?
            .add(&out.translation.sum_all()?)?
            .add(&out.scale.sum_all()?)?;
        let g = l
            .backward()?
            .get(var.as_tensor())
            .ok_or_else(|| anyhow::anyhow!("no grad"))?
            .to_dtype(DType::F64)?;
        let all: Vec<f64> = [
            out.rotation.flatten_all()?,
            out.scale.clone(),
            out.translation.flatten_all()?,
            g.flatten_all()?,
        ]
        .iter()
        .map(|t| t.to_dtype(DType::F64)?.to_vec1::<f64>())
        .collect::<candle_core::Result<Vec<_>>>()?
        .concat();
        assert!(
            all.iter().all(|v| v.is_finite()),
            "{dtype:?}: non-finite value or gradient"
        );
    }
    Ok(())
}

#[test]
fn symmetry_rotations_tensor() -> anyhow::Result<()> {
    let t = symmetry_rotations(Symmetry::AboutY { order: 2 }, DType::F32, &Device::Cpu)?;
    assert_eq!(t.dims(), &[2, 3, 3]);
    let v: Vec<Vec<Vec<f32>>> = t.to_vec3()?;
    assert_eq!(
        v[0],
        vec![
            vec![1.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0]
        ]
    );
    assert!(
        (v[1][0][0] + 1.0).abs() < 1e-6
            && (v[1][1][1] - 1.0).abs() < 1e-6
            && (v[1][2][2] + 1.0).abs() < 1e-6
    );
    Ok(())
}

#[test]
fn bad_shapes_are_typed_errors() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let a = Tensor::zeros((2, 5, 3), DType::F64, &dev)?;
    let w = Tensor::ones((2, 5), DType::F64, &dev)?;
    let bad = Tensor::zeros((2, 5, 2), DType::F64, &dev)?;
    assert!(matches!(
        umeyama_batched(&bad, &bad, &w),
        Err(pose::Error::BadInput { .. })
    ));
    assert!(matches!(
        umeyama_batched(&a, &a, &a),
        Err(pose::Error::BadInput {
            field: "weights",
            ..
        })
    ));
    let a32 = a.to_dtype(DType::F32)?;
    assert!(matches!(
        umeyama_batched(&a32, &a, &w),
        Err(pose::Error::BadInput { .. })
    ));
    Ok(())
}
