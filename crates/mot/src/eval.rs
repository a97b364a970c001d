//! `mot eval`: CLEAR-MOT, IDF1 and per-class tables for a tracks CSV.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};

/// Arguments of `mot eval`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Ground truth: a tracks CSV file, or a generated dataset root (or one
    /// scene folder, or a folder of scene folders) whose annotations are
    /// used. `-` reads a ground-truth CSV from standard input
    #[arg(long)]
    pub gt: PathBuf,
    /// Predictions: a tracks CSV file. Against a dataset only its scenes
    /// are scored (those of `--split`, or the one scene folder's); rows of
    /// other sequences are left out with a note. Against a ground-truth
    /// CSV every row is, those of sequences the file has no row for as
    /// false positives (with a note). A file none of whose sequences is in
    /// the ground truth is an error. `-` reads it from standard input
    /// (`mot track … --out - | mot eval --gt DATASET --pred -`)
    #[arg(long)]
    pub pred: PathBuf,
    /// Match gate: maximum centre distance in metres [default: 0.4].
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Allow only same-class matches in the overall and per-sequence tables.
    #[arg(long)]
    pub class_aware: bool,
    /// The paper's reference protocol: squared-distance gate of 0.4 m²,
    /// precision and recall averaged per sequence, F1 from the averages.
    #[arg(long)]
    pub paper_protocol: bool,
    /// With a dataset as ground truth: only the scenes of this split.
    #[arg(long, value_parser = ["train", "val", "test"])]
    pub split: Option<String>,
    /// Score only the ground-truth sequences that the predictions have rows
    /// for (tracks of a few scenes, such as imported copies of them, against
    /// a whole dataset). Off by default: a sequence a tracker found nothing
    /// in must count as misses.
    #[arg(long)]
    pub only_predicted_sequences: bool,
    /// Also write the report as JSON here; `-` writes it to standard output
    /// and the tables to standard error
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also score the track shapes `mot track --shapes DIR` wrote: the 3D
    /// IoU of each ground-truth object's voxel grid with the shape of the
    /// track the identity matching (IDF1's) assigns to it, per class and
    /// overall. Needs a dataset (or scene folder) as --gt, for the grids
    #[arg(long, value_parser = motfront::io::parse_input_folder_arg)]
    pub shapes: Option<PathBuf>,
}

impl Args {
    /// The evaluation settings; all flag validation happens here.
    pub fn to_config(&self) -> anyhow::Result<metrics::EvalConfig> {
        let mut cfg = if self.paper_protocol {
            metrics::EvalConfig::paper()
        } else {
            metrics::EvalConfig::default()
        };
        if let Some(t) = self.threshold {
            if self.paper_protocol {
                bail!("--threshold cannot be combined with --paper-protocol (its gate is a squared distance of 0.4 m²)");
            }
            if !(t.is_finite() && t >= 0.0) {
                bail!("--threshold {t}: expected a finite, non-negative distance in metres");
            }
            cfg.threshold = t;
        }
        cfg.class_aware = self.class_aware;
        Ok(cfg)
    }
}

/// The ground truth's sequences: those of a dataset (its scenes, or those
/// of the split, or the one scene folder's: known even when they hold no
/// object), or those a ground-truth CSV has rows for.
enum GtSequences {
    Dataset(BTreeSet<String>),
    Csv(BTreeSet<String>),
}

/// The number of frames of each ground-truth sequence, when the ground
/// truth is a dataset (a CSV does not say).
type FrameCounts = BTreeMap<String, usize>;

/// What [`read_gt`] read: the records, the sequences, their frame counts
/// and (a dataset's) scene folders.
type GtRead = (
    Vec<metrics::TrackRecord>,
    GtSequences,
    FrameCounts,
    Vec<PathBuf>,
);

