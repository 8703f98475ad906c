"""`hil sweep SWEEP.toml --out DIR`: a campaign of lockstep runs (variants x controllers) and its metrics table.

A sweep file names the base scenario, the run duration, the controllers, the seeds and the axes of the matrix; each
axis value becomes `--set` overrides written out in the file (no hidden mapping). Every run is one
`python -m hil run BASE --mode lockstep --duration D --seed S --controller C --record DIR/<run>.mcap --set ...`
(its own processes, as a user would start it), its log in DIR/<run>.log and its outcome in DIR/<run>.json. The
figures come from `hil.metrics` (one recording at a time); the table is DIR/sweep.md and DIR/sweep.json: one row per
run (failed ones with their exit code and last error line, never dropped) and per controller the mean, the worst
and the pass count against the file's limits. `--resume` skips runs whose recording is complete and whose command is
unchanged; `hil sweep --report DIR` tabulates what DIR holds without running anything.

Sweep file (paths relative to its folder; `{}` in a `set` string is replaced by the value, written as TOML):

    base = "../kundur_two_area.toml"
    duration_s = 30.0
    controllers = ["str", "pi", "none"]
    seeds = [1, 2]
    combine = "product"              # every combination of seeds and axes; "zip": the i-th value of each
    set = []                         # overrides for every run
    [limits]                         # largest allowed value of a `hil metrics` per-turbine figure
    omega_r_max_pu = 1.25
    [[axes]]
    name = "fault_bus"
    values = [7, 8]
    set = ['nodes.tsa.events=[{t_s=13.0,type="fault",bus={},r_pu=0.0,x_pu=0.0,duration_s=0.1}]']
"""
from __future__ import annotations

import concurrent.futures
import itertools
import json
import math
import re
import shlex
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

CONTROLLERS = ("str", "pi", "none")
# Per-turbine `hil metrics` figures in the table; all are "larger is worse", so a run's value is the max over turbines
COLUMNS = ("omega_r_max_pu", "s_above_1_25_pu", "pitch_rate_max_deg_s", "p_e_max_mw_outside_fault", "s_above_rated",
           "speed_error_rms_pu", "pitch_travel_deg", "shaft_del_pu")
LIMIT_RTOL = 1e-6   # a figure at its limit passes (the pitch servo's 10 deg/s rate limit is met up to float rounding)
SWEEP_KEYS = {"base", "duration_s", "controllers", "seeds", "combine", "set", "limits", "axes"}


class SweepError(ValueError):
    """A mistake in a sweep file or an output folder; the message names the fix."""


