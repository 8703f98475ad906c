"""CLI commands of hil.control: `register(sub)` adds top-level commands, `register_bench(sub)` adds `hil bench ...` targets.

`hil bench control` prints the STR-vs-PI figures of docs/control.md (linearised plant at 13/15/18/21 m/s, IEC EOG
and a ramp through rated on the nonlinear plant). Simulated time, so the figures do not depend on the machine.
"""
from __future__ import annotations

import json


def register(sub):
    """Add this package's top-level commands to the argparse subparsers `sub`."""


def cmd_bench_control(args) -> int:
    from .study import compare_linear, exact_design_loop, format_rows, nonlinear_run

    rows = compare_linear()
    out = {"linear_wind_step": [{k: v for k, v in r.items() if k not in ("true_arx", "arx_est")} for r in rows]}
    out["exact_design_extra_pole"] = {
        "real_0.98": exact_design_loop(18.0, 0.98, 0.98),
        "paper_r1max_0.999": exact_design_loop(18.0, 0.98, "paper", r1_max=0.999),
        "paper_r1max_0.95": exact_design_loop(18.0, 0.98, "paper", r1_max=0.95),
    }
    eog = {"mean_mps": 15.0, "events": [{"type": "eog", "t_start_s": 15.0}]}
    ramp = {"mean_mps": 9.0, "events": [{"type": "ramp", "t_start_s": 2, "duration_s": 15, "delta_mps": 7},
                                        {"type": "ramp", "t_start_s": 30, "duration_s": 15, "delta_mps": -7}]}
    for label, cfg, t_end in (("eog_15mps", eog, 30.0), ("ramp_9_16_9", ramp, 55.0)):
        out[label] = {}
        for name in ("pi", "str", "none"):
            r = nonlinear_run(name, {}, cfg, t_end)
            out[label][name] = {k: v for k, v in r.items() if k not in ("rec",)}
    if args.json:
        print(json.dumps(out, default=float))
        return 0
    print("Wind step +1 m/s on the linearised plant (band 1e-3 pu):")
    print(format_rows(rows))
    print("\nExact-model design at 18 m/s, extra pole (paper = eq. 33's (1 + alpha q^-1)):")
    for k, v in out["exact_design_extra_pole"].items():
        print(f"  {k:>18}: settle {v['settling_s']:.2f} s, overshoot {v['overshoot_pct']:.1f} %, "
              f"pitch reversals {v['reversals']}, r1 {v['r1']:.3f}, alpha {v['alpha_used']:.3f}")
    for label in ("eog_15mps", "ramp_9_16_9"):
        print(f"\n{label} (nonlinear plant):")
        for name, v in out[label].items():
            print(f"  {name:>4}: omega max {v['omega_max_pu']:.4f} pu, rms overspeed {v['rms_overspeed_pu']:.4f} pu, "
                  f"pitch {v['pitch_min_deg']:.2f}..{v['pitch_max_deg']:.2f} deg, max rate "
                  f"{v['max_rate_deg_s']:.2f} deg/s, end pitch {v['pitch_end_deg']:.2f} deg")
    return 0


def register_bench(sub):
    """Add this package's benchmark targets to the `hil bench` subparsers `sub`."""
    p = sub.add_parser("control", help="STR vs PI figures on the small turbine plant (docs/control.md)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.set_defaults(func=cmd_bench_control)
