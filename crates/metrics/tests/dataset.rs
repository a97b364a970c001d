//! Ground truth from a generated dataset.

use metrics::{evaluate, gt_from_dataset, EvalConfig};

#[test]
fn ground_truth_from_dataset_root_and_scene() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let seqs = motfront::fixture::write_tiny_dataset(dir.path(), 2, 3)?;
    let gt = gt_from_dataset(dir.path(), None)?;
    let visible: usize = seqs
        .iter()
        .flat_map(|s| &s.frames)
        .flat_map(|f| &f.objects)
        .filter(|o| o.visible)
        .count();
    assert!(visible > 0);
    assert_eq!(gt.len(), visible);
    for r in &gt {
        let seq = seqs.iter().find(|s| s.name == r.sequence).unwrap();
        let o = seq.frames[r.frame as usize].object(r.id as u32).unwrap();
        assert_eq!(r.position, o.location);
        assert_eq!(r.rotation, Some(o.rotation));
        assert_eq!(r.extent, Some(o.extent));
        assert_eq!(r.class, o.class);
    }
    // The ground truth evaluated against itself is perfect.
    let rep = evaluate(&gt, &gt, &EvalConfig::default())?;
    assert_eq!(rep.overall.mota, 1.0);
    // One scene folder alone.
    let one = gt_from_dataset(&dir.path().join(&seqs[0].name), None)?;
    assert!(one.iter().all(|r| r.sequence == seqs[0].name) && !one.is_empty());
    assert!(gt_from_dataset(dir.path(), Some("bogus")).is_err());
    // A folder that is neither (scene folders without dataset.json, say)
    // is named as such, not as a missing scene.json.
    std::fs::create_dir_all(dir.path().join("nothing"))?;
    let e = gt_from_dataset(&dir.path().join("nothing"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("neither a dataset root"), "{e}");
    // A path that does not exist is named as missing.
    let e = gt_from_dataset(&dir.path().join("missing"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing") && e.contains("No such file"), "{e}");
    // A folder of scene folders without dataset.json (imported captures
    // gathered in one folder) is its scenes.
    let caps = dir.path().join("caps");
    std::fs::create_dir_all(&caps)?;
    for s in &seqs {
        std::fs::rename(dir.path().join(&s.name), caps.join(&s.name))?;
    }
    assert_eq!(gt_from_dataset(&caps, None)?, gt);
    assert!(gt_from_dataset(&caps, Some("test")).is_err());
    for s in &seqs {
        std::fs::rename(caps.join(&s.name), dir.path().join(&s.name))?;
    }
    // A copied scene folder has the same name as its original: refused.
    let copy = dir.path().join("copy");
    for sub in ["a", "b"] {
        std::fs::create_dir_all(copy.join(sub))?;
        std::fs::copy(
            dir.path().join(&seqs[0].name).join("scene.json"),
            copy.join(sub).join("scene.json"),
        )?;
    }
    let e = metrics::dataset_ground_truth(&copy, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("is also the name of the scene in") && e.contains("scene.json"),
        "{e}"
    );
    // A renamed one is blamed, wherever it comes in the order: here
    // `a` (holding the scene named after the other folder) comes first.
    let renamed = dir.path().join("renamed");
    for sub in ["a", seqs[0].name.as_str()] {
        std::fs::create_dir_all(renamed.join(sub))?;
        std::fs::copy(
            dir.path().join(&seqs[0].name).join("scene.json"),
            renamed.join(sub).join("scene.json"),
        )?;
    }
    let e = metrics::dataset_ground_truth(&renamed, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!(
            "{}: field",
            renamed.join("a").join("scene.json").display()
        )),
        "{e}"
    );
    let (records, names) = metrics::dataset_ground_truth(dir.path(), None)?;
    assert_eq!(records, gt);
    assert_eq!(
        names,
        seqs.iter()
            .map(|s| metrics::GtSequence {
                name: s.name.clone(),
                num_frames: s.num_frames,
                dir: dir.path().join(&s.name),
            })
            .collect::<Vec<_>>()
    );
    Ok(())
}
