//! Strict validation of scenes and datasets, and the `mot inspect` report.

use std::collections::{BTreeMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

use crate::io::{is_dataset_root, read_dataset_index, SceneDir};
use crate::scene::{rows_to_mat4, Sequence, FORMAT_VERSION};
use crate::{Class, Error, Result};

/// Whether `name` can be a tracks CSV's `sequence` value, which has no
/// quoting: not empty, no comma, quote or line break, no surrounding blank.
/// One rule for scene.json's `name`, `mot import`'s folder name and the
/// CSV writer.
pub fn is_csv_safe_name(name: &str) -> bool {
    !name.is_empty() && !name.contains([',', '"', '\n', '\r']) && name.trim() == name
}

/// Whether a principal point coordinate `v` (pixels, pixel centres at
/// integers) lies in an image `size` pixels wide or high, its border
/// included: `−0.5 ≤ v ≤ size`. One rule for the reader, the generator's
/// config and `mot import`: far outside, nothing the camera sees would
/// project into the image.
pub fn principal_point_inside(v: f64, size: u32) -> bool {
    v.is_finite() && (-0.5..=f64::from(size)).contains(&v)
}

/// Structural checks on a parsed `scene.json` that need no images.
pub fn check_sequence(path: &Path, seq: &Sequence) -> Result<()> {
    let bad = |field: String, msg: String| Err(Error::invalid(path, field, msg));
    if seq.format_version != FORMAT_VERSION {
        return bad(
            "format_version".into(),
            format!(
                "{} is not supported (expected {FORMAT_VERSION})",
                seq.format_version
            ),
        );
    }
    let k = &seq.intrinsics;
    if k.width == 0 || k.height == 0 {
        return bad(
            "intrinsics".into(),
            format!("image size {}x{} is empty", k.width, k.height),
        );
    }
    for (name, v) in [("fx", k.fx), ("fy", k.fy), ("cx", k.cx), ("cy", k.cy)] {
        if !v.is_finite() {
            return bad(format!("intrinsics.{name}"), format!("{v} is not finite"));
        }
        if (name == "fx" || name == "fy") && v <= 0.0 {
            return bad(
                format!("intrinsics.{name}"),
                format!("{v}: a focal length in pixels must be positive"),
            );
        }
    }
    // The principal point lies in the image (pixel centres at integers),
    // or nothing the camera sees would project into it.
    for (name, v, size) in [("cx", k.cx, k.width), ("cy", k.cy, k.height)] {
        if !principal_point_inside(v, size) {
            return bad(
                format!("intrinsics.{name}"),
                format!("{v}: the principal point lies outside the image (−0.5 to {size})"),
            );
        }
    }
    // The name is the tracks CSV's `sequence` column, which has no
    // quoting: a comma, a quote or a line break would split the row, and
    // surrounding blanks would not survive it.
    if !is_csv_safe_name(&seq.name) {
        return bad(
            "name".into(),
            format!(
                "{:?} cannot be a tracks CSV's sequence name (no comma, quote, line break or \
                 surrounding blank, and not empty); rename the scene and its folder",
                seq.name
            ),
        );
    }
    if seq.frames.is_empty() {
        return bad(
            "frames".into(),
            "is empty: a scene has at least one frame".into(),
        );
    }
    if seq.num_frames != seq.frames.len() {
        return bad(
            "num_frames".into(),
            format!(
                "says {}, but `frames` has {}",
                seq.num_frames,
                seq.frames.len()
            ),
        );
    }
    let mut ids = HashSet::new();
    for (i, o) in seq.objects.iter().enumerate() {
        if o.instance_id == 0 || o.instance_id > u32::from(u16::MAX) {
            return bad(
                format!("objects[{i}].instance_id"),
                format!("{} is outside 1..=65535", o.instance_id),
            );
        }
        if !ids.insert(o.instance_id) {
            return bad(
                format!("objects[{i}].instance_id"),
                format!("duplicate id {}", o.instance_id),
            );
        }
    }
    for (fi, f) in seq.frames.iter().enumerate() {
        if f.index != fi {
            return bad(
                format!("frames[{fi}].index"),
                format!("is {}, expected {fi}", f.index),
            );
        }
        if let Err(e) = f.cam_to_world() {
            return bad(format!("frames[{fi}].camera_to_world"), e.to_string());
        }
        let mut in_frame = HashSet::new();
        for (oi, o) in f.objects.iter().enumerate() {
            let field = |s: &str| format!("frames[{fi}].objects[{oi}].{s}");
            let Some(info) = seq.object_info(o.instance_id) else {
                return bad(
                    field("instance_id"),
                    format!("{} is not listed in `objects`", o.instance_id),
                );
            };
            if info.class != o.class {
                return bad(
                    field("class"),
                    format!("{} disagrees with objects entry ({})", o.class, info.class),
                );
            }
            let all = o
                .location
                .iter()
                .chain(&o.rotation)
                .chain(&o.extent)
                .chain(std::iter::once(&o.scale));
            if all.clone().any(|v| !v.is_finite()) {
                return bad(field("location"), "non-finite pose value".into());
            }
            if o.scale <= 0.0 {
                return bad(field("scale"), format!("{} is not positive", o.scale));
            }
            let qn: f64 = o.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (qn - 1.0).abs() > 1e-6 {
                return bad(field("rotation"), format!("quaternion norm {qn} is not 1"));
            }
            let m = rows_to_mat4(&o.nocs_to_world);
            let err = (m - o.pose().to_matrix()).abs().max();
            if !err.is_finite() || err > 1e-6 * (1.0 + o.scale) {
                return bad(
                    field("nocs_to_world"),
                    format!("disagrees with location/rotation/scale by {err:.3e}"),
                );
            }
            // `extent` and `bbox_3d` are derived from the pose and the
            // object's NOCS box. `mot` scores and draws from location,
            // rotation and extent, other readers may take `bbox_3d`: a
            // field edited by hand without the others would give them
            // different boxes.
            let tol = 1e-6 * (1.0 + o.scale);
            let want = info.nocs_extent.map(|e| e * o.scale);
            let err = worst((0..3).map(|k| (o.extent[k] - want[k]).abs()));
            if err.is_nan() || err > tol {
                return bad(
                    field("extent"),
                    format!(
                        "{:?} is not scale × objects[].nocs_extent ({want:?})",
                        o.extent
                    ),
                );
            }
            let half = nalgebra::Vector3::from(info.nocs_extent) * 0.5;
            let corners = crate::geometry::box_corners(&o.pose(), &half);
            let err = worst(
                corners
                    .iter()
                    .zip(&o.bbox_3d)
                    .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs())),
            );
            if err.is_nan() || err > tol {
                return bad(
                    field("bbox_3d"),
                    format!(
                        "disagrees by {err:.3e} m with the box that location/rotation/scale and \
                         objects[].nocs_extent give"
                    ),
                );
            }
            if let Some([x0, y0, x1, y1]) = o.bbox_2d {
                if x0 >= x1 || y0 >= y1 || x1 > k.width || y1 > k.height {
                    return bad(
                        field("bbox_2d"),
                        format!("[{x0}, {y0}, {x1}, {y1}] is empty or outside the image"),
                    );
                }
            }
            if o.visible != (o.visible_pixels > 0) {
                return bad(
                    field("visible"),
                    format!(
                        "is {}, but visible_pixels is {}",
                        o.visible, o.visible_pixels
                    ),
                );
            }
            if !(0.0..=1.0 + 1e-9).contains(&o.visible_fraction) {
                return bad(
                    field("visible_fraction"),
                    format!("{} is outside [0, 1]", o.visible_fraction),
                );
            }
            if !in_frame.insert(o.instance_id) {
                return bad(
                    field("instance_id"),
                    format!("{} has a second state in this frame", o.instance_id),
                );
            }
        }
        // Every annotated object has a state in every frame, visible or
        // not: without one, the frame's ground truth would lack it, and
        // tracks of it there would count as false positives.
        if in_frame.len() != seq.objects.len() {
            let missing: Vec<String> = seq
                .objects
                .iter()
                .filter(|o| !in_frame.contains(&o.instance_id))
                .map(|o| o.instance_id.to_string())
                .collect();
            return bad(
                format!("frames[{fi}].objects"),
                format!(
                    "has no state of object{} {} (every object listed in `objects` has one in \
                     every frame, visible or not)",
                    if missing.len() == 1 { "" } else { "s" },
                    missing.join(", ")
                ),
            );
        }
    }
    Ok(())
}

