//! Importing a captured RGB-D sequence (a user's own) into the scene format.
//!
//! A capture is a list of RGB images, depth maps registered to them, pinhole
//! intrinsics and, optionally, camera poses. [`import_frame`] resamples one
//! frame to the detector's input size (320×240 by default) and writes it as
//! `rgb/NNNN.png` and `depth/NNNN.exr`; [`imported_sequence`] builds the
//! `scene.json` of a scene that annotates no object, which `mot track
//! --detections model` tracks like a generated one. `mot import` drives it.
//!
//! Resampling keeps the pinhole model exact: the image is first cropped at
//! its centre to the output's aspect ratio, then each output pixel takes the
//! input pixels whose centres fall inside its footprint. Colours are
//! averaged over the footprint; depth takes the lower median of the valid
//! samples, always one measured value, so that object and background depths
//! never mix at an edge. [`resampled_intrinsics`] gives the matching
//! intrinsics. Lens distortion ([`Distortion`], OpenCV's model), when the
//! capture has one, is removed first, at the input's size and intrinsics.
//!
//! ```
//! use motfront::import::{centre_crop, resampled_intrinsics};
//! // A 640×480 Kinect-style camera becomes the 320×240 detector camera.
//! let crop = centre_crop(640, 480, 320, 240);
//! let k = resampled_intrinsics([525.0, 525.0, 319.5, 239.5], crop, 320, 240);
//! assert_eq!((k.fx, k.cx, k.cy), (262.5, 159.5, 119.5));
//! ```

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::io::{encode_depth_exr, encode_rgb8, write_atomic, SceneDir, DEPTH_CHANNEL};
use crate::scene::{mat4_to_rows, Frame, Sequence, FORMAT_VERSION};
use crate::{Error, Intrinsics, Result};

/// The axes of the camera frame that input poses are written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraAxes {
    /// x right, y down, the camera looks down +z (OpenCV, ROS optical
    /// frames, TUM RGB-D, ScanNet, COLMAP).
    OpenCv,
    /// x right, y up, the camera looks down −z (OpenGL, ARKit, this format).
    OpenGl,
}

impl CameraAxes {
    /// The name [`FromStr`] reads (`opencv`, `opengl`).
    pub fn name(self) -> &'static str {
        match self {
            Self::OpenCv => "opencv",
            Self::OpenGl => "opengl",
        }
    }
}

impl FromStr for CameraAxes {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "opencv" => Ok(Self::OpenCv),
            "opengl" => Ok(Self::OpenGl),
            _ => Err(format!("unknown camera axes `{s}` (opencv or opengl)")),
        }
    }
}

/// The axis of the input poses' world frame that points up (against
/// gravity). The scene format's world is Z-up, so imported poses are
/// rotated to put this axis on +Z.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpAxis {
    /// +x.
    PosX,
    /// −x.
    NegX,
    /// +y.
    PosY,
    /// −y (OpenCV-style worlds anchored at a level first camera).
    NegY,
    /// +z (the scene format's own convention, ScanNet).
    PosZ,
    /// −z.
    NegZ,
}

impl FromStr for UpAxis {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "+x" | "x" => Ok(Self::PosX),
            "-x" => Ok(Self::NegX),
            "+y" | "y" => Ok(Self::PosY),
            "-y" => Ok(Self::NegY),
            "+z" | "z" => Ok(Self::PosZ),
            "-z" => Ok(Self::NegZ),
            _ => Err(format!(
                "unknown up axis `{s}` (one of +x, -x, +y, -y, +z, -z)"
            )),
        }
    }
}

impl UpAxis {
    /// The name [`FromStr`] reads (`+x`, `-z`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::PosX => "+x",
            Self::NegX => "-x",
            Self::PosY => "+y",
            Self::NegY => "-y",
            Self::PosZ => "+z",
            Self::NegZ => "-z",
        }
    }

    /// The rotation of the world that takes this axis to +Z.
    pub fn to_z_up(self) -> UnitQuaternion<f64> {
        let h = std::f64::consts::FRAC_PI_2;
        match self {
            Self::PosZ => UnitQuaternion::identity(),
            Self::NegZ => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            Self::PosY => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), h),
            Self::NegY => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -h),
            Self::PosX => UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -h),
            Self::NegX => UnitQuaternion::from_axis_angle(&Vector3::y_axis(), h),
        }
    }
}

/// One camera pose of a trajectory file, as written there.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryPose {
    /// The timestamp in seconds (TUM lines only).
    pub timestamp: Option<f64>,
    /// Camera-to-world, in the file's camera axes and world frame; `None`
    /// for a lost pose, one whose every number is non-finite (ScanNet
    /// writes `-inf` for the frames its tracking lost).
    pub camera_to_world: Option<Isometry3<f64>>,
}

/// A rotation matrix from a file, projected onto the nearest rotation.
/// Files round their entries (ScanNet keeps 6 decimals), so a deviation
/// `|RᵀR − I|` up to 1e-3 is accepted; more is an error.
fn rotation_from(m: &Matrix3<f64>) -> std::result::Result<UnitQuaternion<f64>, String> {
    let err = (m.transpose() * m - Matrix3::identity()).abs().max();
    if err > 1e-3 || m.determinant() <= 0.0 {
        return Err(format!(
            "the rotation part is not a rotation (|RᵀR − I| = {err:.2e}, det {:.4})",
            m.determinant()
        ));
    }
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_eps(m, 1e-12, 100, Rotation3::identity()),
    ))
}

/// A pose from the numbers of one line (or file): 8 are a TUM line
/// `timestamp tx ty tz qx qy qz qw`, 12 a row-major 3×4 matrix (KITTI), 16
/// a row-major 4×4 matrix (ScanNet's `pose/N.txt`).
fn pose_from_numbers(v: &[f64]) -> std::result::Result<TrajectoryPose, String> {
    // A lost pose: every number but a TUM line's timestamp is non-finite.
    let none_finite = |w: &[f64]| w.iter().all(|x| !x.is_finite());
    let lost = match v.len() {
        8 => v[0].is_finite() && none_finite(&v[1..]),
        12 | 16 => none_finite(v),
        _ => false,
    };
    if lost {
        return Ok(TrajectoryPose {
            timestamp: (v.len() == 8).then_some(v[0]),
            camera_to_world: None,
        });
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("value {} ({}) is not finite", i + 1, v[i]));
    }
    match v.len() {
        8 => {
            let q = nalgebra::Quaternion::new(v[7], v[4], v[5], v[6]);
            let n = q.norm();
            if (n - 1.0).abs() > 1e-2 {
                return Err(format!("the quaternion's norm is {n:.4}, not 1"));
            }
            Ok(TrajectoryPose {
                timestamp: Some(v[0]),
                camera_to_world: Some(Isometry3::from_parts(
                    Translation3::new(v[1], v[2], v[3]),
                    UnitQuaternion::from_quaternion(q),
                )),
            })
        }
        12 | 16 => {
            if v.len() == 16 {
                let last = [v[12], v[13], v[14], v[15] - 1.0];
                if last.iter().any(|x| x.abs() > 1e-6) {
                    return Err(format!(
                        "the last row is [{} {} {} {}], not [0 0 0 1]",
                        v[12], v[13], v[14], v[15]
                    ));
                }
            }
            let m = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
            let rot = rotation_from(&m)?;
            Ok(TrajectoryPose {
                timestamp: None,
                camera_to_world: Some(Isometry3::from_parts(
                    Translation3::new(v[3], v[7], v[11]),
                    rot,
                )),
            })
        }
        n => Err(format!(
            "{n} numbers; a pose is 8 (TUM: timestamp tx ty tz qx qy qz qw), 12 (3×4 matrix) or 16 (4×4 matrix)"
        )),
    }
}

fn numbers(path: &Path, field: &str, text: &str) -> Result<Vec<f64>> {
    text.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| Error::invalid(path, field, format!("`{t}` is not a number")))
        })
        .collect()
}

/// Parses a trajectory file: one camera-to-world pose per line: 8 numbers
/// are a TUM line `timestamp tx ty tz qx qy qz qw`, 12 a row-major 3×4
/// matrix (KITTI), 16 a row-major 4×4 matrix. Blank lines and `#` comments
/// are skipped; every pose line must have the same form. A pose whose
/// numbers are all non-finite is lost (`camera_to_world` `None`); one with
/// some is an error. Errors name the line.
pub fn parse_trajectory(path: &Path, text: &str) -> Result<Vec<TrajectoryPose>> {
    let mut out = Vec::new();
    let mut width = None;
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let field = format!("line {}", i + 1);
        let v = numbers(path, &field, line)?;
        if *width.get_or_insert(v.len()) != v.len() {
            return Err(Error::invalid(
                path,
                field,
                format!(
                    "{} numbers, but the first pose line has {}",
                    v.len(),
                    width.unwrap_or_default()
                ),
            ));
        }
        out.push(pose_from_numbers(&v).map_err(|m| Error::invalid(path, field, m))?);
    }
    if out.is_empty() {
        return Err(Error::invalid(path, "(document)", "no pose lines"));
    }
    Ok(out)
}