/// Reads ground truth from a tracks CSV file or a dataset folder, with its
/// sequences.
fn read_gt(path: &Path, split: Option<&str>) -> anyhow::Result<GtRead> {
    if !crate::is_stdio(path) && path.is_dir() {
        // Nothing to score against is an error, as for `mot track`.
        if motfront::io::is_dataset_root(path) {
            crate::track::some_scene_dirs(path, split)?;
        }
        let (gt, seqs) = metrics::dataset_ground_truth(path, split)
            .with_context(|| format!("reading ground truth from dataset {}", path.display()))?;
        let names = seqs.iter().map(|s| s.name.clone()).collect();
        let dirs = seqs.iter().map(|s| s.dir.clone()).collect();
        let frames = seqs.into_iter().map(|s| (s.name, s.num_frames)).collect();
        Ok((gt, GtSequences::Dataset(names), frames, dirs))
    } else {
        if split.is_some() {
            bail!(
                "--split needs a dataset folder as --gt, not the file {}",
                crate::shown_in(path)
            );
        }
        let gt = crate::read_tracks(path)?;
        let names = gt.iter().map(|r| r.sequence.clone()).collect();
        Ok((gt, GtSequences::Csv(names), FrameCounts::new(), Vec::new()))
    }
}

/// The predictions to score. Against a dataset, those of its (split's)
/// scenes: other sequences' rows are left out with a note (a tracks file
/// of a whole dataset scored on one split or scene). Against a CSV, every
/// row: a sequence the file has no row for may just hold no object, so its
/// rows count as false positives, with a note naming them. Either way an
/// error when predictions exist and none of their sequences is one of the
/// ground truth's (which has some): the wrong file, or misspelt names.
fn select_predictions(
    pred: Vec<metrics::TrackRecord>,
    gt: &GtSequences,
    pred_path: &Path,
) -> anyhow::Result<Vec<metrics::TrackRecord>> {
    let (GtSequences::Dataset(sequences) | GtSequences::Csv(sequences)) = gt;
    let pred_seqs: BTreeSet<String> = pred.iter().map(|r| r.sequence.clone()).collect();
    let unknown: BTreeSet<String> = pred_seqs.difference(sequences).cloned().collect();
    if !sequences.is_empty() && !pred_seqs.is_empty() && unknown.len() == pred_seqs.len() {
        bail!(
            "{}: none of its {} ({}) is a ground-truth sequence ({})",
            crate::shown_in(pred_path),
            crate::count(unknown.len(), "sequence"),
            name_list(&unknown),
            name_list(sequences)
        );
    }
    let unpredicted: BTreeSet<String> = sequences.difference(&pred_seqs).cloned().collect();
    if !unpredicted.is_empty() && !pred_seqs.is_empty() {
        // Scored as misses: right for a tracker that found nothing there,
        // wrong for a file of one split scored against a whole dataset.
        errln!(
            "note: {}: no rows for {} of the {} ground-truth sequences, scored as misses: {}{}",
            crate::shown_in(pred_path),
            unpredicted.len(),
            sequences.len(),
            name_list(&unpredicted),
            if matches!(gt, GtSequences::Dataset(_)) {
                " (--split scores one split; --only-predicted-sequences only these tracks' scenes)"
            } else {
                " (--only-predicted-sequences scores only these tracks' sequences)"
            }
        );
    }
    if unknown.is_empty() {
        return Ok(pred);
    }
    let rows = pred
        .iter()
        .filter(|r| unknown.contains(&r.sequence))
        .count();
    match gt {
        GtSequences::Dataset(_) => {
            errln!(
                "note: {}: {} of {} not in the ground truth here are not scored: {}",
                crate::shown_in(pred_path),
                crate::count(rows, "row"),
                crate::count(unknown.len(), "sequence"),
                name_list(&unknown)
            );
            Ok(pred
                .into_iter()
                .filter(|r| !unknown.contains(&r.sequence))
                .collect())
        }
        GtSequences::Csv(_) => {
            errln!(
                "note: {}: {} of {} without rows in the ground-truth file \
                 count as false positives: {}",
                crate::shown_in(pred_path),
                crate::count(rows, "row"),
                crate::count(unknown.len(), "sequence"),
                name_list(&unknown)
            );
            Ok(pred)
        }
    }
}

