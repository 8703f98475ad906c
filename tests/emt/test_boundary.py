"""Boundary interface: DFT phasors, Thevenin / FDNE equivalents, Norton injection, hot swap."""
import math

import numpy as np
import pytest

from hil.emt.boundary import (PhasorEstimator, dft_off_nominal, fdne_admittance, fdne_rl_forward_euler,
                              fdne_rl_trapezoidal)
from hil.emt.network import Network
from hil.emt.solver import Port, Simulator
from hil.emt.study_area import StudyArea

W = 2 * math.pi * 60.0
DT = 50e-6


def _balanced(f_hz, vrms, phi, n):
    t = np.arange(n) * DT
    return np.array([math.sqrt(2) * vrms * np.cos(2 * math.pi * f_hz * t + phi - 2 * math.pi * p / 3)
                     for p in range(3)]).T, t


@pytest.mark.reference
def test_dft_nominal_and_delay():
    """One-cycle DFT of a balanced 60 Hz signal: exact (1e-9) once the window is full (one cycle, 334
    samples); after an amplitude step it settles in one cycle and is half-way at ~T0/2.
    Source: definition of the RMS phasor, V = |V| e^{j phi}."""
    est = PhasorEstimator(60.0, DT)
    x, _ = _balanced(60.0, 100.0, 0.3, 1000)
    for k in range(1000):
        ph = est.push(*x[k])
    assert abs(ph - 100.0 * np.exp(0.3j)) < 1e-9 * 100
    x2, _ = _balanced(60.0, 200.0, 0.3, 2000)
    hist = [est.push(*x2[1000 + k]) for k in range(400)]
    mags = np.abs(hist)
    assert abs(mags[166] - 150.0) < 1.0               # half way at T0/2 (rectangular window)
    assert abs(mags[334] - 200.0) < 1e-6 * 200        # settled after one cycle


@pytest.mark.reference
def test_dft_off_nominal_error():
    """Balanced signal at 61 Hz (and 58 Hz): the estimate equals V sinc(pi df/f0) at the angle of t - T0/2.
    Source: closed form of the one-period average of e^{j dw t}. Tolerance 2e-5 relative (discretisation)."""
    for f in (61.0, 58.0):
        est = PhasorEstimator(60.0, DT)
        n = 2000
        x, t = _balanced(f, 100.0, 0.1, n)
        for k in range(n):
            ph = est.push(*x[k])
        mag_f, lag = dft_off_nominal(f - 60.0)
        dw = 2 * math.pi * (f - 60.0)
        ex = 100.0 * mag_f * np.exp(1j * (0.1 + dw * t[-1] - lag))
        assert abs(ph - ex) < 2e-5 * 100.0
        assert abs(abs(ph) - 100.0) > 1e-4 * 100  # the error is real (not a vacuous check)


def _passive_cfg(mode="thevenin", fdne=None, i_norton=(0.0, 0.0)):
    return {
        "name": "passive", "initialise": "flat", "s_base_mva": 100.0,
        "boundaries": [{"name": "B1", "kv": 230.0, "equivalent": mode,
                        "thevenin": {"e_pu": 1.02, "e_deg": 5.0, "r_pu": 0.005, "x_pu": 0.04},
                        "fdne": fdne or {}, "i_norton_pu": list(i_norton)}],
        "lines": [{"name": "L1", "from": "B1", "to": "M", "length_km": 100.0, "r1_ohm_km": 0.05,
                   "x1_ohm_km": 0.49, "b1_us_km": 3.3}],
        "transformers": [{"name": "T1", "from": "M", "to": "LD", "s_mva": 150.0, "v1_kv": 230.0, "v2_kv": 34.5,
                          "r_pu": 0.004, "x_pu": 0.1, "conn": "YgYg"}],
        "loads": [{"name": "LD", "bus": "LD", "p_mw": 80.0, "q_mvar": 30.0}],
        "meters": ["LD"],
    }


