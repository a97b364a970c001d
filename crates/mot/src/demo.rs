//! `mot demo`: generate a small dataset, track it with the default models
//! and the baselines, evaluate against ground truth, print the tables: one
//! on oracle detections (tracking alone) and one on the detector's output
//! (the whole pipeline).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use graph_tracker::post::SmoothConfig;
use graph_tracker::TrackerKind;

use crate::track::{
    load_tracker, read_scenes, some_scene_dirs, track_scenes, DetectionArgs, DetectionsArg,
    SourceSettings,
};

/// Which tables `mot demo` prints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoDetections {
    /// Oracle detections, then model detections.
    Both,
    /// Oracle detections only.
    Oracle,
    /// Model detections only.
    Model,
}

/// Arguments of `mot demo`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Number of scenes to generate (not with --data, which uses its own).
    #[arg(long, default_value_t = 5, value_parser = crate::at_least_one, conflicts_with = "data")]
    pub scenes: usize,
    /// Dataset seed (not with --data).
    #[arg(long, default_value_t = 2024, conflicts_with = "data")]
    pub seed: u64,
    /// Keep the generated dataset here instead of a temporary folder.
    #[arg(long, value_parser = motfront::io::parse_folder_arg, conflicts_with = "data")]
    pub keep: Option<PathBuf>,
    /// Use this existing dataset (all scenes, or `--split`) instead of
    /// generating one: the table for a test set, with the detections
    /// computed once for every tracker.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// With `--data`: only this split.
    #[arg(long, value_parser = ["train", "val", "test"], requires = "data")]
    pub split: Option<String>,
    /// Which detections to track: both tables, or one.
    #[arg(long, value_enum, default_value = "both")]
    pub detections: DemoDetections,
    /// Drop every track with fewer than N detections, in every row of
    /// both tables (default: 5 for model detections, 1 for oracle ones;
    /// `mot track --min-track-len`).
    #[arg(long, value_name = "N", value_parser = crate::at_least_one)]
    pub min_track_len: Option<usize>,
    /// The sources' settings.
    #[command(flatten)]
    pub settings: SourceSettings,
}

/// One table row: the paper's Table 1 columns.
pub fn table_row(name: &str, s: &metrics::Summary) -> String {
    format!(
        "{name:<22} {:>7} {:>7} {:>6} {:>7.3} {:>9.3} {:>7.3} {:>8.1}",
        s.counts.misses,
        s.counts.false_positives,
        s.counts.id_switches,
        s.f1,
        s.precision,
        s.recall,
        100.0 * s.mota
    )
}

/// The table header.
pub fn table_header() -> String {
    format!(
        "{:<22} {:>7} {:>7} {:>6} {:>7} {:>9} {:>7} {:>8}",
        "tracker", "m", "fp", "mme", "F1", "precision", "recall", "MOTA(%)"
    )
}

/// A table row: name, tracker, `--no-geometry`, `--no-pose`, then the gap
/// filling and smoothing overrides (`None`: the tracker's default).
type Row<'a> = (
    &'a str,
    TrackerKind,
    bool,
    bool,
    Option<bool>,
    Option<&'a SmoothConfig>,
);

/// Runs `mot demo`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let t0 = std::time::Instant::now();
    let tmp = tempfile::tempdir().context("creating a temporary folder")?;
    let root = match &a.data {
        Some(d) => d.clone(),
        None => {
            let root = a.keep.clone().unwrap_or_else(|| tmp.path().join("demo"));
            let mut opts = motfront_gen::dataset::GenerateOptions::new(&root, a.scenes, a.seed);
            opts.quiet = true;
            let cfg = motfront_gen::config::GenConfig::default();
            let assets = motfront_gen::assets::AssetLibrary::procedural();
            errln!(
                "generating {} into {} ...",
                crate::count(a.scenes, "scene"),
                root.display()
            );
            motfront_gen::dataset::generate(&cfg, &assets, &opts)
                .with_context(|| format!("generating into {}", root.display()))?;
            root
        }
    };
    let t_gen = t0.elapsed().as_secs_f64();
    let dirs = some_scene_dirs(&root, a.split.as_deref())?;
    let kinds: &[DetectionsArg] = match a.detections {
        DemoDetections::Both => &[DetectionsArg::Oracle, DetectionsArg::Model],
        DemoDetections::Oracle => &[DetectionsArg::Oracle],
        DemoDetections::Model => &[DetectionsArg::Model],
    };
    // The ground-truth voxel grids only when an oracle table needs them.
    let scenes = read_scenes(&dirs, kinds[0])?;
    let gt: Vec<metrics::TrackRecord> = scenes
        .iter()
        .flat_map(|s| metrics::gt_from_sequence(&s.seq))
        .collect();
    // The objects' grids, against which each tracker's shapes are scored.
    let grids = crate::shapes::gt_grids(&dirs)?;
    for &detections in kinds {
        let det = DetectionArgs {
            detections,
            settings: a.settings.clone(),
        };
        table(&root, &dirs, &scenes, (&gt, &grids), &det, a.min_track_len)?;
    }
    outln!(
        "(ground truth: {} object-frames; standard protocol: 0.4 m centre gate, class-agnostic; shape: the mean 3D IoU of \
         each object's voxel grid with the fused shape of the track matched to it, as `mot eval --shapes`; \
         generation {:.1} s, total {:.1} s)",
        gt.len(),
        t_gen,
        t0.elapsed().as_secs_f64()
    )?;
    Ok(ExitCode::SUCCESS)
}

