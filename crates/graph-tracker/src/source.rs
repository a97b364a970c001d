//! Where detections come from.

use std::collections::HashMap;
use std::path::Path;

use motfront::io::SceneDir;
use motfront::{Detection, Sequence, VoxelGrid};

use crate::oracle::{oracle_detections, scene_voxels, OracleConfig};
use crate::Result;

/// A loaded scene: its ground truth and its objects' voxel grids.
#[derive(Clone, Debug)]
pub struct SceneData {
    /// The sequence (`scene.json`).
    pub seq: Sequence,
    /// Voxel grid of every object (from `voxels/` or a box fixture).
    pub voxels: HashMap<u32, VoxelGrid>,
}

impl SceneData {
    /// Reads a scene folder.
    pub fn read(dir: &Path) -> Result<Self> {
        let seq = SceneDir::new(dir).read_sequence()?;
        let voxels = scene_voxels(dir, &seq)?;
        Ok(Self { seq, voxels })
    }

    /// A hand-made sequence with box-filling voxel fixtures.
    pub fn from_sequence(seq: Sequence) -> Self {
        let voxels = crate::oracle::fixture_voxels(&seq);
        Self { seq, voxels }
    }
}

/// The source of per-frame detections.
///
/// Only the oracle exists for now; the detector's output (`--detections
/// model`) becomes a second variant once the detector is trained and wired in.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum DetectionSource {
    /// Ground truth with the given corruption (see [`crate::oracle`]).
    Oracle(OracleConfig),
}

impl DetectionSource {
    /// The detections of every frame, `out[t]` for frame `t`.
    pub fn detections(&self, scene: &SceneData, seed: u64) -> Result<Vec<Vec<Detection>>> {
        match self {
            DetectionSource::Oracle(cfg) => {
                Ok(oracle_detections(&scene.seq, &scene.voxels, cfg, seed))
            }
        }
    }
}
