"""Reference test: the coupled co-simulation after a bolted fault next to the wind farm, cross-checked against the
whole Kundur network in EMT (hil.emt.full_network), which shares none of the co-simulation's interface (no FDNE, no
TSA, no Norton current, no phasor exchange).

Source of the reference: Kundur Example 12.6 (hil/grid/cases/kundur.json) built in `hil.emt.StudyArea`: the four
generators as constant EMFs E'' behind ra + j x''d from the power flow of the case with its 200 MW farm, their
step-up transformers, the eight pi lines, the loads and capacitors of buses 7 and 9 as constant impedances, and the
co-simulation's own DFIG farm (the turbine of configs/kundur_two_area.toml, taken from the loaded config). Fault: three
phases to ground at bus 9 through 0.01 ohm, 13.0-13.1 s in the co-simulation (the TSA's bolted fault, pi controller,
seed 17), at the same point on wave in the reference (its EMFs rotated by the co-simulation's drift against w0 t at the
fault). The reference starts in its steady state at the co-simulation's operating point at the fault (the held wind
whose equilibrium is the co-simulation's rotor speed there, 12.40 m/s, and its pitch) and from the fault on replays the
co-simulation's wind and pitch command, so that the comparison is about the electrical response. Both are sampled as
the co-simulation publishes: the turbine every 10 ms, the bus-10 phasors every 1 ms (one-cycle DFT in both), time
relative to the fault command.

Measured 2026-12-25 (co-simulation / reference) and the tolerances asserted (check(); 1.5-10x the measured figure):
- before the fault: P 191.4 / 191.8 MW (mean of the second before; 2 %), |V10| 0.9832 / 0.9830 pu (1 %), |I10| 2.011
  / 2.012 pu (1 %); the reference steady (P within 0.05 MW, |V10| and V_pcc within 1e-4 pu over its pre-fault second);
- in the fault: |V10| 0.281 / 0.286 pu (mean over 20-100 ms; 0.03 pu);
- after clearing: |V10| back above 0.9 pu 29 / 25 ms after clearing (both within 50 ms); P back within 10 % of its
  pre-fault value for good 0.11 / 0.28 s after clearing (both within 1 s); over 0.5-1.5 s after clearing: P mean 192.5
  / 193.4 MW (3 %), half peak-to-peak 9.8 / 13.4 MW (8 MW apart, both below 10 % of rating), |V10| 1.005 / 0.983 pu
  (5 %), |I10| 1.97 / 2.03 pu (8 %), |V10 I10| 1.984 / 1.995 pu (3 %); Q over 0.2-1.5 s -4.0 / +0.9 Mvar (10 Mvar);
  V_pcc over 0.2-1.5 s at or above 0.9 pu in both (min 0.970 / 0.949).
Not asserted (they differ for the reasons below; docs/results.md gives them): the farm's P, Q and V_pcc in the fault
and in the first 0.2 s after clearing.
Expected differences (docs/results.md, "Cross-check: a fault next to the farm against the whole network in EMT"):
constant EMFs (the co-simulation's AVRs at their 7 pu ceiling during the fault lift |V10| to 1.05 pu after clearing,
with constant field voltage it falls to 0.91 pu; its machines swing: inter-area angle -14 to +9 deg, the frequency up
0.3-0.5 %); the interface's exchange delay and one-cycle DFT (the co-simulation's bus 10 dips 1-3 ms later and less
abruptly, with a 1.3 pu swell in its first 2 ms): the rotor current peaks at 1.7-1.8 pu instead of 2.3-2.5 pu and
the crowbar (2 pu) fires only in the reference, which is what the large differences in the fault and the first 0.2 s
after clearing come from (the reference with its crowbar disabled: P 32 / 29 MW, Q 128 / 121 Mvar in the fault); the
reference's breaker poles clear at their current zeros (the TSA clears all three at once); loads as constant
impedances (the TSA's P at 7 and 9 is constant current); the FDNE models the healthy network, also in the fault.

It fails on a farm that does not recover: test_the_cross_check_rejects_a_farm_that_does_not_recover (the swing of the
co-simulation before the PLL fix of 2026-12-25, 12 Hz between -240 and +350 MW); on that code itself (commit 44c7fd4)
the comparison fails on both sides: the co-simulation's P never back within 10 % (mean 108.9 MW, half peak-to-peak
277 MW over 0.5-1.5 s) and the reference's crowbar latched on (V_pcc 0.82-0.86 pu below its 0.85 pu release: P 228 MW
as a squirrel-cage generator).
Wall time (warm numba caches): 10-23 s measured with other jobs on the machine (load average 5 on its 2 cores), 8-12 s
of CPU; most of it the 14.6 s harness run (5.5 s wall on the idle machine), the 2.7 s reference 0.5-0.7 s.
"""
import cmath
import math

