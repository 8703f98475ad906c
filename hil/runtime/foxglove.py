"""`hil export FILE.mcap --foxglove OUT.mcap`: a copy of a recording with JSON-encoded channels, which Foxglove
(and any MCAP tool) decodes without knowing msgpack.

Every valid message becomes a JSON object (header and body as recorded) on a channel with message encoding "json" and
a "jsonschema" schema per message type; the typed arrays of the wire format ({dtype '<f8', shape, data bytes}) become
nested JSON lists, `bin[]` items base64 strings, non-finite numbers null. A message that is not valid (the recorder
writes what was sent) goes, base64-encoded with the reason, to `<topic>/_invalid`. Metadata records are copied;
log time, publish time and sequence are kept.
"""
from __future__ import annotations

import base64
import copy
import json
import math
from pathlib import Path

import numpy as np

from hil.runtime import messages  # noqa: F401  (registers the runtime and public types)
from hil.runtime import wire

INVALID_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "hil.invalid",
    "description": "a recorded message that is not a valid hil message, as sent",
    "type": "object",
    "properties": {"error": {"type": "string", "description": "why it is not valid"},
                   "payload_base64": {"type": "string", "contentEncoding": "base64"}},
    "required": ["error", "payload_base64"],
}


def _number(f: wire.Field) -> dict:
    p = {"type": "number" if f.finite else ["number", "null"]}
    if f.lo is not None:
        p["minimum"] = f.lo
    if f.hi is not None:
        p["maximum"] = f.hi
    return p


def _array(shape, leaf: dict) -> dict:
    """Nested JSON arrays for a typed array of this shape (None: any number of dimensions)."""
    if shape is None:
        return {"type": "array"}
    s = leaf
    for d in reversed(shape):
        s = {"type": "array", "items": s} | ({"minItems": d, "maxItems": d} if d is not None else {})
    return s


def json_schema(mtype: str) -> dict:
    """The JSON schema of a message type as exported: wire.MessageType.json_schema with its typed arrays as nested
    lists and its bin[] items as base64 strings."""
    mt = wire.MESSAGE_TYPES[mtype]
    schema = copy.deepcopy(mt.json_schema())
    props = schema["properties"]["body"]["properties"]
    for name, f in mt.fields.items():
        doc = {"x-unit": f.unit} | ({"description": f.doc} if f.doc else {})
        if f.kind == "f64[]":
            props[name] = _array(f.shape, _number(f)) | {"x-shape": list(f.shape or ())} | doc
        elif f.kind == "bin[]":
            props[name] = {"type": "array", "items": {"type": "string", "contentEncoding": "base64"}} | doc
        elif f.kind == "f64":
            props[name] = _number(f) | doc
    return schema


def to_json(x):
    """A decoded message value as plain JSON: arrays as lists, bytes as base64, non-finite floats as None."""
    if isinstance(x, np.ndarray):
        return to_json(x.tolist())
    if isinstance(x, dict):
        return {str(k): to_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_json(v) for v in x]
    if isinstance(x, (bytes, bytearray)):
        return base64.b64encode(x).decode("ascii")
    if isinstance(x, np.generic):
        return to_json(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def message_json(msg: wire.Message) -> dict:
    return {"v": msg.v, "type": msg.type, "run": msg.run, "src": msg.src, "k": msg.k, "t_s": msg.t_s,
            "wall_ns": msg.wall_ns, "seq": msg.seq, "body": to_json(msg.body)}


def export(src: str | Path, dst: str | Path) -> dict:
    """Write the JSON copy of recording `src` to `dst`; return {"messages": n, "invalid": n, "channels": n}."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    import hil.nodes.controller  # noqa: F401  (registers controller_telemetry, as the recorder's process does)
    from hil.runtime import mcapio

    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: the output would overwrite the recording; fix: give another file")
    with mcapio._open(src) as f:
        reader = make_reader(f)
        dst.parent.mkdir(parents=True, exist_ok=True)
        counts = {"messages": 0, "invalid": 0, "channels": 0}
        with open(dst, "wb") as g:
            w = Writer(g, compression=CompressionType.ZSTD)
            w.start(profile="", library="hil-cosim (hil export --foxglove)")
            schemas: dict[str, int] = {}
            channels: dict[tuple[str, str], int] = {}

            def channel(topic: str, name: str, schema: dict) -> int:
                if name not in schemas:
                    schemas[name] = w.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
                if (topic, name) not in channels:
                    channels[(topic, name)] = w.register_channel(topic=topic, message_encoding="json",
                                                                 schema_id=schemas[name], metadata={"type": name})
                return channels[(topic, name)]

            for _, ch, m in reader.iter_messages(log_time_order=True):
                try:
                    msg = wire.decode(m.data)
                    cid = channel(ch.topic, msg.type, json_schema(msg.type))
                    data = message_json(msg)
                except wire.WireError as e:
                    cid = channel(ch.topic + "/_invalid", "hil.invalid", INVALID_SCHEMA)
                    data = {"error": str(e), "payload_base64": base64.b64encode(m.data).decode("ascii")}
                    counts["invalid"] += 1
                w.add_message(cid, m.log_time, json.dumps(data, allow_nan=False).encode(), m.publish_time, m.sequence)
                counts["messages"] += 1
            for rec in reader.iter_metadata():
                w.add_metadata(rec.name, dict(rec.metadata))
            w.finish()
    counts["channels"] = len(channels)
    return counts
