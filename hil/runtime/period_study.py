"""The exchange period as a validated choice (issue 15, item 3): `hil bench periods`.

For each exchange period T_x (default 1, 2, 5 and 8.35 ms: half a cycle, 8.333 ms, is not a whole number of 50 us EMT
steps and the config validation refuses it; 8.35 ms = 167 steps is the nearest it accepts):
- the settings that keep the other rates where the config has them (period_settings): everything counted in
  exchange steps is rescaled from its time at the config's own period: [nodes.<emt>] controller_period_steps
  (10 ms -> the nearest whole number of exchanges, at least 1), controller_delay_steps and fdne_delay_steps (5 ms ->
  rounded up, at least 2 exchanges where the period allows, at most their period, as the config checks require), fdne_reply_every with the FDNE node's
  reply_every (both the same, a config check), the TSA node's publish_every (100 Hz); and the controller's sample
  time params.ts_s = controller_period_steps x T_x where it differs (a config check: the algorithm's discrete
  dynamics must match the measurement period). run.delay_steps (1) stays 1: the TSA's reply is due at the next
  exchange at every period.
- the hybrid-interface accuracy (hil.hybrid_validation: the 10 s lockstep validation run of
  configs/validation/kundur_fixed_injection.toml against the full TSA, the tolerances of docs/results.md);
- the realtime timing of each scenario (`hil bench realtime --config C --duration D --set ...` in a subprocess,
  one after the other; the 1-minute load average and `hil bench emt` of the same minute beside each).

`hil bench periods` prints one Markdown table (and --out FILE.json keeps every figure);
`hil bench periods --settings --config C` prints only the overrides per period.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PERIODS_MS = (1.0, 2.0, 5.0, 8.35)
TIMING_CONFIGS = ("configs/kundur_two_area.toml", "configs/ieee39.toml")


def period_settings(config_path: str, tx: float, base: list[str] | tuple = ()) -> tuple[list[str], dict]:
    """(--set overrides, {setting: value}) for exchange period tx [s] on the config, every rate counted in exchange
    steps kept at its time at the config's own period (module doc). The result is validated (ConfigError if the
    config checks refuse it)."""
    from hil.control import build_controller
    from hil.runtime import config as cfgmod
    from hil.nodes.controller import ControllerNode

    cfg = cfgmod.load(config_path, list(base))
    t0 = cfg["run"]["exchange_period_s"]
    per = lambda n: max(1, round(n * t0 / tx))                       # a period: nearest whole number of exchanges
    # a latency: its time rounded up to whole exchanges, and at least 2 exchanges where its period allows (the
    # reply to a message published at the end of the clock's step must be back by the start of step m + d; with d = 1
    # at 5 ms the FDNE status (1.5 ms per block) and the controller were late in 15 % of the exchanges, with d = 2 in
    # 0.9 %: docs/results.md), never more than its period (a config check)
    lat = lambda n, top: min(top, max(2, math.ceil(n * t0 / tx - 1e-9)))
    over, shown = [f"run.exchange_period_s={tx!r}"], {}

    def put(key, value, old):
        shown[key] = value
        if value != old:
            over.append(f"{key}={value!r}")

    fdne_every, ctrl_steps = {}, {}
    for name, p in cfg["nodes"].items():
        if p["kind"] != "emt":
            continue
        cps = per(p["controller_period_steps"])
        put(f"nodes.{name}.controller_period_steps", cps, p["controller_period_steps"])
        put(f"nodes.{name}.controller_delay_steps", lat(p["controller_delay_steps"], cps), p["controller_delay_steps"])
        fre = per(p["fdne_reply_every"])
        put(f"nodes.{name}.fdne_reply_every", fre, p["fdne_reply_every"])
        put(f"nodes.{name}.fdne_delay_steps", lat(p["fdne_delay_steps"], fre), p["fdne_delay_steps"])
        fdne_every[p["fdne"]], ctrl_steps[name] = fre, cps
    for name, p in cfg["nodes"].items():
        if p["kind"] == "tsa":
            put(f"nodes.{name}.publish_every", per(p["publish_every"]), p["publish_every"])
        elif p["kind"] == "fdne":
            put(f"nodes.{name}.reply_every", fdne_every.get(name, per(p["reply_every"])), p["reply_every"])
        elif p["kind"] == "controller" and p["controller"] != "none" and p["emt"] in ctrl_steps:
            ts_old = build_controller(p["controller"], ControllerNode.algorithm_params(p)).ts_s
            ts = float(f"{ctrl_steps[p['emt']] * tx:.12g}")
            shown[f"nodes.{name}.params.ts_s"] = ts
            if abs(ts - ts_old) > 1e-12:
                over.append(f"nodes.{name}.params.ts_s={ts!r}")
    cfgmod.load(config_path, list(base) + over)      # the config checks (EMT step multiple, delays, ts_s, ...)
    return over, shown


def _sets(over):
    return [a for o in over for a in ("--set", o)]


def _hil(args, timeout, cpus=None):
    pre = ["taskset", "-c", cpus] if cpus else []
    env = dict(os.environ)
    env.pop("HIL_ZENOH_CONNECT", None)
    return subprocess.run(pre + [sys.executable, "-m", "hil", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


def _last_json(stdout: str) -> dict:
    for line in reversed(stdout.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise RuntimeError(f"no JSON in the output: {stdout[-500:]!r}")


def machine_now(cpus=None) -> dict:
    """The 1-minute load average and `hil bench emt` (us per 50 us step) now: the host's speed beside a figure."""
    r = _hil(["bench", "emt", "--json"], 300, cpus)
    emt = _last_json(r.stdout) if r.returncode == 0 else {}
    return {"loadavg_1min": round(os.getloadavg()[0], 2), "clock": time.strftime("%H:%M:%S"),
            "bench_emt_us_per_step": round(emt.get("us_per_step", float("nan")), 2),
            "bench_emt_us_per_step_min": round(emt.get("us_per_step_min", float("nan")), 2)}


