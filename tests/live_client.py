#!/usr/bin/env python3
"""An independent Foxglove WebSocket client (Python's `websockets`) for
skyframe's live view. It speaks the `foxglove.websocket.v1` messages (JSON
`advertise`/`subscribe`, binary message data: opcode 1, u32 subscription id,
u64 log time, payload) under the subprotocol name the `foxglove` crate's
server negotiates, `foxglove.sdk.v1`.

Usage: live_client.py ws://HOST:PORT RECORDING.mcap TOPIC...

Connects, waits for the server to advertise every TOPIC, subscribes to them
and reads message data until the server closes the connection. Each message
is decoded with the protobuf schema the server advertised (a
FileDescriptorSet, base64) and compared with the recording: the recording
(read with Python's `mcap` package, decoded with the schema stored in the
file) must hold a message on the same topic at the same log time that
decodes to an equal message. Prints one JSON object:
  {"channels": {topic: {"schema": .., "encoding": ..}},
   "topics": {topic: {"received": n, "matched": n, "mismatched": [log times],
                      "facts": [...]}}}
where the facts are, per message: for foxglove.CompressedImage its format,
frame id and the JPEG's size from its SOF marker; for
foxglove.FrameTransforms the parent/child frame ids; for
foxglove.ImageAnnotations the counts of points, circles and texts.
tests/live_view.rs runs it.
"""
import asyncio
import base64
import json
import struct
import sys

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def message_class(schema_name: str, schema_b64: str):
    """The protobuf class of `schema_name` from a base64 FileDescriptorSet."""
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64)).file
    pool = descriptor_pool.DescriptorPool()
    pending = list(files)
    added = set()
    while pending:
        ready = [f for f in pending if all(d in added for d in f.dependency)]
        if not ready:
            raise ValueError(f"unresolvable dependencies in the {schema_name} schema")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def jpeg_size(data: bytes):
    """(width, height) from a JPEG's first SOF marker."""
    if data[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG")
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise ValueError(f"bad JPEG marker at {i}")
        marker = data[i + 1]
        length = struct.unpack(">H", data[i + 2 : i + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2):
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return [width, height]
        i += 2 + length
    raise ValueError("JPEG without SOF")


def facts(schema_name: str, decoded):
    if schema_name == "foxglove.CompressedImage":
        return {
            "format": decoded.format,
            "frame_id": decoded.frame_id,
            "size_px": jpeg_size(bytes(decoded.data)),
        }
    if schema_name == "foxglove.FrameTransforms":
        return {"frames": [[t.parent_frame_id, t.child_frame_id] for t in decoded.transforms]}
    if schema_name == "foxglove.ImageAnnotations":
        return {
            "points": len(decoded.points),
            "circles": len(decoded.circles),
            "texts": len(decoded.texts),
        }
    return {}


def recorded_messages(path: str, topics):
    """{(topic, log_time): [decoded message, ...]} of the recording."""
    by_key = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            by_key.setdefault((channel.topic, message.log_time), []).append(decoded)
    return by_key


async def watch(url: str, topics):
    channels = {}
    received = []
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        subscribed = {}
        async for frame in ws:
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "advertise":
                    for channel in op["channels"]:
                        channels[channel["topic"]] = channel
                    if not subscribed and all(t in channels for t in topics):
                        subscriptions = []
                        for sub_id, topic in enumerate(topics, start=1):
                            subscribed[sub_id] = topic
                            subscriptions.append({"id": sub_id, "channelId": channels[topic]["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub_id, log_time = struct.unpack("<IQ", frame[1:13])
            received.append((subscribed[sub_id], log_time, bytes(frame[13:])))
    return channels, received


def main() -> int:
    url, recording, *topics = sys.argv[1:]
    channels, received = asyncio.run(watch(url, topics))
    classes = {
        t: message_class(channels[t]["schemaName"], channels[t]["schema"]) for t in topics
    }
    recorded = recorded_messages(recording, topics)
    report = {
        "channels": {
            t: {"schema": channels[t]["schemaName"], "encoding": channels[t]["encoding"]}
            for t in topics
        },
        "topics": {t: {"received": 0, "matched": 0, "mismatched": [], "facts": []} for t in topics},
    }
    for topic, log_time, payload in received:
        entry = report["topics"][topic]
        decoded = classes[topic].FromString(payload)
        entry["received"] += 1
        candidates = recorded.get((topic, log_time), [])
        if any(c.SerializeToString(deterministic=True) == decoded.SerializeToString(deterministic=True) for c in candidates):
            entry["matched"] += 1
        else:
            entry["mismatched"].append(log_time)
        entry["facts"].append(facts(channels[topic]["schemaName"], decoded))
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
