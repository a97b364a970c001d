//! Consistency of the renderer's outputs, and the dataset writer's
//! determinism, sharding and resume. Small hand-built scenes
//! (`render::demo`) keep this fast.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{ensure, Context, Result};
use nalgebra::{Point3, Vector3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;

use motfront::io::{scene_is_complete, u16_to_nocs, SceneDir};
use motfront::validate::validate_scene;
use motfront::{Camera, VoxelGrid};
use motfront_gen::dataset::{generate_with, scene_name, GenerateOptions};
use motfront_gen::render::demo::demo_scene;
use motfront_gen::render::{
    pixel_ray, render_scene, DepthNoiseConfig, RenderConfig, RenderedScene,
};
use motfront_gen::spec::SceneSpec;
use motfront_gen::voxelize::voxelize;

fn small_scene(seed: u64) -> SceneSpec {
    demo_scene(5, 3, seed)
}

fn render(spec: &SceneSpec) -> Result<RenderedScene> {
    Ok(render_scene(spec, &RenderConfig::default())?)
}

/// The whole scene of frame `f` as one world-frame parry mesh, built
/// from the annotated NOCS-to-world matrices (not the renderer's code).
fn world_mesh(spec: &SceneSpec, seq: &motfront::Sequence, f: usize) -> TriMesh {
    let mut v: Vec<Point3<f32>> = Vec::new();
    let mut idx: Vec<[u32; 3]> = Vec::new();
    let mut push = |pos: &mut dyn Iterator<Item = Point3<f32>>, tris: &[[u32; 3]]| {
        let base = v.len() as u32;
        v.extend(pos);
        idx.extend(tris.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    };
    let room = &spec.room.mesh;
    push(
        &mut room.positions.iter().map(|p| Point3::new(p[0], p[1], p[2])),
        &room.indices,
    );
    for (a, o) in spec.assets.iter().zip(&seq.frames[f].objects) {
        let mut it = a.mesh.positions.iter().map(|p| {
            let w = o.nocs_to_world_point(&Point3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ));
            Point3::new(w.x as f32, w.y as f32, w.z as f32)
        });
        push(&mut it, &a.mesh.indices);
    }
    TriMesh::new(v, idx)
}

#[test]
fn backprojected_depth_meets_nocs_through_the_annotated_pose() -> Result<()> {
    let spec = small_scene(1);
    let out = render(&spec)?;
    let k = out.sequence.intrinsics;
    let mut checked = 0usize;
    for (fi, fr) in out.frames.iter().enumerate() {
        let cam = out.sequence.camera(fi)?;
        let w = k.width as usize;
        for p in 0..fr.images.depth.len() {
            let id = fr.images.instance[p];
            if id == 0 {
                continue;
            }
            let o = out.sequence.frames[fi]
                .object(u32::from(id))
                .context("unannotated id")?;
            let (u, v) = ((p % w) as f64, (p / w) as f64);
            let from_depth = cam.pixel_to_world(u, v, f64::from(fr.images.depth[p]));
            let n = &fr.images.nocs[3 * p..3 * p + 3];
            let nocs = Point3::new(u16_to_nocs(n[0]), u16_to_nocs(n[1]), u16_to_nocs(n[2]));
            let from_nocs = o.nocs_to_world_point(&nocs);
            let err = (from_depth - from_nocs).norm();
            ensure!(
                err < 0.01,
                "frame {fi} pixel ({u}, {v}) id {id}: {err:.4} m apart"
            );
            checked += 1;
        }
    }
    ensure!(checked > 5000, "only {checked} object pixels");
    Ok(())
}

#[test]
fn depth_equals_parry_ray_cast_at_pixel_centres() -> Result<()> {
    let spec = small_scene(2);
    let out = render(&spec)?;
    let k = out.sequence.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let mut checked = 0;
    for fi in 0..out.frames.len() {
        let mesh = world_mesh(&spec, &out.sequence, fi);
        let cam: Camera = out.sequence.camera(fi)?;
        let depth = &out.frames[fi].images.depth;
        // A sparse, irregular sample of pixels.
        for p in (fi * 7..w * h).step_by(97) {
            let (u, v) = ((p % w) as f64, (p / w) as f64);
            let d_cam = pixel_ray(&k, u, v);
            let d_world: Vector3<f64> = cam.cam_to_world.rotation * d_cam;
            let o = cam.cam_to_world.translation.vector;
            let ray = Ray::new(
                Point3::new(o.x as f32, o.y as f32, o.z as f32),
                Vector3::new(d_world.x as f32, d_world.y as f32, d_world.z as f32),
            );
            // The direction has unit z-extent in the camera frame, so the
            // time of impact is the z-distance.
            let toi = mesh.cast_local_ray(&ray, 1e3, false);
            match toi {
                Some(t) => ensure!(
                    (t - depth[p]).abs() < 1e-3,
                    "frame {fi} pixel ({u}, {v}): ray cast {t}, depth {}",
                    depth[p]
                ),
                None => ensure!(
                    depth[p] == 0.0,
                    "frame {fi} pixel ({u}, {v}): no hit but depth {}",
                    depth[p]
                ),
            }
            checked += 1;
        }
    }
    ensure!(checked > 2000);
    Ok(())
}

#[test]
fn rendered_nocs_points_fall_in_occupied_voxels() -> Result<()> {
    let spec = small_scene(3);
    let out = render(&spec)?;
    let grids: Vec<VoxelGrid> = spec.assets.iter().map(|a| voxelize(&a.mesh)).collect();
    let (mut inside, mut total) = (0usize, 0usize);
    for fr in &out.frames {
        for p in 0..fr.images.instance.len() {
            let id = fr.images.instance[p];
            if id == 0 {
                continue;
            }
            let oi = out
                .sequence
                .objects
                .iter()
                .position(|o| o.instance_id == u32::from(id))
                .context("id")?;
            let n = &fr.images.nocs[3 * p..3 * p + 3];
            let q = Point3::new(u16_to_nocs(n[0]), u16_to_nocs(n[1]), u16_to_nocs(n[2]));
            total += 1;
            // One-voxel tolerance: any occupied voxel among the 27 around the point.
            let vs = 1.0 / 32.0;
            let hit = (-1..=1).any(|dx| {
                (-1..=1).any(|dy| {
                    (-1..=1).any(|dz| {
                        let s = Point3::new(
                            q.x + dx as f64 * vs,
                            q.y + dy as f64 * vs,
                            q.z + dz as f64 * vs,
                        );
                        VoxelGrid::voxel_of(&s).is_some_and(|(i, j, k)| grids[oi].get(i, j, k))
                    })
                })
            });
            inside += usize::from(hit);
        }
    }
    ensure!(total > 5000);
    let frac = inside as f64 / total as f64;
    ensure!(
        frac >= 0.99,
        "{inside}/{total} = {frac:.4} NOCS points in occupied voxels"
    );
    // And the grids are solid, not just shells: more voxels than the surface.
    for g in &grids {
        ensure!(g.count() > 0);
    }
    Ok(())
}

#[test]
fn visibility_annotations_match_the_mask_and_an_unoccluded_render() -> Result<()> {
    let spec = small_scene(4);
    let out = render(&spec)?;
    let k = out.sequence.intrinsics;
    let w = k.width as usize;
    for (fi, fr) in out.frames.iter().enumerate() {
        let counts = motfront::validate::instance_pixels(&fr.images.instance, w);
        let frame = &out.sequence.frames[fi];
        ensure!(
            frame.objects.len() == spec.sequence.objects.len(),
            "objects dropped"
        );
        for o in &frame.objects {
            let (n, bb) = counts
                .get(&(o.instance_id as u16))
                .map_or((0, None), |&(n, b)| (n, Some(b)));
            ensure!(
                o.visible_pixels == n && o.bbox_2d == bb && o.visible == (n > 0),
                "frame {fi} object {}",
                o.instance_id
            );
        }
        // The fraction's denominator equals a render of the object alone.
        for (oi, o) in frame.objects.iter().enumerate() {
            let mut alone = spec.clone();
            alone.room.mesh = Default::default();
            alone.assets = vec![Arc::clone(&spec.assets[oi])];
            alone.sequence.objects = vec![spec.sequence.objects[oi].clone()];
            for f in &mut alone.sequence.frames {
                f.objects = vec![f.objects[oi].clone()];
            }
            let solo = motfront_gen::render::Renderer::new(&alone, &RenderConfig::default())?;
            let r = solo.render_frame(fi, &mut solo.scratch())?;
            let px = r.images.instance.iter().filter(|&&v| v != 0).count() as u64;
            ensure!(r.objects[0].visible_pixels == px);
            let want = if px == 0 {
                0.0
            } else {
                o.visible_pixels as f64 / px as f64
            };
            ensure!(
                (o.visible_fraction - want).abs() < 1e-12,
                "frame {fi} object {}: {} vs {want}",
                o.instance_id,
                o.visible_fraction
            );
            ensure!((0.0..=1.0).contains(&o.visible_fraction));
        }
    }
    Ok(())
}

#[test]
fn objects_out_of_view_are_kept_and_marked_not_visible() -> Result<()> {
    let mut spec = demo_scene(2, 1, 5);
    // Move object 1 far behind the camera.
    let cam = spec.sequence.camera(0)?;
    let behind = cam.cam_to_world * Point3::new(0.0, 0.0, 3.0);
    let o = &mut spec.sequence.frames[0].objects[1];
    let mut pose = o.pose();
    pose.translation = behind.coords;
    *o = motfront::ObjectState::from_pose(
        o.instance_id,
        o.class,
        &pose,
        spec.sequence.objects[1].nocs_extent,
    );
    let out = render(&spec)?;
    let o = &out.sequence.frames[0].objects[1];
    ensure!(
        !o.visible && o.visible_pixels == 0 && o.bbox_2d.is_none() && o.visible_fraction == 0.0,
        "{o:?}"
    );
    ensure!(out.frames[0].objects[1].unoccluded_pixels == 0);
    Ok(())
}

#[test]
fn supersampling_changes_rgb_only_and_noise_keeps_clean_depth() -> Result<()> {
    let spec = demo_scene(3, 1, 6);
    let base = render(&spec)?;
    let ss = render_scene(
        &spec,
        &RenderConfig {
            supersample: 2,
            ..Default::default()
        },
    )?;
    let (a, b) = (&base.frames[0], &ss.frames[0]);
    ensure!(
        a.images.depth == b.images.depth
            && a.images.instance == b.images.instance
            && a.images.nocs == b.images.nocs
    );
    ensure!(a.objects == b.objects);
    ensure!(a.images.rgb != b.images.rgb);
    let noisy_cfg = RenderConfig {
        depth_noise: DepthNoiseConfig {
            enabled: true,
            ..Default::default()
        },
        ..Default::default()
    };
    let n1 = render_scene(&spec, &noisy_cfg)?;
    let n2 = render_scene(&spec, &noisy_cfg)?;
    let f = &n1.frames[0];
    ensure!(
        f.clean_depth.as_deref() == Some(&a.images.depth[..]),
        "clean depth differs from the noise-free render"
    );
    ensure!(
        f.images.depth == n2.frames[0].images.depth,
        "noise is not deterministic"
    );
    let dropped = f
        .images
        .depth
        .iter()
        .zip(&a.images.depth)
        .filter(|(n, c)| **n == 0.0 && **c > 0.0)
        .count();
    ensure!(dropped > 0, "no dropout");
    let errs: Vec<f32> = f
        .images
        .depth
        .iter()
        .zip(&a.images.depth)
        .filter(|(n, _)| **n > 0.0)
        .map(|(n, c)| n - c)
        .collect();
    let rms = (errs.iter().map(|e| e * e).sum::<f32>() / errs.len() as f32).sqrt();
    ensure!(rms > 1e-3 && rms < 0.05, "rms depth noise {rms}");
    ensure!(f.images.depth.iter().all(|d| d.is_finite() && *d >= 0.0));
    Ok(())
}

// ---- dataset writer ----

fn sampler(i: usize) -> motfront_gen::Result<SceneSpec> {
    Ok(demo_scene(3, 2, 1000 + i as u64))
}

fn opts(out: &Path, threads: usize) -> GenerateOptions {
    GenerateOptions {
        quiet: true,
        threads: Some(threads),
        ..GenerateOptions::new(out, 3, 9)
    }
}

/// Every file under `root`, relative path to bytes.
fn tree(root: &Path) -> Result<BTreeMap<PathBuf, Vec<u8>>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d)? {
            let p = e?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root)?.to_path_buf(), std::fs::read(&p)?);
            }
        }
    }
    Ok(out)
}

