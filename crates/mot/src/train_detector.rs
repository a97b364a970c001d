//! `mot train detector`: trains the Mask R-CNN with NOCS and voxel heads on
//! a generated dataset's train split, validating on its val split.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use detector::eval::ValMetrics;
use detector::train::{TrainConfig, Trainer};
use detector::{Config, InputKind};
use indicatif::{ProgressBar, ProgressStyle};

/// Input channels.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Input {
    /// RGB.
    Rgb,
    /// RGB plus depth as a fourth channel.
    Rgbd,
}

/// Arguments of `mot train detector`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct DetectorArgs {
    /// Dataset root (with `dataset.json`).
    #[arg(long)]
    pub data: PathBuf,
    /// Start from this trained model folder (fine-tuning: its config and
    /// weights, a fresh optimizer and schedule) instead of random weights.
    /// Its class rescorer and centre refiner are dropped and its voxel
    /// calibration reset.
    #[arg(long, conflicts_with_all = ["preset", "input", "resume"])]
    pub init: Option<PathBuf>,
    /// Model preset: `small` (CPU), `paper` (R50-FPN, GPU) or `tiny` (for
    /// tests) [default: small; with --resume, the run's own].
    #[arg(long)]
    pub preset: Option<String>,
    /// Input channels [default: rgb; with --resume, the run's own].
    #[arg(long, value_enum)]
    pub input: Option<Input>,
    /// Epochs [default: 10; with --resume, the run's own]. On --resume a
    /// larger count continues the run further
    #[arg(long, value_parser = crate::at_least_one)]
    pub epochs: Option<usize>,
    /// Output model folder.
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    pub out: PathBuf,
    /// Continue from the checkpoint in `--out` exactly where it stopped (an
    /// error when `--out` holds none; a checkpoint that a crash cut short
    /// is finished, or dropped for the previous one, first).
    #[arg(long)]
    pub resume: bool,
    /// Peak learning rate (AdamW, linear warmup, cosine decay).
    #[arg(long, default_value_t = 1e-3, value_parser = crate::positive_finite)]
    pub lr: f64,
    /// Warmup steps.
    #[arg(long, default_value_t = 200)]
    pub warmup: u64,
    /// Images per step.
    #[arg(long, default_value_t = 1, value_parser = crate::at_least_one)]
    pub batch: usize,
    /// Use every N-th frame of each training scene.
    #[arg(long, default_value_t = 1, value_parser = crate::at_least_one)]
    pub frame_stride: usize,
    /// Use at most this many training scenes.
    #[arg(long, value_parser = crate::at_least_one)]
    pub max_scenes: Option<usize>,
    /// Validation frames per epoch (0: none).
    #[arg(long, default_value_t = 100)]
    pub val_frames: usize,
    /// Checkpoint every N steps.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
    pub checkpoint_every: u64,
    /// Seed of the weights, data order, augmentation and sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Device for the network.
    #[command(flatten)]
    pub dev: crate::device::DeviceArgs,
}

