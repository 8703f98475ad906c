"""DFIG wind turbine in the study area: aerodynamics, steady state, overspeed, FRT, servo, Q/V, determinism."""
import copy
import math

import numpy as np
import pytest

from hil.emt.dfig import cp, cp_optimum
from hil.emt.study_area import EXAMPLE_CONFIG, StudyArea


def _cfg(wind=10.0, pitch=0.0, **dfig):
    c = copy.deepcopy(EXAMPLE_CONFIG)
    c["turbines"][0]["wind_mps"] = wind
    c["turbines"][0]["pitch_deg"] = pitch
    c["turbines"][0]["dfig"] = dict(dfig)
    return c


def _run(sa, n, inputs=None):
    return [sa.advance_exchange(inputs or {}) for _ in range(n)]


@pytest.mark.reference
def test_cp_curve_facts():
    """Cp eq. 3 with c1..c6 = 0.5176, 116, 0.4, 5, 21, 0.0068. Source: DESIGN 5 (checked numerically):
    lambda_opt 8.1, Cp_max 0.48 at 0 deg, 0.358 at 5 deg, 0.256 at 10 deg. Tolerance 0.5 %."""
    lam, cmax = cp_optimum(0.0)
    assert abs(lam - 8.1) < 0.05
    assert abs(cmax - 0.48) / 0.48 < 5e-3
    assert abs(cp_optimum(5.0)[1] - 0.358) / 0.358 < 5e-3
    assert abs(cp_optimum(10.0)[1] - 0.256) / 0.256 < 5e-3
    assert cp(8.1, 0.0) > cp(6.0, 0.0) and cp(8.1, 0.0) > cp(10.0, 0.0)


@pytest.mark.reference
def test_steady_state_power_vs_wind_matches_cp_model():
    """Between cut-in (6 m/s) and rated (12 m/s) the settled electrical output matches the Cp model:
    P_cp = Cp(lambda, beta)/Cp_max * 200 MW * (v/12)^3 at the measured turbine speed, and the MPPT ideal
    Cp_max curve (lambda = lambda_opt). Source: paper eq. 1-3 and Table 1. Tolerance 2 % (losses included).
    The speed follows lambda_opt: w_r = 1.2 v / 12 within 1 %."""
    for v in (6.0, 8.0, 10.0, 12.0):
        sa = StudyArea(_cfg(v))
        ms = _run(sa, 600)
        t = sa.turbines[0]
        p_e = np.mean([m["turbines"]["WT1"]["p_e_mw"] for m in ms[-100:]])
        w_t = ms[-1]["turbines"]["WT1"]["omega_t_pu"]
        p_cp = t.p_aero_pu(w_t, v, 0.0) * t.s_va * 1e-6
        p_mppt = 200.0 * (v / 12.0) ** 3
        assert abs(p_e - p_cp) / p_cp < 0.02, v
        assert abs(p_e - p_mppt) / p_mppt < 0.02, v
        assert abs(ms[-1]["turbines"]["WT1"]["omega_r_pu"] - 1.2 * v / 12) < 0.01 * 1.2 * v / 12


def test_above_rated_constant_pitch_overspeeds():
    """At 15 m/s with the pitch held at 0 deg the electrical power is limited to 1.1 x the 200 MW rating (the
    2.2 MVA generator, paper Table 1) and the rotor accelerates past the 1.239 pu where the tracking law reaches
    that limit (nothing inside the EMT model limits the speed: that is the pitch controller's job)."""
    sa = StudyArea(_cfg(15.0, 0.0))
    ms = _run(sa, 3000)
    w = np.array([m["turbines"]["WT1"]["omega_r_pu"] for m in ms])
    assert w[-1] - w[0] > 0.05 and w[-1] > 1.25
    assert np.all(np.diff(w[::100]) > 0)
    p = np.mean([m["turbines"]["WT1"]["p_e_mw"] for m in ms[-200:]])
    assert abs(p - 220.0) / 220.0 < 0.03


