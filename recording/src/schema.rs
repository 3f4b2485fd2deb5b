//! The JSON Schema of a message type, generated from the type itself (schemars, from the same
//! fields and doc comments the wire layout has), so it cannot drift from what is written.

use schemars::JsonSchema;
use schemars::generate::SchemaSettings;
use serde_json::Value;

/// The JSON Schema (draft 2020-12) of `T`, as the bytes of an MCAP schema record. Nested types
/// are inlined (no `$ref`: some viewers do not follow them). JSON has no NaN or infinity and
/// serde_json writes them as `null`, which the messages use on purpose (the CBF value without
/// obstacles is NaN), so every number may also be `null`.
pub fn json_schema<T: JsonSchema>() -> Vec<u8> {
    let mut settings = SchemaSettings::draft2020_12();
    settings.inline_subschemas = true;
    let schema = settings.into_generator().into_root_schema_for::<T>();
    let mut value = schema.to_value();
    allow_null_numbers(&mut value);
    serde_json::to_vec(&value).expect("a JSON Schema serializes")
}

/// Every `"type": "number"` becomes `"type": ["number", "null"]`.
fn allow_null_numbers(value: &mut Value) {
    match value {
        Value::Object(map) => {
            if map.get("type") == Some(&Value::from("number")) {
                map.insert("type".into(), serde_json::json!(["number", "null"]));
            }
            map.values_mut().for_each(allow_null_numbers);
        }
        Value::Array(items) => items.iter_mut().for_each(allow_null_numbers),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use ipc_types::messages::{BodiesFrame, DaemonStatus, TorqueCommand};

    use super::*;

    fn schema_of<T: JsonSchema>() -> Value {
        serde_json::from_slice(&json_schema::<T>()).unwrap()
    }

    #[test]
    fn floats_may_be_null_and_integers_may_not() {
        let s = schema_of::<TorqueCommand>();
        let props = &s["properties"];
        assert_eq!(props["h"]["type"], serde_json::json!(["number", "null"]));
        assert_eq!(props["seq"]["type"], "integer");
        assert!(props.get("_pad").is_none(), "padding is not part of the message");
        let required: Vec<&str> =
            s["required"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        assert!(required.contains(&"tau_l") && required.contains(&"valid_until_ns"));
    }

    #[test]
    fn nested_types_are_inlined() {
        let text = String::from_utf8(json_schema::<BodiesFrame>()).unwrap();
        assert!(!text.contains("$ref"), "{text}");
        let s = schema_of::<DaemonStatus>();
        let reasons = &s["properties"]["rejected_by_reason"];
        assert_eq!(reasons["type"], "array");
        assert_eq!(reasons["minItems"], ipc_types::messages::REJECT_REASONS);
    }
}
