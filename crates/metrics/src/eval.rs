//! Whole-file evaluation: overall, per class and per sequence summaries,
//! under the standard or the paper protocol.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use motfront::Class;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::clear::{Accumulator, Counts, Distance, Point};
use crate::iou::{aabb_iou, box_iou, IouStats, IouSummary, OrientedBox};
use crate::{Error, Result, TrackRecord};

/// How precision and recall are aggregated over sequences.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Averaging {
    /// From counts summed over all sequences (the default, honest protocol).
    Accumulated,
    /// The mean of per-sequence precision and recall (sequences where it is
    /// undefined, 0/0, are skipped), F1 from those means: the public
    /// reference code of the paper.
    PerSequence,
}

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Pair cost and gate units. Default [`Distance::Euclidean`].
    pub distance: Distance,
    /// Gate: pairs with a cost above it never match. Default 0.40 (metres).
    pub threshold: f64,
    /// Only same-class pairs may match in the overall and per-sequence
    /// tables. Default false (class-agnostic). Per-class tables always
    /// restrict both sides to the class.
    pub class_aware: bool,
    /// Precision / recall aggregation. Default [`Averaging::Accumulated`].
    pub averaging: Averaging,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            distance: Distance::Euclidean,
            threshold: 0.4,
            class_aware: false,
            averaging: Averaging::Accumulated,
        }
    }
}

impl EvalConfig {
    /// The paper's reference protocol: squared-distance costs with a gate of
    /// 0.4 m² (≈ 0.632 m), precision and recall averaged per sequence, F1
    /// from the averages. Class-agnostic.
    pub fn paper() -> Self {
        Self {
            distance: Distance::SquaredEuclidean,
            threshold: 0.4,
            class_aware: false,
            averaging: Averaging::PerSequence,
        }
    }

    fn check(&self) -> Result<()> {
        if !(self.threshold.is_finite() && self.threshold >= 0.0) {
            return Err(Error::Config {
                name: "threshold",
                message: format!("{} is not a finite, non-negative distance", self.threshold),
            });
        }
        Ok(())
    }
}

/// The metrics of one table row (overall, a class or a sequence). Rates are
/// fractions in [0, 1] (MOTA ≤ 1 may be negative); undefined rates (0/0)
/// are NaN, written as `null` in JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Raw counts.
    #[serde(flatten)]
    pub counts: Counts,
    /// Matches plus switches over matches, switches and false positives.
    pub precision: f64,
    /// Matches plus switches over ground-truth occurrences.
    pub recall: f64,
    /// `2·P·R / (P + R)`, 0 when `P + R = 0`.
    pub f1: f64,
    /// `1 − (misses + false positives + switches) / gt`.
    pub mota: f64,
    /// Mean cost of matches and switches (metres, or m² in the paper protocol).
    pub motp: f64,
    /// Identity F1, `2·IDTP / (gt + predictions)`.
    pub idf1: f64,
    /// Identity precision, `IDTP / (IDTP + IDFP)`.
    pub idp: f64,
    /// Identity recall, `IDTP / (IDTP + IDFN)`.
    pub idr: f64,
}

fn div(a: f64, b: f64) -> f64 {
    a / b // 0/0 = NaN, like numpy's quiet divide
}

/// F1 from precision and recall: 0 when both are 0.
pub fn f1_score(p: f64, r: f64) -> f64 {
    if p + r == 0.0 {
        0.0
    } else {
        2.0 * p * r / (p + r)
    }
}

impl Summary {
    /// Rates from accumulated counts.
    pub fn from_counts(c: Counts) -> Self {
        let det = c.detections() as f64;
        let precision = div(det, (c.false_positives + c.detections()) as f64);
        let recall = div(det, c.gt as f64);
        Self {
            precision,
            recall,
            f1: f1_score(precision, recall),
            mota: 1.0
                - div(
                    (c.misses + c.id_switches + c.false_positives) as f64,
                    c.gt as f64,
                ),
            motp: div(c.sum_distance, det),
            idf1: div(2.0 * c.idtp as f64, (c.gt + c.predictions) as f64),
            idp: div(c.idtp as f64, (c.idtp + c.idfp) as f64),
            idr: div(c.idtp as f64, (c.idtp + c.idfn) as f64),
            counts: c,
        }
    }

