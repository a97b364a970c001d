//! `mot overlay` end to end: ground-truth boxes drawn onto a generated
//! scene enclose each visible object's mask box, in its track's colour.

use crate::mot;
use motfront::draw::palette;
use motfront::io::{read_rgb8, SceneDir};

/// The pixel box (min and max corner) of the pixels drawn in `colour`
/// over the `w`-wide source image `rgb`.
fn extent(drawn: &[u8], rgb: &[u8], w: u32, colour: [u8; 3]) -> ([u32; 2], [u32; 2]) {
    let (mut lo, mut hi) = ([u32::MAX; 2], [0u32; 2]);
    for (i, (d, r)) in drawn.chunks(3).zip(rgb.chunks(3)).enumerate() {
        if d == colour && d != r {
            let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
            lo = [lo[0].min(x), lo[1].min(y)];
            hi = [hi[0].max(x), hi[1].max(y)];
        }
    }
    (lo, hi)
}

#[test]
fn ground_truth_boxes_enclose_every_visible_object() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("data");
    crate::track::generate(&root, 7373)?;
    let scene = root.join("scene_00001");
    let (csv, out) = (dir.path().join("gt.csv"), dir.path().join("overlay"));
    let (s, c, o) = (
        scene.to_string_lossy(),
        csv.to_string_lossy(),
        out.to_string_lossy(),
    );
    assert_eq!(
        mot(&["mot", "export-gt", &s, "--out", &c])?,
        std::process::ExitCode::SUCCESS
    );
    // Without labels, whose black plates may cover other boxes' edges.
    assert_eq!(
        mot(&["mot", "overlay", &s, "--tracks", &c, "--out", &o, "--label", "none"])?,
        std::process::ExitCode::SUCCESS
    );
    let sd = SceneDir::new(&scene);
    let seq = sd.read_sequence()?;
    let mut checked = 0;
    for (fi, frame) in seq.frames.iter().enumerate() {
        let (w, _, drawn) = read_rgb8(&out.join(format!("{fi:04}.png")))?;
        let (_, _, rgb) = read_rgb8(&sd.rgb(fi))?;
        for o in frame.objects.iter().filter(|o| o.visible) {
            let Some([x0, y0, x1, y1]) = o.bbox_2d else {
                continue;
            };
            let (lo, hi) = extent(&drawn, &rgb, w, palette(u64::from(o.instance_id)));
            assert!(
                lo[0] <= x0 + 1 && lo[1] <= y0 + 1 && hi[0] + 2 >= x1 && hi[1] + 2 >= y1,
                "frame {fi}, object {}: drawn {lo:?}..{hi:?}, mask box {:?}",
                o.instance_id,
                o.bbox_2d
            );
            checked += 1;
        }
    }
    assert!(checked > 20, "{checked} objects checked");
    // The default labels put the frame index on a black plate in the
    // corner, and a label by each box.
    let labelled = dir.path().join("labelled");
    let l = labelled.to_string_lossy();
    assert_eq!(
        mot(&["mot", "overlay", &s, "--tracks", &c, "--out", &l])?,
        std::process::ExitCode::SUCCESS
    );
    let (mut with_objects, mut with_labels) = (0, 0);
    for (fi, frame) in seq.frames.iter().enumerate() {
        let name = format!("{fi:04}.png");
        let (_, _, with) = read_rgb8(&labelled.join(&name))?;
        let (_, _, without) = read_rgb8(&out.join(&name))?;
        assert_eq!(&with[..3], &[0, 0, 0], "frame {fi}");
        let changed = with
            .chunks(3)
            .zip(without.chunks(3))
            .filter(|(a, b)| a != b)
            .count();
        // The corner plate ("frame N") is 58 (or 66) × 14 pixels at the
        // default scale; a label's plate ("1 chair") about as large.
        assert!(changed >= 700, "frame {fi}: {changed} pixels");
        if frame.objects.iter().any(|o| o.visible) {
            with_objects += 1;
            with_labels += usize::from(changed > 1_300);
        }
    }
    assert!(
        2 * with_labels > with_objects,
        "{with_labels} of {with_objects}"
    );

    // --gt draws every annotated box in grey under the tracks: here the rows
    // of frame 0 only, so from frame 1 on only the grey boxes are drawn, and
    // together they span every visible object's mask box. Without labels
    // the frames are untouched elsewhere, the corner included.
    let text = std::fs::read_to_string(&csv)?;
    let frame0: String = text
        .lines()
        .take(1)
        .chain(
            text.lines()
                .skip(1)
                .filter(|l| l.split(',').nth(1) == Some("0")),
        )
        .map(|l| format!("{l}\n"))
        .collect();
    let (csv0, out_gt) = (dir.path().join("frame0.csv"), dir.path().join("gt_view"));
    std::fs::write(&csv0, frame0)?;
    let (c0, og) = (csv0.to_string_lossy(), out_gt.to_string_lossy());
    assert_eq!(
        mot(&["mot", "overlay", &s, "--tracks", &c0, "--out", &og, "--gt", "--label", "none"])?,
        std::process::ExitCode::SUCCESS
    );
    let grey = [64u8, 64, 64];
    let mut framed = 0;
    for (fi, frame) in seq.frames.iter().enumerate().skip(1) {
        let (w, _, drawn) = read_rgb8(&out_gt.join(format!("{fi:04}.png")))?;
        let (_, _, rgb) = read_rgb8(&sd.rgb(fi))?;
        assert_eq!(&drawn[..3], &rgb[..3], "frame {fi}: no frame index");
        let boxes: Vec<[u32; 4]> = frame
            .objects
            .iter()
            .filter(|o| o.visible)
            .filter_map(|o| o.bbox_2d)
            .collect();
        let (lo, hi) = extent(&drawn, &rgb, w, grey);
        assert!(
            drawn
                .chunks(3)
                .zip(rgb.chunks(3))
                .all(|(d, r)| d == r || d == grey),
            "frame {fi}: only grey boxes are drawn"
        );
        if let Some(&[x0, y0, x1, y1]) = boxes.first() {
            let (x0, y0) = boxes
                .iter()
                .fold((x0, y0), |a, b| (a.0.min(b[0]), a.1.min(b[1])));
            let (x1, y1) = boxes
                .iter()
                .fold((x1, y1), |a, b| (a.0.max(b[2]), a.1.max(b[3])));
            assert!(
                lo[0] <= x0 + 1 && lo[1] <= y0 + 1 && hi[0] + 2 >= x1 && hi[1] + 2 >= y1,
                "frame {fi}: grey {lo:?}..{hi:?}, mask boxes {x0},{y0}..{x1},{y1}"
            );
            framed += 1;
        }
    }
    assert!(framed > 10, "{framed} frames checked");

    // A run that fails (a truncated frame) leaves the earlier run's frames
    // as they were, and no staging folder.
    let before: Vec<Vec<u8>> = (0..seq.num_frames)
        .map(|fi| std::fs::read(out.join(format!("{fi:04}.png"))))
        .collect::<Result<_, _>>()?;
    let frame3 = sd.rgb(3);
    let bytes = std::fs::read(&frame3)?;
    std::fs::write(&frame3, &bytes[..bytes.len() / 2])?;
    let e = mot(&["mot", "overlay", &s, "--tracks", &c, "--out", &o])
        .unwrap_err()
        .to_string();
    assert!(e.contains("0003.png"), "{e}");
    for (fi, b) in before.iter().enumerate() {
        assert_eq!(
            &std::fs::read(out.join(format!("{fi:04}.png")))?,
            b,
            "frame {fi}"
        );
    }
    let left: Vec<_> = std::fs::read_dir(&out)?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    std::fs::write(&frame3, &bytes)?;
    // A file without this scene's rows, and --out inside the scene, are refused.
    let other = dir.path().join("other.csv");
    std::fs::write(
        &other,
        "sequence,frame,id,class,x,y,z\nelse,0,1,chair,0,0,0\n",
    )?;
    // The error of `mot overlay SCENE --tracks CSV --out OUT`.
    let refused = |scene: &str, csv: &str, out: &str| -> String {
        mot(&["mot", "overlay", scene, "--tracks", csv, "--out", out])
            .unwrap_err()
            .to_string()
    };
    let e = refused(&s, &other.to_string_lossy(), &o);
    assert!(
        e.contains("no row of sequence `scene_00001`") && e.contains("else"),
        "{e}"
    );
    let e = refused(&s, &c, &scene.join("overlay").to_string_lossy());
    assert!(e.contains("lies in or holds a scene"), "{e}");
    // A dataset root is not a scene, and the frames do not go among scenes.
    let r = root.to_string_lossy();
    let e = refused(&r, &c, &o);
    assert!(e.contains("not a scene folder"), "{e}");
    let e = refused(&s, &c, &r);
    assert!(e.contains("lies in or holds a scene"), "{e}");
    let e = refused(
        &s,
        &c,
        &root.join("scene_00000").join("rgb").to_string_lossy(),
    );
    assert!(e.contains("lies in or holds a scene"), "{e}");
    // A file as --out is named as such.
    let e = refused(&s, &c, &csv.to_string_lossy());
    assert!(e.contains("is a file"), "{e}");
    Ok(())
}

