"""Governor models of the TSA engine (hil/grid/governors.py, kernels.tgov1_f / ieeeg1_f): initialisation, bases,
droop at the new steady state, validation errors. Against ANDES: tests/grid/test_andes_governors.py."""
import numpy as np
import pytest

from hil.grid import kernels as K
from hil.grid.case import CaseError, load_case, with_governors
from hil.grid.tsa import TransientSimulator

from .andes_governors import IEEEG1_ANDES


def test_kundur_has_no_governors_by_default_ieee39_has_tgov1():
    """Example 12.6 has constant mechanical torque; the IEEE 39 case carries TGOV1 on all ten units."""
    k = TransientSimulator.from_case("kundur")
    assert np.all(k.P[:, K.P_GOV] == 0)
    i = TransientSimulator.from_case("ieee39")
    assert np.all(i.P[:, K.P_GOV] == K.GOV_TGOV1)
    off = TransientSimulator.from_case("ieee39", governor="off")
    assert np.all(off.P[:, K.P_GOV] == 0)
    with pytest.raises(ValueError, match="governor 'x'"):
        TransientSimulator.from_case("kundur", governor="x")


def test_turbine_rating_converts_droop_and_limits_to_machine_base():
    """IEEE 39 machines are on 100 MVA, their governors on tn_mva (G30: 1040 MVA): R and VMAX on the machine base."""
    sim = TransientSimulator.from_case("ieee39")
    k = sim.names.index("G30")
    assert sim.P[k, K.P_R] == pytest.approx(0.05 * 100 / 1040)
    assert sim.P[k, K.P_VMAX] == pytest.approx(1.01 * 1040 / 100)
    assert sim.P[k, K.P_VMIN] == pytest.approx(0.1 * 1040 / 100)


def test_ieee39_units_obey_their_droop_after_a_load_step():
    """300 MW constant-impedance load step at bus 16: 30 s later every unit's mechanical power has moved by
    -dw tn / R (MW, 2 %) and the speeds are equal (one frequency) within 1e-5 pu."""
    sim = TransientSimulator.from_case("ieee39", dt_s=0.005)
    pm0 = np.array([K.mech_power(sim.x, sim.P, k) for k in range(len(sim.names))])
    sim.simulate(1.0)
    sim.apply_event({"type": "load_step", "bus": 16, "dp_mw": 300.0})
    sim.advance(t_to_s=40.0)
    assert sim.failed_steps == 0
    pm = np.array([K.mech_power(sim.x, sim.P, k) for k in range(len(sim.names))])
    dw = sim.x.reshape(-1, K.NS)[:, K.S_OMEGA] - 1.0
    tn = np.array([g.governor["tn_mva"] for g in sim.case.generators])
    dpm_mw = (pm - pm0) * 100.0
    assert np.ptp(dw) < 1e-5
    assert np.abs(dw).max() > 1e-4
    np.testing.assert_allclose(dpm_mw, -dw * tn / 0.05, rtol=0.02)


@pytest.mark.parametrize("gov", ["tgov1_typical", "ieeeg1"])
def test_flat_start_with_governors(gov):
    """Every governor initialises at its machine's mechanical power: no drift over 5 s (1e-9)."""
    case = load_case("kundur", wind=False)
    case = with_governors(case, gov) if gov != "ieeeg1" else case
    if gov == "ieeeg1":
        for g in case.generators:
            g.governor = dict(IEEEG1_ANDES)
    sim = TransientSimulator.from_case(case, dt_s=0.005)
    assert sim.init_max_derivative < 1e-9
    x0 = sim.x.copy()
    sim.advance(t_to_s=5.0)
    assert np.max(np.abs(sim.x - x0)) < 1e-9
    pm = sim.machine_states()["G1"]["pm_pu"]
    assert pm == pytest.approx(sim.P[0, K.P_TM0], abs=1e-9)


def _kundur_with(gv):
    case = load_case("kundur", wind=False)
    for g in case.generators:
        g.governor = dict(gv)
    return case


@pytest.mark.parametrize("gv,match", [
    ({"model": "tgov1", "r_pu": 0.05, "t1_s": 0.5, "t2_s": 1, "t3_s": 3, "k_pu": 20}, "unknown key"),
    ({"model": "tgov1", "t1_s": 0.5, "t2_s": 1, "t3_s": 3}, "missing parameter 'r_pu'"),
    ({"model": "tgov1", "r_pu": 0.0, "t1_s": 0.5, "t2_s": 1, "t3_s": 3}, "r_pu = 0.0: must be > 0"),
    ({"model": "tgov1", "r_pu": 0.05, "t1_s": 0.5, "t2_s": 1, "t3_s": 3, "v_max_pu": 0.5}, "initial valve position"),
    (dict(IEEEG1_ANDES, k3=0.5), "k1 \\+ ... \\+ k8 = 0.9000"),
    (dict(IEEEG1_ANDES, uc_pu_s=0.1), "closing rate"),
    ({"model": "hygov"}, "not one of"),
])
def test_governor_errors_name_machine_key_and_fix(gv, match):
    with pytest.raises(ValueError, match=match):
        TransientSimulator.from_case(_kundur_with(gv))


def test_case_rejects_unknown_governor_keys_and_names():
    case = load_case("kundur")
    with pytest.raises(CaseError, match="tgov1_typical"):
        with_governors(case, "tgov2", "tsa.governors")
    assert all(g.governor is None for g in with_governors(load_case("ieee39"), "off").generators)
    assert load_case("ieee39").generators[0].governor is not None       # with_governors copies
