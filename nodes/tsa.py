"""TSA node: the reduced external grid (aggregated machines on the Kron-reduced network), a thin adapter over
hil.reduce.TsaEquivalent.

Each exchange: receives the boundary phasors (hil/<run>/<emt>/boundary), integrates one exchange interval with the
voltages imposed (interface "voltage") or the currents injected (interface "current"), replies with the Norton
source currents I_N = i_b - Y_fdne(f0) V_b (hil/<run>/tsa/norton, same k), with the Y_fdne(f0) the boundary message
carries after an FDNE update (y_fdne_pu), else the equivalent's own. Applies the external
events (faults on retained buses) at their times; publishes machine states and retained-bus voltages at the
controller rate. Serves `initial` (I_N and V_b at the power-flow point) so the EMT node starts in steady state.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from hil.runtime.config import ConfigError, Spec, placed
from hil.runtime.messages import phasor_rows as rows
from hil.runtime.messages import rows_phasor as cplx
from hil.runtime.node import Output, Responder
from hil.nodes import equivalent_cache
from hil.validate import check_table

log = logging.getLogger("hil.tsa")

# The TSA's external events ([nodes.tsa] events = [{...}]): the type, then the keys of each type, and `bus` (every
# type's: required but for clear_fault, one of the equivalent's retained buses; TsaNode.check_params)
EVENT_TYPE = Spec(str, None, "what happens at t_s", required=True, choices=("fault", "clear_fault", "load_step"))
_T_S = Spec(float, None, "when [s]", lo=0.0, required=True, eg=13.0)
EVENTS = {
    "fault": {"type": EVENT_TYPE, "t_s": _T_S,
              "r_pu": Spec(float, 0.0, "fault resistance [pu]", lo=0.0), "x_pu": Spec(float, 0.0, "fault reactance "
                                                                                         "[pu]", lo=0.0),
              "duration_s": Spec(float, None, "cleared after this long (none: a clear_fault event clears it) [s]",
                                 lo=0.0, lo_open=True, eg=0.1)},
    "clear_fault": {"type": EVENT_TYPE, "t_s": _T_S},
    "load_step": {"type": EVENT_TYPE, "t_s": _T_S,
                  "dp_mw": Spec(float, 0.0, "active-power step [MW]"), "dq_mvar": Spec(float, 0.0, "reactive-power "
                                                                                         "step [Mvar]"),
                  "model": Spec(str, "z", "load model of the step: 'z' constant impedance, 'i' constant current",
                                choices=("z", "i"))},
}



class TsaNode(Responder):
    KIND = "tsa"
    FIFO_PRIORITY = 10     # its reply is due at the next exchange (the clock runs at 20)
    PARAMS = {
        **equivalent_cache.PARAMS,
        "emt": Spec(str, "emt", "node publishing the boundary phasors"),
        "dt_s": Spec(float, 0.001, "TSA integration step [s] (<= the exchange period)", lo=1e-4, hi=0.02),
        "events": Spec(list, [], "external events: {t_s, type = 'fault' | 'clear_fault' | 'load_step', bus, r_pu, "
                       "x_pu, duration_s}; a fault with duration_s is cleared after it (each table: EVENTS)"),
        "publish_every": Spec(int, 10, "machine/bus states every this many exchanges", lo=1, hi=100000),
        "interface": Spec(str, "current", "how the EMT boundary enters the TSA: 'current' (i_b injected, V_b solved "
                          "by the TSA) or 'voltage' (V_b imposed); docs/cosim.md", choices=("current", "voltage")),
    }

    @classmethod
    def check_params(cls, params, source, section):
        """The equivalent's files (equivalent_cache.check), then every event: its keys and values by its type
        (EVENT_TYPE, EVENTS), and a bus that the equivalent retains; errors in the common shape in [section]."""
        from dataclasses import replace

        eq = equivalent_cache.check(params, source, section)
        retained = eq["retained"]
        bus = Spec(int, None, "a retained bus of the external equivalent (its id in the case)", required=True,
                   whole=True, allowed_text=f"retained buses {retained}", eg=retained[0] if retained else None)
        for i, ev in enumerate(params["events"]):
            at = f"events[{i}]."
            with placed(source, section):
                typ = check_table(ev, {"type": EVENT_TYPE}, at, fill=False, unknown=False)["type"]
                check_table(ev, {**EVENTS[typ], "bus": bus if typ != "clear_fault" else replace(bus, required=False)},
                            at, fill=False)
            if "bus" not in ev:
                continue
            b = ev["bus"]

            def bad(problem, fix):
                return ConfigError(source=source, section=section, key=f"{at}bus", value=b, problem=problem,
                                   allowed=f"retained buses {retained}", fix=fix)

            if eq["buses"] is not None and b not in eq["buses"]:
                raise bad(f"is not a bus of case {eq['case']!r} (buses: {eq['buses']})",
                          "set {key} to a retained bus")
            if b in eq["boundary"] or b in eq["study"]:
                raise bad(f"is a {'boundary' if b in eq['boundary'] else 'study-area'} bus, whose voltage the EMT "
                          "node computes", "apply it in the study area ([nodes.emt] events on a study_area fault), or "
                          "set {key} to a retained external bus")
            if b not in retained:
                raise bad(f"is not retained in the equivalent ({eq['where']}): Kron reduction eliminates it",
                          f"set {{key}} to a retained bus, or add {b} to [retained] buses of the reduction config")

    @classmethod
    def check_run(cls, name, params, cfg, source):
        from hil.runtime.config import node_ref

        node_ref(cfg, source, f"nodes.{name}", "emt", params["emt"], clock=True)

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        from hil.reduce.tsa_equivalent import TsaEquivalent

        self.starting("loading the external equivalent")
        self.eq = equivalent_cache.load(params, self.starting)     # building it, on a cache miss, says its steps
        self.starting("preparing the TSA kernels (numba: compiled on a first run, then cached)")
        self.tsa = TsaEquivalent(self.eq, dt_s=min(params["dt_s"], ctx.exchange_period_s),
                                 interface=params["interface"])
        self.boundary = list(self.tsa.boundary)
        self.events = []
        for ev in params["events"]:
            ev = dict(ev)
            dur = ev.pop("duration_s", None)
            self.events.append(ev)
            if ev["type"] == "fault" and dur is not None:
                self.events.append({"type": "clear_fault", "bus": ev["bus"], "t_s": ev["t_s"] + dur})
        self.events.sort(key=lambda e: e["t_s"])
        for ev in self.events:  # fail at start, not at 13 s, on a bus the equivalent does not retain
            b = ev.get("bus")
            if b is not None and b not in self.tsa.inner:
                raise ConfigError(f"[nodes.{name}] event on bus {b}: not retained in the equivalent "
                                  f"(retained: {self.tsa.inner}); add it to [retained] buses of the reduction config")
        self.n = 0

    def setup(self, rt):
        iN = self.tsa.norton_current(self.tsa.vb0)
        rt.bus.serve("initial", "norton_initial", lambda: {
            "i_norton_pu": rows(iN), "v_pu": rows(self.tsa.vb0), "ports": ",".join(map(str, self.boundary))})

    @classmethod
    def reads(cls, name, params, cfg):
        return {f"{params['emt']}/boundary": "boundary"}

    def stream_period(self, rel):
        """The boundary phasors come every exchange."""
        return 1

    def outputs(self):
        return {"norton": Output("norton", "loop"), "machines": Output("tsa_machines"), "buses": Output("tsa_buses"),
                "event": Output("event")}

    def handle(self, key, msg):
        # every check before any state changes (events, the integration): a refused message leaves the TSA as it was
        vb = cplx(msg.body["v_pu"])
        if vb.size != len(self.boundary):
            raise ValueError(f"{vb.size} boundary phasors, the equivalent has {len(self.boundary)} ({self.boundary})")
        ib = cplx(msg.body["i_pu"]) if self.params["interface"] == "current" else None
        if ib is not None and ib.size != len(self.boundary):
            raise ValueError(f"{ib.size} boundary currents, the equivalent has {len(self.boundary)} ({self.boundary})")
        y_fdne = None      # after an FDNE update the EMT sends the Y_fdne(f0) it uses (docs/cosim.md, No double counting)
        if "y_fdne_pu" in msg.body:
            y_fdne = cplx(msg.body["y_fdne_pu"])      # finite and (rows, 2): the wire checked
            nb = len(self.boundary)
            if y_fdne.size != nb * nb:
                raise ValueError(f"y_fdne_pu has {y_fdne.size} entries, the {nb}-port boundary needs {nb * nb} "
                                 "(N x N row-major)")
            y_fdne = y_fdne.reshape(nb, nb)
        out = {}
        texts = []
        while self.events and self.events[0]["t_s"] <= msg.t_s + 1e-9:
            ev = self.events.pop(0)
            self.tsa.apply_event(ev)
            texts.append(f"{ev['type']} at bus {ev.get('bus')} (t = {msg.t_s:.4f} s)")
            code = {"fault": "fault_applied", "clear_fault": "fault_cleared"}.get(ev["type"], ev["type"])
            out["event"] = {"level": "info", "code": code, "text": "; ".join(texts)}
        publish = msg.k % self.params["publish_every"] == 0   # machine and bus states: only then
        t0 = time.thread_time_ns()
        res = self.tsa.advance(vb, self.ctx.exchange_period_s, i_boundary=ib, result=publish)
        i_n = self.tsa.norton_now(y_fdne)
        self.stats.physics(t0)
        out["norton"] = {"i_norton_pu": rows(i_n)}
        self.n += 1
        if publish:
            names = list(res.speed_pu)
            out["machines"] = {"names": ",".join(names), "speed_pu": np.array([res.speed_pu[n] for n in names]),
                               "delta_rad": np.array([res.delta_rad[n] for n in names]),
                               "p_e_pu": np.array([res.p_e_pu[n] for n in names]),
                               "efd_pu": np.array([res.efd_pu[n] for n in names])}
            buses = list(res.v_retained_pu)
            v = np.array([res.v_retained_pu[b] for b in buses])
            out["buses"] = {"names": ",".join(map(str, buses)), "v_mag_pu": np.abs(v), "v_ang_rad": np.angle(v)}
        return out
