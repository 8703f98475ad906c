"""Fixed power injection (`sources` in hil.emt.StudyArea): a three-phase current source whose phasor is set each
exchange from the bus voltage phasor, I = conj(S / V), S = P + jQ constant (below v_brk_pu: S (|V| / v_brk)^2, as
hil.grid's constant-power loads). Reference: an independent phasor solution of the same circuit."""
import copy

import numpy as np
import pytest

from hil.emt import StudyArea

E, ZTH, ZT, S = 1.0, 0.01 + 0.1j, 0.075j, 2.0 + 0.3j      # pu on 100 MVA; ZT = j0.15 on 200 MVA
CFG = {"name": "fixed-injection", "dt_s": 50e-6, "s_base_mva": 100.0, "warmup_s": 0.05,
       "boundaries": [{"name": "B1", "kv": 230.0, "equivalent": "thevenin",
                       "thevenin": {"e_pu": E, "e_deg": 0.0, "r_pu": ZTH.real, "x_pu": ZTH.imag}}],
       "transformers": [{"name": "T", "from": "PCC", "to": "B1", "s_mva": 200.0, "v1_kv": 20.0, "v2_kv": 230.0,
                         "r_pu": 0.0, "x_pu": 0.15, "conn": "YgYg"}],
       "sources": [{"name": "farm", "bus": "PCC", "p_mw": 100 * S.real, "q_mvar": 100 * S.imag}],
       "faults": [{"name": "F", "bus": "PCC", "kind": "3ph", "r_ohm": 0.3}]}


def _phasor_pq():
    """E - (Zth + Zt) I = V_pcc, I = conj(S / V_pcc): fixed point (contraction: |S| |Z| / |V|^2 ~ 0.4)."""
    v = 1.0 + 0j
    for _ in range(500):
        i = np.conj(S / v)
        v = E + (ZTH + ZT) * i
    return v, i, E + ZTH * i


@pytest.mark.reference
def test_constant_power_injection_matches_phasor_solution():
    """Source: independent phasor solution (above). Tolerance 0.05 % on V and I after 0.3 s; the delivered P, Q at
    the bus (DFT voltage x injected current) equal the set point to 0.05 %."""
    sa = StudyArea(CFG)
    for _ in range(300):
        out = sa.advance_exchange()
    v, i, vb = _phasor_pq()
    src = out["sources"]["farm"]
    assert abs(src["v_pu"] - v) < 5e-4
    assert abs(src["i_pu"] - i) < 5e-4 * abs(i)
    assert abs(out["boundaries"]["B1"]["v_pu"] - vb) < 5e-4
    assert abs(out["boundaries"]["B1"]["i_pu"] - i) < 5e-4 * abs(i)     # lossless transformer: all of it reaches B1
    assert src["p_mw"] == pytest.approx(200.0, rel=5e-4) and src["q_mvar"] == pytest.approx(30.0, rel=5e-4)


@pytest.mark.reference
def test_injection_fades_to_constant_impedance_below_v_brk():
    """Source: linear phasor solution with the source as the admittance conj(S) / v_brk^2 (S (V / v_brk)^2 below
    v_brk = 0.7 pu) and a 0.3 ohm three-phase fault at the PCC. Tolerance 0.1 % of |V| in the fault's steady state."""
    sa = StudyArea(CFG)
    sa.schedule_fault("F", 0.1, None)
    for _ in range(400):
        out = sa.advance_exchange()
    yf = 1 / (0.3 / (20.0 ** 2 / 100.0))
    A = np.array([[1 / ZT + yf - np.conj(S) / 0.49, -1 / ZT], [-1 / ZT, 1 / ZT + 1 / ZTH]])
    v_pcc = np.linalg.solve(A, np.array([0.0, E / ZTH]))[0]
    src = out["sources"]["farm"]
    assert abs(v_pcc) < 0.7
    assert abs(src["v_pu"] - v_pcc) < 1e-3 * abs(v_pcc)
    assert src["p_mw"] == pytest.approx(200.0 * abs(v_pcc) ** 2 / 0.49, rel=1e-3)


def test_starts_in_steady_state_and_recovers_after_a_fault():
    """Initialised from the phasor solution: no transient at t = 0; after a 0.1 s fault the set point returns."""
    sa = StudyArea(CFG)
    v0 = sa.advance_exchange()["sources"]["farm"]["v_pu"]
    assert abs(v0 - _phasor_pq()[0]) < 5e-4
    sa.schedule_fault("F", 0.05, 0.15)
    for _ in range(600):
        out = sa.advance_exchange()
    assert abs(out["sources"]["farm"]["v_pu"] - v0) < 5e-4
    assert out["sources"]["farm"]["p_mw"] == pytest.approx(200.0, rel=5e-4)


def test_source_config_errors_name_the_key():
    for bad, match in (({"pmw": 1.0}, r"sources\[0\]\.pmw = 1.0 is an unknown key.*fix: .*Did you mean 'p_mw'"),
                       ({"bus": "NOPE"}, r"sources\[0\]\.bus = 'NOPE' is not a bus of the study area.*fix: "),
                       ({"v_brk_pu": 0.0}, r"v_brk_pu = 0.0 is out of range \(allowed: float in \(0.0, 1.5\]"),
                       ({"p_mw": "x"}, r"p_mw = 'x' has type str, expected float.*fix: ")):
        c = copy.deepcopy(CFG)
        c["sources"][0].update(bad)
        with pytest.raises(ValueError, match=match):
            StudyArea(c)
    c = copy.deepcopy(CFG)
    c["initialise"] = "flat"
    with pytest.raises(ValueError, match="flat"):
        StudyArea(c)
