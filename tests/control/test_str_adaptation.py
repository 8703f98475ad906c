"""Issue 16: the STR's identification options (decimation, covariance management, B structure) and the paper's
eq. 34 control law."""
import numpy as np
import pytest

from hil.control import build_controller
from hil.control.plant import TurbineParams, TurbinePlant, arx_from_ss, discretize, prior_arx
from hil.control.pole_placement import resample_arx
from hil.control.sim import LinearPlant, run_linear


def _ss(wind_mps=15.0):
    A, B, _, _ = TurbinePlant(TurbineParams(h_s=4.95, p_rated_pu=1.1)).linearize(wind_mps)
    return A, B


@pytest.mark.parametrize("n", [2, 5, 10])
def test_resample_arx_gives_the_zoh_model_at_the_fast_rate(n):
    # Reference: the exact ZOH discretisation (matrix exponential) of the linearised servo + rotor at 10 ms;
    # the model at n x 10 ms mapped back agrees to 1e-9 (relative, each coefficient).
    A, B = _ss()
    fast = np.array(arx_from_ss(*discretize(A, B, 0.01), [1.0, 0.0]))
    slow = arx_from_ss(*discretize(A, B, 0.01 * n), [1.0, 0.0])
    np.testing.assert_allclose(np.array(resample_arx(*slow, n)), fast, rtol=1e-9)


def test_resample_arx_complex_poles_and_no_lti_equivalent():
    # A lightly damped continuous mode (1.8 Hz, zeta 0.06, the EMT shaft mode): exact to 1e-9 as well; a real
    # negative pole of the slow model has no continuous equivalent: None (the design is then not attempted).
    wn, z = 2 * np.pi * 1.8, 0.06
    A = np.array([[0.0, 1.0], [-wn * wn, -2 * z * wn]])
    B = np.array([[0.0], [wn * wn]])
    fast = np.array(arx_from_ss(*discretize(A, B, 0.01), [1.0, 0.0]))
    slow = arx_from_ss(*discretize(A, B, 0.05), [1.0, 0.0])
    np.testing.assert_allclose(np.array(resample_arx(*slow, 5)), fast, rtol=1e-9, atol=1e-15)
    assert resample_arx(0.5, 0.0, 1e-4, 1e-4, 10) is None          # pole at q = -0.5


def _fallback_str(law):
    # fixed-gain fallback (Kp 150 deg/pu, Ki 25 deg/(pu s)), no dither, measured P_e, literal error w - w_ref; rate
    # limit 100 deg/s so that the steps below are not clipped
    return build_controller("str", {"control_law": law, "dither_deg": 0.0, "min_updates": 10 ** 9,
                                    "pe_source": "measured", "error_mode": "paper", "pitch_rate_max_deg_s": 100.0})


def _meas(t, omega, p_mw):
    return {"t_s": t, "omega_r_pu": omega, "p_e_mw": p_mw, "rated_mw": 2.0, "pitch_deg": 5.0}


KP, KI, TS = 150.0, 25.0, 0.01


@pytest.mark.parametrize("law", ["eq34", "error"])
def test_reference_step_goes_through_the_integral_only_with_eq34(law):
    # Reference: the fallback gains. A step of the sensorless reference (P_e 0.80 -> 0.79 pu, omega_ref =
    # 1.2 P^(1/3)) at a constant speed of 1.0 pu. eq. 34 (R u = T y_r - S y, T = S(1)) moves the command at the step
    # by Ki Ts (w - w_ref_new) only, as before the step; the error form (R u = S e) adds -Kp d(w_ref) (0.75 deg).
    # Afterwards both ramp by Ki Ts (w - w_ref) per sample. Tolerance 1e-9 deg.
    c = _fallback_str(law)
    w = 1.0
    u = [c.step(_meas(TS * k, w, 1.60))["pitch_cmd_deg"] for k in range(5)]
    u += [c.step(_meas(TS * k, w, 1.58))["pitch_cmd_deg"] for k in range(5, 8)]
    r0, r1 = 1.2 * 0.80 ** (1 / 3), 1.2 * 0.79 ** (1 / 3)
    jump = u[5] - u[4]
    expected = KI * TS * (w - r1) - (0.0 if law == "eq34" else KP * (r1 - r0))
    assert abs(jump - expected) < 1e-9
    assert abs((u[6] - u[5]) - KI * TS * (w - r1)) < 1e-9
    assert abs((u[4] - u[3]) - KI * TS * (w - r0)) < 1e-9


