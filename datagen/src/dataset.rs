//! Generating a dataset: sample, render and write every scene of a shard,
//! resumably, in parallel, then index it in `dataset.json`.
//!
//! Layout and atomicity follow `motfront::io`: every file is written to a
//! temporary sibling and renamed into place, and a scene's `scene.json` is
//! written last, so its presence marks a complete scene. A re-run skips
//! complete scenes and deletes and redoes partial ones.
//!
//! Scene `i` belongs to shard `k` of `n` when `i mod n = k`. Each scene's
//! content and split depend only on `(seed, i)`, so the union of the `n`
//! shards is byte-identical to an unsharded run; `dataset.json` lists the
//! complete scenes among `0..scenes` (rebuild it with [`write_index`] after
//! all shards finished).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rayon::prelude::*;

use motfront::io::{
    encode_depth_exr, encode_gray16, encode_rgb16, encode_rgb8, scene_is_complete, write_atomic,
    write_dataset_index, DatasetIndex, SceneDir, Splits,
};
use motfront::FORMAT_VERSION;

use crate::render::{annotate, ObjectVisibility, RenderConfig, Renderer};
use crate::spec::SceneSpec;
use crate::voxelize::voxelize;
use crate::{Error, Result};

/// Options of a generation run (the command line's flags).
#[derive(Clone, Debug)]
pub struct GenerateOptions {
    /// Dataset root.
    pub out: PathBuf,
    /// Total number of scenes of the dataset (all shards).
    pub scenes: usize,
    /// Dataset seed.
    pub seed: u64,
    /// `Some((k, n))`: generate only the scenes `i` with `i mod n = k`.
    pub shard: Option<(usize, usize)>,
    /// No progress bar.
    pub quiet: bool,
    /// Worker threads; `None` (or 0) uses two per core: atomic writes
    /// block in `fsync`, and the extra threads keep the cores busy
    /// meanwhile. Output does not depend on this.
    pub threads: Option<usize>,
    /// Fraction of scenes in the validation split. Default 0.1.
    pub val_fraction: f64,
    /// Fraction of scenes in the test split. Default 0.1.
    pub test_fraction: f64,
    /// Once set (Ctrl-C, say), no new scene is started; those in progress
    /// are finished and the run ends with [`Error::Interrupted`]. `None`:
    /// never.
    pub stop: Option<Arc<AtomicBool>>,
}

impl GenerateOptions {
    /// Options with default splits, all cores, no shard, progress bar on.
    pub fn new(out: impl Into<PathBuf>, scenes: usize, seed: u64) -> Self {
        Self {
            out: out.into(),
            scenes,
            seed,
            shard: None,
            quiet: false,
            threads: None,
            val_fraction: 0.1,
            test_fraction: 0.1,
            stop: None,
        }
    }

    /// Checks the scene count (at most [`MAX_SCENES`]), the shard and the
    /// split fractions (each in [0, 1], summing to at most 1).
    pub fn validate(&self) -> Result<()> {
        if self.scenes == 0 {
            return Err(Error::Option {
                flag: "--scenes".into(),
                message: "0: a dataset has at least 1 scene".into(),
            });
        }
        if self.scenes > MAX_SCENES {
            return Err(Error::Option {
                flag: "--scenes".into(),
                message: format!(
                    "{}: at most {MAX_SCENES} scenes (scene_00000 to scene_{:05})",
                    self.scenes,
                    MAX_SCENES - 1
                ),
            });
        }
        if let Some((k, n)) = self.shard {
            if n == 0 || k >= n {
                return Err(Error::Option {
                    flag: "--shard".into(),
                    message: format!("{k}/{n}: need 0 <= K < N"),
                });
            }
        }
        let (v, t) = (self.val_fraction, self.test_fraction);
        if !(0.0..=1.0).contains(&v) || !(0.0..=1.0).contains(&t) || v + t > 1.0 {
            return Err(Error::Option {
                flag: "--val-fraction/--test-fraction".into(),
                message: format!("{v} and {t} must be in [0, 1] and sum to at most 1"),
            });
        }
        Ok(())
    }

