//! Cameras, 7-DoF poses and the NOCS frame, with MOTFront's conventions.
//!
//! - World: right-handed, Z up, metres.
//! - Camera: OpenGL axes (x right, y up, looking down −z); poses are 4×4
//!   camera-to-world.
//! - Pixels: `u` to the right, `v` down, pixel `(i, j)` has its centre at
//!   `(u, v) = (i, j)`, so the image spans `[-0.5, width - 0.5]`.
//! - Depth: z-distance `d = -z_cam` in metres; 0 means no measurement.
//! - NOCS: Y up, the object's tight box centred at the origin and scaled so
//!   that its longest side is 1, i.e. fitted in `[-0.5, 0.5]³`.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Pinhole intrinsics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length along `u`, in pixels.
    pub fx: f64,
    /// Focal length along `v`, in pixels.
    pub fy: f64,
    /// Principal point `u`.
    pub cx: f64,
    /// Principal point `v`.
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for Intrinsics {
    /// MOTFront's 320×240 camera: fx = fy = 292.878, cx = 159.5, cy = 119.5
    /// (a horizontal field of view of 1 rad).
    fn default() -> Self {
        Self {
            fx: 292.878,
            fy: 292.878,
            cx: 159.5,
            cy: 119.5,
            width: 320,
            height: 240,
        }
    }
}

impl Intrinsics {
    /// Square-pixel intrinsics from a horizontal field of view (radians),
    /// with the principal point at the image centre.
    pub fn from_hfov(width: u32, height: u32, hfov: f64) -> Self {
        let f = 0.5 * f64::from(width) / (0.5 * hfov).tan();
        Self {
            fx: f,
            fy: f,
            cx: 0.5 * f64::from(width) - 0.5,
            cy: 0.5 * f64::from(height) - 0.5,
            width,
            height,
        }
    }

    /// Number of pixels.
    pub fn num_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Projects a camera-frame point to `(u, v, depth)`. `None` when the
    /// point is not in front of the camera (`depth <= 0`).
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64, f64)> {
        let d = -p.z;
        if d <= 0.0 || !d.is_finite() {
            return None;
        }
        Some((self.cx + self.fx * p.x / d, self.cy - self.fy * p.y / d, d))
    }

    /// Back-projects pixel coordinates and a z-distance to a camera-frame point.
    pub fn unproject(&self, u: f64, v: f64, depth: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) * depth / self.fx,
            -(v - self.cy) * depth / self.fy,
            -depth,
        )
    }

    /// Whether `(u, v)` lies inside the image.
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= -0.5
            && v >= -0.5
            && u < f64::from(self.width) - 0.5
            && v < f64::from(self.height) - 0.5
    }
}

/// A camera of one frame: intrinsics and the camera-to-world pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera-to-world rigid transform (OpenGL camera axes).
    pub cam_to_world: Isometry3<f64>,
}

impl Camera {
    /// World point to `(u, v, depth)`; `None` behind the camera.
    pub fn world_to_pixel(&self, p: &Point3<f64>) -> Option<(f64, f64, f64)> {
        self.intrinsics
            .project(&self.cam_to_world.inverse_transform_point(p))
    }

    /// Pixel and z-distance to a world point.
    pub fn pixel_to_world(&self, u: f64, v: f64, depth: f64) -> Point3<f64> {
        self.cam_to_world * self.intrinsics.unproject(u, v, depth)
    }

    /// A camera at `eye` looking at `target`, with world Z as up.
    /// `None` when the view direction is (nearly) vertical or degenerate.
    pub fn look_at(intrinsics: Intrinsics, eye: Point3<f64>, target: Point3<f64>) -> Option<Self> {
        let back = (eye - target).try_normalize(1e-12)?; // camera +z points away from the target
        let right = Vector3::z().cross(&back).try_normalize(1e-9)?;
        let up = back.cross(&right);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, up, back]));
        Some(Self {
            intrinsics,
            cam_to_world: Isometry3::from_parts(
                Translation3::from(eye.coords),
                UnitQuaternion::from_rotation_matrix(&rot),
            ),
        })
    }
}

