"""Transient-stability engine: conservation, events, co-simulation API, model variants."""
import numpy as np
import pytest

from hil.grid import kernels as K
from hil.grid.case import load_case
from hil.grid.powerflow import build_ybus
from hil.grid.tsa import LoadSpec, MachineSpec, Network, TransientSimulator, simulate

FAULT8 = [{"t_s": 0.5, "type": "fault", "bus": 8}, {"t_s": 0.6, "type": "clear_fault", "bus": 8}]


@pytest.mark.reference
@pytest.mark.parametrize("case,pss", [("kundur", "case"), ("kundur", "on"), ("ieee39", "case")])
def test_flat_run_drift(case, pss):
    """Conservation: with no event the full system (exciters on, wind farms, PSS as given or on) stays at the
    power-flow point; issue 3 asks for drift below 1e-6 pu over 20 s at 1 ms."""
    sim = TransientSimulator.from_case(case, dt_s=0.001, pss=pss)
    v0, x0 = sim.bus_voltages().copy(), sim.x.copy()
    sim.advance(t_to_s=20.0)
    assert sim.init_max_derivative < 1e-8
    assert sim.t_s == pytest.approx(20.0)
    assert np.max(np.abs(sim.bus_voltages() - v0)) < 1e-6
    assert np.max(np.abs(sim.x - x0)) < 1e-6
    assert sim.init_mismatch_pu < 1e-8


def test_initial_point_reproduces_powerflow_injections():
    """Machine P/Q at t = 0 equal the power-flow generator outputs (1e-6 pu)."""
    sim = TransientSimulator.from_case("kundur")
    ms = sim.machine_states()
    for name, p, q in zip(sim.pf.gen_names, sim.pf.gen_p_mw, sim.pf.gen_q_mvar):
        assert ms[name]["pe_pu"] == pytest.approx(p / 100, abs=1e-6)
        assert ms[name]["qe_pu"] == pytest.approx(q / 100, abs=1e-6)


def _rel_angles(tr):
    d = tr.x[:, :, K.S_DELTA]
    return np.rad2deg(d - d[:, [0]])


def test_kundur_fault_bus8_stable_and_step_independent():
    """Bus 8 bolted fault cleared after 100 ms: stays synchronous, voltage collapses at bus 8 during the fault and
    recovers; 10 ms and 1 ms steps agree on relative rotor angles within 1 deg (trapezoidal, 2nd order)."""
    runs = {}
    for dt in (0.001, 0.01):
        sim = TransientSimulator.from_case("kundur", dt_s=dt)
        tr = sim.simulate(3.0, FAULT8)
        assert sim.failed_steps == 0
        runs[dt] = tr
    tr = runs[0.001]
    i8 = tr.bus_ids.index(8)
    during = (tr.t_s > 0.51) & (tr.t_s < 0.59)
    assert np.max(np.abs(tr.v_bus[during, i8])) < 1e-3
    assert abs(abs(tr.v_bus[-1, i8]) - abs(tr.v_bus[0, i8])) < 0.1
    rel = _rel_angles(tr)
    assert np.max(np.abs(rel)) < 120.0
    a, b = runs[0.001], runs[0.01]
    common = np.searchsorted(a.t_s, b.t_s[b.t_s > 0.61])
    diff = np.abs(_rel_angles(a)[common] - _rel_angles(b)[b.t_s > 0.61])
    assert np.max(diff) < 1.0


def test_line_trip_and_load_step_events():
    """Tripping one 7-8 circuit moves the operating point (bus 8 voltage changes) but stays stable; a 100 MW load step
    at bus 9 (constant impedance) decelerates all machines (no governors: speed keeps falling)."""
    sim = TransientSimulator.from_case("kundur", dt_s=0.005)
    v8 = abs(sim.bus_voltages()[sim.net.index[8]])
    tr = sim.simulate(3.0, [{"t_s": 0.1, "type": "trip_line", "from": 7, "to": 8, "circuit": 1}])
    assert abs(abs(tr.v_bus[-1, tr.bus_ids.index(8)]) - v8) > 1e-3
    assert np.max(np.abs(_rel_angles(tr))) < 120
    sim = TransientSimulator.from_case("kundur", dt_s=0.005)
    tr = sim.simulate(3.0, [{"t_s": 0.1, "type": "load_step", "bus": 9, "dp_mw": 100.0}])
    w = tr.x[-1, :, K.S_OMEGA]
    assert np.all(w < 1.0 - 1e-4)
    with pytest.raises(KeyError):
        sim.trip_branch(1, 9)