    /// The scene indices of this run's shard.
    pub fn indices(&self) -> Vec<usize> {
        match self.shard {
            Some((k, n)) => (k..self.scenes).step_by(n.max(1)).collect(),
            None => (0..self.scenes).collect(),
        }
    }
}

/// The most scenes a dataset holds: scene names have five digits. (The
/// MOTFront dataset has about 3,000.)
pub const MAX_SCENES: usize = 100_000;

/// What the generator writes at the top of a scene folder: its image and
/// grid folders, and `scene.json` (written last, through a hidden
/// temporary file). `motfront-gen sample` writes `scene.json` alone, which
/// `generate` then renders.
const SCENE_ENTRIES: [&str; 7] = [
    "rgb",
    "depth",
    "depth_clean",
    "instance",
    "nocs",
    "voxels",
    "scene.json",
];

/// Refuses an `--out` the generator would damage, before anything is
/// written: what [`check_index_target`] refuses, and an unfinished scene
/// folder (which is regenerated from scratch) holding entries the
/// generator does not write.
fn check_out(opts: &GenerateOptions) -> Result<()> {
    check_index_target(&opts.out, opts.scenes)?;
    let out = &opts.out;
    let refuse = |message: String| Error::Option {
        flag: "--out".into(),
        message: format!("{message} (nothing was written)"),
    };
    for i in opts.indices() {
        let dir = out.join(scene_name(i));
        if !dir.is_dir() || scene_is_complete(&dir) {
            continue;
        }
        let foreign: Vec<String> = std::fs::read_dir(&dir)
            .map_err(io_err(&dir))?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            // Hidden entries are temporary files or the system's
            // (`.DS_Store`), not a user's work.
            .filter(|n| !SCENE_ENTRIES.contains(&n.as_str()) && !n.starts_with('.'))
            .collect();
        if let Some(first) = foreign.first() {
            return Err(refuse(format!(
                "{} is an unfinished scene, which is generated again from scratch, but it holds \
                 {first}{}, which the generator did not write; move it, or generate into another \
                 folder",
                dir.display(),
                match foreign.len() {
                    1 => String::new(),
                    n => format!(" and {} more", n - 1),
                }
            )));
        }
    }
    Ok(())
}

/// Refuses a dataset root whose `dataset.json` an index of `scenes` scenes
/// would damage: a file; a scene folder, or a folder inside one (its
/// files would mix with the scene's, and tracking it would find the
/// nested scenes instead); a `dataset.json` that is not a dataset index
/// (another tool's file, which the index would replace); and complete
/// scenes beyond `scenes`, which the new index would leave out. Used by
/// `generate` and `motfront-gen index`.
pub fn check_index_target(out: &Path, scenes: usize) -> Result<()> {
    let refuse = |message: String| Error::Option {
        flag: "--out".into(),
        message: format!("{message} (nothing was written)"),
    };
    if out.exists() && !out.is_dir() {
        return Err(refuse(format!(
            "{} is a file; give a folder for the dataset",
            out.display()
        )));
    }
    if let Some(scene) = motfront::io::enclosing_scene(out, true) {
        return Err(refuse(format!(
            "{} is or lies in the scene folder {}, whose files a dataset there would mix \
             with; give a folder outside it",
            out.display(),
            scene.display()
        )));
    }
    let index = out.join("dataset.json");
    if index.exists() {
        if let Err(e) = motfront::io::read_dataset_index(out) {
            return Err(refuse(format!(
                "{} is not a dataset index the generator can extend ({e}); generate into \
                 another folder",
                index.display()
            )));
        }
    }
    let beyond: Vec<String> = std::fs::read_dir(out)
        .map(|d| {
            let mut v: Vec<String> = d
                .filter_map(|e| e.ok())
                .filter_map(|e| {
                    let n = e.file_name().to_string_lossy().into_owned();
                    let i: usize = n.strip_prefix("scene_")?.parse().ok()?;
                    (i >= scenes && scene_name(i) == n && scene_is_complete(&e.path())).then_some(n)
                })
                .collect();
            v.sort();
            v
        })
        .unwrap_or_default();
    if let (Some(first), Some(last)) = (beyond.first(), beyond.last()) {
        let keep = last
            .strip_prefix("scene_")
            .and_then(|s| s.parse::<usize>().ok())
            .map_or(0, |i| i + 1);
        return Err(refuse(format!(
            "{} holds {} complete scene{} beyond --scenes {} ({first}{}), which the new index \
             would leave out; pass --scenes {keep} to keep them, or generate into another folder",
            out.display(),
            beyond.len(),
            if beyond.len() == 1 { "" } else { "s" },
            scenes,
            if beyond.len() > 1 {
                format!(" to {last}")
            } else {
                String::new()
            }
        )));
    }
    Ok(())
}

