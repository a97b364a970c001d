//! `mot import`: a captured RGB-D sequence (TUM RGB-D, ScanNet-style
//! folders, any sensor's PNG/JPEG + 16-bit depth) as a scene folder that
//! `mot track --detections model` tracks. The conversion is
//! `motfront::import`'s.

use std::collections::BTreeSet;
use std::path::{Component, Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use motfront::import::{
    self, CameraAxes, Distortion, ImportSettings, ImportedFrame, TrajectoryPose, UpAxis,
};
use motfront::io::SceneDir;
use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

/// TUM's `associate.py` pairs colour and depth frames less than this far
/// apart, in seconds.
const TUM_MAX_DT: f64 = 0.02;
/// The largest gap between two trajectory poses a frame's pose is
/// interpolated across, in seconds (TUM's motion capture runs at 100 Hz).
const MAX_POSE_GAP: f64 = 0.1;
/// What an imported scene folder holds; `--overwrite` replaces only such.
const SCENE_ENTRIES: [&str; 3] = ["scene.json", "rgb", "depth"];

/// Arguments of `mot import`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A TUM RGB-D sequence folder: `rgb.txt` and `depth.txt` (in time
    /// order, paired by timestamp as TUM's associate.py pairs them, less
    /// than 0.02 s apart), and `groundtruth.txt`, when present, for the
    /// camera poses (interpolated to each colour frame's time; frames
    /// outside it are left out)
    #[arg(long, conflicts_with_all = ["rgb", "depth"], required_unless_present = "rgb")]
    pub tum: Option<PathBuf>,
    /// With --tum: an associations file (associate.py's output, as ORB-SLAM
    /// reads it: `t_rgb rgb/… t_depth depth/…` lines, paths relative to the
    /// --tum folder) to pair the frames as it does, instead of pairing
    /// rgb.txt and depth.txt. A file that lists depth first is recognised by
    /// its images
    #[arg(long, requires = "tum")]
    pub associations: Option<PathBuf>,
    /// A folder of RGB images (PNG or JPEG), in the numeric order of their
    /// names (`2.jpg` before `10.jpg`)
    #[arg(long, requires = "depth")]
    pub rgb: Option<PathBuf>,
    /// A folder of depth maps registered to the RGB images, one per image,
    /// in the same order: 16-bit PNG (see --depth-scale; 0 and 65535 are no
    /// measurement) or EXR in metres. Their size may differ from the RGB
    /// images', their aspect ratio not
    #[arg(long, requires = "rgb")]
    pub depth: Option<PathBuf>,
    /// Pinhole intrinsics of the RGB images in their own pixels,
    /// `fx,fy,cx,cy`, with pixel centres at integer coordinates (OpenCV's
    /// camera matrix), or a file holding that matrix, 3×3 or 4×4 row-major
    /// (ScanNet's `intrinsic/intrinsic_color.txt`). Lens distortion is
    /// corrected only with --distortion
    #[arg(long, value_parser = parse_intrinsics)]
    pub intrinsics: Intrinsics4,
    /// The RGB camera's lens distortion, to remove from the images and the
    /// depth maps registered to them: OpenCV's coefficients
    /// `k1,k2,p1,p2[,k3[,k4,k5,k6]]` (TUM RGB-D's d0–d4; ROS camera_info's
    /// `D` of the plumb_bob model). Without it the images are taken as
    /// undistorted
    #[arg(long, value_parser = parse_distortion, allow_hyphen_values = true)]
    pub distortion: Option<Distortion>,
    /// With --distortion: the depth maps are registered to an ideal
    /// pinhole camera with the RGB intrinsics (a driver's registration that
    /// ignores the colour lens), so the distortion is removed from the
    /// colour images alone. Without it the depth maps are taken as
    /// registered to the distorted colour images, and undistorted with them
    #[arg(long, requires = "distortion")]
    pub depth_pinhole: bool,
    /// Camera-to-world poses: a trajectory file, one pose per line (TUM
    /// `timestamp tx ty tz qx qy qz qw`, or a row-major 3×4 or 4×4 matrix),
    /// or a folder of per-frame matrix files (ScanNet's `pose/`). With
    /// --rgb/--depth, one pose per image, in order; with --tum it replaces
    /// groundtruth.txt and needs timestamps. Frames whose pose is lost
    /// (all `-inf`, as ScanNet marks them) are left out. Without poses the
    /// camera is taken as static
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// The camera axes the poses are written in: opencv (x right, y down,
    /// looking down +z: TUM, ScanNet, ROS optical frames) or opengl (y up,
    /// looking down −z: ARKit) [default: opencv]
    #[arg(long)]
    pub pose_axes: Option<CameraAxes>,
    /// The axis of the poses' world that points up: +x, -x, +y, -y, +z or
    /// -z. The scene's world is Z-up, which `mot track`'s default upright
    /// pose fit needs; with an unknown up axis track with
    /// `--pose-rotation free` [default: +z]
    #[arg(long, allow_hyphen_values = true)]
    pub up: Option<UpAxis>,
    /// Units per metre of 16-bit PNG depth maps [default: 1000
    /// (millimetres: RealSense, Azure Kinect, ScanNet); 5000 with --tum]
    #[arg(long, value_parser = crate::positive_finite)]
    pub depth_scale: Option<f64>,
    /// Output image size, `WxH`. The shipped detector was trained at
    /// 320x240; a capture of another aspect ratio is cropped at its centre
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Import every Nth frame
    #[arg(long, default_value_t = 1, value_parser = crate::at_least_one)]
    pub stride: usize,
    /// Import at most this many frames (after --stride)
    #[arg(long, value_parser = crate::at_least_one)]
    pub max_frames: Option<usize>,
    /// Read NaN, infinite and negative depth values as "no measurement" (0)
    /// instead of stopping at the first
    #[arg(long)]
    pub invalid_depth_as_missing: bool,
    /// Replace a scene that `mot import` wrote in --out before (a folder of
    /// scene.json, rgb/ and depth/ only)
    #[arg(long)]
    pub overwrite: bool,
    /// The scene folder to write: new, empty, or (with --overwrite) an
    /// earlier import. Its name becomes the scene's name
    #[arg(long, value_parser = motfront::io::parse_folder_arg)]
    pub out: PathBuf,
}

