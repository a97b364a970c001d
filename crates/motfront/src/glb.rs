//! A binary glTF 2.0 (`.glb`) of a tracked scene: one node per track,
//! its mesh moved frame by frame, and the camera along its path
//! (`mot export-glb`).
//!
//! Every animated node has a key at every frame, with step interpolation,
//! so that a viewer shows frame `f` at time `f / fps`, and its first
//! frame's transform as its rest pose. A track absent from a frame keeps
//! its nearest pose there with scale 0 (hidden). The nodes
//! hang under one root node that turns the dataset's Z-up world into
//! glTF's Y-up (a −90° rotation about x). Cameras in this dataset look
//! along −Z with +Y up, as glTF's do, so the camera node's transform is
//! the camera-to-world pose itself.

use serde_json::{json, Value};

use crate::{Error, Result};

/// A translation, rotation and scale, glTF's node transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trs {
    /// Translation.
    pub translation: [f64; 3],
    /// Rotation as a unit quaternion `[x, y, z, w]` (glTF's order).
    pub rotation: [f64; 4],
    /// Scale per axis.
    pub scale: [f64; 3],
}

/// A triangle mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Triangles, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// A mesh of quads, each split into two triangles along its first
    /// diagonal.
    pub fn from_quads(positions: Vec<[f32; 3]>, quads: &[[u32; 4]]) -> Self {
        let triangles = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        Self {
            positions,
            triangles,
        }
    }

    /// The 12 triangles of the cube `[−0.5, 0.5]³`.
    pub fn unit_cube() -> Self {
        let positions = (0..8)
            .map(|k| [0, 1, 2].map(|a| if k >> a & 1 == 1 { 0.5 } else { -0.5 }))
            .collect();
        // Faces by axis and side, counter-clockwise seen from outside.
        let quads = [
            [0, 4, 6, 2], // −x
            [1, 3, 7, 5], // +x
            [0, 1, 5, 4], // −y
            [2, 6, 7, 3], // +y
            [0, 2, 3, 1], // −z
            [4, 5, 7, 6], // +z
        ];
        Self::from_quads(positions, &quads)
    }
}

/// One animated object: a mesh in its own frame and its transform at
/// every frame (`None`: not in that frame).
#[derive(Clone, Debug, PartialEq)]
pub struct AnimatedMesh {
    /// The node's name.
    pub name: String,
    /// The mesh (none drawn when it has no triangle).
    pub mesh: Mesh,
    /// Its colour, linear RGBA.
    pub colour: [f32; 4],
    /// Its transform per frame.
    pub frames: Vec<Option<Trs>>,
}

/// A perspective camera and its transform per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct AnimatedCamera {
    /// Vertical field of view, radians.
    pub yfov: f64,
    /// Width over height.
    pub aspect_ratio: f64,
    /// Camera-to-world transform per frame.
    pub frames: Vec<Trs>,
}

/// What [`encode_glb`] writes.
#[derive(Clone, Debug, PartialEq)]
pub struct GlbScene {
    /// The scene's name.
    pub name: String,
    /// Frames per second of the animation.
    pub fps: f64,
    /// Number of frames.
    pub num_frames: usize,
    /// The objects.
    pub objects: Vec<AnimatedMesh>,
    /// The camera, if known.
    pub camera: Option<AnimatedCamera>,
}

/// Builds the binary buffer and the JSON that points into it.
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let mut v = json!({
            "buffer": 0,
            "byteOffset": self.bin.len(),
            "byteLength": bytes.len(),
        });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// A float accessor of `n`-vectors (`kind` VEC3, VEC4 or SCALAR), with
    /// the min and max glTF requires of positions and animation inputs.
    fn floats(&mut self, values: &[f32], n: usize, kind: &str, target: Option<u32>) -> usize {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let (mut lo, mut hi) = (vec![f32::INFINITY; n], vec![f32::NEG_INFINITY; n]);
        for c in values.chunks(n) {
            for a in 0..n {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        self.accessors.push(json!({
            "bufferView": view,
            "componentType": 5126,
            "count": values.len() / n,
            "type": kind,
            "min": lo,
            "max": hi,
        }));
        self.accessors.len() - 1
    }

    fn indices(&mut self, values: &[u32]) -> usize {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(34963));
        self.accessors.push(json!({
            "bufferView": view,
            "componentType": 5125,
            "count": values.len(),
            "type": "SCALAR",
        }));
        self.accessors.len() - 1
    }
}