import numpy as np
import pytest

from hil.emt.full_network import KUNDUR_TURBINE, machine_impedance_pu, run_fault_reference, wind_for_speed
from hil.grid.case import load_case
from hil.grid.powerflow import solve_powerflow
from hil.reduce import partition
from hil.runtime import config
from hil.runtime.harness import Harness

KUNDUR = "configs/kundur_two_area.toml"
T_FAULT, DURATION, AFTER = 13.0, 0.1, 1.5          # fault command, its duration, the compared time after clearing
T_CLEAR = DURATION                                  # clearing, relative to the fault command
TOL = {"p_pre": 0.02, "v10_pre": 0.01, "i10_pre": 0.01, "v10_fault_pu": 0.03, "v10_back_s": 0.05, "p_back_s": 1.0,
       "p_mean": 0.03, "p_osc_mw": 8.0, "p_osc_max_pct": 10.0, "v10_after": 0.05, "i10_after": 0.08, "s10_after": 0.03,
       "q_mvar": 10.0, "v_pcc_min_pu": 0.9}


def kundur_point() -> dict:
    """The power-flow point of the case with its 200 MW farm, as the plain data hil.emt.full_network takes."""
    case = load_case("kundur", wind=True)
    pf = solve_powerflow(case)
    assert pf.converged
    return {"case": case.raw, "v_pu": dict(zip(pf.bus_ids, pf.v)),
            "s_gen_mva": {n: complex(p, q) for n, p, q in zip(pf.gen_names, pf.gen_p_mw, pf.gen_q_mvar)}}


def _win(t, a, b):
    return (t >= a - 1e-9) & (t <= b + 1e-9)


def _back_within(t, p, p_pre, band=0.10):
    """Seconds after clearing from which P stays within band x p_pre of p_pre to the end of the window (inf: it is
    outside at the window's end)."""
    sel = _win(t, T_CLEAR, T_CLEAR + AFTER)
    ts, ok = t[sel], np.abs(p[sel] - p_pre) <= band * abs(p_pre)
    bad = np.nonzero(~ok)[0]
    if len(bad) == 0:
        return 0.0
    return math.inf if bad[-1] == len(ok) - 1 else float(ts[bad[-1] + 1] - T_CLEAR)


