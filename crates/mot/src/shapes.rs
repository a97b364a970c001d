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

/// Refuses a `--shapes` folder before any work, creating nothing: one in
/// a dataset, a scene or a model folder, or one holding a dataset or a
/// scene; one holding files but no
/// `shapes.json`, or a `shapes.json` that is not a valid index (another
/// tool's, or a damaged one), whose files this run would mix with; and
/// one that holds or is one of `outputs` (the command's other output
/// files, `(flag, path)`), which the shapes would overwrite or be
/// overwritten by.
pub fn check_folder(dir: &Path, outputs: &[(&str, &Path)]) -> anyhow::Result<()> {
    crate::check_output_folder("--shapes", dir)?;
    let real = motfront::io::resolve_path(dir);
    if let Some(model) = real.as_deref().and_then(|r| {
        r.ancestors()
            .find(|p| p.join(detector::WEIGHTS_FILE).is_file())
    }) {
        anyhow::bail!(
            "--shapes {} is or lies in the model folder {}, whose files the shapes would mix \
             with; give a folder of its own (nothing was changed)",
            dir.display(),
            model.display()
        );
    }
    for (flag, out) in outputs {
        refuse_inside(flag, out, dir)?;
    }
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).with_context(|| format!("--shapes: reading {}", dir.display())),
    };
    let mut any = false;
    for e in entries.flatten() {
        any = true;
        let p = e.path();
        // A link to a scene's or dataset's folder counts as one: writes
        // and removals would land there.
        let inside = motfront::io::resolve_path(&p)
            .is_some_and(|r| crate::enclosing_dataset(&r, true).is_some());
        if inside || p.join("scene.json").is_file() || motfront::io::is_dataset_root(&p) {
            anyhow::bail!(
                "--shapes {} holds the scene or dataset {}, whose files the shapes would mix \
                 with; give a folder of its own (nothing was changed)",
                dir.display(),
                p.display()
            );
        }
    }
    if dir.join(SHAPES_FILE).exists() {
        read_shapes_index(dir).with_context(|| {
            format!(
                "--shapes {} holds a {SHAPES_FILE} that is not a valid index of an earlier \
                 --shapes run, so the folder is not replaced; give another folder (nothing was \
                 changed)",
                dir.display()
            )
        })?;
    } else if any {
        anyhow::bail!(
            "--shapes {} holds files but no {SHAPES_FILE}: give a new or empty folder, or one \
             an earlier --shapes run wrote (nothing was changed)",
            dir.display()
        );
    }
    Ok(())
}

/// Refuses an output file `out` (of flag `flag`) that is or lies in the
/// shapes folder `dir`, whose files it would replace or be replaced by.
pub fn refuse_inside(flag: &str, out: &Path, dir: &Path) -> anyhow::Result<()> {
    if let (Some(d), Some(o)) = (
        motfront::io::resolve_path(dir),
        motfront::io::resolve_path(out),
    ) {
        if o.starts_with(&d) {
            anyhow::bail!(
                "{flag} {} lies in the --shapes folder {}, whose files it would replace or be \
                 replaced by; write it elsewhere (nothing was changed)",
                out.display(),
                dir.display()
            );
        }
    }
    Ok(())
}

/// Creates the `--shapes` folder and checks that files can be created in
/// it: before a long run, not after it.
pub fn check_writable(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("--shapes: creating {}", dir.display()))?;
    tempfile::tempfile_in(dir)
        .with_context(|| format!("--shapes: writing into {}", dir.display()))?;
    Ok(())
}

/// (sequence, track id) to a class.
pub type ShapeClasses = BTreeMap<(String, u64), Class>;

/// (sequence, track id) to the classes of the track's rows.
pub type TrackClasses = BTreeMap<(String, u64), BTreeSet<Class>>;

/// The classes of an index's shapes.
pub fn index_classes(idx: &ShapesIndex) -> ShapeClasses {
    idx.shapes
        .iter()
        .map(|e| ((e.sequence.clone(), e.track_id), e.class))
        .collect()
}

/// The classes of each track of `rows`.
pub fn track_classes<'a>(rows: impl IntoIterator<Item = &'a metrics::TrackRecord>) -> TrackClasses {
    let mut out = TrackClasses::new();
    for r in rows {
        out.entry((r.sequence.clone(), r.id))
            .or_default()
            .insert(r.class);
    }
    out
}