/// Tracks `scenes` with every tracker on one detection source and prints
/// the table.
fn table(
    root: &std::path::Path,
    dirs: &[PathBuf],
    scenes: &[graph_tracker::source::SceneData],
    (gt, grids): (&[metrics::TrackRecord], &crate::shapes::GtGrids),
    det: &DetectionArgs,
    min_track_len: Option<usize>,
) -> anyhow::Result<()> {
    // Model detections are computed once for all the trackers.
    let source =
        crate::track::SceneSource::Ready(det.source(dirs, &scenes.iter().collect::<Vec<_>>())?);
    // The default graph model's gap filling (on for the oracle-trained
    // model, off for the one trained on model detections) and smoothing
    // (off, and on): the ablation rows share them, one row flips the
    // filling, and one gives l2 the graph model's smoothing (or the
    // default σ when it has none).
    // Loaded once: the rows of the default graph model share it.
    let graph = load_tracker(TrackerKind::Graph, None, false, false, det.detections)?;
    let graph_post = graph.default_post();
    let graph_fill = graph_post.fill.enabled;
    let flipped = if graph_fill {
        "graph --no-fill-gaps"
    } else {
        "graph --fill-gaps"
    };
    let g = Some(graph_fill);
    let smooth = if graph_post.smooth.enabled {
        graph_post.smooth.clone()
    } else {
        SmoothConfig::with_sigma(SmoothConfig::default().sigma)
    };
    let l2_smooth = format!("l2 --smooth {}", smooth.sigma);
    let rows: [Row<'_>; 9] = [
        ("graph", TrackerKind::Graph, false, false, g, None),
        (
            "graph --no-geometry",
            TrackerKind::Graph,
            true,
            false,
            g,
            Some(&graph_post.smooth),
        ),
        (
            "graph --no-pose",
            TrackerKind::Graph,
            false,
            true,
            g,
            Some(&graph_post.smooth),
        ),
        (
            flipped,
            TrackerKind::Graph,
            false,
            false,
            Some(!graph_fill),
            None,
        ),
        ("l2", TrackerKind::L2, false, false, None, None),
        (
            "l2 --fill-gaps",
            TrackerKind::L2,
            false,
            false,
            Some(true),
            None,
        ),
        (
            &l2_smooth,
            TrackerKind::L2,
            false,
            false,
            None,
            Some(&smooth),
        ),
        ("f2f", TrackerKind::F2f, false, false, None, None),
        ("kalman", TrackerKind::Kalman, false, false, None, None),
    ];
    let what = match det.detections {
        DetectionsArg::Oracle => {
            format!(
                "oracle detections (--oracle-noise {})",
                det.settings.oracle_noise.name()
            )
        }
        DetectionsArg::Model => format!(
            "model detections (detector + {} pose)",
            match det.settings.pose_rotation {
                crate::track::PoseRotationArg::Upright => "upright",
                crate::track::PoseRotationArg::Free => "free 7-DoF",
            }
        ),
    };
    let min_len = crate::track::min_track_len(min_track_len, det.detections);
    outln!(
        "\nmot demo: {} in {}, {what}, graph model {}{}",
        crate::count(scenes.len(), "scene"),
        root.display(),
        crate::track::model_dir(None, false, false, det.detections)?.display(),
        if min_len > 1 {
            format!(", tracks of {min_len}+ detections")
        } else {
            String::new()
        }
    )?;
    outln!("{}  {:>6}  {:>6}", table_header(), "shape", "secs")?;
    for (name, kind, ng, np, fill, smooth) in rows {
        let loaded;
        let tracker = if kind == TrackerKind::Graph && !ng && !np {
            &graph
        } else {
            loaded = match load_tracker(kind, None, ng, np, det.detections) {
                Ok(t) => t,
                Err(e) if kind == TrackerKind::Graph && (ng || np) => {
                    outln!(
                        "{name:<22} (skipped: {})",
                        motfront::error_report(e.as_ref())
                    )?;
                    continue;
                }
                Err(e) => return Err(e),
            };
            &loaded
        };
        let mut post = tracker.default_post();
        if let Some(f) = fill {
            post.fill.enabled = f;
        }
        if let Some(s) = smooth {
            post.smooth = s.clone();
        }
        post.prune.min_len = min_len;
        let t_row = std::time::Instant::now();
        let (tracks, shapes) = track_scenes(
            tracker,
            scenes,
            &source,
            det.settings.oracle_seed.unwrap_or(0),
            &post,
            true,
        )?;
        let pred: Vec<metrics::TrackRecord> = tracks
            .iter()
            .map(metrics::TrackRecord::from_track)
            .collect();
        let r = metrics::evaluate(gt, &pred, &metrics::EvalConfig::default())?;
        let sh =
            metrics::iou::score_shapes(&r.identities, grids, &crate::shapes::shape_map(&shapes))?;
        outln!(
            "{}  {:>6}  {:>6.1}",
            table_row(name, &r.overall),
            if sh.iou.count > 0 {
                format!("{:.3}", sh.iou.overall)
            } else {
                "-".into()
            },
            t_row.elapsed().as_secs_f64()
        )?;
    }
    Ok(())
}
