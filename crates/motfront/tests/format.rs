//! Round trips and one test per class of bad input: each asserts that the
//! error names the file and the field.

use std::fs;
use std::path::Path;

use motfront::fixture::{tiny_scene, write_tiny_dataset, write_tiny_scene};
use motfront::io::{self, SceneDir};
use motfront::validate::{inspect, validate_scene};

type R = anyhow::Result<()>;

fn err_of(dir: &Path) -> String {
    match validate_scene(dir) {
        Ok(_) => panic!("expected {} to be rejected", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn scene_roundtrip_is_exact() -> R {
    let tmp = tempfile::tempdir()?;
    let (seq, images) = tiny_scene("scene_00000", 3);
    write_tiny_scene(tmp.path(), "scene_00000", 3)?;
    let sd = SceneDir::new(tmp.path().join("scene_00000"));
    let back = sd.read_sequence()?;
    assert_eq!(back, seq);
    for (i, im) in images.iter().enumerate() {
        assert_eq!(&sd.read_frame(&back, i)?, im);
    }
    assert_eq!(validate_scene(sd.root())?, seq);
    let rep = inspect(tmp.path().join("scene_00000").as_path());
    assert!(rep.ok(), "{rep}");
    Ok(())
}

#[test]
fn dataset_inspect_reports_table1_statistics() -> R {
    let tmp = tempfile::tempdir()?;
    write_tiny_dataset(tmp.path(), 3, 2)?;
    let rep = inspect(tmp.path());
    assert!(rep.ok(), "{rep}");
    assert_eq!((rep.scenes, rep.valid_scenes, rep.frames), (3, 3, 6));
    assert_eq!(rep.objects(), 6);
    assert_eq!(rep.splits, Some((2, 0, 1)));
    assert!((rep.avg_moving_per_scene() - 1.0).abs() < 1e-12);
    let text = rep.to_string();
    assert!(
        text.contains("num chairs") && text.contains("problems: none"),
        "{text}"
    );
    Ok(())
}

#[test]
fn no_temp_files_are_left_behind() -> R {
    let tmp = tempfile::tempdir()?;
    write_tiny_scene(tmp.path(), "s", 1)?;
    for sub in ["", "rgb", "depth", "instance", "nocs", "voxels"] {
        for e in fs::read_dir(tmp.path().join("s").join(sub))? {
            let name = e?.file_name().to_string_lossy().into_owned();
            assert!(!name.contains(".tmp"), "left {name}");
        }
    }
    Ok(())
}

fn setup() -> anyhow::Result<(tempfile::TempDir, std::path::PathBuf)> {
    let tmp = tempfile::tempdir()?;
    write_tiny_scene(tmp.path(), "s", 2)?;
    let dir = tmp.path().join("s");
    Ok((tmp, dir))
}

#[test]
fn missing_file_is_named() -> R {
    let (_t, dir) = setup()?;
    fs::remove_file(dir.join("depth/0001.exr"))?;
    let e = err_of(&dir);
    assert!(
        e.contains("depth/0001.exr") && e.contains("No such file"),
        "{e}"
    );
    Ok(())
}

#[test]
fn truncated_png_is_named() -> R {
    let (_t, dir) = setup()?;
    let p = dir.join("rgb/0000.png");
    let bytes = fs::read(&p)?;
    fs::write(&p, &bytes[..bytes.len() / 2])?;
    let e = err_of(&dir);
    assert!(e.contains("rgb/0000.png") && e.contains("PNG"), "{e}");
    Ok(())
}

#[test]
fn truncated_exr_is_named() -> R {
    let (_t, dir) = setup()?;
    let p = dir.join("depth/0000.exr");
    let bytes = fs::read(&p)?;
    fs::write(&p, &bytes[..bytes.len() / 2])?;
    let e = err_of(&dir);
    assert!(e.contains("depth/0000.exr") && e.contains("EXR"), "{e}");
    Ok(())
}

fn edit_json(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) -> R {
    let p = dir.join("scene.json");
    let mut v: serde_json::Value = serde_json::from_slice(&fs::read(&p)?)?;
    f(&mut v);
    fs::write(&p, serde_json::to_vec(&v)?)?;
    Ok(())
}

#[test]
fn wrong_json_type_names_the_field_path() -> R {
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        v["frames"][1]["objects"][0]["location"] = serde_json::json!("here")
    })?;
    let e = err_of(&dir);
    assert!(
        e.contains("scene.json") && e.contains("frames[1].objects[0].location"),
        "{e}"
    );
    Ok(())
}

/// A file cut short, or one that is not JSON at all, says so rather than
/// naming a field `(document)`.
#[test]
fn truncated_and_broken_json_say_what_is_wrong() -> R {
    let (_t, dir) = setup()?;
    let p = dir.join("scene.json");
    let good = fs::read_to_string(&p)?;
    fs::write(&p, &good[..good.len() / 2])?;
    let e = err_of(&dir);
    assert!(
        e.contains("scene.json") && e.contains("the file ends early"),
        "{e}"
    );
    fs::write(&p, "<html>not json</html>")?;
    let e = err_of(&dir);
    assert!(e.contains("(JSON syntax)") && e.contains("line 1"), "{e}");
    Ok(())
}

/// A NaN written by a non-strict JSON writer (Python's json module) is
/// named as such; a byte-order mark is not an error.
#[test]
fn nan_in_json_is_named_and_a_byte_order_mark_is_fine() -> R {
    let (_t, dir) = setup()?;
    let p = dir.join("scene.json");
    let good = fs::read_to_string(&p)?;
    let mut bom = b"\xef\xbb\xbf".to_vec();
    bom.extend(good.as_bytes());
    fs::write(&p, bom)?;
    SceneDir::new(&dir).read_sequence()?;
    // The first camera entry becomes NaN, in the pretty layout the
    // generator writes and on one line.
    let mut v: serde_json::Value = serde_json::from_str(&good)?;
    v["frames"][0]["camera_to_world"][0][3] = serde_json::json!(987654.125);
    for text in [
        serde_json::to_string_pretty(&v)?,
        serde_json::to_string(&v)?,
    ] {
        assert_eq!(text.matches("987654.125").count(), 1);
        fs::write(&p, text.replace("987654.125", "NaN"))?;
        let e = err_of(&dir);
        assert!(
            e.contains("camera_to_world") && e.contains("`NaN` is not a JSON number"),
            "{e}"
        );
    }
    // The word inside a string is not taken for a non-finite number.
    let mut v: serde_json::Value = serde_json::from_str(&good)?;
    v["num_frames"] = serde_json::json!("NaN");
    fs::write(&p, serde_json::to_string(&v)?)?;
    let e = err_of(&dir);
    assert!(
        e.contains("num_frames") && !e.contains("not a JSON number"),
        "{e}"
    );
    Ok(())
}

#[test]
fn unknown_class_names_the_field_and_valid_classes() -> R {
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        v["objects"][0]["class"] = serde_json::json!("lamp")
    })?;
    let e = err_of(&dir);
    assert!(
        e.contains("objects[0].class") && e.contains("lamp") && e.contains("wine_cooler"),
        "{e}"
    );
    Ok(())
}