def _passive_phasor(y_ext=None, i_n=0.0):
    """Independent positive-sequence phasor solution (SI per phase) of _passive_cfg."""
    vb, zb = 230e3 / math.sqrt(3), 230e3 ** 2 / 100e6
    E = 1.02 * np.exp(1j * math.radians(5)) * vb
    Zth = complex(0.005, 0.04) * zb
    Zl = complex(0.05, 0.49) * 100
    Yh = 1j * 3.3e-6 * 100 / 2
    a = 230 / 34.5
    Zx = complex(0.004, 0.1) * 34.5e3 ** 2 / 150e6
    Yld = (80e6 - 1j * 30e6) / 34.5e3 ** 2
    Y = np.zeros((3, 3), complex)
    rhs = np.zeros(3, complex)
    if y_ext is None:
        Y[0, 0] += 1 / Zth
        rhs[0] += E / Zth
    else:
        Y[0, 0] += y_ext
        rhs[0] -= i_n
    Y[0, 0] += 1 / Zl + Yh
    Y[1, 1] += 1 / Zl + Yh
    Y[0, 1] -= 1 / Zl
    Y[1, 0] -= 1 / Zl
    Y[1, 1] += 1 / (a * a * Zx)
    Y[2, 2] += 1 / Zx + Yld
    Y[1, 2] -= 1 / (a * Zx)
    Y[2, 1] -= 1 / (a * Zx)
    V = np.linalg.solve(Y, rhs)
    Ib = (V[0] - E) / Zth if y_ext is None else y_ext * V[0] + i_n
    return V, Ib


@pytest.mark.reference
def test_passive_study_area_behind_thevenin_matches_phasors():
    """Passive study area (Thevenin, 100 km pi line, 230/34.5 kV transformer, 80 MW + 30 Mvar load) energised
    from zero: after 0.5 s the DFT phasors of the boundary V, I and the load bus V match an independent
    phasor solution. Source: nodal phasor analysis written in the test. Tolerance 0.5 % (vector error)."""
    sa = StudyArea(_passive_cfg())
    for _ in range(500):
        m = sa.advance_exchange({})
    V, Ib = _passive_phasor()
    vb, ib = 230e3 / math.sqrt(3), 100e6 / (math.sqrt(3) * 230e3)
    b = m["boundaries"]["B1"]
    assert abs(b["v_pu"] - V[0] / vb) / abs(V[0] / vb) < 5e-3
    assert abs(b["i_pu"] - Ib / ib) / abs(Ib / ib) < 5e-3
    vld = V[2] / (34.5e3 / math.sqrt(3))
    assert abs(m["buses"]["LD"] - vld) / abs(vld) < 5e-3


@pytest.mark.reference
def test_fdne_plus_norton_reproduces_full_network():
    """DESIGN 2 check: the external network (source behind R + jX) replaced by an FDNE (eq. 7 with direct
    term, trapezoidal R-L) of its passive admittance plus the Norton current I_N = -Y_fdne(60 Hz) E. At
    60 Hz steady state I_b = Y_fdne V_b + I_N and V_b equals the full-network (Thevenin) solution.
    Source: independent phasor solution. Tolerance 0.5 %."""
    fd = fdne_rl_trapezoidal(0.005, 0.04)
    y_pu = fdne_admittance(fd["a"], fd["b"], fd["b0"], W, DT)
    E = 1.02 * np.exp(1j * math.radians(5))
    i_n = -y_pu * E
    sa = StudyArea(_passive_cfg("fdne", fd, (i_n.real, i_n.imag)))
    for _ in range(500):
        m = sa.advance_exchange({})
    b = m["boundaries"]["B1"]
    assert abs(b["i_pu"] - (y_pu * b["v_pu"] + i_n)) / abs(b["i_pu"]) < 5e-3
    V, Ib = _passive_phasor()
    vb = 230e3 / math.sqrt(3)
    assert abs(b["v_pu"] - V[0] / vb) / abs(V[0] / vb) < 5e-3


