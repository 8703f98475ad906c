"""Controller registry, parameter validation, and robustness to bad measurements (unit tests)."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.control import CONTROLLERS, TELEMETRY_KEYS, build_controller
from hil.control.controllers import MEAS_RANGES
from hil.control.plant import TurbinePlant


def good_meas(t_s=0.0, omega=1.21, pitch=5.0):
    m = TurbinePlant(omega_r_pu=omega, pitch_deg=pitch).measurements(16.0)
    m["t_s"] = t_s
    return m


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_registry_example_config_builds_and_steps(name):
    cls = CONTROLLERS[name]
    ctrl = build_controller(name, cls.example_config())
    out = ctrl.step(good_meas())
    assert set(TELEMETRY_KEYS) <= set(out)
    for k, v in out.items():
        if isinstance(v, float):
            assert math.isfinite(v), k
    assert 0.0 <= out["pitch_cmd_deg"] <= 27.0


def test_unknown_controller_and_unknown_key_and_bad_value():
    with pytest.raises(ValueError, match="unknown controller 'pid'.*allowed: none, pi, str"):
        build_controller("pid")
    with pytest.raises(ValueError, match=r"controller 'str': alfa = 0.9 is an unknown key \(allowed: keys .*\); "
                                         r"fix: remove alfa .*Did you mean 'alpha'"):
        build_controller("str", {"alfa": 0.9})
    with pytest.raises(ValueError, match=r"alpha = 1.5 is out of range \(allowed: float in \(0.0, 1.0\]"
                                         r".*fix: set alpha to a number in \(0.0, 1.0\], e.g. alpha = 0.98"):
        build_controller("str", {"alpha": 1.5})
    with pytest.raises(ValueError, match="extra_pole = 'papr' is not allowed.*'paper'.*fix: "):
        build_controller("str", {"extra_pole": "papr"})
    with pytest.raises(ValueError, match="forgetting = nan is not finite.*fix: "):
        build_controller("str", {"forgetting": float("nan")})
    with pytest.raises(ValueError, match="pitch_min_deg = 30.0 must be < pitch_max_deg .*fix: "):
        build_controller("pi", {"pitch_min_deg": 30.0})
    with pytest.raises(ValueError, match="kpp_deg_per_pu = 'x' has type str, expected float.*fix: "):
        build_controller("pi", {"kpp_deg_per_pu": "x"})


def _run_good(ctrl, n=300):
    out = None
    for k in range(n):
        out = ctrl.step(good_meas(t_s=k * 0.01, omega=1.21 + 0.005 * math.sin(k * 0.05)))
    return out


@pytest.mark.parametrize("name", ["str", "pi"])
@pytest.mark.parametrize("corrupt", ["nan_omega", "missing_omega", "inf_power", "string_field", "same_t",
                                     "older_t", "too_old", "nan_t", "negative_speed", "not_a_dict",
                                     "far_future_t", "future_of_now"])
def test_bad_measurement_holds_last_command(name, corrupt):
    ctrl = build_controller(name)
    last = _run_good(ctrl)
    t_next = 300 * 0.01
    m = good_meas(t_s=t_next)
    kw = {}
    if corrupt == "nan_omega":
        m["omega_r_pu"] = float("nan")
    elif corrupt == "missing_omega":
        del m["omega_r_pu"]
    elif corrupt == "inf_power":
        m["p_e_mw"] = float("inf")
        for k in ("v_pcc_mag_pu", "v_pcc_ang_rad", "v_b_mag_pu", "v_b_ang_rad", "x_pu"):
            m[k] = float("nan")
    elif corrupt == "string_field":
        m["omega_r_pu"] = "1.2"
    elif corrupt == "same_t":
        m["t_s"] = last["t_s"]
    elif corrupt == "older_t":
        m["t_s"] = last["t_s"] - 0.5
    elif corrupt == "too_old":
        kw["t_now_s"] = t_next + 1.0
    elif corrupt == "nan_t":
        m["t_s"] = float("nan")
    elif corrupt == "negative_speed":
        m["omega_r_pu"] = -0.3
    elif corrupt == "not_a_dict":
        m = None
    elif corrupt == "far_future_t":
        m["t_s"] = 1e6
    elif corrupt == "future_of_now":
        kw["t_now_s"] = t_next - 1.0
    out = ctrl.step(m, **kw)
    assert out["held"] and out["mode"] == "hold"
    assert out["pitch_cmd_deg"] == last["pitch_cmd_deg"]
    assert out["n_invalid"] + out["n_stale"] == 1
    # a good sample afterwards is accepted again
    out2 = ctrl.step(good_meas(t_s=t_next + 0.01))
    assert not out2["held"] and math.isfinite(out2["pitch_cmd_deg"])


@pytest.mark.parametrize("name", ["str", "pi"])
def test_one_far_future_timestamp_cannot_freeze_and_a_real_jump_is_taken_at_the_next_sample(name):
    """One sample with a far-future t_s is held (stale_jump) and the normal sequence goes on; a real jump (a long
    outage) costs one held sample: the next one that follows it within the bound is accepted."""
    ctrl = build_controller(name)
    _run_good(ctrl)
    out = ctrl.step(good_meas(t_s=1e9))
    assert out["held"] and "stale_jump" in out["flags"]
    for j in range(1, 20):                   # the genuine sequence is not stale afterwards
        assert not ctrl.step(good_meas(t_s=2.99 + 0.01 * j))["held"]
    t = 3.18 + 30.0                          # a 30 s outage: held once, then on the new time base
    assert "stale_jump" in ctrl.step(good_meas(t_s=t))["flags"]
    out = ctrl.step(good_meas(t_s=t + 0.01))
    assert not out["held"] and "gap" in out["flags"]
    assert not ctrl.step(good_meas(t_s=t + 0.02))["held"]


def test_normal_sequences_give_the_same_commands_with_any_jump_bound():
    """The jump check changes nothing for a regular sequence (bit-identical commands)."""
    a, b = build_controller("str"), build_controller("str", {"max_jump_s": 1e9})
    for k in range(400):
        m = good_meas(t_s=k * 0.01, omega=1.21 + 0.005 * math.sin(k * 0.05))
        assert a.step(dict(m)) == b.step(dict(m))


def test_none_controller_holds_zero_whatever_the_input():
    ctrl = build_controller("none")
    for m in (good_meas(), {"omega_r_pu": float("nan")}, {}, None):
        assert ctrl.step(m)["pitch_cmd_deg"] == 0.0


finite_or_bad = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.none(), st.text(max_size=2),
                          st.booleans(), st.floats(min_value=-2, max_value=30))
meas_strategy = st.dictionaries(st.sampled_from(sorted(MEAS_RANGES)), finite_or_bad, max_size=len(MEAS_RANGES))


@settings(max_examples=40, deadline=None)
@given(seq=st.lists(st.tuples(meas_strategy, st.booleans()), min_size=1, max_size=25),
       name=st.sampled_from(["str", "pi", "none"]))
def test_fuzzed_measurements_never_produce_bad_commands(seq, name):
    ctrl = build_controller(name)
    prev = None
    t = 0.0
    for fields, use_good in seq:
        t += 0.01
        m = good_meas(t_s=t) if use_good else {}
        m.update(fields)
        out = ctrl.step(m)
        cmd = out["pitch_cmd_deg"]
        assert math.isfinite(cmd) and 0.0 <= cmd <= 27.0
        if prev is not None:
            assert abs(cmd - prev) <= 10.0 * 0.01 + 1e-12
        prev = cmd
        for k in ("omega_ref_pu", "kp", "ki", "kd", "a1", "a2", "b1", "b2"):
            assert math.isfinite(out[k])


def test_first_command_is_bumpless_from_measured_pitch():
    for name in ("str", "pi"):
        out = build_controller(name).step(good_meas(pitch=12.0, omega=1.2))
        assert abs(out["pitch_cmd_deg"] - 12.0) <= 0.1 + 1e-12


def test_pe_source_phasor_requires_phasors_and_auto_falls_back():
    m = good_meas(t_s=0.0)
    m["v_b_ang_rad"] = float("nan")
    assert build_controller("str", {"pe_source": "phasor"}).step(m)["held"]
    out = build_controller("str", {"pe_source": "auto"}).step(m)
    assert not out["held"] and "pe_measured" in out["flags"]
    # phasor P_e on a system base: x_pu on 100 MVA, turbine 2 MW
    m2 = good_meas(t_s=0.0)
    m2.update({"v_pcc_mag_pu": 1.0, "v_pcc_ang_rad": 0.001, "v_b_mag_pu": 1.0, "v_b_ang_rad": 0.0, "x_pu": 0.05})
    out2 = build_controller("str", {"pe_source": "phasor", "x_base_mva": 100.0}).step(m2)
    assert out2["p_e_pu"] == pytest.approx(math.sin(0.001) / 0.05 * 100.0 / 2.0, rel=1e-12)
    # the MVA base may also come with the measurement (e.g. the EMT node's turbine MVA base), overriding the param
    m2["x_base_mva"] = 2.2
    out3 = build_controller("str", {"pe_source": "phasor", "x_base_mva": 100.0}).step(m2)
    assert out3["p_e_pu"] == pytest.approx(math.sin(0.001) / 0.05 * 2.2 / 2.0, rel=1e-12)