#[test]
fn frame_count_mismatch_is_named() -> R {
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| v["num_frames"] = serde_json::json!(3))?;
    let e = err_of(&dir);
    assert!(e.contains("scene.json") && e.contains("num_frames"), "{e}");
    // frames agree with num_frames, but an image is missing
    let (_t2, dir2) = setup()?;
    edit_json(&dir2, |v| {
        let f = v["frames"][1].clone();
        let mut f2 = f;
        f2["index"] = serde_json::json!(2);
        if let Some(a) = v["frames"].as_array_mut() {
            a.push(f2);
        }
        v["num_frames"] = serde_json::json!(3);
    })?;
    let e = err_of(&dir2);
    assert!(e.contains("rgb/0002.png"), "{e}");
    Ok(())
}

fn rewrite_depth(dir: &Path, value: f32) -> R {
    let sd = SceneDir::new(dir);
    let seq = sd.read_sequence()?;
    let mut im = sd.read_frame(&seq, 1)?;
    im.depth[5 * 64 + 7] = value;
    let p = sd.depth(1);
    io::write_atomic(
        &p,
        &io::encode_depth_exr(&p, im.width, im.height, &im.depth)?,
    )?;
    Ok(())
}

#[test]
fn nan_depth_is_named_with_pixel() -> R {
    let (_t, dir) = setup()?;
    rewrite_depth(&dir, f32::NAN)?;
    let e = err_of(&dir);
    assert!(
        e.contains("depth/0001.exr") && e.contains("x=7, y=5") && e.contains("NaN"),
        "{e}"
    );
    Ok(())
}

