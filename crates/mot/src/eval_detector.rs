//! `mot eval-detector`: the detector's own metrics on a generated dataset
//! (box and mask AP50, recall, voxel IoU per class, NOCS L1, pose
//! accuracy), as `mot train detector` validates, for any model folder.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use detector::eval::{evaluate, EvalConfig, ValMetrics};
use motfront::Class;
use serde::Serialize;

/// Arguments of `mot eval-detector`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A dataset root (with `dataset.json`) or one scene folder, with its
    /// annotations.
    #[arg(long)]
    pub data: PathBuf,
    /// With a dataset root: only the scenes of this split. Default: every
    /// scene.
    #[arg(long, value_parser = ["train", "val", "test"])]
    pub split: Option<String>,
    /// The detector's model folder [default: $MOT_DETECTOR_MODEL when set,
    /// else models/default/detector].
    #[arg(long)]
    pub detector_model: Option<PathBuf>,
    /// Drop the model's class rescorer (what `mot track` does unless
    /// `--detector-rescorer`). By default the model is scored as it is.
    #[arg(long)]
    pub no_rescorer: bool,
    /// Score the tracking pose with each fit's own centre instead of the
    /// model's centre refiner (as `mot track --no-centre-refiner`).
    #[arg(long)]
    pub no_centre_refiner: bool,
    /// Every this many frames of each scene.
    #[arg(long, default_value_t = 5)]
    pub frame_stride: usize,
    /// At most this many frames in all [default: every frame at the stride].
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Score threshold ν [default: the model's, 0.35].
    #[arg(long)]
    pub score_threshold: Option<f32>,
    /// RPN proposals kept per frame after the proposal NMS, from the 3·N
    /// best anchors per FPN level before it [default: the model's
    /// `rpn.post_nms_test` / `rpn.pre_nms_test`, 200 / 600 for the shipped
    /// one; `mot track` uses 100].
    #[arg(long, value_name = "N")]
    pub proposals: Option<usize>,
    /// Skip the pose fits (RANSAC per true positive): faster, and the pose
    /// figures are left out.
    #[arg(long)]
    pub no_pose: bool,
    /// The rotation model of the pose fits: `free`, the paper's 7-DoF
    /// similarity, or `upright` (NOCS +Y along the world's +Z, as `mot
    /// track` fits by default; docs/pose.md). Two sets of pose figures are
    /// reported: the `pose` stage's RANSAC fit alone, and the pose as `mot
    /// track` fits it (RANSAC or, where it finds too few agreeing pairs,
    /// Umeyama on the outlier-filtered pairs; for an upright fit the
    /// centre refiner's centre).
    /// [default: free; upright with --as-tracked]
    #[arg(long, value_enum)]
    pub pose_rotation: Option<crate::track::PoseRotationArg>,
    /// Score what `mot track --detections model` tracks by default: its
    /// score threshold (0.65), its 100 RPN proposals, no class rescorer,
    /// and the upright pose fit with the centre refiner. --score-threshold,
    /// --proposals and --pose-rotation given as well still apply.
    #[arg(long)]
    pub as_tracked: bool,
    /// Evaluation only: the paper's κ filter. Drops every detection whose
    /// best 2D IoU with a ground-truth box is below KAPPA (the paper uses
    /// 0.35) before scoring. It reads ground truth, so the figures are no
    /// longer the detector's alone.
    #[arg(long, value_name = "KAPPA")]
    pub paper_kappa_filter: Option<f32>,
    /// Also write the settings and metrics as JSON here; `-` writes them to
    /// standard output and the tables to standard error
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Device for the network.
    #[command(flatten)]
    pub dev: crate::device::DeviceArgs,
}

/// What `--json` writes: the settings, then every metric.
#[derive(Serialize)]
struct Report<'a> {
    data: &'a std::path::Path,
    split: Option<&'a str>,
    /// `--as-tracked`: `mot track`'s detector settings.
    as_tracked: bool,
    model: &'a str,
    rescorer: bool,
    /// The tracking pose used the model's centre refiner (upright fits).
    centre_refiner: bool,
    score_threshold: f32,
    /// `(pre-NMS per level, post-NMS)` RPN proposals.
    proposals: (usize, usize),
    frame_stride: usize,
    /// `--max-frames` (null: every selected frame).
    max_frames: Option<usize>,
    paper_kappa_filter: Option<f32>,
    /// `"free"` or `"upright"` (null without the pose fits).
    pose_rotation: Option<&'a str>,
    metrics: &'a ValMetrics,
}

