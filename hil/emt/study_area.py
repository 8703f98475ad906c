"""`StudyArea`: the EMT study area built from a plain dict, advanced one exchange interval per call.

Topology per turbine: DFIG (LV bus) -> transformer chain -> PCC bus -> connection R + jX -> boundary bus.
Boundary buses carry the external-network equivalent: Thevenin (EMF behind R + jX, default) or FDNE
(paper eq. 7) plus the Norton current phasor from the TSA node. Optional loads, lines, transformers, fault switches
and fixed power injections (`sources`: a three-phase current source whose phasor is set each exchange from the bus
voltage phasor so that the injected S = P + jQ is constant, the TSA's constant-power load with negative P).
Sign convention (DESIGN 2): i_b = y_ext * v_b + I_N is the current from the study area *into* the external
network; phasors are RMS, phase-a, referred to the synchronous frame w0 t (t = 0 at the end of warm-up).
"""
from __future__ import annotations

import cmath
import copy
import math

import numpy as np

from hil.validate import Field, ValidationError, check_items, check_table, not_a_table

from . import kernel as K
from .dfig import DEFAULTS as DFIG_DEFAULTS
from .dfig import DfigTurbine
from .network import Network
from .solver import Port, Simulator

# The declarations of the study-area tables (docs/emt.md), checked by check_config (hil/validate.py's mechanism).
STUDY_AREA = {
    "name": Field(str, None, "study-area name"),
    "dt_s": Field(float, 50e-6, "EMT time step [s]", lo=1e-8, hi=1e-3),
    "f0_hz": Field(float, 60.0, "nominal frequency [Hz]", lo=1.0, hi=1000.0),
    "exchange_steps": Field(int, 20, "EMT steps per exchange (the EMT node sets it from run.exchange_period_s)",
                            lo=1, whole=True),
    "s_base_mva": Field(float, 100.0, "per-unit power base [MVA]", lo=1e-3, hi=1e6),
    "warmup_s": Field(float, 0.1, "initialisation run before t = 0 [s]", lo=0.0, hi=60.0),
    "initialise": Field(str, "phasor", "phasor: phasor steady state and warm-up; flat: zero state (passive study "
                        "areas only)", choices=("phasor", "flat")),
    "fdne_max_order": Field(int, 8, "largest FDNE order the EMT kernel takes", lo=1, hi=200),
    "boundaries": Field(list, [], "boundary buses: the external equivalent's ports", item=dict),
    "turbines": Field(list, [], "DFIG turbines (aggregated farms)", item=dict),
    "loads": Field(list, [], "constant-impedance loads", item=dict),
    "faults": Field(list, [], "fault switches", item=dict),
    "lines": Field(list, [], "pi-section lines", item=dict),
    "transformers": Field(list, [], "stand-alone transformers", item=dict),
    "meters": Field(list, [], "buses whose voltage phasor is reported (PCC buses always)", item=str),
    "sources": Field(list, [], "fixed power injections (constant P + jQ)", item=dict),
}
BOUNDARY = {
    "name": Field(str, None, "boundary bus name", required=True),
    "kv": Field(float, None, "line-to-line voltage [kV]", lo=0.0, lo_open=True, required=True, eg=230.0),
    "equivalent": Field(str, "thevenin", "external network model at this bus", choices=("thevenin", "fdne")),
    "thevenin": Field(dict, {}, "Thevenin stand-in {e_pu, e_deg, r_pu, x_pu} (pu on s_base at kv)"),
    "fdne": Field(dict, {}, "FDNE {a, b, b0, units, b_mutual, b0_mutual} (paper eq. 7)"),
    "i_norton_pu": Field(object, 0.0, "initial Norton current [pu]: [re, im] or a number"),
}
THEVENIN = {
    "e_pu": Field(float, 1.0, "EMF magnitude [pu]"),
    "e_deg": Field(float, 0.0, "EMF angle [deg]"),
    "r_pu": Field(float, 0.0, "resistance [pu on s_base at kv]", lo=0.0),
    "x_pu": Field(float, 0.05, "reactance [pu on s_base at kv]", lo=0.0, lo_open=True),
}
FDNE = {
    "a": Field(object, [], "denominator coefficients (direct form; parallel form: one row per section)"),
    "b": Field(object, [], "numerator coefficients [pu or S]"),
    "b0": Field(object, 0.0, "direct term [pu or S] (parallel form: one per section)"),
    "units": Field(str, "pu", "pu: system base at the boundary kV; S: siemens", choices=("pu", "S")),
    "b_mutual": Field(dict, {}, "mutual numerators {other FDNE boundary: [...]}"),
    "b0_mutual": Field(dict, {}, "mutual direct terms {other FDNE boundary: x}"),
}
TURBINE = {
    "name": Field(str, None, "turbine name (the <wtg> of key expressions)", required=True),
    "boundary": Field(str, None, "boundary bus it connects to", required=True),
    "pcc_bus": Field(str, None, "PCC bus name (default <name>.pcc)"),
    "pcc_kv": Field(float, None, "line-to-line voltage of the PCC [kV] (default: the boundary's kv)", lo=1e-3,
                    hi=2000.0, eg=230.0),
    "connection": Field(dict, {}, "PCC to boundary {r_pu, x_pu} (pu on s_base at pcc_kv)"),
    "transformers": Field(list, None, "transformer chain from the 0.69 kV machine bus to the PCC", item=dict,
                          required=True),
    "wind_mps": Field(float, 10.0, "initial wind [m/s]", lo=0.0, hi=100.0),
    "pitch_deg": Field(float, 0.0, "initial pitch [deg]", lo=-5.0, hi=90.0),
    "dfig": Field(dict, {}, "overrides of hil.emt.dfig.DEFAULTS (n_units, q_mode, ...)"),
}
CONNECTION = {
    "r_pu": Field(float, 0.0, "resistance [pu on s_base at pcc_kv]", lo=0.0),
    "x_pu": Field(float, 0.05, "reactance [pu on s_base at pcc_kv] (reported as the turbine's x_pu)", lo=0.0,
                  lo_open=True),
}
_XFMR = {
    "name": Field(str, None, "transformer name"),
    "s_mva": Field(float, None, "rating [MVA]", required=True),
    "v1_kv": Field(float, None, "primary line-to-line voltage [kV]", required=True),
    "v2_kv": Field(float, None, "secondary line-to-line voltage [kV]", required=True),
    "r_pu": Field(float, 0.0, "resistance [pu on its rating]"),
    "x_pu": Field(float, None, "leakage reactance [pu on its rating]", required=True),
    "conn": Field(str, "YgYg", "winding connection: YgYg, DYg (delta primary), YgD, ..."),
}
TURBINE_TRANSFORMER = dict(_XFMR)
TRANSFORMER = {**_XFMR, "from": Field(str, None, "primary bus", required=True),
               "to": Field(str, None, "secondary bus", required=True)}
