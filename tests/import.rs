//! `mot import` end to end: a generated scene written out as a TUM RGB-D
//! capture (640×480, 16-bit depth at 5000 per metre, OpenCV camera poses in
//! a −Y-up world, timestamps to pair), imported back and tracked with the
//! detector. The import must recover the scene's camera, images and poses,
//! and the tracks must score as well as on the generated scene.

use std::fmt::Write as _;
use std::path::Path;

use crate::mot;
use motfront::import::{to_scene_camera, CameraAxes, Distortion, UpAxis};
use motfront::io::{encode_gray16, encode_rgb8, write_atomic, SceneDir};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Writes `scene` as a TUM folder at twice its resolution (each pixel
/// repeated 2×2). Returns the intrinsics of the 640×480 camera.
fn write_tum(scene: &Path, tum: &Path) -> anyhow::Result<[f64; 4]> {
    let sd = SceneDir::new(scene);
    let seq = sd.read_sequence()?;
    let k = seq.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    // The input world is −Y-up; OpenCV camera axes.
    let world_in = UnitQuaternion::from(UpAxis::NegY.to_z_up()).inverse();
    let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let (mut rgb_txt, mut depth_txt, mut gt_txt) = (
        String::from("# color images\n"),
        String::from("# depth maps\n"),
        String::from("# timestamp tx ty tz qx qy qz qw\n"),
    );
    // A colour frame before the depth stream starts: left out by the pairing.
    writeln!(rgb_txt, "99.900000 rgb/early.png")?;
    for fi in 0..seq.num_frames {
        let (rgb, depth) = sd.read_rgbd(&seq, fi)?;
        let mut rgb2 = vec![0u8; 12 * w * h];
        let mut depth2 = vec![0u16; 4 * w * h];
        for y in 0..2 * h {
            for x in 0..2 * w {
                let (i, o) = ((y / 2) * w + x / 2, y * 2 * w + x);
                rgb2[3 * o..3 * o + 3].copy_from_slice(&rgb[3 * i..3 * i + 3]);
                depth2[o] = (f64::from(depth[i]) * 5000.0).round() as u16;
            }
        }
        let t = 100.0 + fi as f64 / 30.0;
        let (rp, dp) = (
            tum.join(format!("rgb/{fi}.png")),
            tum.join(format!("depth/{fi}.png")),
        );
        write_atomic(&rp, &encode_rgb8(&rp, 2 * w as u32, 2 * h as u32, &rgb2)?)?;
        write_atomic(
            &dp,
            &encode_gray16(&dp, 2 * w as u32, 2 * h as u32, &depth2)?,
        )?;
        writeln!(rgb_txt, "{t:.6} rgb/{fi}.png")?;
        writeln!(depth_txt, "{:.6} depth/{fi}.png", t + 0.004)?;
        let cam = seq.camera(fi)?.cam_to_world;
        let pose = Isometry3::from_parts(Translation3::identity(), world_in)
            * cam
            * Isometry3::from_parts(Translation3::identity(), flip);
        // Two poses bracketing the frame's time: it is interpolated.
        for dt in [-0.005, 0.005] {
            let (p, q) = (pose.translation.vector, pose.rotation.coords);
            writeln!(
                gt_txt,
                "{:.6} {:.9} {:.9} {:.9} {:.12} {:.12} {:.12} {:.12}",
                t + dt,
                p.x,
                p.y,
                p.z,
                q.x,
                q.y,
                q.z,
                q.w
            )?;
        }
    }
    std::fs::write(tum.join("rgb.txt"), rgb_txt)?;
    std::fs::write(tum.join("depth.txt"), depth_txt)?;
    std::fs::write(tum.join("groundtruth.txt"), gt_txt)?;
    Ok([2.0 * k.fx, 2.0 * k.fy, 2.0 * k.cx + 0.5, 2.0 * k.cy + 0.5])
}

#[test]
fn a_tum_capture_imports_and_tracks_like_the_generated_scene() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("data");
    crate::track::generate(&root, 6262)?;
    let scene = root.join("scene_00000");
    let tum = dir.path().join("tum");
    let k = write_tum(&scene, &tum)?;
    let out = dir.path().join("imported").join("scene_00000");
    let (tum_s, out_s) = (tum.to_string_lossy(), out.to_string_lossy());
    let ks = format!("{},{},{},{}", k[0], k[1], k[2], k[3]);
    let args = [
        "mot",
        "import",
        "--tum",
        &tum_s,
        "--intrinsics",
        &ks,
        "--up",
        "-y",
        "--out",
        &out_s,
    ];
    assert_eq!(mot(&args)?, std::process::ExitCode::SUCCESS);
    // A second import into the same folder is refused.
    let e = mot(&args).unwrap_err().to_string();
    assert!(e.contains("--overwrite"), "{e}");
    // associate.py's output, run as `associate.py depth.txt rgb.txt` and
    // so listing depth first, in reverse time order: the same pairs, read
    // as colour and depth by their images, give the same scene.
    let assoc = tum.join("associations.txt");
    let n = SceneDir::new(&scene).read_sequence()?.num_frames;
    let lines: Vec<String> = (0..n)
        .rev()
        .map(|fi| {
            let t = 100.0 + fi as f64 / 30.0;
            format!("{:.6} depth/{fi}.png {t:.6} rgb/{fi}.png", t + 0.004)
        })
        .collect();
    std::fs::write(&assoc, lines.join("\n") + "\n")?;
    let out2 = dir.path().join("imported2").join("scene_00000");
    let (a_s, out2_s) = (assoc.to_string_lossy(), out2.to_string_lossy());
    let mut args2 = args.to_vec();
    args2.truncate(args2.len() - 1);
    args2.extend([out2_s.as_ref(), "--associations", a_s.as_ref()]);
    assert_eq!(mot(&args2)?, std::process::ExitCode::SUCCESS);
    for sub in ["rgb", "depth"] {
        let names = |d: &Path| -> anyhow::Result<Vec<String>> {
            let mut v: Vec<String> = std::fs::read_dir(d.join(sub))?
                .map(|e| Ok(e?.file_name().to_string_lossy().into_owned()))
                .collect::<anyhow::Result<_>>()?;
            v.sort();
            Ok(v)
        };
        assert_eq!(names(&out)?, names(&out2)?);
        for n in names(&out)? {
            let (x, y) = (out.join(sub).join(&n), out2.join(sub).join(&n));
            assert!(std::fs::read(&x)? == std::fs::read(&y)?, "{sub}/{n}");
        }
    }
    let (s1, s2) = (
        SceneDir::new(&out).read_sequence()?,
        SceneDir::new(&out2).read_sequence()?,
    );
    for fi in 0..s1.num_frames {
        assert_eq!(s1.camera(fi)?.cam_to_world, s2.camera(fi)?.cam_to_world);
    }
    // The imported scene validates and equals the generated one.
    assert_eq!(
        mot(&["mot", "inspect", &out_s])?,
        std::process::ExitCode::SUCCESS
    );
    let (a, b) = (SceneDir::new(&scene), SceneDir::new(&out));
    let (sa, sb) = (a.read_sequence()?, b.read_sequence()?);
    assert_eq!(sb.num_frames, sa.num_frames);
    assert!(sb.objects.is_empty());
    let (ka, kb) = (sa.intrinsics, sb.intrinsics);
    for (x, y) in [
        (ka.fx, kb.fx),
        (ka.fy, kb.fy),
        (ka.cx, kb.cx),
        (ka.cy, kb.cy),
    ] {
        assert!((x - y).abs() < 1e-9, "{ka:?} {kb:?}");
    }
    assert_eq!((ka.width, ka.height), (kb.width, kb.height));
    for fi in 0..sa.num_frames {
        let (ca, cb) = (sa.camera(fi)?.cam_to_world, sb.camera(fi)?.cam_to_world);
        let d = (ca.to_homogeneous() - cb.to_homogeneous()).abs().max();
        assert!(d < 1e-8, "frame {fi}: camera differs by {d}");
        let ((ra, da), (rb, db)) = (a.read_rgbd(&sa, fi)?, b.read_rgbd(&sb, fi)?);
        assert_eq!(ra, rb, "frame {fi}: RGB");
        assert!(da
            .iter()
            .zip(&db)
            .all(|(x, y)| (x - y).abs() <= 1.0e-4 + 1e-6));
    }
    // An import has no ground truth to export.
    let gt_csv = dir.path().join("none.csv");
    let e = mot(&[
        "mot",
        "export-gt",
        &out_s,
        "--out",
        &gt_csv.to_string_lossy(),
    ])
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("no visible annotated object") && !gt_csv.exists(),
        "{e}"
    );
    // The conversion of the poses is what `to_scene_camera` documents.
    let c = to_scene_camera(&Isometry3::identity(), CameraAxes::OpenCv, UpAxis::PosZ);
    assert!((c.rotation * Vector3::z() + Vector3::z()).norm() < 1e-12);

    // Tracking the import scores as tracking the generated scene does.
    let gt = metrics::gt_from_dataset(&scene, None)?;
    let mut mota = Vec::new();
    for (path, csv) in [(&scene, "gen.csv"), (&out, "imp.csv")] {
        let csv = dir.path().join(csv);
        let (p, c) = (path.to_string_lossy(), csv.to_string_lossy());
        let args = ["mot", "track", &p, "--detections", "model", "--out", &c];
        assert_eq!(mot(&args)?, std::process::ExitCode::SUCCESS);
        let pred = metrics::read_tracks(&csv)?;
        let s = metrics::evaluate(&gt, &pred, &metrics::EvalConfig::default())?.overall;
        eprintln!("{}: {:?}, MOTA {:.3}", path.display(), s.counts, s.mota);
        assert!(s.recall > 0.3, "recall {}", s.recall);
        mota.push(s.mota);
    }
    assert!((mota[0] - mota[1]).abs() < 0.05, "MOTA {mota:?}");
    Ok(())
}