/// Parses `K/N` (the `--shard` flag).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || Error::Option {
        flag: "--shard".into(),
        message: format!("`{s}` is not K/N with 0 <= K < N"),
    };
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || k >= n {
        return Err(bad());
    }
    Ok((k, n))
}

/// The folder name of scene `index` (the sampler's `sequence.name`).
pub fn scene_name(index: usize) -> String {
    format!("scene_{index:05}")
}

/// Time spent per stage, summed over threads.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    /// Sampling scenes (placement, motion).
    pub sample: Duration,
    /// Rendering frames (raster, shading, shadow maps).
    pub raster: Duration,
    /// Voxelizing objects.
    pub voxelize: Duration,
    /// PNG/EXR/npy/JSON encoding.
    pub encode: Duration,
    /// Writing files (atomic write: create, write, fsync, rename).
    pub write: Duration,
}

/// Per-stage timers shared by the threads of a run (nanosecond atomics).
#[derive(Debug, Default)]
pub struct StageTimers([AtomicU64; 5]);

impl StageTimers {
    fn add(&self, stage: usize, d: Duration) {
        self.0[stage].fetch_add(d.as_nanos() as u64, Ordering::Relaxed);
    }
    /// The times so far.
    pub fn timings(&self) -> Timings {
        let g = |i: usize| Duration::from_nanos(self.0[i].load(Ordering::Relaxed));
        Timings {
            sample: g(0),
            raster: g(1),
            voxelize: g(2),
            encode: g(3),
            write: g(4),
        }
    }
}
const SAMPLE: usize = 0;
const RASTER: usize = 1;
const VOXEL: usize = 2;
const ENCODE: usize = 3;
const WRITE: usize = 4;

/// What a run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Scenes of this run's shard.
    pub scenes: usize,
    /// Scenes generated now.
    pub generated: usize,
    /// Scenes skipped because they were already complete.
    pub skipped: usize,
    /// Frames rendered and written now.
    pub frames: usize,
    /// Wall-clock time of the run.
    pub elapsed: Duration,
    /// Per-stage time, summed over threads.
    pub timings: Timings,
}

impl Summary {
    /// Frames written per wall-clock second.
    pub fn frames_per_second(&self) -> f64 {
        self.frames as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }
}

/// Generates the dataset of [`crate::config::GenConfig`]: samples every
/// scene of the shard with [`crate::sample::sample_scene`], renders it
/// with `cfg.render`, writes it, and indexes the dataset.
pub fn generate(
    cfg: &crate::config::GenConfig,
    assets: &crate::assets::AssetLibrary,
    opts: &GenerateOptions,
) -> Result<Summary> {
    // Before anything is read; `generate_with` then checks the output
    // folder (`check_out`).
    opts.validate()?;
    check_complete_scenes_match(opts, &cfg.to_json())?;
    generate_with(opts, &cfg.render, |index| {
        let s = crate::sample::sample_scene_detailed(cfg, assets, opts.seed, index as u64)?;
        // Resampled rooms are routine: logged unless quiet.
        if !opts.quiet {
            s.log_skipped();
        }
        Ok(s.spec)
    })
}

