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
    sp = dict(str_params or {})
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


def nonlinear_run(name: str, params: dict | None, wind_cfg: dict, t_end_s: float, substep_s: float = 0.0025,
                  p_e_scale=None, two_mass: bool = False) -> dict:
    """Nonlinear one-mass plant driven by a hil.wind source (the controller never sees the wind)."""
    from collections import Counter

    from hil.wind import WindSource

    from .plant import TurbineParams, TurbinePlant
    from .sim import run_nonlinear

    wind = WindSource.from_config(wind_cfg)
    v0 = wind.speed_mps(0.0)
    w0 = 1.2 if v0 > 12.0 else 1.2 * v0 / 12.0  # rated, or on the MPPT curve (lambda = 8.1)
    plant = TurbinePlant(TurbineParams(two_mass=two_mass), omega_r_pu=w0, substep_s=substep_s)
    if v0 > 12.0:
        plant.pitch_deg = plant.trim_pitch_deg(min(v0, 21.0))
    ctrl = build_controller(name, params)
    r = run_nonlinear(ctrl, plant, wind.speed_mps, t_end_s, p_e_scale=p_e_scale)
    u = r["pitch_cmd_deg"]
    du = np.diff(u)
    modes = Counter(o["mode"] for o in r["out"])
    return {
        "controller": name, "omega_max_pu": float(r["omega_r_pu"].max()), "omega_min_pu": float(r["omega_r_pu"].min()),
        "rms_overspeed_pu": float(np.sqrt(np.mean(np.maximum(r["omega_r_pu"] - 1.2, 0.0) ** 2))),
        "max_rate_deg_s": float(np.max(np.abs(du)) / ctrl.ts_s), "pitch_min_deg": float(u.min()),
        "pitch_max_deg": float(u.max()), "pitch_end_deg": float(u[-1]), "omega_end_pu": float(r["omega_r_pu"][-1]),
        "pitch_travel_deg": float(np.sum(np.abs(du))), "mode_fraction": {k: v / len(u) for k, v in modes.items()},
        "p_max_pu": float(r["p_e_pu"].max()), "rec": r,
    }


def chatter_count(u) -> int:
    """Number of sign reversals of the command increment (pitch actuator reversals)."""
    du = np.diff(np.asarray(u))
    du = du[np.abs(du) > 1e-9]
    return int(np.sum(du[1:] * du[:-1] < 0))


def exact_design_loop(wind_mps: float, alpha: float = 0.98, extra_pole=0.98, step_mps: float = 1.0,
                      t_end_s: float = 20.0, ts_s: float = 0.01, r1_max: float = 0.95) -> dict:
    """Pole-shifting design from the exact ARX of the linearisation (no identification), applied with the pitch
    rate (10 deg/s) and position (0-27 deg) limits and applied-pitch anti-windup, wind step at t = 0."""
    from .pole_placement import design

    lin = LinearPlant(wind_mps, ts_s)
    d = design(*lin.arx, alpha, extra_pole, r1_max=r1_max)
    if not d.ok:
        raise ValueError(d.reason)
    n = int(round(t_end_s / ts_s))
    u1 = u2 = 0.0
    e1 = e2 = 0.0
    ys, us = np.empty(n), np.empty(n)
    x = np.zeros(2)
    b0 = lin.pitch0_deg
    for k in range(n):
        e0 = -x[0]
        u = (1 - d.r1) * u1 + d.r1 * u2 + d.s0 * e0 + d.s1 * e1 + d.s2 * e2
        u = min(max(u, u1 - 10.0 * ts_s, -b0), u1 + 10.0 * ts_s, 27.0 - b0)
        ys[k], us[k] = x[0], u
        x = lin.Ad @ x + lin.Bd[:, 0] * u + lin.Ed[:, 0] * step_mps
        u2, u1, e2, e1 = u1, u, e1, e0
    t = np.arange(n) * ts_s
    met = response_metrics(t, ys, 0.0, BAND_PU)
    met.update({"reversals": chatter_count(us), "r1": d.r1, "alpha_used": d.alpha_used, "flags": sorted(d.flags)})
    return met