#[test]
fn negative_depth_is_named_with_pixel() -> R {
    let (_t, dir) = setup()?;
    rewrite_depth(&dir, -1.0)?;
    let e = err_of(&dir);
    assert!(
        e.contains("depth/0001.exr") && e.contains("x=7, y=5") && e.contains("-1"),
        "{e}"
    );
    Ok(())
}

#[test]
fn unannotated_instance_id_is_named() -> R {
    let (_t, dir) = setup()?;
    let sd = SceneDir::new(&dir);
    let seq = sd.read_sequence()?;
    let mut im = sd.read_frame(&seq, 0)?;
    im.instance[0] = 9;
    let p = sd.instance(0);
    io::write_atomic(
        &p,
        &io::encode_gray16(&p, im.width, im.height, &im.instance)?,
    )?;
    let e = err_of(&dir);
    assert!(
        e.contains("instance/0000.png") && e.contains("instance id 9"),
        "{e}"
    );
    Ok(())
}

#[test]
fn mask_and_annotation_disagreement_is_named() -> R {
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        let n = v["frames"][0]["objects"][0]["visible_pixels"]
            .as_u64()
            .unwrap_or(0);
        v["frames"][0]["objects"][0]["visible_pixels"] = serde_json::json!(n + 1);
    })?;
    let e = err_of(&dir);
    assert!(e.contains("frames[0].objects[id=1].visible_pixels"), "{e}");
    Ok(())
}

#[test]
fn inconsistent_nocs_to_world_is_named() -> R {
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        v["frames"][0]["objects"][1]["nocs_to_world"][0][3] = serde_json::json!(42.0)
    })?;
    let e = err_of(&dir);
    assert!(e.contains("frames[0].objects[1].nocs_to_world"), "{e}");
    Ok(())
}

#[test]
fn a_location_edited_without_its_box_and_extent_is_named() -> R {
    // The pose moved consistently (location and matrix), the box left behind.
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        let o = &mut v["frames"][1]["objects"][0];
        let x = o["location"][0].as_f64().unwrap_or_default() + 0.5;
        o["location"][0] = serde_json::json!(x);
        o["nocs_to_world"][0][3] = serde_json::json!(x);
    })?;
    let e = err_of(&dir);
    assert!(
        e.contains("frames[1].objects[0].bbox_3d") && e.contains("5.000e-1"),
        "{e}"
    );
    // A corner that is not a number: JSON has no NaN, so in the file it
    // is a parse error naming the field; in memory the check names it.
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        v["frames"][0]["objects"][0]["bbox_3d"][3][1] = serde_json::json!(null);
    })?;
    let e = err_of(&dir);
    assert!(
        e.contains("frames[0].objects[0].bbox_3d") && e.contains("null"),
        "{e}"
    );
    let (_t, dir) = setup()?;
    let mut seq = motfront::io::SceneDir::new(&dir).read_sequence()?;
    seq.frames[0].objects[0].bbox_3d[3][1] = f64::NAN;
    let e = motfront::validate::check_sequence(&dir.join("scene.json"), &seq)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("frames[0].objects[0].bbox_3d") && e.contains("NaN"),
        "{e}"
    );
    // An extent off its NOCS box.
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        let e = &mut v["frames"][0]["objects"][1]["extent"][2];
        *e = serde_json::json!(e.as_f64().unwrap_or_default() * 1.1);
    })?;
    let e = err_of(&dir);
    assert!(
        e.contains("frames[0].objects[1].extent") && e.contains("nocs_extent"),
        "{e}"
    );
    Ok(())
}

#[test]
fn corrupt_voxels_are_named() -> R {
    let (_t, dir) = setup()?;
    let p = dir.join("voxels/2.npy");
    let mut bytes = fs::read(&p)?;
    bytes.truncate(bytes.len() - 10);
    fs::write(&p, &bytes)?;
    let e = err_of(&dir);
    assert!(e.contains("voxels/2.npy") && e.contains("data"), "{e}");
    Ok(())
}