LINE = {
    "name": Field(str, "line", "line name"),
    "from": Field(str, None, "from bus", required=True),
    "to": Field(str, None, "to bus", required=True),
    "length_km": Field(float, None, "length [km]", required=True),
    "r1_ohm_km": Field(float, None, "positive-sequence resistance [ohm/km]", required=True),
    "x1_ohm_km": Field(float, None, "positive-sequence reactance at f0 [ohm/km]", required=True),
    "b1_us_km": Field(float, 0.0, "positive-sequence susceptance at f0 [uS/km]"),
    "r0_ohm_km": Field(float, None, "zero-sequence resistance [ohm/km] (default r1_ohm_km)"),
    "x0_ohm_km": Field(float, None, "zero-sequence reactance [ohm/km] (default x1_ohm_km)"),
    "b0_us_km": Field(float, None, "zero-sequence susceptance [uS/km] (default b1_us_km)"),
    "sections": Field(int, 1, "pi sections", lo=1),
    "exact_at_f0": Field(bool, False, "sections corrected to the exact distributed line at f0"),
}
LOAD = {
    "name": Field(str, "load", "load name"),
    "bus": Field(str, None, "bus", required=True),
    "p_mw": Field(float, None, "active power at the bus rated voltage [MW]", required=True),
    "q_mvar": Field(float, 0.0, "reactive power at the bus rated voltage [Mvar]"),
}
SOURCE = {
    "name": Field(str, None, "source name (default src<i>)"),
    "bus": Field(str, None, "bus", required=True),
    "p_mw": Field(float, 0.0, "injected active power [MW]"),
    "q_mvar": Field(float, 0.0, "injected reactive power [Mvar]"),
    "v_brk_pu": Field(float, 0.7, "below this voltage the injection fades to constant impedance [pu]", lo=0.0,
                      hi=1.5, lo_open=True),
}
FAULT = {
    "name": Field(str, None, "fault name (events and set_fault name it)", required=True),
    "bus": Field(str, None, "faulted bus", required=True),
    "kind": Field(str, "3ph", "three-phase or single-phase to ground", choices=("3ph", "1ph")),
    "phase": Field(str, "a", "the phase of a 1ph fault", choices=("a", "b", "c")),
    "r_ohm": Field(float, 0.01, "fault resistance [ohm]", lo=0.0),
    "t_on_s": Field(float, None, "close at this time [s] (none: only by schedule_fault / set_fault)", nullable=True),
    "t_off_s": Field(float, None, "clear at this time [s] (none: not cleared)", nullable=True),
    "switch": Field(str, "resistive", "switch model", choices=("resistive", "ideal")),
}
DFIG = {**{k: Field(object, v, "hil.emt.dfig.DEFAULTS (docs/emt.md)") for k, v in DFIG_DEFAULTS.items()},
        "wind_mps": Field(object, None, "accepted, not used (the turbine's wind_mps is)"),
        "pitch_deg": Field(object, None, "accepted, not used (the turbine's pitch_deg is)")}
ELEMENTS = {"boundaries": BOUNDARY, "turbines": TURBINE, "loads": LOAD, "faults": FAULT, "lines": LINE,
            "transformers": TRANSFORMER, "sources": SOURCE}
INPUT_KEYS = {"i_norton_pu", "e_thevenin_pu", "pitch_cmd_deg", "wind_mps", "q_ref_mvar", "v_ref_pu"}

EXAMPLE_CONFIG = {
    "name": "single-turbine",
    "dt_s": 50e-6, "f0_hz": 60.0, "exchange_steps": 20, "s_base_mva": 100.0, "warmup_s": 0.1,
    "boundaries": [{"name": "B1", "kv": 230.0, "equivalent": "thevenin",
                    "thevenin": {"e_pu": 1.0, "e_deg": 0.0, "r_pu": 0.002, "x_pu": 0.02},
                    "i_norton_pu": [0.0, 0.0]}],
    "turbines": [{"name": "WT1", "boundary": "B1", "pcc_bus": "PCC1", "pcc_kv": 230.0,
                  "connection": {"r_pu": 0.002, "x_pu": 0.05},
                  "transformers": [{"s_mva": 250.0, "v1_kv": 0.69, "v2_kv": 34.5, "r_pu": 0.005, "x_pu": 0.06,
                                    "conn": "DYg"},
                                   {"s_mva": 250.0, "v1_kv": 34.5, "v2_kv": 230.0, "r_pu": 0.003, "x_pu": 0.08,
                                    "conn": "DYg"}],
                  "wind_mps": 10.0, "pitch_deg": 0.0, "dfig": {}}],
    "loads": [],
    "faults": [{"name": "F_PCC1", "bus": "PCC1", "kind": "3ph", "r_ohm": 0.5, "t_on_s": None, "t_off_s": None}],
}