def test_speed_step_is_the_same_for_both_laws():
    # Reference: S acts on the measured speed in both forms: a speed step of 0.005 pu at a constant reference
    # (1.2 pu) moves the command by (Kp + Ki Ts) 0.005 = 0.75125 deg in both (1e-9 deg).
    out = {}
    for law in ("eq34", "error"):
        c = _fallback_str(law)
        u = [c.step(_meas(TS * k, 1.20, 2.0))["pitch_cmd_deg"] for k in range(5)]
        u.append(c.step(_meas(TS * 5, 1.205, 2.0))["pitch_cmd_deg"])
        out[law] = np.diff(u)
    np.testing.assert_allclose(out["eq34"], out["error"], atol=1e-9)
    assert abs(out["eq34"][-1] - (KP + KI * TS) * 0.005) < 1e-9


@pytest.mark.parametrize("action", ["keep", "reset"])
def test_loss_action(action):
    # A lost estimate (relative std of b1 + b2 above 3 x 0.2) resets the covariance to p0 I only with 'reset'.
    lin = LinearPlant(16.0)
    c = build_controller("str", {"loss_action": action})
    run_linear(c, lin, lambda t: 0.0, 10.0)
    assert c.adaptive
    tr_before = float(np.trace(c.rls.P))
    c.rls.theta[2:4] = [-1e-7, 0.0]                               # |b1 + b2| ~ 0: relative std huge
    out = c.step(lin.measurements())
    assert "estimate_lost" in out["flags"] and out["mode"] == "fallback"
    tr_after = float(np.trace(c.rls.P))
    if action == "reset":
        assert "rls_cov_reset" in out["flags"] and tr_after == pytest.approx(c.rls.n * c.params["p0"])
    else:
        # one more update: at most the forgetting's 1/0.995 (and no jump to p0 I)
        assert "rls_cov_reset" not in out["flags"] and tr_after <= tr_before / 0.995 * (1 + 1e-9)
        assert tr_after != pytest.approx(c.rls.n * c.params["p0"])


def test_sampling_zero_structure_identifies_the_static_gain():
    # Reference: the exact ZOH ARX of the linearised plant at 16 m/s (its zero is at q = -b2/b1 = -0.99: the
    # sampling zero). With b2 = b1 imposed, the identified b1 + b2 is within 2 % of the exact one after the PRBS
    # protocol without wind (measured 0.4 %), and the RLS has one parameter fewer.
    lin = LinearPlant(16.0)
    c = build_controller("str", {"b_structure": "sampling_zero"})
    o = run_linear(c, lin, lambda t: 0.0, 25.0)["out"][-1]
    assert c.rls.n == 4                                            # a1, a2, b, drift term
    exact = lin.arx[2] + lin.arx[3]
    assert abs((o["b1"] + o["b2"]) / exact - 1.0) < 0.02
    assert o["b1"] == o["b2"]


