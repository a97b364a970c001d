//! 32³ solid occupancy of a NOCS-frame mesh: surface voxelization (exact
//! triangle–box overlap) plus an interior fill (every voxel that cannot be
//! reached from outside the grid without crossing the surface).
//!
//! ```
//! use motfront_gen::{render::demo::push_box, spec::Mesh, voxelize::voxelize};
//! let mut m = Mesh::default();
//! push_box(&mut m, [-0.5, -0.25, -0.25], [0.5, 0.25, 0.25], 0);
//! let g = voxelize(&m);
//! // A solid block; faces lying exactly on voxel boundaries mark the
//! // voxels on both sides (touching counts as overlapping).
//! assert!(g.get(16, 16, 16));
//! assert!(g.count() >= 32 * 16 * 16 && g.count() <= 32 * 18 * 18);
//! ```

use std::collections::VecDeque;

use motfront::{VoxelGrid, VOXEL_RES};

use crate::spec::Mesh;

const N: usize = VOXEL_RES;

/// Voxelizes a mesh given in NOCS coordinates (within [−0.5, 0.5]³; parts
/// outside are clipped to the grid).
pub fn voxelize(mesh: &Mesh) -> VoxelGrid {
    let mut grid = VoxelGrid::default();
    let vs = 1.0 / N as f64;
    let half = [0.5 * vs * (1.0 + 1e-6); 3];
    for t in &mesh.indices {
        let Some(tri) = tri_points(mesh, t) else {
            continue;
        };
        let lo = |a: usize| tri.iter().map(|p| p[a]).fold(f64::MAX, f64::min);
        let hi = |a: usize| tri.iter().map(|p| p[a]).fold(f64::MIN, f64::max);
        let range = |a: usize| {
            let i0 =
                (((lo(a) + 0.5) * N as f64).floor() as i64 - 1).clamp(0, N as i64 - 1) as usize;
            let i1 =
                (((hi(a) + 0.5) * N as f64).floor() as i64 + 1).clamp(0, N as i64 - 1) as usize;
            i0..=i1
        };
        let (ri, rj, rk) = (range(0), range(1), range(2));
        for i in ri {
            for j in rj.clone() {
                for k in rk.clone() {
                    let c = [
                        VoxelGrid::center(i),
                        VoxelGrid::center(j),
                        VoxelGrid::center(k),
                    ];
                    if tri_box_overlap(&c, &half, &tri) {
                        grid.data[VoxelGrid::index(i, j, k)] = 1;
                    }
                }
            }
        }
    }
    fill_interior(&mut grid);
    grid
}

fn tri_points(mesh: &Mesh, t: &[u32; 3]) -> Option<[[f64; 3]; 3]> {
    let p = |i: u32| mesh.positions.get(i as usize).map(|v| v.map(f64::from));
    Some([p(t[0])?, p(t[1])?, p(t[2])?])
}

