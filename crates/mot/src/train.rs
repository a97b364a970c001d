//! `mot train ...`: training the learned stages. `mot train tracker` trains
//! the graph tracker.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use graph_tracker::model::ModelConfig;
use graph_tracker::post::{FillConfig, PostConfig, SmoothConfig};
use graph_tracker::train::{check_resume, train, TrainConfig};
use graph_tracker::ModelFile;

use crate::track::{read_scenes, scene_dirs, DetectionArgs, DetectionsArg};
use graph_tracker::source::SceneData;

/// Arguments of `mot train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to train.
    #[command(subcommand)]
    pub what: What,
}

/// The trainable stages.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Train the graph tracker on a dataset's train split (validation on its val split).
    ///
    /// Ctrl-C or SIGTERM stops before the next step, keeping the last
    /// completed epoch, and exits with code 130 (run the same command again
    /// to resume); a second one quits at once.
    Tracker(TrackerArgs),
    /// Train the detector (Mask R-CNN with NOCS and voxel heads) on a dataset's train split.
    ///
    /// Ctrl-C or SIGTERM saves a checkpoint at the next step and exits with
    /// code 130 (continue with --resume); a second one quits at once,
    /// keeping the last checkpoint saved.
    Detector(crate::train_detector::DetectorArgs),
    /// Retrain a trained detector's voxel head alone, on frozen RoI features of a dataset's train split.
    ///
    /// Ctrl-C or SIGTERM saves a checkpoint at the next step and exits with
    /// code 130 (continue with --resume); a second one quits at once,
    /// keeping the last checkpoint saved.
    VoxelHead(crate::train_voxel::VoxelHeadArgs),
    /// Fit a trained detector's class rescorer (depth geometry) on scenes it never trained on.
    Rescorer(crate::train_rescorer::RescorerArgs),
    /// Fit a trained detector's centre refiner (where posed detections' true centres lie) on scenes it never trained on.
    CentreRefiner(crate::train_centre::CentreArgs),
}

/// Arguments of `mot train tracker`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct TrackerArgs {
    /// Dataset root (with `dataset.json`).
    #[arg(long)]
    pub data: PathBuf,
    /// Detection source settings.
    #[command(flatten)]
    pub det: DetectionArgs,
    /// Output model folder. A run's checkpoint there is resumed, with the
    /// settings it was started with (other settings are an error listing
    /// them); a folder holding a model but no run to resume is refused
    /// rather than overwritten.
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    pub out: PathBuf,
    /// Epochs.
    #[arg(long, default_value_t = 20, value_parser = crate::at_least_one)]
    pub epochs: usize,
    /// Learning rate.
    #[arg(long, default_value_t = 1e-3, value_parser = crate::positive_finite)]
    pub lr: f64,
    /// L2 weight decay.
    #[arg(long, default_value_t = 1e-4, value_parser = crate::non_negative_finite)]
    pub weight_decay: f64,
    /// Seed of weights, order and oracle corruption.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ablation: no voxel node features.
    #[arg(long)]
    pub no_geometry: bool,
    /// Ablation: no relative pose edge features.
    #[arg(long)]
    pub no_pose: bool,
    /// Use at most this many training scenes.
    #[arg(long, value_parser = crate::at_least_one)]
    pub max_scenes: Option<usize>,
    /// Whether the trained tracker fills bridged gaps by default (saved in
    /// its config; `mot track --fill-gaps/--no-fill-gaps` override it).
    /// Default: true with oracle detections, false with model detections,
    /// where filling gains nothing on the val split (MOTA 42.3 % with it
    /// against 42.4 % without for the shipped on-model tracker; −59.2 %
    /// against −37.6 % before tracks shorter than 5 detections were
    /// dropped; docs/tracker.md). Training itself never fills gaps.
    #[arg(long, value_name = "BOOL")]
    pub fill_gaps: Option<bool>,
    /// The trained tracker's default smoothing of its tracks' centres:
    /// the standard deviation in frames, 0 for none (`mot track --smooth /
    /// --no-smooth` override it). Default: none with oracle detections, 8
    /// with model detections, whose centres carry independent errors of
    /// tens of centimetres (docs/tracker.md).
    #[arg(long, value_name = "SIGMA", value_parser = crate::non_negative_finite)]
    pub smooth: Option<f64>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Insist on continuing the run in --out: an error when --out holds
    /// none, instead of starting one. Running the same command again
    /// resumes without it; the flag is for scripts, and matches `mot train
    /// detector --resume`
    #[arg(long)]
    pub resume: bool,
}

