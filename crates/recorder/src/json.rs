//! skyframe's own messages that Foxglove has no well-known schema for, as
//! self-describing JSON channels: message encoding `json`, schema encoding
//! `jsonschema` (draft 2020-12), the schema stored in the file.
//!
//! Contract: pure conversions, no I/O. A message's JSON object has exactly
//! the fields its schema lists, named as the payload's fields, every one
//! required; integers stay integers (`u64` exactly, as JSON numbers), so
//! Foxglove plots them and any JSON reader decodes them without a skyframe
//! type. These channels are for people: replay never reads them.

use skyframe_msgs::NodeStatus;

/// Message encoding of the JSON channels.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of the JSON channels.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Schema name of [`NodeStatus`] messages.
pub const NODE_STATUS_SCHEMA_NAME: &str = "skyframe.NodeStatus";

/// The JSON schema of a [`NodeStatus`] message.
pub fn node_status_schema() -> serde_json::Value {
    let count = |description: &str| serde_json::json!({ "type": "integer", "minimum": 0, "description": description });
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": NODE_STATUS_SCHEMA_NAME,
        "description": "What a node beside the loop (perception or slam-lite) has done since it started; the counters only grow",
        "type": "object",
        "properties": {
            "t_ns": count("capture time of the newest frame the node took, ns on the loop clock (0: none yet)"),
            "frames_received": count("frames taken from the camera topic"),
            "results_published": count("results published, one per processed frame"),
            "frames_dropped": count("frames dropped unprocessed because a newer one arrived while the node was busy"),
            "frame_errors": count("frames that failed (bad size, OpenCV error)"),
        },
        "required": ["t_ns", "frames_received", "results_published", "frames_dropped", "frame_errors"],
        "additionalProperties": false,
    })
}

/// The JSON message of `status` (its serde form: the fields by name).
pub fn node_status_message(status: &NodeStatus) -> Result<Vec<u8>, serde_json::Error> {
    serde_json::to_vec(status)
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// The schema's property names, and its required names, sorted.
    fn schema_fields() -> (Vec<String>, Vec<String>) {
        let schema = node_status_schema();
        let mut properties: Vec<String> = schema["properties"]
            .as_object()
            .expect("properties")
            .keys()
            .cloned()
            .collect();
        let mut required: Vec<String> = schema["required"]
            .as_array()
            .expect("required")
            .iter()
            .map(|name| name.as_str().expect("name").to_string())
            .collect();
        properties.sort();
        required.sort();
        (properties, required)
    }

    #[test]
    fn the_schema_lists_every_field_and_requires_them_all() {
        let (properties, required) = schema_fields();
        assert_eq!(properties, required);
        assert_eq!(
            properties,
            [
                "frame_errors",
                "frames_dropped",
                "frames_received",
                "results_published",
                "t_ns"
            ]
        );
        assert_eq!(node_status_schema()["title"], NODE_STATUS_SCHEMA_NAME);
        assert_eq!(node_status_schema()["additionalProperties"], false);
    }

    proptest! {
        #[test]
        fn messages_hold_exactly_the_schema_fields_and_every_value(
            values in proptest::array::uniform5(any::<u64>())
        ) {
            let status = NodeStatus {
                t_ns: values[0],
                frames_received: values[1],
                results_published: values[2],
                frames_dropped: values[3],
                frame_errors: values[4],
            };
            let bytes = node_status_message(&status).expect("encode");
            let object: serde_json::Map<String, serde_json::Value> =
                serde_json::from_slice(&bytes).expect("a JSON object");
            let mut keys: Vec<&String> = object.keys().collect();
            keys.sort();
            let (properties, _) = schema_fields();
            prop_assert_eq!(keys, properties.iter().collect::<Vec<_>>());
            // Read back by name, independently of the serde derive.
            let field = |name: &str| object[name].as_u64();
            prop_assert_eq!(field("t_ns"), Some(values[0]));
            prop_assert_eq!(field("frames_received"), Some(values[1]));
            prop_assert_eq!(field("results_published"), Some(values[2]));
            prop_assert_eq!(field("frames_dropped"), Some(values[3]));
            prop_assert_eq!(field("frame_errors"), Some(values[4]));
        }
    }
}
