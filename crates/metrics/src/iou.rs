//! 3D IoU: of voxel grids, of axis-aligned boxes and of oriented boxes, and
//! per-class aggregation.

use std::collections::BTreeMap;

use motfront::{Class, ObjectState, Pose, VoxelGrid, VOXEL_RES};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Number of voxels in a grid, `32³`.
pub const GRID_LEN: usize = VOXEL_RES * VOXEL_RES * VOXEL_RES;

/// Occupancy threshold on probabilities: a voxel is occupied iff `p ≥ 0.5`.
pub const VOXEL_THRESHOLD: f32 = 0.5;

/// IoU of two 32³ probability grids ([`VoxelGrid`] order), each thresholded
/// at [`VOXEL_THRESHOLD`]. `None` when both are empty.
///
/// ```
/// let mut a = vec![0.0f32; metrics::iou::GRID_LEN];
/// let mut b = a.clone();
/// a[..4].fill(0.9);
/// b[2..6].fill(0.7);
/// assert_eq!(metrics::iou::voxel_iou(&a, &b).unwrap(), Some(2.0 / 6.0));
/// ```
pub fn voxel_iou(a: &[f32], b: &[f32]) -> Result<Option<f64>> {
    for (what, g) in [("first voxel grid", a), ("second voxel grid", b)] {
        if g.len() != GRID_LEN {
            return Err(Error::Shape {
                what,
                message: format!("{} values, expected 32³ = {GRID_LEN}", g.len()),
            });
        }
    }
    let (mut inter, mut union) = (0u32, 0u32);
    for (&p, &q) in a.iter().zip(b) {
        let (x, y) = (p >= VOXEL_THRESHOLD, q >= VOXEL_THRESHOLD);
        inter += u32::from(x && y);
        union += u32::from(x || y);
    }
    Ok((union > 0).then(|| f64::from(inter) / f64::from(union)))
}

/// IoU of a predicted probability grid and a ground-truth grid.
pub fn voxel_iou_gt(pred: &[f32], gt: &VoxelGrid) -> Result<Option<f64>> {
    let g: Vec<f32> = gt.data.iter().map(|&v| f32::from(v)).collect();
    voxel_iou(pred, &g)
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    /// Minimum corner.
    pub min: [f64; 3],
    /// Maximum corner.
    pub max: [f64; 3],
}

impl Aabb {
    /// Volume (0 for an inverted box).
    pub fn volume(&self) -> f64 {
        (0..3)
            .map(|k| (self.max[k] - self.min[k]).max(0.0))
            .product()
    }
}

/// IoU of two axis-aligned boxes; `None` when both have zero volume.
///
/// ```
/// use metrics::iou::{aabb_iou, Aabb};
/// let a = Aabb { min: [0.0; 3], max: [2.0, 1.0, 1.0] };
/// let b = Aabb { min: [1.0, 0.0, 0.0], max: [3.0, 1.0, 1.0] };
/// assert_eq!(aabb_iou(&a, &b), Some(1.0 / 3.0));
/// ```
pub fn aabb_iou(a: &Aabb, b: &Aabb) -> Option<f64> {
    let inter: f64 = (0..3)
        .map(|k| (a.max[k].min(b.max[k]) - a.min[k].max(b.min[k])).max(0.0))
        .product();
    let union = a.volume() + b.volume() - inter;
    (union > 0.0).then(|| inter / union)
}

/// An oriented box: centre, rotation of its local axes and full side lengths
/// along them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientedBox {
    /// Centre.
    pub center: Vector3<f64>,
    /// Local-to-world rotation.
    pub rotation: UnitQuaternion<f64>,
    /// Side lengths along the local x, y, z axes.
    pub extent: Vector3<f64>,
}

impl OrientedBox {
    /// The box of an object pose with a NOCS-space extent (sides scaled by
    /// the pose's scale).
    pub fn from_pose(pose: &Pose, nocs_extent: [f64; 3]) -> Self {
        Self {
            center: pose.translation,
            rotation: pose.rotation,
            extent: Vector3::from(nocs_extent) * pose.scale,
        }
    }

