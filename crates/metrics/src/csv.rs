//! The tracks CSV format: ground truth and predictions, one row per object
//! per frame (see `docs/metrics.md`).
//!
//! A header row names the columns, in any order. Required:
//! `sequence,frame,id,class,x,y,z`. Recognised optional columns are
//! `qw,qx,qy,qz` (rotation quaternion), `sx,sy,sz` (box extent, metres),
//! `scale` (NOCS-to-world scale) and `score`; an empty optional field means
//! "absent". Any other column is ignored. Fields are separated by commas and
//! never quoted, so a sequence name may not contain a comma, a quote or a
//! line break.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use motfront::{Class, Track};
use rayon::prelude::*;

use crate::hash::FxMap;
use crate::{Error, Result};

/// One object in one frame: a row of a tracks CSV file.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackRecord {
    /// Sequence (scene) name.
    pub sequence: String,
    /// 0-based frame index.
    pub frame: u32,
    /// Object or track id, unique within its sequence and frame.
    pub id: u64,
    /// Class.
    pub class: Class,
    /// Centre in world metres.
    pub position: [f64; 3],
    /// Rotation quaternion `[w, x, y, z]` (columns `qw,qx,qy,qz`).
    pub rotation: Option<[f64; 4]>,
    /// Box extent along the object's axes, metres (columns `sx,sy,sz`).
    pub extent: Option<[f64; 3]>,
    /// NOCS-to-world scale (column `scale`).
    pub scale: Option<f64>,
    /// Confidence (column `score`).
    pub score: Option<f64>,
}

impl TrackRecord {
    /// A record with only the required fields.
    pub fn new(
        sequence: impl Into<String>,
        frame: u32,
        id: u64,
        class: Class,
        position: [f64; 3],
    ) -> Self {
        Self {
            sequence: sequence.into(),
            frame,
            id,
            class,
            position,
            rotation: None,
            extent: None,
            scale: None,
            score: None,
        }
    }

    /// The row's rotation (`qw..qz`, normalised), the identity without one.
    pub fn unit_rotation(&self) -> nalgebra::UnitQuaternion<f64> {
        self.rotation
            .map_or_else(nalgebra::UnitQuaternion::identity, |[w, x, y, z]| {
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
            })
    }

    /// The record of a tracker output: position, rotation and scale from the
    /// pose, and the score.
    pub fn from_track(t: &Track) -> Self {
        Self {
            rotation: Some(t.pose.quaternion_wxyz()),
            extent: t.extent,
            scale: Some(t.pose.scale),
            score: Some(f64::from(t.score)),
            ..Self::new(
                t.sequence.clone(),
                t.frame as u32,
                t.track_id,
                t.class,
                t.pose.translation.into(),
            )
        }
    }
}

/// A quaternion shorter than this is no rotation (reader and writer).
const ZERO_QUATERNION: f64 = 1e-9;