/// `fx,fy,cx,cy`.
#[derive(Clone, Copy, Debug)]
pub struct Intrinsics4(pub [f64; 4]);

/// `k1,k2,p1,p2[,k3[,k4,k5,k6]]`: separated by commas (spaces around them
/// allowed) or by spaces alone, optionally in brackets as ROS prints `D`.
/// An empty field is refused: it would shift the coefficients after it.
fn parse_distortion(s: &str) -> Result<Distortion, String> {
    if s.starts_with("--") {
        return Err(format!(
            "`{s}` is a flag, not coefficients: give --distortion its value \
             k1,k2,p1,p2[,k3[,k4,k5,k6]]"
        ));
    }
    let t = s.trim();
    let t = t
        .strip_prefix('[')
        .and_then(|t| t.strip_suffix(']'))
        .unwrap_or(t)
        .trim();
    let fields: Vec<&str> = if t.contains(',') {
        t.split(',').map(str::trim).collect()
    } else {
        t.split_whitespace().collect()
    };
    let v: Vec<f64> = fields
        .iter()
        .enumerate()
        .map(|(i, f)| match f.parse::<f64>() {
            _ if f.is_empty() => Err(format!(
                "coefficient {} is empty (two commas in a row, or one at an end)",
                i + 1
            )),
            Ok(x) => Ok(x),
            Err(_) => Err(format!("`{f}` is not a number")),
        })
        .collect::<Result<_, _>>()?;
    Distortion::new(&v)
}

