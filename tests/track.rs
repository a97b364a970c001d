//! `mot track` end to end: generate 2 scenes, track them with every
//! tracker, evaluate against ground truth.

use clap::Parser;

fn generate(root: &std::path::Path, seed: u64) -> anyhow::Result<()> {
    let mut opts = motfront_gen::dataset::GenerateOptions::new(root, 2, seed);
    opts.quiet = true;
    let cfg = motfront_gen::config::GenConfig::default();
    motfront_gen::dataset::generate(
        &cfg,
        &motfront_gen::assets::AssetLibrary::procedural(),
        &opts,
    )?;
    Ok(())
}

fn track_and_eval(
    root: &std::path::Path,
    extra: &[&str],
    out: &std::path::Path,
) -> anyhow::Result<metrics::Summary> {
    let mut args = vec![
        "mot",
        "track",
        root.to_str().unwrap_or_default(),
        "--out",
        out.to_str().unwrap_or_default(),
    ];
    args.extend_from_slice(extra);
    let code = mot::run(mot::Cli::try_parse_from(&args)?)?;
    assert_eq!(code, std::process::ExitCode::SUCCESS);
    let pred = metrics::read_tracks(out)?;
    let gt = metrics::gt_from_dataset(root, None)?;
    Ok(metrics::evaluate(&gt, &pred, &metrics::EvalConfig::default())?.overall)
}

/// Occlusions an object comes back from: visible again more than
/// `min_gap` frames after its last sighting.
fn gaps(root: &std::path::Path, min_gap: usize) -> anyhow::Result<u64> {
    let idx = motfront::io::read_dataset_index(root)?;
    let mut n = 0;
    for name in &idx.scenes {
        let seq = motfront::io::SceneDir::new(root.join(name)).read_sequence()?;
        for o in &seq.objects {
            let mut last: Option<usize> = None;
            for f in &seq.frames {
                if f.object(o.instance_id).is_some_and(|s| s.visible) {
                    if last.is_some_and(|l| f.index - l > min_gap) {
                        n += 1;
                    }
                    last = Some(f.index);
                }
            }
        }
    }
    Ok(n)
}

#[test]
fn exact_oracle_detections_are_tracked_and_graph_beats_l2_under_noise() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("data");
    generate(&root, 4242)?;
    let out = dir.path().join("tracks.csv");
    // graph, l2 and kalman bridge gaps of up to 4 frames, f2f none.
    for (tracker, reach) in [("graph", 4), ("l2", 4), ("kalman", 4), ("f2f", 1)] {
        let s = track_and_eval(
            &root,
            &["--tracker", tracker, "--oracle-noise", "none"],
            &out,
        )?;
        assert!(s.counts.gt > 0);
        assert_eq!(
            (s.counts.misses, s.counts.false_positives),
            (0, 0),
            "{tracker}"
        );
        // An object hidden for longer than the tracker's reach comes back
        // with a new id (one switch); without such occlusions MOTA is 1.
        let long = gaps(&root, reach)?;
        assert!(
            s.counts.id_switches <= long,
            "{tracker}: {:?}, {long} long occlusions",
            s.counts
        );
        if long == 0 {
            assert_eq!(s.mota, 1.0, "{tracker}");
        }
        // The CSV carries the pose and score columns.
        let rows = metrics::read_tracks(&out)?;
        assert!(
            rows.iter()
                .all(|r| r.rotation.is_some() && r.score.is_some()),
            "{tracker}"
        );
    }
    let g = track_and_eval(&root, &["--tracker", "graph", "--oracle-seed", "3"], &out)?;
    let l2 = track_and_eval(&root, &["--tracker", "l2", "--oracle-seed", "3"], &out)?;
    assert!(g.mota >= l2.mota, "graph {} < l2 {}", g.mota, l2.mota);
    Ok(())
}

#[test]
fn track_reports_bad_input_clearly() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("t.csv");
    let args = [
        "mot",
        "track",
        dir.path().to_str().unwrap_or_default(),
        "--out",
        out.to_str().unwrap_or_default(),
    ];
    let e = mot::run(mot::Cli::try_parse_from(args)?).unwrap_err();
    assert!(format!("{e:#}").contains("neither a dataset root"), "{e:#}");
    let args = ["mot", "track", "x", "--tracker", "nope", "--out", "t.csv"];
    let e = mot::run(mot::Cli::try_parse_from(args)?).unwrap_err();
    assert!(format!("{e:#}").contains("unknown tracker"), "{e:#}");
    Ok(())
}