/// Reads camera poses from a trajectory file ([`parse_trajectory`]) or from
/// a folder of per-frame matrix files (`*.txt`, 12 or 16 numbers each, in
/// [`natural_cmp`] order of their names: ScanNet's `pose/` folder; a file
/// of `-inf` is a lost pose).
pub fn read_trajectory(path: &Path) -> Result<Vec<TrajectoryPose>> {
    if path.is_dir() {
        let files = list_files(path, &["txt"])?;
        if files.is_empty() {
            return Err(Error::invalid(path, "(folder)", "holds no .txt pose files"));
        }
        files
            .iter()
            .map(|f| {
                let text = std::fs::read_to_string(f).map_err(|e| Error::io(f, e))?;
                let v = numbers(f, "(document)", &text)?;
                if v.len() != 12 && v.len() != 16 {
                    return Err(Error::invalid(
                        f,
                        "(document)",
                        format!("{} numbers; a pose file holds a 3×4 or 4×4 matrix", v.len()),
                    ));
                }
                pose_from_numbers(&v).map_err(|m| Error::invalid(f, "(document)", m))
            })
            .collect()
    } else {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        parse_trajectory(path, &text)
    }
}

/// Orders file names as people number frames: runs of digits compare by
/// value (`2.png` before `10.png`, as ScanNet's unpadded exports need),
/// everything else character by character; names equal that way fall back
/// to plain order (`01` before `1`).
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    use std::cmp::Ordering;
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        match (x.first(), y.first()) {
            (None, None) => return a.cmp(b),
            (None, _) => return Ordering::Less,
            (_, None) => return Ordering::Greater,
            (Some(p), Some(q)) if p.is_ascii_digit() && q.is_ascii_digit() => {
                let run = |s: &[u8]| s.iter().take_while(|c| c.is_ascii_digit()).count();
                let (na, nb) = (run(x), run(y));
                let strip = |s: &[u8]| -> usize { s.iter().take_while(|&&c| c == b'0').count() };
                let (da, db) = (
                    &x[strip(&x[..na]).min(na)..na],
                    &y[strip(&y[..nb]).min(nb)..nb],
                );
                let ord = da.len().cmp(&db.len()).then_with(|| da.cmp(db));
                if ord != Ordering::Equal {
                    return ord;
                }
                x = &x[na..];
                y = &y[nb..];
            }
            (Some(p), Some(q)) => {
                if p != q {
                    return p.cmp(q);
                }
                x = &x[1..];
                y = &y[1..];
            }
        }
    }
}

/// Sorts paths by [`natural_cmp`] of their last component.
pub fn sort_by_name(paths: &mut [PathBuf]) {
    let name = |p: &PathBuf| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    paths.sort_by(|a, b| natural_cmp(&name(a), &name(b)));
}

/// The files of `dir` whose extension (lower-cased) is one of `exts`, in
/// [`natural_cmp`] order of their names. Hidden files are skipped.
pub fn list_files(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let ext = p
            .extension()
            .and_then(|x| x.to_str())
            .map(str::to_ascii_lowercase);
        if p.is_file() && !name.starts_with('.') && ext.is_some_and(|x| exts.contains(&x.as_str()))
        {
            out.push(p);
        }
    }
    sort_by_name(&mut out);
    Ok(out)
}

/// The content lines of a TUM text file, each with its field name (`line
/// N`): comments (`#` to the end of the line) and blank lines skipped.
fn tum_lines(text: &str) -> impl Iterator<Item = (String, &str)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.split('#').next().unwrap_or("").trim();
        (!line.is_empty()).then(|| (format!("line {}", i + 1), line))
    })
}

/// A TUM timestamp: a finite number of seconds.
fn tum_stamp(path: &Path, field: &str, t: &str) -> Result<f64> {
    t.parse::<f64>()
        .ok()
        .filter(|t| t.is_finite())
        .ok_or_else(|| Error::invalid(path, field, format!("`{t}` is not a timestamp")))
}

/// A TUM RGB-D list file (`rgb.txt`, `depth.txt`): `timestamp path` lines,
/// paths relative to the list's folder. Returned in time order (stable:
/// equal stamps keep their lines' order), whatever the file's order.
pub fn parse_tum_list(path: &Path, text: &str) -> Result<Vec<(f64, PathBuf)>> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (field, line) in tum_lines(text) {
        let mut it = line.split_whitespace();
        let (Some(t), Some(file), None) = (it.next(), it.next(), it.next()) else {
            return Err(Error::invalid(path, field, "expected `timestamp path`"));
        };
        out.push((tum_stamp(path, &field, t)?, dir.join(file)));
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

/// A TUM associations file (the output of `associate.py`, as ORB-SLAM's
/// RGB-D examples read it): `t1 path1 t2 path2` lines, paths relative to
/// `base` (the sequence folder). Further fields (associate.py run again
/// against `groundtruth.txt`) are ignored. Returned as pairs in the time
/// order of `t1` (stable), whatever the file's order.
pub fn parse_tum_associations(
    path: &Path,
    text: &str,
    base: &Path,
) -> Result<Vec<[(f64, PathBuf); 2]>> {
    let mut out = Vec::new();
    for (field, line) in tum_lines(text) {
        let w: Vec<&str> = line.split_whitespace().take(4).collect();
        let &[t1, p1, t2, p2] = w.as_slice() else {
            return Err(Error::invalid(
                path,
                field,
                "expected `timestamp path timestamp path`",
            ));
        };
        out.push([
            (tum_stamp(path, &field, t1)?, base.join(p1)),
            (tum_stamp(path, &field, t2)?, base.join(p2)),
        ]);
    }
    out.sort_by(|a, b| a[0].0.total_cmp(&b[0].0));
    Ok(out)
}

/// Whether the image at `path` is a depth map as captures store them: a
/// 16-bit single-channel PNG, or an EXR. Reads the header only.
pub fn looks_like_depth(path: &Path) -> Result<bool> {
    use image::ImageDecoder as _;
    if path
        .extension()
        .is_some_and(|x| x.eq_ignore_ascii_case("exr"))
    {
        return Ok(true);
    }
    let colour = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .into_decoder()
        .map_err(|e| Error::image(path, format!("reading the image header: {e}")))?
        .color_type();
    Ok(colour == image::ColorType::L16)
}

/// Pairs each entry of `a` with the entry of `b` closest in time, less than
/// `max_dt` seconds apart and each used once, closest pairs first (the
/// rule of TUM's `associate.py`). Returns index pairs in `a`'s order.
pub fn associate(a: &[f64], b: &[f64], max_dt: f64) -> Vec<(usize, usize)> {
    let mut order: Vec<usize> = (0..b.len()).collect();
    order.sort_by(|&x, &y| b[x].total_cmp(&b[y]).then(x.cmp(&y)));
    let sorted: Vec<f64> = order.iter().map(|&j| b[j]).collect();
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    for (i, &ta) in a.iter().enumerate() {
        let lo = sorted.partition_point(|&t| t <= ta - max_dt);
        for (k, &tb) in sorted.iter().enumerate().skip(lo) {
            if tb >= ta + max_dt {
                break;
            }
            if (ta - tb).abs() < max_dt {
                cand.push(((ta - tb).abs(), i, order[k]));
            }
        }
    }
    cand.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let (mut used_a, mut used_b) = (vec![false; a.len()], vec![false; b.len()]);
    let mut out = Vec::new();
    for (_, i, j) in cand {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            out.push((i, j));
        }
    }
    out.sort_unstable();
    out
}

/// The pose at time `t`, interpolated between the two poses of a time-sorted
/// trajectory that bracket it (translation linearly, rotation by slerp), or
/// `None` when `t` is outside the trajectory, its neighbours are more than
/// `max_gap` seconds apart, or one of them is lost.
pub fn interpolate_pose(traj: &[TrajectoryPose], t: f64, max_gap: f64) -> Option<Isometry3<f64>> {
    let k = traj.partition_point(|p| p.timestamp.unwrap_or(f64::NEG_INFINITY) < t);
    let after = traj.get(k)?;
    let ta = after.timestamp?;
    if ta == t {
        return after.camera_to_world;
    }
    let before = traj.get(k.checked_sub(1)?)?;
    let tb = before.timestamp?;
    if ta - tb > max_gap {
        return None;
    }
    let s = (t - tb) / (ta - tb);
    let (pa, pb) = (before.camera_to_world?, after.camera_to_world?);
    let tr = pa.translation.vector.lerp(&pb.translation.vector, s);
    let rot = pa.rotation.slerp(&pb.rotation, s);
    Some(Isometry3::from_parts(tr.into(), rot))
}

/// A camera pose of the input (camera-to-world in `axes`, world up along
/// `up`) as this format's camera-to-world: OpenGL camera axes, Z-up world.
pub fn to_scene_camera(pose: &Isometry3<f64>, axes: CameraAxes, up: UpAxis) -> Isometry3<f64> {
    let world = Isometry3::from_parts(Translation3::identity(), up.to_z_up());
    let cam = match axes {
        CameraAxes::OpenGl => Isometry3::identity(),
        CameraAxes::OpenCv => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        ),
    };
    world * pose * cam
}

