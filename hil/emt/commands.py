"""CLI commands of hil.emt: `register(sub)` adds top-level commands, `register_bench(sub)` adds `hil bench ...` targets."""
from __future__ import annotations

import copy
import json
import time


def register(sub):
    """Add this package's top-level commands to the argparse subparsers `sub`."""
    p = sub.add_parser("emt-figures", help="EMT/DFIG validation figures of docs/emt.md (P vs wind, overspeed, FRT)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=figures_emt)


def figures(winds=(6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0)) -> dict:
    """Steady-state P vs wind against the Cp model, overspeed at 15 m/s, 6-cycle PCC fault at 11 m/s."""
    import numpy as np

    from .study_area import EXAMPLE_CONFIG, StudyArea

    def cfg(w):
        c = copy.deepcopy(EXAMPLE_CONFIG)
        c["turbines"][0]["wind_mps"] = w
        return c
    rows = []
    for v in winds:
        sa = StudyArea(cfg(v))
        ms = [sa.advance_exchange({}) for _ in range(600)]
        t = sa.turbines[0]
        pe = float(np.mean([m["turbines"]["WT1"]["p_e_mw"] for m in ms[-100:]]))
        wt = ms[-1]["turbines"]["WT1"]["omega_t_pu"]
        pcp = t.p_aero_pu(wt, v, 0.0) * t.s_va * 1e-6
        rows.append({"wind_mps": v, "omega_r_pu": ms[-1]["turbines"]["WT1"]["omega_r_pu"], "p_e_mw": pe,
                     "p_cp_mw": pcp, "error_pct": 100 * (pe - pcp) / pcp})
    sa = StudyArea(cfg(15.0))
    ms = [sa.advance_exchange({}) for _ in range(1500)]
    w = [m["turbines"]["WT1"]["omega_r_pu"] for m in ms]
    over = {"wind_mps": 15.0, "omega_r_start_pu": w[0], "omega_r_after_1p5s_pu": w[-1],
            "domega_dt_pu_per_s": (w[-1] - w[0]) / 1.5,
            "p_e_mw": float(np.mean([m["turbines"]["WT1"]["p_e_mw"] for m in ms[-100:]]))}
    c = cfg(11.0)
    c["faults"][0].update({"t_on_s": 0.2, "t_off_s": 0.3})
    sa = StudyArea(c)
    ms = [sa.advance_exchange({}) for _ in range(1600)]
    get = lambda k: np.array([m["turbines"]["WT1"][k] for m in ms])
    p, v, w, vdc = get("p_e_mw"), get("v_pcc_pu"), get("omega_r_pu"), get("v_dc_pu")
    fault = {"p_prefault_mw": float(p[100:190].mean()), "v_pcc_min_pu": float(v[200:300].min()),
             "omega_r_max_dev_pu": float(np.abs(w - w[0]).max()), "v_dc_max_pu": float(vdc.max()),
             "crowbar_count": ms[-1]["turbines"]["WT1"]["crowbar_count"],
             "p_1p3s_after_clearing_mw": float(p[-100:].mean()),
             "p_recovery_error_pct": float(100 * (p[-100:].mean() - p[100:190].mean()) / p[100:190].mean()),
             "finite": bool(np.all(np.isfinite(p)))}
    return {"p_vs_wind": rows, "overspeed": over, "fault_3ph_pcc_6_cycles": fault}


def figures_emt(args) -> int:
    r = figures()
    if args.json:
        print(json.dumps(r))
        return 0
    print("wind m/s | w_r pu | P_e MW | P_cp MW | error %")
    for x in r["p_vs_wind"]:
        print(f"{x['wind_mps']:8.1f} | {x['omega_r_pu']:6.3f} | {x['p_e_mw']:6.2f} | {x['p_cp_mw']:7.2f} | "
              f"{x['error_pct']:6.2f}")
    print("overspeed:", json.dumps(r["overspeed"]))
    print("3-phase PCC fault, 6 cycles:", json.dumps(r["fault_3ph_pcc_6_cycles"]))
    return 0


def register_bench(sub):
    """Add this package's benchmark targets to the `hil bench` subparsers `sub`."""
    p = sub.add_parser("emt", help="EMT study-area kernel speed (single DFIG turbine, FDNE boundary)")
    p.add_argument("--seconds", type=float, default=2.0, help="simulated seconds to time (default 2.0)")
    p.add_argument("--equivalent", choices=("fdne", "thevenin"), default="fdne",
                   help="boundary equivalent (default fdne, order padded to fdne_max_order)")
    p.add_argument("--turbines", type=int, default=1, help="turbines (each with its own boundary bus)")
    p.add_argument("--blocks", type=int, default=5, help="timed blocks (median and best reported)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=bench_emt)


def bench_config(equivalent: str = "fdne", turbines: int = 1) -> dict:
    """The benchmark study area: EXAMPLE_CONFIG (0.69/34.5/230 kV chain, X to the boundary) per turbine."""
    import numpy as np

    from .boundary import fdne_admittance, fdne_rl_trapezoidal
    from .study_area import EXAMPLE_CONFIG
    cfg = copy.deepcopy(EXAMPLE_CONFIG)
    b0 = cfg["boundaries"][0]
    t0 = cfg["turbines"][0]
    th = b0["thevenin"]
    fd = fdne_rl_trapezoidal(th["r_pu"], th["x_pu"], cfg["dt_s"], cfg["f0_hz"])
    y = fdne_admittance(fd["a"], fd["b"], fd["b0"], 2 * np.pi * cfg["f0_hz"], cfg["dt_s"])
    i_n = -y * th["e_pu"]
    cfg["boundaries"], cfg["turbines"], cfg["faults"] = [], [], []
    for k in range(turbines):
        b = copy.deepcopy(b0)
        b["name"] = f"B{k + 1}"
        if equivalent == "fdne":
            b.update({"equivalent": "fdne", "fdne": fd, "i_norton_pu": [i_n.real, i_n.imag]})
        t = copy.deepcopy(t0)
        t.update({"name": f"WT{k + 1}", "boundary": b["name"], "pcc_bus": f"PCC{k + 1}"})
        cfg["boundaries"].append(b)
        cfg["turbines"].append(t)
    cfg["faults"] = [{"name": "F1", "bus": "PCC1", "kind": "3ph", "r_ohm": 0.5}]
    return cfg


def run_bench(seconds: float = 2.0, equivalent: str = "fdne", turbines: int = 1, blocks: int = 5) -> dict:
    """Time advance_exchange (and the bare kernel) on one core in `blocks` blocks (median and best reported:
    the machine is shared); the JIT compile (cached) is timed apart."""
    import os
    import statistics
    t_c0 = time.perf_counter()
    from .study_area import StudyArea
    sa = StudyArea(bench_config(equivalent, turbines))
    t_build = time.perf_counter() - t_c0
    sa.advance_exchange({})
    n_x = max(int(round(seconds / blocks / (sa.dt_s * sa.exchange_steps))), 10)
    inputs = {"pitch_cmd_deg": {t.name: 0.0 for t in sa.turbines}, "wind_mps": {t.name: 10.0 for t in sa.turbines}}
    full, kern = [], []
    steps = n_x * sa.exchange_steps
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(n_x):
            m = sa.advance_exchange(inputs)
        full.append((time.perf_counter() - t0) / steps * 1e6)
        t0 = time.perf_counter()
        for _ in range(n_x):
            sa.sim.run(sa.exchange_steps)
        kern.append((time.perf_counter() - t0) / steps * 1e6)
    us = statistics.median(full)
    return {
        "equivalent": equivalent, "turbines": turbines, "dt_us": sa.dt_s * 1e6,
        "exchange_steps": sa.exchange_steps, "steps_per_block": steps, "blocks": blocks,
        "network_unknowns": int(sa.sim.n),
        "us_per_step": us, "us_per_step_min": min(full), "kernel_us_per_step": statistics.median(kern),
        "kernel_us_per_step_min": min(kern), "us_per_exchange": us * sa.exchange_steps,
        "speedup_x_realtime": sa.dt_s * 1e6 / us, "speedup_x_realtime_best": sa.dt_s * 1e6 / min(full),
        "target_us_per_step": 2.5, "meets_target": bool(us <= 2.5), "build_and_compile_s": t_build,
        "loadavg_1min": os.getloadavg()[0], "p_e_mw_check": m["turbines"]["WT1"]["p_e_mw"],
    }


def bench_emt(args) -> int:
    r = run_bench(args.seconds, args.equivalent, args.turbines, args.blocks)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"hil bench emt: {r['turbines']} turbine(s), {r['equivalent']} boundary, dt {r['dt_us']:.0f} us, "
              f"{r['network_unknowns']} MNA unknowns")
        print(f"  advance_exchange : {r['us_per_step']:.3f} us/step median, {r['us_per_step_min']:.3f} best  "
              f"({r['speedup_x_realtime']:.1f}x real time, {r['us_per_exchange']:.1f} us per "
              f"{r['exchange_steps']}-step exchange)")
        print(f"  kernel only      : {r['kernel_us_per_step']:.3f} us/step median, "
              f"{r['kernel_us_per_step_min']:.3f} best")
        print(f"  target <= 2.5 us/step: {'met' if r['meets_target'] else 'NOT met'}; "
              f"build+compile {r['build_and_compile_s']:.2f} s; load average {r['loadavg_1min']:.2f}")
    return 0
