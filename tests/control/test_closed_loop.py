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
    assert s["peak_pu"] <= 1.10 * p["peak_pu"]  # peak is rate-limit bound: comparable (21 m/s: +6 %)
    assert s["rms_error_pu"] < p["rms_error_pu"]


def test_paper_target_chatters_or_rings_real_extra_pole_does_not():
    # eq. 33 literally puts a closed-loop pole at q = -alpha: with |r1| free the pitch command reverses direction
    # hundreds of times (Nyquist-rate chatter); with |r1| <= 0.95 the design backs alpha off and rings.
    from hil.control.study import exact_design_loop

    real = exact_design_loop(18.0, 0.98, 0.98)
    chat = exact_design_loop(18.0, 0.98, "paper", r1_max=0.999)
    ring = exact_design_loop(18.0, 0.98, "paper", r1_max=0.95)
    assert real["reversals"] <= 2 and real["overshoot_pct"] < 1.0 and real["settling_s"] < 4.0
    assert chat["reversals"] > 100 * max(real["reversals"], 1)
    assert ring["overshoot_pct"] > 20.0 and "alpha_backed_off" in ring["flags"]


RAMP = {"mean_mps": 9.0, "events": [{"type": "ramp", "t_start_s": 2, "duration_s": 15, "delta_mps": 7},
                                    {"type": "ramp", "t_start_s": 30, "duration_s": 15, "delta_mps": -7}]}


@pytest.mark.parametrize("name,params", [("pi", {}), ("str", {})])
def test_pitch_returns_to_fine_pitch_below_rated(name, params):
    from hil.control.study import nonlinear_run

    r = nonlinear_run(name, params, RAMP, 55.0)
    assert r["pitch_max_deg"] > 5.0  # it did pitch above rated (16 m/s)
    assert r["pitch_end_deg"] == 0.0  # and released at 9 m/s
    assert r["omega_end_pu"] == pytest.approx(0.9, abs=0.005)  # back on the MPPT curve (lambda_opt at 9 m/s)
    assert r["max_rate_deg_s"] <= 10.0 + 1e-9 and 0.0 <= r["pitch_min_deg"] and r["pitch_max_deg"] <= 27.0
    assert r["omega_max_pu"] < 1.25


def test_paper_error_mode_sticks_below_rated():
    # With y = w - w_ref_sensorless, a perfect MPPT torque law gives w_ref = w below rated: zero error, the pitch
    # integrator holds and the rotor decelerates to the speed floor (why error_mode 'two_sided' is the default).
    from hil.control.study import nonlinear_run

    # With the error form of the control law (R u = S e). With eq. 34 (R u = S(1) y_r - S w) the proportional and
    # derivative terms act on the falling measured speed, not on the error, and pull the pitch back to 0 deg: the
    # rotor ends on the MPPT speed 0.90 pu (measured 0.0 deg, 0.900 pu; error form 11.2 deg, 0.699 pu).
    r = nonlinear_run("str", {"error_mode": "paper", "control_law": "error"}, RAMP, 55.0)
    assert r["pitch_end_deg"] > 5.0 and r["omega_end_pu"] < 0.8
    r = nonlinear_run("str", {"error_mode": "paper", "control_law": "eq34"}, RAMP, 55.0)
    assert r["pitch_end_deg"] == 0.0 and abs(r["omega_end_pu"] - 0.90) < 0.01


def test_extreme_operating_gust_str_vs_pi():
    # IEC EOG at 15 m/s (class I, cat. A, D 80 m: V_gust 7.47 m/s): both respect the limits, the STR overspeeds
    # less than the GE PI; without control the rotor runs away.
    from hil.control.study import nonlinear_run

    cfg = {"mean_mps": 15.0, "events": [{"type": "eog", "t_start_s": 15.0}]}
    res = {n: nonlinear_run(n, {}, cfg, 30.0) for n in ("pi", "str", "none")}
    for n in ("pi", "str"):
        r = res[n]
        assert r["max_rate_deg_s"] <= 10.0 + 1e-9 and 0.0 <= r["pitch_min_deg"] and r["pitch_max_deg"] <= 27.0
    assert res["str"]["omega_max_pu"] < res["pi"]["omega_max_pu"]
    assert res["none"]["omega_max_pu"] > 2.0


