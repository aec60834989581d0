//! The JSON Schemas of recorded channels, derived from the recorded structs.
//!
//! A recorded struct is declared once, inside [`recorded!`](crate::schema): each field's name,
//! Rust type and doc comment are the struct's, and the same declaration gives the channel's
//! schema (the JSON type from the Rust type through [`FieldSchema`], the description from the
//! doc comment). A field therefore cannot be added, renamed or retyped without its schema
//! following, and Foxglove shows named, typed, described fields.
//!
//! [`object`] remains for schemas of values that are not such structs (the live view's
//! nested messages, tests).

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

/// The schema of a struct declared with [`recorded!`](crate::schema): titled after the last
/// part of its schema name (`teleop.Command` → `Command`), each description the field's doc
/// comment as plain text (lines joined, code marks dropped).
pub fn documented_object(schema_name: &str, fields: &[(&str, FieldType, &str)]) -> Value {
    let title = schema_name.rsplit('.').next().unwrap_or(schema_name);
    let described: Vec<(&str, FieldType, String)> = fields
        .iter()
        .map(|&(name, kind, doc)| (name, kind, doc.trim().replace('`', "")))
        .collect();
    let borrowed: Vec<(&str, FieldType, &str)> = described
        .iter()
        .map(|(name, kind, description)| (*name, *kind, description.as_str()))
        .collect();
    object(title, &borrowed)
}

/// A value that can be recorded: serialisable, `Copy` (so the real-time side pushes it without
/// allocating), with a schema and a schema name.
pub trait Recordable: serde::Serialize + Copy + Send + 'static {
    /// The schema's name (e.g. `teleop.Command`).
    const SCHEMA_NAME: &'static str;
    /// The JSON Schema of the serialised value.
    fn json_schema() -> Value;
}

/// A Rust type as the field of a recorded struct: the JSON type it serialises to.
pub trait FieldSchema {
    /// That JSON type.
    const FIELD_TYPE: FieldType;
}

impl FieldSchema for u64 {
    const FIELD_TYPE: FieldType = FieldType::Integer;
}

impl FieldSchema for u32 {
    const FIELD_TYPE: FieldType = FieldType::Integer;
}

impl FieldSchema for f64 {
    const FIELD_TYPE: FieldType = FieldType::Number;
}

impl FieldSchema for bool {
    const FIELD_TYPE: FieldType = FieldType::Boolean;
}

impl FieldSchema for &'static str {
    const FIELD_TYPE: FieldType = FieldType::String;
}

impl<const N: usize> FieldSchema for [f64; N] {
    const FIELD_TYPE: FieldType = FieldType::Numbers(N);
}

/// Declares a recorded struct and its [`Recordable`] schema from one field list:
///
/// ```text
/// recorded! {
///     /// What it is.
///     #[derive(Debug, Clone, Copy, Serialize)]
///     pub struct ThingRecord as "teleop.Thing" {
///         /// Its length, m.
///         pub length_m: f64,
///     }
/// }
/// ```
///
/// Every field needs a doc comment (it is the schema's description); `#[serde(...)]`
/// attributes that keep the field's name (`default`) may follow it, and the messages' tests
/// check that each schema names exactly the fields its value serialises to. Field types
/// implement [`FieldSchema`]. A struct may take one type parameter (`struct ThingOf<M> as
/// "teleop.Thing"`), for a field whose Rust type differs between the writing and the reading
/// side but not its JSON (a `&'static str` written, a `String` read back): every
/// [`FieldSchema`] parameter gives the same schema.
macro_rules! recorded {
    (
        $(#[$struct_attr:meta])*
        $vis:vis struct $name:ident $(<$param:ident>)? as $schema_name:literal {
            $(
                $(#[doc = $doc:literal])+
                $(#[serde($($field_serde:tt)*)])*
                $field_vis:vis $field:ident: $ty:ty,
            )*
        }
    ) => {
        $(#[$struct_attr])*
        $vis struct $name $(<$param>)? {
            $(
                $(#[doc = $doc])+
                $(#[serde($($field_serde)*)])*
                $field_vis $field: $ty,
            )*
        }

        impl $(<$param>)? $crate::schema::Recordable for $name $(<$param>)?
        $(where
            $param: $crate::schema::FieldSchema + serde::Serialize + Copy + Send + 'static,)?
        {
            const SCHEMA_NAME: &'static str = $schema_name;
            fn json_schema() -> serde_json::Value {
                $crate::schema::documented_object(
                    $schema_name,
                    &[$((
                        stringify!($field),
                        <$ty as $crate::schema::FieldSchema>::FIELD_TYPE,
                        concat!($($doc),+),
                    )),*],
                )
            }
        }
    };
}
pub(crate) use recorded;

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

    recorded! {
        /// A struct declared once.
        #[derive(Debug, Clone, Copy, serde::Serialize)]
        struct Declared as "test.Declared" {
            /// Its length, m (`L`, over two
            /// lines).
            length_m: f64,
            /// A count.
            #[serde(default)]
            n: u32,
            /// A vector.
            v_m: [f64; 2],
        }
    }

    #[test]
    fn a_recorded_struct_gives_its_schema_from_its_fields_and_their_docs() {
        let s = Declared::json_schema();
        assert_eq!(Declared::SCHEMA_NAME, "test.Declared");
        assert_eq!(s["title"], "Declared");
        assert_eq!(s["required"], json!(["length_m", "n", "v_m"]));
        assert_eq!(s["properties"]["length_m"]["type"], "number");
        assert_eq!(
            s["properties"]["length_m"]["description"],
            "Its length, m (L, over two lines)."
        );
        assert_eq!(s["properties"]["n"]["type"], "integer");
        assert_eq!(s["properties"]["v_m"]["minItems"], 2);
        let value = Declared {
            length_m: 1.0,
            n: 2,
            v_m: [0.0; 2],
        };
        assert_eq!(
            serde_json::to_value(value).unwrap(),
            json!({ "length_m": 1.0, "n": 2, "v_m": [0.0, 0.0] })
        );
    }
}