@pytest.mark.parametrize("n, tol_a, tol_b", [(1, 1e-3, 1e-3), (10, 0.02, 0.2)])
def test_decimated_identification_recovers_the_model(n, tol_a, tol_b):
    # Reference: the exact ZOH ARX at 10 ms; PRBS dither 0.1 deg clocked at 0.2 s, no wind, 60 s. Every sample:
    # a1, a2, b1 + b2 within 0.1 % (measured 0.01 %). Every 10th sample on interval means, mapped back with
    # resample_arx: a1, a2 within 2 %, b1 + b2 within 20 % (measured 0.5 %, 1.1 %, 13.5 %: interval means of a
    # PRBS-driven input are not a zero-order hold at 0.1 s; the option is not the default, docs/control.md 6.4).
    lin = LinearPlant(16.0)
    c = build_controller("str", {"rls_decimation": n})
    o = run_linear(c, lin, lambda t: 0.0, 60.0)["out"][-1]
    a1, a2, b1, b2 = lin.arx
    assert o["mode"] == "adaptive"
    assert abs(o["a1"] / a1 - 1) < tol_a and abs(o["a2"] / a2 - 1) < tol_a
    assert abs((o["b1"] + o["b2"]) / (b1 + b2) - 1) < tol_b


def _dip_run(freeze_v_pu):
    """10 s on the linearised plant at 16 m/s (the STR adaptive), then a 0.1 s voltage dip to 0.2 pu at the PCC
    with the speed pushed by a wind step (the disturbance a fault brings: not made by the pitch), then 2 s more.
    Returns the controller, the RLS estimate and covariance just before the dip, and every sample's (t, flags,
    theta, P) after it."""
    lin = LinearPlant(16.0)
    c = build_controller("str", {"id_freeze_v_pu": freeze_v_pu, "id_freeze_hold_s": 0.5})
    run_linear(c, lin, lambda t: 0.0, 10.0)
    theta0, P0 = c.rls.theta.copy(), c.rls.P.copy()
    after = []
    meas = lin.measurements()
    for k in range(200):
        t = lin.t_s
        if t < 10.1:
            meas = dict(meas, v_pcc_mag_pu=0.2)
        out = c.step(meas)
        after.append((t, set(out["flags"]), c.rls.theta.copy(), c.rls.P.copy()))
        meas = lin.step(out["pitch_cmd_deg"], 2.0 if t < 10.3 else 0.0)
    return c, theta0, P0, after


def test_identification_pauses_through_a_voltage_dip_and_its_hold():
    # id_freeze_v_pu: while |V_pcc| < 0.9 pu and for id_freeze_hold_s (0.5 s) after it is back, no RLS update and
    # no forgetting: the estimate and its covariance are exactly those before the dip (a fault's speed excursion
    # comes from P_e, not from the pitch). From 0.5 s after the dip the RLS updates again. Without the option the
    # same dip moves the estimate within the first samples.
    c, theta0, P0, after = _dip_run(0.9)
    frozen = [a for a in after if a[0] < 10.1 + 0.5 - 1e-9]
    assert len(frozen) == 60 and all("id_frozen" in f for _, f, _, _ in frozen)
    assert all(np.array_equal(th, theta0) and np.array_equal(P, P0) for _, _, th, P in frozen)
    later = [a for a in after if a[0] > 10.6 + 0.02]
    assert later and all("id_frozen" not in f for _, f, _, _ in later)
    assert not np.array_equal(later[-1][2], theta0)
    assert c.adaptive
    _, theta0, _, free = _dip_run(0.0)
    assert not any("id_frozen" in f for _, f, _, _ in free)
    assert not np.array_equal(free[5][2], theta0)