fn quaternion_norm(q: &[f64; 4]) -> f64 {
    q.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The required columns, in the order the writer emits them.
pub const REQUIRED_COLUMNS: [&str; 7] = ["sequence", "frame", "id", "class", "x", "y", "z"];

#[derive(Clone, Copy, PartialEq, Eq)]
enum Col {
    Sequence,
    Frame,
    Id,
    Class,
    Pos(usize),
    Rot(usize),
    Ext(usize),
    Scale,
    Score,
    Ignored,
}

fn column_kind(name: &str) -> Col {
    match name {
        "sequence" => Col::Sequence,
        "frame" => Col::Frame,
        "id" => Col::Id,
        "class" => Col::Class,
        "x" => Col::Pos(0),
        "y" => Col::Pos(1),
        "z" => Col::Pos(2),
        "qw" => Col::Rot(0),
        "qx" => Col::Rot(1),
        "qy" => Col::Rot(2),
        "qz" => Col::Rot(3),
        "sx" => Col::Ext(0),
        "sy" => Col::Ext(1),
        "sz" => Col::Ext(2),
        "scale" => Col::Scale,
        "score" => Col::Score,
        _ => Col::Ignored,
    }
}

/// Reads a tracks CSV file. See [`parse_tracks`].
pub fn read_tracks(path: &Path) -> Result<Vec<TrackRecord>> {
    let bytes = std::fs::read(path).map_err(|e| Error::Io {
        path: path.into(),
        source: e,
    })?;
    parse_track_bytes(&bytes, path)
}

/// [`parse_tracks`] on bytes read from somewhere (standard input): text
/// that is not UTF-8 is refused, naming the byte and the line.
pub fn parse_track_bytes(bytes: &[u8], path: &Path) -> Result<Vec<TrackRecord>> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let at = e.valid_up_to();
        let line = bytes[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        Error::Csv {
            path: path.into(),
            line,
            column: "text".into(),
            message: format!(
                "not UTF-8 text (byte {at}): a tracks CSV is text; is this the right file?"
            ),
        }
    })?;
    parse_tracks(text, path)
}

