//! Training and validation data: annotated frames from generated scenes,
//! augmentation, input tensors and per-image targets.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{Device, Tensor};
use motfront::io::{FrameImages, SceneDir};
use motfront::{Class, Sequence, VoxelGrid};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::InputKind;
use crate::rpn::Box4;
use crate::{Error, Result};

/// One ground-truth object of a frame.
#[derive(Clone, Debug)]
pub struct GtObject {
    /// Instance id (the value in the instance image).
    pub instance_id: u32,
    /// Class.
    pub class: Class,
    /// Its 32³ NOCS occupancy grid.
    pub voxels: Arc<VoxelGrid>,
}

/// A frame with everything the losses need.
#[derive(Clone, Debug)]
pub struct Annotated {
    /// The frame's images (RGB, depth, instance ids, NOCS).
    pub images: FrameImages,
    /// The scene's objects.
    pub objects: Vec<GtObject>,
}

/// Augmentation ranges.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AugmentConfig {
    /// Brightness, contrast and saturation factors are drawn from
    /// `[1 − j, 1 + j]`. Default 0.2.
    pub color_jitter: f32,
    /// Scale factor drawn from `[1 − s, 1 + s]` about the image centre
    /// (nearest neighbour, same output size). Default 0.1.
    pub scale_jitter: f32,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            color_jitter: 0.2,
            scale_jitter: 0.1,
        }
    }
}

impl Annotated {
    /// The frame's network input `(C, H, W)` ([`input_tensor`] of its RGB
    /// and depth).
    pub fn input(&self, kind: InputKind, dev: &Device) -> Result<Tensor> {
        let im = &self.images;
        input_tensor(im.width, im.height, &im.rgb, Some(&im.depth), kind, dev)
    }
}