def test_identification_pauses_while_the_command_is_at_a_position_limit():
    # id_freeze_at_limit: a command held at a pitch position limit (here the upper one, set 1 deg above the trim
    # pitch, with a +2 m/s wind step pushing the command there) carries no information on B; the RLS neither
    # updates nor forgets (covariance unchanged) while it stays there.
    lin = LinearPlant(16.0)
    c = build_controller("str", {"id_freeze_at_limit": True, "pitch_max_deg": lin.pitch0_deg + 1.0})
    run_linear(c, lin, lambda t: 0.0, 5.0)
    n0 = c.rls.n_updates
    meas = lin.measurements()
    P_seen = []
    for k in range(300):
        out = c.step(meas)
        P_seen.append((("pos_limited" in out["flags"]), c.rls.P.copy(), c.rls.n_updates))
        meas = lin.step(out["pitch_cmd_deg"], 2.0)
    at_limit = [i for i, (lim, _, _) in enumerate(P_seen) if lim]
    assert len(at_limit) > 20
    i0 = at_limit[0]
    # the samples after one at the limit: no update, P exactly unchanged
    frozen = [i for i in at_limit[:-1] if i + 1 in at_limit]
    assert frozen and all(P_seen[i + 1][2] == P_seen[i][2] and np.array_equal(P_seen[i + 1][1], P_seen[i][1])
                          for i in frozen)
    assert P_seen[i0][2] > n0


def test_law_speed_filter_acts_on_the_proportional_path_only():
    # Reference: the fallback gains and the exact discretisation of a first-order low-pass (tau 0.05 s, Ts 0.01 s).
    # A speed step of 0.005 pu at a constant reference: the integral on the (unfiltered) error moves the command by
    # Ki Ts 0.005 at once, the proportional action on the filtered speed by Kp (1 - exp(-Ts/tau)) 0.005; one
    # sample later the filtered speed has moved by exp(-Ts/tau) (1 - exp(-Ts/tau)) 0.005 more. 1e-9 deg.
    c = build_controller("str", {"dither_deg": 0.0, "min_updates": 10 ** 9, "pe_source": "measured",
                                 "error_mode": "paper", "pitch_rate_max_deg_s": 100.0, "law_speed_filter_s": 0.05})
    u = [c.step(_meas(TS * k, 1.20, 2.0))["pitch_cmd_deg"] for k in range(5)]
    u += [c.step(_meas(TS * k, 1.205, 2.0))["pitch_cmd_deg"] for k in (5, 6)]
    du = np.diff(u)
    g = 1.0 - np.exp(-TS / 0.05)
    assert abs(du[-2] - (KI * TS + KP * g) * 0.005) < 1e-9
    assert abs(du[-1] - (KI * TS + KP * g * (1.0 - g)) * 0.005) < 1e-9


# --- the turbine prior (rls_prior = "turbine") ------------------------------------------------------------------
def _prior_params():
    return TurbineParams(h_s=4.95, p_rated_pu=1.1)


def test_wind_from_power_inverts_the_rotor_power():
    # Reference: P_m = Cp(lambda, beta) / Cp(8.1, 0) (v / 12)^3 at lambda = 8.1 (w / 1.2) / (v / 12): at 10 m/s,
    # 1.0 pu and 0 deg the rotor is at lambda_opt and P_m = (10/12)^3 = 0.5787 pu; the estimate finds 10 m/s back
    # (1e-6 m/s), and each (speed, pitch, wind) of a grid its own wind.
    plant = TurbinePlant(_prior_params())
    assert plant.wind_from_power(1.0, 0.0, (10.0 / 12.0) ** 3) == pytest.approx(10.0, abs=1e-6)
    for w, b, v in [(1.2, 18.8, 18.0), (1.15, 3.0, 13.0), (1.24, 26.0, 24.5)]:
        assert plant.wind_from_power(w, b, plant.p_mech_pu(w, b, v)) == pytest.approx(v, abs=1e-6)
    with pytest.raises(ValueError, match="no wind"):
        plant.wind_from_power(1.2, 0.0, 50.0)          # 50 pu: no wind up to 60 m/s gives it


