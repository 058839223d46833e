#!/usr/bin/env python3
"""An independent reader of skyframe recordings (Python's `mcap` package).

Usage: mcap_reader.py FILE.mcap

Prints one JSON object: the file's metadata names, and for each channel its
schema name and encoding, message encoding and message count (from the
summary), plus a few decoded fields. Every message of a protobuf channel is
decoded with the schema stored in the file; every message of a JSON channel
is parsed and checked against the JSON schema stored in the file (the
subset skyframe's schemas use: an object whose required fields are all
there, no others, each an integer or string as declared, integers within
their minimum). For a JSON channel `fields` holds its last message, whether
every integer field was non-decreasing from message to message, and whether
the log times were. Exits 1 if the file cannot be read, a message fails to
decode or to match its schema, or a channel's decoded count disagrees with
the summary. tests/runtime_recording.rs runs it.
"""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


class SchemaMismatch(Exception):
    pass


def check_json(schema: dict, value) -> None:
    """Raises SchemaMismatch unless `value` matches `schema` (the subset above)."""
    if schema.get("type") != "object" or not isinstance(value, dict):
        raise SchemaMismatch(f"expected an object, got {value!r}")
    properties = schema.get("properties", {})
    for name in schema.get("required", []):
        if name not in value:
            raise SchemaMismatch(f"required field {name!r} missing from {value!r}")
    for name, field in value.items():
        if name not in properties:
            if schema.get("additionalProperties", True) is False:
                raise SchemaMismatch(f"field {name!r} is not in the schema")
            continue
        declared = properties[name].get("type")
        if declared == "integer":
            # bool is an int in Python but not an integer in JSON.
            if isinstance(field, bool) or not isinstance(field, int):
                raise SchemaMismatch(f"field {name!r} = {field!r} is not an integer")
            minimum = properties[name].get("minimum")
            if minimum is not None and field < minimum:
                raise SchemaMismatch(f"field {name!r} = {field} is below {minimum}")
        elif declared == "string" and not isinstance(field, str):
            raise SchemaMismatch(f"field {name!r} = {field!r} is not a string")


def protobuf_fields(schema_name: str, decoded) -> dict:
    if schema_name == "foxglove.CompressedImage":
        return {"format": decoded.format, "jpeg": bytes(decoded.data[:2]).hex()}
    if schema_name == "foxglove.FrameTransforms":
        return {"frames": [[t.parent_frame_id, t.child_frame_id] for t in decoded.transforms]}
    if schema_name == "foxglove.Log":
        return {"message": decoded.message}
    if schema_name == "foxglove.ImageAnnotations":
        return {"points": len(decoded.points), "texts": len(decoded.texts)}
    if schema_name == "foxglove.SceneUpdate":
        return {"entities": [e.id for e in decoded.entities]}
    return {}


def main(path: str) -> int:
    channels = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            print("no summary section", file=sys.stderr)
            return 1
        metadata = sorted(record.name for record in reader.iter_metadata())
        decoded_counts = {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            channels[channel.topic] = {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "encoding": channel.message_encoding,
                "count": summary.statistics.channel_message_counts.get(channel.id, 0),
                "fields": {},
            }

        protobuf_topics = [c.topic for c in summary.channels.values() if c.message_encoding == "protobuf"]
        for schema, channel, _message, decoded in reader.iter_decoded_messages(topics=protobuf_topics):
            decoded_counts[channel.topic] = decoded_counts.get(channel.topic, 0) + 1
            if decoded_counts[channel.topic] == 1:
                channels[channel.topic]["fields"] = protobuf_fields(schema.name, decoded)

        json_topics = [c.topic for c in summary.channels.values() if c.message_encoding == "json"]
        previous = {}
        for schema, channel, message in reader.iter_messages(topics=json_topics, log_time_order=False):
            if schema is None or schema.encoding != "jsonschema":
                print(f"{channel.topic}: a JSON channel without a JSON schema", file=sys.stderr)
                return 1
            value = json.loads(message.data)
            try:
                check_json(json.loads(schema.data), value)
            except SchemaMismatch as error:
                print(f"{channel.topic} message {message.sequence}: {error}", file=sys.stderr)
                return 1
            decoded_counts[channel.topic] = decoded_counts.get(channel.topic, 0) + 1
            fields = channels[channel.topic]["fields"]
            fields.setdefault("counters_nondecreasing", True)
            fields.setdefault("log_times_increasing", True)
            if channel.topic in previous:
                last_value, last_log_time = previous[channel.topic]
                if any(isinstance(v, int) and v < last_value.get(k, v) for k, v in value.items()):
                    fields["counters_nondecreasing"] = False
                if message.log_time <= last_log_time:
                    fields["log_times_increasing"] = False
            previous[channel.topic] = (value, message.log_time)
            fields["last"] = value

        for topic, count in decoded_counts.items():
            if count != channels[topic]["count"]:
                print(f"{topic}: decoded {count} messages, the summary counts {channels[topic]['count']}", file=sys.stderr)
                return 1
    print(json.dumps({"metadata": metadata, "channels": channels}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
