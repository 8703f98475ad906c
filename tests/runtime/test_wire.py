"""Unit tests of the wire protocol: round trips, every rejection reason, fuzzing of the decoder."""
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.runtime import messages  # noqa: F401  registers the runtime types
from hil.runtime import wire
from hil.runtime.wire import Message, RejectCounter, WireError, decode, encode


def _turbine_body(**over):
    body = {"omega_r_pu": 1.1, "p_e_mw": 180.0, "rated_mw": 200.0, "pitch_deg": 2.0, "t_mech_pu": 0.9,
            "v_pcc_pu": 1.0, "v_pcc_ang_rad": 0.1, "v_b_mag_pu": 1.01, "v_b_ang_rad": 0.05, "x_pu": 0.1}
    body.update(over)
    return body


def _msg(mtype="turbine", body=None, **hdr):
    return Message(type=mtype, body=_turbine_body() if body is None else body, run="r1", src="emt", k=10, t_s=0.01,
                   wall_ns=123, seq=4, **hdr)


def _raw(**over):
    obj = {"v": 1, "type": "turbine", "run": "r1", "src": "emt", "k": 10, "t_s": 0.01, "wall_ns": 1, "seq": 1,
           "body": _turbine_body()}
    obj.update(over)
    return msgpack.packb(obj, use_bin_type=True)


wire.register(wire.MessageType("test_arr", {"a": wire.Field("f64[]", "pu", shape=(3, None))}))


def test_round_trip_scalar_fields_and_header():
    m = decode(encode(_msg()), expect_type="turbine", run="r1")
    assert m.body == _turbine_body()
    assert (m.run, m.src, m.k, m.t_s, m.wall_ns, m.seq, m.v) == ("r1", "emt", 10, 0.01, 123, 4, wire.SCHEMA_VERSION)


def test_round_trip_typed_array_and_list_form():
    a = np.arange(12.0).reshape(3, 4)
    m = decode(encode(_msg("test_arr", {"a": a})))
    np.testing.assert_array_equal(m.body["a"], a)
    m2 = decode(_raw(type="test_arr", body={"a": a.tolist()}))
    np.testing.assert_array_equal(m2.body["a"], a)


def test_unknown_body_fields_are_ignored():
    m = decode(_raw(body=_turbine_body(extra_field=5)))
    assert "extra_field" not in m.body


CASES = {
    "not_msgpack": b"\xc1\xc1\xc1",
    "not_a_map": msgpack.packb([1, 2, 3]),
    "version": _raw(v=2),
    "header": _raw(k="ten"),
    "unknown_type": _raw(type="no_such_type"),
    "missing_field": _raw(body={"omega_r_pu": 1.0}),
    "bad_type": _raw(body=_turbine_body(p_e_mw="big")),
    "bad_shape": _raw(type="test_arr", body={"a": [[1.0, 2.0]]}),
    "non_finite": _raw(body=_turbine_body(p_e_mw=math.nan)),
    "out_of_range": _raw(body=_turbine_body(omega_r_pu=-1.0)),
}


@pytest.mark.parametrize("reason", sorted(CASES))
def test_every_rejection_reason_is_produced(reason):
    with pytest.raises(WireError) as ei:
        decode(CASES[reason])
    assert ei.value.reason == reason


def test_wrong_type_and_wrong_run():
    with pytest.raises(WireError) as ei:
        decode(_raw(), expect_type="pitch_cmd")
    assert ei.value.reason == "wrong_type"
    with pytest.raises(WireError) as ei:
        decode(_raw(), run="other")
    assert ei.value.reason == "wrong_run"


def test_infinite_in_array_and_truncated_array_bytes():
    bad = {"dtype": "<f8", "shape": [3, 1], "data": np.array([1.0, np.inf, 2.0]).tobytes()}
    with pytest.raises(WireError) as ei:
        decode(_raw(type="test_arr", body={"a": bad}))
    assert ei.value.reason == "non_finite"
    short = {"dtype": "<f8", "shape": [3, 2], "data": b"\x00" * 8}
    with pytest.raises(WireError) as ei:
        decode(_raw(type="test_arr", body={"a": short}))
    assert ei.value.reason == "bad_shape"