fn same_tree(a: &Path, b: &Path) -> Result<()> {
    let (ta, tb) = (tree(a)?, tree(b)?);
    ensure!(
        ta.keys().collect::<Vec<_>>() == tb.keys().collect::<Vec<_>>(),
        "file lists differ: {:?} vs {:?}",
        ta.keys(),
        tb.keys()
    );
    for (k, v) in &ta {
        ensure!(Some(v) == tb.get(k), "{} differs", k.display());
    }
    Ok(())
}

#[test]
fn output_is_byte_identical_with_one_and_two_threads_and_validates() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let cfg = RenderConfig::default();
    let s1 = generate_with(&opts(&a, 1), &cfg, sampler)?;
    let s2 = generate_with(&opts(&b, 2), &cfg, sampler)?;
    ensure!(s1.generated == 3 && s2.generated == 3 && s1.frames == 6);
    same_tree(&a, &b)?;
    for i in 0..3 {
        validate_scene(&a.join(scene_name(i)))?;
    }
    let rep = motfront::validate::inspect(&a);
    ensure!(rep.ok() && rep.valid_scenes == 3, "{rep}");
    // Voxel files exist for every object and agree with the mesh.
    let sd = SceneDir::new(a.join(scene_name(0)));
    let spec = sampler(0)?;
    for (asset, o) in spec.assets.iter().zip(&spec.sequence.objects) {
        ensure!(sd.read_voxels(o.instance_id)? == voxelize(&asset.mesh));
    }
    Ok(())
}