# ---------------------------------------------------------------------------------------------------------------- plan
def load(path: str | Path) -> dict:
    """Read and check a sweep file; return it with `base` absolute and every default filled in."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SweepError(f"{p}: no such sweep file; fix: give a path like configs/sweeps/kundur.toml") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{p}: syntax error: {e}") from None
    unknown = set(raw) - SWEEP_KEYS
    if unknown:
        raise SweepError(f"{p}: unknown key(s) {', '.join(sorted(unknown))}; allowed: {', '.join(sorted(SWEEP_KEYS))}")
    if not isinstance(raw.get("base"), str):
        raise SweepError(f'{p}: base (the scenario config) is required; fix: base = "../kundur_two_area.toml" '
                         "(relative to the sweep file)")
    base = (p.resolve().parent / raw["base"]).resolve()
    if not base.is_file():
        raise SweepError(f"{p}: base = {raw['base']!r}: no such file ({base}); fix: a path relative to the sweep file")
    dur = raw.get("duration_s")
    if not isinstance(dur, (int, float)) or isinstance(dur, bool) or dur <= 0:
        raise SweepError(f"{p}: duration_s = {dur!r}; fix: the simulated seconds of every run, e.g. duration_s = 30.0")
    ctrls = raw.get("controllers", list(CONTROLLERS))
    if not isinstance(ctrls, list) or not ctrls or any(c not in CONTROLLERS for c in ctrls):
        raise SweepError(f"{p}: controllers = {ctrls!r}; fix: a list of {', '.join(CONTROLLERS)}")
    seeds = raw.get("seeds", [])
    if not isinstance(seeds, list) or not seeds or any(not isinstance(s, int) or isinstance(s, bool) or s < 0
                                                       for s in seeds):
        raise SweepError(f"{p}: seeds = {seeds!r}; fix: a list of run seeds (integers >= 0), e.g. seeds = [1, 2]")
    combine = raw.get("combine", "product")
    if combine not in ("product", "zip"):
        raise SweepError(f"{p}: combine = {combine!r}; fix: 'product' (every combination) or 'zip' (the i-th value "
                         "of every axis together)")
    sets = raw.get("set", [])
    if not isinstance(sets, list) or any(not isinstance(s, str) or "=" not in s for s in sets):
        raise SweepError(f"{p}: set = {sets!r}; fix: a list of 'key=value' overrides for every run")
    limits = raw.get("limits", {})
    from hil.report import TABLE_FIELDS

    for k, v in limits.items():
        if k not in TABLE_FIELDS or not isinstance(v, (int, float)) or isinstance(v, bool):
            raise SweepError(f"{p}: [limits] {k} = {v!r}; fix: the largest allowed value (a number) of one of the "
                             f"`hil metrics` per-turbine figures {', '.join(TABLE_FIELDS)}")
    axes = raw.get("axes", [])
    for i, a in enumerate(axes):
        where = f"{p}: [[axes]] #{i + 1}"
        if not isinstance(a, dict) or set(a) - {"name", "values", "set"}:
            raise SweepError(f"{where}: keys are name, values and set; fix: remove the others")
        if not isinstance(a.get("name"), str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", a["name"]):
            raise SweepError(f"{where}: name = {a.get('name')!r}; fix: a short identifier, e.g. name = \"fault_bus\"")
        if not isinstance(a.get("values"), list) or not a["values"]:
            raise SweepError(f"{where} ({a['name']}): values must be a non-empty list; fix: e.g. values = [7, 8]")
        a["set"] = [a["set"]] if isinstance(a.get("set"), str) else a.get("set")
        if not isinstance(a["set"], list) or not a["set"] or any(not isinstance(s, str) or "{}" not in s
                                                                 for s in a["set"]):
            raise SweepError(f"{where} ({a['name']}): set must be a 'key={{}}' override (or a list of them); fix: "
                             f"put {{}} where the value goes, e.g. set = \"nodes.emt.wind.wt1.mean_mps={{}}\"")
    if combine == "zip":
        lengths = {len(seeds)} | {len(a["values"]) for a in axes}
        if len(lengths) != 1:
            raise SweepError(f"{p}: combine = 'zip' needs seeds and every axis' values of one length (found "
                             f"{sorted(lengths)}); fix: equal lengths, or combine = 'product'")
    return {"file": str(p), "base": str(base), "duration_s": float(dur), "controllers": ctrls, "seeds": seeds,
            "combine": combine, "set": sets, "limits": dict(limits), "axes": axes}


def _toml(v) -> str:
    from hil.runtime.config import toml_value

    return toml_value(v)


def _label(v) -> str:
    """A value as it appears in a run name: 15.5 -> 15.5, 'a b' -> a-b."""
    s = f"{v:g}" if isinstance(v, float) else str(v)
    return re.sub(r"[^A-Za-z0-9.]+", "-", s).strip("-")


def variants(sweep: dict) -> list[dict]:
    """The variants of a sweep: {name, seed, values {axis: value}, set [overrides]}, in a fixed order."""
    names = ["seed"] + [a["name"] for a in sweep["axes"]]
    columns = [sweep["seeds"]] + [a["values"] for a in sweep["axes"]]
    combos = zip(*columns) if sweep["combine"] == "zip" else itertools.product(*columns)
    out = []
    for combo in combos:
        seed, vals = combo[0], dict(zip(names[1:], combo[1:]))
        sets = [s.replace("{}", _toml(vals[a["name"]])) for a in sweep["axes"] for s in a["set"]]
        name = "_".join(f"{n}{_label(v)}" for n, v in zip(names, combo))
        out.append({"name": name, "seed": seed, "values": vals, "set": sets})
    if len({v["name"] for v in out}) != len(out):
        raise SweepError(f"{sweep['file']}: two variants have the same values; fix: remove repeated axis values")
    return out


def plan(sweep: dict, out: Path, extra_set: list[str] | None = None, duration: float | None = None) -> dict:
    """Every run of the sweep, with its command line: variants x controllers."""
    dur = duration if duration is not None else sweep["duration_s"]
    runs = []
    for v in variants(sweep):
        for c in sweep["controllers"]:
            name = f"{v['name']}__{c}"
            cmd = [sys.executable, "-m", "hil", "run", sweep["base"], "--mode", "lockstep", "--duration", f"{dur:g}",
                   "--seed", str(v["seed"]), "--controller", c, "--record", str(out / f"{name}.mcap")]
            for s in [*sweep["set"], *v["set"], *(extra_set or [])]:
                cmd += ["--set", s]
            runs.append({"name": name, "variant": v["name"], "controller": c, "seed": v["seed"],
                         "values": v["values"], "cmd": cmd})
    return {"sweep_file": sweep["file"], "base": sweep["base"], "duration_s": dur,
            "axes": ["seed"] + [a["name"] for a in sweep["axes"]], "limits": sweep["limits"], "runs": runs}


# ----------------------------------------------------------------------------------------------------------- execution
def last_error(text: str) -> str:
    """The line of a run's output that says why it failed: the last one naming an error, else the last line."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for ln in reversed(lines):
        if re.search(r"error|failed|traceback|exception", ln, re.I):
            return ln[:400]
    return lines[-1][:400] if lines else "(no output)"


