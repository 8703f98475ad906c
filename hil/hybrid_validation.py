"""Hybrid-interface validation (docs/results.md, "Hybrid-interface validation"): the Kundur co-simulation with the
wind farm replaced by a fixed power injection (configs/validation/kundur_fixed_injection.toml) against the
full-system TSA run of the same case and event. The reference, the comparison and the reading of a recording,
shared by tests/test_hybrid_interface.py (the acceptance tests at the run's exchange period, 1 ms by default) and
`hil bench periods` (hil/runtime/period_study.py: the same figures at other exchange periods).

Tolerances, stated before the measurement (the test's docstring): (a) bus 7, 8, 9 |V| max error <= 3 % of pre-fault
outside the SETTLE_S after the fault's application and clearing; (b) aggregate relative speed vs the full model's
COI relative speed <= 15 % of its peak; (c) inter-area mode fitted from 1.5 s: frequency within 5 %, damping ratio
within 0.03.
"""
from __future__ import annotations

import numpy as np

CONFIG = "configs/validation/kundur_fixed_injection.toml"
T_END, T_FAULT, T_CLEAR = 10.0, 1.0, 1.1
EVENT = [{"t_s": T_FAULT, "type": "fault", "bus": 8}, {"t_s": T_CLEAR, "type": "clear_fault", "bus": 8}]
H = {"G1": 6.5, "G2": 6.5, "G3": 6.175, "G4": 6.175}
SETTLE_S = 0.020           # interface settling after a switching event: one DFT cycle (16.7 ms) + exchange + ramp
TOL_V, TOL_REL, TOL_F, TOL_ZETA = 0.03, 0.15, 0.05, 0.03
FIT_FROM_S = 1.5
FARM = {"bus": 12, "p_mw": 200.0, "q_mvar": 0.0}
DFT_CYCLE_S = 1.0 / 60.0


def settle_s(exchange_s: float) -> float:
    """The settling window by its definition (one DFT cycle + one exchange + the ramp over the next), at a given
    exchange period: 18.7 ms at 1 ms (SETTLE_S = 20 ms is that, rounded up), 33.4 ms at 8.35 ms."""
    return max(SETTLE_S, DFT_CYCLE_S + 2.0 * exchange_s)


def full_reference(t_end_s=T_END):
    """Full-system TSA run: Kundur with the farm at bus 12 as a constant-power injection of its power-flow value."""
    from hil.grid.case import load_case
    from hil.grid.powerflow import solve_powerflow
    from hil.grid.tsa import TransientSimulator
    from hil.reduce.config import ReduceConfig

    o = ReduceConfig.load("configs/reduce/kundur.toml").tsa_options
    case = load_case("kundur", wind=True)
    (w,) = case.wind_farms
    assert (w.bus, w.p_mw, w.q_mvar) == (FARM["bus"], FARM["p_mw"], FARM["q_mvar"])
    w.zip = (0.0, 0.0, 1.0)                      # constant power (the case's default is constant current)
    pf = solve_powerflow(case)
    sim = TransientSimulator.from_case(case, pf=pf, dt_s=o["dt_s"], excitation=o["excitation"], pss=o["pss"])
    tr = sim.simulate(t_end_s, EVENT)
    assert sim.failed_steps == 0
    return sim, tr


def _at(tr_t, x, tq):
    """Value at the end of the step ending at tq (where an event shares the time stamp, the row before the event:
    an event at t_e acts on the steps after t_e, as in the TSA node)."""
    return x[np.searchsorted(tr_t, tq - 1e-9, side="left")]


def coi_rel(tr, tq):
    coi = lambda ns: sum(H[n] * tr.state(n, "omega_pu") for n in ns) / sum(H[n] for n in ns)
    return _at(tr.t_s, coi(["G3", "G4"]) - coi(["G1", "G2"]), tq)


def fit_mode(t, y):
    """Damped sinusoid a e^{-s t} cos(2 pi f t + phi) + c by least squares: (f_hz, damping ratio)."""
    from scipy.optimize import least_squares

    t = t - t[0]
    r = lambda p: p[0] * np.exp(-p[1] * t) * np.cos(2 * np.pi * p[2] * t + p[3]) + p[4] - y
    best = min((least_squares(r, [np.abs(y).max(), 0.5, 0.6, ph, 0.0]) for ph in np.linspace(-3, 3, 7)),
               key=lambda s: s.cost)
    s, f = best.x[1], best.x[2]
    return float(f), float(s / np.hypot(s, 2 * np.pi * f))


