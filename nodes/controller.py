"""Controller node: one pitch controller per wind turbine (str | pi | none), a thin adapter over hil.control.

Subscribes hil/<run>/<emt>/turbine/<wtg>, replies hil/<run>/controller/pitch/<wtg> (same k) and publishes the
controller's telemetry (identified model, gains, omega_ref) on hil/<run>/controller/telemetry/<wtg>.
"""
from __future__ import annotations

import time

from hil.control import CONTROLLERS, build_controller
from hil.runtime.config import ConfigError, Spec, placed
from hil.runtime.node import Output, Responder
from hil.runtime.wire import Field, MessageType, register

TELEMETRY = register(MessageType("controller_telemetry", {
    "omega_ref_pu": Field("f64", "pu", "speed reference (sensorless for str, GE curve for pi)"),
    "speed_error_pu": Field("f64", "pu", "omega_r - omega_ref"),
    "p_e_pu": Field("f64", "pu", "electrical power the controller used (on rated_mw)"),
    "a1": Field("f64", "", "identified ARX denominator coefficient a1 (str)"),
    "a2": Field("f64", "", "identified ARX denominator coefficient a2 (str)"),
    "b1": Field("f64", "pu/deg", "identified ARX numerator coefficient b1 (str)"),
    "b2": Field("f64", "pu/deg", "identified ARX numerator coefficient b2 (str)"),
    "kp": Field("f64", "deg/pu", "proportional gain in use"),
    "ki": Field("f64", "deg/(pu s)", "integral gain in use"),
    "kd": Field("f64", "deg s/pu", "derivative gain in use"),
    "r1": Field("f64", "", "pole-placement R polynomial root parameter (str)"),
    "alpha": Field("f64", "", "pole-shifting factor in use (str)"),
    "mode": Field("str", "", "adaptive | fallback | fixed | hold | none"),
    "held": Field("bool", "", "the last valid command was held (bad or stale measurement)"),
    "clamped": Field("bool", "", "the command hit a pitch angle limit"),
    "rate_limited": Field("bool", "", "the command hit the pitch rate limit"),
    "n_invalid": Field("i64", "", "measurements rejected as invalid so far"),
    "n_stale": Field("i64", "", "measurements rejected as stale so far"),
    "flags": Field("str", "", "comma-separated flags of this step"),
}, "pitch controller telemetry, one per turbine, on hil/<run>/controller/telemetry/<wtg>"))

_F64 = [n for n, f in TELEMETRY.fields.items() if f.kind == "f64"]