/// Marks every empty voxel not 6-connected to the outside of the grid.
fn fill_interior(grid: &mut VoxelGrid) {
    // Flood fill over a padded grid of (N + 2)³ cells from a corner.
    let m = N + 2;
    let idx = |i: usize, j: usize, k: usize| (i * m + j) * m + k;
    let solid = |i: usize, j: usize, k: usize| {
        (1..=N).contains(&i)
            && (1..=N).contains(&j)
            && (1..=N).contains(&k)
            && grid.get(i - 1, j - 1, k - 1)
    };
    let mut outside = vec![false; m * m * m];
    let mut q = VecDeque::new();
    outside[0] = true;
    q.push_back((0usize, 0usize, 0usize));
    while let Some((i, j, k)) = q.pop_front() {
        let nb = [
            (i.wrapping_sub(1), j, k),
            (i + 1, j, k),
            (i, j.wrapping_sub(1), k),
            (i, j + 1, k),
            (i, j, k.wrapping_sub(1)),
            (i, j, k + 1),
        ];
        for (a, b, c) in nb {
            if a >= m || b >= m || c >= m || outside[idx(a, b, c)] || solid(a, b, c) {
                continue;
            }
            outside[idx(a, b, c)] = true;
            q.push_back((a, b, c));
        }
    }
    for i in 0..N {
        for j in 0..N {
            for k in 0..N {
                if !outside[idx(i + 1, j + 1, k + 1)] {
                    grid.data[VoxelGrid::index(i, j, k)] = 1;
                }
            }
        }
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Triangle / axis-aligned box overlap by the separating axis theorem
/// (Akenine-Möller): box axes, the triangle normal and the nine edge
/// cross products. Touching counts as overlapping.
pub fn tri_box_overlap(centre: &[f64; 3], half: &[f64; 3], tri: &[[f64; 3]; 3]) -> bool {
    let v = [
        sub(tri[0], *centre),
        sub(tri[1], *centre),
        sub(tri[2], *centre),
    ];
    // Box face normals.
    for a in 0..3 {
        let lo = v[0][a].min(v[1][a]).min(v[2][a]);
        let hi = v[0][a].max(v[1][a]).max(v[2][a]);
        if lo > half[a] || hi < -half[a] {
            return false;
        }
    }
    let e = [sub(v[1], v[0]), sub(v[2], v[1]), sub(v[0], v[2])];
    // Triangle normal.
    let n = cross(e[0], e[1]);
    let r = half[0] * n[0].abs() + half[1] * n[1].abs() + half[2] * n[2].abs();
    if dot(n, v[0]).abs() > r {
        return false;
    }
    // Edge cross box-axis.
    for edge in &e {
        for a in 0..3 {
            let mut axis = [0.0; 3];
            axis[a] = 1.0;
            let ax = cross(*edge, axis);
            let p = [dot(ax, v[0]), dot(ax, v[1]), dot(ax, v[2])];
            let r = half[0] * ax[0].abs() + half[1] * ax[1].abs() + half[2] * ax[2].abs();
            let lo = p[0].min(p[1]).min(p[2]);
            let hi = p[0].max(p[1]).max(p[2]);
            if lo > r || hi < -r {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::demo::push_box;
    use proptest::prelude::*;

    #[test]
    fn hollow_shell_is_filled_but_open_space_is_not() {
        // A table: top and legs; the space under the top stays empty.
        let asset = crate::render::demo::box_furniture(motfront::Class::Table, 1, 1.0);
        let g = voxelize(&asset.mesh);
        let count = g.count();
        assert!(count > 100 && count < N * N * N / 2, "{count}");
        // Centre of the grid is under the table top: empty.
        assert!(!g.get(16, 10, 16));
        // The top slab is solid.
        let top = VoxelGrid::voxel_of(&nalgebra::Point3::new(0.0, 0.28, 0.0)).unwrap();
        assert!(g.get(top.0, top.1, top.2));
    }

    #[test]
    fn separating_axis_cases() {
        let c = [0.0; 3];
        let h = [0.5; 3];
        assert!(tri_box_overlap(
            &c,
            &h,
            &[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        ));
        assert!(!tri_box_overlap(
            &c,
            &h,
            &[[2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [2.0, 1.0, 0.0]]
        ));
        // A big triangle passing diagonally near but outside the box corner.
        assert!(!tri_box_overlap(
            &c,
            &h,
            &[[1.0, 1.0, -5.0], [1.0, 1.0, 5.0], [2.5, -0.5, 0.0]]
        ));
        // Cutting through the box with no vertex inside.
        assert!(tri_box_overlap(
            &c,
            &h,
            &[[-5.0, -5.0, 0.1], [5.0, -5.0, 0.1], [0.0, 5.0, 0.1]]
        ));
    }

    proptest! {
        #[test]
        fn random_boxes_are_solid(lo in prop::array::uniform3(-0.5f32..0.0), hi in prop::array::uniform3(0.05f32..0.5)) {
            let mut m = Mesh::default();
            push_box(&mut m, lo, hi, 0);
            let g = voxelize(&m);
            // Every voxel whose centre is strictly inside is occupied.
            for i in 0..N { for j in 0..N { for k in 0..N {
                let c = [VoxelGrid::center(i), VoxelGrid::center(j), VoxelGrid::center(k)];
                let inside = (0..3).all(|a| c[a] > f64::from(lo[a]) && c[a] < f64::from(hi[a]));
                let far = (0..3).any(|a| c[a] < f64::from(lo[a]) - 1.0 / 32.0 || c[a] > f64::from(hi[a]) + 1.0 / 32.0);
                if inside { prop_assert!(g.get(i, j, k)); }
                if far { prop_assert!(!g.get(i, j, k)); }
            }}}
        }
    }
}