/// Parses tracks CSV text; `path` is only used in error messages.
///
/// Rejects, naming the line and the column: a missing or duplicated header
/// column, a row with the wrong number of fields, an empty sequence name, a
/// frame or id that is not a non-negative integer, an unknown class, a
/// coordinate (or optional number) that does not parse or is not finite,
/// and an id that appears twice in one frame of one sequence. Blank lines
/// are skipped.
///
/// ```
/// let text = "sequence,frame,id,class,x,y,z,score\ns0,0,1,chair,0.5,1,0,0.9\n";
/// let rows = metrics::parse_tracks(text, "t.csv".as_ref()).unwrap();
/// assert_eq!(rows[0].position, [0.5, 1.0, 0.0]);
/// assert_eq!(rows[0].score, Some(0.9));
/// let bad = "sequence,frame,id,class,x,y,z\ns0,0,1,chair,0.5,nan,0\n";
/// let e = metrics::parse_tracks(bad, "t.csv".as_ref()).unwrap_err().to_string();
/// assert!(e.starts_with("t.csv:2: column 6 (y)"), "{e}");
/// ```
pub fn parse_tracks(text: &str, path: &Path) -> Result<Vec<TrackRecord>> {
    let err = |line: usize, column: String, message: String| Error::Csv {
        path: path.to_path_buf(),
        line,
        column,
        message,
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.strip_suffix('\r').unwrap_or(l)));
    let (hline, header) = loop {
        match lines.next() {
            Some((_, l)) if l.trim().is_empty() => continue,
            Some(h) => break h,
            None => return Err(err(1, "header".into(), "empty file: no header row".into())),
        }
    };
    if header.contains('\r') {
        return Err(err(
            hline,
            "header".into(),
            "lines end in bare carriage returns (classic Mac OS); end them in \\n or \\r\\n".into(),
        ));
    }
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    if !REQUIRED_COLUMNS.iter().any(|req| names.contains(req)) {
        let shown: String = header.chars().take(60).collect();
        return Err(err(
            hline,
            "header".into(),
            format!(
                "no header row: the first line must name the columns (required: {}), but it is \
                 `{shown}`",
                REQUIRED_COLUMNS.join(",")
            ),
        ));
    }
    let kinds: Vec<Col> = names.iter().map(|n| column_kind(n)).collect();
    for (i, n) in names.iter().enumerate() {
        if let Some(k) = names[..i].iter().position(|m| m == n) {
            return Err(err(
                hline,
                format!("{} ({n})", i + 1),
                format!("duplicate column `{n}` (also column {})", k + 1),
            ));
        }
    }
    for req in REQUIRED_COLUMNS {
        if !names.contains(&req) {
            return Err(err(
                hline,
                "header".into(),
                format!(
                    "missing required column `{req}` (required: {})",
                    REQUIRED_COLUMNS.join(",")
                ),
            ));
        }
    }
    // An optional group is all its columns or none: a header with only
    // some of them could never give a row a rotation or an extent.
    for (group, what) in [
        (&["qw", "qx", "qy", "qz"][..], "the rotation"),
        (&["sx", "sy", "sz"][..], "the extent"),
    ] {
        let missing: Vec<&str> = group
            .iter()
            .copied()
            .filter(|g| !names.contains(g))
            .collect();
        if !missing.is_empty() && missing.len() < group.len() {
            return Err(err(
                hline,
                "header".into(),
                format!(
                    "{what} columns {} are all needed, but `{}` {} missing",
                    group.join(","),
                    missing.join("`, `"),
                    if missing.len() == 1 { "is" } else { "are" }
                ),
            ));
        }
    }
    let colname = |i: usize| format!("{} ({})", i + 1, names[i]);

    // Rows are parsed in parallel chunks of lines; the result, and the error
    // reported (the first in line order), do not depend on the chunking.
    let body_off = text
        .match_indices('\n')
        .nth(hline - 1)
        .map_or(text.len(), |(i, _)| i + 1);
    let body = &text[body_off..];
    let parse_row = |lno: usize, line: &str| -> Result<TrackRecord> {
        let mut rec = TrackRecord::new(String::new(), 0, 0, Class::Chair, [0.0; 3]);
        let mut rot = [None; 4];
        let mut ext = [None; 3];
        let mut n = 0;
        for (i, field) in line.split(',').enumerate() {
            n = i + 1;
            let Some(&kind) = kinds.get(i) else {
                return Err(err(
                    lno,
                    format!("{}", i + 1),
                    format!("too many fields: the header has {} columns", names.len()),
                ));
            };
            let f = field.trim();
            let num = |f: &str| -> Result<f64> {
                let v: f64 = f
                    .parse()
                    .map_err(|_| err(lno, colname(i), format!("`{f}` is not a number")))?;
                if !v.is_finite() {
                    return Err(err(
                        lno,
                        colname(i),
                        format!("`{f}` is not a finite number"),
                    ));
                }
                Ok(v)
            };
            let opt = |f: &str| -> Result<Option<f64>> {
                if f.is_empty() {
                    Ok(None)
                } else {
                    num(f).map(Some)
                }
            };
            match kind {
                Col::Sequence => {
                    if f.is_empty() {
                        return Err(err(lno, colname(i), "empty sequence name".into()));
                    }
                    rec.sequence = f.to_string();
                }
                Col::Frame => {
                    rec.frame = f.parse().map_err(|_| {
                        let what = if !f.is_empty() && f.bytes().all(|b| b.is_ascii_digit()) {
                            format!("{f} is too large a frame index (at most {})", u32::MAX)
                        } else {
                            format!("`{f}` is not a frame index (a non-negative integer)")
                        };
                        err(lno, colname(i), what)
                    })?;
                }
                Col::Id => {
                    rec.id = f.parse().map_err(|_| {
                        err(
                            lno,
                            colname(i),
                            format!("`{f}` is not an id (a non-negative integer)"),
                        )
                    })?;
                }
                Col::Class => {
                    rec.class = f
                        .parse()
                        .map_err(|e: motfront::Error| err(lno, colname(i), e.to_string()))?;
                }
                Col::Pos(k) => rec.position[k] = num(f)?,
                Col::Rot(k) => rot[k] = opt(f)?,
                Col::Ext(k) => ext[k] = opt(f)?,
                Col::Scale => rec.scale = opt(f)?,
                Col::Score => rec.score = opt(f)?,
                Col::Ignored => {}
            }
        }
        if n < names.len() {
            return Err(err(
                lno,
                colname(n),
                format!(
                    "missing field: the row has {n} fields, the header has {}",
                    names.len()
                ),
            ));
        }
        rec.rotation = group(&rot, lno, &names, &kinds, Col::Rot, path)?;
        rec.extent = group(&ext, lno, &names, &kinds, Col::Ext, path)?;
        // A rotation must be one (its norm is taken out, as readers of
        // such files do), and a box and a scale must have a size: a zero
        // quaternion or a negative extent would score as an empty box.
        let column = |name: &str| colname(names.iter().position(|c| *c == name).unwrap_or(0));
        if let Some(q) = &mut rec.rotation {
            let n = quaternion_norm(q);
            if n < ZERO_QUATERNION {
                return Err(err(
                    lno,
                    column("qw"),
                    "a zero quaternion is no rotation".into(),
                ));
            }
            if (n - 1.0).abs() > 1e-9 {
                q.iter_mut().for_each(|v| *v /= n);
            }
        }
        if let Some(e) = rec.extent {
            if let Some(k) = e.iter().position(|&v| v <= 0.0) {
                return Err(err(
                    lno,
                    column(["sx", "sy", "sz"][k]),
                    format!("box size {} is not positive", e[k]),
                ));
            }
        }
        if let Some(s) = rec.scale.filter(|&s| s <= 0.0) {
            return Err(err(lno, column("scale"), format!("{s} is not positive")));
        }
        Ok(rec)
    };
    let chunks = split_chunks(body, 4 * rayon::current_num_threads().max(1));
    let mut first_lines = Vec::with_capacity(chunks.len());
    let mut l = hline + 1;
    for c in &chunks {
        first_lines.push(l);
        l += c.bytes().filter(|&b| b == b'\n').count() + 1;
    }
    type Chunk = (Vec<TrackRecord>, Vec<usize>, Option<Error>);
    let parsed: Vec<Chunk> = chunks
        .par_iter()
        .zip(first_lines.par_iter())
        .map(|(chunk, &first)| {
            let (mut recs, mut lines) = (Vec::new(), Vec::new());
            for (k, line) in chunk.split('\n').enumerate() {
                let line = line.strip_suffix('\r').unwrap_or(line);
                if line.trim().is_empty() {
                    continue;
                }
                match parse_row(first + k, line) {
                    Ok(r) => {
                        recs.push(r);
                        lines.push(first + k);
                    }
                    Err(e) => return (recs, lines, Some(e)),
                }
            }
            (recs, lines, None)
        })
        .collect();

    // Duplicate ids, in line order, up to the first parse error.
    let mut out = Vec::with_capacity(parsed.iter().map(|c| c.0.len()).sum());
    let mut seen: FxMap<(usize, u32, u64), usize> = FxMap::default();
    let mut seq_ids: HashMap<&str, usize> = HashMap::new();
    let mut parse_error = None;
    let mut recs_lines = Vec::new();
    for (recs, lines, e) in parsed {
        recs_lines.push((recs, lines));
        if e.is_some() {
            parse_error = e;
            break;
        }
    }
    for (recs, lines) in &recs_lines {
        for (rec, &lno) in recs.iter().zip(lines) {
            let next = seq_ids.len();
            let sid = *seq_ids.entry(rec.sequence.as_str()).or_insert(next);
            if let Some(first) = seen.insert((sid, rec.frame, rec.id), lno) {
                let i = kinds.iter().position(|k| *k == Col::Id).unwrap_or(0);
                return Err(err(
                    lno,
                    colname(i),
                    format!(
                        "duplicate id {} in sequence `{}` frame {} (first on line {first})",
                        rec.id, rec.sequence, rec.frame
                    ),
                ));
            }
        }
    }
    if let Some(e) = parse_error {
        return Err(e);
    }
    drop(seq_ids);
    for (recs, _) in recs_lines {
        out.extend(recs);
    }
    Ok(out)
}