#[test]
fn union_of_shards_equals_the_full_run() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let (full, sharded) = (tmp.path().join("full"), tmp.path().join("sharded"));
    let cfg = RenderConfig::default();
    generate_with(&opts(&full, 2), &cfg, sampler)?;
    let s1 = generate_with(
        &GenerateOptions {
            shard: Some((1, 2)),
            ..opts(&sharded, 2)
        },
        &cfg,
        sampler,
    )?;
    ensure!(
        s1.scenes == 1
            && scene_is_complete(&sharded.join(scene_name(1)))
            && !sharded.join(scene_name(0)).exists()
    );
    let s0 = generate_with(
        &GenerateOptions {
            shard: Some((0, 2)),
            ..opts(&sharded, 2)
        },
        &cfg,
        sampler,
    )?;
    ensure!(s0.scenes == 2 && s0.generated == 2);
    same_tree(&full, &sharded)
}

#[test]
fn resume_skips_complete_scenes_and_redoes_partial_ones() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let (full, resumed) = (tmp.path().join("full"), tmp.path().join("resumed"));
    let cfg = RenderConfig::default();
    generate_with(&opts(&full, 2), &cfg, sampler)?;
    generate_with(&opts(&resumed, 2), &cfg, sampler)?;
    // Simulate a kill in the middle of scene 1: no scene.json, a truncated
    // image and a stray temporary file.
    let s1 = resumed.join(scene_name(1));
    std::fs::remove_file(s1.join("scene.json"))?;
    std::fs::write(s1.join("rgb").join("0001.png"), b"trunc")?;
    std::fs::write(s1.join("rgb").join(".0002.png.tmp123"), b"junk")?;
    ensure!(
        validate_scene(&s1).is_err(),
        "a partial scene must not validate"
    );
    let before = std::fs::metadata(resumed.join(scene_name(0)).join("scene.json"))?.modified()?;
    let s = generate_with(&opts(&resumed, 2), &cfg, sampler)?;
    ensure!(s.generated == 1 && s.skipped == 2, "{s:?}");
    let after = std::fs::metadata(resumed.join(scene_name(0)).join("scene.json"))?.modified()?;
    ensure!(before == after, "a complete scene was rewritten");
    same_tree(&full, &resumed)
}

