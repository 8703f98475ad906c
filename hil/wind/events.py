"""Deterministic wind events superposed on the base signal (all return a speed increment [m/s] at t_s).

* ramp: 0 before t_start_s, linear to delta_mps over duration_s, delta_mps after.
* step: delta_mps from t_s on.
* eog (IEC 61400-1 ed. 3, 6.3.2.2, extreme operating gust):
  ``V(t) = V_hub - 0.37 V_gust sin(3 pi t'/T) (1 - cos(2 pi t'/T))`` for 0 <= t' <= T, T = 10.5 s,
  ``V_gust = min(1.35 (V_e1 - V_hub), 3.3 sigma1 / (1 + 0.1 D / Lambda1))``, V_e1 = 0.8 V_e50, V_e50 = 1.4 V_ref,
  V_ref = 50 / 42.5 / 37.5 m/s for turbine classes I / II / III.
* gust_1mcos: ``amplitude_mps (1 - cos(2 pi t'/duration_s)) / 2`` for 0 <= t' <= duration_s.
"""
from __future__ import annotations

import math

V_REF = {"I": 50.0, "II": 42.5, "III": 37.5}


def eog_gust_mps(v_hub_mps: float, sigma1: float, rotor_diameter_m: float, lambda1_m: float,
                 turbine_class: str = "I") -> float:
    """IEC EOG gust magnitude V_gust [m/s]."""
    v_e1 = 0.8 * 1.4 * V_REF[turbine_class]
    return min(1.35 * (v_e1 - v_hub_mps), 3.3 * sigma1 / (1.0 + 0.1 * rotor_diameter_m / lambda1_m))


def eog_speed_mps(t_rel_s, v_gust_mps: float, period_s: float = 10.5) -> float:
    """Increment of the EOG at time t_rel_s after its start (0 outside [0, T])."""
    if t_rel_s < 0.0 or t_rel_s > period_s:
        return 0.0
    x = t_rel_s / period_s
    return -0.37 * v_gust_mps * math.sin(3.0 * math.pi * x) * (1.0 - math.cos(2.0 * math.pi * x))


def ramp_mps(t_s, t_start_s, duration_s, delta_mps):
    if t_s <= t_start_s:
        return 0.0
    if duration_s <= 0.0 or t_s >= t_start_s + duration_s:
        return delta_mps
    return delta_mps * (t_s - t_start_s) / duration_s


def step_mps(t_s, t_step_s, delta_mps):
    return delta_mps if t_s >= t_step_s else 0.0


def gust_1mcos_mps(t_s, t_start_s, duration_s, amplitude_mps):
    x = t_s - t_start_s
    if x < 0.0 or x > duration_s:
        return 0.0
    return amplitude_mps * 0.5 * (1.0 - math.cos(2.0 * math.pi * x / duration_s))