/// Runs `mot train detector`.
pub fn run(a: &DetectorArgs) -> anyhow::Result<ExitCode> {
    let mut model = Config::preset(a.preset.as_deref().unwrap_or("small"))?;
    model.input = match a.input.unwrap_or(Input::Rgb) {
        Input::Rgb => InputKind::Rgb,
        Input::Rgbd => InputKind::Rgbd,
    };
    let asked_input = model.input;
    let mut tc = TrainConfig {
        // On a resume without --epochs, 1: never more than the run's own,
        // which it keeps.
        epochs: a.epochs.unwrap_or(if a.resume { 1 } else { 10 }),
        batch_size: a.batch,
        lr: a.lr,
        warmup_steps: a.warmup,
        frame_stride: a.frame_stride,
        max_scenes: a.max_scenes,
        checkpoint_every: a.checkpoint_every,
        seed: a.seed,
        init: a.init.clone(),
        ..Default::default()
    };
    tc.eval.max_frames = a.val_frames;
    crate::check_output_folder("--out", &a.out)?;
    let dev = a.dev.open()?;
    let asked = tc.clone();
    let mut trainer =
        Trainer::new(&a.data, model, tc, &a.out, a.resume, &dev).with_context(|| {
            format!(
                "setting up training from {} into {}",
                a.data.display(),
                a.out.display()
            )
        })?;
    if a.resume {
        if let Some(n) = resume_note(&trainer.state.config, &asked, &["epochs", "init"]) {
            errln!("{n}");
        }
        let input = a.input.map(|_| asked_input);
        if let Some(n) = network_note(a.preset.as_deref(), input, trainer.detector.config()) {
            errln!("{n}");
        }
    }
    if !trainer.validates() && trainer.state.config.eval.max_frames > 0 {
        errln!(
            "note: {}'s val split lists no scenes, so no epoch is validated; from 13 scenes on, \
             a generated dataset has all three splits",
            a.data.display()
        );
    }
    let stop = crate::stop_on_interrupt(CHECKPOINT_NOTES);
    let spe = trainer.steps_per_epoch() as u64;
    let epochs = trainer.state.config.epochs;
    let total = spe * epochs as u64;
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
            .context("progress template")?,
    );
    bar.set_position(trainer.state.global_step);
    errln!(
        "training {} ({} per epoch, {}) into {}",
        trainer.detector.config().preset,
        crate::count(spe as usize, "step"),
        crate::count(trainer.state.config.epochs, "epoch"),
        a.out.display()
    );
    let res = trainer.run(
        &stop,
        &mut |r| {
            let l = &r.losses;
            bar.set_position(r.global_step);
            let msg = format!(
                "ep {} loss {:.3} (rpn {:.3}/{:.3} cls {:.3} box {:.3} mask {:.3} nocs {:.3} vox {:.3}) {:.2} img/s",
                r.epoch, l.total, l.rpn_cls, l.rpn_box, l.cls, l.box_reg, l.mask, l.nocs, l.voxel, r.images_per_s
            );
            // Without a terminal the bar is invisible: log every 25 steps instead.
            if bar.is_hidden() && r.global_step % 25 == 0 {
                errln!("step {} {msg}", r.global_step);
            }
            bar.set_message(msg);
        },
        &mut |e| {
            log_line(&bar, epoch_line(e.epoch, epochs, "mean loss", e.losses.total, e.val.as_ref()));
        },
    );
    bar.finish_and_clear();
    let res = res.map(|st| {
        (
            st.global_step,
            st.elapsed_s,
            st.history.last().and_then(|h| h.val.clone()),
        )
    });
    report_outcome(
        res,
        &a.out,
        &trainer.state.config.eval,
        "training the detector",
    )
}

/// What the detector trainers print on a first and a second interrupt.
pub(crate) const CHECKPOINT_NOTES: [&str; 2] = [
    "mot: stopping at the next step to save a checkpoint (Ctrl-C again to quit now)",
    "mot: quitting now; the last checkpoint saved, if one was, is kept (continue with --resume)",
];

/// On `--resume` the network is the run's own: a `--preset` or `--input`
/// given otherwise, as one note; `None` when none is.
fn network_note(preset: Option<&str>, input: Option<InputKind>, run: &Config) -> Option<String> {
    let name = |i: InputKind| match i {
        InputKind::Rgb => "rgb",
        InputKind::Rgbd => "rgbd",
    };
    let mut ignored = Vec::new();
    if let Some(p) = preset.filter(|&p| p != run.preset) {
        ignored.push(format!("--preset {p} (the run's: {})", run.preset));
    }
    if let Some(i) = input.filter(|&i| i != run.input) {
        ignored.push(format!(
            "--input {} (the run's: {})",
            name(i),
            name(run.input)
        ));
    }
    (!ignored.is_empty()).then(|| {
        format!(
            "note: resuming the run's own network; ignored: {}",
            ignored.join(", ")
        )
    })
}