/// The complete scenes already in `opts.out` that this run would keep must
/// be the ones it would generate: the same seed and generator config
/// (`scene.json`'s `seed` and `generator`; the asset folder is not
/// recorded there, so resuming with other `--assets` is not caught).
/// Otherwise a dataset of mixed seeds or settings would result (and be
/// reported as complete), so it is an error naming the first such scene
/// and what differs; nothing is written.
fn check_complete_scenes_match(
    opts: &GenerateOptions,
    generator: &serde_json::Value,
) -> Result<()> {
    for i in opts.indices() {
        let dir = opts.out.join(scene_name(i));
        if !scene_is_complete(&dir) {
            continue;
        }
        let made: Made = motfront::io::read_json(&dir.join("scene.json"))?;
        let Some(what) = made.differs_from(opts.seed, generator, ("that scene", "this run")) else {
            continue;
        };
        return Err(Error::Option {
            flag: "--out".into(),
            message: format!(
                "{} is complete but was generated with {what}: keeping it would mix two \
                 datasets; generate into another folder, or remove the old scenes (nothing \
                 was written)",
                dir.display()
            ),
        });
    }
    Ok(())
}

/// What a complete scene's `scene.json` records of how it was made.
#[derive(serde::Deserialize)]
struct Made {
    seed: u64,
    #[serde(default)]
    generator: serde_json::Value,
    #[serde(default)]
    num_frames: usize,
}

impl Made {
    /// How this scene's making differs from `seed` and `generator` (the
    /// seed first, then the first differing config field and how many
    /// more), or `None`; `(this, other)` name the two sides.
    fn differs_from(
        &self,
        seed: u64,
        generator: &serde_json::Value,
        (this, other): (&str, &str),
    ) -> Option<String> {
        if self.seed != seed {
            return Some(format!("seed {} ({other}: {seed})", self.seed));
        }
        let diffs = motfront::io::json_diffs_as(
            "generator",
            &self.generator,
            generator,
            (&format!("in {this}"), &format!("in {other}")),
        );
        diffs.first().map(|d| {
            format!(
                "another generator config ({d}{})",
                match diffs.len() {
                    1 => String::new(),
                    n => format!(", and {} more", n - 1),
                }
            )
        })
    }
}

/// What [`complete_scenes_agree`] found among a dataset's first scenes.
pub struct CompleteScenes {
    /// The indices of the complete scenes, in order.
    pub indices: Vec<usize>,
    /// The seed they were all generated with (`None` when none is
    /// complete).
    pub seed: Option<u64>,
    /// The scene folders left out, each with why: a `scene.json` that does
    /// not parse, or a missing last frame.
    pub left_out: Vec<String>,
}

/// The complete scenes among the first `scenes` of `out`, for `motfront-gen
/// index`, reading each `scene.json` once (at 100,000 scenes of about
/// 0.5 MB each, every pass counts): an error when two were made with
/// another seed or generator config (an index would present a mixed
/// dataset as one), naming the scene that differs from the first.
pub fn complete_scenes_agree(out: &Path, scenes: usize) -> Result<CompleteScenes> {
    let mut first: Option<(PathBuf, Made)> = None;
    let mut found = CompleteScenes {
        indices: Vec::new(),
        seed: None,
        left_out: Vec::new(),
    };
    for i in 0..scenes {
        let dir = out.join(scene_name(i));
        let json = dir.join("scene.json");
        if !json.is_file() {
            continue;
        }
        let made: Made = match motfront::io::read_json(&json) {
            Ok(m) => m,
            Err(e) => {
                found.left_out.push(format!("{}: {e}", json.display()));
                continue;
            }
        };
        // Complete as `scene_is_complete` says: the last frame is there.
        let last = made.num_frames.checked_sub(1);
        if !last.is_some_and(|l| SceneDir::new(&dir).rgb(l).is_file()) {
            found
                .left_out
                .push(format!("{}: its last frame is missing", dir.display()));
            continue;
        }
        found.indices.push(i);
        let Some((first_dir, f)) = &first else {
            first = Some((dir, made));
            continue;
        };
        let Some(what) = made.differs_from(f.seed, &f.generator, ("this scene", "the first"))
        else {
            continue;
        };
        return Err(Error::Option {
            flag: "--out".into(),
            message: format!(
                "{} differs from {}: it was generated with {what}; an index would mix two \
                 datasets (nothing was written)",
                dir.display(),
                first_dir.display()
            ),
        });
    }
    found.seed = first.map(|(_, m)| m.seed);
    Ok(found)
}

