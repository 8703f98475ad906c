"""Wire protocol: typed messages, msgpack-encoded, validated on decode.

Every message is one msgpack map (see docs/protocol.md):

    {"v": 1, "type": "turbine", "run": "kundur", "src": "emt", "k": 120, "t_s": 0.12,
     "wall_ns": 1765000000000000000, "seq": 17, "body": {"omega_r_pu": 1.01, ...}}

Bodies are maps of named fields. Each message type declares its fields with kind, unit and (for arrays) shape.
Arrays travel as typed binary: {"dtype": "<f8", "shape": [3, 20], "data": <bin, row-major>}; decoders also accept
(nested) lists of numbers. Decoding never raises anything but `WireError`, whose `reason` is one of REASONS.
"""
from __future__ import annotations

import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 1
HEADER_KEYS = ("v", "type", "run", "src", "k", "t_s", "wall_ns", "seq", "body")
# header ranges (inclusive), enforced by decode for every message type ('out_of_range'; a non-finite t_s: 'non_finite'):
# k a step index in [0, 2**53] (exact in a float64, so k * T_x and t_s agree), t_s >= 0 (simulated time starts at 0),
# wall_ns and seq in [0, 2**63 - 1] (int64, what every language's msgpack library reads)
K_MAX = 2 ** 53
NS_MAX = SEQ_MAX = 2 ** 63 - 1

# Every reason a decoder can give for dropping a message.
REASONS = (
    "not_msgpack",     # bytes are not one valid msgpack object
    "not_a_map",       # top level is not a map
    "version",         # "v" missing or not SCHEMA_VERSION
    "header",          # a header field is missing or has the wrong type
    "unknown_type",    # "type" is not a registered message type
    "wrong_type",      # a known type, but not the one expected on this key expression
    "wrong_run",       # "run" is not this run's id
    "missing_field",   # a required body field is absent
    "bad_type",        # a body field has the wrong kind (e.g. str where a number is required)
    "bad_shape",       # an array field has the wrong shape or a malformed array encoding
    "non_finite",      # NaN or infinity in a field that must be finite
    "out_of_range",    # a value outside the field's declared physical range
    "handler",         # valid on the wire, but the receiving node refused it (the log says why)
    "bad_step",        # a reply for a step not yet requested, or older than one already used (duplicate, late)
    "wrong_src",       # the header's src is not the node whose key it came on
)

log = logging.getLogger("hil.wire")


class WireError(ValueError):
    """A message that cannot be accepted; `reason` is one of REASONS, `detail` says which field and why."""

    def __init__(self, reason: str, detail: str = ""):
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class Field:
    """One body field. kind: f64 | i64 | str | bool | f64[] | bin[] (list of byte strings) | map; unit: SI/pu unit
    string ('' if none).

    shape: for f64[] fields, a tuple of ints or None (any length) per dimension.
    lo/hi: optional physical range (inclusive); decode rejects values outside it with 'out_of_range'.
    """

    kind: str
    unit: str = ""
    doc: str = ""
    shape: tuple | None = None
    optional: bool = False
    finite: bool = True
    lo: float | None = None
    hi: float | None = None


