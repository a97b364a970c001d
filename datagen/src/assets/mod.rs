//! Furniture assets: procedural meshes for the seven classes and user
//! meshes (OBJ, glTF 2.0) mapped to classes by a small TOML file.
//!
//! Every asset is a watertight, outward-oriented triangle mesh in its NOCS
//! frame (Y up, front +Z, tight box centred at the origin, longest side 1)
//! with a metric scale, plus a convex decomposition used for the collision
//! checks of the sampler.

mod builder;
pub mod materials;
mod procedural;
mod user;

use std::path::Path;
use std::sync::Arc;

use motfront::Class;
use nalgebra::{Isometry3, Point3};
use parry3d::shape::{Compound, ConvexPolyhedron, SharedShape};

pub use builder::{is_watertight, signed_volume, MeshBuilder, Part};
pub use user::MAPPING_FILE;

use crate::spec::Asset;
use crate::Result;

/// An asset with its convex decomposition (NOCS coordinates).
#[derive(Clone, Debug)]
pub struct LibAsset {
    /// The asset shared with the scene spec.
    pub asset: Arc<Asset>,
    /// Convex parts in NOCS coordinates (their union covers the mesh).
    pub parts: Arc<Vec<Part>>,
    /// A short style description.
    pub style: String,
}

impl LibAsset {
    /// The collision shape at metric scale `scale`, in the object's
    /// NOCS-aligned metric frame (apply the pose's rotation and translation).
    pub fn collision_shape(&self, scale: f64) -> SharedShape {
        collision_shape(&self.parts, scale)
    }
}

/// A compound of the convex hulls of `parts`, scaled by `scale`.
pub fn collision_shape(parts: &[Part], scale: f64) -> SharedShape {
    let mut shapes = Vec::with_capacity(parts.len());
    for part in parts {
        let pts: Vec<Point3<f32>> = part.iter().map(|p| (p * scale).cast::<f32>()).collect();
        let shape = match ConvexPolyhedron::from_convex_hull(&pts) {
            Some(h) => SharedShape::new(h),
            None => {
                // Degenerate (flat) part: its bounding box, thickened.
                let (lo, hi) = builder::bounds(&part.iter().map(|p| p * scale).collect::<Vec<_>>());
                let c = ((lo.coords + hi.coords) * 0.5).cast::<f32>();
                let h = ((hi - lo) * 0.5).map(|v| v.max(1e-3)).cast::<f32>();
                shapes.push((
                    Isometry3::translation(c.x, c.y, c.z),
                    SharedShape::cuboid(h.x, h.y, h.z),
                ));
                continue;
            }
        };
        shapes.push((Isometry3::identity(), shape));
    }
    if shapes.is_empty() {
        return SharedShape::ball(1e-3);
    }
    SharedShape::new(Compound::new(shapes))
}

/// The assets the sampler draws from.
///
/// Classes with user assets draw from those; every other class gets a new
/// procedural asset per object, seeded from the scene's random stream.
#[derive(Clone, Debug, Default)]
pub struct AssetLibrary {
    user: Vec<LibAsset>,
}

impl AssetLibrary {
    /// Procedural assets only.
    pub fn procedural() -> Self {
        Self::default()
    }

    /// Loads the user assets listed in `dir`/[`MAPPING_FILE`]. Files that
    /// cannot be loaded or are not closed manifolds are skipped with a
    /// warning naming the file; classes without a usable file stay
    /// procedural. Fails only when the mapping file itself is unusable.
    pub fn load_dir(dir: &Path) -> Result<(AssetLibrary, Vec<String>)> {
        let (user, warnings) = user::load_dir(dir)?;
        Ok((Self { user }, warnings))
    }

    /// The user assets, in mapping-file order.
    pub fn user_assets(&self) -> &[LibAsset] {
        &self.user
    }

    /// User assets of `class`.
    pub fn user_assets_of(&self, class: Class) -> impl Iterator<Item = &LibAsset> {
        self.user.iter().filter(move |a| a.asset.class == class)
    }

    /// An asset of `class`: one of the user assets of that class (chosen by
    /// `pick`), else the procedural asset for `seed`.
    pub fn get(&self, class: Class, seed: u64, pick: u64) -> LibAsset {
        let users: Vec<&LibAsset> = self.user_assets_of(class).collect();
        if !users.is_empty() {
            return users[(pick % users.len() as u64) as usize].clone();
        }
        procedural_asset(class, seed)
    }
}

/// The procedural asset of `class` for `seed`.
pub fn procedural_asset(class: Class, seed: u64) -> LibAsset {
    let g = procedural::generate(class, seed);
    LibAsset {
        asset: Arc::new(g.asset),
        parts: Arc::new(g.parts),
        style: g.style,
    }
}

/// Typical metric size (longest side, metres) of a class, used for user
/// assets without an explicit size.
pub fn default_size(class: Class) -> f64 {
    match class {
        Class::Chair => 0.9,
        Class::Table => 1.3,
        Class::Sofa => 2.0,
        Class::Bed => 2.1,
        Class::TvStand => 1.4,
        Class::WineCooler => 1.2,
        Class::Nightstand => 0.55,
    }
}
