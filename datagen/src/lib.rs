//! motfront-gen: synthetic MOTFront-style RGB-D tracking sequences.
//!
//! Sampling (the paper's Algorithm 1) produces a [`spec::SceneSpec`];
//! rendering turns it into the dataset layout of the `motfront` crate.

mod error;
pub mod spec;

pub use error::{Error, Result};
