"""Reference tests of the Dommel nodal solver against closed-form circuit solutions."""
import math

import numpy as np
import pytest

from hil.emt.network import Network
from hil.emt.solver import Simulator

W = 2 * math.pi * 60.0
DT = 50e-6


def _record(sim, n, getter):
    out = []
    for _ in range(n):
        sim.run(1)
        out.append(getter())
    return np.array(out)


@pytest.mark.reference
def test_rl_energisation_closed_form():
    """Three-phase R-L energised by an ideal switch at t = 0 from a 100 kV source.
    Source: closed form i(t) = Vm/|Z| [cos(wt + a - phi) - cos(a - phi) e^{-Rt/L}] per phase.
    Tolerance: 1e-3 of the steady-state peak (trapezoidal rule, dt = 50 us)."""
    net = Network(DT, 60.0)
    net.add_vsource3("S", 100e3, 0.0)
    sws = [net.add_switch(net.bus("S")[p], net.bus("A")[p], kind="ideal") for p in range(3)]
    R, L = 1.0, 0.05
    g = net.add_rl3("A", None, R, L)
    sim = Simulator(net)
    for s in sws:
        sim.schedule_switch(0.0, s, True)
    t = np.arange(1, 601) * DT
    i = _record(sim, 600, lambda: sim.g_j[g, :3].copy())
    vm = 100e3 * math.sqrt(2 / 3)
    Z = complex(R, W * L)
    phi = np.angle(Z)
    for p in range(3):
        a = -2 * math.pi * p / 3
        ex = vm / abs(Z) * (np.cos(W * t + a - phi) - math.cos(a - phi) * np.exp(-R / L * t))
        assert np.max(np.abs(i[:, p] - ex)) < 1e-3 * vm / abs(Z)


@pytest.mark.reference
def test_lc_resonance_trapezoidal():
    """Charged capacitor discharging into an inductor: v(t) = V0 cos(wn t), wn = 1/sqrt(LC) = 2 pi 500 Hz.
    Source: closed form; the trapezoidal rule's known frequency warping wd = (2/dt) atan(wn dt / 2) is
    checked: the discrete solution equals V0 cos(wd t) to 1e-6 V0; its distance to V0 cos(wn t) stays below the
    predicted phase drift (wn - wd) t over 5 periods."""
    L, C = 10e-3, 1.0 / ((2 * math.pi * 500) ** 2 * 10e-3)
    net = Network(DT, 60.0)
    a = net.node("a")
    gc = net.add_capacitor(a, -1, C)
    gl = net.add_inductor(a, -1, L)
    sim = Simulator(net)
    V0 = 1000.0
    sim.g_u[gc, 0] = V0
    sim.g_u[gl, 0] = V0   # consistent initial state: same voltage across both
    sim.g_j[gc, 0] = 0.0
    n = int(5 / 500 / DT)
    v = _record(sim, n, lambda: sim.x[a])
    t = np.arange(1, n + 1) * DT
    wn = 1 / math.sqrt(L * C)
    wd = 2 / DT * math.atan(wn * DT / 2)
    err_warp = np.max(np.abs(v - V0 * np.cos(wd * t)))
    err_exact = np.max(np.abs(v - V0 * np.cos(wn * t)))
    assert err_warp < 1e-6 * V0
    drift = (wn - wd) * t[-1]         # predicted phase drift (rad) after 5 periods, ~0.064
    assert err_exact < 1.05 * drift * V0
    assert err_warp < err_exact