def _ieee39_example() -> dict:
    """Two aggregated 200 MW DFIG farms at IEEE 39 buses 17 and 26 (345 kV), each its own boundary bus."""
    c = copy.deepcopy(EXAMPLE_CONFIG)
    b, t = c["boundaries"][0], c["turbines"][0]
    c["name"] = "ieee39-wind-17-26"
    c["boundaries"], c["turbines"], c["faults"] = [], [], []
    for bus, wind in (("17", 10.0), ("26", 11.0)):
        bb = copy.deepcopy(b)
        bb.update({"name": f"B{bus}", "kv": 345.0})
        tt = copy.deepcopy(t)
        tt.update({"name": f"WTG{bus}", "boundary": f"B{bus}", "pcc_bus": f"PCC{bus}", "pcc_kv": 345.0,
                   "wind_mps": wind})
        tt["transformers"][1]["v2_kv"] = 345.0
        c["boundaries"].append(bb)
        c["turbines"].append(tt)
        c["faults"].append({"name": f"F_PCC{bus}", "bus": f"PCC{bus}", "kind": "3ph", "r_ohm": 0.5,
                            "t_on_s": None, "t_off_s": None})
    return c


def _cplx(v) -> complex:
    if isinstance(v, (list, tuple)):
        return complex(v[0], v[1])
    return complex(v)


def check_config(config: dict) -> list[str]:
    """Check a StudyArea config before anything is built (no network, no numerics): every element table against
    its declaration (STUDY_AREA, BOUNDARY, THEVENIN, FDNE, TURBINE, CONNECTION, TURBINE_TRANSFORMER, DFIG,
    TRANSFORMER, LINE, LOAD, SOURCE, FAULT), names, the references between items and the buses they name. Returns
    the study area's bus names; raises ValidationError with the key relative to the config (e.g. faults[0].bus).

    Buses (as StudyArea creates them): the boundaries; per turbine its `<name>.lv` bus, the `<name>.x<i>` buses
    between its transformers and its pcc_bus (default `<name>.pcc`); both ends of stand-alone transformers and of
    lines. Loads, sources, faults and meters must name one of them."""
    if not isinstance(config, dict):
        raise not_a_table("study_area", config, STUDY_AREA, fix="see docs/emt.md")
    check_table(config, STUDY_AREA, fill=False)
    tables = {key: check_items(config.get(key, []), fields, key, fill=False) for key, fields in ELEMENTS.items()}
    for i, b in enumerate(tables["boundaries"]):
        check_table(b.get("thevenin", {}), THEVENIN, f"boundaries[{i}].thevenin.", fill=False)
        check_table(b.get("fdne", {}), FDNE, f"boundaries[{i}].fdne.", fill=False)
    for i, t in enumerate(tables["turbines"]):
        check_table(t.get("connection", {}), CONNECTION, f"turbines[{i}].connection.", fill=False)
        check_items(t["transformers"], TURBINE_TRANSFORMER, f"turbines[{i}].transformers", fill=False)
        check_table(t.get("dfig", {}), DFIG, f"turbines[{i}].dfig.", fill=False)

    def name(x, key, taken):
        n = x["name"]
        if not n or n in taken:
            raise ValidationError(key=f"{key}.name", value=n, problem="is used twice" if n in taken else "is empty",
                                  allowed="a name of its own", fix="give every item its own name")
        taken.append(n)
        return n

    buses: list[str] = []

    def add(b, key):
        if not isinstance(b, str) or not b:
            raise ValidationError(key=key, value=b, problem="is not a bus name", allowed="a non-empty string",
                                  fix="set {key} to a bus name, e.g. \"PCC\"")
        if b not in buses:
            buses.append(b)

    def known(b, key):
        if b not in buses:
            raise ValidationError(key=key, value=b, problem="is not a bus of the study area",
                                  allowed="buses " + ", ".join(buses),
                                  fix="use one of them, or add the bus (a turbine's pcc_bus, a transformer's or a "
                                      "line's from/to)")

    bnames: list[str] = []
    if not tables["boundaries"]:
        raise ValidationError(key="boundaries", value=[], problem="is empty",
                              allowed="at least one boundary bus (the external equivalent's port)",
                              fix="add one, e.g. boundaries = [{name = \"B10\", kv = 230.0, equivalent = \"fdne\"}]")
    for i, b in enumerate(tables["boundaries"]):
        add(name(b, f"boundaries[{i}]", bnames), f"boundaries[{i}].name")
    tnames: list[str] = []
    for i, t in enumerate(tables["turbines"]):
        n = name(t, f"turbines[{i}]", tnames)
        if t["boundary"] not in bnames:
            raise ValidationError(key=f"turbines[{i}].boundary", value=t["boundary"],
                                  problem="is not a boundary of the study area", allowed="boundaries "
                                  + ", ".join(bnames), fix="set {key} to one of them")
        xfs = t["transformers"]
        if not xfs:
            raise ValidationError(key=f"turbines[{i}].transformers", value=xfs, problem="is empty",
                                  allowed="at least one transformer (0.69 kV -> PCC)",
                                  fix="e.g. {key} = [{s_mva = 250.0, v1_kv = 0.69, v2_kv = 230.0, x_pu = 0.12}]")
        add(f"{n}.lv", f"turbines[{i}].name")
        for j in range(1, len(xfs)):
            add(f"{n}.x{j}", f"turbines[{i}].name")
        add(t.get("pcc_bus", f"{n}.pcc"), f"turbines[{i}].pcc_bus")
    for key in ("transformers", "lines"):
        for i, x in enumerate(tables[key]):
            add(x["from"], f"{key}[{i}].from")
            add(x["to"], f"{key}[{i}].to")
    for key in ("loads", "sources"):
        for i, x in enumerate(tables[key]):
            known(x["bus"], f"{key}[{i}].bus")
    fnames: list[str] = []
    for i, f in enumerate(tables["faults"]):
        name(f, f"faults[{i}]", fnames)
        known(f["bus"], f"faults[{i}].bus")
    for i, m in enumerate(config.get("meters", [])):
        known(m, f"meters[{i}]")
    if config.get("initialise", "phasor") == "flat" and (tables["turbines"] or tables["sources"]):
        raise ValidationError(key="initialise", value="flat", problem="is for passive study areas (no turbines, no "
                              "sources)", allowed="'phasor' with turbines or sources",
                              fix="remove {key} (phasor steady state) or the turbines and sources")
    return buses