/// [`generate`] with any scene source: `sample(index)` must depend only on
/// the index (and whatever it captured), never on the thread that calls it.
pub fn generate_with<F>(opts: &GenerateOptions, render: &RenderConfig, sample: F) -> Result<Summary>
where
    F: Fn(usize) -> Result<SceneSpec> + Sync,
{
    opts.validate()?;
    check_out(opts)?;
    render.validate()?;
    std::fs::create_dir_all(&opts.out).map_err(|e| Error::Io {
        path: opts.out.clone(),
        source: e,
    })?;
    let indices = opts.indices();
    let bar = if opts.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new(indices.len() as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:32}] {pos}/{len} scenes  {per_sec}  ETA {eta}  {msg}",
        ) {
            b.set_style(style.progress_chars("=> "));
        }
        b
    };
    let timings = StageTimers::default();
    let frames = AtomicU64::new(0);
    let generated = AtomicU64::new(0);
    let stopped = AtomicBool::new(false);
    let t0 = Instant::now();
    let run = || {
        indices.par_iter().try_for_each(|&i| -> Result<()> {
            let dir = opts.out.join(scene_name(i));
            if scene_is_complete(&dir) {
                bar.inc(1);
                return Ok(());
            }
            // Stopped: start no new scene (not an error here, so that a
            // real one elsewhere is the one reported).
            if opts.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst)) {
                stopped.store(true, Ordering::SeqCst);
                return Ok(());
            }
            let n = generate_scene(&dir, i, render, &sample, &timings)?;
            frames.fetch_add(n as u64, Ordering::Relaxed);
            generated.fetch_add(1, Ordering::Relaxed);
            bar.inc(1);
            Ok(())
        })
    };
    let threads = opts.threads.filter(|&n| n > 0).unwrap_or_else(|| {
        2 * std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Option {
            flag: "--threads".into(),
            message: e.to_string(),
        })?;
    let res = pool.install(run);
    bar.finish_and_clear();
    res?;
    if stopped.load(Ordering::SeqCst) {
        // The scenes in progress were finished; count what is there now
        // (all of them, when the stop came after the last one started).
        let complete = indices
            .iter()
            .filter(|&&i| scene_is_complete(&opts.out.join(scene_name(i))))
            .count();
        if complete < indices.len() {
            return Err(Error::Interrupted {
                complete,
                total: indices.len(),
            });
        }
    }
    write_index(
        &opts.out,
        opts.scenes,
        opts.seed,
        opts.val_fraction,
        opts.test_fraction,
    )?;
    let generated = generated.load(Ordering::Relaxed) as usize;
    Ok(Summary {
        scenes: indices.len(),
        generated,
        skipped: indices.len() - generated,
        frames: frames.load(Ordering::Relaxed) as usize,
        elapsed: t0.elapsed(),
        timings: timings.timings(),
    })
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    }
}

/// Samples, renders and writes one scene into `dir`; returns its frame
/// count. A partial folder left by an interrupted run is removed first.
fn generate_scene<F>(
    dir: &Path,
    index: usize,
    render: &RenderConfig,
    sample: &F,
    timings: &StageTimers,
) -> Result<usize>
where
    F: Fn(usize) -> Result<SceneSpec> + Sync,
{
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(io_err(dir))?;
    }
    let t = Instant::now();
    let mut spec = sample(index)?;
    spec.sequence.name = scene_name(index);
    timings.add(SAMPLE, t.elapsed());
    let sd = SceneDir::new(dir);
    let (sequence, n) = render_and_write(&spec, render, &sd, Some(timings))?;
    let t = Instant::now();
    let json = serde_json::to_vec_pretty(&sequence).map_err(|e| Error::Spec {
        field: "sequence".into(),
        message: e.to_string(),
    })?;
    timings.add(ENCODE, t.elapsed());
    let t = Instant::now();
    let mut json = json;
    json.push(b'\n');
    write_atomic(&sd.scene_json(), &json)?;
    timings.add(WRITE, t.elapsed());
    Ok(n)
}