def figures(s: dict) -> dict:
    """The compared figures of one run. s: t (10 ms turbine samples, s after the fault command), p (MW), q (Mvar),
    v_pcc (pu); tb (1 ms), v10, i10 (complex phasors, pu on 100 MVA at 230 kV, i10 from the farm into bus 10)."""
    t, tb = s["t"], s["tb"]
    v10, i10 = np.abs(s["v10"]), np.abs(s["i10"])
    p_pre = float(np.mean(s["p"][_win(t, -1.0, -0.001)]))
    late, late_b = _win(t, T_CLEAR + 0.5, T_CLEAR + AFTER), _win(tb, T_CLEAR + 0.5, T_CLEAR + AFTER)
    c, cb = _win(t, T_CLEAR + 0.2, T_CLEAR + AFTER), _win(tb, T_CLEAR + 0.2, T_CLEAR + AFTER)
    a, ab = _win(t, 0.0, T_CLEAR), _win(tb, 0.02, T_CLEAR)
    b, bb = _win(t, T_CLEAR, T_CLEAR + 0.2), _win(tb, T_CLEAR, T_CLEAR + 0.2)
    back = np.nonzero((tb > T_CLEAR) & (v10 >= 0.9))[0]
    return {
        "p_pre_mw": p_pre, "v10_pre_pu": float(np.mean(v10[_win(tb, -0.1, -0.001)])),
        "i10_pre_pu": float(np.mean(i10[_win(tb, -0.1, -0.001)])),
        # (a) in the fault
        "a_p_mean_mw": float(np.mean(s["p"][a])), "a_p_min_mw": float(np.min(s["p"][a])),
        "a_q_mean_mvar": float(np.mean(s["q"][a])), "a_v_pcc_min_pu": float(np.min(s["v_pcc"][a])),
        "a_v10_mean_pu": float(np.mean(v10[ab])), "a_i10_mean_pu": float(np.mean(i10[ab])),
        # (b) the first 0.2 s after clearing
        "b_p_min_mw": float(np.min(s["p"][b])), "b_p_max_mw": float(np.max(s["p"][b])),
        "b_p_mean_mw": float(np.mean(s["p"][b])), "b_q_min_mvar": float(np.min(s["q"][b])),
        "b_q_max_mvar": float(np.max(s["q"][b])), "b_v_pcc_min_pu": float(np.min(s["v_pcc"][b])),
        "b_v_pcc_max_pu": float(np.max(s["v_pcc"][b])), "b_v10_max_pu": float(np.max(v10[bb])),
        "b_i10_max_pu": float(np.max(i10[bb])),
        "v10_back_s": float(tb[back[0]] - T_CLEAR) if len(back) else math.inf,
        # (c) 0.2-1.5 s after clearing
        "p_back_s": _back_within(t, s["p"], p_pre),
        "c_p_mean_mw": float(np.mean(s["p"][late])), "c_p_osc_mw": 0.5 * float(np.ptp(s["p"][late])),
        "c_q_mean_mvar": float(np.mean(s["q"][c])),
        "c_v_pcc_min_pu": float(np.min(s["v_pcc"][c])), "c_v_pcc_max_pu": float(np.max(s["v_pcc"][c])),
        "c_v10_mean_pu": float(np.mean(v10[late_b])), "c_v10_min_pu": float(np.min(v10[cb])),
        "c_v10_max_pu": float(np.max(v10[cb])), "c_i10_mean_pu": float(np.mean(i10[late_b])),
        "c_s10_mean_pu": float(np.mean(np.abs(s["v10"] * np.conj(s["i10"]))[late_b])),
    }