def test_prior_arx_on_the_mppt_branch_matches_the_analytic_linearisation():
    # Reference, by hand: at lambda_opt (dCp/dlambda = 0) and in balance (P_m = P_e) on the MPPT law
    # P_e = k w^3 (k = 1/1.2^3), d(dw/dt)/dw = -3 k w / (2 H) = -0.17536 /s at w = 1.0 pu (10 m/s, 0 deg, H 4.95 s);
    # with the 0.3 s servo the ZOH model at 10 ms has its poles at exp(-0.17536 Ts) and exp(-Ts / 0.3) (1e-6) and
    # the static gain of the continuous model, a12 / -a11 (1e-6 relative); a11 itself within 1e-4.
    tp = _prior_params()
    a1, a2, b1, b2 = prior_arx(tp, 1.0, 0.0, (10.0 / 12.0) ** 3, 0.01)
    a11 = -3.0 / 1.2 ** 3 * 1.0 / (2 * 4.95)
    poles = np.sort(np.roots([1.0, a1, a2]).real)
    np.testing.assert_allclose(poles, np.sort([np.exp(-0.01 / 0.3), np.exp(a11 * 0.01)]), atol=1e-6)
    A, _, _ = TurbinePlant(tp).linearize_at(1.0, 0.0, 10.0)
    assert A[0, 0] == pytest.approx(a11, rel=1e-4)     # 8.1 is eq. 3's lambda_opt to 3 digits: 3e-5 from dCp/dlambda
    assert (b1 + b2) / (1 + a1 + a2) == pytest.approx(A[0, 1] / -A[0, 0], rel=1e-6)


def _prior_meas(t=0.0, p_mw=2.0):
    # above rated: 1.2 pu, 18.8 deg, rated power (the 18 m/s trim of the one-mass model)
    return {"t_s": t, "omega_r_pu": 1.2, "p_e_mw": p_mw, "rated_mw": 2.0, "pitch_deg": 18.8}


def test_turbine_prior_starts_the_rls_and_the_adaptive_law_at_the_first_sample():
    # With rls_prior = "turbine" the first sample's estimate is prior_arx at its operating point (the sampling-zero
    # numerator: b1 = b2 = their mean; 1e-12) and the mode is adaptive; without it the STR starts in its fallback
    # with a zero estimate; with a power no wind gives, the prior is skipped (flag prior_failed) and the STR falls back.
    common = {"pe_source": "measured", "b_structure": "sampling_zero", "dither_deg": 0.0}
    c = build_controller("str", dict(common, rls_prior="turbine"))
    out = c.step(_prior_meas())
    a1, a2, b1, b2 = prior_arx(_prior_params(), 1.2, 18.8, 1.0, 0.01)
    assert out["mode"] == "adaptive" and "prior_turbine" in out["flags"]
    np.testing.assert_allclose([out["a1"], out["a2"], out["b1"], out["b2"]],
                               [a1, a2, 0.5 * (b1 + b2), 0.5 * (b1 + b2)], rtol=1e-12)
    assert out["kp"] > 0.0                              # the pole-shifting design of the prior, not the fallback's
    plain = build_controller("str", common).step(_prior_meas())
    assert plain["mode"] == "fallback" and plain["a1"] == 0.0
    bad = build_controller("str", dict(common, rls_prior="turbine")).step(_prior_meas(p_mw=100.0))
    assert bad["mode"] == "fallback" and "prior_failed" in bad["flags"]


@pytest.mark.parametrize("omega", [0.0, 1e-6, 0.05, 0.7, 1.2, 2.9])
def test_turbine_prior_on_any_first_sample_gives_a_finite_command(omega):
    # Whatever the first sample (a rotor at standstill with a little power, negative or huge power, pitch at the
    # ends of its range): the prior is taken or skipped (prior_failed), never an internal error or a held command.
    for p_pu, pitch in [(-1.0, 0.0), (0.0, 27.0), (1e-4, 0.0), (1e-3, 27.0), (0.5, 90.0), (1.0, -10.0), (1e4, 10.0)]:
        c = build_controller("str", {"pe_source": "measured", "rls_prior": "turbine"})
        out = c.step({"t_s": 0.0, "omega_r_pu": omega, "p_e_mw": 2.0 * p_pu, "rated_mw": 2.0, "pitch_deg": pitch})
        assert np.isfinite(out["pitch_cmd_deg"]) and not out["held"], (omega, p_pu, pitch, out["flags"])
        assert ("prior_turbine" in out["flags"]) != ("prior_failed" in out["flags"])


