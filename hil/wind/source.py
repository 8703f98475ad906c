"""WindSource: base (constant mean or CSV record) + optional IEC turbulence + events. Pure, seeded, deterministic.

Config (plain dict; unknown keys / bad values raise ValueError naming the key, the allowed values and a fix)::

    {"mean_mps": 15.0,                       # base speed (ignored if "csv" given) [m/s]
     "csv": "path/to/wind.csv",              # optional: base signal from a record (time_s, wind_mps)
     "turbulence": {"category": "A",         # A / B / C (I_ref 0.16 / 0.14 / 0.12) or "i_ref": 0.15
                    "seed": 1, "duration_s": 600.0, "dt_s": 0.05, "hub_height_m": 80.0,
                    "scale_to_sigma": True, "v_hub_mps": None,    # v_hub default: mean_mps or the CSV mean
                    "rotor_diameter_m": None},  # given: rotor-effective (disc-averaged) wind, else the hub point
     "events": [{"type": "ramp", "t_start_s": 10, "duration_s": 20, "delta_mps": 3},
                {"type": "step", "t_s": 5, "delta_mps": 1},
                {"type": "eog", "t_start_s": 30, "turbine_class": "I", "rotor_diameter_m": 80,
                 "v_gust_mps": None, "period_s": 10.5},         # v_gust default from the IEC formula
                {"type": "gust_1mcos", "t_start_s": 50, "duration_s": 8, "amplitude_mps": 4}],
     "min_mps": 0.0}                         # the sum is clipped below at min_mps
"""
from __future__ import annotations

import math

import numpy as np

from .csv_source import CsvWind
from .events import V_REF, eog_gust_mps, eog_speed_mps, gust_1mcos_mps, ramp_mps, step_mps
from .turbulence import I_REF, KaimalTurbulence, integral_scale_m, sigma1_mps


def _fail(where, key, value, allowed, fix):
    raise ValueError(f"{where}.{key} = {value!r} is not allowed (allowed: {allowed}); fix: {fix}")


def _num(where, cfg, key, default, lo=None, hi=None, lo_open=False, required=False):
    if key not in cfg:
        if required:
            raise ValueError(f"{where}.{key} is missing; fix: add {key} (a number)")
        return default
    v = cfg[key]
    rng = f"number in {'(' if lo_open else '['}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        _fail(where, key, v, rng, f"set {key} to a finite number")
    if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
        _fail(where, key, v, rng, f"set {key} inside the range")
    return float(v)


def _keys(where, cfg, allowed):
    if not isinstance(cfg, dict):
        raise ValueError(f"{where}: expected a dict, got {type(cfg).__name__}; fix: write a mapping.")
    unknown = sorted(set(cfg) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: "
                         f"{', '.join(sorted(allowed))}; fix: check the spelling or remove them.")


EVENT_KEYS = {
    "ramp": {"type", "t_start_s", "duration_s", "delta_mps"},
    "step": {"type", "t_s", "delta_mps"},
    "eog": {"type", "t_start_s", "turbine_class", "rotor_diameter_m", "v_gust_mps", "period_s", "v_hub_mps"},
    "gust_1mcos": {"type", "t_start_s", "duration_s", "amplitude_mps"},
}