@dataclass(frozen=True)
class MessageType:
    """A named message type: its fields, and a doc line for docs/protocol.md."""

    name: str
    fields: dict[str, Field]
    doc: str = ""
    # sent every exchange between two loop nodes: on the bus under the verbatim chunk @x (hil/<run>/<node>/@x/<signal>,
    # which the wildcard subscriptions of the recorder and viewer do not match), recorded from the publisher's tap
    # batches (hil.runtime.bus, docs/protocol.md)
    exchange: bool = False
    # conditional requirements: a bool field -> the optional fields that must be present when it is true (e.g.
    # fdne_status: updated = true needs index, a and b); decode rejects the message with 'missing_field' otherwise
    requires: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self):
        for flag, need in self.requires.items():
            assert flag in self.fields and self.fields[flag].kind == "bool", (self.name, flag)
            assert all(n in self.fields for n in need), (self.name, need)

    def json_schema(self) -> dict:
        """JSON schema of the whole message (header + body), with units, for MCAP channels."""
        props = {}
        for name, f in self.fields.items():
            if f.kind == "f64[]":
                p = {"type": "object", "description": "typed array {dtype '<f8', shape, data}", "x-shape": list(f.shape or ())}
            elif f.kind == "bin[]":
                p = {"type": "array", "items": {"type": "string", "contentEncoding": "binary"}}
            elif f.kind == "map":
                p = {"type": "object"}
            else:
                p = {"type": {"f64": "number", "i64": "integer", "str": "string", "bool": "boolean"}[f.kind]}
            p["x-unit"] = f.unit
            if f.doc:
                p["description"] = f.doc
            if f.lo is not None:
                p["minimum"] = f.lo
            if f.hi is not None:
                p["maximum"] = f.hi
            props[name] = p
        required = [n for n, f in self.fields.items() if not f.optional]
        body = {"type": "object", "properties": props, "required": required}
        if self.requires:   # JSON Schema if/then: the fields a true flag needs
            body["allOf"] = [{"if": {"properties": {flag: {"const": True}}, "required": [flag]},
                              "then": {"required": list(need)},
                              "description": f"{flag} = true requires {', '.join(need)}"}
                             for flag, need in self.requires.items()]
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.name,
            "description": self.doc,
            "type": "object",
            "properties": {
                "v": {"const": SCHEMA_VERSION},
                "type": {"const": self.name},
                "run": {"type": "string"},
                "src": {"type": "string"},
                "k": {"type": "integer", "minimum": 0, "maximum": K_MAX, "description": "exchange step index"},
                "t_s": {"type": "number", "minimum": 0, "x-unit": "s", "description": "simulated time"},
                "wall_ns": {"type": "integer", "minimum": 0, "maximum": NS_MAX, "x-unit": "ns",
                            "description": "publisher wall clock (Unix epoch)"},
                "seq": {"type": "integer", "minimum": 0, "maximum": SEQ_MAX,
                        "description": "per-publisher sequence number"},
                "body": body,
            },
            "required": list(HEADER_KEYS),
        }


MESSAGE_TYPES: dict[str, MessageType] = {}


def register(mt: MessageType) -> MessageType:
    """Add a message type to the registry (idempotent for an identical definition)."""
    old = MESSAGE_TYPES.get(mt.name)
    if old is not None and old != mt:
        raise ValueError(f"message type {mt.name!r} registered twice with different fields")
    MESSAGE_TYPES[mt.name] = mt
    return mt


@dataclass
class Message:
    """A decoded (or to-be-encoded) message: header fields plus a body dict of named values."""

    type: str
    body: dict[str, Any]
    run: str = ""
    src: str = ""
    k: int = 0
    t_s: float = 0.0
    wall_ns: int = 0
    seq: int = 0
    v: int = SCHEMA_VERSION