/// A 7-DoF similarity: `p' = scale · R · p + t`.
///
/// As an object pose it maps NOCS coordinates to the world (or camera)
/// frame: `translation` is the object's centre, `scale` the length of its
/// longest side in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Translation `t`.
    pub translation: Vector3<f64>,
    /// Rotation `R`.
    pub rotation: UnitQuaternion<f64>,
    /// Uniform scale `c > 0`.
    pub scale: f64,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            translation: Vector3::zeros(),
            rotation: UnitQuaternion::identity(),
            scale: 1.0,
        }
    }

    /// From parts.
    pub fn new(translation: Vector3<f64>, rotation: UnitQuaternion<f64>, scale: f64) -> Self {
        Self {
            translation,
            rotation,
            scale,
        }
    }

    /// From a rigid transform, with unit scale.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        Self::new(iso.translation.vector, iso.rotation, 1.0)
    }

    /// Applies the transform to a point.
    pub fn transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * (p.coords * self.scale) + self.translation)
    }

    /// Applies the inverse transform to a point.
    pub fn inverse_transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation.inverse() * (p.coords - self.translation) / self.scale)
    }

    /// The inverse similarity.
    pub fn inverse(&self) -> Self {
        let rinv = self.rotation.inverse();
        Self::new(
            -(rinv * self.translation) / self.scale,
            rinv,
            1.0 / self.scale,
        )
    }

    /// `self ∘ other`: apply `other` first, then `self`.
    pub fn compose(&self, other: &Pose) -> Self {
        Self::new(
            self.rotation * (other.translation * self.scale) + self.translation,
            self.rotation * other.rotation,
            self.scale * other.scale,
        )
    }

    /// Left-multiplies by a rigid transform (for example camera-to-world).
    pub fn transformed_by(&self, iso: &Isometry3<f64>) -> Self {
        Self::from_isometry(iso).compose(self)
    }

    /// The homogeneous 4×4 matrix.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation.to_rotation_matrix().matrix() * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Decomposes a 4×4 similarity matrix. Fails if the matrix is not a
    /// similarity (bad last row, non-positive determinant, or a linear part
    /// that is not a scaled rotation to 1e-6 relative).
    pub fn from_matrix(m: &Matrix4<f64>) -> Result<Self> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(Error::NotSimilarity("non-finite entry".into()));
        }
        let last = m.row(3);
        if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-9 {
            return Err(Error::NotSimilarity(format!(
                "last row is {last}, expected [0 0 0 1]"
            )));
        }
        let a: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let det = a.determinant();
        if det <= 0.0 {
            return Err(Error::NotSimilarity(format!(
                "determinant {det} is not positive"
            )));
        }
        let scale = det.cbrt();
        let r = a / scale;
        let err = (r.transpose() * r - Matrix3::identity()).abs().max();
        if err > 1e-6 {
            return Err(Error::NotSimilarity(format!(
                "linear part is not a scaled rotation (|RᵀR − I| = {err:.3e})"
            )));
        }
        let rot = UnitQuaternion::from_matrix(&r);
        Ok(Self::new(
            m.fixed_view::<3, 1>(0, 3).into_owned(),
            rot,
            scale,
        ))
    }

    /// Euler angles `(rx, ry, rz)` in radians with `R = Rz · Ry · Rx`
    /// (extrinsic XYZ), each in (−π, π].
    pub fn euler_xyz(&self) -> Vector3<f64> {
        let (r, p, y) = self.rotation.euler_angles();
        Vector3::new(r, p, y)
    }

    /// Rotation as a quaternion `[w, x, y, z]`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        let q = self.rotation.quaternion();
        [q.w, q.i, q.j, q.k]
    }
}

/// Rotation taking the NOCS frame (Y up) to an upright object in the Z-up
/// world: NOCS +Y becomes world +Z, NOCS +Z becomes world −Y.
pub fn nocs_to_z_up() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2)
}

/// The pose of an upright object standing in the world: centre `centre`,
/// yaw `yaw` about world Z, longest side `scale`.
pub fn upright_pose(centre: Vector3<f64>, yaw: f64, scale: f64) -> Pose {
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * nocs_to_z_up();
    Pose::new(centre, r, scale)
}