@pytest.mark.reference
def test_fdne_strictly_proper_paper_form():
    """Paper eq. 7 as printed (b0 = 0, here a forward-Euler R-L admittance) with the Norton current, on a
    resistive boundary bus (100 MW load): I_b = Y_fdne(60 Hz) V_b + I_N and V_b = -I_N / (Y_fdne + Y_load).
    Source: phasor solution. Tolerance 0.5 %. (A strictly proper FDNE is an explicit, one-step-delayed
    coupling: it is only stable when the bus admittance dominates its gain b1, see docs/emt.md.)"""
    fd = fdne_rl_forward_euler(0.005, 0.04)
    y = fdne_admittance(fd["a"], fd["b"], fd["b0"], W, DT)
    E = 1.02 * np.exp(1j * math.radians(5))
    i_n = -y * E
    cfg = {"initialise": "flat", "s_base_mva": 100.0,
           "boundaries": [{"name": "B1", "kv": 230.0, "equivalent": "fdne", "fdne": fd,
                           "i_norton_pu": [i_n.real, i_n.imag]}],
           "loads": [{"name": "LD", "bus": "B1", "p_mw": 100.0, "q_mvar": 0.0}]}
    sa = StudyArea(cfg)
    for _ in range(300):
        m = sa.advance_exchange({})
    b = m["boundaries"]["B1"]
    v_ex = -i_n / (y + 1.0)
    assert abs(b["v_pu"] - v_ex) / abs(v_ex) < 5e-3
    assert abs(b["i_pu"] - (y * b["v_pu"] + i_n)) / abs(b["i_pu"]) < 5e-3


def test_fdne_hot_swap_between_steps():
    """Swapping in identical coefficients is bit-identical to not swapping; swapping to a different
    admittance changes the solution, stays finite and settles to the new phasor solution (0.5 %)."""
    fd = fdne_rl_trapezoidal(0.005, 0.04)
    y_pu = fdne_admittance(fd["a"], fd["b"], fd["b0"], W, DT)
    i_n = -y_pu * 1.02 * np.exp(1j * math.radians(5))
    cfg = _passive_cfg("fdne", fd, (i_n.real, i_n.imag))
    runs = []
    for swap in (None, fd, fdne_rl_trapezoidal(0.005, 0.08)):
        sa = StudyArea(cfg)
        out = []
        for k in range(600):
            if k == 300 and swap is not None:
                sa.set_fdne("B1", swap)
            m = sa.advance_exchange({})
            out.append(m["boundaries"]["B1"]["v_samples_kv"].copy())
        runs.append((np.array(out), m))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.all(np.isfinite(runs[2][0]))
    assert not np.allclose(runs[0][0][-1], runs[2][0][-1], rtol=1e-3)
    fd2 = fdne_rl_trapezoidal(0.005, 0.08)
    y2 = fdne_admittance(fd2["a"], fd2["b"], fd2["b0"], W, DT)
    V, _ = _passive_phasor(y2 * (230e3 ** 2 / 100e6) ** -1 * 1.0, i_n * 100e6 / (math.sqrt(3) * 230e3))
    vb = 230e3 / math.sqrt(3)
    v = runs[2][1]["boundaries"]["B1"]["v_pu"]
    assert abs(v - V[0] / vb) / abs(V[0] / vb) < 5e-3


