//! A tiny, valid, hand-made scene for tests and examples across the
//! workspace. It is format-valid (every rule of [`crate::validate`] holds)
//! but not physically rendered: masks are rectangles.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::geometry::{upright_pose, Camera, Intrinsics};
use crate::io::{nocs_to_u16, write_dataset_index, DatasetIndex, FrameImages, SceneDir, Splits};
use crate::scene::{
    mat4_to_rows, Frame, ObjectInfo, ObjectState, Sequence, VoxelGrid, FORMAT_VERSION,
};
use crate::{Class, Pose, Result};

/// Builds the sequence and images of a small scene: `frames` frames of
/// 64×48 pixels, two objects (a chair moving along +x, a static table), a
/// camera at (0, −3, 1.2) looking at the origin. Each object's mask is a
/// rectangle and the annotations agree with it exactly.
pub fn tiny_scene(name: &str, frames: usize) -> (Sequence, Vec<FrameImages>) {
    let k = Intrinsics::from_hfov(64, 48, 1.0);
    let objs = [
        (1u32, Class::Chair, true, [0.8, 1.0, 0.7]),
        (2, Class::Table, false, [1.0, 0.6, 0.9]),
    ];
    let infos: Vec<ObjectInfo> = objs
        .iter()
        .map(|&(id, class, moving, ext)| ObjectInfo {
            instance_id: id,
            class,
            moving,
            mesh: format!("fixture:{class}"),
            nocs_extent: ext,
        })
        .collect();
    let mut out_frames = Vec::new();
    let mut images = Vec::new();
    for f in 0..frames {
        let eye = Point3::new(0.0, -3.0, 1.2);
        let cam = Camera::look_at(k, eye, Point3::new(0.0, 0.0, 0.4)).unwrap_or(Camera {
            intrinsics: k,
            cam_to_world: nalgebra::Isometry3::identity(),
        });
        let mut im = FrameImages::blank(k.width, k.height);
        im.depth.iter_mut().for_each(|d| *d = 4.0);
        for (i, px) in im.rgb.chunks_mut(3).enumerate() {
            px.copy_from_slice(&[(i % 251) as u8, 90, 120]);
        }
        let mut states = Vec::new();
        for (oi, &(id, class, moving, ext)) in objs.iter().enumerate() {
            let x = if moving { -0.6 + 0.1 * f as f64 } else { 0.8 };
            let pose: Pose = upright_pose(Vector3::new(x, 0.5 * oi as f64, 0.4), 0.3, 0.9);
            let mut st = ObjectState::from_pose(id, class, &pose, ext);
            // A rectangular "mask" around the projected centre.
            if let Some((u, v, d)) = cam.world_to_pixel(&Point3::from(pose.translation)) {
                let (cu, cv) = (u.round() as i64, v.round() as i64);
                let (x0, y0) = ((cu - 4).max(0) as u32, (cv - 3).max(0) as u32);
                let (x1, y1) = (
                    ((cu + 4).max(0) as u32).min(k.width),
                    ((cv + 3).max(0) as u32).min(k.height),
                );
                let mut n = 0;
                for y in y0..y1 {
                    for xx in x0..x1 {
                        let p = (y * k.width + xx) as usize;
                        im.instance[p] = id as u16;
                        im.depth[p] = d as f32;
                        let nocs = [0.1 * oi as f64, -0.2, 0.3];
                        for (dst, v) in im.nocs[3 * p..3 * p + 3].iter_mut().zip(nocs) {
                            *dst = nocs_to_u16(v);
                        }
                        n += 1;
                    }
                }
                if n > 0 {
                    st.bbox_2d = Some([x0, y0, x1, y1]);
                    st.visible_pixels = n;
                    st.visible_fraction = 1.0;
                    st.visible = true;
                }
            }
            states.push(st);
        }
        // Later objects overwrite earlier ones where rectangles overlap; recount.
        for st in states.iter_mut() {
            let id = st.instance_id as u16;
            let (mut n, mut bb) = (0u64, [u32::MAX, u32::MAX, 0, 0]);
            for (p, &v) in im.instance.iter().enumerate() {
                if v == id {
                    let (x, y) = ((p as u32) % k.width, (p as u32) / k.width);
                    n += 1;
                    bb = [
                        bb[0].min(x),
                        bb[1].min(y),
                        bb[2].max(x + 1),
                        bb[3].max(y + 1),
                    ];
                }
            }
            st.visible_pixels = n;
            st.visible = n > 0;
            st.bbox_2d = (n > 0).then_some(bb);
            if n == 0 {
                st.visible_fraction = 0.0;
            }
        }
        out_frames.push(Frame {
            index: f,
            camera_to_world: mat4_to_rows(&Pose::from_isometry(&cam.cam_to_world).to_matrix()),
            objects: states,
        });
        images.push(im);
    }
    let seq = Sequence {
        format_version: FORMAT_VERSION,
        name: name.to_string(),
        seed: 7,
        intrinsics: k,
        num_frames: frames,
        objects: infos,
        frames: out_frames,
        generator: serde_json::json!({"fixture": true}),
        description: serde_json::Value::Null,
    };
    (seq, images)
}

/// A voxel grid that fills the box of the given NOCS extent.
pub fn box_voxels(nocs_extent: [f64; 3]) -> VoxelGrid {
    let mut g = VoxelGrid::default();
    for i in 0..crate::VOXEL_RES {
        for j in 0..crate::VOXEL_RES {
            for k in 0..crate::VOXEL_RES {
                let c = [
                    VoxelGrid::center(i),
                    VoxelGrid::center(j),
                    VoxelGrid::center(k),
                ];
                if (0..3).all(|a| c[a].abs() <= 0.5 * nocs_extent[a]) {
                    g.data[VoxelGrid::index(i, j, k)] = 1;
                }
            }
        }
    }
    g
}

/// Writes [`tiny_scene`] into `dir/<name>` (images, voxels, then scene.json).
pub fn write_tiny_scene(dir: &Path, name: &str, frames: usize) -> Result<Sequence> {
    let (seq, images) = tiny_scene(name, frames);
    let sd = SceneDir::new(dir.join(name));
    for (i, im) in images.iter().enumerate() {
        sd.write_frame(i, im)?;
    }
    for o in &seq.objects {
        sd.write_voxels(o.instance_id, &box_voxels(o.nocs_extent))?;
    }
    sd.write_sequence(&seq)?;
    Ok(seq)
}

/// Writes a dataset root with `n` tiny scenes and a `dataset.json` (all
/// but the last scene train, the last one test).
pub fn write_tiny_dataset(root: &Path, n: usize, frames: usize) -> Result<Vec<Sequence>> {
    let mut seqs = Vec::new();
    let mut names = Vec::new();
    for i in 0..n {
        let name = format!("scene_{i:05}");
        seqs.push(write_tiny_scene(root, &name, frames)?);
        names.push(name);
    }
    let split = n.saturating_sub(1);
    let idx = DatasetIndex {
        format_version: FORMAT_VERSION,
        scenes: names.clone(),
        splits: Splits {
            train: names[..split].to_vec(),
            val: Vec::new(),
            test: names[split..].to_vec(),
        },
    };
    write_dataset_index(root, &idx)?;
    Ok(seqs)
}