class ControllerNode(Responder):
    KIND = "controller"
    FIFO_PRIORITY = 5      # realtime: replies due within a declared latency (5 exchanges); below TSA and clock
    PARAMS = {
        "controller": Spec(str, "str", "pitch control algorithm", choices=tuple(sorted(CONTROLLERS))),
        "turbines": Spec(list, ["wt1"], "wind-turbine names (the <wtg> of the key expressions)", item=str),
        "emt": Spec(str, "emt", "name of the node publishing the turbine measurements"),
        "params": Spec(dict, {}, "the algorithm's parameters (see docs/control.md), e.g. {ts_s = 0.01}"),
        "params_by_controller": Spec(dict, {}, "extra parameters per algorithm, merged over params for the one "
                                               "selected, e.g. {str = {rls_offset = true}} (so that --controller "
                                               "pi does not see STR-only keys)"),
    }

    HINTS = {"controller": "for a controller of your own (another process): [nodes.controller] kind = 'external' "
                           "(what `--controller external` sets)"}

    @staticmethod
    def algorithm_params(params) -> dict:
        extra = params["params_by_controller"].get(params["controller"], {})
        if not isinstance(extra, dict):
            raise ValueError(f"params_by_controller.{params['controller']} must be a table of parameters")
        return {**params["params"], **extra}

    @classmethod
    def check_params(cls, params, source, section):
        """The algorithm's tables, checked here once: params and params_by_controller.<the selected algorithm> with
        the algorithm's PARAMS (hil.control; integers must be integers here), each as written, then the controller
        built once from them merged (unknown keys, the merged values, cross-checks); errors placed in [section]."""
        from dataclasses import replace

        from hil.validate import check_table, not_a_table, unknown_key

        name = params["controller"]
        algo = CONTROLLERS[name]          # PARAMS checked it: one of CONTROLLERS
        by = params["params_by_controller"]
        for c, t in by.items():
            if c not in CONTROLLERS:
                raise unknown_key(c, t, CONTROLLERS, "params_by_controller.", what="controller").within(source,
                                                                                                        section)
            if c == name and not isinstance(t, dict):      # (another algorithm's table is its own, when selected)
                raise not_a_table(f"params_by_controller.{c}", t, algo.PARAMS).within(source, section)
        extra = by.get(name) or {}
        strict = {k: replace(f, whole=False) if f.type is int else f for k, f in algo.PARAMS.items()}
        for prefix, table in (("params.", params["params"]), (f"params_by_controller.{name}.", extra)):
            with placed(source, section, prefix):      # each table's values as written (integers are integers)
                check_table(table, strict, fill=False, unknown=False)
        try:
            build_controller(name, {**params["params"], **extra})   # unknown keys, the values as merged, cross-checks
        except ConfigError as e:
            k = e.key.split("[")[0].split(".")[0]
            raise e.within(source, section, f"params_by_controller.{name}." if k in extra else "params.") from None
        except ValueError as e:                 # a rule of the algorithm's own, in a shape of its own
            raise ConfigError(source=source, section=section, key="params", value={**params["params"], **extra},
                              problem=f"is refused by the {name!r} controller ({e})",
                              allowed=f"the parameters of the {name!r} controller (docs/control.md)",
                              fix="correct the parameter it names") from None
        if not params["turbines"]:
            raise ConfigError(source=source, section=section, key="turbines", value=[], problem="is empty",
                              allowed="a non-empty list of turbine names (the study area's)",
                              fix="name at least one, e.g. {key} = [\"wt1\"]")

    @classmethod
    def check_run(cls, name, params, cfg, source):
        """`emt` names the clock; with the EMT node as clock: turbines = its study area's, and the algorithm's sample
        time ts_s = the period of the measurements (controller_period_steps x run.exchange_period_s)."""
        from hil.runtime.config import node_ref

        section = f"nodes.{name}"
        emt = node_ref(cfg, source, section, "emt", params["emt"], clock=True)
        if emt["kind"] != "emt":
            return      # another clock (hil regress's replay, a test plant): its turbines and period are its own
        from hil.nodes.emt import load_study_area

        wtgs = [t["name"] for t in load_study_area(emt).get("turbines", [])]
        extra = [w for w in params["turbines"] if w not in wtgs]
        if extra:
            raise ConfigError(source=source, section=section, key="turbines", value=params["turbines"],
                              problem=f"names {extra[0]!r}, not a turbine of the study area of [nodes.{params['emt']}]",
                              allowed=f"turbines {wtgs}", fix=f"set {{key}} = {wtgs}")
        missing = [w for w in wtgs if w not in params["turbines"]]
        if missing and emt["controller"] == name:
            raise ConfigError(source=source, section=section, key="turbines", value=params["turbines"],
                              problem=f"has no {missing[0]!r}, a turbine of [nodes.{params['emt']}], whose EMT node "
                                      "waits for a pitch command of every turbine from this controller",
                              allowed=f"turbines {wtgs}", fix=f"set {{key}} = {wtgs}")
        if params["controller"] == "none":
            return
        algo = CONTROLLERS[params["controller"]]      # its sample time as check_params accepted it (not built again)
        merged = cls.algorithm_params(params)
        ts = float(merged.get("ts_s", algo.PARAMS["ts_s"].default))
        steps, tx = emt["controller_period_steps"], cfg["run"]["exchange_period_s"]
        if abs(ts - steps * tx) > 1e-9 * steps * tx:
            n = round(ts / tx)
            ok = n >= 1 and abs(n * tx - ts) <= 1e-9 * ts
            alt = f" or nodes.{params['emt']}.controller_period_steps = {n}" if ok else ""
            by = params["params_by_controller"].get(params["controller"]) or {}
            key = f"params_by_controller.{params['controller']}.ts_s" if "ts_s" in by else "params.ts_s"
            raise ConfigError(source=source, section=section, key=key, value=ts,
                              problem=f"is not the period of its measurements, [nodes.{params['emt']}] "
                                      f"controller_period_steps x run.exchange_period_s = {steps} x {tx!r} = "
                                      f"{steps * tx:.6g} s (the algorithm's discrete dynamics would be wrong)",
                              allowed=f"{steps * tx:.6g} (the period of the measurements) [s]",
                              fix=f"set {{key}} = {steps * tx:.6g}{alt}")

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        algo = self.algorithm_params(params)
        self.ctrls = {w: build_controller(params["controller"], algo) for w in params["turbines"]}

    @classmethod
    def reads(cls, name, params, cfg):
        return {f"{params['emt']}/turbine/{w}": "turbine" for w in params["turbines"]}

    def stream_period(self, rel):
        """The turbine measurements come every controller_period_steps of the EMT node (None: another clock kind,
        e.g. `hil regress`'s replay, whose period the recording sets: not gated)."""
        return self.ctx.nodes.get(self.params["emt"], {}).get("controller_period_steps")

    def outputs(self):
        out = {}
        for w in self.params["turbines"]:
            out[f"pitch/{w}"] = Output("pitch_cmd", "loop")
            out[f"telemetry/{w}"] = Output("controller_telemetry", "record")
        return out

    def handle(self, key, msg):
        wtg = key.rsplit("/", 1)[-1]
        meas = dict(msg.body, t_s=msg.t_s, v_pcc_mag_pu=msg.body["v_pcc_pu"])
        t0 = time.thread_time_ns()
        res = self.ctrls[wtg].step(meas, t_now_s=msg.t_s)
        self.stats.physics(t0)
        tel = {n: float(res.get(n, 0.0)) for n in _F64}
        tel.update(mode=str(res.get("mode", "")), held=bool(res.get("held", False)),
                   clamped=bool(res.get("clamped", False)), rate_limited=bool(res.get("rate_limited", False)),
                   n_invalid=int(res.get("n_invalid", 0)), n_stale=int(res.get("n_stale", 0)),
                   flags=",".join(res.get("flags", [])))
        return {f"pitch/{wtg}": {"pitch_cmd_deg": float(res["pitch_cmd_deg"])}, f"telemetry/{wtg}": tel}
