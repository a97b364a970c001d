//! `mot overlay`: a tracks CSV drawn onto a scene's RGB frames, to look at
//! what a tracker did (on a capture without ground truth, the only check).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use metrics::TrackRecord;
use motfront::draw::{palette, project_segment, Canvas};
use motfront::io::{encode_rgb8, read_rgb8, write_atomic, SceneDir};
use motfront::{Camera, Pose};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

/// Segments closer to the camera than this (metres) are cut off.
const NEAR: f64 = 0.05;

/// Arguments of `mot overlay`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A scene folder (generated, or imported with `mot import`)
    pub scene: PathBuf,
    /// The tracks CSV to draw: `mot track`'s output, or `mot export-gt`'s
    /// ground truth. Only the rows of this scene's sequence are drawn. `-`
    /// reads it from standard input
    #[arg(long)]
    pub tracks: PathBuf,
    /// The folder for the drawn frames, `NNNN.png` by frame index: not a
    /// scene folder, a dataset or a folder of scene folders, nor inside one
    /// (a folder that holds a dataset further down is fine)
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    pub out: PathBuf,
    /// Frames of centre trail drawn behind each track (0 for none)
    #[arg(long, default_value_t = 10)]
    pub trail: usize,
    /// Draw every Nth frame
    #[arg(long, default_value_t = 1, value_parser = crate::at_least_one)]
    pub stride: usize,
    /// What each box's label says (next to its centre, in its colour); with
    /// `none` the frame index in the top-left corner goes too
    #[arg(long, value_enum, default_value = "class")]
    pub label: Label,
    /// Size of the labels' glyphs: pixels per cell of their 3×5 grid
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub text_scale: u32,
    /// Also draw the scene's ground truth, its annotated objects' boxes in
    /// dark grey under the tracks', for a side-by-side look at what a tracker
    /// missed (a generated scene; an imported capture has none)
    #[arg(long)]
    pub gt: bool,
    /// Also draw each track's reconstruction from this `mot track --shapes`
    /// folder: the centres of its shape's surface voxels, placed by each
    /// row's pose (position, rotation and scale), as dots blended half
    /// and half with the image in the track's colour, under the boxes
    #[arg(long, value_parser = motfront::io::parse_input_folder_arg)]
    pub shapes: Option<PathBuf>,
}

/// What a box's label says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Label {
    /// No labels, and no frame index.
    None,
    /// The track id.
    Id,
    /// The track id and the class.
    Class,
    /// The track id, the class and the score (rows without one: as `class`).
    Score,
}

/// The colour of ground-truth boxes (`--gt`): a dark grey, which stands out
/// on the light walls of generated rooms (a light grey did not).
const GT_COLOUR: [u8; 3] = [64, 64, 64];

/// The label of a row.
fn label(r: &TrackRecord, what: Label) -> Option<String> {
    match what {
        Label::None => None,
        Label::Id => Some(r.id.to_string()),
        Label::Class => Some(format!("{} {}", r.id, r.class)),
        Label::Score => Some(match r.score {
            Some(s) => format!("{} {} {s:.2}", r.id, r.class),
            None => format!("{} {}", r.id, r.class),
        }),
    }
}

/// The 12 edges of a box of [`motfront::geometry::box_corners`]: the
/// corner pairs that differ in one sign.
fn edges() -> impl Iterator<Item = (usize, usize)> {
    (0..8usize).flat_map(|k| {
        [1usize, 2, 4]
            .into_iter()
            .filter(move |b| k & b == 0)
            .map(move |b| (k, k | b))
    })
}

/// The box of a row, in world coordinates: its extent when the CSV has
/// one (ground truth, and `mot track`'s rows), else the NOCS cube of its
/// scale (side = the longest side). `None` without either.
fn corners(r: &TrackRecord) -> Option<[[f64; 3]; 8]> {
    let rot = r.unit_rotation();
    let t = Vector3::from(r.position);
    let (pose, half) = match (r.extent, r.scale) {
        (Some(e), _) => (Pose::new(t, rot, 1.0), Vector3::from(e) * 0.5),
        (None, Some(s)) => (Pose::new(t, rot, s), Vector3::repeat(0.5)),
        (None, None) => return None,
    };
    Some(motfront::geometry::box_corners(&pose, &half))
}

/// How one frame is drawn.
struct Style<'a> {
    trail: usize,
    label: Label,
    text_scale: i64,
    /// Each track's surface voxel centres in NOCS (`--shapes`).
    shapes: &'a BTreeMap<u64, Vec<Point3<f64>>>,
}

