"""Reduction config (TOML), validated once: unknown keys and bad values fail with file, key, allowed values and a fix.

    case = "kundur"                  # built-in name or path to a JSON case
    wind = true                      # include the case's wind farms (they are in the study area)
    [study_area]
    buses = [12]                     # study-area buses (EMT side); boundary buses follow from the topology
    boundary_order = [10]            # optional: FDNE port order
    [retained]
    buses = [7, 8]                   # extra external buses kept in the TSA equivalent (faults, monitoring)
    [coherency]
    n_groups = "auto"                # integer, or "auto" (eigen-gap)
    max_groups = 4                   # upper bound for "auto"
    [fdne]
    form = "direct"                  # "direct" (eq. 7, common denominator) or "sections" (parallel form, hil.reduce.vfit)
    order = [12, 16, 20]             # number of poles, or a list: the first meeting the targets is kept
    vf_iters = 12; weight_hz = 300.0; vf_stride = 4   # "sections" only: pole passes, weighting corner, row stride
    dt_s = 50e-6                     # EMT time step
    f_lo_hz = 2.0; f_hi_hz = 3000.0; sweep_s = 2.0; amplitude_pu = 1.0
    forgetting = 1.0                 # RLS forgetting factor gamma (eqs. 29-30), 0 < gamma <= 1
    prefilter_hz = 5.0               # corner of the equation-error weighting prefilter (0 = none)
    band_hz = [5.0, 2000.0]          # error band
    target_60hz = 0.005; target_band_rms = 0.03
    distributed_lines = true         # exact distributed-parameter lines (false: pi sections)
    [tsa]
    dt_s = 0.001; excitation = "case"; pss = "case"
    governors = "case"               # "case" (as the case gives them), "off", or the name of one of the case's
                                     # governor_types put on every machine (e.g. "tgov1_typical" for kundur)
"""
from __future__ import annotations

import os
import tomllib

from .partition import ReductionError

TOP = {"case", "wind", "study_area", "retained", "coherency", "fdne", "tsa", "name"}
SECTIONS = {
    "study_area": {"buses", "boundary_order"},
    "retained": {"buses"},
    "coherency": {"n_groups", "max_groups"},
    "fdne": {"order", "dt_s", "f_lo_hz", "f_hi_hz", "sweep_s", "amplitude_pu", "forgetting", "p0", "prefilter_hz",
             "band_hz", "target_60hz", "target_band_rms", "distributed_lines", "r_max", "passivity_margin", "form",
             "vf_iters", "weight_hz", "vf_stride"},
    "tsa": {"dt_s", "excitation", "pss", "governors"},
}


class ReduceConfig:
    def __init__(self, raw: dict, path: str = "<dict>"):
        self.raw = raw
        self.path = path
        p = path

        def err(key, msg):
            raise ReductionError(f"{p}: {key}: {msg}")

        for k in raw:
            if k not in TOP:
                err(k, f"unknown key; allowed {sorted(TOP)}")
        for s, keys in SECTIONS.items():
            sec = raw.get(s, {})
            if not isinstance(sec, dict):
                err(s, "must be a table")
            for k in sec:
                if k not in keys:
                    err(f"{s}.{k}", f"unknown key; allowed {sorted(keys)}")
        if "case" not in raw:
            err("case", "missing; give a built-in case name (kundur, ieee39) or a path")
        self.case = str(raw["case"])
        if self.case not in ("kundur", "ieee39") and not os.path.isabs(self.case):
            cand = os.path.join(os.path.dirname(os.path.abspath(path)), self.case)
            if os.path.exists(cand):
                self.case = cand
        self.name = str(raw.get("name", os.path.splitext(os.path.basename(path))[0]))
        self.wind = bool(raw.get("wind", True))
        sa = raw.get("study_area", {})
        if "buses" not in sa or not isinstance(sa["buses"], list) or not sa["buses"]:
            err("study_area.buses", "need a non-empty list of bus ids, e.g. [12]")
        self.study_buses = self._ints(sa["buses"], "study_area.buses")
        self.boundary_order = self._ints(sa["boundary_order"], "study_area.boundary_order") if "boundary_order" in sa else None
        self.retained_buses = self._ints(raw.get("retained", {}).get("buses", []), "retained.buses")
        co = raw.get("coherency", {})
        ng = co.get("n_groups", "auto")
        if ng == "auto":
            self.n_groups = None
        elif isinstance(ng, int) and not isinstance(ng, bool) and ng >= 1:
            self.n_groups = ng
        else:
            err("coherency.n_groups", f"{ng!r}: use \"auto\" or an integer >= 1")
        mg = co.get("max_groups")
        if mg is not None and (not isinstance(mg, int) or mg < 1):
            err("coherency.max_groups", f"{mg!r}: use an integer >= 1")
        self.max_groups = mg
        fd = dict(raw.get("fdne", {}))
        order = fd.pop("order", [8, 12, 16, 20, 24])
        orders = order if isinstance(order, list) else [order]
        if not orders or not all(isinstance(o, int) and not isinstance(o, bool) and 1 <= o <= 200 for o in orders):
            err("fdne.order", f"{order!r}: an integer 1..200 or a non-empty list of them")
        self.orders = orders
        self.distributed_lines = bool(fd.pop("distributed_lines", True))
        form = fd.get("form", "direct")
        if form not in ("direct", "sections"):
            err("fdne.form", f"{form!r}: allowed 'direct' (eq. 7, one denominator), 'sections' (parallel form)")
        for k in ("vf_iters", "vf_stride"):
            if k in fd and not (isinstance(fd[k], int) and not isinstance(fd[k], bool) and 1 <= fd[k] <= 100):
                err(f"fdne.{k}", f"{fd[k]!r}: an integer 1..100")
        for k, v in fd.items():
            if k == "form":
                continue
            if k == "band_hz":
                if not (isinstance(v, list) and len(v) == 2 and 0 < v[0] < v[1]):
                    err("fdne.band_hz", f"{v!r}: need [low, high] with 0 < low < high")
                fd[k] = tuple(float(x) for x in v)
            elif not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0:
                err(f"fdne.{k}", f"{v!r}: need a non-negative number")
        if "forgetting" in fd and not (0 < fd["forgetting"] <= 1):
            err("fdne.forgetting", f"{fd['forgetting']!r}: need 0 < gamma <= 1 (1 = no forgetting)")
        if "dt_s" in fd and not (0 < fd["dt_s"] <= 1e-3):
            err("fdne.dt_s", f"{fd['dt_s']!r}: the EMT step, 0 < dt_s <= 1e-3 s")
        self.fdne_options = fd
        ts = raw.get("tsa", {})
        if ts.get("excitation", "case") not in ("case", "manual"):
            err("tsa.excitation", f"{ts['excitation']!r}: allowed 'case', 'manual'")
        if ts.get("pss", "case") not in ("case", "on", "off"):
            err("tsa.pss", f"{ts['pss']!r}: allowed 'case', 'on', 'off'")
        gov = ts.get("governors", "case")
        if not isinstance(gov, str) or not gov:
            err("tsa.governors", f"{gov!r}: allowed 'case', 'off' or the name of a governor_types entry of the case "
                                 f"(e.g. \"tgov1_typical\" for kundur)")
        self.governors = gov
        self.tsa_options = {"dt_s": float(ts.get("dt_s", 0.001)), "excitation": ts.get("excitation", "case"),
                            "pss": ts.get("pss", "case")}
        if gov != "case":
            self.tsa_options["governors"] = gov

    def _ints(self, v, key):
        if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            raise ReductionError(f"{self.path}: {key}: {v!r}: need a list of integer bus ids")
        return [int(x) for x in v]

    @classmethod
    def load(cls, path: str) -> "ReduceConfig":
        try:
            with open(path, "rb") as fh:
                raw = tomllib.load(fh)
        except OSError as e:
            raise ReductionError(f"{path}: cannot read ({e})") from e
        except tomllib.TOMLDecodeError as e:
            raise ReductionError(f"{path}: invalid TOML ({e})") from e
        return cls(raw, path)


