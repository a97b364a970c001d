//! Checkpoints: save/load gives identical outputs; the default weights load
//! and detect objects.

use candle_core::Device;
use detector::{Config, DetectOptions, Detector, Image};

fn outputs(det: &Detector, rgb: &[u8]) -> anyhow::Result<Vec<motfront::Detection>> {
    Ok(det.detect(
        &Image {
            width: 64,
            height: 48,
            rgb,
        },
        None,
    )?)
}

/// A tiny seeded network that keeps every candidate (ν = 0), so that
/// comparisons cover all heads.
fn tiny_keeping_all(seed: u64) -> anyhow::Result<Detector> {
    let mut det = Detector::new(Config::tiny(), seed, &Device::Cpu)?;
    det.options = DetectOptions {
        score_threshold: 0.0,
        ..Default::default()
    };
    Ok(det)
}

/// [`tiny_keeping_all`] (seed 5) and its detections of `rgb` (some).
fn tiny_with_head(rgb: &[u8]) -> anyhow::Result<(Detector, Vec<motfront::Detection>)> {
    let det = tiny_keeping_all(5)?;
    let head = outputs(&det, rgb)?;
    assert!(!head.is_empty());
    Ok((det, head))
}

/// A 32³ grid with every voxel occupied.
fn full_grid() -> motfront::VoxelGrid {
    motfront::VoxelGrid {
        data: vec![1; 32 * 32 * 32],
    }
}

/// The message of loading `dir`, which must fail.
fn load_error(dir: &std::path::Path) -> String {
    Detector::load(dir, &Device::Cpu)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default()
}

/// `det` saved into a fresh folder and loaded back, with `det`'s options.
fn saved_and_loaded(det: &Detector) -> anyhow::Result<(tempfile::TempDir, Detector)> {
    let dir = tempfile::tempdir()?;
    det.save(dir.path())?;
    let mut back = Detector::load(dir.path(), &Device::Cpu)?;
    back.options = det.options.clone();
    Ok((dir, back))
}

/// The message of loading the model in `dir` after removing `tensor` (which
/// must be there) from its prior file.
fn load_error_without_prior_tensor(dir: &std::path::Path, tensor: &str) -> anyhow::Result<String> {
    let prior_file = dir.join(detector::PRIOR_FILE);
    let mut map = candle_core::safetensors::load(&prior_file, &Device::Cpu)?;
    assert!(map.remove(tensor).is_some(), "{tensor} missing");
    candle_core::safetensors::save(&map, &prior_file)?;
    Ok(load_error(dir))
}

#[test]
fn checkpoint_round_trip_gives_identical_outputs() -> anyhow::Result<()> {
    let a = crate::common::synthetic_frame();
    let det = tiny_keeping_all(5)?;
    let (dir, back) = saved_and_loaded(&det)?;
    let (x, y) = (
        outputs(&det, &a.images.rgb)?,
        outputs(&back, &a.images.rgb)?,
    );
    assert!(!x.is_empty());
    assert_eq!(x, y);
    // The weights are as readable as the JSON beside them (safetensors
    // writes through a 0o600 temporary file).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = |n: &str| -> std::io::Result<u32> {
            Ok(std::fs::metadata(dir.path().join(n))?.permissions().mode() & 0o777)
        };
        assert_eq!(mode(detector::WEIGHTS_FILE)?, mode(detector::CONFIG_FILE)?);
    }
    // Another seed gives another network.
    let z = outputs(&tiny_keeping_all(6)?, &a.images.rgb)?;
    assert_ne!(x, z);
    // A missing weights file is a clear error naming it.
    std::fs::remove_file(dir.path().join(detector::WEIGHTS_FILE))?;
    let err = load_error(dir.path());
    assert!(err.contains("model.safetensors"), "{err}");
    Ok(())
}

