"""One boundary admittance (issue 16 item 5): after an FDNE update the TSA subtracts the FDNE admittance the EMT uses
now, Y_fdne(f0) of the new model, not the initial one; otherwise the boundary carries (Y_new - Y_old) V_b twice.

The EMT computes Y_fdne(f0) of the models it runs with the function the TSA uses for its own (bit for bit the same
for the same model) and sends it with every boundary message from the step the new model is in use (y_fdne_pu);
the TSA takes it for that step's Norton currents, after checking it like the other fields.
"""
import json

import numpy as np
import pytest

from hil.runtime import config
from hil.runtime import messages  # noqa: F401  registers the runtime types
from hil.runtime import wire
from hil.runtime.harness import Harness

KUNDUR = "configs/kundur_two_area.toml"
T_X = 1e-3
SCALE = 1.3


def _ctx():
    from hil.runtime import config
    from hil.runtime.node import Context

    cfg = config.load(KUNDUR, ["run.duration_s=3.0"])
    return cfg, Context.from_config(cfg)


def _wire(mtype, body, k=0):
    """body as the receiving node gets it: encoded and decoded (float64 arrays bit for bit)."""
    return wire.decode(wire.encode(wire.Message(mtype, body, run="kundur", src="emt", k=k, t_s=k * T_X))).body


def _boundary(vb, ib, k, y=None):
    body = {"v_pu": messages.phasor_rows(vb), "i_pu": messages.phasor_rows(ib)}
    if y is not None:
        body["y_fdne_pu"] = messages.phasor_rows(np.asarray(y).reshape(-1))
    return wire.decode(wire.encode(wire.Message("boundary", body, run="kundur", src="emt", k=k, t_s=k * T_X)))


@pytest.fixture(scope="module")
def nodes():
    from hil.nodes.emt import EmtNode
    from hil.nodes.fdne import FdneNode
    from hil.nodes.tsa import TsaNode

    cfg, ctx = _ctx()
    fdne = FdneNode("fdne", cfg["nodes"]["fdne"], ctx)
    tsa = TsaNode("tsa", cfg["nodes"]["tsa"], ctx)
    emt = EmtNode("emt", cfg["nodes"]["emt"], ctx)
    bodies = [_wire("fdne_model", b) for b in fdne._model_bodies()]
    emt.start_policies(bodies, [str(b) for b in tsa.boundary], tsa.tsa.norton_current(tsa.tsa.vb0),
                       tsa.tsa.vb0.copy())
    return {"cfg": cfg, "ctx": ctx, "fdne": fdne, "tsa": tsa, "emt": emt, "bodies": bodies}


def test_the_emt_computes_the_tsa_admittance_bit_for_bit(nodes):
    """The model the EMT fetched (over the wire, in the section layout) gives exactly the TSA's y_fdne0 (from the
    equivalent file, direct form): one function, fdne_admittance_f0."""
    np.testing.assert_array_equal(nodes["emt"].fdne_swap.y0, nodes["tsa"].tsa.y_fdne0)
    assert nodes["emt"].fdne_swap.y_rows is None      # nothing sent before an update: today's messages


def test_the_tsa_uses_the_admittance_of_the_boundary_message_and_refuses_a_bad_one():
    from hil.nodes.tsa import TsaNode

    cfg, ctx = _ctx()
    a, b = (TsaNode("tsa", cfg["nodes"]["tsa"], ctx) for _ in range(2))
    vb, ib = a.tsa.vb0.copy(), a.tsa.ib0.copy()
    y_new = SCALE * a.tsa.y_fdne0
    for bad in (np.ones((2, 2)), np.ones((1, 1, 2))):        # 2 entries for a 1-port boundary; not rows [re, im]
        body = {"v_pu": messages.phasor_rows(vb), "i_pu": messages.phasor_rows(ib), "y_fdne_pu": bad}
        with pytest.raises((ValueError, wire.WireError)):
            a.handle("emt/boundary", wire.decode(wire.encode(wire.Message("boundary", body, run="kundur", src="emt",
                                                                          k=1, t_s=T_X))))
        assert a.n == 0
    with pytest.raises(wire.WireError, match="NaN"):         # non-finite: refused by the decoder
        _boundary(vb, ib, 1, np.array([[np.nan]]))
    ra = a.handle("emt/boundary", _boundary(vb, ib, 1, y_new))["norton"]["i_norton_pu"]
    rb = b.handle("emt/boundary", _boundary(vb, ib, 1))["norton"]["i_norton_pu"]
    vt = a.tsa._vb                                   # the TSA's boundary voltage (interface "current": its own)
    np.testing.assert_array_equal(b.tsa._vb, vt)
    d = messages.rows_phasor(rb) - messages.rows_phasor(ra)
    np.testing.assert_allclose(d, (y_new - a.tsa.y_fdne0) @ vt, rtol=1e-12)