/// Scales and colour-jitters a frame (labels move with the pixels).
pub fn augment<R: Rng>(a: &Annotated, cfg: &AugmentConfig, rng: &mut R) -> Annotated {
    let src = &a.images;
    let (w, h) = (src.width as usize, src.height as usize);
    let mut out = a.clone();
    let dst = &mut out.images;
    if cfg.scale_jitter > 0.0 {
        let s = 1.0 + rng.random_range(-cfg.scale_jitter..=cfg.scale_jitter);
        let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
        for y in 0..h {
            let sy = (cy + (y as f32 + 0.5 - cy) / s).floor();
            for x in 0..w {
                let sx = (cx + (x as f32 + 0.5 - cx) / s).floor();
                let o = y * w + x;
                if sx >= 0.0 && sy >= 0.0 && (sx as usize) < w && (sy as usize) < h {
                    let i = sy as usize * w + sx as usize;
                    dst.rgb[3 * o..3 * o + 3].copy_from_slice(&src.rgb[3 * i..3 * i + 3]);
                    dst.nocs[3 * o..3 * o + 3].copy_from_slice(&src.nocs[3 * i..3 * i + 3]);
                    dst.depth[o] = src.depth[i];
                    dst.instance[o] = src.instance[i];
                } else {
                    dst.rgb[3 * o..3 * o + 3].fill(0);
                    dst.nocs[3 * o..3 * o + 3].fill(0);
                    dst.depth[o] = 0.0;
                    dst.instance[o] = 0;
                }
            }
        }
    }
    if cfg.color_jitter > 0.0 {
        let j = cfg.color_jitter;
        let b = 1.0 + rng.random_range(-j..=j);
        let c = 1.0 + rng.random_range(-j..=j);
        let s = 1.0 + rng.random_range(-j..=j);
        let mean = dst.rgb.iter().map(|&v| f32::from(v)).sum::<f32>() / dst.rgb.len().max(1) as f32;
        for px in dst.rgb.chunks_exact_mut(3) {
            let g = (f32::from(px[0]) + f32::from(px[1]) + f32::from(px[2])) / 3.0;
            for v in px.iter_mut() {
                let sat = g + s * (f32::from(*v) - g);
                let con = mean + c * (sat - mean);
                *v = (con * b).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Network input `(C, H, W)`: RGB as `(v/255 − 0.5)/0.25`, depth (RGB-D) as
/// `(d − 2.5)/1.5` metres.
pub fn input_tensor(
    w: u32,
    h: u32,
    rgb: &[u8],
    depth: Option<&[f32]>,
    kind: InputKind,
    dev: &Device,
) -> Result<Tensor> {
    let n = w as usize * h as usize;
    if rgb.len() != 3 * n {
        return Err(Error::input(
            "rgb",
            format!("{} bytes for a {w}×{h} image (want {})", rgb.len(), 3 * n),
        ));
    }
    let c = kind.channels();
    let mut v = vec![0f32; c * n];
    for i in 0..n {
        for k in 0..3 {
            v[k * n + i] = (f32::from(rgb[3 * i + k]) / 255.0 - 0.5) / 0.25;
        }
    }
    if kind == InputKind::Rgbd {
        let d = depth.ok_or_else(|| {
            Error::input(
                "depth",
                "the model takes RGB-D input, but no depth was given",
            )
        })?;
        if d.len() != n {
            return Err(Error::input(
                "depth",
                format!("{} values for a {w}×{h} image", d.len()),
            ));
        }
        for i in 0..n {
            v[3 * n + i] = (if d[i].is_finite() { d[i] } else { 0.0 } - 2.5) / 1.5;
        }
    }
    Ok(Tensor::from_vec(v, (c, h as usize, w as usize), dev)?)
}

/// Per-image targets.
#[derive(Clone, Debug)]
pub struct Targets {
    /// Boxes of the kept objects (tight around their visible pixels).
    pub boxes: Vec<Box4>,
    /// Their class indices 0..7.
    pub classes: Vec<usize>,
    /// Whether each is symmetric about NOCS Y (tables).
    pub symmetric: Vec<bool>,
    /// `(G, 4, H, W)`: channel 0 the instance mask, 1..4 its NOCS in [0, 1]
    /// times the mask (RoIAligned into mask and NOCS targets).
    pub stack: Tensor,
    /// `(G, 32768)` voxel occupancy.
    pub voxels: Tensor,
}

/// The objects of a frame with at least `min_pixels` visible pixels, as
/// (index into `a.objects`, box tight around the visible pixels), in
/// `a.objects` order.
pub fn visible_objects(a: &Annotated, min_pixels: usize) -> Vec<(usize, Box4)> {
    let (w, h) = (a.images.width as usize, a.images.height as usize);
    let mut stats: HashMap<u16, (usize, usize, usize, usize, usize)> = HashMap::new();
    for y in 0..h {
        for x in 0..w {
            let id = a.images.instance[y * w + x];
            if id == 0 {
                continue;
            }
            let e = stats.entry(id).or_insert((0, x, y, x, y));
            e.0 += 1;
            e.1 = e.1.min(x);
            e.2 = e.2.min(y);
            e.3 = e.3.max(x);
            e.4 = e.4.max(y);
        }
    }
    a.objects
        .iter()
        .enumerate()
        .filter_map(|(j, o)| {
            let id = u16::try_from(o.instance_id).ok()?;
            let &(count, x0, y0, x1, y1) = stats.get(&id)?;
            (count >= min_pixels.max(1))
                .then(|| (j, [x0 as f32, y0 as f32, (x1 + 1) as f32, (y1 + 1) as f32]))
        })
        .collect()
}

/// The targets of a frame: objects with at least `min_pixels` visible pixels.
pub fn targets(a: &Annotated, min_pixels: usize, dev: &Device) -> Result<Targets> {
    let (w, h) = (a.images.width as usize, a.images.height as usize);
    let n = w * h;
    let mut boxes = Vec::new();
    let mut classes = Vec::new();
    let mut symmetric = Vec::new();
    let mut stack = Vec::new();
    let mut vox = Vec::new();
    for (j, b) in visible_objects(a, min_pixels) {
        let o = &a.objects[j];
        // visible_objects only returns ids that fit in u16.
        let id = o.instance_id as u16;
        boxes.push(b);
        classes.push(o.class.index());
        symmetric.push(o.class.default_symmetric());
        let base = stack.len();
        stack.resize(base + 4 * n, 0f32);
        for i in 0..n {
            if a.images.instance[i] == id {
                stack[base + i] = 1.0;
                for k in 0..3 {
                    stack[base + (k + 1) * n + i] = f32::from(a.images.nocs[3 * i + k]) / 65535.0;
                }
            }
        }
        vox.extend(o.voxels.data.iter().map(|&v| f32::from(v.min(1))));
    }
    let g = boxes.len();
    Ok(Targets {
        boxes,
        classes,
        symmetric,
        stack: Tensor::from_vec(stack, (g, 4, h, w), dev)?,
        voxels: Tensor::from_vec(vox, (g, 32 * 32 * 32), dev)?,
    })
}

/// A scene folder opened for reading, with its voxel grids.
pub struct OpenScene {
    /// Folder.
    pub dir: SceneDir,
    /// `scene.json`.
    pub seq: Sequence,
    voxels: HashMap<u32, Arc<VoxelGrid>>,
}

impl OpenScene {
    /// Reads `scene.json` and every object's voxel grid. A scene that
    /// annotates no object (an imported capture) is an error: there is
    /// nothing to train on or to score.
    pub fn open(path: &Path) -> Result<Self> {
        let dir = SceneDir::new(path);
        let seq = dir.read_sequence()?;
        if seq.objects.is_empty() {
            return Err(Error::Input {
                field: dir.scene_json().display().to_string(),
                message: "annotates no object (an imported capture?): there is no ground truth \
                          to train on or to score against"
                    .into(),
            });
        }
        let mut voxels = HashMap::new();
        for o in &seq.objects {
            voxels.insert(o.instance_id, Arc::new(dir.read_voxels(o.instance_id)?));
        }
        Ok(Self { dir, seq, voxels })
    }

    /// The voxel grid of object `instance_id`, if it has one.
    pub fn voxels(&self, instance_id: u32) -> Option<&Arc<VoxelGrid>> {
        self.voxels.get(&instance_id)
    }

    /// Frame `index` with its annotations.
    pub fn frame(&self, index: usize) -> Result<Annotated> {
        let objects = self
            .seq
            .objects
            .iter()
            .filter_map(|o| {
                self.voxels.get(&o.instance_id).map(|v| GtObject {
                    instance_id: o.instance_id,
                    class: o.class,
                    voxels: v.clone(),
                })
            })
            .collect();
        let images = self.dir.read_frame(&self.seq, index)?;
        // The masks are the ground truth of the mask AP and of training:
        // one that contradicts the annotations is an error, as in `mot
        // inspect`, not a silently lower score.
        motfront::validate::check_instance_mask(&self.dir, &self.seq, index, &images.instance)?;
        Ok(Annotated { images, objects })
    }
}

/// What [`check_frames`] reads of each frame: what the pass after it
/// reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameReads {
    /// [`OpenScene::open`] and [`OpenScene::frame`]: the annotations,
    /// every object's voxel grid, and all four images, the instance mask
    /// checked against the annotations.
    Annotated,
    /// `scene.json`, RGB and depth (what the class rescorer's fit reads).
    Rgbd,
}

/// Reads every frame a long pass over `dirs` will read before it starts,
/// so that a missing or corrupt file, or a mask that contradicts its
/// annotations, stops the pass at its start, with the error naming the
/// file, rather than minutes or hours into it: every `stride`-th frame of
/// each scene, in `dirs` order, at most `max_frames` in all (the frames a
/// pass with the same stride and budget reads). One scene at a time, its
/// frames in parallel; the error is the first in that order, whatever the
/// thread count. Returns the frames read.
pub fn check_frames(
    dirs: &[PathBuf],
    stride: usize,
    max_frames: Option<usize>,
    reads: FrameReads,
) -> Result<usize> {
    let mut n = 0usize;
    for dir in dirs {
        if max_frames.is_some_and(|m| n >= m) {
            break;
        }
        // Every `stride`-th of a scene's frames, within the budget left.
        let mut pick = |num_frames: usize| {
            let mut frames: Vec<usize> = (0..num_frames).step_by(stride.max(1)).collect();
            if let Some(m) = max_frames {
                frames.truncate(m - n);
            }
            n += frames.len();
            frames
        };
        match reads {
            FrameReads::Annotated => {
                let scene = OpenScene::open(dir)?;
                let frames = pick(scene.seq.num_frames);
                first_error(&frames, |f| scene.frame(f).map(drop))?;
            }
            FrameReads::Rgbd => {
                let sd = SceneDir::new(dir);
                let seq = sd.read_sequence()?;
                let frames = pick(seq.num_frames);
                first_error(&frames, |f| {
                    sd.read_rgbd(&seq, f).map(drop).map_err(Error::from)
                })?;
            }
        }
    }
    Ok(n)
}

/// [`check_frames`] with [`FrameReads::Annotated`] on scenes already open
/// (a trainer's), every `stride`-th frame of each.
pub fn check_open_frames(scenes: &[OpenScene], stride: usize) -> Result<usize> {
    let mut n = 0;
    for scene in scenes {
        let frames: Vec<usize> = (0..scene.seq.num_frames).step_by(stride.max(1)).collect();
        first_error(&frames, |f| scene.frame(f).map(drop))?;
        n += frames.len();
    }
    Ok(n)
}

/// Runs `read` on `frames` in parallel: the first error in `frames`'
/// order, whatever the thread count.
fn first_error(frames: &[usize], read: impl Fn(usize) -> Result<()> + Sync) -> Result<()> {
    use rayon::prelude::*;
    match frames.par_iter().find_map_first(|&f| read(f).err()) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// The scene folders of a dataset split (`train`, `val`, `test`), in
/// `dataset.json` order.
pub fn split_dirs(root: &Path, split: &str) -> Result<Vec<PathBuf>> {
    let idx = motfront::io::read_dataset_index(root)?;
    let names = match split {
        "train" => idx.splits.train,
        "val" => idx.splits.val,
        "test" => idx.splits.test,
        _ => return Err(Error::input("split", format!("unknown split {split:?}"))),
    };
    Ok(names.into_iter().map(|n| root.join(n)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn frame() -> Annotated {
        let (w, h) = (8u32, 6u32);
        let n = 48;
        let mut a = Annotated {
            images: FrameImages {
                width: w,
                height: h,
                rgb: (0..3 * n).map(|i| (i * 5 % 256) as u8).collect(),
                depth: vec![2.0; n],
                instance: vec![0; n],
                nocs: vec![0; 3 * n],
            },
            objects: vec![GtObject {
                instance_id: 3,
                class: Class::Table,
                voxels: Arc::new(VoxelGrid::default()),
            }],
        };
        for y in 1..4 {
            for x in 2..6 {
                a.images.instance[y * 8 + x] = 3;
                a.images.nocs[3 * (y * 8 + x)] = 65535;
            }
        }
        a
    }

    #[test]
    fn targets_have_tight_boxes_and_masked_nocs() -> anyhow::Result<()> {
        let t = targets(&frame(), 5, &Device::Cpu)?;
        assert_eq!(t.boxes, vec![[2.0, 1.0, 6.0, 4.0]]);
        assert_eq!(t.classes, vec![Class::Table.index()]);
        assert_eq!(t.symmetric, vec![true]);
        assert_eq!(t.stack.dims(), &[1, 4, 6, 8]);
        let s = t.stack.sum_all()?.to_scalar::<f32>()?;
        assert_eq!(s, 24.0); // 12 mask pixels + 12 NOCS x = 1
        assert!(targets(&frame(), 13, &Device::Cpu)?.boxes.is_empty());
        Ok(())
    }

    #[test]
    fn augmentation_is_seeded_and_moves_labels_with_pixels() {
        let a = frame();
        let cfg = AugmentConfig {
            color_jitter: 0.2,
            scale_jitter: 0.3,
        };
        let x = augment(&a, &cfg, &mut rand_chacha::ChaCha8Rng::seed_from_u64(4));
        let y = augment(&a, &cfg, &mut rand_chacha::ChaCha8Rng::seed_from_u64(4));
        assert_eq!(x.images.rgb, y.images.rgb);
        assert_eq!(x.images.instance, y.images.instance);
        // Wherever the instance is, the NOCS moved with it.
        for i in 0..48 {
            assert_eq!(x.images.instance[i] == 3, x.images.nocs[3 * i] == 65535);
        }
        let none = augment(
            &a,
            &AugmentConfig {
                color_jitter: 0.0,
                scale_jitter: 0.0,
            },
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(4),
        );
        assert_eq!(none.images.rgb, a.images.rgb);
    }

    #[test]
    fn input_tensor_checks_sizes() -> anyhow::Result<()> {
        let a = frame();
        let t = input_tensor(
            8,
            6,
            &a.images.rgb,
            Some(&a.images.depth),
            InputKind::Rgbd,
            &Device::Cpu,
        )?;
        assert_eq!(t.dims(), &[4, 6, 8]);
        assert!(input_tensor(8, 5, &a.images.rgb, None, InputKind::Rgb, &Device::Cpu).is_err());
        assert!(input_tensor(8, 6, &a.images.rgb, None, InputKind::Rgbd, &Device::Cpu).is_err());
        Ok(())
    }

    #[test]
    fn check_frames_reads_what_the_pass_reads_and_names_the_first_bad_file() -> anyhow::Result<()> {
        let root = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(root.path(), 3, 5)?;
        let dirs: Vec<PathBuf> = (0..3)
            .map(|i| root.path().join(format!("scene_{i:05}")))
            .collect();
        let all = FrameReads::Annotated;
        // Frames 0, 2, 4 of each scene; the budget cuts within a scene.
        assert_eq!(check_frames(&dirs, 2, None, all)?, 9);
        assert_eq!(check_frames(&dirs, 2, Some(4), all)?, 4);
        assert_eq!(check_frames(&dirs, 1, Some(0), all)?, 0);

        // Scene 1: frame 3's RGB is cut short, frame 4's mask is erased.
        let sd = SceneDir::new(&dirs[1]);
        let rgb3 = sd.rgb(3);
        let bytes = std::fs::read(&rgb3)?;
        std::fs::write(&rgb3, &bytes[..bytes.len() / 2])?;
        let (w, h, _) = motfront::io::read_gray16(&sd.instance(4))?;
        let zeros = vec![0u16; (w * h) as usize];
        let png = motfront::io::encode_gray16(&sd.instance(4), w, h, &zeros)?;
        std::fs::write(sd.instance(4), png)?;

        // The first bad frame in pass order is named, on any thread count.
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            let e = pool
                .install(|| check_frames(&dirs, 1, None, all))
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(e.contains("0003.png"), "{threads} threads: {e}");
        }
        // Frames the pass does not read are not checked: stride 2 skips
        // frame 3 and finds the mask of frame 4; a budget that ends in
        // scene 0 finds nothing.
        let e = check_frames(&dirs, 2, None, all)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("instance") && e.contains("0004.png"), "{e}");
        assert_eq!(check_frames(&dirs, 1, Some(5), all)?, 5);
        // On scenes already open: the same frames, the same first error.
        let open = dirs
            .iter()
            .map(|d| OpenScene::open(d))
            .collect::<Result<Vec<_>>>()?;
        let e = check_open_frames(&open, 2)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("instance") && e.contains("0004.png"), "{e}");
        assert_eq!(check_open_frames(&open[..1], 1)?, 5);
        // The rescorer's reads (RGB and depth) do not include the mask.
        assert_eq!(check_frames(&dirs, 2, None, FrameReads::Rgbd)?, 9);
        assert!(check_frames(&dirs, 1, None, FrameReads::Rgbd).is_err());
        Ok(())
    }
}
