//! `mot import`: a captured RGB-D sequence (TUM RGB-D, ScanNet-style
//! folders, any sensor's PNG/JPEG + 16-bit depth) as a scene folder that
//! `mot track --detections model` tracks. The conversion is
//! `motfront::import`'s.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use motfront::import::{self, CameraAxes, ImportSettings, TrajectoryPose, UpAxis};
use motfront::io::SceneDir;
use nalgebra::Isometry3;
use rayon::prelude::*;

/// TUM's `associate.py` pairs colour and depth frames at most this far
/// apart, in seconds.
const TUM_MAX_DT: f64 = 0.02;
/// The largest gap between two trajectory poses a frame's pose is
/// interpolated across, in seconds (TUM's motion capture runs at 100 Hz).
const MAX_POSE_GAP: f64 = 0.1;

/// Arguments of `mot import`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A TUM RGB-D sequence folder: `rgb.txt` and `depth.txt` (paired by
    /// timestamp as TUM's associate.py pairs them, at most 0.02 s apart),
    /// and `groundtruth.txt`, when present, for the camera poses
    /// (interpolated to each colour frame's time; frames outside it are
    /// left out)
    #[arg(long, conflicts_with_all = ["rgb", "depth"], required_unless_present = "rgb")]
    pub tum: Option<PathBuf>,
    /// A folder of RGB images (PNG or JPEG), in name order
    #[arg(long, requires = "depth")]
    pub rgb: Option<PathBuf>,
    /// A folder of depth maps registered to the RGB images, one per image,
    /// in name order: 16-bit PNG (see --depth-scale; 0 = no measurement) or
    /// EXR in metres. Their size may differ from the RGB images', their
    /// aspect ratio not
    #[arg(long, requires = "rgb")]
    pub depth: Option<PathBuf>,
    /// Pinhole intrinsics of the RGB images in their own pixels,
    /// `fx,fy,cx,cy`, with pixel centres at integer coordinates (OpenCV's
    /// camera matrix)
    #[arg(long, value_parser = parse_intrinsics)]
    pub intrinsics: Intrinsics4,
    /// Camera-to-world poses: a trajectory file, one pose per line (TUM
    /// `timestamp tx ty tz qx qy qz qw`, or a row-major 3×4 or 4×4 matrix),
    /// or a folder of per-frame matrix files (ScanNet's `pose/`). With
    /// --rgb/--depth, one pose per image, in order; with --tum it replaces
    /// groundtruth.txt and needs timestamps. Without poses the camera is
    /// taken as static
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// The camera axes the poses are written in: opencv (x right, y down,
    /// looking down +z: TUM, ScanNet, ROS optical frames) or opengl (y up,
    /// looking down −z: ARKit)
    #[arg(long, default_value = "opencv")]
    pub pose_axes: CameraAxesArg,
    /// The axis of the poses' world that points up: +x, -x, +y, -y, +z or
    /// -z. The scene's world is Z-up, which `mot track`'s default upright
    /// pose fit needs; with an unknown up axis track with
    /// `--pose-rotation free`
    #[arg(long, default_value = "+z", allow_hyphen_values = true)]
    pub up: UpAxisArg,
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
    /// Replace a scene already in --out
    #[arg(long)]
    pub overwrite: bool,
    /// The scene folder to write; its name becomes the scene's name
    #[arg(long)]
    pub out: PathBuf,
}

/// `fx,fy,cx,cy`.
#[derive(Clone, Copy, Debug)]
pub struct Intrinsics4(pub [f64; 4]);

/// [`CameraAxes`] for clap.
#[derive(Clone, Copy, Debug)]
pub struct CameraAxesArg(pub CameraAxes);

impl std::str::FromStr for CameraAxesArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        s.parse().map(Self)
    }
}

/// [`UpAxis`] for clap.
#[derive(Clone, Copy, Debug)]
pub struct UpAxisArg(pub UpAxis);

impl std::str::FromStr for UpAxisArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        s.parse().map(Self)
    }
}