/// The centres of the surface voxels of `g` in NOCS: the occupied voxels
/// with an empty 6-neighbour or on the grid's border.
fn surface_points(g: &motfront::VoxelGrid) -> Vec<Point3<f64>> {
    let n = motfront::VOXEL_RES;
    let occ = |i: usize, j: usize, k: usize, d: [isize; 3]| {
        g.occupied(i as isize + d[0], j as isize + d[1], k as isize + d[2])
    };
    let dirs = [
        [1, 0, 0],
        [-1, 0, 0],
        [0, 1, 0],
        [0, -1, 0],
        [0, 0, 1],
        [0, 0, -1],
    ];
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if g.get(i, j, k) && dirs.iter().any(|&d| !occ(i, j, k, d)) {
                    out.push(Point3::new(
                        motfront::VoxelGrid::center(i),
                        motfront::VoxelGrid::center(j),
                        motfront::VoxelGrid::center(k),
                    ));
                }
            }
        }
    }
    out
}

/// Draws the shape `pts` (NOCS) of row `r`, placed by its pose, as dots
/// blended half and half with the image in colour `c`. Nothing without a
/// scale (a ground-truth row).
fn draw_shape(
    canvas: &mut Canvas<'_>,
    cam: &Camera,
    r: &TrackRecord,
    pts: &[Point3<f64>],
    c: [u8; 3],
) {
    let Some(s) = r.scale else { return };
    let pose = Pose::new(Vector3::from(r.position), r.unit_rotation(), s);
    let k = &cam.intrinsics;
    for p in pts {
        let w = pose.transform_point(p);
        let pc = cam.cam_to_world.inverse_transform_point(&w);
        let Some((u, v, _)) = k.project(&pc) else {
            continue;
        };
        if !(u.is_finite() && v.is_finite()) || -pc.z < NEAR {
            continue;
        }
        let (x, y) = (u.round(), v.round());
        if x < 0.0 || y < 0.0 {
            continue;
        }
        let old = canvas.get(x as usize, y as usize);
        let mix: [u8; 3] =
            std::array::from_fn(|i| ((u16::from(old[i]) + u16::from(c[i])) / 2) as u8);
        canvas.put(x as i64, y as i64, mix);
    }
}

/// Draws the box of a row in colour `c`.
fn draw_box(canvas: &mut Canvas<'_>, cam: &Camera, r: &TrackRecord, c: [u8; 3]) {
    if let Some(cs) = corners(r) {
        let cs = cs.map(|p| cam.cam_to_world.inverse_transform_point(&Point3::from(p)));
        for (a, b) in edges() {
            if let Some((pa, pb)) = project_segment(&cam.intrinsics, &cs[a], &cs[b], NEAR) {
                canvas.line(pa, pb, c);
            }
        }
    }
}

/// Draws one frame: its ground-truth boxes (`gt`, may be empty), then its
/// rows with the trails of their tracks, then (over every box) their
/// labels and the frame index.
fn draw_frame(
    canvas: &mut Canvas<'_>,
    cam: &Camera,
    (gt, rows): (&[&TrackRecord], &[&TrackRecord]),
    centres: &BTreeMap<u64, BTreeMap<u32, [f64; 3]>>,
    frame: u32,
    style: &Style,
) {
    let k = &cam.intrinsics;
    let to_cam = |p: [f64; 3]| cam.cam_to_world.inverse_transform_point(&Point3::from(p));
    for r in gt {
        draw_box(canvas, cam, r, GT_COLOUR);
    }
    for r in rows {
        if let Some(pts) = style.shapes.get(&r.id) {
            draw_shape(canvas, cam, r, pts, palette(r.id));
        }
    }
    let mut labels = Vec::new();
    for r in rows {
        let c = palette(r.id);
        draw_box(canvas, cam, r, c);
        if let Some(track) = centres.get(&r.id) {
            let from = frame.saturating_sub(style.trail as u32);
            let pts: Vec<Point3<f64>> =
                track.range(from..=frame).map(|(_, p)| to_cam(*p)).collect();
            for w in pts.windows(2) {
                if let Some((pa, pb)) = project_segment(k, &w[0], &w[1], NEAR) {
                    canvas.line(pa, pb, c);
                }
            }
        }
        if let Some((u, v, _)) = k.project(&to_cam(r.position)) {
            if u.is_finite() && v.is_finite() {
                let (u, v) = (u.clamp(-1e6, 1e6) as i64, v.clamp(-1e6, 1e6) as i64);
                canvas.fill(u - 1, v - 1, u + 2, v + 2, c);
                if let Some(t) = label(r, style.label) {
                    labels.push((u, v, t, c));
                }
            }
        }
    }
    let s = style.text_scale;
    for (u, v, t, c) in labels {
        canvas.text(u + 3, v - 4 * s, &t, s, c);
    }
    if style.label != Label::None {
        canvas.text(0, 0, &format!("frame {frame}"), s, [255, 255, 255]);
    }
}

