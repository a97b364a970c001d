//! `mot train voxel-head`: retrains a trained detector's voxel head alone,
//! on frozen RoI features of the dataset's train split, validating the whole
//! detector on its val split after every epoch.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use detector::voxel_stage::{VoxelStage, VoxelStageConfig};
use indicatif::{ProgressBar, ProgressStyle};

use crate::train_detector::{log_line, report_outcome, CHECKPOINT_NOTES};

/// Arguments of `mot train voxel-head`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct VoxelHeadArgs {
    /// Dataset root (with `dataset.json`).
    #[arg(long)]
    pub data: PathBuf,
    /// The trained detector whose voxel head is replaced [default:
    /// $MOT_DETECTOR_MODEL when set, else the shipped model].
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Output model folder (a complete detector, plus the stage's checkpoint).
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    pub out: PathBuf,
    /// Continue from the checkpoint in `--out` exactly where it stopped (an
    /// error when `--out` holds none; a checkpoint that a crash cut short
    /// is finished, or dropped for the previous one, first).
    #[arg(long)]
    pub resume: bool,
    /// Epochs over the cached RoIs [default: 8; with --resume, the run's
    /// own]. On --resume a larger count continues the run further
    #[arg(long, value_parser = crate::at_least_one)]
    pub epochs: Option<usize>,
    /// RoIs per step.
    #[arg(long, default_value_t = 32, value_parser = crate::at_least_one)]
    pub batch: usize,
    /// Peak learning rate (AdamW, linear warmup, cosine decay).
    #[arg(long, default_value_t = 1e-3, value_parser = crate::positive_finite)]
    pub lr: f64,
    /// Decoupled weight decay (AdamW) on the head's weights of rank ≥ 2.
    #[arg(long, default_value_t = 1e-4, value_parser = crate::non_negative_finite)]
    pub weight_decay: f64,
    /// Warmup steps.
    #[arg(long, default_value_t = 100)]
    pub warmup: u64,
    /// Use every N-th frame of each training scene.
    #[arg(long, default_value_t = 2, value_parser = crate::at_least_one)]
    pub frame_stride: usize,
    /// Use at most this many training scenes.
    #[arg(long, value_parser = crate::at_least_one)]
    pub max_scenes: Option<usize>,
    /// Jittered copies of each object's box besides the box itself.
    #[arg(long, default_value_t = 2, value_parser = crate::jitter_count)]
    pub jitter_boxes: usize,
    /// Train the `--init` model's own voxel head further (fine-tuning, e.g.
    /// on new scenes) instead of a new one; it keeps that head's widths.
    #[arg(long, conflicts_with_all = ["fc", "reduce", "channels"])]
    pub warm_start: bool,
    /// Weight of a soft-IoU loss added to the balanced voxel BCE (0: the
    /// paper's loss alone).
    #[arg(long, default_value_t = 0.0)]
    pub iou_loss: f64,
    /// Width of the head's global path (`roi.voxel_fc`; 0: the paper's reshape).
    #[arg(long, default_value_t = 256)]
    pub fc: usize,
    /// Channels of the head's 4³ volume with `--fc` > 0, else of its 1×1
    /// reduction (`roi.voxel_reduce`).
    #[arg(long, default_value_t = 32)]
    pub reduce: usize,
    /// Channels of the two hidden transposed 3D convs (`roi.voxel_channels`).
    #[arg(long, value_delimiter = ',', default_value = "32,16")]
    pub channels: Vec<usize>,
    /// Validation frames per epoch (0: none).
    #[arg(long, default_value_t = 100)]
    pub val_frames: usize,
    /// Checkpoint every N steps.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub checkpoint_every: u64,
    /// Seed of the new head, the augmentation, the box jitter and the order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Device for the network.
    #[command(flatten)]
    pub dev: crate::device::DeviceArgs,
}

