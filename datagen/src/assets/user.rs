//! User assets: OBJ (tobj) and glTF 2.0 (gltf) meshes mapped to classes.
//!
//! `DIR/assets.toml` lists the files:
//!
//! ```toml
//! [[asset]]
//! file = "chairs/wood_chair.obj"   # relative to DIR; .obj, .gltf or .glb
//! class = "chair"                   # one of the seven class names
//! size = 0.85                       # optional: metres, longest side
//! up = "y"                          # optional: "y" (default) or "z"
//! ```
//!
//! Textures: OBJ `map_Kd` (through the MTL file) and glTF base-colour
//! textures are loaded (PNG or JPEG) with the mesh's texture coordinates;
//! a texture that cannot be read is a warning, and the material keeps its
//! base colour.
//!
//! Meshes are welded by position, must be closed 2-manifolds (each edge in
//! exactly two triangles), are re-oriented outward if needed, and are fitted
//! into the NOCS frame. Their convex decomposition is the convex hull of
//! each connected component (conservative for collision checks).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use motfront::Class;
use nalgebra::Point3;
use serde::Deserialize;

use super::builder::{bounds, is_watertight, signed_volume, Part};
use super::{default_size, LibAsset};
use crate::spec::{Asset, Material, Mesh, Texture, TextureImage};
use crate::{Error, Result};

/// Name of the mapping file inside an assets directory.
pub const MAPPING_FILE: &str = "assets.toml";

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Mapping {
    #[serde(default)]
    asset: Vec<Entry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    file: PathBuf,
    class: String,
    size: Option<f64>,
    up: Option<String>,
}

pub(super) fn load_dir(dir: &Path) -> Result<(Vec<LibAsset>, Vec<String>)> {
    let map_path = dir.join(MAPPING_FILE);
    let text = std::fs::read_to_string(&map_path).map_err(|source| Error::Io {
        path: map_path.clone(),
        source,
    })?;
    let mapping: Mapping = toml::from_str(&text).map_err(|e| Error::Asset {
        path: map_path.clone(),
        message: e.to_string(),
    })?;
    let mut out = Vec::new();
    let mut warnings = Vec::new();
    for (i, e) in mapping.asset.iter().enumerate() {
        let path = dir.join(&e.file);
        match load_entry(&path, e, &mut warnings) {
            Ok(a) => out.push(a),
            Err(err) => warnings.push(format!("{}: asset[{i}] skipped: {err}", map_path.display())),
        }
    }
    Ok((out, warnings))
}

fn asset_err(path: &Path, message: impl Into<String>) -> Error {
    Error::Asset {
        path: path.into(),
        message: message.into(),
    }
}

fn load_entry(path: &Path, e: &Entry, warnings: &mut Vec<String>) -> Result<LibAsset> {
    let class: Class = e
        .class
        .parse()
        .map_err(|err: motfront::Error| asset_err(path, format!("class: {err}")))?;
    let size = e.size.unwrap_or_else(|| default_size(class));
    if !(size.is_finite() && size > 0.0) {
        return Err(asset_err(path, format!("size {size} is not positive")));
    }
    let z_up = match e.up.as_deref() {
        None | Some("y") => false,
        Some("z") => true,
        Some(other) => {
            return Err(asset_err(
                path,
                format!("up = {other:?}, expected \"y\" or \"z\""),
            ))
        }
    };
    let ext = path
        .extension()
        .and_then(|s| s.to_str())
        .unwrap_or_default()
        .to_ascii_lowercase();
    let raw = match ext.as_str() {
        "obj" => load_obj(path, warnings)?,
        "gltf" | "glb" => load_gltf(path, warnings)?,
        _ => {
            return Err(asset_err(
                path,
                "unsupported extension (expected .obj, .gltf or .glb)",
            ))
        }
    };
    build(path, class, size, z_up, raw)
}

struct RawMesh {
    positions: Vec<[f64; 3]>,
    /// Per-vertex texture coordinates (v = 0 at the image bottom), when the
    /// file has them.
    uvs: Vec<Option<[f32; 2]>>,
    triangles: Vec<[u32; 3]>,
    material: Vec<u16>,
    materials: Vec<Material>,
}

impl RawMesh {
    fn new() -> Self {
        Self {
            positions: Vec::new(),
            uvs: Vec::new(),
            triangles: Vec::new(),
            material: Vec::new(),
            materials: Vec::new(),
        }
    }
}