#[test]
fn weights_with_a_nan_are_a_load_error_naming_the_tensor() -> anyhow::Result<()> {
    let (dir, _) = saved_and_loaded(&tiny_keeping_all(5)?)?;
    let w = dir.path().join(detector::WEIGHTS_FILE);
    let mut map = candle_core::safetensors::load(&w, &Device::Cpu)?;
    let mut names: Vec<String> = map.keys().cloned().collect();
    names.sort();
    let name = names[names.len() / 2].clone();
    let t = &map[&name];
    let mut v = t.flatten_all()?.to_vec1::<f32>()?;
    v[0] = f32::NAN;
    let bad = candle_core::Tensor::from_vec(v, t.shape(), &Device::Cpu)?;
    map.insert(name.clone(), bad);
    candle_core::safetensors::save(&map, &w)?;
    let err = load_error(dir.path());
    assert!(
        err.contains(&format!("`{name}`"))
            && err.contains("NaN")
            && err.contains("model.safetensors"),
        "{err}"
    );
    Ok(())
}

#[test]
fn rpn_proposals_override_the_config() -> anyhow::Result<()> {
    let a = crate::common::synthetic_frame();
    let mut det = tiny_keeping_all(5)?;
    let all = outputs(&det, &a.images.rgb)?;
    // The config's own counts, given explicitly, change nothing.
    let rpn = det.config().rpn.clone();
    det.options.rpn_proposals = Some((rpn.pre_nms_test, rpn.post_nms_test));
    assert_eq!(outputs(&det, &a.images.rgb)?, all);
    // One proposal: at most one detection per class, all from it.
    det.options.rpn_proposals = Some((rpn.pre_nms_test, 1));
    let one = outputs(&det, &a.images.rgb)?;
    assert!(!one.is_empty() && one.len() <= motfront::Class::ALL.len());
    assert!(one.len() < all.len(), "{} vs {}", one.len(), all.len());
    let mut classes: Vec<usize> = one.iter().map(|d| d.class as usize).collect();
    classes.sort_unstable();
    classes.dedup();
    assert_eq!(classes.len(), one.len());
    Ok(())
}

#[test]
fn shape_prior_is_saved_blended_and_required() -> anyhow::Result<()> {
    use motfront::Class;
    let a = crate::common::synthetic_frame();
    let (mut det, head) = tiny_with_head(&a.images.rgb)?;
    // A prior of full grids for every class: with weight w every voxel
    // probability p becomes (1 − w)·p + w.
    let full = full_grid();
    let prior = detector::ShapePrior::from_grids(Class::ALL.iter().map(|&c| (c, &full)));
    det.set_voxel_prior(Some(prior.clone()));
    det.set_voxel_prior_weight(0.25)?;
    assert!(det.set_voxel_prior_weight(1.5).is_err());
    let blended = outputs(&det, &a.images.rgb)?;
    assert_eq!(head.len(), blended.len());
    for (h, b) in head.iter().zip(&blended) {
        let (hv, bv) = (
            h.voxels.as_ref().expect("voxels"),
            b.voxels.as_ref().expect("voxels"),
        );
        for (p, q) in hv.iter().zip(bv) {
            assert!((0.75 * p + 0.25 - q).abs() < 1e-6, "{p} → {q}");
        }
    }
    // Saved and loaded with the model.
    let (dir, back) = saved_and_loaded(&det)?;
    assert_eq!(back.voxel_prior(), Some(&prior));
    assert_eq!(outputs(&back, &a.images.rgb)?, blended);
    // A config that asks for the prior without its file is a clear error.
    std::fs::remove_file(dir.path().join(detector::PRIOR_FILE))?;
    let err = load_error(dir.path());
    assert!(
        err.contains(detector::PRIOR_FILE) && err.contains("voxel_prior_weight"),
        "{err}"
    );
    Ok(())
}

