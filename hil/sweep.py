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
    set = ['nodes.tsa.events=[{t_s=13.0,type="fault",bus={},r_pu=0.0,x_pu=0.0,duration_s={fault_s}}]']
    [[axes]]
    name = "fault_s"                 # '{fault_s}' above: two axes fill one table
    values = [0.05, 0.1]
    set = []

Its keys are declared (SWEEP, AXIS, the `hil metrics` figures of [limits]) and checked by hil/validate.py: a mistake is
refused in the common shape, in the sweep file's name (`s.toml: [limits] omega_max = 1.25 is an unknown key (allowed:
keys ...); fix: ... Did you mean 'omega_r_max_pu'?`).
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

from hil.validate import MISSING, Field, ValidationError, check_items, check_table, check_value, toml_value

CONTROLLERS = ("str", "pi", "none")
# Per-turbine `hil metrics` figures in the table; all are "larger is worse", so a run's value is the max over turbines
COLUMNS = ("omega_r_max_pu", "s_above_1_25_pu", "pitch_rate_max_deg_s", "p_e_max_mw_outside_fault", "s_above_rated",
           "speed_error_rms_pu", "pitch_travel_deg", "shaft_del_pu", "p_recovery_s", "post_fault_osc_pct",
           "v_pcc_recovery_s")
LIMIT_RTOL = 1e-6   # a figure at its limit passes (the pitch servo's 10 deg/s rate limit is met up to float rounding)


class SweepError(ValidationError):
    """A mistake in a sweep file (the common shape of hil/validate.py, in the sweep file's name) or an output folder;
    the message names the fix."""


_AXIS_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def _override(v) -> str | None:
    return None if isinstance(v, str) and "=" in v else "is not a 'key=value' override"


_AXIS_REF = re.compile(r"\{([A-Za-z][A-Za-z0-9_]*)?\}")


def _axis_set(v) -> str | None:
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, list) or any(not isinstance(x, str) or "=" not in x or not _AXIS_REF.search(x)
                                          for x in items):
        return "is not a 'key={}' override (or a list of them; '{name}' stands for axis name's value)"
    return None


# The sweep file's keys (module doc); [limits] takes the `hil metrics` per-turbine figures (LIMIT), [[axes]] AXIS
SWEEP = {
    "base": Field(str, None, "the scenario config every run starts from, relative to the sweep file", required=True,
                  eg="../kundur_two_area.toml"),
    "duration_s": Field(float, None, "simulated seconds of every run", lo=0.0, lo_open=True, required=True, eg=30.0),
    "controllers": Field(list, list(CONTROLLERS), "the controllers every variant runs with",
                         allowed_text="a non-empty list of " + ", ".join(map(repr, CONTROLLERS))),
    "seeds": Field(list, None, "one variant each (with the axes)", required=True, eg=[1, 2],
                   allowed_text="a non-empty list of run seeds (integers >= 0)"),
    "combine": Field(str, "product", "product: every combination of seeds and axes; zip: the i-th value of each",
                     choices=("product", "zip")),
    "set": Field(list, [], "overrides for every run", allowed_text="a list of 'key=value' overrides, as --set takes "
                 "them"),
    "limits": Field(dict, {}, "the largest allowed value of `hil metrics` per-turbine figures"),
    "axes": Field(list, [], "the axes of the matrix: [[axes]] name, values, set"),
}
SWEEP_KEYS = set(SWEEP)
CONTROLLER = Field(str, None, "a built-in controller", choices=CONTROLLERS)
SEED = Field(int, None, "a run seed", lo=0, hi=2**63 - 1, allowed_text="an integer >= 0", eg=1)
OVERRIDE = Field(str, None, "an override for every run", test=_override, allowed_text="'key=value', as --set takes it",
                 eg="run.sched_fifo=false")
LIMIT = Field(float, None, "the largest allowed value of this `hil metrics` per-turbine figure (every turbine)",
              allowed_text="a number (in the figure's unit)", eg=1.25)
AXIS = {
    "name": Field(str, None, "the axis' name in run names and tables", required=True,
                  test=lambda v: None if isinstance(v, str) and _AXIS_NAME.fullmatch(v) else "is not an identifier",
                  allowed_text="a short identifier (a letter, then letters, digits and _)", eg="fault_bus"),
    "values": Field(list, None, "the axis' values, one variant each", required=True, eg=[7, 8]),
    "set": Field(object, None, "the overrides of a value: '{}' stands for it, '{name}' for axis name's value "
                 "(written as TOML)", required=True,
                 test=_axis_set, allowed_text="a 'key={}' override, or a list of them ([] when another axis' set "
                 "writes this one's value as '{name}')",
                 eg="nodes.emt.wind.wt1.mean_mps={}"),
}


def _placed(e: ValidationError, source: str, section: str = "") -> SweepError:
    """An error of hil.validate (keys relative to the sweep file or its section) as a SweepError of the file."""
    if not e.structured:
        return SweepError(str(e))
    return SweepError(source=source, section=section, key=e.key, value=e.value, problem=e.problem, allowed=e.allowed,
                      doc=e.doc, fix=e.fix)


# ---------------------------------------------------------------------------------------------------------------- plan
def load(path: str | Path) -> dict:
    """Read and check a sweep file; return it with `base` absolute and every default filled in. A mistake is a
    SweepError in the common shape: `<file>: [limits] omega_max = 1.25 is an unknown key (allowed: ...); fix: ...`."""
    from hil.report import TABLE_FIELDS

    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SweepError(f"{p}: no such sweep file; fix: give a path like configs/sweeps/kundur.toml") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{p}: syntax error: {e}") from None
    src = str(p)
    try:
        top = check_table(raw, SWEEP)
        for i, c in enumerate(top["controllers"]):
            check_value(CONTROLLER, c, f"controllers[{i}]")
        for i, x in enumerate(top["seeds"]):
            check_value(SEED, x, f"seeds[{i}]")
        for i, x in enumerate(top["set"]):
            check_value(OVERRIDE, x, f"set[{i}]")
        check_items(top["axes"], AXIS, "axes", fill=False)
        for i, a in enumerate(top["axes"]):
            if not a["values"]:
                raise ValidationError(key=f"axes[{i}].values", value=[], problem="is empty",
                                      allowed="a non-empty list of values", fix="give the axis values, e.g. {key} = "
                                      "[7, 8]")
    except ValidationError as e:
        raise _placed(e, src) from None
    for key in ("controllers", "seeds"):
        if not top[key]:
            raise SweepError(source=src, key=key, value=[], problem="is empty", allowed=SWEEP[key].allowed(),
                             fix=f"give at least one, e.g. {{key}} = {toml_value(SWEEP[key].example())}")
    try:
        check_table(top["limits"], {k: LIMIT for k in TABLE_FIELDS}, fill=False)
    except ValidationError as e:
        raise _placed(e, src, "limits") from None
    base = (p.resolve().parent / top["base"]).resolve()
    if not base.is_file():
        raise SweepError(source=src, key="base", value=top["base"], problem=f"names no file ({base})",
                         allowed="a scenario config file, relative to the sweep file's folder",
                         fix="set {key} to a path relative to the sweep file, e.g. {key} = \"../kundur_two_area.toml\"")
    axes = raw.get("axes", [])
    for a in axes:
        a["set"] = [a["set"]] if isinstance(a["set"], str) else a["set"]
    names = [a["name"] for a in axes]
    axis_refs = [{r for x in a["set"] for r in _AXIS_REF.findall(x) if r} for a in axes]   # '{name}'s per axis
    refs = set().union(*axis_refs)
    for i, a in enumerate(axes):
        for r in sorted(axis_refs[i] - set(names)):
            raise SweepError(source=src, key=f"axes[{i}].set", value=a["set"], problem=f"names an axis {r!r} that "
                             "the file does not have", allowed=f"'{{}}' or the name of an axis ({', '.join(names)})",
                             fix="write '{}' for this axis' value, or the name of another axis in braces")
        if not a["set"] and a["name"] not in refs:
            raise SweepError(source=src, key=f"axes[{i}].set", value=[], problem="is empty and no other axis' set "
                             f"uses {{{a['name']}}}", allowed="a 'key={}' override, or a list of them",
                             fix=f"give the overrides of its values, or write {{{a['name']}}} in another axis' set")
    seeds, combine = top["seeds"], top["combine"]
    if combine == "zip":
        lengths = {len(seeds)} | {len(a["values"]) for a in axes}
        if len(lengths) != 1:
            raise SweepError(source=src, key="combine", value=combine, problem=f"must come with seeds and every axis' "
                             f"values of one length (found {sorted(lengths)})", allowed="'zip' with equal lengths, or "
                             "'product'", fix="give seeds and every axis the same number of values, or set {key} = "
                             "\"product\"")
    return {"file": src, "base": str(base), "duration_s": float(top["duration_s"]), "controllers": top["controllers"],
            "seeds": seeds, "combine": combine, "set": top["set"], "limits": dict(raw.get("limits", {})),
            "axes": axes}


def _toml(v) -> str:
    from hil.runtime.config import toml_value

    return toml_value(v)


def _label(v) -> str:
    """A value as it appears in a run name: 15.5 -> 15.5, 'a b' -> a-b."""
    s = f"{v:g}" if isinstance(v, float) else str(v)
    return re.sub(r"[^A-Za-z0-9.]+", "-", s).strip("-")


def _fill(s: str, axis: str, vals: dict) -> str:
    """An axis' override with its values written in: '{}' is the axis' own value, '{name}' axis name's (so that two
    axes can fill one table: a fault's bus and its duration)."""
    return _AXIS_REF.sub(lambda m: _toml(vals[m.group(1) or axis]), s)


def variants(sweep: dict) -> list[dict]:
    """The variants of a sweep: {name, seed, values {axis: value}, set [overrides]}, in a fixed order."""
    names = ["seed"] + [a["name"] for a in sweep["axes"]]
    columns = [sweep["seeds"]] + [a["values"] for a in sweep["axes"]]
    combos = zip(*columns) if sweep["combine"] == "zip" else itertools.product(*columns)
    out = []
    for combo in combos:
        seed, vals = combo[0], dict(zip(names[1:], combo[1:]))
        sets = [_fill(s, a["name"], vals) for a in sweep["axes"] for s in a["set"]]
        name = "_".join(f"{n}{_label(v)}" for n, v in zip(names, combo))
        out.append({"name": name, "seed": seed, "values": vals, "set": sets})
    seen = set()
    for v in out:
        if v["name"] in seen:
            raise SweepError(source=sweep["file"], key="axes" if sweep["axes"] else "seeds", value=MISSING,
                             problem=f"has two variants of the same values (run name {v['name']!r})",
                             allowed="seeds and axis values that differ once written in a run name",
                             fix="remove the repeated seeds or axis values")
        seen.add(v["name"])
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