#[test]
fn wrong_image_size_is_named() -> R {
    let (_t, dir) = setup()?;
    let p = dir.join("nocs/0001.png");
    io::write_atomic(&p, &io::encode_rgb16(&p, 2, 2, &[0; 12])?)?;
    let e = err_of(&dir);
    assert!(
        e.contains("nocs/0001.png") && e.contains("size") && e.contains("64x48"),
        "{e}"
    );
    Ok(())
}

#[test]
fn inspect_collects_problems_and_keeps_going() -> R {
    let tmp = tempfile::tempdir()?;
    write_tiny_dataset(tmp.path(), 3, 2)?;
    fs::remove_file(tmp.path().join("scene_00001/rgb/0000.png"))?;
    fs::create_dir(tmp.path().join("stray"))?;
    let rep = inspect(tmp.path());
    assert!(!rep.ok());
    assert_eq!((rep.scenes, rep.valid_scenes), (3, 2));
    assert_eq!(rep.problems.len(), 2, "{rep}");
    let text = rep.to_string();
    assert!(
        text.contains("scene_00001") && text.contains("rgb/0000.png") && text.contains("stray"),
        "{text}"
    );
    Ok(())
}

#[test]
fn dataset_split_naming_unknown_scene_is_named() -> R {
    let tmp = tempfile::tempdir()?;
    write_tiny_dataset(tmp.path(), 2, 1)?;
    let p = tmp.path().join("dataset.json");
    let mut v: serde_json::Value = serde_json::from_slice(&fs::read(&p)?)?;
    v["splits"]["val"] = serde_json::json!(["ghost"]);
    fs::write(&p, serde_json::to_vec(&v)?)?;
    let e = io::read_dataset_index(tmp.path()).unwrap_err().to_string();
    assert!(
        e.contains("dataset.json") && e.contains("splits.val[0]") && e.contains("ghost"),
        "{e}"
    );
    Ok(())
}

/// dataset.json: an unknown format version, a scene listed twice, a scene
/// in two splits and a scene that is not a folder of the root are errors
/// naming the field.
#[test]
fn dataset_index_version_duplicates_and_overlapping_splits_are_named() -> R {
    let tmp = tempfile::tempdir()?;
    write_tiny_dataset(tmp.path(), 2, 1)?;
    let p = tmp.path().join("dataset.json");
    let good: serde_json::Value = serde_json::from_slice(&fs::read(&p)?)?;
    let train0 = good["splits"]["train"][0].clone();
    let scene0 = good["scenes"][0].clone();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let mut cases: Vec<(&str, Edit, &str)> = vec![
        (
            "format_version",
            Box::new(|v| v["format_version"] = serde_json::json!(3)),
            "3 is not a version",
        ),
        (
            "scenes[2]",
            Box::new(move |v| {
                v["scenes"]
                    .as_array_mut()
                    .expect("scenes")
                    .push(scene0.clone())
            }),
            "listed twice",
        ),
        (
            "splits.val[",
            Box::new(move |v| {
                v["splits"]["val"]
                    .as_array_mut()
                    .expect("val")
                    .push(train0.clone())
            }),
            "also in splits.train",
        ),
    ];
    // A scene entry that is not a folder of the root.
    for bad in ["../elsewhere", "/tmp/abs", "a/b", ".", "..", "a\\b", ""] {
        cases.push((
            "scenes[0]",
            Box::new(move |v| v["scenes"][0] = serde_json::json!(bad)),
            "is not a folder name",
        ));
    }
    for (field, edit, msg) in cases {
        let mut v = good.clone();
        edit(&mut v);
        fs::write(&p, serde_json::to_vec(&v)?)?;
        let e = io::read_dataset_index(tmp.path()).unwrap_err().to_string();
        assert!(
            e.contains("dataset.json") && e.contains(field) && e.contains(msg),
            "{field}: {e}"
        );
    }
    Ok(())
}