#[test]
fn nearest_shape_priors_are_saved_and_need_the_library() -> anyhow::Result<()> {
    use motfront::{Class, VoxelGrid};
    let a = crate::common::synthetic_frame();
    let mut det = tiny_keeping_all(5)?;
    // Without a prior, neighbours cannot be asked for.
    assert!(det.set_voxel_prior_neighbours(1).is_err());
    // Two shapes per class, full and empty: with w = 1 and k = 1 every
    // detection's voxels are one of them, whichever is nearer its head.
    let full = full_grid();
    let empty = VoxelGrid::default();
    let prior = detector::ShapePrior::from_grids(
        Class::ALL.iter().flat_map(|&c| [(c, &full), (c, &empty)]),
    );
    det.set_voxel_prior(Some(prior));
    det.set_voxel_prior_weight(1.0)?;
    det.set_voxel_prior_neighbours(1)?;
    let out = outputs(&det, &a.images.rgb)?;
    assert!(!out.is_empty());
    for d in &out {
        let v = d.voxels.as_ref().expect("voxels");
        assert!(v.iter().all(|&p| p == v[0]) && (v[0] == 0.0 || v[0] == 1.0));
    }
    // Saved and loaded with the model.
    let (dir, back) = saved_and_loaded(&det)?;
    assert_eq!(back.config().roi.voxel_prior_neighbours, 1);
    assert_eq!(outputs(&back, &a.images.rgb)?, out);
    // A prior file holding only the means (as written before the library
    // existed) cannot serve k > 0: a clear error naming the file.
    let err = load_error_without_prior_tensor(dir.path(), "library")?;
    assert!(
        err.contains(detector::PRIOR_FILE) && err.contains("voxel_prior_neighbours"),
        "{err}"
    );
    // Saving such a model is refused before anything is written.
    let means_only = detector::ShapePrior::load(&dir.path().join(detector::PRIOR_FILE))?;
    assert!(!means_only.has_library());
    det.set_voxel_prior(Some(means_only));
    let fresh = tempfile::tempdir()?;
    let err = det.save(fresh.path()).expect_err("k > 0 without a library");
    assert!(err.to_string().contains("voxel_prior_neighbours"), "{err}");
    assert_eq!(std::fs::read_dir(fresh.path())?.count(), 0);
    Ok(())
}

#[test]
fn per_class_prior_settings_apply_per_class_and_are_checked() -> anyhow::Result<()> {
    use detector::PriorSettings;
    use motfront::{Class, VoxelGrid};
    let a = crate::common::synthetic_frame();
    let (mut det, head) = tiny_with_head(&a.images.rgb)?;
    // Full and empty shapes: each class's mean is 0.5 everywhere.
    let full = full_grid();
    let empty = VoxelGrid::default();
    det.set_voxel_prior(Some(detector::ShapePrior::from_grids(
        Class::ALL.iter().flat_map(|&c| [(c, &full), (c, &empty)]),
    )));
    // Every class takes the class mean alone, except the first
    // detection's class, which keeps its head (the shared weight is 0).
    let kept = head[0].class;
    let entries: Vec<PriorSettings> = Class::ALL
        .iter()
        .map(|&c| PriorSettings {
            weight: if c == kept { 0.0 } else { 1.0 },
            neighbours: if c == kept { 1 } else { 0 },
            extent_weight: 0.0,
        })
        .collect();
    det.set_voxel_prior_per_class(entries.clone())?;
    let out = outputs(&det, &a.images.rgb)?;
    assert_eq!(out.len(), head.len());
    for (d, h) in out.iter().zip(&head) {
        let v = d.voxels.as_ref().expect("voxels");
        if d.class == kept {
            assert_eq!(d.voxels, h.voxels);
        } else {
            assert!(v.iter().all(|&p| p == 0.5), "{:?}", d.class);
        }
    }
    // Saved and loaded with the model.
    let (dir, back) = saved_and_loaded(&det)?;
    assert_eq!(back.config().roi.voxel_prior_per_class, entries);
    assert_eq!(outputs(&back, &a.images.rgb)?, out);
    // A prior without its library cannot serve the entry with k = 1: a
    // load error naming the file and the field.
    let err = load_error_without_prior_tensor(dir.path(), "library")?;
    assert!(
        err.contains(detector::PRIOR_FILE)
            && err.contains("voxel_prior_neighbours")
            && err.contains("voxel_prior_per_class"),
        "{err}"
    );
    // Bad entries are refused, naming the field.
    {
        let mut e = |v: Vec<PriorSettings>| {
            det.set_voxel_prior_per_class(v)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        };
        let ok = entries[0];
        assert!(e(vec![ok; 3]).contains("roi.voxel_prior_per_class"));
        let mut bad = entries.clone();
        bad[1].weight = 2.0;
        assert!(e(bad).contains("roi.voxel_prior_per_class[1].weight"));
        let mut bad = entries.clone();
        bad[2].extent_weight = 0.5;
        assert!(e(bad).contains("roi.voxel_prior_per_class[2].extent_weight"));
        let mut bad = entries;
        bad[3].extent_weight = f32::NAN;
        assert!(e(bad).contains("roi.voxel_prior_per_class[3].extent_weight"));
    }
    // Empty restores the shared settings.
    det.set_voxel_prior_per_class(Vec::new())?;
    assert_eq!(outputs(&det, &a.images.rgb)?, head);
    Ok(())
}