/// The largest of `errors`, NaN when any is (`f64::max` would skip it).
fn worst(errors: impl Iterator<Item = f64>) -> f64 {
    errors.fold(0.0, |m, e| if e.is_nan() || e > m { e } else { m })
}

/// One problem found while inspecting a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct Problem {
    /// The scene folder.
    pub scene: PathBuf,
    /// What is wrong (names the file and field).
    pub message: String,
}

/// The statistics and problems of a dataset or scene (`mot inspect`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report {
    /// Scenes found.
    pub scenes: usize,
    /// Scenes that passed every check.
    pub valid_scenes: usize,
    /// Total frames over valid scenes.
    pub frames: usize,
    /// Objects per class over valid scenes.
    pub objects_per_class: BTreeMap<Class, usize>,
    /// Moving objects per class over valid scenes.
    pub moving_per_class: BTreeMap<Class, usize>,
    /// Per-split scene counts, when a `dataset.json` exists.
    pub splits: Option<(usize, usize, usize)>,
    /// Every problem found.
    pub problems: Vec<Problem>,
}

impl Report {
    /// Total annotated objects.
    pub fn objects(&self) -> usize {
        self.objects_per_class.values().sum()
    }
    /// Average number of moving objects per valid scene (the paper's Table 1
    /// "avg. num obj. per scene"), or 0 for an empty set.
    pub fn avg_moving_per_scene(&self) -> f64 {
        if self.valid_scenes == 0 {
            return 0.0;
        }
        self.moving_per_class.values().sum::<usize>() as f64 / self.valid_scenes as f64
    }
    /// Whether no problem was found.
    pub fn ok(&self) -> bool {
        self.problems.is_empty() && self.scenes > 0
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "scenes: {} ({} valid)", self.scenes, self.valid_scenes)?;
        if let Some((tr, va, te)) = self.splits {
            writeln!(f, "splits: train {tr}, val {va}, test {te}")?;
        }
        // Statistics only of something: without a valid scene the table
        // would be all zeros above the problems.
        if self.valid_scenes > 0 {
            writeln!(f, "frames: {}", self.frames)?;
        }
        if self.valid_scenes > 0 && self.objects() == 0 {
            // Imported captures (`mot import`) annotate nothing.
            writeln!(f, "objects: none annotated")?;
        } else if self.valid_scenes > 0 {
            writeln!(f, "{:<18}{:>9}{:>9}", "class", "objects", "moving")?;
            for c in Class::ALL {
                let n = self.objects_per_class.get(&c).copied().unwrap_or(0);
                let m = self.moving_per_class.get(&c).copied().unwrap_or(0);
                writeln!(f, "{:<18}{n:>9}{m:>9}", format!("num {}s", c.name()))?;
            }
            writeln!(
                f,
                "avg. moving obj. per scene: {:.2}",
                self.avg_moving_per_scene()
            )?;
        }
        if self.problems.is_empty() {
            writeln!(f, "problems: none")?;
        } else {
            writeln!(f, "problems: {}", self.problems.len())?;
            for p in &self.problems {
                writeln!(f, "  {}: {}", p.scene.display(), p.message)?;
            }
        }
        Ok(())
    }
}

