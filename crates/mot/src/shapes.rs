//! Track shapes: `mot track --shapes DIR` writes each track's fused voxel
//! grid and mesh (`motfront::shapes`), `mot eval --shapes DIR` and `mot
//! demo` score them against the objects' ground-truth grids
//! (`metrics::iou::score_shapes`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::Context;
use graph_tracker::post::TrackShape;
use motfront::io::{encode_voxels_npy, write_atomic, SceneDir};
use motfront::shapes::{
    encode_voxel_obj, read_shapes_index, sequence_folder, write_shapes_index, ShapeEntry,
    ShapesIndex, SHAPES_FILE, SHAPES_FORMAT_VERSION,
};
use motfront::{Class, Sequence, VoxelGrid};

/// Each sequence's track shapes, as `mot track` made them.
pub type SceneShapes = Vec<(String, Vec<TrackShape>)>;

/// Shapes by (sequence, track id): 32³ probabilities.
pub type ShapeMap = BTreeMap<(String, u64), Vec<f32>>;

/// Ground-truth grids by (sequence, object id).
pub type GtGrids = BTreeMap<(String, u64), (Class, VoxelGrid)>;

/// Refuses a `--shapes` folder before any work: one inside a dataset or a
/// scene, or one holding files but no `shapes.json` (not an earlier
/// `--shapes` output, whose files this run would mix with).
pub fn check_folder(dir: &Path) -> anyhow::Result<()> {
    crate::check_output_folder("--shapes", dir)?;
    if dir.join(SHAPES_FILE).is_file() {
        return Ok(());
    }
    if std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some()) {
        anyhow::bail!(
            "--shapes {} holds files but no {SHAPES_FILE}: give a new or empty folder, or one \
             an earlier --shapes run wrote (nothing was changed)",
            dir.display()
        );
    }
    Ok(())
}

/// Writes every track's shape into `dir` (checked by [`check_folder`]):
/// `<sequence>/<track id>.npy` and `.obj`, then `shapes.json` last. Files
/// an earlier run listed in `shapes.json` and this one does not write are
/// removed after the new index is in place. Returns the shapes written.
pub fn write(dir: &Path, scenes: &SceneShapes, made_by: &str) -> anyhow::Result<usize> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let old = if dir.join(SHAPES_FILE).is_file() {
        read_shapes_index(dir).ok()
    } else {
        None
    };
    // One folder per sequence; two names that map to one folder get a
    // numbered suffix.
    let mut folders: BTreeSet<String> = BTreeSet::new();
    let mut entries = Vec::new();
    let mut sorted: Vec<&(String, Vec<TrackShape>)> = scenes.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    for (seq, shapes) in sorted {
        if shapes.is_empty() {
            continue;
        }
        let base = sequence_folder(seq);
        let mut folder = base.clone();
        let mut n = 2;
        while !folders.insert(folder.clone()) {
            folder = format!("{base}_{n}");
            n += 1;
        }
        let sub = dir.join(&folder);
        std::fs::create_dir_all(&sub).with_context(|| format!("creating {}", sub.display()))?;
        for s in shapes {
            let mut grid = VoxelGrid::default();
            for (g, &p) in grid.data.iter_mut().zip(&s.probabilities) {
                *g = u8::from(p >= metrics::iou::VOXEL_THRESHOLD);
            }
            let npy = PathBuf::from(&folder).join(format!("{}.npy", s.track_id));
            let obj = PathBuf::from(&folder).join(format!("{}.obj", s.track_id));
            write_atomic(&dir.join(&npy), &encode_voxels_npy(&grid))?;
            let comments = [
                format!(
                    "mot track --shapes: sequence {seq}, track {}, {}, {} fused",
                    s.track_id,
                    s.class,
                    crate::count(s.detections, "detection")
                ),
                "NOCS units; the pose of a tracks CSV row (scale, rotation, position) places \
                 it in the world in that row's frame"
                    .to_string(),
            ];
            let mesh = encode_voxel_obj(&grid, &format!("track_{}", s.track_id), &comments);
            write_atomic(&dir.join(&obj), mesh.as_bytes())?;
            entries.push(ShapeEntry {
                sequence: seq.clone(),
                track_id: s.track_id,
                class: s.class,
                detections: s.detections,
                occupied: grid.count(),
                npy,
                obj,
            });
        }
    }
    let n = entries.len();
    let idx = ShapesIndex {
        format_version: SHAPES_FORMAT_VERSION,
        made_by: made_by.to_string(),
        shapes: entries,
    };
    write_shapes_index(dir, &idx)?;
    if let Some(old) = old {
        let now: BTreeSet<&PathBuf> = idx.shapes.iter().flat_map(|e| [&e.npy, &e.obj]).collect();
        for e in &old.shapes {
            for p in [&e.npy, &e.obj] {
                if !now.contains(p) {
                    let _ = std::fs::remove_file(dir.join(p));
                }
            }
        }
    }
    Ok(n)
}

