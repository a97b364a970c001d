//! Closed pipes: `mot eval | head` (stdout) and `mot track … 2>&1 | head
//! -1` (stderr too) must not make `mot` panic or lose its outputs.
//!
//! `println!` and `eprintln!` panic when their stream is a closed pipe, so
//! `mot` printed "failed printing to stdout: Broken pipe" and exited 101,
//! and a `mot track` whose stderr closed lost its tracks file. Here the only
//! read end of the child's stream is closed before the child starts
//! writing (it sleeps first), so its writes meet a closed pipe.

use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_ends_mot_eval_quietly_with_success() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("tracks.csv");
    std::fs::write(
        &csv,
        "sequence,frame,id,class,x,y,z\ns0,0,1,chair,0.5,1,0\ns0,1,1,chair,0.5,1,0\n",
    )
    .unwrap();
    let mut child = Command::new("sh")
        .arg("-c")
        .arg("sleep 0.5; exec \"$0\" eval --gt \"$1\" --pred \"$1\"")
        .arg(env!("CARGO_BIN_EXE_mot"))
        .arg(&csv)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(stderr.is_empty(), "{stderr}");
}

#[test]
fn a_closed_stderr_loses_only_the_notes() {
    // Rows of a sequence the ground truth lacks: `mot eval` notes them on
    // stderr, which is closed here; the report on stdout must be whole.
    let dir = tempfile::tempdir().unwrap();
    let (gt, pred) = (dir.path().join("gt.csv"), dir.path().join("pred.csv"));
    std::fs::write(&gt, "sequence,frame,id,class,x,y,z\ns0,0,1,chair,0.5,1,0\n").unwrap();
    std::fs::write(
        &pred,
        "sequence,frame,id,class,x,y,z\ns0,0,1,chair,0.5,1,0\ns1,0,1,chair,0.5,1,0\n",
    )
    .unwrap();
    let mut child = Command::new("sh")
        .arg("-c")
        .arg("sleep 0.5; exec \"$0\" eval --gt \"$1\" --pred \"$2\"")
        .arg(env!("CARGO_BIN_EXE_mot"))
        .arg(&gt)
        .arg(&pred)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stderr.take());
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{:?}: {stdout}", out.status);
    assert!(stdout.contains("MOTA"), "{stdout}");
}
