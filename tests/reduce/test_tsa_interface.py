"""TsaEquivalent's two boundary interfaces (hil.reduce.tsa_equivalent): V_b imposed ("voltage") or i_b injected
("current")."""
import numpy as np
import pytest

from hil.reduce.partition import ReductionError
from hil.reduce.tsa_equivalent import TsaEquivalent


def test_current_interface_holds_the_power_flow_and_agrees_with_the_voltage_interface(kundur_built):
    """Driven by the power-flow boundary current, the current interface stays at the power-flow point (V_b to 1e-9,
    speeds to 1e-9 pu over 1 s) and returns the voltage interface's Norton current there (1e-9 relative)."""
    _, eq, _ = kundur_built
    tv, tc = TsaEquivalent(eq), TsaEquivalent(eq, interface="current")
    assert np.allclose(tc.ib0, tv.boundary_current(tv.vb0), rtol=1e-12)
    for _ in range(100):
        rv = tv.advance(tv.vb0, 0.01)
        rc = tc.advance(None, 0.01, i_boundary=tc.ib0)
    assert np.max(np.abs(tc._vb - tc.vb0)) < 1e-9
    assert max(abs(w - 1.0) for w in rc.speed_pu.values()) < 1e-9
    for b in eq.boundary:
        assert abs(rc.i_norton_pu[b] - rv.i_norton_pu[b]) <= 1e-9 * abs(rv.i_norton_pu[b])


def test_current_interface_sees_an_external_fault_at_once(kundur_built):
    """With the same (pre-fault) boundary input held, a bolted fault at bus 8 changes the Norton current of the
    current interface in the first exchange (its V_b follows the faulted network), where the voltage interface keeps
    the stale V_b imposed (a stiff source): the two differ by more than 10 %."""
    _, eq, _ = kundur_built
    tv, tc = TsaEquivalent(eq), TsaEquivalent(eq, interface="current")
    for t in (tv, tc):
        t.apply_fault(8)
    rv = tv.advance(tv.vb0, 0.001)
    rc = tc.advance(None, 0.001, i_boundary=tc.ib0)
    b = eq.boundary[0]
    assert abs(tc._vb[0]) < 0.9 * abs(tc.vb0[0])                      # V_b drops with the fault
    assert abs(rc.i_norton_pu[b] - rv.i_norton_pu[b]) > 0.1 * abs(rv.i_norton_pu[b])


def test_current_interface_needs_the_currents(kundur_built):
    _, eq, _ = kundur_built
    with pytest.raises(ReductionError, match="needs the boundary currents"):
        TsaEquivalent(eq, interface="current").advance(None, 0.01)
    with pytest.raises(ReductionError, match="allowed 'voltage'"):
        TsaEquivalent(eq, interface="norton")