impl TrackerArgs {
    /// The saved tracker's post-association defaults.
    fn post(&self) -> anyhow::Result<PostConfig> {
        let oracle = self.det.detections == DetectionsArg::Oracle;
        let fill = self.fill_gaps.unwrap_or(oracle);
        let sigma = self.smooth.unwrap_or(if oracle { 0.0 } else { 8.0 });
        let smooth = if sigma == 0.0 {
            SmoothConfig::default()
        } else {
            SmoothConfig::with_sigma(sigma)
        };
        smooth.validate(&format!("--smooth {sigma} (0 for none)"))?;
        Ok(PostConfig {
            fill: if fill {
                FillConfig::default()
            } else {
                FillConfig::off()
            },
            smooth,
            ..PostConfig::default()
        })
    }
}

/// Refuses an `--out` folder that already holds a model (its weights
/// file), unless `overwrite`: the fitting stages write a whole model there
/// and would replace it.
pub(crate) fn refuse_model_in(out: &std::path::Path, overwrite: bool) -> anyhow::Result<()> {
    crate::check_output_folder("--out", out)?;
    let w = out.join(detector::WEIGHTS_FILE);
    if w.exists() && !overwrite {
        anyhow::bail!(
            "--out {}: {} already exists; pass --overwrite to replace that model, or choose \
             another folder (nothing was changed)",
            out.display(),
            w.display()
        );
    }
    Ok(())
}

/// The model folder a detector stage starts from: `--init`, or the
/// shipped detector.
pub(crate) fn init_model_dir(init: Option<&std::path::Path>) -> anyhow::Result<PathBuf> {
    match init {
        Some(p) => Ok(p.to_path_buf()),
        None => detector::default_model_dir()
            .context("no --init given and the shipped detector model was not found"),
    }
}

/// The scene folders of `splits` in each dataset root, root by root.
/// A scene named twice (the same root or split given twice) is an error:
/// it would count twice, and could leak into validation.
pub(crate) fn split_dirs_of(roots: &[PathBuf], splits: &[String]) -> anyhow::Result<Vec<PathBuf>> {
    let mut dirs = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for root in roots {
        for s in splits {
            for d in detector::data::split_dirs(root, s)
                .with_context(|| format!("{}: split {s:?}", root.display()))?
            {
                let key = d.canonicalize().unwrap_or_else(|_| d.clone());
                if !seen.insert(key) {
                    anyhow::bail!(
                        "{} is selected twice (--data {} / split {s}): give each dataset and \
                         split once",
                        d.display(),
                        root.display()
                    );
                }
                dirs.push(d);
            }
        }
    }
    Ok(dirs)
}

/// Runs `mot train`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    match &a.what {
        What::Tracker(t) => run_tracker(t),
        What::Detector(d) => crate::train_detector::run(d),
        What::VoxelHead(v) => crate::train_voxel::run(v),
        What::Rescorer(r) => crate::train_rescorer::run(r),
        What::CentreRefiner(c) => crate::train_centre::run(c),
    }
}

/// The scenes a run trains or validates on, as the resume check compares
/// them: how many, and a digest (FNV-1a) of each one's name, seed, frame
/// count and objects, so that another dataset (even one with the same
/// scene names) or another `--max-scenes` shows without listing every
/// scene, while the same data moved to another folder still matches.
fn scene_list(scenes: &[SceneData]) -> String {
    use motfront::hash::{fnv1a, FNV1A_OFFSET};
    let mut h = FNV1A_OFFSET;
    let mut eat = |bytes: &[u8]| h = fnv1a(h, bytes);
    for s in scenes {
        let q = &s.seq;
        eat(q.name.as_bytes());
        eat(&[0]);
        eat(&q.seed.to_le_bytes());
        eat(&(q.num_frames as u64).to_le_bytes());
        for o in &q.objects {
            eat(&o.instance_id.to_le_bytes());
            eat(o.class.name().as_bytes());
        }
    }
    format!("{} ({h:016x})", crate::count(scenes.len(), "scene"))
}