impl Args {
    /// The evaluation settings; all flag validation happens here.
    pub fn to_config(&self) -> anyhow::Result<EvalConfig> {
        if self.frame_stride == 0 {
            bail!("--frame-stride 0: expected at least 1");
        }
        if self.max_frames == Some(0) {
            bail!("--max-frames 0: expected at least 1");
        }
        if let Some(t) = self.score_threshold {
            if !(t.is_finite() && (0.0..1.0).contains(&t)) {
                bail!("--score-threshold {t}: expected a score in [0, 1)");
            }
        }
        if let Some(n) = self.proposals {
            crate::track::proposal_counts("--proposals", n)?;
        }
        if let Some(k) = self.paper_kappa_filter {
            if !(k.is_finite() && k > 0.0 && k <= 1.0) {
                bail!("--paper-kappa-filter {k}: expected an IoU in (0, 1]");
            }
        }
        Ok(EvalConfig {
            max_frames: self.max_frames.unwrap_or(usize::MAX),
            frame_stride: self.frame_stride,
            pose: !self.no_pose,
            pose_upright: self.pose_rotation.map_or(self.as_tracked, |r| {
                r == crate::track::PoseRotationArg::Upright
            }),
            gt_iou_filter: self.paper_kappa_filter,
            ..Default::default()
        })
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.3}"))
}

/// The report `mot eval-detector` prints for metrics `m` measured with
/// `cfg`.
/// `centre_refiner`: the model has one and it was used (upright fits).
pub fn render(m: &ValMetrics, cfg: &EvalConfig, centre_refiner: bool) -> String {
    let mut s = format!(
        "frames {}, ground-truth objects {} (at least {} visible pixels), detections {}\n\
         box AP50 {:.3}, mask AP50 {:.3}\n\
         recall at 2D IoU 0.5, objects at least {:.0} % visible: {:.3} (same class), {:.3} (any class)\n\
         voxel IoU of the true positives: {}\n",
        m.frames,
        m.gt_objects,
        cfg.min_gt_pixels,
        m.detections,
        m.box_ap50,
        m.mask_ap50,
        cfg.min_visible_fraction * 100.0,
        m.recall50_visible,
        m.recall50_visible_any_class,
        opt(m.voxel_iou),
    );
    let per_class: Vec<String> = Class::ALL
        .iter()
        .zip(&m.voxel_iou_per_class)
        .map(|(c, v)| format!("{} {}", c.name(), opt(*v)))
        .collect();
    s.push_str(&format!("  per class: {}\n", per_class.join(", ")));
    s.push_str(&format!(
        "NOCS L1 (true positives' pixels): {}\n",
        opt(m.nocs_l1)
    ));
    if cfg.pose {
        let fit = if cfg.pose_upright {
            "upright fit"
        } else {
            "free 7-DoF fit"
        };
        s.push_str(&format!(
            "pose ({fit}, RANSAC alone): within 5°/5 cm {}, within 10°/10 cm {}; {} of {} \
             fits failed (counted as misses)\n",
            opt(m.pose_5deg_5cm),
            opt(m.pose_10deg_10cm),
            m.pose_failures,
            m.pose_fits
        ));
        // Which `mot track` fits this way: its default is the upright
        // fit with the centre refiner.
        let how = match (cfg.pose_upright, centre_refiner) {
            (true, true) => "as mot track fits it by default",
            (true, false) => "as mot track --no-centre-refiner fits it",
            (false, _) => {
                "as mot track --pose-rotation free fits it (mot track's default is upright: \
                 --pose-rotation upright here)"
            }
        };
        s.push_str(&format!(
            "pose {how} ({fit}, RANSAC or its fallback{}): within 5°/5 cm {}, \
             within 10°/10 cm {}, centre within 0.4 m {}; {} of {} failed\n",
            if centre_refiner && cfg.pose_upright {
                ", centre refiner"
            } else {
                ""
            },
            opt(m.tracking_pose_5deg_5cm),
            opt(m.tracking_pose_10deg_10cm),
            opt(m.tracking_centre_40cm),
            m.tracking_pose_failures,
            m.pose_fits
        ));
    }
    s
}

