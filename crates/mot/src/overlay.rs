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
use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};
use rayon::prelude::*;

/// Segments closer to the camera than this (metres) are cut off.
const NEAR: f64 = 0.05;

/// Arguments of `mot overlay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A scene folder (generated, or imported with `mot import`)
    pub scene: PathBuf,
    /// The tracks CSV to draw: `mot track`'s output, or `mot export-gt`'s
    /// ground truth. Only the rows of this scene's sequence are drawn
    #[arg(long)]
    pub tracks: PathBuf,
    /// The folder for the drawn frames, `NNNN.png` by frame index (not in
    /// or above a scene or dataset folder)
    #[arg(long)]
    pub out: PathBuf,
    /// Frames of centre trail drawn behind each track (0 for none)
    #[arg(long, default_value_t = 10)]
    pub trail: usize,
    /// Draw every Nth frame
    #[arg(long, default_value_t = 1, value_parser = crate::at_least_one)]
    pub stride: usize,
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
    let rot = r
        .rotation
        .map_or_else(UnitQuaternion::identity, |[w, x, y, z]| {
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
        });
    let t = Vector3::from(r.position);
    let (pose, half) = match (r.extent, r.scale) {
        (Some(e), _) => (Pose::new(t, rot, 1.0), Vector3::from(e) * 0.5),
        (None, Some(s)) => (Pose::new(t, rot, s), Vector3::repeat(0.5)),
        (None, None) => return None,
    };
    Some(motfront::geometry::box_corners(&pose, &half))
}

/// Draws the rows of one frame, with the trails of their tracks.
fn draw_frame(
    canvas: &mut Canvas<'_>,
    cam: &Camera,
    rows: &[&TrackRecord],
    centres: &BTreeMap<u64, BTreeMap<u32, [f64; 3]>>,
    frame: u32,
    trail: usize,
) {
    let k = &cam.intrinsics;
    let to_cam = |p: [f64; 3]| cam.cam_to_world.inverse_transform_point(&Point3::from(p));
    for r in rows {
        let c = palette(r.id);
        if let Some(cs) = corners(r) {
            let cs = cs.map(to_cam);
            for (a, b) in edges() {
                if let Some((pa, pb)) = project_segment(k, &cs[a], &cs[b], NEAR) {
                    canvas.line(pa, pb, c);
                }
            }
        }
        if let Some(track) = centres.get(&r.id) {
            let from = frame.saturating_sub(trail as u32);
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
                canvas.number(u + 3, v - 8, r.id, 2, c);
            }
        }
    }
}

/// `path` made absolute with its symbolic links resolved, for a path that
/// may not exist yet: its nearest existing ancestor canonicalized, then the
/// rest. `None` when no ancestor resolves.
fn resolved(path: &std::path::Path) -> Option<PathBuf> {
    let mut rest = Vec::new();
    let mut p = path;
    loop {
        if let Ok(c) = p.canonicalize() {
            return Some(rest.iter().rev().fold(c, |acc: PathBuf, n| acc.join(n)));
        }
        rest.push(p.file_name()?.to_os_string());
        p = p
            .parent()
            .filter(|q| !q.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."));
    }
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
    let inside_scene = resolved(&a.out).is_some_and(|out| {
        out.ancestors()
            .any(|p| p.join("scene.json").is_file() || motfront::io::is_dataset_root(p))
    });
    if inside_scene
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
    let all = metrics::read_tracks(&a.tracks)?;
    let rows: Vec<&TrackRecord> = all.iter().filter(|r| r.sequence == seq.name).collect();
    if rows.is_empty() {
        let names: std::collections::BTreeSet<&str> =
            all.iter().map(|r| r.sequence.as_str()).collect();
        anyhow::bail!(
            "{}: no row of sequence `{}` (the scene's name); the file has {}",
            a.tracks.display(),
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
            a.tracks.display(),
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
        eprintln!(
            "note: {} holds {} this run does not draw (an earlier run with another --stride or \
             scene?)",
            a.out.display(),
            crate::count(stale, "frame image")
        );
    }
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
            let mut canvas = Canvas::new(w, h, &mut px).context("image buffer")?;
            draw_frame(&mut canvas, &cam, here, &centres, fi as u32, a.trail);
            let out = a.out.join(format!("{fi:04}.png"));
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
        // No partial set: the frames this run drew go again.
        for &fi in &frames {
            let _ = std::fs::remove_file(a.out.join(format!("{fi:04}.png")));
        }
        return Err(e);
    }
    println!(
        "drew {} of {} ({}) on {} -> {}",
        crate::count(boxes, "row"),
        crate::count(centres.len(), "track"),
        seq.name,
        crate::count(frames.len(), "frame"),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