def case_governors(case, cfg: "ReduceConfig"):
    """The case with the governors of [tsa] governors (hil.grid.case.with_governors); ReductionError naming the file
    and key on an unknown name."""
    from hil.grid.case import CaseError, with_governors

    try:
        return with_governors(case, cfg.governors, f"{cfg.path}: tsa.governors")
    except CaseError as e:
        raise ReductionError(str(e)) from None


def declared(reduce_config: str = "", equivalent: str = "") -> dict:
    """What the equivalent of a reduction config (or of an equivalent file) has at its boundary, without building it:
    the TOML and the case's topology only (milliseconds), or the file's metadata. For config checks of the nodes.

    Returns {"where": what it was read from, "case": name, "buses": the case's bus ids (None for a file),
    "base_kv": {bus: kV}, "study": study-area buses, "boundary": boundary buses (FDNE port order), "retained": the
    buses a TSA event may name (extra retained buses; for a file every retained non-boundary bus),
    "fdne_dt_s": [dt of each FDNE]}. Raises ReductionError (a ValueError) naming the file, the key and a fix."""
    if equivalent:
        from .equivalent import Equivalent

        eq = Equivalent.load(equivalent)
        nb = len(eq.boundary)
        return {"where": f"equivalent = {equivalent!r}", "case": eq.meta["case"], "buses": None, "base_kv": {},
                "study": list(eq.meta["study_area"]), "boundary": list(eq.boundary), "retained": eq.retained[nb:],
                "fdne_dt_s": [f.dt_s for f in eq.fdnes]}
    from hil.grid.case import BUILTIN, CaseError, load_case

    from .partition import partition

    cfg = ReduceConfig.load(reduce_config)
    if cfg.case not in BUILTIN and not os.path.exists(cfg.case):
        raise ReductionError(f"{reduce_config}: case = {cfg.raw['case']!r}: not a built-in case {BUILTIN} and no such "
                             f"file (relative paths: to the folder of {reduce_config}, else to the working directory); "
                             f"fix: set case to kundur, ieee39 or the path of a JSON case (format in docs/grid.md)")
    try:
        case = load_case(cfg.case, wind=cfg.wind)
    except CaseError as e:
        raise ReductionError(f"{reduce_config}: case = {cfg.raw['case']!r}: {e}") from None
    case_governors(case, cfg)
    try:
        part = partition(case, cfg.study_buses, cfg.retained_buses, cfg.boundary_order)
    except ReductionError as e:
        raise ReductionError(f"{reduce_config}: {e}") from None
    return {"where": f"reduce_config = {reduce_config!r}", "case": case.name, "buses": case.bus_ids(),
            "base_kv": {b.id: float(b.base_kv) for b in case.buses}, "study": part.study,
            "boundary": part.boundary, "retained": part.retained,
            "fdne_dt_s": [float(cfg.fdne_options.get("dt_s", 50e-6))]}
