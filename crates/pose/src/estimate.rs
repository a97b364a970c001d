//! The pipeline: back-projection, outlier removal, RANSAC, Umeyama, world pose.

use motfront::io::u16_to_nocs;
use motfront::{Camera, Class, Detection, Mask, Pose};
use nalgebra::{Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::outlier::{remove_outliers_paired, OutlierConfig};
use crate::ransac::{search, RansacConfig};
use crate::symmetry::{Symmetry, SymmetryTable};
use crate::umeyama::{check_pairs, check_up, fit_subset};
use crate::{Error, Result};

/// Where the NOCS values of the masked pixels come from.
#[derive(Clone, Copy, Debug)]
pub enum NocsSource<'a> {
    /// Predicted values over the mask's box, row-major, `[x, y, z]` in
    /// [−0.5, 0.5] (as in [`motfront::Detection::nocs`]).
    Patch(&'a [[f32; 3]]),
    /// A whole-frame 16-bit NOCS image, `3·w·h` values, decoded with
    /// [`motfront::io::u16_to_nocs`] (as in [`motfront::io::FrameImages::nocs`]).
    FrameU16(&'a [u16]),
}

/// One detection's inputs.
#[derive(Clone, Copy, Debug)]
pub struct PoseInput<'a> {
    /// The frame's depth map, metres, row-major `w·h` (0: no measurement).
    pub depth: &'a [f32],
    /// The detection's mask over its box.
    pub mask: &'a Mask,
    /// NOCS values of the masked pixels.
    pub nocs: NocsSource<'a>,
    /// The frame's camera (intrinsics and camera-to-world).
    pub camera: Camera,
    /// The detection's class (selects the symmetry).
    pub class: Class,
}

impl<'a> PoseInput<'a> {
    /// The input of a [`Detection`] with a mask and a NOCS patch, in a
    /// frame with depth map `depth` seen by `camera`.
    ///
    /// Errors: [`Error::BadInput`] when the detection lacks its mask or its
    /// NOCS patch.
    pub fn from_detection(det: &'a Detection, depth: &'a [f32], camera: Camera) -> Result<Self> {
        let mask = det
            .mask
            .as_ref()
            .ok_or_else(|| Error::bad_input("detection.mask", "the detection has no mask"))?;
        let nocs = det
            .nocs
            .as_deref()
            .ok_or_else(|| Error::bad_input("detection.nocs", "the detection has no NOCS patch"))?;
        Ok(Self {
            depth,
            mask,
            nocs: NocsSource::Patch(nocs),
            camera,
            class: det.class,
        })
    }
}

/// Pipeline parameters; the defaults are the paper's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseConfig {
    /// Statistical outlier removal; `None` skips it. Default
    /// [`OutlierConfig::default`] (k = 20, std ratio 2).
    pub outliers: Option<OutlierConfig>,
    /// RANSAC; `None` fits Umeyama on all remaining points (no inlier
    /// check: the ratio is then reported as 1). Default
    /// [`RansacConfig::default`].
    pub ransac: Option<RansacConfig>,
    /// Per-class symmetry. Default [`SymmetryTable::default`] (tables
    /// 2-fold about NOCS Y).
    pub symmetry: SymmetryTable,
    /// Keep every object upright: the rotation maps NOCS +Y onto the
    /// world's +Z, leaving only the yaw free ([`crate::umeyama_upright`]).
    /// Right for furniture in a Z-up world (the MOTFront convention,
    /// `docs/dataset-format.md`); wrong for a world frame that is not
    /// gravity-aligned or for objects that tip over. [`estimate`] reads it
    /// (it knows the camera); [`fit_correspondences`] is always free and
    /// [`fit_correspondences_upright`] always constrained. Default false:
    /// the paper's free 7-DoF fit.
    pub upright: bool,
}

impl Default for PoseConfig {
    fn default() -> Self {
        Self {
            outliers: Some(OutlierConfig::default()),
            ransac: Some(RansacConfig::default()),
            symmetry: SymmetryTable::default(),
            upright: false,
        }
    }
}

impl PoseConfig {
    /// The world's up (+Z) in `camera`'s frame when [`Self::upright`] is
    /// set: the `up` of [`fit_correspondences_upright`] for points in that
    /// camera's frame.
    pub fn up_in_camera(&self, camera: &Camera) -> Option<Unit<Vector3<f64>>> {
        self.upright
            .then(|| Unit::new_normalize(camera.cam_to_world.rotation.inverse() * Vector3::z()))
    }
}