/// Rows in frames a ground-truth scene does not have (a tracks file of a
/// longer sequence, or of another import of the capture) are scored as
/// false positives, as they should be, but with a note: they are likely a
/// mismatch of files rather than a tracker's output. The note, if any.
fn rows_past_the_end(
    pred: &[metrics::TrackRecord],
    frames: &FrameCounts,
    path: &Path,
) -> Option<String> {
    let mut past: BTreeMap<&str, (usize, u32)> = BTreeMap::new();
    for r in pred {
        if let Some(&n) = frames.get(&r.sequence) {
            if r.frame as usize >= n {
                let e = past.entry(r.sequence.as_str()).or_insert((0, r.frame));
                e.0 += 1;
                e.1 = e.1.max(r.frame);
            }
        }
    }
    if past.is_empty() {
        return None;
    }
    let rows: usize = past.values().map(|v| v.0).sum();
    let names: Vec<String> = past
        .iter()
        .take(5)
        .map(|(name, (_, last))| {
            format!(
                "{name} (up to frame {last}; the scene has {})",
                crate::count(frames[*name], "frame")
            )
        })
        .collect();
    Some(format!(
        "note: {}: {} past their scene's last frame count as false positives: {}{}",
        crate::shown_in(path),
        crate::count(rows, "row"),
        names.join(", "),
        if past.len() > 5 {
            format!(" … and {} more", past.len() - 5)
        } else {
            String::new()
        }
    ))
}

/// At most five names, then how many more.
fn name_list(names: &BTreeSet<String>) -> String {
    let mut s: Vec<&str> = names.iter().take(5).map(String::as_str).collect();
    let more = format!("… and {} more", names.len().saturating_sub(5));
    if names.len() > 5 {
        s.push(&more);
    }
    if s.is_empty() {
        "none".into()
    } else {
        s.join(", ")
    }
}