fn parse_intrinsics(s: &str) -> Result<Intrinsics4, String> {
    let words: Vec<&str> = s.split_whitespace().collect();
    let numbers =
        s.contains(',') || (words.len() == 4 && words.iter().all(|w| w.parse::<f64>().is_ok()));
    let [fx, fy, cx, cy] = if !numbers {
        // A camera matrix file: ScanNet's intrinsic_color.txt (4×4) or a
        // plain 3×3 K, row-major.
        let text = std::fs::read_to_string(s).map_err(|e| format!("{s}: {e}"))?;
        let v: Vec<f64> = text
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>()
                    .map_err(|_| format!("{s}: `{t}` is not a number"))
            })
            .collect::<Result<_, _>>()?;
        let n = match v.len() {
            9 => 3,
            16 => 4,
            k => {
                return Err(format!(
                    "{s}: {k} numbers; a camera matrix file holds a 3×3 or 4×4 matrix"
                ))
            }
        };
        // K = [fx 0 cx; 0 fy cy; 0 0 1] (and the identity's last row and
        // column in 4×4): a transposed or skewed matrix would be misread.
        let k = |r: usize, c: usize| v[r * n + c];
        let mut zero = vec![k(0, 1), k(1, 0), k(2, 0), k(2, 1), k(2, 2) - 1.0];
        if n == 4 {
            zero.extend([
                k(0, 3),
                k(1, 3),
                k(2, 3),
                k(3, 0),
                k(3, 1),
                k(3, 2),
                k(3, 3) - 1.0,
            ]);
        }
        if zero.iter().any(|z| z.abs() > 1e-6) {
            return Err(format!(
                "{s}: not a pinhole camera matrix [fx 0 cx; 0 fy cy; 0 0 1], row-major \
                 (transposed, skewed or scaled?)"
            ));
        }
        [k(0, 0), k(1, 1), k(0, 2), k(1, 2)]
    } else {
        let v: Vec<f64> = s
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|t| !t.is_empty())
            .map(|t| {
                t.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("`{t}` is not a number"))
            })
            .collect::<Result<_, _>>()?;
        let [fx, fy, cx, cy] = v[..] else {
            return Err(format!(
                "{} numbers; expected fx,fy,cx,cy (or a camera matrix file)",
                v.len()
            ));
        };
        [fx, fy, cx, cy]
    };
    if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
        return Err("fx and fy must be positive".into());
    }
    if !(cx.is_finite() && cy.is_finite()) {
        return Err("cx and cy must be finite".into());
    }
    Ok(Intrinsics4([fx, fy, cx, cy]))
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}` is not WxH"))?;
    let p = |t: &str| match t.trim().parse::<u32>() {
        Ok(v) if (16..=4096).contains(&v) => Ok(v),
        _ => Err(format!("`{t}` is not a size from 16 to 4096")),
    };
    Ok((p(w)?, p(h)?))
}

/// One frame to import.
struct Source {
    rgb: PathBuf,
    depth: PathBuf,
    timestamp: Option<f64>,
    pose: Option<Isometry3<f64>>,
}

/// The frames found, and a line saying how they were found.
struct Found {
    sources: Vec<Source>,
    note: String,
    posed: bool,
}

/// The colour and depth lists of a TUM folder, and their pairs (indices
/// into the lists): from rgb.txt and depth.txt paired by time, or from an
/// associations file, paired as it says (in its colour frames' time order).
#[allow(clippy::type_complexity)]
fn tum_pairs(
    dir: &Path,
    associations: Option<&Path>,
) -> anyhow::Result<(
    Vec<(f64, PathBuf)>,
    Vec<(f64, PathBuf)>,
    Vec<(usize, usize)>,
)> {
    if let Some(p) = associations {
        let text = std::fs::read_to_string(p)
            .with_context(|| format!("--associations: reading {}", p.display()))?;
        let mut pairs = import::parse_tum_associations(p, &text, dir)?;
        // associate.py pairs its two lists in the order it is given them:
        // `associate.py depth.txt rgb.txt` lists depth first.
        if let Some([a, b]) = pairs.first() {
            let (da, db) = (
                import::looks_like_depth(&a.1)?,
                import::looks_like_depth(&b.1)?,
            );
            if da && !db {
                errln!(
                    "note: {} lists depth first ({}); its pairs are read as depth, colour",
                    p.display(),
                    a.1.display()
                );
                for q in &mut pairs {
                    q.swap(0, 1);
                }
                pairs.sort_by(|a, b| a[0].0.total_cmp(&b[0].0));
            }
        }
        let n = pairs.len();
        let (rgb, depth) = pairs.into_iter().map(|[a, b]| (a, b)).unzip();
        return Ok((rgb, depth, (0..n).map(|i| (i, i)).collect()));
    }
    let list = |name: &str| -> anyhow::Result<Vec<(f64, PathBuf)>> {
        let p = dir.join(name);
        let text = std::fs::read_to_string(&p)
            .with_context(|| format!("--tum: reading {}", p.display()))?;
        Ok(import::parse_tum_list(&p, &text)?)
    };
    let (rgb, depth) = (list("rgb.txt")?, list("depth.txt")?);
    let ta: Vec<f64> = rgb.iter().map(|x| x.0).collect();
    let tb: Vec<f64> = depth.iter().map(|x| x.0).collect();
    let pairs = import::associate(&ta, &tb, TUM_MAX_DT);
    Ok((rgb, depth, pairs))
}

/// The frames of a TUM RGB-D folder, and how many colour frames were left
/// out (no depth within 0.02 s, no pose).
fn tum_sources(
    dir: &Path,
    associations: Option<&Path>,
    poses: Option<&Path>,
) -> anyhow::Result<Found> {
    let (rgb, depth, pairs) = tum_pairs(dir, associations)?;
    let ta: Vec<f64> = rgb.iter().map(|x| x.0).collect();
    let tb: Vec<f64> = depth.iter().map(|x| x.0).collect();
    let gt = dir.join("groundtruth.txt");
    let traj_path = poses
        .map(Path::to_path_buf)
        .or_else(|| gt.is_file().then_some(gt));
    let traj = match &traj_path {
        Some(p) => {
            let mut t = import::read_trajectory(p)?;
            if t.iter().any(|x| x.timestamp.is_none()) {
                anyhow::bail!(
                    "{}: --tum needs timestamped poses (TUM lines: timestamp tx ty tz qx qy qz qw)",
                    p.display()
                );
            }
            t.sort_by(|a, b| {
                a.timestamp
                    .unwrap_or(0.0)
                    .total_cmp(&b.timestamp.unwrap_or(0.0))
            });
            Some(t)
        }
        None => None,
    };
    let mut sources = Vec::new();
    for (i, j) in &pairs {
        let t = rgb[*i].0;
        let pose = match &traj {
            Some(traj) => match import::interpolate_pose(traj, t, MAX_POSE_GAP) {
                Some(p) => Some(p),
                None => continue,
            },
            None => None,
        };
        sources.push(Source {
            rgb: rgb[*i].1.clone(),
            depth: depth[*j].1.clone(),
            timestamp: Some(t),
            pose,
        });
    }
    let mut note = match associations {
        Some(p) => format!("{} from {}", crate::count(pairs.len(), "pair"), p.display()),
        None => format!(
            "{} with a depth map of {}",
            crate::count(pairs.len(), "colour frame"),
            rgb.len()
        ),
    };
    if let Some(p) = &traj_path {
        note += &format!(", {} within {}'s poses", sources.len(), p.display());
        if sources.is_empty() && !pairs.is_empty() {
            anyhow::bail!(
                "{}: no paired frame lies within the trajectory's time span (frames {:.3}–{:.3} s, poses {:.3}–{:.3} s)",
                p.display(),
                rgb.first().map_or(0.0, |x| x.0),
                rgb.last().map_or(0.0, |x| x.0),
                traj.as_ref().and_then(|t| t.first()?.timestamp).unwrap_or(0.0),
                traj.as_ref().and_then(|t| t.last()?.timestamp).unwrap_or(0.0),
            );
        }
    }
    if pairs.is_empty() && !rgb.is_empty() && !depth.is_empty() {
        anyhow::bail!(
            "--tum {}: no colour frame has a depth map less than {TUM_MAX_DT} s away \
             (colour {:.3}–{:.3} s, depth {:.3}–{:.3} s)",
            dir.display(),
            ta[0],
            ta[ta.len() - 1],
            tb[0],
            tb[tb.len() - 1]
        );
    }
    Ok(Found {
        sources,
        note,
        posed: traj.is_some(),
    })
}

/// The file stem of a path, for pairing by name.
fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Folders pair by position in name order. When their names share stems
/// (ScanNet: `color/7.jpg`, `depth/7.png`, `pose/7.txt`) every pair must
/// share it: a missing or extra file would shift every later pair.
fn check_pairing(what: &str, a: &[PathBuf], b: &[PathBuf]) -> anyhow::Result<()> {
    let sa: Vec<String> = a.iter().map(|p| stem(p)).collect();
    let sb: Vec<String> = b.iter().map(|p| stem(p)).collect();
    let shared = sa
        .iter()
        .collect::<BTreeSet<_>>()
        .intersection(&sb.iter().collect::<BTreeSet<_>>())
        .count();
    if shared > 0 {
        if let Some(i) = (0..sa.len().min(sb.len())).find(|&i| sa[i] != sb[i]) {
            anyhow::bail!(
                "{what}: {} and {} pair by position but their names differ; the folders \
                 name their files alike ({shared} names in common), so they hold different frames",
                a[i].display(),
                b[i].display()
            );
        }
    }
    Ok(())
}

/// The frames of an RGB folder and a depth folder, paired in name order.
fn folder_sources(rgb: &Path, depth: &Path, poses: Option<&Path>) -> anyhow::Result<Found> {
    let r = import::list_files(rgb, &["png", "jpg", "jpeg"]).context("--rgb")?;
    let d = import::list_files(depth, &["png", "exr"]).context("--depth")?;
    if r.len() != d.len() {
        // Name a file the other folder has no namesake of, when names match.
        let stems: BTreeSet<String> = d.iter().map(|p| stem(p)).collect();
        let rstems: BTreeSet<String> = r.iter().map(|p| stem(p)).collect();
        let lone = r
            .iter()
            .find(|p| !stems.contains(&stem(p)))
            .or_else(|| d.iter().find(|p| !rstems.contains(&stem(p))))
            .filter(|_| !stems.is_disjoint(&rstems))
            .map_or_else(String::new, |p| {
                format!(" ({} has no partner)", p.display())
            });
        anyhow::bail!(
            "--rgb {} holds {} (PNG, JPEG) but --depth {} holds {} (PNG, EXR); \
             they are paired in name order, one to one{lone}",
            rgb.display(),
            crate::count(r.len(), "image"),
            depth.display(),
            crate::count(d.len(), "depth map")
        );
    }
    check_pairing("--rgb/--depth", &r, &d)?;
    let traj: Option<Vec<TrajectoryPose>> = match poses {
        Some(p) => {
            let t = import::read_trajectory(p)?;
            if t.len() != r.len() {
                anyhow::bail!(
                    "{}: {} for {}; with --rgb/--depth there is one pose per image, in order",
                    p.display(),
                    crate::count(t.len(), "pose"),
                    crate::count(r.len(), "image")
                );
            }
            if p.is_dir() {
                check_pairing("--rgb/--poses", &r, &import::list_files(p, &["txt"])?)?;
            }
            Some(t)
        }
        None => None,
    };
    let mut sources = Vec::new();
    for (i, (rgb, depth)) in r.into_iter().zip(d).enumerate() {
        let pose = match &traj {
            Some(t) => match t[i].camera_to_world {
                Some(p) => Some(p),
                None => continue,
            },
            None => None,
        };
        sources.push(Source {
            rgb,
            depth,
            timestamp: traj.as_ref().and_then(|t| t[i].timestamp),
            pose,
        });
    }
    let total = traj.as_ref().map_or(sources.len(), Vec::len);
    let mut note = crate::count(total, "image pair");
    if sources.len() < total {
        note += &format!(", {} with a lost pose left out", total - sources.len());
    }
    Ok(Found {
        sources,
        note,
        posed: traj.is_some(),
    })
}

/// `path` absolute, with `.` and `..` resolved lexically.
fn normalized(path: &Path) -> anyhow::Result<PathBuf> {
    let abs = std::path::absolute(path).with_context(|| format!("{}", path.display()))?;
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    Ok(out)
}

/// Checks that `out` can take the scene: absent, an empty folder, or with
/// `overwrite` an earlier import. Returns whether it holds a scene.
fn check_out(out: &Path, overwrite: bool) -> anyhow::Result<bool> {
    let Ok(meta) = std::fs::symlink_metadata(out) else {
        return Ok(false);
    };
    if meta.file_type().is_symlink() {
        anyhow::bail!(
            "--out {} is a symbolic link; give the folder it points to",
            out.display()
        );
    }
    if !meta.is_dir() {
        anyhow::bail!("--out {} is a file, not a folder", out.display());
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let Some(parent) = out.parent().and_then(|p| std::fs::metadata(p).ok()) {
            if parent.dev() != meta.dev() {
                anyhow::bail!(
                    "--out {} is a mount point, which the finished scene cannot be moved onto; \
                     import into a new folder inside it",
                    out.display()
                );
            }
        }
    }
    let entries: Vec<String> = std::fs::read_dir(out)
        .with_context(|| format!("reading {}", out.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    if entries.is_empty() {
        return Ok(false);
    }
    if !entries.iter().any(|e| e == "scene.json") {
        // Not ours to replace: it may hold the capture itself.
        anyhow::bail!(
            "--out {} holds files but no scene; import into a new or empty folder",
            out.display()
        );
    }
    if !overwrite {
        anyhow::bail!(
            "--out {} already holds a scene (scene.json); give --overwrite to replace it",
            out.display()
        );
    }
    let foreign: Vec<&String> = entries
        .iter()
        .filter(|e| !SCENE_ENTRIES.contains(&e.as_str()))
        .collect();
    if !foreign.is_empty() {
        anyhow::bail!(
            "--out {} holds more than an imported scene ({}); --overwrite replaces only \
             scene.json, rgb/ and depth/, so move those away first",
            out.display(),
            foreign
                .iter()
                .take(5)
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    // Only what `mot import` wrote: its scene.json records the import, and
    // the image folders hold numbered frames alone.
    let json: serde_json::Value = motfront::io::read_json(&out.join("scene.json"))?;
    if json.pointer("/description/import").is_none() {
        anyhow::bail!(
            "--out {}: its scene.json was not written by mot import (no description.import); \
             --overwrite replaces only an earlier import",
            out.display()
        );
    }
    for (sub, ext) in [("rgb", "png"), ("depth", "exr")] {
        let dir = out.join(sub);
        let Ok(list) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in list.filter_map(|e| e.ok()) {
            let n = e.file_name().to_string_lossy().into_owned();
            let frame = n
                .strip_suffix(&format!(".{ext}"))
                .is_some_and(|s| s.len() >= 4 && s.bytes().all(|b| b.is_ascii_digit()));
            if !frame || !e.path().is_file() {
                anyhow::bail!(
                    "--out {}: {} is not a frame mot import writes; --overwrite replaces only \
                     an earlier import, so move it away first",
                    out.display(),
                    e.path().display()
                );
            }
        }
    }
    Ok(true)
}

/// Runs `mot import`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let out_path = normalized(&a.out)?;
    let name = out_path
        .file_name()
        .and_then(|n| n.to_str())
        .with_context(|| {
            format!(
                "--out {}: give a folder with a (UTF-8) name",
                a.out.display()
            )
        })?
        .to_string();
    // The name is the sequence's in the tracks CSV, and a hidden folder is
    // not a scene to the dataset tools.
    if name.starts_with('.') || !motfront::validate::is_csv_safe_name(&name) {
        anyhow::bail!(
            "--out {}: `{name}` cannot name a scene (the tracks CSV's sequence column): \
             no leading dot, comma, quote, line break or surrounding space",
            a.out.display()
        );
    }
    let parent = out_path
        .parent()
        .context("--out: the folder needs a parent")?
        .to_path_buf();
    if let Ok(cwd) = std::env::current_dir().and_then(|d| d.canonicalize()) {
        let out_real = out_path.canonicalize().unwrap_or_else(|_| out_path.clone());
        if cwd.starts_with(&out_real) {
            anyhow::bail!(
                "--out {} is the current folder or one above it; import into a folder of its own",
                a.out.display()
            );
        }
    }
    // Not inside a dataset root (its dataset.json would not list the
    // capture: `mot inspect` reports it, `mot track` of the root skips it)
    // nor inside a scene folder.
    if let Some(real) = motfront::io::resolve_path(&out_path) {
        if let Some((d, kind)) = crate::enclosing_dataset(&real, false) {
            anyhow::bail!(
                "--out {} lies in the {kind} {}, which does not list it; import into a folder \
                 of its own or a folder of captures (nothing was written)",
                a.out.display(),
                d.display()
            );
        }
    }
    let replacing = check_out(&out_path, a.overwrite)?;
    if replacing {
        // --overwrite must not delete the capture it reads.
        let inputs = [&a.tum, &a.associations, &a.rgb, &a.depth, &a.poses];
        for p in inputs.into_iter().flatten() {
            if normalized(p)?.starts_with(&out_path) {
                anyhow::bail!(
                    "{} lies inside --out {}, which --overwrite would replace",
                    p.display(),
                    a.out.display()
                );
            }
        }
    }
    let found = match (&a.tum, &a.rgb, &a.depth) {
        (Some(dir), _, _) => tum_sources(dir, a.associations.as_deref(), a.poses.as_deref())?,
        (None, Some(rgb), Some(depth)) => folder_sources(rgb, depth, a.poses.as_deref())?,
        _ => anyhow::bail!("give --tum DIR, or --rgb DIR and --depth DIR"),
    };
    let sources: Vec<Source> = found
        .sources
        .into_iter()
        .step_by(a.stride)
        .take(a.max_frames.unwrap_or(usize::MAX))
        .collect();
    if sources.is_empty() {
        anyhow::bail!("no frame to import ({})", found.note);
    }
    if !found.posed && (a.up.is_some() || a.pose_axes.is_some()) {
        errln!("note: --up and --pose-axes apply to camera poses, and there are none");
    }
    if a.depth_scale.is_some() && sources.iter().all(|s| is_exr(&s.depth)) {
        errln!("note: --depth-scale applies to 16-bit PNG depth; EXR depth is read as metres");
    }
    std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
    // A killed import (SIGKILL, SIGTERM, a crash) leaves its staging folder.
    let prefix = format!(".{name}.import-");
    let stale: Vec<String> = std::fs::read_dir(&parent)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default();
    if !stale.is_empty() {
        errln!(
            "note: {} holds {} of an interrupted import, which can be deleted: {}",
            parent.display(),
            crate::count(stale.len(), "staging folder"),
            stale.join(", ")
        );
    }
    // The scene is written into a staging folder beside --out and moved
    // into place at the end, so a failed or interrupted import leaves
    // --out as it was.
    let staging = tempfile::Builder::new()
        .prefix(&format!(".{name}.import-"))
        .tempdir_in(&parent)
        .with_context(|| format!("creating a staging folder in {}", parent.display()))?;
    let notes = [
        format!(
            "mot import: stopping after the frame in progress; nothing will be written to {} \
             (Ctrl-C again to quit now)",
            a.out.display()
        ),
        format!(
            "mot import: quitting now; nothing was written to {}, and {} can be deleted",
            a.out.display(),
            staging.path().display()
        ),
    ];
    let stop = crate::stop_on_interrupt([&notes[0], &notes[1]]);
    let written = import_into(
        a,
        &name,
        &sources,
        &found.note,
        found.posed,
        staging.path(),
        &stop,
    )?;
    // Also an interrupt after the last frame had started: the note
    // promised that --out stays as it was.
    let Some(report) = written.filter(|_| !stop.load(std::sync::atomic::Ordering::SeqCst)) else {
        errln!(
            "mot import: interrupted; nothing was written to {}",
            a.out.display()
        );
        return Ok(ExitCode::from(130));
    };
    // Moving an earlier scene aside and this one into place must not be
    // cut in two by a second interrupt.
    let step = motfront::interrupt::Critical::enter(
        "mot import: moving the finished scene into --out; one moment",
    );
    put_in_place(staging, &out_path, replacing)?;
    drop(step);
    motfront::io::print(&report.to_string())?;
    Ok(ExitCode::SUCCESS)
}

fn is_exr(p: &Path) -> bool {
    p.extension().is_some_and(|x| x.eq_ignore_ascii_case("exr"))
}

/// Moves the finished staging folder to `out`; an earlier scene there is
/// moved aside first, put back if the move fails, and removed after.
fn put_in_place(staging: tempfile::TempDir, out: &Path, replacing: bool) -> anyhow::Result<()> {
    let aside = staging.path().with_extension("replaced");
    if replacing {
        std::fs::rename(out, &aside)
            .with_context(|| format!("moving the earlier scene {} aside", out.display()))?;
    } else if out.is_dir() {
        std::fs::remove_dir(out)
            .with_context(|| format!("removing the empty {}", out.display()))?;
    }
    if let Err(e) = std::fs::rename(staging.path(), out) {
        if replacing {
            std::fs::rename(&aside, out).with_context(|| {
                format!(
                    "moving the new scene to {} failed ({e}), and so did putting the earlier \
                     one back: it is in {}",
                    out.display(),
                    aside.display()
                )
            })?;
        }
        return Err(e).with_context(|| format!("moving the scene to {}", out.display()));
    }
    // The staging folder is now `out`: it must not be removed with the guard.
    let _ = staging.keep();
    if replacing {
        std::fs::remove_dir_all(&aside)
            .with_context(|| format!("removing the replaced scene {}", aside.display()))?;
    }
    Ok(())
}

/// Imports every frame into `dir` and writes its scene.json; returns the
/// summary to print, or `None` when Ctrl-C stopped it.
fn import_into(
    a: &Args,
    name: &str,
    sources: &[Source],
    found: &str,
    posed: bool,
    dir: &Path,
    stop: &AtomicBool,
) -> anyhow::Result<Option<String>> {
    let out = SceneDir::new(dir);
    let settings = ImportSettings {
        intrinsics: a.intrinsics.0,
        depth_scale: a
            .depth_scale
            .unwrap_or(if a.tum.is_some() { 5000.0 } else { 1000.0 }),
        width: a.size.0,
        height: a.size.1,
        invalid_depth_as_missing: a.invalid_depth_as_missing,
        distortion: a.distortion,
        depth_pinhole: a.depth_pinhole,
        first_sizes: None,
    };
    let t0 = std::time::Instant::now();
    // Frame 0 first: its sizes and camera are checked before the rest.
    let first = import::import_frame(&sources[0].rgb, &sources[0].depth, &settings, &out, 0)?;
    check_camera(&first, &a.intrinsics.0, &sources[0].rgb)?;
    let settings = ImportSettings {
        first_sizes: Some((first.rgb_size, first.depth_size)),
        ..settings
    };
    if let Some(d) = &a.distortion {
        d.check_one_to_one(a.intrinsics.0, first.rgb_size.0, first.rgb_size.1)
            .map_err(|m| anyhow::anyhow!("--distortion: {m}"))?;
    }
    let bar = ProgressBar::new(sources.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} frames  ETA {eta}")
            .context("progress template")?,
    );
    bar.inc(1);
    // Each frame writes its own two files, so the order of the work does
    // not change the output. After a failure the frames not yet started
    // are skipped, and the error reported is the lowest frame's.
    let failed = AtomicBool::new(false);
    let rest: Vec<anyhow::Result<Option<ImportedFrame>>> = sources
        .par_iter()
        .enumerate()
        .skip(1)
        .map(|(i, s)| {
            if failed.load(Ordering::Relaxed) || stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            // import_frame checks the sizes against the first frame's.
            let r = import::import_frame(&s.rgb, &s.depth, &settings, &out, i)
                .map(Some)
                .map_err(anyhow::Error::from);
            if r.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    let mut frames = vec![first];
    for r in rest {
        match r? {
            Some(f) => frames.push(f),
            None if stop.load(Ordering::Relaxed) => return Ok(None),
            None => {}
        }
    }
    if frames.len() != sources.len() {
        anyhow::bail!("import stopped after a failed frame");
    }
    let first = &frames[0];
    let (axes, up) = (
        a.pose_axes.unwrap_or(CameraAxes::OpenCv),
        a.up.unwrap_or(UpAxis::PosZ),
    );
    let cameras: Vec<Isometry3<f64>> = sources
        .iter()
        .map(|s| match &s.pose {
            Some(p) => import::to_scene_camera(p, axes, up),
            None => import::static_camera(),
        })
        .collect();
    let invalid: usize = frames.iter().map(|f| f.invalid_depths).sum();
    let missing = frames.iter().map(|f| f.missing_depth).sum::<f64>() / frames.len() as f64;
    let abs = |p: &Path| {
        std::path::absolute(p)
            .unwrap_or_else(|_| p.to_path_buf())
            .display()
            .to_string()
    };
    let world_q = {
        let q = up.to_z_up();
        [q.w, q.i, q.j, q.k]
    };
    let description = serde_json::json!({
        "import": {
            "source": if a.tum.is_some() { "tum" } else { "folders" },
            "intrinsics": a.intrinsics.0,
            "distortion": a.distortion.map(|d| d.coeffs),
            "depth_pinhole": a.depth_pinhole,
            "rgb_size": [first.rgb_size.0, first.rgb_size.1],
            "depth_size": [first.depth_size.0, first.depth_size.1],
            "rgb_crop": [first.crop.x0, first.crop.y0, first.crop.width, first.crop.height],
            "depth_scale": settings.depth_scale,
            "poses": a.poses.as_deref().map(abs).or_else(|| {
                (a.tum.is_some() && posed)
                    .then(|| a.tum.as_deref().map(|d| abs(&d.join("groundtruth.txt"))))
                    .flatten()
            }),
            "pose_axes": axes.name(),
            "up": up.name(),
            "world_rotation_wxyz": world_q,
            "stride": a.stride,
            "max_frames": a.max_frames,
            "invalid_depths_as_missing": invalid,
        },
        "frames": sources.iter().map(|s| serde_json::json!({
            "rgb": abs(&s.rgb),
            "depth": abs(&s.depth),
            "timestamp": s.timestamp,
        })).collect::<Vec<_>>(),
    });
    let seq = import::imported_sequence(name, first.intrinsics, &cameras, description);
    motfront::validate::check_sequence(&out.scene_json(), &seq)?;
    // Last: scene.json marks the scene complete.
    out.write_sequence(&seq)?;
    Ok(Some(summary(
        a, &frames, found, posed, &cameras, &out, t0, missing, invalid,
    )))
}

/// The principal point must lie in the RGB image: intrinsics of another
/// camera (the depth sensor's, say) would put every point in the wrong place.
fn check_camera(f: &ImportedFrame, k: &[f64; 4], rgb: &Path) -> anyhow::Result<()> {
    let (w, h) = (f64::from(f.rgb_size.0), f64::from(f.rgb_size.1));
    let inside = motfront::validate::principal_point_inside;
    if !inside(k[2], f.rgb_size.0) || !inside(k[3], f.rgb_size.1) {
        anyhow::bail!(
            "--intrinsics: the principal point ({}, {}) lies outside the {}x{} colour image {}; \
             give the colour camera's intrinsics, in its own pixels",
            k[2],
            k[3],
            f.rgb_size.0,
            f.rgb_size.1,
            rgb.display()
        );
    }
    if (k[2] - (w - 1.0) / 2.0).abs() > 0.2 * w || (k[3] - (h - 1.0) / 2.0).abs() > 0.2 * h {
        errln!(
            "warning: the principal point ({}, {}) is far from the centre of the {}x{} colour \
             image; are these the colour camera's intrinsics, in its own pixels?",
            k[2],
            k[3],
            f.rgb_size.0,
            f.rgb_size.1
        );
    }
    Ok(())
}

/// The lines printed after an import, with warnings for figures that
/// suggest a wrong flag: cameras that look down or sideways on average
/// (a wrong --up or --pose-axes), and depths no room has (a wrong
/// --depth-scale).
#[allow(clippy::too_many_arguments)]
fn summary(
    a: &Args,
    frames: &[ImportedFrame],
    found: &str,
    posed: bool,
    cameras: &[Isometry3<f64>],
    out: &SceneDir,
    t0: std::time::Instant,
    missing: f64,
    invalid: usize,
) -> String {
    use std::fmt::Write as _;
    let first = &frames[0];
    let k = &first.intrinsics;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "imported {} ({found}) from {}x{} to {}x{} in {:.1} s -> {}",
        crate::count(frames.len(), "frame"),
        first.rgb_size.0,
        first.rgb_size.1,
        k.width,
        k.height,
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    let depth = median_depth(out, frames.len());
    let up: f64 = cameras
        .iter()
        .map(|c| (c.rotation * Vector3::y()).z)
        .sum::<f64>()
        / cameras.len() as f64;
    let _ = writeln!(
        s,
        "camera: fx {:.3} fy {:.3} cx {:.3} cy {:.3}; median depth {}; depth missing on {:.1}% of pixels{}",
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        depth.map_or_else(|| "none".to_string(), |d| format!("{d:.2} m")),
        100.0 * missing,
        if invalid > 0 {
            format!(", {invalid} invalid depth values read as missing")
        } else {
            String::new()
        }
    );
    if posed {
        let _ = writeln!(
            s,
            "poses: mean camera up · world Z = {up:.2} (1 for a level camera)"
        );
        if up < 0.5 {
            let _ = writeln!(
                s,
                "warning: the cameras' up vectors point away from the world's +Z on average; \
                 check --up and --pose-axes (or track with --pose-rotation free)"
            );
        }
    } else {
        let _ = writeln!(
            s,
            "note: no camera poses, so the camera is taken as static at the origin, looking \
             along +Y; if it moved, the tracks will carry its motion, and if it was not level, \
             track with --pose-rotation free"
        );
    }
    if let Some(line) = depth.and_then(|d| depth_note(d, a.tum.is_some(), a.depth_scale.is_some()))
    {
        let _ = writeln!(s, "{line}");
    }
    if missing > 0.5 {
        let _ = writeln!(
            s,
            "warning: {:.0}% of the pixels have no depth; the pose fit needs depth on the \
             objects (are these the depth maps, registered to the colour images?)",
            100.0 * missing
        );
    }
    let [fx, fy, _, _] = a.intrinsics.0;
    let hfov = 2.0
        * (f64::from(first.rgb_size.0) / (2.0 * fx))
            .atan()
            .to_degrees();
    if !(30.0..=120.0).contains(&hfov) || (fx / fy - 1.0).abs() > 0.1 {
        let _ = writeln!(
            s,
            "warning: --intrinsics give a {hfov:.0}° horizontal field of view and fx/fy = {:.2} \
             for {}x{} images; check that they are the colour camera's, in its own pixels",
            fx / fy,
            first.rgb_size.0,
            first.rgb_size.1
        );
    }
    if first.upsampled {
        let _ = writeln!(
            s,
            "note: the {}x{} crop is smaller than the output, so it was enlarged",
            first.crop.width, first.crop.height
        );
    }
    if (k.width, k.height) != (320, 240) {
        let _ = writeln!(
            s,
            "note: the shipped detector was trained on 320x240 images; at another size it \
             sees objects at another scale"
        );
    }
    let _ = writeln!(
        s,
        "track it: mot track {} --detections model --out tracks.csv",
        a.out.display()
    );
    s
}

/// The median of the frames' median valid depths, over at most 16 frames
/// spread over the sequence; `None` without any depth.
fn median_depth(out: &SceneDir, frames: usize) -> Option<f64> {
    let step = frames.div_ceil(16).max(1);
    let mut medians: Vec<f64> = (0..frames)
        .step_by(step)
        .filter_map(|i| {
            let (_, _, d) = motfront::io::read_depth_exr(&out.depth(i)).ok()?;
            let mut v: Vec<f32> = d.into_iter().filter(|&x| x > 0.0).collect();
            if v.is_empty() {
                return None;
            }
            let m = v.len() / 2;
            Some(f64::from(*v.select_nth_unstable_by(m, f32::total_cmp).1))
        })
        .collect();
    if medians.is_empty() {
        return None;
    }
    let m = medians.len() / 2;
    Some(*medians.select_nth_unstable_by(m, f64::total_cmp).1)
}

/// A warning for a median depth `d` (metres) that no room has, or a note
/// for one that millimetre depth read at TUM's 5000 units per metre gives
/// (5 times too near, inside the window for most rooms), when the scale
/// was TUM's default (`tum`, no `--depth-scale`).
fn depth_note(d: f64, tum: bool, scale_given: bool) -> Option<String> {
    if !(0.3..=8.0).contains(&d) {
        Some(format!(
            "warning: a median depth of {d:.2} m is unusual for a room; check --depth-scale \
             (units per metre of the 16-bit depth maps)"
        ))
    } else if d < 1.2 && tum && !scale_given {
        Some(format!(
            "note: a median depth of {d:.2} m at TUM's 5000 units per metre; if these depth \
             maps are in millimetres (most other RGB-D tools), import with --depth-scale 1000"
        ))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn implausible_depths_suggest_the_scale() {
        let note = |d, tum, given| super::depth_note(d, tum, given).unwrap_or_default();
        assert!(note(12.0, false, false).contains("unusual for a room"));
        assert!(note(0.1, true, true).contains("unusual for a room"));
        // A room 2.5 m deep in millimetres, read at 5000 per metre.
        assert!(note(0.5, true, false).contains("--depth-scale 1000"));
        assert!(note(0.5, true, true).is_empty() && note(0.5, false, false).is_empty());
        assert!(note(2.5, true, false).is_empty());
    }

    #[test]
    fn distortion_fields_are_strict() {
        let want = [-0.1, 0.02, 0.001, -0.002, 0.3, 0.0, 0.0, 0.0];
        for s in [
            "-0.1,0.02,0.001,-0.002,0.3",
            " -0.1, 0.02 ,0.001,-0.002, 0.3 ",
            "-0.1 0.02 0.001 -0.002 0.3",
            "[-0.1, 0.02, 0.001, -0.002, 0.3]",
        ] {
            assert_eq!(super::parse_distortion(s).unwrap().coeffs, want, "{s}");
        }
        // An empty field would shift p1, p2 and k3 into the wrong places.
        for s in ["0.1,,0,0,0", "0.1,0,0,0,", ",0.1,0,0,0"] {
            let e = super::parse_distortion(s).unwrap_err();
            assert!(e.contains("is empty"), "{s}: {e}");
        }
        let e = super::parse_distortion("--out").unwrap_err();
        assert!(e.contains("is a flag"), "{e}");
        assert!(super::parse_distortion("0.1,x,0,0")
            .unwrap_err()
            .contains("`x` is not a number"));
    }

    #[test]
    fn intrinsics_come_from_four_numbers_or_a_matrix_file() {
        for s in ["525, 525,319.5,239.5", "525 525 319.5 239.5"] {
            let k = super::parse_intrinsics(s).unwrap();
            assert_eq!(k.0, [525.0, 525.0, 319.5, 239.5]);
        }
        let dir = tempfile::tempdir().unwrap();
        let f4 = dir.path().join("intrinsic_color.txt");
        std::fs::write(
            &f4,
            "1170.19 0 647.75 0\n0 1170.19 483.75 0\n0 0 1 0\n0 0 0 1\n",
        )
        .unwrap();
        let k = super::parse_intrinsics(f4.to_str().unwrap()).unwrap();
        assert_eq!(k.0, [1170.19, 1170.19, 647.75, 483.75]);
        let f3 = dir.path().join("K.txt");
        std::fs::write(&f3, "500 0 320\n0 510 240\n0 0 1\n").unwrap();
        let f3s = f3.to_str().unwrap();
        assert_eq!(
            super::parse_intrinsics(f3s).unwrap().0,
            [500.0, 510.0, 320.0, 240.0]
        );
        // Transposed (column-major) and skewed matrices are refused.
        std::fs::write(&f3, "500 0 0\n0 510 0\n320 240 1\n").unwrap();
        assert!(super::parse_intrinsics(f3s)
            .unwrap_err()
            .contains("transposed"));
        std::fs::write(&f3, "500 2 320\n0 510 240\n0 0 1\n").unwrap();
        assert!(super::parse_intrinsics(f3s)
            .unwrap_err()
            .contains("pinhole"));
        let e = super::parse_intrinsics("/nonexistent/K.txt").unwrap_err();
        assert!(
            e.contains("/nonexistent/K.txt") && e.contains("No such file"),
            "{e}"
        );
        std::fs::write(&f3, "500 0 320\n").unwrap();
        let e = super::parse_intrinsics(f3.to_str().unwrap()).unwrap_err();
        assert!(e.contains("K.txt") && e.contains("3 numbers"), "{e}");
        assert!(super::parse_intrinsics("1,2,3")
            .unwrap_err()
            .contains("3 numbers"));
        assert!(super::parse_intrinsics("-1,2,3,4")
            .unwrap_err()
            .contains("positive"));
    }
}