class StudyArea:
    """EMT study area (see module doc). `advance_exchange(inputs)` advances exchange_steps steps of dt_s."""

    def __init__(self, config: dict):
        cfg = copy.deepcopy(config)
        self.validate(cfg)
        self.cfg = cfg
        self._convert_units(cfg)
        self.net = Network(self.dt_s, self.f0_hz)
        self.bus_kv: dict[str, float] = {}
        meters: list[str] = []          # metered buses: PCCs, source buses, then the config's meters
        ports = self._build_boundaries(cfg.get("boundaries", []))
        self._build_turbines(cfg.get("turbines", []), meters)
        self._build_transformers(cfg.get("transformers", []))
        self._build_lines(cfg.get("lines", []))
        self._build_loads(cfg.get("loads", []))
        self._build_sources(cfg.get("sources", []), meters)
        self._build_faults(cfg.get("faults", []))
        self._build_meters(cfg.get("meters", []), meters)
        self.sim = Simulator(self.net, ports, meters, self.turbines, cfg.get("fdne_max_order", 8))
        self._initialise_state(cfg)

    # ------------------------------------------------------------- validate
    @staticmethod
    def validate(cfg: dict) -> None:
        """Every table, name and reference (check_config, the common mechanism); errors say 'study area: <key> ...'."""
        try:
            check_config(cfg)
        except ValidationError as e:
            raise e.within(source="study area") from None

    # -------------------------------------------------------- convert units
    def _convert_units(self, cfg: dict) -> None:
        """Time, frequency and the power base in SI (bus bases: _bases)."""
        self.dt_s = float(cfg.get("dt_s", 50e-6))
        self.f0_hz = float(cfg.get("f0_hz", 60.0))
        self.exchange_steps = int(cfg.get("exchange_steps", 20))
        self.s_base_va = float(cfg.get("s_base_mva", 100.0)) * 1e6
        self.w0 = 2 * math.pi * self.f0_hz

    def _bases(self, kv: float) -> tuple[float, float, float]:
        """Impedance [ohm], current [A] and phase-voltage [V] bases of a bus of line-to-line kv on s_base."""
        return ((kv * 1e3) ** 2 / self.s_base_va, self.s_base_va / (math.sqrt(3) * kv * 1e3),
                kv * 1e3 / math.sqrt(3))

    # ------------------------------------------------------- build elements
    def _build_boundaries(self, bnds: list[dict]) -> list[Port]:
        """The boundary ports (Thevenin or FDNE, and the Norton current), with their mutual FDNE terms."""
        self.boundaries = []
        ports = []
        for b in bnds:
            name, kv = b["name"], float(b["kv"])
            self.bus_kv[name] = kv
            zb, ib, vb = self._bases(kv)
            mode = b.get("equivalent", "thevenin")
            th = {"e_pu": 1.0, "e_deg": 0.0, "r_pu": 0.0, "x_pu": 0.05, **b.get("thevenin", {})}
            fd = {"a": [], "b": [], "b0": 0.0, "units": "pu", **b.get("fdne", {})}
            fa, fb, fb0 = self._fdne_si(fd, zb)
            e = th["e_pu"] * np.exp(1j * math.radians(th["e_deg"])) * vb
            iN = _cplx(b.get("i_norton_pu", 0.0)) * ib
            ports.append(Port(name, mode, th["r_pu"] * zb, th["x_pu"] * zb / self.w0, e, fa, fb, fb0, iN))
            self.boundaries.append({"name": name, "kv": kv, "zb": zb, "ib": ib, "vb": vb, "mode": mode})
        self.boundary_index = {b["name"]: i for i, b in enumerate(self.boundaries)}
        self._thevenin_names = {b["name"] for b in self.boundaries if b["mode"] == "thevenin"}
        for i, b in enumerate(bnds):
            if self.boundaries[i]["mode"] == "fdne":
                ports[i].b_mutual, ports[i].b0_mutual = self._fdne_mutual_si(i, b.get("fdne", {}))
        return ports

    def _build_turbines(self, turbines: list[dict], meters: list[str]) -> None:
        """Per turbine: the transformer chain from its LV bus to the PCC, the connection to its boundary, the DFIG."""
        net = self.net
        self.turbines: list[DfigTurbine] = []
        self.turbine_info = []
        for t in turbines:
            name = t["name"]
            bnd = t["boundary"]
            pcc = t.get("pcc_bus", f"{name}.pcc")
            pcc_kv = float(t.get("pcc_kv", self.bus_kv[bnd]))
            self.bus_kv[pcc] = pcc_kv
            dcfg = dict(t.get("dfig", {}))
            lv = f"{name}.lv"
            prev = lv
            xfs = t.get("transformers", [])
            self.bus_kv[lv] = dcfg.get("v_kv", 0.69)
            for i, x in enumerate(xfs):
                nxt = pcc if i == len(xfs) - 1 else f"{name}.x{i + 1}"
                net.add_transformer(prev, nxt, x["s_mva"], x["v1_kv"], x["v2_kv"], x.get("r_pu", 0.0),
                                    x["x_pu"], x.get("conn", "YgYg"), name=f"{name}.xf{i}")
                self.bus_kv[nxt] = x["v2_kv"]
                prev = nxt
            con = {"r_pu": 0.0, "x_pu": 0.05, **t.get("connection", {})}
            zb_pcc = (pcc_kv * 1e3) ** 2 / self.s_base_va
            net.add_rl3(pcc, bnd, con["r_pu"] * zb_pcc, con["x_pu"] * zb_pcc / self.w0, name=f"{name}.conn")
            wt = DfigTurbine(name, dcfg, lv, pcc, pcc_kv, self.f0_hz)
            self.turbines.append(wt)
            if pcc not in meters:
                meters.append(pcc)
            self.turbine_info.append({"name": name, "boundary": bnd, "pcc": pcc, "x_pu": con["x_pu"],
                                      "wind": float(t.get("wind_mps", 10.0)), "pitch": float(t.get("pitch_deg", 0.0)),
                                      "q_ref_pu": wt.cfg["q_ref_mvar"] * 1e6 / wt.s_va})
        self.turbine_index = {t["name"]: i for i, t in enumerate(self.turbine_info)}

    def _build_transformers(self, xfs: list[dict]) -> None:
        for i, x in enumerate(xfs):
            self.net.add_transformer(x["from"], x["to"], x["s_mva"], x["v1_kv"], x["v2_kv"], x.get("r_pu", 0.0),
                                     x["x_pu"], x.get("conn", "YgYg"), name=x.get("name", f"xf{i}"))
            self.bus_kv.setdefault(x["from"], x["v1_kv"])
            self.bus_kv.setdefault(x["to"], x["v2_kv"])

    def _build_lines(self, lines: list[dict]) -> None:
        """Pi-section lines; per-km data to SI at f0 (L = X / w0, C = B / w0)."""
        w = self.w0
        for ln in lines:
            r1, x1, b1 = ln["r1_ohm_km"], ln["x1_ohm_km"], ln.get("b1_us_km", 0.0)
            self.net.add_pi_line(ln["from"], ln["to"], ln["length_km"], r1, x1 / w, max(b1, 1e-9) * 1e-6 / w,
                                 ln.get("r0_ohm_km", r1), ln.get("x0_ohm_km", x1) / w,
                                 max(ln.get("b0_us_km", b1), 1e-9) * 1e-6 / w, ln.get("sections", 1),
                                 ln.get("exact_at_f0", False), name=ln.get("name", "line"))
            kv = self.bus_kv.get(ln["from"], self.bus_kv.get(ln["to"]))
            self.bus_kv.setdefault(ln["from"], kv)
            self.bus_kv.setdefault(ln["to"], kv)

    def _bus_kv_of(self, key: str, bus: str) -> float:
        kv = self.bus_kv.get(bus)
        if kv is None:        # a bus between lines only: no voltage level
            raise ValidationError(source="study area", key=key, value=bus, problem="has no voltage level (a bus "
                                  "between lines only)", allowed="buses " + ", ".join(
                                      b for b, v in self.bus_kv.items() if v is not None),
                                  fix="connect the bus to a transformer, a turbine or a boundary")
        return kv

    def _build_loads(self, loads: list[dict]) -> None:
        """Constant-impedance loads: P + jQ at the bus rated voltage."""
        for i, ld in enumerate(loads):
            kv = self._bus_kv_of(f"loads[{i}].bus", ld["bus"])
            self.net.add_shunt_rlc3(ld["bus"], ld["p_mw"] * 1e6, ld.get("q_mvar", 0.0) * 1e6, kv * 1e3,
                                    name=ld.get("name", "load"))

    def _build_sources(self, sources: list[dict], meters: list[str]) -> None:
        """Fixed power injections (constant P + jQ into the bus; phasor from the bus voltage each exchange)."""
        self.sources = []
        for i, sc in enumerate(sources):
            sname = sc.get("name", f"src{i}")
            kv = self._bus_kv_of(f"sources[{i}].bus", sc["bus"])
            p_mw, q_mvar = float(sc.get("p_mw", 0.0)), float(sc.get("q_mvar", 0.0))
            v_brk = float(sc.get("v_brk_pu", 0.7))
            self.sources.append({"name": sname, "bus": sc["bus"], "s_pu": complex(p_mw, q_mvar) * 1e6 / self.s_base_va,
                                 "v_brk": v_brk, "vb": kv * 1e3 / math.sqrt(3),
                                 "ib": self.s_base_va / (math.sqrt(3) * kv * 1e3),
                                 "inj": self.net.add_injection3(sc["bus"])})
            if sc["bus"] not in meters:
                meters.append(sc["bus"])

    def _build_faults(self, faults: list[dict]) -> None:
        """One open switch per faulted phase, from the bus to ground."""
        self.faults = {}
        for f in faults:
            kind = f.get("kind", "3ph")
            nodes = self.net.bus(f["bus"])
            phases = [0, 1, 2] if kind == "3ph" else ["abc".index(f.get("phase", "a"))]
            sws = [self.net.add_switch(nodes[p], -1, kind=f.get("switch", "resistive"),
                                       r_on_ohm=max(f.get("r_ohm", 0.01), 1e-6), closed=False, name=f["name"])
                   for p in phases]
            self.faults[f["name"]] = sws

    def _build_meters(self, names: list[str], meters: list[str]) -> None:
        for bname in names:
            if bname not in meters:
                meters.append(bname)

    # ----------------------------------------------------------- initialise
    def _initialise_state(self, cfg: dict) -> None:
        """Meter indices, scheduled faults, then the phasor steady state and warm-up (or a flat start)."""
        self._meter_vb = [self.bus_kv[b] * 1e3 / math.sqrt(3) for b in self.sim.meters]
        for info in self.turbine_info:
            info["meter"] = self.sim.meters.index(info["pcc"])
            info["pcc_vb"] = self.bus_kv[info["pcc"]] * 1e3 / math.sqrt(3)
            info["bidx"] = self.boundary_index[info["boundary"]]
            info["bnd_vb"] = self.boundaries[info["bidx"]]["vb"]
        for src in self.sources:
            src["meter"] = 2 * len(self.boundaries) + self.sim.meters.index(src["bus"])
        for f in cfg.get("faults", []):
            if f.get("t_on_s") is not None:
                self.schedule_fault(f["name"], f["t_on_s"], f.get("t_off_s"))
        self.exchange_count = 0
        if cfg.get("initialise", "phasor") == "phasor":
            self._initialise(float(cfg.get("warmup_s", 0.1)))
        else:
            self.init_phasors = None

    # ---------------------------------------------------------------- helpers
    def _fdne_si(self, fd: dict, zb: float):
        units = fd.get("units", "pu")
        if units not in ("pu", "S"):
            raise ValueError(f"fdne units={units!r}; allowed 'pu' (system base at the boundary kV), 'S'")
        sc = 1.0 / zb if units == "pu" else 1.0
        b0 = fd.get("b0", 0.0)
        try:
            a = np.asarray(fd.get("a", []), dtype=float)
            b = np.asarray(fd.get("b", []), dtype=float) * sc
            b0 = np.asarray(b0, dtype=float) * sc
        except (TypeError, ValueError) as e:
            raise ValueError(f"fdne a/b/b0 must be numbers or lists of numbers ({e})") from None
        if b0.ndim == 0:        # direct form: a (n,), b (n,), b0 scalar
            return a.reshape(-1), b.reshape(-1), float(b0)
        S = b0.size             # parallel form: a (S, M), b (S, M), b0 (S,)
        if a.ndim != 2 or a.shape[0] != S or b.ndim != 2 or b.shape[0] != S:
            raise ValueError(f"fdne parallel form: a {a.shape}, b {b.shape}, b0 {b0.shape}; need a (S, M), "
                             f"b (S, M), b0 (S,)")
        return a, b, b0

    def _fdne_mutual_si(self, i: int, fd: dict):
        """Mutual FDNE terms of row i: {'b_mutual': {port: [...]}, 'b0_mutual': {port: x}} -> SI by index.
        pu scaling of a mutual term: I_base(row port) / V_base(column port)."""
        sc_units = fd.get("units", "pu")
        bm, b0m = {}, {}
        for key, dst in (("b_mutual", bm), ("b0_mutual", b0m)):
            for name, val in fd.get(key, {}).items():
                if name not in self.boundary_index or self.boundaries[self.boundary_index[name]]["mode"] != "fdne":
                    raise ValueError(f"fdne {key}: port {name!r}; allowed FDNE boundaries "
                                     f"{sorted(b['name'] for b in self.boundaries if b['mode'] == 'fdne')}")
                q = self.boundary_index[name]
                sc = self.boundaries[i]["ib"] / self.boundaries[q]["vb"] if sc_units == "pu" else 1.0
                v = np.asarray(val, dtype=float) * sc
                dst[q] = v if key == "b_mutual" or v.ndim else float(v)
        return bm, b0m

    @staticmethod
    def source_current_pu(src: dict, v_pu: complex) -> complex:
        """Current phasor (pu, into the bus) of a fixed power injection at bus voltage v_pu: I = conj(S / V) with
        S = P + jQ, below v_brk_pu faded to constant impedance, S (|V| / v_brk)^2 (as hil.grid's ZIP loads)."""
        vm = abs(v_pu)
        if vm < 1e-8:
            return 0j
        s = src["s_pu"] if vm >= src["v_brk"] else src["s_pu"] * (vm / src["v_brk"]) ** 2
        return (s / v_pu).conjugate()

    def _set_sources(self, v_pu: list[complex]) -> None:
        """Target phasors of the source injections (ramped over the next exchange) from bus voltages (pu)."""
        for src, v in zip(self.sources, v_pu):
            self.sim.inj_ph1[src["inj"]] = self.source_current_pu(src, v) * src["ib"]

    def _initialise(self, warmup_s: float) -> None:
        """Phasor steady state with the turbines as PQ sources, EMT states set from it, then a short
        speed-locked warm-up over negative time so that t = 0 at its end."""
        sim, net = self.sim, self.net
        n_w = int(round(warmup_s / self.dt_s))
        sim.k = -n_w
        a = np.exp(2j * np.pi / 3)
        vlv = [1.0 + 0j for _ in self.turbines]
        vsrc = [1.0 + 0j for _ in self.sources]
        skip = set()
        for t in self.turbines:
            skip |= {t.g_machine, t.g_gsc}
        for it in range(60):
            inj = {}
            res = []
            for i, t in enumerate(self.turbines):
                info = self.turbine_info[i]
                s, isv, jg, em, eg = t.steady_state(vlv[i], info["wind"], info["pitch"], info["q_ref_pu"])
                res.append((s, isv, jg, em, eg))
                I = -(isv + jg) * t.ib_rms
                for ph, nd in enumerate(net.bus(t.bus_lv)):
                    inj[nd] = inj.get(nd, 0) + I * a ** (-ph)
            for src, v in zip(self.sources, vsrc):
                I = self.source_current_pu(src, v) * src["ib"]
                for ph, nd in enumerate(net.bus(src["bus"])):
                    inj[nd] = inj.get(nd, 0) + I * a ** (-ph)
            X = sim.phasor_solution(inj, skip_groups=skip)
            new = [Simulator.pos_seq(X[list(net.bus(t.bus_lv))]) / t.vb_rms for t in self.turbines]
            new_s = [Simulator.pos_seq(X[list(net.bus(s["bus"]))]) / s["vb"] for s in self.sources]
            err = max([abs(x - y) for x, y in zip(new + new_s, vlv + vsrc)] + [0.0])
            vlv, vsrc = new, new_s
            if err < 1e-11:
                break
        if self.sources:    # the injection phasors of the converged solution (held over the warm-up)
            self._set_sources(vsrc)
            sim.inj_ph0[:] = sim.inj_ph1
        emf = {}
        for i, t in enumerate(self.turbines):
            s, isv, jg, em, eg = res[i]
            sim.tb_s[i] = s
            sim.tb_s[i, K.S_LOCK] = 1.0
            sim.tb_in[i, K.I_WIND] = self.turbine_info[i]["wind"]
            sim.tb_in[i, K.I_PITCH] = self.turbine_info[i]["pitch"]
            sim.tb_in[i, K.I_QREF] = self.turbine_info[i]["q_ref_pu"]
            sim.tb_in[i, K.I_VREF] = t.cfg["v_ref_pu"]
            emf[t.g_machine] = em * t.vb_rms * a ** (-np.arange(3))
            emf[t.g_gsc] = eg * t.vb_rms * a ** (-np.arange(3))
        self.init_phasors = X
        sim.init_from_phasors(X, emf)
        # EMFs used by the first step are the predictions for t + dt
        rot1 = np.exp(1j * self.w0 * (sim.k + 1) * self.dt_s)
        for g, E in emf.items():
            sim.g_e[g, :3] = np.real(np.sqrt(2) * E * rot1)
        if n_w > 0:
            sim.run(n_w)
        sim.tb_s[:, K.S_LOCK] = 0.0
        sim.tb_acc[:] = 0.0

    # ----------------------------------------------------------------- events
    def schedule_fault(self, name: str, t_on_s: float, t_off_s: float | None = None) -> None:
        """Close fault `name` at t_on_s and (optionally) clear it at t_off_s (each phase at its current zero)."""
        if name not in self.faults:
            raise ValueError(f"fault {name!r}; allowed {sorted(self.faults)}")
        for s in self.faults[name]:
            self.sim.schedule_switch(t_on_s, s, True)
            if t_off_s is not None:
                self.sim.schedule_switch(t_off_s, s, False)

    def set_fault(self, name: str, on: bool) -> None:
        """Apply or clear fault `name` at the start of the next exchange."""
        self.schedule_fault(name, self.t_s) if on else [self.sim.schedule_switch(self.t_s, s, False)
                                                         for s in self.faults[name]]

    def set_fdne(self, port: str | int, coeffs: dict) -> None:
        """Hot-swap the FDNE row of boundary `port` between steps. coeffs: {'a': [...], 'b': [...], 'b0': float,
        'units': 'pu' | 'S', optional 'b_mutual': {other: [...]}, 'b0_mutual': {other: float}} for the recursion
        I_p(k) = -sum a_i I_p(k-i) + sum_q (b0_pq V_q(k) + sum_i b_pq,i V_q(k-i)), per phase."""
        i = self.boundary_index[port] if isinstance(port, str) else int(port)
        b = self.boundaries[i]
        if b["mode"] != "fdne":
            raise ValueError(f"boundary {b['name']}: equivalent is {b['mode']!r}; set_fdne needs 'fdne'")
        a, bb, b0 = self._fdne_si({"units": "pu", **coeffs}, b["zb"])
        bm, b0m = self._fdne_mutual_si(i, {"units": "pu", **coeffs})
        self.sim.set_fdne(i, a, bb, b0, bm, b0m)

    @property
    def t_s(self) -> float:
        return self.sim.k * self.dt_s

    # --------------------------------------------------------------- exchange
    def advance_exchange(self, inputs: dict | None = None, turbines: bool = True) -> dict:
        """Advance one exchange interval. inputs (all optional, keyed by boundary / turbine name):
        i_norton_pu {b: complex | [re, im]}, e_thevenin_pu {b: ...}, pitch_cmd_deg {t: deg}, wind_mps {t: m/s},
        q_ref_mvar {t: Mvar}, v_ref_pu {t: pu}. Phasor inputs ramp linearly over the interval. turbines=False leaves
        the turbine measurements out (an exchange at which nobody reads them)."""
        inputs = inputs or {}
        sim = self.sim
        bad = set(inputs) - INPUT_KEYS
        if bad:
            raise ValueError(f"advance_exchange: unknown input keys {sorted(bad)}; allowed {sorted(INPUT_KEYS)}")
        for key, index in (("i_norton_pu", self.boundary_index), ("e_thevenin_pu", self._thevenin_names),
                           ("pitch_cmd_deg", self.turbine_index), ("wind_mps", self.turbine_index),
                           ("q_ref_mvar", self.turbine_index), ("v_ref_pu", self.turbine_index)):
            for name in inputs.get(key, ()):
                if name not in index:
                    raise ValueError(f"advance_exchange: {key}[{name!r}]; allowed {sorted(index)}")
        for name, v in inputs.get("i_norton_pu", {}).items():
            i = self.boundary_index[name]
            sim.inj_ph1[sim.port_inj[i]] = -_cplx(v) * self.boundaries[i]["ib"]
        for name, v in inputs.get("e_thevenin_pu", {}).items():
            i = self.boundary_index[name]
            q = list(sim.ge_port).index(i)
            sim.ge_ph1[q] = _cplx(v) * self.boundaries[i]["vb"]
        for key, idx in (("pitch_cmd_deg", K.I_PITCH), ("wind_mps", K.I_WIND), ("v_ref_pu", K.I_VREF)):
            for name, v in inputs.get(key, {}).items():
                sim.tb_in[self.turbine_index[name], idx] = float(v)
        for name, v in inputs.get("q_ref_mvar", {}).items():
            i = self.turbine_index[name]
            sim.tb_in[i, K.I_QREF] = float(v) * 1e6 / self.turbines[i].s_va
        if self.sources:     # fixed power injections from the bus voltage phasors (DFT) of the last exchange
            self._set_sources([complex(sim.dft_ph[s["meter"]]) / s["vb"] for s in self.sources])
        sim.tb_acc[:] = 0.0
        n = self.exchange_steps
        sim.run(n)
        self.exchange_count += 1
        return self.measurements(turbines)

    def measurements(self, turbines: bool = True) -> dict:
        """Measurements of the last exchange (pu on s_base_mva unless the key says otherwise); turbines=False: without
        the turbines' ("turbines" is empty)."""
        sim = self.sim
        P = len(self.boundaries)
        ph = sim.dft_ph.tolist()
        out = {"t_s": self.t_s, "step": int(sim.k), "exchange": self.exchange_count, "boundaries": {},
               "turbines": {}}
        for i, b in enumerate(self.boundaries):
            v = ph[i] / b["vb"]
            ib = ph[P + i] / b["ib"]
            out["boundaries"][b["name"]] = {
                "v_pu": v, "i_pu": ib,
                "v_mag_pu": abs(v), "v_ang_deg": math.degrees(cmath.phase(v)),
                "i_mag_pu": abs(ib), "i_ang_deg": math.degrees(cmath.phase(ib)),
                "v_samples_kv": sim._last_v[i] * 1e-3, "i_samples_ka": sim._last_i[i] * 1e-3,
            }
        out["buses"] = {b: ph[2 * P + i] / self._meter_vb[i] for i, b in enumerate(sim.meters)}
        if self.sources:
            out["sources"] = {}
            for src in self.sources:
                v, i_ = ph[src["meter"]] / src["vb"], complex(sim.inj_ph1[src["inj"]]) / src["ib"]
                s_mva = v * i_.conjugate() * self.s_base_va * 1e-6
                out["sources"][src["name"]] = {"v_pu": v, "i_pu": i_, "p_mw": s_mva.real, "q_mvar": s_mva.imag}
        if not turbines:
            return out
        tb_s, tb_acc, tb_in = sim.tb_s.tolist(), sim.tb_acc.tolist(), sim.tb_in.tolist()
        for i, t in enumerate(self.turbines):
            info = self.turbine_info[i]
            s, acc, tin = tb_s[i], tb_acc[i], tb_in[i]
            sc = t.s_va * 1e-6 / max(acc[K.A_N], 1.0)
            vp = ph[2 * P + info["meter"]] / info["pcc_vb"]
            vb = ph[info["bidx"]] / info["bnd_vb"]
            sm = t.s_va * 1e-6
            out["turbines"][t.name] = {
                "omega_r_pu": s[K.S_WR], "omega_t_pu": s[K.S_WT],
                "p_e_mw": acc[K.A_P] * sc, "q_mvar": acc[K.A_Q] * sc, "p_stator_mw": acc[K.A_PSTAT] * sc,
                "pitch_deg": s[K.S_BETA], "pitch_cmd_deg": tin[K.I_PITCH],
                "v_pcc_pu": abs(vp), "v_pcc_phasor_pu": vp, "v_boundary_phasor_pu": vb,
                "v_terminal_pu": s[K.S_VS], "x_pu": info["x_pu"],
                "t_mech_pu": s[K.S_TM], "t_shaft_pu": s[K.S_TSH], "t_elec_pu": s[K.S_TE],
                "p_mech_mw": s[K.S_TM] * s[K.S_WT] * sm,
                "wind_mps": tin[K.I_WIND], "v_dc_pu": s[K.S_VDC],
                "crowbar_on": s[K.S_CB] > 0.5, "crowbar_count": int(s[K.S_CBN]),
                "p_ref_mw": s[K.S_PREF] * sm, "machine_base_mva": sm, "rated_mw": t.p_rated_mw,
                "x_base_mva": self.s_base_va * 1e-6,
            }
        return out


EXAMPLE_CONFIGS = {"single-turbine": EXAMPLE_CONFIG, "ieee39-wind-17-26": _ieee39_example()}


def plain(obj):
    """Measurements as plain JSON-able values: complex -> [re, im], numpy arrays -> nested lists (for adapters)."""
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return plain(obj.item())
    return obj