/// Paired points of one detection: pixel, NOCS point and camera point.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Correspondences {
    /// Index of each pair's pixel in the mask box, row-major
    /// (`row · mask.width + col`); the same index addresses a NOCS patch.
    pub pixels: Vec<usize>,
    /// NOCS coordinates `P_n`.
    pub nocs: Vec<Point3<f64>>,
    /// Camera-frame points `P_o` (OpenGL axes, metres).
    pub observed: Vec<Point3<f64>>,
}

impl Correspondences {
    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.nocs.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.nocs.is_empty()
    }

    /// At most `max` of the pairs, evenly spaced (every
    /// `⌈len / max⌉`-th, from the first); all of them when there are no
    /// more than `max`. `mot track --detections model` fits at most
    /// [`FIT_PAIRS`] of them.
    pub fn thinned(&self, max: usize) -> Self {
        let step = self.len().div_ceil(max.max(1)).max(1);
        let every = |v: &[Point3<f64>]| v.iter().step_by(step).copied().collect();
        Self {
            pixels: self.pixels.iter().step_by(step).copied().collect(),
            nocs: every(&self.nocs),
            observed: every(&self.observed),
        }
    }
}

/// The most pairs ([`Correspondences::thinned`]) that `mot track
/// --detections model` fits per detection: the k-NN outlier filter
/// dominates the cost on large masks.
pub const FIT_PAIRS: usize = 2000;

/// A detection's pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseEstimate {
    /// NOCS-to-camera similarity.
    pub camera: Pose,
    /// NOCS-to-world similarity (`cam_to_world ∘ camera`).
    pub world: Pose,
    /// Inliers over the pairs left after outlier removal (1 without RANSAC).
    pub inlier_ratio: f64,
    /// The back-projected pairs (before outlier removal).
    pub correspondences: Correspondences,
    /// Indices into `correspondences` of the pairs the final fit used:
    /// the mask for the differentiable path ([`crate::diff`]).
    pub inliers: Vec<usize>,
    /// The class's symmetry.
    pub symmetry: Symmetry,
}

impl PoseEstimate {
    /// The world poses equivalent under the class's symmetry, `world` first.
    pub fn equivalent_world_poses(&self) -> Vec<Pose> {
        self.symmetry.equivalents(&self.world)
    }

    /// The camera poses equivalent under the class's symmetry, `camera` first.
    pub fn equivalent_camera_poses(&self) -> Vec<Pose> {
        self.symmetry.equivalents(&self.camera)
    }

    /// World Euler angles `(rx, ry, rz)`, `R = Rz·Ry·Rx` (see
    /// [`Pose::euler_xyz`]).
    pub fn euler_xyz(&self) -> Vector3<f64> {
        self.world.euler_xyz()
    }

    /// World rotation as `[w, x, y, z]`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        self.world.quaternion_wxyz()
    }
}

