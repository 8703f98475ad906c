"""Cross-check against DPsim (independent EMT simulator, used only as a test oracle: a missing dpsimpy fails, see
tests/conftest.py require_oracle)."""
import os

import numpy as np
import pytest

from hil.emt.network import Network
from hil.emt.solver import Simulator
from tests.conftest import require_oracle

DT = 50e-6
F = 60.0
N_STEPS = 4000            # 0.2 s, fault from 0.1 s
K_FAULT = 1999            # first sample after the fault is applied (t = 0.1 s)
K_SETTLED = 2200          # 10 ms after the fault: the switching transients of both tools have died out

# coupled line (self/mutual), R-L load, fault resistance
R_S, R_M, L_S, L_M, C_S, C_M = 5.0, 1.0, 0.13, 0.04, 0.8e-6, -0.15e-6
R_LOAD, L_LOAD, R_FAULT = 400.0, 0.5, 0.1

# Tolerances: the measured error of the comparison (DPsim 1.4.0, numpy 2.4.6, 2026-12-18; 3ph / 1ph fault) times a
# margin of at least 1.4 (both tools are deterministic; the margin covers library updates), each far below the error
# of a doubled fault resistance (measured: the same metric with R_FAULT = 0.2 ohm in our model).
TOL = {
    # max |v - v_dpsim| over the whole run / peak of v_dpsim before the fault: measured 1.23e-3 / 1.41e-3 (the 834 Hz
    # energisation ringing of the line capacitance is damped 2 % differently; the Nyquist alternation of DPsim's
    # undamped trapezoidal rule), doubled R_F 3.1e-3 / 1.9e-3 (no power alone: the faulted-bus voltage is small)
    "v_run": 2e-3,
    # faulted phases after K_SETTLED, two-sample average (removes DPsim's undamped +/- alternation at the Nyquist
    # frequency, which ours damps), / peak of DPsim's faulted-phase voltage then: measured 3.75e-3 / 4.80e-3;
    # R_F +10 %: 8.7e-2 / 7.7e-2; doubled R_F: 0.89 / 0.75
    "v_fault": 1e-2,
    # load current before the fault / its peak: measured 3.51e-4 / 3.51e-4
    "i_pre": 5e-4,
    # load current in the 10 ms after the fault / the pre-fault peak: measured 2.00e-2 / 2.00e-2 (DPsim has no critical
    # damping adjustment: its solution alternates +/- after the switching, ours does not); doubled R_F 2.0e-2 (no power)
    "i_switch": 3e-2,
    # load current after K_SETTLED / the pre-fault peak: measured 1.6e-5 / 1.56e-4; doubled R_F 4.6e-3 / 2.05e-3
    "i_settled": 5e-4,
}


def _mat(s, m):
    M = np.full((3, 3), m)
    np.fill_diagonal(M, s)
    return M


def _dpsim_run(tmp_path, phases):
    dpsimpy = require_oracle("dpsimpy")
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


@pytest.fixture(scope="module")
def dpsim(tmp_path_factory):
    """DPsim's run per fault (phases) -> (v, i), once per module (DPsim writes its logs under the working dir)."""
    cache = {}

    def get(phases):
        if phases not in cache:
            d = tmp_path_factory.mktemp("dpsim")
            cwd = os.getcwd()
            os.chdir(d)
            try:
                cache[phases] = _dpsim_run(d, phases)
            finally:
                os.chdir(cwd)
        return cache[phases]
    return get


def _ours(phases, r_fault=R_FAULT):
    net = Network(DT, F)
    net.add_vsource3("S", 230e3, 0.0)
    # the same coupled matrices as sequence values: z1 = s - m, z0 = s + 2m; DPsim splits C half/half
    net.add_rl3("S", "B", R_S - R_M, L_S - L_M, R_S + 2 * R_M, L_S + 2 * L_M)
    c1, c0 = C_S - C_M, C_S + 2 * C_M
    net.add_c3("S", None, c1 / 2, c0 / 2)
    net.add_c3("B", None, c1 / 2, c0 / 2)
    net.add_rl3("B", "C", R_LOAD, 0.0)
    gl = net.add_rl3("C", None, 0.0, L_LOAD)
    sws = [net.add_switch(net.bus("B")[p], -1, kind="resistive", r_on_ohm=r_fault, r_off_ohm=1e9) for p in phases]
    sim = Simulator(net)
    for s in sws:      # DPsim applies the event to the solution at t = 0.1 s; ours changes after t - dt
        sim.schedule_switch(0.1 - DT, s, True)
    V, I = [], []
    for _ in range(N_STEPS):
        sim.run(1)
        V.append(sim.v_bus("B"))
        I.append(-sim.g_j[gl, :3])   # DPsim's i_intf of the inductor has the opposite sign for this connection
    return np.array(V), np.array(I)


def _errors(v, i, vd, idp, phases):
    """The comparison's relative errors (keys of TOL)."""
    avg2 = lambda x: 0.5 * (x[1:] + x[:-1])
    fp = list(phases)
    vf, vdf = v[K_SETTLED:, fp], vd[K_SETTLED:, fp]
    ipk = np.max(np.abs(idp[:K_FAULT]))
    return {
        "v_run": np.max(np.abs(v - vd)) / np.max(np.abs(vd[:K_FAULT])),
        "v_fault": np.max(np.abs(avg2(vf) - avg2(vdf))) / np.max(np.abs(vdf)),
        "i_pre": np.max(np.abs(i[:K_FAULT] - idp[:K_FAULT])) / ipk,
        "i_switch": np.max(np.abs(i[K_FAULT:K_SETTLED] - idp[K_FAULT:K_SETTLED])) / ipk,
        "i_settled": np.max(np.abs(i[K_SETTLED:] - idp[K_SETTLED:])) / ipk,
    }


PHASES = pytest.mark.parametrize("phases", [(0, 1, 2), (0,)], ids=["3ph", "1ph"])


@pytest.mark.reference
@PHASES
def test_against_dpsim_source_line_load_fault(dpsim, phases):
    """Source (230 kV), coupled pi line, R-L load, 3-phase / single-phase fault (0.1 ohm) at 0.1 s, energised
    from zero. Oracle: DPsim 1.4 EMT (ph3, trapezoidal, KLU). Tolerances (TOL above, each with its measured value and
    margin): load-bus voltage over the whole run 2e-3 of its pre-fault peak; faulted-phase voltage 10 ms after the
    fault 1e-2 of its own peak (two-sample average); load current 5e-4 of its peak before the fault and from 10 ms
    after it, 3e-2 in the 10 ms after the switching (DPsim's undamped alternation)."""
    vd, idp = dpsim(phases)
    err = _errors(*_ours(phases), vd, idp, phases)
    bad = {k: f"{e:.2e} > {TOL[k]:.0e}" for k, e in err.items() if not e < TOL[k]}
    assert not bad, bad


@pytest.mark.reference
@PHASES
def test_dpsim_comparison_detects_a_doubled_fault_resistance(dpsim, phases):
    """Power of the comparison above: our model with the fault resistance doubled (0.2 ohm) against DPsim's 0.1 ohm
    run fails both fault checks by a wide margin (measured 0.89 / 0.75 against 1e-2 for the faulted-phase voltage,
    4.6e-3 / 2.05e-3 against 5e-4 for the settled load current; the 3 % current tolerance this test replaced passed
    it)."""
    vd, idp = dpsim(phases)
    err = _errors(*_ours(phases, r_fault=2 * R_FAULT), vd, idp, phases)
    assert err["v_fault"] > 10 * TOL["v_fault"], err
    assert err["i_settled"] > 3 * TOL["i_settled"], err