def _long_line_case(exact, sections):
    """230 kV, 300 km line from an ideal source into an R-L load; returns (V_R EMT, V_R exact)."""
    r1, l1, c1 = 0.05, 1.3e-3, 8.8e-9       # ohm/km, H/km, F/km
    r0, l0, c0 = 0.3, 4.0e-3, 5.5e-9
    length = 300.0
    RL, LL = 400.0, 0.5
    net = Network(DT, 60.0)
    net.add_vsource3("S", 230e3, 0.0)
    net.add_pi_line("S", "R", length, r1, l1, c1, r0, l0, c0, sections=sections, exact_at_f0=exact)
    net.add_rl3("R", None, RL, LL)
    sim = Simulator(net, meters=["R"])
    sim.run(int(0.6 / DT))      # energised from zero: DC offsets decay (L/R ~ 30 ms)
    v_emt = sim.phasor(0)
    z, y = complex(r1, W * l1), complex(0, W * c1)
    zc, g = np.sqrt(z / y), np.sqrt(z * y)
    ZL = complex(RL, W * LL)
    vs = 230e3 / math.sqrt(3)
    vr = vs / (np.cosh(g * length) + zc / ZL * np.sinh(g * length))
    return v_emt, vr


@pytest.mark.reference
def test_pi_line_vs_exact_long_line():
    """Pi-section line vs the exact long-line (hyperbolic) solution at 60 Hz, receiving-end voltage.
    Source: telegrapher's equations V_S = V_R cosh(gl) + I_R Zc sinh(gl). Tolerances: equivalent pi with
    hyperbolic correction 0.2 %; 10 nominal sections 0.5 %; a single nominal pi is measurably worse."""
    v, ex = _long_line_case(True, 1)
    assert abs(v - ex) / abs(ex) < 2e-3
    v10, ex = _long_line_case(False, 10)
    assert abs(v10 - ex) / abs(ex) < 5e-3
    v1, ex = _long_line_case(False, 1)
    assert abs(v1 - ex) > abs(v10 - ex)


@pytest.mark.reference
def test_fault_current_source_behind_impedance():
    """Source behind R + jX (coupled, Z0 != Z1); bolted faults at the terminal (3-phase with a prefault load).
    Source: symmetrical components: 3-phase I_f = E/Z1, single-phase-to-ground I_f = 3E/(2 Z1 + Z0),
    steady-state RMS after the DC offset decays. Tolerance 0.5 %."""
    E = 230e3 / math.sqrt(3)
    R1, L1, R0, L0 = 2.0, 0.08, 6.0, 0.25
    for kind in ("3ph", "1ph"):
        net = Network(DT, 60.0)
        net.add_vsource3("S", 230e3, 0.0)
        g = net.add_rl3("S", "T", R1, L1, R0, L0)
        if kind == "3ph":      # prefault load (shorted by the bolted 3-phase fault); 1ph: open circuit
            net.add_rl3("T", None, 500.0, 0.3)
        phases = [0, 1, 2] if kind == "3ph" else [0]
        sws = [net.add_switch(net.bus("T")[p], -1, kind="resistive", r_on_ohm=1e-4) for p in phases]
        sim = Simulator(net)
        for s in sws:
            sim.schedule_switch(0.05, s, True)
        n = int(0.8 / DT)
        n_cyc = int(round(1 / 60 / DT * 3))
        sim.run(n - n_cyc)
        ia = _record(sim, n_cyc, lambda: sim.g_j[g, 0])
        rms = math.sqrt(np.mean(ia ** 2))
        Z1, Z0 = complex(R1, W * L1), complex(R0, W * L0)
        ex = E / abs(Z1) if kind == "3ph" else abs(3 * E / (2 * Z1 + Z0))
        assert abs(rms - ex) / ex < 5e-3, kind


