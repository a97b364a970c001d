//! The generator configuration: every parameter of the paper's Algorithm 1
//! and of the room and placement sampling, with documented defaults.
//!
//! Loadable from TOML ([`GenConfig::from_toml_file`]); single fields can be
//! overridden with dotted `key=value` assignments ([`GenConfig::set`], the
//! CLI's `--set`). The whole config is recorded in every scene's
//! `scene.json` under `generator`.

use std::path::Path;

use motfront::Intrinsics;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The smallest and largest image side `validate` accepts, in pixels.
pub const MIN_IMAGE_SIDE: u32 = 16;
/// See [`MIN_IMAGE_SIDE`].
pub const MAX_IMAGE_SIDE: u32 = 4096;
/// The most rooms `validate` lets a scene try (`max_room_tries`).
pub const MAX_ROOM_TRIES: u32 = 1000;

/// Generator configuration.
///
/// Parameter names follow the paper (Algorithm 1 and eq. (1)) where it has
/// one. Lengths are metres, angles radians.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenConfig {
    /// Number of frames per sequence. Default 25 (MOTFront).
    pub num_frames: usize,
    /// Camera intrinsics and image size. Default [`Intrinsics::default`]
    /// (MOTFront's 320×240, 1 rad horizontal field of view).
    pub intrinsics: Intrinsics,
    /// Room sampling.
    pub room: RoomConfig,
    /// Furniture placement.
    pub placement: PlacementConfig,
    /// Object motion (Algorithm 1, object part, and eq. (1)).
    pub motion: MotionConfig,
    /// Camera motion (Algorithm 1, camera part).
    pub camera: CameraConfig,
    /// Tries of a whole new room (with new furniture) before giving up on
    /// a scene index. Default 20.
    pub max_room_tries: u32,
    /// Renderer settings (see [`crate::render::RenderConfig`]).
    pub render: crate::render::RenderConfig,
}

impl Default for GenConfig {
    fn default() -> Self {
        Self {
            num_frames: 25,
            intrinsics: Intrinsics::default(),
            room: RoomConfig::default(),
            placement: PlacementConfig::default(),
            motion: MotionConfig::default(),
            camera: CameraConfig::default(),
            max_room_tries: 20,
            render: crate::render::RenderConfig::default(),
        }
    }
}

/// Room sampling parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoomConfig {
    /// Side length range along world x and y, metres. Default `[3, 8]`.
    pub size: [f64; 2],
    /// Ceiling height range, metres. Default `[2.5, 3.2]`.
    pub height: [f64; 2],
}

impl Default for RoomConfig {
    fn default() -> Self {
        Self {
            size: [3.0, 8.0],
            height: [2.5, 3.2],
        }
    }
}

/// Furniture placement parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlacementConfig {
    /// Range of the number of furniture objects per room (inclusive).
    /// Default `[5, 8]` (the paper uses rooms with at least 5 objects).
    pub num_objects: [usize; 2],
    /// Range of `N_obj`, the number of moving objects (inclusive).
    /// Default `[3, 5]` (the paper: at least 3, up to 5).
    pub num_moving: [usize; 2],
    /// Relative class frequencies in class-id order (chair, table, sofa,
    /// bed, tv_stand, wine_cooler, nightstand). Default
    /// `[4, 2, 2, 1, 0.8, 0.5, 0.8]`: ordered like the paper's Table 1 but
    /// flatter, so that rare classes still appear in small sets.
    pub class_weights: [f64; 7],
    /// Scales the floor area that is usable: objects whose footprint would
    /// exceed this fraction of the room floor make the room be redrawn.
    /// Default 0.45.
    pub max_floor_fill: f64,
    /// Clearance kept between objects and to walls when placing, metres.
    /// Default 0.05.
    pub clearance: f64,
    /// Tries per object for a collision-free initial position. Default 200.
    pub tries: u32,
    /// Drop height above the floor for the rapier3d settle, metres.
    /// Default 0.05.
    pub drop_height: f64,
    /// Simulation steps of the rapier3d drop-and-settle (at 60 Hz).
    /// Default 40.
    pub settle_steps: u32,
}

impl Default for PlacementConfig {
    fn default() -> Self {
        Self {
            num_objects: [5, 8],
            num_moving: [3, 5],
            class_weights: [4.0, 2.0, 2.0, 1.0, 0.8, 0.5, 0.8],
            max_floor_fill: 0.45,
            clearance: 0.05,
            tries: 200,
            drop_height: 0.05,
            settle_steps: 40,
        }
    }
}