/// A file another writer left `0o600` gets the mode of a newly created
/// file, the one `write_atomic` gives the JSON beside it.
#[cfg(unix)]
#[test]
fn give_default_mode_matches_a_new_file() -> R {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir()?;
    let (a, b) = (dir.path().join("a.bin"), dir.path().join("b.json"));
    std::fs::write(&a, b"x")?;
    std::fs::set_permissions(&a, std::fs::Permissions::from_mode(0o600))?;
    io::write_atomic(&b, b"{}")?;
    io::give_default_mode(&a)?;
    let mode = |p: &std::path::Path| -> std::io::Result<u32> {
        Ok(std::fs::metadata(p)?.permissions().mode() & 0o777)
    };
    assert_eq!(mode(&a)?, mode(&b)?);
    assert_eq!(std::fs::read_dir(dir.path())?.count(), 2, "no probe left");
    Ok(())
}

/// Without a valid scene the report is the problems, not a table of zeros.
#[test]
fn inspect_of_nothing_valid_prints_no_statistics() {
    let rep = inspect(Path::new("/nonexistent/dataset"));
    let text = rep.to_string();
    assert!(!rep.ok() && rep.valid_scenes == 0, "{text}");
    assert!(
        !text.contains("num chairs") && text.contains("problems: 1"),
        "{text}"
    );
    // A path that does not exist is named as such, not as a scene whose
    // scene.json is missing.
    assert!(
        text.contains("/nonexistent/dataset: no such file or folder")
            && text.contains("scenes: 0")
            && !text.contains("scene.json"),
        "{text}"
    );
    // A file (a tracks CSV given by mistake) is named as a file.
    let tmp = tempfile::tempdir().expect("tempdir");
    let csv = tmp.path().join("tracks.csv");
    fs::write(&csv, "sequence,frame,id,class,x,y,z\n").expect("write");
    let text = inspect(&csv).to_string();
    assert!(text.contains("is a file; give a dataset root"), "{text}");
    // A dataset that lists no scene says so.
    let empty = tmp.path().join("empty");
    write_tiny_dataset(&empty, 0, 1).expect("an empty dataset");
    let rep = inspect(&empty);
    assert!(
        !rep.ok() && rep.to_string().contains("lists no scenes"),
        "{rep}"
    );
}

/// A folder with `scene.json` but no rendered frames (what `motfront-gen
/// sample` writes) is not a complete scene: a generator resumes it.
#[test]
fn a_scene_json_without_frames_is_not_complete() -> R {
    let tmp = tempfile::tempdir()?;
    write_tiny_scene(tmp.path(), "s", 2)?;
    let dir = tmp.path().join("s");
    assert!(io::scene_is_complete(&dir));
    fs::remove_dir_all(dir.join("rgb"))?;
    assert!(!io::scene_is_complete(&dir));
    Ok(())
}