def test_governor_droop_and_dc1a():
    """TGOV1 (R = 0.05 on 900 MVA) and DC1A exciters: after a 100 MW constant-impedance load step every unit obeys
    its droop at the new steady state, dPm_i = -dw_i / R (5 %; the slow inter-area swing is not fully settled at 40 s),
    the units share the step (sum dPm 50..110 MW: the constant-current loads fall with voltage), and the DC1A keeps
    the G1 terminal voltage within 1 % of its pre-step value."""
    case = load_case("kundur", wind=False)
    for g in case.generators:
        g.governor = dict(case.raw["governor_types"]["tgov1_typical"])
        g.exciter = dict(case.raw["exciter_types"]["dc1a_typical"])
    sim = TransientSimulator.from_case(case, dt_s=0.01)
    v1 = abs(sim.bus_voltages()[sim.net.index[1]])
    x0 = sim.x.copy()
    sim.advance(t_to_s=1.0)
    assert np.max(np.abs(sim.x - x0)) < 1e-8
    tr = sim.simulate(40.0, [{"t_s": 1.0, "type": "load_step", "bus": 9, "dp_mw": 100.0}])
    dw = tr.x[-1, :, K.S_OMEGA] - 1.0
    dpm_mw = (tr.x[-1, :, K.S_G0] - tr.x[0, :, K.S_G0]) * 900.0
    assert np.all(dw < -5e-4)
    assert np.allclose(dpm_mw, -dw / 0.05 * 900.0, rtol=0.05), (dpm_mw, dw)
    assert 50.0 < dpm_mw.sum() < 110.0
    assert abs(abs(tr.v_bus[-1, tr.bus_ids.index(1)]) - v1) < 0.01


def test_injection_replaces_wind_farm():
    """Co-simulation API: removing the wind farm load model and injecting its power-flow current as an external
    injection at the PCC bus keeps the system exactly at the power-flow point (1e-9 pu)."""
    ref = TransientSimulator.from_case("kundur")
    v = ref.bus_voltages()[ref.net.index[12]]
    i_inj = np.conj(2.0 / v)          # 200 MW at unity power factor, system pu
    case = ref.case.copy()
    case.wind_farms = []
    sim = TransientSimulator.from_case(case, pf=ref.pf)
    v0 = sim.bus_voltages().copy()
    for _ in range(50):
        snap = sim.advance(dt_s=0.001, injections={12: i_inj})
    assert np.max(np.abs(snap.v_bus_pu - v0)) < 1e-9
    assert snap.t_s == pytest.approx(0.05)
    assert snap.machine("G1")["omega_pu"] == pytest.approx(1.0, abs=1e-9)
    # a larger injection (more wind) accelerates the machines
    for _ in range(200):
        snap = sim.advance(dt_s=0.001, injections={12: 1.5 * i_inj})
    assert snap.machine("G1")["omega_pu"] > 1.0 + 1e-5


def test_network_from_matrix_equals_case_build():
    """A simulator built from a bare admittance matrix plus machines and loads attached to buses (the path the
    reduced co-simulation model uses) reproduces the case-built run (1e-9)."""
    a = TransientSimulator.from_case("kundur", wind=False, dt_s=0.005)
    case, pf = a.case, a.pf
    net = Network(build_ybus(case, sparse=False), case.bus_ids(), case.base_mva, case.f_hz)
    machines = [MachineSpec(g.name, g.bus, g.machine, g.exciter) for g in case.generators]
    loads = [LoadSpec(ld.bus, ld.p_mw, ld.q_mvar, ld.zip_p, ld.zip_q) for ld in case.loads]
    sgen = [complex(p, q) / 100 for p, q in zip(pf.gen_p_mw, pf.gen_q_mvar)]
    b = TransientSimulator(net, machines, loads, pf.v, sgen, dt_s=0.005)
    ta, tb = a.simulate(1.0, FAULT8), b.simulate(1.0, FAULT8)
    assert np.max(np.abs(ta.v_bus - tb.v_bus)) < 1e-9