/// Object motion: Algorithm 1 (object proposals) and eq. (1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionConfig {
    /// σ: half-width of the translation step draw `x_obj ~ U([−σ, σ]³)`,
    /// metres. Only the x and y components are used (furniture stays on
    /// the floor). Default 0.2.
    pub sigma: f64,
    /// σ₀: gain of the repulsive weighting, eq. (1). Default 0.5.
    pub sigma0: f64,
    /// d*: distance below which eq. (1) repels, metres. Default 0.4.
    pub d_star: f64,
    /// Upper bound on the eq. (1) weight, so that a near-contact does not
    /// produce a jump across the room. Default 4.
    pub max_weight: f64,
    /// φ_obj: half-width of the rotation step draw
    /// `θ_obj ~ U([−φ_obj, φ_obj]³)`, radians. Only the yaw component is
    /// used for upright furniture. Default 0.2 (11.5°).
    pub phi_obj: f64,
    /// N_max: tries per object and frame. Default 500 (the paper).
    pub n_max: u32,
    /// Clearance required between a proposal and every obstacle, metres
    /// (a margin for the Bezier smoothing, which cuts corners). Default 0.05.
    pub clearance: f64,
    /// Re-samples of a whole object trajectory when its Bezier-smoothed
    /// version collides, before the room is redrawn. Default 8.
    pub resamples: u32,
    /// Minimum mean displacement of a moving object from its first-frame
    /// position over the sequence, metres; a sequence where a moving object
    /// moves less is re-sampled. Default 0.1.
    pub min_mean_displacement: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            sigma: 0.2,
            sigma0: 0.5,
            d_star: 0.4,
            max_weight: 4.0,
            phi_obj: 0.2,
            n_max: 500,
            clearance: 0.05,
            resamples: 8,
            min_mean_displacement: 0.1,
        }
    }
}

/// Camera motion: Algorithm 1 (camera proposals) and the interest score.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// ε₀: base half-width of the camera translation draw; try `i` uses
    /// `ε_i = ε₀ · [1 + ln(i + 1)]`, metres. Default 0.1.
    pub eps0: f64,
    /// φ_cam: half-width of the camera rotation draw
    /// `θ_cam ~ U([−φ_cam, φ_cam]³)`, radians. Default 0.06 (3.4°).
    pub phi_cam: f64,
    /// N_max: camera tries per frame. Default 500 (the paper).
    pub n_max: u32,
    /// Interest weight of a visible moving object. Default 1.
    pub weight_moving: f64,
    /// Interest weight of a visible static object. Default 0.3.
    pub weight_static: f64,
    /// Minimum interest score of an accepted view. Default 1.5.
    pub interest_threshold: f64,
    /// Camera height range above the floor, metres. Default `[1.0, 2.0]`.
    pub height: [f64; 2],
    /// Maximum absolute camera roll, radians. Default 0.15.
    pub max_roll: f64,
    /// Allowed camera pitch (elevation of the view direction) range,
    /// radians. Default `[-0.8, 0.2]` (looking down up to 46°).
    pub pitch: [f64; 2],
    /// Radius of the camera's collision sphere, metres; also its minimum
    /// distance to walls. Default 0.25.
    pub radius: f64,
    /// Tries for the initial (frame 0) camera pose. Default 500.
    pub init_tries: u32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            eps0: 0.1,
            phi_cam: 0.06,
            n_max: 500,
            weight_moving: 1.0,
            weight_static: 0.3,
            interest_threshold: 1.5,
            height: [1.0, 2.0],
            max_roll: 0.15,
            pitch: [-0.8, 0.2],
            radius: 0.25,
            init_tries: 500,
        }
    }
}

fn cfg_err(field: &str, message: impl Into<String>) -> Error {
    Error::Config {
        field: field.into(),
        message: message.into(),
    }
}

fn check_range(field: &str, r: [f64; 2], min: f64) -> Result<()> {
    if !(r[0].is_finite() && r[1].is_finite()) || r[0] < min || r[0] > r[1] {
        return Err(cfg_err(
            field,
            format!("[{}, {}] is not a range with {min} <= lo <= hi", r[0], r[1]),
        ));
    }
    Ok(())
}

fn check_pos(field: &str, v: f64) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        return Err(cfg_err(field, format!("{v} is not a positive number")));
    }
    Ok(())
}

impl GenConfig {
    /// Parses a TOML document (missing fields take their defaults).
    pub fn from_toml_str(s: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(s).map_err(|e| cfg_err("<toml>", e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Loads a TOML config file; errors name the file and the field.
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        let s = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.into(),
            source,
        })?;
        Self::from_toml_str(&s).map_err(|e| match e {
            Error::Config { field, message } => Error::Config {
                field: format!("{}: {field}", path.display()),
                message,
            },
            e => e,
        })
    }