/// A rename over a symbolic link replaces the link, and over a named pipe
/// or `/dev/stdout` puts a regular file where it was: `mot track --out
/// /dev/stdout` turned the system's link into a CSV file. Links are
/// followed and streams written in place.
#[cfg(unix)]
#[test]
fn atomic_writes_follow_links_and_write_streams_in_place() -> R {
    use std::os::unix::fs::FileTypeExt;
    let tmp = tempfile::tempdir()?;
    let target = tmp.path().join("target.csv");
    fs::write(&target, "old")?;
    let link = tmp.path().join("link.csv");
    std::os::unix::fs::symlink("target.csv", &link)?;
    io::write_atomic(&link, b"new")?;
    assert!(fs::symlink_metadata(&link)?.file_type().is_symlink());
    assert_eq!(fs::read_to_string(&target)?, "new");
    // A dangling link creates the file it names.
    let dangling = tmp.path().join("dangling.csv");
    std::os::unix::fs::symlink(tmp.path().join("made.csv"), &dangling)?;
    io::check_writable(&dangling)?;
    io::write_atomic(&dangling, b"made")?;
    assert!(fs::symlink_metadata(&dangling)?.file_type().is_symlink());
    assert_eq!(fs::read_to_string(tmp.path().join("made.csv"))?, "made");
    // A named pipe gets the bytes and stays a pipe.
    let fifo = tmp.path().join("fifo");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status()?;
    assert!(made.success());
    io::check_writable(&fifo)?;
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || fs::read_to_string(fifo))
    };
    io::write_atomic(&fifo, b"streamed")?;
    assert_eq!(
        reader.join().map_err(|_| anyhow::anyhow!("reader"))??,
        "streamed"
    );
    assert!(fs::symlink_metadata(&fifo)?.file_type().is_fifo());

    // The same through a writer that takes a path (safetensors): the link
    // stays, the pipe gets the bytes, and a failed write leaves the target
    // as it was and no temporary file.
    let write = |bytes: &'static [u8]| {
        move |p: &std::path::Path| -> std::result::Result<(), motfront::Error> {
            fs::write(p, bytes).map_err(|e| motfront::Error::Io {
                path: p.into(),
                source: e,
            })
        }
    };
    io::write_atomic_via(&link, write(b"via"))?;
    assert!(fs::symlink_metadata(&link)?.file_type().is_symlink());
    assert_eq!(fs::read_to_string(&target)?, "via");
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || fs::read_to_string(fifo))
    };
    io::write_atomic_via(&fifo, write(b"piped"))?;
    assert_eq!(
        reader.join().map_err(|_| anyhow::anyhow!("reader"))??,
        "piped"
    );
    let failed = io::write_atomic_via(&link, |p: &std::path::Path| {
        fs::write(p, "partial").map_err(|e| motfront::Error::Io {
            path: p.into(),
            source: e,
        })?;
        Err(motfront::Error::Io {
            path: p.into(),
            source: std::io::Error::other("writer failed"),
        })
    });
    assert!(failed.is_err());
    assert_eq!(fs::read_to_string(&target)?, "via");
    let left: Vec<_> = fs::read_dir(tmp.path())?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    Ok(())
}

/// A replaced file keeps its permissions; a file reached through a
/// descriptor link (`/dev/stdout` with stdout redirected to a file) is
/// appended to, not replaced; writers of one target in parallel never share
/// a temporary file; and a writer that panics leaves none behind.
#[cfg(unix)]
#[test]
fn atomic_writes_keep_modes_descriptors_and_parallel_writers_apart() -> R {
    use std::os::fd::AsRawFd;
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let tmp = tempfile::tempdir()?;
    let mode =
        |p: &Path| -> std::io::Result<u32> { Ok(fs::metadata(p)?.permissions().mode() & 0o777) };
    let private = tmp.path().join("private.json");
    fs::write(&private, "old")?;
    fs::set_permissions(&private, fs::Permissions::from_mode(0o600))?;
    io::write_atomic(&private, b"new")?;
    assert_eq!(
        (fs::read_to_string(&private)?, mode(&private)?),
        ("new".into(), 0o600)
    );
    fs::set_permissions(&private, fs::Permissions::from_mode(0o640))?;
    io::write_atomic_via(&private, |p: &Path| {
        fs::write(p, "via").map_err(|e| motfront::Error::Io {
            path: p.into(),
            source: e,
        })
    })?;
    assert_eq!(
        (fs::read_to_string(&private)?, mode(&private)?),
        ("via".into(), 0o640)
    );

    let log = tmp.path().join("log.txt");
    fs::write(&log, "prev\n")?;
    let inode = fs::metadata(&log)?.ino();
    let held = fs::OpenOptions::new().append(true).open(&log)?;
    let through = std::path::PathBuf::from(format!("/proc/self/fd/{}", held.as_raw_fd()));
    if through.exists() {
        io::check_writable(&through)?;
        io::write_atomic(&through, b"data\n")?;
        assert_eq!(fs::read_to_string(&log)?, "prev\ndata\n");
        assert_eq!(fs::metadata(&log)?.ino(), inode, "the file was replaced");
    }
    drop(held);

    let shared = tmp.path().join("shared.csv");
    std::thread::scope(|s| {
        let writers: Vec<_> = (0..8)
            .map(|i| {
                let shared = &shared;
                s.spawn(move || {
                    io::write_atomic(shared, format!("writer {i}").repeat(1000).as_bytes())
                })
            })
            .collect();
        for w in writers {
            assert!(w.join().is_ok_and(|r| r.is_ok()));
        }
    });
    let text = fs::read_to_string(&shared)?;
    assert!(
        (0..8).any(|i| text == format!("writer {i}").repeat(1000)),
        "mixed: {}",
        &text[..40]
    );

    let panicked = std::panic::catch_unwind(|| {
        let _ = io::write_atomic_via(
            &tmp.path().join("never.bin"),
            |p: &Path| -> motfront::Result<()> {
                let _ = fs::write(p, "partial");
                panic!("writer panicked")
            },
        );
    });
    assert!(panicked.is_err());
    let left: Vec<_> = fs::read_dir(tmp.path())?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp") || n.contains("never"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    Ok(())
}