def accuracy(tx: float, workdir: Path, reference=None, cpus=None) -> dict:
    """The hybrid-interface validation run at exchange period tx, and its figures (hil.hybrid_validation)."""
    from hil import hybrid_validation as hv

    over, shown = period_settings(hv.CONFIG, tx)
    rec = workdir / f"hybrid_{tx * 1e3:g}ms.mcap"
    t_w = time.monotonic()
    r = _hil(["run", hv.CONFIG, "--duration", str(hv.T_END), "--record", str(rec),
              "--run-id", f"per{os.getpid()}x{round(tx * 1e5)}", *_sets(over)], 1800, cpus)
    wall = time.monotonic() - t_w
    if r.returncode != 0:
        return {"exchange_s": tx, "settings": shown, "error": r.stderr[-2000:]}
    t, v, rel = hv.read_cosim(rec, tx)
    figs = hv.figures(t, v, rel, reference, tx)
    figs.update(settings=shown, overrides=over, run_wall_s=round(wall, 1), verdict=hv.verdict(figs),
                verdict_scaled=hv.verdict(figs, scaled=True))
    return figs


def timing(config: str, tx: float, duration_s: float, cpus=None, record=True) -> dict:
    """`hil bench realtime` of the config at exchange period tx (a subprocess), with the machine figures."""
    over, shown = period_settings(config, tx)
    m = machine_now(cpus)
    args = ["bench", "realtime", "--config", config, "--duration", str(duration_s), "--json", *_sets(over)]
    if not record:
        args.append("--no-record")
    r = _hil(args, 1800, cpus)
    out = {"config": config, "exchange_s": tx, "cpus": cpus or "all", "settings": shown, "overrides": over,
           "machine": m, "loadavg_1min_after": round(os.getloadavg()[0], 2)}
    try:
        res = _last_json(r.stdout)
    except (RuntimeError, json.JSONDecodeError):
        return {**out, "error": (r.stderr or r.stdout)[-2000:]}
    out.update({k: res.get(k) for k in ("rc", "steps", "deadline_miss_pct", "stale_input_pct", "lateness_us_p99",
                                        "wall_s", "cpu_us_per_exchange_total")})
    return out


# -------------------------------------------------------------------------------------------------------- output
def _f(x, nd=2):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def _settings_text(shown: dict) -> str:
    short = {"controller_period_steps": "ctrl", "controller_delay_steps": "ctrl_delay", "fdne_reply_every": "fdne",
             "fdne_delay_steps": "fdne_delay", "publish_every": "publish", "reply_every": None, "ts_s": "ts_s"}
    parts = []
    for k, v in shown.items():
        s = short.get(k.rsplit(".", 1)[-1], k)
        if s:
            parts.append(f"{s} {v:g}" if isinstance(v, float) else f"{s} {v}")
    return ", ".join(parts)


