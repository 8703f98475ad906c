"""Scenario configuration: TOML files validated once, before any process starts.

Errors name the file, the key, the value, the allowed values and a fix (hil/validate.py), e.g.
  configs/x.toml: [run] mode = 'fast' is not allowed (allowed: one of 'realtime', 'lockstep'); fix: set run.mode ...
"""
from __future__ import annotations

import copy
import json
import os
import sys
import tomllib
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hil.validate import MISSING, Field, ValidationError, not_a_table, unknown_key
from hil.validate import check_table as _check_table
from hil.validate import toml_value  # noqa: F401  (hil.sweep writes overrides with it)


# One validation mechanism for every config table (hil/validate.py, docs/architecture.md "Validation"): a config
# error is a ValidationError (a ValueError) in the common shape; ConfigError and Spec are its names here.
ConfigError = ValidationError
Spec = Field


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


@contextmanager
def placed(source: str, section: str, prefix: str = ""):
    """Errors of the checks inside placed in the file and [section], keys behind `prefix` (ValidationError.within):
    a node kind's check_params checks a nested table or list with hil.validate's check_table / check_items, keys
    relative to it, inside `with placed(source, section):`."""
    try:
        yield
    except ValidationError as e:
        raise e.within(source, section, prefix) from None


def check_table(source: str, section: str, table: Any, specs: dict[str, Field], hints: dict | None = None) -> dict:
    """Validate a table: unknown keys fail (with a suggestion), missing keys take defaults or fail if required;
    `hints`: key -> text added to the fix of a bad value (a node kind's HINTS)."""
    if not isinstance(table, dict):
        raise not_a_table(section, table, specs, fix=f"write it as a [{section}] table").within(source)
    try:
        return _check_table(table, specs, hints=hints)
    except ValidationError as e:
        raise e.within(source, section) from None


def node_ref(cfg: dict, source: str, section: str, key: str, value: str, kind: str = "", clock: bool = False) -> dict:
    """For cross-node checks (NodeBase.check_run): the resolved table of the node that `[section] key = value` names.
    ConfigError if no node of the config has that name, if `clock` and it is not the clock node, or if `kind` and it
    is a node of another built-in kind (an 'external' node or your own 'module:Class' may stand in for any kind)."""
    from hil.runtime import registry

    nodes = cfg["nodes"]
    if value not in nodes:
        add = f" or add [nodes.{value}] kind = {kind!r}" if kind else ""
        raise ValidationError(source=source, section=section, key=key, value=value,
                              problem="names no node of this config", allowed="nodes " + ", ".join(nodes),
                              fix=f"set {{key}} to one of them{add}")
    if clock and value != cfg["clock"]:
        raise ValidationError(source=source, section=section, key=key, value=value,
                              problem="is not the clock node of this run (the node it subscribes to)",
                              allowed=repr(cfg["clock"]), fix=f"set {{key}} = {cfg['clock']!r}")
    other = nodes[value]["kind"]
    if kind and other != kind and other != "external" and other in registry.NODE_KINDS:
        raise ValidationError(source=source, section=section, key=key, value=value,
                              problem=f"names a node of kind {other!r}, expected {kind!r}",
                              allowed=f"the name of a {kind!r} or 'external' node",
                              fix=f"set {{key}} to the name of the {kind} node")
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


TOP = {"run": "[run]: the run (id, mode, duration, exchange period, seed, recording, timeouts)",
       "bus": "[bus]: the zenoh bus", "nodes": "[nodes.<name>]: one table per node, with its kind",
       "meta": "[meta]: free-form notes, copied into the recording"}


def _name_ok(name: Any) -> bool:
    return isinstance(name, str) and bool(name) and all(c.isalnum() or c in "-_" for c in name)