def test_norton_injection_is_ramped_within_the_exchange():
    """The Norton phasor moves linearly from the previous to the new value over the exchange: the injected
    samples equal -Re(sqrt2 I(t) e^{j w t}) with I(t) interpolated (resistive bus, 1e-7 relative)."""
    net = Network(DT, 60.0)
    R = 10.0
    net.add_rl3("B", None, R, 0.0)
    port = Port("B", "fdne")
    sim = Simulator(net, ports=[port])
    I0, I1 = 100.0 + 0j, 50.0 + 80.0j
    sim.inj_ph0[:] = sim.inj_ph1[:] = -I0
    sim.run(20)
    sim.inj_ph1[0] = -I1
    k0 = sim.k
    sim.run(20)
    v = sim._last_v[0][:, 0]
    for s in range(20):
        fr = (s + 1) / 20
        I = I0 + fr * (I1 - I0)
        t = (k0 + s + 1) * DT
        ex = -R * math.sqrt(2) * (I * np.exp(1j * W * t)).real
        assert abs(v[s] - ex) < 1e-7 * R * abs(I1) * 2   # node shunt 1e-9 S vs 0.1 S


def _trap(r, x):
    l = x / W
    g = 1.0 / (r + 2 * l / DT)
    return g, g * (2 * l / DT - r)     # direct gain, pole


@pytest.mark.reference
def test_two_port_fdne_with_mutual_terms():
    """Two boundary buses coupled through the external network (source behind Z1 at B1, behind Z2 at B2,
    Z12 between them; equal X/R so one denominator per row). FDNE rows with mutual terms + Norton currents
    reproduce the two-port phasor solution with local loads at both buses. Source: phasor nodal solution of
    (Y_ext(e^{jw dt}) + Y_load) V = -I_N. Tolerance 0.5 %. Dropping the mutual terms moves V by > 1 %."""
    z1, z2, z12 = (0.005, 0.05), (0.004, 0.04), (0.01, 0.1)
    g1, h1 = _trap(*z1)
    g2, h2 = _trap(*z2)
    g12, h12 = _trap(*z12)
    alpha = h1                    # pole of each trapezoidal R-L admittance, equal for equal X/R
    assert abs(h2 - alpha) < 1e-12 and abs(h12 - alpha) < 1e-12
    E1, E2 = 1.02 * np.exp(0.1j), 1.0 * np.exp(-0.05j)
    z = np.exp(-1j * W * DT)
    yd = lambda g: g * (1 + z) / (1 - alpha * z)
    Y = np.array([[yd(g1) + yd(g12), -yd(g12)], [-yd(g12), yd(g2) + yd(g12)]])
    i_n = np.array([-yd(g1) * E1, -yd(g2) * E2])

    def cfg(mutual=True):
        rows = []
        for p, (gs, other) in enumerate(((g1 + g12, "B2"), (g2 + g12, "B1"))):
            fd = {"a": [-alpha], "b": [gs], "b0": gs}
            if mutual:
                fd.update({"b_mutual": {other: [-g12]}, "b0_mutual": {other: -g12}})
            rows.append({"name": f"B{p + 1}", "kv": 345.0, "equivalent": "fdne", "fdne": fd,
                         "i_norton_pu": [i_n[p].real, i_n[p].imag]})
        return {"initialise": "flat", "s_base_mva": 100.0, "boundaries": rows,
                "loads": [{"name": "L1", "bus": "B1", "p_mw": 300.0, "q_mvar": 100.0},
                          {"name": "L2", "bus": "B2", "p_mw": 150.0, "q_mvar": 50.0}]}
    yl = np.diag([3.0 - 1.0j, 1.5 - 0.5j])
    V = np.linalg.solve(Y + yl, -i_n)
    sa = StudyArea(cfg(True))
    for _ in range(400):
        m = sa.advance_exchange({})
    for p in range(2):
        v = m["boundaries"][f"B{p + 1}"]["v_pu"]
        assert abs(v - V[p]) / abs(V[p]) < 5e-3
    sa0 = StudyArea(cfg(False))
    for _ in range(400):
        m0 = sa0.advance_exchange({})
    assert abs(m0["boundaries"]["B1"]["v_pu"] - V[0]) / abs(V[0]) > 1e-2