/// The surface points of the shapes in `dir` of sequence `name`'s tracks
/// (`tracks`, by id): an error when the folder has none of them.
fn read_shapes(
    dir: &std::path::Path,
    name: &str,
    tracks: &BTreeMap<u64, BTreeMap<u32, [f64; 3]>>,
    rows: &[&TrackRecord],
) -> anyhow::Result<BTreeMap<u64, Vec<Point3<f64>>>> {
    let (idx, grids) = crate::shapes::read_grids(dir, |e| {
        e.sequence == name && tracks.contains_key(&e.track_id)
    })?;
    let out: BTreeMap<u64, Vec<Point3<f64>>> = grids
        .iter()
        .map(|((_, id), g)| (*id, surface_points(g)))
        .collect();
    let listed = crate::shapes::index_classes(&idx);
    let drawn = crate::shapes::track_classes(rows.iter().copied());
    let only = [name.to_string()].into_iter().collect();
    if let Some(n) = crate::shapes::mismatch_note(dir, &listed, &drawn, &only) {
        errln!("{n}");
    }
    if out.is_empty() {
        anyhow::bail!(
            "--shapes {}: no shape of the tracks of `{name}` drawn here (its shapes.json lists {})",
            dir.display(),
            crate::count(idx.shapes.len(), "shape")
        );
    }
    Ok(out)
}