/// Back-projects the masked pixels with a valid depth (finite, > 0) and a
/// finite NOCS value, with motfront's conventions
/// ([`motfront::Intrinsics::unproject`]: OpenGL camera axes, `d = −z`).
///
/// Errors: [`Error::BadInput`] when buffer sizes disagree with the camera
/// or the mask, or the mask's box leaves the image.
pub fn backproject(input: &PoseInput<'_>) -> Result<Correspondences> {
    let k = &input.camera.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    if input.depth.len() != w * h {
        return Err(Error::bad_input(
            "depth",
            format!(
                "{} values, the {w}x{h} camera needs {}",
                input.depth.len(),
                w * h
            ),
        ));
    }
    let m = input.mask;
    let (mw, mh) = (m.width as usize, m.height as usize);
    if m.data.len() != mw * mh {
        return Err(Error::bad_input(
            "mask.data",
            format!("{} values for a {mw}x{mh} box", m.data.len()),
        ));
    }
    if m.x0 as usize + mw > w || m.y0 as usize + mh > h {
        return Err(Error::bad_input(
            "mask",
            format!(
                "box x0={} y0={} {mw}x{mh} leaves the {w}x{h} image",
                m.x0, m.y0
            ),
        ));
    }
    match input.nocs {
        NocsSource::Patch(p) if p.len() != mw * mh => {
            return Err(Error::bad_input(
                "nocs",
                format!(
                    "patch has {} values, the {mw}x{mh} mask box needs {}",
                    p.len(),
                    mw * mh
                ),
            ));
        }
        NocsSource::FrameU16(f) if f.len() != 3 * w * h => {
            return Err(Error::bad_input(
                "nocs",
                format!(
                    "frame has {} values, {w}x{h}x3 needs {}",
                    f.len(),
                    3 * w * h
                ),
            ));
        }
        _ => {}
    }
    let count = m.data.iter().filter(|&&b| b).count();
    let mut out = Correspondences {
        pixels: Vec::with_capacity(count),
        nocs: Vec::with_capacity(count),
        observed: Vec::with_capacity(count),
    };
    for row in 0..mh {
        let v = m.y0 as usize + row;
        for col in 0..mw {
            let pi = row * mw + col;
            if !m.data[pi] {
                continue;
            }
            let u = m.x0 as usize + col;
            let d = f64::from(input.depth[v * w + u]);
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let n = match input.nocs {
                NocsSource::Patch(p) => {
                    let [x, y, z] = p[pi];
                    Point3::new(f64::from(x), f64::from(y), f64::from(z))
                }
                NocsSource::FrameU16(f) => {
                    let o = 3 * (v * w + u);
                    Point3::new(
                        u16_to_nocs(f[o]),
                        u16_to_nocs(f[o + 1]),
                        u16_to_nocs(f[o + 2]),
                    )
                }
            };
            if !n.coords.iter().all(|c| c.is_finite()) {
                continue;
            }
            out.pixels.push(pi);
            out.nocs.push(n);
            out.observed.push(k.unproject(u as f64, v as f64, d));
        }
    }
    Ok(out)
}

/// The NOCS-to-camera fit of paired points with the pipeline's robust
/// steps (outlier removal, then RANSAC or a plain fit). Returns the
/// similarity, the indices of the pairs it was fitted on, and the inlier
/// ratio.
pub fn fit_correspondences(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    cfg: &PoseConfig,
) -> Result<(Pose, Vec<usize>, f64)> {
    fit_impl(nocs, observed, None, cfg)
}

/// [`fit_correspondences`] with the rotation kept upright: NOCS +Y along
/// `up`, a unit vector in the observed points' frame
/// ([`PoseConfig::up_in_camera`] for camera-frame points). Outlier
/// removal, RANSAC hypotheses and refits all use
/// [`crate::umeyama_upright`].
///
/// Errors: as [`fit_correspondences`], [`Error::BadInput`] when `up` is
/// not a finite unit vector, and [`Error::NoUprightRotation`].
pub fn fit_correspondences_upright(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    up: &Unit<Vector3<f64>>,
    cfg: &PoseConfig,
) -> Result<(Pose, Vec<usize>, f64)> {
    check_up(up)?;
    fit_impl(nocs, observed, Some(up), cfg)
}

fn fit_impl(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    up: Option<&Unit<Vector3<f64>>>,
    cfg: &PoseConfig,
) -> Result<(Pose, Vec<usize>, f64)> {
    check_pairs(nocs, observed)?;
    let kept: Vec<usize> = match &cfg.outliers {
        Some(o) => remove_outliers_paired(nocs, observed, o)?,
        None => (0..nocs.len()).collect(),
    };
    match &cfg.ransac {
        Some(r) => {
            let sub_n: Vec<_> = kept.iter().map(|&i| nocs[i]).collect();
            let sub_o: Vec<_> = kept.iter().map(|&i| observed[i]).collect();
            let res = search(&sub_n, &sub_o, r, up)?;
            let inliers = res.inliers.iter().map(|&j| kept[j]).collect();
            Ok((res.model.to_pose(), inliers, res.inlier_ratio))
        }
        None => {
            let m = fit_subset(nocs, observed, &kept, up)?;
            Ok((m.to_pose(), kept, 1.0))
        }
    }
}

/// The fit [`estimate`] runs on camera-frame pairs seen by `camera`:
/// [`fit_correspondences_upright`] about the world's up
/// ([`PoseConfig::up_in_camera`]) when [`PoseConfig::upright`] is set,
/// else [`fit_correspondences`].
pub fn fit_for_camera(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    camera: &Camera,
    cfg: &PoseConfig,
) -> Result<(Pose, Vec<usize>, f64)> {
    match cfg.up_in_camera(camera) {
        Some(up) => fit_correspondences_upright(nocs, observed, &up, cfg),
        None => fit_correspondences(nocs, observed, cfg),
    }
}

