//! The shared data model and on-disk format of the mot toolchain.
//!
//! Every stage (generator, detector, pose, tracker, metrics) speaks these
//! types. Conventions follow the MOTFront dataset; see
//! `docs/dataset-format.md` for the full specification.
//!
//! ```
//! use motfront::{Camera, Intrinsics, Class};
//! use nalgebra::{Isometry3, Point3};
//!
//! let cam = Camera { intrinsics: Intrinsics::default(), cam_to_world: Isometry3::identity() };
//! // The principal point at 2 m depth lies 2 m down the camera's −z axis.
//! let p = cam.pixel_to_world(159.5, 119.5, 2.0);
//! assert_eq!(p, Point3::new(0.0, 0.0, -2.0));
//! assert_eq!("tv_stand".parse::<Class>().unwrap().id(), 5);
//! ```

mod class;
pub mod draw;
mod error;
pub mod fixture;
pub mod geometry;
pub mod glb;
pub mod hash;
pub mod import;
pub mod interrupt;
pub mod io;
mod scene;
pub mod shapes;
pub mod validate;

pub use class::Class;
pub use error::{error_report, is_closed_stdout, Error, Result};
pub use geometry::{Camera, Intrinsics, Pose};
pub use scene::{
    mat4_to_rows, rows_to_mat4, voxel_extent, Detection, Frame, Mask, Mat4, ObjectInfo,
    ObjectState, Sequence, Track, VoxelGrid, FORMAT_VERSION, VOXEL_RES,
};
