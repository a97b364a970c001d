//! After association: long-gap re-identification and gap filling.
//!
//! Both run on the flat track ids that a tracker's association produced,
//! and neither reads ground truth.
//!
//! - **Re-identification** ([`reidentify`], every tracker, on by default).
//!   A tracker's association reaches back a few frames only (the graph
//!   tracker: its 5-frame window, so gaps of up to 4 frames; `f2f`: one
//!   frame). An object hidden for longer comes back as a new track. Here a
//!   tracklet that starts after such a gap continues an earlier tracklet
//!   that ended `reach + 1 … max_gap` frames before, when both have the
//!   same class and their end and start centres are within a gate that
//!   grows with the gap: `gate + gate_per_frame · (gap − reach − 1)`, at
//!   most `max_gate`. The distance is the smaller of the one to the ended
//!   tracklet's last centre (a parked object) and the one to its
//!   constant-velocity prediction (an object that kept moving while
//!   hidden). Tracklets starting in the same frame are matched to the
//!   ended ones by Hungarian assignment on that distance. Tracklets
//!   shorter than `min_len` detections neither continue nor are continued.
//! - **Gap filling** ([`fill_gaps`], the graph tracker's default). When a
//!   track skips frames (an edge of the window bridged a missed
//!   detection), the missing frames get a pose interpolated between the
//!   two detections (linear translation and log scale, slerp rotation) —
//!   but only where the object should have been seen: its voxels, placed
//!   by the interpolated pose and projected with that frame's camera, must
//!   land in the image on pixels whose measured depth is not in front of
//!   the object (`min_visible` of them). An object that was occluded or
//!   out of view stays a gap. This needs each frame's camera and depth map
//!   ([`SceneViews`]); without them nothing is filled.
//! - **Smoothing** ([`smooth_tracks`], off by default; on in the graph
//!   tracker trained on model detections). Each track's centres are
//!   replaced by a Gaussian-weighted local linear fit over the track's own
//!   rows (σ = `sigma` frames, rows within 3σ): a track moving at constant
//!   velocity is left exactly as it is, and independent per-frame errors
//!   of the detector's centres average out. Rotation, scale, ids and
//!   scores are unchanged.
//! - **Pruning** ([`prune_tracks`], off by default: `min_len` 1). A track
//!   with fewer than `min_len` detections (after re-identification; filled
//!   rows do not count) is dropped whole, as SORT's `min_hits` drops
//!   tentative tracks. A detector's spurious detections rarely persist, so
//!   they form short tracks; `mot` turns it on for model detections
//!   (docs/results.md).
//! - **Steady sizes** ([`steady_extents`], always). Every row of a track
//!   gets the per-axis median box size and the median scale of its
//!   detected rows: objects are rigid, while each detection's voxel grid
//!   and pose fit give their own.
//! - **Shapes** ([`track_shapes`], on request: `mot track --shapes`).
//!   Each kept track's reconstruction is the mean of its detections' 32³
//!   voxel probabilities. The grids are in the object's NOCS frame, which
//!   does not move with the object, so they average without alignment;
//!   the track's rows place the shape in the world.

use std::collections::HashMap;

use motfront::{Camera, Class, Detection, Pose, Track};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::assign::hungarian;
use crate::geom::voxel_points;
use crate::graph::Nodes;

/// Long-gap re-identification settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReidConfig {
    /// Whether to re-identify at all (true).
    pub enabled: bool,
    /// Longest gap bridged, frames (24: a whole MOTFront sequence).
    pub max_gap: usize,
    /// Gate at the shortest re-identified gap, metres (1.0, the
    /// baselines' association gate).
    pub gate: f64,
    /// Gate growth per further frame of gap, metres (0.05).
    pub gate_per_frame: f64,
    /// Largest gate, metres (1.5).
    pub max_gate: f64,
    /// Tracklets with fewer detections take no part (1: all do).
    pub min_len: usize,
}

impl Default for ReidConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_gap: 24,
            gate: 1.0,
            gate_per_frame: 0.05,
            max_gate: 1.5,
            min_len: 1,
        }
    }
}

/// Gap filling settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FillConfig {
    /// Whether to fill gaps (the graph tracker: true; baselines: false).
    pub enabled: bool,
    /// Longest gap filled, frames between the two detections (4).
    pub max_gap: usize,
    /// Share of the object's projected voxels that must land in the image
    /// on unoccluded pixels (0.5).
    pub min_visible: f64,
    /// Slack in front of the object's nearest point before a depth
    /// measurement counts as an occluder, metres (0.1).
    pub depth_slack: f64,
    /// Voxel subsampling stride for the visibility test (4: ≤ 512 points).
    pub voxel_stride: usize,
}

impl Default for FillConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_gap: 4,
            min_visible: 0.5,
            depth_slack: 0.1,
            voxel_stride: 4,
        }
    }
}

impl FillConfig {
    /// Gap filling switched off.
    pub fn off() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }
}