/// What a tracker run trains on, recorded in its state so that a resume
/// on other data (another dataset, `--max-scenes`, another detection
/// source, corruption or detector setting) is refused instead of mixing
/// two trainings. Each setting is its own field, named in a refusal; the
/// detector folder is the one loaded (`--detector-model`,
/// `$MOT_DETECTOR_MODEL` or the default), resolved.
fn data_record(a: &TrackerArgs, train: &[SceneData], val: &[SceneData]) -> serde_json::Value {
    let s = &a.det.settings;
    let detections = match a.det.detections {
        DetectionsArg::Oracle => serde_json::json!({
            "source": "oracle",
            "oracle_noise": format!("{:?}", s.oracle_noise),
        }),
        DetectionsArg::Model => {
            let dir = match &s.detector_model {
                Some(d) => d.clone(),
                None => detector::default_model_dir().unwrap_or_default(),
            };
            let dir = dir.canonicalize().unwrap_or(dir);
            serde_json::json!({
                "source": "model",
                "detector_model": dir.display().to_string(),
                "detector_threshold": s.detector_threshold,
                "detector_cross_class_nms": s.detector_cross_class_nms,
                "detector_proposals": s.detector_proposals,
                "detector_rescorer": s.detector_rescorer,
                "no_centre_refiner": s.no_centre_refiner,
                "pose_rotation": format!("{:?}", s.pose_rotation),
            })
        }
    };
    serde_json::json!({
        "train": scene_list(train),
        "val": scene_list(val),
        "detections": detections,
    })
}