def test_turbulence_str_stays_safe():
    # IEC NTM category A at 16 m/s (sigma1 2.8 m/s; gusts beyond what 27 deg can shed): the per-sample ARX is
    # swamped by the unmeasured wind, the STR must keep to its limits and do no worse than the GE PI (+0.01 pu).
    from hil.control.study import nonlinear_run

    cfg = {"mean_mps": 16.0, "turbulence": {"category": "A", "seed": 4, "duration_s": 600.0, "dt_s": 0.05}}
    s = nonlinear_run("str", {}, cfg, 60.0)
    p = nonlinear_run("pi", {}, cfg, 60.0)
    assert s["max_rate_deg_s"] <= 10.0 + 1e-9 and 0.0 <= s["pitch_min_deg"] and s["pitch_max_deg"] <= 27.0
    assert np.all(np.isfinite(s["rec"]["pitch_cmd_deg"]))
    assert s["omega_max_pu"] <= p["omega_max_pu"] + 0.01
    assert s["rms_overspeed_pu"] <= 1.1 * p["rms_overspeed_pu"]


def test_grid_fault_pitches_up_through_the_sensorless_reference():
    # Below rated (11 m/s, pitch 0), a 150 ms dip of the delivered power to 20 % (seen by the controller only
    # through the PCC/boundary phasors, eq. 39) drops omega_ref to its floor: the STR pitches up at the rate
    # limit (1.5 deg in 150 ms) and releases back to 0 afterwards.
    from hil.control.study import nonlinear_run

    r = nonlinear_run("str", {"pe_source": "phasor"}, {"mean_mps": 11.0}, 18.0,
                      p_e_scale=lambda t: 0.2 if 10.0 <= t < 10.15 else 1.0)
    rec = r["rec"]
    before = rec["pitch_cmd_deg"][rec["t_s"] < 10.0]
    during = rec["pitch_cmd_deg"][(rec["t_s"] >= 10.0) & (rec["t_s"] < 10.3)]
    assert before.max() == 0.0
    assert during.max() == pytest.approx(1.5, abs=0.11)
    assert r["pitch_end_deg"] == 0.0 and r["omega_end_pu"] == pytest.approx(1.1, abs=0.002)


@pytest.mark.parametrize("name", ["pi", "str"])
def test_two_mass_drive_train_ramp_safe(name):
    # Optional two-mass plant (torsional mode ~5.5 Hz): the 2nd-order ARX cannot represent it, so the STR mostly
    # stays on its fallback; both controllers must still keep to the limits and release below rated.
    from hil.control.study import nonlinear_run

    r = nonlinear_run(name, {}, RAMP, 55.0, two_mass=True)
    assert r["max_rate_deg_s"] <= 10.0 + 1e-9 and 0.0 <= r["pitch_min_deg"] and r["pitch_max_deg"] <= 27.0
    assert r["pitch_end_deg"] == 0.0 and r["omega_max_pu"] < 1.25


@pytest.mark.reference
def test_drift_term_removes_the_bias_of_a_slow_wind_disturbance():
    # Linearised plant at 16 m/s, wind deviation 0.3 sin(2 pi 0.05 t) + 0.02 t m/s (slow, unmeasured), PRBS dither
    # 0.05 deg at every sample (the dither of this protocol, not the default), 40 s. Reference: the exact ZOH ARX. The per-sample increment model sees the wind as a slowly
    # drifting constant; without the drift parameter b1 + b2 is 0.9 % off, with it within 0.2 % (measured 0.05 %).
    from hil.control import build_controller
    from hil.control.sim import LinearPlant, run_linear

    def bsum_err(par):
        lin = LinearPlant(16.0)
        c = build_controller("str", dict(par, dither_deg=0.05, dither_hold_samples=1, dither_max_error_pu=0.01))
        o = run_linear(c, lin, lambda t: 0.3 * np.sin(2 * np.pi * 0.05 * t) + 0.02 * t, 40.0)["out"][-1]
        return abs((o["b1"] + o["b2"]) / (lin.arx[2] + lin.arx[3]) - 1.0)

    assert bsum_err({"rls_offset": False}) > 0.004
    assert bsum_err({"rls_offset": True}) < 0.002


@pytest.mark.parametrize("v", [13.0, 21.0])
def test_prefilter_keeps_the_exact_arx_on_the_step_protocol(v):
    # Identical LTI prefilters on y and u leave A y = B u unchanged: the step protocol of 6.1 with the 2 Hz
    # prefilter and the drift term still identifies a1, a2, b1, b2 within 2 % (measured 0.5-0.8 %).
    r = linear_wind_step(v, "str", {"dither_deg": 0.05, "rls_offset": True, "rls_prefilter_hz": 2.0})
    np.testing.assert_allclose(np.array(r["arx_est"]), np.array(r["true_arx"]), rtol=0.02)
