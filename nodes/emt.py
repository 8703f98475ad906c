"""EMT node: the study area with the DFIG wind turbines (hil.emt.StudyArea), the clock of the run (as the RTDS is).

Per exchange k: applies the inputs due (Norton currents from the TSA node, FDNE updates, pitch commands through the
turbine servo), advances one exchange, publishes
  hil/<run>/emt/boundary        boundary phasors (request to the TSA node, loop QoS)
  hil/<run>/emt/vi              boundary v/i samples of the last `fdne_reply_every` exchanges (request to the FDNE node)
  hil/<run>/emt/turbine/<wtg>   turbine measurements every `controller_period_steps` (request to the controller)
  hil/<run>/emt/wind/<wtg>      the wind applied (recorded, never given to a controller)
At start it fetches the FDNE model (hil/<run>/fdne/model) and the TSA's initial Norton currents (hil/<run>/tsa/initial)
so that the study area starts in the power-flow steady state.
"""
from __future__ import annotations

import copy
import json
import logging
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from hil.runtime.bus import QueryError
from hil.runtime.config import ConfigError, Spec, placed
from hil.runtime.messages import phasor_rows as _rows
from hil.runtime.messages import rows_phasor as _cplx
from hil.runtime.node import ClockNode, Input, NodeError, Output
from hil.nodes.emt_policy import FdneSwap, NortonSupply, PitchSupervisor, fdne_rows
from hil.validate import MISSING, check_items, check_table, unknown_key

log = logging.getLogger("hil.emt")



def trim_pitch_deg(turbine: dict, f0_hz: float) -> float:
    """Pitch [deg] at which the aerodynamic power at rated speed equals the rating for the turbine's initial wind
    (0 at or below rated wind): the operating point a pitch controller holds above rated."""
    from scipy.optimize import brentq

    from hil.emt.dfig import DfigTurbine

    d = DfigTurbine(turbine["name"], dict(turbine.get("dfig", {})), "lv", "pcc", 230.0, f0_hz)
    w_rated, wind = d.cfg["w_rated_pu"], float(turbine.get("wind_mps", 10.0))
    f = lambda beta: d.p_aero_pu(w_rated, wind, beta) - d.p_rated_pu
    if f(0.0) <= 0:
        return 0.0
    return float(brentq(f, 0.0, 40.0, xtol=1e-9))


def _in_study_area_file(e: ConfigError, path: str, source: str, section: str) -> ConfigError:
    """An error of a study_area_file's content, placed in that file (it has no sections), its fix naming where the
    file comes from."""
    return ConfigError(source=path, key=e.key, value=e.value, problem=e.problem, allowed=e.allowed, doc=e.doc,
                       fix=f"{e.fix} (the study_area_file of [{section}] in {source})") if e.structured else e


def load_study_area(params: dict) -> dict:
    """The StudyArea config: the inline table, or the file named by study_area_file (JSON or TOML)."""
    if params["study_area_file"]:
        p = Path(params["study_area_file"])
        text = p.read_text()
        return json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    return copy.deepcopy(params["study_area"])


