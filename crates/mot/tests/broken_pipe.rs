//! Closed pipes: `mot eval | head` (stdout) and `mot track … 2>&1 | head
//! -1` (stderr too) must not make `mot` panic or lose its outputs.
//!
//! `println!` and `eprintln!` panic when their stream is a closed pipe, so
//! `mot` printed "failed printing to stdout: Broken pipe" and exited 101,
//! and a `mot track` whose stderr closed lost its tracks file. Here the only
//! read end of the child's stream is closed before the child starts
//! writing (it sleeps first), so its writes meet a closed pipe.

use std::path::Path;
use std::process::{Command, Output, Stdio};

/// Which of the child's streams is closed before it writes.
enum Closed {
    Stdout,
    Stderr,
}

/// `mot ARGS`, started half a second late with one of its streams
/// closed, and what it did.
fn mot_with_closed(args: &[&std::ffi::OsStr], closed: Closed) -> Output {
    let mut child = Command::new("sh")
        .arg("-c")
        .arg("sleep 0.5; exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_mot"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sh starts");
    match closed {
        Closed::Stdout => drop(child.stdout.take()),
        Closed::Stderr => drop(child.stderr.take()),
    }
    child.wait_with_output().expect("mot runs")
}

/// `mot eval --gt gt --pred pred [--json json]` with a stream closed.
fn eval_with_closed(gt: &Path, pred: &Path, json: Option<&Path>, closed: Closed) -> Output {
    let mut args = vec![
        "eval".as_ref(),
        "--gt".as_ref(),
        gt.as_os_str(),
        "--pred".as_ref(),
        pred.as_os_str(),
    ];
    if let Some(j) = json {
        args.extend(["--json".as_ref(), j.as_os_str()]);
    }
    mot_with_closed(&args, closed)
}

#[test]
fn a_closed_stdout_ends_mot_eval_quietly_with_success() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("tracks.csv");
    std::fs::write(
        &csv,
        "sequence,frame,id,class,x,y,z\ns0,0,1,chair,0.5,1,0\ns0,1,1,chair,0.5,1,0\n",
    )
    .unwrap();
    let json = dir.path().join("report.json");
    let out = eval_with_closed(&csv, &csv, Some(&json), Closed::Stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(stderr.is_empty(), "{stderr}");
    // The report file is written before the report is printed.
    let report = std::fs::read_to_string(&json).unwrap();
    assert!(report.contains("\"mota\""), "{report}");
}

#[test]
fn a_closed_stdout_keeps_the_exit_code_of_an_invalid_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    let out = mot_with_closed(&["inspect".as_ref(), missing.as_os_str()], Closed::Stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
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
    let out = eval_with_closed(&gt, &pred, None, Closed::Stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{:?}: {stdout}", out.status);
    assert!(stdout.contains("MOTA"), "{stdout}");
}
