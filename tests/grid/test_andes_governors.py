"""Governors (TGOV1, IEEEG1) of the TSA engine against ANDES 2.0 (independent oracle, test extra: a missing andes
fails these tests, it does not skip them).

Case: Kundur Example 12.6 from hil/grid/cases/kundur.json without the wind farm, rebuilt in ANDES from the same
tables (tests/grid/andes_governors.py): GENROU without saturation, the case's KA 200 exciter (ANDES EXST1, TA 1 ms,
limits off), D = 0, constant-impedance loads, a governor on every machine; at t = 1 s a 200 MW load step at bus 7
(a 2.0 pu shunt conductance: ANDES Shunt switched on by a Toggler; ours a fault event with r = 0.5 pu, x = 0, i.e.
the same admittance); 30 s, fixed step 5 ms in both.
Governor data: TGOV1 = the case's `tgov1_typical` (R 0.05, T1 0.5, T2 1, T3 3 s, VMAX 1, VMIN 0, machine base),
unlimited and with VMAX 0.82 pu (the valves of all four units reach the limit, the frequency keeps falling);
IEEEG1 = ANDES' own Kundur data (andes/cases/kundur/kundur_ieeeg1.xlsx, units 1 and 2: K 10, T1 1, T2 2, T3 0.1,
UO 0.1 / UC -0.1 pu/s (the opening rate limit binds after the step), T4 0.4, T5 10, T6 0.05, T7 0.1, K1 0.4,
K3 0.6).

Compared: the four machine speeds and mechanical powers (machine base) on our time grid. Tolerances: speed within
1e-4 pu (2e-4 pu on the valve limit, where the speed falls by 0.04 pu in 30 s and the error grows with it), mechanical
power within 3e-4 pu (the speed excursions are 6e-3 to 4e-2 pu, the power swings 0.02-0.07 pu).
Measured (2026-12-19): TGOV1 2.0e-5 pu / 7.5e-5 pu, TGOV1 on its limit 8.9e-5 / 7.8e-6, IEEEG1 2.1e-5 / 8.1e-5.
"""
import numpy as np
import pytest

from hil.grid import kernels as K
from hil.grid.case import load_case
from hil.grid.tsa import TransientSimulator

from tests.conftest import require_oracle

from . import andes_governors as A

STEP = [{"t_s": 1.0, "type": "fault", "bus": 7, "r_pu": 0.5, "x_pu": 0.0}]


def _compare(gv: dict):
    require_oracle("andes")    # a missing ANDES fails the test naming the fix (tests/conftest.py)
    ref = A.run(gv, bus=7, g_step_pu=2.0, t_step_s=1.0, t_end_s=30.0, h_s=0.005)
    sim = TransientSimulator.from_case(A.our_case(gv), dt_s=0.005, load_model="z")
    tr = sim.simulate(30.0, STEP)
    assert sim.failed_steps == 0
    t = tr.t_s
    wa = np.array([np.interp(t, ref["t_s"], ref["omega_pu"][:, k]) for k in range(4)]).T
    pa = np.array([np.interp(t, ref["t_s"], ref["pm_pu"][:, k]) for k in range(4)]).T
    w = tr.x[:, :, K.S_OMEGA]
    pm = np.array([[K.mech_power(tr.x[i].reshape(-1), sim.P, k) for k in range(4)] for i in range(len(t))])
    return np.abs(w - wa).max(), np.abs(pm - pa).max(), np.abs(w - 1).max(), np.ptp(pm, axis=0).min(), pm


@pytest.mark.reference
@pytest.mark.parametrize("variant", ["tgov1", "tgov1_valve_limit", "ieeeg1_rate_limit"])
def test_governors_load_step_against_andes(variant):
    if variant.startswith("tgov1"):
        gv = dict(load_case("kundur").raw["governor_types"]["tgov1_typical"])
        if variant == "tgov1_valve_limit":
            gv["v_max_pu"] = 0.82
    else:
        gv = dict(A.IEEEG1_ANDES)
    dw, dpm, excursion, swing, pm = _compare(gv)
    print(f"{variant}: max |w - w_andes| {dw:.2e} pu (excursion {excursion:.2e}), max |pm - pm_andes| {dpm:.2e} pu "
          f"(swing >= {swing:.3f})")
    assert excursion > 5e-3 and swing > 0.015       # the governors did respond
    assert dw < (2e-4 if variant == "tgov1_valve_limit" else 1e-4)
    assert dpm < 3e-4
    if variant == "tgov1_valve_limit":
        assert np.all(pm[-1] < 0.82 + 1e-6) and np.all(pm[-1] > 0.82 - 1e-3)   # held on the limit, not above