/// Runs `mot eval-detector`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let cfg = a.to_config()?;
    if let Some(p) = &a.json {
        crate::claim_stdout(p);
        if !crate::is_stdout(p) {
            crate::check_output_file("--json", p, &[])?;
            motfront::io::check_writable(p).context("--json")?;
        }
    }
    let dirs = crate::track::some_scene_dirs(&a.data, a.split.as_deref())?;
    let mut det = crate::detect::load_detector(a.detector_model.as_deref(), &a.dev.open()?)?;
    if a.no_rescorer || a.as_tracked {
        det.set_rescorer(None);
    }
    if a.no_centre_refiner {
        det.set_centre_refiner(None);
    }
    if let Some(t) = a.score_threshold.or(a
        .as_tracked
        .then_some(crate::track::TRACKING_SCORE_THRESHOLD))
    {
        det.options.score_threshold = t;
    }
    if let Some(n) = a
        .proposals
        .or(a.as_tracked.then_some(crate::track::TRACKING_PROPOSALS))
    {
        det.options.rpn_proposals = Some(crate::track::proposal_counts("--proposals", n)?);
    }
    let proposals = det.options.proposals(&det.config().rpn);
    let model = match &a.detector_model {
        Some(p) => p.display().to_string(),
        None => detector::default_model_dir()
            .map_or_else(|| "the default model".into(), |p| p.display().to_string()),
    };
    let rescorer = det.rescorer().is_some();
    let centre_refiner = det.centre_refiner().is_some();
    progressln!(
        "mot eval-detector: {} scene(s) of {}, model {model} (class rescorer {}), ν {}, {} proposals, every {} frame(s){}",
        dirs.len(),
        a.data.display(),
        if rescorer { "on" } else { "off" },
        det.options.score_threshold,
        proposals.1,
        cfg.frame_stride,
        match cfg.gt_iou_filter {
            Some(k) => format!(", the paper's κ filter at {k} (reads ground truth)"),
            None => String::new(),
        }
    );
    let t0 = std::time::Instant::now();
    let m = evaluate(&det, &dirs, &cfg)
        .with_context(|| format!("evaluating on {}", a.data.display()))?;
    let secs = t0.elapsed().as_secs_f64();
    // The file first: a closed stdout must not lose it.
    if let Some(p) = &a.json {
        let report = Report {
            data: &a.data,
            split: a.split.as_deref(),
            as_tracked: a.as_tracked,
            model: &model,
            rescorer,
            centre_refiner: centre_refiner && cfg.pose && cfg.pose_upright,
            score_threshold: det.options.score_threshold,
            proposals,
            frame_stride: cfg.frame_stride,
            max_frames: a.max_frames,
            paper_kappa_filter: cfg.gt_iou_filter,
            pose_rotation: cfg
                .pose
                .then_some(if cfg.pose_upright { "upright" } else { "free" }),
            metrics: &m,
        };
        let mut s = serde_json::to_string_pretty(&report).context("the JSON report")?;
        s.push('\n');
        crate::write_output(p, &s).with_context(|| format!("writing {}", crate::shown(p)))?;
    }
    crate::finish(
        &format!(
            "{}({secs:.1} s)\n",
            render(&m, &cfg, centre_refiner && cfg.pose_upright)
        ),
        ExitCode::SUCCESS,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        a: Args,
    }

    fn parse(extra: &[&str]) -> anyhow::Result<Args> {
        let base = ["x", "--data", "d"];
        Ok(Wrap::try_parse_from(base.iter().chain(extra))?.a)
    }

    #[test]
    fn flags_are_checked_before_any_work() -> anyhow::Result<()> {
        let cfg = parse(&[])?.to_config()?;
        assert_eq!(
            (
                cfg.frame_stride,
                cfg.max_frames,
                cfg.pose,
                cfg.gt_iou_filter
            ),
            (5, usize::MAX, true, None)
        );
        assert!(!cfg.pose_upright);
        let cfg = parse(&[
            "--paper-kappa-filter",
            "0.35",
            "--no-pose",
            "--max-frames",
            "7",
        ])?
        .to_config()?;
        assert_eq!(
            (cfg.max_frames, cfg.pose, cfg.gt_iou_filter),
            (7, false, Some(0.35))
        );
        assert!(
            parse(&["--pose-rotation", "upright"])?
                .to_config()?
                .pose_upright
        );
        assert!(parse(&["--pose-rotation", "sideways"]).is_err());
        for bad in [
            &["--frame-stride", "0"][..],
            &["--max-frames", "0"],
            &["--score-threshold", "1.5"],
            &["--score-threshold", "NaN"],
            &["--paper-kappa-filter", "0"],
            &["--paper-kappa-filter", "2"],
            &["--proposals", "0"],
        ] {
            let err = parse(bad)?.to_config().expect_err("rejected");
            assert!(err.to_string().contains(bad[0]), "{err}");
        }
        Ok(())
    }

    #[test]
    fn the_report_names_every_figure() {
        let m = ValMetrics {
            frames: 3,
            voxel_iou: Some(0.5),
            voxel_iou_per_class: vec![Some(0.25), None, None, None, None, None, None],
            ..Default::default()
        };
        let cfg = EvalConfig::default();
        let s = render(&m, &cfg, false);
        assert!(s.contains("frames 3"), "{s}");
        assert!(s.contains("voxel IoU of the true positives: 0.500"), "{s}");
        assert!(s.contains("chair 0.250, table -"), "{s}");
        assert!(s.contains("within 10°/10 cm -"), "{s}");
        assert!(s.contains("at least 30 visible pixels") && s.contains("at least 30 % visible"));
        assert!(s.contains("pose (free 7-DoF fit, RANSAC alone)"), "{s}");
        assert!(s.contains("0 of 0 fits failed"), "{s}");
        assert!(
            s.contains("pose as mot track --pose-rotation free fits it")
                && s.contains("(free 7-DoF fit, RANSAC or its fallback)"),
            "{s}"
        );
        let upright = EvalConfig {
            pose_upright: true,
            ..cfg.clone()
        };
        let u = render(&m, &upright, true);
        assert!(u.contains("pose (upright fit, RANSAC alone)"), "{u}");
        assert!(u.contains("its fallback, centre refiner)"), "{u}");
        let no_pose = EvalConfig { pose: false, ..cfg };
        assert!(!render(&m, &upright, false).contains("centre refiner"));
        assert!(!render(&m, &no_pose, false).contains("pose"));
    }
}
