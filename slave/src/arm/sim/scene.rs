//! The simulated world around the arm: a floor and boxes (tables, obstacles, walls).
//!
//! Scenes are TOML so that an experiment can put a table where the operator will push into it
//! and feel the tracking error grow. Everything is static; every shape is a box because a
//! table, a wall and a crate are all boxes to a contact solver.

use serde::{Deserialize, Serialize};

/// Errors of a scene description.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// The TOML did not parse into the scene schema.
    #[error("scene does not parse: {source}")]
    Parse {
        /// The parser's message (names the field and line).
        #[from]
        source: toml::de::Error,
    },
    /// A box has a non-positive or non-finite size, or a non-finite position.
    #[error("scene object `{name}`: {field} is invalid ({value})")]
    Invalid {
        /// The object's name.
        name: String,
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// What a box stands for (only used for names in logs and for defaults in examples).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectKind {
    /// A table top.
    Table,
    /// A box standing somewhere.
    Box,
    /// A wall.
    Wall,
}

/// One static box, in the Baxter `base` frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneObject {
    /// Name for logs.
    pub name: String,
    /// What it stands for.
    pub kind: ObjectKind,
    /// Centre of the box, metres.
    pub center_m: [f64; 3],
    /// Half extents along x, y, z, metres.
    pub half_extents_m: [f64; 3],
    /// Rotation about z, radians.
    #[serde(default)]
    pub yaw_rad: f64,
    /// Coulomb friction coefficient.
    #[serde(default = "default_friction")]
    pub friction: f64,
}

fn default_friction() -> f64 {
    0.6
}

/// The floor: an infinite plane at a height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Floor {
    /// Height of the floor surface in the Baxter `base` frame (the base sits on a pedestal).
    pub height_m: f64,
}

/// A scene: optional floor and any number of boxes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// The floor, if any.
    #[serde(default)]
    pub floor: Option<Floor>,
    /// Static boxes.
    #[serde(default, rename = "object")]
    pub objects: Vec<SceneObject>,
}

/// Height of the floor below Baxter's `base` frame (the pedestal), metres.
pub const DEFAULT_FLOOR_HEIGHT_M: f64 = -0.93;

/// Height of the default table's top surface in the `base` frame, metres.
pub const DEFAULT_TABLE_TOP_M: f64 = 0.0;

impl Default for Scene {
    /// A floor and a table in front of the robot whose top is level with the `base` frame,
    /// about 0.2 m below the end effector in the neutral pose, within reach of both arms.
    fn default() -> Self {
        let thickness = 0.05;
        Self {
            floor: Some(Floor {
                height_m: DEFAULT_FLOOR_HEIGHT_M,
            }),
            objects: vec![SceneObject {
                name: "table".into(),
                kind: ObjectKind::Table,
                center_m: [0.75, 0.0, DEFAULT_TABLE_TOP_M - thickness],
                half_extents_m: [0.35, 1.2, thickness],
                yaw_rad: 0.0,
                friction: 0.6,
            }],
        }
    }
}

impl Scene {
    /// An empty world: no floor, no objects (free space tests).
    pub fn empty() -> Self {
        Self {
            floor: None,
            objects: Vec::new(),
        }
    }

    /// The scene as the 3-D view draws it (the live view, and the slave's recording).
    pub fn world(&self) -> teleop_record::foxglove::World {
        teleop_record::foxglove::World {
            floor_height_m: self.floor.map(|f| f.height_m),
            boxes: self
                .objects
                .iter()
                .map(|o| teleop_record::foxglove::WorldBox {
                    center_m: o.center_m,
                    half_extents_m: o.half_extents_m,
                    yaw_rad: o.yaw_rad,
                    table: o.kind == ObjectKind::Table,
                })
                .collect(),
        }
    }

    /// Parses and validates a scene file.
    pub fn from_toml(text: &str) -> Result<Self, SceneError> {
        let scene: Scene = toml::from_str(text)?;
        scene.validate()?;
        Ok(scene)
    }

    /// Checks sizes and positions.
    pub fn validate(&self) -> Result<(), SceneError> {
        if let Some(f) = self.floor {
            if !f.height_m.is_finite() {
                return Err(SceneError::Invalid {
                    name: "floor".into(),
                    field: "height_m",
                    value: f.height_m,
                });
            }
        }
        for o in &self.objects {
            let bad = |field: &'static str, value: f64| SceneError::Invalid {
                name: o.name.clone(),
                field,
                value,
            };
            for v in o.center_m {
                if !v.is_finite() {
                    return Err(bad("center_m", v));
                }
            }
            for v in o.half_extents_m {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad("half_extents_m", v));
                }
            }
            if !o.yaw_rad.is_finite() {
                return Err(bad("yaw_rad", o.yaw_rad));
            }
            if !(o.friction.is_finite() && o.friction >= 0.0) {
                return Err(bad("friction", o.friction));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_scene_round_trips_through_toml() {
        let text = toml::to_string(&Scene::default()).unwrap();
        assert_eq!(Scene::from_toml(&text).unwrap(), Scene::default());
    }

    #[test]
    fn negative_size_names_the_object() {
        let text = "[[object]]\nname = \"crate\"\nkind = \"box\"\ncenter_m = [0.5, 0.0, 0.0]\nhalf_extents_m = [0.1, -0.1, 0.1]\n";
        let err = Scene::from_toml(text).unwrap_err().to_string();
        assert!(
            err.contains("crate") && err.contains("half_extents_m"),
            "{err}"
        );
    }

    #[test]
    fn unknown_kind_is_rejected() {
        let text = "[[object]]\nname = \"x\"\nkind = \"sofa\"\ncenter_m = [0.5, 0.0, 0.0]\nhalf_extents_m = [0.1, 0.1, 0.1]\n";
        assert!(Scene::from_toml(text).is_err());
    }
}