@pytest.mark.reference
def test_drive_train_and_power_limit_match_ge():
    """Drive-train inertias against GE 1.5 MW (Clark, Miller, Sanchez-Gasca, 'Modeling of GE Wind Turbine-Generators
    for Grid Studies' v4.5, 2010; PSS/E WT3T1 data H 4.94 s, Htfrac 0.875): total H within 1 % of 4.94 s, turbine
    share within 1 % of 0.875 (the 1.8 Hz shaft mode is checked on the simulated shaft torque,
    test_drive_train_torsional_mode). Power limit of the torque law, worked out by hand on the 2.2 MVA machine base of
    a 2.0 MW unit (paper Table 1): rating 2.0 / 2.2 = 0.909091 pu at rated speed 1.2 pu; at 1.0 pu speed
    0.909091 / 1.2^3 = 0.526094 pu; 1.1 x the rating = 1.0 pu (the generator's MVA) from 1.2 x 1.1^(1/3) = 1.238736 pu
    up (1.3 pu: still 1.0). Tolerance 1e-6 (the hand rounding)."""
    from hil.emt.dfig import DEFAULTS, DfigTurbine
    ht, hg = DEFAULTS["h_turb_s"], DEFAULTS["h_gen_s"]
    assert abs((ht + hg) - 4.94) / 4.94 < 0.01
    assert abs(ht / (ht + hg) - 0.875) / 0.875 < 0.01
    t = DfigTurbine("t", {}, "LV", "PCC", 230.0)
    for w, p in ((1.2, 0.909091), (1.0, 0.526094), (1.238736, 1.0), (1.3, 1.0)):
        assert t.p_ref_pu(w) == pytest.approx(p, abs=1e-6), w
    assert t.p_ref_pu(1.23) < 1.0 - 1e-3       # below the limit just under 1.2387 pu (0.909091 (1.23 / 1.2)^3 = 0.979)


def test_three_phase_fault_at_pcc_ride_through_and_recovery():
    """Three-phase fault at the PCC for 6 cycles (0.1 s): no numerical divergence, the crowbar acts, and the
    turbine recovers: 1.3 s after clearing P within 3 % and V_pcc within 1 % of prefault."""
    c = _cfg(11.0)
    c["faults"][0].update({"t_on_s": 0.2, "t_off_s": 0.2 + 6 / 60})
    sa = StudyArea(c)
    ms = _run(sa, 1600)
    p = np.array([m["turbines"]["WT1"]["p_e_mw"] for m in ms])
    v = np.array([m["turbines"]["WT1"]["v_pcc_pu"] for m in ms])
    w = np.array([m["turbines"]["WT1"]["omega_r_pu"] for m in ms])
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(w))
    assert min(v[210:290]) < 0.1                         # the fault is real
    assert ms[-1]["turbines"]["WT1"]["crowbar_count"] >= 1
    assert np.max(np.abs(w - w[0])) < 0.1
    p0, v0 = np.mean(p[100:190]), np.mean(v[100:190])
    assert abs(np.mean(p[-100:]) - p0) / p0 < 0.03
    assert abs(np.mean(v[-100:]) - v0) / v0 < 0.01
    for m in ms[-5:]:
        assert np.all(np.isfinite(m["boundaries"]["B1"]["v_samples_kv"]))


def test_single_phase_fault_is_ridden_through():
    """Single-phase-to-ground fault at the PCC for 6 cycles: finite, and recovers (P within 3 %)."""
    c = _cfg(10.0)
    c["faults"] = [{"name": "F1", "bus": "PCC1", "kind": "1ph", "phase": "a", "r_ohm": 1.0,
                    "t_on_s": 0.1, "t_off_s": 0.2}]
    sa = StudyArea(c)
    ms = _run(sa, 1500)
    p = np.array([m["turbines"]["WT1"]["p_e_mw"] for m in ms])
    assert np.all(np.isfinite(p))
    assert abs(np.mean(p[-100:]) - np.mean(p[:90])) / np.mean(p[:90]) < 0.03


