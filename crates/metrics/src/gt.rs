//! Ground truth from a generated dataset, as tracks records.

use std::path::Path;

use motfront::io::SceneDir;
use motfront::Sequence;

use crate::{Result, TrackRecord};

/// The ground-truth records of one sequence: one per visible annotated
/// object per frame, with `id` = instance id, `x,y,z` = the box centre
/// (`ObjectState::location`), the rotation and the box extent.
pub fn gt_from_sequence(seq: &Sequence) -> Vec<TrackRecord> {
    let mut out = Vec::new();
    for f in &seq.frames {
        for o in f.objects.iter().filter(|o| o.visible) {
            let mut r = TrackRecord::new(
                seq.name.clone(),
                f.index as u32,
                u64::from(o.instance_id),
                o.class,
                o.location,
            );
            r.rotation = Some(o.rotation);
            r.extent = Some(o.extent);
            out.push(r);
        }
    }
    out
}

/// Reads ground truth from a dataset root (`dataset.json`: its scenes, or
/// only those of `split`, one of `train`, `val`, `test`) or from one scene
/// folder (`scene.json`; `split` must then be `None`).
pub fn gt_from_dataset(path: &Path, split: Option<&str>) -> Result<Vec<TrackRecord>> {
    Ok(dataset_ground_truth(path, split)?.0)
}

/// A sequence of a ground-truth dataset, as [`dataset_ground_truth`]
/// lists it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GtSequence {
    /// The scene's name (`scene.json`), the tracks' `sequence`.
    pub name: String,
    /// Its number of frames.
    pub num_frames: usize,
    /// Its scene folder (where its objects' voxel grids are).
    pub dir: std::path::PathBuf,
}

/// [`gt_from_dataset`]'s records, and the sequences it read, in its order:
/// the `name` in `scene.json` of each scene of the dataset root (or of its
/// `split`), of the one scene folder (whatever the folder is
/// called), or of each scene of a folder of scene folders
/// (`motfront::io::scene_folders`). They include the sequences whose
/// frames hold no visible object, and so give no record. Each `scene.json`
/// is read once. Two scenes of the same name (a copied scene folder) are
/// an error naming both: their rows could not be told apart.
pub fn dataset_ground_truth(
    path: &Path,
    split: Option<&str>,
) -> Result<(Vec<TrackRecord>, Vec<GtSequence>)> {
    let mut out = Vec::new();
    let mut names = Vec::new();
    let mut seen: std::collections::HashMap<String, std::path::PathBuf> =
        std::collections::HashMap::new();
    for dir in motfront::io::scene_folders(path, split)? {
        let seq = SceneDir::new(&dir).read_sequence()?;
        if let Some(first) = seen.insert(seq.name.clone(), dir.clone()) {
            // Blame the scene whose name is not its folder's (a renamed
            // one), else the later one.
            let named_elsewhere = |d: &Path| {
                d.file_name()
                    .is_some_and(|f| f.to_string_lossy() != seq.name)
            };
            let (culprit, other) = if named_elsewhere(&first) && !named_elsewhere(&dir) {
                (first, dir)
            } else {
                (dir, first)
            };
            return Err(motfront::Error::Invalid {
                path: culprit.join("scene.json"),
                field: "name".into(),
                message: format!(
                    "`{}` is also the name of the scene in {}: each scene's name must be its \
                     own (the name is the tracks' sequence); was a folder copied or renamed?",
                    seq.name,
                    other.display()
                ),
            }
            .into());
        }
        out.extend(gt_from_sequence(&seq));
        names.push(GtSequence {
            name: seq.name,
            num_frames: seq.num_frames,
            dir,
        });
    }
    Ok((out, names))
}