    /// The annotated box of a ground-truth object state.
    pub fn from_object_state(s: &ObjectState) -> Self {
        let pose = s.pose();
        Self {
            center: pose.translation,
            rotation: pose.rotation,
            extent: Vector3::from(s.extent),
        }
    }

    /// Volume.
    pub fn volume(&self) -> f64 {
        self.extent.iter().map(|v| v.max(0.0)).product()
    }

    /// Its axis-aligned bounding box.
    pub fn aabb(&self) -> Aabb {
        let r = self.rotation.to_rotation_matrix();
        let h = self.extent * 0.5;
        let half = r.matrix().abs() * h;
        let min = self.center - half;
        let max = self.center + half;
        Aabb {
            min: min.into(),
            max: max.into(),
        }
    }

    /// The 6 bounding planes as `(outward unit normal n, offset d)`, the box
    /// being `{x : n·x ≤ d}` for all of them.
    pub fn half_spaces(&self) -> [(Vector3<f64>, f64); 6] {
        let r = self.rotation.to_rotation_matrix();
        let mut out = [(Vector3::zeros(), 0.0); 6];
        for k in 0..3 {
            let axis: Vector3<f64> = r.matrix().column(k).into_owned();
            let h = 0.5 * self.extent[k];
            out[2 * k] = (axis, axis.dot(&self.center) + h);
            out[2 * k + 1] = (-axis, -axis.dot(&self.center) + h);
        }
        out
    }
}

/// Volume of the intersection of two oriented boxes, exact up to rounding.
///
/// The intersection is the convex polytope bounded by the 12 planes of both
/// boxes. Its vertices are the points where three of the planes meet and
/// that satisfy all 12 constraints; its volume is `Σ_f area(f)·dist(c, f)/3`
/// over its faces `f`, for any interior point `c`.
pub fn intersection_volume(a: &OrientedBox, b: &OrientedBox) -> f64 {
    // Cheap exits: disjoint bounding boxes.
    let (ba, bb) = (a.aabb(), b.aabb());
    if (0..3).any(|k| ba.max[k] <= bb.min[k] || bb.max[k] <= ba.min[k]) {
        return 0.0;
    }
    let scale = a
        .extent
        .max()
        .max(b.extent.max())
        .max(a.center.abs().max())
        .max(b.center.abs().max())
        .max(1e-300);
    let eps = 1e-9 * scale;
    let mut planes: Vec<(Vector3<f64>, f64)> = Vec::with_capacity(12);
    for p in a.half_spaces().into_iter().chain(b.half_spaces()) {
        // A plane shared by both boxes, facing the same way, bounds once.
        if !planes
            .iter()
            .any(|q| (q.0 - p.0).norm() < 1e-12 && (q.1 - p.1).abs() < eps)
        {
            planes.push(p);
        }
    }
    let inside = |x: &Vector3<f64>| planes.iter().all(|(n, d)| n.dot(x) <= d + eps);
    let mut verts: Vec<Vector3<f64>> = Vec::new();
    let np = planes.len();
    for i in 0..np {
        for j in i + 1..np {
            for k in j + 1..np {
                let m = Matrix3::from_rows(&[
                    planes[i].0.transpose(),
                    planes[j].0.transpose(),
                    planes[k].0.transpose(),
                ]);
                if m.determinant().abs() < 1e-12 {
                    continue;
                }
                let Some(inv) = m.try_inverse() else { continue };
                let x = inv * Vector3::new(planes[i].1, planes[j].1, planes[k].1);
                if inside(&x) && !verts.iter().any(|v| (v - x).norm() < eps) {
                    verts.push(x);
                }
            }
        }
    }
    if verts.len() < 4 {
        return 0.0;
    }
    let c = verts.iter().sum::<Vector3<f64>>() / verts.len() as f64;
    let mut vol = 0.0;
    for (n, d) in &planes {
        let on: Vec<&Vector3<f64>> = verts
            .iter()
            .filter(|v| (n.dot(v) - d).abs() <= eps)
            .collect();
        if on.len() < 3 {
            continue;
        }
        // In-plane basis, then order by angle around the face's mean.
        let u = if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = n.cross(&u).normalize();
        let e2 = n.cross(&e1);
        let m = on.iter().copied().sum::<Vector3<f64>>() / on.len() as f64;
        let mut pts: Vec<(f64, f64)> = on
            .iter()
            .map(|v| ((*v - m).dot(&e1), (*v - m).dot(&e2)))
            .collect();
        pts.sort_by(|p, q| p.1.atan2(p.0).total_cmp(&q.1.atan2(q.0)));
        let mut area2 = 0.0;
        for t in 0..pts.len() {
            let (p, q) = (pts[t], pts[(t + 1) % pts.len()]);
            area2 += p.0 * q.1 - q.0 * p.1;
        }
        let dist = d - n.dot(&c);
        vol += 0.5 * area2.abs() * dist.max(0.0) / 3.0;
    }
    vol
}