def test_pitch_servo_rate_and_angle_limits():
    """Pitch command step 0 -> 20 deg: the applied pitch moves at <= 10 deg/s (first-order servo, 0.3 s),
    exactly 10 deg/s while (cmd - beta)/tau exceeds it; a 60 deg command stops at the 45 deg limit."""
    sa = StudyArea(_cfg(14.0, 0.0))
    ms = _run(sa, 3000, {"pitch_cmd_deg": {"WT1": 20.0}})
    b = np.array([m["turbines"]["WT1"]["pitch_deg"] for m in ms])
    rate = np.diff(b) / 1e-3
    assert np.max(rate) <= 10.0 + 1e-9
    assert abs(b[499] - 5.0) < 1e-6          # 0.5 s at the rate limit
    assert abs(b[-1] - 20.0) < 0.1
    ms = _run(sa, 5000, {"pitch_cmd_deg": {"WT1": 60.0}})
    assert abs(ms[-1]["turbines"]["WT1"]["pitch_deg"] - 45.0) < 1e-9


def test_pitching_reduces_power_and_speed():
    """At 14 m/s, pitching to 10 deg reduces the aerodynamic torque: the speed falls below its
    constant-pitch trajectory and the mechanical power drops (Cp_max(10 deg) = 0.256 < 0.48)."""
    sa0 = StudyArea(_cfg(14.0))
    sa1 = StudyArea(_cfg(14.0))
    m0 = _run(sa0, 3000)[-1]["turbines"]["WT1"]   # 3 s: the GE drive train (H 4.95 s) responds slower
    m1 = _run(sa1, 3000, {"pitch_cmd_deg": {"WT1": 10.0}})[-1]["turbines"]["WT1"]
    assert m1["omega_r_pu"] < m0["omega_r_pu"] - 0.02
    assert m1["p_mech_mw"] < m0["p_mech_mw"]


def test_reactive_power_and_voltage_control():
    """Q mode: q_ref 40 Mvar is delivered (within 2 Mvar). V mode: V_pcc follows v_ref 1.01 pu (0.003)."""
    sa = StudyArea(_cfg(10.0))
    ms = _run(sa, 800, {"q_ref_mvar": {"WT1": 40.0}})
    q = np.mean([m["turbines"]["WT1"]["q_mvar"] for m in ms[-100:]])
    assert abs(q - 40.0) < 2.0
    sa = StudyArea(_cfg(10.0, q_mode="v", v_ref_pu=1.01))
    ms = _run(sa, 1500)
    assert abs(ms[-1]["turbines"]["WT1"]["v_pcc_pu"] - 1.01) < 3e-3


def test_steady_shaft_torque_equals_aero_torque():
    """Two-mass drive train at steady state (10 m/s): shaft torque = aerodynamic torque = electrical
    torque within 0.5 %; measurement keys carry units."""
    sa = StudyArea(_cfg(10.0))
    m = _run(sa, 400)[-1]["turbines"]["WT1"]
    assert abs(m["t_shaft_pu"] - m["t_mech_pu"]) / m["t_mech_pu"] < 5e-3
    assert abs(m["t_elec_pu"] - m["t_mech_pu"]) / m["t_mech_pu"] < 5e-3
    for k in ("omega_r_pu", "p_e_mw", "q_mvar", "pitch_deg", "v_pcc_pu", "x_pu", "t_mech_pu", "wind_mps",
              "t_shaft_pu", "v_pcc_phasor_pu", "v_boundary_phasor_pu"):
        assert k in m


def test_deterministic_bit_identical():
    """Same config and inputs (with a fault and changing wind/pitch/Norton) give bit-identical outputs."""
    c = _cfg(11.0)
    c["faults"][0].update({"t_on_s": 0.05, "t_off_s": 0.15})
    outs = []
    for _ in range(2):
        sa = StudyArea(c)
        rec = []
        for k in range(300):
            m = sa.advance_exchange({"wind_mps": {"WT1": 11.0 + 0.001 * k}, "pitch_cmd_deg": {"WT1": 0.01 * k},
                                     "i_norton_pu": {"B1": [0.001 * k, 0.0]}})
            rec.append(np.concatenate([m["boundaries"]["B1"]["v_samples_kv"].ravel(),
                                       m["boundaries"]["B1"]["i_samples_ka"].ravel(),
                                       [m["turbines"]["WT1"][x] for x in ("omega_r_pu", "p_e_mw", "q_mvar")]]))
        outs.append(np.array(rec))
    assert np.array_equal(outs[0], outs[1])


