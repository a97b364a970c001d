//! `mot eval-detector` end to end: the shipped detector scored on 2
//! freshly generated scenes, with and without the paper's κ filter.

use clap::Parser;

fn run(args: &[&str]) -> anyhow::Result<std::process::ExitCode> {
    let mut all = vec!["mot", "eval-detector"];
    all.extend_from_slice(args);
    mot::run(mot::Cli::try_parse_from(&all)?)
}

fn read_json(path: &std::path::Path) -> anyhow::Result<serde_json::Value> {
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

#[test]
fn the_detector_is_scored_and_the_kappa_filter_only_drops_false_positives() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("data");
    crate::track::generate(&root, 5252)?;
    let data = root.to_str().unwrap_or_default();
    let (plain, kappa) = (dir.path().join("plain.json"), dir.path().join("kappa.json"));
    let base = ["--data", data, "--max-frames", "4", "--frame-stride", "6"];
    let with = |extra: &[&'static str], out: &std::path::Path| -> anyhow::Result<()> {
        let mut a: Vec<&str> = base.to_vec();
        a.extend_from_slice(extra);
        a.extend_from_slice(&["--json", out.to_str().unwrap_or_default()]);
        assert_eq!(run(&a)?, std::process::ExitCode::SUCCESS);
        Ok(())
    };
    with(&[], &plain)?;
    with(&["--paper-kappa-filter", "0.35", "--no-pose"], &kappa)?;
    let (p, k) = (read_json(&plain)?, read_json(&kappa)?);
    assert_eq!(p["paper_kappa_filter"], serde_json::Value::Null);
    assert_eq!(k["paper_kappa_filter"], 0.35);
    assert_eq!(p["score_threshold"], 0.35);
    assert_eq!(p["rescorer"], true);
    let (pm, km) = (&p["metrics"], &k["metrics"]);
    let f = |v: &serde_json::Value, key: &str| v[key].as_f64().unwrap_or(f64::NAN);
    assert_eq!(f(pm, "frames"), 4.0);
    assert!(f(pm, "gt_objects") > 0.0);
    // The shipped detector on fresh scenes: floors far below its measured
    // figures (docs/detector.md), well above chance.
    assert!(f(pm, "recall50_visible") > 0.3, "{pm}");
    let iou = f(pm, "voxel_iou");
    assert!(iou > 0.1 && iou <= 1.0, "{pm}");
    assert!(pm["pose_10deg_10cm"].is_number(), "{pm}");
    // κ keeps every true positive (IoU ≥ 0.5 ≥ κ with its object) and
    // drops only false positives: recall and voxel IoU stay, AP cannot
    // fall, and the pose figures were skipped.
    assert!(f(km, "detections") <= f(pm, "detections"));
    assert_eq!(f(km, "recall50_visible"), f(pm, "recall50_visible"));
    assert_eq!(f(km, "voxel_iou"), iou);
    assert!(
        f(km, "box_ap50") >= f(pm, "box_ap50") - 1e-12,
        "{km} vs {pm}"
    );
    assert_eq!(km["pose_10deg_10cm"], serde_json::Value::Null);
    // --as-tracked: mot track's detector settings.
    let tracked = dir.path().join("tracked.json");
    with(&["--as-tracked", "--no-pose"], &tracked)?;
    let t = read_json(&tracked)?;
    assert_eq!(t["as_tracked"], true);
    assert_eq!(t["rescorer"], false);
    assert_eq!(t["score_threshold"].as_f64().map(|v| v as f32), Some(0.65));
    assert_eq!(t["proposals"][1], 100);
    assert!(f(&t["metrics"], "detections") <= f(pm, "detections"));
    Ok(())
}

#[test]
fn eval_detector_reports_bad_input_clearly() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let missing = dir.path().join("nothing-here");
    let err = run(&["--data", missing.to_str().unwrap_or_default()]).expect_err("no dataset");
    assert!(err.to_string().contains("nothing-here"), "{err:#}");
    let err = run(&["--data", ".", "--paper-kappa-filter", "1.5"]).expect_err("bad κ");
    assert!(err.to_string().contains("--paper-kappa-filter"), "{err:#}");
    // Nothing was written on failure.
    assert_eq!(std::fs::read_dir(dir.path())?.count(), 0);
    Ok(())
}