/// The scene's `name` must be its folder's: it is the scene's sequence in
/// tracks files, so a renamed or copied folder would write its rows under
/// another scene's name. A path without a final name (`.`) is not checked.
pub fn check_scene_name(dir: &Path, seq: &Sequence) -> Result<()> {
    let folder = dir.components().next_back().and_then(|c| match c {
        std::path::Component::Normal(n) => n.to_str(),
        _ => None,
    });
    match folder {
        Some(f) if f != seq.name => Err(Error::invalid(
            dir.join("scene.json"),
            "name",
            format!(
                "`{}` differs from the folder name `{f}` (rename the folder back, or set `name` \
                 to the folder's: it is the scene's sequence in tracks files)",
                seq.name
            ),
        )),
        _ => Ok(()),
    }
}

/// Fully validates one scene folder: `scene.json`, every frame's images,
/// the instance masks against the annotations, and the voxel grids.
/// Returns the parsed sequence, or the first problem.
pub fn validate_scene(dir: &Path) -> Result<Sequence> {
    let sd = SceneDir::new(dir);
    let seq = sd.read_sequence()?;
    check_scene_name(dir, &seq)?;
    // A scene that annotates no object (an imported capture, `mot import`)
    // needs no instance or NOCS images; when it has them they are checked.
    let unannotated = seq.objects.is_empty();
    for fi in 0..seq.num_frames {
        if unannotated && !sd.instance(fi).exists() {
            sd.read_rgbd(&seq, fi)?;
            continue;
        }
        let im = sd.read_frame(&seq, fi)?;
        check_instance_mask(&sd, &seq, fi, &im.instance)?;
    }
    for o in &seq.objects {
        // The reader refuses an empty grid.
        sd.read_voxels(o.instance_id)?;
    }
    Ok(seq)
}