/// Renders `spec` into the scene folder `sd`: every frame's images (and
/// `depth_clean/` when depth noise is on) and every object's voxels.
/// Returns the annotated sequence, which the caller writes last as
/// `scene.json`, and the frame count.
pub fn render_and_write(
    spec: &SceneSpec,
    render: &RenderConfig,
    sd: &SceneDir,
    timings: Option<&StageTimers>,
) -> Result<(motfront::Sequence, usize)> {
    let fallback = StageTimers::default();
    let timings = timings.unwrap_or(&fallback);
    let renderer = Renderer::new(spec, render)?;
    let k = spec.sequence.intrinsics;
    let (w, h) = (k.width, k.height);
    let nf = spec.sequence.frames.len();
    let vis: Vec<Vec<ObjectVisibility>> = (0..nf)
        .into_par_iter()
        .map_init(
            || renderer.scratch(),
            |s, fi| -> Result<Vec<ObjectVisibility>> {
                let t = Instant::now();
                let fr = renderer.render_frame(fi, s)?;
                timings.add(RASTER, t.elapsed());
                let t = Instant::now();
                let im = &fr.images;
                let mut files = vec![
                    (sd.rgb(fi), encode_rgb8(&sd.rgb(fi), w, h, &im.rgb)?),
                    (
                        sd.depth(fi),
                        encode_depth_exr(&sd.depth(fi), w, h, &im.depth)?,
                    ),
                    (
                        sd.instance(fi),
                        encode_gray16(&sd.instance(fi), w, h, &im.instance)?,
                    ),
                    (sd.nocs(fi), encode_rgb16(&sd.nocs(fi), w, h, &im.nocs)?),
                ];
                if let Some(clean) = &fr.clean_depth {
                    let p = clean_depth_path(sd, fi);
                    let bytes = encode_depth_exr(&p, w, h, clean)?;
                    files.push((p, bytes));
                }
                timings.add(ENCODE, t.elapsed());
                let t = Instant::now();
                for (p, b) in &files {
                    write_atomic(p, b)?;
                }
                timings.add(WRITE, t.elapsed());
                Ok(fr.objects)
            },
        )
        .collect::<Result<_>>()?;
    let mut sequence = spec.sequence.clone();
    for (fi, v) in vis.iter().enumerate() {
        annotate(&mut sequence, fi, v);
    }
    // Voxels of every object, from the exact rendered mesh.
    let grids: Vec<(u32, motfront::VoxelGrid)> = spec
        .assets
        .par_iter()
        .zip(&spec.sequence.objects)
        .map(|(a, o)| {
            let t = Instant::now();
            let g = voxelize(&a.mesh);
            timings.add(VOXEL, t.elapsed());
            (o.instance_id, g)
        })
        .collect();
    for (id, g) in &grids {
        let t = Instant::now();
        let bytes = motfront::io::encode_voxels_npy(g);
        timings.add(ENCODE, t.elapsed());
        let t = Instant::now();
        write_atomic(&sd.voxels(*id), &bytes)?;
        timings.add(WRITE, t.elapsed());
    }
    Ok((sequence, nf))
}

/// `depth_clean/NNNN.exr`: the noise-free depth, written when depth noise
/// is enabled (`depth/` then holds the noisy depth).
pub fn clean_depth_path(sd: &SceneDir, frame: usize) -> PathBuf {
    sd.root()
        .join("depth_clean")
        .join(format!("{frame:04}.exr"))
}

/// The split of scene `index`: a low-discrepancy sequence offset by the
/// seed, so every prefix of the dataset is split in the given proportions
/// and the split of a scene never depends on the other scenes.
pub fn split_of(index: usize, seed: u64, val_fraction: f64, test_fraction: f64) -> &'static str {
    const PHI: f64 = 0.618_033_988_749_894_9;
    let offset = crate::render::shade_hash(seed) as f64 / u64::MAX as f64;
    let u = (offset + PHI * index as f64).fract();
    if u < test_fraction {
        "test"
    } else if u < test_fraction + val_fraction {
        "val"
    } else {
        "train"
    }
}