class WindSource:
    """Hub-height wind speed [m/s]: ``speed_mps(t_s)``, ``series(t_end_s, dt_s)``."""

    def __init__(self, mean_mps: float = 10.0, csv_wind: CsvWind | None = None,
                 turbulence: KaimalTurbulence | None = None, events: list | None = None, min_mps: float = 0.0):
        self.mean_mps = float(mean_mps)
        self.csv = csv_wind
        self.turbulence = turbulence
        self.events = list(events or [])
        self.min_mps = float(min_mps)

    # ---------------------------------------------------------------------------------------------------------
    @classmethod
    def from_config(cls, cfg: dict, where: str = "wind") -> "WindSource":
        _keys(where, cfg, {"mean_mps", "csv", "turbulence", "events", "min_mps"})
        csv_wind = None
        if "csv" in cfg:
            if not isinstance(cfg["csv"], str) or not cfg["csv"]:
                _fail(where, "csv", cfg.get("csv"), "a file path string", "give the CSV path")
            csv_wind = CsvWind(cfg["csv"])
            mean = csv_wind.mean_mps
        else:
            mean = _num(where, cfg, "mean_mps", None, lo=0.0, required=True)
        min_mps = _num(where, cfg, "min_mps", 0.0, lo=0.0)
        turb = None
        if cfg.get("turbulence") is not None:
            tw = f"{where}.turbulence"
            tc = cfg["turbulence"]
            _keys(tw, tc, {"category", "i_ref", "seed", "duration_s", "dt_s", "hub_height_m", "scale_to_sigma",
                           "v_hub_mps", "rotor_diameter_m"})
            if "category" in tc and "i_ref" in tc:
                raise ValueError(f"{tw}: give either 'category' or 'i_ref', not both; fix: remove one.")
            if "i_ref" in tc:
                i_ref = _num(tw, tc, "i_ref", None, lo=0.0, hi=1.0)
            else:
                catg = tc.get("category", "A")
                if catg not in I_REF:
                    _fail(tw, "category", catg, ", ".join(I_REF), "use A, B or C (IEC 61400-1 ed. 3)")
                i_ref = I_REF[catg]
            seed = tc.get("seed", 0)
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                _fail(tw, "seed", seed, "integer >= 0", "set seed to a non-negative integer")
            sts = tc.get("scale_to_sigma", True)
            if not isinstance(sts, bool):
                _fail(tw, "scale_to_sigma", sts, "true or false", "use a boolean")
            v_hub = tc.get("v_hub_mps")
            v_hub = mean if v_hub is None else _num(tw, tc, "v_hub_mps", None, lo=0.0, lo_open=True)
            if v_hub <= 0:
                raise ValueError(f"{tw}: turbulence needs a positive hub speed (mean is {v_hub}); fix: set "
                                 f"mean_mps > 0 or turbulence.v_hub_mps.")
            dt = _num(tw, tc, "dt_s", 0.05, lo=1e-4, hi=10.0)
            dur = _num(tw, tc, "duration_s", 600.0, lo=dt * 16, hi=1e6)
            turb = KaimalTurbulence(v_hub, i_ref=i_ref, seed=seed, duration_s=dur, dt_s=dt,
                                    hub_height_m=_num(tw, tc, "hub_height_m", 80.0, lo=1.0, hi=500.0),
                                    scale_to_sigma=sts,
                                    rotor_diameter_m=None if tc.get("rotor_diameter_m") is None else
                                    _num(tw, tc, "rotor_diameter_m", None, lo=1.0, hi=500.0))
        events = []
        evs = cfg.get("events", [])
        if not isinstance(evs, list):
            _fail(where, "events", evs, "a list of event dicts", "write events as a list")
        for i, ev in enumerate(evs):
            ew = f"{where}.events[{i}]"
            if not isinstance(ev, dict) or ev.get("type") not in EVENT_KEYS:
                _fail(ew, "type", ev.get("type") if isinstance(ev, dict) else ev, ", ".join(EVENT_KEYS),
                      "set type to one of them")
            typ = ev["type"]
            _keys(ew, ev, EVENT_KEYS[typ])
            if typ == "ramp":
                events.append(("ramp", _num(ew, ev, "t_start_s", None, required=True),
                               _num(ew, ev, "duration_s", None, lo=0.0, required=True),
                               _num(ew, ev, "delta_mps", None, required=True)))
            elif typ == "step":
                events.append(("step", _num(ew, ev, "t_s", None, required=True),
                               _num(ew, ev, "delta_mps", None, required=True)))
            elif typ == "gust_1mcos":
                events.append(("gust_1mcos", _num(ew, ev, "t_start_s", None, required=True),
                               _num(ew, ev, "duration_s", None, lo=0.0, lo_open=True, required=True),
                               _num(ew, ev, "amplitude_mps", None, required=True)))
            else:
                cl = ev.get("turbine_class", "I")
                if cl not in V_REF:
                    _fail(ew, "turbine_class", cl, ", ".join(V_REF), "use I, II or III")
                v_hub = _num(ew, ev, "v_hub_mps", mean, lo=0.0)
                period = _num(ew, ev, "period_s", 10.5, lo=0.0, lo_open=True)
                if ev.get("v_gust_mps") is not None:
                    vg = _num(ew, ev, "v_gust_mps", None, lo=0.0)
                else:
                    i_ref = turb.i_ref if turb is not None else I_REF["A"]
                    hub = cfg.get("turbulence", {}).get("hub_height_m", 80.0) if turb is not None else 80.0
                    lam1 = integral_scale_m(hub) / 8.1
                    vg = eog_gust_mps(v_hub, sigma1_mps(v_hub, i_ref),
                                      _num(ew, ev, "rotor_diameter_m", 80.0, lo=1.0, hi=500.0), lam1, cl)
                events.append(("eog", _num(ew, ev, "t_start_s", None, required=True), vg, period))
        return cls(mean_mps=mean, csv_wind=csv_wind, turbulence=turb, events=events, min_mps=min_mps)

    # ---------------------------------------------------------------------------------------------------------
    def _events_mps(self, t: float) -> float:
        total = 0.0
        for ev in self.events:
            kind = ev[0]
            if kind == "ramp":
                total += ramp_mps(t, ev[1], ev[2], ev[3])
            elif kind == "step":
                total += step_mps(t, ev[1], ev[2])
            elif kind == "gust_1mcos":
                total += gust_1mcos_mps(t, ev[1], ev[2], ev[3])
            else:
                total += eog_speed_mps(t - ev[1], ev[2], ev[3])
        return total

    def speed_mps(self, t_s: float) -> float:
        t = float(t_s)
        base = self.csv.speed_mps(t) if self.csv is not None else self.mean_mps
        if self.turbulence is not None:
            base += self.turbulence.fluctuation_mps(t)
        return max(base + self._events_mps(t), self.min_mps)

    def series(self, t_end_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Samples at t = 0, dt, ..., < t_end_s (identical to speed_mps at those times)."""
        n = int(math.floor(t_end_s / dt_s + 1e-9))
        t = np.arange(n) * dt_s
        base = self.csv.speed_mps(t) if self.csv is not None else np.full(n, self.mean_mps)
        if self.turbulence is not None:
            base = base + self.turbulence.fluctuation_mps(t)
        if self.events:
            base = base + np.array([self._events_mps(x) for x in t])
        return t, np.maximum(base, self.min_mps)
