"""Cross-check against DPsim (independent EMT simulator, used only as a test oracle)."""

import numpy as np
import pytest

from hil.emt.network import Network
from hil.emt.solver import Simulator

DT = 50e-6
F = 60.0
N_STEPS = 4000            # 0.2 s, fault from 0.1 s


def _mat(s, m):
    M = np.full((3, 3), m)
    np.fill_diagonal(M, s)
    return M


# coupled line (self/mutual), R-L load, fault resistance
R_S, R_M, L_S, L_M, C_S, C_M = 5.0, 1.0, 0.13, 0.04, 0.8e-6, -0.15e-6
R_LOAD, L_LOAD, R_FAULT = 400.0, 0.5, 0.1


def _dpsim_run(tmp_path, phases):
    dpsimpy = pytest.importorskip("dpsimpy")
    n1 = dpsimpy.emt.SimNode("n1", dpsimpy.PhaseType.ABC)
    n2 = dpsimpy.emt.SimNode("n2", dpsimpy.PhaseType.ABC)
    n3 = dpsimpy.emt.SimNode("n3", dpsimpy.PhaseType.ABC)
    gnd = dpsimpy.emt.SimNode.gnd
    vs = dpsimpy.emt.ph3.VoltageSource("vs")
    vs.set_parameters(dpsimpy.Math.single_phase_variable_to_three_phase(complex(230e3, 0)), F)  # L-L RMS
    line = dpsimpy.emt.ph3.PiLine("line")
    line.set_parameters(_mat(R_S, R_M), _mat(L_S, L_M), _mat(C_S, C_M))
    r = dpsimpy.emt.ph3.Resistor("r")
    r.set_parameters(np.eye(3) * R_LOAD)
    ind = dpsimpy.emt.ph3.Inductor("l")
    ind.set_parameters(np.eye(3) * L_LOAD)
    sw = dpsimpy.emt.ph3.Switch("sw")
    closed = np.diag([R_FAULT if p in phases else 1e9 for p in range(3)])
    sw.set_parameters(np.eye(3) * 1e9, closed, False)
    vs.connect([gnd, n1])
    line.connect([n1, n2])
    r.connect([n2, n3])
    ind.connect([n3, gnd])
    sw.connect([n2, gnd])
    system = dpsimpy.SystemTopology(F, [n1, n2, n3], [vs, line, r, ind, sw])
    name = f"emt_oracle_{len(phases)}"
    logger = dpsimpy.Logger(name)
    logger.log_attribute("v2", "v", n2)
    logger.log_attribute("il", "i_intf", ind)
    sim = dpsimpy.Simulation(name, dpsimpy.LogLevel.off)
    sim.set_system(system)
    sim.set_domain(dpsimpy.Domain.EMT)
    sim.set_time_step(DT)
    sim.set_final_time(N_STEPS * DT)
    sim.add_logger(logger)
    sim.add_event(dpsimpy.event.SwitchEvent3Ph(0.1, sw, True))
    sim.run()
    d = np.genfromtxt(tmp_path / "logs" / f"{name}.csv", delimiter=",", names=True)
    v = np.vstack([d[f"v2_{p}"] for p in range(3)]).T[1:N_STEPS + 1]
    i = np.vstack([d[f"il_{p}"] for p in range(3)]).T[1:N_STEPS + 1]
    return v, i


def _ours(phases):
    net = Network(DT, F)
    net.add_vsource3("S", 230e3, 0.0)
    # the same coupled matrices as sequence values: z1 = s - m, z0 = s + 2m; DPsim splits C half/half
    net.add_rl3("S", "B", R_S - R_M, L_S - L_M, R_S + 2 * R_M, L_S + 2 * L_M)
    c1, c0 = C_S - C_M, C_S + 2 * C_M
    net.add_c3("S", None, c1 / 2, c0 / 2)
    net.add_c3("B", None, c1 / 2, c0 / 2)
    net.add_rl3("B", "C", R_LOAD, 0.0)
    gl = net.add_rl3("C", None, 0.0, L_LOAD)
    sws = [net.add_switch(net.bus("B")[p], -1, kind="resistive", r_on_ohm=R_FAULT, r_off_ohm=1e9) for p in phases]
    sim = Simulator(net)
    for s in sws:      # DPsim applies the event to the solution at t = 0.1 s; ours changes after t - dt
        sim.schedule_switch(0.1 - DT, s, True)
    V, I = [], []
    for _ in range(N_STEPS):
        sim.run(1)
        V.append(sim.v_bus("B"))
        I.append(sim.g_j[gl, :3].copy())
    return np.array(V), np.array(I)


@pytest.mark.reference
@pytest.mark.parametrize("phases", [(0, 1, 2), (0,)], ids=["3ph", "1ph"])
def test_against_dpsim_source_line_load_fault(tmp_path, monkeypatch, phases):
    """Source (230 kV), coupled pi line, R-L load, 3-phase / single-phase fault (0.1 ohm) at 0.1 s, energised
    from zero. Oracle: DPsim 1.4 EMT (ph3, trapezoidal, KLU). Tolerances: load-bus voltage 0.5 % of its peak
    over the whole run; load current 0.1 % of its peak before the fault and 3 % after (DPsim has no critical
    damping adjustment: its solution alternates +/- for a while after the switching, ours does not)."""
    monkeypatch.chdir(tmp_path)
    vd, idp = _dpsim_run(tmp_path, phases)
    v, i = _ours(phases)
    vpk = np.max(np.abs(vd))
    assert np.max(np.abs(v - vd)) < 5e-3 * vpk
    ipk = np.max(np.abs(idp[:1999]))
    # DPsim's i_intf of the inductor has the opposite sign to our branch current for this connection
    assert np.max(np.abs(i[:1999] + idp[:1999])) < 1e-3 * ipk
    assert np.max(np.abs(i[1999:] + idp[1999:])) < 3e-2 * ipk
