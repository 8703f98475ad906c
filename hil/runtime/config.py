"""Scenario configuration: TOML files validated once, before any process starts.

Errors name the file, the key, the allowed values and a fix, e.g.
  configs/x.toml: [run] mode = 'fast' is not allowed (allowed: 'realtime', 'lockstep'); fix: set run.mode ...
"""
from __future__ import annotations

import copy
import difflib
import json
import math
import os
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.runtime import registry  # noqa: F401  (first: `import nodes` then finds the adapters, installed or not)


class ConfigError(ValueError):
    """A configuration mistake; the message says where it is and how to fix it."""


@dataclass(frozen=True)
class Spec:
    """One config key: type (bool, int, float, str, list), default (None = required), range or choices, unit, doc."""

    type: type
    default: Any = None
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    item: type | None = None  # element type of list values
    required: bool = False


RUN_SPEC = {
    "id": Spec(str, "hil", "run id: the <run> part of every key expression (letters, digits, - and _)"),
    "mode": Spec(str, "lockstep", "realtime: paced to the wall clock, never waits; lockstep: waits for replies, "
                 "as fast as possible, deterministic", choices=("realtime", "lockstep")),
    "duration_s": Spec(float, 10.0, "simulated duration [s]", lo=0.0, hi=1e6),
    "exchange_period_s": Spec(float, 0.001, "exchange period T_x [s] (1 ms = 1 kHz)", lo=1e-5, hi=1.0),
    "delay_steps": Spec(int, 1, "declared latency d: step k uses the replies to step k-d [exchange steps]", lo=1, hi=1000),
    "seed": Spec(int, 0, "random seed of every stochastic part (noise, turbulence)", lo=0, hi=2**63 - 1),
    "record": Spec(str, "", "MCAP file to record every message to ('' = no recording)"),
    "start_timeout_s": Spec(float, 30.0, "how long the clock node waits for the other nodes to be alive [s]", lo=0.1, hi=3600),
    "reply_timeout_s": Spec(float, 10.0, "lockstep: the clock waits for every reply of a live node as long as it "
                            "takes (never holds an input); it says whom it waits for (event 'waiting') after 1 s of one "
                            "wait and then every this many seconds [s]", lo=0.01, hi=3600),
    "max_reply_timeouts": Spec(int, 0, "lockstep: end the run when one reply of a live node has not come after this "
                               "many reply_timeout_s (0: wait as long as it takes)", lo=0, hi=1000000),
    "stats_period_s": Spec(float, 0.1, "period of the per-node stats messages [s]", lo=0.01, hi=60),
    "keep_going": Spec(bool, False, "degraded continuation: a node other than the clock that dies does not end the "
                       "run (the clock holds its inputs, the EMT node falls back; in lockstep the run is marked not "
                       "deterministic from that step); the launcher still names it and exits non-zero at the end"),
    "max_deadline_miss_pct": Spec(float, 0.1, "realtime: declared bound on deadline misses [% of steps]; a run "
                                  "beyond it says so (summary, `hil metrics`, the recording's completeness record)",
                                  lo=0.0, hi=100.0),
    "max_stale_pct": Spec(float, 1.0, "realtime: declared bound on stale inputs [% of steps], flagged like "
                          "max_deadline_miss_pct", lo=0.0, hi=100.0),
    "sched_fifo": Spec(bool, True, "both modes: SCHED_FIFO when permitted for every thread of the clock node "
                       "(priority 20), of the node it waits for every exchange (TSA, 10) and of the FDNE and "
                       "controller nodes (5); recorder and viewer stay normal (docs/architecture.md)"),
}