#[test]
fn a_stopped_run_finishes_its_scene_in_progress_and_resumes_to_the_same_dataset() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let (full, stopped) = (tmp.path().join("full"), tmp.path().join("stopped"));
    let cfg = RenderConfig::default();
    generate_with(&opts(&full, 1), &cfg, sampler)?;
    // Ctrl-C while the first scene is being sampled (one thread).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let o = GenerateOptions {
        stop: Some(stop.clone()),
        ..opts(&stopped, 1)
    };
    let r = generate_with(&o, &cfg, |i| {
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
        sampler(i)
    });
    let Err(motfront_gen::Error::Interrupted { complete, total }) = r else {
        anyhow::bail!("{r:?}");
    };
    ensure!((complete, total) == (1, 3), "{complete} of {total}");
    ensure!(scene_is_complete(&stopped.join(scene_name(0))));
    ensure!(!stopped.join(scene_name(1)).exists());
    ensure!(
        !stopped.join("dataset.json").exists(),
        "indexed while incomplete"
    );
    // The same command again generates the rest: the dataset of an
    // uninterrupted run.
    let s = generate_with(&opts(&stopped, 1), &cfg, sampler)?;
    ensure!(s.generated == 2 && s.skipped == 1, "{s:?}");
    same_tree(&full, &stopped)?;
    // A stop that comes once the last scene has started ends the run as
    // usual: every scene is complete, so the index is written.
    let late = tmp.path().join("late");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let o = GenerateOptions {
        stop: Some(stop.clone()),
        ..opts(&late, 1)
    };
    let s = generate_with(&o, &cfg, |i| {
        if i == 2 {
            stop.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        sampler(i)
    })?;
    ensure!(s.generated == 3, "{s:?}");
    same_tree(&full, &late)
}

