//! Where detections come from.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use motfront::io::SceneDir;
use motfront::{Detection, Sequence, VoxelGrid};
use rayon::prelude::*;

use crate::post::SceneViews;

use crate::oracle::{oracle_detections, scene_voxels, OracleConfig};
use crate::Result;

/// A loaded scene: its ground truth and its objects' voxel grids.
#[derive(Clone, Debug)]
pub struct SceneData {
    /// The sequence (`scene.json`).
    pub seq: Sequence,
    /// Voxel grid of every object (from `voxels/` or a box fixture).
    pub voxels: HashMap<u32, VoxelGrid>,
    /// The scene folder, when read from disk (for [`SceneData::views`]).
    pub dir: Option<PathBuf>,
}

impl SceneData {
    /// Reads a scene folder, with every object's ground-truth voxel grid
    /// (what oracle detections are built from).
    pub fn read(dir: &Path) -> Result<Self> {
        let seq = SceneDir::new(dir).read_sequence()?;
        let voxels = scene_voxels(dir, &seq)?;
        Ok(Self {
            seq,
            voxels,
            dir: Some(dir.to_path_buf()),
        })
    }

    /// Reads a scene folder without its ground-truth voxel grids (`voxels`
    /// stays empty): for detections computed elsewhere
    /// ([`DetectionSource::Precomputed`]), which never read them, so that
    /// a missing or corrupt voxel file does not stop such tracking.
    pub fn read_without_voxels(dir: &Path) -> Result<Self> {
        Ok(Self {
            seq: SceneDir::new(dir).read_sequence()?,
            voxels: HashMap::new(),
            dir: Some(dir.to_path_buf()),
        })
    }

    /// Every frame's camera and depth map (what an RGB-D tracker observes
    /// besides its detections; no ground truth). `None` for a scene that
    /// was not read from disk.
    pub fn views(&self) -> Result<Option<SceneViews>> {
        let Some(dir) = &self.dir else {
            return Ok(None);
        };
        let sd = SceneDir::new(dir);
        let n = self.seq.frames.len();
        let cameras = (0..n)
            .map(|t| self.seq.camera(t))
            .collect::<motfront::Result<Vec<_>>>()?;
        let depth = (0..n)
            .into_par_iter()
            .map(|t| -> Result<Vec<f32>> { Ok(sd.read_depth(&self.seq, t)?) })
            .collect::<Result<Vec<_>>>()?;
        Ok(Some(SceneViews { cameras, depth }))
    }

    /// A hand-made sequence with box-filling voxel fixtures.
    pub fn from_sequence(seq: Sequence) -> Self {
        let voxels = crate::oracle::fixture_voxels(&seq);
        Self {
            seq,
            voxels,
            dir: None,
        }
    }
}

/// Detections computed ahead of time, `map[sequence name][t]` for frame `t`.
pub type PrecomputedDetections = HashMap<String, Vec<Vec<Detection>>>;

/// The source of per-frame detections.
///
/// The detector's output (`--detections model`) comes in as
/// [`DetectionSource::Precomputed`]: the `mot` binary runs the detector and
/// the pose stage, so this crate does not depend on the detector.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum DetectionSource {
    /// Ground truth with the given corruption (see [`crate::oracle`]).
    Oracle(OracleConfig),
    /// Detections computed elsewhere (e.g. by the detector and `pose`),
    /// looked up by sequence name; the seed is ignored.
    Precomputed(Arc<PrecomputedDetections>),
}

impl DetectionSource {
    /// The detections of every frame, `out[t]` for frame `t`.
    pub fn detections(&self, scene: &SceneData, seed: u64) -> Result<Vec<Vec<Detection>>> {
        match self {
            DetectionSource::Oracle(cfg) => {
                Ok(oracle_detections(&scene.seq, &scene.voxels, cfg, seed))
            }
            DetectionSource::Precomputed(map) => {
                let frames = map.get(&scene.seq.name).ok_or_else(|| {
                    crate::Error::invalid(
                        &scene.seq.name,
                        "detections",
                        "no precomputed detections for this sequence",
                    )
                })?;
                if frames.len() != scene.seq.frames.len() {
                    return Err(crate::Error::invalid(
                        &scene.seq.name,
                        "detections",
                        format!(
                            "{} frames of detections for a {}-frame sequence",
                            frames.len(),
                            scene.seq.frames.len()
                        ),
                    ));
                }
                Ok(frames.clone())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::random_sequence;

    #[test]
    fn views_refuse_depth_that_is_not_a_distance() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let seqs = motfront::fixture::write_tiny_dataset(dir.path(), 1, 2)?;
        let scene_dir = dir.path().join(&seqs[0].name);
        let scene = SceneData::read(&scene_dir)?;
        assert_eq!(scene.views()?.expect("read from disk").depth.len(), 2);
        let k = seqs[0].intrinsics;
        let mut depth = vec![1.5f32; (k.width * k.height) as usize];
        depth[k.width as usize + 3] = f32::NAN;
        let p = SceneDir::new(&scene_dir).depth(1);
        motfront::io::write_atomic(
            &p,
            &motfront::io::encode_depth_exr(&p, k.width, k.height, &depth)?,
        )?;
        let e = scene
            .views()
            .map(|_| ())
            .expect_err("NaN depth")
            .to_string();
        assert!(e.contains("0001.exr") && e.contains("Z[x=3, y=1]"), "{e}");
        Ok(())
    }

    #[test]
    fn precomputed_detections_are_looked_up_and_checked() {
        let scene = SceneData::from_sequence(random_sequence(3, 6, 0.05, 9));
        let frames = oracle_detections(&scene.seq, &scene.voxels, &OracleConfig::none(), 0);
        let mut map = PrecomputedDetections::new();
        map.insert(scene.seq.name.clone(), frames.clone());
        let src = DetectionSource::Precomputed(Arc::new(map));
        assert_eq!(src.detections(&scene, 123).unwrap(), frames);
        // A sequence without detections, and one with the wrong frame count.
        let other = SceneData::from_sequence(random_sequence(3, 6, 0.05, 10));
        let mut renamed = other.clone();
        renamed.seq.name = "elsewhere".into();
        let e = src.detections(&renamed, 0).unwrap_err().to_string();
        assert!(
            e.contains("elsewhere") && e.contains("no precomputed"),
            "{e}"
        );
        let mut map = PrecomputedDetections::new();
        map.insert(scene.seq.name.clone(), frames[..4].to_vec());
        let e = DetectionSource::Precomputed(Arc::new(map))
            .detections(&scene, 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("4 frames of detections for a 6-frame"), "{e}");
        // A scene not read from disk has no views.
        assert!(scene.views().unwrap().is_none());
    }
}