    /// Sets one field from a dotted `key=value` assignment, the value in
    /// TOML syntax (`motion.sigma=0.2`, `placement.num_moving=[3,3]`,
    /// `intrinsics.width=640`).
    pub fn set(&mut self, assignment: &str) -> Result<()> {
        let (key, value) = assignment
            .split_once('=')
            .ok_or_else(|| cfg_err(assignment, "expected key=value"))?;
        let key = key.trim();
        let doc = format!("v = {}", value.trim());
        let parsed: toml::Table = toml::from_str(&doc)
            .or_else(|_| toml::from_str(&format!("v = {:?}", value.trim())))
            .map_err(|e| cfg_err(key, format!("bad value: {e}")))?;
        let new_value = parsed
            .get("v")
            .cloned()
            .ok_or_else(|| cfg_err(key, "missing value"))?;
        let mut root = toml::Value::try_from(&*self).map_err(|e| cfg_err(key, e.to_string()))?;
        let mut slot = &mut root;
        for part in key.split('.') {
            slot = slot
                .as_table_mut()
                .and_then(|t| t.get_mut(part))
                .ok_or_else(|| cfg_err(key, "no such parameter"))?;
        }
        *slot = new_value;
        let cfg: Self = root
            .try_into()
            .map_err(|e: toml::de::Error| cfg_err(key, e.to_string()))?;
        cfg.validate()?;
        *self = cfg;
        Ok(())
    }