def table(res: dict) -> str:
    """One Markdown table: a row per period, the accuracy and every config's realtime timing."""
    cfgs = list(dict.fromkeys(t["config"] for t in res.get("timing", [])))
    head = ["exchange period", "settings (exchange steps)", "(a) bus 7/8/9 % (20 ms window / scaled)",
            "(b) rel. speed %", "(c) f Hz (full 0.615)", "(c) zeta (full 0.143)", "meets (a)(b)(c)"]
    for c in cfgs:
        head.append(f"{Path(c).stem} realtime: misses % / stale % / lateness p99 ms (load, bench emt us/step)")
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    acc = {round(a["exchange_s"], 9): a for a in res.get("accuracy", [])}
    tim = {(t["config"], round(t["exchange_s"], 9)): t for t in res.get("timing", [])}
    for tx in res["periods_s"]:
        a = acc.get(round(tx, 9))
        cells = [f"{tx * 1e3:g} ms ({round(tx / 50e-6)} x 50 us)"]
        t_any = next((tim[(c, round(tx, 9))] for c in cfgs if (c, round(tx, 9)) in tim), None)
        cells.append(_settings_text((a or t_any or {}).get("settings", {})))
        if a and "error" not in a:
            ve, vs = a["v_err_pct"], a["v_err_scaled_pct"]
            (ff, zf), (fc, zc) = a["mode_full"], a["mode_cosim"]
            vv = lambda d: " / ".join(_f(d[b]) for b in sorted(d, key=int))
            ok = a["verdict"]
            oks = a["verdict_scaled"]
            yes = "yes" if all(ok.values()) else ("(a) only with the scaled window" if all(oks.values()) else
                                                  "no: " + ", ".join(k for k, v in ok.items() if not v))
            cells += [f"{vv(ve)} / {_f(a['settle_scaled_s'] * 1e3, 1)} ms: {vv(vs)}", _f(a["rel_err_pct"], 1),
                      f"{fc:.3f} ({100 * (fc - ff) / ff:+.1f} %)", f"{zc:.3f} ({zc - zf:+.3f})", yes]
        else:
            cells += ["failed" if a else "not run"] * 4 + ["" if not a else "no"]
        for c in cfgs:
            t = tim.get((c, round(tx, 9)))
            if not t:
                cells.append("not run")
            elif "error" in t or t.get("rc"):
                cells.append(f"failed (rc {t.get('rc')})")
            else:
                m = t["machine"]
                cells.append(f"{_f(t['deadline_miss_pct'], 3)} / {_f(t['stale_input_pct'], 2)} / "
                             f"{_f(t['lateness_us_p99'] / 1e3, 2)} (load {m['loadavg_1min']:.1f}, "
                             f"{_f(m['bench_emt_us_per_step'], 1)})")
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def cmd_bench_periods(args) -> int:
    periods = [float(x) / 1e3 for x in args.periods.split(",")]
    if args.settings:
        for tx in periods:
            over, _ = period_settings(args.config, tx)
            print(f"{tx * 1e3:g} ms: " + " ".join(f"--set {o}" for o in over))
        return 0
    res = {"periods_s": periods, "accuracy": [], "timing": [], "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    if not args.no_accuracy:
        from hil import hybrid_validation as hv

        ref = hv.full_reference()
        work = Path(tempfile.mkdtemp(prefix="hil-periods-"))
        for tx in periods:
            print(f"accuracy at {tx * 1e3:g} ms ...", file=sys.stderr, flush=True)
            res["accuracy"].append(accuracy(tx, work, ref, args.taskset))
            _save(args, res)
    if not args.no_timing:
        for c in args.timing_configs.split(","):
            for tx in periods:
                print(f"realtime {c} at {tx * 1e3:g} ms ...", file=sys.stderr, flush=True)
                res["timing"].append(timing(c, tx, args.duration, args.taskset, not args.no_record))
                _save(args, res)
    res["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    _save(args, res)
    if args.json:
        print(json.dumps(res, default=str))
    else:
        print(table(res))
    bad = [a for a in res["accuracy"] if "error" in a] + [t for t in res["timing"] if "error" in t or t.get("rc")]
    return 1 if bad else 0


def _save(args, res):
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1, default=str))


def register_bench(sub):
    """`hil bench periods` (registered by hil/runtime/commands.py's register_bench)."""
    p = sub.add_parser("periods", help="exchange periods: hybrid-interface accuracy and realtime timing at each "
                                       "(one Markdown table; docs/results.md)")
    p.add_argument("--periods", default=",".join(f"{x:g}" for x in PERIODS_MS),
                   help="exchange periods [ms], each a whole number of EMT steps (default 1,2,5,8.35)")
    p.add_argument("--timing-configs", default=",".join(TIMING_CONFIGS), help="scenarios timed in realtime")
    p.add_argument("--duration", type=float, default=30.0, help="simulated (= wall) seconds of each realtime run")
    p.add_argument("--no-accuracy", action="store_true", help="skip the hybrid-interface validation runs")
    p.add_argument("--no-timing", action="store_true", help="skip the realtime runs")
    p.add_argument("--no-record", action="store_true", help="realtime runs without the recorder")
    p.add_argument("--taskset", metavar="CPUS", default=None, help="confine every run to these CPUs (taskset -c)")
    p.add_argument("--settings", action="store_true", help="only print the overrides per period for --config")
    p.add_argument("--config", default="configs/kundur_two_area.toml", help="scenario for --settings")
    p.add_argument("--out", metavar="FILE.json", help="keep every figure (written after each run)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=cmd_bench_periods)