/// An RGB8 image texture.
fn rgb_texture(width: u32, height: u32, rgb: Vec<u8>) -> Texture {
    Texture::Image(Arc::new(TextureImage { width, height, rgb }))
}

/// Loads an image file as a texture. Failures fall back to a plain colour
/// and are reported as a warning naming the file.
fn load_texture_file(path: &Path, warnings: &mut Vec<String>) -> Option<Texture> {
    match image::open(path) {
        Ok(im) => {
            let im = im.to_rgb8();
            let (w, h) = (im.width(), im.height());
            Some(rgb_texture(w, h, im.into_raw()))
        }
        Err(e) => {
            warnings.push(format!(
                "{}: texture not loaded ({e}); using the material's base colour",
                path.display()
            ));
            None
        }
    }
}

fn plain(base: [f32; 3]) -> Material {
    Material {
        base,
        texture: Texture::Plain,
        specular: 0.1,
        shininess: 20.0,
        glass: false,
    }
}

fn load_obj(path: &Path, warnings: &mut Vec<String>) -> Result<RawMesh> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let (models, mats) =
        tobj::load_obj(path, &opts).map_err(|e| asset_err(path, format!("OBJ: {e}")))?;
    let mats = mats.unwrap_or_default();
    let mut raw = RawMesh::new();
    let dir = path.parent().unwrap_or(Path::new("."));
    for m in &mats {
        let mut mat = plain(m.diffuse.unwrap_or([0.6, 0.6, 0.6]));
        if let Some(tex) = m.diffuse_texture.as_deref().filter(|t| !t.is_empty()) {
            if let Some(t) = load_texture_file(&dir.join(tex), warnings) {
                // The texture carries the colour; Kd modulates it.
                mat.texture = t;
            }
        }
        raw.materials.push(mat);
    }
    let default_mat = raw.materials.len() as u16;
    raw.materials.push(plain([0.6, 0.6, 0.6]));
    for model in &models {
        let mesh = &model.mesh;
        let base = raw.positions.len() as u32;
        for p in mesh.positions.chunks_exact(3) {
            raw.positions
                .push([f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]);
        }
        let nv = mesh.positions.len() / 3;
        if mesh.texcoords.len() == 2 * nv {
            raw.uvs
                .extend(mesh.texcoords.chunks_exact(2).map(|t| Some([t[0], t[1]])));
        } else {
            raw.uvs.extend(std::iter::repeat_n(None, nv));
        }
        let mid = mesh
            .material_id
            .filter(|&k| k < mats.len())
            .map(|k| k as u16)
            .unwrap_or(default_mat);
        for t in mesh.indices.chunks_exact(3) {
            raw.triangles.push([base + t[0], base + t[1], base + t[2]]);
            raw.material.push(mid);
        }
    }
    Ok(raw)
}

fn load_gltf(path: &Path, warnings: &mut Vec<String>) -> Result<RawMesh> {
    let (doc, buffers, images) =
        gltf::import(path).map_err(|e| asset_err(path, format!("glTF: {e}")))?;
    let mut raw = RawMesh::new();
    let mut mat_index: HashMap<Option<usize>, u16> = HashMap::new();
    let scene = doc.default_scene().or_else(|| doc.scenes().next());
    let mut stack: Vec<(gltf::Node, nalgebra::Matrix4<f64>)> = match scene {
        Some(s) => s
            .nodes()
            .map(|n| (n, nalgebra::Matrix4::identity()))
            .collect(),
        None => Vec::new(),
    };
    while let Some((node, parent)) = stack.pop() {
        let local = nalgebra::Matrix4::from_fn(|r, c| f64::from(node.transform().matrix()[c][r]));
        let world = parent * local;
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    continue;
                }
                let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let Some(pos) = reader.read_positions() else {
                    continue;
                };
                let base = raw.positions.len() as u32;
                for p in pos {
                    let h = world
                        * nalgebra::Vector4::new(
                            f64::from(p[0]),
                            f64::from(p[1]),
                            f64::from(p[2]),
                            1.0,
                        );
                    raw.positions.push([h.x, h.y, h.z]);
                }
                let n = raw.positions.len() as u32 - base;
                // glTF puts v = 0 at the image top; the renderer at the bottom.
                if let Some(tc) = reader.read_tex_coords(0) {
                    raw.uvs
                        .extend(tc.into_f32().map(|t| Some([t[0], 1.0 - t[1]])));
                }
                raw.uvs.resize(raw.positions.len(), None);
                let idx: Vec<u32> = match reader.read_indices() {
                    Some(i) => i.into_u32().collect(),
                    None => (0..n).collect(),
                };
                let m = prim.material();
                let key = m.index();
                let next = raw.materials.len() as u16;
                let mid = *mat_index.entry(key).or_insert_with(|| {
                    let pbr = m.pbr_metallic_roughness();
                    let c = pbr.base_color_factor();
                    let mut mat = plain([c[0], c[1], c[2]]);
                    if let Some(info) = pbr.base_color_texture() {
                        let src = info.texture().source().index();
                        match images.get(src).and_then(gltf_rgb) {
                            Some(t) => mat.texture = t,
                            None => warnings.push(format!(
                                "{}: base colour texture {src} has an unsupported pixel format; using the base colour",
                                path.display()
                            )),
                        }
                    }
                    raw.materials.push(mat);
                    next
                });
                for t in idx.chunks_exact(3) {
                    if t.iter().any(|&k| k >= n) {
                        return Err(asset_err(path, "glTF index out of range"));
                    }
                    raw.triangles.push([base + t[0], base + t[1], base + t[2]]);
                    raw.material.push(mid);
                }
            }
        }
        for c in node.children() {
            stack.push((c, world));
        }
    }
    Ok(raw)
}