BUS_SPEC = {
    "mode": Spec(str, "peer", "zenoh session mode of the nodes", choices=("peer", "client")),
    "connect": Spec(list, [], "zenoh endpoints to connect to, e.g. ['tcp/127.0.0.1:7447']; empty: the launcher's "
                    "embedded router; the environment variable HIL_ZENOH_CONNECT overrides it", item=str),
    "listen": Spec(list, [], "zenoh endpoints the nodes listen on (peer mode)", item=str),
    "router_listen": Spec(str, "tcp/127.0.0.1:0", "endpoint of the launcher's embedded router (port 0 = a free port)"),
    "multicast_scouting": Spec(bool, False, "zenoh multicast scouting (off: explicit endpoints only)"),
    "lease_ms": Spec(int, 60000, "zenoh link lease [ms]: a process stalled (stopped, paged out, starved) for less than "
                     "this keeps its links and liveliness, and a publisher blocked by a slow subscriber waits as "
                     "long; a process that dies is seen at once (its links close)", lo=100, hi=3600000),
    "auth": Spec(bool, False, "authentication and access control on the bus (docs/security.md): the launcher gives "
                 "every node its own identity and random password, and its router enforces the access control list "
                 "generated from this config (`hil acl CONFIG`); nodes run as clients of the router"),
    "users_file": Spec(str, "", "auth with fixed passwords: the router's `user:password` dictionary (from `hil secrets "
                       "CONFIG DIR`); each node still gets only its own line; implies auth"),
    "acl_file": Spec(str, "", "your own zenoh access control (JSON5) instead of the generated one; implies auth"),
    "tls_root_ca": Spec(str, "", "TLS links (tls/<host>:<port> endpoints): the CA certificate (PEM) that signed the "
                        "listening side's certificate (docs/security.md)"),
    "tls_certificate": Spec(str, "", "TLS: this side's certificate (PEM), for listening on tls/ endpoints (and for "
                            "connecting with tls_mtls)"),
    "tls_private_key": Spec(str, "", "TLS: the private key (PEM) of tls_certificate"),
    "tls_mtls": Spec(bool, False, "TLS: mutual authentication, both sides present certificates"),
    "lowlatency": Spec(bool, False, "zenoh's low-latency unicast transport (no transmission queue, QoS off) on every "
                       "session of the run, the embedded router included; all sessions of a run must agree"),
    "impair": Spec(list, [], "robustness tests: [{link, delay_ms, jitter_ms, drop, dup, reorder, seed}] on received "
                   "links (hil/runtime/impair.py)", item=dict),
}

NODE_COMMON = {
    "kind": Spec(str, None, "node kind (see `hil kinds`) or 'module:Class' for your own", required=True),
    "required": Spec(bool, True, "the clock node waits for this node to be alive before starting"),
    "nice": Spec(int, 0, "lower this node's CPU priority by this much (os.nice): for nodes outside the exchange loop "
                 "on a small machine", lo=0, hi=19),
}


def _where(source: str, section: str, key: str) -> str:
    return f"{source}: [{section}] {key}"


