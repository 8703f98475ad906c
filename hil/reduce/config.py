"""Reduction config (TOML), validated once (TOP_FIELDS, SECTION_FIELDS: hil/validate.py's mechanism): unknown keys and
bad values fail with file, key, value, allowed values and a fix.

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

from hil.validate import Field, ValidationError, check_table, error_class, not_a_table

from .partition import ReductionError


def _orders(v) -> str | None:
    orders = v if isinstance(v, list) else [v]
    if not orders or not all(isinstance(o, int) and not isinstance(o, bool) and 1 <= o <= 200 for o in orders):
        return "is not allowed"
    return None


def _band(v) -> str | None:
    ok = isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                     for x in v) and 0 < v[0] < v[1]
    return None if ok else "is not allowed"


def _nonneg(doc: str) -> Field:
    return Field(float, None, doc, lo=0.0)


_BUS_IDS = "list of integer bus ids"


# The declarations of the reduction config's tables (module doc, docs/reduction.md); values are kept as written.
TOP_FIELDS = {
    "case": Field(object, None, "built-in case name or path of a JSON case (relative to this file)", required=True,
                  allowed_text="kundur, ieee39 or the path of a JSON case (format in docs/grid.md)"),
    "name": Field(object, None, "name of the equivalent (default: the file name)"),
    "wind": Field(object, True, "include the case's wind farms (they are in the study area)"),
    "study_area": Field(dict, {}, "the study-area buses (EMT side)"),
    "retained": Field(dict, {}, "extra external buses kept in the TSA equivalent"),
    "coherency": Field(dict, {}, "coherent groups of generators"),
    "fdne": Field(dict, {}, "identification of the FDNE"),
    "tsa": Field(dict, {}, "the TSA equivalent's options"),
}
SECTION_FIELDS = {
    "study_area": {
        "buses": Field(list, None, "study-area bus ids, e.g. [12]; boundary buses follow from the topology",
                       item=int, required=True, allowed_text="a non-empty " + _BUS_IDS),
        "boundary_order": Field(list, None, "FDNE port order (boundary bus ids)", item=int,
                                allowed_text="a " + _BUS_IDS),
    },
    "retained": {"buses": Field(list, [], "external buses kept (faults, monitoring)", item=int,
                                allowed_text="a " + _BUS_IDS)},
    "coherency": {
        "n_groups": Field(int, "auto", "number of coherent groups, or \"auto\" (eigen-gap)", lo=1, choices=("auto",)),
        "max_groups": Field(int, None, "upper bound of \"auto\"", lo=1),
    },
    "fdne": {
        "order": Field(object, [8, 12, 16, 20, 24], "number of poles, or a list: the first meeting the targets is kept",
                       test=_orders, allowed_text="an integer in [1, 200] or a non-empty list of them"),
        "form": Field(str, "direct", "direct: eq. 7, one denominator; sections: parallel form (hil.reduce.vfit)",
                      choices=("direct", "sections")),
        "dt_s": Field(float, 50e-6, "EMT time step [s]", lo=0.0, lo_open=True, hi=1e-3),
        "forgetting": Field(float, 1.0, "RLS forgetting factor gamma (eqs. 29-30), 1 = no forgetting", lo=0.0,
                            lo_open=True, hi=1.0),
        "band_hz": Field(list, [5.0, 2000.0], "error band [low, high] [Hz]", test=_band,
                         allowed_text="[low, high] with 0 < low < high"),
        "vf_iters": Field(int, None, "sections only: pole-relocation passes", lo=1, hi=100),
        "vf_stride": Field(int, None, "sections only: row stride", lo=1, hi=100),
        "distributed_lines": Field(object, True, "exact distributed-parameter lines (false: pi sections)"),
        **{k: _nonneg(doc) for k, doc in (
            ("f_lo_hz", "lowest frequency of the sweep [Hz]"), ("f_hi_hz", "highest frequency of the sweep [Hz]"),
            ("sweep_s", "duration of the identification sweep [s]"), ("amplitude_pu", "sweep amplitude [pu]"),
            ("p0", "initial RLS covariance"), ("prefilter_hz", "corner of the equation-error prefilter [Hz] (0: none)"),
            ("target_60hz", "target relative error at 60 Hz"), ("target_band_rms", "target RMS error in the band"),
            ("r_max", "largest pole radius"), ("passivity_margin", "passivity margin"),
            ("weight_hz", "sections only: weighting corner [Hz]"))},
    },
    "tsa": {
        # the default step of the equivalent's TsaEquivalent (the TSA node passes its own dt_s, nodes/tsa.py, capped
        # at the exchange period): the same upper bound as the node's
        "dt_s": Field(float, 0.001, "TSA integration step [s]; at most 0.02 s, as the TSA node's dt_s: a longer "
                      "phasor step does not resolve the 0.1-2 Hz electromechanical swings", lo=0.0, lo_open=True,
                      hi=0.02),
        "excitation": Field(str, "case", "exciters as the case gives them, or manual (constant field voltage)",
                            choices=("case", "manual")),
        "pss": Field(str, "case", "power-system stabilisers: as the case gives them, on or off",
                     choices=("case", "on", "off")),
        "governors": Field(str, "case", "\"case\", \"off\" or the name of one of the case's governor_types put on "
                           "every machine (e.g. \"tgov1_typical\" for kundur)", test=lambda v: None if isinstance(
                               v, str) and v else "is not allowed",
                           allowed_text="'case', 'off' or the name of a governor_types entry of the case"),
    },
}
ReduceConfigError = error_class(ReductionError)


def check_raw(raw: dict, path: str = "<dict>") -> None:
    """Check a reduction config's tables against TOP_FIELDS and SECTION_FIELDS (ReductionError and ValidationError:
    '<file>: <section>.<key> = <value> ... (allowed: ...); fix: ...')."""
    try:
        if not isinstance(raw, dict):
            raise not_a_table("", raw, TOP_FIELDS)
        check_table(raw, TOP_FIELDS, fill=False)
        for sec, fields in SECTION_FIELDS.items():
            check_table(raw.get(sec, {}), fields, f"{sec}.", fill=False)
        if not raw["study_area"]["buses"]:
            f = SECTION_FIELDS["study_area"]["buses"]
            raise ValidationError(key="study_area.buses", value=[], problem="is empty", allowed=f.allowed(), doc=f.doc,
                                  fix=f.fix())
    except ValidationError as e:
        raise e.within(path, cls=ReduceConfigError) from None


class ReduceConfig:
    def __init__(self, raw: dict, path: str = "<dict>"):
        check_raw(raw, path)
        self.raw = raw
        self.path = path
        self.case = str(raw["case"])
        if self.case not in ("kundur", "ieee39") and not os.path.isabs(self.case):
            cand = os.path.join(os.path.dirname(os.path.abspath(path)), self.case)
            if os.path.exists(cand):
                self.case = cand
        self.name = str(raw.get("name", os.path.splitext(os.path.basename(path))[0]))
        self.wind = bool(raw.get("wind", True))
        sa = raw.get("study_area", {})
        self.study_buses = [int(x) for x in sa["buses"]]            # lists of ints (check_raw)
        self.boundary_order = [int(x) for x in sa["boundary_order"]] if "boundary_order" in sa else None
        self.retained_buses = [int(x) for x in raw.get("retained", {}).get("buses", [])]
        co = raw.get("coherency", {})
        ng = co.get("n_groups", "auto")
        self.n_groups = None if ng == "auto" else ng
        self.max_groups = co.get("max_groups")
        fd = dict(raw.get("fdne", {}))
        order = fd.pop("order", [8, 12, 16, 20, 24])
        self.orders = order if isinstance(order, list) else [order]
        self.distributed_lines = bool(fd.pop("distributed_lines", True))
        if "band_hz" in fd:
            fd["band_hz"] = tuple(float(x) for x in fd["band_hz"])
        self.fdne_options = fd
        ts = raw.get("tsa", {})
        gov = ts.get("governors", "case")
        self.governors = gov
        self.tsa_options = {"dt_s": float(ts.get("dt_s", 0.001)), "excitation": ts.get("excitation", "case"),
                            "pss": ts.get("pss", "case")}
        if gov != "case":
            self.tsa_options["governors"] = gov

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
