"""Case data: load a documented JSON case (built-in `kundur`, `ieee39`, or a user file) into plain objects.

Format (see docs/grid.md): a JSON object with `base_mva`, `f_hz` and either explicit `buses`/`branches`/`loads`
lists or a `matpower` block (MATPOWER caseformat arrays `bus`, `gen`, `branch`), plus `generators` (dynamic data),
optional `wind_farms` and named `machine_types` / `exciter_types` / `pss_types` / `governor_types` referenced by name.
All quantities carry their unit in the key (`_pu`, `_mw`, `_mvar`, `_s`, `_deg`, `_km`).
"""
from __future__ import annotations

import copy
import functools
import json
import os
from dataclasses import dataclass, field

from hil.validate import Field, ValidationError, check_table, error_class, missing, not_a_table

from .governors import governor_class

CASE_DIR = os.path.join(os.path.dirname(__file__), "cases")
BUILTIN = ("kundur", "ieee39")


class CaseError(ValueError):
    """A case file is invalid: message names the file, key and a fix."""


@dataclass
class Bus:
    id: int
    type: str = "pq"            # "pq", "pv" or "slack"
    vm_pu: float = 1.0
    va_deg: float = 0.0
    base_kv: float = 230.0
    gs_mw: float = 0.0          # shunt conductance, MW at 1 pu
    bs_mvar: float = 0.0        # shunt susceptance, Mvar injected at 1 pu
    name: str = ""
    wind: bool = False


@dataclass
class Branch:
    from_bus: int
    to_bus: int
    r_pu: float                 # on system base
    x_pu: float
    b_pu: float = 0.0           # total line charging
    ratio: float = 1.0          # off-nominal tap at the from side (MATPOWER convention)
    shift_deg: float = 0.0
    in_service: bool = True
    kind: str = "line"
    wind: bool = False


@dataclass
class Load:
    bus: int
    p_mw: float
    q_mvar: float
    zip_p: tuple = (1.0, 0.0, 0.0)   # fractions constant-Z, constant-I, constant-P
    zip_q: tuple = (1.0, 0.0, 0.0)


@dataclass
class WindFarm:
    """Aggregated wind farm (the paper's DFIG), a P/Q injection in the power flow; ZIP current source in TSA."""
    bus: int
    p_mw: float
    q_mvar: float = 0.0
    zip: tuple = (0.0, 1.0, 0.0)


@dataclass
class Generator:
    name: str
    bus: int
    p_mw: float
    q_mvar: float = 0.0
    vset_pu: float = 1.0
    qmax_mvar: float = 1e9
    qmin_mvar: float = -1e9
    machine: dict = field(default_factory=dict)
    exciter: dict | None = None
    governor: dict | None = None
    pss: dict | None = None
    pss_in_service: bool = True
    in_service: bool = True


@dataclass
class Case:
    name: str
    base_mva: float
    f_hz: float
    buses: list
    branches: list
    loads: list
    generators: list
    wind_farms: list
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False)

    def bus_ids(self):
        return [b.id for b in self.buses]

    def copy(self):
        return copy.deepcopy(self)