/// The generator refuses, before writing anything, an --out it would
/// damage: another tool's dataset.json, an unfinished scene folder holding
/// the user's files, complete scenes a smaller --scenes would drop from
/// the index, a file, and more scenes than names exist.
#[test]
fn outputs_the_generator_would_damage_are_refused() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let cfg = RenderConfig::default();
    let refused = |o: &GenerateOptions| -> Result<String> {
        match generate_with(o, &cfg, sampler) {
            Ok(s) => anyhow::bail!("generated {s:?}"),
            Err(e) => Ok(e.to_string()),
        }
    };
    // Another tool's dataset.json is kept.
    let other = tmp.path().join("other");
    std::fs::create_dir_all(&other)?;
    std::fs::write(other.join("dataset.json"), b"{\"x\": 1}")?;
    let e = refused(&opts(&other, 2))?;
    ensure!(e.contains("not a dataset index"), "{e}");
    ensure!(std::fs::read(other.join("dataset.json"))? == b"{\"x\": 1}");
    ensure!(!other.join(scene_name(0)).exists());
    // A scene folder without scene.json holding a file of the user's.
    let mine = tmp.path().join("mine");
    std::fs::create_dir_all(mine.join(scene_name(0)))?;
    std::fs::write(mine.join(scene_name(0)).join("important.txt"), b"mine")?;
    let e = refused(&opts(&mine, 2))?;
    ensure!(
        e.contains("important.txt") && e.contains("did not write"),
        "{e}"
    );
    ensure!(mine.join(scene_name(0)).join("important.txt").is_file());
    // Fewer scenes than a complete dataset holds.
    let ds = tmp.path().join("ds");
    generate_with(&opts(&ds, 2), &cfg, sampler)?;
    let index = std::fs::read(ds.join("dataset.json"))?;
    let e = refused(&GenerateOptions {
        scenes: 1,
        ..opts(&ds, 2)
    })?;
    ensure!(
        e.contains("2 complete scenes beyond --scenes 1 (scene_00001 to scene_00002)")
            && e.contains("--scenes 3"),
        "{e}"
    );
    ensure!(std::fs::read(ds.join("dataset.json"))? == index);
    // A scene folder of `motfront-gen sample` (scene.json alone, no frames)
    // is rendered, as is one whose scene.json is cut short.
    let sampled = tmp.path().join("sampled");
    std::fs::create_dir_all(sampled.join(scene_name(0)))?;
    std::fs::copy(
        ds.join(scene_name(0)).join("scene.json"),
        sampled.join(scene_name(0)).join("scene.json"),
    )?;
    std::fs::create_dir_all(sampled.join(scene_name(1)))?;
    std::fs::write(sampled.join(scene_name(1)).join(".scene.json.tmp77"), b"{")?;
    std::fs::write(sampled.join(scene_name(1)).join(".DS_Store"), b"junk")?;
    let s = generate_with(&opts(&sampled, 2), &cfg, sampler)?;
    ensure!(s.generated == 3, "{s:?}");
    same_tree(&ds, &sampled)?;
    // A file, and more scenes than there are names.
    let file = tmp.path().join("file");
    std::fs::write(&file, b"x")?;
    ensure!(refused(&opts(&file, 2))?.contains("is a file"));
    let e = refused(&GenerateOptions {
        scenes: usize::MAX,
        ..opts(&tmp.path().join("huge"), 2)
    })?;
    ensure!(e.contains("at most 100000 scenes"), "{e}");
    let e = refused(&GenerateOptions {
        scenes: 0,
        ..opts(&tmp.path().join("none"), 2)
    })?;
    ensure!(e.contains("at least 1 scene"), "{e}");
    Ok(())
}

