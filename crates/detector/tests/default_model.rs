//! The shipped default weights load without setup and detect the objects
//! of a freshly generated scene (a seed never used for training) at the
//! default threshold ν = 0.35.

use candle_core::Device;
use detector::data::OpenScene;
use detector::{Detector, Image};
use motfront::io::SceneDir;
use motfront_gen::assets::AssetLibrary;
use motfront_gen::config::GenConfig;

/// Share of well-visible objects the shipped weights must find.
const MIN_HIT_SHARE: f64 = 0.5;

#[test]
fn default_weights_load_and_run_on_a_fresh_scene() -> anyhow::Result<()> {
    let det = Detector::load_default(&Device::Cpu)?;
    assert_eq!(det.config().preset, "small");
    let cfg = GenConfig {
        num_frames: 3,
        ..Default::default()
    };
    let spec = motfront_gen::sample::sample_scene(&cfg, &AssetLibrary::procedural(), 424_242, 0)?;
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path().join("scene");
    let sd = SceneDir::new(&dir);
    let (seq, _) = motfront_gen::dataset::render_and_write(&spec, &cfg.render, &sd, None)?;
    sd.write_sequence(&seq)?;
    let scene = OpenScene::open(&dir)?;
    let (mut hits, mut visible, mut total_dets) = (0usize, 0usize, 0usize);
    for f in 0..scene.seq.num_frames {
        let a = scene.frame(f)?;
        let dets = det.detect(
            &Image {
                width: a.images.width,
                height: a.images.height,
                rgb: &a.images.rgb,
            },
            Some(&a.images.depth),
        )?;
        total_dets += dets.len();
        for d in &dets {
            assert!(d.score >= det.options.score_threshold);
            assert_eq!(d.voxels.as_ref().map(Vec::len), Some(32 * 32 * 32));
            let m = d.mask.as_ref().map(|m| (m.width * m.height) as usize);
            assert_eq!(m, d.nocs.as_ref().map(Vec::len));
        }
        for o in &scene.seq.frames[f].objects {
            let Some(b) = o.bbox_2d else { continue };
            if o.visible_fraction < 0.3 || o.visible_pixels < 200 {
                continue;
            }
            visible += 1;
            let g = [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32];
            hits += usize::from(dets.iter().any(|d| nn_ops_iou(&d.bbox_2d, &g) >= 0.5));
        }
    }
    eprintln!("{hits} of {visible} well-visible objects found, {total_dets} detections");
    assert!(visible > 0, "the fresh scene shows no object");
    // Most well-visible objects are found (2D IoU ≥ 0.5).
    assert!(
        hits as f64 >= MIN_HIT_SHARE * visible as f64,
        "{hits} of {visible} found"
    );
    // Batched inference over the scene's frames gives one result per frame.
    let frames: Vec<_> = (0..scene.seq.num_frames)
        .map(|f| scene.frame(f))
        .collect::<Result<_, _>>()?;
    let inputs: Vec<detector::FrameInput> = frames
        .iter()
        .enumerate()
        .map(|(i, a)| detector::FrameInput {
            frame: i,
            image: Image {
                width: a.images.width,
                height: a.images.height,
                rgb: &a.images.rgb,
            },
            depth: Some(&a.images.depth),
        })
        .collect();
    let out = det.detect_batch(&inputs)?;
    assert_eq!(out.len(), frames.len());
    assert!(out.iter().all(|f| f.detections.len() == f.embeddings.len()));
    Ok(())
}

fn nn_ops_iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    detector::rpn::iou(a, b)
}