#[test]
fn track_shapes_are_drawn_onto_their_objects() -> anyhow::Result<()> {
    // Exact oracle detections: each track's shape is its object's grid and
    // its rows its poses, so the dots land on the objects' pixels.
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("data");
    crate::track::generate(&root, 7474)?;
    let scene = root.join("scene_00000");
    let p = |x: &std::path::Path| x.to_string_lossy().into_owned();
    let (csv, shapes) = (dir.path().join("t.csv"), dir.path().join("shapes"));
    let (plain, dotted) = (dir.path().join("plain"), dir.path().join("dotted"));
    mot(&[
        "mot",
        "track",
        &p(&scene),
        "--oracle-noise",
        "none",
        "--out",
        &p(&csv),
        "--shapes",
        &p(&shapes),
    ])?;
    let base = [
        "mot",
        "overlay",
        &p(&scene),
        "--tracks",
        &p(&csv),
        "--label",
        "none",
    ];
    let mut a = base.to_vec();
    let o1 = p(&plain);
    a.extend(["--out", &o1]);
    mot(&a)?;
    let mut b = base.to_vec();
    let (o2, sh) = (p(&dotted), p(&shapes));
    b.extend(["--out", &o2, "--shapes", &sh]);
    mot(&b)?;
    let sd = SceneDir::new(&scene);
    let seq = sd.read_sequence()?;
    let (mut dots, mut on_objects) = (0usize, 0usize);
    for fi in 0..seq.num_frames {
        let name = format!("{fi:04}.png");
        let (_, _, with) = read_rgb8(&dotted.join(&name))?;
        let (_, _, without) = read_rgb8(&plain.join(&name))?;
        let (_, _, inst) = motfront::io::read_gray16(&sd.instance(fi))?;
        for (i, (x, y)) in with.chunks(3).zip(without.chunks(3)).enumerate() {
            if x != y {
                dots += 1;
                on_objects += usize::from(inst[i] != 0);
            }
        }
    }
    eprintln!("{on_objects} of {dots} shape dots on object pixels");
    assert!(dots > 1000, "{dots} dots");
    // Surface voxel centres lie half a voxel inside the surface; the few
    // off the objects are rounding at their outlines.
    assert!(
        on_objects as f64 >= 0.95 * dots as f64,
        "{on_objects} of {dots}"
    );
    // A folder without this scene's shapes is an error naming it.
    let other = dir.path().join("other_shapes");
    mot(&[
        "mot",
        "track",
        &p(&root.join("scene_00001")),
        "--out",
        &p(&dir.path().join("o.csv")),
        "--shapes",
        &p(&other),
    ])?;
    let mut c = base.to_vec();
    let (o3, oth) = (p(&dir.path().join("o3")), p(&other));
    c.extend(["--out", &o3, "--shapes", &oth]);
    let e = mot(&c).err().map(|e| format!("{e:#}")).unwrap_or_default();
    assert!(e.contains("no shape of the tracks of `scene_00000`"), "{e}");
    Ok(())
}
