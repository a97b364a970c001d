//! Public behaviour of the detector: head shapes, overfitting one image,
//! checkpoint round trips, exact resume, the voxel stage, and the default weights.

mod common;
mod default_model;
mod heads;
mod overfit;
mod resume;
mod roundtrip;
mod voxel_stage;
