//! Benchmarks of the pose crate (see docs/pose.md): the f64 pipeline for
//! one detection, and the batched differentiable Umeyama (forward and
//! backward).
#![allow(missing_docs)] // criterion_main! generates an undocumented `main`

use candle_core::{DType, Device, Tensor, Var};
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use motfront::geometry::upright_pose;
use motfront::{Camera, Class, Intrinsics, Mask};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use pose::diff::{pack, umeyama_batched, PointPairs};
use pose::{estimate, NocsSource, PoseConfig, PoseInput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A detection of about `n` pixels: a depth map of a box's faces seen by
/// the camera, with 5 mm depth noise and 5 % flying pixels, and its NOCS.
struct Det {
    cam: Camera,
    depth: Vec<f32>,
    mask: Mask,
    nocs: Vec<[f32; 3]>,
}

fn detection(n: usize, seed: u64) -> Det {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = Intrinsics::default();
    let cam = Camera {
        intrinsics: k,
        cam_to_world: nalgebra::Isometry3::identity(),
    };
    let truth = upright_pose(Vector3::new(0.0, 0.0, -2.0), 0.5, 0.8);
    let side = (n as f64).sqrt().ceil() as u32;
    let (x0, y0) = (k.width / 2 - side / 2, k.height / 2 - side / 2);
    let mut depth = vec![0.0f32; k.num_pixels()];
    let mut nocs = Vec::with_capacity((side * side) as usize);
    let mut data = Vec::with_capacity((side * side) as usize);
    let half = [0.5, 0.3, 0.4];
    let mut nocs_count = 0;
    for row in 0..side {
        for col in 0..side {
            let (u, v) = (f64::from(x0 + col), f64::from(y0 + row));
            let dir = k.unproject(u, v, 1.0).coords;
            // Ray–box intersection in NOCS (slab method).
            let o = truth.inverse_transform_point(&Point3::origin());
            let d = truth.rotation.inverse() * dir / truth.scale;
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for a in 0..3 {
                let (mut lo, mut hi) = ((-half[a] - o[a]) / d[a], (half[a] - o[a]) / d[a]);
                if lo > hi {
                    std::mem::swap(&mut lo, &mut hi);
                }
                t0 = t0.max(lo);
                t1 = t1.min(hi);
            }
            let inside = nocs_count < n && t0 <= t1 && t0 > 0.0;
            nocs_count += usize::from(inside);
            data.push(inside);
            if inside {
                let p = o + d * t0;
                let flying = rng.random_range(0.0..1.0) < 0.05;
                let noise = rng.random_range(-0.005..0.005);
                let dz = if flying {
                    rng.random_range(0.2..1.0)
                } else {
                    noise
                };
                depth[((y0 + row) * k.width + x0 + col) as usize] = (t0 + dz) as f32;
                nocs.push([p.x as f32, p.y as f32, p.z as f32]);
            } else {
                nocs.push([0.0; 3]);
            }
        }
    }
    Det {
        cam,
        depth,
        mask: Mask {
            x0,
            y0,
            width: side,
            height: side,
            data,
        },
        nocs,
    }
}

fn pipeline(c: &mut Criterion) {
    let mut g = c.benchmark_group("estimate");
    {
        let n = 2000;
        let det = detection(n, 1);
        let points = det.mask.data.iter().filter(|&&b| b).count();
        let input = PoseInput {
            depth: &det.depth,
            mask: &det.mask,
            nocs: NocsSource::Patch(&det.nocs),
            camera: det.cam,
            class: Class::Chair,
        };
        let cfg = PoseConfig::default();
        let est = estimate(&input, &cfg).expect("pose");
        eprintln!(
            "estimate: {} back-projected points (mask {points}), inlier ratio {:.3}",
            est.correspondences.len(),
            est.inlier_ratio
        );
        g.bench_with_input(BenchmarkId::new("total", n), &input, |b, inp| {
            b.iter(|| estimate(black_box(inp), &cfg))
        });
        // The stages alone.
        g.bench_with_input(BenchmarkId::new("backproject", n), &input, |b, inp| {
            b.iter(|| pose::backproject(black_box(inp)))
        });
        let c = &est.correspondences;
        let oc = pose::OutlierConfig::default();
        g.bench_function(BenchmarkId::new("outlier_removal", n), |b| {
            b.iter(|| pose::outlier::remove_outliers_paired(black_box(&c.nocs), &c.observed, &oc))
        });
        let rc = pose::RansacConfig::default();
        g.bench_function(BenchmarkId::new("ransac_umeyama", n), |b| {
            b.iter(|| pose::ransac(black_box(&c.nocs), &c.observed, &rc))
        });
        // The upright fit (the object stands upright in the bench's world).
        let up_cfg = PoseConfig {
            upright: true,
            ..PoseConfig::default()
        };
        g.bench_with_input(BenchmarkId::new("total_upright", n), &input, |b, inp| {
            b.iter(|| estimate(black_box(inp), &up_cfg))
        });
        let up = up_cfg.up_in_camera(&det.cam).expect("upright");
        g.bench_function(BenchmarkId::new("ransac_umeyama_upright", n), |b| {
            b.iter(|| pose::ransac_upright(black_box(&c.nocs), &c.observed, &up, &rc))
        });
    }
    g.finish();
}

type Pairs = (Vec<Point3<f64>>, Vec<Point3<f64>>);

fn batched(c: &mut Criterion) {
    let mut g = c.benchmark_group("diff_umeyama_fwd_bwd");
    g.sample_size(20);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let b = 64;
    for n in [500usize, 2000] {
        let dets: Vec<Pairs> = (0..b)
            .map(|_| {
                let q = UnitQuaternion::new(Vector3::new(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                ));
                let m = rng.random_range(n / 2..=n);
                let nocs: Vec<_> = (0..m)
                    .map(|_| {
                        Point3::new(
                            rng.random_range(-0.5..0.5),
                            rng.random_range(-0.5..0.5),
                            rng.random_range(-0.5..0.5),
                        )
                    })
                    .collect();
                let obs = nocs
                    .iter()
                    .map(|p| q * p * 0.7 + Vector3::new(0.1, 0.2, -2.0))
                    .collect();
                (nocs, obs)
            })
            .collect();
        let items: Vec<PointPairs> = dets.iter().map(|(a, o)| (&a[..], &o[..])).collect();
        for dtype in [DType::F32, DType::F64] {
            let batch = pack(&items, dtype, &Device::Cpu).expect("pack");
            let var = Var::from_tensor(&batch.nocs).expect("var");
            let id = BenchmarkId::new(format!("{dtype:?}"), format!("{b}x{n}"));
            g.bench_function(id, |bench| {
                bench.iter(|| {
                    let out = umeyama_batched(var.as_tensor(), &batch.observed, &batch.weights)
                        .expect("forward");
                    let loss = out
                        .rotation
                        .sum_all()
                        .and_then(|r| r.add(&out.translation.sum_all()?))
                        .and_then(|l| l.add(&out.scale.sum_all()?))
                        .expect("loss");
                    let grads = loss.backward().expect("backward");
                    black_box(
                        grads
                            .get(var.as_tensor())
                            .map(Tensor::dims)
                            .map(<[usize]>::len),
                    )
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, pipeline, batched);
criterion_main!(benches);