    /// Sums sequence summaries; with [`Averaging::PerSequence`] precision,
    /// recall and F1 are replaced by the means over the parts.
    fn aggregate(parts: &[&Summary], averaging: Averaging) -> Self {
        let mut c = Counts::default();
        for p in parts {
            c.add(&p.counts);
        }
        let mut s = Self::from_counts(c);
        if averaging == Averaging::PerSequence {
            s.precision = nanmean(parts.iter().map(|p| p.precision));
            s.recall = nanmean(parts.iter().map(|p| p.recall));
            s.f1 = f1_score(s.precision, s.recall);
        }
        s
    }
}

/// Mean of the non-NaN values; NaN if there are none.
fn nanmean(v: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for x in v.filter(|x| !x.is_nan()) {
        sum += x;
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// The full result of [`evaluate`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The settings used.
    pub config: EvalConfig,
    /// All sequences together.
    pub overall: Summary,
    /// The mean of per-sequence MOTA over sequences with ground truth.
    pub averaged_mota: f64,
    /// Per class, both sides restricted to the class (classes present on
    /// either side only).
    pub per_class: BTreeMap<String, Summary>,
    /// Per sequence, by name.
    pub per_sequence: BTreeMap<String, Summary>,
    /// Oriented 3D box IoU of the matched pairs (matches and switches of
    /// the overall table) where both rows have `qw..qz` and `sx..sz`, per
    /// ground-truth class and overall; `count` 0 when no pair has boxes.
    pub box_iou: IouSummary,
    /// The same for the world-axis-aligned bounding boxes of those boxes.
    pub aabb_iou: IouSummary,
    /// Per sequence, the global identity matching of the overall table
    /// (the one IDF1 counts): which track follows which object. Not in
    /// the JSON.
    #[serde(skip)]
    pub identities: BTreeMap<String, Vec<IdentityMatch>>,
}

/// One pair of the global identity matching (IDF1's, per sequence): a
/// ground-truth object and the track assigned to it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct IdentityMatch {
    /// The object's id (the ground truth's `id` column).
    pub object: u64,
    /// The track's id.
    pub track: u64,
    /// Frames in which the two were within the gate (the pair's IDTP).
    pub frames: u64,
}

type FrameRows<'a> = (Vec<&'a TrackRecord>, Vec<&'a TrackRecord>);

fn group<'a>(
    gt: &'a [TrackRecord],
    pred: &'a [TrackRecord],
) -> Result<BTreeMap<&'a str, BTreeMap<u32, FrameRows<'a>>>> {
    let mut seqs: BTreeMap<&str, BTreeMap<u32, FrameRows>> = BTreeMap::new();
    for r in gt {
        seqs.entry(&r.sequence)
            .or_default()
            .entry(r.frame)
            .or_default()
            .0
            .push(r);
    }
    for r in pred {
        seqs.entry(&r.sequence)
            .or_default()
            .entry(r.frame)
            .or_default()
            .1
            .push(r);
    }
    for (name, frames) in &mut seqs {
        for (f, (g, p)) in frames.iter_mut() {
            for (side, rows) in [("ground truth", g), ("predictions", p)] {
                rows.sort_by_key(|r| r.id);
                if let Some(w) = rows.windows(2).find(|w| w[0].id == w[1].id) {
                    return Err(Error::Config {
                        name: "input",
                        message: format!(
                            "{side}: duplicate id {} in sequence `{name}` frame {f}",
                            w[0].id
                        ),
                    });
                }
            }
        }
    }
    Ok(seqs)
}

fn to_points<'a>(
    rows: &[&'a TrackRecord],
    class: Option<Class>,
    out: &mut Vec<Point>,
    recs: &mut Vec<&'a TrackRecord>,
) {
    out.clear();
    recs.clear();
    for r in rows.iter().filter(|r| class.is_none_or(|c| r.class == c)) {
        out.push(Point {
            id: r.id,
            class: r.class.id(),
            position: r.position,
        });
        recs.push(r);
    }
}