/// On `--resume` the run's own settings are used (more `--epochs`
/// excepted): this command's settings (given or their flags' defaults) that differ from
/// them (leaves named in `skip` aside), as one note; `None` when none do.
pub(crate) fn resume_note<T: serde::Serialize>(
    run: &T,
    asked: &T,
    skip: &[&str],
) -> Option<String> {
    let (r, q) = (
        serde_json::to_value(run).ok()?,
        serde_json::to_value(asked).ok()?,
    );
    let diffs: Vec<String> = motfront::io::json_diffs("", &r, &q)
        .into_iter()
        .map(|d| d.trim_start_matches('.').to_string())
        .filter(|d| {
            let path = d.split(':').next().unwrap_or_default();
            !skip.contains(&path.rsplit('.').next().unwrap_or_default())
        })
        .map(|d| d.replace(" now", " here"))
        .collect();
    // "here" is this command's value, given or its flag's default: a
    // resume without --checkpoint-every is not asking for 200.
    (!diffs.is_empty()).then(|| {
        format!(
            "note: resuming with the run's own settings, where this command's (given or \
             default) differ (only more --epochs is taken): {}",
            diffs.join("; ")
        )
    })
}

/// The line logged after an epoch (`epoch`: 0-based, as in the state file;
/// printed 1-based out of `epochs`, like the tracker's): its mean loss and,
/// when there was validation, its metrics as JSON.
pub(crate) fn epoch_line(
    epoch: usize,
    epochs: usize,
    what: &str,
    loss: f64,
    val: Option<&ValMetrics>,
) -> String {
    let mut line = format!("epoch {}/{epochs}: {what} {loss:.4}", epoch + 1);
    if let Some(v) = val {
        // The headline figures; train_state.json keeps every field.
        let opt = |x: Option<f64>| x.map_or_else(|| "-".to_string(), |x| format!("{x:.3}"));
        line.push_str(&format!(
            ", val box AP50 {:.3}, mask AP50 {:.3}, recall {:.3}, voxel IoU {}, NOCS L1 {}",
            v.box_ap50,
            v.mask_ap50,
            v.recall50_visible,
            opt(v.voxel_iou),
            opt(v.nocs_l1)
        ));
    }
    line
}

/// Prints `line` above the bar, or to stderr when the bar is hidden
/// (`--quiet`), where indicatif drops it.
pub(crate) fn log_line(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        errln!("{line}");
    } else {
        bar.println(line);
    }
}

