//! Graph tracker: the paper's neural message passing association of 3D
//! detections into tracks, the baselines it is compared with (`l2`, `f2f`,
//! `kalman`), and oracle detections derived from ground truth.
//!
//! ```
//! use graph_tracker::{oracle, synth, Tracker, TrackerKind};
//! let seq = synth::crossing_sequence(10, 0);
//! let frames = oracle::oracle_detections(&seq, &oracle::fixture_voxels(&seq), &oracle::OracleConfig::none(), 0);
//! let tracker = Tracker::baseline(TrackerKind::L2).unwrap();
//! let tracks = tracker.track(&seq.name, &frames).unwrap();
//! assert_eq!(tracks.len(), 30);
//! ```

pub mod assemble;
pub mod assign;
pub mod baselines;
mod encoder_eval;
mod error;
pub mod geom;
pub mod graph;
pub mod model;
pub mod oracle;
pub mod post;
pub mod source;
pub mod synth;
#[cfg(test)]
mod testutil;
mod tracker;
pub mod train;

pub use error::{Error, Result};
pub use tracker::{GraphTracker, ModelFile, Tracker, TrackerKind, CONFIG_FILE, WEIGHTS_FILE};