/// Converts a decoded glTF image to an RGB8 texture (8-bit formats only).
fn gltf_rgb(im: &gltf::image::Data) -> Option<Texture> {
    use gltf::image::Format;
    let ch = match im.format {
        Format::R8 => 1,
        Format::R8G8 => 2,
        Format::R8G8B8 => 3,
        Format::R8G8B8A8 => 4,
        _ => return None,
    };
    let n = im.width as usize * im.height as usize;
    if im.pixels.len() != n * ch {
        return None;
    }
    let rgb = im
        .pixels
        .chunks_exact(ch)
        .flat_map(|p| match ch {
            1 | 2 => [p[0]; 3],
            _ => [p[0], p[1], p[2]],
        })
        .collect();
    Some(rgb_texture(im.width, im.height, rgb))
}

fn build(path: &Path, class: Class, size: f64, z_up: bool, raw: RawMesh) -> Result<LibAsset> {
    if raw.triangles.is_empty() {
        return Err(asset_err(path, "no triangles"));
    }
    if raw.positions.iter().flatten().any(|v| !v.is_finite()) {
        return Err(asset_err(path, "non-finite vertex position"));
    }
    // Weld by exact position.
    let mut welded: HashMap<[u64; 3], u32> = HashMap::new();
    let mut positions: Vec<Point3<f64>> = Vec::new();
    let mut remap = Vec::with_capacity(raw.positions.len());
    for p in &raw.positions {
        let p = if z_up { [p[0], p[2], -p[1]] } else { *p };
        let key = p.map(|v| (v + 0.0).to_bits());
        let id = *welded.entry(key).or_insert_with(|| {
            positions.push(Point3::from(p));
            positions.len() as u32 - 1
        });
        remap.push(id);
    }
    let mut indices = Vec::with_capacity(raw.triangles.len());
    let mut raw_indices = Vec::with_capacity(raw.triangles.len());
    let mut material = Vec::with_capacity(raw.triangles.len());
    for (t, m) in raw.triangles.iter().zip(&raw.material) {
        let w = t.map(|k| remap[k as usize]);
        if w[0] == w[1] || w[1] == w[2] || w[0] == w[2] {
            continue; // degenerate
        }
        indices.push(w);
        raw_indices.push(*t);
        material.push(*m);
    }
    let textured = raw.uvs.iter().any(Option::is_some);
    let (lo, hi) = bounds(&positions);
    let ext = hi - lo;
    let longest = ext.x.max(ext.y).max(ext.z);
    if longest.is_nan() || longest <= 0.0 {
        return Err(asset_err(path, "mesh has zero size"));
    }
    let centre = (lo.coords + hi.coords) * 0.5;
    let nocs: Vec<Point3<f64>> = positions
        .iter()
        .map(|p| Point3::from((p.coords - centre) / longest))
        .collect();
    let mut mesh = Mesh {
        positions: nocs
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32].map(|v| v.clamp(-0.5, 0.5)))
            .collect(),
        indices,
        material,
        uvs: None,
    };
    if !is_watertight(&mesh) {
        // Maybe closed but inconsistently oriented per component is still
        // rejected: we need a closed, oriented 2-manifold.
        return Err(asset_err(path, "mesh is not a closed, consistently oriented 2-manifold (an edge is not shared by exactly two triangles in opposite directions)"));
    }
    let flip = signed_volume(&mesh) < 0.0;
    if flip {
        for t in &mut mesh.indices {
            t.swap(1, 2);
        }
    }
    // Convex decomposition: one hull per connected component.
    let parts = components(&nocs, &mesh.indices);
    if textured {
        // Texture seams need their own vertices: render the unwelded
        // vertex list (same geometry, checked closed above) with its uvs.
        let norm = |p: &[f64; 3]| {
            let p = if z_up { [p[0], p[2], -p[1]] } else { *p };
            [0, 1, 2].map(|a| (((p[a] - centre[a]) / longest) as f32).clamp(-0.5, 0.5))
        };
        mesh.positions = raw.positions.iter().map(norm).collect();
        mesh.uvs = Some(raw.uvs.iter().map(|t| t.unwrap_or([0.0, 0.0])).collect());
        mesh.indices = raw_indices
            .into_iter()
            .map(|mut t| {
                if flip {
                    t.swap(1, 2);
                }
                t
            })
            .collect();
    }
    let asset = Asset {
        class,
        mesh,
        materials: raw.materials,
        nocs_extent: [ext.x / longest, ext.y / longest, ext.z / longest],
        scale: size,
        source: path.display().to_string(),
    };
    Ok(LibAsset {
        asset: Arc::new(asset),
        parts: Arc::new(parts),
        style: format!("{class}: user asset"),
    })
}