/// IoU of two oriented boxes; `None` when both have zero volume.
///
/// ```
/// use metrics::iou::{box_iou, OrientedBox};
/// use nalgebra::{UnitQuaternion, Vector3};
/// let a = OrientedBox { center: Vector3::zeros(), rotation: UnitQuaternion::identity(), extent: Vector3::new(2.0, 1.0, 1.0) };
/// let b = OrientedBox { center: Vector3::new(1.0, 0.0, 0.0), ..a };
/// assert!((box_iou(&a, &b).unwrap() - 1.0 / 3.0).abs() < 1e-12);
/// ```
pub fn box_iou(a: &OrientedBox, b: &OrientedBox) -> Option<f64> {
    let inter = intersection_volume(a, b);
    let union = a.volume() + b.volume() - inter;
    (union > 0.0).then(|| (inter / union).clamp(0.0, 1.0))
}

/// Per-class and overall means of IoU samples (or any score in [0, 1]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IouStats {
    sums: [f64; 7],
    counts: [u64; 7],
}

/// What [`IouStats::summary`] reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IouSummary {
    /// Mean over all samples (NaN, `null` in JSON, when there are none).
    pub overall: f64,
    /// Number of samples.
    pub count: u64,
    /// Mean and number of samples per class present.
    pub per_class: BTreeMap<String, (f64, u64)>,
}

impl IouStats {
    /// Adds one sample. `None` (an undefined IoU) is skipped.
    pub fn add(&mut self, class: Class, iou: Option<f64>) {
        if let Some(v) = iou.filter(|v| v.is_finite()) {
            self.sums[class.index()] += v;
            self.counts[class.index()] += 1;
        }
    }

    /// Adds all samples of another aggregator.
    pub fn merge(&mut self, o: &IouStats) {
        for k in 0..7 {
            self.sums[k] += o.sums[k];
            self.counts[k] += o.counts[k];
        }
    }

    /// Mean of one class, if it has samples.
    pub fn mean(&self, class: Class) -> Option<f64> {
        let n = self.counts[class.index()];
        (n > 0).then(|| self.sums[class.index()] / n as f64)
    }

    /// Mean over all samples of all classes, if any.
    pub fn overall(&self) -> Option<f64> {
        let n: u64 = self.counts.iter().sum();
        (n > 0).then(|| self.sums.iter().sum::<f64>() / n as f64)
    }

    /// Per class and overall.
    pub fn summary(&self) -> IouSummary {
        IouSummary {
            overall: self.overall().unwrap_or(f64::NAN),
            count: self.counts.iter().sum(),
            per_class: Class::ALL
                .iter()
                .filter_map(|&c| {
                    self.mean(c)
                        .map(|m| (c.name().to_string(), (m, self.counts[c.index()])))
                })
                .collect(),
        }
    }
}

