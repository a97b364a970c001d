//! The `mot` command line as a library, so that end-to-end tests can drive
//! it without spawning processes. Each subcommand lives in its own module.

use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::{Parser, Subcommand};

/// `println!` for the commands' results, returning an `io::Result` instead
/// of panicking when standard output is a closed pipe (`mot eval | head`);
/// `main` then exits quietly (`motfront::is_closed_stdout`). A command
/// writes its files before its last such line ([`finish`]).
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::print_text(&format!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprintln!` that never panics: a closed stderr loses the message only
/// (`motfront::io::eprint_line`).
macro_rules! errln {
    ($($arg:tt)*) => {
        motfront::io::eprint_line(&format!($($arg)*))
    };
}

/// The stop flag of a long job (training, import), with what it prints on
/// a first interrupt (Ctrl-C, or SIGTERM on Unix: the job stops at its next
/// safe point and exits with code 130) and on a second (it quits at once);
/// see [`motfront::interrupt`].
pub(crate) fn stop_on_interrupt(notes: [&str; 2]) -> Arc<AtomicBool> {
    let (stop, missing) = motfront::interrupt::stop_flag(notes[0], notes[1]);
    if let Some(m) = missing {
        errln!("mot: {m}; that signal will end the job at once, without saving");
    }
    stop
}

/// Prints a command's closing report and returns `code`, also when
/// standard output is closed: the reader went away, the work (files
/// written before this) is done, and the exit code keeps its meaning
/// (`mot inspect bad | head` still fails).
pub(crate) fn finish(report: &str, code: ExitCode) -> anyhow::Result<ExitCode> {
    match print_text(report) {
        Err(e) if motfront::is_closed_stdout(&e) => Ok(code),
        r => r.map(|()| code).map_err(Into::into),
    }
}

/// [`outln!`] for a progress line before the work: a closed stdout must
/// not stop the work from writing its files, so that error is dropped.
macro_rules! progressln {
    ($($arg:tt)*) => {
        if let Err(e) = $crate::print_text(&format!("{}\n", format_args!($($arg)*))) {
            if !motfront::is_closed_stdout(&e) {
                errln!("mot: writing to stdout: {e}");
            }
        }
    };
}

/// Set once a command writes its data to standard output (`--out -`):
/// the text for people then goes to standard error, so that the data
/// stays clean for the program reading it.
static STDOUT_IS_DATA: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Writes text for people (reports, progress lines): to standard output,
/// or to standard error when the command's data goes to standard output.
pub(crate) fn print_text(text: &str) -> std::io::Result<()> {
    if STDOUT_IS_DATA.load(std::sync::atomic::Ordering::Relaxed) {
        motfront::io::eprint_line(text.strip_suffix('\n').unwrap_or(text));
        Ok(())
    } else {
        motfront::io::print(text)
    }
}

/// Whether a file flag names standard input or output: `-`.
pub(crate) fn is_stdio(path: &std::path::Path) -> bool {
    path.as_os_str() == "-"
}

/// Whether an output path is standard output: `-`, or a path to the file,
/// pipe or terminal that standard output writes to (`/dev/stdout`).
pub(crate) fn is_stdout(path: &std::path::Path) -> bool {
    is_stdio(path) || motfront::io::is_stdout_path(path)
}

/// Claims standard output for the data when `path` is standard output
/// ([`is_stdout`]; call it before printing anything), so that the text for
/// people goes to standard error.
pub(crate) fn claim_stdout(path: &std::path::Path) {
    if is_stdout(path) {
        STDOUT_IS_DATA.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// How an output path is named in messages.
pub(crate) fn shown(path: &std::path::Path) -> String {
    if is_stdout(path) {
        "standard output".into()
    } else {
        path.display().to_string()
    }
}

/// Writes a command's data file atomically, or with `-` to standard output.
/// A closed standard output ends it quietly: the reader went away.
pub(crate) fn write_output(path: &std::path::Path, text: &str) -> anyhow::Result<()> {
    if is_stdout(path) {
        return match motfront::io::print(text) {
            Err(e) if motfront::is_closed_stdout(&e) => Ok(()),
            r => r.map_err(Into::into),
        };
    }
    motfront::io::write_atomic(path, text.as_bytes()).map_err(Into::into)
}

/// The name under which standard input's tracks appear in messages.
const STDIN_NAME: &str = "(standard input)";

/// How an input path is named in messages.
pub(crate) fn shown_in(path: &std::path::Path) -> String {
    if is_stdio(path) {
        STDIN_NAME.into()
    } else {
        path.display().to_string()
    }
}

/// Reads a tracks CSV file, or with `-` standard input.
pub(crate) fn read_tracks(path: &std::path::Path) -> anyhow::Result<Vec<metrics::TrackRecord>> {
    if !is_stdio(path) {
        return Ok(metrics::read_tracks(path)?);
    }
    let mut stdin = std::io::stdin().lock();
    if std::io::IsTerminal::is_terminal(&stdin) {
        errln!("mot: reading a tracks CSV from the terminal; end it with Ctrl-D");
    }
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut stdin, &mut bytes)
        .map_err(|e| anyhow::anyhow!("{STDIN_NAME}: reading a tracks CSV: {e}"))?;
    if bytes.is_empty() {
        anyhow::bail!(
            "{STDIN_NAME}: no tracks CSV came in (empty input; did the command before this \
             one in the pipeline fail?)"
        );
    }
    Ok(metrics::parse_track_bytes(
        &bytes,
        std::path::Path::new(STDIN_NAME),
    )?)
}

mod demo;
mod detect;
mod device;
mod eval;
mod eval_detector;
mod export_glb;
mod export_gt;
mod import;
mod inspect;
mod overlay;
mod shapes;
mod track;
mod train;
mod train_centre;
mod train_detector;
mod train_rescorer;
mod train_voxel;

#[cfg(test)]
mod testutil;

/// 3D multi-object tracking of indoor RGB-D sequences.
#[derive(Debug, Parser)]
#[command(name = "mot", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Cmd {
    /// Validate a dataset root or one scene folder and print its statistics.
    Inspect(inspect::Args),
    /// Evaluate predictions: CLEAR-MOT, IDF1, a per-class table (per sequence too with --json).
    Eval(eval::Args),
    /// Score a detector on a generated dataset: box and mask AP50, recall, voxel IoU, NOCS L1, pose accuracy.
    EvalDetector(eval_detector::Args),
    /// Export a dataset's ground truth as a tracks CSV.
    ExportGt(export_gt::Args),
    /// Export a tracked scene as an animated binary glTF (.glb): each track's reconstruction or box, frame by frame, and the camera.
    ExportGlb(export_glb::Args),
    /// Import a captured RGB-D sequence (TUM RGB-D, or RGB and depth folders) as a scene to track.
    ///
    /// The scene is written to a staging folder and moved to --out when it
    /// is complete: an error, Ctrl-C or SIGTERM (exit code 130) leaves --out
    /// as it was.
    Import(import::Args),
    /// Train a learned stage (`mot train tracker ...`).
    Train(train::Args),
    /// Track a dataset or a scene and write a tracks CSV.
    Track(track::Args),
    /// Draw a tracks CSV onto a scene's RGB frames: 3D boxes, labels and trails (and the ground truth's boxes with --gt), one PNG per frame.
    Overlay(overlay::Args),
    /// Generate 5 scenes, track them with the default model and the baselines, print the MOTA table (and each tracker's reconstruction score).
    Demo(demo::Args),
}

/// The flags of `mot import` whose values may start with `-`
/// (`--distortion -0.1,…`, `--up -z`), so that clap takes the next word as
/// the value even when it is a flag: `--distortion --out o` then ends in
/// "unexpected argument 'o'".
const HYPHEN_VALUE_FLAGS: [&str; 2] = ["--distortion", "--up"];

/// Parses a command line (the program name first), as clap does; when
/// that fails on a `mot import` line where a hyphen-value flag is followed
/// by another flag (`--distortion --out o`), the error says that instead.
pub fn parse_args<I, T>(args: I) -> Result<Cli, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let args: Vec<std::ffi::OsString> = args.into_iter().map(Into::into).collect();
    let err = match Cli::try_parse_from(&args) {
        Ok(cli) => return Ok(cli),
        Err(e) => e,
    };
    if args.get(1).is_some_and(|a| a == "import") {
        let words: Vec<std::borrow::Cow<'_, str>> = args[2..]
            .iter()
            .map(|a| a.to_string_lossy())
            .take_while(|a| a != "--")
            .collect();
        for w in words.windows(2) {
            if HYPHEN_VALUE_FLAGS.contains(&w[0].as_ref()) && w[1].starts_with("--") {
                let mut cmd = <Cli as clap::CommandFactory>::command();
                cmd.build();
                if let Some(import) = cmd.find_subcommand_mut("import") {
                    return Err(import.error(
                        clap::error::ErrorKind::InvalidValue,
                        format!(
                            "a value is required for '{}' but `{}` follows it (a flag, taken \
                             as the value)",
                            w[0], w[1]
                        ),
                    ));
                }
            }
        }
    }
    Err(err)
}

/// Runs a parsed command line. Returns the process exit code. The command
/// runs on a worker of rayon's global pool (`detector::on_pool`), where
/// candle's CPU kernels run: computing from the main thread would leave it
/// competing for the cores with the pool's spinning workers.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    detector::on_pool(|| run_here(cli))
}

fn run_here(cli: Cli) -> anyhow::Result<ExitCode> {
    // Process-wide: in-process callers (tests) that pipe data run alone.
    STDOUT_IS_DATA.store(false, std::sync::atomic::Ordering::Relaxed);
    match cli.cmd {
        Cmd::Inspect(a) => inspect::run(&a),
        Cmd::Eval(a) => eval::run(&a),
        Cmd::EvalDetector(a) => eval_detector::run(&a),
        Cmd::ExportGt(a) => export_gt::run(&a),
        Cmd::ExportGlb(a) => export_glb::run(&a),
        Cmd::Import(a) => import::run(&a),
        Cmd::Train(a) => train::run(&a),
        Cmd::Track(a) => track::run(&a),
        Cmd::Overlay(a) => overlay::run(&a),
        Cmd::Demo(a) => demo::run(&a),
    }
}

/// `n` and the noun, plural unless `n` is 1: `count(1, "scene")` is
/// "1 scene", `count(2, "scene")` "2 scenes".
pub(crate) fn count(n: usize, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

/// Parses a count that must be at least 1 (`--epochs`): 0 would train
/// nothing and write no model, yet report success.
pub(crate) fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        // `-1` reads as "invalid digit found in string" otherwise.
        Err(_) if s.parse::<i64>().is_ok() => Err("must be at least 1".into()),
        Err(_) => Err("expected a whole number of at least 1".into()),
    }
}

/// Parses a count of boosting rounds (`--trees`): 1 to 100,000. A huge
/// count would only exhaust memory before the first tree.
pub(crate) fn tree_count(s: &str) -> Result<usize, String> {
    match at_least_one(s)? {
        n if n <= 100_000 => Ok(n),
        n => Err(format!("{n}: at most 100000")),
    }
}

/// Parses a count of jittered copies per box (`--jitter-boxes`): 0 to 16.
/// Each copy caches another RoI per object (about 50 kB).
pub(crate) fn jitter_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n <= 16 => Ok(n),
        Ok(n) => Err(format!("{n}: at most 16")),
        Err(e) => Err(e.to_string()),
    }
}

/// Parses a positive, finite number (`--lr`): NaN, infinite, zero or
/// negative learning rates would train nothing or write NaN weights.
pub(crate) fn positive_finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a positive finite number")),
        Err(e) => Err(e.to_string()),
    }
}

/// Parses a finite number of at least 0 (`--weight-decay`).
pub(crate) fn non_negative_finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a finite number of at least 0")),
        Err(e) => Err(e.to_string()),
    }
}

/// The scene folder or dataset root that the resolved path `real` lies in
/// (or, with `or_is`, is), the nearest one, with which of the two it is:
/// an output there would mix with the dataset's files.
pub(crate) fn enclosing_dataset(
    real: &std::path::Path,
    or_is: bool,
) -> Option<(&std::path::Path, &'static str)> {
    real.ancestors().skip(usize::from(!or_is)).find_map(|p| {
        if p.join("scene.json").is_file() {
            Some((p, "scene folder"))
        } else if motfront::io::is_dataset_root(p) {
            Some((p, "dataset"))
        } else {
            None
        }
    })
}

/// Refuses an output file (`flag`'s path `out`) that would replace part of
/// a dataset, a model or one of the command's own `inputs`: a file inside
/// a scene folder (its `scene.json`, images or grids) or a model folder
/// (one holding `model.safetensors`: a detector's or a tracker's), a
/// dataset's `dataset.json`, or an input file. A new file beside the scenes of a dataset root is
/// fine. Run before any work, so that nothing is computed for nothing.
pub(crate) fn check_output_file(
    flag: &str,
    out: &std::path::Path,
    inputs: &[&std::path::Path],
) -> anyhow::Result<()> {
    check_not_dataset_file(flag, out)?;
    let Some(real) = motfront::io::resolve_path(out) else {
        return Ok(());
    };
    if let Some(model) = real
        .ancestors()
        .skip(1)
        .find(|p| p.join(detector::WEIGHTS_FILE).is_file())
    {
        anyhow::bail!(
            "{flag} {} lies in the model folder {}, whose files it would replace or mix with; \
             write it elsewhere",
            out.display(),
            model.display()
        );
    }
    for input in inputs {
        if motfront::io::resolve_path(input).is_some_and(|i| i == real) {
            anyhow::bail!(
                "{flag} {} is also an input of this command, which it would replace; write it \
                 elsewhere",
                out.display()
            );
        }
    }
    Ok(())
}

/// The dataset part of [`check_output_file`]: refuses an output file inside
/// a scene folder, or that is a dataset's `dataset.json` or a scene's
/// `scene.json`.
pub(crate) fn check_not_dataset_file(flag: &str, out: &std::path::Path) -> anyhow::Result<()> {
    let Some(real) = motfront::io::resolve_path(out) else {
        return Ok(());
    };
    if let Some(scene) = real
        .ancestors()
        .skip(1)
        .find(|p| p.join("scene.json").is_file())
    {
        anyhow::bail!(
            "{flag} {} lies in the scene folder {}, whose files it would replace or mix with; \
             write it elsewhere",
            out.display(),
            scene.display()
        );
    }
    let parent = real.parent().unwrap_or(&real);
    let name = real.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if (name == "dataset.json" && motfront::io::is_dataset_root(parent))
        || (name == "scene.json" && parent.join("rgb").is_dir())
    {
        anyhow::bail!(
            "{flag} {} would replace the dataset's own {name}; write it elsewhere",
            out.display()
        );
    }
    Ok(())
}

/// Refuses an output folder (`flag`'s `out`: a model folder, say) that is
/// or lies in a scene folder or a dataset root: its files would mix with
/// the dataset's, which `mot inspect` then reports as unlisted scenes.
pub(crate) fn check_output_folder(flag: &str, out: &std::path::Path) -> anyhow::Result<()> {
    if out.is_file() {
        anyhow::bail!("{flag} {} is a file; give a folder", out.display());
    }
    let Some(real) = motfront::io::resolve_path(out) else {
        return Ok(());
    };
    if let Some((d, kind)) = enclosing_dataset(&real, true) {
        anyhow::bail!(
            "{flag} {} is or lies in the {kind} {}, whose files it would mix with; write it \
             elsewhere (nothing was changed)",
            out.display(),
            d.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn demo_on_a_dataset_refuses_the_generation_flags() {
        use clap::Parser;
        for flag in ["--seed", "--scenes"] {
            let err = crate::Cli::try_parse_from(["mot", "demo", "--data", "ds", flag, "3"])
                .unwrap_err()
                .to_string();
            assert!(err.contains(flag) && err.contains("--data"), "{err}");
        }
        assert!(crate::Cli::try_parse_from(["mot", "demo", "--data", "ds"]).is_ok());
        assert!(crate::Cli::try_parse_from(["mot", "demo", "--seed", "3"]).is_ok());
    }

    #[test]
    fn a_flag_after_a_hyphen_value_flag_is_named() {
        let base = [
            "mot",
            "import",
            "--rgb",
            "r",
            "--depth",
            "d",
            "--intrinsics",
            "1,1,1,1",
        ];
        let with = |extra: &[&str]| crate::parse_args(base.iter().chain(extra));
        let err = with(&["--distortion", "--out", "o"]).unwrap_err();
        assert_eq!(err.kind(), clap::error::ErrorKind::InvalidValue);
        assert!(
            err.to_string()
                .contains("a value is required for '--distortion' but `--out` follows it"),
            "{err}"
        );
        assert!(err.to_string().contains("Usage: mot import"), "{err}");
        assert!(with(&["--up", "--out", "o"]).is_err());
        // Other commands, and words after `--`, are clap's own.
        let e = crate::parse_args(["mot", "track", "ds", "--up", "--out", "x.csv"]).unwrap_err();
        assert_eq!(e.kind(), clap::error::ErrorKind::UnknownArgument);
        let e = with(&["--out", "o", "--", "--distortion", "--x"]).unwrap_err();
        assert!(!e.to_string().contains("a value is required"), "{e}");
        // Negative values are still values.
        let ok = with(&["--distortion", "-0.1,0.02,0,0", "--up", "-z", "--out", "o"]).unwrap();
        let crate::Cmd::Import(a) = ok.cmd else {
            panic!("not import")
        };
        assert_eq!(a.distortion.map(|d| d.coeffs[0]), Some(-0.1));
    }

    #[test]
    fn an_unknown_tracker_is_a_usage_error_listing_the_valid_ones() {
        use clap::Parser;
        let track = |t: &str| {
            crate::Cli::try_parse_from(["mot", "track", "ds", "--tracker", t, "--out", "x.csv"])
        };
        let err = track("l3").unwrap_err();
        assert_eq!(err.kind(), clap::error::ErrorKind::InvalidValue);
        assert!(err.to_string().contains("kalman"), "{err}");
        for t in ["graph", "l2", "f2f", "kalman"] {
            assert!(track(t).is_ok(), "{t}");
        }
    }

    #[test]
    fn list_defaults_are_split_like_the_values_and_shown_as_typed() {
        use clap::{CommandFactory, Parser};
        let crate::Cmd::Train(t) =
            crate::Cli::try_parse_from(["mot", "train", "rescorer", "--data", "d", "--out", "o"])
                .unwrap()
                .cmd
        else {
            panic!("not train")
        };
        let crate::train::What::Rescorer(r) = t.what else {
            panic!("not rescorer")
        };
        assert_eq!(r.splits, ["train", "val", "test"]);
        let mut cmd = crate::Cli::command();
        let help = cmd
            .find_subcommand_mut("train")
            .and_then(|t| t.find_subcommand_mut("voxel-head"))
            .map(|v| v.render_long_help().to_string())
            .unwrap_or_default();
        assert!(help.contains("[default: 32,16]"), "{help}");
    }

    #[test]
    fn every_command_reads_negative_numbers_as_values() {
        // Without the setting, `--smooth -3` is "unexpected argument '-3'",
        // with a tip to write `-- -3`; with it the value reaches its
        // parser, which names the flag and the accepted range.
        fn check(c: &clap::Command, path: &str) {
            let path = format!("{path} {}", c.get_name());
            if c.has_subcommands() {
                for s in c.get_subcommands() {
                    check(s, &path);
                }
            } else {
                assert!(c.is_allow_negative_numbers_set(), "{path}");
            }
        }
        check(&<crate::Cli as clap::CommandFactory>::command(), "");
        let err = <crate::Cli as clap::Parser>::try_parse_from([
            "mot", "train", "tracker", "--data", "d", "--out", "o", "--lr", "-1",
        ])
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("'--lr <LR>'") && err.contains("-1 is not a positive finite number"),
            "{err}"
        );
        for (args, want) in [
            (
                &["mot", "track", "d", "--min-track-len", "-1"][..],
                "must be at least 1",
            ),
            (
                &["mot", "track", "d", "--min-track-len", "x"],
                "a whole number",
            ),
            (
                &["mot", "track", "d", "--smooth", "-3"],
                "-3 is not a finite number of at least 0",
            ),
        ] {
            let err = <crate::Cli as clap::Parser>::try_parse_from(args)
                .unwrap_err()
                .to_string();
            assert!(err.contains(args[3]) && err.contains(want), "{err}");
        }
    }

    #[test]
    fn outputs_that_would_replace_dataset_files_or_inputs_are_refused() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(dir.path(), 1, 2)?;
        let scene = std::fs::read_dir(dir.path())?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .find(|p| p.join("scene.json").is_file())
            .expect("a scene folder");
        let check = |out: &std::path::Path, inputs: &[&std::path::Path]| {
            super::check_output_file("--out", out, inputs).map_err(|e| anyhow::anyhow!("{e}"))
        };
        for inside in [
            scene.join("scene.json"),
            scene.join("voxels/1.npy"),
            scene.join("new.csv"),
        ] {
            let e = check(&inside, &[]).unwrap_err().to_string();
            assert!(e.contains("lies in the scene folder"), "{e}");
        }
        for (folder, kind) in [
            (dir.path().to_path_buf(), "the dataset"),
            (scene.clone(), "the scene folder"),
            (scene.join("rgb"), "the scene folder"),
            (dir.path().join("models/x"), "the dataset"),
        ] {
            let e = super::check_output_folder("--out", &folder)
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("is or lies in {kind}")), "{e}");
        }
        super::check_output_folder("--out", &dir.path().with_extension("models"))?;
        let file = dir.path().with_extension("file");
        std::fs::write(&file, "x")?;
        let e = super::check_output_folder("--out", &file)
            .unwrap_err()
            .to_string();
        assert!(e.contains("is a file"), "{e}");
        std::fs::remove_file(&file)?;
        let e = check(&dir.path().join("dataset.json"), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("dataset's own dataset.json"), "{e}");
        // Inside a model folder (the detector's or the tracker's).
        let model = dir.path().with_extension("model");
        std::fs::create_dir_all(&model)?;
        std::fs::write(model.join(detector::WEIGHTS_FILE), "w")?;
        for f in [detector::WEIGHTS_FILE, "config.json", "new.json"] {
            let e = check(&model.join(f), &[]).unwrap_err().to_string();
            assert!(e.contains("lies in the model folder"), "{e}");
        }
        std::fs::remove_dir_all(&model)?;
        // Beside the scenes, or anywhere else: fine.
        check(&dir.path().join("tracks.csv"), &[])?;
        check(&dir.path().join("new/deeper/tracks.csv"), &[])?;
        // The input itself, also by another spelling.
        let input = dir.path().join("pred.csv");
        std::fs::write(&input, "x")?;
        std::fs::create_dir_all(dir.path().join("sub"))?;
        let other = dir.path().join("sub/../pred.csv");
        let e = check(&other, &[&input]).unwrap_err().to_string();
        assert!(e.contains("is also an input"), "{e}");
        // A `..` after a folder that does not exist yet still resolves.
        let sneaky = dir
            .path()
            .join("not-yet/../")
            .join(scene.file_name().unwrap())
            .join("x.csv");
        let e = check(&sneaky, &[]).unwrap_err().to_string();
        assert!(e.contains("lies in the scene folder"), "{e}");
        Ok(())
    }

    #[test]
    fn counts_are_singular_only_for_one() {
        assert_eq!(super::count(1, "scene"), "1 scene");
        assert_eq!(super::count(0, "scene"), "0 scenes");
        assert_eq!(super::count(25, "frame"), "25 frames");
    }
}