fn parse_intrinsics(s: &str) -> Result<Intrinsics4, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{t}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    let [fx, fy, cx, cy] = v[..] else {
        return Err(format!("{} numbers; expected fx,fy,cx,cy", v.len()));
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
        Ok(v) if (16..=8192).contains(&v) => Ok(v),
        _ => Err(format!("`{t}` is not a size from 16 to 8192")),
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

/// The frames of a TUM RGB-D folder, and how many colour frames were left
/// out (no depth within 0.02 s, no pose).
fn tum_sources(dir: &Path, poses: Option<&Path>) -> anyhow::Result<(Vec<Source>, String)> {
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
    let mut out = Vec::new();
    let mut no_pose = 0;
    for (i, j) in &pairs {
        let t = rgb[*i].0;
        let pose = match &traj {
            Some(traj) => match import::interpolate_pose(traj, t, MAX_POSE_GAP) {
                Some(p) => Some(p),
                None => {
                    no_pose += 1;
                    continue;
                }
            },
            None => None,
        };
        out.push(Source {
            rgb: rgb[*i].1.clone(),
            depth: depth[*j].1.clone(),
            timestamp: Some(t),
            pose,
        });
    }
    let mut note = format!(
        "{} colour frames, {} paired with a depth map",
        rgb.len(),
        pairs.len()
    );
    if let Some(p) = &traj_path {
        note += &format!(", {} of them within {}'s poses", out.len(), p.display());
        if out.is_empty() && !pairs.is_empty() {
            anyhow::bail!(
                "{}: no paired frame lies within the trajectory's time span ({no_pose} left out)",
                p.display()
            );
        }
    }
    Ok((out, note))
}

/// The frames of an RGB folder and a depth folder, paired in name order.
fn folder_sources(
    rgb: &Path,
    depth: &Path,
    poses: Option<&Path>,
) -> anyhow::Result<(Vec<Source>, String)> {
    let r = import::list_files(rgb, &["png", "jpg", "jpeg"]).context("--rgb")?;
    let d = import::list_files(depth, &["png", "exr"]).context("--depth")?;
    if r.len() != d.len() {
        anyhow::bail!(
            "--rgb {} holds {} images (PNG, JPEG) but --depth {} holds {} depth maps (PNG, EXR); \
             they are paired in name order, one to one",
            rgb.display(),
            r.len(),
            depth.display(),
            d.len()
        );
    }
    let traj: Option<Vec<TrajectoryPose>> = poses.map(import::read_trajectory).transpose()?;
    if let (Some(t), Some(p)) = (&traj, poses) {
        if t.len() != r.len() {
            anyhow::bail!(
                "{}: {} poses for {} images; with --rgb/--depth there is one pose per image, in order",
                p.display(),
                t.len(),
                r.len()
            );
        }
    }
    let out = r
        .into_iter()
        .zip(d)
        .enumerate()
        .map(|(i, (rgb, depth))| Source {
            rgb,
            depth,
            timestamp: traj.as_ref().and_then(|t| t[i].timestamp),
            pose: traj.as_ref().map(|t| t[i].camera_to_world),
        })
        .collect::<Vec<_>>();
    let note = format!("{} image pairs", out.len());
    Ok((out, note))
}

/// Runs `mot import`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let target = SceneDir::new(&a.out);
    if target.scene_json().exists() {
        if !a.overwrite {
            anyhow::bail!(
                "{} already holds a scene (scene.json); give --overwrite to replace it",
                a.out.display()
            );
        }
    } else if std::fs::read_dir(&a.out).is_ok_and(|mut d| d.next().is_some()) {
        // Not ours to replace: it may hold the capture itself.
        anyhow::bail!(
            "{} holds files but no scene; import into a new or empty folder",
            a.out.display()
        );
    }
    let name = a
        .out
        .file_name()
        .and_then(|n| n.to_str())
        .filter(|n| !n.is_empty() && *n != "..")
        .with_context(|| format!("--out {}: the folder needs a UTF-8 name", a.out.display()))?
        .to_string();
    let (sources, found) = match (&a.tum, &a.rgb, &a.depth) {
        (Some(dir), _, _) => tum_sources(dir, a.poses.as_deref())?,
        (None, Some(rgb), Some(depth)) => folder_sources(rgb, depth, a.poses.as_deref())?,
        _ => anyhow::bail!("give --tum DIR, or --rgb DIR and --depth DIR"),
    };
    let sources: Vec<Source> = sources
        .into_iter()
        .step_by(a.stride)
        .take(a.max_frames.unwrap_or(usize::MAX))
        .collect();
    if sources.is_empty() {
        anyhow::bail!("no frame to import ({found})");
    }
    // The scene is written into a staging folder beside --out and moved
    // into place at the end, so a failed import leaves --out as it was.
    let parent = a
        .out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let staging = parent.join(format!(".{name}.import-tmp{}", std::process::id()));
    let out = SceneDir::new(&staging);
    let res = import_into(a, &name, &sources, &found, &out);
    if res.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
        return res;
    }
    let old = parent.join(format!(".{name}.replaced{}", std::process::id()));
    if target.scene_json().exists() {
        std::fs::rename(&a.out, &old)
            .with_context(|| format!("moving {} aside", a.out.display()))?;
    } else if a.out.is_dir() {
        std::fs::remove_dir(&a.out)
            .with_context(|| format!("removing the empty {}", a.out.display()))?;
    }
    std::fs::rename(&staging, &a.out)
        .with_context(|| format!("moving the scene to {}", a.out.display()))?;
    if old.exists() {
        std::fs::remove_dir_all(&old)
            .with_context(|| format!("removing the replaced scene {}", old.display()))?;
    }
    res
}