class EmtNode(ClockNode):
    KIND = "emt"
    PARAMS = {
        "study_area": Spec(dict, {}, "hil.emt.StudyArea config (docs/emt.md): boundaries, turbines, faults, ..."),
        "study_area_file": Spec(str, "", "or: a JSON/TOML file with the StudyArea config"),
        "boundary_model": Spec(str, "fdne", "fdne: FDNE (from the FDNE node) + Norton currents (from the TSA node); "
                               "thevenin: the study area's Thevenin stand-in, no TSA/FDNE nodes",
                               choices=("fdne", "thevenin")),
        "ports": Spec(dict, {}, "study-area boundary name -> external bus id of the equivalent, e.g. {B10 = 10}"),
        "tsa": Spec(str, "tsa", "TSA node name"),
        "fdne": Spec(str, "fdne", "FDNE node name"),
        "controller": Spec(str, "controller", "controller node name ('' = no controller: pitch held)"),
        "controller_delay_steps": Spec(int, 5, "declared latency of the pitch commands [exchange steps]: the command "
                                       "answering the measurement of step m acts from step m + this (<= the "
                                       "controller period; the pitch servo's 0.3 s makes a few ms immaterial)",
                                       lo=1, hi=100000),
        "fdne_reply_every": Spec(int, 10, "the FDNE node's status period [exchange steps] (its reply_every); the v/i "
                                 "samples go to it in one message per period", lo=1, hi=100000),
        "fdne_delay_steps": Spec(int, 5, "declared latency of the FDNE status replies [exchange steps]: the status "
                                 "answering the samples up to step m (and a model update in it) is used from step "
                                 "m + this, at most fdne_reply_every (the FDNE monitors, it is not in the exchange "
                                 "loop)",
                                 lo=1, hi=100000),
        "controller_period_steps": Spec(int, 10, "controller period [exchange steps] (10 = 100 Hz at 1 kHz)",
                                        lo=1, hi=100000),
        "wind": Spec(dict, {}, "wind per turbine name (hil.wind config: mean_mps, turbulence, events, csv); key "
                     "'default' for all; turbulence seeds default to the run seed"),
        "events": Spec(list, [], "study-area faults: {fault = <study-area fault name>, t_s, duration_s} (each table "
                       "checked by check_params)"),
        "safety_controller": Spec(str, "pi", "local pitch controller used while the controller node is lost",
                                  choices=("pi", "none")),
        "safety_timeout_s": Spec(float, 0.1, "no fresh pitch command for this long [s of simulated time] (or the "
                                 "controller's liveliness token gone) switches to the local safety controller",
                                 lo=0.001, hi=60.0),
        "wind_fade_in_s": Spec(float, 5.0, "turbulence and gusts fade in linearly over this time [s] from the wind at "
                               "t = 0 = the source's mean, so the run starts at the power-flow operating point",
                               lo=0.0, hi=3600.0),
        "tsa_fallback_s": Spec(float, 0.5, "TSA node lost (or silent) this long [s of simulated time]: the held Norton "
                               "currents are replaced by the initial power-flow ones, a fixed equivalent (FDNE + "
                               "constant sources)", lo=0.001, hi=3600.0),
        "trim_pitch": Spec(bool, True, "above rated wind at t = 0, start at the pitch that holds rated speed and power "
                           "(the steady state a pitch controller keeps), not at the overspeed equilibrium of pitch 0"),
    }

    @classmethod
    def check_params(cls, params, source, section):
        """Every table of an EMT node, each checked once, here: the study area (inline, or the study_area_file:
        hil.emt.study_area.check_config), the wind tables (hil.wind: the values, then the CSV), ports, events and the
        rules between keys. Errors in the common shape (hil/validate.py), placed in [section] (a study_area_file's in
        that file)."""
        from hil.emt.study_area import check_config as check_study_area
        from hil.wind import WindSource

        def bad(key, value, problem, allowed, fix):
            return ConfigError(source=source, section=section, key=key, value=value, problem=problem,
                               allowed=allowed, fix=fix)

        sa_file = params["study_area_file"]
        if sa_file:
            try:
                sa = load_study_area(params)
            except (OSError, ValueError) as e:
                raise bad("study_area_file", sa_file, f"is not a readable study-area file ({e})",
                          "a JSON or TOML file with the hil.emt.StudyArea config (docs/emt.md)",
                          "set {key} to the path of such a file (relative to the config file), or give the study "
                          f"area inline in [{section}.study_area]") from None
        else:
            sa = params["study_area"]
        try:
            check_study_area(sa)      # keys, names, references, buses: what StudyArea would refuse at start
        except ConfigError as e:
            if not sa_file:
                raise e.within(source, section, "study_area.") from None
            raise _in_study_area_file(e, sa_file, source, section) from None
        for w, wc in params["wind"].items():      # the values (hil.wind.check_config), then the CSV, once
            try:
                WindSource.from_config(wc, where="")
            except ConfigError as e:
                raise e.within(source, section, f"wind.{w}.") from None
            except (OSError, ValueError) as e:    # the CSV (hil.wind.csv_source): its file and line
                raise bad(f"wind.{w}.csv", wc.get("csv"), f"is not a usable wind record ({e})",
                          "a CSV file with the columns time_s,wind_mps and at least two rows (docs/wind.md)",
                          "repair the file, or set {key} to another one (relative to the config file)") from None
        where = "study_area_file" if sa_file else "study_area"
        if not sa.get("turbines") and not sa.get("sources"):
            raise bad(where, sa_file or MISSING, "has no turbines and no sources",
                      "a study area with at least one turbine or one fixed injection (sources)",
                      "add a turbine to the study area's turbines (or a fixed injection in its sources), see "
                      "docs/emt.md")
        bnames = [b["name"] for b in sa["boundaries"]]
        wtgs = [t["name"] for t in sa.get("turbines", [])]
        fdne = params["boundary_model"] == "fdne"
        port = Spec(int, None, "the external bus id of the equivalent's boundary bus that this study-area boundary is",
                    required=fdne, allowed_text="an integer (a bus id of the case)", eg=10)
        with placed(source, section):   # fdne: every boundary, and only those; thevenin (not used): bus ids
            check_table(params["ports"], {b: port for b in [*bnames, *([] if fdne else params["ports"])]}, "ports.",
                        fill=False)
        open_b = [b["name"] for b in sa["boundaries"] if b.get("equivalent", "thevenin") == "fdne"]
        if not fdne and open_b:
            raise bad("boundary_model", "thevenin", f"is not allowed with the study-area boundaries {open_b} of "
                      "equivalent = 'fdne': no FDNE node feeds them in this model (the boundary would be open)",
                      "'fdne'; or 'thevenin' when every boundary has equivalent = 'thevenin'",
                      "give them equivalent = 'thevenin' and thevenin = {e_pu, e_deg, r_pu, x_pu}, or set {key} = "
                      "'fdne'")
        period = params["controller_period_steps"]
        if params["controller_delay_steps"] > period:
            raise bad("controller_delay_steps", params["controller_delay_steps"],
                      f"must not exceed controller_period_steps ({period})", f"int in [1, {period}]",
                      f"set {{key}} to at most {period}, or raise controller_period_steps")
        faults = sorted(f["name"] for f in sa.get("faults", []))
        event = {
            "fault": Spec(str, None, "the study-area fault it applies", required=True, eg=faults[0] if faults else None,
                          test=lambda v: None if isinstance(v, str) and v in faults else
                          "names no fault of the study area" if isinstance(v, str) else
                          f"has type {type(v).__name__}, expected str",
                          allowed_text=("one of " + ", ".join(map(repr, faults)) + " (the names of study_area.faults)"
                                        if faults else "none: study_area.faults is empty")),
            "t_s": Spec(float, None, "when it is applied [s]", lo=0.0, required=True, eg=20.0),
            "duration_s": Spec(float, None, "how long it lasts, then it is cleared (none: not cleared) [s]", lo=0.0,
                               lo_open=True, eg=0.1),
        }
        hint = {"fault": "name a fault of study_area.faults, or add one there"}
        with placed(source, section):
            check_items(params["events"], event, "events", fill=False, hints=hint)
        for w, wc in params["wind"].items():
            if w not in wtgs and w != "default":
                did = unknown_key(w, wc, [*wtgs, "default"]).fix.partition("spelling")[2]    # ". Did you mean ..?"
                raise bad(f"wind.{w}", wc, "is not a turbine of the study area (the table would apply to nothing)",
                          "turbines " + ", ".join(wtgs) + ", or 'default' (every turbine)",
                          "name the table after a turbine, or 'default' for every turbine, or remove it" + did)

    @classmethod
    def check_run(cls, name, params, cfg, source):
        """The exchange period against the EMT step; the controller, TSA and FDNE nodes it names; the ports, kV and
        FDNE step against the external equivalent those nodes use (its reduction config, nothing built)."""
        from hil.runtime.config import node_ref
        from hil.nodes import equivalent_cache

        section = f"nodes.{name}"
        sa = load_study_area(params)
        sa_file = params["study_area_file"]
        sa_key = f"study_area_file {sa_file!r}: " if sa_file else "study_area."

        def sa_error(key, value, problem, allowed, fix):      # a key of the study area: inline, or in its file
            e = ConfigError(key=key, value=value, problem=problem, allowed=allowed, fix=fix)
            return _in_study_area_file(e, sa_file, source, section) if sa_file else e.within(source, section,
                                                                                             "study_area.")

        tx, dt = cfg["run"]["exchange_period_s"], float(sa.get("dt_s", 50e-6))
        n = round(tx / dt)
        if n < 1 or abs(n * dt - tx) > 1e-9 * tx:
            ks = (max(1, math.floor(tx / dt)), math.ceil(tx / dt))
            near = " or ".join(dict.fromkeys(f"{k * dt:.6g}" for k in ks))
            raise ConfigError(source=source, section="run", key="exchange_period_s", value=tx,
                              problem=f"is not an integer multiple (>= 1) of the EMT step [{section}] {sa_key}dt_s = "
                                      f"{dt!r} (the EMT advances whole steps per exchange)",
                              allowed=f"a multiple of {dt!r} s, e.g. {near}",
                              fix=f"set {{key}} = {near}, or an EMT dt_s that divides it")
        if params["controller"]:
            node_ref(cfg, source, section, "controller", params["controller"], kind="controller")
        if params["boundary_model"] != "fdne":
            return
        bnames = [b["name"] for b in sa["boundaries"]]
        ports = params["ports"]
        for key in ("tsa", "fdne"):
            other = node_ref(cfg, source, section, key, params[key], kind=key)
            if other["kind"] != key:
                continue      # an external node or your own class: its equivalent is not known here
            osec = f"nodes.{params[key]}"
            eq = equivalent_cache.check(other, source, osec)
            bnd = eq["boundary"]
            if sorted(ports.values()) != sorted(bnd):
                wrong = [v for v in ports.values() if v not in bnd]
                what = f"names bus {wrong[0]}, not a boundary bus" if wrong else "names other buses than the boundary " \
                    "buses"
                if len(bnd) == len(bnames):
                    fix = "set {key} = {" + ", ".join(f"{b} = {v}" for b, v in zip(bnames, bnd)) + "}"
                else:
                    fix = f"the study area needs one boundary per boundary bus {bnd} (it has {bnames})"
                raise ConfigError(source=source, section=section, key="ports", value=ports,
                                  problem=f"{what} of the external equivalent of [{osec}] ({eq['where']}: boundary "
                                          f"buses {bnd})",
                                  allowed=f"the study-area boundaries {bnames} onto the boundary buses {bnd}, one to "
                                          "one", fix=fix)
            for i, b in enumerate(sa["boundaries"]):
                kv = eq["base_kv"].get(ports[b["name"]])
                if kv is not None and abs(float(b["kv"]) - kv) > 1e-6 * kv:
                    raise sa_error(f"boundaries[{i}].kv", b["kv"],
                                   f"is not the base of bus {ports[b['name']]} of case {eq['case']!r} (boundary "
                                   f"{b['name']}), a {kv:g} kV bus ({eq['where']} of [{osec}])",
                                   f"{kv:g} (the EMT and the equivalent share the per-unit base)", f"set {{key}} = {kv:g}")
            if key != "fdne":
                continue
            for fdt in eq["fdne_dt_s"]:
                if abs(fdt - dt) > 1e-9 * dt:
                    raise sa_error("dt_s", dt, f"is not the step of the FDNE of [{osec}] ({eq['where']}), a "
                                   f"discrete-time model identified at dt_s = {fdt!r} that the EMT runs at its own step",
                                   f"{fdt!r} (the FDNE's step)", f"set {{key}} = {fdt!r}, or [fdne] dt_s = {dt!r} in "
                                   "the reduction config")
            if other["reply_every"] != params["fdne_reply_every"]:
                raise ConfigError(source=source, section=section, key="fdne_reply_every",
                                  value=params["fdne_reply_every"],
                                  problem=f"is not [{osec}] reply_every = {other['reply_every']} (the EMT sends "
                                          "the v/i samples and waits for the FDNE's status every fdne_reply_every "
                                          "exchanges)", allowed=f"{other['reply_every']} (the FDNE node's reply_every)",
                                  fix="set both to the same number of exchange steps")

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        from hil.wind import WindSource

        self.sa_cfg = load_study_area(params)
        self.sa_cfg.setdefault("turbines", [])     # a study area of fixed injections only (sources) has none
        self.wtgs = [t["name"] for t in self.sa_cfg["turbines"]]
        self.bnames = [b["name"] for b in self.sa_cfg["boundaries"]]
        steps = int(round(ctx.exchange_period_s / self.sa_cfg.get("dt_s", 50e-6)))
        self.sa_cfg["exchange_steps"] = steps
        self.wind = {}
        for i, w in enumerate(self.wtgs):
            wc = copy.deepcopy(params["wind"].get(w, params["wind"].get("default", {"mean_mps": 11.0})))
            if "turbulence" in wc and "seed" not in wc["turbulence"]:
                wc["turbulence"]["seed"] = ctx.seed * 1000 + i
            self.wind[w] = WindSource.from_config(wc, where=f"wind.{w}")
        if params["trim_pitch"]:
            for t in self.sa_cfg["turbines"]:
                t["wind_mps"] = self.wind_mps(t["name"], 0.0)
                t["pitch_deg"] = trim_pitch_deg(t, self.sa_cfg.get("f0_hz", 60.0))
        self.fdne_on = params["boundary_model"] == "fdne"
        self.period = params["controller_period_steps"]
        self.sa = None
        from hil.control import build_controller
        from hil.emt.dfig import DEFAULTS as DFIG_DEFAULTS

        self.pitch = {}      # turbine -> its PitchSupervisor (the controller node's command, or the local one's)
        for t in self.sa_cfg["turbines"]:
            dfig = t.get("dfig", {})
            limits = (float(dfig.get("pitch_min_deg", DFIG_DEFAULTS.get("pitch_min_deg", 0.0))),
                      float(dfig.get("pitch_max_deg", DFIG_DEFAULTS.get("pitch_max_deg", 45.0))))
            self.pitch[t["name"]] = PitchSupervisor(
                t["name"], params["controller"], build_controller(params["safety_controller"], {}),
                params["safety_controller"], params["safety_timeout_s"], limits, float(t.get("pitch_deg", 0.0)),
                event=self._event)
        self._rt = None
        self.fdne_swap: FdneSwap | None = None       # set at start (boundary_model = "fdne")
        self.norton: NortonSupply | None = None
        self.port_order: list[str] = []              # boundary names in the TSA's port order (set at start)
        self._events: list[tuple] = []               # (t_s, code, fault) of the configured faults, due in order
        self._vi_v, self._vi_i, self._vi_base = [], [], None   # v/i samples not yet sent to the FDNE node

    # --- bus wiring
    @classmethod
    def reads(cls, name, params, cfg):
        out = {}
        if params["boundary_model"] == "fdne":
            out.update({f"{params['tsa']}/norton": "norton", f"{params['fdne']}/status": "fdne_status"})
        if params["controller"]:
            out[f"{params['controller']}/pitch/*"] = "pitch_cmd"
        return out

    @classmethod
    def queries(cls, name, params, cfg):
        return [f"{params['fdne']}/model", f"{params['tsa']}/initial"] if params["boundary_model"] == "fdne" else []

    def inputs(self):
        ins = []
        if self.fdne_on:
            ins += [Input(f"{self.params['tsa']}/norton", "norton"),
                    Input(f"{self.params['fdne']}/status", "fdne_status", period=self.params["fdne_reply_every"],
                          delay=min(self.params["fdne_delay_steps"], self.params["fdne_reply_every"]))]
        if self.params["controller"]:
            ins += [Input(f"{self.params['controller']}/pitch/{w}", "pitch_cmd", period=self.period,
                          delay=self.params["controller_delay_steps"]) for w in self.wtgs]
        return ins

    def outputs(self):
        out = {"boundary": Output("boundary", "loop"), "event": Output("event")}
        if self.fdne_on:
            out["vi"] = Output("vi_block", "loop")   # every fdne_reply_every exchanges; its reply is waited for
        for w in self.wtgs:
            out[f"turbine/{w}"] = Output("turbine", "loop")
            out[f"wind/{w}"] = Output("wind")
        return out

    def start(self, rt):
        """Fetch the FDNE model and the initial Norton currents, then build the study area (JIT cached)."""
        from hil.emt import StudyArea

        self._rt = rt

        cfg = self.sa_cfg
        if self.fdne_on:
            self.starting("fetching the FDNE model and the TSA's initial Norton currents")
            try:
                models = rt.bus.query(self.params["fdne"], "model", "fdne_model", timeout_s=30.0)
                init = rt.bus.query(self.params["tsa"], "initial", "norton_initial", timeout_s=30.0)
            except QueryError as e:   # the serving node answered with its error
                raise NodeError(f"{e}; fix: see that node's log for the full error") from None
            if not models or not init:
                raise NodeError(f"no answer from the {'FDNE' if not models else 'TSA'} node's queryable within 30 s; "
                                "is it running with the same run id?")
            bodies = [m.body for m in models]
            self._apply_models(cfg, bodies)
            ports = init[0].body["ports"].split(",")
            i_n = _cplx(init[0].body["i_norton_pu"])
            bus_of = {str(v): b for b, v in self.params["ports"].items()}
            for p, val in zip(ports, i_n):
                b = next(bb for bb in cfg["boundaries"] if bb["name"] == bus_of[p])
                b["i_norton_pu"] = [val.real, val.imag]
            self.port_order = [bus_of[p] for p in ports]
            self.start_policies(bodies, ports, i_n, _cplx(init[0].body["v_pu"]))
        else:
            self.port_order = list(self.bnames)
        self.starting("compiling the EMT kernel and warming up the study area (numba: compiled on a first run, "
                      "then cached)")
        try:
            self.sa = StudyArea(cfg)
        except ValueError as e:
            raise NodeError(f"study area: {e}") from None
        for ev in self.params["events"]:
            self.sa.schedule_fault(ev["fault"], ev["t_s"], ev["t_s"] + ev["duration_s"] if "duration_s" in ev else None)
        self._events = sorted([(ev["t_s"], "fault_applied", ev["fault"]) for ev in self.params["events"]] +
                              [(ev["t_s"] + ev["duration_s"], "fault_cleared", ev["fault"])
                               for ev in self.params["events"] if "duration_s" in ev])
        log.info("study area ready: %d turbine(s), boundaries %s (%s)", len(self.wtgs), self.bnames,
                 self.params["boundary_model"])

    def start_policies(self, bodies, ports, i_norton0, v_b0) -> None:
        """The FDNE swap and the Norton supply for the models fetched at start (ports: the TSA's boundary order, its
        initial Norton currents and boundary voltages in that order)."""
        bus_of = {int(v): b for b, v in self.params["ports"].items()}
        i0 = {bus_of[int(p)]: complex(v) for p, v in zip(ports, i_norton0)}
        self.fdne_swap = FdneSwap(bodies, [int(p) for p in ports], v_b0, float(self.sa_cfg.get("f0_hz", 60.0)),
                                  bus_of, i0, self.params["fdne"], reject=self._reject)
        self.norton = NortonSupply(self.params["tsa"], [bus_of[int(p)] for p in ports], self.params["tsa_fallback_s"],
                                   self.fdne_swap, event=self._event, reject=self._reject)

    def _reject(self, reason: str, rel: str, detail: str) -> None:
        """Count a message refused here (its content does not fit the model in use) as a rejection of its key."""
        from hil.runtime.wire import WireError

        if self._rt is not None:
            self._rt.bus.rejects.reject(WireError(reason, detail), f"hil/{self.ctx.run_id}/{rel}")

    def _apply_models(self, cfg, bodies):
        for body in bodies:
            for bname, coeffs in fdne_rows(body, {int(v): b for b, v in self.params["ports"].items()}).items():
                bd = next(bb for bb in cfg["boundaries"] if bb["name"] == bname)
                bd["equivalent"] = "fdne"
                bd["fdne"] = coeffs
        cfg["fdne_max_order"] = max(cfg.get("fdne_max_order", 8), max(np.shape(b["a"])[-1] for b in bodies))

    def wind_mps(self, wtg: str, t_s: float) -> float:
        """Hub-height wind of a turbine: the source, its deviation from the mean faded in over wind_fade_in_s."""
        src = self.wind[wtg]
        v = src.speed_mps(t_s)
        fade = self.params["wind_fade_in_s"]
        if fade > 0 and t_s < fade and src.csv is None:
            v = src.mean_mps + (v - src.mean_mps) * max(t_s, 0.0) / fade
        return float(v)

    def _event(self, level, code, text):
        if self._rt is not None:
            self._rt.event(level, code, text)

    # --- one exchange
    def step(self, k, t_s, inputs):
        p = self.params
        sa_in = {"wind_mps": {w: self.wind_mps(w, t_s) for w in self.wtgs}}
        if self.fdne_on:
            # an FDNE update first: the Norton currents of this step are then corrected for it (FdneSwap.correction)
            for bname, coeffs in (self.fdne_swap.take(inputs.get(f"{p['fdne']}/status"), k) or {}).items():
                self.sa.set_fdne(bname, coeffs)
            i_n = self.norton.currents(inputs.get(f"{p['tsa']}/norton"), t_s)
            if i_n is not None:
                sa_in["i_norton_pu"] = i_n
        if p["controller"]:
            lost = p["controller"] in self.lost
            for w, sup in self.pitch.items():
                sup.take(inputs.get(f"{p['controller']}/pitch/{w}"), t_s, lost)
        sa_in["pitch_cmd_deg"] = {w: sup.cmd_deg for w, sup in self.pitch.items()}
        t0 = time.thread_time_ns()
        res = self.sa.advance_exchange(sa_in, turbines=k % self.period == 0)
        self.stats.physics(t0)
        out = {}
        bres = [res["boundaries"][b] for b in self.port_order]
        out["boundary"] = {"v_pu": _rows([b["v_pu"] for b in bres]), "i_pu": _rows([b["i_pu"] for b in bres])}
        if self.fdne_on:
            self.fdne_swap.remember_vb(k, np.array([complex(b["v_pu"]) for b in bres]))   # for its correction()
            if self.fdne_swap.y_rows is not None:
                out["boundary"]["y_fdne_pu"] = self.fdne_swap.y_rows
        if self.fdne_on:
            if self._vi_base is None:
                kvs = [next(bb["kv"] for bb in self.sa_cfg["boundaries"] if bb["name"] == b) for b in self.port_order]
                s_base = self.sa_cfg.get("s_base_mva", 100.0)
                vb = np.array([kv / math.sqrt(3) for kv in kvs])                 # phase base [kV]
                ib = np.array([s_base / (math.sqrt(3) * kv) for kv in kvs])       # [kA]
                self._vi_base = (vb[None, :, None], ib[None, :, None])
            vb, ib = self._vi_base
            self._vi_v += [b["v_samples_kv"] for b in bres]   # (steps, 3) per port, stacked when sent
            self._vi_i += [b["i_samples_ka"] for b in bres]
            if k % p["fdne_reply_every"] == 0:   # the samples of the exchanges since the last block, in one message
                P = len(bres)
                v = np.stack(self._vi_v).reshape(-1, P, *self._vi_v[0].shape)     # (exchanges, P, steps, 3)
                i = np.stack(self._vi_i).reshape(v.shape)
                out["vi"] = {"v_pu": v.transpose(0, 2, 1, 3).reshape(-1, P, 3) / vb,
                             "i_pu": i.transpose(0, 2, 1, 3).reshape(-1, P, 3) / ib, "dt_s": self.sa.dt_s}
                self._vi_v, self._vi_i = [], []
        if k % self.period == 0:
            for w in self.wtgs:
                t = res["turbines"][w]
                vp, vbp = complex(t["v_pcc_phasor_pu"]), complex(t["v_boundary_phasor_pu"])
                out[f"turbine/{w}"] = {
                    "omega_r_pu": t["omega_r_pu"], "p_e_mw": t["p_e_mw"], "q_mvar": t["q_mvar"],
                    "rated_mw": float(t.get("rated_mw", 200.0)), "pitch_deg": t["pitch_deg"],
                    "t_mech_pu": t["t_mech_pu"], "t_shaft_pu": t["t_shaft_pu"], "v_pcc_pu": abs(vp),
                    "v_pcc_ang_rad": math.atan2(vp.imag, vp.real), "v_b_mag_pu": abs(vbp),
                    "v_b_ang_rad": math.atan2(vbp.imag, vbp.real), "x_pu": t["x_pu"],
                    "x_base_mva": float(self.sa_cfg.get("s_base_mva", 100.0))}
                out[f"wind/{w}"] = {"wind_mps": float(t["wind_mps"])}
                if self.pitch[w].safety_on:  # the local controller sees what the remote one would have seen
                    self.pitch[w].local_step(dict(out[f"turbine/{w}"], t_s=t_s,
                                                  v_pcc_mag_pu=out[f"turbine/{w}"]["v_pcc_pu"]), t_s)
        while self._events and self._events[0][0] <= t_s + 1e-9:
            _, code, fault = self._events.pop(0)
            out["event"] = {"level": "info", "code": code, "text": f"{code.replace('_', ' ')}: {fault} at {t_s:.4f} s"}
        return out