#[test]
fn extent_guided_priors_are_saved_and_need_the_regressor() -> anyhow::Result<()> {
    use detector::extents::{ExtentRegressor, EXTENT_FEATURES};
    use motfront::{Class, VoxelGrid};
    let a = crate::common::synthetic_frame();
    let mut det = tiny_keeping_all(5)?;
    // Two shapes per class, x < 10 and x < 20 (extents 10 and 20 along x).
    let shape = |n: usize| VoxelGrid {
        data: (0..32 * 32 * 32).map(|i| u8::from(i / 1024 < n)).collect(),
    };
    let (narrow, wide) = (shape(10), shape(20));
    let mut prior = detector::ShapePrior::from_grids(
        Class::ALL.iter().flat_map(|&c| [(c, &narrow), (c, &wide)]),
    );
    det.set_voxel_prior(Some(prior.clone()));
    det.set_voxel_prior_weight(1.0)?;
    det.set_voxel_prior_neighbours(1)?;
    // Without a regressor the extent weight cannot be set.
    assert!(det.set_voxel_prior_extent_weight(0.5).is_err());
    assert!(det.set_voxel_prior_extent_weight(-1.0).is_err());
    // A regressor that predicts the wide shape's extents for every class
    // (intercept only): with a large extent weight every detection gets
    // the wide shape, whatever its head says.
    let mut w = vec![0f32; 7 * (EXTENT_FEATURES + 1) * 3];
    for c in 0..7 {
        let b = (c * (EXTENT_FEATURES + 1) + EXTENT_FEATURES) * 3;
        w[b..b + 3].copy_from_slice(&[20.0, 32.0, 32.0]);
    }
    prior.set_extent_regressor(ExtentRegressor::from_parts(w, [true; 7]));
    det.set_voxel_prior(Some(prior));
    det.set_voxel_prior_extent_weight(10.0)?;
    let out = outputs(&det, &a.images.rgb)?;
    assert!(!out.is_empty());
    let want: Vec<f32> = wide.data.iter().map(|&v| f32::from(v)).collect();
    for d in &out {
        assert_eq!(d.voxels.as_ref(), Some(&want));
    }
    // Saved and loaded with the model.
    let (dir, back) = saved_and_loaded(&det)?;
    assert_eq!(back.config().roi.voxel_prior_extent_weight, 10.0);
    assert_eq!(back.voxel_prior(), det.voxel_prior());
    assert_eq!(outputs(&back, &a.images.rgb)?, out);
    // A prior file without the regressor cannot serve it: a clear error
    // naming the file and the field.
    let err = load_error_without_prior_tensor(dir.path(), "extent_regressor")?;
    assert!(
        err.contains(detector::PRIOR_FILE) && err.contains("voxel_prior_extent_weight"),
        "{err}"
    );
    Ok(())
}