fn import_into(
    a: &Args,
    name: &str,
    sources: &[Source],
    found: &str,
    out: &SceneDir,
) -> anyhow::Result<ExitCode> {
    let settings = ImportSettings {
        intrinsics: a.intrinsics.0,
        depth_scale: a
            .depth_scale
            .unwrap_or(if a.tum.is_some() { 5000.0 } else { 1000.0 }),
        width: a.size.0,
        height: a.size.1,
        invalid_depth_as_missing: a.invalid_depth_as_missing,
    };
    let t0 = std::time::Instant::now();
    // Each frame writes its own two files, so the order of the work does
    // not change the output; errors are reported for the first bad frame.
    let results: Vec<motfront::Result<import::ImportedFrame>> = sources
        .par_iter()
        .enumerate()
        .map(|(i, s)| import::import_frame(&s.rgb, &s.depth, &settings, out, i))
        .collect();
    let mut frames = Vec::with_capacity(results.len());
    for r in results {
        frames.push(r?);
    }
    let first = &frames[0];
    for (f, s) in frames.iter().zip(sources).skip(1) {
        if (f.rgb_size, f.depth_size) != (first.rgb_size, first.depth_size) {
            anyhow::bail!(
                "{}: {}x{} (depth {}x{}), but the first frame is {}x{} (depth {}x{}); a sequence has one camera",
                s.rgb.display(),
                f.rgb_size.0,
                f.rgb_size.1,
                f.depth_size.0,
                f.depth_size.1,
                first.rgb_size.0,
                first.rgb_size.1,
                first.depth_size.0,
                first.depth_size.1
            );
        }
    }
    let posed = sources.iter().all(|s| s.pose.is_some());
    let cameras: Vec<Isometry3<f64>> = sources
        .iter()
        .map(|s| match &s.pose {
            Some(p) => import::to_scene_camera(p, a.pose_axes.0, a.up.0),
            None => import::static_camera(),
        })
        .collect();
    let invalid: usize = frames.iter().map(|f| f.invalid_depths).sum();
    let missing = frames.iter().map(|f| f.missing_depth).sum::<f64>() / frames.len() as f64;
    let description = serde_json::json!({
        "import": {
            "source": if a.tum.is_some() { "tum" } else { "folders" },
            "intrinsics": a.intrinsics.0,
            "rgb_size": [first.rgb_size.0, first.rgb_size.1],
            "depth_size": [first.depth_size.0, first.depth_size.1],
            "rgb_crop": [first.crop.x0, first.crop.y0, first.crop.width, first.crop.height],
            "depth_scale": settings.depth_scale,
            "poses": a.poses.as_ref().map(|p| p.display().to_string())
                .or_else(|| (a.tum.is_some() && posed).then(|| "groundtruth.txt".to_string())),
            "pose_axes": format!("{:?}", a.pose_axes.0),
            "up": format!("{:?}", a.up.0),
            "stride": a.stride,
            "invalid_depths_as_missing": invalid,
        },
        "frames": sources.iter().map(|s| serde_json::json!({
            "rgb": s.rgb.display().to_string(),
            "depth": s.depth.display().to_string(),
            "timestamp": s.timestamp,
        })).collect::<Vec<_>>(),
    });
    let seq = import::imported_sequence(name, first.intrinsics, &cameras, description);
    motfront::validate::check_sequence(&out.scene_json(), &seq)?;
    // Last: scene.json marks the scene complete.
    out.write_sequence(&seq)?;
    let k = &first.intrinsics;
    println!(
        "imported {} ({found}) from {}x{} to {}x{} in {:.1} s -> {}",
        crate::count(frames.len(), "frame"),
        first.rgb_size.0,
        first.rgb_size.1,
        k.width,
        k.height,
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    println!(
        "camera: fx {:.3} fy {:.3} cx {:.3} cy {:.3}; depth missing on {:.1}% of pixels{}",
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        100.0 * missing,
        if invalid > 0 {
            format!(", {invalid} invalid depth values read as missing")
        } else {
            String::new()
        }
    );
    if !posed {
        eprintln!(
            "note: no camera poses, so the camera is taken as static at the origin, looking along +Y; \
             if it moved, the tracks will carry its motion, and if it was not level, track with \
             --pose-rotation free"
        );
    }
    println!(
        "track it: mot track {} --detections model --out tracks.csv",
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