def test_two_turbines_two_boundaries():
    """IEEE 39-style study area: wind farms at boundary buses 17 and 26 (two turbines, two ports) settle to
    their own MPPT powers (2 %)."""
    c = copy.deepcopy(EXAMPLE_CONFIG)
    b = c["boundaries"][0]
    t = c["turbines"][0]
    c["boundaries"] = [{**copy.deepcopy(b), "name": "B17", "kv": 345.0},
                       {**copy.deepcopy(b), "name": "B26", "kv": 345.0}]
    t1 = {**copy.deepcopy(t), "name": "WT17", "boundary": "B17", "pcc_bus": "P17", "pcc_kv": 345.0, "wind_mps": 9.0}
    t2 = {**copy.deepcopy(t), "name": "WT26", "boundary": "B26", "pcc_bus": "P26", "pcc_kv": 345.0, "wind_mps": 11.0}
    for tt in (t1, t2):
        tt["transformers"][1]["v2_kv"] = 345.0
    c["turbines"] = [t1, t2]
    c["faults"] = []
    sa = StudyArea(c)
    ms = _run(sa, 500)
    for name, v in (("WT17", 9.0), ("WT26", 11.0)):
        p = np.mean([m["turbines"][name]["p_e_mw"] for m in ms[-100:]])
        ex = 200.0 * (v / 12) ** 3
        assert abs(p - ex) / ex < 0.02
    assert set(ms[-1]["boundaries"]) == {"B17", "B26"}


def test_config_errors_name_key_and_allowed_values():
    """Unknown keys and bad values fail with the key and the allowed values."""
    c = _cfg(10.0)
    c["turbines"][0]["windspeed"] = 3
    with pytest.raises(ValueError, match="windspeed"):
        StudyArea(c)
    c = _cfg(10.0)
    c["faults"][0]["kind"] = "2ph"
    with pytest.raises(ValueError, match="allowed"):
        StudyArea(c)


def test_example_configs_build_and_hold_steady():
    """Every shipped example config builds and holds its initial steady state for 0.2 s (P within 1 %)."""
    from hil.emt import EXAMPLE_CONFIGS
    for name, c in EXAMPLE_CONFIGS.items():
        sa = StudyArea(c)
        ms = _run(sa, 200)
        for t in ms[0]["turbines"]:
            p0, p1 = ms[0]["turbines"][t]["p_e_mw"], ms[-1]["turbines"][t]["p_e_mw"]
            assert abs(p1 - p0) / p0 < 0.01, (name, t)


def test_bad_inputs_are_rejected_with_allowed_names():
    sa = StudyArea(_cfg(10.0))
    with pytest.raises(ValueError, match="allowed"):
        sa.advance_exchange({"pitch_cmd_deg": {"WT9": 1.0}})
    with pytest.raises(ValueError, match="unknown input keys"):
        sa.advance_exchange({"pitch": {"WT1": 1.0}})


def test_fault_ride_through_with_fdne_boundary():
    """Same 6-cycle PCC fault with the boundary as FDNE (trapezoidal R-L of the Thevenin impedance) + Norton:
    finite, recovers (P within 3 %), and tracks the Thevenin run (P within 2 % of it at the end)."""
    from hil.emt.commands import bench_config
    res = []
    for eq in ("fdne", "thevenin"):
        c = bench_config(eq)
        c["turbines"][0]["wind_mps"] = 11.0
        c["faults"][0].update({"t_on_s": 0.2, "t_off_s": 0.3})
        sa = StudyArea(c)
        ms = _run(sa, 1500)
        p = np.array([m["turbines"]["WT1"]["p_e_mw"] for m in ms])
        assert np.all(np.isfinite(p))
        assert abs(np.mean(p[-100:]) - np.mean(p[100:190])) / np.mean(p[100:190]) < 0.03
        res.append(p)
    assert abs(np.mean(res[0][-100:]) - np.mean(res[1][-100:])) / np.mean(res[1][-100:]) < 0.02