fn run_tracker(a: &TrackerArgs) -> anyhow::Result<ExitCode> {
    if a.no_geometry && a.no_pose {
        anyhow::bail!("--no-geometry and --no-pose together leave the network no features");
    }
    if a.det.settings.oracle_seed.is_some() {
        anyhow::bail!(
            "--oracle-seed sets the corruption of `mot track` and `mot demo`; training draws \
             each epoch's corruption anew from --seed"
        );
    }
    if !a.data.exists() {
        anyhow::bail!("--data {}: no such folder", a.data.display());
    }
    if !motfront::io::is_dataset_root(&a.data) {
        anyhow::bail!(
            "--data {}: training needs a dataset root (dataset.json with train and val splits), \
             not a scene folder or another folder",
            a.data.display()
        );
    }
    crate::check_output_folder("--out", &a.out)?;
    let mut train_dirs = scene_dirs(&a.data, Some("train"))?;
    if let Some(m) = a.max_scenes {
        train_dirs.truncate(m);
    }
    let val_dirs = scene_dirs(&a.data, Some("val"))?;
    let train_sc = read_scenes(&train_dirs, a.det.detections)?;
    let val_sc = read_scenes(&val_dirs, a.det.detections)?;
    let model = ModelConfig {
        use_geometry: !a.no_geometry,
        use_pose: !a.no_pose,
        ..ModelConfig::default()
    };
    let file = ModelFile {
        model,
        post: a.post()?,
        info: serde_json::json!({
            "data": data_record(a, &train_sc, &val_sc),
            // Where the data was, for the record; not compared on resume,
            // so the same data may move.
            "dataset_root": a.data.canonicalize().unwrap_or_else(|_| a.data.clone()),
        }),
        ..Default::default()
    };
    let tc = TrainConfig {
        epochs: a.epochs,
        lr: a.lr,
        weight_decay: a.weight_decay,
        seed: a.seed,
        ..Default::default()
    };
    // Before the detections are computed (minutes with the detector).
    let resumed = check_resume(&file, &tc, &a.out)
        .with_context(|| format!("resuming {}", a.out.display()))?;
    if a.resume && resumed.is_none() {
        anyhow::bail!(
            "--resume: {} holds no run to resume (no checkpoint.safetensors with its \
             state.json); without --resume the same command starts one",
            a.out.display()
        );
    }
    if let Some(state) = resumed {
        if state.epoch >= a.epochs {
            errln!(
                "note: {} has been trained for {} already; --epochs {} asks for no more, so \
                 nothing is trained (pass more --epochs to continue)",
                a.out.display(),
                crate::count(state.epoch, "epoch"),
                a.epochs
            );
            // Before the detections are computed: there is nothing to use
            // them for.
            return Ok(ExitCode::SUCCESS);
        }
    }
    errln!(
        "training on {}, validating on {}",
        crate::count(train_sc.len(), "scene"),
        val_sc.len()
    );
    if val_sc.is_empty() {
        errln!(
            "note: {}'s val split lists no scenes, so nothing is validated (val MOTA n/a); \
             from 13 scenes on, a generated dataset has all three splits",
            a.data.display()
        );
    }
    let t0 = std::time::Instant::now();
    // Model detections are computed once for both splits.
    let all_dirs: Vec<_> = train_dirs.iter().chain(&val_dirs).cloned().collect();
    let all_sc: Vec<_> = train_sc.iter().chain(&val_sc).collect();
    let source = a.det.source(&all_dirs, &all_sc)?;
    let stop = crate::stop_on_interrupt([
        "mot: stopping before the next step; the epoch in progress is dropped \
         and the last completed epoch's checkpoint kept (Ctrl-C again to quit now)",
        "mot: quitting now; the last completed epoch's checkpoint, if there is one, is kept \
         (run the same command again to resume from it)",
    ]);
    let res = train(
        file,
        &tc,
        &source,
        &train_sc,
        &val_sc,
        &a.out,
        !a.quiet,
        &mut |l| errln!("{l}"),
        &stop,
    );
    let state = match res {
        Err(graph_tracker::Error::Interrupted { completed: 0 }) => {
            errln!("interrupted during the first epoch; nothing was saved");
            return Ok(ExitCode::from(130));
        }
        Err(graph_tracker::Error::Interrupted { completed }) => {
            errln!(
                "interrupted; the checkpoint after epoch {completed} is kept in {} \
                 (run the same command again to resume from it)",
                a.out.display()
            );
            return Ok(ExitCode::from(130));
        }
        r => r.with_context(|| format!("training into {}", a.out.display()))?,
    };
    errln!(
        "done: {}, {}, {:.1} s -> {}",
        crate::count(state.epoch, "epoch"),
        crate::count(state.step, "step"),
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Wrap {
        #[command(flatten)]
        t: TrackerArgs,
    }

    #[test]
    fn gap_filling_defaults_follow_the_detections() -> anyhow::Result<()> {
        let base = ["x", "--data", "d", "--out", "o"];
        let fill = |extra: &[&str]| -> anyhow::Result<bool> {
            let w = Wrap::try_parse_from(base.iter().chain(extra))?;
            Ok(w.t.post()?.fill.enabled)
        };
        assert!(fill(&[])?);
        assert!(!fill(&["--detections", "model"])?);
        assert!(fill(&["--detections", "model", "--fill-gaps", "true"])?);
        assert!(!fill(&["--fill-gaps", "false"])?);
        assert!(Wrap::try_parse_from(base.iter().chain(&["--fill-gaps", "maybe"])).is_err());
        Ok(())
    }

    #[test]
    fn smoothing_defaults_follow_the_detections() -> anyhow::Result<()> {
        let base = ["x", "--data", "d", "--out", "o"];
        let smooth = |extra: &[&str]| -> anyhow::Result<SmoothConfig> {
            Wrap::try_parse_from(base.iter().chain(extra))?
                .t
                .post()
                .map(|p| p.smooth)
        };
        assert!(!smooth(&[])?.enabled);
        assert_eq!(
            smooth(&["--detections", "model"])?,
            SmoothConfig::with_sigma(8.0)
        );
        assert!(!smooth(&["--detections", "model", "--smooth", "0"])?.enabled);
        assert_eq!(smooth(&["--smooth", "3"])?, SmoothConfig::with_sigma(3.0));
        assert!(smooth(&["--smooth", "-1"]).is_err());
        assert!(smooth(&["--smooth", "NaN"]).is_err());
        Ok(())
    }

    /// `--epochs 0` would train nothing, write no model and report
    /// success; a scene folder as `--data` has no splits to train on.
    #[test]
    fn zero_epochs_and_a_scene_folder_are_refused() -> anyhow::Result<()> {
        let base = ["x", "--data", "d", "--out", "o"];
        let e = Wrap::try_parse_from(base.iter().chain(&["--epochs", "0"]))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("--epochs") && e.contains("at least 1"), "{e}");
        for (flag, v) in [
            ("--lr", "nan"),
            ("--lr", "-1"),
            ("--lr", "inf"),
            ("--weight-decay", "-0.1"),
        ] {
            let arg = format!("{flag}={v}");
            let e = Wrap::try_parse_from(base.iter().copied().chain([arg.as_str()]))
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(e.contains(flag), "{flag} {v}: {e}");
        }
        let dir = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(dir.path(), 2, 2)?;
        let scene = dir.path().join("scene_00000");
        let out = dir.path().join("out");
        let w = Wrap::try_parse_from([
            "x",
            "--data",
            scene.to_str().unwrap_or_default(),
            "--out",
            out.to_str().unwrap_or_default(),
        ])?;
        let e = run_tracker(&w.t)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("needs a dataset root") && !e.contains("--split"),
            "{e}"
        );
        assert!(!out.exists());
        Ok(())
    }

    #[test]
    fn a_resume_on_other_data_or_corruption_is_refused() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let (ds, other) = (dir.path().join("ds"), dir.path().join("other"));
        motfront::fixture::write_tiny_dataset(&ds, 3, 3)?;
        motfront::fixture::write_tiny_dataset(&other, 4, 3)?;
        let out = dir.path().join("out");
        let (d, o, d2) = (
            ds.to_str().unwrap_or_default(),
            out.to_str().unwrap_or_default(),
            other.to_str().unwrap_or_default(),
        );
        let run = |extra: &[&str]| -> anyhow::Result<ExitCode> {
            let base = ["x", "--data", d, "--out", o, "--quiet"];
            run_tracker(&Wrap::try_parse_from(base.iter().chain(extra))?.t)
        };
        // --resume with nothing to resume is refused, and starts nothing.
        let fresh = dir.path().join("fresh");
        let w = Wrap::try_parse_from([
            "x",
            "--data",
            d,
            "--out",
            fresh.to_str().unwrap_or_default(),
            "--resume",
        ])?;
        let e = format!("{:#}", run_tracker(&w.t).expect_err("nothing to resume"));
        assert!(e.contains("holds no run to resume"), "{e}");
        assert!(!fresh.exists());
        assert_eq!(run(&["--epochs", "1"])?, ExitCode::SUCCESS);
        // With a run there, --resume continues it as the plain command does.
        assert_eq!(run(&["--epochs", "1", "--resume"])?, ExitCode::SUCCESS);
        for (extra, field) in [
            (
                &["--epochs", "2", "--max-scenes", "1"][..],
                "run.data.train",
            ),
            (
                &["--epochs", "2", "--oracle-noise", "none"][..],
                "run.data.detections.oracle_noise",
            ),
            (&["--epochs", "2", "--lr", "0.5"][..], "run.train.lr"),
        ] {
            let e = format!("{:#}", run(extra).expect_err("other settings"));
            assert!(
                e.contains(field) && e.contains("other settings"),
                "{extra:?}: {e}"
            );
        }
        let w = Wrap::try_parse_from(["x", "--data", d2, "--out", o, "--epochs", "2"])?;
        let e = format!("{:#}", run_tracker(&w.t).expect_err("other dataset"));
        assert!(e.contains("run.data.train"), "{e}");
        // The same data in another folder resumes.
        let moved = dir.path().join("moved");
        std::fs::rename(&ds, &moved)?;
        let m = moved.to_str().unwrap_or_default();
        let w = Wrap::try_parse_from(["x", "--data", m, "--out", o, "--epochs", "1", "--quiet"])?;
        assert_eq!(run_tracker(&w.t)?, ExitCode::SUCCESS);
        std::fs::rename(&moved, &ds)?;
        let e = run(&["--epochs", "2", "--oracle-seed", "3"]).expect_err("oracle seed");
        assert!(e.to_string().contains("--oracle-seed"), "{e}");
        // A model folder inside the dataset is refused.
        let inside = ds.join("model");
        let w = Wrap::try_parse_from([
            "x",
            "--data",
            d,
            "--out",
            inside.to_str().unwrap_or_default(),
        ])?;
        let e = run_tracker(&w.t)
            .expect_err("inside the dataset")
            .to_string();
        assert!(
            e.contains("is or lies in the dataset") && !inside.exists(),
            "{e}"
        );
        // The same settings resume.
        assert_eq!(run(&["--epochs", "2"])?, ExitCode::SUCCESS);
        Ok(())
    }
}