/// A file where a folder should be, and a path that does not exist, are
/// named as such, not as "File exists" or as a folder of the wrong kind.
#[test]
fn missing_and_blocked_paths_are_named() -> R {
    let tmp = tempfile::tempdir()?;
    let file = tmp.path().join("dataset.json");
    fs::write(&file, "{}")?;
    let below = file.join("x.csv");
    for e in [
        io::write_atomic(&below, b"x").unwrap_err().to_string(),
        io::check_writable(&below).unwrap_err().to_string(),
    ] {
        assert!(e.contains("dataset.json is a file, not a folder"), "{e}");
    }
    // A descriptor that is not open is refused before any work.
    #[cfg(target_os = "linux")]
    {
        let e = io::check_writable(Path::new("/dev/fd/987"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not open in this process"), "{e}");
    }
    let e = io::scene_folders(&tmp.path().join("nope"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope") && e.contains("No such file"), "{e}");
    Ok(())
}

/// Every annotated object has exactly one state in every frame: a frame
/// without one would drop the object from that frame's ground truth.
#[test]
fn a_frame_missing_or_repeating_an_objects_state_is_named() -> R {
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        if let Some(a) = v["frames"][1]["objects"].as_array_mut() {
            a.remove(0);
        }
    })?;
    let e = err_of(&dir);
    assert!(
        e.contains("scene.json") && e.contains("frames[1].objects") && e.contains("no state"),
        "{e}"
    );
    let (_t, dir) = setup()?;
    edit_json(&dir, |v| {
        let first = v["frames"][0]["objects"][0].clone();
        if let Some(a) = v["frames"][0]["objects"].as_array_mut() {
            a.push(first);
        }
    })?;
    let e = err_of(&dir);
    assert!(
        e.contains("instance_id") && e.contains("second state"),
        "{e}"
    );
    Ok(())
}

/// A name the tracks CSV cannot hold is named when the scene is read, not
/// when tracking has finished.
#[test]
fn a_scene_name_the_tracks_csv_cannot_hold_is_named() -> R {
    for name in ["a,b", "q\"x", " pad", ""] {
        let (_t, dir) = setup()?;
        edit_json(&dir, |v| v["name"] = serde_json::json!(name))?;
        let e = err_of(&dir);
        assert!(
            e.contains("scene.json") && e.contains("field `name`") && e.contains("tracks CSV"),
            "{name:?}: {e}"
        );
    }
    Ok(())
}

/// An all-empty voxel grid is refused by the reader itself, so every
/// command that reads ground-truth shapes refuses it, not `inspect` alone.
#[test]
fn an_empty_voxel_grid_is_refused_when_read() -> R {
    let (_t, dir) = setup()?;
    let sd = SceneDir::new(&dir);
    sd.write_voxels(2, &motfront::VoxelGrid::default())?;
    let e = sd.read_voxels(2).map(drop).unwrap_err().to_string();
    assert!(
        e.contains("voxels/2.npy") && e.contains("no occupied voxel"),
        "{e}"
    );
    Ok(())
}

/// A folder named dataset.json is an error naming it, not a dataset root
/// read as a folder of scene folders.
#[test]
fn a_folder_named_dataset_json_is_named() -> R {
    let tmp = tempfile::tempdir()?;
    let root = tmp.path().join("ds");
    write_tiny_dataset(&root, 2, 2)?;
    fs::remove_file(root.join("dataset.json"))?;
    fs::create_dir(root.join("dataset.json"))?;
    assert!(io::is_dataset_root(&root));
    let e = io::read_dataset_index(&root)
        .map(drop)
        .unwrap_err()
        .to_string();
    assert!(e.contains("dataset.json"), "{e}");
    Ok(())
}