def test_paper_eq39_power_from_reported_phasors():
    """Paper eq. 39 with the reported PCC and boundary phasors and X (connection R = 0):
    V_pcc V_B sin(d_pcc - d_B) / X x S_base equals the turbine output minus transformer losses (1 %)."""
    c = _cfg(10.0)
    c["turbines"][0]["connection"] = {"r_pu": 0.0, "x_pu": 0.05}
    sa = StudyArea(c)
    m = _run(sa, 100)[-1]["turbines"]["WT1"]
    vp, vb = m["v_pcc_phasor_pu"], m["v_boundary_phasor_pu"]
    import cmath
    p39 = abs(vp) * abs(vb) * math.sin(cmath.phase(vp) - cmath.phase(vb)) / m["x_pu"] * 100.0
    assert abs(p39 - m["p_e_mw"]) / m["p_e_mw"] < 0.01


def test_gsc_reactive_current_set_point():
    """GSC reactive-current control: a 0.1 pu capacitive set point at 10 m/s starts in steady state
    (P within 1 % over 0.3 s, total Q still at q_ref = 0 through the RSC loop within 2 Mvar)."""
    sa = StudyArea(_cfg(10.0, gsc_iq_ref_pu=0.1))
    ms = _run(sa, 300)
    p = [m["turbines"]["WT1"]["p_e_mw"] for m in ms]
    assert abs(p[-1] - p[0]) / p[0] < 0.01
    assert abs(np.mean([m["turbines"]["WT1"]["q_mvar"] for m in ms[-50:]])) < 2.0


@pytest.mark.reference
@pytest.mark.parametrize("wind", [6.0, 10.0, 12.0])
def test_machine_power_balance_and_analytic_steady_state(wind):
    """Energy consistency of the machine as interfaced to the network (voltage behind reactance, rotor flux
    exponential integrator): terminal P = T_e w_r - (Rs |i_s|^2 + Rr |i_r|^2 + Rf |i_g|^2) from the EMT
    currents, and the EMT steady state equals the analytic dq steady state (T_e = T_m, P_e).
    Source: power balance of the dq induction machine. Tolerance 1e-4 relative (slip 0.4, 0, -0.2)."""
    from hil.emt import kernel as K
    sa = StudyArea(_cfg(wind))
    t, sim = sa.turbines[0], sa.sim
    X = sa.init_phasors
    vs0 = sim.pos_seq(X[list(sa.net.bus(t.bus_lv))]) / t.vb_rms
    s_an, is_an, jg_an, _, _ = t.steady_state(vs0, wind, 0.0, 0.0)
    pe_an = -(vs0 * np.conj(is_an + jg_an)).real
    _run(sa, 300)
    s = sim.tb_s[0]
    th0 = sim.w0 * sim.k * sim.dt

    def sv(x):
        return complex((2 / 3) * (x[0] - 0.5 * x[1] - 0.5 * x[2]), (x[1] - x[2]) / math.sqrt(3)) * np.exp(-1j * th0)
    ib, vb = math.sqrt(2) * t.ib_rms, math.sqrt(2) * t.vb_rms
    isv, jg = sv(sim.g_j[t.g_machine]) / ib, sv(sim.g_j[t.g_gsc]) / ib
    vs = sv(sim.x[list(sa.net.bus(t.bus_lv))]) / vb
    ir = (complex(s[K.S_PSIRD], s[K.S_PSIRQ]) - t.lm * isv) / t.lr
    te = -t.lm * (np.conj(ir) * isv).imag
    loss = t.rs * abs(isv) ** 2 + t.rr * abs(ir) ** 2 + t.cfg["rf_pu"] * abs(jg) ** 2
    pe = -(vs * np.conj(isv + jg)).real
    assert abs(te * s[K.S_WR] - loss - pe) / pe < 1e-4
    assert abs(te - s[K.S_TM]) / s[K.S_TM] < 1e-4
    assert abs(pe - pe_an) / pe_an < 1e-4