fn oriented_box(r: &TrackRecord) -> Option<OrientedBox> {
    let [w, x, y, z] = r.rotation?;
    let q = nalgebra::Quaternion::new(w, x, y, z);
    if q.norm().is_nan() || q.norm() <= 1e-12 {
        return None;
    }
    Some(OrientedBox {
        center: r.position.into(),
        rotation: nalgebra::UnitQuaternion::from_quaternion(q),
        extent: r.extent?.into(),
    })
}

/// One sequence's summary and the box IoUs of its matched pairs.
struct SeqResult {
    summary: Summary,
    boxes: IouStats,
    aabbs: IouStats,
    identities: Vec<IdentityMatch>,
}

/// Evaluates one sequence, optionally restricted to a class. Returns `None`
/// if nothing of that class is in it.
fn eval_sequence(
    frames: &BTreeMap<u32, FrameRows>,
    class: Option<Class>,
    cfg: &EvalConfig,
) -> Option<SeqResult> {
    let mut acc = Accumulator::new(cfg.distance, cfg.threshold, cfg.class_aware);
    let (mut o, mut h, mut ro, mut rh) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut boxes, mut aabbs) = (IouStats::default(), IouStats::default());
    let mut any = false;
    for (g, p) in frames.values() {
        to_points(g, class, &mut o, &mut ro);
        to_points(p, class, &mut h, &mut rh);
        if o.is_empty() && h.is_empty() {
            continue;
        }
        any = true;
        acc.update(&o, &h);
        if class.is_none() {
            for &(i, j) in acc.last_pairs() {
                if let (Some(a), Some(b)) = (oriented_box(ro[i]), oriented_box(rh[j])) {
                    boxes.add(ro[i].class, box_iou(&a, &b));
                    aabbs.add(ro[i].class, aabb_iou(&a.aabb(), &b.aabb()));
                }
            }
        }
    }
    any.then(|| {
        let (counts, pairs) = acc.finish_with_identities();
        SeqResult {
            summary: Summary::from_counts(counts),
            boxes,
            aabbs,
            identities: pairs
                .into_iter()
                .map(|(object, track, frames)| IdentityMatch {
                    object,
                    track,
                    frames,
                })
                .collect(),
        }
    })
}

/// Evaluates predictions against ground truth.
///
/// Sequences are those on either side, in name order; within a frame,
/// objects and hypotheses are taken in increasing id order. The overall
/// table sums the counts of all sequences (identity matching is per
/// sequence, since ids are). Deterministic whatever the thread count.
///
/// ```
/// use metrics::{evaluate, EvalConfig, TrackRecord};
/// use motfront::Class;
/// let gt = vec![TrackRecord::new("s", 0, 1, Class::Chair, [0.0, 0.0, 0.0])];
/// let pred = vec![TrackRecord::new("s", 0, 7, Class::Chair, [0.1, 0.0, 0.0])];
/// let r = evaluate(&gt, &pred, &EvalConfig::default()).unwrap();
/// assert_eq!(r.overall.counts.matches, 1);
/// assert_eq!(r.overall.mota, 1.0);
/// ```
pub fn evaluate(gt: &[TrackRecord], pred: &[TrackRecord], cfg: &EvalConfig) -> Result<EvalReport> {
    cfg.check()?;
    let seqs = group(gt, pred)?;
    let seq_list: Vec<(&str, &BTreeMap<u32, FrameRows>)> =
        seqs.iter().map(|(k, v)| (*k, v)).collect();
    let classes: BTreeSet<Class> = gt.iter().chain(pred).map(|r| r.class).collect();

    // All (filter, sequence) jobs in a fixed order, run in parallel.
    let filters: Vec<Option<Class>> = std::iter::once(None)
        .chain(classes.iter().copied().map(Some))
        .collect();
    let jobs: Vec<(usize, usize)> = (0..filters.len())
        .flat_map(|f| (0..seq_list.len()).map(move |s| (f, s)))
        .collect();
    let results: Vec<Option<SeqResult>> = jobs
        .par_iter()
        .map(|&(f, s)| eval_sequence(seq_list[s].1, filters[f], cfg))
        .collect();

    let n = seq_list.len();
    let mut per_sequence = BTreeMap::new();
    let mut identities = BTreeMap::new();
    let (mut boxes, mut aabbs) = (IouStats::default(), IouStats::default());
    for (s, r) in results[..n].iter().enumerate() {
        if let Some(r) = r {
            per_sequence.insert(seq_list[s].0.to_string(), r.summary.clone());
            identities.insert(seq_list[s].0.to_string(), r.identities.clone());
            boxes.merge(&r.boxes);
            aabbs.merge(&r.aabbs);
        }
    }
    let overall_parts: Vec<&Summary> = per_sequence.values().collect();
    let overall = Summary::aggregate(&overall_parts, cfg.averaging);
    let averaged_mota = nanmean(
        overall_parts
            .iter()
            .filter(|s| s.counts.gt > 0)
            .map(|s| s.mota),
    );
    let mut per_class = BTreeMap::new();
    for (f, c) in filters.iter().enumerate().skip(1) {
        let parts: Vec<&Summary> = results[f * n..(f + 1) * n]
            .iter()
            .flatten()
            .map(|r| &r.summary)
            .collect();
        if let Some(c) = c {
            per_class.insert(
                c.name().to_string(),
                Summary::aggregate(&parts, cfg.averaging),
            );
        }
    }
    Ok(EvalReport {
        config: cfg.clone(),
        overall,
        averaged_mota,
        per_class,
        per_sequence,
        box_iou: boxes.summary(),
        aabb_iou: aabbs.summary(),
        identities,
    })
}