def test_fdne_hot_swap_to_higher_order_than_allocated():
    """A hot swap to an order above fdne_max_order enlarges the arrays: zero-padded coefficients of the same
    model (order 12 > 8) continue bit-identically."""
    fd = fdne_rl_trapezoidal(0.005, 0.04)
    y_pu = fdne_admittance(fd["a"], fd["b"], fd["b0"], W, DT)
    i_n = -y_pu * 1.02 * np.exp(1j * math.radians(5))
    cfg = _passive_cfg("fdne", fd, (i_n.real, i_n.imag))
    big = {"a": fd["a"] + [0.0] * 11, "b": fd["b"] + [0.0] * 11, "b0": fd["b0"]}
    outs = []
    for swap in (None, big):
        sa = StudyArea(cfg)
        rec = []
        for k in range(200):
            if k == 100 and swap:
                sa.set_fdne("B1", swap)
            rec.append(sa.advance_exchange({})["boundaries"]["B1"]["v_samples_kv"].copy())
        outs.append(np.array(rec))
    assert sa.sim.maxo == 12
    assert np.array_equal(outs[0], outs[1])


@pytest.mark.reference
def test_parallel_form_fdne_two_branches():
    """Parallel-form FDNE (S sections summed, each with its own denominator): the external network is a source
    behind two parallel R-L branches of different X/R, one trapezoidal section each (+ a zero direct-term
    section). The EMT waveforms equal those of the equivalent direct form (second-order common denominator,
    polynomial products) to 1e-9, and the 60 Hz state matches the phasor solution (0.5 %).
    Source: independent phasor solution (_passive_phasor with y_ext, I_N)."""
    f1, f2 = fdne_rl_trapezoidal(0.01, 0.08), fdne_rl_trapezoidal(0.002, 0.08)
    sec = {"a": [[0.0], f1["a"], f2["a"]], "b": [[0.0], f1["b"], f2["b"]], "b0": [0.0, f1["b0"], f2["b0"]]}
    # direct form of the sum: (n1 d2 + n2 d1) / (d1 d2)
    n1, d1 = np.array([f1["b0"], f1["b"][0]]), np.array([1.0, f1["a"][0]])
    n2, d2 = np.array([f2["b0"], f2["b"][0]]), np.array([1.0, f2["a"][0]])
    num, den = np.polyadd(np.polymul(n1[::-1], d2[::-1]), np.polymul(n2[::-1], d1[::-1]))[::-1], \
        np.polymul(d1[::-1], d2[::-1])[::-1]
    direct = {"a": list(den[1:]), "b": list(num[1:]), "b0": float(num[0])}
    y_pu = fdne_admittance(sec["a"], sec["b"], sec["b0"], W, DT)
    assert abs(y_pu - fdne_admittance(direct["a"], direct["b"], direct["b0"], W, DT)) < 1e-12 * abs(y_pu)
    E = 1.02 * np.exp(1j * math.radians(5))
    i_n = -y_pu * E
    outs = []
    for fd in (sec, direct):
        sa = StudyArea(_passive_cfg("fdne", fd, (i_n.real, i_n.imag)))
        rec = [sa.advance_exchange({})["boundaries"]["B1"]["v_samples_kv"].copy() for _ in range(500)]
        outs.append((np.array(rec), sa))
    assert outs[0][1].sim.maxs == 3
    assert np.max(np.abs(outs[0][0] - outs[1][0])) < 1e-9 * np.max(np.abs(outs[1][0]))
    m = outs[0][1].advance_exchange({})
    b = m["boundaries"]["B1"]
    vb, zb, ib = 230e3 / math.sqrt(3), 230e3 ** 2 / 100e6, 100e6 / (math.sqrt(3) * 230e3)
    Vx, _ = _passive_phasor(y_pu / zb, i_n * ib)         # SI: y_ext in S, I_N in A
    assert abs(b["v_pu"] - Vx[0] / vb) / abs(Vx[0] / vb) < 5e-3
    assert abs(b["i_pu"] - (y_pu * b["v_pu"] + i_n)) / abs(b["i_pu"]) < 5e-3