/// Each id's pixel count and box `[x0, y0, x1, y1)` in an instance mask
/// `instance` (row-major, `width` pixels wide; 0 is background): what a
/// frame's `visible_pixels` and `bbox_2d` must say.
pub fn instance_pixels(instance: &[u16], width: usize) -> BTreeMap<u16, (u64, [u32; 4])> {
    let mut counts: BTreeMap<u16, (u64, [u32; 4])> = BTreeMap::new();
    for (i, &id) in instance.iter().enumerate() {
        if id == 0 {
            continue;
        }
        let (x, y) = ((i % width) as u32, (i / width) as u32);
        let e = counts.entry(id).or_insert((0, [x, y, x + 1, y + 1]));
        e.0 += 1;
        e.1 = [
            e.1[0].min(x),
            e.1[1].min(y),
            e.1[2].max(x + 1),
            e.1[3].max(y + 1),
        ];
    }
    counts
}

/// Checks frame `fi`'s instance mask `instance` (row-major, the scene's
/// size) against its annotations: every id in the mask is annotated in
/// that frame, with `visible_pixels` and `bbox_2d` equal to its pixels'
/// count and box, and every object with visible pixels is in the mask.
/// What [`validate_scene`] checks of each frame, for readers that score
/// against the masks (the detector's evaluation).
pub fn check_instance_mask(
    sd: &SceneDir,
    seq: &Sequence,
    fi: usize,
    instance: &[u16],
) -> Result<()> {
    let Some(frame) = seq.frames.get(fi) else {
        return Err(Error::invalid(
            sd.scene_json(),
            format!("frames[{fi}]"),
            format!("no such frame (the scene has {})", seq.frames.len()),
        ));
    };
    let w = seq.intrinsics.width as usize;
    let want = w * seq.intrinsics.height as usize;
    if instance.len() != want {
        return Err(Error::invalid(
            sd.instance(fi),
            "size",
            format!(
                "{} pixels, but scene.json intrinsics say {}x{}",
                instance.len(),
                seq.intrinsics.width,
                seq.intrinsics.height
            ),
        ));
    }
    let counts = instance_pixels(instance, w);
    let ipath = sd.instance(fi);
    for (&id, &(n, bbox)) in &counts {
        let Some(o) = frame.object(u32::from(id)) else {
            return Err(Error::invalid(
                &ipath,
                format!("instance id {id}"),
                format!("{n} pixels carry id {id}, which frames[{fi}] does not annotate"),
            ));
        };
        if o.visible_pixels != n || o.bbox_2d != Some(bbox) {
            return Err(Error::invalid(
                sd.scene_json(),
                format!("frames[{fi}].objects[id={id}].visible_pixels/bbox_2d"),
                format!(
                    "annotation says {} px, bbox_2d {}; mask {} has {n} px, bbox {bbox:?}",
                    o.visible_pixels,
                    o.bbox_2d
                        .map_or_else(|| "none".to_string(), |b| format!("{b:?}")),
                    ipath.display()
                ),
            ));
        }
    }
    for o in &frame.objects {
        if o.visible_pixels > 0 && !counts.contains_key(&(o.instance_id as u16)) {
            return Err(Error::invalid(
                sd.scene_json(),
                format!("frames[{fi}].objects[id={}].visible_pixels", o.instance_id),
                format!(
                    "annotation says {} px, but {} has none",
                    o.visible_pixels,
                    ipath.display()
                ),
            ));
        }
    }
    Ok(())
}