/// Runs `mot train voxel-head`.
pub fn run(a: &VoxelHeadArgs) -> anyhow::Result<ExitCode> {
    let init = crate::train::init_model_dir(a.init.as_deref())?;
    let [c1, c2] = a.channels[..] else {
        anyhow::bail!("--channels takes two values, e.g. 32,16");
    };
    let mut cfg = VoxelStageConfig {
        jitter_boxes: a.jitter_boxes,
        voxel_reduce: a.reduce,
        voxel_fc: a.fc,
        voxel_channels: [c1, c2],
        warm_start: a.warm_start,
        iou_loss_weight: a.iou_loss,
        ..Default::default()
    };
    let t = &mut cfg.train;
    // On a resume without --epochs, 1: never more than the run's own,
    // which it keeps.
    t.epochs = a.epochs.unwrap_or(if a.resume { 1 } else { 8 });
    t.batch_size = a.batch;
    t.lr = a.lr;
    t.weight_decay = a.weight_decay;
    t.warmup_steps = a.warmup;
    t.frame_stride = a.frame_stride;
    t.max_scenes = a.max_scenes;
    t.checkpoint_every = a.checkpoint_every;
    t.seed = a.seed;
    t.eval.max_frames = a.val_frames;
    let style = ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
        .context("progress template")?;
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(style);
    bar.set_message("caching RoI features");
    crate::check_output_folder("--out", &a.out)?;
    let dev = a.dev.open()?;
    let asked = cfg.clone();
    let mut stage = VoxelStage::new(
        &a.data,
        &init,
        cfg,
        &a.out,
        a.resume,
        &dev,
        &mut |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )
    .with_context(|| {
        format!(
            "setting up the voxel stage from {} on {} into {}",
            init.display(),
            a.data.display(),
            a.out.display()
        )
    })?;
    if a.resume {
        // A warm start took its widths from the init model, whatever the
        // (default) width flags said.
        let skip: &[&str] = if stage.state.config.warm_start {
            &[
                "epochs",
                "init",
                "voxel_reduce",
                "voxel_fc",
                "voxel_channels",
            ]
        } else {
            &["epochs", "init"]
        };
        if let Some(n) = crate::train_detector::resume_note(&stage.state.config, &asked, skip) {
            errln!("{n}");
        }
    }
    let stop = crate::stop_on_interrupt(CHECKPOINT_NOTES);
    let spe = stage.steps_per_epoch() as u64;
    let epochs = stage.state.config.train.epochs;
    bar.set_length(spe * epochs as u64);
    bar.set_position(stage.state.global_step);
    errln!(
        "training the voxel head on {} cached RoIs ({} per epoch, {}) into {}",
        stage.rois(),
        crate::count(spe as usize, "step"),
        crate::count(epochs, "epoch"),
        a.out.display()
    );
    let res = stage.run(
        &stop,
        &mut |r| {
            bar.set_position(r.global_step);
            let msg = format!(
                "ep {} vox {:.4} lr {:.2e} {:.0} RoI/s",
                r.epoch, r.losses.voxel, r.lr, r.images_per_s
            );
            if bar.is_hidden() && r.global_step % 100 == 0 {
                errln!("step {} {msg}", r.global_step);
            }
            bar.set_message(msg);
        },
        &mut |e| {
            log_line(
                &bar,
                crate::train_detector::epoch_line(
                    e.epoch,
                    epochs,
                    "mean voxel loss",
                    e.losses.voxel,
                    e.val.as_ref(),
                ),
            );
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
        &stage.state.config.train.eval,
        "training the voxel head",
    )
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    #[test]
    fn retrains_the_voxel_head_of_a_tiny_detector() -> anyhow::Result<()> {
        let t = crate::testutil::TinySetup::new(2)?;
        let (data, init, out) = (&t.data, &t.init, &t.out);
        let path = crate::testutil::arg;
        let args = [
            "mot",
            "train",
            "voxel-head",
            "--data",
            &path(data),
            "--init",
            &path(init),
            "--out",
            &path(out),
            "--epochs",
            "1",
            "--fc",
            "16",
            "--reduce",
            "8",
            "--channels",
            "8,4",
            "--val-frames",
            "0",
            "--quiet",
        ];
        let code = crate::run(crate::Cli::try_parse_from(args)?)?;
        assert_eq!(code, std::process::ExitCode::SUCCESS);
        let det = detector::Detector::load(out.path(), &candle_core::Device::Cpu)?;
        assert_eq!(det.config().roi.voxel_fc, 16);
        assert_eq!(det.config().roi.voxel_channels, [8, 4]);
        assert!(out.path().join("voxel_stage_state.json").is_file());
        let mut bad = args.to_vec();
        bad[16] = "8";
        let err = crate::run(crate::Cli::try_parse_from(bad)?).expect_err("one channel value");
        assert!(err.to_string().contains("--channels"), "{err}");
        // A warm start keeps the init model's widths: giving them is an error.
        let mut warm = args.to_vec();
        warm.push("--warm-start");
        let err = crate::Cli::try_parse_from(&warm).expect_err("--warm-start with --fc");
        assert!(err.to_string().contains("--warm-start"), "{err}");
        Ok(())
    }
}