/// Hidden entries of `dir` (staging folders left behind would show here).
fn hidden(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with('.'))
                .collect()
        })
        .unwrap_or_default()
}

/// Writes frame `i` of a flat-coloured capture: RGB `w×h`, depth `dw×dh`
/// in millimetres.
fn write_frame(
    rgb: &Path,
    depth: &Path,
    i: usize,
    (w, h): (u32, u32),
    (dw, dh): (u32, u32),
) -> anyhow::Result<()> {
    let n = (w * h) as usize;
    let p = rgb.join(format!("{i}.png"));
    write_atomic(&p, &encode_rgb8(&p, w, h, &vec![(10 * i) as u8; 3 * n])?)?;
    let p = depth.join(format!("{i}.png"));
    write_atomic(
        &p,
        &encode_gray16(&p, dw, dh, &vec![1500; (dw * dh) as usize])?,
    )?;
    Ok(())
}

/// `mot import --rgb RGB --depth DEPTH --intrinsics K --out OUT EXTRA...`.
fn import_folders(
    rgb: &Path,
    depth: &Path,
    k: &str,
    out: &str,
    extra: &[&str],
) -> anyhow::Result<std::process::ExitCode> {
    let (r, d) = (rgb.to_string_lossy(), depth.to_string_lossy());
    let mut args = vec![
        "mot",
        "import",
        "--rgb",
        &r,
        "--depth",
        &d,
        "--intrinsics",
        k,
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    mot(&args)
}

#[test]
fn folders_import_in_numeric_order_with_their_poses() -> anyhow::Result<()> {
    // ScanNet's layout: unpadded names, colour larger than depth, a pose
    // folder with a lost frame.
    let dir = tempfile::tempdir()?;
    let (rgb, depth, pose) = (
        dir.path().join("color"),
        dir.path().join("depth"),
        dir.path().join("pose"),
    );
    std::fs::create_dir_all(&pose)?;
    for i in 0..12 {
        write_frame(&rgb, &depth, i, (64, 48), (32, 24))?;
        let text = if i == 5 {
            "-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n"
                .to_string()
        } else {
            format!("1 0 0 {i}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
        };
        std::fs::write(pose.join(format!("{i}.txt")), text)?;
    }
    let out = dir.path().join("scans").join("scene0000_00");
    let (p, o) = (pose.to_string_lossy(), out.to_string_lossy());
    let run = |extra: &[&str]| {
        let mut flags = vec!["--poses", &p, "--size", "32x24"];
        flags.extend_from_slice(extra);
        import_folders(&rgb, &depth, "60,60,31.5,23.5", &o, &flags)
    };
    assert_eq!(run(&[])?, std::process::ExitCode::SUCCESS);
    let sd = SceneDir::new(&out);
    let seq = sd.read_sequence()?;
    // 11 frames (frame 5's pose is lost), in numeric order: frame k's
    // camera sits at x = its source index, and its colour is 10 × it.
    assert_eq!(seq.num_frames, 11);
    let src: Vec<usize> = (0..12).filter(|&i| i != 5).collect();
    for (k, &i) in src.iter().enumerate() {
        let c = seq.camera(k)?.cam_to_world;
        assert!(
            (c.translation.vector.x - i as f64).abs() < 1e-12,
            "frame {k}"
        );
        let (rgb_k, depth_k) = sd.read_rgbd(&seq, k)?;
        assert!(rgb_k.iter().all(|&v| usize::from(v) == 10 * i));
        assert!(depth_k.iter().all(|&v| (v - 1.5).abs() < 1e-6));
        let name = seq.description["frames"][k]["rgb"]
            .as_str()
            .unwrap_or_default();
        assert!(
            name.ends_with(&format!("color/{i}.png")) && Path::new(name).is_absolute(),
            "{name}"
        );
    }
    // --overwrite replaces it (every 2nd frame now), leaving no staging folder.
    assert_eq!(
        run(&["--overwrite", "--stride", "2"])?,
        std::process::ExitCode::SUCCESS
    );
    assert_eq!(sd.read_sequence()?.num_frames, 6);
    assert!(
        hidden(out.parent().unwrap()).is_empty(),
        "{:?}",
        hidden(out.parent().unwrap())
    );
    // A file of the user's in the folder stops --overwrite, and is kept.
    std::fs::write(out.join("notes.txt"), "mine")?;
    let e = run(&["--overwrite"]).unwrap_err().to_string();
    assert!(e.contains("notes.txt"), "{e}");
    assert!(out.join("notes.txt").exists() && sd.read_sequence()?.num_frames == 6);
    std::fs::remove_file(out.join("notes.txt"))?;
    // An extra, differently named file in each folder would shift every
    // later pair: refused.
    write_frame(&rgb, &depth, 99, (64, 48), (32, 24))?;
    std::fs::rename(depth.join("99.png"), depth.join("100.png"))?;
    std::fs::copy(pose.join("0.txt"), pose.join("99.txt"))?;
    let e = run(&["--overwrite"]).unwrap_err().to_string();
    assert!(
        e.contains("99.png") && e.contains("100.png") && e.contains("names differ"),
        "{e}"
    );
    assert!(hidden(out.parent().unwrap()).is_empty());
    Ok(())
}

#[test]
fn import_reports_bad_captures_clearly() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (rgb, depth) = (dir.path().join("rgb"), dir.path().join("depth"));
    let out = dir.path().join("scene");
    let run_to = |o: &str, k: &str, extra: &[&str]| import_folders(&rgb, &depth, k, o, extra);
    let out_s = out.to_string_lossy().to_string();
    let run = |extra: &[&str]| run_to(&out_s, "60,60,15.5,11.5", extra);
    // Two frames of 32×24, depth in millimetres.
    for i in 0..2 {
        write_frame(&rgb, &depth, i, (32, 24), (32, 24))?;
    }
    assert_eq!(run(&["--size", "32x24"])?, std::process::ExitCode::SUCCESS);
    let sd = SceneDir::new(&out);
    let seq = sd.read_sequence()?;
    let (_, d) = sd.read_rgbd(&seq, 1)?;
    assert!(d.iter().all(|&v| (v - 1.5).abs() < 1e-6));
    let err = |extra: &[&str]| run(extra).unwrap_err().to_string();
    let e = err(&[
        "--size",
        "32x24",
        "--overwrite",
        "--poses",
        "/nonexistent/poses.txt",
    ]);
    assert!(e.contains("/nonexistent/poses.txt"), "{e}");
    // One pose for two images.
    let poses = dir.path().join("poses.txt");
    std::fs::write(&poses, "1 0 0 0 0 1 0 0 0 0 1 0\n")?;
    let ps = poses.to_string_lossy().to_string();
    let e = err(&["--overwrite", "--poses", &ps]);
    assert!(e.contains("1 pose for 2 images"), "{e}");
    // The colour camera's principal point must lie in its image.
    let e = run_to(&out_s, "60,60,500,11.5", &["--overwrite"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("principal point") && e.contains("32x24"), "{e}");
    // A later RGB image of another size is named as such, whether or not
    // its aspect ratio still matches its depth map's.
    for size in [(30, 22), (16, 12)] {
        write_frame(&rgb, &depth, 1, size, (32, 24))?;
        let e = err(&["--overwrite"]);
        assert!(
            e.contains("rgb/1.png") && e.contains("first frame's RGB image is 32x24"),
            "{size:?}: {e}"
        );
    }
    write_frame(&rgb, &depth, 1, (32, 24), (32, 24))?;
    // A depth map of another aspect ratio names the file.
    let p = depth.join("1.png");
    write_atomic(&p, &encode_gray16(&p, 24, 24, &vec![1500; 24 * 24])?)?;
    let e = err(&["--overwrite"]);
    assert!(e.contains("1.png") && e.contains("aspect ratio"), "{e}");
    // A missing depth map breaks the pairing.
    std::fs::remove_file(&p)?;
    let e = err(&["--overwrite"]);
    assert!(e.contains("2 images") && e.contains("1 depth map "), "{e}");
    let e = run(&["--overwrite", "--size", "32"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("WxH"), "{e}");
    // The scene written first is still there and complete, and no failed
    // attempt left a staging folder.
    assert!(motfront::io::scene_is_complete(&out));
    assert!(hidden(dir.path()).is_empty(), "{:?}", hidden(dir.path()));
    // --out inside a dataset root (not listed there) is refused.
    motfront::fixture::write_tiny_dataset(&dir.path().join("ds"), 2, 2)?;
    let inside = dir.path().join("ds").join("capture");
    let e = run_to(
        &inside.to_string_lossy(),
        "60,60,15.5,11.5",
        &["--size", "32x24"],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("lies in the dataset"), "{e}");
    assert!(!inside.exists());
    std::fs::remove_dir_all(dir.path().join("ds"))?;
    // --out a file, a name the tracks CSV cannot hold, and a folder with
    // other files are refused before any work.
    let file = dir.path().join("afile");
    std::fs::write(&file, "")?;
    for (o, want) in [
        (file.to_string_lossy().to_string(), "is a file"),
        (
            dir.path().join("my,scene").to_string_lossy().to_string(),
            "cannot name a scene",
        ),
        (
            rgb.to_string_lossy().to_string(),
            "holds files but no scene",
        ),
    ] {
        let e = run_to(&o, "60,60,15.5,11.5", &[]).unwrap_err().to_string();
        assert!(e.contains(want), "{o}: {e}");
    }
    assert!(hidden(dir.path()).is_empty());
    Ok(())
}

/// A smooth colour over the ideal normalised image plane.
fn pattern(x: f64, y: f64) -> f64 {
    127.5 + 100.0 * (12.0 * x + 1.0).sin() * (10.0 * y).cos()
}

#[test]
fn lens_distortion_is_removed_from_colour_and_depth() -> anyhow::Result<()> {
    // TUM freiburg1's colour camera, with its published distortion; the
    // depth maps registered to it at half its size.
    let k = [517.3, 516.5, 318.6, 255.3];
    let coeffs = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633];
    let d = Distortion::new(&coeffs).map_err(anyhow::Error::msg)?;
    let dir = tempfile::tempdir()?;
    let (rgb, depth) = (dir.path().join("rgb"), dir.path().join("depth"));
    // Depth maps a driver registered to an ideal pinhole camera instead.
    let pinhole = dir.path().join("depth_pinhole");
    // What the lens shows at pixel (u, v) of a camera with intrinsics `k`.
    let ideal = |k: [f64; 4], u: u32, v: u32| {
        let (xd, yd) = ((f64::from(u) - k[2]) / k[0], (f64::from(v) - k[3]) / k[1]);
        d.undistort(xd, yd)
            .ok_or_else(|| anyhow::anyhow!("undistort ({u}, {v})"))
    };
    let kd = motfront::import::carried_intrinsics(k, (640, 480), (320, 240));
    for i in 0..2 {
        let (mut px, mut dm, mut dp) = (Vec::new(), Vec::new(), Vec::new());
        for v in 0..480 {
            for u in 0..640 {
                let (x, y) = ideal(k, u, v)?;
                let c = pattern(x, y).round() as u8;
                px.extend_from_slice(&[c, c, c]);
            }
        }
        for v in 0..240 {
            for u in 0..320 {
                let (x, y) = ideal(kd, u, v)?;
                dm.push(((2.0 + x * y) * 1000.0).round() as u16);
                let (x, y) = (
                    (f64::from(u) - kd[2]) / kd[0],
                    (f64::from(v) - kd[3]) / kd[1],
                );
                dp.push(((2.0 + x * y) * 1000.0).round() as u16);
            }
        }
        let p = pinhole.join(format!("{i}.png"));
        write_atomic(&p, &encode_gray16(&p, 320, 240, &dp)?)?;
        let p = rgb.join(format!("{i}.png"));
        write_atomic(&p, &encode_rgb8(&p, 640, 480, &px)?)?;
        let p = depth.join(format!("{i}.png"));
        write_atomic(&p, &encode_gray16(&p, 320, 240, &dm)?)?;
    }
    let ks = format!("{},{},{},{}", k[0], k[1], k[2], k[3]);
    let ds = coeffs.map(|c| c.to_string()).join(",");
    let import_from = |depth: &Path,
                       name: &str,
                       extra: &[&str]|
     -> anyhow::Result<(motfront::Sequence, Vec<u8>, Vec<f32>)> {
        let out = dir.path().join(name);
        let o = out.to_string_lossy();
        assert_eq!(
            import_folders(&rgb, depth, &ks, &o, extra)?,
            std::process::ExitCode::SUCCESS
        );
        let sd = SceneDir::new(&out);
        let seq = sd.read_sequence()?;
        let (r, dd) = sd.read_rgbd(&seq, 1)?;
        Ok((seq, r, dd))
    };
    let import = |name: &str, extra: &[&str]| import_from(&depth, name, extra);
    let (seq, fixed, fixed_d) = import("fixed", &["--distortion", &ds])?;
    let (_, raw, raw_d) = import("raw", &[])?;
    let (pin_seq, pin, pin_d) = import_from(
        &pinhole,
        "pinhole",
        &["--distortion", &ds, "--depth-pinhole"],
    )?;
    let (_, _, pin_wrong_d) = import_from(&pinhole, "pinhole_wrong", &["--distortion", &ds])?;
    assert!(pin == fixed && pin_seq.description["import"]["depth_pinhole"] == true);
    assert_eq!(
        seq.description["import"]["distortion"],
        serde_json::json!([0.2624, -0.9531, -0.0054, 0.0026, 1.1633, 0.0, 0.0, 0.0])
    );
    // Each output pixel against what the ideal camera sees there, where the
    // lens shows it well inside the capture.
    let ko = seq.intrinsics;
    let (mut worst, mut worst_raw, mut worst_d, mut worst_raw_d, mut n) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0);
    let (mut worst_pin, mut worst_pin_wrong) = (0.0f64, 0.0f64);
    for v in 0..240u32 {
        for u in 0..320u32 {
            let (x, y) = (
                (f64::from(u) - ko.cx) / ko.fx,
                (f64::from(v) - ko.cy) / ko.fy,
            );
            let (xd, yd) = d.distort(x, y);
            let (ud, vd) = (k[0] * xd + k[2], k[1] * yd + k[3]);
            if !(4.0..636.0).contains(&ud) || !(4.0..476.0).contains(&vd) {
                continue;
            }
            n += 1;
            let i = (v * 320 + u) as usize;
            let want = pattern(x, y);
            worst = worst.max((f64::from(fixed[3 * i]) - want).abs());
            worst_raw = worst_raw.max((f64::from(raw[3 * i]) - want).abs());
            worst_d = worst_d.max((f64::from(fixed_d[i]) - (2.0 + x * y)).abs());
            worst_raw_d = worst_raw_d.max((f64::from(raw_d[i]) - (2.0 + x * y)).abs());
            worst_pin = worst_pin.max((f64::from(pin_d[i]) - (2.0 + x * y)).abs());
            worst_pin_wrong =
                worst_pin_wrong.max((f64::from(pin_wrong_d[i]) - (2.0 + x * y)).abs());
        }
    }
    assert!(n > 60_000, "{n} pixels");
    eprintln!(
        "{n} pixels: colour {worst} levels off ({worst_raw} without --distortion), \
         depth {worst_d} m ({worst_raw_d})"
    );
    // The 2×2 mean of bilinear samples of a smooth pattern, rounded twice.
    assert!(worst <= 3.0 && worst_raw > 10.0, "{worst} {worst_raw}");
    // Depth: the nearest sample, then 1 mm steps.
    assert!(
        worst_d < 5e-3 && worst_raw_d > 2e-2,
        "{worst_d} {worst_raw_d}"
    );
    // --depth-pinhole: pinhole-registered depth maps are left as they are,
    // and line up with the undistorted colour; undistorting them again
    // would move them.
    eprintln!("pinhole depth: {worst_pin} m ({worst_pin_wrong} m undistorted again)");
    assert!(
        worst_pin < 5e-3 && worst_pin_wrong > 2e-2,
        "{worst_pin} {worst_pin_wrong}"
    );
    // Zero coefficients change nothing; a negative first one is read as a
    // value; a wrong count or a folding lens is refused before any output.
    let (_, zero, zero_d) = import("zero", &["--distortion", "0,0,0,0"])?;
    assert!(zero == raw && zero_d == raw_d);
    import("barrel", &["--distortion", "-0.1,0.01,0,0"])?;
    for (flag, want) in [("1,2,3", "give 4"), ("-2,0,0,0", "folds over")] {
        let o = dir.path().join("bad").to_string_lossy().to_string();
        let e = import_folders(&rgb, &depth, &ks, &o, &["--distortion", flag])
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{flag}: {e}");
        assert!(!dir.path().join("bad").exists());
    }
    assert!(hidden(dir.path()).is_empty());
    Ok(())
}
