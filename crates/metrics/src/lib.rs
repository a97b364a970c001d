//! Tracking metrics of the mot toolchain.
//!
//! - CLEAR-MOT (MOTA, MOTP, matches, misses, false positives, ID switches,
//!   fragmentations, mostly tracked / lost) and the identity metrics IDF1,
//!   IDP and IDR, computed event for event as py-motmetrics 1.4 does
//!   ([`clear`], [`evaluate`]);
//! - the standard and the paper evaluation protocols ([`EvalConfig`]);
//! - 3D IoU of voxel grids and of axis-aligned and oriented boxes ([`iou`]);
//! - the tracks CSV interchange format ([`read_tracks`], [`write_tracks`])
//!   and ground truth from a generated dataset ([`gt_from_dataset`]).
//!
//! ```
//! use metrics::{evaluate, parse_tracks, EvalConfig};
//! let gt = "sequence,frame,id,class,x,y,z\ns,0,1,chair,0,0,0\ns,1,1,chair,0,0,0\n";
//! let pred = "sequence,frame,id,class,x,y,z\ns,0,4,chair,0.1,0,0\ns,1,5,chair,0,0.2,0\n";
//! let gt = parse_tracks(gt, "gt.csv".as_ref()).unwrap();
//! let pred = parse_tracks(pred, "pred.csv".as_ref()).unwrap();
//! let r = evaluate(&gt, &pred, &EvalConfig::default()).unwrap();
//! assert_eq!((r.overall.counts.matches, r.overall.counts.id_switches), (1, 1));
//! assert_eq!(r.overall.mota, 0.5);
//! ```

pub mod clear;
mod csv;
mod error;
mod eval;
mod gt;
mod hash;
pub mod iou;
pub mod lap;

pub use clear::{Counts, Distance};
pub use csv::{
    format_tracks, parse_track_bytes, parse_tracks, read_tracks, write_track_outputs, write_tracks,
    TrackRecord, REQUIRED_COLUMNS,
};
pub use error::{Error, Result};
pub use eval::{evaluate, f1_score, Averaging, EvalConfig, EvalReport, IdentityMatch, Summary};
pub use gt::{dataset_ground_truth, gt_from_dataset, gt_from_sequence, GtSequence};