# The keys of the case format's own tables (docs/grid.md). Every key is declared; the few with a rule of their own
# (required, choices) have a Field in FIELDS, the others are any value (load_case reads them).
ALLOWED = {
    "top": {"name", "title", "source", "base_mva", "f_hz", "buses", "branches", "loads", "generators", "wind_farms",
            "line_types", "machine_types", "exciter_types", "pss_types", "governor_types", "matpower", "extra_buses",
            "extra_branches", "load_zip_p", "load_zip_q", "textbook_powerflow", "note"},
    "bus": {"id", "type", "vm_pu", "va_deg", "base_kv", "gs_mw", "bs_mvar", "name", "wind", "note"},
    "branch": {"from", "to", "r_pu", "x_pu", "b_pu", "base_mva", "ratio", "shift_deg", "in_service", "kind", "wind",
               "line_type", "length_km", "circuit", "note"},
    "line_type": {"r_pu_per_km", "x_pu_per_km", "b_pu_per_km", "note"},
    "load": {"bus", "p_mw", "q_mvar", "zip_p", "zip_q", "note"},
    "wind_farm": {"bus", "p_mw", "q_mvar", "zip", "note"},
    "generator": {"name", "bus", "p_mw", "q_mvar", "vset_pu", "qmax_mvar", "qmin_mvar", "machine", "exciter", "governor",
                  "pss", "pss_in_service", "in_service", "h_s", "d_pu", "matpower_row", "note"},
}
# The device tables (a generator's machine / exciter / pss / governor, the *_types entries) take the keys their
# device classes declare (hil/grid/devices.py: each class's Param keys and `common` keys; registry.py): device_keys.
DEVICE_KINDS = ("machine", "exciter", "pss", "governor")
_LENGTH = Field(float, None, "length of a line given by line_type [km]", lo=0.0, required=True, eg=100.0)
FIELDS = {
    "top": {"base_mva": Field(float, None, "system MVA base", lo=0.0, lo_open=True, required=True, eg=100.0)},
    "bus": {"id": Field(int, None, "bus number", required=True, eg=1),
            "type": Field(str, "pq", "bus type of the power flow", choices=("pq", "pv", "slack"))},
    "line_type": {k: Field(float, None, f"{what} per km on the system base [pu/km]", lo=0.0, required=True, eg=eg)
                  for k, what, eg in (("r_pu_per_km", "series resistance", 1e-4),
                                      ("x_pu_per_km", "series reactance", 1e-3),
                                      ("b_pu_per_km", "total line charging", 1.75e-3))},
}


@functools.cache
def device_keys(kind: str) -> frozenset:
    """The keys a device table of `kind` (DEVICE_KINDS) accepts: the union over its classes of their parameters and
    common keys (a key of another model of the kind is accepted here; the class's own check may refuse it)."""
    from .registry import classes      # here, not at import: the machine models import scipy (0.7 s)

    return frozenset().union(*(c.keys() for c in classes(kind)))


def _fields(kind: str) -> dict:
    keys = device_keys(kind) if kind in DEVICE_KINDS else ALLOWED[kind]
    return {k: Field(object) for k in sorted(keys)} | FIELDS.get(kind, {})


def _check_keys(d: dict, kind: str, path: str, key: str):
    """One table of a case file against its declaration (_fields: ALLOWED or device_keys, FIELDS) by hil/validate.py's
    check_table: a CaseError that is a ValidationError, '<file>: <key>.<name> = <value> is an unknown key (allowed:
    ...); fix: ... (format in docs/grid.md)'."""
    fields = _fields(kind)
    try:
        if not isinstance(d, dict):
            raise not_a_table(key, d, fields, fix="write it as a JSON object (format in docs/grid.md)")
        check_table(d, fields, f"{key}." if key else "", fill=False)
    except ValidationError as e:
        if e.problem == "is an unknown key":
            e.fix += " (format in docs/grid.md)"
        raise e.within(path, cls=error_class(CaseError)) from None


def _check_all(raw: dict, path: str):
    _check_keys(raw, "top", path, "")
    for lst, kind in (("buses", "bus"), ("extra_buses", "bus"), ("branches", "branch"), ("extra_branches", "branch"),
                      ("loads", "load"), ("wind_farms", "wind_farm"), ("generators", "generator")):
        for i, d in enumerate(raw.get(lst, [])):
            _check_keys(d, kind, path, f"{lst}[{i}]")
            if kind == "generator":
                for sub in DEVICE_KINDS:
                    if isinstance(d.get(sub), dict):
                        _check_keys(d[sub], sub, path, f"{lst}[{i}].{sub}")
            if kind == "branch" and "line_type" in d and "length_km" not in d:
                raise missing(f"{lst}[{i}].length_km", _LENGTH).within(path, cls=error_class(CaseError))
    for table, kind in (("line_types", "line_type"), ("machine_types", "machine"), ("exciter_types", "exciter"),
                        ("pss_types", "pss"), ("governor_types", "governor")):
        for name, d in raw.get(table, {}).items():
            _check_keys(d, kind, path, f"{table}.{name}")


def resolve_case_path(name_or_path: str) -> str:
    if name_or_path in BUILTIN:
        return os.path.join(CASE_DIR, name_or_path + ".json")
    if os.path.exists(name_or_path):
        return name_or_path
    raise CaseError(f"case {name_or_path!r}: not a built-in name {BUILTIN} and no such file; "
                    f"give kundur, ieee39 or a path to a JSON case (format in docs/grid.md)")