/// Every frame's transform of a node that is absent from some: the
/// nearest present frame's translation and rotation, with scale 0 (the
/// earlier one on a tie). `None` when it is in no frame.
fn fill_hidden(frames: &[Option<Trs>]) -> Option<Vec<Trs>> {
    let present: Vec<usize> = (0..frames.len()).filter(|&f| frames[f].is_some()).collect();
    if present.is_empty() {
        return None;
    }
    Some(
        (0..frames.len())
            .map(|f| match frames[f] {
                Some(t) => t,
                None => {
                    let nearest = present
                        .iter()
                        .copied()
                        .min_by_key(|&p| (p.abs_diff(f), p))
                        .unwrap_or(present[0]);
                    let t = frames[nearest].unwrap_or(Trs {
                        translation: [0.0; 3],
                        rotation: [0.0, 0.0, 0.0, 1.0],
                        scale: [0.0; 3],
                    });
                    Trs {
                        scale: [0.0; 3],
                        ..t
                    }
                }
            })
            .collect(),
    )
}

/// The scene as a `.glb` file's bytes. An error when a frame list's
/// length is not `num_frames`, or a value is not finite.
pub fn encode_glb(scene: &GlbScene) -> Result<Vec<u8>> {
    let bad = |field: &str, message: String| {
        Err(Error::Invalid {
            path: "<glb>".into(),
            field: field.into(),
            message,
        })
    };
    if scene.num_frames == 0 || !(scene.fps.is_finite() && scene.fps > 0.0) {
        return bad(
            "fps",
            format!(
                "{} frames at {} frames/s: need at least one frame and a positive rate",
                scene.num_frames, scene.fps
            ),
        );
    }
    // Finite as the f32 the file stores.
    let finite = |t: &Trs| {
        t.translation
            .iter()
            .chain(&t.rotation)
            .chain(&t.scale)
            .all(|&v| (v as f32).is_finite())
    };
    let times: Vec<f32> = (0..scene.num_frames)
        .map(|f| (f as f64 / scene.fps) as f32)
        .collect();
    if !times.iter().all(|t| t.is_finite()) || times.windows(2).any(|w| w[1] <= w[0]) {
        return bad(
            "fps",
            format!(
                "{} frames/s: the frame times do not stay finite and increasing as 32-bit floats",
                scene.fps
            ),
        );
    }
    for o in &scene.objects {
        if o.frames.len() != scene.num_frames {
            return bad(
                &o.name,
                format!("{} frames, expected {}", o.frames.len(), scene.num_frames),
            );
        }
        if !o.frames.iter().flatten().all(finite) {
            return bad(&o.name, "a transform that is not finite".into());
        }
    }
    for o in &scene.objects {
        let n = o.mesh.positions.len();
        if !o.mesh.positions.iter().flatten().all(|v| v.is_finite())
            || o.mesh.triangles.iter().flatten().any(|&i| i as usize >= n)
        {
            return bad(
                &o.name,
                format!("a mesh vertex that is not finite, or an index not below {n}"),
            );
        }
    }
    if let Some(c) = &scene.camera {
        let lens = |v: f64| v.is_finite() && v > 0.0;
        if !(lens(c.yfov) && c.yfov < std::f64::consts::PI && lens(c.aspect_ratio)) {
            return bad(
                "camera",
                format!(
                    "field of view {} rad and aspect ratio {}: need 0 < fov < π and a positive ratio",
                    c.yfov, c.aspect_ratio
                ),
            );
        }
        if c.frames.len() != scene.num_frames || !c.frames.iter().all(finite) {
            return bad(
                "camera",
                format!(
                    "{} frames (expected {}), all finite",
                    c.frames.len(),
                    scene.num_frames
                ),
            );
        }
    }
    let mut b = Builder {
        bin: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };
    let time = b.floats(&times, 1, "SCALAR", None);
    let mut nodes = vec![json!({
        "name": format!("{} (Z-up world)", scene.name),
        "rotation": [-std::f64::consts::FRAC_1_SQRT_2, 0.0, 0.0, std::f64::consts::FRAC_1_SQRT_2],
        "children": [],
    })];
    let (mut meshes, mut materials) = (Vec::new(), Vec::new());
    let (mut samplers, mut channels) = (Vec::new(), Vec::new());
    let mut animate = |b: &mut Builder, node: usize, frames: &[Trs]| {
        let f32s = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x as f32).collect::<Vec<f32>>();
        let t = f32s(&mut frames.iter().flat_map(|t| t.translation));
        let r = f32s(&mut frames.iter().flat_map(|t| t.rotation));
        let s = f32s(&mut frames.iter().flat_map(|t| t.scale));
        for (path, values, n, kind) in [
            ("translation", t, 3, "VEC3"),
            ("rotation", r, 4, "VEC4"),
            ("scale", s, 3, "VEC3"),
        ] {
            let output = b.floats(&values, n, kind, None);
            samplers.push(json!({"input": time, "output": output, "interpolation": "STEP"}));
            channels.push(json!({
                "sampler": samplers.len() - 1,
                "target": {"node": node, "path": path},
            }));
        }
    };
    for o in &scene.objects {
        let Some(frames) = fill_hidden(&o.frames) else {
            continue;
        };
        let node = nodes.len();
        // The rest pose, for a viewer that does not play the animation:
        // the first frame the object is in.
        let rest = o
            .frames
            .iter()
            .flatten()
            .next()
            .copied()
            .unwrap_or(frames[0]);
        let mut n = json!({
            "name": o.name,
            "translation": rest.translation,
            "rotation": rest.rotation,
            "scale": rest.scale,
        });
        if !o.mesh.triangles.is_empty() {
            let pos: Vec<f32> = o.mesh.positions.iter().flatten().copied().collect();
            let position = b.floats(&pos, 3, "VEC3", Some(34962));
            let idx: Vec<u32> = o.mesh.triangles.iter().flatten().copied().collect();
            let indices = b.indices(&idx);
            materials.push(json!({
                "name": o.name,
                "pbrMetallicRoughness": {
                    "baseColorFactor": o.colour,
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                },
            }));
            meshes.push(json!({
                "name": o.name,
                "primitives": [{
                    "attributes": {"POSITION": position},
                    "indices": indices,
                    "material": materials.len() - 1,
                }],
            }));
            n["mesh"] = json!(meshes.len() - 1);
        }
        nodes.push(n);
        animate(&mut b, node, &frames);
    }
    let mut cameras = Vec::new();
    if let Some(c) = &scene.camera {
        cameras.push(json!({
            "type": "perspective",
            "perspective": {"yfov": c.yfov, "aspectRatio": c.aspect_ratio, "znear": 0.05, "zfar": 100.0},
        }));
        let node = nodes.len();
        let rest = c.frames[0];
        nodes.push(json!({
            "name": "camera",
            "camera": 0,
            "translation": rest.translation,
            "rotation": rest.rotation,
        }));
        animate(&mut b, node, &c.frames);
    }
    if nodes.len() > 1 {
        nodes[0]["children"] = json!((1..nodes.len()).collect::<Vec<_>>());
    } else if let Some(root) = nodes[0].as_object_mut() {
        // glTF wants no empty list.
        root.remove("children");
    }
    while b.bin.len() % 4 != 0 {
        b.bin.push(0);
    }
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": "mot export-glb"},
        "scene": 0,
        "scenes": [{"name": scene.name, "nodes": [0]}],
        "nodes": nodes,
        "buffers": [{"byteLength": b.bin.len()}],
        "bufferViews": b.views,
        "accessors": b.accessors,
    });
    if !meshes.is_empty() {
        doc["meshes"] = json!(meshes);
        doc["materials"] = json!(materials);
    }
    if !cameras.is_empty() {
        doc["cameras"] = json!(cameras);
    }
    if !channels.is_empty() {
        doc["animations"] = json!([{"name": "tracks", "samplers": samplers, "channels": channels}]);
    }
    let mut text = serde_json::to_vec(&doc).map_err(|e| Error::Json {
        path: "<glb>".into(),
        field: String::new(),
        message: e.to_string(),
    })?;
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + 8 + b.bin.len();
    let len32 = |n: usize| {
        u32::try_from(n).map_err(|_| Error::Invalid {
            path: "<glb>".into(),
            field: "size".into(),
            message: format!("{total} bytes: a .glb holds at most 4 GiB"),
        })
    };
    let (total32, text32, bin32) = (len32(total)?, len32(text.len())?, len32(b.bin.len())?);
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&text32.to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&bin32.to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b.bin);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trs(x: f64, s: f64) -> Trs {
        Trs {
            translation: [x, 1.0, 2.0],
            rotation: [
                0.0,
                0.0,
                std::f64::consts::FRAC_1_SQRT_2,
                std::f64::consts::FRAC_1_SQRT_2,
            ],
            scale: [s; 3],
        }
    }

    #[test]
    fn a_scene_reads_back_as_valid_gltf_with_its_animation() -> anyhow::Result<()> {
        let scene = GlbScene {
            name: "s".into(),
            fps: 10.0,
            num_frames: 3,
            objects: vec![
                AnimatedMesh {
                    name: "track_1".into(),
                    mesh: Mesh::unit_cube(),
                    colour: [1.0, 0.0, 0.0, 1.0],
                    frames: vec![Some(trs(0.0, 1.0)), None, Some(trs(2.0, 0.5))],
                },
                // Never present: left out.
                AnimatedMesh {
                    name: "track_2".into(),
                    mesh: Mesh::unit_cube(),
                    colour: [0.0, 1.0, 0.0, 1.0],
                    frames: vec![None; 3],
                },
            ],
            camera: Some(AnimatedCamera {
                yfov: 0.8,
                aspect_ratio: 4.0 / 3.0,
                frames: vec![trs(5.0, 1.0); 3],
            }),
        };
        let bytes = encode_glb(&scene)?;
        assert_eq!(&bytes[..4], b"glTF");
        assert_eq!(
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            bytes.len()
        );
        // The gltf crate validates the document on import.
        let (doc, buffers, _) = gltf::import_slice(&bytes)?;
        let names: Vec<_> = doc
            .nodes()
            .map(|n| n.name().unwrap_or("").to_string())
            .collect();
        assert_eq!(names, ["s (Z-up world)", "track_1", "camera"]);
        // The rest pose is the first frame's.
        let (t, _, s) = doc.nodes().nth(1).expect("track").transform().decomposed();
        assert_eq!((t, s), ([0.0, 1.0, 2.0], [1.0; 3]));
        // No objects and no camera: no empty list of children.
        let bare = GlbScene {
            objects: Vec::new(),
            camera: None,
            ..scene.clone()
        };
        gltf::import_slice(&encode_glb(&bare)?)?;
        let mesh = doc.meshes().next().expect("a mesh");
        let prim = mesh.primitives().next().expect("a primitive");
        let reader = prim.reader(|b| Some(&buffers[b.index()]));
        assert_eq!(reader.read_positions().expect("positions").count(), 8);
        let tris = reader.read_indices().expect("indices").into_u32().count() / 3;
        assert_eq!(tris, 12);
        let anim = doc.animations().next().expect("an animation");
        let mut scales = Vec::new();
        let mut xs = Vec::new();
        for ch in anim.channels() {
            let r = ch.reader(|b| Some(&buffers[b.index()]));
            let times: Vec<f32> = r.read_inputs().expect("inputs").collect();
            assert_eq!(times, [0.0, 0.1, 0.2]);
            if ch.target().node().name() == Some("track_1") {
                match r.read_outputs().expect("outputs") {
                    gltf::animation::util::ReadOutputs::Scales(s) => {
                        scales = s.map(|v| v[0]).collect()
                    }
                    gltf::animation::util::ReadOutputs::Translations(t) => {
                        xs = t.map(|v| v[0]).collect()
                    }
                    _ => {}
                }
            }
        }
        // Frame 1 is hidden at the nearest frame's (the earlier, on a tie)
        // place.
        assert_eq!(scales, [1.0, 0.0, 0.5]);
        assert_eq!(xs, [0.0, 0.0, 2.0]);
        // Frame lists of the wrong length are refused, and values that are
        // not finite as 32-bit floats, and frame times that are not.
        let mut bad = scene.clone();
        bad.objects[0].frames.pop();
        assert!(encode_glb(&bad).is_err());
        let mut bad = scene.clone();
        bad.objects[0].frames[0] = Some(trs(1e39, 1.0));
        assert!(encode_glb(&bad).is_err());
        for fps in [1e-40, 1e50] {
            let bad = GlbScene {
                fps,
                ..scene.clone()
            };
            assert!(encode_glb(&bad).is_err(), "{fps}");
        }
        Ok(())
    }

    #[test]
    fn the_unit_cube_faces_outward() {
        let m = Mesh::unit_cube();
        for t in &m.triangles {
            let p = t.map(|i| m.positions[i as usize]);
            let d = |a: [f32; 3], b: [f32; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
            let (u, v) = (d(p[1], p[0]), d(p[2], p[1]));
            let n = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            let c: [f32; 3] = std::array::from_fn(|a| (p[0][a] + p[1][a] + p[2][a]) / 3.0);
            assert!(n[0] * c[0] + n[1] * c[1] + n[2] * c[2] > 0.0, "{t:?}");
        }
    }
}
