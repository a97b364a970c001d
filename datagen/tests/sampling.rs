//! Sampling tests: collision-free frames, real motion, smoothness, camera
//! validity, determinism across thread counts, eq. (1) and the ε schedule,
//! and mesh validity.

use std::sync::OnceLock;

use anyhow::Result;
use motfront::{Class, Pose};
use motfront_gen::assets::{is_watertight, procedural_asset, signed_volume, AssetLibrary};
use motfront_gen::config::GenConfig;
use motfront_gen::sample::{
    epsilon, interest_score, object_shapes, pose_isometry, repulsive_weight, roll_pitch,
    sample_scene, wall_shapes,
};
use motfront_gen::spec::SceneSpec;
use nalgebra::Isometry3;
use parry3d::query;
use rayon::prelude::*;

const SEEDS: u64 = 24;

/// Scenes 0..SEEDS of seed 11, sampled once for all tests.
fn scenes() -> &'static Vec<SceneSpec> {
    static S: OnceLock<Vec<SceneSpec>> = OnceLock::new();
    S.get_or_init(|| {
        let cfg = GenConfig::default();
        let lib = AssetLibrary::procedural();
        (0..SEEDS)
            .into_par_iter()
            .map(|i| sample_scene(&cfg, &lib, 11, i).expect("sampling"))
            .collect()
    })
}

fn poses(spec: &SceneSpec, f: usize) -> Vec<Pose> {
    spec.sequence.frames[f]
        .objects
        .iter()
        .map(|o| o.pose())
        .collect()
}

#[test]
fn every_frame_is_collision_free() -> Result<()> {
    for spec in scenes() {
        let shapes = object_shapes(spec);
        let walls = wall_shapes(&spec.room);
        let [wx, wy, h] = spec.room.size;
        for f in 0..spec.sequence.num_frames {
            // Independent of the collision shapes: every mesh vertex is
            // inside the room box.
            for (pose, asset) in poses(spec, f).iter().zip(&spec.assets) {
                for v in &asset.mesh.positions {
                    let w = pose.transform_point(&nalgebra::Point3::from(v.map(f64::from)));
                    assert!(
                        w.x.abs() <= wx / 2.0 && w.y.abs() <= wy / 2.0 && w.z >= -1e-6 && w.z <= h,
                        "{}: frame {f}: vertex {w:?} outside the room",
                        spec.sequence.name
                    );
                }
            }
            let isos: Vec<Isometry3<f32>> = poses(spec, f).iter().map(pose_isometry).collect();
            for i in 0..isos.len() {
                for (wi, ws) in &walls {
                    assert!(
                        !query::intersection_test(&isos[i], &*shapes[i], wi, &**ws)?,
                        "{}: frame {f}: object {} in a wall",
                        spec.sequence.name,
                        i + 1
                    );
                }
                for j in i + 1..isos.len() {
                    assert!(
                        !query::intersection_test(&isos[i], &*shapes[i], &isos[j], &*shapes[j])?,
                        "{}: frame {f}: objects {} and {} interpenetrate",
                        spec.sequence.name,
                        i + 1,
                        j + 1
                    );
                }
            }
        }
    }
    Ok(())
}

#[test]
fn objects_stand_upright_on_the_floor() {
    for spec in scenes() {
        let seq = &spec.sequence;
        assert!(seq.objects.len() >= 5);
        let moving = seq.objects.iter().filter(|o| o.moving).count();
        assert!((3..=5).contains(&moving), "{moving} moving");
        for f in &seq.frames {
            for (o, info) in f.objects.iter().zip(&seq.objects) {
                let p = o.pose();
                let up = p.rotation * nalgebra::Vector3::y();
                assert!((up.z - 1.0).abs() < 1e-9, "NOCS up is world up");
                let bottom = o.location[2] - 0.5 * info.nocs_extent[1] * o.scale;
                assert!(bottom.abs() < 1e-9, "object floats or sinks: {bottom}");
            }
        }
    }
}

