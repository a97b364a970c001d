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

/// `--out -` is refused instead of generating into a folder named `-`.
#[test]
fn a_dash_is_not_a_dataset_folder() {
    let dir = tempfile::tempdir().unwrap();
    for cmd in ["generate", "sample"] {
        let out = Command::new(env!("CARGO_BIN_EXE_motfront-gen"))
            .args([cmd, "--out", "-", "--scenes", "1"])
            .current_dir(dir.path())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{cmd}: {stderr}");
        assert!(
            stderr.contains("cannot be standard output"),
            "{cmd}: {stderr}"
        );
        assert!(!dir.path().join("-").exists());
    }
}

/// The `scene.json` files under `root` (one per complete scene).
#[cfg(unix)]
fn complete_scenes(root: &std::path::Path) -> usize {
    fn walk(p: &std::path::Path, n: &mut usize) {
        for e in std::fs::read_dir(p).into_iter().flatten().flatten() {
            let path = e.path();
            if path.is_dir() {
                walk(&path, n);
            } else if path.file_name().is_some_and(|f| f == "scene.json") {
                *n += 1;
            }
        }
    }
    let mut n = 0;
    walk(root, &mut n);
    n
}

/// `motfront-gen generate` on one thread, its stderr read line by line.
#[cfg(unix)]
fn spawn_generate(
    out: &std::path::Path,
    scenes: usize,
) -> (std::process::Child, std::sync::mpsc::Receiver<String>) {
    use std::io::BufRead;
    let mut child = Command::new(env!("CARGO_BIN_EXE_motfront-gen"))
        .args(["generate", "--threads", "1", "--seed", "5", "--scenes"])
        .arg(scenes.to_string())
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("motfront-gen starts");
    let (tx, rx) = std::sync::mpsc::channel();
    let err = child.stderr.take().expect("stderr is piped");
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

#[cfg(unix)]
fn kill(signal: &str, child: &std::process::Child) {
    let ok = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(ok.success(), "kill {signal}");
}

/// Waits until `root` holds a complete scene.
#[cfg(unix)]
fn wait_for_a_scene(root: &std::path::Path) {
    let t0 = std::time::Instant::now();
    while complete_scenes(root) == 0 {
        assert!(t0.elapsed().as_secs() < 120, "no scene was generated");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// SIGTERM (what `timeout` and job schedulers send) stops a run the way
/// Ctrl-C does: the scene in progress is finished, the run exits with code
/// 130, and running it again completes the same dataset, byte for byte,
/// as a run that was never stopped.
#[cfg(unix)]
#[test]
fn sigterm_stops_after_the_scene_in_progress_and_the_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (out, whole) = (dir.path().join("stopped"), dir.path().join("whole"));
    let (mut child, lines) = spawn_generate(&out, 4);
    wait_for_a_scene(&out);
    kill("-TERM", &child);
    let status = child.wait().unwrap();
    let stderr: Vec<String> = lines.iter().collect();
    let stderr = stderr.join("\n");
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("stopping after the scenes in progress"),
        "{stderr}"
    );
    assert!(stderr.contains("interrupted: "), "{stderr}");
    let kept = complete_scenes(&out);
    assert!((1..4).contains(&kept), "{kept} scenes: {stderr}");
    assert!(!out.join("dataset.json").exists());

    for root in [&out, &whole] {
        let (mut child, lines) = spawn_generate(root, 4);
        let status = child.wait().unwrap();
        let stderr: Vec<String> = lines.iter().collect();
        assert!(status.success(), "{}", stderr.join("\n"));
    }
    let files = |root: &std::path::Path| {
        let mut v = Vec::new();
        let mut stack = vec![root.to_path_buf()];
        while let Some(p) = stack.pop() {
            for e in std::fs::read_dir(&p).unwrap().flatten() {
                let path = e.path();
                if path.is_dir() {
                    stack.push(path);
                } else {
                    let rel = path.strip_prefix(root).unwrap().to_path_buf();
                    v.push((rel, std::fs::read(&path).unwrap()));
                }
            }
        }
        v.sort();
        v
    };
    let (a, b) = (files(&out), files(&whole));
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for (fa, fb) in a.iter().zip(&b) {
        assert!(fa.1 == fb.1, "{} differs", fa.0.display());
    }
}

/// A second Ctrl-C does not wait for the scene in progress: the process
/// quits at once with code 130, and says so.
#[cfg(unix)]
#[test]
fn a_second_ctrl_c_quits_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let (mut child, lines) = spawn_generate(&out, 4);
    wait_for_a_scene(&out);
    kill("-INT", &child);
    let mut seen = Vec::new();
    for line in lines.iter() {
        let first = line.contains("stopping after the scenes in progress");
        seen.push(line);
        if first {
            break;
        }
    }
    kill("-INT", &child);
    let status = child.wait().unwrap();
    seen.extend(lines.iter());
    let stderr = seen.join("\n");
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("quitting now"), "{stderr}");
    assert!(!stderr.contains("interrupted: "), "{stderr}");
}