def _ref(d: dict, raw: dict, key: str, table: str, path: str):
    """Resolve a reference by name into a dict copy (or None)."""
    v = d.get(key)
    if v is None:
        return None
    if isinstance(v, str):
        types = raw.get(table, {})
        if v not in types:
            raise CaseError(f"{path}: generator key {key!r} names {v!r}, not in {table} (have {sorted(types)})")
        return dict(types[v])
    return dict(v)


def load_case(name_or_path: str, wind: bool = True) -> Case:
    """Load a case by built-in name or path. `wind=False` removes the wind farms, their buses and branches."""
    path = resolve_case_path(name_or_path)
    with open(path) as fh:
        try:
            raw = json.load(fh)
        except json.JSONDecodeError as e:
            raise CaseError(f"{path}: invalid JSON: {e}") from e
    if not isinstance(raw, dict):
        raise CaseError(f"{path}: top level must be a JSON object")
    _check_all(raw, path)
    base = float(raw["base_mva"])
    f_hz = float(raw.get("f_hz", 60.0))
    buses, branches, loads, gens = [], [], [], []
    zip_p = tuple(raw.get("load_zip_p", (1.0, 0.0, 0.0)))
    zip_q = tuple(raw.get("load_zip_q", (1.0, 0.0, 0.0)))
    typemap = {1: "pq", 2: "pv", 3: "slack"}
    if "matpower" in raw:
        mp = raw["matpower"]
        for r in mp["bus"]:
            bid = int(r[0])
            buses.append(Bus(id=bid, type=typemap[int(r[1])], vm_pu=r[7], va_deg=r[8], base_kv=r[9], gs_mw=r[4], bs_mvar=r[5]))
            if r[2] != 0 or r[3] != 0:
                loads.append(Load(bus=bid, p_mw=r[2], q_mvar=r[3], zip_p=zip_p, zip_q=zip_q))
        for r in mp["branch"]:
            ratio = r[8] if r[8] != 0 else 1.0
            branches.append(Branch(int(r[0]), int(r[1]), r[2], r[3], r[4], ratio, r[9], bool(r[10]),
                                   kind="transformer" if r[8] != 0 else "line"))
        dyn = raw.get("generators", [])
        for i, r in enumerate(mp["gen"]):
            g = dyn[i] if i < len(dyn) else {}
            gens.append(Generator(name=g.get("name", f"G{int(r[0])}"), bus=int(r[0]), p_mw=r[1], q_mvar=r[2],
                                  vset_pu=r[5], qmax_mvar=r[3], qmin_mvar=r[4],
                                  machine=_ref(g, raw, "machine", "machine_types", path) or {"model": "classical", "h_s": 5.0, "xd1_pu": 0.3},
                                  exciter=_ref(g, raw, "exciter", "exciter_types", path),
                                  governor=_ref(g, raw, "governor", "governor_types", path),
                                  pss=_ref(g, raw, "pss", "pss_types", path),
                                  pss_in_service=bool(g.get("pss_in_service", True)), in_service=bool(r[7])))
    for b in raw.get("buses", []) + raw.get("extra_buses", []):
        t = b.get("type", "pq")
        buses.append(Bus(id=int(b["id"]), type=t, vm_pu=b.get("vm_pu", 1.0), va_deg=b.get("va_deg", 0.0),
                         base_kv=b.get("base_kv", 230.0), gs_mw=b.get("gs_mw", 0.0), bs_mvar=b.get("bs_mvar", 0.0),
                         name=b.get("name", ""), wind=bool(b.get("wind", False))))
    ltypes = raw.get("line_types", {})
    for i, br in enumerate(raw.get("branches", []) + raw.get("extra_branches", [])):
        p = f"{path}: branches[{i}]"
        if "line_type" in br:
            lt = ltypes.get(br["line_type"])
            if lt is None:
                raise CaseError(f"{p}: line_type {br['line_type']!r} not in line_types {sorted(ltypes)}")
            km = float(br["length_km"])
            r, x, bsh = lt["r_pu_per_km"] * km, lt["x_pu_per_km"] * km, lt["b_pu_per_km"] * km
        else:
            scale = base / float(br.get("base_mva", base))   # impedance from own base to system base
            r, x, bsh = br.get("r_pu", 0.0) * scale, br["x_pu"] * scale, br.get("b_pu", 0.0) / scale
        branches.append(Branch(int(br["from"]), int(br["to"]), r, x, bsh, br.get("ratio", 1.0), br.get("shift_deg", 0.0),
                               bool(br.get("in_service", True)), br.get("kind", "line"), bool(br.get("wind", False))))
    for ld in raw.get("loads", []):
        loads.append(Load(bus=int(ld["bus"]), p_mw=ld["p_mw"], q_mvar=ld["q_mvar"],
                          zip_p=tuple(ld.get("zip_p", zip_p)), zip_q=tuple(ld.get("zip_q", zip_q))))
    if "matpower" not in raw:
        for i, g in enumerate(raw.get("generators", [])):
            mach = _ref(g, raw, "machine", "machine_types", f"{path}: generators[{i}]") or {}
            for k in ("h_s", "d_pu"):
                if k in g:
                    mach[k] = g[k]
            gens.append(Generator(name=g.get("name", f"G{g['bus']}"), bus=int(g["bus"]), p_mw=g["p_mw"],
                                  q_mvar=g.get("q_mvar", 0.0), vset_pu=g.get("vset_pu", 1.0),
                                  qmax_mvar=g.get("qmax_mvar", 1e9), qmin_mvar=g.get("qmin_mvar", -1e9), machine=mach,
                                  exciter=_ref(g, raw, "exciter", "exciter_types", path),
                                  governor=_ref(g, raw, "governor", "governor_types", path),
                                  pss=_ref(g, raw, "pss", "pss_types", path),
                                  pss_in_service=bool(g.get("pss_in_service", True)),
                                  in_service=bool(g.get("in_service", True))))
    winds = [WindFarm(bus=int(w["bus"]), p_mw=w["p_mw"], q_mvar=w.get("q_mvar", 0.0), zip=tuple(w.get("zip", (0, 1, 0))))
             for w in raw.get("wind_farms", [])]
    case = Case(name=raw.get("name", os.path.basename(path)), base_mva=base, f_hz=f_hz, buses=buses, branches=branches,
                loads=loads, generators=gens, wind_farms=winds, source=raw.get("source", ""), raw=raw)
    if not wind:
        wbus = {b.id for b in case.buses if b.wind}
        case.buses = [b for b in case.buses if not b.wind]
        case.branches = [br for br in case.branches if not br.wind]
        case.wind_farms = []
        case.loads = [ld for ld in case.loads if ld.bus not in wbus]
    _validate(case, path)
    return case


