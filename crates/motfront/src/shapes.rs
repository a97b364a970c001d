//! Track shapes: the reconstructions `mot track --shapes DIR` writes and
//! `mot eval --shapes DIR` scores.
//!
//! `DIR/shapes.json` ([`ShapesIndex`], written last) lists one entry per
//! track. Each track's shape is a 32³ occupancy grid in its NOCS frame, as
//! `voxels/<instance>.npy` of a scene ([`crate::io::encode_voxels_npy`]),
//! and the same grid's surface as a Wavefront OBJ mesh ([`encode_voxel_obj`])
//! in NOCS units: a tracks CSV row's pose (scale, rotation, position) maps
//! it into the world in that row's frame. File names are relative to `DIR`.

use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::io::{read_json, write_json};
use crate::{Class, Error, Result, VoxelGrid, VOXEL_RES};

/// The index file of a shapes folder.
pub const SHAPES_FILE: &str = "shapes.json";

/// Version of the shapes folder's layout.
pub const SHAPES_FORMAT_VERSION: u32 = 1;

/// `shapes.json`: what a shapes folder holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapesIndex {
    /// [`SHAPES_FORMAT_VERSION`].
    pub format_version: u32,
    /// How the shapes were made, for the record (`mot track`'s tracker and
    /// detection source).
    #[serde(default)]
    pub made_by: String,
    /// One entry per track, in (sequence, track id) order.
    pub shapes: Vec<ShapeEntry>,
}

/// One track's shape files.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeEntry {
    /// The tracks' `sequence`.
    pub sequence: String,
    /// The track's `id`.
    pub track_id: u64,
    /// The track's class (the most frequent among the detections fused).
    pub class: Class,
    /// The detections whose grids were fused.
    pub detections: usize,
    /// Occupied voxels of the grid.
    pub occupied: usize,
    /// The occupancy grid (`.npy`), relative to the folder.
    pub npy: PathBuf,
    /// The surface mesh (`.obj`), relative to the folder.
    pub obj: PathBuf,
}

/// A folder name for a sequence's shapes: its characters outside
/// `[A-Za-z0-9._-]` become `_`, and a name of dots alone gets a leading
/// `_`, so that any sequence name is one path component inside the folder.
pub fn sequence_folder(sequence: &str) -> String {
    let s: String = sequence
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() || s.chars().all(|c| c == '.') {
        format!("_{s}")
    } else {
        s
    }
}

/// Whether `p` is `FOLDER/NAME.ext` inside the shapes folder: two plain
/// components (`.` components aside), the second ending in `.ext`.
fn is_shape_file(p: &Path, ext: &str) -> bool {
    let parts: Vec<Component> = p
        .components()
        .filter(|c| !matches!(c, Component::CurDir))
        .collect();
    parts.len() == 2
        && parts.iter().all(|c| matches!(c, Component::Normal(_)))
        && p.extension().is_some_and(|x| x == ext)
}

/// `p` without its `.` components.
fn plain(p: &Path) -> PathBuf {
    p.components()
        .filter(|c| !matches!(c, Component::CurDir))
        .collect()
}