/// The camera of a capture without poses: at the origin, level, looking
/// along the world's +Y (the first camera of a static rig).
pub fn static_camera() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
    )
}

/// A crop of an image in whole pixels: `x0, y0, width, height`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Crop {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

/// The largest centred crop of a `w×h` image with the aspect ratio of
/// `out_w×out_h` (the whole image when the ratios agree; at least one
/// pixel each way; the whole image when any size is 0).
pub fn centre_crop(w: u32, h: u32, out_w: u32, out_h: u32) -> Crop {
    let (wu, hu, ow, oh) = (
        u64::from(w),
        u64::from(h),
        u64::from(out_w),
        u64::from(out_h),
    );
    if wu == 0 || hu == 0 || ow == 0 || oh == 0 {
        return Crop {
            x0: 0,
            y0: 0,
            width: w,
            height: h,
        };
    }
    if wu * oh > hu * ow {
        // Too wide: keep the height.
        let cw = ((hu * ow + oh / 2) / oh).clamp(1, wu) as u32;
        Crop {
            x0: (w - cw) / 2,
            y0: 0,
            width: cw,
            height: h,
        }
    } else {
        let ch = ((wu * oh + ow / 2) / ow).clamp(1, hu) as u32;
        Crop {
            x0: 0,
            y0: (h - ch) / 2,
            width: w,
            height: ch,
        }
    }
}

/// Intrinsics `[fx, fy, cx, cy]` of the input image, after `crop` and a
/// resample of the crop to `out_w×out_h`. Pixel centres sit at integer
/// coordinates, as in this format and OpenCV.
pub fn resampled_intrinsics(k: [f64; 4], crop: Crop, out_w: u32, out_h: u32) -> Intrinsics {
    let sx = f64::from(crop.width) / f64::from(out_w);
    let sy = f64::from(crop.height) / f64::from(out_h);
    Intrinsics {
        fx: k[0] / sx,
        fy: k[1] / sy,
        cx: (k[2] + 0.5 - f64::from(crop.x0)) / sx - 0.5,
        cy: (k[3] + 0.5 - f64::from(crop.y0)) / sy - 0.5,
        width: out_w,
        height: out_h,
    }
}

/// A window of an image in pixel edges (pixel `j` spans `[j, j + 1)`);
/// fractional where a crop of one image is carried over to another of a
/// different size (a depth map registered to the colour image).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Window {
    /// Left edge.
    pub x0: f64,
    /// Top edge.
    pub y0: f64,
    /// Width.
    pub width: f64,
    /// Height.
    pub height: f64,
}

impl From<Crop> for Window {
    fn from(c: Crop) -> Self {
        Self {
            x0: f64::from(c.x0),
            y0: f64::from(c.y0),
            width: f64::from(c.width),
            height: f64::from(c.height),
        }
    }
}

impl Crop {
    /// This crop of a `from` image carried over to the same view in a `to`
    /// image of another size: each axis scaled by the sizes' ratio.
    pub fn carried(&self, from: (u32, u32), to: (u32, u32)) -> Window {
        let (sx, sy) = (
            f64::from(to.0) / f64::from(from.0.max(1)),
            f64::from(to.1) / f64::from(from.1.max(1)),
        );
        Window {
            x0: f64::from(self.x0) * sx,
            y0: f64::from(self.y0) * sy,
            width: f64::from(self.width) * sx,
            height: f64::from(self.height) * sy,
        }
    }
}

/// For each of `out` output pixels along one axis, the input pixels
/// `[start, end)` whose centres fall inside its footprint over the input
/// span `[x0, x0 + len)` of an axis of `n` pixels; the nearest one when
/// none does (upsampling). Neighbouring footprints share their boundary,
/// so they tile the span exactly; with a whole-pixel span the boundaries
/// are computed in integers.
fn footprints(x0: f64, len: f64, out: u32, n: u32) -> Vec<(usize, usize)> {
    let (n, out_f) = (n as usize, f64::from(out));
    if n == 0 || out == 0 {
        return vec![(0, 0); out as usize];
    }
    let whole = x0.fract() == 0.0 && len.fract() == 0.0 && x0 >= 0.0 && x0 + len < 1e15;
    // The first pixel whose centre j + 0.5 is at or after the edge
    // x0 + i·len/out.
    let bound = |i: u32| -> usize {
        let j = if whole {
            // ceil((2·x0·out + 2·i·len − out) / (2·out)), exactly.
            let (a, l, o) = (x0 as i128, len as i128, i128::from(out));
            let num = 2 * a * o + 2 * i128::from(i) * l - o;
            let den = 2 * o;
            num.div_euclid(den) + i128::from(num.rem_euclid(den) != 0)
        } else {
            (x0 + f64::from(i) * len / out_f - 0.5).ceil() as i128
        };
        j.clamp(0, n as i128) as usize
    };
    let mut b0 = bound(0);
    (0..out)
        .map(|i| {
            let b1 = bound(i + 1);
            let fp = if b1 > b0 {
                (b0, b1)
            } else {
                let mid = x0 + (f64::from(i) + 0.5) * len / out_f;
                let j = (mid.floor().max(0.0) as usize).min(n - 1);
                (j, j + 1)
            };
            b0 = b1;
            fp
        })
        .collect()
}

/// Resamples an 8-bit RGB image (`3·w·h` bytes; a shorter buffer panics)
/// over `win` to `out_w×out_h`: each output pixel is the rounded mean of
/// its footprint.
pub fn resample_rgb(src: &[u8], w: u32, h: u32, win: Window, out_w: u32, out_h: u32) -> Vec<u8> {
    let cols = footprints(win.x0, win.width, out_w, w);
    let rows = footprints(win.y0, win.height, out_h, h);
    let w = w as usize;
    let mut out = Vec::with_capacity(3 * out_w as usize * out_h as usize);
    for &(r0, r1) in &rows {
        for &(c0, c1) in &cols {
            let mut sum = [0u64; 3];
            for r in r0..r1 {
                for px in src[3 * (r * w + c0)..3 * (r * w + c1)].chunks_exact(3) {
                    sum[0] += u64::from(px[0]);
                    sum[1] += u64::from(px[1]);
                    sum[2] += u64::from(px[2]);
                }
            }
            let n = ((r1 - r0) * (c1 - c0)).max(1) as u64;
            out.extend(sum.iter().map(|&s| ((s + n / 2) / n) as u8));
        }
    }
    out
}

/// Resamples a depth map (metres, 0 = no measurement; `w·h` values, a
/// shorter buffer panics) over `win` to `out_w×out_h`: each output pixel is
/// the lower median of the valid (positive) depths of its footprint, or 0
/// when it has none.
pub fn resample_depth(
    src: &[f32],
    w: u32,
    h: u32,
    win: Window,
    out_w: u32,
    out_h: u32,
) -> Vec<f32> {
    let cols = footprints(win.x0, win.width, out_w, w);
    let rows = footprints(win.y0, win.height, out_h, h);
    let w = w as usize;
    let mut out = Vec::with_capacity(out_w as usize * out_h as usize);
    let mut valid: Vec<f32> = Vec::new();
    for &(r0, r1) in &rows {
        for &(c0, c1) in &cols {
            valid.clear();
            for r in r0..r1 {
                valid.extend(src[r * w + c0..r * w + c1].iter().filter(|&&d| d > 0.0));
            }
            out.push(if valid.is_empty() {
                0.0
            } else {
                let k = (valid.len() - 1) / 2;
                *valid.select_nth_unstable_by(k, f32::total_cmp).1
            });
        }
    }
    out
}

/// Lens distortion in OpenCV's model (Brown–Conrady, with the rational
/// terms): `k1, k2, p1, p2, k3, k4, k5, k6`, in that order, as OpenCV's
/// `distCoeffs` and TUM RGB-D's `d0…d4` list them (missing ones are 0).
///
/// A point `(x, y)` of the ideal (undistorted) normalised image plane is
/// seen at `x·R + 2·p1·x·y + p2·(r² + 2x²)`, `y·R + p1·(r² + 2y²) + 2·p2·x·y`,
/// with `R = (1 + k1·r² + k2·r⁴ + k3·r⁶) / (1 + k4·r² + k5·r⁴ + k6·r⁶)`.
///
/// ```
/// use motfront::import::Distortion;
/// let d = Distortion::new(&[0.1, -0.05, 0.001, -0.002]).unwrap();
/// let (xd, yd) = d.distort(0.3, -0.2);
/// let (x, y) = d.undistort(xd, yd).unwrap();
/// assert!((x - 0.3).abs() < 1e-12 && (y + 0.2).abs() < 1e-12);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Distortion {
    /// `k1, k2, p1, p2, k3, k4, k5, k6`.
    pub coeffs: [f64; 8],
}

impl Distortion {
    /// From 4, 5 or 8 coefficients in OpenCV's order; an error message
    /// otherwise, or when one is not finite.
    pub fn new(c: &[f64]) -> std::result::Result<Self, String> {
        if !matches!(c.len(), 4 | 5 | 8) {
            return Err(format!(
                "{} coefficients; give 4 (k1,k2,p1,p2), 5 (…,k3) or 8 (…,k3,k4,k5,k6), in OpenCV's order",
                c.len()
            ));
        }
        if let Some(v) = c.iter().find(|v| !v.is_finite()) {
            return Err(format!("coefficient {v} is not a finite number"));
        }
        let mut coeffs = [0.0; 8];
        coeffs[..c.len()].copy_from_slice(c);
        Ok(Self { coeffs })
    }

