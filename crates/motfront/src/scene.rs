//! The shared data model: sequences, frames, object states, detections and
//! tracks. JSON field names here are the on-disk format of `scene.json`.

use nalgebra::{Isometry3, Matrix4, Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::{box_corners, Camera, Intrinsics, Pose};
use crate::{Class, Error, Result};

/// Current version of the on-disk format.
pub const FORMAT_VERSION: u32 = 1;

/// Row-major 4×4 matrix as stored in JSON.
pub type Mat4 = [[f64; 4]; 4];

/// Converts a nalgebra matrix to row-major nested arrays.
pub fn mat4_to_rows(m: &Matrix4<f64>) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    out
}

/// Converts row-major nested arrays to a nalgebra matrix.
pub fn rows_to_mat4(rows: &Mat4) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| rows[r][c])
}

/// The per-frame state of one object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// Instance id, unique in the sequence and persistent across frames; ≥ 1.
    pub instance_id: u32,
    /// Object class.
    pub class: Class,
    /// World position of the NOCS origin (the box centre), metres.
    pub location: [f64; 3],
    /// NOCS-to-world rotation as a unit quaternion `[w, x, y, z]`.
    pub rotation: [f64; 4],
    /// NOCS-to-world scale: the length of the longest box side, metres.
    pub scale: f64,
    /// NOCS-to-world similarity as a row-major 4×4 matrix; equals the
    /// composition of `location`, `rotation` and `scale`.
    pub nocs_to_world: Mat4,
    /// Box size along the object's NOCS x, y, z axes, metres.
    pub extent: [f64; 3],
    /// The 8 world-space corners of the oriented 3D box (see
    /// [`box_corners`] for the corner order).
    pub bbox_3d: [[f64; 3]; 8],
    /// 2D box of the visible mask, `[x_min, y_min, x_max, y_max]` in
    /// pixels, max exclusive; `None` when not visible.
    pub bbox_2d: Option<[u32; 4]>,
    /// Number of visible pixels in the instance mask.
    pub visible_pixels: u64,
    /// Visible pixels over the pixels of an unoccluded render of the object
    /// alone (0 when it is entirely out of view).
    pub visible_fraction: f64,
    /// Whether any pixel of the object is visible.
    pub visible: bool,
}

impl ObjectState {
    /// A state from a NOCS-to-world pose and the object's NOCS-space box
    /// size (each side ≤ 1, the longest exactly 1). Visibility fields start
    /// empty; the renderer fills them.
    pub fn from_pose(instance_id: u32, class: Class, pose: &Pose, nocs_extent: [f64; 3]) -> Self {
        let half = Vector3::from(nocs_extent) * 0.5;
        Self {
            instance_id,
            class,
            location: pose.translation.into(),
            rotation: pose.quaternion_wxyz(),
            scale: pose.scale,
            nocs_to_world: mat4_to_rows(&pose.to_matrix()),
            extent: (Vector3::from(nocs_extent) * pose.scale).into(),
            bbox_3d: box_corners(pose, &half),
            bbox_2d: None,
            visible_pixels: 0,
            visible_fraction: 0.0,
            visible: false,
        }
    }

    /// The NOCS-to-world pose from `location`, `rotation` and `scale`.
    pub fn pose(&self) -> Pose {
        let [w, x, y, z] = self.rotation;
        Pose::new(
            Vector3::from(self.location),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
            self.scale,
        )
    }

    /// The NOCS-to-world matrix as stored.
    pub fn nocs_to_world_matrix(&self) -> Matrix4<f64> {
        rows_to_mat4(&self.nocs_to_world)
    }

    /// Maps a NOCS point to the world through the stored matrix.
    pub fn nocs_to_world_point(&self, p: &Point3<f64>) -> Point3<f64> {
        let h = self.nocs_to_world_matrix() * p.to_homogeneous();
        Point3::new(h.x, h.y, h.z)
    }
}

/// Static facts about one object of a sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    /// Instance id (≥ 1).
    pub instance_id: u32,
    /// Class.
    pub class: Class,
    /// Whether the object moves during the sequence.
    pub moving: bool,
    /// Where the mesh came from: `procedural:<class>:<seed>` or an asset path.
    pub mesh: String,
    /// NOCS-space box size (longest side 1).
    pub nocs_extent: [f64; 3],
}

/// One frame: the camera pose and the state of every object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Frame index, 0-based, equal to its position in `frames`.
    pub index: usize,
    /// Camera-to-world rigid transform, row-major 4×4, OpenGL camera axes.
    pub camera_to_world: Mat4,
    /// The state of every object of the sequence, in `objects` order.
    pub objects: Vec<ObjectState>,
}

impl Frame {
    /// The camera-to-world transform. Fails if the matrix is not rigid.
    pub fn cam_to_world(&self) -> Result<Isometry3<f64>> {
        let p = Pose::from_matrix(&rows_to_mat4(&self.camera_to_world))?;
        if (p.scale - 1.0).abs() > 1e-6 {
            return Err(Error::NotSimilarity(format!(
                "camera pose has scale {}",
                p.scale
            )));
        }
        Ok(Isometry3::from_parts(p.translation.into(), p.rotation))
    }

