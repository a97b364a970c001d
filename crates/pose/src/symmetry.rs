//! Symmetry about the NOCS Y (up) axis.
//!
//! An object with `n`-fold symmetry about NOCS Y looks the same in the
//! poses `P ∘ Ry(2πk/n)`, `k = 0..n`: a NOCS head cannot tell them apart,
//! so losses and metrics take the minimum over them. The paper treats tables
//! so, with `n = 2` (poses 180° apart are equivalent).

use motfront::{Class, Pose};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The symmetry of a class about its NOCS Y axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Symmetry {
    /// No symmetry: one pose.
    #[default]
    None,
    /// `order`-fold symmetry about NOCS Y (`order ≥ 2`; 1 acts as `None`).
    AboutY {
        /// Number of equivalent poses.
        order: u32,
    },
}

impl Symmetry {
    /// Number of equivalent poses, ≥ 1.
    pub fn order(&self) -> u32 {
        match *self {
            Symmetry::None => 1,
            Symmetry::AboutY { order } => order.max(1),
        }
    }

    /// The NOCS-frame rotations `Ry(2πk/n)`, `k = 0..n`, identity first.
    pub fn rotations(&self) -> Vec<UnitQuaternion<f64>> {
        let n = self.order();
        (0..n)
            .map(|k| {
                let angle = std::f64::consts::TAU * f64::from(k) / f64::from(n);
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle)
            })
            .collect()
    }

    /// The poses equivalent to `pose` (NOCS-to-camera or NOCS-to-world),
    /// `pose` itself first.
    pub fn equivalents(&self, pose: &Pose) -> Vec<Pose> {
        self.rotations()
            .into_iter()
            .map(|r| pose.compose(&Pose::new(Vector3::zeros(), r, 1.0)))
            .collect()
    }

    /// The smallest rotation angle (radians) between `estimate` and any
    /// pose equivalent to `truth`.
    pub fn rotation_error(
        &self,
        estimate: &UnitQuaternion<f64>,
        truth: &UnitQuaternion<f64>,
    ) -> f64 {
        self.rotations()
            .iter()
            .map(|r| estimate.angle_to(&(truth * r)))
            .fold(f64::INFINITY, f64::min)
    }
}

/// Per-class symmetries.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SymmetryTable {
    /// Indexed by [`Class::index`].
    classes: [Symmetry; 7],
}

impl Default for SymmetryTable {
    /// [`Class::default_symmetric`] classes (tables) get 2-fold symmetry
    /// about NOCS Y; the others none.
    fn default() -> Self {
        Self {
            classes: Class::ALL.map(|c| {
                if c.default_symmetric() {
                    Symmetry::AboutY { order: 2 }
                } else {
                    Symmetry::None
                }
            }),
        }
    }
}

impl SymmetryTable {
    /// No class symmetric.
    pub fn none() -> Self {
        Self {
            classes: [Symmetry::None; 7],
        }
    }

    /// The symmetry of `class`.
    pub fn get(&self, class: Class) -> Symmetry {
        self.classes[class.index()]
    }

    /// Sets the symmetry of `class` (builder style).
    pub fn with(mut self, class: Class, symmetry: Symmetry) -> Self {
        self.classes[class.index()] = symmetry;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn tables_are_symmetric_by_default_and_configurable() {
        let t = SymmetryTable::default();
        assert_eq!(t.get(Class::Table), Symmetry::AboutY { order: 2 });
        assert_eq!(t.get(Class::Chair), Symmetry::None);
        let t = t.with(Class::Nightstand, Symmetry::AboutY { order: 4 });
        assert_eq!(t.get(Class::Nightstand).order(), 4);
        assert_eq!(SymmetryTable::none().get(Class::Table).order(), 1);
    }

    #[test]
    fn equivalent_poses_map_symmetric_points_alike() {
        let pose = motfront::geometry::upright_pose(Vector3::new(1.0, 2.0, 0.4), 0.3, 1.2);
        let sym = Symmetry::AboutY { order: 2 };
        let eq = sym.equivalents(&pose);
        assert_eq!(eq.len(), 2);
        assert_eq!(eq[0], pose);
        // The second pose maps (x, y, z) where the first maps (−x, y, −z).
        let p = Point3::new(0.3, 0.1, -0.2);
        let a = eq[1].transform_point(&p);
        let b = pose.transform_point(&Point3::new(-0.3, 0.1, 0.2));
        assert!((a - b).norm() < 1e-12);
        // Error is the minimum over equivalents: 180° about Y costs nothing.
        assert!(sym.rotation_error(&eq[1].rotation, &pose.rotation) < 1e-9);
        assert!(
            (Symmetry::None.rotation_error(&eq[1].rotation, &pose.rotation) - std::f64::consts::PI)
                .abs()
                < 1e-9
        );
    }
}