#[test]
fn moving_objects_move_and_static_ones_do_not() {
    for spec in scenes() {
        let seq = &spec.sequence;
        for (k, info) in seq.objects.iter().enumerate() {
            let p0 = nalgebra::Vector3::from(seq.frames[0].objects[k].location);
            let mean = seq
                .frames
                .iter()
                .map(|f| (nalgebra::Vector3::from(f.objects[k].location) - p0).norm())
                .sum::<f64>()
                / seq.frames.len() as f64;
            if info.moving {
                assert!(
                    mean > 0.1,
                    "{}: moving object {} mean displacement {mean}",
                    seq.name,
                    k + 1
                );
            } else {
                assert_eq!(mean, 0.0);
            }
        }
    }
}

#[test]
fn smoothed_trajectories_have_bounded_acceleration() {
    let cfg = GenConfig::default();
    // A Bezier curve's second differences are convex combinations of the
    // control polygon's, so they are bounded by twice the largest keyframe
    // step: sqrt(2)·σ·max_weight per frame.
    let bound = 2.0 * std::f64::consts::SQRT_2 * cfg.motion.sigma * cfg.motion.max_weight;
    let mut worst: f64 = 0.0;
    let mut total = 0.0;
    let mut count = 0.0;
    for spec in scenes() {
        let seq = &spec.sequence;
        for (k, info) in seq.objects.iter().enumerate() {
            if !info.moving {
                continue;
            }
            let p: Vec<nalgebra::Vector3<f64>> = seq
                .frames
                .iter()
                .map(|f| nalgebra::Vector3::from(f.objects[k].location))
                .collect();
            for w in p.windows(3) {
                let a = (w[2] - 2.0 * w[1] + w[0]).norm();
                worst = worst.max(a);
                total += a;
                count += 1.0;
            }
        }
    }
    assert!(
        worst <= bound,
        "max acceleration {worst} m/frame² > {bound}"
    );
    // Smoothing makes the typical acceleration far smaller than a raw
    // random walk with steps of σ (whose mean |Δ²| is about σ).
    assert!(
        total / count < 0.25 * cfg.motion.sigma,
        "mean acceleration {}",
        total / count
    );
}

#[test]
fn camera_stays_in_the_room_and_views_pass_the_interest_threshold() -> Result<()> {
    let cfg = GenConfig::default();
    for spec in scenes() {
        let seq = &spec.sequence;
        let shapes = object_shapes(spec);
        let extents: Vec<[f64; 3]> = seq.objects.iter().map(|o| o.nocs_extent).collect();
        let moving: Vec<bool> = seq.objects.iter().map(|o| o.moving).collect();
        let [wx, wy, h] = spec.room.size;
        let scores = seq.description["camera"]["interest"]
            .as_array()
            .expect("scores");
        assert_eq!(scores.len(), seq.num_frames);
        for (f, recorded) in scores.iter().enumerate() {
            let cam = seq.camera(f)?.cam_to_world;
            let t = cam.translation.vector;
            assert!(
                t.x.abs() < wx / 2.0 && t.y.abs() < wy / 2.0 && t.z > 0.0 && t.z < h,
                "{t:?}"
            );
            assert!(t.z >= cfg.camera.height[0] && t.z <= cfg.camera.height[1]);
            let (roll, pitch) = roll_pitch(&cam.rotation);
            assert!(roll.abs() <= cfg.camera.max_roll + 1e-9);
            assert!(pitch >= cfg.camera.pitch[0] - 1e-9 && pitch <= cfg.camera.pitch[1] + 1e-9);
            let s = interest_score(&cfg, &cam, &poses(spec, f), &extents, &moving, &shapes);
            assert!(
                s >= cfg.camera.interest_threshold,
                "{}: frame {f}: interest {s}",
                seq.name
            );
            let recorded = recorded.as_f64().expect("score");
            assert!(
                (s - recorded).abs() < 1e-9,
                "recomputed {s} vs recorded {recorded}"
            );
        }
        // The camera moves.
        let c0 = seq.camera(0)?.cam_to_world.translation.vector;
        let cn = seq
            .camera(seq.num_frames - 1)?
            .cam_to_world
            .translation
            .vector;
        assert!((c0 - cn).norm() > 1e-3);
    }
    Ok(())
}