/// Track smoothing settings ([`smooth_tracks`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmoothConfig {
    /// Whether to smooth (default false).
    pub enabled: bool,
    /// Standard deviation of the Gaussian weights, frames (8).
    pub sigma: f64,
}

impl Default for SmoothConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            sigma: 8.0,
        }
    }
}

impl SmoothConfig {
    /// Smoothing with standard deviation `sigma` frames.
    pub fn with_sigma(sigma: f64) -> Self {
        Self {
            enabled: true,
            sigma,
        }
    }

    /// Errors unless `sigma` is a positive finite number (when enabled).
    pub fn validate(&self, context: &str) -> crate::Result<()> {
        if self.enabled && !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(crate::Error::invalid(
                context.to_string(),
                "post.smooth.sigma",
                format!("{} is not a positive number of frames", self.sigma),
            ));
        }
        Ok(())
    }
}

/// Track pruning settings ([`prune_tracks`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PruneConfig {
    /// Tracks with fewer detections than this are dropped (1: none is;
    /// 0 means the same).
    pub min_len: usize,
}

impl Default for PruneConfig {
    fn default() -> Self {
        Self { min_len: 1 }
    }
}

/// Post-association settings of a tracker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct PostConfig {
    /// Long-gap re-identification.
    pub reid: ReidConfig,
    /// Gap filling.
    pub fill: FillConfig,
    /// Smoothing of each track's centres.
    pub smooth: SmoothConfig,
    /// Dropping short tracks.
    pub prune: PruneConfig,
}

/// What a tracker observed besides its detections: each frame's camera and
/// depth map (metres, row-major, 0 where there is no measurement).
#[derive(Clone, Debug, PartialEq)]
pub struct SceneViews {
    /// Camera of each frame.
    pub cameras: Vec<Camera>,
    /// Depth map of each frame, `width · height` values.
    pub depth: Vec<Vec<f32>>,
}

/// Re-links tracklets across gaps longer than the association's `reach`
/// (see the module docs). `ids[d]` is the track id of flat detection `d`;
/// continued tracklets take the id of the one they continue.
pub fn reidentify(nodes: &Nodes, ids: &mut [u64], reach: usize, cfg: &ReidConfig) {
    if !cfg.enabled || nodes.is_empty() {
        return;
    }
    // Members of each tracklet in frame order, tracklets in order of first
    // appearance.
    let mut order: Vec<u64> = Vec::new();
    let mut members: HashMap<u64, Vec<usize>> = HashMap::new();
    for (d, &id) in ids.iter().enumerate() {
        members
            .entry(id)
            .or_insert_with(|| {
                order.push(id);
                Vec::new()
            })
            .push(d);
    }
    // Ended tracklets open to continuation: (root id, its current members).
    let mut open: Vec<(u64, Vec<usize>)> = Vec::new();
    let mut remap: HashMap<u64, u64> = HashMap::new();
    let first_frame = |id: &u64| nodes.frame[members[id][0]];
    let mut i = 0;
    while i < order.len() {
        let start = first_frame(&order[i]);
        let mut j = i;
        while j < order.len() && first_frame(&order[j]) == start {
            j += 1;
        }
        let starting: Vec<u64> = order[i..j]
            .iter()
            .copied()
            .filter(|id| members[id].len() >= cfg.min_len)
            .collect();
        let cands: Vec<usize> = (0..open.len())
            .filter(|&k| {
                let Some(&last) = open[k].1.last() else {
                    return false;
                };
                // Only tracklets that ended before `start`.
                let end = nodes.frame[last];
                end < start && start - end > reach && start - end <= cfg.max_gap
            })
            .collect();
        if !starting.is_empty() && !cands.is_empty() {
            let cost: Vec<Vec<Option<f64>>> = cands
                .iter()
                .map(|&k| {
                    let m = &open[k].1;
                    let last = m[m.len() - 1];
                    let gap = (start - nodes.frame[last]) as f64;
                    let gate = (cfg.gate + cfg.gate_per_frame * (gap - reach as f64 - 1.0))
                        .min(cfg.max_gate);
                    let predicted = extrapolate(nodes, m, start);
                    starting
                        .iter()
                        .map(|id| {
                            let first = members[id][0];
                            let c = nodes.centre[first];
                            let dist = (c - nodes.centre[last])
                                .norm()
                                .min(predicted.map_or(f64::INFINITY, |p| (c - p).norm()));
                            (nodes.class[first] == nodes.class[last] && dist <= gate)
                                .then_some(dist)
                        })
                        .collect()
                })
                .collect();
            for (r, c) in hungarian(&cost) {
                let k = cands[r];
                remap.insert(starting[c], open[k].0);
                // The continued tracklet now ends where its continuation ends.
                open[k].1.extend_from_slice(&members[&starting[c]]);
            }
        }
        for id in &order[i..j] {
            if members[id].len() >= cfg.min_len && !remap.contains_key(id) {
                open.push((*id, members[id].clone()));
            }
        }
        i = j;
    }
    if remap.is_empty() {
        return;
    }
    for id in ids.iter_mut() {
        if let Some(&root) = remap.get(id) {
            *id = root;
        }
    }
}