/// A note when the shapes (`shapes`, with their classes) do not match the
/// tracks (`tracks`: the rows scored or drawn, with their classes) of
/// `sequences`: tracks without a shape, shapes of tracks the rows do not
/// have, and shapes whose class none of their track's rows has. Track
/// ids restart in every run, so another run's folder often has the same
/// ids; the classes tell it apart.
pub fn mismatch_note(
    dir: &Path,
    shapes: &ShapeClasses,
    tracks: &TrackClasses,
    sequences: &BTreeSet<String>,
) -> Option<String> {
    let listed: BTreeMap<&(String, u64), Class> = shapes
        .iter()
        .filter(|((seq, _), _)| sequences.contains(seq))
        .map(|(k, &c)| (k, c))
        .collect();
    let without = tracks.keys().filter(|k| !listed.contains_key(k)).count();
    let extra = listed.keys().filter(|k| !tracks.contains_key(*k)).count();
    let other = listed
        .iter()
        .filter(|(k, c)| tracks.get(**k).is_some_and(|cs| !cs.contains(c)))
        .count();
    let mut parts = Vec::new();
    if without > 0 {
        parts.push(format!(
            "{without} of the {} have no shape there",
            crate::count(tracks.len(), "track")
        ));
    }
    if extra > 0 {
        parts.push(format!(
            "{} there {} of tracks the tracks file does not have",
            crate::count(extra, "shape"),
            if extra == 1 { "is" } else { "are" }
        ));
    }
    if other > 0 {
        parts.push(format!(
            "{} of another class than {} track",
            crate::count(other, "shape"),
            if other == 1 { "its" } else { "their" }
        ));
    }
    (!parts.is_empty()).then(|| {
        format!(
            "note: --shapes {} does not match the tracks ({}): written by another mot track run?",
            dir.display(),
            parts.join("; ")
        )
    })
}

/// Writes every track's shape into `dir` (checked by [`check_folder`]):
/// `<sequence>/<track id>.npy` and `.obj`, then `shapes.json` last. Files
/// an earlier run listed in `shapes.json` and this one does not write are
/// removed after the new index is in place. Returns the shapes written.
pub fn write(dir: &Path, scenes: &SceneShapes, made_by: &str) -> anyhow::Result<usize> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // Checked by check_folder: an index that no longer reads is an error,
    // not a reason to forget the files it lists.
    let old = if dir.join(SHAPES_FILE).exists() {
        Some(read_shapes_index(dir)?)
    } else {
        None
    };
    // One folder per sequence; two names that map to one folder get a
    // numbered suffix.
    // Compared without case, for case-insensitive file systems; the
    // index's name is not a sequence folder's.
    let mut folders: BTreeSet<String> = [SHAPES_FILE.to_lowercase()].into();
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
        while !folders.insert(folder.to_lowercase()) {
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
        // The old index's files are `FOLDER/NAME.npy|obj` (its check);
        // those this run did not write go, then their folders if empty.
        let now: BTreeSet<PathBuf> = idx
            .shapes
            .iter()
            .flat_map(|e| [&e.npy, &e.obj])
            .map(|p| dir.join(p))
            .collect();
        let mut folders = BTreeSet::new();
        for e in &old.shapes {
            for p in [&e.npy, &e.obj] {
                let p = dir.join(p);
                if !now.contains(&p) && p.is_file() {
                    let _ = std::fs::remove_file(&p);
                    if let Some(f) = p.parent() {
                        folders.insert(f.to_path_buf());
                    }
                }
            }
        }
        for f in folders {
            // Only succeeds when empty: a user's own files keep it.
            let _ = std::fs::remove_dir(f);
        }
    }
    Ok(n)
}

/// Grids by (sequence, track id), in index order.
pub type ShapeGrids = Vec<((String, u64), VoxelGrid)>;

