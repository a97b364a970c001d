//! `mot overlay` end to end: ground-truth boxes drawn onto a generated
//! scene enclose each visible object's mask box, in its track's colour.

use crate::mot;
use motfront::draw::palette;
use motfront::io::{read_rgb8, SceneDir};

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
    assert_eq!(
        mot(&["mot", "overlay", &s, "--tracks", &c, "--out", &o])?,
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
            let col = palette(u64::from(o.instance_id));
            let (mut lo, mut hi) = ([u32::MAX; 2], [0u32; 2]);
            for (i, (d, r)) in drawn.chunks(3).zip(rgb.chunks(3)).enumerate() {
                if d == col && d != r {
                    let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
                    lo = [lo[0].min(x), lo[1].min(y)];
                    hi = [hi[0].max(x), hi[1].max(y)];
                }
            }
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
    Ok(())
}
