"""STR vs PI on the linearised turbine (reference: exact ZOH transfer function of the linearisation)."""
import numpy as np
import pytest

from hil.control.pole_placement import design, rs_to_pid
from hil.control.study import linear_wind_step


@pytest.fixture(scope="module")
def runs():
    out = {}
    for v in (13.0, 21.0):
        out[("pi", v)] = linear_wind_step(v, "pi")
        out[("str", v)] = linear_wind_step(v, "str", {"dither_deg": 0.05})
    return out


@pytest.mark.reference
@pytest.mark.parametrize("v", [13.0, 21.0])
def test_str_identifies_and_tunes_like_the_exact_design(runs, v):
    r = runs[("str", v)]
    true = np.array(r["true_arx"])
    est = np.array(r["arx_est"])
    assert r["mode_end"] == "adaptive"
    np.testing.assert_allclose(est, true, rtol=0.01)  # 1 % on a1, a2, b1, b2
    d = design(*true, 0.98, 0.98)
    kp, ki, kd = (-g for g in rs_to_pid(d.r1, d.s0, d.s1, d.s2, 0.01))
    np.testing.assert_allclose([r["kp"], r["ki"], r["kd"]], [kp, ki, kd], rtol=0.05)


def test_gains_adapt_to_operating_point(runs):
    assert runs[("str", 13.0)]["kp"] > 1.2 * runs[("str", 21.0)]["kp"]


@pytest.mark.parametrize("v", [13.0, 21.0])
def test_str_beats_pi_and_respects_limits(runs, v):
    s, p = runs[("str", v)], runs[("pi", v)]
    for r in (s, p):
        assert r["max_rate_deg_s"] <= 10.0 + 1e-9
        assert 0.0 <= r["pitch_min_deg"] and r["pitch_max_deg"] <= 27.0
        assert r["settled"]
    assert s["settling_s"] < 5.0 and s["settling_s"] < 0.5 * p["settling_s"]
    assert s["peak_pu"] <= 1.05 * p["peak_pu"]
    assert s["rms_error_pu"] < p["rms_error_pu"]