def _pack_array(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dtype": "<f8", "shape": list(a.shape), "data": a.tobytes()}


def _default(obj):
    if isinstance(obj, np.ndarray):
        return _pack_array(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


def encode(msg: Message) -> bytes:
    """Encode a message (no validation: senders are trusted to use the declared fields; receivers validate)."""
    return encode_parts(msg.type, msg.body, msg.run, msg.src, msg.k, msg.t_s, msg.wall_ns, msg.seq, msg.v)


_packer = threading.local()


def encode_parts(mtype: str, body: dict, run: str, src: str, k: int, t_s: float, wall_ns: int, seq: int,
                 v: int = SCHEMA_VERSION) -> bytes:
    """encode() without building a Message first (the publishers' path); same bytes."""
    pk = getattr(_packer, "p", None)
    if pk is None:
        pk = _packer.p = msgpack.Packer(default=_default, use_bin_type=True)
    return pk.pack({"v": v, "type": mtype, "run": run, "src": src, "k": int(k), "t_s": float(t_s),
                    "wall_ns": int(wall_ns), "seq": int(seq), "body": body})


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


# msgpack decodes to exactly these types (never subclasses), so exact type tests are the same checks, cheaper
_NUM = (int, float)


_F8 = np.dtype("<f8")
_LITTLE = sys.byteorder == "little"   # then '<f8' bytes read as C doubles directly (the small arrays' finite check)


def _decode_array(name: str, raw, f: Field) -> np.ndarray:
    if type(raw) is dict:
        shape, data = raw.get("shape"), raw.get("data")
        if raw.get("dtype") != "<f8" or type(shape) is not list or type(data) is not bytes or len(shape) > 4:
            if type(shape) is list and len(shape) > 4:
                raise WireError("bad_shape", f"{name}: bad shape {shape!r}")
            raise WireError("bad_shape", f"{name}: array map needs dtype '<f8', shape list and data bytes")
        n = 1
        for d in shape:
            if type(d) is not int or not 0 <= d < 1 << 24:
                raise WireError("bad_shape", f"{name}: bad shape {shape!r}")
            n *= d
        if len(data) != 8 * n:
            raise WireError("bad_shape", f"{name}: {len(data)} data bytes for shape {shape}")
        if f.finite and n <= 64 and _LITTLE:   # the common small message: checked before numpy sees it
            if not all(map(math.isfinite, memoryview(data).cast("d"))):
                raise WireError("non_finite", f"{name}: NaN or infinity in array")
            finite_done = True
        else:
            finite_done = False
        arr = np.frombuffer(data, dtype=_F8).reshape(shape).copy()
    elif isinstance(raw, list):
        try:
            arr = np.array(raw, dtype=np.float64)
        except (ValueError, TypeError) as e:
            raise WireError("bad_shape", f"{name}: list is not a rectangular array of numbers ({e})") from None
        if arr.dtype != np.float64 or any(isinstance(x, (bool, str, bytes)) for x in _flatten(raw)):
            raise WireError("bad_type", f"{name}: list holds non-numbers")
        finite_done = False
    else:
        raise WireError("bad_type", f"{name}: expected an array, got {type(raw).__name__}")
    fs = f.shape
    if fs is not None:
        ash = arr.shape
        ok = len(ash) == len(fs)
        if ok:
            for s, a in zip(fs, ash):
                if s is not None and s != a:
                    ok = False
                    break
        if not ok:
            raise WireError("bad_shape", f"{name}: shape {arr.shape} does not match {f.shape}")
    if f.finite and not finite_done and not (all(map(math.isfinite, arr.ravel().tolist())) if arr.size <= 64
                                             else np.isfinite(arr).all()):
        raise WireError("non_finite", f"{name}: NaN or infinity in array")   # (small arrays: cheaper in Python)
    return arr


def _flatten(x):
    if isinstance(x, list):
        for y in x:
            yield from _flatten(y)
    else:
        yield x


def _check_value(name: str, raw, f: Field):
    k = f.kind
    if k == "f64":
        if type(raw) not in _NUM:
            raise WireError("bad_type", f"{name}: expected a number, got {type(raw).__name__}")
        v = float(raw)
        if f.finite and not math.isfinite(v):
            raise WireError("non_finite", f"{name} = {v}")
    elif k == "i64":
        if type(raw) is not int:
            raise WireError("bad_type", f"{name}: expected an integer, got {type(raw).__name__}")
        v = raw
    elif k == "str":
        if not isinstance(raw, str):
            raise WireError("bad_type", f"{name}: expected a string, got {type(raw).__name__}")
        return raw
    elif k == "bool":
        if not isinstance(raw, bool):
            raise WireError("bad_type", f"{name}: expected a boolean, got {type(raw).__name__}")
        return raw
    elif k == "f64[]":
        return _decode_array(name, raw, f)
    elif k == "bin[]":
        if type(raw) is not list or not all(type(x) is bytes for x in raw):
            raise WireError("bad_type", f"{name}: expected a list of byte strings")
        return raw
    elif k == "map":
        if not isinstance(raw, dict) or not all(isinstance(kk, str) for kk in raw):
            raise WireError("bad_type", f"{name}: expected a map with string keys")
        return raw
    else:  # pragma: no cover - a programming error in a MessageType
        raise AssertionError(k)
    if (f.lo is not None and v < f.lo) or (f.hi is not None and v > f.hi):
        raise WireError("out_of_range", f"{name} = {v} outside [{f.lo}, {f.hi}] {f.unit}")
    return v


def _header_error(mtype, mrun, src, k, t_s, wall_ns, seq, raw_body):
    """Raise the WireError that names what is wrong with a header that failed decode's check."""
    for key, ok in (("type", type(mtype) is str), ("run", type(mrun) is str), ("src", type(src) is str),
                    ("k", type(k) is int), ("t_s", type(t_s) in _NUM), ("wall_ns", type(wall_ns) is int),
                    ("seq", type(seq) is int), ("body", type(raw_body) is dict)):
        if not ok:
            raise WireError("header", f"{key} missing or of the wrong type")
    if not math.isfinite(t_s):
        raise WireError("non_finite", f"t_s = {t_s}")
    for name, x, hi in (("k", k, K_MAX), ("t_s", t_s, math.inf), ("wall_ns", wall_ns, NS_MAX), ("seq", seq, SEQ_MAX)):
        if not 0 <= x <= hi:
            raise WireError("out_of_range", f"header {name} = {x!r} outside [0, {hi}]")
    raise AssertionError("header check")   # pragma: no cover - decode's check and this one disagree


def decode(payload: bytes, expect_type: str | None = None, run: str | None = None) -> Message:
    """Decode and validate one message; raise WireError with a reason from REASONS on anything wrong.

    Unknown body fields are ignored (forward compatible within one schema version)."""
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as e:  # msgpack raises several unrelated exception types
        raise WireError("not_msgpack", type(e).__name__) from None
    if not isinstance(obj, dict):
        raise WireError("not_a_map", type(obj).__name__)
    g = obj.get
    v = g("v")
    if v != SCHEMA_VERSION or type(v) is not int:
        raise WireError("version", f"v={v!r}, this build speaks v={SCHEMA_VERSION}")
    mtype, mrun, src, k, t_s, wall_ns, seq, raw_body = (g("type"), g("run"), g("src"), g("k"), g("t_s"), g("wall_ns"),
                                                       g("seq"), g("body"))
    # the common case in one expression; the loops below only name what is wrong
    if not (type(mtype) is str and type(mrun) is str and type(src) is str and type(k) is int and type(t_s) in _NUM
            and type(wall_ns) is int and type(seq) is int and type(raw_body) is dict and math.isfinite(t_s)
            and 0 <= k <= K_MAX and t_s >= 0 and 0 <= wall_ns <= NS_MAX and 0 <= seq <= SEQ_MAX):
        _header_error(mtype, mrun, src, k, t_s, wall_ns, seq, raw_body)
    mt = MESSAGE_TYPES.get(mtype)
    if mt is None:
        raise WireError("unknown_type", repr(mtype)[:60])
    if expect_type is not None and mtype != expect_type:
        raise WireError("wrong_type", f"got {mtype!r}, expected {expect_type!r}")
    if run is not None and mrun != run:
        raise WireError("wrong_run", f"run {mrun!r}, this run is {run!r}")
    body = {}
    for name, f in mt.fields.items():
        if name not in raw_body:
            if f.optional:
                continue
            raise WireError("missing_field", f"{mt.name}.{name}")
        body[name] = _check_value(name, raw_body[name], f)
    for flag, need in mt.requires.items():
        if body.get(flag) is True:
            for name in need:
                if name not in body:
                    raise WireError("missing_field", f"{mt.name}.{name} (required when {flag} is true)")
    return Message(type=mtype, body=body, run=mrun, src=src, k=k, t_s=float(t_s), wall_ns=wall_ns, seq=seq, v=v)


def decode_unchecked(payload: bytes) -> Message:
    """Decode a message of a type this process does not know (reading recordings): header checked, body as sent,
    typed arrays turned into numpy arrays."""
    obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    body = {k: (_decode_array(k, v, Field("f64[]", finite=False)) if isinstance(v, dict) and "dtype" in v else v)
            for k, v in obj["body"].items()}
    return Message(type=obj["type"], body=body, run=obj["run"], src=obj["src"], k=obj["k"], t_s=float(obj["t_s"]),
                   wall_ns=obj["wall_ns"], seq=obj["seq"], v=obj["v"])


@dataclass
class RejectCounter:
    """Counts dropped messages per reason and logs once per reason per second (never raises)."""

    node: str = ""
    counts: dict[str, int] = field(default_factory=dict)
    _last_log: dict[str, float] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def reject(self, err: WireError, key: str = "") -> None:
        with self._lock:
            self.counts[err.reason] = self.counts.get(err.reason, 0) + 1
            now = time.monotonic()
            if now - self._last_log.get(err.reason, -1e9) >= 1.0:
                self._last_log[err.reason] = now
                log.warning("%s: dropped message on %s (%s); %d so far for this reason",
                            self.node, key or "?", err, self.counts[err.reason])

    def total(self) -> int:
        return sum(self.counts.values())