def check_node(source: str, name: str, table: Any) -> tuple[dict, type]:
    """One [nodes.<name>] table: its name, its kind, its keys (NODE_COMMON and the kind's PARAMS), then the kind's own
    checks (check_params: its nested tables and the rules between keys, each table once). Returns (resolved table,
    node class)."""
    from hil.runtime import registry  # late: the registry imports node modules

    section = f"nodes.{name}"
    if not _name_ok(name) or name == "alive":
        raise ValidationError(source=source, key=section, value=MISSING, problem="is not a node name",
                              allowed="letters, digits, '-' and '_' (and not 'alive'): it is part of key expressions",
                              fix="rename the table, e.g. [nodes.emt]")
    if not isinstance(table, dict):
        raise not_a_table(section, table, fix=f"write it as a table: [{section}] kind = ...").within(source)
    kinds = f"one of {', '.join(registry.kinds())}, or 'package.module:Class'"
    if "kind" not in table:
        raise ValidationError(source=source, section=section, key="kind", problem="is missing", allowed=kinds,
                              doc=NODE_COMMON["kind"].doc, fix=f"add kind = ... to [{section}]")
    if not isinstance(table["kind"], str):
        raise ValidationError(source=source, section=section, key="kind", value=table["kind"],
                              problem=f"has type {type(table['kind']).__name__}, expected str", allowed=kinds,
                              fix="set {key} to the name of a kind, e.g. {key} = \"emt\"")
    cls = registry.resolve(table["kind"], source=f"{source}: [{section}] kind")
    params = check_table(source, section, table, {**NODE_COMMON, **cls.PARAMS}, getattr(cls, "HINTS", None))
    cls.check_params(params, source, section)
    return params, cls


def validate(raw: dict, source: str = "<config>") -> dict:
    for top in raw:
        if top not in TOP:
            e = unknown_key(top, raw[top], TOP, what="section")
            e.fix = e.fix.replace("Did you mean '", "Did you mean [").replace("'?", "]?")    # a section: [name]
            raise e.within(source, cls=ConfigError)
    for top in ("run", "bus", "nodes"):
        if top in raw and not isinstance(raw[top], dict):
            raise not_a_table(top, raw[top], RUN_SPEC if top == "run" else BUS_SPEC if top == "bus" else None,
                              fix=f"write it as a [{top}] table").within(source)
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
        raise ValidationError(source=source, section="run", key="duration_s", value=run["duration_s"],
                              problem=f"is shorter than one exchange period (exchange_period_s = "
                                      f"{run['exchange_period_s']!r}): the run would do nothing",
                              allowed=f"float in [{run['exchange_period_s']!r}, {RUN_SPEC['duration_s'].hi!r}]",
                              fix=f"set {{key}} to at least {run['exchange_period_s']!r} s, e.g. 10.0")
    rid = cfg["run"]["id"]
    if not _name_ok(rid):
        raise ValidationError(source=source, section="run", key="id", value=rid, problem="is not allowed",
                              allowed="letters, digits, '-' and '_' (it is part of key expressions)",
                              fix="set {key} to a name of those, e.g. {key} = \"kundur\"")
    nodes = raw.get("nodes", {})
    if not nodes:
        raise ValidationError(source=source, key="nodes", value=nodes, problem="has no node",
                              allowed="one [nodes.<name>] table per node", fix="add one, e.g. [nodes.emt] kind = 'emt'")
    nodes = dict(nodes)
    if cfg["run"]["record"] and not any(isinstance(t, dict) and t.get("kind") == "recorder" for t in nodes.values()):
        # --record adds the recorder node (with the options given as --set nodes.recorder.KEY=VALUE, if any)
        extra = nodes.get("recorder") if isinstance(nodes.get("recorder"), dict) and "kind" not in nodes["recorder"] else {}
        nodes["recorder"] = {"kind": "recorder", "path": cfg["run"]["record"], **extra}
    clocks, classes = [], {}
    for name, table in nodes.items():
        cfg["nodes"][name], classes[name] = check_node(source, name, table)
        if classes[name].CLOCK:
            clocks.append(name)
    if len(clocks) != 1:
        raise ConfigError(f"{source}: a run needs exactly one clock node (found {clocks or 'none'}); the EMT node is the "
                          "clock, as the RTDS is")
    cfg["clock"] = clocks[0]
    for name, cls in classes.items():   # cross-node checks, with every table resolved (docs/architecture.md)
        cls.check_run(name, cfg["nodes"][name], cfg, source)
    return cfg