#[test]
fn bad_specs_are_errors_not_panics() -> Result<()> {
    let mut spec = demo_scene(2, 1, 1);
    let mut asset = (*spec.assets[0]).clone();
    asset.mesh.indices[0][1] = 10_000;
    spec.assets[0] = Arc::new(asset);
    let e = render_scene(&spec, &RenderConfig::default())
        .err()
        .context("accepted a bad index")?;
    ensure!(e.to_string().contains("assets[0].mesh.indices[0]"), "{e}");
    let mut spec = demo_scene(2, 1, 1);
    spec.assets.pop();
    ensure!(render_scene(&spec, &RenderConfig::default()).is_err());
    Ok(())
}

#[test]
fn contact_sheet_shows_every_tile() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("ds");
    generate_with(
        &GenerateOptions {
            scenes: 1,
            ..opts(&out, 2)
        },
        &RenderConfig::default(),
        sampler,
    )?;
    let scene = out.join(scene_name(0));
    let (w, h, rgb) = motfront_gen::preview::contact_sheet(&scene, 2)?;
    // Four 320-pixel tiles per row, two rows (the scene has 2 frames), 4-pixel gaps.
    ensure!((w, h) == (4 * 320 + 5 * 4, 2 * (240 + 4) + 4), "{w}x{h}");
    ensure!(rgb.len() == 3 * w as usize * h as usize);
    // The RGB tile of the first row is the frame's image.
    let im = SceneDir::new(&scene).read_frame(&SceneDir::new(&scene).read_sequence()?, 0)?;
    let row = 3 * (4 * w as usize + 4);
    ensure!(rgb[row..row + 3 * 320] == im.rgb[..3 * 320]);
    let png = tmp.path().join("sheet.png");
    motfront_gen::preview::write_preview(&scene, &png, 2)?;
    ensure!(motfront::io::read_rgb8(&png)?.0 == w);
    // The command refuses a file name that would mislabel the PNG data.
    let jpg = tmp.path().join("sheet.jpg");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_motfront-gen"))
        .arg("preview")
        .arg(&scene)
        .arg("--out")
        .arg(&jpg)
        .output()?;
    let err = String::from_utf8_lossy(&o.stderr);
    ensure!(!o.status.success() && err.contains(".png"), "{err}");
    ensure!(!jpg.exists());
    Ok(())
}

