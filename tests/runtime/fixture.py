"""Test fixture (not a product feature): a discrete second-order plant (clock node) and a PI controller node.

y(k) = -a1 y(k-1) - a2 y(k-2) + b1 u(k-1) + b2 u(k-2) + noise;  u = kp e + ki Ts sum(e),  e = setpoint - y.
The plant publishes y every `period_steps` steps; the PI replies with u tagged with the same step index.
"""
from __future__ import annotations

import numpy as np

from hil.runtime.config import Spec
from hil.runtime.node import ClockNode, Input, Output, Responder
from hil.runtime.wire import Field, MessageType, register

register(MessageType("fixture_y", {"y": Field("f64", "pu", "plant output"),
                                   "payload": Field("f64[]", "", "padding to a realistic size", shape=(None,))},
                     "fixture plant output"))
register(MessageType("fixture_u", {"u": Field("f64", "pu", "control input", lo=-100.0, hi=100.0)},
                     "fixture control input"))


class PlantNode(ClockNode):
    KIND = "fixture_plant"
    PARAMS = {
        "a1": Spec(float, -1.6), "a2": Spec(float, 0.64), "b1": Spec(float, 0.05), "b2": Spec(float, 0.03),
        "noise_std": Spec(float, 0.01, lo=0.0), "period_steps": Spec(int, 1, lo=1, hi=1000),
        "controller": Spec(str, "pi", "name of the PI node"), "pad": Spec(int, 16, "payload floats", lo=0, hi=100000),
    }

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        self.rng = np.random.default_rng(ctx.seed)
        self.y = [0.0, 0.0]
        self.u = [0.0, 0.0]

    @classmethod
    def reads(cls, name, params, cfg):
        return {f"{params['controller']}/u": "fixture_u"}

    def inputs(self):
        return [Input(f"{self.params['controller']}/u", "fixture_u", period=self.params["period_steps"])]

    def outputs(self):
        return {"y": Output("fixture_y", "loop")}

    def step(self, k, t_s, inputs):
        p = self.params
        msg = inputs[f"{p['controller']}/u"]
        u = msg.body["u"] if msg is not None else 0.0
        y = -p["a1"] * self.y[0] - p["a2"] * self.y[1] + p["b1"] * self.u[0] + p["b2"] * self.u[1]
        y += p["noise_std"] * self.rng.standard_normal()
        self.y = [y, self.y[0]]
        self.u = [u, self.u[0]]
        if k % p["period_steps"] == 0:
            return {"y": {"y": y, "payload": np.full(p["pad"], y)}}
        return {}


class PiNode(Responder):
    KIND = "fixture_pi"
    PARAMS = {"kp": Spec(float, 0.5), "ki": Spec(float, 2.0), "setpoint": Spec(float, 1.0),
              "plant": Spec(str, "plant", "name of the plant node")}

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        self.integral = 0.0

    @classmethod
    def reads(cls, name, params, cfg):
        return {f"{params['plant']}/y": "fixture_y"}

    def stream_period(self, rel):
        return self.ctx.nodes[self.params["plant"]]["period_steps"]

    def outputs(self):
        return {"u": Output("fixture_u", "loop")}

    def handle(self, key, msg):
        e = self.params["setpoint"] - msg.body["y"]
        self.integral += e * self.ctx.exchange_period_s
        u = float(np.clip(self.params["kp"] * e + self.params["ki"] * self.integral, -100, 100))
        return {"u": {"u": u}}


class TurbinePlantNode(ClockNode):
    """Fixture clock node for controller tests: hil.control's one-mass turbine plant behind the public turbine and
    pitch key expressions (name it 'emt' in the config)."""

    KIND = "fixture_turbine"
    PARAMS = {
        "wind_mps": Spec(float, 13.0, "mean wind [m/s]"), "wind_step_mps": Spec(float, 3.0, "wind step at 1 s [m/s]"),
        "period_steps": Spec(int, 10, "controller period [exchange steps]", lo=1),
        "turbines": Spec(list, ["wt1"], item=str), "controller": Spec(str, "controller"),
    }

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        from hil.control.plant import TurbinePlant

        self.plants = {w: TurbinePlant(omega_r_pu=1.2) for w in params["turbines"]}
        self.cmd = {w: 0.0 for w in params["turbines"]}

    @classmethod
    def reads(cls, name, params, cfg):
        return {f"{params['controller']}/pitch/{w}": "pitch_cmd" for w in params["turbines"]}

    def inputs(self):
        return [Input(f"{self.params['controller']}/pitch/{w}", "pitch_cmd", period=self.params["period_steps"])
                for w in self.params["turbines"]]

    def outputs(self):
        return {f"turbine/{w}": Output("turbine", "loop") for w in self.params["turbines"]}

    def step(self, k, t_s, inputs):
        p = self.params
        wind = p["wind_mps"] + (p["wind_step_mps"] if t_s >= 1.0 else 0.0)
        out = {}
        for w, plant in self.plants.items():
            msg = inputs[f"{p['controller']}/pitch/{w}"]
            if msg is not None:
                self.cmd[w] = msg.body["pitch_cmd_deg"]
            plant.step(self.cmd[w], wind, self.ctx.exchange_period_s)
            if k % p["period_steps"] == 0:
                m = plant.measurements(wind)
                out[f"turbine/{w}"] = {key: m[key] for key in (
                    "omega_r_pu", "p_e_mw", "rated_mw", "pitch_deg", "t_mech_pu", "v_pcc_pu", "v_pcc_ang_rad",
                    "v_b_mag_pu", "v_b_ang_rad", "x_pu")}
        return out
