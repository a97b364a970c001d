//! motfront-gen: synthetic MOTFront-style RGB-D tracking sequences.
//!
//! Sampling (the paper's Algorithm 1) produces a [`spec::SceneSpec`];
//! rendering turns it into the dataset layout of the `motfront` crate.
//!
//! ```
//! use motfront_gen::{assets::AssetLibrary, config::GenConfig, sample::sample_scene};
//!
//! let cfg = GenConfig::default();
//! let spec = sample_scene(&cfg, &AssetLibrary::procedural(), 1, 0).unwrap();
//! assert_eq!(spec.sequence.name, "scene_00000");
//! assert_eq!(spec.sequence.frames.len(), 25);
//! assert!(spec.sequence.objects.len() >= 5);
//! assert!(spec.sequence.objects.iter().filter(|o| o.moving).count() >= 3);
//! ```

pub mod assets;
pub mod config;
pub mod dataset;
mod error;
pub mod preview;
pub mod render;
pub mod room;
pub mod sample;
pub mod spec;
pub mod stats;
pub mod voxelize;

pub use error::{Error, Result};