    /// The config as TOML text.
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| cfg_err("<toml>", e.to_string()))
    }

    /// The config as JSON, as recorded in `scene.json`'s `generator`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<()> {
        if self.num_frames < 2 {
            return Err(cfg_err(
                "num_frames",
                format!("{} is fewer than 2", self.num_frames),
            ));
        }
        // `mot import --size`'s range: a larger image would need gigabytes
        // per frame (an allocation failure aborts the process).
        for (name, v) in [
            ("intrinsics.width", self.intrinsics.width),
            ("intrinsics.height", self.intrinsics.height),
        ] {
            if !(MIN_IMAGE_SIDE..=MAX_IMAGE_SIDE).contains(&v) {
                return Err(cfg_err(
                    name,
                    format!("{v} is outside {MIN_IMAGE_SIDE}..={MAX_IMAGE_SIDE} pixels"),
                ));
            }
        }
        // Each try can sample a whole room of furniture: unbounded, an
        // impossible config would never end.
        if !(1..=MAX_ROOM_TRIES).contains(&self.max_room_tries) {
            return Err(cfg_err(
                "max_room_tries",
                format!("{} is outside 1..={MAX_ROOM_TRIES}", self.max_room_tries),
            ));
        }
        // What `generate` checks of the renderer, checked with the rest
        // (so `config` prints no config that `generate` then refuses).
        self.render.validate()?;
        check_pos("intrinsics.fx", self.intrinsics.fx)?;
        check_pos("intrinsics.fy", self.intrinsics.fy)?;
        // The principal point lies in the image (a far-off one leaves no
        // camera pose with any object in view).
        let k = &self.intrinsics;
        for (name, v, size) in [
            ("intrinsics.cx", k.cx, k.width),
            ("intrinsics.cy", k.cy, k.height),
        ] {
            if !motfront::validate::principal_point_inside(v, size) {
                return Err(cfg_err(
                    name,
                    format!("{v} is outside the image (−0.5 to {size})"),
                ));
            }
        }
        check_range("room.size", self.room.size, 2.5)?;
        check_range("room.height", self.room.height, 2.2)?;
        let p = &self.placement;
        if p.num_objects[0] < 1 || p.num_objects[0] > p.num_objects[1] || p.num_objects[1] > 64 {
            return Err(cfg_err(
                "placement.num_objects",
                format!("{:?} is not a range in 1..=64", p.num_objects),
            ));
        }
        if p.num_moving[0] > p.num_moving[1] || p.num_moving[0] > p.num_objects[0] {
            return Err(cfg_err(
                "placement.num_moving",
                format!(
                    "{:?} is not a range with lo <= num_objects lo ({})",
                    p.num_moving, p.num_objects[0]
                ),
            ));
        }
        if p.class_weights.iter().any(|w| !w.is_finite() || *w < 0.0)
            || p.class_weights.iter().sum::<f64>() <= 0.0
        {
            return Err(cfg_err(
                "placement.class_weights",
                "weights must be >= 0 with a positive sum",
            ));
        }
        check_pos("placement.max_floor_fill", p.max_floor_fill)?;
        let m = &self.motion;
        check_pos("motion.sigma", m.sigma)?;
        check_pos("motion.sigma0", m.sigma0)?;
        check_pos("motion.d_star", m.d_star)?;
        check_pos("motion.max_weight", m.max_weight)?;
        if !(m.phi_obj.is_finite() && m.phi_obj >= 0.0) {
            return Err(cfg_err(
                "motion.phi_obj",
                format!("{} is negative", m.phi_obj),
            ));
        }
        if m.n_max == 0 {
            return Err(cfg_err("motion.n_max", "must be at least 1"));
        }
        let c = &self.camera;
        check_pos("camera.eps0", c.eps0)?;
        check_pos("camera.radius", c.radius)?;
        if !(c.phi_cam.is_finite() && c.phi_cam >= 0.0) {
            return Err(cfg_err(
                "camera.phi_cam",
                format!("{} is negative", c.phi_cam),
            ));
        }
        if c.n_max == 0 || c.init_tries == 0 {
            return Err(cfg_err("camera.n_max", "tries must be at least 1"));
        }
        check_range("camera.height", c.height, 0.1)?;
        if c.pitch[0].is_nan() || c.pitch[1].is_nan() || c.pitch[0] >= c.pitch[1] {
            return Err(cfg_err(
                "camera.pitch",
                format!("{:?} is not a range", c.pitch),
            ));
        }
        if c.height[1] + c.radius >= self.room.height[0] {
            return Err(cfg_err(
                "camera.height",
                "the camera must fit under the lowest ceiling",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_roundtrip_through_toml() {
        let cfg = GenConfig::default();
        cfg.validate().unwrap();
        let s = cfg.to_toml_string().unwrap();
        assert_eq!(GenConfig::from_toml_str(&s).unwrap(), cfg);
        assert_eq!(GenConfig::from_toml_str("").unwrap(), cfg);
    }

    /// The renderer's settings and the room tries are checked with the
    /// rest, so no printed config is one `generate` refuses.
    #[test]
    fn render_settings_and_room_tries_are_validated() {
        let mut c = GenConfig::default();
        let e = c.set("render.supersample=0").unwrap_err().to_string();
        assert!(e.contains("render.supersample"), "{e}");
        let e = c.set("max_room_tries=0").unwrap_err().to_string();
        assert!(e.contains("max_room_tries"), "{e}");
        // Bounded: an impossible config must end (the default is 20).
        let e = c.set("max_room_tries=1000000000").unwrap_err().to_string();
        assert!(
            e.contains("max_room_tries") && e.contains("1..=1000"),
            "{e}"
        );
        // An image too large to allocate is refused, not an abort.
        for key in ["intrinsics.width", "intrinsics.height"] {
            for v in ["100000", "8"] {
                let e = c.set(&format!("{key}={v}")).unwrap_err().to_string();
                assert!(e.contains(key) && e.contains("16..=4096"), "{e}");
            }
        }
        let e = c.set("intrinsics.cx=1e6").unwrap_err().to_string();
        assert!(
            e.contains("intrinsics.cx") && e.contains("outside the image"),
            "{e}"
        );
    }

    #[test]
    fn partial_toml_and_set() {
        let cfg = GenConfig::from_toml_str("[motion]\nsigma = 0.3\n").unwrap();
        assert_eq!(cfg.motion.sigma, 0.3);
        assert_eq!(cfg.motion.n_max, 500);
        let mut c = GenConfig::default();
        c.set("camera.eps0=0.1").unwrap();
        c.set("placement.num_moving = [4, 4]").unwrap();
        c.set("intrinsics.width=640").unwrap();
        assert_eq!(c.camera.eps0, 0.1);
        assert_eq!(c.placement.num_moving, [4, 4]);
        assert_eq!(c.intrinsics.width, 640);
    }

    #[test]
    fn bad_values_name_the_field() {
        let e = GenConfig::from_toml_str("[motion]\nsigma = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("motion.sigma"), "{e}");
        let e = GenConfig::from_toml_str("[motion]\nsigmaa = 1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sigmaa"), "{e}");
        let mut c = GenConfig::default();
        let e = c.set("motion.nope=1").unwrap_err().to_string();
        assert!(e.contains("motion.nope"), "{e}");
        assert!(c.set("placement.num_moving=[6,9]").is_err());
        assert_eq!(c, GenConfig::default());
    }
}