    /// The state of the object with `instance_id`, if annotated.
    pub fn object(&self, instance_id: u32) -> Option<&ObjectState> {
        self.objects.iter().find(|o| o.instance_id == instance_id)
    }
}

/// A sequence (one scene folder's `scene.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sequence {
    /// Format version, [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Scene name, equal to its folder name.
    pub name: String,
    /// The seed the scene was generated from (0 for an imported capture,
    /// and when absent).
    #[serde(default)]
    pub seed: u64,
    /// Camera intrinsics, shared by all frames.
    pub intrinsics: Intrinsics,
    /// Number of frames; equals `frames.len()` and the image counts.
    pub num_frames: usize,
    /// Every annotated object.
    pub objects: Vec<ObjectInfo>,
    /// Per-frame camera and object states.
    pub frames: Vec<Frame>,
    /// The generator configuration that produced the scene (free-form).
    #[serde(default)]
    pub generator: serde_json::Value,
    /// Generator-owned scene description (room, obstacles, materials).
    #[serde(default)]
    pub description: serde_json::Value,
}

impl Sequence {
    /// The camera of frame `index`.
    pub fn camera(&self, index: usize) -> Result<Camera> {
        let f = self.frames.get(index).ok_or_else(|| Error::Invalid {
            path: self.name.clone().into(),
            field: format!("frames[{index}]"),
            message: format!("no such frame (sequence has {})", self.frames.len()),
        })?;
        Ok(Camera {
            intrinsics: self.intrinsics,
            cam_to_world: f.cam_to_world()?,
        })
    }

    /// The static info of object `instance_id`.
    pub fn object_info(&self, instance_id: u32) -> Option<&ObjectInfo> {
        self.objects.iter().find(|o| o.instance_id == instance_id)
    }
}

/// A binary mask over a 2D box of an image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mask {
    /// Left pixel column of the box.
    pub x0: u32,
    /// Top pixel row of the box.
    pub y0: u32,
    /// Box width.
    pub width: u32,
    /// Box height.
    pub height: u32,
    /// Row-major `width × height` membership.
    pub data: Vec<bool>,
}

/// What a detector emits for one object in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// Frame index.
    pub frame: usize,
    /// Predicted class.
    pub class: Class,
    /// Confidence in [0, 1].
    pub score: f32,
    /// 2D box `[x_min, y_min, x_max, y_max]` in pixels.
    pub bbox_2d: [f32; 4],
    /// Instance mask, if predicted.
    pub mask: Option<Mask>,
    /// NOCS values for the mask box, row-major, `[x, y, z]` in [−0.5, 0.5].
    pub nocs: Option<Vec<[f32; 3]>>,
    /// 32³ occupancy probabilities in NOCS space ([`VoxelGrid`] order).
    pub voxels: Option<Vec<f32>>,
    /// NOCS-to-world pose, once estimated.
    pub pose: Option<Pose>,
    /// Ground-truth instance id, only for oracle detections used in
    /// training targets; trackers must never read it.
    pub gt_instance: Option<u32>,
}

/// A tracker's output: one object in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    /// Sequence name.
    pub sequence: String,
    /// Frame index.
    pub frame: usize,
    /// Track id, the tracker's own.
    pub track_id: u64,
    /// Class.
    pub class: Class,
    /// NOCS-to-world pose.
    pub pose: Pose,
    /// Metric size of the object's box along its NOCS axes: the occupied
    /// span of the detection's voxel grid ([`voxel_extent`]) times the
    /// pose's scale (the graph tracker then gives every row of a track the
    /// median of its rows'). `None` without a grid.
    pub extent: Option<[f64; 3]>,
    /// Confidence.
    pub score: f32,
}

/// The occupied span of a 32³ grid of probabilities along each NOCS axis,
/// in NOCS units: the voxels at or above `threshold`, each 1/32 wide (the
/// tight box of the shape; the NOCS frame centres the box, so the span is
/// its size). `None` when no voxel reaches the threshold or the grid is
/// not 32³.
pub fn voxel_extent(probs: &[f32], threshold: f32) -> Option<[f64; 3]> {
    if probs.len() != VOXEL_RES.pow(3) {
        return None;
    }
    // Row by row along z: a row's occupancy as a 32-bit mask (a branch-free
    // loop the compiler vectorises), whose lowest and highest set bits
    // bound z; an occupied row bounds x and y. The tracker calls this for
    // every detection, so no index division per voxel.
    let (mut lo, mut hi) = ([VOXEL_RES; 3], [0usize; 3]);
    for (r, row) in probs.chunks_exact(VOXEL_RES).enumerate() {
        let mask = row
            .iter()
            .enumerate()
            .fold(0u32, |m, (k, &p)| m | (u32::from(p >= threshold) << k));
        if mask == 0 {
            continue;
        }
        let (k0, k1) = (
            mask.trailing_zeros() as usize,
            31 - mask.leading_zeros() as usize,
        );
        let (i, j) = (r / VOXEL_RES, r % VOXEL_RES);
        lo = [lo[0].min(i), lo[1].min(j), lo[2].min(k0)];
        hi = [hi[0].max(i), hi[1].max(j), hi[2].max(k1)];
    }
    (lo[0] < VOXEL_RES).then(|| [0, 1, 2].map(|a| (hi[a] + 1 - lo[a]) as f64 / VOXEL_RES as f64))
}