def compare(t, v, rel, tr, settle=SETTLE_S):
    """Figures of a run (t: end of each exchange; v {bus: |V| (n,)}; rel: aggregate relative speed) vs the full TSA.
    settle: the window after the fault's application and clearing left out of (a). Samples after the reference's
    end are left out (a run of T_END at 8.35 ms ends at 1198 x 8.35 ms = 10.003 s)."""
    keep = t <= tr.t_s[-1] + 1e-9
    if not keep.all():
        t, v, rel = t[keep], {b: x[keep] for b, x in v.items()}, rel[keep]
    out = {"v_err_pct": {}, "v_err_all_pct": {}}
    quiet = ~(((t >= T_FAULT) & (t < T_FAULT + settle)) | ((t >= T_CLEAR) & (t < T_CLEAR + settle)))
    for b, vb in v.items():
        vf = _at(tr.t_s, tr.vm(b), t)
        e = np.abs(vb - vf) / vf[0]
        out["v_err_pct"][b] = 100 * float(e[quiet].max())
        out["v_err_all_pct"][b] = 100 * float(e.max())
    fr = coi_rel(tr, t)
    out["rel_peak_full"], out["rel_peak_cosim"] = float(np.abs(fr).max()), float(np.abs(rel).max())
    out["rel_err_pct"] = 100 * float(np.abs(rel - fr).max() / max(np.abs(fr).max(), 1e-12))
    m = t >= FIT_FROM_S
    if m.sum() > 200:
        out["mode_full"], out["mode_cosim"] = fit_mode(t[m], fr[m]), fit_mode(t[m], rel[m])
    return out


def read_cosim(rec, exchange_s: float):
    """(t, v {7, 8, 9: |V|}, rel) from a recording of the validation run: the TSA node's published retained-bus
    voltages and aggregate speeds. The TSA node's reply to exchange k (stamped t_k) is its state at t_k + one
    exchange period, so t = t_k + exchange_s. Samples after T_END (the full TSA run's end) are left out: a run of
    T_END at 8.35 ms has 1198 exchanges, up to 10.003 s."""
    from hil.runtime import mcapio

    return cosim_arrays([m for _, _, m in mcapio.iter_messages(rec, topics="*/tsa/buses")],
                        [m for _, _, m in mcapio.iter_messages(rec, topics="*/tsa/machines")], exchange_s)


def cosim_arrays(buses, machines, exchange_s: float):
    """read_cosim's arrays from the TSA node's `buses` and `machines` messages (decoded, in order): from a recording,
    or from the in-process harness (`Harness.messages["tsa/buses"]`, tests/test_hybrid_interface.py)."""
    t = np.array([m.t_s for m in buses]) + exchange_s
    names = buses[0].body["names"].split(",")
    v = {b: np.array([m.body["v_mag_pu"][names.index(str(b))] for m in buses]) for b in (7, 8, 9)}
    mn = machines[0].body["names"].split(",")
    sp = np.array([m.body["speed_pu"] for m in machines])
    rel = sp[:, mn.index("G3+G4")] - sp[:, mn.index("G1+G2")]
    keep = t <= T_END + 1e-9
    return t[keep], {b: x[keep] for b, x in v.items()}, rel[keep]


def figures(t, v, rel, reference=None, exchange_s: float = 0.001) -> dict:
    """Every figure of the validation: compare() with SETTLE_S, (a) also with the window scaled to the exchange
    period (settle_s), the full model's eigenvalue of the inter-area mode, the pre-fault check."""
    sim, tr = reference or full_reference()
    from hil.grid.smallsignal import analyse

    inter = min(analyse(sim)[1], key=lambda x: x.freq_hz)
    figs = compare(t, v, rel, tr)
    figs["mode_full_eig"] = (float(inter.freq_hz), float(inter.damping_ratio))
    figs["t_end_s"] = float(t[-1])
    figs["exchange_s"] = exchange_s
    figs["settle_scaled_s"] = settle_s(exchange_s)
    figs["v_err_scaled_pct"] = compare(t, v, rel, tr, settle=settle_s(exchange_s))["v_err_pct"]
    pre = t < T_FAULT
    figs["pre_fault_v_dev"] = max(float(np.max(np.abs(v[b][pre] - tr.vm(b)[0]))) for b in (7, 8, 9))
    figs["pre_fault_rel"] = float(np.max(np.abs(rel[pre])))
    return figs


def verdict(figs: dict, scaled: bool = False) -> dict:
    """Pass/fail of (a), (b), (c) on figures() (scaled: (a) with the settle window scaled to the exchange)."""
    (ff, zf), (fc, zc) = figs["mode_full"], figs["mode_cosim"]
    ve = figs["v_err_scaled_pct" if scaled else "v_err_pct"]
    return {"a": max(ve.values()) <= 100 * TOL_V, "b": figs["rel_err_pct"] <= 100 * TOL_REL,
            "c_f": abs(fc - ff) <= TOL_F * ff, "c_zeta": abs(zc - zf) <= TOL_ZETA}