    /// Whether every coefficient is 0 (no distortion).
    pub fn is_identity(&self) -> bool {
        self.coeffs.iter().all(|&c| c == 0.0)
    }

    /// The radial factor `R` at squared radius `r2`.
    fn radial(&self, r2: f64) -> f64 {
        let [k1, k2, _, _, k3, k4, k5, k6] = self.coeffs;
        (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    }

    /// Where the lens shows the ideal normalised point `(x, y)`.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [_, _, p1, p2, ..] = self.coeffs;
        let r2 = x * x + y * y;
        let f = self.radial(r2);
        (
            x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * f + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The ideal point that the lens shows at `(xd, yd)`: the inverse of
    /// [`Distortion::distort`] by fixed-point iteration from `(xd, yd)` (as
    /// OpenCV's `undistortPoints`), or `None` when it does not converge to
    /// 1e-12.
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        let [_, _, p1, p2, ..] = self.coeffs;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..200 {
            let r2 = x * x + y * y;
            let f = self.radial(r2);
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let (nx, ny) = ((xd - dx) / f, (yd - dy) / f);
            if !(nx.is_finite() && ny.is_finite()) {
                return None;
            }
            let step = (nx - x).abs().max((ny - y).abs());
            (x, y) = (nx, ny);
            if step < 1e-13 {
                let (ex, ey) = self.distort(x, y);
                return ((ex - xd).abs().max((ey - yd).abs()) < 1e-12).then_some((x, y));
            }
        }
        None
    }

    /// Checks that the distortion is one to one over a `w×h` image with
    /// intrinsics `k` (`[fx, fy, cx, cy]`), or the lens would show two ideal
    /// points at one pixel (coefficients of another camera, or with a wrong
    /// sign): the distorted radius must grow with the ideal one out to the
    /// image's farthest corner (2,000 steps; the rational model's
    /// denominator must not reach zero), and the mapping's Jacobian, with
    /// the tangential terms, must keep its sign at every 4th pixel.
    pub fn check_one_to_one(&self, k: [f64; 4], w: u32, h: u32) -> std::result::Result<(), String> {
        const ORDER: &str = "are these the coefficients of this camera, in OpenCV's order \
                             k1,k2,p1,p2[,k3[,k4,k5,k6]]?";
        let [fx, fy, cx, cy] = k;
        let corner = |u: f64, v: f64| ((u - cx) / fx).hypot((v - cy) / fy);
        let (w1, h1) = (f64::from(w) - 0.5, f64::from(h) - 0.5);
        let r_max = [(-0.5, -0.5), (w1, -0.5), (-0.5, h1), (w1, h1)]
            .iter()
            .map(|&(u, v)| corner(u, v))
            .fold(0.0, f64::max);
        const STEPS: u32 = 2000;
        let mut last = 0.0;
        for i in 1..=STEPS {
            let r = r_max * f64::from(i) / f64::from(STEPS);
            let rd = r * self.radial(r * r);
            if rd.partial_cmp(&last) != Some(std::cmp::Ordering::Greater) {
                return Err(format!(
                    "the radial distortion folds over at {:.0}% of the way to the image's \
                     farthest corner (distorted radius {rd:.4} at ideal radius {r:.4}); {ORDER}",
                    100.0 * f64::from(i) / f64::from(STEPS)
                ));
            }
            last = rd;
        }
        // The Jacobian of (x, y) -> distort(x, y) by central differences.
        const H: f64 = 1e-6;
        let jacobian = |x: f64, y: f64| {
            let (ax, ay) = self.distort(x + H, y);
            let (bx, by) = self.distort(x - H, y);
            let (cx_, cy_) = self.distort(x, y + H);
            let (dx, dy) = self.distort(x, y - H);
            let (j11, j21) = ((ax - bx) / (2.0 * H), (ay - by) / (2.0 * H));
            let (j12, j22) = ((cx_ - dx) / (2.0 * H), (cy_ - dy) / (2.0 * H));
            j11 * j22 - j12 * j21
        };
        let samples = |n: u32| {
            let last = f64::from(n) - 0.5;
            (0..=n.div_ceil(4)).map(move |i| (-0.5 + 4.0 * f64::from(i)).min(last))
        };
        for v in samples(h) {
            for u in samples(w) {
                let det = jacobian((u - cx) / fx, (v - cy) / fy);
                if det.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                    return Err(format!(
                        "the distortion folds over at pixel ({u:.1}, {v:.1}) (the mapping's \
                         Jacobian is {det:.3e} there; the tangential p1, p2 or the radial terms \
                         are too strong); {ORDER}"
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Intrinsics `[fx, fy, cx, cy]` of a `w×h` image carried over to a
/// `to.0×to.1` image of the same view (a depth map registered to it, at
/// another size); pixel centres at integer coordinates.
pub fn carried_intrinsics(k: [f64; 4], from: (u32, u32), to: (u32, u32)) -> [f64; 4] {
    let sx = f64::from(to.0) / f64::from(from.0.max(1));
    let sy = f64::from(to.1) / f64::from(from.1.max(1));
    [
        k[0] * sx,
        k[1] * sy,
        (k[2] + 0.5) * sx - 0.5,
        (k[3] + 0.5) * sy - 0.5,
    ]
}

/// For each pixel of the undistorted `w×h` image (row-major), the position
/// in the distorted input where the lens shows it, in input pixels; the
/// same intrinsics `k` for both images, as OpenCV's `undistort` with its
/// default new camera matrix.
fn undistortion_map(k: [f64; 4], d: &Distortion, w: u32, h: u32) -> Vec<(f32, f32)> {
    let [fx, fy, cx, cy] = k;
    let mut map = Vec::with_capacity(w as usize * h as usize);
    for v in 0..h {
        let y = (f64::from(v) - cy) / fy;
        for u in 0..w {
            let x = (f64::from(u) - cx) / fx;
            let (xd, yd) = d.distort(x, y);
            map.push(((fx * xd + cx) as f32, (fy * yd + cy) as f32));
        }
    }
    map
}

/// Removes lens distortion `d` from an 8-bit RGB image (`3·w·h` bytes) with
/// intrinsics `k`: each output pixel is the bilinear sample of the input at
/// the point the lens shows it, rounded (the edge pixels' values within half
/// a pixel of the image's edges), or black where that point lies outside the
/// image. The output keeps `k`.
pub fn undistort_rgb(src: &[u8], w: u32, h: u32, k: [f64; 4], d: &Distortion) -> Vec<u8> {
    let map = undistortion_map(k, d, w, h);
    let (wu, hu) = (w as usize, h as usize);
    let (wmax, hmax) = ((w - 1) as f32, (h - 1) as f32);
    let mut out = Vec::with_capacity(3 * map.len());
    for &(ud, vd) in &map {
        // Inside the image's edges; within half a pixel of them, the edge
        // pixels' values.
        if !(ud >= -0.5 && ud < wmax + 0.5 && vd >= -0.5 && vd < hmax + 0.5) {
            out.extend_from_slice(&[0, 0, 0]);
            continue;
        }
        let (ud, vd) = (ud.clamp(0.0, wmax), vd.clamp(0.0, hmax));
        let (c0, r0) = (ud.floor() as usize, vd.floor() as usize);
        let (c1, r1) = ((c0 + 1).min(wu - 1), (r0 + 1).min(hu - 1));
        let (fu, fv) = (ud - c0 as f32, vd - r0 as f32);
        for ch in 0..3 {
            let p = |r: usize, c: usize| f32::from(src[3 * (r * wu + c) + ch]);
            let top = p(r0, c0) * (1.0 - fu) + p(r0, c1) * fu;
            let bottom = p(r1, c0) * (1.0 - fu) + p(r1, c1) * fu;
            out.push((top * (1.0 - fv) + bottom * fv).round().clamp(0.0, 255.0) as u8);
        }
    }
    out
}

/// Removes lens distortion `d` from a depth map (`w·h` values, metres, 0 =
/// no measurement) with intrinsics `k` (its own, see
/// [`carried_intrinsics`]): each output pixel takes the input pixel nearest
/// to the point the lens shows it, so that depths never blend across an
/// edge, or 0 outside the input.
pub fn undistort_depth(src: &[f32], w: u32, h: u32, k: [f64; 4], d: &Distortion) -> Vec<f32> {
    let map = undistortion_map(k, d, w, h);
    let wu = w as usize;
    let (wf, hf) = (w as f32, h as f32);
    map.iter()
        .map(|&(ud, vd)| {
            let (c, r) = ((ud + 0.5).floor(), (vd + 0.5).floor());
            if c >= 0.0 && c < wf && r >= 0.0 && r < hf {
                src[r as usize * wu + c as usize]
            } else {
                0.0
            }
        })
        .collect()
}

/// How one capture is turned into a scene.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportSettings {
    /// `[fx, fy, cx, cy]` of the input RGB images, in their pixels.
    pub intrinsics: [f64; 4],
    /// Units per metre of 16-bit PNG depth maps (1000 for millimetres,
    /// 5000 for TUM RGB-D). EXR depth is read as metres.
    pub depth_scale: f64,
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    /// Read NaN, infinite and negative depths as "no measurement" (0)
    /// instead of failing on them.
    pub invalid_depth_as_missing: bool,
    /// The RGB camera's lens distortion, removed before resampling (from
    /// the depth map too, which is registered to the RGB camera, unless
    /// `depth_pinhole`); `None` takes the images as undistorted.
    pub distortion: Option<Distortion>,
    /// The depth maps are registered to an ideal pinhole camera with the
    /// RGB intrinsics (a driver's registration that ignores the colour
    /// lens): `distortion` is removed from the colour images alone.
    pub depth_pinhole: bool,
    /// The first frame's RGB and depth sizes, once it is imported: a later
    /// frame of other sizes is an error naming its file (a sequence has one
    /// camera), checked before anything else of the frame.
    pub first_sizes: Option<((u32, u32), (u32, u32))>,
}

/// What [`import_frame`] found in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedFrame {
    /// The RGB image's size before resampling.
    pub rgb_size: (u32, u32),
    /// The depth map's size before resampling.
    pub depth_size: (u32, u32),
    /// The output camera.
    pub intrinsics: Intrinsics,
    /// The RGB crop that was resampled.
    pub crop: Crop,
    /// Input depth values that were NaN, infinite or negative (read as 0).
    pub invalid_depths: usize,
    /// The share of output pixels without depth.
    pub missing_depth: f64,
    /// Whether the crop has fewer pixels than the output along an axis (the
    /// image was enlarged, which adds no detail).
    pub upsampled: bool,
}

/// Reads an RGB image of any format the `image` crate decodes (PNG, JPEG),
/// as 8-bit RGB.
pub fn read_any_rgb(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let im = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::image(path, format!("decoding image: {e}")))?;
    let im = im.into_rgb8();
    Ok((im.width(), im.height(), im.into_raw()))
}

/// Reads a depth map in metres: a 16-bit single-channel PNG divided by
/// `scale` (0 and 65535 are no measurement), or an EXR's `Z` channel (or
/// its only channel) as metres. Values
/// that are not finite and non-negative are an error naming the pixel, or
/// with `as_missing` read as 0 and counted.
pub fn read_any_depth(
    path: &Path,
    scale: f64,
    as_missing: bool,
) -> Result<(u32, u32, Vec<f32>, usize)> {
    let ext = path
        .extension()
        .and_then(|x| x.to_str())
        .map(str::to_ascii_lowercase);
    let (w, h, mut d) = match ext.as_deref() {
        Some("exr") => crate::io::read_exr_channel(path, true)?,
        _ => {
            let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
            let im = image::ImageReader::new(Cursor::new(bytes))
                .with_guessed_format()
                .map_err(|e| Error::io(path, e))?
                .decode()
                .map_err(|e| Error::image(path, format!("decoding depth image: {e}")))?;
            match im {
                image::DynamicImage::ImageLuma16(im) => {
                    // 65535 is the "no measurement" value of several
                    // sensors' tools (7-Scenes): beyond any indoor range.
                    let (w, h) = (im.width(), im.height());
                    (
                        w,
                        h,
                        im.into_raw()
                            .into_iter()
                            .map(|v| if v == u16::MAX { 0.0 } else { (f64::from(v) / scale) as f32 })
                            .collect(),
                    )
                }
                other => {
                    return Err(Error::image(
                        path,
                        format!(
                            "depth must be a 16-bit single-channel PNG (or an EXR in metres), found {:?}",
                            other.color()
                        ),
                    ))
                }
            }
        }
    };
    let mut invalid = 0;
    for (i, v) in d.iter_mut().enumerate() {
        if !v.is_finite() || *v < 0.0 {
            if !as_missing {
                return Err(Error::invalid(
                    path,
                    format!(
                        "{DEPTH_CHANNEL}[x={}, y={}]",
                        i % w as usize,
                        i / w as usize
                    ),
                    format!(
                        "depth {v} is not a finite, non-negative distance \
                         (--invalid-depth-as-missing reads such values as no measurement)"
                    ),
                ));
            }
            *v = 0.0;
            invalid += 1;
        }
    }
    Ok((w, h, d, invalid))
}

/// Reads one captured frame, removes the lens distortion when
/// `s.distortion` has one ([`undistort_rgb`], [`undistort_depth`]),
/// resamples it ([`resample_rgb`], [`resample_depth`]) and writes it as
/// frame `index` of `out`, atomically.
/// The depth map must have the RGB image's aspect ratio (registered to the
/// RGB camera; its size may differ).
pub fn import_frame(
    rgb: &Path,
    depth: &Path,
    s: &ImportSettings,
    out: &SceneDir,
    index: usize,
) -> Result<ImportedFrame> {
    let (rw, rh, rgb_px) = read_any_rgb(rgb)?;
    let (dw, dh, depth_m, invalid_depths) =
        read_any_depth(depth, s.depth_scale, s.invalid_depth_as_missing)?;
    for (p, w, h) in [(rgb, rw, rh), (depth, dw, dh)] {
        if w == 0 || h == 0 {
            return Err(Error::invalid(p, "size", format!("{w}x{h} is empty")));
        }
    }
    // The RGB camera first (the intrinsics are its), then the depth map
    // against it, then against the first frame's.
    let first_size = |p: &Path, got: (u32, u32), want: Option<(u32, u32)>, what: &str| match want {
        Some(want) if got != want => Err(Error::invalid(
            p,
            "size",
            format!(
                "{}x{}, but the first frame's {what} image is {}x{}: a sequence has one camera",
                got.0, got.1, want.0, want.1
            ),
        )),
        _ => Ok(()),
    };
    first_size(rgb, (rw, rh), s.first_sizes.map(|f| f.0), "RGB")?;
    let (ra, da) = (f64::from(rw) / f64::from(rh), f64::from(dw) / f64::from(dh));
    if (ra / da - 1.0).abs() > 0.01 {
        return Err(Error::invalid(
            depth,
            "size",
            format!(
                "{dw}x{dh}, but the RGB image {} is {rw}x{rh}: a depth map registered to the \
                 RGB camera has the same aspect ratio",
                rgb.display()
            ),
        ));
    }
    first_size(depth, (dw, dh), s.first_sizes.map(|f| f.1), "depth")?;
    // The depth map takes the colour crop's view, so that both stay
    // aligned with the intrinsics computed from the colour image.
    let (rgb_px, depth_m) = match &s.distortion {
        Some(d) if !d.is_identity() && s.depth_pinhole => {
            (undistort_rgb(&rgb_px, rw, rh, s.intrinsics, d), depth_m)
        }
        Some(d) if !d.is_identity() => (
            undistort_rgb(&rgb_px, rw, rh, s.intrinsics, d),
            undistort_depth(
                &depth_m,
                dw,
                dh,
                carried_intrinsics(s.intrinsics, (rw, rh), (dw, dh)),
                d,
            ),
        ),
        _ => (rgb_px, depth_m),
    };
    let crop = centre_crop(rw, rh, s.width, s.height);
    let dwin = crop.carried((rw, rh), (dw, dh));
    let rgb_out = resample_rgb(&rgb_px, rw, rh, crop.into(), s.width, s.height);
    let depth_out = resample_depth(&depth_m, dw, dh, dwin, s.width, s.height);
    let missing = depth_out.iter().filter(|&&d| d == 0.0).count();
    let p = out.rgb(index);
    write_atomic(&p, &encode_rgb8(&p, s.width, s.height, &rgb_out)?)?;
    let p = out.depth(index);
    write_atomic(&p, &encode_depth_exr(&p, s.width, s.height, &depth_out)?)?;
    Ok(ImportedFrame {
        rgb_size: (rw, rh),
        depth_size: (dw, dh),
        intrinsics: resampled_intrinsics(s.intrinsics, crop, s.width, s.height),
        crop,
        invalid_depths,
        missing_depth: missing as f64 / depth_out.len().max(1) as f64,
        upsampled: crop.width < s.width || crop.height < s.height,
    })
}

/// The `scene.json` of an imported capture: no annotated objects, one
/// frame per camera pose (this format's axes, [`to_scene_camera`]), seed 0,
/// and `description` recording where it came from.
pub fn imported_sequence(
    name: &str,
    intrinsics: Intrinsics,
    cameras: &[Isometry3<f64>],
    description: serde_json::Value,
) -> Sequence {
    Sequence {
        format_version: FORMAT_VERSION,
        name: name.to_string(),
        seed: 0,
        intrinsics,
        num_frames: cameras.len(),
        objects: Vec::new(),
        frames: cameras
            .iter()
            .enumerate()
            .map(|(index, c)| Frame {
                index,
                camera_to_world: mat4_to_rows(&c.to_homogeneous()),
                objects: Vec::new(),
            })
            .collect(),
        generator: serde_json::Value::Null,
        description,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;
    use proptest::prelude::*;

    #[test]
    fn axis_names_read_back() {
        for a in [CameraAxes::OpenCv, CameraAxes::OpenGl] {
            assert_eq!(a.name().parse::<CameraAxes>(), Ok(a));
        }
        use UpAxis::*;
        for u in [PosX, NegX, PosY, NegY, PosZ, NegZ] {
            assert_eq!(u.name().parse::<UpAxis>(), Ok(u));
        }
    }

    #[test]
    fn trajectories_parse_in_every_form_and_errors_name_the_line() {
        let p = Path::new("traj.txt");
        let tum =
            "# timestamp tx ty tz qx qy qz qw\n1.5 1 2 3 0 0 0 1\n\n1.6 1 2 3 0 0 1 0 # comment\n";
        let t = parse_trajectory(p, tum).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].timestamp, Some(1.5));
        assert_eq!(
            t[0].camera_to_world.unwrap().translation.vector,
            Vector3::new(1.0, 2.0, 3.0)
        );
        let rz = t[1].camera_to_world.unwrap().rotation * Vector3::x();
        assert_relative_eq!(rz, -Vector3::x(), epsilon = 1e-12);
        // 3×4 and 4×4 rows, rounded to 6 decimals as ScanNet writes them.
        let c = 0.866025;
        let m12 = format!("{c} -0.5 0 1 0.5 {c} 0 2 0 0 1 3\n");
        let m16 = format!("{c} -0.5 0 1 0.5 {c} 0 2 0 0 1 3 0 0 0 1\n");
        for text in [m12, m16] {
            let t = parse_trajectory(p, &text).unwrap();
            assert_eq!(t[0].timestamp, None);
            let r = t[0].camera_to_world.unwrap().rotation;
            assert_relative_eq!(r.angle(), std::f64::consts::FRAC_PI_6, epsilon = 1e-5);
            assert_eq!(
                t[0].camera_to_world.unwrap().translation.vector,
                Vector3::new(1.0, 2.0, 3.0)
            );
        }
        let err = |text: &str| parse_trajectory(p, text).unwrap_err().to_string();
        assert!(err("1 2 3\n").contains("line 1"), "{}", err("1 2 3\n"));
        assert!(err("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1 5\n").contains("line 2"));
        assert!(err("1 0 0 x 0 0 0 1\n").contains("`x` is not a number"));
        let e = err("1 0 0 0 0 0 0 2\n");
        assert!(e.contains("norm"), "{e}");
        let e = err("-inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf 0 0 0 1\n");
        assert!(e.contains("line 1") && e.contains("not finite"), "{e}");
        let e = err("2 0 0 0 0 1 0 0 0 0 1 0\n");
        assert!(e.contains("not a rotation"), "{e}");
        let e = err("1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 1\n");
        assert!(e.contains("last row"), "{e}");
        assert!(err("# nothing\n").contains("no pose lines"));
    }

    #[test]
    fn tum_lists_and_association_follow_associate_py() {
        let p = Path::new("/data/fr1/rgb.txt");
        let l = parse_tum_list(p, "# color images\n1.00 rgb/1.png\n1.03 rgb/2.png\n").unwrap();
        assert_eq!(l[1], (1.03, PathBuf::from("/data/fr1/rgb/2.png")));
        assert!(parse_tum_list(p, "1.0\n")
            .unwrap_err()
            .to_string()
            .contains("line 1"));
        assert!(parse_tum_list(p, "x a.png\n").is_err());
        // Each depth used once, closest pairs first, within 0.02 s.
        let rgb = [1.00, 1.03, 1.06, 1.50];
        let depth = [1.005, 1.008, 1.07, 1.9];
        assert_eq!(associate(&rgb, &depth, 0.02), vec![(0, 0), (2, 2)]);
        assert_eq!(associate(&rgb, &depth, 0.03), vec![(0, 0), (1, 1), (2, 2)]);
    }

    #[test]
    fn associations_files_pair_as_written_in_time_order() {
        let p = Path::new("/data/fr1/associations.txt");
        let base = Path::new("/data/fr1");
        let text = "# made by associate.py\n\
                    2.0 rgb/2.png 2.01 depth/2.png 2.0 1 2 3 0 0 0 1\n\
                    1.0 rgb/1.png 0.99 depth/1.png\n";
        let a = parse_tum_associations(p, text, base).unwrap();
        assert_eq!(a.len(), 2);
        assert_eq!(a[0][0], (1.0, PathBuf::from("/data/fr1/rgb/1.png")));
        assert_eq!(a[0][1], (0.99, PathBuf::from("/data/fr1/depth/1.png")));
        assert_eq!(a[1][1].0, 2.01);
        for (bad, what) in [
            ("1.0 rgb/1.png 1.0\n", "line 1"),
            (
                "\n1.0 rgb/1.png nan depth/1.png\n",
                "`nan` is not a timestamp",
            ),
        ] {
            let e = parse_tum_associations(p, bad, base)
                .unwrap_err()
                .to_string();
            assert!(e.contains(what) && e.contains("associations.txt"), "{e}");
        }
    }

    #[test]
    fn depth_maps_are_told_from_colour_by_their_header() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let (d, c) = (dir.path().join("d.png"), dir.path().join("c.png"));
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(4, 3).save(&d)?;
        image::RgbImage::new(4, 3).save(&c)?;
        assert!(looks_like_depth(&d)?);
        assert!(!looks_like_depth(&c)?);
        assert!(looks_like_depth(Path::new("x.EXR"))?);
        std::fs::write(&c, b"not a png")?;
        assert!(looks_like_depth(&c).is_err());
        Ok(())
    }

    #[test]
    fn poses_interpolate_between_bracketing_stamps() {
        let pose = |t: f64, x: f64, yaw: f64| TrajectoryPose {
            timestamp: Some(t),
            camera_to_world: Some(Isometry3::new(
                Vector3::new(x, 0.0, 0.0),
                Vector3::z() * yaw,
            )),
        };
        let traj = [
            pose(1.0, 0.0, 0.0),
            pose(1.1, 1.0, 0.2),
            pose(2.0, 5.0, 0.0),
        ];
        let m = interpolate_pose(&traj, 1.025, 0.2).unwrap();
        assert_relative_eq!(m.translation.vector.x, 0.25, epsilon = 1e-12);
        assert_relative_eq!(m.rotation.angle(), 0.05, epsilon = 1e-12);
        assert_eq!(
            interpolate_pose(&traj, 1.1, 0.2).unwrap(),
            traj[1].camera_to_world.unwrap()
        );
        assert!(
            interpolate_pose(&traj, 0.9, 0.2).is_none(),
            "before the first"
        );
        assert!(interpolate_pose(&traj, 1.5, 0.2).is_none(), "gap of 0.9 s");
        assert!(
            interpolate_pose(&traj, 2.1, 0.2).is_none(),
            "after the last"
        );
    }

    #[test]
    fn opencv_poses_become_opengl_cameras_in_a_z_up_world() {
        // An OpenCV camera 1 m above the origin of a −Y-up world (image
        // down is the world's +Y), level, looking along the world's +Z: the
        // first camera of a SLAM run that starts level.
        let pose = Isometry3::translation(0.0, -1.0, 0.0);
        let scene = to_scene_camera(&pose, CameraAxes::OpenCv, UpAxis::NegY);
        // The camera sits 1 m up in the Z-up world.
        assert_relative_eq!(
            scene.translation.vector,
            Vector3::new(0.0, 0.0, 1.0),
            epsilon = 1e-12
        );
        // A point 2 m in front of the camera (OpenCV +z) has depth 2 in this
        // format (camera −z) and projects to the principal point.
        let world_cv = pose * Point3::new(0.0, 0.0, 2.0);
        let world = UpAxis::NegY.to_z_up() * world_cv;
        let cam = scene.inverse() * world;
        assert_relative_eq!(cam, Point3::new(0.0, 0.0, -2.0), epsilon = 1e-12);
        // Image "down" (OpenCV +y) is the world's −Z.
        let down = scene.rotation * -Vector3::y();
        assert_relative_eq!(down, -Vector3::z(), epsilon = 1e-12);
        // OpenGL poses in a Z-up world pass unchanged.
        let p = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.1, 0.2, 0.3));
        assert_relative_eq!(
            to_scene_camera(&p, CameraAxes::OpenGl, UpAxis::PosZ).to_homogeneous(),
            p.to_homogeneous(),
            epsilon = 1e-15
        );
        for up in [
            UpAxis::PosX,
            UpAxis::NegX,
            UpAxis::PosY,
            UpAxis::NegY,
            UpAxis::PosZ,
            UpAxis::NegZ,
        ] {
            let axis = match up {
                UpAxis::PosX => Vector3::x(),
                UpAxis::NegX => -Vector3::x(),
                UpAxis::PosY => Vector3::y(),
                UpAxis::NegY => -Vector3::y(),
                UpAxis::PosZ => Vector3::z(),
                UpAxis::NegZ => -Vector3::z(),
            };
            assert_relative_eq!(up.to_z_up() * axis, Vector3::z(), epsilon = 1e-12);
        }
        // The static camera looks along +Y with image up on +Z.
        let s = static_camera();
        assert_relative_eq!(s.rotation * -Vector3::z(), Vector3::y(), epsilon = 1e-12);
        assert_relative_eq!(s.rotation * Vector3::y(), Vector3::z(), epsilon = 1e-12);
    }