/// Constant-velocity prediction of a tracklet's centre at frame `t`, from
/// its last detection and the one about four frames earlier; `None` when
/// the tracklet spans less than two frames.
fn extrapolate(nodes: &Nodes, members: &[usize], t: usize) -> Option<Vector3<f64>> {
    let last = *members.last()?;
    let fl = nodes.frame[last];
    let prev = members
        .iter()
        .rev()
        .copied()
        .find(|&d| fl - nodes.frame[d] >= 4)
        .or_else(|| members.first().copied().filter(|&d| d != last))?;
    let dt = (fl - nodes.frame[prev]) as f64;
    let v = (nodes.centre[last] - nodes.centre[prev]) / dt;
    Some(nodes.centre[last] + v * (t - fl) as f64)
}

/// Interpolates between two poses at `s ∈ [0, 1]`.
pub fn interpolate_pose(a: &Pose, b: &Pose, s: f64) -> Pose {
    Pose::new(
        a.translation.lerp(&b.translation, s),
        a.rotation.slerp(&b.rotation, s),
        (a.scale.ln() * (1.0 - s) + b.scale.ln() * s).exp(),
    )
}

/// Share of `voxels` (placed by `pose`) that `camera` sees unoccluded in
/// `depth`: points in the image whose pixel's measured depth is not in
/// front of the object's nearest point by more than `slack`. Pixels
/// without a measurement count as unseen.
pub fn visible_share(
    voxels: &[f32],
    pose: &Pose,
    camera: &Camera,
    depth: &[f32],
    stride: usize,
    slack: f64,
) -> f64 {
    let pts = voxel_points(voxels, pose, stride);
    if pts.is_empty() {
        return 0.0;
    }
    let k = &camera.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    if depth.len() != w * h {
        return 0.0;
    }
    let mut near = f64::INFINITY;
    let mut proj = Vec::with_capacity(pts.len());
    for p in &pts {
        let q = camera.world_to_pixel(p);
        if let Some((_, _, z)) = q {
            near = near.min(z);
        }
        proj.push(q);
    }
    let mut seen = 0usize;
    for q in proj.into_iter().flatten() {
        let (u, v, _) = q;
        if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
            continue;
        }
        let m = f64::from(depth[v as usize * w + u as usize]);
        if m.is_finite() && m > 0.0 && m >= near - slack {
            seen += 1;
        }
    }
    seen as f64 / pts.len() as f64
}

/// A row's metric box size: the occupied span of its grid at 0.5 (the
/// detector's binarisation) times the pose's scale.
fn row_extent(voxels: Option<&[f32]>, scale: f64) -> Option<[f64; 3]> {
    motfront::voxel_extent(voxels?, 0.5).map(|e| e.map(|v| v * scale))
}

/// The tracks of `frames` under `ids`, plus interpolated tracks in the
/// visible frames of each gap of at most `cfg.max_gap` frames (see the
/// module docs). Filled rows carry the lower of the two detections'
/// scores, halved. Rows are ordered by frame, then track id.
pub fn build_tracks(
    name: &str,
    frames: &[Vec<Detection>],
    ids: &[Vec<u64>],
    views: Option<&SceneViews>,
    cfg: &FillConfig,
) -> Vec<Track> {
    let mut out = Vec::new();
    // Last detection of each track: (frame, pose, score, class, voxels).
    type Last<'a> = (usize, Pose, f32, Class, Option<&'a [f32]>);
    let mut last: HashMap<u64, Last<'_>> = HashMap::new();
    for (t, (dets, ids)) in frames.iter().zip(ids).enumerate() {
        for (d, &id) in dets.iter().zip(ids) {
            let Some(pose) = d.pose else { continue };
            if let (true, Some(v), Some(&(t0, p0, s0, _, vox))) =
                (cfg.enabled, views, last.get(&id))
            {
                let gap = t - t0;
                if gap >= 2 && gap <= cfg.max_gap {
                    for tm in t0 + 1..t {
                        let s = (tm - t0) as f64 / gap as f64;
                        let p = interpolate_pose(&p0, &pose, s);
                        let vox = vox.or(d.voxels.as_deref());
                        let (Some(cam), Some(dm), Some(vox)) =
                            (v.cameras.get(tm), v.depth.get(tm), vox)
                        else {
                            continue;
                        };
                        let share =
                            visible_share(vox, &p, cam, dm, cfg.voxel_stride, cfg.depth_slack);
                        if share >= cfg.min_visible {
                            out.push(Track {
                                sequence: name.to_string(),
                                frame: tm,
                                track_id: id,
                                class: d.class,
                                pose: p,
                                // Its own would repeat the detection's
                                // before the gap; steady_extents gives it
                                // the track's.
                                extent: None,
                                score: 0.5 * s0.min(d.score),
                            });
                        }
                    }
                }
            }
            last.insert(id, (t, pose, d.score, d.class, d.voxels.as_deref()));
            out.push(Track {
                sequence: name.to_string(),
                frame: t,
                track_id: id,
                class: d.class,
                pose,
                extent: row_extent(d.voxels.as_deref(), pose.scale),
                score: d.score,
            });
        }
    }
    out.sort_by_key(|r| (r.frame, r.track_id));
    out
}