fn scene_dirs(root: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(root).map_err(|e| Error::io(root, e))? {
        let e = e.map_err(|e| Error::io(root, e))?;
        let p = e.path();
        if p.is_dir() && !e.file_name().to_string_lossy().starts_with('.') {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

/// Inspects a dataset root (with `dataset.json`) or a single scene folder.
pub fn inspect(path: &Path) -> Report {
    let mut rep = Report::default();
    let dirs: Vec<PathBuf> = if is_dataset_root(path) {
        match read_dataset_index(path) {
            Ok(idx) => {
                rep.splits = Some((
                    idx.splits.train.len(),
                    idx.splits.val.len(),
                    idx.splits.test.len(),
                ));
                let listed: HashSet<&String> = idx.scenes.iter().collect();
                if let Ok(found) = scene_dirs(path) {
                    for d in found {
                        let name = d
                            .file_name()
                            .map(|n| n.to_string_lossy().into_owned())
                            .unwrap_or_default();
                        if !listed.contains(&name) {
                            rep.problems.push(Problem {
                                scene: d.clone(),
                                message: "folder is not listed in dataset.json".into(),
                            });
                        }
                    }
                }
                if idx.scenes.is_empty() {
                    rep.problems.push(Problem {
                        scene: path.into(),
                        message: "dataset.json lists no scenes".into(),
                    });
                }
                idx.scenes.iter().map(|s| path.join(s)).collect()
            }
            Err(e) => {
                rep.problems.push(Problem {
                    scene: path.into(),
                    message: e.to_string(),
                });
                Vec::new()
            }
        }
    } else if path.is_file() {
        rep.problems.push(Problem {
            scene: path.into(),
            message: "is a file; give a dataset root, a scene folder or a folder of scene folders"
                .into(),
        });
        Vec::new()
    } else if !path.exists() {
        rep.problems.push(Problem {
            scene: path.into(),
            message: "no such file or folder".into(),
        });
        Vec::new()
    } else if path.join("scene.json").exists() || !path.is_dir() {
        vec![path.to_path_buf()]
    } else {
        match scene_dirs(path) {
            Ok(d) if !d.is_empty() => d,
            Ok(_) => {
                rep.problems.push(Problem {
                    scene: path.into(),
                    message: "no dataset.json, scene.json or scene folders".into(),
                });
                Vec::new()
            }
            Err(e) => {
                rep.problems.push(Problem {
                    scene: path.into(),
                    message: e.to_string(),
                });
                Vec::new()
            }
        }
    };
    rep.scenes = dirs.len();
    for d in dirs {
        match validate_scene(&d) {
            Ok(seq) => {
                rep.valid_scenes += 1;
                rep.frames += seq.num_frames;
                for o in &seq.objects {
                    *rep.objects_per_class.entry(o.class).or_default() += 1;
                    if o.moving {
                        *rep.moving_per_class.entry(o.class).or_default() += 1;
                    }
                }
            }
            Err(e) => rep.problems.push(Problem {
                scene: d,
                message: e.to_string(),
            }),
        }
    }
    rep
}