def test_measurements_plain_is_json():
    """plain() keeps every value (JSON round trip of the first exchange at 10 m/s, compared leaf by leaf with the
    measurements: complex -> [re, im], arrays -> nested lists, numpy scalars -> Python numbers, bools stay bools), and
    the values are the boundary's: 20 samples per exchange (dt 50 us, 1 ms), balanced three-phase, so every sample
    has v_a + v_b + v_c = 0 and v_a^2 + v_b^2 + v_c^2 = 1.5 V_peak^2 with V_peak = |v_pu| x 230 kV x sqrt(2/3)
    (= 187.79 kV per pu), likewise the current with I_peak = |i_pu| x 100 MVA / (sqrt(3) 230 kV) x sqrt(2)
    (= 0.35500 kA per pu). Tolerances: exact for the round trip; 1e-9 of the peak for the sum; 1e-4 for the
    magnitude (measured 3.6e-8 for v, 7.6e-6 for i: the phasor is the exchange's fundamental, the samples are
    instantaneous)."""
    import json
    from hil.emt.study_area import plain
    sa = StudyArea(_cfg(10.0))
    m = sa.advance_exchange({})
    j = json.loads(json.dumps(plain(m)))

    def same(a, b, where):
        if isinstance(a, dict):
            assert isinstance(b, dict) and set(a) == set(b), where
            for k in a:
                same(a[k], b[k], f"{where}.{k}")
        elif isinstance(a, complex):
            assert b == [a.real, a.imag], where
        elif isinstance(a, np.ndarray):
            assert np.array_equal(np.asarray(b), a) and np.asarray(b).shape == a.shape, where
        elif isinstance(a, (bool, np.bool_)):
            assert b is bool(a), where
        else:
            assert b == a and type(b) in (int, float, str), (where, a, b)
    same(m, j, "m")
    b1 = j["boundaries"]["B1"]
    v, i = np.array(b1["v_samples_kv"]), np.array(b1["i_samples_ka"])
    assert v.shape == (20, 3) and i.shape == (20, 3)
    vpk = abs(complex(*b1["v_pu"])) * 230.0 * math.sqrt(2 / 3)
    ipk = abs(complex(*b1["i_pu"])) * 100.0 / (math.sqrt(3) * 230.0) * math.sqrt(2)
    assert abs(vpk - 187.64) < 0.01 and abs(ipk - 0.40922) < 1e-4     # 0.99920 pu and 1.15273 pu, the values here
    for x, pk in ((v, vpk), (i, ipk)):
        assert np.max(np.abs(x.sum(axis=1))) < 1e-9 * pk
        assert np.max(np.abs(np.sqrt((x ** 2).sum(axis=1) / 1.5) - pk)) < 1e-4 * pk


@pytest.mark.reference
def test_drive_train_torsional_mode():
    """Two-mass drive train: after a wind step (10 -> 10.5 m/s) the simulated shaft torque rings at GE 1.5 MW's shaft
    mode, Freq1 = 1.8 Hz (Clark, Miller, Sanchez-Gasca, 'Modeling of GE Wind Turbine-Generators for Grid Studies'
    v4.5, 2010, PSS/E WT3T1), the published figure, not one re-derived from our defaults. Measured 1.785 Hz (the
    damped frequency: D = 1.5 pu gives zeta 0.06, sqrt(1 - zeta^2) = 0.998, and the MPPT torque law adds a little
    stiffness/damping). Tolerance 2 %."""
    sa = StudyArea(_cfg(10.0))
    _run(sa, 50)
    ms = _run(sa, 3000, {"wind_mps": {"WT1": 10.5}})
    tsh = np.array([m["turbines"]["WT1"]["t_shaft_pu"] for m in ms])
    x = tsh - np.convolve(tsh, np.ones(501) / 501, mode="same")     # remove the slow MPPT drift
    x = x[300:2700]
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x)), n=1 << 16))
    f = np.fft.rfftfreq(1 << 16, 1e-3)
    band = (f > 0.5) & (f < 5.0)
    f_pk = f[band][np.argmax(spec[band])]
    assert abs(f_pk - 1.8) / 1.8 < 0.02, f_pk