# Drive train and power limit of the EMT DFIG (hil/emt/dfig.py DEFAULTS: GE 1.5 MW, Clark et al. 2010): H_t 4.33 s,
# H_g 0.62 s, K 0.368 pu/el. rad (1.8 Hz shaft mode), D 1.5 pu; torque-control limit 1.1 x rating.
EMT_PROXY_TURBINE = {"two_mass": True, "h_t_s": 4.33, "h_g_s": 0.62, "k_shaft_pu_per_rad": 0.368, "d_shaft_pu": 1.5,
                     "p_rated_pu": 1.1, "h_s": 4.95}


def kundur_wind_cfg(mean_mps: float = 15.0, seed: int = 1000, gust_mps: float = 4.0, ramp_mps: float = 3.0) -> dict:
    """The wind of configs/kundur_two_area.toml (rotor-effective IEC class A turbulence, 1-cos gust at 30 s, ramp at
    60 s) with another mean, turbulence seed (the EMT node uses run seed x 1000) and gust / ramp amplitudes."""
    ev = []
    if gust_mps:
        ev.append({"type": "gust_1mcos", "t_start_s": 30.0, "duration_s": 8.0, "amplitude_mps": gust_mps})
    if ramp_mps:
        ev.append({"type": "ramp", "t_start_s": 60.0, "duration_s": 20.0, "delta_mps": ramp_mps})
    return {"mean_mps": mean_mps, "turbulence": {"category": "A", "duration_s": 120.0, "dt_s": 0.05,
                                                 "hub_height_m": 80.0, "rotor_diameter_m": 71.0, "seed": seed},
            "events": ev}


def emt_proxy_run(name: str, params: dict | None, wind_cfg: dict, t_end_s: float = 100.0, fault: bool = True,
                  substep_s: float = 0.0025) -> dict:
    """Offline proxy of the Kundur co-simulation's turbine: :class:`TurbinePlant` with the EMT's two-mass drive train
    and power limit (``EMT_PROXY_TURBINE``), driven by a hil.wind source; ``fault``: the delivered power limited to
    20 % for 0.1 s at 13 s (the bus-8 fault seen at the farm). Returns omega max, seconds above 1.25 pu, max command
    rate, adaptive share, RMS of omega - 1.2 pu, blade travel, flag counts and the record. With the Kundur wind of
    seed 1000 it reproduces the co-simulation's adaptive share of the STR before issue 16 (28 % vs 30 %); after it,
    it is optimistic (68 % vs 52 %, docs/control.md 6.4): use it to rank changes, confirm with `hil run`."""
    from collections import Counter

    from hil.wind import WindSource

    from .plant import TurbineParams, TurbinePlant
    from .sim import run_nonlinear

    wind = WindSource.from_config(wind_cfg)
    plant = TurbinePlant(TurbineParams(**EMT_PROXY_TURBINE), omega_r_pu=1.2, substep_s=substep_s)
    v0 = wind.speed_mps(0.0)
    plant.pitch_deg = plant.trim_pitch_deg(v0) if v0 > 12.0 else 0.0
    ctrl = build_controller(name, params)
    pes = (lambda t: 0.2 if 13.0 <= t < 13.1 else 1.0) if fault else None
    r = run_nonlinear(ctrl, plant, wind.speed_mps, t_end_s, p_e_scale=pes)
    u = r["pitch_cmd_deg"]
    modes = Counter(o["mode"] for o in r["out"])
    return {"omega_max_pu": float(r["omega_r_pu"].max()),
            "s_above_1_25": float(np.sum(r["omega_r_pu"] > 1.25) * ctrl.ts_s),
            "max_rate_deg_s": float(np.max(np.abs(np.diff(u))) / ctrl.ts_s),
            "adaptive_share": modes.get("adaptive", 0) / len(u),
            "rms_pu": float(np.sqrt(np.mean((r["omega_r_pu"] - 1.2) ** 2))),
            "blade_travel_deg": float(np.sum(np.abs(np.diff(r["pitch_deg"])))),
            "flags": Counter(f for o in r["out"] for f in o["flags"]), "rec": r}