def finished(run: dict, out: Path) -> bool:
    """True when an earlier sweep ran this very command to the end and its recording is complete (--resume)."""
    from hil.runtime import integrity

    side, rec = out / f"{run['name']}.json", out / f"{run['name']}.mcap"
    try:
        done = json.loads(side.read_text())
    except (OSError, ValueError):
        return False
    return done.get("cmd") == run["cmd"] and done.get("rc") == 0 and rec.exists() and integrity.check(rec).ok


def execute(run: dict, out: Path) -> dict:
    """Run one `hil run` (stdout and stderr to DIR/<run>.log); write and return its outcome {cmd, rc, error, wall_s}."""
    rec = out / f"{run['name']}.mcap"
    for old in [rec, *out.glob(f"{run['name']}.*.mcap")]:   # a fresh file: the recorder continues unfinished ones
        old.unlink(missing_ok=True)
    t0 = time.monotonic()
    with open(out / f"{run['name']}.log", "w") as log:
        log.write("$ " + shlex.join(run["cmd"]) + "\n")
        log.flush()
        rc = subprocess.call(run["cmd"], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    text = (out / f"{run['name']}.log").read_text(errors="replace")
    res = {"cmd": run["cmd"], "rc": rc, "error": "" if rc == 0 else last_error(text),
           "wall_s": round(time.monotonic() - t0, 1)}
    (out / f"{run['name']}.json").write_text(json.dumps(res, indent=1))
    return res


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def run_all(p: dict, out: Path, jobs: int = 1, resume: bool = False, say=print) -> None:
    """Execute the runs of a plan (`jobs` at a time), saying which run of how many, the elapsed time and the ETA."""
    todo = [r for r in p["runs"] if not (resume and finished(r, out))]
    n, skipped = len(p["runs"]), len(p["runs"]) - len(todo)
    if skipped:
        say(f"hil sweep: --resume: {skipped} of {n} runs finished already (complete recordings, same command)")
    t0, done, lock = time.monotonic(), [0], threading.Lock()

    def one(idx_run):
        i, r = idx_run
        say(f"[{skipped + i + 1}/{n}] {r['name']}: started")
        res = execute(r, out)
        with lock:
            done[0] += 1
            el = time.monotonic() - t0
            eta = el / done[0] * (len(todo) - done[0])
            what = "ok" if res["rc"] == 0 else f"FAILED (exit {res['rc']})"
            say(f"[{skipped + done[0]}/{n}] {r['name']}: {what} in {res['wall_s']:.0f} s; elapsed {_clock(el)}, "
                f"ETA {_clock(eta)}" + (f"; {res['error']}" if res["rc"] else ""))

    if jobs <= 1:
        for item in enumerate(todo):
            one(item)
    else:
        with concurrent.futures.ThreadPoolExecutor(jobs) as ex:
            list(ex.map(one, enumerate(todo)))


# ---------------------------------------------------------------------------------------------------------- tabulation
def adaptive_share(path) -> float | None:
    """Share of the STR's controller telemetry samples in mode 'adaptive' (issue 16's target; not a `hil metrics`
    figure); None for other controllers."""
    from hil.runtime import mcapio

    n = a = 0
    for _, _, msg in mcapio.iter_messages(path, topics="hil/*/telemetry/*"):   # decode only those
        if msg.type == "controller_telemetry":
            n += 1
            a += msg.body.get("mode") == "adaptive"
    return a / n if n else None


def collect(run: dict, out: Path, limits: dict) -> dict:
    """One row: the run's outcome, and when it finished with a complete recording its `hil metrics` figures (max over
    turbines, per turbine in `turbines`) and the limits it breaks."""
    from hil import metrics as metmod
    from hil.runtime import integrity

    row = {k: run[k] for k in ("name", "variant", "controller", "seed", "values")}
    side, rec = out / f"{run['name']}.json", out / f"{run['name']}.mcap"
    try:
        res = json.loads(side.read_text())
    except (OSError, ValueError):
        res = None
    if res is None:
        return {**row, "status": "not run", "rc": None, "error": f"no {side.name}: run the sweep (or --resume)"}
    row.update(rc=res["rc"], wall_s=res.get("wall_s"), error=res.get("error", ""),
               stale=res.get("cmd") != run["cmd"])
    if res["rc"] != 0:
        return {**row, "status": "failed"}
    chk = integrity.check(rec) if rec.exists() else None
    if chk is None or not chk.ok:
        return {**row, "status": "failed", "error": chk.text() if chk else f"{rec.name} is missing"}
    m = metmod.metrics(rec)
    if not m["turbines"]:
        return {**row, "status": "failed", "error": "the recording has no turbine messages"}
    row["turbines"] = m["turbines"]
    row["figures"] = {c: max(t[c] for t in m["turbines"].values()) for c in COLUMNS}
    if run["controller"] == "str":
        row["adaptive_share"] = adaptive_share(rec)
    timing = m["integrity"]["timing"]
    broken = []
    for k, lim in limits.items():
        worst = max(t[k] for t in m["turbines"].values())
        if not worst <= lim + LIMIT_RTOL * max(1.0, abs(lim)):   # NaN breaks it too
            broken.append(f"{k} {worst:.4g} > {lim:g}")
    if timing and not timing.get("within_bounds", True):
        broken.append("outside its timing bounds")
    row.update(status="ok", passed=not broken, broken=broken)
    return row


def summary(rows: list[dict], controllers: list[str]) -> dict:
    """Per controller: runs, failed, not run, pass count, and the mean and worst (max) of every column over its ok
    runs."""
    out = {}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        ok = [r for r in rs if r["status"] == "ok"]
        s = {"runs": len(rs), "ok": len(ok), "failed": sum(r["status"] == "failed" for r in rs),
             "not_run": sum(r["status"] == "not run" for r in rs), "passed": sum(r["passed"] for r in ok),
             "mean": {}, "worst": {}}
        for col in COLUMNS:
            vals = [r["figures"][col] for r in ok if math.isfinite(r["figures"][col])]
            s["mean"][col] = sum(vals) / len(vals) if vals else None
            s["worst"][col] = max(vals) if vals else None
        ad = [r["adaptive_share"] for r in ok if r.get("adaptive_share") is not None]
        if ad:
            s["mean"]["adaptive_share"], s["worst"]["adaptive_share"] = sum(ad) / len(ad), min(ad)
        out[c] = s
    return out


def _f(v, nd=4) -> str:
    return "-" if v is None else (f"{v:.{nd}g}" if isinstance(v, float) else str(v))


def markdown(p: dict, rows: list[dict], summ: dict) -> str:
    """sweep.md: the per-controller summary, then every run (failed ones with their exit code and error)."""
    lim = ", ".join(f"{k} <= {v:g}" for k, v in p["limits"].items()) or "none"
    base = Path(p["base"])
    base = base.relative_to(Path.cwd()) if base.is_relative_to(Path.cwd()) else base   # short in a checkout
    lines = [f"# Sweep: {Path(p['sweep_file']).name} ({len(rows)} runs)", "",
             f"Base `{base}`, {p['duration_s']:g} s lockstep per run; limits: {lim} (every turbine), a "
             "complete recording, within its timing bounds. Figures: `hil metrics`, the max over the turbines; "
             "adaptive: the STR's share of telemetry samples in adaptive mode.", "",
             "## Per controller (mean / worst over the runs that finished)", "",
             "| controller | runs | failed | not run | pass | " + " | ".join(COLUMNS) + " | adaptive |",
             "|---" * (len(COLUMNS) + 6) + "|"]
    for c, s in summ.items():
        cells = [f"{_f(s['mean'][col])} / {_f(s['worst'][col])}" for col in COLUMNS]
        ad = s["mean"].get("adaptive_share")
        ad_cell = f"{ad:.0%} / {s['worst']['adaptive_share']:.0%}" if ad is not None else "-"
        lines.append(f"| {c} | {s['runs']} | {s['failed']} | {s['not_run']} | {s['passed']} of {s['runs']} | "
                     + " | ".join(cells)
                     + f" | {ad_cell} |")
    axes = p["axes"]
    lines += ["", "## Runs", "", "| run | controller | " + " | ".join(axes) + " | status | " + " | ".join(COLUMNS)
              + " | adaptive | limits broken |", "|---" * (len(COLUMNS) + len(axes) + 5) + "|"]
    for r in rows:
        vals = [_f(r["seed"])] + [_f(r["values"][a]) for a in axes[1:]]
        if r["status"] == "ok":
            figs = [_f(r["figures"][c]) for c in COLUMNS]
            ad = r.get("adaptive_share")
            tail = [f"{ad:.0%}" if ad is not None else "-", "; ".join(r["broken"]) or "none (pass)"]
            status = "ok" + (" (older command)" if r.get("stale") else "")
        else:
            figs, tail = ["-"] * len(COLUMNS), ["-", "-"]
            status = f"{r['status']}" + (f", exit {r['rc']}" if r.get("rc") not in (None, 0) else "") + \
                f": {r['error'].replace('|', '/')}"
        lines.append(f"| {r['variant']} | {r['controller']} | " + " | ".join(vals) + f" | {status} | "
                     + " | ".join(figs) + " | " + " | ".join(tail) + " |")
    return "\n".join(lines) + "\n"


def tabulate(p: dict, out: Path) -> dict:
    """Collect every run of a plan, write DIR/sweep.md and DIR/sweep.json; return the JSON object."""
    rows = [collect(r, out, p["limits"]) for r in p["runs"]]
    ctrls = list(dict.fromkeys(r["controller"] for r in p["runs"]))
    summ = summary(rows, ctrls)
    res = {"sweep_file": p["sweep_file"], "base": p["base"], "duration_s": p["duration_s"], "limits": p["limits"],
           "tabulated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "summary": summ, "runs": rows}
    clean = json.loads(json.dumps(res, default=str), parse_constant=lambda c: None)   # NaN/inf -> null
    (out / "sweep.json").write_text(json.dumps(clean, indent=1) + "\n")
    (out / "sweep.md").write_text(markdown(p, rows, summ))
    return clean


# ----------------------------------------------------------------------------------------------------------------- CLI
def cmd_sweep(args) -> int:
    if args.report:
        out = Path(args.report)
        try:
            p = json.loads((out / "plan.json").read_text())
        except (OSError, ValueError):
            print(f"hil sweep: {out / 'plan.json'} is missing or unreadable: not a sweep folder; fix: `hil sweep "
                  "SWEEP.toml --out DIR` first (it writes DIR/plan.json)", file=sys.stderr)
            return 2
    else:
        if not args.sweep or not args.out:
            print("hil sweep: give a sweep file and --out DIR (e.g. hil sweep configs/sweeps/kundur.toml --out "
                  "recordings/sweep-kundur), or --report DIR", file=sys.stderr)
            return 2
        out = Path(args.out)
        try:
            sw = load(args.sweep)
            p = plan(sw, out.resolve(), args.set, args.duration)
        except SweepError as e:
            print(f"hil sweep: {e}", file=sys.stderr)
            return 2
        out.mkdir(parents=True, exist_ok=True)
        (out / "plan.json").write_text(json.dumps(p, indent=1) + "\n")
        print(f"hil sweep: {len(p['runs'])} runs ({len(p['runs']) // len(sw['controllers'])} variants x "
              f"{', '.join(sw['controllers'])}) of {p['duration_s']:g} s into {out}", file=sys.stderr)
        run_all(p, out, jobs=args.jobs, resume=args.resume, say=lambda s: print(s, file=sys.stderr, flush=True))
    res = tabulate(p, out)
    failed = sum(s["failed"] + s["not_run"] for s in res["summary"].values())
    for c, s in res["summary"].items():
        print(f"{c}: {s['passed']} of {s['runs']} runs within the limits, {s['failed']} failed, {s['not_run']} not "
              f"run; omega_r max mean / worst {_f(s['mean']['omega_r_max_pu'])} / {_f(s['worst']['omega_r_max_pu'])} pu")
    print(f"tables: {out / 'sweep.md'}, {out / 'sweep.json'}")
    return 1 if failed else 0


def register(sub) -> None:
    p = sub.add_parser("sweep", help="a campaign of lockstep runs (seeds x axes x controllers) and its metrics table")
    p.add_argument("sweep", nargs="?", help="sweep file (TOML, e.g. configs/sweeps/kundur.toml)")
    p.add_argument("--out", metavar="DIR", help="folder for the recordings, logs, sweep.md and sweep.json")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="runs at a time (default 1; lockstep results do "
                   "not depend on the load, only the wall time does)")
    p.add_argument("--resume", action="store_true", help="skip runs whose recording is complete and whose command "
                   "is unchanged")
    p.add_argument("--duration", type=float, metavar="S", help="override the sweep file's duration_s")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every run, e.g. "
                   "run.sched_fifo=false")
    p.add_argument("--report", metavar="DIR", help="only tabulate the runs of DIR (its plan.json), run nothing")
    p.set_defaults(func=cmd_sweep)


def register_bench(sub) -> None:
    """No benchmarks (the CLI asks every command module for them)."""