/// What [`score_shapes`] measured: the 3D IoU of tracked reconstructions
/// against their objects' ground-truth grids.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShapeScores {
    /// IoU of each matched object's grid with its track's shape, per
    /// object class and overall (`count` = objects scored).
    pub iou: IouSummary,
    /// Ground-truth objects that could be scored (every object given).
    pub objects: u64,
    /// Objects no track is matched to: not in the mean.
    pub unmatched: u64,
    /// Objects whose matched track has no shape: not in the mean.
    pub without_shape: u64,
}

impl ShapeScores {
    /// One line: the mean and what it counts.
    pub fn line(&self) -> String {
        let mean = if self.iou.count > 0 {
            format!("{:.3}", self.iou.overall)
        } else {
            "n/a".into()
        };
        let mut s = format!(
            "reconstruction: 3D IoU {mean} over {} of {} objects (each object's grid against \
             its identity-matched track's fused shape)",
            self.iou.count, self.objects
        );
        if self.unmatched > 0 {
            s += &format!("; {} without a matched track", self.unmatched);
        }
        if self.without_shape > 0 {
            s += &format!("; {} whose track has no shape", self.without_shape);
        }
        if !self.iou.per_class.is_empty() {
            let per: Vec<String> = self
                .iou
                .per_class
                .iter()
                .map(|(c, (m, n))| format!("{c} {m:.3} ({n})"))
                .collect();
            s += &format!("\n  per class: {}", per.join(", "));
        }
        s
    }
}