    #[test]
    fn centre_crops_keep_the_output_aspect() {
        assert_eq!(
            centre_crop(640, 480, 320, 240),
            Crop {
                x0: 0,
                y0: 0,
                width: 640,
                height: 480
            }
        );
        assert_eq!(
            centre_crop(1280, 720, 320, 240),
            Crop {
                x0: 160,
                y0: 0,
                width: 960,
                height: 720
            }
        );
        assert_eq!(
            centre_crop(480, 640, 320, 240),
            Crop {
                x0: 0,
                y0: 140,
                width: 480,
                height: 360
            }
        );
        assert_eq!(
            centre_crop(1296, 968, 320, 240),
            Crop {
                x0: 2,
                y0: 0,
                width: 1291,
                height: 968
            }
        );
    }

    #[test]
    fn integer_downsampling_averages_blocks_and_takes_the_lower_median_depth() {
        // 4×2 → 2×1: two 2×2 blocks.
        let rgb: Vec<u8> = (0..8u8).flat_map(|i| [i * 10, 1, 255]).collect();
        let crop = centre_crop(4, 2, 2, 1);
        let out = resample_rgb(&rgb, 4, 2, crop.into(), 2, 1);
        // Block 0: pixels 0, 1, 4, 5 → mean of 0, 10, 40, 50 = 25; block 1
        // the mean of 20, 30, 60, 70.
        assert_eq!(out, vec![25, 1, 255, 45, 1, 255]);
        let depth = [1.0, 0.0, 3.0, 3.0, 2.0, 5.0, 0.0, 0.0];
        let out = resample_depth(&depth, 4, 2, crop.into(), 2, 1);
        // Block 0 valid {1, 2, 5}: median 2. Block 1 valid {3, 3}: lower median 3.
        assert_eq!(out, vec![2.0, 3.0]);
        assert_eq!(
            resample_depth(&[0.0; 8], 4, 2, crop.into(), 2, 1),
            vec![0.0, 0.0]
        );
        // Same size is the identity; upsampling repeats the nearest pixel.
        let id = centre_crop(4, 2, 4, 2);
        assert_eq!(resample_rgb(&rgb, 4, 2, id.into(), 4, 2), rgb);
        assert_eq!(
            resample_depth(&depth, 4, 2, id.into(), 4, 2),
            depth.to_vec()
        );
        let up = resample_depth(&depth, 4, 2, id.into(), 8, 4);
        assert_eq!(&up[..8], &[1.0, 1.0, 0.0, 0.0, 3.0, 3.0, 3.0, 3.0]);
    }