#[test]
fn class_rescorer_is_applied_saved_and_needs_depth() -> anyhow::Result<()> {
    use detector::rescore::{ClassRescorer, FEATURES, OUTPUTS};
    use detector::FrameInput;
    let dev = Device::Cpu;
    let a = crate::common::synthetic_frame();
    let intrinsics = motfront::Intrinsics {
        fx: 60.0,
        fy: 60.0,
        cx: 32.0,
        cy: 24.0,
        width: 64,
        height: 48,
    };
    let mut det = Detector::new(Config::tiny(), 5, &dev)?;
    let run = |det: &Detector,
               depth: bool,
               intrinsics: Option<motfront::Intrinsics>|
     -> detector::Result<Vec<motfront::Detection>> {
        let input = FrameInput {
            frame: 0,
            image: Image {
                width: 64,
                height: 48,
                rgb: &a.images.rgb,
            },
            depth: depth.then_some(&a.images.depth[..]),
            intrinsics,
        };
        det.detect_frame(&input)
    };
    // The untrained box head is close to uniform: nothing passes ν = 0.35.
    assert!(run(&det, true, None)?.is_empty());
    // A rescorer whose last bias favours the sofa turns RoIs into sofas.
    let hidden = 4;
    let mut b2 = vec![0.0; OUTPUTS];
    b2[1 + motfront::Class::Sofa.index()] = 20.0;
    let r = ClassRescorer {
        intrinsics,
        hidden,
        embedding: 0,
        mean: vec![0.0; FEATURES],
        std: vec![1.0; FEATURES],
        w1: vec![0.01; hidden * FEATURES],
        b1: vec![0.0; hidden],
        w2: vec![0.0; OUTPUTS * hidden],
        b2,
    };
    det.set_rescorer(Some(r.clone()));
    let sofas = run(&det, true, None)?;
    assert!(!sofas.is_empty());
    assert!(sofas
        .iter()
        .all(|d| d.class == motfront::Class::Sofa && d.score > 0.99));
    assert_eq!(run(&det, true, Some(intrinsics))?, sofas);
    // Saved and loaded with the model, giving the same detections.
    let dir = tempfile::tempdir()?;
    det.save(dir.path())?;
    let back = Detector::load(dir.path(), &dev)?;
    assert_eq!(back.rescorer(), Some(&r));
    assert_eq!(run(&back, true, None)?, sofas);
    // Depth is required; a camera of another size must be given.
    let err = run(&det, false, None).unwrap_err().to_string();
    assert!(err.contains("frames[0].depth"), "{err}");
    let mut other = r.clone();
    other.intrinsics.width = 320;
    det.set_rescorer(Some(other));
    let err = run(&det, true, None).unwrap_err().to_string();
    assert!(err.contains("intrinsics"), "{err}");
    assert!(run(&det, true, Some(intrinsics)).is_ok());
    // Sofa and bed about equally likely: most kept boxes come twice, once
    // per class, unless the cross-class NMS drops the lower-scoring one.
    let mut two = r.clone();
    two.b2[1 + motfront::Class::Bed.index()] = 20.0;
    det.set_rescorer(Some(two));
    det.options.max_detections = 1000;
    let twins = |v: &[motfront::Detection]| {
        let mut n = 0;
        for (i, d) in v.iter().enumerate() {
            for e in &v[i + 1..] {
                n += usize::from(nn_ops::boxes::iou(&d.bbox_2d, &e.bbox_2d) > 0.9);
            }
        }
        n
    };
    let both = run(&det, true, Some(intrinsics))?;
    assert!(twins(&both) > 0);
    det.options.cross_class_nms_iou = 0.9;
    let one = run(&det, true, Some(intrinsics))?;
    assert_eq!(twins(&one), 0);
    assert!(!one.is_empty() && one.len() < both.len());
    assert!(one.iter().all(|d| both.contains(d)));
    det.options.cross_class_nms_iou = 1.0;
    // Saving a model without a rescorer removes the old file.
    det.set_rescorer(None);
    det.save(dir.path())?;
    assert!(!dir.path().join(detector::RESCORER_FILE).exists());
    // A corrupt rescorer file is an error naming it.
    std::fs::write(dir.path().join(detector::RESCORER_FILE), b"{")?;
    let err = load_error(dir.path());
    assert!(err.contains(detector::RESCORER_FILE), "{err}");
    // An older folder's JSON rescorer still loads, to the same values, and
    // saving the model writes the safetensors file in its place.
    std::fs::remove_file(dir.path().join(detector::RESCORER_FILE))?;
    let legacy = dir.path().join(detector::LEGACY_RESCORER_FILE);
    std::fs::write(&legacy, serde_json::to_vec(&r)?)?;
    let old = Detector::load(dir.path(), &dev)?;
    assert_eq!(old.rescorer(), Some(&r));
    old.save(dir.path())?;
    assert!(dir.path().join(detector::RESCORER_FILE).is_file() && !legacy.exists());
    assert_eq!(Detector::load(dir.path(), &dev)?.rescorer(), Some(&r));
    Ok(())
}