/// Reads the shapes of `dir/shapes.json`, each grid's occupancy as 0 or 1.
pub fn read(dir: &Path) -> anyhow::Result<ShapeMap> {
    let idx = read_shapes_index(dir).with_context(|| format!("--shapes {}", dir.display()))?;
    let mut out = ShapeMap::new();
    for e in &idx.shapes {
        let g = motfront::io::read_voxels_npy(&dir.join(&e.npy))?;
        out.insert(
            (e.sequence.clone(), e.track_id),
            g.data.iter().map(|&v| f32::from(v)).collect(),
        );
    }
    Ok(out)
}

/// In-memory shapes by (sequence, track id).
pub fn shape_map(scenes: &SceneShapes) -> ShapeMap {
    scenes
        .iter()
        .flat_map(|(seq, shapes)| {
            shapes
                .iter()
                .map(move |s| ((seq.clone(), s.track_id), s.probabilities.clone()))
        })
        .collect()
}

/// The objects of `seq` that are visible in some frame (those the tracks
/// ground truth has rows for), with `grid` giving each one's voxel grid.
pub fn add_gt(
    out: &mut GtGrids,
    seq: &Sequence,
    mut grid: impl FnMut(u32) -> anyhow::Result<VoxelGrid>,
) -> anyhow::Result<()> {
    let seen: BTreeSet<u32> = seq
        .frames
        .iter()
        .flat_map(|f| {
            f.objects
                .iter()
                .filter(|o| o.visible)
                .map(|o| o.instance_id)
        })
        .collect();
    for o in seq.objects.iter().filter(|o| seen.contains(&o.instance_id)) {
        out.insert(
            (seq.name.clone(), u64::from(o.instance_id)),
            (o.class, grid(o.instance_id)?),
        );
    }
    Ok(())
}

/// The ground-truth grids of the scenes in `dirs`.
pub fn gt_grids(dirs: &[PathBuf]) -> anyhow::Result<GtGrids> {
    let mut out = GtGrids::new();
    for d in dirs {
        let sd = SceneDir::new(d);
        let seq = sd.read_sequence()?;
        add_gt(&mut out, &seq, |id| Ok(sd.read_voxels(id)?))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(id: u64, fill: f32) -> TrackShape {
        TrackShape {
            track_id: id,
            class: Class::Chair,
            detections: 2,
            probabilities: vec![fill; motfront::VOXEL_RES.pow(3)],
        }
    }

    #[test]
    fn sequences_of_one_folder_name_get_their_own_and_read_back() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let out = dir.path().join("shapes");
        // "a b" and "a_b" map to the folder name `a_b`.
        let scenes: SceneShapes = vec![
            ("a_b".into(), vec![shape(1, 0.9)]),
            ("a b".into(), vec![shape(1, 0.2), shape(4, 0.6)]),
            ("empty".into(), Vec::new()),
        ];
        check_folder(&out)?;
        assert_eq!(write(&out, &scenes, "test")?, 3);
        let idx = read_shapes_index(&out)?;
        let files: Vec<(&str, u64, String)> = idx
            .shapes
            .iter()
            .map(|e| (e.sequence.as_str(), e.track_id, e.npy.display().to_string()))
            .collect();
        assert_eq!(
            files,
            vec![
                ("a b", 1, "a_b/1.npy".to_string()),
                ("a b", 4, "a_b/4.npy".to_string()),
                ("a_b", 1, "a_b_2/1.npy".to_string()),
            ]
        );
        // Occupancy at 0.5: 0.2 is empty, 0.6 and 0.9 full.
        let back = read(&out)?;
        let full = |k: (&str, u64)| back[&(k.0.to_string(), k.1)].iter().all(|&v| v == 1.0);
        assert!(!full(("a b", 1)) && full(("a b", 4)) && full(("a_b", 1)));
        assert_eq!(idx.shapes[0].occupied, 0);
        // The folder it wrote is accepted again.
        check_folder(&out)?;
        Ok(())
    }
}
