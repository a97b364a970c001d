//! `mot track --shapes` and `mot eval --shapes` end to end: each track's
//! fused voxel grid and mesh, scored against the objects' grids.

use std::path::Path;

use crate::mot;

fn s(p: &Path) -> &str {
    p.to_str().unwrap_or_default()
}

/// `mot eval --shapes` on `data`, the JSON report's `shapes`.
fn shape_scores(data: &Path, csv: &Path, shapes: &Path) -> anyhow::Result<serde_json::Value> {
    let json = csv.with_extension("json");
    mot(&[
        "mot",
        "eval",
        "--gt",
        s(data),
        "--pred",
        s(csv),
        "--shapes",
        s(shapes),
        "--json",
        s(&json),
    ])?;
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
    assert!(v["overall"]["mota"].is_number(), "the report's keys stay");
    Ok(v["shapes"].clone())
}

#[test]
fn track_shapes_are_written_replaced_and_scored() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let data = dir.path().join("data");
    crate::track::generate(&data, 4343)?;
    let csv = dir.path().join("t.csv");
    let shapes = dir.path().join("shapes");
    let track = |extra: &[&str], path: &Path| {
        let mut args = vec![
            "mot",
            "track",
            s(path),
            "--out",
            s(&csv),
            "--shapes",
            s(&shapes),
        ];
        args.extend_from_slice(extra);
        mot(&args)
    };

    let err = |r: anyhow::Result<std::process::ExitCode>| {
        r.err().map(|e| format!("{e:#}")).unwrap_or_default()
    };
    // Exact detections: every object's track carries its own grid.
    track(&["--oracle-noise", "none"], &data)?;
    let idx = motfront::shapes::read_shapes_index(&shapes)?;
    let rows = metrics::read_tracks(&csv)?;
    let tracks: std::collections::BTreeSet<(String, u64)> =
        rows.iter().map(|r| (r.sequence.clone(), r.id)).collect();
    let listed: std::collections::BTreeSet<(String, u64)> = idx
        .shapes
        .iter()
        .map(|e| (e.sequence.clone(), e.track_id))
        .collect();
    assert_eq!(listed, tracks, "one shape per track of the CSV");
    for e in &idx.shapes {
        let grid = motfront::io::read_voxels_npy(&shapes.join(&e.npy))?;
        assert_eq!(grid.count(), e.occupied);
        assert!(e.detections > 0 && e.occupied > 0, "{e:?}");
        let obj = std::fs::read_to_string(shapes.join(&e.obj))?;
        assert!(obj.contains(&format!("o track_{}", e.track_id)) && obj.contains("\nf "));
        // The track is its object's: the same id under exact detections
        // is not promised, so compare with the best-matching object.
        let scene = motfront::io::SceneDir::new(data.join(&e.sequence));
        let seq = scene.read_sequence()?;
        let best = seq
            .objects
            .iter()
            .map(|o| scene.read_voxels(o.instance_id))
            .collect::<Result<Vec<_>, _>>()?
            .iter()
            .filter(|g| g.data == grid.data)
            .count();
        assert!(best >= 1, "{e:?}: no object has this grid");
    }
    let sc = shape_scores(&data, &csv, &shapes)?;
    assert_eq!(sc["iou"]["overall"], 1.0, "{sc}");

    // The scene as glTF: a node per track of the scene with its
    // reconstruction, keyed at every frame at the row's pose, and the
    // camera.
    let scene0 = data.join("scene_00000");
    let glb = dir.path().join("scene.glb");
    mot(&[
        "mot",
        "export-glb",
        s(&scene0),
        "--tracks",
        s(&csv),
        "--shapes",
        s(&shapes),
        "--out",
        s(&glb),
    ])?;
    let (doc, buffers, _) = gltf::import(&glb)?;
    let ids: Vec<u64> = idx
        .shapes
        .iter()
        .filter(|e| e.sequence == "scene_00000")
        .map(|e| e.track_id)
        .collect();
    let nodes: Vec<String> = doc
        .nodes()
        .map(|n| n.name().unwrap_or("").to_string())
        .collect();
    assert_eq!(nodes.len(), ids.len() + 2, "{nodes:?}");
    assert_eq!(doc.meshes().count(), ids.len());
    assert!(nodes.last().is_some_and(|n| n == "camera"));
    let anim = doc.animations().next().expect("an animation");
    let mut checked = 0;
    for ch in anim.channels() {
        let node = ch.target().node();
        let name = node.name().unwrap_or("");
        let Some(id) = name
            .strip_prefix("track_")
            .and_then(|n| n.split(' ').next())
            .and_then(|n| n.parse::<u64>().ok())
        else {
            continue;
        };
        let r = ch.reader(|b| Some(&buffers[b.index()]));
        if let Some(gltf::animation::util::ReadOutputs::Translations(t)) = r.read_outputs() {
            let t: Vec<[f32; 3]> = t.collect();
            assert_eq!(t.len(), 25);
            for row in rows
                .iter()
                .filter(|r| r.sequence == "scene_00000" && r.id == id)
            {
                let want = row.position.map(|v| v as f32);
                assert_eq!(
                    t[row.frame as usize], want,
                    "track {id} frame {}",
                    row.frame
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 20, "{checked} rows checked");
    // Without shapes, the ground truth's boxes: one unit cube per object.
    let gt_csv = dir.path().join("gt.csv");
    mot(&["mot", "export-gt", s(&scene0), "--out", s(&gt_csv)])?;
    let gt_glb = dir.path().join("gt.glb");
    mot(&[
        "mot",
        "export-glb",
        s(&scene0),
        "--tracks",
        s(&gt_csv),
        "--out",
        s(&gt_glb),
    ])?;
    let (doc, _, _) = gltf::import(&gt_glb)?;
    let objects = metrics::read_tracks(&gt_csv)?
        .iter()
        .map(|r| r.id)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert_eq!(doc.meshes().count(), objects);
    assert!(doc.meshes().all(|m| m.primitives().all(|p| p
        .get(&gltf::Semantic::Positions)
        .is_some_and(|a| a.count() == 8))));
    // A tracks file without boxes or scales (the 7 required columns):
    // nothing to draw, an error naming the columns.
    let bare = dir.path().join("bare.csv");
    let text = std::fs::read_to_string(&gt_csv)?;
    let cut: String = text
        .lines()
        .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    std::fs::write(&bare, cut)?;
    let e = err(mot(&[
        "mot",
        "export-glb",
        s(&scene0),
        "--tracks",
        s(&bare),
        "--out",
        s(&gt_glb),
    ]));
    assert!(e.contains("sx,sy,sz") && e.contains("scale"), "{e}");
    // Not a .glb name, and a scene the file has no row of: refused.
    let bad = dir.path().join("scene.gltf");
    let e = err(mot(&[
        "mot",
        "export-glb",
        s(&scene0),
        "--tracks",
        s(&gt_csv),
        "--out",
        s(&bad),
    ]));
    assert!(e.contains(".glb"), "{e}");
    let e = err(mot(&[
        "mot",
        "export-glb",
        s(&data.join("scene_00001")),
        "--tracks",
        s(&gt_csv),
        "--out",
        s(&gt_glb),
    ]));
    assert!(e.contains("no row of sequence `scene_00001`"), "{e}");
    assert_eq!(sc["unmatched"], 0, "{sc}");
    assert_eq!(sc["iou"]["count"], sc["objects"], "{sc}");

    // Noisy detections score below 1, and a second run into the folder
    // replaces the first: a run on one scene leaves only its shapes.
    track(&[], &data)?;
    let sc = shape_scores(&data, &csv, &shapes)?;
    let iou = sc["iou"]["overall"].as_f64().unwrap_or_default();
    assert!(iou > 0.5 && iou < 1.0, "{sc}");
    let before = motfront::shapes::read_shapes_index(&shapes)?;
    let one = data.join("scene_00001");
    track(&[], &one)?;
    let after = motfront::shapes::read_shapes_index(&shapes)?;
    assert!(after.shapes.iter().all(|e| e.sequence == "scene_00001"));
    for e in before.shapes.iter().filter(|e| e.sequence == "scene_00000") {
        assert!(!shapes.join(&e.npy).exists() && !shapes.join(&e.obj).exists());
    }
    // Its emptied folder goes too; a folder holding a file of the user's
    // stays, with the file.
    assert!(!shapes.join("scene_00000").exists());
    std::fs::write(shapes.join("scene_00001").join("mine.txt"), "keep")?;
    track(&[], &data.join("scene_00000"))?;
    assert_eq!(
        std::fs::read_to_string(shapes.join("scene_00001").join("mine.txt"))?,
        "keep"
    );
    track(&[], &data)?;

    // Refused before any work: a folder of other files, one inside the
    // dataset; and scoring shapes against a ground-truth CSV.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other)?;
    std::fs::write(other.join("notes.txt"), "mine")?;
    let e = err(mot(&[
        "mot",
        "track",
        s(&data),
        "--out",
        s(&csv),
        "--shapes",
        s(&other),
    ]));
    assert!(e.contains("holds files but no shapes.json"), "{e}");
    assert_eq!(std::fs::read_to_string(other.join("notes.txt"))?, "mine");
    let inside = data.join("shapes");
    let e = err(mot(&[
        "mot",
        "track",
        s(&data),
        "--out",
        s(&csv),
        "--shapes",
        s(&inside),
    ]));
    assert!(e.contains("--shapes") && e.contains("dataset"), "{e}");
    assert!(!inside.exists());
    let e = err(mot(&[
        "mot",
        "eval",
        "--gt",
        s(&csv),
        "--pred",
        s(&csv),
        "--shapes",
        s(&shapes),
    ]));
    assert!(e.contains("voxel grids") && e.contains("--gt"), "{e}");
    // Output files inside the shapes folder, either way round: refused
    // before anything is tracked or written.
    let csv_in = shapes.join("scene_00001").join("t.csv");
    let e = err(mot(&[
        "mot",
        "track",
        s(&data),
        "--out",
        s(&csv_in),
        "--shapes",
        s(&shapes),
    ]));
    assert!(
        e.contains("--out") && e.contains("lies in the --shapes folder"),
        "{e}"
    );
    assert!(!csv_in.exists());
    let json_in = shapes.join(motfront::shapes::SHAPES_FILE);
    let index_before = std::fs::read(&json_in)?;
    let e = err(mot(&[
        "mot",
        "eval",
        "--gt",
        s(&data),
        "--pred",
        s(&csv),
        "--shapes",
        s(&shapes),
        "--json",
        s(&json_in),
    ]));
    assert!(e.contains("--json") && e.contains("--shapes"), "{e}");
    assert_eq!(std::fs::read(&json_in)?, index_before);
    // An empty path, and a folder that cannot be written, before the run.
    assert!(mot(&["mot", "track", s(&data), "--out", s(&csv), "--shapes", ""]).is_err());
    let csv2 = dir.path().join("t2.csv");
    let e = err(mot(&[
        "mot",
        "track",
        s(&data),
        "--out",
        s(&csv2),
        "--shapes",
        "/proc/mot-shapes",
    ]));
    assert!(e.contains("/proc/mot-shapes"), "{e}");
    assert!(!csv2.exists(), "nothing tracked");
    // A folder holding a scene, and a damaged index: refused, unchanged.
    let holder = dir.path().join("holder");
    crate::track::generate(&holder.join("ds"), 1)?;
    std::fs::rename(
        holder.join("ds").join("scene_00000"),
        holder.join("scene_00000"),
    )?;
    let e = err(mot(&[
        "mot",
        "track",
        s(&data),
        "--out",
        s(&csv),
        "--shapes",
        s(&holder),
    ]));
    assert!(e.contains("holds the scene or dataset"), "{e}");
    #[cfg(unix)]
    {
        // A link into a scene counts as the scene.
        let linked = dir.path().join("linked");
        std::fs::create_dir_all(&linked)?;
        std::os::unix::fs::symlink(data.join("scene_00000").join("voxels"), linked.join("s"))?;
        let e = err(mot(&[
            "mot",
            "track",
            s(&data),
            "--out",
            s(&csv),
            "--shapes",
            s(&linked),
        ]));
        assert!(e.contains("holds the scene or dataset"), "{e}");
    }
    // A model folder's files are not mixed with.
    let model = dir.path().join("model");
    std::fs::create_dir_all(&model)?;
    std::fs::write(model.join(detector::WEIGHTS_FILE), b"weights")?;
    let e = err(mot(&[
        "mot",
        "track",
        s(&data),
        "--out",
        s(&csv),
        "--shapes",
        s(&model),
    ]));
    assert!(e.contains("model folder"), "{e}");
    let damaged = dir.path().join("damaged");
    std::fs::create_dir_all(&damaged)?;
    std::fs::write(damaged.join(motfront::shapes::SHAPES_FILE), "{oops")?;
    let e = err(mot(&[
        "mot",
        "track",
        s(&data),
        "--out",
        s(&csv),
        "--shapes",
        s(&damaged),
    ]));
    assert!(e.contains("not a valid index"), "{e}");
    assert_eq!(
        std::fs::read_to_string(damaged.join(motfront::shapes::SHAPES_FILE))?,
        "{oops"
    );
    // A shapes.json naming a file that is not there names it.
    std::fs::remove_file(shapes.join(&after.shapes[0].npy))?;
    let e = err(mot(&[
        "mot",
        "eval",
        "--gt",
        s(&data),
        "--pred",
        s(&csv),
        "--shapes",
        s(&shapes),
    ]));
    assert!(
        e.contains(&after.shapes[0].npy.display().to_string()),
        "{e}"
    );
    Ok(())
}
