"""Closed-loop studies: controller + plant at the controller period, and response metrics (pure, no wire)."""
from __future__ import annotations

import numpy as np

from .plant import TurbinePlant, arx_from_ss, discretize


def run_nonlinear(ctrl, plant: TurbinePlant, wind_mps, t_end_s: float, meas_hook=None, p_e_scale=None) -> dict:
    """Run ``ctrl`` on the nonlinear ``plant``; wind_mps(t_s) -> m/s (the controller never sees it).

    Returns arrays t_s, omega_r_pu, pitch_deg, pitch_cmd_deg, omega_ref_pu, p_e_pu, wind_mps and the list of
    controller outputs (``out``). ``meas_hook(meas) -> meas`` may corrupt measurements (robustness tests).
    """
    ts = ctrl.ts_s
    n = int(round(t_end_s / ts))
    rec = {k: np.empty(n) for k in ("t_s", "omega_r_pu", "pitch_deg", "pitch_cmd_deg", "omega_ref_pu", "p_e_pu",
                                    "wind_mps")}
    outs = []
    v = float(wind_mps(plant.t_s))
    meas = plant.measurements(v)
    for k in range(n):
        if meas_hook is not None:
            meas = meas_hook(dict(meas))
        out = ctrl.step(meas)
        outs.append(out)
        rec["t_s"][k] = plant.t_s
        rec["omega_r_pu"][k] = plant.omega_r_pu
        rec["pitch_deg"][k] = plant.pitch_deg
        rec["pitch_cmd_deg"][k] = out["pitch_cmd_deg"]
        rec["omega_ref_pu"][k] = out["omega_ref_pu"]
        rec["p_e_pu"][k] = plant.p_elec_pu(plant.omega_r_pu)
        rec["wind_mps"][k] = v
        v = float(wind_mps(plant.t_s))
        if p_e_scale is not None:
            plant.p_e_scale = float(p_e_scale(plant.t_s))
        meas = plant.step(out["pitch_cmd_deg"], v, ts)
    rec["out"] = outs
    return rec


class LinearPlant:
    """ZOH-discretised linearisation of :class:`TurbinePlant` around a wind speed (above rated).

    States: deviations of rotor speed [pu] and pitch [deg]; input: pitch command deviation [deg]; disturbance:
    wind deviation [m/s]. ``step(pitch_cmd_deg, dwind_mps)`` takes the absolute command and returns the
    measurement dict at the next sample (absolute values: omega = omega0 + x0, pitch = pitch0 + x1).
    """

    def __init__(self, wind_mps: float, ts_s: float = 0.01, plant: TurbinePlant | None = None):
        self.base = plant or TurbinePlant()
        A, B, E, self.pitch0_deg = self.base.linearize(wind_mps)
        self.omega0_pu = self.base.p.omega_rated_pu
        self.Ad, self.Bd = discretize(A, B, ts_s)
        _, self.Ed = discretize(A, E, ts_s)
        self.arx = arx_from_ss(self.Ad, self.Bd, [1.0, 0.0])
        self.ts_s = ts_s
        self.x = np.zeros(2)
        self.t_s = 0.0
        self.wind0_mps = wind_mps

    def measurements(self) -> dict:
        m = self.base.measurements(self.wind0_mps)  # phasors at rated power (constant-power branch)
        m.update({"t_s": self.t_s, "omega_r_pu": self.omega0_pu + self.x[0], "pitch_deg": self.pitch0_deg + self.x[1]})
        return m

    def step(self, pitch_cmd_deg: float, dwind_mps: float = 0.0) -> dict:
        u = pitch_cmd_deg - self.pitch0_deg
        self.x = self.Ad @ self.x + self.Bd[:, 0] * u + self.Ed[:, 0] * dwind_mps
        self.t_s += self.ts_s
        return self.measurements()


def run_linear(ctrl, lin: LinearPlant, dwind_mps, t_end_s: float) -> dict:
    """Run ``ctrl`` on a :class:`LinearPlant`; dwind_mps(t_s) -> wind deviation [m/s]."""
    n = int(round(t_end_s / lin.ts_s))
    t = np.empty(n)
    y = np.empty(n)
    u = np.empty(n)
    outs = []
    meas = lin.measurements()
    for k in range(n):
        out = ctrl.step(meas)
        outs.append(out)
        t[k], y[k], u[k] = lin.t_s, meas["omega_r_pu"] - out["omega_ref_pu"], out["pitch_cmd_deg"]
        meas = lin.step(out["pitch_cmd_deg"], dwind_mps(lin.t_s))
    return {"t_s": t, "speed_error_pu": y, "pitch_cmd_deg": u, "out": outs}


def response_metrics(t_s, y, t0_s: float, band_pu: float) -> dict:
    """Metrics of a disturbance / step response y(t) (after t0): peak |y|, settling time into |y| <= band_pu
    (time after t0 of the last sample outside the band), and overshoot = largest excursion opposite to the
    initial peak, in % of the peak."""
    t_s = np.asarray(t_s)
    y = np.asarray(y)
    sel = t_s >= t0_s
    tt, yy = t_s[sel] - t0_s, y[sel]
    ipk = int(np.argmax(np.abs(yy)))
    peak = float(yy[ipk])
    outside = np.nonzero(np.abs(yy) > band_pu)[0]
    settle = float(tt[outside[-1]] + (tt[1] - tt[0])) if outside.size else 0.0
    after = yy[ipk:]
    opp = float(np.max(-np.sign(peak) * after)) if after.size else 0.0
    return {"peak_pu": abs(peak), "settling_s": settle, "overshoot_pct": max(opp, 0.0) / abs(peak) * 100.0
            if peak != 0 else 0.0, "settled": bool(outside.size == 0 or outside[-1] < len(yy) - 1)}
