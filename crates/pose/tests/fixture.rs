//! A synthetic rendered scene: ray-cast boxes with annotated object states,
//! written and read back in the dataset format, then ground-truth masks and
//! NOCS recover the annotated poses within 1° and 1 cm.

use motfront::geometry::upright_pose;
use motfront::io::{nocs_to_u16, FrameImages, SceneDir};
use motfront::{
    mat4_to_rows, Camera, Class, Frame, Intrinsics, ObjectInfo, ObjectState, Pose, Sequence,
    FORMAT_VERSION,
};
use nalgebra::{Point3, Vector3};
use pose::{estimate, instance_mask, NocsSource, PoseConfig, PoseInput, Symmetry};

struct Obj {
    id: u32,
    class: Class,
    pose: Pose,
    extent: [f64; 3],
}

/// Ray–box intersection in the box's NOCS frame (slab method): the entry
/// parameter and NOCS point, or `None`.
fn hit(obj: &Obj, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<(f64, Point3<f64>)> {
    let o = obj.pose.inverse_transform_point(origin);
    let d = obj.pose.rotation.inverse() * dir / obj.pose.scale;
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        let h = obj.extent[a] / 2.0;
        if d[a].abs() < 1e-15 {
            if o[a].abs() > h {
                return None;
            }
            continue;
        }
        let (mut lo, mut hi) = ((-h - o[a]) / d[a], (h - o[a]) / d[a]);
        if lo > hi {
            std::mem::swap(&mut lo, &mut hi);
        }
        t0 = t0.max(lo);
        t1 = t1.min(hi);
    }
    (t0 <= t1 && t0 > 0.0).then(|| (t0, o + d * t0))
}

/// Renders depth, instance ids and NOCS by ray casting (nearest hit wins).
fn render(cam: &Camera, objs: &[Obj]) -> FrameImages {
    let k = cam.intrinsics;
    let mut im = FrameImages::blank(k.width, k.height);
    let origin = Point3::from(cam.cam_to_world.translation.vector);
    for v in 0..k.height {
        for u in 0..k.width {
            // The camera point at z-distance 1: a ray parameter t is a depth.
            let dir =
                cam.cam_to_world.rotation * k.unproject(f64::from(u), f64::from(v), 1.0).coords;
            let i = (v * k.width + u) as usize;
            let mut best = f64::INFINITY;
            for o in objs {
                if let Some((t, n)) = hit(o, &origin, &dir) {
                    if t < best {
                        best = t;
                        im.depth[i] = t as f32;
                        im.instance[i] = o.id as u16;
                        for c in 0..3 {
                            im.nocs[3 * i + c] = nocs_to_u16(n[c]);
                        }
                    }
                }
            }
            im.rgb[3 * i] = im.instance[i] as u8 * 100;
        }
    }
    im
}

fn scene() -> anyhow::Result<(Camera, Vec<Obj>)> {
    let k = Intrinsics::default();
    let cam = Camera::look_at(k, Point3::new(2.2, -2.4, 1.6), Point3::new(0.1, 0.2, 0.4))
        .ok_or_else(|| anyhow::anyhow!("degenerate camera"))?;
    let objs = vec![
        Obj {
            id: 1,
            class: Class::Chair,
            pose: upright_pose(Vector3::new(-0.3, 0.1, 0.45), 0.6, 0.9),
            extent: [0.6, 1.0, 0.65],
        },
        Obj {
            id: 2,
            class: Class::Table,
            pose: upright_pose(Vector3::new(0.7, 0.6, 0.3), -0.4, 1.2),
            extent: [1.0, 0.5, 0.7],
        },
    ];
    Ok((cam, objs))
}