# --- the drive-train notch on eq. 34's S path (law_speed_notch_hz) ----------------------------------------------
def test_notch_is_the_prewarped_bilinear_notch():
    # Reference: scipy.signal.bilinear of the analog notch (s^2 + wa^2) / (s^2 + 2 zeta wa s + wa^2) at the prewarped
    # wa = 2/Ts tan(w0 Ts / 2) (1e-12); a 1.8 Hz sine is removed (steady amplitude < 1e-6 of its input), a constant
    # passes unchanged (1e-12), a 0.2 Hz sine with the analog gain at its prewarped frequency (1e-3).
    from scipy import signal

    from hil.control.controllers import Notch
    ts, f0, zeta = 0.01, 1.8, 0.5
    n = Notch(f0, zeta, ts)
    wa = 2.0 / ts * np.tan(np.pi * f0 * ts)
    b, a = signal.bilinear([1.0, 0.0, wa * wa], [1.0, 2 * zeta * wa, wa * wa], fs=1.0 / ts)
    np.testing.assert_allclose(n.b, b, atol=1e-12)
    np.testing.assert_allclose(n.a, a[1:], atol=1e-12)
    t = np.arange(4000) * ts

    def through(x):
        f = Notch(f0, zeta, ts)
        return np.array([f.step(v, reset=(i == 0)) for i, v in enumerate(x)])
    assert np.abs(through(np.sin(2 * np.pi * f0 * t))[-500:]).max() < 1e-6
    np.testing.assert_allclose(through(np.full(100, 1.2)), 1.2, atol=1e-12)
    w = 2.0 / ts * np.tan(np.pi * 0.2 * ts)
    gain = (wa * wa - w * w) / np.hypot(wa * wa - w * w, 2 * zeta * wa * w)
    assert np.abs(through(np.sin(2 * np.pi * 0.2 * t))[-1000:]).max() == pytest.approx(gain, rel=1e-3)
    with pytest.raises(ValueError, match="Nyquist"):
        Notch(60.0, 0.5, ts)


def test_notch_keeps_the_drive_train_mode_out_of_the_command():
    # The fallback's eq. 34 law (Kp 150 deg/pu, Ki 25 deg/(pu s)) on a speed with a 1.8 Hz ripple of 1e-3 pu: without
    # the notch the command ripples by about Kp x 1e-3 = 0.15 deg; with it by the integral's Ki Ts x 1e-3 / (2 sin(pi f
    # Ts)) = 2.2e-3 deg only (below 5 % of it).
    def ripple(notch_hz):
        c = build_controller("str", {"dither_deg": 0.0, "min_updates": 10 ** 9, "pe_source": "measured",
                                     "error_mode": "paper", "law_speed_notch_hz": notch_hz, "omega_ref_method": "fixed",
                                     "omega_ref_fixed_pu": 1.2})
        u = [c.step({"t_s": k * TS, "omega_r_pu": 1.2 + 1e-3 * np.sin(2 * np.pi * 1.8 * k * TS), "p_e_mw": 2.0,
                     "rated_mw": 2.0, "pitch_deg": 10.0})["pitch_cmd_deg"] for k in range(3000)]
        return np.ptp(u[-500:]) / 2
    plain, notched = ripple(0.0), ripple(1.8)
    assert plain == pytest.approx(KP * 1e-3, rel=0.1)
    assert notched < 0.05 * plain


def test_notch_above_nyquist_is_a_clear_config_error():
    from hil.validate import ValidationError
    with pytest.raises(ValidationError, match="Nyquist"):
        build_controller("str", {"ts_s": 0.1, "law_speed_notch_hz": 5.0})
