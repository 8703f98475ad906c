"""Time domain against ANDES (independent oracle, test extra): Kundur Example 12.6 rebuilt in ANDES from the same
tables (tests/grid/andes_kundur.py; not ANDES' modified stock kundur_full), bolted three-phase fault at bus 8 at
t = 1.0 s cleared after 6 cycles (0.1 s), 3 s, step 2 ms in both, constant-impedance loads in both.

Tolerances: rotor-angle excursions delta(t) - delta(0) within 1 deg, angles relative to G1 within 0.5 deg, speeds
within 2e-4 pu, bus 7 voltage within 0.01 pu (samples within 4 ms of the switching instants excluded: the two tools
place the algebraic jump differently). Initial angles differ by ~0.4 deg because ANDES fits a quadratic through
S(1.0), S(1.2) while we use Kundur's exponential saturation curve, so excursions are compared.
"""
import numpy as np
import pytest

from hil.grid import kernels as K
from hil.grid.case import load_case
from hil.grid.tsa import TransientSimulator
from tests.conftest import require_oracle

from . import andes_kundur

EVENTS = [{"t_s": 1.0, "type": "fault", "bus": 8, "x_pu": 1e-4}, {"t_s": 1.1, "type": "clear_fault", "bus": 8}]


def _compare(manual: bool, exciter: str = "exst1"):
    require_oracle("andes")     # the oracle: missing, the test fails (tests/conftest.py)
    ref = andes_kundur.run(t_end_s=3.0, h_s=0.002, manual_excitation=manual, exciter=exciter)
    case = load_case("kundur", wind=False)
    for g in case.generators:
        if exciter == "exst1":
            # ANDES 2.0 EXST1 applies its output limiter to the rate-feedback signal (never binds with KF = 0):
            # compare unlimited field voltage
            g.exciter = dict(g.exciter, efd_max_pu=99.0, efd_min_pu=-99.0)
        else:
            # SEXS: gain then anti-windup 0.01 s lag limited to the ceiling; ours: ST1A with TR = 0, TA = 0.01 s
            g.exciter = dict(g.exciter, tr_s=0.0, ta_s=g.exciter["tr_s"])
    sim = TransientSimulator.from_case(case, load_model="z", dt_s=0.002,
                                       excitation="manual" if manual else "case")
    tr = sim.simulate(3.0, EVENTS)
    t = tr.t_s
    ip = lambda y: np.array([np.interp(t, ref["t_s"], y[:, k]) for k in range(y.shape[1])]).T
    da, wa = ip(ref["delta_rad"]), ip(ref["omega_pu"])
    va = np.interp(t, ref["t_s"], ref["v7_pu"])
    d, w, v7 = tr.x[:, :, K.S_DELTA], tr.x[:, :, K.S_OMEGA], tr.vm(7)
    exc = np.rad2deg(np.abs((d - d[0]) - (da - da[0]))).max()
    rel = np.rad2deg((d - d[:, [0]]) - (da - da[:, [0]]))
    rel = np.abs(rel - rel[0]).max()
    dw = np.abs(w - wa).max()
    keep = (np.abs(t - 1.0) > 0.004) & (np.abs(t - 1.1) > 0.004)
    dv = np.abs(v7 - va)[keep].max()
    return exc, rel, dw, dv, np.rad2deg(np.abs(da - da[0])).max()


@pytest.mark.reference
@pytest.mark.parametrize("manual,exciter", [(False, "exst1"), (True, "exst1"), (False, "sexs")],
                         ids=["exciter_ka200_unlimited", "manual_excitation", "exciter_ka200_ceiling_sexs"])
def test_kundur_bus8_fault_against_andes(manual, exciter):
    """With manual excitation the common-mode angle grows to ~210 deg in 2 s (no governors) and the saturation-curve
    difference shifts it by < 2 % of that excursion; that case is held to 2 % of the excursion instead of 1 deg.
    With the field voltage on its +7 pu ceiling (SEXS case) the terminal voltage during the fault is set by E'q alone
    and differs by ~0.006 pu (saturation curve), which changes how long each exciter stays on the ceiling after
    clearing; measured 6.6 deg of 139 deg excursion, 0.86 deg relative, 2.6e-4 pu speed, 0.015 pu V7. Held to
    6 % of the excursion, 1.5 deg, 5e-4 pu and 0.03 pu."""
    exc, rel, dw, dv, span = _compare(manual, exciter)
    print(f"max diff: excursion {exc:.3f} deg of {span:.1f}, relative {rel:.3f} deg, speed {dw:.2e} pu, V7 {dv:.4f} pu")
    if exciter == "sexs":
        assert exc < 0.06 * span and rel < 1.5 and dw < 5e-4 and dv < 0.03
        return
    assert exc < (0.02 * span if manual else 1.0)
    assert rel < 0.5
    assert dw < 2e-4
    assert dv < 0.01
