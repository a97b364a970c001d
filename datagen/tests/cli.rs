//! `motfront-gen config | head`: a reader that stops early must not make
//! the generator panic (`print!` does on a closed pipe). The only read end
//! of the child's stdout is closed before the child writes (it sleeps
//! first).

use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_ends_config_quietly_with_success() {
    let mut child = Command::new("sh")
        .arg("-c")
        .arg("sleep 0.5; exec \"$0\" config")
        .arg(env!("CARGO_BIN_EXE_motfront-gen"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(stderr.is_empty(), "{stderr}");
}