/// The index of the shapes folder `dir` and the grids of the entries
/// `keep` selects, in index order with their track ids; errors name the
/// folder and the entry.
pub fn read_grids(
    dir: &Path,
    keep: impl Fn(&ShapeEntry) -> bool,
) -> anyhow::Result<(ShapesIndex, ShapeGrids)> {
    let idx = read_shapes_index(dir).with_context(|| format!("--shapes {}", dir.display()))?;
    let mut out = Vec::new();
    for (i, e) in idx.shapes.iter().enumerate().filter(|(_, e)| keep(e)) {
        let g = motfront::io::read_voxels_npy(&dir.join(&e.npy)).with_context(|| {
            format!(
                "--shapes {}: {SHAPES_FILE}'s shapes[{i}].npy",
                dir.display()
            )
        })?;
        out.push(((e.sequence.clone(), e.track_id), g));
    }
    Ok((idx, out))
}

/// Reads the shapes of `dir/shapes.json`, each grid's occupancy as 0 or 1,
/// and the index.
pub fn read(dir: &Path) -> anyhow::Result<(ShapeMap, ShapesIndex)> {
    let (idx, grids) = read_grids(dir, |_| true)?;
    let map = grids
        .into_iter()
        .map(|(k, g)| (k, g.data.iter().map(|&v| f32::from(v)).collect()))
        .collect();
    Ok((map, idx))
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
            // Not the index's name, nor another's folder in another case.
            ("shapes.json".into(), vec![shape(2, 0.9)]),
            ("A_B".into(), vec![shape(3, 0.9)]),
        ];
        check_folder(&out, &[])?;
        assert_eq!(write(&out, &scenes, "test")?, 5);
        let idx = read_shapes_index(&out)?;
        let files: Vec<(&str, u64, String)> = idx
            .shapes
            .iter()
            .map(|e| (e.sequence.as_str(), e.track_id, e.npy.display().to_string()))
            .collect();
        assert_eq!(
            files,
            vec![
                ("A_B", 3, "A_B/3.npy".to_string()),
                ("a b", 1, "a_b_2/1.npy".to_string()),
                ("a b", 4, "a_b_2/4.npy".to_string()),
                ("a_b", 1, "a_b_3/1.npy".to_string()),
                ("shapes.json", 2, "shapes.json_2/2.npy".to_string()),
            ]
        );
        // Occupancy at 0.5: 0.2 is empty, 0.6 and 0.9 full.
        let (back, _) = read(&out)?;
        let full = |k: (&str, u64)| back[&(k.0.to_string(), k.1)].iter().all(|&v| v == 1.0);
        assert!(!full(("a b", 1)) && full(("a b", 4)) && full(("a_b", 1)));
        assert_eq!(idx.shapes[1].occupied, 0);
        // The folder it wrote is accepted again.
        check_folder(&out, &[])?;
        Ok(())
    }

    #[test]
    fn a_mismatch_between_shapes_and_tracks_is_noted() {
        let k = |s: &str, id: u64| (s.to_string(), id);
        let seqs: BTreeSet<String> = ["a".to_string()].into();
        let chair: BTreeSet<Class> = [Class::Chair].into();
        let tracks: TrackClasses = [(k("a", 1), chair.clone()), (k("a", 2), chair)].into();
        // Shapes of another sequence do not count.
        let same: ShapeClasses = [
            (k("a", 1), Class::Chair),
            (k("a", 2), Class::Chair),
            (k("b", 9), Class::Bed),
        ]
        .into();
        assert_eq!(mismatch_note(Path::new("d"), &same, &tracks, &seqs), None);
        let other: ShapeClasses = [
            (k("a", 2), Class::Table),
            (k("a", 3), Class::Chair),
            (k("a", 4), Class::Chair),
        ]
        .into();
        let n = mismatch_note(Path::new("d"), &other, &tracks, &seqs).expect("a note");
        assert_eq!(
            n,
            "note: --shapes d does not match the tracks (1 of the 2 tracks have no shape there; \
             2 shapes there are of tracks the tracks file does not have; 1 shape of another \
             class than its track): written by another mot track run?"
        );
        // The same ids, other classes: another run's folder.
        let swapped: ShapeClasses = [(k("a", 1), Class::Sofa), (k("a", 2), Class::Chair)].into();
        let n = mismatch_note(Path::new("d"), &swapped, &tracks, &seqs).expect("a note");
        assert!(n.contains("1 shape of another class than its track"), "{n}");
    }
}