/// Voxel grid resolution.
pub const VOXEL_RES: usize = 32;

/// A 32³ occupancy grid in NOCS space.
///
/// Voxel `(i, j, k)` covers NOCS x ∈ [−0.5 + i/32, −0.5 + (i+1)/32), and
/// likewise y with `j` and z with `k`; it is stored at `(i·32 + j)·32 + k`,
/// which is numpy's C order for an array of shape `(32, 32, 32)` indexed
/// `[x, y, z]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VoxelGrid {
    /// `32³` values, 0 or 1.
    pub data: Vec<u8>,
}

impl Default for VoxelGrid {
    fn default() -> Self {
        Self {
            data: vec![0; VOXEL_RES * VOXEL_RES * VOXEL_RES],
        }
    }
}

impl VoxelGrid {
    /// Flat index of voxel `(i, j, k)`.
    pub fn index(i: usize, j: usize, k: usize) -> usize {
        (i * VOXEL_RES + j) * VOXEL_RES + k
    }

    /// The voxel containing a NOCS point, if inside [−0.5, 0.5]³.
    pub fn voxel_of(p: &Point3<f64>) -> Option<(usize, usize, usize)> {
        let f = |v: f64| {
            let x = ((v + 0.5) * VOXEL_RES as f64).floor();
            (0.0..VOXEL_RES as f64).contains(&x).then_some(x as usize)
        };
        Some((f(p.x)?, f(p.y)?, f(p.z)?))
    }

    /// NOCS coordinate of a voxel centre along one axis.
    pub fn center(i: usize) -> f64 {
        -0.5 + (i as f64 + 0.5) / VOXEL_RES as f64
    }

    /// Occupancy of voxel `(i, j, k)`.
    pub fn get(&self, i: usize, j: usize, k: usize) -> bool {
        self.data[Self::index(i, j, k)] != 0
    }

    /// Occupancy of voxel `(i, j, k)`, `false` outside the grid (a
    /// neighbour past its border).
    pub fn occupied(&self, i: isize, j: isize, k: isize) -> bool {
        let inside = |v: isize| (0..VOXEL_RES as isize).contains(&v);
        inside(i) && inside(j) && inside(k) && self.get(i as usize, j as usize, k as usize)
    }

    /// Number of occupied voxels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        /// The row-wise scan equals the span over every occupied voxel.
        #[test]
        fn voxel_extent_matches_the_span_of_all_occupied_voxels(
            seeds in proptest::collection::vec((0usize..32, 0usize..32, 0usize..32), 0..40)
        ) {
            let mut p = vec![0.0f32; VOXEL_RES.pow(3)];
            let (mut lo, mut hi) = ([VOXEL_RES; 3], [0usize; 3]);
            for &(i, j, k) in &seeds {
                p[VoxelGrid::index(i, j, k)] = 0.7;
                for (a, v) in [i, j, k].into_iter().enumerate() {
                    lo[a] = lo[a].min(v);
                    hi[a] = hi[a].max(v);
                }
            }
            let want = (!seeds.is_empty())
                .then(|| [0, 1, 2].map(|a| (hi[a] + 1 - lo[a]) as f64 / VOXEL_RES as f64));
            proptest::prop_assert_eq!(voxel_extent(&p, 0.5), want);
        }
    }

    #[test]
    fn voxel_extent_is_the_occupied_span_per_axis() {
        let mut p = vec![0.0f32; VOXEL_RES.pow(3)];
        assert_eq!(voxel_extent(&p, 0.5), None);
        assert_eq!(voxel_extent(&p[1..], 0.0), None, "not 32³");
        // Two voxels: x 3..=10, y 0..=0, z 31..=31; one below the threshold.
        p[VoxelGrid::index(3, 0, 31)] = 0.9;
        p[VoxelGrid::index(10, 0, 31)] = 0.5;
        p[VoxelGrid::index(20, 20, 0)] = 0.49;
        assert_eq!(
            voxel_extent(&p, 0.5),
            Some([8.0 / 32.0, 1.0 / 32.0, 1.0 / 32.0])
        );
        assert_eq!(voxel_extent(&p, 0.4), Some([18.0 / 32.0, 21.0 / 32.0, 1.0]));
    }
}