def check(fc: dict, fr: dict, rated_mw: float = 200.0) -> list[str]:
    """The cross-check's tolerances (module docstring) on the figures of the co-simulation (fc) and the reference (fr);
    returns what fails."""
    bad = []

    def rel(key, tol):
        if not abs(fr[key] - fc[key]) <= tol * abs(fr[key]):
            bad.append(f"{key}: co-sim {fc[key]:.4g}, reference {fr[key]:.4g} (more than {100 * tol:g} % apart)")

    def at_most(key, lim):
        for who, f in (("co-sim", fc), ("reference", fr)):
            if not f[key] <= lim:
                bad.append(f"{key}: {who} {f[key]:.4g} > {lim:g}")

    rel("p_pre_mw", TOL["p_pre"])
    rel("v10_pre_pu", TOL["v10_pre"])
    rel("i10_pre_pu", TOL["i10_pre"])
    if not abs(fr["a_v10_mean_pu"] - fc["a_v10_mean_pu"]) <= TOL["v10_fault_pu"]:
        bad.append(f"a_v10_mean_pu: co-sim {fc['a_v10_mean_pu']:.4f}, reference {fr['a_v10_mean_pu']:.4f}")
    at_most("v10_back_s", TOL["v10_back_s"])
    at_most("p_back_s", TOL["p_back_s"])
    rel("c_p_mean_mw", TOL["p_mean"])
    if not abs(fr["c_p_osc_mw"] - fc["c_p_osc_mw"]) <= TOL["p_osc_mw"]:
        bad.append(f"c_p_osc_mw: co-sim {fc['c_p_osc_mw']:.1f}, reference {fr['c_p_osc_mw']:.1f} MW")
    at_most("c_p_osc_mw", TOL["p_osc_max_pct"] / 100.0 * rated_mw)
    rel("c_v10_mean_pu", TOL["v10_after"])
    rel("c_i10_mean_pu", TOL["i10_after"])
    rel("c_s10_mean_pu", TOL["s10_after"])
    if not abs(fr["c_q_mean_mvar"] - fc["c_q_mean_mvar"]) <= TOL["q_mvar"]:
        bad.append(f"c_q_mean_mvar: co-sim {fc['c_q_mean_mvar']:.1f}, reference {fr['c_q_mean_mvar']:.1f}")
    for who, f in (("co-sim", fc), ("reference", fr)):
        if not f["c_v_pcc_min_pu"] >= TOL["v_pcc_min_pu"]:
            bad.append(f"c_v_pcc_min_pu: {who} {f['c_v_pcc_min_pu']:.3f} < {TOL['v_pcc_min_pu']}")
    return bad


@pytest.fixture(scope="module")
def runs():
    """The co-simulation (in-process harness, lockstep) to 1.5 s after clearing and the reference at its operating
    point at the fault, both as series for `figures`."""
    cfg = config.load(KUNDUR, [f"run.duration_s={T_FAULT + DURATION + AFTER + 0.01}",
                               'nodes.controller.controller="pi"', "run.seed=17",
                               f'nodes.tsa.events=[{{t_s={T_FAULT},type="fault",bus=9,r_pu=0.0,x_pu=0.0,'
                               f'duration_s={DURATION}}}]'])
    h = Harness(cfg).run()
    emt = h.nodes["emt"]
    dx = cfg["run"]["exchange_period_s"]
    tb = h.messages["emt/turbine/wt1"]
    t = np.round(np.array([m.t_s for m in tb]) + dx - T_FAULT, 6)       # a sample is taken at the exchange's end
    co = {"t": t, **{k: np.array([m.body[f] for m in tb]) for k, f in
                     (("p", "p_e_mw"), ("q", "q_mvar"), ("v_pcc", "v_pcc_pu"), ("w", "omega_r_pu"),
                      ("pitch", "pitch_deg"))}}
    bd = h.messages["emt/boundary"]
    co["tb"] = np.round(np.array([m.t_s for m in bd]) + dx - T_FAULT, 6)
    co["v10"] = np.array([complex(*m.body["v_pu"][0]) for m in bd])
    co["i10"] = np.array([complex(*m.body["i_pu"][0]) for m in bd])
    cmds = h.messages["controller/pitch/wt1"]
    ck = np.array([m.k for m in cmds])
    cv = np.array([m.body["pitch_cmd_deg"] for m in cmds])
    delay = emt.params["controller_delay_steps"]

    def pitch_cmd(t_rel):       # the command the co-simulation's turbine had at that exchange
        k = int(round((T_FAULT + t_rel) / dx))
        return float(cv[np.searchsorted(ck, k - delay, side="right") - 1])

    pre = np.nonzero(t < 0)[0][-1]
    pitch0 = float(co["pitch"][pre])
    wind0 = wind_for_speed(float(co["w"][pre]), pitch0)
    jb = np.nonzero(co["tb"] < 0)[0][-1]
    point = kundur_point()
    shift = math.degrees(cmath.phase(co["v10"][jb] / point["v_pu"][10]))
    turbine = cfg["nodes"]["emt"]["study_area"]["turbines"][0]
    r = run_fault_reference(point, 9, DURATION, wind_mps=lambda t_rel: emt.wind_mps("wt1", T_FAULT + t_rel),
                            pitch_deg=pitch_cmd, wind_pre_mps=wind0, pitch_pre_deg=pitch0, t_pre_s=1.0,
                            t_post_s=AFTER + 0.1, turbine=turbine, angle_deg=shift)
    keep = _win(co["t"], -1.0 + dx, T_CLEAR + AFTER)        # the reference's samples: from -0.999 s
    keep_b = _win(co["tb"], -1.0 + dx, T_CLEAR + AFTER)
    co = {k: (v[keep_b] if k in ("tb", "v10", "i10") else v[keep]) for k, v in co.items()}
    rt = np.round(r["t_s"], 6)
    at, ab = np.searchsorted(rt, co["t"]), np.searchsorted(rt, co["tb"])
    assert np.allclose(rt[at], co["t"]) and np.allclose(rt[ab], co["tb"])
    ref = {"t": co["t"], "p": r["p_mw"][at], "q": r["q_mvar"][at], "v_pcc": r["v_pcc_pu"][at], "tb": co["tb"],
           "v10": r["v_b10"][ab], "i10": r["i_b10"][ab]}
    return {"co": co, "ref": ref, "raw": r, "wind0": wind0, "shift_deg": shift, "turbine": turbine}