impl ShapesIndex {
    /// Checks the index read from `path`: its version, sequence names the
    /// tracks CSV can hold, one entry per (sequence, track), and file names
    /// inside the folder.
    pub fn check(&self, path: &Path) -> Result<()> {
        if self.format_version != SHAPES_FORMAT_VERSION {
            return Err(Error::invalid(
                path,
                "format_version",
                format!(
                    "{} is not a version this build reads ({SHAPES_FORMAT_VERSION})",
                    self.format_version
                ),
            ));
        }
        let mut seen = std::collections::BTreeSet::new();
        let mut files = std::collections::BTreeSet::new();
        for (i, e) in self.shapes.iter().enumerate() {
            let field = |f: &str| format!("shapes[{i}].{f}");
            if !crate::validate::is_csv_safe_name(&e.sequence) {
                return Err(Error::invalid(
                    path,
                    field("sequence"),
                    format!("{:?} is not a sequence name of a tracks CSV", e.sequence),
                ));
            }
            if !seen.insert((e.sequence.as_str(), e.track_id)) {
                return Err(Error::invalid(
                    path,
                    field("track_id"),
                    format!(
                        "a second entry for track {} of `{}`",
                        e.track_id, e.sequence
                    ),
                ));
            }
            for (f, p) in [("npy", &e.npy), ("obj", &e.obj)] {
                if !is_shape_file(p, f) {
                    return Err(Error::invalid(
                        path,
                        field(f),
                        format!(
                            "{:?} is not a file SEQUENCE_FOLDER/NAME.{f} inside the shapes folder",
                            p.display().to_string()
                        ),
                    ));
                }
                if !files.insert(plain(p)) {
                    return Err(Error::invalid(
                        path,
                        field(f),
                        format!("{} is also another entry's file", p.display()),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Reads and checks `dir/shapes.json`.
pub fn read_shapes_index(dir: &Path) -> Result<ShapesIndex> {
    let path = dir.join(SHAPES_FILE);
    let idx: ShapesIndex = read_json(&path)?;
    idx.check(&path)?;
    Ok(idx)
}

/// Writes `dir/shapes.json` atomically.
pub fn write_shapes_index(dir: &Path, idx: &ShapesIndex) -> Result<()> {
    write_json(&dir.join(SHAPES_FILE), idx)
}

/// The surface of a voxel grid as a Wavefront OBJ mesh in NOCS units
/// (voxel `(i, j, k)` spans `−0.5 + i/32 … −0.5 + (i+1)/32` on x, and so
/// on): one quad for each face between an occupied voxel and an empty one
/// or the outside, wound counter-clockwise seen from outside (outward
/// normals), vertices shared between faces and numbered in the order
/// first used. The surface is closed; where two voxels touch along an
/// edge or at a corner alone it is not a manifold (that edge has four
/// faces, that vertex two fans). `comments` go first, each on a `#` line; then `o name`. An
/// empty grid gives the comments and the name alone.
pub fn encode_voxel_obj(grid: &VoxelGrid, name: &str, comments: &[String]) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    for c in comments {
        for line in c.lines() {
            let _ = writeln!(out, "# {line}");
        }
    }
    let _ = writeln!(out, "o {name}");
    let surface = voxel_surface(grid);
    for v in &surface.vertices {
        let _ = writeln!(out, "v {} {} {}", v[0], v[1], v[2]);
    }
    for q in &surface.quads {
        let _ = writeln!(out, "f {} {} {} {}", q[0] + 1, q[1] + 1, q[2] + 1, q[3] + 1);
    }
    out
}

/// The surface of a voxel grid ([`voxel_surface`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VoxelSurface {
    /// Vertex positions in NOCS units, in the order first used.
    pub vertices: Vec<[f64; 3]>,
    /// Quads (0-based vertex indices), counter-clockwise seen from outside.
    pub quads: Vec<[u32; 4]>,
}

/// The faces between the occupied voxels of `grid` and the empty ones or
/// the grid's outside, as [`encode_voxel_obj`] writes them.
pub fn voxel_surface(grid: &VoxelGrid) -> VoxelSurface {
    let n = VOXEL_RES;
    let lattice = n + 1;
    let mut out = VoxelSurface::default();
    // Vertex numbers (1-based; 0 = not yet used) of the lattice points.
    let mut vid = vec![0u32; lattice * lattice * lattice];
    let coord = |x: usize| -0.5 + x as f64 / n as f64;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if !grid.get(i, j, k) {
                    continue;
                }
                let v = [i, j, k];
                for a in 0..3 {
                    for side in [1isize, -1] {
                        let mut nb = v.map(|x| x as isize);
                        nb[a] += side;
                        if grid.occupied(nb[0], nb[1], nb[2]) {
                            continue;
                        }
                        // The face's plane along axis a, its square over
                        // the next two axes (b, c) in cyclic order, so
                        // that b × c = a: (0,0), (1,0), (1,1), (0,1) is
                        // counter-clockwise seen from +a.
                        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
                        let mut corners = [(0, 0), (1, 0), (1, 1), (0, 1)];
                        if side < 0 {
                            corners.reverse();
                        }
                        let mut quad = [0u32; 4];
                        for (q, (db, dc)) in quad.iter_mut().zip(corners) {
                            let mut p = v;
                            if side > 0 {
                                p[a] += 1;
                            }
                            p[b] += db;
                            p[c] += dc;
                            let slot = &mut vid[(p[0] * lattice + p[1]) * lattice + p[2]];
                            if *slot == 0 {
                                out.vertices.push(p.map(coord));
                                *slot = out.vertices.len() as u32;
                            }
                            *q = *slot - 1;
                        }
                        out.quads.push(quad);
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (vertices, faces as vertex index lists) of an OBJ text.
    fn parse(obj: &str) -> (Vec<[f64; 3]>, Vec<Vec<usize>>) {
        let (mut v, mut f) = (Vec::new(), Vec::new());
        for l in obj.lines() {
            let mut it = l.split_whitespace();
            match it.next() {
                Some("v") => {
                    let c: Vec<f64> = it.map(|x| x.parse().expect("number")).collect();
                    v.push([c[0], c[1], c[2]]);
                }
                Some("f") => f.push(it.map(|x| x.parse::<usize>().expect("index") - 1).collect()),
                _ => {}
            }
        }
        (v, f)
    }

    fn grid(cells: &[(usize, usize, usize)]) -> VoxelGrid {
        let mut g = VoxelGrid::default();
        for &(i, j, k) in cells {
            g.data[VoxelGrid::index(i, j, k)] = 1;
        }
        g
    }

    #[test]
    fn the_mesh_is_the_closed_outward_surface_of_the_voxels() {
        // One voxel: a cube; two side by side: a box of 10 faces; one in a
        // corner of the grid; an L of three.
        for (cells, verts, faces, diagonal) in [
            (vec![(3, 4, 5)], 8, 6, false),
            (vec![(3, 4, 5), (4, 4, 5)], 12, 10, false),
            (vec![(31, 0, 31)], 8, 6, false),
            (vec![(0, 0, 0), (1, 0, 0), (0, 1, 0)], 16, 14, false),
            // Two voxels sharing one edge: two cubes, the edge's two
            // vertices shared.
            (vec![(5, 5, 5), (6, 6, 5)], 14, 12, true),
        ] {
            let g = grid(&cells);
            let (v, f) = parse(&encode_voxel_obj(&g, "t", &[]));
            assert_eq!((v.len(), f.len()), (verts, faces), "{cells:?}");
            // Closed: every edge is used as often in each direction (once,
            // but twice where two voxels touch along an edge alone: the
            // surface is not a manifold there).
            let mut edges = std::collections::BTreeMap::new();
            for q in &f {
                for e in 0..4 {
                    *edges.entry((q[e], q[(e + 1) % 4])).or_insert(0) += 1;
                }
            }
            for (&(a, b), &n) in &edges {
                assert_eq!(Some(&n), edges.get(&(b, a)), "{cells:?}");
                assert!(
                    n == 1 || (n == 2 && diagonal),
                    "{cells:?}: edge used {n} times"
                );
            }
            // Outward: each face's normal points away from its voxel's
            // centre, and the face lies on that voxel's boundary.
            for q in &f {
                let p = q.iter().map(|&i| v[i]).collect::<Vec<_>>();
                let d = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
                let (u, w) = (d(p[1], p[0]), d(p[2], p[1]));
                let nrm = [
                    u[1] * w[2] - u[2] * w[1],
                    u[2] * w[0] - u[0] * w[2],
                    u[0] * w[1] - u[1] * w[0],
                ];
                let centre: [f64; 3] =
                    std::array::from_fn(|a| p.iter().map(|x| x[a]).sum::<f64>() / 4.0);
                // The voxel behind the face: half a voxel inward.
                let a = (0..3).max_by(|&x, &y| nrm[x].abs().total_cmp(&nrm[y].abs()));
                let a = a.expect("an axis");
                let inward: [f64; 3] = std::array::from_fn(|b| {
                    centre[b]
                        - if b == a {
                            nrm[a].signum() * 0.5 / 32.0
                        } else {
                            0.0
                        }
                });
                let cell = VoxelGrid::voxel_of(&nalgebra::Point3::from(inward));
                assert!(cell.is_some_and(|c| cells.contains(&c)), "{cells:?}: {q:?}");
            }
        }
        // Coordinates are NOCS: the grid's corner voxel spans −0.5 … −0.5 + 1/32.
        let (v, _) = parse(&encode_voxel_obj(&grid(&[(0, 0, 0)]), "t", &[]));
        assert!(v.contains(&[-0.5, -0.5, -0.5]) && v.contains(&[-0.46875, -0.46875, -0.46875]));
        // An empty grid: comments and the name.
        let e = encode_voxel_obj(&VoxelGrid::default(), "empty", &["a\nb".into()]);
        assert_eq!(e, "# a\n# b\no empty\n");
    }

    #[test]
    fn folder_names_are_one_safe_component() {
        assert_eq!(sequence_folder("scene_00001"), "scene_00001");
        assert_eq!(sequence_folder("a/b c"), "a_b_c");
        assert_eq!(sequence_folder(".."), "_..");
        assert_eq!(sequence_folder("é"), "_");
    }

    #[test]
    fn the_index_is_checked_naming_the_field() {
        let dir = tempfile::tempdir().expect("tempdir");
        let entry = ShapeEntry {
            sequence: "s".into(),
            track_id: 3,
            class: Class::Chair,
            detections: 2,
            occupied: 10,
            npy: "s/3.npy".into(),
            obj: "s/3.obj".into(),
        };
        let mut idx = ShapesIndex {
            format_version: SHAPES_FORMAT_VERSION,
            made_by: String::new(),
            shapes: vec![entry.clone()],
        };
        write_shapes_index(dir.path(), &idx).expect("write");
        assert_eq!(read_shapes_index(dir.path()).expect("read"), idx);
        type Edit = fn(&mut ShapesIndex);
        let cases: [(&str, Edit); 8] = [
            ("format_version", |i| i.format_version = 9),
            ("shapes[1].track_id", |i| i.shapes.push(i.shapes[0].clone())),
            ("shapes[0].npy", |i| i.shapes[0].npy = "../x.npy".into()),
            ("shapes[0].npy", |i| i.shapes[0].npy = "s/3.obj".into()),
            ("shapes[0].obj", |i| i.shapes[0].obj = SHAPES_FILE.into()),
            ("shapes[0].obj", |i| i.shapes[0].obj = "a/b/3.obj".into()),
            ("shapes[1].npy", |i| {
                let mut e = i.shapes[0].clone();
                e.track_id = 4;
                e.obj = "s/4.obj".into();
                i.shapes.push(e);
            }),
            ("shapes[0].sequence", |i| {
                i.shapes[0].sequence = "a,b".into()
            }),
        ];
        for (field, edit) in cases {
            let mut bad = idx.clone();
            edit(&mut bad);
            write_shapes_index(dir.path(), &bad).expect("write");
            let e = read_shapes_index(dir.path()).expect_err(field).to_string();
            assert!(e.contains(field) && e.contains(SHAPES_FILE), "{field}: {e}");
        }
        // `.` components are fine; a root is not.
        idx.shapes[0].npy = "./s/3.npy".into();
        idx.check(Path::new("x")).expect("./ is inside");
        idx.shapes[0].obj = "/abs/3.obj".into();
        assert!(idx.check(Path::new("x")).is_err());
    }
}