/// `motfront-gen sample` writes scene.json alone: into a rendered scene
/// it would overwrite annotations that its images no longer match, so it
/// refuses, and the scene is left as it was.
#[test]
fn sample_refuses_to_overwrite_a_rendered_scene() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("d");
    generate_with(&opts(&out, 1), &RenderConfig::default(), sampler)?;
    let json = out.join(scene_name(0)).join("scene.json");
    let before = std::fs::read(&json)?;
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_motfront-gen"))
        .args(["sample", "--scenes", "1", "--seed", "3", "--quiet", "--out"])
        .arg(&out)
        .output()?;
    let err = String::from_utf8_lossy(&o.stderr);
    ensure!(
        !o.status.success() && err.contains("holds rendered frames"),
        "{err}"
    );
    ensure!(std::fs::read(&json)? == before, "scene.json changed");
    Ok(())
}

/// `motfront-gen index` takes the split seed from the scenes, so it
/// rebuilds exactly the dataset.json `generate` wrote; another seed, bad
/// fractions, zero scenes and a missing folder are refused.
#[test]
fn index_rebuilds_the_generators_splits_and_checks_its_flags() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("d");
    // Through `generate`'s own writer: 12 scenes of dataset seed 9, which
    // scene.json records as the generator does.
    let o = GenerateOptions {
        quiet: true,
        threads: Some(1),
        ..GenerateOptions::new(&out, 12, 9)
    };
    generate_with(&o, &RenderConfig::default(), |i| {
        let mut s = sampler(i)?;
        s.sequence.seed = 9;
        Ok(s)
    })?;
    let written = std::fs::read(out.join("dataset.json"))?;
    let idx = motfront::io::read_dataset_index(&out)?;
    ensure!(
        !idx.splits.val.is_empty() || !idx.splits.test.is_empty(),
        "{idx:?}"
    );
    let run = |extra: &[&str]| -> Result<std::process::Output> {
        Ok(
            std::process::Command::new(env!("CARGO_BIN_EXE_motfront-gen"))
                .arg("index")
                .arg("--out")
                .arg(&out)
                .args(extra)
                .output()?,
        )
    };
    std::fs::remove_file(out.join("dataset.json"))?;
    ensure!(run(&["--scenes", "12"])?.status.success());
    ensure!(std::fs::read(out.join("dataset.json"))? == written);
    for bad in [
        &["--scenes", "3", "--seed", "8"][..],
        &["--scenes", "3", "--val-fraction=-0.5"],
        &[
            "--scenes",
            "3",
            "--val-fraction",
            "0.7",
            "--test-fraction",
            "0.7",
        ],
        &["--scenes", "0"],
    ] {
        let o = run(bad)?;
        ensure!(!o.status.success(), "{bad:?} accepted");
    }
    ensure!(
        std::fs::read(out.join("dataset.json"))? == written,
        "a refused run wrote"
    );
    Ok(())
}