def toml_value(v: Any) -> str:
    """A value as written in TOML (true, "text", [1, 2], { a = 1 })."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    return repr(v)


def fix_for(section: str, key: str, spec: Spec, hint: str = "") -> str:
    """The fix of a bad value: what to put, with an example, e.g.
    'fix: set run.duration_s to a number in [0.0, 1000000.0], e.g. run.duration_s = 10.0'."""
    what = {bool: "true or false", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a table"}.get(spec.type, spec.type.__name__)
    if spec.choices is not None:
        what = "one of " + ", ".join(toml_value(c) for c in spec.choices)
    elif spec.lo is not None and spec.hi is not None:
        what += f" in [{spec.lo}, {spec.hi}]"
    elif spec.lo is not None or spec.hi is not None:
        what += f" >= {spec.lo}" if spec.lo is not None else f" <= {spec.hi}"
    eg = spec.default if spec.default not in (None, "", [], {}) else (spec.choices or [None])[0]
    if isinstance(eg, (int, float)) and not isinstance(eg, bool) and spec.lo is not None and eg < spec.lo:
        eg = spec.lo
    example = f", e.g. {section}.{key} = {toml_value(eg)}" if eg is not None and spec.type is not bool else ""
    return f"fix: set {section}.{key} to {what}{example}" + (f"; {hint}" if hint else "")


def check_value(source: str, section: str, key: str, value: Any, spec: Spec, hint: str = "") -> Any:
    """Check one value against its Spec; return it coerced (int -> float where a float is expected). Errors:
    '<file>: [section] key = value <what is wrong> (<doc>); fix: set section.key to <what>, e.g. ...'."""
    w = _where(source, section, key)
    t = spec.type
    doc = f" ({spec.doc})" if spec.doc else ""
    fix = fix_for(section, key, spec, hint)
    if t is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if t is float and isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{w} = {value} is not a finite number{doc}; {fix}")
    if not isinstance(value, t) or (t in (int, float) and isinstance(value, bool)):
        raise ConfigError(f"{w} = {value!r} has type {type(value).__name__}, expected {t.__name__}{doc}; {fix}")
    if spec.choices is not None and value not in spec.choices:
        allowed = ", ".join(repr(c) for c in spec.choices)
        raise ConfigError(f"{w} = {value!r} is not allowed (allowed: {allowed}); {fix}")
    if (spec.lo is not None and value < spec.lo) or (spec.hi is not None and value > spec.hi):
        raise ConfigError(f"{w} = {value!r} is out of range [{spec.lo}, {spec.hi}]{doc}; {fix}")
    if t is list and spec.item is not None:
        for i, v in enumerate(value):
            if not isinstance(v, spec.item):
                raise ConfigError(f"{w}[{i}] = {v!r} must be {spec.item.__name__}; fix: give {section}.{key} a list "
                                  f"of {spec.item.__name__} values")
    return value


# Hints added to the fix of a value of a built-in kind: (kind, key) -> text
HINTS = {("controller", "controller"): "for a controller of your own (another process): [nodes.controller] kind = "
                                       "'external' (what `--controller external` sets)"}

# Nested tables of the built-in kinds, checked (present keys only) before the kind's own checks, with the same errors
STUDY_AREA_SPEC = {
    "name": Spec(str, "study-area", "study-area name"),
    "dt_s": Spec(float, 50e-6, "EMT time step [s]", lo=1e-8, hi=1e-3),
    "f0_hz": Spec(float, 60.0, "nominal frequency [Hz]", lo=1.0, hi=1000.0),
    "s_base_mva": Spec(float, 100.0, "per-unit power base [MVA]", lo=1e-3, hi=1e6),
    "warmup_s": Spec(float, 0.1, "initialisation run before t = 0 [s]", lo=0.0, hi=60.0),
    "fdne_max_order": Spec(int, 8, "largest FDNE order the EMT kernel takes", lo=1, hi=200),
}
TURBINE_SPEC = {
    "name": Spec(str, "wt1", "turbine name"),
    "pcc_kv": Spec(float, 230.0, "line-to-line voltage of the PCC [kV]", lo=1e-3, hi=2000.0),
    "wind_mps": Spec(float, 12.0, "initial wind [m/s]", lo=0.0, hi=100.0),
    "pitch_deg": Spec(float, 0.0, "initial pitch [deg]", lo=-5.0, hi=90.0),
}
WIND_SPEC = {
    "mean_mps": Spec(float, 15.0, "mean wind speed [m/s]", lo=0.0, hi=100.0),
    "min_mps": Spec(float, 0.0, "lowest wind applied [m/s]", lo=0.0, hi=100.0),
    "csv": Spec(str, "wind.csv", "CSV file of time [s], wind [m/s] (relative to the config file)"),
    "turbulence": Spec(dict, {}, "IEC 61400-1 turbulence: category, duration_s, dt_s, hub_height_m, ..."),
    "events": Spec(list, [], "gusts, ramps and steps", item=dict),
}
TURBULENCE_SPEC = {
    "category": Spec(str, "A", "IEC 61400-1 turbulence category", choices=("A+", "A", "B", "C")),
    "i_ref": Spec(float, 0.16, "reference turbulence intensity", lo=0.0, hi=1.0),
    "seed": Spec(int, 0, "random seed (default: from the run seed)", lo=0, hi=2**63 - 1),
    "duration_s": Spec(float, 600.0, "length of the generated series [s]", lo=1e-3, hi=1e6),
    "dt_s": Spec(float, 0.05, "time step of the series [s]", lo=1e-4, hi=10.0),
    "hub_height_m": Spec(float, 80.0, "hub height [m]", lo=1.0, hi=500.0),
    "rotor_diameter_m": Spec(float, 71.0, "rotor diameter [m] (rotor-effective wind)", lo=1.0, hi=500.0),
    "v_hub_mps": Spec(float, 15.0, "hub wind speed of the turbulence model [m/s]", lo=1e-3, hi=100.0),
    "scale_to_sigma": Spec(bool, True, "scale the series to the IEC standard deviation"),
}


def _controller_specs(name: str) -> dict[str, Spec]:
    """The parameters of a pitch-control algorithm (hil.control Param) as Specs (numbers, booleans, choices)."""
    from hil.control import CONTROLLERS

    specs = {}
    for key, p in getattr(CONTROLLERS.get(name), "PARAMS", {}).items():
        if p.kind in ("float", "int") and not (p.lo_open or p.hi_open):
            specs[key] = Spec(float if p.kind == "float" else int, p.default, p.doc, lo=p.lo, hi=p.hi)
        elif p.kind == "bool":
            specs[key] = Spec(bool, p.default, p.doc)
        elif p.kind == "choice":
            specs[key] = Spec(str, p.default, p.doc, choices=tuple(p.choices))
    return specs


def check_nested(source: str, section: str, kind: str, params: dict) -> None:
    """Check the nested tables of a built-in kind's node (present keys only; the kind checks the rest): an EMT
    node's study_area (and its turbines) and wind.<wtg> (and its turbulence), a controller node's params and
    params_by_controller.<its algorithm>."""
    def table(prefix: str, t: Any, specs: dict[str, Spec]) -> None:
        if not isinstance(t, dict):
            raise ConfigError(f"{_where(source, section, prefix[:-1])} = {t!r} must be a table; fix: write it as "
                              f"[{section}.{prefix[:-1]}] or {{ key = value }}")
        for k, v in t.items():
            if k in specs:
                check_value(source, section, prefix + k, v, specs[k])

    if kind == "emt":
        if not params.get("study_area_file"):
            sa = params.get("study_area", {})
            table("study_area.", sa, STUDY_AREA_SPEC)
            for i, t in enumerate(sa.get("turbines", []) if isinstance(sa.get("turbines"), list) else []):
                if isinstance(t, dict):
                    table(f"study_area.turbines[{i}].", t, TURBINE_SPEC)
        for w, wc in params.get("wind", {}).items():
            table(f"wind.{w}.", wc, WIND_SPEC)
            if isinstance(wc.get("turbulence"), dict):
                table(f"wind.{w}.turbulence.", wc["turbulence"], TURBULENCE_SPEC)
    elif kind == "controller":
        specs = _controller_specs(params.get("controller", ""))
        table("params.", params.get("params", {}), specs)
        extra = params.get("params_by_controller", {}).get(params.get("controller"))
        if extra is not None:
            table(f"params_by_controller.{params['controller']}.", extra, specs)


def check_table(source: str, section: str, table: Any, specs: dict[str, Spec], kind: str = "") -> dict:
    """Validate a table: unknown keys fail (with a suggestion), missing keys take defaults or fail if required."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{section}] must be a table, not {type(table).__name__}")
    out = {}
    for key, value in table.items():
        if key not in specs:
            close = difflib.get_close_matches(key, specs, n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise ConfigError(f"{source}: unknown key [{section}] {key}; allowed keys: {', '.join(sorted(specs))}.{hint}")
        out[key] = check_value(source, section, key, value, specs[key], HINTS.get((kind, key), ""))
    for key, spec in specs.items():
        if key not in out:
            if spec.required:
                raise ConfigError(f"{source}: [{section}] {key} is required ({spec.doc}); fix: add {key} = ... "
                                  f"to [{section}]")
            out[key] = copy.deepcopy(spec.default)
    return out


def node_ref(cfg: dict, source: str, section: str, key: str, value: str, kind: str = "", clock: bool = False) -> dict:
    """For cross-node checks (NodeBase.check_run): the resolved table of the node that `[section] key = value` names.
    ConfigError if no node of the config has that name, if `clock` and it is not the clock node, or if `kind` and it
    is a node of another built-in kind (an 'external' node or your own 'module:Class' may stand in for any kind)."""
    from hil.runtime import registry

    nodes = cfg["nodes"]
    if value not in nodes:
        add = f" or add [nodes.{value}] kind = {kind!r}" if kind else ""
        raise ConfigError(f"{source}: [{section}] {key} = {value!r}: no node of this config has that name (nodes: "
                          f"{', '.join(nodes)}); fix: set {section}.{key} to one of them{add}")
    if clock and value != cfg["clock"]:
        raise ConfigError(f"{source}: [{section}] {key} = {value!r} is not the clock node of this run (the node it "
                          f"subscribes to); fix: set {section}.{key} = {cfg['clock']!r}")
    other = nodes[value]["kind"]
    if kind and other != kind and other != "external" and other in registry.NODE_KINDS:
        raise ConfigError(f"{source}: [{section}] {key} = {value!r} names a node of kind {other!r}, expected {kind!r}; "
                          f"fix: set {section}.{key} to the name of the {kind} node")
    return nodes[value]


def parse_set(item: str) -> tuple[list[str], Any]:
    """Parse a --set 'a.b.c=value' override; the value is read as TOML (number, bool, string, list), else a string."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected key=value, e.g. --set run.mode=realtime")
    path, raw = item.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return [p for p in path.strip().split(".") if p], value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    data = copy.deepcopy(data)
    for item in overrides or []:
        path, value = parse_set(item)
        if not path:
            raise ConfigError(f"--set {item!r}: empty key")
        d = data
        for p in path[:-1]:
            d = d.setdefault(p, {})
            if not isinstance(d, dict):
                raise ConfigError(f"--set {item!r}: {p} is not a table")
        d[path[-1]] = value
    return data


def shipped_configs() -> Path:
    """The folder of the shipped configs: hil/configs in an installed package, configs/ in a checkout."""
    here = Path(__file__).resolve().parent.parent
    return here / "configs" if (here / "configs").is_dir() else here.parent / "configs"


SHORT_NAMES = {"kundur": "kundur_two_area.toml", "ieee39": "ieee39.toml"}   # `hil run kundur`


def find_config(path: str | Path, quiet: bool = False) -> Path:
    """A config file: the path as given (from the working directory), else a shipped config by short name
    (`kundur`, `ieee39`), by its name in the shipped folder (`validation/kundur_fixed_injection`) or by its
    path from the repository root (`configs/ieee39.toml`, the README's commands from any folder)."""
    p = Path(path)
    if p.exists():
        return p
    root = shipped_configs()
    name = str(path).removeprefix("configs/")
    for cand in (SHORT_NAMES.get(name, name), f"{name}.toml"):
        if not p.is_absolute() and (root / cand).is_file():
            if not quiet:
                print(f"hil: {path}: using the shipped config {root / cand}", file=sys.stderr)
            return root / cand
    names = ", ".join([*SHORT_NAMES, *sorted(str(f.relative_to(root)) for f in root.glob("*/*.toml")
                                             if f.parent.name != "examples")])
    raise ConfigError(f"{p}: no such config file; fix: give a path like configs/kundur_two_area.toml, a shipped "
                      f"config ({names}), or copy them with `hil configs DIR`")


def input_files(data: dict) -> list[tuple[dict, str]]:
    """(table, key) of every key of a raw config that names a file the run reads: [bus] users_file and acl_file; a
    node's reduce_config, equivalent, study_area_file, wind.<wtg>.csv, updates[i].equivalent, a replay's path.
    Files a run writes (run.record, a recorder's or viewer's path, cache_dir) are not among them."""
    out = []
    bus = data.get("bus")
    if isinstance(bus, dict):
        out += [(bus, k) for k in ("users_file", "acl_file") if k in bus]
    nodes = data.get("nodes")
    for t in nodes.values() if isinstance(nodes, dict) else []:
        if not isinstance(t, dict):
            continue
        keys = ["reduce_config", "equivalent", "study_area_file"] + (["path"] if t.get("kind") == "replay" else [])
        out += [(t, k) for k in keys if k in t]
        wind = t.get("wind")
        out += [(w, "csv") for w in (wind.values() if isinstance(wind, dict) else []) if isinstance(w, dict) and "csv" in w]
        ups = t.get("updates")
        out += [(u, "equivalent") for u in (ups if isinstance(ups, list) else []) if isinstance(u, dict) and "equivalent" in u]
    return out


def resolve_paths(data: dict, base: Path, source: str = "", fallback: Path | None = None) -> dict:
    """Make the relative input-file paths of a raw config absolute, against `base` (the config file's folder; the
    working directory for --set values). With `fallback` (the working directory), a file found only there is taken
    from there, with a warning: configs written before paths were relative to their file."""
    for table, key in input_files(data):
        v = table[key]
        if not isinstance(v, str) or not v or os.path.isabs(v):
            continue
        p = (base / v).resolve()
        if not p.exists() and fallback is not None and (fallback / v).exists():
            p = (fallback / v).resolve()
            print(f"hil: {source}: {key} = {v!r} is not in the config's folder ({base / v}); using {p} from the "
                  f"working directory; fix: write the path relative to the config file ({os.path.relpath(p, base)})",
                  file=sys.stderr)
        table[key] = str(p)
    return data


def environment_overrides(raw: dict, env, controller_flag: str | None = None) -> list[str]:
    """What HIL_* environment variables change in a raw config, one line each (nothing when they change nothing):
    HIL_CONTROLLER (the controller, unless --controller is given), HIL_ZENOH_CONNECT ([bus] connect: no embedded
    router), HIL_ZENOH_LOWLATENCY=1 ([bus] lowlatency)."""
    notes = []
    bus = raw.get("bus") if isinstance(raw.get("bus"), dict) else {}
    ctrl = env.get("HIL_CONTROLLER") or None
    table = (raw.get("nodes") or {}).get("controller")
    if ctrl and controller_flag is None:
        if not isinstance(table, dict):
            had = "no [nodes.controller]"
        else:
            had = repr("external" if table.get("kind") == "external" else table.get("controller", "str"))
        if had != repr(ctrl):
            notes.append(f"HIL_CONTROLLER={ctrl} in the environment sets the controller to {ctrl!r} (the config has "
                         f"{had}); to use the config's, unset HIL_CONTROLLER or give --controller")
    eps = [e.strip() for e in env.get("HIL_ZENOH_CONNECT", "").split(",") if e.strip()]
    if eps and eps != list(bus.get("connect", [])):
        notes.append(f"HIL_ZENOH_CONNECT={','.join(eps)} in the environment: the nodes connect there (the config has "
                     f"[bus] connect = {bus.get('connect', [])}{', the embedded router' if not bus.get('connect') else ''}); "
                     "to use the config's, unset HIL_ZENOH_CONNECT")
    if env.get("HIL_ZENOH_LOWLATENCY", "") == "1" and not bus.get("lowlatency", False):
        notes.append("HIL_ZENOH_LOWLATENCY=1 in the environment turns on [bus] lowlatency (the config has false); to "
                     "use the config's, unset HIL_ZENOH_LOWLATENCY")
    return notes


def read_file(path: str | Path) -> dict:
    """Read a .toml (or a resolved .json) config file into a dict, with a clear error on syntax."""
    p = find_config(path)
    if p.suffix == ".mcap":  # re-run a recording: its embedded config and seed (not its file, not its bus)
        from hil.runtime import mcapio

        try:
            rec = mcapio.run_metadata(p)["config"]
        except (mcapio.RecordingError, KeyError) as e:
            raise ConfigError(f"{p}: no embedded config to re-run ({e})") from None
        raw = {k: rec[k] for k in ("run", "bus", "nodes", "meta") if k in rec}
        raw["run"] = dict(raw["run"], record="")
        raw["bus"] = {k: v for k, v in raw["bus"].items() if k != "connect"}
        raw["nodes"] = {n: t for n, t in raw["nodes"].items() if t.get("kind") != "recorder"}
        return raw
    try:
        if p.suffix == ".json":
            return json.loads(p.read_text())
        return tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{p}: syntax error: {e}") from None


def load(path: str | Path, overrides: list[str] | None = None) -> dict:
    """Load, override and validate a scenario config; return the resolved dict (every default filled in).
    Input-file paths in the file are relative to its folder, those of --set overrides to the working directory;
    the resolved dict has them absolute (the nodes read it from another folder)."""
    p = find_config(path)
    raw = resolve_paths(read_file(p), p.resolve().parent, str(path), fallback=Path.cwd())
    raw = resolve_paths(apply_overrides(raw, overrides or []), Path.cwd())
    return validate(raw, str(path))


def validate(raw: dict, source: str = "<config>") -> dict:
    from hil.runtime import registry  # late: the registry imports node modules

    allowed = {"run", "bus", "nodes", "meta"}
    for top in raw:
        if top not in allowed:
            close = difflib.get_close_matches(top, allowed, n=1)
            hint = f" Did you mean [{close[0]}]?" if close else ""
            raise ConfigError(f"{source}: unknown section [{top}]; allowed: {', '.join(sorted(allowed))}.{hint}")
    cfg = {
        "run": check_table(source, "run", raw.get("run", {}), RUN_SPEC),
        "bus": check_table(source, "bus", raw.get("bus", {}), BUS_SPEC),
        "nodes": {},
        "meta": raw.get("meta", {}),
        "source": source,
    }
    from hil.runtime import impair

    impair.check(cfg["bus"]["impair"], source)
    run = cfg["run"]
    if run["duration_s"] < run["exchange_period_s"] * (1 - 1e-9):
        raise ConfigError(f"{source}: [run] duration_s = {run['duration_s']!r} is shorter than one exchange period "
                          f"(exchange_period_s = {run['exchange_period_s']!r}): the run would do nothing; fix: set "
                          f"run.duration_s to at least {run['exchange_period_s']!r} s, e.g. 10.0")
    rid = cfg["run"]["id"]
    if not rid or not all(c.isalnum() or c in "-_" for c in rid):
        raise ConfigError(f"{source}: [run] id = {rid!r}: use letters, digits, '-' and '_' only (it is part of key expressions)")
    nodes = raw.get("nodes", {})
    if not isinstance(nodes, dict) or not nodes:
        raise ConfigError(f"{source}: [nodes] needs at least one node, e.g. [nodes.emt] kind = 'emt'")
    nodes = dict(nodes)
    if cfg["run"]["record"] and not any(isinstance(t, dict) and t.get("kind") == "recorder" for t in nodes.values()):
        # --record adds the recorder node (with the options given as --set nodes.recorder.KEY=VALUE, if any)
        extra = nodes.get("recorder") if isinstance(nodes.get("recorder"), dict) and "kind" not in nodes["recorder"] else {}
        nodes["recorder"] = {"kind": "recorder", "path": cfg["run"]["record"], **extra}
    clocks, classes = [], {}
    for name, table in nodes.items():
        section = f"nodes.{name}"
        if not name or not all(c.isalnum() or c in "-_" for c in name) or name == "alive":
            raise ConfigError(f"{source}: [{section}]: node names use letters, digits, '-' and '_' (and not 'alive')")
        if not isinstance(table, dict) or not isinstance(table.get("kind"), str):
            raise ConfigError(f"{source}: [{section}] kind (a string) is required; known kinds: "
                              f"{', '.join(registry.kinds())}, or 'package.module:Class'")
        cls = registry.resolve(table["kind"], source=f"{source}: [{section}] kind")
        specs = {**NODE_COMMON, **cls.PARAMS}
        params = check_table(source, section, table, specs, kind=table["kind"])
        check_nested(source, section, table["kind"], params)
        cls.check_params(params, source, section)
        cfg["nodes"][name] = params
        classes[name] = cls
        if cls.CLOCK:
            clocks.append(name)
    if len(clocks) != 1:
        raise ConfigError(f"{source}: a run needs exactly one clock node (found {clocks or 'none'}); the EMT node is the "
                          "clock, as the RTDS is")
    cfg["clock"] = clocks[0]
    for name, cls in classes.items():   # cross-node checks, with every table resolved (docs/architecture.md)
        cls.check_run(name, cfg["nodes"][name], cfg, source)
    return cfg
