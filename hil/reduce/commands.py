"""CLI commands of hil.reduce: `register(sub)` adds top-level commands, `register_bench(sub)` adds `hil bench ...` targets.

  hil reduce CONFIG [--out FILE] [--report-dir DIR] [--no-report] [--json]
"""
from __future__ import annotations

import json
import os
import sys
import time


def cmd_reduce(args) -> int:
    from .config import ReduceConfig
    from .equivalent import build_equivalent
    from .partition import ReductionError
    from .report import summary, write_report

    t0 = time.time()

    def progress(msg):
        print(f"[{time.time() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    try:
        cfg = ReduceConfig.load(args.config)
        eq, extras = build_equivalent(cfg, progress=progress)
    except (ReductionError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or f"{cfg.name}.equivalent.json"
    eq.save(out)
    progress(f"equivalent written to {out}")
    if not args.no_report:
        rdir = args.report_dir or os.path.splitext(out)[0] + ".report"
        summ = write_report(eq, extras, rdir, progress)
        summ["report_dir"] = rdir
    else:
        summ = summary(eq, extras)
    summ["equivalent"] = out
    ok = all(f["stable"] and f["passive"] for f in summ["fdne"])
    if args.json:
        print(json.dumps(summ, default=float))
    else:
        print(f"{eq.meta['case']}: study area {eq.study}, boundary {eq.boundary}, groups {summ['groups']}")
        for f in summ["fdne"]:
            print(f"  FDNE {f['ports']}: order {f['order']}, 60 Hz error {f['err_60hz']:.3%}, band RMS "
                  f"{f['err_band_rms']:.3%}, stable {f['stable']}, passive {f['passive']}")
        print(f"  equivalent: {out}" + (f", report: {summ['report_dir']}" if "report_dir" in summ else ""))
    return 0 if ok else 1


def register(sub):
    """Add this package's top-level commands to the argparse subparsers `sub`."""
    p = sub.add_parser("reduce", help="build the reduced-order external equivalent (TSA model + FDNE) of a case",
                       description="Partition, slow coherency, aggregation, Kron reduction and RLS-identified FDNE; "
                                   "writes the equivalent file (docs/reduction.md) and a fit report.")
    p.add_argument("config", help="reduction config (TOML), e.g. configs/reduce/kundur.toml")
    p.add_argument("--out", help="equivalent file to write (default <config name>.equivalent.json)")
    p.add_argument("--report-dir", help="fit report directory (default <out without .json>.report)")
    p.add_argument("--no-report", action="store_true", help="skip the fit report")
    p.add_argument("--json", action="store_true", help="print one JSON object (groups, FDNE orders, fit errors)")
    p.set_defaults(func=cmd_reduce)


def register_bench(sub):
    """Add this package's benchmark targets to the `hil bench` subparsers `sub`."""
    p = sub.add_parser("fdne", help="FDNE kernel: steps per second of fdne_step (order, ports)")
    p.add_argument("--order", type=int, default=19)
    p.add_argument("--ports", type=int, default=1)
    p.add_argument("--steps", type=int, default=200000)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_fdne)


def cmd_bench_fdne(args) -> int:
    import numpy as np

    from .fdne import _run
    n, N = args.order, args.ports
    rng = np.random.default_rng(0)
    a = np.zeros(n); a[0] = -0.5
    b = rng.normal(size=(n + 1, N, N)) * 0.01
    v = np.ascontiguousarray(np.sin(np.arange(args.steps)[:, None] * 0.01 + np.arange(N)[None, :]))
    z = np.zeros((n, N))
    _run(a, b, v[:10], z, z)
    t = time.perf_counter()
    _run(a, b, v, z, z)
    dt = time.perf_counter() - t
    out = {"order": n, "ports": N, "steps": args.steps, "us_per_step": dt / args.steps * 1e6,
           "realtime_ratio_at_50us": 50.0 / (dt / args.steps * 1e6)}
    print(json.dumps(out) if args.json else
          f"fdne_step order {n}, {N} port(s): {out['us_per_step']:.3f} us/step, {out['realtime_ratio_at_50us']:.0f}x "
          f"faster than a 50 us EMT step (one phase)")
    return 0