    #[test]
    fn jpeg_and_png_inputs_read_as_rgb_and_depth_in_metres() {
        let dir = tempfile::tempdir().unwrap();
        let jpg = dir.path().join("c.jpg");
        image::RgbImage::from_pixel(8, 6, image::Rgb([200, 100, 50]))
            .save(&jpg)
            .unwrap();
        let (w, h, px) = read_any_rgb(&jpg).unwrap();
        assert_eq!((w, h, px.len()), (8, 6, 144));
        assert!(px
            .chunks(3)
            .all(|p| p[0].abs_diff(200) < 4 && p[2].abs_diff(50) < 4));
        let png = dir.path().join("d.png");
        let mut mm = vec![2500u16; 48];
        mm[5] = 0;
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(8, 6, mm)
            .unwrap()
            .save(&png)
            .unwrap();
        let (_, _, d, bad) = read_any_depth(&png, 1000.0, false).unwrap();
        assert_eq!((d[0], d[5], bad), (2.5, 0.0, 0));
        // An 8-bit depth image and a NaN in an EXR are errors naming the file.
        let e = read_any_depth(&jpg, 1000.0, false).unwrap_err().to_string();
        assert!(e.contains("c.jpg") && e.contains("16-bit"), "{e}");
        let exr = dir.path().join("d.exr");
        let mut m = vec![1.0f32; 48];
        m[9] = f32::NAN;
        write_atomic(&exr, &encode_depth_exr(&exr, 8, 6, &m).unwrap()).unwrap();
        let e = read_any_depth(&exr, 1.0, false).unwrap_err().to_string();
        assert!(e.contains("d.exr") && e.contains("x=1, y=1"), "{e}");
        let (_, _, d, bad) = read_any_depth(&exr, 1.0, true).unwrap();
        assert_eq!((d[9], d[8], bad), (0.0, 1.0, 1));
    }