impl EvalReport {
    /// The report as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// A percentage, or `-` where it is undefined: NaN, or a MOTA of −∞ (false
/// positives of a class without ground truth; `null` in the JSON).
fn pct(v: f64) -> String {
    if !v.is_finite() {
        "-".into()
    } else {
        format!("{:.1}", 100.0 * v)
    }
}

fn frac(v: f64) -> String {
    if v.is_nan() {
        "-".into()
    } else {
        format!("{v:.3}")
    }
}

impl fmt::Display for EvalReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.config;
        let (unit, gate) = match c.distance {
            Distance::Euclidean => ("m", format!("distance <= {} m", c.threshold)),
            Distance::SquaredEuclidean => ("m²", format!("squared distance <= {} m²", c.threshold)),
        };
        let avg = match c.averaging {
            Averaging::Accumulated => "accumulated",
            Averaging::PerSequence => "per-sequence averaged",
        };
        let o = &self.overall;
        writeln!(
            f,
            "{} {}, {} {}; {}; {}; precision/recall {}",
            self.per_sequence.len(),
            if self.per_sequence.len() == 1 {
                "sequence"
            } else {
                "sequences"
            },
            o.counts.num_frames,
            if o.counts.num_frames == 1 {
                "frame"
            } else {
                "frames"
            },
            if c.class_aware {
                "class-aware"
            } else {
                "class-agnostic"
            },
            gate,
            avg
        )?;
        writeln!(f)?;
        writeln!(
            f,
            "{:>10} {:>9} {:>7} {:>7} {:>9} {:>7} {:>8}",
            "m", "fp", "mme", "F1", "Precision", "Recall", "MOTA(%)"
        )?;
        writeln!(
            f,
            "{:>10} {:>9} {:>7} {:>7} {:>9} {:>7} {:>8}",
            o.counts.misses,
            o.counts.false_positives,
            o.counts.id_switches,
            frac(o.f1),
            frac(o.precision),
            frac(o.recall),
            pct(o.mota)
        )?;
        writeln!(f)?;
        writeln!(
            f,
            "gt {}  matches {}  MOTP {} {unit}  IDF1 {}%  IDP {}%  IDR {}%  MT {}  PT {}  ML {}  frag {}  averaged MOTA {}%",
            o.counts.gt,
            o.counts.matches,
            if o.motp.is_nan() { "-".into() } else { format!("{:.4}", o.motp) },
            pct(o.idf1),
            pct(o.idp),
            pct(o.idr),
            o.counts.mostly_tracked,
            o.counts.partially_tracked,
            o.counts.mostly_lost,
            o.counts.fragmentations,
            pct(self.averaged_mota)
        )?;
        for (name, s) in [
            ("oriented", &self.box_iou),
            ("axis-aligned", &self.aabb_iou),
        ] {
            if s.count > 0 {
                let per: Vec<String> = s
                    .per_class
                    .iter()
                    .map(|(c, (m, _))| format!("{c} {m:.3}"))
                    .collect();
                writeln!(
                    f,
                    "{name} box IoU of {} matched {}: {:.3} ({})",
                    s.count,
                    if s.count == 1 { "pair" } else { "pairs" },
                    s.overall,
                    per.join(", ")
                )?;
            }
        }
        if !self.per_class.is_empty() {
            writeln!(f)?;
            writeln!(
                f,
                "{:<12} {:>8} {:>8} {:>7} {:>6} {:>6} {:>7} {:>7} {:>7} {:>8} {:>7}",
                "class",
                "gt",
                "m",
                "fp",
                "mme",
                "F1",
                "Prec",
                "Recall",
                "MOTA(%)",
                "MOTP",
                "IDF1(%)"
            )?;
            for (name, s) in &self.per_class {
                writeln!(
                    f,
                    "{:<12} {:>8} {:>8} {:>7} {:>6} {:>6} {:>7} {:>7} {:>7} {:>8} {:>7}",
                    name,
                    s.counts.gt,
                    s.counts.misses,
                    s.counts.false_positives,
                    s.counts.id_switches,
                    frac(s.f1),
                    frac(s.precision),
                    frac(s.recall),
                    pct(s.mota),
                    if s.motp.is_nan() {
                        "-".into()
                    } else {
                        format!("{:.4}", s.motp)
                    },
                    pct(s.idf1)
                )?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(seq: &str, frame: u32, id: u64, class: Class, x: f64) -> TrackRecord {
        TrackRecord::new(seq, frame, id, class, [x, 0.0, 0.0])
    }

    #[test]
    fn per_class_restricts_both_sides_before_matching() {
        // A chair prediction sits on a table: class-agnostic overall matches
        // it, per class it is a table miss and a chair FP.
        let gt = vec![r("s", 0, 1, Class::Table, 0.0)];
        let pred = vec![r("s", 0, 5, Class::Chair, 0.1)];
        let rep = evaluate(&gt, &pred, &EvalConfig::default()).unwrap();
        assert_eq!(rep.overall.counts.matches, 1);
        let t = &rep.per_class["table"].counts;
        let c = &rep.per_class["chair"].counts;
        assert_eq!(
            (t.misses, t.false_positives, c.misses, c.false_positives),
            (1, 0, 0, 1)
        );
        // The chair class has no ground truth: its MOTA is −∞, shown as `-`.
        assert_eq!(rep.per_class["chair"].mota, f64::NEG_INFINITY);
        let table = rep.to_string();
        let chair = table.lines().find(|l| l.starts_with("chair")).unwrap();
        assert!(!table.contains("inf") && chair.contains(" - "), "{table}");
        let aware = evaluate(
            &gt,
            &pred,
            &EvalConfig {
                class_aware: true,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(
            (aware.overall.counts.matches, aware.overall.counts.misses),
            (0, 1)
        );
    }

    #[test]
    fn overall_sums_sequences_and_averaged_mota_averages() {
        let gt = vec![
            r("a", 0, 1, Class::Bed, 0.0),
            r("b", 0, 1, Class::Bed, 0.0),
            r("b", 1, 1, Class::Bed, 0.0),
        ];
        let pred = vec![r("a", 0, 1, Class::Bed, 0.0)];
        let rep = evaluate(&gt, &pred, &EvalConfig::default()).unwrap();
        assert_eq!(rep.overall.counts.gt, 3);
        assert_eq!(rep.overall.counts.misses, 2);
        assert!((rep.overall.mota - (1.0 - 2.0 / 3.0)).abs() < 1e-15);
        assert_eq!(rep.per_sequence["a"].mota, 1.0);
        assert_eq!(rep.per_sequence["b"].mota, 0.0);
        assert_eq!(rep.averaged_mota, 0.5);
    }

    #[test]
    fn paper_protocol_gate_and_averaging() {
        // 0.6 m apart: outside the 0.4 m gate, inside 0.4 m² (0.36 m²).
        let gt = vec![
            r("a", 0, 1, Class::Bed, 0.0),
            r("b", 0, 1, Class::Bed, 0.0),
            r("b", 0, 2, Class::Bed, 9.0),
        ];
        let pred = vec![
            r("a", 0, 1, Class::Bed, 0.6),
            r("b", 0, 1, Class::Bed, 0.0),
            r("b", 0, 9, Class::Bed, 5.0),
        ];
        let std = evaluate(&gt, &pred, &EvalConfig::default()).unwrap();
        assert_eq!(std.per_sequence["a"].counts.matches, 0);
        let paper = evaluate(&gt, &pred, &EvalConfig::paper()).unwrap();
        let a = &paper.per_sequence["a"];
        assert_eq!(a.counts.matches, 1);
        assert!((a.motp - 0.36).abs() < 1e-12);
        // Sequence a: P = R = 1; b: P = 1/2, R = 1/2. Averages 0.75.
        assert_eq!(paper.overall.precision, 0.75);
        assert_eq!(paper.overall.recall, 0.75);
        assert_eq!(paper.overall.f1, 0.75);
        // Accumulated would be 2/3.
        assert!(
            (Summary::from_counts(paper.overall.counts.clone()).precision - 2.0 / 3.0).abs()
                < 1e-15
        );
    }

    #[test]
    fn json_has_the_documented_keys() {
        let gt = vec![r("s", 0, 1, Class::Chair, 0.0)];
        let rep = evaluate(&gt, &[], &EvalConfig::default()).unwrap();
        let v: serde_json::Value = serde_json::from_str(&rep.to_json()).unwrap();
        for k in [
            "gt",
            "matches",
            "misses",
            "false_positives",
            "id_switches",
            "precision",
            "recall",
            "f1",
            "mota",
            "motp",
            "idf1",
        ] {
            assert!(v["overall"].get(k).is_some(), "missing {k}");
        }
        assert!(v["overall"]["precision"].is_null()); // 0/0
        assert_eq!(v["per_class"]["chair"]["misses"], 1);
        assert_eq!(v["per_sequence"]["s"]["gt"], 1);
    }

    #[test]
    fn box_iou_of_matched_pairs_per_class() {
        let mut g = r("s", 0, 1, Class::Sofa, 0.0);
        g.rotation = Some([1.0, 0.0, 0.0, 0.0]);
        g.extent = Some([2.0, 1.0, 1.0]);
        let mut p = g.clone();
        p.position = [0.2, 0.0, 0.0];
        p.id = 9;
        // Rotated by 90° about z: a 1×2×1 box at x = 0.2.
        let h = std::f64::consts::FRAC_PI_4;
        p.rotation = Some([h.cos(), 0.0, 0.0, h.sin()]);
        let rep = evaluate(&[g.clone()], &[p.clone()], &EvalConfig::default()).unwrap();
        assert_eq!(rep.box_iou.count, 1);
        let o = rep.box_iou.per_class["sofa"].0;
        // Overlap: x [-0.3, 0.7], y [-0.5, 0.5], z [-0.5, 0.5]: volume 1, union 2 + 2 - 1.
        assert!((o - 1.0 / 3.0).abs() < 1e-9, "{o}");
        assert!((rep.aabb_iou.overall - 1.0 / 3.0).abs() < 1e-9);
        // Without box columns nothing is reported.
        let rep = evaluate(
            &[r("s", 0, 1, Class::Sofa, 0.0)],
            &[p],
            &EvalConfig::default(),
        )
        .unwrap();
        assert_eq!(rep.box_iou.count, 0);
        assert!(rep.box_iou.overall.is_nan());
    }

    #[test]
    fn bad_threshold_is_rejected() {
        let e = evaluate(
            &[],
            &[],
            &EvalConfig {
                threshold: f64::NAN,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("threshold"), "{e}");
    }
}