@pytest.mark.parametrize("model", ["classical", "two_axis"])
def test_lower_order_machines(model):
    """Classical and two-axis variants of the Kundur machines initialise at the power-flow point, stay flat and
    survive the bus 8 fault (relative angles bounded)."""
    case = load_case("kundur", wind=False)
    for g in case.generators:
        g.machine = dict(g.machine, model=model)
    sim = TransientSimulator.from_case(case, dt_s=0.005)
    n_per_machine = {"classical": 2, "two_axis": 5}[model]   # classical ignores the exciter; two-axis keeps TR state
    assert sim.act.size == 4 * n_per_machine
    assert sim.init_max_derivative < 1e-9
    tr = sim.simulate(3.0, FAULT8)
    assert np.max(np.abs(_rel_angles(tr))) < 150
    assert sim.failed_steps == 0


def test_simulate_entry_point_and_csv(tmp_path):
    tr = simulate("ieee39", [{"t_s": 0.1, "type": "fault", "bus": 16, "x_pu": 0.01},
                             {"t_s": 0.15, "type": "clear_fault", "bus": 16}], t_end_s=1.0, dt_s=0.01)
    assert tr.t_s[-1] == pytest.approx(1.0)
    p = tmp_path / "run.csv"
    tr.to_csv(str(p))
    head = p.read_text().splitlines()[0].split(",")
    assert head[0] == "t_s" and "bus16_vm_pu" in head and "G39_omega_pu" in head


def test_kron_reduced_network_reproduces_full_system():
    """The reduced-model path: with constant-impedance loads folded into Y and every bus except the generator buses
    and the fault bus 8 eliminated (Kron reduction, computed here), the engine reproduces the full system's rotor
    angles and bus 8 voltage for the bus 8 fault (1e-7: the reduction is exact for linear eliminated parts)."""
    full = TransientSimulator.from_case("kundur", wind=False, load_model="z", dt_s=0.005)
    Y = full.net.y_pu + np.diag(full.y_load)
    ids = full.net.bus_ids
    keep = [ids.index(b) for b in (1, 2, 3, 4, 8)]
    elim = [i for i in range(len(ids)) if i not in keep]
    Yr = Y[np.ix_(keep, keep)] - Y[np.ix_(keep, elim)] @ np.linalg.solve(Y[np.ix_(elim, elim)], Y[np.ix_(elim, keep)])
    case, pf = full.case, full.pf
    machines = [MachineSpec(g.name, g.bus, g.machine, g.exciter) for g in case.generators]
    sgen = [complex(p, q) / 100 for p, q in zip(pf.gen_p_mw, pf.gen_q_mvar)]
    red = TransientSimulator(Network(Yr, [1, 2, 3, 4, 8]), machines, [], pf.v[keep], sgen, dt_s=0.005)
    ta, tb = full.simulate(2.0, FAULT8), red.simulate(2.0, FAULT8)
    assert np.max(np.abs(ta.x[:, :, K.S_DELTA] - tb.x[:, :, K.S_DELTA])) < 1e-7
    assert np.max(np.abs(ta.v_bus[:, ids.index(8)] - tb.v_bus[:, 4])) < 1e-7


def test_advance_intervals_not_multiple_of_step():
    """advance() covers any interval: 2.5 ms with a 1 ms step is three 0.833 ms steps, 0.5 ms is one short step;
    the clock lands exactly on the requested times and the fault response matches a uniform 0.5 ms run (1e-3 rad)."""
    a = TransientSimulator.from_case("kundur", wind=False, dt_s=0.001)
    b = TransientSimulator.from_case("kundur", wind=False, dt_s=0.0005)
    a.apply_fault(8); b.apply_fault(8)
    for k in range(1, 41):
        sa = a.advance(dt_s=0.0025 if k % 2 else 0.0005)
    assert a.t_s == pytest.approx(0.06, abs=1e-12)
    sb = b.advance(t_to_s=0.06)
    assert np.max(np.abs(sa.x[:, K.S_DELTA] - sb.x[:, K.S_DELTA])) < 1e-3


def test_machine_norton_reproduces_machine_current():
    """Kundur machines have X''d = X''q, so I_N - y'' V equals the machine current (P + jQ = V conj(I)) at the
    power-flow point and during a fault (1e-9 pu)."""
    sim = TransientSimulator.from_case("kundur", wind=False, dt_s=0.005)
    for t_to in (0.0, 0.05):
        if t_to:
            sim.apply_fault(8)
            sim.advance(t_to_s=t_to)
        V = sim.bus_voltages()
        ms = sim.machine_states()
        for name, (bus, y, i_n) in sim.machine_norton().items():
            v = V[sim.net.index[bus]]
            s = v * np.conj(i_n - y * v)
            assert abs(s - complex(ms[name]["pe_pu"], ms[name]["qe_pu"])) < 1e-9
