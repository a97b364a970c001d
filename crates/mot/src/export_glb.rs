//! `mot export-glb`: a tracked scene as one animated binary glTF, for a
//! 3D viewer (Blender, three.js, any glTF viewer): each track's
//! reconstruction (or its box) moving frame by frame, and the camera.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use metrics::TrackRecord;
use motfront::glb::{encode_glb, AnimatedCamera, AnimatedMesh, GlbScene, Mesh, Trs};
use motfront::io::{write_atomic, SceneDir};

/// Arguments of `mot export-glb`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A scene folder (generated, or imported with `mot import`): its
    /// camera path, and the sequence whose rows are exported
    pub scene: PathBuf,
    /// The tracks CSV (`mot track`'s output, or `mot export-gt`'s ground
    /// truth); `-` reads it from standard input
    #[arg(long)]
    pub tracks: PathBuf,
    /// A `mot track --shapes` folder: each track's reconstruction is its
    /// mesh (rows without a `scale` are hidden). Without it, and for a
    /// track it has no shape of (or an empty one), each row's box is: the
    /// unit cube scaled by `sx,sy,sz`, else the NOCS cube of side `scale`
    #[arg(long, value_parser = motfront::io::parse_input_folder_arg)]
    pub shapes: Option<PathBuf>,
    /// Frames per second of the animation (frame f is shown at f / fps s)
    #[arg(long, default_value_t = 10.0, value_parser = crate::positive_finite)]
    pub fps: f64,
    /// The output file (`.glb`)
    #[arg(long)]
    pub out: PathBuf,
}

/// sRGB 8-bit to linear, glTF's colour space for factors.
fn linear(c: [u8; 3]) -> [f32; 4] {
    let l = |v: u8| {
        let s = f32::from(v) / 255.0;
        if s <= 0.04045 {
            s / 12.92
        } else {
            ((s + 0.055) / 1.055).powf(2.4)
        }
    };
    [l(c[0]), l(c[1]), l(c[2]), 1.0]
}

/// The row's rotation, glTF's `[x, y, z, w]` (identity without one).
fn rotation(r: &TrackRecord) -> [f64; 4] {
    let q = r.unit_rotation();
    [q.i, q.j, q.k, q.w]
}

