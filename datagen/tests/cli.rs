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

/// Generates `scenes` two-frame scenes of `seed` into `root`.
fn small_dataset(root: &std::path::Path, scenes: usize, seed: u64) {
    let mut opts = motfront_gen::dataset::GenerateOptions::new(root, scenes, seed);
    opts.quiet = true;
    let cfg = motfront_gen::config::GenConfig {
        num_frames: 2,
        ..Default::default()
    };
    motfront_gen::dataset::generate(
        &cfg,
        &motfront_gen::assets::AssetLibrary::procedural(),
        &opts,
    )
    .expect("the dataset generates");
}

fn gen(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_motfront-gen"))
        .args(args)
        .output()
        .expect("motfront-gen runs")
}

/// No subcommand writes into a scene folder: `preview --out` there would
/// replace a frame, and `generate`/`sample --out` a scene folder would nest
/// a dataset that tracking then finds instead of the scene.
#[test]
fn outputs_inside_a_scene_folder_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    small_dataset(&root, 1, 3);
    let scene = root.join("scene_00000");
    let frame = scene.join("rgb").join("0000.png");
    let before = std::fs::read(&frame).unwrap();
    let o = gen(&[
        "preview".as_ref(),
        scene.as_os_str(),
        "--out".as_ref(),
        frame.as_os_str(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("lies in the scene folder"), "{err}");
    assert_eq!(std::fs::read(&frame).unwrap(), before);
    // A dataset root is not a scene.
    let o = gen(&[
        "preview".as_ref(),
        root.as_os_str(),
        "--out".as_ref(),
        dir.path().join("x.png").as_os_str(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("is a dataset root"),
        "{err}"
    );
    // Beside the scenes of a dataset root is fine.
    let sheet = root.join("sheet.png");
    let o = gen(&[
        "preview".as_ref(),
        scene.as_os_str(),
        "--out".as_ref(),
        sheet.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    for (cmd, out) in [
        ("generate", scene.clone()),
        ("generate", scene.join("nested")),
        ("sample", scene.clone()),
    ] {
        let o = gen(&[
            cmd.as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
            "--scenes".as_ref(),
            "1".as_ref(),
            "--quiet".as_ref(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{cmd} {}: {err}", out.display());
        assert!(err.contains("is or lies in the scene folder"), "{err}");
        assert!(!scene.join("dataset.json").exists());
        assert!(!scene.join("scene_00000").exists());
        assert!(!scene.join("nested").exists());
    }
}

/// `index` refuses what `generate` refuses (another tool's dataset.json,
/// complete scenes past --scenes, scenes of two seeds), and names the
/// scenes it leaves out.
#[test]
fn index_refuses_what_generate_refuses_and_names_what_it_leaves_out() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    small_dataset(&root, 3, 4);
    let index = |scenes: &str| {
        let o = gen(&[
            "index".as_ref(),
            "--out".as_ref(),
            root.as_os_str(),
            "--scenes".as_ref(),
            scenes.as_ref(),
        ]);
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let json = root.join("dataset.json");
    let good = std::fs::read(&json).unwrap();

    // Another tool's file named dataset.json is not replaced.
    std::fs::write(&json, "{\"hello\": 1}").unwrap();
    let (ok, err) = index("3");
    assert!(!ok && err.contains("is not a dataset index"), "{err}");
    assert_eq!(std::fs::read(&json).unwrap(), b"{\"hello\": 1}");
    std::fs::write(&json, &good).unwrap();

    // A smaller --scenes would drop complete scenes from the index.
    let (ok, err) = index("2");
    assert!(!ok && err.contains("beyond --scenes 2"), "{err}");
    assert_eq!(std::fs::read(&json).unwrap(), good);

    // A scene of another seed is not merged in.
    let other = dir.path().join("other");
    small_dataset(&other, 2, 5);
    let third = root.join("scene_00001");
    std::fs::remove_dir_all(&third).unwrap();
    std::fs::rename(other.join("scene_00001"), &third).unwrap();
    let (ok, err) = index("3");
    assert!(
        !ok && err.contains("seed 5") && err.contains("scene_00001"),
        "{err}"
    );
    assert_eq!(std::fs::read(&json).unwrap(), good);

    // A scene.json cut short is named, and the scene left out.
    std::fs::write(third.join("scene.json"), "{\"name\": ").unwrap();
    let (ok, err) = index("3");
    assert!(ok, "{err}");
    assert!(
        err.contains("left out") && err.contains("scene_00001"),
        "{err}"
    );
    assert!(err.contains("lists 2 of 3 scenes"), "{err}");
}