    #[test]
    fn names_sort_by_their_numbers_and_lost_poses_are_kept_apart() {
        let mut v = vec![
            "10.jpg",
            "2.jpg",
            "0.jpg",
            "1.jpg",
            "frame-011.png",
            "frame-9.png",
            "01.jpg",
        ];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            [
                "0.jpg",
                "01.jpg",
                "1.jpg",
                "2.jpg",
                "10.jpg",
                "frame-9.png",
                "frame-011.png"
            ]
        );
        assert_eq!(natural_cmp("a", "a"), std::cmp::Ordering::Equal);
        assert_eq!(natural_cmp("a1b", "a1c"), std::cmp::Ordering::Less);
        // ScanNet marks a lost frame with a matrix of -inf; a TUM line with
        // a finite stamp and non-finite pose is lost as well.
        let p = Path::new("pose.txt");
        let lost =
            "-inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf -inf\n";
        assert_eq!(parse_trajectory(p, lost).unwrap()[0].camera_to_world, None);
        let t = parse_trajectory(p, "1.5 nan nan nan nan nan nan nan\n").unwrap();
        assert_eq!((t[0].timestamp, t[0].camera_to_world), (Some(1.5), None));
        // Partly non-finite is an error, not a lost pose.
        let e = parse_trajectory(p, "1 0 0 0 0 1 0 0 0 0 1 inf\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not finite"), "{e}");
        // Interpolation does not cross a lost pose.
        let traj = [
            TrajectoryPose {
                timestamp: Some(1.0),
                camera_to_world: Some(Isometry3::identity()),
            },
            TrajectoryPose {
                timestamp: Some(1.1),
                camera_to_world: None,
            },
        ];
        assert!(interpolate_pose(&traj, 1.05, 1.0).is_none());
        assert!(interpolate_pose(&traj, 1.1, 1.0).is_none());
        // associate.py pairs strictly closer than the limit.
        assert_eq!(associate(&[1.0], &[1.25], 0.25), vec![]);
        assert_eq!(associate(&[1.0], &[1.2], 0.25), vec![(0, 0)]);
    }

    #[test]
    fn a_depth_map_of_another_size_follows_the_colour_crop() {
        // ScanNet: colour 1296×968 (cropped to 1291 wide), depth 640×480.
        let crop = centre_crop(1296, 968, 320, 240);
        let win = crop.carried((1296, 968), (640, 480));
        assert!((win.x0 - 2.0 * 640.0 / 1296.0).abs() < 1e-12);
        assert!((win.width - 1291.0 * 640.0 / 1296.0).abs() < 1e-12);
        // Each output pixel's depth footprint covers the same part of the
        // view as its colour footprint, to within a depth pixel.
        let c = footprints(f64::from(crop.x0), f64::from(crop.width), 320, 1296);
        let d = footprints(win.x0, win.width, 320, 640);
        for (i, (a, b)) in c.iter().zip(&d).enumerate() {
            let ca = 0.5 * (a.0 + a.1) as f64 / 1296.0;
            let cb = 0.5 * (b.0 + b.1) as f64 / 640.0;
            assert!((ca - cb).abs() < 1.0 / 640.0, "column {i}: {a:?} {b:?}");
        }
    }

    #[test]
    fn saturated_16_bit_depth_is_no_measurement() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("d.png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 1, vec![u16::MAX, 1000])
            .unwrap()
            .save(&png)
            .unwrap();
        let (_, _, d, _) = read_any_depth(&png, 1000.0, false).unwrap();
        assert_eq!(d, vec![0.0, 1.0]);
        // A tiny scale divides in f64: 0 stays 0 (no NaN), and a depth past
        // f32's range is an error naming the pixel.
        let e = read_any_depth(&png, 1e-40, false).unwrap_err().to_string();
        assert!(e.contains("x=1, y=0") && e.contains("inf"), "{e}");
        let (_, _, d, bad) = read_any_depth(&png, 1e-40, true).unwrap();
        assert_eq!((d, bad), (vec![0.0, 0.0], 1));
    }

    proptest! {
        /// Footprints tile the span: each starts where the one before ends,
        /// and with whole pixels their boundaries are the exact
        /// `ceil(x0 + i·len/out − 1/2)`.
        #[test]
        fn footprints_tile_the_span_exactly(n in 2u32..3000, out in 1u32..700, off in 0u32..50) {
            let off = off.min(n - 1);
            let len = n - off;
            let f = footprints(f64::from(off), f64::from(len), out, n);
            if len >= out {
                prop_assert_eq!(f[0].0, off as usize);
                prop_assert_eq!(f[f.len() - 1].1, n as usize);
                for (i, w) in f.windows(2).enumerate() {
                    prop_assert_eq!(w[0].1, w[1].0, "boundary {}", i + 1);
                    // Exact rational: the first j with 2j + 1 ≥ 2·off + 2·(i+1)·len/out.
                    let k = (i + 1) as u64;
                    let (o, l, m) = (u64::from(off), u64::from(len), u64::from(out));
                    let j = (0..=u64::from(n)).find(|&j| (2 * j + 1) * m >= 2 * o * m + 2 * k * l).unwrap();
                    prop_assert_eq!(w[0].1 as u64, j);
                }
            } else {
                prop_assert!(f.iter().all(|&(a, b)| b == a + 1 && b <= n as usize));
            }
        }
    }

    proptest! {
        /// A point projected with the input camera lands, in the output
        /// image, where the resampled intrinsics project it: the pixel
        /// mapping `u' = (u + 0.5 − x0)/s − 0.5` of the resampling.
        #[test]
        fn resampled_intrinsics_project_like_the_resampling(
            w in 200u32..2000, h in 200u32..2000,
            fx in 200.0f64..1500.0, fy in 200.0f64..1500.0,
            ox in -50.0f64..50.0, oy in -50.0f64..50.0,
            x in -1.0f64..1.0, y in -1.0f64..1.0, d in 0.5f64..5.0,
        ) {
            let k = [fx, fy, f64::from(w) / 2.0 - 0.5 + ox, f64::from(h) / 2.0 - 0.5 + oy];
            let crop = centre_crop(w, h, 320, 240);
            let out = resampled_intrinsics(k, crop, 320, 240);
            let (u, v) = (k[2] + fx * x / d, k[3] + fy * y / d);
            let sx = f64::from(crop.width) / 320.0;
            let sy = f64::from(crop.height) / 240.0;
            let (u2, v2) = ((u + 0.5 - f64::from(crop.x0)) / sx - 0.5, (v + 0.5 - f64::from(crop.y0)) / sy - 0.5);
            prop_assert!((out.cx + out.fx * x / d - u2).abs() < 1e-9);
            prop_assert!((out.cy + out.fy * y / d - v2).abs() < 1e-9);
            // Every output pixel has a non-empty footprint inside the crop.
            for (a, b) in footprints(f64::from(crop.x0), f64::from(crop.width), 320, w) {
                prop_assert!(a < b && a >= crop.x0 as usize && b <= (crop.x0 + crop.width) as usize);
            }
        }
    }

    /// TUM RGB-D's freiburg1 RGB camera (its published `d0…d4`).
    const FR1: [f64; 5] = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633];

    /// A smooth test pattern over the ideal normalised image plane.
    fn pattern(x: f64, y: f64) -> f64 {
        127.5 + 100.0 * (12.0 * x + 1.0).sin() * (10.0 * y).cos()
    }

    /// The image a camera with intrinsics `k` and distortion `d` records of
    /// [`pattern`], and of the depth `2 + x·y`, at `w×h`.
    fn distorted_capture(k: [f64; 4], d: &Distortion, w: u32, h: u32) -> (Vec<u8>, Vec<f32>) {
        let (mut rgb, mut depth) = (Vec::new(), Vec::new());
        for v in 0..h {
            for u in 0..w {
                let xd = (f64::from(u) - k[2]) / k[0];
                let yd = (f64::from(v) - k[3]) / k[1];
                let (x, y) = d.undistort(xd, yd).unwrap();
                let c = pattern(x, y).round() as u8;
                rgb.extend_from_slice(&[c, 255 - c, 7]);
                depth.push((2.0 + x * y) as f32);
            }
        }
        (rgb, depth)
    }

    #[test]
    fn distortion_coefficients_are_checked() {
        assert_eq!(Distortion::new(&FR1).unwrap().coeffs[4], 1.1633);
        assert_eq!(
            Distortion::new(&[0.1, 0.0, 0.0, 0.0]).unwrap().coeffs[4..],
            [0.0; 4]
        );
        for bad in [&[0.1, 0.2, 0.3][..], &[0.0; 6], &[0.0; 9]] {
            let e = Distortion::new(bad).unwrap_err();
            assert!(e.contains("give 4"), "{e}");
        }
        let e = Distortion::new(&[0.1, f64::NAN, 0.0, 0.0]).unwrap_err();
        assert!(e.contains("NaN"), "{e}");
        assert!(Distortion::new(&[0.0; 8]).unwrap().is_identity());
        // freiburg1's lens is one to one over its 640×480 image; a strong
        // barrel of the wrong sign folds over before the corners.
        let k = [517.3, 516.5, 318.6, 255.3];
        Distortion::new(&FR1)
            .unwrap()
            .check_one_to_one(k, 640, 480)
            .unwrap();
        let e = Distortion::new(&[-2.0, 0.0, 0.0, 0.0])
            .unwrap()
            .check_one_to_one(k, 640, 480)
            .unwrap_err();
        assert!(
            e.contains("folds over") && e.contains("k1,k2,p1,p2[,k3"),
            "{e}"
        );
        // Tangential terms this strong fold the image over though the
        // radial part alone is one to one; a rational model whose
        // denominator reaches zero inside the image folds too.
        let check = |c: &[f64]| Distortion::new(c).unwrap().check_one_to_one(k, 640, 480);
        let e = check(&[0.1, 0.02, 0.5, 0.5]).unwrap_err();
        assert!(e.contains("Jacobian") && e.contains("pixel ("), "{e}");
        check(&[0.1, 0.02, 0.0, 0.0]).unwrap();
        check(&[0.1, 0.02, 0.01, -0.01]).unwrap();
        let e = check(&[0.0, 0.0, 0.0, 0.0, 0.0, -3.0, 0.0, 0.0]).unwrap_err();
        assert!(e.contains("folds over"), "{e}");
    }

    #[test]
    fn no_distortion_leaves_the_images_as_they_are() {
        let (w, h) = (7, 5);
        let rgb: Vec<u8> = (0..3 * w * h).map(|i| (i * 37 % 256) as u8).collect();
        let depth: Vec<f32> = (0..w * h).map(|i| i as f32 * 0.25).collect();
        let (k, d) = ([6.0, 6.0, 3.0, 2.0], Distortion::new(&[0.0; 4]).unwrap());
        assert_eq!(undistort_rgb(&rgb, w, h, k, &d), rgb);
        assert_eq!(undistort_depth(&depth, w, h, k, &d), depth);
    }

    #[test]
    fn undistortion_recovers_what_the_ideal_camera_sees() {
        let (w, h) = (320, 240);
        let k = [258.6, 258.3, 159.1, 127.4];
        let d = Distortion::new(&FR1).unwrap();
        let (rgb, depth) = distorted_capture(k, &d, w, h);
        let (rgb_u, depth_u) = (
            undistort_rgb(&rgb, w, h, k, &d),
            undistort_depth(&depth, w, h, k, &d),
        );
        let (mut worst, mut worst_raw, mut worst_depth, mut inside) = (0.0f64, 0.0f64, 0.0f64, 0);
        for v in 0..h {
            for u in 0..w {
                let (x, y) = ((f64::from(u) - k[2]) / k[0], (f64::from(v) - k[3]) / k[1]);
                let (xd, yd) = d.distort(x, y);
                let (ud, vd) = (k[0] * xd + k[2], k[1] * yd + k[3]);
                let i = (v * w + u) as usize;
                if !(1.0..f64::from(w) - 2.0).contains(&ud)
                    || !(1.0..f64::from(h) - 2.0).contains(&vd)
                {
                    continue;
                }
                inside += 1;
                let want = pattern(x, y);
                worst = worst.max((f64::from(rgb_u[3 * i]) - want).abs());
                worst = worst.max((f64::from(rgb_u[3 * i + 1]) - (255.0 - want.round())).abs());
                assert_eq!(rgb_u[3 * i + 2], 7);
                worst_raw = worst_raw.max((f64::from(rgb[3 * i]) - want).abs());
                worst_depth = worst_depth.max((f64::from(depth_u[i]) - (2.0 + x * y)).abs());
            }
        }
        assert!(inside > 60_000, "{inside} pixels inside");
        // Bilinear sampling and rounding, against tens of levels of
        // displacement without the correction (about 20).
        assert!(worst <= 2.0, "undistorted: {worst} levels off");
        assert!(worst_raw > 10.0, "distorted: {worst_raw} levels off");
        // Nearest sample: at most ~0.7 px of a gradient below 0.003 m/px.
        assert!(worst_depth < 3e-3, "depth {worst_depth} m off");
    }

    proptest! {
        #[test]
        fn undistort_inverts_distort(
            k1 in -0.3f64..0.3, k2 in -0.1f64..0.1, p1 in -0.005f64..0.005,
            p2 in -0.005f64..0.005, k3 in -0.05f64..0.05,
            x in -0.6f64..0.6, y in -0.45f64..0.45,
        ) {
            let d = Distortion::new(&[k1, k2, p1, p2, k3]).unwrap();
            let (xd, yd) = d.distort(x, y);
            let (ux, uy) = d.undistort(xd, yd).unwrap();
            prop_assert!((ux - x).abs() < 1e-9 && (uy - y).abs() < 1e-9, "{ux} {uy}");
        }
    }
}
