//! The contract between sampling (part 1) and rendering (part 2).
//!
//! Sampling produces a [`SceneSpec`]: the full per-frame state of a scene
//! (camera poses and object poses in a [`motfront::Sequence`]), the mesh and
//! materials of every object, and the room. Rendering turns a `SceneSpec`
//! into images, voxel grids and the visibility annotations, deterministically.

use std::sync::Arc;

use motfront::{Class, Sequence};

/// A triangle mesh.
///
/// For furniture assets the vertices are in the object's NOCS frame (Y up,
/// tight box centred at the origin, longest side exactly 1). For the room
/// the vertices are in world coordinates (Z up, metres).
/// Triangles are counter-clockwise seen from outside (outward normals).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Triangles as vertex indices.
    pub indices: Vec<[u32; 3]>,
    /// Per-triangle index into the owner's material list.
    pub material: Vec<u16>,
    /// Optional per-vertex texture coordinates (for image textures).
    pub uvs: Option<Vec<[f32; 2]>>,
}

/// A procedural or image texture, evaluated in the mesh's own frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Texture {
    /// Plain colour.
    Plain,
    /// Wood grain: rings around the mesh-frame axis `axis` (0 = x, 1 = y, 2 = z).
    Wood {
        /// Ring frequency in rings per unit length.
        rings: f32,
        /// Axis the grain runs along.
        axis: u8,
        /// Darker ring colour (linear RGB in [0, 1]).
        dark: [f32; 3],
        /// Noise seed.
        seed: u32,
    },
    /// Fabric: fine weave plus value noise.
    Fabric {
        /// Weave frequency.
        freq: f32,
        /// Noise amplitude in [0, 1].
        noise: f32,
        /// Noise seed.
        seed: u32,
    },
    /// Brushed metal: anisotropic streak noise, used with a strong specular term.
    Metal {
        /// Streak frequency.
        freq: f32,
        /// Noise seed.
        seed: u32,
    },
    /// Checker or tile pattern (floors, walls).
    Tiles {
        /// Tile size in mesh units.
        size: f32,
        /// Grout/alternate colour.
        alt: [f32; 3],
    },
    /// An RGB8 image sampled by the mesh's `uvs`.
    Image(Arc<TextureImage>),
}

/// An RGB8 texture image.
#[derive(Clone, Debug, PartialEq)]
pub struct TextureImage {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Row-major RGB8 pixels.
    pub rgb: Vec<u8>,
}

/// A surface material.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// Base colour, linear RGB in [0, 1].
    pub base: [f32; 3],
    /// Texture modulating the base colour.
    pub texture: Texture,
    /// Specular strength in [0, 1].
    pub specular: f32,
    /// Phong/Blinn exponent.
    pub shininess: f32,
    /// Whether the surface is glass-like (wine cooler doors): rendered
    /// darker and more specular; still opaque for depth.
    pub glass: bool,
}

/// One furniture asset: a NOCS-frame mesh and its materials.
#[derive(Clone, Debug, PartialEq)]
pub struct Asset {
    /// Class.
    pub class: Class,
    /// Watertight mesh in the NOCS frame.
    pub mesh: Mesh,
    /// Materials indexed by `mesh.material`.
    pub materials: Vec<Material>,
    /// NOCS-space box size (longest side 1).
    pub nocs_extent: [f64; 3],
    /// Metric length of the longest side, metres (the NOCS-to-world scale).
    pub scale: f64,
    /// Provenance: `procedural:<class>:<seed>` or the asset file path.
    pub source: String,
}

/// A light source in world coordinates.
#[derive(Clone, Debug, PartialEq)]
pub enum Light {
    /// Point light.
    Point {
        /// Position.
        position: [f32; 3],
        /// Linear RGB intensity.
        intensity: [f32; 3],
        /// Whether it casts shadow-mapped shadows.
        shadows: bool,
    },
    /// Rectangular area-like light, approximated by point samples.
    Area {
        /// Centre.
        centre: [f32; 3],
        /// Half-size along world x and y (ceiling panel).
        half: [f32; 2],
        /// Linear RGB intensity (total).
        intensity: [f32; 3],
    },
}

/// The room: static geometry in world coordinates, its materials and lights.
#[derive(Clone, Debug, PartialEq)]
pub struct Room {
    /// Room size along world x and y, and ceiling height (metres).
    pub size: [f64; 3],
    /// Floor, walls (with door and window openings) and ceiling, world frame.
    pub mesh: Mesh,
    /// Materials indexed by `mesh.material`.
    pub materials: Vec<Material>,
    /// Lights.
    pub lights: Vec<Light>,
    /// Ambient light, linear RGB.
    pub ambient: [f32; 3],
}

/// Everything needed to render one scene.
///
/// `sequence` holds the per-frame camera and object poses; its visibility
/// fields (`bbox_2d`, `visible_pixels`, `visible_fraction`, `visible`) are
/// filled in by the renderer. `assets[i]` is the asset of
/// `sequence.objects[i]`.
#[derive(Clone, Debug)]
pub struct SceneSpec {
    /// The annotated sequence.
    pub sequence: Sequence,
    /// One asset per entry of `sequence.objects`, in the same order.
    pub assets: Vec<Arc<Asset>>,
    /// The room.
    pub room: Room,
}