/// Runs `mot overlay`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    if motfront::io::is_dataset_root(&a.scene) || !a.scene.join("scene.json").is_file() {
        anyhow::bail!(
            "{}: not a scene folder (no scene.json); overlay draws one scene at a time, so give \
             one of its scene folders",
            a.scene.display()
        );
    }
    let sd = SceneDir::new(&a.scene);
    let seq = sd
        .read_sequence()
        .with_context(|| format!("reading {}", a.scene.display()))?;
    motfront::validate::check_scene_name(&a.scene, &seq)?;
    // The drawn frames go into a folder of their own: not a scene, a
    // dataset or a folder of scenes, whose files they would mix with.
    if a.out.exists() && !a.out.is_dir() {
        anyhow::bail!(
            "--out {} is a file; give a folder for the drawn frames",
            a.out.display()
        );
    }
    if crate::check_output_folder("--out", &a.out).is_err()
        || std::fs::read_dir(&a.out).is_ok_and(|d| {
            d.filter_map(|e| e.ok())
                .any(|e| e.path().join("scene.json").is_file())
        })
    {
        anyhow::bail!(
            "--out {} lies in or holds a scene or dataset, whose files the drawn frames would \
             mix with or overwrite; give a folder of its own",
            a.out.display()
        );
    }
    let all = crate::read_tracks(&a.tracks)?;
    let rows: Vec<&TrackRecord> = all.iter().filter(|r| r.sequence == seq.name).collect();
    if rows.is_empty() {
        let names: std::collections::BTreeSet<&str> =
            all.iter().map(|r| r.sequence.as_str()).collect();
        anyhow::bail!(
            "{}: no row of sequence `{}` (the scene's name); the file has {}",
            crate::shown_in(&a.tracks),
            seq.name,
            if names.is_empty() {
                "no rows".to_string()
            } else {
                format!(
                    "{}: {}",
                    crate::count(names.len(), "sequence"),
                    names.into_iter().take(5).collect::<Vec<_>>().join(", ")
                )
            }
        );
    }
    if let Some(r) = rows.iter().find(|r| r.frame as usize >= seq.num_frames) {
        anyhow::bail!(
            "{}: a row of `{}` is in frame {}, but the scene has {} (0 to {})",
            crate::shown_in(&a.tracks),
            seq.name,
            r.frame,
            crate::count(seq.num_frames, "frame"),
            seq.num_frames - 1
        );
    }
    let mut by_frame: BTreeMap<u32, Vec<&TrackRecord>> = BTreeMap::new();
    let mut centres: BTreeMap<u64, BTreeMap<u32, [f64; 3]>> = BTreeMap::new();
    for r in &rows {
        by_frame.entry(r.frame).or_default().push(r);
        centres.entry(r.id).or_default().insert(r.frame, r.position);
    }
    let gt_rows = if a.gt {
        let gt = metrics::gt_from_sequence(&seq);
        if gt.is_empty() {
            anyhow::bail!(
                "--gt: {} annotates no visible object in any frame (an imported capture has no \
                 ground truth), so there is none to draw",
                a.scene.display()
            );
        }
        gt
    } else {
        Vec::new()
    };
    let mut gt_by_frame: BTreeMap<u32, Vec<&TrackRecord>> = BTreeMap::new();
    for r in &gt_rows {
        gt_by_frame.entry(r.frame).or_default().push(r);
    }
    let shapes = match &a.shapes {
        Some(d) => read_shapes(d, &seq.name, &centres, &rows)?,
        None => BTreeMap::new(),
    };
    let style = Style {
        trail: a.trail,
        label: a.label,
        text_scale: i64::from(a.text_scale),
        shapes: &shapes,
    };
    let frames: Vec<usize> = (0..seq.num_frames).step_by(a.stride).collect();
    // Every frame's image exists before any is drawn, so that a missing
    // one does not leave a partial set behind.
    if let Some(p) = frames.iter().map(|&f| sd.rgb(f)).find(|p| !p.is_file()) {
        anyhow::bail!("{}: no such frame image", p.display());
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let stale = std::fs::read_dir(&a.out)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| {
                    let n = e.file_name().to_string_lossy().into_owned();
                    n.strip_suffix(".png")
                        .and_then(|s| s.parse::<usize>().ok())
                        .is_some_and(|i| i >= seq.num_frames || i % a.stride != 0)
                })
                .count()
        })
        .unwrap_or(0);
    if stale > 0 {
        errln!(
            "note: {} holds {} this run does not draw (an earlier run with another --stride or \
             scene?)",
            a.out.display(),
            crate::count(stale, "frame image")
        );
    }
    // The frames are drawn into a staging folder inside --out and moved
    // into place only once every one is drawn, so a failed run leaves the
    // frames of an earlier one as they were.
    let staging = tempfile::Builder::new()
        .prefix(".overlay-")
        .tempdir_in(&a.out)
        .with_context(|| format!("creating a staging folder in {}", a.out.display()))?;
    let drawn: Vec<anyhow::Result<usize>> = frames
        .par_iter()
        .map(|&fi| {
            let p = sd.rgb(fi);
            let (w, h, mut px) = read_rgb8(&p)?;
            let cam = seq.camera(fi)?;
            if (w, h) != (cam.intrinsics.width, cam.intrinsics.height) {
                anyhow::bail!(
                    "{}: {w}x{h}, but scene.json says {}x{}",
                    p.display(),
                    cam.intrinsics.width,
                    cam.intrinsics.height
                );
            }
            let here = by_frame.get(&(fi as u32)).map_or(&[][..], Vec::as_slice);
            let gt_here = gt_by_frame.get(&(fi as u32)).map_or(&[][..], Vec::as_slice);
            let mut canvas = Canvas::new(w, h, &mut px).context("image buffer")?;
            draw_frame(
                &mut canvas,
                &cam,
                (gt_here, here),
                &centres,
                fi as u32,
                &style,
            );
            let out = staging.path().join(format!("{fi:04}.png"));
            write_atomic(&out, &encode_rgb8(&out, w, h, &px)?)?;
            Ok(here.len())
        })
        .collect();
    let mut boxes = 0;
    let mut first_err = None;
    for d in drawn {
        match d {
            Ok(n) => boxes += n,
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    if let Some(e) = first_err {
        return Err(e);
    }
    for &fi in &frames {
        let name = format!("{fi:04}.png");
        std::fs::rename(staging.path().join(&name), a.out.join(&name))
            .with_context(|| format!("moving {name} into {}", a.out.display()))?;
    }
    let gt_note = if a.gt {
        let drawn: usize = frames
            .iter()
            .map(|&f| gt_by_frame.get(&(f as u32)).map_or(0, Vec::len))
            .sum();
        let boxes = if drawn == 1 { "box" } else { "boxes" };
        format!(" and {drawn} ground-truth {boxes} in dark grey")
    } else {
        String::new()
    };
    outln!(
        "drew {} of {} ({}){gt_note} on {} -> {}",
        crate::count(boxes, "row"),
        crate::count(centres.len(), "track"),
        seq.name,
        crate::count(frames.len(), "frame"),
        a.out.display()
    )?;
    Ok(ExitCode::SUCCESS)
}
