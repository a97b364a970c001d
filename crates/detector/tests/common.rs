//! Shared fixtures: a tiny synthetic frame with two objects.

use std::sync::Arc;

use detector::data::{Annotated, GtObject};
use motfront::io::FrameImages;
use motfront::{Class, VoxelGrid};

/// A 64×48 frame with a chair and a table, flat-coloured, with NOCS ramps
/// and half-full voxel grids.
pub fn synthetic_frame() -> Annotated {
    let (w, h) = (64usize, 48usize);
    let n = w * h;
    let mut a = Annotated {
        images: FrameImages {
            width: w as u32,
            height: h as u32,
            rgb: vec![40; 3 * n],
            depth: vec![3.0; n],
            instance: vec![0; n],
            nocs: vec![0; 3 * n],
        },
        objects: Vec::new(),
    };
    let rects = [
        (1u16, Class::Chair, (6, 8, 26, 36), [200u8, 60, 60]),
        (2u16, Class::Table, (34, 12, 60, 40), [60, 200, 90]),
    ];
    for (id, class, (x0, y0, x1, y1), col) in rects {
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * w + x;
                a.images.instance[i] = id;
                a.images.rgb[3 * i..3 * i + 3].copy_from_slice(&col);
                a.images.depth[i] = 2.0;
                let u = (x - x0) as f32 / (x1 - x0) as f32;
                let v = (y - y0) as f32 / (y1 - y0) as f32;
                a.images.nocs[3 * i] = (u * 65535.0) as u16;
                a.images.nocs[3 * i + 1] = (v * 65535.0) as u16;
                a.images.nocs[3 * i + 2] = 32768;
            }
        }
        let mut g = VoxelGrid::default();
        for i in 0..32 {
            for j in 0..16 {
                for k in 0..32 {
                    g.data[VoxelGrid::index(i, j, k)] = 1;
                }
            }
        }
        a.objects.push(GtObject {
            instance_id: u32::from(id),
            class,
            voxels: Arc::new(g),
        });
    }
    a
}