def _validate(case: Case, path: str):
    ids = case.bus_ids()
    if len(set(ids)) != len(ids):
        raise CaseError(f"{path}: duplicate bus ids")
    s = set(ids)
    for br in case.branches:
        if br.from_bus not in s or br.to_bus not in s:
            raise CaseError(f"{path}: branch {br.from_bus}-{br.to_bus} references an unknown bus")
    for g in case.generators:
        if g.bus not in s:
            raise CaseError(f"{path}: generator {g.name} at unknown bus {g.bus}")
        if g.governor:
            try:
                governor_class(g.governor, f"{path}: generator {g.name}").values(g.governor,
                                                                                 f"{path}: generator {g.name}")
            except ValueError as e:
                raise CaseError(str(e)) from None
    if sum(1 for b in case.buses if b.type == "slack") != 1:
        raise CaseError(f"{path}: need exactly one bus with type 'slack'")


GOVERNOR_CHOICES = ("case", "off")


def with_governors(case: Case, choice: str = "case", where: str = "governors") -> Case:
    """The case with its governors as given ("case"), removed ("off"), or the case's `governor_types` entry `choice`
    put on every generator (e.g. "tgov1_typical" for Kundur, whose Example 12.6 has none). Returns a copy unless
    choice is "case"; an unknown name is a CaseError listing the allowed values."""
    if choice == "case":
        return case
    types = case.raw.get("governor_types", {})
    if choice != "off" and choice not in types:
        raise CaseError(f"{where} = {choice!r}: not 'case', 'off' or a governor_types entry of case {case.name!r} "
                        f"({sorted(types)}); fix: use one of {list(GOVERNOR_CHOICES) + sorted(types)}")
    out = case.copy()
    for g in out.generators:
        g.governor = None if choice == "off" else dict(types[choice])
    return out