/// [`fit_for_camera`], and when RANSAC finds too few agreeing pairs
/// ([`Error::NoPose`]: noisy predicted NOCS), the same fit without RANSAC
/// on every pair that survives the outlier removal. Returns the
/// camera-frame pose and whether it took that fallback. This is how `mot
/// track --detections model` poses the detector's output.
///
/// Errors: those of [`fit_for_camera`] other than [`Error::NoPose`], and
/// those of the fallback fit.
pub fn fit_with_fallback(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    camera: &Camera,
    cfg: &PoseConfig,
) -> Result<(Pose, bool)> {
    fit_with_fallback_kept(nocs, observed, camera, cfg).map(|(p, fell_back, _)| (p, fell_back))
}

/// [`fit_with_fallback`], also returning the indices of the pairs that
/// survive the statistical outlier removal (all of them without
/// [`PoseConfig::outliers`]). The removal runs once, for the RANSAC fit
/// and its fallback alike; the pose is the one [`fit_with_fallback`]
/// gives (tested equal).
pub fn fit_with_fallback_kept(
    nocs: &[Point3<f64>],
    observed: &[Point3<f64>],
    camera: &Camera,
    cfg: &PoseConfig,
) -> Result<(Pose, bool, Vec<usize>)> {
    check_pairs(nocs, observed)?;
    let kept: Vec<usize> = match &cfg.outliers {
        Some(o) => remove_outliers_paired(nocs, observed, o)?,
        None => (0..nocs.len()).collect(),
    };
    let sub_n: Vec<_> = kept.iter().map(|&i| nocs[i]).collect();
    let sub_o: Vec<_> = kept.iter().map(|&i| observed[i]).collect();
    let once = PoseConfig {
        outliers: None,
        ..cfg.clone()
    };
    match fit_for_camera(&sub_n, &sub_o, camera, &once) {
        Ok((p, _, _)) => Ok((p, false, kept)),
        Err(Error::NoPose { .. }) => {
            let loose = PoseConfig {
                ransac: None,
                ..once
            };
            let (p, _, _) = fit_for_camera(&sub_n, &sub_o, camera, &loose)?;
            Ok((p, true, kept))
        }
        Err(e) => Err(e),
    }
}

/// Estimates one detection's pose: [`backproject`], outlier removal on
/// both clouds (pairs kept together), RANSAC with Umeyama, the world pose
/// through the camera-to-world transform, and the class's symmetry.
///
/// Errors: [`Error::BadInput`] on inconsistent buffers,
/// [`Error::BadConfig`] on invalid parameters, [`Error::NoPose`] when
/// too few pairs agree, and the typed degeneracy errors
/// ([`Error::TooFewPoints`], [`Error::ZeroVariance`],
/// [`Error::Collinear`], [`Error::AmbiguousRotation`]).
pub fn estimate(input: &PoseInput<'_>, cfg: &PoseConfig) -> Result<PoseEstimate> {
    let correspondences = backproject(input)?;
    let (camera, inliers, inlier_ratio) = fit_for_camera(
        &correspondences.nocs,
        &correspondences.observed,
        &input.camera,
        cfg,
    )?;
    let world = camera.transformed_by(&input.camera.cam_to_world);
    Ok(PoseEstimate {
        camera,
        world,
        inlier_ratio,
        correspondences,
        inliers,
        symmetry: cfg.symmetry.get(input.class),
    })
}

