"""The recorded field voltage (trajectory / CSV column G*_efd_pu) is the exciter's output, also for the shipped ST1A
with TA = 0, whose field voltage is algebraic (KA times the lead-lag output, clipped to the ceiling) and was stored
nowhere: the column read an unused state slot, all zeros (issue 16 item 6)."""
import numpy as np

from hil.grid import kernels as K
from hil.grid.case import load_case
from hil.grid.tsa import TransientSimulator

FAULT = [{"t_s": 0.5, "type": "fault", "bus": 8, "r_pu": 0.0, "x_pu": 0.0},
         {"t_s": 0.6, "type": "clear_fault", "bus": 8}]


def _efd_recomputed(tr, sim):
    """field_voltage of every machine at every recorded sample, from the recorded states and voltages."""
    out = np.zeros((len(tr.t_s), len(tr.machine_names)))
    idx = [tr.bus_ids.index(sim.net.bus_ids[b]) for b in sim.mbus]
    for j in range(len(tr.t_s)):
        x = tr.x[j].reshape(-1).copy()
        for m in range(len(tr.machine_names)):
            out[j, m] = K.field_voltage(x, sim.P, m, abs(tr.v_bus[j, idx[m]]))
    return out


def test_st1a_field_voltage_is_recorded_and_reaches_the_ceiling_during_a_fault(tmp_path):
    """Kundur (Example 12.6, KA 200, TA 0): efd starts at the power-flow field voltage (1.5-2.5 pu on the machine
    base), reaches the +7 pu ceiling during the bolted fault at bus 8, and equals the exciter's output
    (kernels.field_voltage of the recorded states) at every sample, to rounding (1e-12)."""
    case = load_case("kundur", wind=False)
    sim = TransientSimulator.from_case(case, dt_s=0.005)
    tr = sim.simulate(1.5, FAULT)
    efd = tr.x[:, :, K.STATE_NAMES.index("efd_pu")]
    np.testing.assert_allclose(efd, _efd_recomputed(tr, sim), rtol=0, atol=1e-12)
    assert np.all((efd[0] > 1.5) & (efd[0] < 2.5)), efd[0]
    during = (tr.t_s > 0.5) & (tr.t_s <= 0.6)
    assert np.max(efd[during]) == 7.0                       # the assumed ceiling (docs/grid.md), not 0
    assert np.all(np.abs(efd) <= 7.0)
    # the snapshot's machine_states (what a caller reads at the present state) agrees with the recorded slot
    st = sim.machine_states()
    for m, name in enumerate(tr.machine_names):
        assert abs(st[name]["efd_pu"] - efd[-1, m]) < 1e-12
    # and the CSV column is the recorded field voltage
    path = tmp_path / "k.csv"
    tr.to_csv(str(path))
    head = path.read_text().splitlines()[0].split(",")
    col = np.loadtxt(path, delimiter=",", skiprows=1)[:, head.index(f"{tr.machine_names[0]}_efd_pu")]
    np.testing.assert_allclose(col, efd[:, 0], rtol=1e-12)
    assert np.max(col) == 7.0


def test_manual_excitation_records_its_constant_field_voltage():
    case = load_case("kundur", wind=False)
    sim = TransientSimulator.from_case(case, dt_s=0.005, excitation="manual")
    tr = sim.simulate(0.2, [])
    efd = tr.x[:, :, K.STATE_NAMES.index("efd_pu")]
    np.testing.assert_array_equal(efd, np.broadcast_to(sim.P[:, K.P_EFD0], efd.shape))
    assert np.all(efd > 1.0)