#[test]
fn ground_truth_masks_and_nocs_recover_annotated_poses() -> anyhow::Result<()> {
    let (cam, objs) = scene()?;
    let states: Vec<ObjectState> = objs
        .iter()
        .map(|o| ObjectState::from_pose(o.id, o.class, &o.pose, o.extent))
        .collect();
    let seq = Sequence {
        format_version: FORMAT_VERSION,
        name: "pose_fixture".into(),
        seed: 0,
        intrinsics: cam.intrinsics,
        num_frames: 1,
        objects: objs
            .iter()
            .map(|o| ObjectInfo {
                instance_id: o.id,
                class: o.class,
                moving: false,
                mesh: "fixture:box".into(),
                nocs_extent: o.extent,
            })
            .collect(),
        frames: vec![Frame {
            index: 0,
            camera_to_world: mat4_to_rows(&cam.cam_to_world.to_homogeneous()),
            objects: states,
        }],
        generator: serde_json::Value::Null,
        description: serde_json::Value::Null,
    };
    // Through the dataset format: f32 EXR depth, 16-bit NOCS PNG.
    let dir = tempfile::tempdir()?;
    let scene_dir = SceneDir::new(dir.path());
    scene_dir.write_frame(0, &render(&cam, &objs))?;
    let images = scene_dir.read_frame(&seq, 0)?;
    let camera = seq.camera(0)?;
    let cfg = PoseConfig::default();
    for state in &seq.frames[0].objects {
        let mask = instance_mask(
            &images.instance,
            images.width,
            images.height,
            state.instance_id as u16,
        )
        .ok_or_else(|| anyhow::anyhow!("object {} not visible", state.instance_id))?;
        assert!(
            mask.data.iter().filter(|&&b| b).count() > 2000,
            "object {} too small",
            state.instance_id
        );
        let input = PoseInput {
            depth: &images.depth,
            mask: &mask,
            nocs: NocsSource::FrameU16(&images.nocs),
            camera,
            class: state.class,
        };
        let est = estimate(&input, &cfg)?;
        let truth = state.pose();
        // The upright fit (these boxes stand upright) recovers them too, with
        // NOCS +Y exactly along the world's +Z.
        let up = estimate(
            &input,
            &PoseConfig {
                upright: true,
                ..PoseConfig::default()
            },
        )?;
        let deg = up.world.rotation.angle_to(&truth.rotation).to_degrees();
        let m = (up.world.translation - truth.translation).norm();
        assert!(
            deg < 1.0 && m < 0.01,
            "upright, object {}: {deg}° {m} m",
            state.instance_id
        );
        assert!((up.world.rotation * Vector3::y() - Vector3::z()).norm() < 1e-9);
        let truth_m = Pose::from_matrix(&state.nocs_to_world_matrix())?;
        for t in [truth, truth_m] {
            let deg = est.world.rotation.angle_to(&t.rotation).to_degrees();
            let m = (est.world.translation - t.translation).norm();
            assert!(
                deg < 1.0 && m < 0.01,
                "object {}: {deg}° {m} m",
                state.instance_id
            );
            assert!(
                (est.world.scale - t.scale).abs() < 0.01,
                "scale {} vs {}",
                est.world.scale,
                t.scale
            );
        }
        assert!(est.inlier_ratio > 0.9, "{}", est.inlier_ratio);
        // The camera pose maps to the world pose through camera-to-world.
        let back = est.camera.transformed_by(&camera.cam_to_world);
        assert!((back.translation - est.world.translation).norm() < 1e-9);
        // Euler and quaternion accessors agree with the annotation.
        let q = est.quaternion_wxyz();
        let qt = state.rotation;
        let dot: f64 = (0..4).map(|i| q[i] * qt[i]).sum();
        assert!(dot.abs() > (0.5f64.to_radians()).cos());
        let de = est.euler_xyz() - truth.euler_xyz();
        assert!(de.iter().all(|d| d.abs() < 1f64.to_radians()), "{de:?}");
        // Tables are symmetric about NOCS Y: two equivalent poses.
        let eq = est.equivalent_world_poses();
        match state.class {
            Class::Table => {
                assert_eq!(est.symmetry, Symmetry::AboutY { order: 2 });
                assert_eq!(eq.len(), 2);
                let flipped = eq[1].rotation.angle_to(&truth.rotation).to_degrees();
                assert!((flipped - 180.0).abs() < 1.0, "{flipped}");
            }
            _ => assert_eq!(eq.len(), 1),
        }
    }
    Ok(())
}

#[test]
fn predicted_patches_work_like_frame_nocs() -> anyhow::Result<()> {
    let (cam, objs) = scene()?;
    let im = render(&cam, &objs);
    let mask = instance_mask(&im.instance, im.width, im.height, 1).expect("visible");
    // A detector's NOCS patch over the mask box, f32.
    let mut patch = Vec::with_capacity(mask.data.len());
    for row in 0..mask.height {
        for col in 0..mask.width {
            let i = ((mask.y0 + row) * im.width + mask.x0 + col) as usize;
            patch.push([0, 1, 2].map(|c| motfront::io::u16_to_nocs(im.nocs[3 * i + c]) as f32));
        }
    }
    let base = PoseInput {
        depth: &im.depth,
        mask: &mask,
        nocs: NocsSource::FrameU16(&im.nocs),
        camera: cam,
        class: Class::Chair,
    };
    let a = estimate(&base, &PoseConfig::default())?;
    // The same through a detector's `Detection`.
    let mut det = motfront::Detection {
        frame: 0,
        class: Class::Chair,
        score: 0.9,
        bbox_2d: [0.0; 4],
        mask: None,
        nocs: Some(patch.clone()),
        voxels: None,
        pose: None,
        gt_instance: None,
    };
    assert!(matches!(
        PoseInput::from_detection(&det, &im.depth, cam),
        Err(pose::Error::BadInput {
            field: "detection.mask",
            ..
        })
    ));
    det.mask = Some(mask.clone());
    let c = estimate(
        &PoseInput::from_detection(&det, &im.depth, cam)?,
        &PoseConfig::default(),
    )?;
    let b = estimate(
        &PoseInput {
            nocs: NocsSource::Patch(&patch),
            ..base
        },
        &PoseConfig::default(),
    )?;
    assert_eq!(a.correspondences.pixels, b.correspondences.pixels);
    assert_eq!(b, c);
    assert!(a.world.rotation.angle_to(&b.world.rotation) < 1e-5);
    assert!((a.world.translation - b.world.translation).norm() < 1e-5);
    assert!(
        a.world
            .rotation
            .angle_to(&objs[0].pose.rotation)
            .to_degrees()
            < 1.0
    );
    Ok(())
}