#[test]
fn scene_json_is_identical_with_one_and_two_threads() -> Result<()> {
    let cfg = GenConfig::default();
    let lib = AssetLibrary::procedural();
    let run = |threads: usize| -> Result<Vec<Vec<u8>>> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        pool.install(|| {
            (0..6u64)
                .into_par_iter()
                .map(|i| {
                    Ok(serde_json::to_vec_pretty(
                        &sample_scene(&cfg, &lib, 5, i)?.sequence,
                    )?)
                })
                .collect()
        })
    };
    let (a, b) = (run(1)?, run(2)?);
    assert_eq!(a, b);
    // Scene k depends only on (seed, k): sampled alone, it is the same.
    let alone = serde_json::to_vec_pretty(&sample_scene(&cfg, &lib, 5, 3)?.sequence)?;
    assert_eq!(alone, a[3]);
    assert_ne!(a[2], a[3]);
    Ok(())
}

#[test]
fn eq1_and_epsilon_schedule_match_hand_computed_values() {
    // σ₀ = 0.5, d* = 0.4, d = 0.2: ½·0.5·(5 − 2.5)² = 1.5625.
    assert!((repulsive_weight(1, 0.2, 0.5, 0.4, 500) - 1.5625).abs() < 1e-12);
    // d = 0.1: ½·0.5·(10 − 2.5)² = 14.0625.
    assert!((repulsive_weight(7, 0.1, 0.5, 0.4, 500) - 14.0625).abs() < 1e-12);
    // σ₀ = 2, d* = 1, d = 0.5: ½·2·(2 − 1)² = 1.
    assert!((repulsive_weight(3, 0.5, 2.0, 1.0, 10) - 1.0).abs() < 1e-12);
    // Outside d*, or at n = N_max: 1.
    assert_eq!(repulsive_weight(1, 0.4, 0.5, 0.4, 500), 1.0);
    assert_eq!(repulsive_weight(1, 3.0, 0.5, 0.4, 500), 1.0);
    assert_eq!(repulsive_weight(500, 0.1, 0.5, 0.4, 500), 1.0);
    // ε_i = ε₀ [1 + ln(i + 1)].
    assert!((epsilon(1, 0.05) - 0.05 * (1.0 + 2f64.ln())).abs() < 1e-15);
    assert!((epsilon(1, 1.0) - 1.693_147_180_559_945_3).abs() < 1e-12);
    assert!((epsilon(9, 0.1) - 0.1 * (1.0 + 10f64.ln())).abs() < 1e-15);
    assert!((epsilon(499, 2.0) - 2.0 * (1.0 + 500f64.ln())).abs() < 1e-12);
    // Grows with i.
    assert!((1..500).all(|i| epsilon(i + 1, 0.05) > epsilon(i, 0.05)));
}

#[test]
fn procedural_meshes_are_watertight_outward_and_normalized() {
    for class in Class::ALL {
        for seed in 0..40 {
            let a = procedural_asset(class, seed * 7919 + 13);
            let m = &a.asset.mesh;
            assert!(
                is_watertight(m),
                "{class} {seed}: an edge is not shared by exactly 2 triangles"
            );
            assert!(signed_volume(m) > 0.0, "{class} {seed}: inward normals");
            let mut lo = [f32::MAX; 3];
            let mut hi = [f32::MIN; 3];
            for p in &m.positions {
                for k in 0..3 {
                    assert!(p[k].abs() <= 0.5, "{class} {seed}: outside [-0.5, 0.5]³");
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            let longest = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f32, f32::max);
            assert!(
                (longest - 1.0).abs() < 1e-5,
                "{class} {seed}: longest side {longest}"
            );
            for k in 0..3 {
                assert!((hi[k] + lo[k]).abs() < 1e-5, "{class} {seed}: not centred");
                assert!((f64::from(hi[k] - lo[k]) - a.asset.nocs_extent[k]).abs() < 1e-5);
            }
        }
    }
}

#[test]
fn metric_sizes_are_plausible_per_class() {
    for class in Class::ALL {
        let (lo, hi) = match class {
            Class::Chair => (0.6, 1.3),
            Class::Table => (0.7, 1.9),
            Class::Sofa => (1.0, 3.0),
            Class::Bed => (1.9, 2.4),
            Class::TvStand => (0.9, 2.0),
            Class::WineCooler => (0.8, 1.9),
            Class::Nightstand => (0.4, 0.75),
        };
        for seed in 0..30 {
            let s = procedural_asset(class, seed).asset.scale;
            assert!((lo..=hi).contains(&s), "{class}: {s} m");
        }
    }
}

#[test]
fn sampling_with_user_assets_uses_them() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cube =
        "v -1 -1 -1\nv 1 -1 -1\nv -1 1 -1\nv 1 1 -1\nv -1 -1 1\nv 1 -1 1\nv -1 1 1\nv 1 1 1\n\
f 1 5 7 3\nf 2 4 8 6\nf 1 2 6 5\nf 3 7 8 4\nf 1 3 4 2\nf 5 6 8 7\n";
    std::fs::write(dir.path().join("box.obj"), cube)?;
    std::fs::write(
        dir.path().join("assets.toml"),
        "[[asset]]\nfile = \"box.obj\"\nclass = \"chair\"\nsize = 0.5\n",
    )?;
    let (lib, warnings) = AssetLibrary::load_dir(dir.path())?;
    assert!(warnings.is_empty());
    let mut cfg = GenConfig::default();
    cfg.placement.class_weights = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let spec = sample_scene(&cfg, &lib, 3, 0)?;
    assert!(spec
        .sequence
        .objects
        .iter()
        .all(|o| o.class == Class::Chair && o.mesh.ends_with("box.obj")));
    Ok(())
}