/// Drops from `rows` every track with fewer than `cfg.min_len` detections
/// in `frames` under `ids` (`ids[t][i]` for `frames[t][i]`; detections
/// without a pose count for nothing, as [`build_tracks`] skips them).
/// Filled rows go with their track and do not count. Order is kept.
pub fn prune_tracks(
    rows: &mut Vec<Track>,
    frames: &[Vec<Detection>],
    ids: &[Vec<u64>],
    cfg: &PruneConfig,
) {
    if cfg.min_len <= 1 || rows.is_empty() {
        return;
    }
    let mut count: HashMap<u64, usize> = HashMap::new();
    for (dets, ids) in frames.iter().zip(ids) {
        for (d, &id) in dets.iter().zip(ids) {
            if d.pose.is_some() {
                *count.entry(id).or_default() += 1;
            }
        }
    }
    rows.retain(|r| count.get(&r.track_id).copied().unwrap_or(0) >= cfg.min_len);
}

/// Gives every row of a track its size: the per-axis median of the box
/// sizes of its detected rows (those with a size; filled rows have none of
/// their own), and the median of their scales as every row's pose scale.
/// An object is rigid, while each detection's voxel grid and pose fit give
/// their own (a static chair's height ranged 0.72–2.11 m over one track).
/// Since each detected row's size is at most its scale per axis, the
/// median size is at most the median scale. A track without any sized row
/// is left as it is. Order is kept; deterministic.
pub fn steady_extents(rows: &mut [Track]) {
    let mut sizes: HashMap<u64, [Vec<f64>; 4]> = HashMap::new();
    for r in rows.iter() {
        if let Some(e) = r.extent {
            let s = sizes.entry(r.track_id).or_default();
            for a in 0..3 {
                s[a].push(e[a]);
            }
            s[3].push(r.pose.scale);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let medians: HashMap<u64, ([f64; 3], f64)> = sizes
        .into_iter()
        .map(|(id, mut s)| {
            let [x, y, z, sc] = &mut s;
            (id, ([median(x), median(y), median(z)], median(sc)))
        })
        .collect();
    for r in rows.iter_mut() {
        if let Some(&(e, scale)) = medians.get(&r.track_id) {
            r.extent = Some(e);
            r.pose.scale = scale;
        }
    }
}

/// Smooths the centres of every track in `rows` (one sequence's tracks,
/// any order) with a Gaussian-weighted local linear fit over the same
/// track's rows within 3σ frames (see the module docs); nothing when
/// `cfg.enabled` is false. A track with one row, or whose rows in the
/// window share one frame, keeps the weighted mean. Deterministic: each
/// row's value depends only on its own track's rows.
pub fn smooth_tracks(rows: &mut [Track], cfg: &SmoothConfig) {
    if !cfg.enabled || rows.is_empty() {
        return;
    }
    // Row indices of each track, by frame.
    let mut by_track: HashMap<u64, Vec<usize>> = HashMap::new();
    for (i, r) in rows.iter().enumerate() {
        by_track.entry(r.track_id).or_default().push(i);
    }
    let reach = (3.0 * cfg.sigma).ceil();
    let inv = 1.0 / (2.0 * cfg.sigma * cfg.sigma);
    let mut centres = Vec::new();
    let mut smoothed = Vec::new();
    // The rows within reach of one row: (weight, frame offset, centre).
    let mut window: Vec<(f64, f64, Vector3<f64>)> = Vec::new();
    for members in by_track.values_mut() {
        members.sort_by_key(|&i| rows[i].frame);
        centres.clear();
        centres.extend(
            members
                .iter()
                .map(|&i| (rows[i].frame as f64, rows[i].pose.translation)),
        );
        smoothed.clear();
        for &(t0, _) in &centres {
            window.clear();
            window.extend(centres.iter().filter_map(|&(t, p)| {
                let d = t - t0;
                (d.abs() <= reach).then(|| ((-d * d * inv).exp(), d, p))
            }));
            let (mut w_sum, mut t_sum) = (0.0, 0.0);
            let mut p_sum = Vector3::zeros();
            for &(w, d, p) in &window {
                w_sum += w;
                t_sum += w * d;
                p_sum += w * p;
            }
            let (t_mean, p_mean) = (t_sum / w_sum, p_sum / w_sum);
            let (mut stt, mut stp) = (0.0, Vector3::zeros());
            for &(w, d, p) in &window {
                stt += w * (d - t_mean) * (d - t_mean);
                stp += w * (d - t_mean) * (p - p_mean);
            }
            // The fitted line at the row's own frame (offset 0).
            smoothed.push(if stt > 1e-12 {
                p_mean - stp * (t_mean / stt)
            } else {
                p_mean
            });
        }
        for (&i, p) in members.iter().zip(&smoothed) {
            rows[i].pose.translation = *p;
        }
    }
}

/// One track's reconstruction ([`track_shapes`]).
#[derive(Clone, Debug, PartialEq)]
pub struct TrackShape {
    /// The track's id.
    pub track_id: u64,
    /// The most frequent class of the detections fused (ties: the first
    /// in [`Class::ALL`] order).
    pub class: Class,
    /// The detections fused.
    pub detections: usize,
    /// 32³ occupancy probabilities in NOCS space ([`motfront::VoxelGrid`]
    /// order): the mean of the detections' grids.
    pub probabilities: Vec<f32>,
}

/// The shape of every track in `keep` (ids as in `ids`, `ids[t][i]` for
/// `frames[t][i]`): the mean of the 32³ voxel probabilities of its
/// detections that have a pose and a grid of that size (the detections
/// [`build_tracks`] turns into rows). A track without any such detection
/// has no shape. In track id order; the sum runs in frame order, so the
/// result is the same whatever the thread count.
pub fn track_shapes(
    frames: &[Vec<Detection>],
    ids: &[Vec<u64>],
    keep: &std::collections::BTreeSet<u64>,
) -> Vec<TrackShape> {
    let len = motfront::VOXEL_RES.pow(3);
    // Per track: the sum of its grids, their count and its class votes.
    let mut acc: std::collections::BTreeMap<u64, (Vec<f32>, usize, [usize; 7])> =
        std::collections::BTreeMap::new();
    for (dets, ids) in frames.iter().zip(ids) {
        for (d, &id) in dets.iter().zip(ids) {
            let Some(v) = d.voxels.as_deref().filter(|v| v.len() == len) else {
                continue;
            };
            if d.pose.is_none() || !keep.contains(&id) {
                continue;
            }
            let (sum, n, votes) = acc.entry(id).or_insert_with(|| (vec![0.0; len], 0, [0; 7]));
            for (s, &p) in sum.iter_mut().zip(v) {
                *s += p;
            }
            *n += 1;
            votes[d.class.index()] += 1;
        }
    }
    acc.into_iter()
        .map(|(track_id, (mut sum, n, votes))| {
            let inv = 1.0 / n as f32;
            for s in &mut sum {
                *s *= inv;
            }
            // The first class with the most votes.
            let best = (0..7).fold(0, |b, k| if votes[k] > votes[b] { k } else { b });
            TrackShape {
                track_id,
                class: Class::ALL[best],
                detections: n,
                probabilities: sum,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::box_voxels;
    use motfront::Intrinsics;
    use nalgebra::{Point3, UnitQuaternion};

    fn det(frame: usize, class: Class, x: f64, y: f64) -> Detection {
        let v = box_voxels([0.8, 0.8, 0.8]);
        Detection {
            frame,
            class,
            score: 0.9,
            bbox_2d: [0.0; 4],
            mask: None,
            nocs: None,
            voxels: Some(v.data.iter().map(|&b| f32::from(b)).collect()),
            pose: Some(Pose::new(
                Vector3::new(x, y, 0.5),
                UnitQuaternion::identity(),
                1.0,
            )),
            gt_instance: None,
        }
    }

    #[test]
    fn a_tracks_shape_is_the_mean_of_its_posed_detections_grids() {
        let n = motfront::VOXEL_RES.pow(3);
        let grid = |v: f32| Some(vec![v; n]);
        let mut frames = vec![Vec::new(); 3];
        // Track 4: three chairs, 0.2, 0.4 and 0.9 everywhere, and a table
        // whose grid is not 32³; the 0.9 has no pose.
        // Track 9: one sofa. Track 7 is not kept.
        for (t, v) in [(0usize, 0.2f32), (1, 0.4), (2, 0.9)] {
            let mut d = det(t, Class::Chair, 0.0, 0.0);
            d.voxels = grid(v);
            if t == 2 {
                d.pose = None;
            }
            frames[t].push(d);
        }
        let mut odd = det(1, Class::Table, 0.0, 0.0);
        odd.voxels = Some(vec![1.0; 8]);
        frames[1].push(odd);
        let mut sofa = det(0, Class::Sofa, 3.0, 0.0);
        sofa.voxels = grid(0.7);
        frames[0].push(sofa.clone());
        frames[2].push(sofa);
        let ids = vec![vec![4, 9], vec![4, 4], vec![4, 7]];
        let keep = [4u64, 9].into_iter().collect();
        let shapes = track_shapes(&frames, &ids, &keep);
        assert_eq!(
            shapes
                .iter()
                .map(|s| (s.track_id, s.class, s.detections))
                .collect::<Vec<_>>(),
            vec![(4, Class::Chair, 2), (9, Class::Sofa, 1)]
        );
        assert!(shapes[0]
            .probabilities
            .iter()
            .all(|&p| (p - 0.3).abs() < 1e-6));
        assert!(shapes[1].probabilities.iter().all(|&p| p == 0.7));
        // Class ties go to the first class in Class::ALL order.
        let frames = vec![
            vec![det(0, Class::Table, 0.0, 0.0)],
            vec![det(1, Class::Chair, 0.0, 0.0)],
        ];
        let s = track_shapes(&frames, &[vec![1], vec![1]], &[1u64].into_iter().collect());
        assert_eq!(
            s[0].class,
            Class::ALL[Class::Chair.index().min(Class::Table.index())]
        );
    }

    /// Flat ids from a per-frame layout of detections.
    fn run_reid(frames: &[Vec<Detection>], ids: &[u64], reach: usize) -> Vec<u64> {
        let nodes = Nodes::new("x", frames).unwrap();
        let mut ids = ids.to_vec();
        reidentify(&nodes, &mut ids, reach, &ReidConfig::default());
        ids
    }

    #[test]
    fn long_occlusion_is_reidentified_by_class_and_distance() {
        // A chair at x = 0 (frames 0–2), hidden 8 frames, back at x = 0.2
        // (frames 10–11); a table elsewhere throughout. Association gave the
        // returning chair a new id 3.
        let mut frames = Vec::new();
        let mut ids = Vec::new();
        for t in 0..12 {
            let mut f = vec![det(t, Class::Table, 3.0, 0.0)];
            ids.push(1);
            if t < 3 {
                f.push(det(t, Class::Chair, 0.0, 0.0));
                ids.push(2);
            } else if t >= 10 {
                f.push(det(t, Class::Chair, 0.2, 0.0));
                ids.push(3);
            }
            frames.push(f);
        }
        let out = run_reid(&frames, &ids, 4);
        let chair: Vec<u64> = out
            .iter()
            .zip(frames.iter().flatten())
            .filter(|(_, d)| d.class == Class::Chair)
            .map(|(i, _)| *i)
            .collect();
        assert!(chair.iter().all(|&i| i == 2), "{out:?}");
        assert!(out
            .iter()
            .zip(frames.iter().flatten())
            .filter(|(_, d)| d.class == Class::Table)
            .all(|(i, _)| *i == 1));
    }

    #[test]
    fn reid_respects_class_gate_and_reach() {
        // Same layout, but the returning object is a sofa: no link.
        let mk = |class: Class, x: f64, gap_end: usize| {
            let mut frames = Vec::new();
            let mut ids = Vec::new();
            for t in 0..gap_end + 2 {
                let mut f = Vec::new();
                if t < 3 {
                    f.push(det(t, Class::Chair, 0.0, 0.0));
                    ids.push(1);
                } else if t >= gap_end {
                    f.push(det(t, class, x, 0.0));
                    ids.push(2);
                }
                frames.push(f);
            }
            (frames, ids)
        };
        let (f, i) = mk(Class::Sofa, 0.0, 10);
        assert_eq!(run_reid(&f, &i, 4), i);
        // Too far for the gate (1.0 m at the shortest re-identified gap).
        let (f, i) = mk(Class::Chair, 1.2, 8);
        assert_eq!(run_reid(&f, &i, 4), i);
        // Within the association's reach (gap 3 ≤ 4): left to the tracker.
        let (f, i) = mk(Class::Chair, 0.0, 5);
        assert_eq!(run_reid(&f, &i, 4), i);
        // The same gap with reach 1 is re-identified.
        assert_eq!(run_reid(&f, &i, 1), vec![1; i.len()]);
        // An object that kept moving at constant velocity is found by the
        // extrapolation even beyond the static gate.
        let mut frames = Vec::new();
        let mut ids = Vec::new();
        for t in 0..16 {
            let mut f = Vec::new();
            if !(5..14).contains(&t) {
                f.push(det(t, Class::Chair, 0.2 * t as f64, 0.0));
                ids.push(if t < 5 { 1 } else { 2 });
            }
            frames.push(f);
        }
        assert_eq!(run_reid(&frames, &ids, 4), vec![1; ids.len()]);
    }

    /// A 64×48 camera at the origin looking along +y at the object row.
    fn camera() -> Camera {
        let k = Intrinsics {
            fx: 60.0,
            fy: 60.0,
            cx: 32.0,
            cy: 24.0,
            width: 64,
            height: 48,
        };
        Camera::look_at(k, Point3::new(0.0, -4.0, 0.5), Point3::new(0.0, 0.0, 0.5)).unwrap()
    }

    #[test]
    fn gaps_are_filled_only_where_the_object_should_be_seen() {
        // One object moving along x, detected in frames 0 and 3 only.
        let frames: Vec<Vec<Detection>> = (0..4)
            .map(|t| {
                if t == 0 || t == 3 {
                    vec![det(t, Class::Chair, -0.3 + 0.2 * t as f64, 0.0)]
                } else {
                    vec![]
                }
            })
            .collect();
        let ids: Vec<Vec<u64>> = frames.iter().map(|f| vec![7; f.len()]).collect();
        let far = vec![10.0f32; 64 * 48];
        let near = vec![1.0f32; 64 * 48]; // an occluder 1 m from the camera
        let views = SceneViews {
            cameras: vec![camera(); 4],
            depth: vec![far.clone(), far.clone(), near, far],
        };
        let out = build_tracks("x", &frames, &ids, Some(&views), &FillConfig::default());
        let got: Vec<(usize, u64)> = out.iter().map(|r| (r.frame, r.track_id)).collect();
        // Frame 1 is filled (free view), frame 2 is not (occluded).
        assert_eq!(got, vec![(0, 7), (1, 7), (3, 7)]);
        let f1 = &out[1];
        assert!(
            (f1.pose.translation.x - (-0.1)).abs() < 1e-9,
            "{:?}",
            f1.pose
        );
        assert!((f1.score - 0.45).abs() < 1e-6);
        // Detected rows carry their grid's box size (0.8 NOCS units at
        // scale 1, to a voxel); the filled row none of its own, until
        // steady_extents gives it the track's.
        assert!(out[1].extent.is_none());
        let mut steady = out.clone();
        steady_extents(&mut steady);
        for r in out.iter().filter(|r| r.frame != 1).chain(&steady) {
            let e = r.extent.expect("extent");
            assert!(e.iter().all(|v| (v - 0.8).abs() <= 1.0 / 32.0), "{e:?}");
        }
        // Without views, or with filling off, nothing is added.
        assert_eq!(
            build_tracks("x", &frames, &ids, None, &FillConfig::default()).len(),
            2
        );
        assert_eq!(
            build_tracks("x", &frames, &ids, Some(&views), &FillConfig::off()).len(),
            2
        );
        // A gap longer than max_gap is not filled.
        let cfg = FillConfig {
            max_gap: 2,
            ..FillConfig::default()
        };
        assert_eq!(
            build_tracks("x", &frames, &ids, Some(&views), &cfg).len(),
            2
        );
    }

    #[test]
    fn visibility_share_in_view_occluded_and_out_of_view() {
        let d = det(0, Class::Chair, 0.0, 0.0);
        let v = d.voxels.clone().unwrap();
        let p = d.pose.unwrap();
        let cam = camera();
        let far = vec![10.0f32; 64 * 48];
        assert!(visible_share(&v, &p, &cam, &far, 4, 0.1) > 0.99);
        let near = vec![1.0f32; 64 * 48];
        assert_eq!(visible_share(&v, &p, &cam, &near, 4, 0.1), 0.0);
        let none = vec![0.0f32; 64 * 48];
        assert_eq!(visible_share(&v, &p, &cam, &none, 4, 0.1), 0.0);
        // Far to the side: outside the image.
        let side = Pose::new(Vector3::new(30.0, 0.0, 0.5), p.rotation, 1.0);
        assert_eq!(visible_share(&v, &side, &cam, &far, 4, 0.1), 0.0);
        // The object's own surface does not occlude its back half.
        let surface = vec![3.6f32; 64 * 48];
        assert!(visible_share(&v, &p, &cam, &surface, 4, 0.1) > 0.99);
    }

    #[test]
    fn interpolation_endpoints_and_midpoint() {
        let a = Pose::new(Vector3::new(0.0, 0.0, 0.0), UnitQuaternion::identity(), 1.0);
        let b = Pose::new(
            Vector3::new(2.0, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
            4.0,
        );
        let m = interpolate_pose(&a, &b, 0.5);
        assert!((m.translation.x - 1.0).abs() < 1e-12);
        assert!((m.scale - 2.0).abs() < 1e-12);
        assert!((m.rotation.angle() - 0.5).abs() < 1e-12);
        assert!((interpolate_pose(&a, &b, 1.0).translation - b.translation).norm() < 1e-12);
    }

    fn row(id: u64, frame: usize, x: f64, y: f64) -> Track {
        Track {
            sequence: "s".into(),
            frame,
            track_id: id,
            class: Class::Chair,
            pose: Pose::new(Vector3::new(x, y, 0.4), UnitQuaternion::identity(), 1.0),
            extent: None,
            score: 0.9,
        }
    }

    #[test]
    fn every_row_of_a_track_gets_its_median_box_size_and_scale() {
        let sized = |id: u64, frame: usize, e: Option<[f64; 3]>, scale: f64| {
            let mut r = Track {
                extent: e,
                ..row(id, frame, 0.0, 0.0)
            };
            r.pose.scale = scale;
            r
        };
        let mut rows = vec![
            sized(1, 0, Some([1.0, 0.7, 0.5]), 1.0),
            sized(1, 1, Some([1.2, 2.1, 0.4]), 2.2),
            sized(1, 2, None, 5.0), // a filled row: no size of its own
            sized(1, 3, Some([0.9, 0.8, 0.6]), 1.1),
            sized(2, 0, Some([0.3, 0.3, 0.3]), 0.4),
            sized(2, 1, Some([0.5, 0.5, 0.1]), 0.6),
            sized(3, 0, None, 0.7),
        ];
        steady_extents(&mut rows);
        for r in &rows[..4] {
            assert_eq!((r.extent, r.pose.scale), (Some([1.0, 0.8, 0.5]), 1.1));
        }
        for r in &rows[4..6] {
            assert_eq!(r.extent, Some([0.4, 0.4, 0.2]));
            assert!((r.pose.scale - 0.5).abs() < 1e-12);
        }
        assert_eq!((rows[6].extent, rows[6].pose.scale), (None, 0.7));
        assert_eq!(
            rows.iter().map(|r| r.frame).collect::<Vec<_>>(),
            [0, 1, 2, 3, 0, 1, 0]
        );
    }

    #[test]
    fn smoothing_keeps_constant_velocity_and_averages_noise() {
        let cfg = SmoothConfig::with_sigma(8.0);
        // Track 1: constant velocity with a gap, exactly on a line.
        // Track 2: parked at (2, 0) with ±0.3 m alternating noise.
        let mut rows: Vec<Track> = (0..25)
            .filter(|t| !(10..13).contains(t))
            .map(|t| row(1, t, 0.05 * t as f64, -0.02 * t as f64))
            .chain((0..25).map(|t| row(2, t, 2.0 + if t % 2 == 0 { 0.3 } else { -0.3 }, 0.0)))
            .collect();
        rows.push(row(3, 7, 9.0, 9.0));
        let before = rows.clone();
        smooth_tracks(&mut rows, &cfg);
        for (a, b) in rows.iter().zip(&before) {
            assert_eq!(
                (a.frame, a.track_id, a.pose.rotation),
                (b.frame, b.track_id, b.pose.rotation)
            );
            match a.track_id {
                1 | 3 => assert!((a.pose.translation - b.pose.translation).norm() < 1e-9),
                _ => {
                    let e = (a.pose.translation - Vector3::new(2.0, 0.0, 0.4)).norm();
                    assert!(e < 0.1, "frame {}: {e}", a.frame);
                }
            }
        }
        // Off: nothing moves.
        let mut same = before.clone();
        smooth_tracks(&mut same, &SmoothConfig::default());
        assert_eq!(same, before);
        assert!(SmoothConfig::with_sigma(0.0).validate("x").is_err());
        assert!(SmoothConfig::with_sigma(f64::NAN).validate("x").is_err());
        assert!(SmoothConfig::with_sigma(2.0).validate("x").is_ok());
    }

    #[test]
    fn pruning_drops_short_tracks_whole_and_counts_detections_only() {
        // Track 1: 5 detections (frames 0–4). Track 2: detections in
        // frames 0 and 4 with the gap filled (3 filled rows, not counted).
        // Track 3: 3 detections, one of them without a pose.
        let mut frames = Vec::new();
        let mut ids = Vec::new();
        for t in 0..5 {
            let mut f = vec![det(t, Class::Chair, 0.0, 0.0)];
            let mut i = vec![1];
            if t == 0 || t == 4 {
                f.push(det(t, Class::Table, 2.0, 0.0));
                i.push(2);
            }
            if t < 3 {
                let mut d = det(t, Class::Sofa, 4.0, 0.0);
                if t == 1 {
                    d.pose = None;
                }
                f.push(d);
                i.push(3);
            }
            frames.push(f);
            ids.push(i);
        }
        let mut rows = build_tracks("x", &frames, &ids, None, &FillConfig::off());
        // Stand-ins for the filled rows of track 2.
        for t in 1..4 {
            let mut r = rows[0].clone();
            r.frame = t;
            r.track_id = 2;
            rows.push(r);
        }
        let before = rows.clone();
        let kept = |rows: &[Track]| {
            let mut v: Vec<u64> = rows.iter().map(|r| r.track_id).collect();
            v.dedup();
            v.sort_unstable();
            v.dedup();
            v
        };
        for (min_len, want) in [
            (0, vec![1, 2, 3]),
            (1, vec![1, 2, 3]),
            (2, vec![1, 2, 3]),
            (3, vec![1]),
            (5, vec![1]),
            (6, vec![]),
        ] {
            let mut r = before.clone();
            prune_tracks(&mut r, &frames, &ids, &PruneConfig { min_len });
            assert_eq!(kept(&r), want, "min_len {min_len}");
            // Whole tracks go; the rest keep their rows and their order.
            let expect: Vec<&Track> = before
                .iter()
                .filter(|x| want.contains(&x.track_id))
                .collect();
            assert_eq!(r.iter().collect::<Vec<_>>(), expect, "min_len {min_len}");
        }
    }
}