/// Runs `mot export-glb`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    if !a
        .out
        .extension()
        .is_some_and(|x| x.eq_ignore_ascii_case("glb"))
    {
        anyhow::bail!(
            "--out {}: the file is binary glTF; give a .glb file name",
            a.out.display()
        );
    }
    if !a.scene.exists() {
        anyhow::bail!("{}: no such scene folder", a.scene.display());
    }
    if motfront::io::is_dataset_root(&a.scene) || !a.scene.join("scene.json").is_file() {
        anyhow::bail!(
            "{}: not a scene folder (no scene.json); export-glb exports one scene at a time",
            a.scene.display()
        );
    }
    crate::check_output_file("--out", &a.out, &[&a.tracks])?;
    if let Some(d) = &a.shapes {
        crate::shapes::refuse_inside("--out", &a.out, d)?;
    }
    let sd = SceneDir::new(&a.scene);
    let seq = sd
        .read_sequence()
        .with_context(|| format!("reading {}", a.scene.display()))?;
    motfront::validate::check_scene_name(&a.scene, &seq)?;
    let all = crate::read_tracks(&a.tracks)?;
    let mut tracks: BTreeMap<u64, Vec<&TrackRecord>> = BTreeMap::new();
    for r in all.iter().filter(|r| r.sequence == seq.name) {
        if r.frame as usize >= seq.num_frames {
            anyhow::bail!(
                "{}: a row of `{}` is in frame {}, but the scene has {}",
                crate::shown_in(&a.tracks),
                seq.name,
                r.frame,
                crate::count(seq.num_frames, "frame")
            );
        }
        tracks.entry(r.id).or_default().push(r);
    }
    if tracks.is_empty() {
        anyhow::bail!(
            "{}: no row of sequence `{}` (the scene's name)",
            crate::shown_in(&a.tracks),
            seq.name
        );
    }
    // Each shaped track's surface, in NOCS units.
    let mut shapes: BTreeMap<u64, Mesh> = BTreeMap::new();
    let mut empty = 0usize;
    if let Some(dir) = &a.shapes {
        let (idx, grids) = crate::shapes::read_grids(dir, |e| {
            e.sequence == seq.name && tracks.contains_key(&e.track_id)
        })?;
        for ((_, id), g) in grids {
            let s = motfront::shapes::voxel_surface(&g);
            if s.quads.is_empty() {
                // An empty grid: the track is drawn as its box.
                empty += 1;
                continue;
            }
            let pos = s.vertices.iter().map(|v| v.map(|x| x as f32)).collect();
            shapes.insert(id, Mesh::from_quads(pos, &s.quads));
        }
        if shapes.is_empty() && empty == 0 {
            anyhow::bail!(
                "--shapes {}: no shape of the tracks of `{}`",
                dir.display(),
                seq.name
            );
        }
        let listed = crate::shapes::index_classes(&idx);
        let here = crate::shapes::track_classes(tracks.values().flatten().copied());
        let only = [seq.name.clone()].into_iter().collect();
        if let Some(n) = crate::shapes::mismatch_note(dir, &listed, &here, &only) {
            errln!("{n}");
        }
    }
    let (mut meshes, mut boxes, mut skipped, mut unscaled) = (0usize, 0usize, 0usize, 0usize);
    let mut objects = Vec::new();
    for (&id, rows) in &tracks {
        // The shape (NOCS units) is placed by each row's scale (a row
        // without one is hidden); else the box: the unit cube scaled by
        // the row's extent, or the NOCS cube of its scale.
        let shape = shapes
            .get(&id)
            .filter(|_| rows.iter().any(|r| r.scale.is_some()));
        let uses_shape = shape.is_some();
        unscaled += usize::from(shapes.contains_key(&id) && !uses_shape);
        let mut frames = vec![None; seq.num_frames];
        for r in rows {
            let scale = if uses_shape {
                r.scale.map(|s| [s; 3])
            } else {
                r.extent.or(r.scale.map(|s| [s; 3]))
            };
            frames[r.frame as usize] = scale.map(|scale| Trs {
                translation: r.position,
                rotation: rotation(r),
                scale,
            });
        }
        if frames.iter().all(Option::is_none) {
            skipped += 1;
            continue;
        }
        let mesh = match shape {
            Some(m) if uses_shape => {
                meshes += 1;
                m.clone()
            }
            _ => {
                boxes += 1;
                Mesh::unit_cube()
            }
        };
        let class = rows.first().map_or("", |r| r.class.name());
        objects.push(AnimatedMesh {
            name: format!("track_{id} {class}"),
            mesh,
            colour: linear(motfront::draw::palette(id)),
            frames,
        });
    }
    if objects.is_empty() {
        anyhow::bail!(
            "{}: none of the {} of `{}` has a box (columns sx,sy,sz) or a scale (column scale), \
             so there is nothing to draw",
            crate::shown_in(&a.tracks),
            crate::count(tracks.len(), "track"),
            seq.name
        );
    }
    if unscaled > 0 {
        errln!(
            "note: {} with a shape in --shapes {} drawn as boxes: their rows have no `scale` \
             (the column mot track writes), which places a shape",
            crate::count(unscaled, "track"),
            a.shapes
                .as_deref()
                .map_or_else(String::new, |d| d.display().to_string())
        );
    }
    let k = seq.intrinsics;
    let camera = (0..seq.num_frames)
        .map(|f| {
            let c = seq.camera(f)?.cam_to_world;
            let q = c.rotation;
            Ok(Trs {
                translation: c.translation.vector.into(),
                rotation: [q.i, q.j, q.k, q.w],
                scale: [1.0; 3],
            })
        })
        .collect::<motfront::Result<Vec<_>>>()
        .with_context(|| format!("the camera poses of {}", a.scene.display()))?;
    let scene = GlbScene {
        name: seq.name.clone(),
        fps: a.fps,
        num_frames: seq.num_frames,
        objects,
        camera: Some(AnimatedCamera {
            yfov: 2.0 * (f64::from(k.height) / (2.0 * k.fy)).atan(),
            // The field of view's width over its height (fx and fy may
            // differ).
            aspect_ratio: f64::from(k.width) * k.fy / (f64::from(k.height) * k.fx),
            frames: camera,
        }),
    };
    let bytes = encode_glb(&scene).with_context(|| format!("encoding {}", a.out.display()))?;
    write_atomic(&a.out, &bytes).with_context(|| format!("writing {}", a.out.display()))?;
    outln!(
        "{} of `{}` ({} as reconstructions, {} as boxes{}{}), the camera and {} at {} frames/s -> {}",
        crate::count(meshes + boxes, "track"),
        seq.name,
        meshes,
        boxes,
        if empty > 0 {
            format!(", {empty} of them for an empty shape")
        } else {
            String::new()
        },
        if skipped > 0 {
            format!("; {skipped} without a box or shape left out")
        } else {
            String::new()
        },
        crate::count(seq.num_frames, "frame"),
        a.fps,
        a.out.display()
    )?;
    Ok(ExitCode::SUCCESS)
}