def test_the_reference_farm_and_machines_are_the_co_simulation_s(runs):
    """KUNDUR_TURBINE (the module's default) is configs/kundur_two_area.toml's turbine, apart from wind and pitch; the
    machine impedance behind the EMFs is the one the reduction gives the FDNE (hil.reduce.partition)."""
    skip = {"wind_mps", "pitch_deg"}
    assert {k: v for k, v in runs["turbine"].items() if k not in skip} == KUNDUR_TURBINE
    case = load_case("kundur", wind=True)
    for raw, gen in zip(case.raw["generators"], case.generators):
        z = partition.machine_impedance_pu(gen.machine, case.base_mva)
        assert machine_impedance_pu(case.raw, raw) == pytest.approx(z, rel=1e-12)


def test_the_reference_starts_in_steady_state(runs):
    """The whole network in EMT starts at the co-simulation's operating point and stays there until the fault."""
    r = runs["raw"]
    pre = r["t_s"] < -1e-9
    assert np.ptp(r["p_mw"][pre]) < 0.05 and np.ptp(r["v_b10_pu"][pre]) < 1e-4 and np.ptp(r["v_pcc_pu"][pre]) < 1e-4
    assert abs(r["v_b10_pu"][pre][-1] - 0.983) < 0.01
    assert not r["crowbar"][pre].any()


def test_the_co_simulation_against_the_whole_network_in_emt(runs):
    """The figures of the module docstring within its tolerances (check())."""
    fc, fr = figures(runs["co"]), figures(runs["ref"])
    bad = check(fc, fr)
    assert not bad, "\n".join(bad) + "\n" + "\n".join(f"{k}: {fc[k]:.4g} / {fr[k]:.4g}" for k in fc)


def test_the_cross_check_rejects_a_farm_that_does_not_recover(runs):
    """The co-simulation before the PLL fix: after clearing the farm swung between -240 and +350 MW at 12 Hz."""
    co = dict(runs["co"])
    after = co["t"] > T_CLEAR
    co["p"] = np.where(after, 55.0 + 295.0 * np.sin(2 * np.pi * 12.0 * co["t"]), co["p"])
    bad = check(figures(co), figures(runs["ref"]))
    assert any(b.startswith("p_back_s: co-sim inf") for b in bad), bad
    assert any(b.startswith("c_p_mean_mw") for b in bad) and any(b.startswith("c_p_osc_mw") for b in bad), bad