/// Scores reconstructions: for every ground-truth object in `gt`
/// (`(sequence, object id)` to its class and grid), the IoU of its grid
/// with the shape in `shapes` (`(sequence, track id)` to 32³
/// probabilities, thresholded at [`VOXEL_THRESHOLD`]) of the track that
/// the identity matching (`identities`, per sequence: IDF1's one-to-one
/// pairs, [`crate::EvalReport::identities`]) pairs it with. Objects
/// without a matched track, or whose track has no shape, are counted
/// apart and not in the mean; an object whose grid and shape are both
/// empty counts as 1. The IoU is taken in the NOCS frame as is (the
/// detector's per-detection measure), without a symmetry search.
pub fn score_shapes(
    identities: &BTreeMap<String, Vec<crate::IdentityMatch>>,
    gt: &BTreeMap<(String, u64), (Class, VoxelGrid)>,
    shapes: &BTreeMap<(String, u64), Vec<f32>>,
) -> Result<ShapeScores> {
    let mut track_of: BTreeMap<(&str, u64), u64> = BTreeMap::new();
    for (seq, pairs) in identities {
        for p in pairs {
            track_of.insert((seq.as_str(), p.object), p.track);
        }
    }
    let mut stats = IouStats::default();
    let (mut unmatched, mut without_shape) = (0u64, 0u64);
    for ((seq, object), (class, grid)) in gt {
        let Some(&track) = track_of.get(&(seq.as_str(), *object)) else {
            unmatched += 1;
            continue;
        };
        let Some(shape) = shapes.get(&(seq.clone(), track)) else {
            without_shape += 1;
            continue;
        };
        stats.add(*class, Some(voxel_iou_gt(shape, grid)?.unwrap_or(1.0)));
    }
    Ok(ShapeScores {
        iou: stats.summary(),
        objects: gt.len() as u64,
        unmatched,
        without_shape,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};

    fn obox(c: [f64; 3], rpy: [f64; 3], e: [f64; 3]) -> OrientedBox {
        OrientedBox {
            center: Vector3::from(c),
            rotation: UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
            extent: Vector3::from(e),
        }
    }

    fn contains(b: &OrientedBox, p: &Vector3<f64>) -> bool {
        b.half_spaces().iter().all(|(n, d)| n.dot(p) <= *d)
    }

    #[test]
    fn known_cases() {
        let a = obox([0.0; 3], [0.0; 3], [2.0, 2.0, 2.0]);
        assert!((box_iou(&a, &a).unwrap() - 1.0).abs() < 1e-12);
        // Disjoint and touching boxes.
        assert_eq!(
            box_iou(&a, &obox([3.0, 0.0, 0.0], [0.0; 3], [2.0; 3])),
            Some(0.0)
        );
        assert_eq!(
            box_iou(&a, &obox([2.0, 0.0, 0.0], [0.0; 3], [2.0; 3])),
            Some(0.0)
        );
        // Nested: inner volume over outer.
        let inner = obox([0.1, 0.2, -0.1], [0.3, 0.2, 0.1], [0.5, 0.5, 0.5]);
        assert!((box_iou(&a, &inner).unwrap() - 0.125 / 8.0).abs() < 1e-12);
        // Square rotated 45° about z: a regular octagon of area 2s²(√2 − 1).
        let r = obox(
            [0.0; 3],
            [0.0, 0.0, std::f64::consts::FRAC_PI_4],
            [2.0, 2.0, 2.0],
        );
        let oct = 8.0 * (2f64.sqrt() - 1.0) * 2.0;
        assert!((intersection_volume(&a, &r) - oct).abs() < 1e-12);
        assert!((box_iou(&a, &r).unwrap() - oct / (16.0 - oct)).abs() < 1e-12);
        // Rotating a cube by 90° changes nothing.
        let q = obox(
            [0.0; 3],
            [std::f64::consts::FRAC_PI_2, 0.0, 0.0],
            [2.0, 2.0, 2.0],
        );
        assert!((box_iou(&a, &q).unwrap() - 1.0).abs() < 1e-9);
        // Zero-volume boxes.
        let flat = obox([0.0; 3], [0.0; 3], [0.0, 0.0, 0.0]);
        assert_eq!(box_iou(&flat, &flat), None);
    }

    #[test]
    fn axis_aligned_agrees_with_oriented() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let c1: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let c2: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let e1: [f64; 3] = std::array::from_fn(|_| rng.random_range(0.1..2.0));
            let e2: [f64; 3] = std::array::from_fn(|_| rng.random_range(0.1..2.0));
            let (a, b) = (obox(c1, [0.0; 3], e1), obox(c2, [0.0; 3], e2));
            let exact = aabb_iou(&a.aabb(), &b.aabb()).unwrap();
            assert!((box_iou(&a, &b).unwrap() - exact).abs() < 1e-9, "{exact}");
        }
    }

    #[test]
    fn oriented_agrees_with_monte_carlo() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..12 {
            let mut r3 = || -> [f64; 3] { std::array::from_fn(|_| rng.random_range(-0.5..0.5)) };
            let (c1, c2, a1, a2) = (r3(), r3(), r3(), r3());
            let e1 = [1.0 + c1[0], 0.8, 1.2];
            let e2 = [0.9, 1.1 + c2[1], 0.7];
            let rpy1 = a1.map(|v| v * 6.0);
            let rpy2 = a2.map(|v| v * 6.0);
            let (a, b) = (obox(c1, rpy1, e1), obox(c2, rpy2, e2));
            // Sample uniformly in a's box.
            let n = 200_000;
            let mut hits = 0;
            for _ in 0..n {
                let l = Vector3::new(
                    rng.random_range(-0.5..0.5) * e1[0],
                    rng.random_range(-0.5..0.5) * e1[1],
                    rng.random_range(-0.5..0.5) * e1[2],
                );
                let p = a.center + a.rotation * l;
                if contains(&b, &p) {
                    hits += 1;
                }
            }
            let mc = a.volume() * f64::from(hits) / f64::from(n);
            let exact = intersection_volume(&a, &b);
            // Binomial standard error of the estimate, ×5.
            let frac = f64::from(hits) / f64::from(n);
            let se = a.volume() * (frac * (1.0 - frac) / f64::from(n)).sqrt();
            assert!(
                (mc - exact).abs() <= 5.0 * se + 1e-9,
                "mc {mc} exact {exact} se {se}"
            );
        }
    }

    proptest! {
        #[test]
        fn iou_is_symmetric_and_bounded(
            c in proptest::array::uniform3(-1.0f64..1.0),
            rpy in proptest::array::uniform3(-3.0f64..3.0),
            e in proptest::array::uniform3(0.2f64..2.0),
        ) {
            let a = obox([0.0; 3], [0.0; 3], [1.0, 1.5, 0.5]);
            let b = obox(c, rpy, e);
            let ab = box_iou(&a, &b).unwrap();
            let ba = box_iou(&b, &a).unwrap();
            prop_assert!((0.0..=1.0).contains(&ab));
            prop_assert!((ab - ba).abs() < 1e-9);
            // Intersection never exceeds the smaller volume.
            prop_assert!(intersection_volume(&a, &b) <= a.volume().min(b.volume()) + 1e-9);
        }
    }

    #[test]
    fn voxel_iou_and_shapes() {
        let z = vec![0.0f32; GRID_LEN];
        assert_eq!(voxel_iou(&z, &z).unwrap(), None);
        assert!(voxel_iou(&z[..10], &z).is_err());
        let mut a = z.clone();
        a[0] = 0.5; // exactly at the threshold: occupied
        a[1] = 0.49;
        let mut g = VoxelGrid::default();
        g.data[0] = 1;
        g.data[2] = 1;
        assert_eq!(voxel_iou_gt(&a, &g).unwrap(), Some(0.5));
    }

    #[test]
    fn stats_per_class_and_overall() {
        let mut s = IouStats::default();
        s.add(Class::Chair, Some(1.0));
        s.add(Class::Chair, Some(0.5));
        s.add(Class::Bed, Some(0.0));
        s.add(Class::Bed, None);
        assert_eq!(s.mean(Class::Chair), Some(0.75));
        assert_eq!(s.mean(Class::Sofa), None);
        assert_eq!(s.overall(), Some(0.5));
        let sum = s.summary();
        assert_eq!(sum.count, 3);
        assert_eq!(sum.per_class["bed"], (0.0, 1));
    }

    #[test]
    fn shapes_are_scored_against_their_identity_matched_objects() {
        let mut half = VoxelGrid::default();
        half.data[..GRID_LEN / 2].fill(1);
        let mut full = VoxelGrid::default();
        full.data.fill(1);
        let probs = |g: &VoxelGrid| g.data.iter().map(|&v| f32::from(v)).collect::<Vec<f32>>();
        let m = |object, track| crate::IdentityMatch {
            object,
            track,
            frames: 3,
        };
        let identities: BTreeMap<String, Vec<crate::IdentityMatch>> = [
            ("s".to_string(), vec![m(1, 10), m(2, 11)]),
            ("t".to_string(), vec![m(4, 10)]),
        ]
        .into();
        let key = |s: &str, id: u64| (s.to_string(), id);
        let gt: BTreeMap<(String, u64), (Class, VoxelGrid)> = [
            (key("s", 1), (Class::Chair, half.clone())),
            (key("s", 2), (Class::Chair, half.clone())),
            (key("s", 3), (Class::Sofa, half.clone())),
            (key("t", 4), (Class::Bed, half.clone())),
        ]
        .into();
        // Track 10 of `s` is exact; track 10 of `t` fills the whole grid;
        // track 11 has no shape, object 3 no track.
        let shapes: BTreeMap<(String, u64), Vec<f32>> =
            [(key("s", 10), probs(&half)), (key("t", 10), probs(&full))].into();
        let r = score_shapes(&identities, &gt, &shapes).expect("sizes");
        assert_eq!(
            (r.objects, r.unmatched, r.without_shape, r.iou.count),
            (4, 1, 1, 2)
        );
        assert_eq!(r.iou.per_class["chair"], (1.0, 1));
        assert_eq!(r.iou.per_class["bed"], (0.5, 1));
        assert!((r.iou.overall - 0.75).abs() < 1e-12);
        let line = r.line();
        assert!(
            line.contains("0.750 over 2 of 4 objects")
                && line.contains("1 without a matched track"),
            "{line}"
        );
        // A shape of the wrong size is an error, not a score.
        let bad = [(key("s", 10), vec![1.0; 8])].into();
        assert!(score_shapes(&identities, &gt, &bad).is_err());
    }
}