/// The ground-truth mask of instance `instance_id` in a whole-frame
/// instance image (`w·h` ids, row-major), cropped to its bounding box.
/// `None` when the instance has no pixel or the image size is wrong.
pub fn instance_mask(instance: &[u16], width: u32, height: u32, instance_id: u16) -> Option<Mask> {
    let (w, h) = (width as usize, height as usize);
    if instance.len() != w * h || instance_id == 0 {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (i, &id) in instance.iter().enumerate() {
        if id == instance_id {
            let (x, y) = (i % w, i / w);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x + 1);
            y1 = y1.max(y + 1);
        }
    }
    if x0 == usize::MAX {
        return None;
    }
    let (mw, mh) = (x1 - x0, y1 - y0);
    let mut data = Vec::with_capacity(mw * mh);
    for y in y0..y1 {
        data.extend(
            instance[y * w + x0..y * w + x1]
                .iter()
                .map(|&id| id == instance_id),
        );
    }
    Some(Mask {
        x0: x0 as u32,
        y0: y0 as u32,
        width: mw as u32,
        height: mh as u32,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use motfront::Intrinsics;

    #[test]
    fn thinning_keeps_evenly_spaced_pairs_together() {
        let p = |i: usize| Point3::new(i as f64, 0.0, 0.0);
        let c = Correspondences {
            pixels: (0..10).collect(),
            nocs: (0..10).map(p).collect(),
            observed: (0..10).map(|i| p(100 + i)).collect(),
        };
        // 10 pairs, at most 4: every 3rd.
        let t = c.thinned(4);
        assert_eq!(t.pixels, vec![0, 3, 6, 9]);
        assert_eq!(t.nocs, [0, 3, 6, 9].map(p).to_vec());
        assert_eq!(t.observed, [100, 103, 106, 109].map(p).to_vec());
        assert_eq!(c.thinned(10), c);
        assert_eq!(c.thinned(0).len(), 1);
        assert!(Correspondences::default().thinned(4).is_empty());
    }

    #[test]
    fn backprojection_follows_motfront_conventions() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 1.5,
            cy: 1.5,
            width: 4,
            height: 4,
        };
        let mut depth = vec![0.0f32; 16];
        depth[5] = 2.0; // (u, v) = (1, 1)
        depth[6] = f32::NAN; // ignored
        depth[10] = 1.0; // (2, 2)
        let mask = Mask {
            x0: 1,
            y0: 1,
            width: 2,
            height: 2,
            data: vec![true, true, false, true],
        };
        let patch = [[0.1, 0.2, 0.3], [0.0; 3], [0.0; 3], [-0.1, -0.2, -0.3]];
        let cam = Camera {
            intrinsics: k,
            cam_to_world: nalgebra::Isometry3::identity(),
        };
        let inp = PoseInput {
            depth: &depth,
            mask: &mask,
            nocs: NocsSource::Patch(&patch),
            camera: cam,
            class: Class::Chair,
        };
        let c = backproject(&inp).unwrap();
        assert_eq!(c.pixels, vec![0, 3]);
        assert_eq!(c.observed[0], k.unproject(1.0, 1.0, 2.0));
        assert_eq!(c.observed[1], Point3::new(0.005, -0.005, -1.0));
        assert!((c.nocs[1] - Point3::new(-0.1, -0.2, -0.3)).norm() < 1e-7);

        let bad = PoseInput {
            depth: &depth[1..],
            ..inp
        };
        assert!(matches!(
            backproject(&bad),
            Err(Error::BadInput { field: "depth", .. })
        ));
        let bad = PoseInput {
            nocs: NocsSource::Patch(&patch[1..]),
            ..inp
        };
        assert!(matches!(
            backproject(&bad),
            Err(Error::BadInput { field: "nocs", .. })
        ));
        let off = Mask {
            x0: 3,
            ..mask.clone()
        };
        let bad = PoseInput { mask: &off, ..inp };
        assert!(matches!(
            backproject(&bad),
            Err(Error::BadInput { field: "mask", .. })
        ));
        let frame = [0u16; 3 * 16];
        let bad = PoseInput {
            nocs: NocsSource::FrameU16(&frame[1..]),
            ..inp
        };
        assert!(matches!(
            backproject(&bad),
            Err(Error::BadInput { field: "nocs", .. })
        ));
        // Two points are too few for any pose.
        assert!(matches!(
            estimate(&inp, &PoseConfig::default()),
            Err(Error::TooFewPoints { got: 2, .. })
        ));
    }

    #[test]
    fn instance_mask_crops_to_the_box() {
        let ids = [0, 0, 0, 0, 0, 3, 3, 0, 0, 0, 3, 0u16];
        let m = instance_mask(&ids, 4, 3, 3).unwrap();
        assert_eq!((m.x0, m.y0, m.width, m.height), (1, 1, 2, 2));
        assert_eq!(m.data, vec![true, true, false, true]);
        assert!(instance_mask(&ids, 4, 3, 5).is_none());
        assert!(instance_mask(&ids, 5, 3, 3).is_none());
    }
}
