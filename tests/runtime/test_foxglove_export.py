"""`hil export FILE.mcap --foxglove OUT.mcap`: JSON channels with a JSON schema each, read back with the mcap library."""
import base64
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
from mcap.reader import make_reader

import hil.nodes.controller  # noqa: F401  (registers controller_telemetry, as the recorder's process does)
from hil.runtime import mcapio, wire
from hil.runtime.recorder import McapRecorder

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "runtime" / "data" / "turbine_str.mcap"


def _value(f: wire.Field):
    """A valid value of a field (arrays of its shape, None dimensions 2)."""
    lo = f.lo if f.lo is not None else 0.0
    x = lo if f.hi is None else (lo + f.hi) / 2
    if f.kind == "f64":
        return float(x)
    if f.kind == "f64[]":
        return np.full([d or 2 for d in f.shape or (3,)], float(x))
    return {"i64": int(x), "str": "a", "bool": False, "map": {"x": 1}, "bin[]": [b"\x00\xff"]}[f.kind]


def _export(src, out):
    r = subprocess.run([sys.executable, "-m", "hil", "export", str(src), "--foxglove", str(out)], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def _read_back(path):
    """(topic, schema name, schema, message encoding, JSON object) of every message."""
    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert schema is not None and schema.encoding == "jsonschema"
            out.append((channel.topic, schema.name, json.loads(schema.data), channel.message_encoding,
                        json.loads(message.data)))
    return out


def _check(rows):
    for topic, _, schema, enc, obj in rows:
        assert enc == "json"
        jsonschema.Draft202012Validator.check_schema(schema)
        jsonschema.validate(obj, schema)


def _types_of_hil() -> set[str]:
    """The message types `hil export` knows: those hil registers (not the test fixtures' that other tests of the
    same pytest process may have registered)."""
    code = ("import json, nodes.controller; from hil.runtime import messages, wire; "
            "print(json.dumps(sorted(wire.MESSAGE_TYPES)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    return set(json.loads(r.stdout))


def test_every_message_type_exports_as_json_valid_against_its_schema(tmp_path):
    src = tmp_path / "all.mcap"
    rec = McapRecorder(src, {"run_id": "fx"})
    sent = {}
    known = _types_of_hil()
    assert {"boundary", "norton", "turbine", "pitch_cmd", "controller_telemetry", "stats"} <= known
    for i, (name, mt) in enumerate(sorted(wire.MESSAGE_TYPES.items())):
        if name == "tap" or name not in known:   # the recorder records a tap as the messages it holds
            continue
        body = {n: _value(f) for n, f in mt.fields.items()}
        msg = wire.Message(type=name, body=body, run="fx", src="n", k=i, t_s=0.001 * i, wall_ns=10**18 + i, seq=1)
        key = f"hil/fx/n/{name}"
        rec.write(key, wire.encode(msg), 10**18 + i)
        sent[key] = msg
    bad = wire.encode(wire.Message(type="boundary", body={"v_pu": np.array([[np.nan, 0.0]]), "i_pu": np.zeros((1, 2))},
                                   run="fx", src="n", k=0, t_s=0.0, wall_ns=1, seq=2))
    rec.write("hil/fx/n/boundary", bad, 10**18 + 999)
    rec.write("hil/fx/n/garbage", b"\x00not msgpack", 10**18 + 1000)
    rec.close()

    assert "messages on" in _export(src, tmp_path / "fox.mcap")
    rows = _read_back(tmp_path / "fox.mcap")
    _check(rows)
    assert len(rows) == len(sent) + 2
    valid = {t: o for t, name, _, _, o in rows if name != "hil.invalid"}
    for key, msg in sent.items():
        obj = valid[key]
        assert obj["type"] == msg.type and obj["k"] == msg.k and obj["seq"] == 1
        for n, f in wire.MESSAGE_TYPES[msg.type].fields.items():
            if f.kind == "f64[]":
                assert isinstance(obj["body"][n], list) and np.array_equal(np.array(obj["body"][n]), msg.body[n])
            elif f.kind == "bin[]":
                assert [base64.b64decode(x) for x in obj["body"][n]] == msg.body[n]
    invalid = [(t, o) for t, name, _, _, o in rows if name == "hil.invalid"]
    assert sorted(t for t, _ in invalid) == ["hil/fx/n/boundary/_invalid", "hil/fx/n/garbage/_invalid"]
    assert any(base64.b64decode(o["payload_base64"]) == bad and "non_finite" in o["error"] for _, o in invalid)


def test_a_recorded_run_exports_with_its_metadata_and_times(tmp_path):
    out = tmp_path / "fox.mcap"
    _export(DATA, out)
    rows = _read_back(out)
    _check(rows)
    assert len(rows) == sum(mcapio.channel_counts(DATA).values())
    with open(DATA, "rb") as f, open(out, "rb") as g:
        a = [(c.topic, m.log_time, m.publish_time, m.sequence) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
        b = [(c.topic, m.log_time, m.publish_time, m.sequence) for _, c, m in make_reader(g).iter_messages(log_time_order=True)]
        assert sorted(a) == sorted(b)
        g.seek(0)
        assert {r.name for r in make_reader(g).iter_metadata()} == {"hil.run", "hil.completeness"}
    assert mcapio.run_metadata(out)["config"] == mcapio.run_metadata(DATA)["config"]


def test_export_refuses_to_overwrite_its_input_and_names_a_bad_file(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil", "export", str(DATA), "--foxglove", str(DATA)], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2 and "would overwrite the recording" in r.stderr
    r = subprocess.run([sys.executable, "-m", "hil", "export", str(tmp_path / "none.mcap"), "--foxglove",
                        str(tmp_path / "o.mcap")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2 and "no such recording" in r.stderr
