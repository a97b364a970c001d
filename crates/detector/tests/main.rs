//! Public behaviour of the detector: head shapes, overfitting one image,
//! checkpoint round trips, exact resume, and the default weights.

mod common;
mod default_model;
mod heads;
mod overfit;
mod resume;
mod roundtrip;
