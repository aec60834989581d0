//! Foxglove's well-known schemas (`foxglove.FrameTransforms`, `foxglove.SceneUpdate`,
//! `foxglove.Log`) in their JSON encoding, with JSON Schemas.
//!
//! Why JSON and not the SDK's protobuf types: the same bytes then go to the live view and into
//! a recording (this crate writes JSON channels), so a recorded session opens in Foxglove
//! with the same schemas and the same layout as the live one, and any client can check what
//! the view sends with a JSON parser. Foxglove and its forks recognise the well-known schemas by
//! name in any encoding. Field names follow Foxglove's schema reference; only the fields the
//! view fills are listed in the schemas, each required.

use serde_json::{json, Map, Value};
use teleop_kinematics::nalgebra::{Isometry3, UnitQuaternion, Vector3};

/// `foxglove.FrameTransforms`: transforms between named frames.
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// `foxglove.SceneUpdate`: entities of primitives in a frame.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// `foxglove.Log`: a log line with a level.
pub const LOG: &str = "foxglove.Log";

/// Levels of `foxglove.Log` (the schema's enum values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    /// Informational.
    Info = 2,
    /// A warning.
    Warning = 3,
    /// An error.
    Error = 4,
}

/// A `foxglove.Time` (`{sec, nsec}`) from nanoseconds.
pub fn time(t_ns: u64) -> Value {
    json!({ "sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000 })
}

/// A `foxglove.Vector3`.
pub fn vector3(v: &Vector3<f64>) -> Value {
    json!({ "x": v.x, "y": v.y, "z": v.z })
}

/// A `foxglove.Quaternion` (`x, y, z, w`).
pub fn quaternion(q: &UnitQuaternion<f64>) -> Value {
    json!({ "x": q.i, "y": q.j, "z": q.k, "w": q.w })
}

/// A `foxglove.Pose`.
pub fn pose(iso: &Isometry3<f64>) -> Value {
    json!({
        "position": vector3(&iso.translation.vector),
        "orientation": quaternion(&iso.rotation),
    })
}

/// A `foxglove.Color`, components in 0..1.
pub fn color(rgba: [f64; 4]) -> Value {
    json!({ "r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3] })
}

/// One `foxglove.FrameTransform`: `child` in `parent`.
pub fn frame_transform(t_ns: u64, parent: &str, child: &str, iso: &Isometry3<f64>) -> Value {
    json!({
        "timestamp": time(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": vector3(&iso.translation.vector),
        "rotation": quaternion(&iso.rotation),
    })
}

/// A `foxglove.Log` message.
pub fn log(t_ns: u64, level: LogLevel, name: &str, message: &str) -> Value {
    json!({
        "timestamp": time(t_ns),
        "level": level as u8,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    })
}

/// The primitives of one scene entity, each list possibly empty.
#[derive(Debug, Default, Clone)]
pub struct Primitives {
    /// `foxglove.ArrowPrimitive`s.
    pub arrows: Vec<Value>,
    /// `foxglove.CubePrimitive`s.
    pub cubes: Vec<Value>,
    /// `foxglove.SpherePrimitive`s.
    pub spheres: Vec<Value>,
    /// `foxglove.CylinderPrimitive`s.
    pub cylinders: Vec<Value>,
}

/// A `foxglove.SceneEntity` in `frame_id`, kept until replaced (`lifetime` 0) and moving with
/// its frame (`frame_locked`).
pub fn entity(t_ns: u64, frame_id: &str, id: &str, p: Primitives) -> Value {
    json!({
        "timestamp": time(t_ns),
        "frame_id": frame_id,
        "id": id,
        "lifetime": { "sec": 0, "nsec": 0 },
        "frame_locked": true,
        "metadata": [],
        "arrows": p.arrows,
        "cubes": p.cubes,
        "spheres": p.spheres,
        "cylinders": p.cylinders,
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    })
}

/// A `foxglove.SceneUpdate` that adds or replaces `entities`.
pub fn scene_update(entities: Vec<Value>) -> Value {
    json!({ "deletions": [], "entities": entities })
}

/// A box (`foxglove.CubePrimitive`) of full size `size_m`.
pub fn cube(pose_: &Isometry3<f64>, size_m: [f64; 3], rgba: [f64; 4]) -> Value {
    json!({
        "pose": pose(pose_),
        "size": { "x": size_m[0], "y": size_m[1], "z": size_m[2] },
        "color": color(rgba),
    })
}

/// A sphere (`foxglove.SpherePrimitive`) of diameter `diameter_m`.
pub fn sphere(pose_: &Isometry3<f64>, diameter_m: f64, rgba: [f64; 4]) -> Value {
    json!({
        "pose": pose(pose_),
        "size": { "x": diameter_m, "y": diameter_m, "z": diameter_m },
        "color": color(rgba),
    })
}

/// A cylinder (`foxglove.CylinderPrimitive`) along the z axis of `pose_`, centred on it.
pub fn cylinder(pose_: &Isometry3<f64>, diameter_m: f64, length_m: f64, rgba: [f64; 4]) -> Value {
    json!({
        "pose": pose(pose_),
        "size": { "x": diameter_m, "y": diameter_m, "z": length_m },
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": color(rgba),
    })
}

/// An arrow (`foxglove.ArrowPrimitive`) along the x axis of `pose_`, starting at its origin.
pub fn arrow(pose_: &Isometry3<f64>, length_m: f64, diameter_m: f64, rgba: [f64; 4]) -> Value {
    let head_m = (0.3 * length_m).min(0.04);
    json!({
        "pose": pose(pose_),
        "shaft_length": (length_m - head_m).max(0.0),
        "shaft_diameter": diameter_m,
        "head_length": head_m,
        "head_diameter": 2.0 * diameter_m,
        "color": color(rgba),
    })
}

// ---- JSON Schemas ----

fn number() -> Value {
    json!({ "type": "number" })
}

fn integer() -> Value {
    json!({ "type": "integer", "minimum": 0 })
}

fn string() -> Value {
    json!({ "type": "string" })
}

/// An object whose fields the view never fills (an empty list of them on every message).
/// `properties` is given, empty, since viewers walk it to learn the fields.
fn unlisted_object() -> Value {
    json!({ "type": "object", "properties": {} })
}

fn array_of(items: Value) -> Value {
    json!({ "type": "array", "items": items })
}

fn object(title: &str, fields: &[(&str, Value)]) -> Value {
    let mut props = Map::new();
    for (name, schema) in fields {
        props.insert((*name).to_owned(), schema.clone());
    }
    let required: Vec<Value> = fields.iter().map(|f| Value::String(f.0.into())).collect();
    json!({
        "title": title,
        "type": "object",
        "properties": props,
        "required": required,
    })
}

fn time_schema() -> Value {
    object("foxglove.Time", &[("sec", integer()), ("nsec", integer())])
}

fn vector3_schema() -> Value {
    object(
        "foxglove.Vector3",
        &[("x", number()), ("y", number()), ("z", number())],
    )
}

fn quaternion_schema() -> Value {
    object(
        "foxglove.Quaternion",
        &[
            ("x", number()),
            ("y", number()),
            ("z", number()),
            ("w", number()),
        ],
    )
}

fn pose_schema() -> Value {
    object(
        "foxglove.Pose",
        &[
            ("position", vector3_schema()),
            ("orientation", quaternion_schema()),
        ],
    )
}

fn color_schema() -> Value {
    object(
        "foxglove.Color",
        &[
            ("r", number()),
            ("g", number()),
            ("b", number()),
            ("a", number()),
        ],
    )
}

fn with_schema_header(mut v: Value) -> Value {
    if let Value::Object(m) = &mut v {
        m.insert(
            "$schema".into(),
            Value::String("https://json-schema.org/draft/2020-12/schema".into()),
        );
    }
    v
}

/// JSON Schema of `foxglove.FrameTransforms`.
pub fn frame_transforms_schema() -> Value {
    let transform = object(
        "foxglove.FrameTransform",
        &[
            ("timestamp", time_schema()),
            ("parent_frame_id", string()),
            ("child_frame_id", string()),
            ("translation", vector3_schema()),
            ("rotation", quaternion_schema()),
        ],
    );
    with_schema_header(object(
        FRAME_TRANSFORMS,
        &[("transforms", array_of(transform))],
    ))
}

/// JSON Schema of `foxglove.SceneUpdate` (entities of arrows, cubes, spheres and cylinders).
pub fn scene_update_schema() -> Value {
    let sized = |title: &str| {
        object(
            title,
            &[
                ("pose", pose_schema()),
                ("size", vector3_schema()),
                ("color", color_schema()),
            ],
        )
    };
    let cylinder = object(
        "foxglove.CylinderPrimitive",
        &[
            ("pose", pose_schema()),
            ("size", vector3_schema()),
            ("bottom_scale", number()),
            ("top_scale", number()),
            ("color", color_schema()),
        ],
    );
    let arrow = object(
        "foxglove.ArrowPrimitive",
        &[
            ("pose", pose_schema()),
            ("shaft_length", number()),
            ("shaft_diameter", number()),
            ("head_length", number()),
            ("head_diameter", number()),
            ("color", color_schema()),
        ],
    );
    let entity = object(
        "foxglove.SceneEntity",
        &[
            ("timestamp", time_schema()),
            ("frame_id", string()),
            ("id", string()),
            (
                "lifetime",
                object(
                    "foxglove.Duration",
                    &[("sec", integer()), ("nsec", integer())],
                ),
            ),
            ("frame_locked", json!({ "type": "boolean" })),
            ("metadata", array_of(unlisted_object())),
            ("arrows", array_of(arrow)),
            ("cubes", array_of(sized("foxglove.CubePrimitive"))),
            ("spheres", array_of(sized("foxglove.SpherePrimitive"))),
            ("cylinders", array_of(cylinder)),
            ("lines", array_of(unlisted_object())),
            ("triangles", array_of(unlisted_object())),
            ("texts", array_of(unlisted_object())),
            ("models", array_of(unlisted_object())),
        ],
    );
    let deletion = object(
        "foxglove.SceneEntityDeletion",
        &[
            ("timestamp", time_schema()),
            ("type", integer()),
            ("id", string()),
        ],
    );
    with_schema_header(object(
        SCENE_UPDATE,
        &[
            ("deletions", array_of(deletion)),
            ("entities", array_of(entity)),
        ],
    ))
}

/// JSON Schema of `foxglove.Log`.
pub fn log_schema() -> Value {
    with_schema_header(object(
        LOG,
        &[
            ("timestamp", time_schema()),
            ("level", integer()),
            ("message", string()),
            ("name", string()),
            ("file", string()),
            ("line", integer()),
        ],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Viewers learn a message's fields by walking `properties` of every object schema (one
    /// that lacked it made a Foxglove-based viewer refuse the whole scene channel).
    fn every_object_lists_its_properties(v: &Value, path: &str) {
        if v["type"] == "object" {
            assert!(v["properties"].is_object(), "{path}: no properties");
        }
        if let Value::Object(m) = v {
            for (k, sub) in m {
                every_object_lists_its_properties(sub, &format!("{path}.{k}"));
            }
        }
    }

    #[test]
    fn every_object_schema_has_properties() {
        for (name, s) in [
            ("transforms", frame_transforms_schema()),
            ("scene", scene_update_schema()),
            ("log", log_schema()),
        ] {
            every_object_lists_its_properties(&s, name);
        }
    }

    #[test]
    fn times_split_into_seconds_and_nanoseconds() {
        assert_eq!(time(3_000_000_007), json!({ "sec": 3, "nsec": 7 }));
    }

    #[test]
    fn every_field_of_a_transform_is_in_its_schema() {
        let t = frame_transform(1, "base", "left_s0", &Isometry3::identity());
        let s = frame_transforms_schema();
        let props = &s["properties"]["transforms"]["items"]["properties"];
        for k in t.as_object().unwrap().keys() {
            assert!(props.get(k).is_some(), "{k} not in the schema");
        }
        assert_eq!(s["title"], FRAME_TRANSFORMS);
    }

    #[test]
    fn every_field_of_an_entity_is_in_its_schema() {
        let e = entity(1, "base", "x", Primitives::default());
        let s = scene_update_schema();
        let props = &s["properties"]["entities"]["items"]["properties"];
        for k in e.as_object().unwrap().keys() {
            assert!(props.get(k).is_some(), "{k} not in the schema");
        }
        let l = log(1, LogLevel::Warning, "slave", "fault");
        assert_eq!(l["level"], 3);
        for k in l.as_object().unwrap().keys() {
            assert!(log_schema()["properties"].get(k).is_some(), "{k}");
        }
    }
}