/// Evaluates, prints the tables and writes the JSON report.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let cfg = a.to_config()?;
    if crate::is_stdio(&a.gt) && crate::is_stdio(&a.pred) {
        bail!("--gt - and --pred -: only one of them can be read from standard input");
    }
    if let Some(p) = &a.json {
        crate::claim_stdout(p);
        if !crate::is_stdout(p) {
            crate::check_output_file("--json", p, &[&a.gt, &a.pred])?;
        }
    }
    if let (Some(d), Some(j)) = (&a.shapes, &a.json) {
        if !crate::is_stdout(j) {
            crate::shapes::refuse_inside("--json", j, d)?;
        }
    }
    if let Some(d) = &a.shapes {
        if crate::is_stdio(&a.gt) || !a.gt.is_dir() {
            bail!(
                "--shapes {} needs the objects' voxel grids: give a dataset or scene folder as \
                 --gt, not the file {}",
                d.display(),
                crate::shown_in(&a.gt)
            );
        }
    }
    let (mut gt, mut sequences, frame_counts, gt_dirs) = read_gt(&a.gt, a.split.as_deref())?;
    let pred = crate::read_tracks(&a.pred)?;
    if a.only_predicted_sequences {
        let predicted: BTreeSet<&str> = pred.iter().map(|r| r.sequence.as_str()).collect();
        let (GtSequences::Dataset(s) | GtSequences::Csv(s)) = &mut sequences;
        let left_out: BTreeSet<String> = s
            .iter()
            .filter(|n| !predicted.contains(n.as_str()))
            .cloned()
            .collect();
        if s.len() == left_out.len() {
            // Nothing would be scored: the wrong file, or misspelt names.
            bail!(
                "{}: --only-predicted-sequences, but none of its {} is a ground-truth \
                 sequence ({})",
                crate::shown_in(&a.pred),
                crate::count(predicted.len(), "sequence"),
                name_list(s)
            );
        }
        if !left_out.is_empty() {
            errln!(
                "note: --only-predicted-sequences leaves out {} without prediction rows: {}",
                crate::count(left_out.len(), "ground-truth sequence"),
                name_list(&left_out)
            );
        }
        gt.retain(|r| predicted.contains(r.sequence.as_str()));
        s.retain(|n| predicted.contains(n.as_str()));
    }
    if gt.is_empty() {
        errln!(
            "note: {}: the ground truth holds no visible object, so every prediction counts as \
             a false positive (an imported capture has no annotations: score its tracks against \
             the generated scenes it came from, if every frame was imported)",
            crate::shown_in(&a.gt)
        );
    }
    let pred = select_predictions(pred, &sequences, &a.pred)?;
    if let Some(note) = rows_past_the_end(&pred, &frame_counts, &a.pred) {
        errln!("{note}");
    }
    let report = metrics::evaluate(&gt, &pred, &cfg)?;
    let shapes = match &a.shapes {
        Some(d) => {
            let (GtSequences::Dataset(names) | GtSequences::Csv(names)) = &sequences;
            let mut grids = crate::shapes::gt_grids(&gt_dirs)?;
            grids.retain(|(seq, _), _| names.contains(seq));
            let (scored, idx) = crate::shapes::read(d)?;
            let tracks =
                crate::shapes::track_classes(pred.iter().filter(|r| names.contains(&r.sequence)));
            let listed = crate::shapes::index_classes(&idx);
            if let Some(n) = crate::shapes::mismatch_note(d, &listed, &tracks, names) {
                errln!("{n}");
            }
            Some(metrics::iou::score_shapes(
                &report.identities,
                &grids,
                &scored,
            )?)
        }
        None => None,
    };
    // The file first: a closed stdout must not lose it.
    if let Some(p) = &a.json {
        let mut s = match &shapes {
            None => report.to_json(),
            // The report's keys, then `shapes`.
            Some(sh) => {
                #[derive(serde::Serialize)]
                struct WithShapes<'a> {
                    #[serde(flatten)]
                    report: &'a metrics::EvalReport,
                    shapes: &'a metrics::iou::ShapeScores,
                }
                serde_json::to_string_pretty(&WithShapes {
                    report: &report,
                    shapes: sh,
                })?
            }
        };
        s.push('\n');
        crate::write_output(p, &s).with_context(|| format!("writing {}", crate::shown(p)))?;
    }
    let mut text = report.to_string();
    if let Some(sh) = &shapes {
        if !text.ends_with('\n') {
            text.push('\n');
        }
        text.push_str(&sh.line());
        text.push('\n');
    }
    crate::finish(&text, ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::{rows_past_the_end, FrameCounts};
    use clap::Parser;
    use std::path::Path;

    struct TempDir(std::path::PathBuf);
    impl TempDir {
        fn new(name: &str) -> Self {
            let p = std::env::temp_dir().join(format!("mot-eval-{}-{name}", std::process::id()));
            let _ = std::fs::remove_dir_all(&p);
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }
    }
    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn copy_dir(from: &std::path::Path, to: &std::path::Path) -> std::io::Result<()> {
        std::fs::create_dir_all(to)?;
        for e in std::fs::read_dir(from)? {
            let e = e?;
            let dst = to.join(e.file_name());
            if e.file_type()?.is_dir() {
                copy_dir(&e.path(), &dst)?;
            } else {
                std::fs::copy(e.path(), dst)?;
            }
        }
        Ok(())
    }

    fn run(args: &[&str]) -> anyhow::Result<std::process::ExitCode> {
        crate::run(crate::Cli::try_parse_from(args)?)
    }

    #[test]
    fn rows_past_a_scenes_last_frame_are_named() {
        let frames: FrameCounts = [("a".to_string(), 25), ("b".to_string(), 10)].into();
        let row = |seq: &str, frame| {
            metrics::TrackRecord::new(seq, frame, 1, motfront::Class::Chair, [0.0; 3])
        };
        let p = Path::new("t.csv");
        let inside = [row("a", 24), row("b", 9), row("other", 99)];
        assert_eq!(rows_past_the_end(&inside, &frames, p), None);
        let past = [row("a", 24), row("b", 10), row("b", 12), row("a", 25)];
        let note = rows_past_the_end(&past, &frames, p).unwrap();
        assert_eq!(
            note,
            "note: t.csv: 3 rows past their scene's last frame count as false positives: \
             a (up to frame 25; the scene has 25 frames), b (up to frame 12; the scene has 10 \
             frames)"
        );
        // Without frame counts (ground truth from a CSV) nothing is said.
        assert_eq!(rows_past_the_end(&past, &FrameCounts::new(), p), None);
    }

    #[test]
    fn eval_csv_and_dataset_and_json() -> anyhow::Result<()> {
        let t = TempDir::new("e2e");
        let d = t.0.join("data");
        motfront::fixture::write_tiny_dataset(&d, 2, 3)?;
        let gt = t.0.join("gt.csv");
        let (ds, gs) = (d.to_str().unwrap(), gt.to_str().unwrap());
        run(&["mot", "export-gt", ds, "--out", gs])?;
        let text = std::fs::read_to_string(&gt)?;
        assert!(
            text.starts_with("sequence,frame,id,class,x,y,z,qw,qx,qy,qz,sx,sy,sz\n"),
            "{text}"
        );
        // Ground truth against itself, from the CSV and from the dataset.
        let js = t.0.join("r.json");
        for g in [gs, ds] {
            run(&[
                "mot",
                "eval",
                "--gt",
                g,
                "--pred",
                gs,
                "--json",
                js.to_str().unwrap(),
            ])?;
            let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&js)?)?;
            assert_eq!(v["overall"]["mota"], 1.0);
            assert_eq!(v["overall"]["misses"], 0);
            assert!(v["per_class"].as_object().is_some_and(|m| !m.is_empty()));
            assert!(v["per_sequence"].as_object().is_some_and(|m| m.len() == 2));
        }
        // The test split only, or one scene folder: the other scene's
        // predictions are not scored (not counted as false positives).
        let scene = d.join("scene_00001");
        let test_scene = motfront::io::read_dataset_index(&d)?.splits.test;
        assert_eq!(test_scene.len(), 1);
        for (g, split) in [(ds, Some("test")), (scene.to_str().unwrap(), None)] {
            let mut args = vec!["mot", "eval", "--gt", g, "--pred", gs];
            if let Some(s) = split {
                args.extend(["--split", s]);
            }
            args.extend(["--json", js.to_str().unwrap()]);
            run(&args)?;
            let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&js)?)?;
            assert_eq!(v["overall"]["false_positives"], 0, "{g} {split:?}");
            assert_eq!(v["overall"]["mota"], 1.0, "{g} {split:?}");
            let seqs = v["per_sequence"].as_object().expect("per-sequence table");
            let want = if split.is_some() {
                test_scene[0].as_str()
            } else {
                "scene_00001"
            };
            assert_eq!(seqs.keys().collect::<Vec<_>>(), [want]);
        }
        // Predictions of one scene against the whole dataset: its other
        // scene counts as misses, unless only predicted sequences are scored.
        let one = t.0.join("one.csv");
        let text = std::fs::read_to_string(&gt)?;
        let kept: Vec<&str> = text
            .lines()
            .filter(|l| !l.starts_with("scene_00000"))
            .collect();
        std::fs::write(&one, kept.join("\n") + "\n")?;
        for (flag, mota_is_one) in [(false, false), (true, true)] {
            let mut args = vec!["mot", "eval", "--gt", ds, "--pred", one.to_str().unwrap()];
            if flag {
                args.push("--only-predicted-sequences");
            }
            args.extend(["--json", js.to_str().unwrap()]);
            run(&args)?;
            let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&js)?)?;
            assert_eq!(v["overall"]["mota"] == 1.0, mota_is_one, "{flag}");
        }
        // With the flag, a file of no ground-truth sequence is still an error.
        let typo1 = t.0.join("typo1.csv");
        std::fs::write(
            &typo1,
            std::fs::read_to_string(&one)?.replace("\nscene_", "\nScene_"),
        )?;
        let e = run(&[
            "mot",
            "eval",
            "--gt",
            ds,
            "--pred",
            typo1.to_str().unwrap(),
            "--only-predicted-sequences",
        ])
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("none of its 1 sequence is a ground-truth sequence"),
            "{e}"
        );
        // export-gt of a split that lists no scene is an error, not a
        // header-only file.
        let idx = motfront::io::read_dataset_index(&d)?;
        // (Two scenes, one of them the test split's: train or val is empty.)
        let empty = [("train", &idx.splits.train), ("val", &idx.splits.val)]
            .into_iter()
            .find_map(|(n, v)| v.is_empty().then_some(n))
            .expect("an empty split");
        {
            let none = t.0.join("none.csv");
            let e = run(&[
                "mot",
                "export-gt",
                ds,
                "--split",
                empty,
                "--out",
                none.to_str().unwrap(),
            ])
            .unwrap_err()
            .to_string();
            assert!(e.contains("lists no scenes") && !none.exists(), "{e}");
        }
        // A copy of the scene under another folder name is still scene
        // `scene_00001` (the name in its scene.json).
        let renamed = t.0.join("renamed");
        copy_dir(&scene, &renamed)?;
        run(&[
            "mot",
            "eval",
            "--gt",
            renamed.to_str().unwrap(),
            "--pred",
            gs,
            "--json",
            js.to_str().unwrap(),
        ])?;
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&js)?)?;
        assert_eq!(v["overall"]["mota"], 1.0);
        assert!(v["per_sequence"]["scene_00001"].is_object(), "{v}");
        // Predictions of no ground-truth sequence at all: an error that
        // names both sides' sequences.
        let typo = t.0.join("typo.csv");
        std::fs::write(&typo, text.replace("\nscene_", "\nScene_"))?;
        let e = run(&["mot", "eval", "--gt", ds, "--pred", typo.to_str().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("none of its 2 sequences (Scene_00000, Scene_00001)")
                && e.contains("scene_00000, scene_00001"),
            "{e}"
        );
        Ok(())
    }

    #[test]
    fn flags_and_bad_input_are_rejected_with_precise_messages() -> anyhow::Result<()> {
        let t = TempDir::new("bad");
        let good = t.0.join("good.csv");
        std::fs::write(&good, "sequence,frame,id,class,x,y,z\ns,0,1,chair,0,0,0\n")?;
        let bad = t.0.join("bad.csv");
        std::fs::write(
            &bad,
            "sequence,frame,id,class,x,y,z\ns,0,1,chair,0,0,0\ns,0,2,chair,0,x,0\n",
        )?;
        let (g, b) = (good.to_str().unwrap(), bad.to_str().unwrap());
        let e = run(&["mot", "eval", "--gt", g, "--pred", b])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.csv:3: column 6 (y): `x` is not a number"),
            "{e}"
        );
        let e = run(&[
            "mot",
            "eval",
            "--gt",
            g,
            "--pred",
            g,
            "--paper-protocol",
            "--threshold",
            "1",
        ])
        .unwrap_err();
        assert!(e.to_string().contains("--paper-protocol"), "{e}");
        let e = run(&["mot", "eval", "--gt", g, "--pred", g, "--threshold", "nan"]).unwrap_err();
        assert!(e.to_string().contains("--threshold"), "{e}");
        assert!(run(&["mot", "eval", "--gt", g, "--pred", g, "--split", "test"]).is_err());
        // Against a CSV, a sequence the ground-truth file has no row for is
        // scored (its rows are false positives); only a file of such
        // sequences alone is refused.
        let extra = t.0.join("extra.csv");
        std::fs::write(
            &extra,
            "sequence,frame,id,class,x,y,z\ns,0,1,chair,0,0,0\nz,0,1,chair,0,0,0\n",
        )?;
        let js = t.0.join("r.json");
        let (x, j) = (extra.to_str().unwrap(), js.to_str().unwrap());
        run(&["mot", "eval", "--gt", g, "--pred", x, "--json", j])?;
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&js)?)?;
        assert_eq!(v["overall"]["false_positives"], 1, "{v}");
        let only = t.0.join("only.csv");
        std::fs::write(&only, "sequence,frame,id,class,x,y,z\nz,0,1,chair,0,0,0\n")?;
        let e = run(&["mot", "eval", "--gt", g, "--pred", only.to_str().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("none of its 1 sequence (z)"), "{e}");
        // Against a dataset split that lists no scene there is nothing to
        // score: an error, not a table of dashes.
        let ds = t.0.join("ds");
        motfront::fixture::write_tiny_dataset(&ds, 2, 2)?;
        let d = ds.to_str().unwrap();
        let e = run(&["mot", "eval", "--gt", d, "--pred", x, "--split", "val"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("the val split lists no scenes"), "{e}");
        Ok(())
    }
}