def test_reject_counter_counts_every_reason_and_logs_once_per_second(caplog):
    rc = RejectCounter("n")
    for reason, payload in CASES.items():
        for _ in range(3):
            try:
                decode(payload)
            except WireError as e:
                rc.reject(e, "k")
    assert rc.counts == {r: 3 for r in CASES}
    assert sum("dropped message" in r.message for r in caplog.records) == len(CASES)  # once per reason


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash(data):
    try:
        decode(data)
    except WireError:
        pass


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=True) | st.text(max_size=8)
    | st.binary(max_size=16),
    lambda ch: st.lists(ch, max_size=4) | st.dictionaries(st.text(max_size=8), ch, max_size=4), max_leaves=20)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(sorted(wire.MESSAGE_TYPES)), st.dictionaries(st.text(max_size=12), json_like, max_size=8),
       st.dictionaries(st.sampled_from(wire.HEADER_KEYS), json_like, max_size=3))
def test_random_structures_never_crash(mtype, body, header_over):
    obj = {"v": 1, "type": mtype, "run": "r", "src": "s", "k": 0, "t_s": 0.0, "wall_ns": 0, "seq": 0, "body": body}
    obj.update(header_over)
    try:
        m = decode(msgpack.packb(obj, use_bin_type=True))
    except WireError:
        return
    for name, f in wire.MESSAGE_TYPES[m.type].fields.items():  # what passes is what was declared
        if name in m.body and f.kind == "f64":
            assert math.isfinite(m.body[name]) or not f.finite


@pytest.mark.parametrize("over", [{"k": -1}, {"k": 2**53 + 1}, {"k": 2**64 - 1}, {"seq": -1}, {"seq": 2**63},
                                  {"wall_ns": -5}, {"wall_ns": 2**64 - 1}, {"t_s": -1e-3}, {"t_s": -1}])
def test_out_of_range_header_fields_are_rejected_for_every_type(over):
    for mtype in ("turbine", "control", "stats"):   # the header check does not depend on the type
        with pytest.raises(WireError) as ei:
            decode(_raw(type=mtype, **over))
        assert ei.value.reason == "out_of_range" and next(iter(over)) in str(ei.value)


@pytest.mark.parametrize("t_s", [math.inf, -math.inf, math.nan])
def test_non_finite_t_s_is_rejected(t_s):
    with pytest.raises(WireError) as ei:
        decode(_raw(t_s=t_s))
    assert ei.value.reason == "non_finite"


def test_header_range_limits_are_accepted():
    m = decode(_raw(k=2**53, seq=2**63 - 1, wall_ns=2**63 - 1, t_s=0))
    assert (m.k, m.seq, m.wall_ns, m.t_s) == (2**53, 2**63 - 1, 2**63 - 1, 0.0)


def _status(**over):
    body = {"err_rms_pu": 0.0, "i_rms_pu": 1.0, "model": "initial", "updated": False}
    body.update(over)
    return _raw(type="fdne_status", body=body)


def test_fdne_status_update_requires_index_a_b():
    a, b = np.zeros((1, 2)), np.zeros((1, 3, 1, 1))
    assert decode(_status()).body["updated"] is False                        # no update: nothing more needed
    m = decode(encode(Message("fdne_status", {"err_rms_pu": 0.0, "i_rms_pu": 1.0, "model": "x", "updated": True,
                                              "index": 0, "a": a, "b": b}, run="r1", src="fdne", k=10, t_s=0.01)))
    assert m.body["a"].shape == (1, 2) and m.body["index"] == 0
    for missing in ("index", "a", "b"):
        body = {"index": 0, "a": a.tolist(), "b": b.tolist()}
        del body[missing]
        with pytest.raises(WireError) as ei:
            decode(_status(updated=True, **body))
        assert ei.value.reason == "missing_field" and f"fdne_status.{missing}" in str(ei.value)


def test_conditional_requirements_are_in_the_json_schema_and_the_protocol_doc():
    from hil.runtime import protocol_doc

    body = wire.MESSAGE_TYPES["fdne_status"].json_schema()["properties"]["body"]
    assert body["allOf"] == [{"if": {"properties": {"updated": {"const": True}}, "required": ["updated"]},
                              "then": {"required": ["index", "a", "b"]},
                              "description": "updated = true requires index, a, b"}]
    assert "When `updated` is true, `index`, `a`, `b` are required" in protocol_doc.markdown()
    hdr = wire.MESSAGE_TYPES["turbine"].json_schema()["properties"]
    assert hdr["k"]["minimum"] == 0 and hdr["k"]["maximum"] == 2**53 and hdr["t_s"]["minimum"] == 0
    with pytest.raises(AssertionError):   # a requirement must name a bool flag and declared fields
        wire.MessageType("bad_requires", {"x": wire.Field("f64")}, requires={"x": ("y",)})