/// The 8 corners of a NOCS-frame box of half-extents `half`, mapped by `pose`.
/// Corner `k` has sign `(-1)^(k>>0&1)` on x, `(k>>1&1)` on y, `(k>>2&1)` on z.
pub fn box_corners(pose: &Pose, half: &Vector3<f64>) -> [[f64; 3]; 8] {
    let mut out = [[0.0; 3]; 8];
    for (k, c) in out.iter_mut().enumerate() {
        let s = |bit: usize| if (k >> bit) & 1 == 1 { 1.0 } else { -1.0 };
        let p = pose.transform_point(&Point3::new(s(0) * half.x, s(1) * half.y, s(2) * half.z));
        *c = [p.x, p.y, p.z];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    #[test]
    fn default_intrinsics_have_one_radian_hfov() {
        let k = Intrinsics::default();
        let hfov = 2.0 * (160.0 / k.fx).atan();
        assert!((hfov - 1.0).abs() < 1e-5, "{hfov}");
        let k2 = Intrinsics::from_hfov(320, 240, 1.0);
        assert!((k2.fx - k.fx).abs() < 1e-3 && k2.cx == k.cx && k2.cy == k.cy);
    }

    #[test]
    fn principal_point_looks_down_minus_z() {
        let k = Intrinsics::default();
        let p = k.unproject(k.cx, k.cy, 2.0);
        assert_relative_eq!(p, Point3::new(0.0, 0.0, -2.0));
        // A point above the optical axis (camera +y) appears at a smaller v.
        let (_, v, _) = k.project(&Point3::new(0.0, 0.5, -2.0)).unwrap();
        assert!(v < k.cy);
        assert!(k.project(&Point3::new(0.0, 0.0, 1.0)).is_none());
    }

    #[test]
    fn look_at_centres_the_target() {
        let cam = Camera::look_at(
            Intrinsics::default(),
            Point3::new(1.0, -2.0, 1.5),
            Point3::new(0.3, 0.4, 0.5),
        )
        .unwrap();
        let (u, v, d) = cam.world_to_pixel(&Point3::new(0.3, 0.4, 0.5)).unwrap();
        assert_relative_eq!(u, 159.5, epsilon = 1e-9);
        assert_relative_eq!(v, 119.5, epsilon = 1e-9);
        assert!(d > 0.0);
        // World up projects upwards in the image.
        let (_, v2, _) = cam.world_to_pixel(&Point3::new(0.3, 0.4, 0.6)).unwrap();
        assert!(v2 < v);
    }

    #[test]
    fn upright_pose_maps_nocs_up_to_world_up() {
        let p = upright_pose(Vector3::new(1.0, 2.0, 0.4), 0.7, 0.8);
        let top = p.transform_point(&Point3::new(0.0, 0.5, 0.0));
        assert_relative_eq!(top, Point3::new(1.0, 2.0, 0.8), epsilon = 1e-12);
    }

    #[test]
    fn from_matrix_rejects_non_similarities() {
        let mut m = Matrix4::identity();
        m[(0, 0)] = 2.0; // anisotropic
        assert!(Pose::from_matrix(&m).is_err());
        let mut m = Matrix4::identity();
        m[(2, 2)] = -1.0; // reflection
        assert!(Pose::from_matrix(&m).is_err());
        let mut m = Matrix4::identity();
        m[(3, 0)] = 0.1;
        assert!(Pose::from_matrix(&m).is_err());
    }

    proptest! {
        #[test]
        fn world_camera_pixel_roundtrip(
            t in vec3(10.0), r in vec3(3.0), p in vec3(5.0),
        ) {
            let cam = Camera {
                intrinsics: Intrinsics::default(),
                cam_to_world: Isometry3::new(t, r),
            };
            let world = cam.cam_to_world * Point3::from(p);
            if let Some((u, v, d)) = cam.world_to_pixel(&world) {
                prop_assume!(d > 1e-3);
                let back = cam.pixel_to_world(u, v, d);
                prop_assert!((back - world).norm() <= 1e-9 * (1.0 + world.coords.norm()));
            }
        }

        #[test]
        fn pose_matrix_roundtrip(t in vec3(10.0), r in vec3(3.0), s in 0.05f64..10.0, p in vec3(1.0)) {
            let pose = Pose::new(t, UnitQuaternion::new(r), s);
            let back = Pose::from_matrix(&pose.to_matrix()).unwrap();
            let q = Point3::from(p);
            prop_assert!((back.transform_point(&q) - pose.transform_point(&q)).norm() < 1e-9);
            let h = pose.to_matrix() * q.to_homogeneous();
            prop_assert!((Point3::from_homogeneous(h).unwrap() - pose.transform_point(&q)).norm() < 1e-9);
        }

        #[test]
        fn nocs_world_roundtrip_and_compose(
            t in vec3(10.0), r in vec3(3.0), s in 0.05f64..10.0,
            t2 in vec3(10.0), r2 in vec3(3.0), s2 in 0.05f64..10.0, p in vec3(0.5),
        ) {
            let a = Pose::new(t, UnitQuaternion::new(r), s);
            let b = Pose::new(t2, UnitQuaternion::new(r2), s2);
            let q = Point3::from(p);
            prop_assert!((a.inverse_transform_point(&a.transform_point(&q)) - q).norm() < 1e-9);
            prop_assert!((a.inverse().transform_point(&a.transform_point(&q)) - q).norm() < 1e-9);
            let ab = a.compose(&b).transform_point(&q);
            let seq = a.transform_point(&b.transform_point(&q));
            prop_assert!((ab - seq).norm() < 1e-9 * (1.0 + seq.coords.norm()));
        }
    }
}