fn components(pts: &[Point3<f64>], tris: &[[u32; 3]]) -> Vec<Part> {
    let mut parent: Vec<usize> = (0..pts.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for t in tris {
        for k in 1..3 {
            let (a, b) = (
                find(&mut parent, t[0] as usize),
                find(&mut parent, t[k] as usize),
            );
            if a != b {
                parent[a] = b;
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Part> = std::collections::BTreeMap::new();
    let mut used = vec![false; pts.len()];
    for t in tris {
        for &k in t {
            used[k as usize] = true;
        }
    }
    for (i, p) in pts.iter().enumerate() {
        if used[i] {
            let r = find(&mut parent, i);
            groups.entry(r).or_default().push(*p);
        }
    }
    groups.into_values().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE_OBJ: &str =
        "v -1 -1 -1\nv 1 -1 -1\nv -1 1 -1\nv 1 1 -1\nv -1 -1 1\nv 1 -1 1\nv -1 1 1\nv 1 1 1\n\
f 1 5 7 3\nf 2 4 8 6\nf 1 2 6 5\nf 3 7 8 4\nf 1 3 4 2\nf 5 6 8 7\n";

    #[test]
    fn loads_obj_and_skips_broken_files_with_warnings() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("cube.obj"), CUBE_OBJ).unwrap();
        // Flipped winding: must be re-oriented outward.
        let flipped: String = CUBE_OBJ
            .lines()
            .map(|l| {
                if let Some(f) = l.strip_prefix("f ") {
                    let mut v: Vec<&str> = f.split(' ').collect();
                    v.reverse();
                    format!("f {}\n", v.join(" "))
                } else {
                    format!("{l}\n")
                }
            })
            .collect();
        std::fs::write(dir.path().join("flipped.obj"), flipped).unwrap();
        // Open box: one face missing.
        let open: String = CUBE_OBJ
            .lines()
            .take(13)
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(dir.path().join("open.obj"), open).unwrap();
        std::fs::write(dir.path().join("garbage.gltf"), "not json").unwrap();
        std::fs::write(
            dir.path().join(MAPPING_FILE),
            "[[asset]]\nfile = \"cube.obj\"\nclass = \"nightstand\"\nsize = 0.5\n\
             [[asset]]\nfile = \"flipped.obj\"\nclass = \"chair\"\n\
             [[asset]]\nfile = \"open.obj\"\nclass = \"table\"\n\
             [[asset]]\nfile = \"garbage.gltf\"\nclass = \"table\"\n\
             [[asset]]\nfile = \"missing.obj\"\nclass = \"bed\"\n\
             [[asset]]\nfile = \"cube.obj\"\nclass = \"lamp\"\n",
        )
        .unwrap();
        let (lib, warnings) = crate::assets::AssetLibrary::load_dir(dir.path()).unwrap();
        assert_eq!(lib.user_assets().len(), 2, "{warnings:?}");
        assert_eq!(warnings.len(), 4, "{warnings:?}");
        for (w, name) in
            warnings
                .iter()
                .zip(["open.obj", "garbage.gltf", "missing.obj", "cube.obj"])
        {
            assert!(w.contains(name), "{w}");
        }
        assert!(warnings[3].contains("lamp"));
        for a in lib.user_assets() {
            assert!(is_watertight(&a.asset.mesh));
            assert!(signed_volume(&a.asset.mesh) > 0.99);
            assert_eq!(a.asset.nocs_extent, [1.0; 3]);
            assert_eq!(a.parts.len(), 1);
        }
        assert_eq!(lib.user_assets()[0].asset.scale, 0.5);
        assert_eq!(lib.user_assets()[1].asset.scale, default_size(Class::Chair));
        // A class with user assets draws from them; others stay procedural.
        assert!(lib
            .get(Class::Nightstand, 3, 0)
            .asset
            .source
            .ends_with("cube.obj"));
        assert!(lib
            .get(Class::Bed, 3, 0)
            .asset
            .source
            .starts_with("procedural:bed:"));
    }

    #[test]
    fn obj_texture_and_uvs_reach_the_asset() {
        let dir = tempfile::tempdir().unwrap();
        // A cube whose faces carry uvs (seams duplicate vertices), with a
        // 2x2 PNG texture through an MTL file.
        let mut obj = String::from("mtllib cube.mtl\nusemtl wood\n");
        obj.push_str(CUBE_OBJ.split("f ").next().unwrap());
        obj.push_str("vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n");
        for l in CUBE_OBJ.lines().filter(|l| l.starts_with("f ")) {
            let v: Vec<&str> = l[2..].split(' ').collect();
            obj.push_str(&format!("f {}/1 {}/2 {}/3 {}/4\n", v[0], v[1], v[2], v[3]));
        }
        std::fs::write(dir.path().join("cube.obj"), obj).unwrap();
        std::fs::write(
            dir.path().join("cube.mtl"),
            "newmtl wood\nKd 1 1 1\nmap_Kd tex.png\n",
        )
        .unwrap();
        let tex =
            image::RgbImage::from_fn(2, 2, |x, y| image::Rgb([200 * x as u8, 100 * y as u8, 7]));
        tex.save(dir.path().join("tex.png")).unwrap();
        std::fs::write(
            dir.path().join(MAPPING_FILE),
            "[[asset]]\nfile = \"cube.obj\"\nclass = \"nightstand\"\n",
        )
        .unwrap();
        let (lib, warnings) = crate::assets::AssetLibrary::load_dir(dir.path()).unwrap();
        assert!(warnings.is_empty(), "{warnings:?}");
        let a = &lib.user_assets()[0].asset;
        let uvs = a.mesh.uvs.as_ref().expect("uvs kept");
        assert_eq!(uvs.len(), a.mesh.positions.len());
        assert!(a.mesh.positions.len() > 8, "seams keep their own vertices");
        match &a.materials[usize::from(a.mesh.material[0])].texture {
            Texture::Image(im) => {
                assert_eq!((im.width, im.height), (2, 2));
                assert_eq!(&im.rgb[9..12], &[200, 100, 7]);
            }
            other => panic!("expected an image texture, got {other:?}"),
        }
        // Still a closed, outward mesh as geometry.
        assert!(signed_volume(&a.mesh) > 0.99);
    }

    #[test]
    fn a_missing_texture_is_a_warning_not_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let obj = format!("mtllib m.mtl\nusemtl a\n{CUBE_OBJ}");
        std::fs::write(dir.path().join("cube.obj"), obj).unwrap();
        std::fs::write(
            dir.path().join("m.mtl"),
            "newmtl a\nKd 0.5 0.5 0.5\nmap_Kd nowhere.png\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join(MAPPING_FILE),
            "[[asset]]\nfile = \"cube.obj\"\nclass = \"chair\"\n",
        )
        .unwrap();
        let (lib, warnings) = crate::assets::AssetLibrary::load_dir(dir.path()).unwrap();
        assert_eq!(lib.user_assets().len(), 1);
        assert!(
            warnings.len() == 1 && warnings[0].contains("nowhere.png"),
            "{warnings:?}"
        );
    }

    #[test]
    fn a_missing_mapping_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let e = crate::assets::AssetLibrary::load_dir(dir.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains(MAPPING_FILE), "{e}");
    }
}