/// The exit of a training run: its summary and last validation on
/// success (given as steps, seconds, metrics; the validation printed as
/// `mot eval-detector` prints its report, with `eval`'s settings; every
/// field is in the run's train_state.json), exit code 130 with a hint
/// after Ctrl-C, else the error with `what` as context.
pub(crate) fn report_outcome(
    res: detector::Result<(u64, f64, Option<ValMetrics>)>,
    out: &Path,
    eval: &detector::eval::EvalConfig,
    what: &'static str,
) -> anyhow::Result<ExitCode> {
    match res {
        Ok((steps, secs, val)) => {
            errln!("done: {steps} steps in {secs:.0} s -> {}", out.display());
            if let Some(v) = val {
                // Training validates with the detector's centre refiner
                // when the model has one; a fresh model has none.
                let refiner = out.join(detector::CENTRE_FILE).is_file();
                outln!(
                    "last validation:\n{}",
                    crate::eval_detector::render(&v, eval, refiner)
                )?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(detector::Error::Interrupted { step }) => {
            errln!(
                "interrupted at step {step}; checkpoint saved in {} (continue with --resume)",
                out.display()
            );
            Ok(ExitCode::from(130))
        }
        Err(e) => Err(e).context(what),
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    #[test]
    fn a_resume_notes_the_settings_it_ignores() {
        let run = detector::train::TrainConfig {
            lr: 3e-4,
            epochs: 5,
            ..Default::default()
        };
        let asked = detector::train::TrainConfig {
            epochs: 9,
            ..Default::default()
        };
        let n = super::resume_note(&run, &asked, &["epochs", "init"]).expect("a note");
        assert!(
            n.contains("lr: 0.0003 in the run, 0.001 here") && !n.contains("epochs:"),
            "{n}"
        );
        let same = detector::train::TrainConfig {
            epochs: 9,
            ..run.clone()
        };
        assert_eq!(super::resume_note(&run, &same, &["epochs"]), None);
    }

    #[test]
    fn a_resume_notes_a_preset_or_input_other_than_the_runs() {
        use detector::InputKind;
        let mut run = detector::Config::tiny();
        run.input = InputKind::Rgbd;
        assert_eq!(super::network_note(None, None, &run), None);
        assert_eq!(
            super::network_note(Some("tiny"), Some(InputKind::Rgbd), &run),
            None
        );
        let n = super::network_note(Some("small"), Some(InputKind::Rgb), &run).expect("a note");
        assert!(
            n.contains("--preset small (the run's: tiny)")
                && n.contains("--input rgb (the run's: rgbd)"),
            "{n}"
        );
    }

    #[test]
    fn epoch_lines_count_from_one_and_omit_missing_validation() {
        assert_eq!(
            super::epoch_line(0, 5, "mean loss", 1.23456, None),
            "epoch 1/5: mean loss 1.2346"
        );
        let v = detector::eval::ValMetrics::default();
        let line = super::epoch_line(4, 5, "mean voxel loss", 0.5, Some(&v));
        assert_eq!(
            line,
            "epoch 5/5: mean voxel loss 0.5000, val box AP50 0.000, mask AP50 0.000, recall \
             0.000, voxel IoU -, NOCS L1 -"
        );
    }

    #[test]
    fn trains_a_tiny_detector_and_resumes() -> anyhow::Result<()> {
        let data = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(data.path(), 2, 2)?;
        let out = tempfile::tempdir()?;
        let args = |extra: &[&str]| {
            let mut v = vec![
                "mot",
                "train",
                "detector",
                "--preset",
                "tiny",
                "--quiet",
                "--val-frames",
                "0",
            ];
            v.extend_from_slice(&["--data", data.path().to_str().unwrap_or_default()]);
            v.extend_from_slice(&["--out", out.path().to_str().unwrap_or_default()]);
            v.extend_from_slice(extra);
            v.into_iter().map(String::from).collect::<Vec<_>>()
        };
        let code = crate::run(crate::Cli::try_parse_from(args(&["--epochs", "1"]))?)?;
        assert_eq!(code, std::process::ExitCode::SUCCESS);
        for f in [
            detector::WEIGHTS_FILE,
            detector::CONFIG_FILE,
            "optimizer.safetensors",
            "train_state.json",
        ] {
            assert!(out.path().join(f).is_file(), "{f} missing");
        }
        // One more epoch on resume continues the same run.
        crate::run(crate::Cli::try_parse_from(args(&[
            "--epochs", "2", "--resume",
        ]))?)?;
        let state: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.path().join("train_state.json"))?)?;
        assert_eq!(state["global_step"], 4);
        // --resume without --epochs keeps the run's own count: a finished
        // run trains no further (it used to take the default 10).
        let weights = std::fs::read(out.path().join(detector::WEIGHTS_FILE))?;
        crate::run(crate::Cli::try_parse_from(args(&["--resume"]))?)?;
        let state: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.path().join("train_state.json"))?)?;
        assert_eq!(state["global_step"], 4);
        assert_eq!(
            std::fs::read(out.path().join(detector::WEIGHTS_FILE))?,
            weights
        );
        // A resume on other data is refused, naming both.
        let other = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(other.path(), 2, 2)?;
        let mut a = args(&["--resume", "--epochs", "3"]);
        a[9] = other.path().to_string_lossy().into_owned();
        let e = format!(
            "{:#}",
            crate::run(crate::Cli::try_parse_from(a)?).expect_err("other data")
        );
        assert!(e.contains("was started on"), "{e}");
        assert_eq!(
            std::fs::read(out.path().join(detector::WEIGHTS_FILE))?,
            weights
        );
        assert!(
            crate::Cli::try_parse_from(["mot", "train", "detector", "--data", "x"]).is_err(),
            "--out is required"
        );
        assert!(
            crate::Cli::try_parse_from([
                "mot", "train", "detector", "--data", "x", "--out", "y", "--init", "z", "--resume",
            ])
            .is_err(),
            "--init starts a new run, --resume continues one"
        );
        Ok(())
    }
}