/// Writes `dataset.json` at `out`, listing the complete scenes among
/// `0..scenes` and their splits. Safe to re-run at any time (for example
/// after all shards of a cluster run finished); the result depends only on
/// which scenes are complete.
pub fn write_index(
    out: &Path,
    scenes: usize,
    seed: u64,
    val_fraction: f64,
    test_fraction: f64,
) -> Result<DatasetIndex> {
    let complete: Vec<usize> = (0..scenes)
        .filter(|&i| scene_is_complete(&out.join(scene_name(i))))
        .collect();
    write_index_of(out, &complete, seed, val_fraction, test_fraction)
}

/// [`write_index`] for the complete scenes `complete` (indices, in order),
/// already found.
pub fn write_index_of(
    out: &Path,
    complete: &[usize],
    seed: u64,
    val_fraction: f64,
    test_fraction: f64,
) -> Result<DatasetIndex> {
    let mut idx = DatasetIndex {
        format_version: FORMAT_VERSION,
        scenes: Vec::new(),
        splits: Splits::default(),
    };
    for &i in complete {
        let name = scene_name(i);
        match split_of(i, seed, val_fraction, test_fraction) {
            "test" => idx.splits.test.push(name.clone()),
            "val" => idx.splits.val.push(name.clone()),
            _ => idx.splits.train.push(name.clone()),
        }
        idx.scenes.push(name);
    }
    write_dataset_index(out, &idx)?;
    Ok(idx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_indices() {
        let mut all = Vec::new();
        for k in 0..3 {
            let o = GenerateOptions {
                shard: Some((k, 3)),
                ..GenerateOptions::new("/x", 10, 1)
            };
            all.extend(o.indices());
        }
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
        assert_eq!(parse_shard("2/5").unwrap(), (2, 5));
        for bad in ["5/5", "1", "a/2", "1/0"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }

    /// A complete scene of another seed or generator config in the output
    /// folder is refused before anything is written; a matching one passes.
    #[test]
    fn complete_scenes_of_another_seed_or_config_are_refused() -> Result<()> {
        let tmp = tempfile::tempdir().map_err(|e| Error::Io {
            path: "tempdir".into(),
            source: e,
        })?;
        let out = tmp.path();
        // The fixture scene says seed 7 and has no generator config.
        motfront::fixture::write_tiny_scene(out, &scene_name(0), 2)?;
        let cfg = crate::config::GenConfig::default();
        let e = check_complete_scenes_match(&GenerateOptions::new(out, 2, 5), &cfg.to_json())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("scene_00000") && e.contains("seed 7 (this run: 5)"),
            "{e}"
        );
        let e = check_complete_scenes_match(&GenerateOptions::new(out, 2, 7), &cfg.to_json())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("another generator config (generator.")
                && e.contains(" in that scene, ")
                && e.contains(" in this run"),
            "{e}"
        );
        let made: serde_json::Value =
            motfront::io::read_json(&out.join(scene_name(0)).join("scene.json"))?;
        check_complete_scenes_match(&GenerateOptions::new(out, 2, 7), &made["generator"])?;
        assert!(!out.join("dataset.json").exists());
        Ok(())
    }

    #[test]
    fn splits_follow_the_fractions_on_every_prefix() {
        for n in [10usize, 50, 1000] {
            let test = (0..n)
                .filter(|&i| split_of(i, 7, 0.1, 0.1) == "test")
                .count();
            let val = (0..n)
                .filter(|&i| split_of(i, 7, 0.1, 0.1) == "val")
                .count();
            let want = n as f64 * 0.1;
            assert!(
                (test as f64 - want).abs() <= 2.0 && (val as f64 - want).abs() <= 2.0,
                "{n}: {test} {val}"
            );
        }
    }
}
