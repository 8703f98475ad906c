"""STR-vs-PI studies on the small turbine plant (figures quoted in docs/control.md; `hil bench control`)."""
from __future__ import annotations

import numpy as np

from . import build_controller
from .sim import LinearPlant, response_metrics, run_linear

STEP_T_S = 25.0
BAND_PU = 1e-3


def linear_wind_step(wind_mps: float, name: str, params: dict | None = None, step_mps: float = 1.0,
                     t_end_s: float = 50.0) -> dict:
    """Linearised plant at wind_mps; 0-25 s: no disturbance (the STR identifies from its dither), 25 s: wind
    step of step_mps. Metrics of the speed error after the step (band 1e-3 pu)."""
    lin = LinearPlant(wind_mps)
    ctrl = build_controller(name, params)
    r = run_linear(ctrl, lin, lambda t: step_mps if t >= STEP_T_S else 0.0, t_end_s)
    met = response_metrics(r["t_s"], r["speed_error_pu"], STEP_T_S, BAND_PU)
    u = r["pitch_cmd_deg"]
    last = r["out"][-1]
    met.update({
        "wind_mps": wind_mps, "controller": name, "pitch0_deg": lin.pitch0_deg,
        "max_rate_deg_s": float(np.max(np.abs(np.diff(u))) / ctrl.ts_s), "pitch_min_deg": float(u.min()),
        "pitch_max_deg": float(u.max()), "kp": last["kp"], "ki": last["ki"], "kd": last["kd"],
        "mode_end": last["mode"], "true_arx": lin.arx, "arx_est": (last["a1"], last["a2"], last["b1"], last["b2"]),
        "rms_error_pu": float(np.sqrt(np.mean(r["speed_error_pu"][int(STEP_T_S / ctrl.ts_s):] ** 2))),
    })
    return met


def compare_linear(winds=(13.0, 15.0, 18.0, 21.0), str_params: dict | None = None) -> list[dict]:
    sp = {"dither_deg": 0.05}
    sp.update(str_params or {})
    rows = []
    for v in winds:
        rows.append(linear_wind_step(v, "pi"))
        rows.append(linear_wind_step(v, "str", sp))
    return rows


def format_rows(rows) -> str:
    head = f"{'wind':>5} {'ctrl':>4} {'peak pu':>8} {'settle s':>8} {'oversh %':>8} {'rms pu':>9} {'max rate':>8} " \
           f"{'kp':>7} {'ki':>7} {'kd':>6} mode"
    lines = [head]
    for r in rows:
        lines.append(f"{r['wind_mps']:5.1f} {r['controller']:>4} {r['peak_pu']:8.4f} {r['settling_s']:8.2f} "
                     f"{r['overshoot_pct']:8.2f} {r['rms_error_pu']:9.2e} {r['max_rate_deg_s']:8.2f} {r['kp']:7.1f} "
                     f"{r['ki']:7.1f} {r['kd']:6.1f} {r['mode_end']}")
    return "\n".join(lines)