/// Splits text into about `n` pieces at line boundaries (each piece but the
/// last ends just after a `\n`, which is dropped).
fn split_chunks(text: &str, n: usize) -> Vec<&str> {
    let target = (text.len() / n.max(1)).max(1 << 16);
    let mut out = Vec::new();
    let mut rest = text;
    while rest.len() > target {
        match rest[target..].find('\n') {
            Some(k) => {
                out.push(&rest[..target + k]);
                rest = &rest[target + k + 1..];
            }
            None => break,
        }
    }
    out.push(rest);
    out
}

/// All fields of an optional group (`qw..qz`, `sx..sz`) or none of them.
fn group<const N: usize>(
    vals: &[Option<f64>; N],
    line: usize,
    names: &[&str],
    kinds: &[Col],
    ctor: fn(usize) -> Col,
    path: &Path,
) -> Result<Option<[f64; N]>> {
    if vals.iter().all(Option::is_none) {
        return Ok(None);
    }
    let mut out = [0.0; N];
    for (k, v) in vals.iter().enumerate() {
        match v {
            Some(v) => out[k] = *v,
            None => {
                let (column, what) = match kinds.iter().position(|c| *c == ctor(k)) {
                    Some(i) => (format!("{} ({})", i + 1, names[i]), "is empty"),
                    None => ("header".to_string(), "is missing"),
                };
                return Err(Error::Csv {
                    path: path.to_path_buf(),
                    line,
                    column,
                    message: format!(
                        "partial group: field {} {what} while others of its group are set",
                        k + 1
                    ),
                });
            }
        }
    }
    Ok(Some(out))
}