def test_the_emt_sends_the_new_admittance_and_corrects_a_reply_made_for_the_old_model(nodes):
    swap, tsa = nodes["emt"].fdne_swap, nodes["tsa"]
    body = dict(nodes["bodies"][0])
    y0 = swap.y0
    vb = tsa.tsa.vb0.copy()
    for k in range(990, 1005):
        swap.remember_vb(k, vb * (1 + 0.01 * k))
    assert swap.correction(1003) is None                        # no update: a reply is used as it is
    swap.admittance_update(1005, dict(body, b=body["b"] * SCALE))
    y1 = messages.rows_phasor(swap.y_rows).reshape(1, 1)
    np.testing.assert_allclose(y1, SCALE * y0, rtol=1e-12)
    # the reply to step 1004 (used at 1005, the first step with the new FDNE) subtracted Y_old V_b(1004)
    np.testing.assert_allclose(swap.correction(1004), (y0 - y1) @ (vb * (1 + 0.01 * 1004)), rtol=1e-12)
    swap.remember_vb(1005, vb)
    assert swap.correction(1005) is None                        # computed with the new one
    # the fixed-equivalent fallback: the initial Norton currents for the new FDNE, i_b0 - Y_new V_b0
    ib0 = tsa.tsa.ib0[0]
    assert abs(swap.i_norton_fallback["B10"] - (ib0 - y1[0, 0] * vb[0])) < 1e-9


# --- a whole run (in the in-process harness: the node objects of `hil run`, its lockstep payloads bit for bit,
# tests/test_harness.py): Kundur in lockstep, the study area a fixed P + jQ injection (no turbine, no controller: its steady
# state is the network's alone), an FDNE update at 1 s to the same network's FDNE scaled by 1.3 (every numerator
# coefficient: residues and direct term), a different fast model whose 60 Hz part the TSA has to cancel
FIXED = "configs/validation/kundur_fixed_injection.toml"
RUN_S, SWITCH_S, SETTLED_S = 3.0, 1.0, 2.0


def _scaled_equivalent(path):
    from hil.reduce.equivalent import Equivalent
    from hil.runtime import config
    from hil.nodes import equivalent_cache

    cfg = config.load(FIXED, [])
    d = equivalent_cache.load(cfg["nodes"]["fdne"], lambda m: None).to_dict()
    for fd in d["fdne"]:
        fd["b"] = (np.asarray(fd["b"]) * SCALE).tolist()
    path.write_text(json.dumps(d))
    return Equivalent.load(str(path))


def _boundary_of(h):
    out = {m.k: m.body for m in h.messages["emt/boundary"]}
    return [out[k] for k in sorted(out)]


def test_after_an_fdne_update_the_boundary_returns_to_the_network_steady_state(tmp_path):
    """Reference: the same lockstep run without the update. After the switch transient (t >= 2 s, 1 s after it)
    |V_b|, P_b and Q_b at the boundary equal the reference's within 2e-4 pu: the TSA network alone defines the
    steady state, and what is left is the decay of the transient the switch starts (the FDNE recursion restarting
    from the old model's current history, and the machines' swing it excites, damped by the PSS; measured: 1.5e-5
    pu in |V_b| at 2 s, 4e-6 pu after 2.5 s). The voltage angle is not compared: without governors the machines
    settle at a shifted common angle (measured 3e-4 rad). Without the fix the TSA would go on subtracting
    Y_old V_b while the EMT carries Y_new V_b: at 60 Hz Y_new V_b,EMT = Y_old V_b,TSA, i.e. |V_b| about
    |Y_old / Y_new| = 1/1.3 of the TSA's, a 23 % (0.23 pu) drop, 1000 times the tolerance (an old-code run with a
    turbine measured 0.985 -> 0.75 pu)."""
    eq_new = _scaled_equivalent(tmp_path / "scaled.equivalent.json")
    runs = {}
    for name, extra in (("ref", []), ("upd", [f"nodes.fdne.updates=[{{t_s = {SWITCH_S}, equivalent = "
                                              f"'{tmp_path / 'scaled.equivalent.json'}'}}]"])):
        cfg = config.load(FIXED, [f"run.duration_s={RUN_S}", "nodes.tsa.events=[]", *extra])
        runs[name] = Harness(cfg).run()
        assert runs[name].rejects == {n: {} for n in runs[name].rt}, runs[name].rejects
    ref, upd = _boundary_of(runs["ref"]), _boundary_of(runs["upd"])
    assert len(ref) == len(upd) == int(RUN_S / T_X)
    k_new = next(k for k, b in enumerate(upd) if "y_fdne_pu" in b)
    assert SWITCH_S / T_X <= k_new <= SWITCH_S / T_X + 10      # the status at 1 s, used 5 exchanges later
    assert all("y_fdne_pu" in b for b in upd[k_new:]) and not any("y_fdne_pu" in b for b in ref)
    for a, b in zip(ref[:k_new], upd[:k_new]):                 # identical until the new model is in use
        assert all(np.array_equal(a[f], b[f]) for f in ("v_pu", "i_pu"))
    # what the EMT sends is the new model's Y_fdne(f0), bit for bit what a TSA computes from the equivalent file
    y_sent = messages.rows_phasor(upd[k_new]["y_fdne_pu"]).reshape(1, 1)
    np.testing.assert_array_equal(y_sent, eq_new.y_fdne_f0())

    def vps(msgs):
        v = np.array([complex(*m["v_pu"][0]) for m in msgs])
        s = v * np.conj(np.array([complex(*m["i_pu"][0]) for m in msgs]))
        return np.abs(v), s.real, s.imag
    late = slice(int(SETTLED_S / T_X), None)
    for name, x, y in zip(("|V_b|", "P_b", "Q_b"), vps(ref[late]), vps(upd[late])):
        assert np.max(np.abs(x - y)) < 2e-4, (name, np.max(np.abs(x - y)))
    # the double counting the fix removes, for scale: |V_b| would be about |Y_old / Y_new| of the TSA's
    v_ref = vps(ref[late])[0]
    assert np.mean(v_ref) * (1 - 1 / SCALE) > 1000 * 2e-4