@pytest.mark.reference
def test_transformer_ratio_and_phase_shift():
    """DYg 230/34.5 kV transformer, open secondary: |V2| = 34.5 kV (L-L) and the secondary leads the
    primary by 30 deg (delta winding on a-b). Loaded: matches the leakage-impedance phasor solution.
    Source: ideal-transformer relations. Tolerance 0.1 % magnitude, 0.05 deg."""
    net = Network(DT, 60.0)
    net.add_vsource3("S", 230e3, 0.0)
    net.add_transformer("S", "L", 100.0, 230.0, 34.5, 0.01, 0.1, conn="DYg")
    g = net.add_rl3("L", None, 1e6, 0.0)
    sim = Simulator(net, meters=["L"])
    sim.run(int(0.2 / DT))
    v2 = sim.phasor(0)
    assert abs(abs(v2) - 34.5e3 / math.sqrt(3)) / (34.5e3 / math.sqrt(3)) < 1e-3
    assert abs(math.degrees(np.angle(v2)) - 30.0) < 0.05
    # loaded at 1 pu impedance: I = V/(Zload + Zleak)
    net = Network(DT, 60.0)
    net.add_vsource3("S", 230e3, 0.0)
    net.add_transformer("S", "L", 100.0, 230.0, 34.5, 0.01, 0.1, conn="DYg")
    zb = 34.5e3 ** 2 / 100e6
    net.add_rl3("L", None, zb, 0.0)
    sim = Simulator(net, meters=["L"])
    sim.run(int(0.3 / DT))
    v2 = sim.phasor(0)
    ex = 34.5e3 / math.sqrt(3) * np.exp(1j * math.pi / 6) * 1.0 / (1.0 + complex(0.01, 0.1))
    assert abs(v2 - ex) / abs(ex) < 1e-3


@pytest.mark.reference
def test_critical_damping_adjustment_kills_trapezoidal_oscillation():
    """Inductor current forced to zero (switch opened off current zero, node otherwise ~open).
    Source: Marti & Lin (1989) CDA: plain trapezoidal integration gives a sustained +/- alternating node
    voltage; two backward-Euler half steps after the switching remove it. Check: with CDA the voltage is
    < 1e-5 of the no-CDA amplitude from the 3rd step on, without CDA it keeps alternating."""
    res = {}
    for cda in (True, False):
        net = Network(DT, 60.0)
        net.add_vsource3("S", 10e3, 0.0)
        a = net.bus("A")[0]
        sw = net.add_switch(net.bus("S")[0], a, kind="ideal", closed=True, open_at_zero=False)
        net.add_inductor(a, -1, 0.1, 1.0)
        sim = Simulator(net)
        sim.cda_enabled = cda
        sim.run(int(0.0101 / DT))
        sim.schedule_switch(sim.t_s, sw, False)
        v = _record(sim, 10, lambda: sim.x[a])
        res[cda] = v
    amp = np.max(np.abs(res[False][2:]))
    assert amp > 1.0
    assert np.all(np.sign(res[False][2:-1]) != np.sign(res[False][3:]))  # alternating
    # residual after the two BE half steps: (2L/dt / (2L/dt + R_shunt))^2 of the chopped current, ~4e-6 here
    assert np.max(np.abs(res[True][2:])) < 1e-5 * amp


def test_current_zero_opening():
    """A switch opened with open_at_zero waits for the current zero (here within half a cycle) and then
    the current stays zero."""
    net = Network(DT, 60.0)
    net.add_vsource3("S", 10e3, 0.0)
    sw = net.add_switch(net.bus("S")[0], net.bus("A")[0], kind="ideal", closed=True)
    g = net.add_inductor(net.bus("A")[0], -1, 0.05, 0.5)
    sim = Simulator(net)
    sim.run(400)
    sim.schedule_switch(sim.t_s, sw, False)
    i = _record(sim, 400, lambda: sim.g_j[g, 0])
    nz = np.nonzero(np.abs(i) < 1e-6)[0]
    assert len(nz) > 0 and nz[0] < int(1 / 120 / DT) + 2
    assert np.all(np.abs(i[nz[0]:]) < 1e-6)


def test_controlled_voltage_source_set_between_steps():
    """A controlled source changed between steps drives the new waveform from the next step (resistive load:
    v = amp cos(w t + phase) exactly)."""
    net = Network(DT, 60.0)
    rows = net.add_vsource3("S", 10e3, 0.0)
    net.add_rl3("S", None, 100.0, 0.0)
    sim = Simulator(net)
    sim.run(10)
    sim.set_vsource(rows, 5000.0, [0.3, 0.3 - 2 * math.pi / 3, 0.3 + 2 * math.pi / 3])
    sim.run(1)
    t = sim.t_s
    assert abs(sim.v_bus("S")[0] - 5000.0 * math.cos(W * t + 0.3)) < 1e-6
