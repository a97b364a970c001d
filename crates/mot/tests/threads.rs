//! The same input gives byte-identical output whatever the thread count:
//! the detector's pass (backbone bands, per-RoI heads, pose fits) and
//! the tracker, run as a user runs them, with `RAYON_NUM_THREADS` set.

use std::path::Path;
use std::process::Command;

fn mot(threads: usize, args: &[&str]) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_mot"))
        .args(args)
        .env("RAYON_NUM_THREADS", threads.to_string())
        .output()
        .expect("mot runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{threads} threads: {stderr}");
    out.stdout
}

#[test]
fn model_detections_tracks_and_scores_do_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let mut opts = motfront_gen::dataset::GenerateOptions::new(&root, 1, 6161);
    opts.quiet = true;
    // 8 frames: enough detections to compare, and a fast test.
    motfront_gen::dataset::generate(
        &motfront_gen::config::GenConfig {
            num_frames: 8,
            ..Default::default()
        },
        &motfront_gen::assets::AssetLibrary::procedural(),
        &opts,
    )
    .unwrap();
    let scene = root.join("scene_00000");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let track = |t| {
        mot(
            t,
            &["track", &s(&scene), "--detections", "model", "--out", "-"],
        )
    };
    let one = track(1);
    assert!(
        one.iter().filter(|&&b| b == b'\n').count() > 10,
        "too few track rows to compare:\n{}",
        String::from_utf8_lossy(&one)
    );
    assert!(one == track(3), "the tracks differ between 1 and 3 threads");

    // eval-detector's report: AP, voxel IoU, NOCS error and both pose fits.
    let eval = |t| {
        mot(
            t,
            &[
                "eval-detector",
                "--data",
                &s(&scene),
                "--max-frames",
                "5",
                "--json",
                "-",
            ],
        )
    };
    let one = eval(1);
    assert!(!one.is_empty());
    assert!(
        one == eval(3),
        "the detector's scores differ between 1 and 3 threads"
    );
}