#[test]
fn impossible_scenes_are_skipped_with_reasons_and_end() {
    let mut cfg = GenConfig::default();
    cfg.camera.interest_threshold = 1e6; // no view can pass
    cfg.camera.init_tries = 20;
    cfg.max_room_tries = 3;
    let lib = AssetLibrary::procedural();
    let err = motfront_gen::sample::sample_scene_detailed(&cfg, &lib, 1, 0).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("after 3 rooms") && msg.contains("interest"),
        "{msg}"
    );
}

#[test]
fn the_config_is_recorded_in_scene_json() -> Result<()> {
    let mut cfg = GenConfig::default();
    cfg.set("motion.sigma=0.25")?;
    cfg.set("placement.num_moving=[4,4]")?;
    let spec = sample_scene(&cfg, &AssetLibrary::procedural(), 9, 4)?;
    let seq = &spec.sequence;
    assert_eq!(seq.name, "scene_00004");
    assert_eq!(seq.seed, 9);
    assert_eq!(seq.objects.iter().filter(|o| o.moving).count(), 4);
    let back: GenConfig = serde_json::from_value(seq.generator.clone())?;
    assert_eq!(back, cfg);
    // The description lists the room, every object and the static obstacles.
    let d = &seq.description;
    assert_eq!(
        d["objects"].as_array().map(Vec::len),
        Some(seq.objects.len())
    );
    assert_eq!(
        d["obstacles"].as_array().map(Vec::len),
        Some(seq.objects.len() - 4)
    );
    assert!(d["room"]["size"].is_array() && d["room"]["door"]["wall"].is_u64());
    motfront::validate::check_sequence(std::path::Path::new("scene.json"), seq)?;
    Ok(())
}

#[test]
fn stats_count_classes_and_moving_objects() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut objects = 0;
    let mut moving = 0;
    let mut chairs = 0;
    for spec in &scenes()[..5] {
        let sd = motfront::io::SceneDir::new(dir.path().join(&spec.sequence.name));
        sd.write_sequence(&spec.sequence)?;
        objects += spec.sequence.objects.len();
        moving += spec.sequence.objects.iter().filter(|o| o.moving).count();
        chairs += spec
            .sequence
            .objects
            .iter()
            .filter(|o| o.class == Class::Chair)
            .count();
    }
    let st = motfront_gen::stats::dataset_stats(dir.path())?;
    assert_eq!(st.scenes, 5);
    assert_eq!(st.frames, 125);
    assert_eq!(st.objects.values().sum::<usize>(), objects);
    assert_eq!(st.moving.values().sum::<usize>(), moving);
    assert_eq!(st.objects.get(&Class::Chair).copied().unwrap_or(0), chairs);
    assert!((st.avg_moving() - moving as f64 / 5.0).abs() < 1e-12);
    let table = st.to_string();
    assert!(
        table.contains("Num of wine coolers") && table.contains("Dataset size (num scenes)"),
        "{table}"
    );
    assert!(motfront_gen::stats::dataset_stats(&dir.path().join("nope")).is_err());
    Ok(())
}