/// Formats records as tracks CSV text. The header has the required columns,
/// then each optional group that any record has (`qw,qx,qy,qz`, `sx,sy,sz`,
/// `scale`, `score`); records without it leave those fields empty. Numbers
/// are written in shortest round-trip form, so reading gives back the same
/// values bit for bit.
///
/// Fails if a sequence name is empty or contains a comma, quote or line
/// break, a number is not finite, a quaternion is zero, or a box size or
/// scale is not positive (what [`parse_tracks`] refuses).
pub fn format_tracks(records: &[TrackRecord]) -> Result<String> {
    let has_rot = records.iter().any(|r| r.rotation.is_some());
    let has_ext = records.iter().any(|r| r.extent.is_some());
    let has_scale = records.iter().any(|r| r.scale.is_some());
    let has_score = records.iter().any(|r| r.score.is_some());
    let mut s = String::with_capacity(64 * (records.len() + 1));
    s.push_str(&REQUIRED_COLUMNS.join(","));
    if has_rot {
        s.push_str(",qw,qx,qy,qz");
    }
    if has_ext {
        s.push_str(",sx,sy,sz");
    }
    if has_scale {
        s.push_str(",scale");
    }
    if has_score {
        s.push_str(",score");
    }
    s.push('\n');
    let bad = |i: usize, message: String| Error::Config {
        name: "records",
        message: format!("record {i}: {message}"),
    };
    for (i, r) in records.iter().enumerate() {
        if !motfront::validate::is_csv_safe_name(&r.sequence) {
            return Err(bad(
                i,
                format!("sequence name {:?} cannot be written to CSV", r.sequence),
            ));
        }
        let finite = r.position.iter().all(|v| v.is_finite())
            && r.rotation.is_none_or(|q| q.iter().all(|v| v.is_finite()))
            && r.extent.is_none_or(|q| q.iter().all(|v| v.is_finite()))
            && r.scale.is_none_or(f64::is_finite)
            && r.score.is_none_or(f64::is_finite);
        if !finite {
            return Err(bad(i, "a number is not finite".into()));
        }
        // What the reader refuses is not written either.
        if r.rotation
            .is_some_and(|q| quaternion_norm(&q) < ZERO_QUATERNION)
        {
            return Err(bad(i, "a zero quaternion is no rotation".into()));
        }
        if r.extent.is_some_and(|e| e.iter().any(|&v| v <= 0.0))
            || r.scale.is_some_and(|s| s <= 0.0)
        {
            return Err(bad(i, "a box size or scale is not positive".into()));
        }
        let [x, y, z] = r.position;
        let _ = write!(
            s,
            "{},{},{},{},{x},{y},{z}",
            r.sequence, r.frame, r.id, r.class
        );
        let mut opt = |present: bool, vals: Option<&[f64]>, n: usize| {
            if !present {
                return;
            }
            for k in 0..n {
                s.push(',');
                if let Some(v) = vals {
                    let _ = write!(s, "{}", v[k]);
                }
            }
        };
        opt(has_rot, r.rotation.as_ref().map(|v| &v[..]), 4);
        opt(has_ext, r.extent.as_ref().map(|v| &v[..]), 3);
        opt(has_scale, r.scale.as_ref().map(std::slice::from_ref), 1);
        opt(has_score, r.score.as_ref().map(std::slice::from_ref), 1);
        s.push('\n');
    }
    Ok(s)
}

