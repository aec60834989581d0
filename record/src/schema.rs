//! Small builders for the JSON Schemas of recorded channels.
//!
//! Each recorded type states its schema next to its definition, field by field, so that the
//! schema is reviewed with the type and Foxglove shows named, typed fields.

use serde_json::{json, Map, Value};

/// The JSON type of one field.
#[derive(Debug, Clone, Copy)]
pub enum FieldType {
    /// A number (integer or float).
    Number,
    /// An integer.
    Integer,
    /// `true` or `false`.
    Boolean,
    /// A string.
    String,
    /// An array of `n` numbers.
    Numbers(usize),
    /// A nested object with its own schema.
    Object(fn() -> Value),
}

fn field_schema(kind: FieldType, description: &str) -> Value {
    match kind {
        FieldType::Number => json!({ "type": "number", "description": description }),
        FieldType::Integer => json!({ "type": "integer", "description": description }),
        FieldType::Boolean => json!({ "type": "boolean", "description": description }),
        FieldType::String => json!({ "type": "string", "description": description }),
        FieldType::Numbers(n) => json!({
            "type": "array",
            "items": { "type": "number" },
            "minItems": n,
            "maxItems": n,
            "description": description,
        }),
        FieldType::Object(sub) => {
            let mut v = sub();
            if let Value::Object(m) = &mut v {
                m.insert("description".into(), Value::String(description.into()));
            }
            v
        }
    }
}

/// A JSON Schema object with the given fields, all required: `(name, type, description)`.
pub fn object(title: &str, fields: &[(&str, FieldType, &str)]) -> Value {
    let mut props = Map::new();
    for &(name, kind, description) in fields {
        props.insert(name.to_owned(), field_schema(kind, description));
    }
    let required: Vec<Value> = fields.iter().map(|f| Value::String(f.0.into())).collect();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": props,
        "required": required,
    })
}

/// A value that can be recorded: serialisable, `Copy` (so the real-time side pushes it without
/// allocating), with a schema and a schema name.
pub trait Recordable: serde::Serialize + Copy + Send + 'static {
    /// The schema's name (e.g. `teleop.Command`).
    const SCHEMA_NAME: &'static str;
    /// The JSON Schema of the serialised value.
    fn json_schema() -> Value;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn object_lists_fields_and_requires_them() {
        let s = object(
            "t",
            &[
                ("a_m", FieldType::Number, "a length"),
                ("v", FieldType::Numbers(3), "a vector"),
            ],
        );
        assert_eq!(s["properties"]["a_m"]["type"], "number");
        assert_eq!(s["properties"]["v"]["maxItems"], 3);
        assert_eq!(s["required"], json!(["a_m", "v"]));
    }
}