/// Writes records as a tracks CSV file, atomically (see [`format_tracks`]).
pub fn write_tracks(path: &Path, records: &[TrackRecord]) -> Result<()> {
    let text = format_tracks(records)?;
    motfront::io::write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// Writes tracker output as a tracks CSV file (pose and score columns), the
/// format `mot track` emits.
pub fn write_track_outputs(path: &Path, tracks: &[Track]) -> Result<()> {
    let recs: Vec<TrackRecord> = tracks.iter().map(TrackRecord::from_track).collect();
    write_tracks(path, &recs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Vec<TrackRecord>> {
        parse_tracks(s, Path::new("f.csv"))
    }

    fn err(s: &str) -> String {
        parse(s).unwrap_err().to_string()
    }

    const H: &str = "sequence,frame,id,class,x,y,z\n";

    #[test]
    fn columns_in_any_order_and_extras_ignored() {
        let rows =
            parse("z,foo,class,id,frame,sequence,y,x\r\n3,bar,sofa,7,2,s1,2,1\r\n\n").unwrap();
        assert_eq!(
            rows,
            vec![TrackRecord::new("s1", 2, 7, Class::Sofa, [1.0, 2.0, 3.0])]
        );
    }

    #[test]
    fn malformed_rows_name_line_and_column() {
        let cases = [
            (
                format!("{H}s,0,1,chair,1,2\n"),
                "f.csv:2: column 7 (z): missing field",
            ),
            (
                format!("{H}s,0,1,chair,1,2,3,4\n"),
                "f.csv:2: column 8: too many fields",
            ),
            (
                format!("{H}s,0,1,chair,1,abc,3\n"),
                "f.csv:2: column 6 (y): `abc` is not a number",
            ),
            (
                format!("{H}s,0,1,chair,NaN,2,3\n"),
                "f.csv:2: column 5 (x): `NaN` is not a finite",
            ),
            (
                format!("{H}s,0,1,chair,inf,2,3\n"),
                "f.csv:2: column 5 (x): `inf` is not a finite",
            ),
            (
                format!("{H}s,0,1,lamp,1,2,3\n"),
                "f.csv:2: column 4 (class): unknown class `lamp`",
            ),
            (
                format!("{H}s,-1,1,chair,1,2,3\n"),
                "f.csv:2: column 2 (frame): `-1` is not a frame",
            ),
            (
                format!("{H}s,4294967296,1,chair,1,2,3\n"),
                "f.csv:2: column 2 (frame): 4294967296 is too large a frame index (at most 4294967295)",
            ),
            (
                format!("{H}s,0,1.5,chair,1,2,3\n"),
                "f.csv:2: column 3 (id): `1.5` is not an id",
            ),
            (
                format!("{H},0,1,chair,1,2,3\n"),
                "f.csv:2: column 1 (sequence): empty",
            ),
            (
                format!("{H}s,0,1,chair,1,2,3\ns,1,1,chair,1,2,3\n\ns,0,1,bed,1,2,3\n"),
                "f.csv:5: column 3 (id): duplicate id 1 in sequence `s` frame 0 (first on line 2)",
            ),
            (
                "sequence,frame,id,class,x,y\ns,0,1,chair,1,2\n".into(),
                "f.csv:1: column header: missing required column `z`",
            ),
            (
                "sequence,frame,id,class,x,y,z,x\n".into(),
                "f.csv:1: column 8 (x): duplicate column `x`",
            ),
            (String::new(), "f.csv:1: column header: empty file"),
            (
                "sequence,frame,id,class,x,y,z,qw,qx\ns,0,1,chair,1,2,3,1,0\n".into(),
                "f.csv:1: column header: the rotation columns qw,qx,qy,qz are all needed, but \
                 `qy`, `qz` are missing",
            ),
            (
                "sequence,frame,id,class,x,y,z,sx,sy\ns,0,1,chair,1,2,3,1,1\n".into(),
                "f.csv:1: column header: the extent columns sx,sy,sz are all needed, but `sz` is \
                 missing",
            ),
            (
                "s,0,1,chair,1,2,3\ns,1,1,chair,1,2,3\n".into(),
                "f.csv:1: column header: no header row: the first line must name the columns",
            ),
            (
                format!("{H}s,0,1,chair,1,2,3\n").replace('\n', "\r"),
                "f.csv:1: column header: lines end in bare carriage returns",
            ),
            (
                "sequence,frame,id,class,x,y,z,qw,qx,qy,qz\ns,0,1,chair,1,2,3,1,0,,0\n".to_string(),
                "f.csv:2: column 10 (qy): partial group",
            ),
        ];
        for (text, want) in cases {
            let e = err(&text);
            assert!(e.starts_with(want), "got `{e}`, want prefix `{want}`");
        }
    }

    #[test]
    fn a_file_that_is_not_text_is_named_with_its_line() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let p = dir.path().join("t.csv");
        let mut bytes = format!("{H}s,0,1,chair,1,2,3\n").into_bytes();
        bytes.extend([0xff, 0xfe, 0x00]);
        std::fs::write(&p, bytes)?;
        let e = read_tracks(&p).unwrap_err().to_string();
        assert!(e.contains("t.csv:3: column text: not UTF-8 text"), "{e}");
        Ok(())
    }

    #[test]
    fn large_files_parse_in_chunks_with_exact_line_numbers() {
        // Over 1 MiB: many chunks. Line k + 2 holds frame k.
        let mut text = String::from(H);
        for k in 0..40_000 {
            text.push_str(&format!("seq,{k},1,chair,{k}.5,2,3\r\n"));
            if k % 1000 == 0 {
                text.push('\n'); // blank lines count as lines
            }
        }
        let rows = parse(&text).unwrap();
        assert_eq!(rows.len(), 40_000);
        assert!(rows.iter().enumerate().all(|(k, r)| r.frame as usize == k));
        // Line numbers of errors and duplicates far from the start.
        let lines: Vec<&str> = text.split('\n').collect();
        let n = 30_123;
        assert!(lines[n - 1].starts_with("seq,"), "{}", lines[n - 1]);
        let mut bad = lines.clone();
        bad[n - 1] = "seq,1,1,chair,x,2,3";
        let e = err(&bad.join("\n"));
        assert!(e.starts_with(&format!("f.csv:{n}: column 5 (x)")), "{e}");
        // A duplicate before a parse error is reported first, and vice versa.
        let mut dup = lines.clone();
        dup[n - 1] = lines[20].trim_end();
        dup[35_000] = "seq,1,1,chair,x,2,3";
        let e = err(&dup.join("\n"));
        assert!(
            e.starts_with(&format!("f.csv:{n}: column 3 (id): duplicate")),
            "{e}"
        );
        dup[100] = "seq,1,1,chair,x,2,3";
        let e = err(&dup.join("\n"));
        assert!(e.starts_with("f.csv:101: column 5 (x)"), "{e}");
    }

    #[test]
    fn same_id_in_other_frame_or_sequence_is_fine() {
        let rows = parse(&format!(
            "{H}s,0,1,chair,1,2,3\ns,1,1,chair,1,2,3\nt,0,1,chair,1,2,3\n"
        ))
        .unwrap();
        assert_eq!(rows.len(), 3);
    }

    #[test]
    fn write_read_roundtrip_is_bit_exact() {
        let mut a = TrackRecord::new(
            "scene_0001",
            3,
            12,
            Class::TvStand,
            [0.1 + 0.2, -1e-300, 123456.789],
        );
        a.rotation = Some([0.5f64.sqrt(), 0.0, -(0.5f64.sqrt()), 1e-17]);
        a.score = Some(0.3);
        let mut b = TrackRecord::new("scene_0001", 4, 12, Class::Bed, [1.0 / 3.0, 2.0, 3.0]);
        b.extent = Some([0.7, 0.8, 0.9]);
        let text = format_tracks(&[a.clone(), b.clone()]).unwrap();
        assert!(
            text.starts_with("sequence,frame,id,class,x,y,z,qw,qx,qy,qz,sx,sy,sz,score\n"),
            "{text}"
        );
        assert_eq!(parse(&text).unwrap(), vec![a, b]);
    }

    #[test]
    fn writer_rejects_unwritable_names() {
        let r = TrackRecord::new("a,b", 0, 1, Class::Chair, [0.0; 3]);
        assert!(format_tracks(&[r]).is_err());
        let r = TrackRecord::new("a", 0, 1, Class::Chair, [f64::NAN, 0.0, 0.0]);
        assert!(format_tracks(&[r]).is_err());
    }

    #[test]
    fn rotations_are_normalised_and_sizes_must_be_positive() {
        let p = Path::new("t.csv");
        let head = "sequence,frame,id,class,x,y,z,qw,qx,qy,qz,sx,sy,sz,scale\n";
        let rows = parse_tracks(&format!("{head}s,0,1,chair,0,0,0,2,0,0,0,1,1,1,1\n"), p).unwrap();
        assert_eq!(rows[0].rotation, Some([1.0, 0.0, 0.0, 0.0]));
        for (row, want) in [
            ("s,0,1,chair,0,0,0,0,0,0,0,1,1,1,1", "zero quaternion"),
            ("s,0,1,chair,0,0,0,1,0,0,0,1,-1,1,1", "not positive"),
            ("s,0,1,chair,0,0,0,1,0,0,0,1,1,1,0", "not positive"),
        ] {
            let e = parse_tracks(&format!("{head}{row}\n"), p)
                .unwrap_err()
                .to_string();
            assert!(e.contains(want) && e.contains("t.csv:2"), "{e}");
        }
    }

    #[test]
    fn writes_tracks_with_pose_and_score() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let p = dir.path().join("t.csv");
        let pose = motfront::Pose::new(
            nalgebra::Vector3::new(1.0, 2.0, 3.0),
            nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
            0.8,
        );
        let t = Track {
            sequence: "s".into(),
            frame: 2,
            track_id: 9,
            class: Class::Chair,
            pose,
            extent: Some([0.4, 0.5, 0.6]),
            score: 0.5,
        };
        write_track_outputs(&p, &[t])?;
        let rows = read_tracks(&p)?;
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].position, [1.0, 2.0, 3.0]);
        assert_eq!(rows[0].scale, Some(0.8));
        assert_eq!(rows[0].extent, Some([0.4, 0.5, 0.6]));
        assert_eq!(rows[0].rotation, Some(pose.quaternion_wxyz()));
        assert_eq!(rows[0].score, Some(0.5));
        Ok(())
    }
}
