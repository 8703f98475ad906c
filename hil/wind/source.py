"""WindSource: base (constant mean or CSV record) + optional IEC turbulence + events. Pure, seeded, deterministic.

Config (plain dict, declared in WIND, TURBULENCE and EVENTS: unknown keys / bad values raise a ValidationError, a
ValueError in the common shape of hil/validate.py, naming the key, the value, the allowed values and a fix)::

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

from hil.validate import MISSING, Field, ValidationError, check_table, check_value, missing

from .csv_source import CsvWind
from .events import V_REF, eog_gust_mps, eog_speed_mps, gust_1mcos_mps, ramp_mps, step_mps
from .turbulence import I_REF, KaimalTurbulence, integral_scale_m, sigma1_mps


def _path(v) -> str | None:
    return None if isinstance(v, str) and v else "is not a file path"


# The declarations of the wind tables ([nodes.<emt>.wind.<wtg>] and its turbulence and events), with the ranges of
# the scenario configs (docs/wind.md).
WIND = {
    "mean_mps": Field(float, None, "mean wind speed, the base signal [m/s]; required unless csv is given", lo=0.0,
                      hi=100.0, eg=15.0),
    "min_mps": Field(float, 0.0, "lowest wind applied [m/s]", lo=0.0, hi=100.0),
    "csv": Field(str, None, "CSV file of time_s, wind_mps (relative to the config file): the base signal instead of "
                 "mean_mps", test=_path, allowed_text="a file path string"),
    "turbulence": Field(dict, None, "IEC 61400-1 normal turbulence: category or i_ref, seed, duration_s, dt_s, "
                        "hub_height_m, rotor_diameter_m, v_hub_mps, scale_to_sigma", nullable=True),
    "events": Field(list, [], "gusts, ramps and steps: {type = 'ramp' | 'step' | 'eog' | 'gust_1mcos', ...}",
                    item=dict),
}
TURBULENCE = {
    "category": Field(str, "A", "IEC 61400-1 turbulence category (I_ref 0.18 / 0.16 / 0.14 / 0.12)",
                      choices=tuple(I_REF)),
    "i_ref": Field(float, None, "reference turbulence intensity (instead of category)", lo=0.0, hi=1.0),
    "seed": Field(int, 0, "random seed (in a run: from the run seed)", lo=0, hi=2**63 - 1),
    "duration_s": Field(float, 600.0, "length of the generated (periodic) series [s], at least 16 dt_s", lo=1e-3,
                        hi=1e6),
    "dt_s": Field(float, 0.05, "time step of the series [s]", lo=1e-4, hi=10.0),
    "hub_height_m": Field(float, 80.0, "hub height [m]", lo=1.0, hi=500.0),
    "rotor_diameter_m": Field(float, None, "rotor diameter [m]: rotor-effective (disc-averaged) wind; none: the hub "
                              "point", lo=1.0, hi=500.0, nullable=True),
    "v_hub_mps": Field(float, None, "hub wind speed of the turbulence model [m/s] (default: mean_mps or the CSV "
                       "mean)", lo=1e-3, hi=100.0, nullable=True),
    "scale_to_sigma": Field(bool, True, "scale the series to the IEC standard deviation"),
}
_TYPE = Field(str, None, "event type", choices=("ramp", "step", "eog", "gust_1mcos"), required=True)
EVENTS = {
    "ramp": {"type": _TYPE,
             "t_start_s": Field(float, None, "start [s]", required=True),
             "duration_s": Field(float, None, "ramp time [s]", lo=0.0, required=True),
             "delta_mps": Field(float, None, "change of the wind [m/s]", required=True)},
    "step": {"type": _TYPE,
             "t_s": Field(float, None, "time of the step [s]", required=True),
             "delta_mps": Field(float, None, "step of the wind [m/s]", required=True)},
    "eog": {"type": _TYPE,
            "t_start_s": Field(float, None, "start of the IEC extreme operating gust [s]", required=True),
            "turbine_class": Field(str, "I", "IEC turbine class (V_ref 50 / 42.5 / 37.5 m/s)", choices=tuple(V_REF)),
            "rotor_diameter_m": Field(float, 80.0, "rotor diameter [m] (for the IEC gust amplitude)", lo=1.0,
                                      hi=500.0),
            "v_gust_mps": Field(float, None, "gust amplitude [m/s] (default: the IEC formula)", lo=0.0,
                                nullable=True),
            "period_s": Field(float, 10.5, "gust period [s]", lo=0.0, lo_open=True),
            "v_hub_mps": Field(float, None, "hub speed of the gust formula [m/s] (default: mean_mps)", lo=0.0)},
    "gust_1mcos": {"type": _TYPE,
                   "t_start_s": Field(float, None, "start [s]", required=True),
                   "duration_s": Field(float, None, "gust duration [s]", lo=0.0, lo_open=True, required=True),
                   "amplitude_mps": Field(float, None, "gust amplitude [m/s]", required=True)},
}


def check_config(cfg: dict, where: str = "wind", mean_mps: float | None = None) -> dict:
    """Check a wind table (WIND, TURBULENCE, EVENTS and the rules between them) without reading the CSV; return it
    checked (numbers as floats). `mean_mps`: the CSV's mean when known. ValidationError in section `where`."""
    try:
        return _check(cfg, mean_mps)
    except ValidationError as e:
        raise e.within(section=where) from None


def _check(cfg: dict, mean_csv: float | None) -> dict:
    out = check_table(cfg, WIND, fill=False)
    if "csv" not in out and "mean_mps" not in out:
        raise missing("mean_mps", WIND["mean_mps"])
    mean = mean_csv if "csv" in out else out.get("mean_mps")
    tc = out.get("turbulence")
    if tc is not None:
        tc = out["turbulence"] = check_table(tc, TURBULENCE, "turbulence.", fill=False)
        if "category" in tc and "i_ref" in tc:
            raise ValidationError(key="turbulence.i_ref", value=tc["i_ref"], problem="is given with category",
                                  allowed="either category or i_ref", fix="remove one of them")
        v_hub = tc.get("v_hub_mps")
        v_hub = mean if v_hub is None else v_hub
        if v_hub is not None and v_hub <= 0:
            raise ValidationError(key="turbulence.v_hub_mps", value=MISSING, problem=f"defaults to the mean ({v_hub}): "
                                  "turbulence needs a positive hub speed", allowed=TURBULENCE["v_hub_mps"].allowed(),
                                  fix="set mean_mps > 0 or turbulence.v_hub_mps")
        dt = tc.get("dt_s", TURBULENCE["dt_s"].default)
        dur = tc.get("duration_s", TURBULENCE["duration_s"].default)
        if dur < dt * 16:
            raise ValidationError(key="turbulence.duration_s", value=dur, problem="is out of range",
                                  allowed=f"float in [{dt * 16!r}, {TURBULENCE['duration_s'].hi!r}] (at least 16 dt_s)",
                                  fix="set {key} to at least 16 dt_s")
    events = []
    for i, ev in enumerate(out.get("events", [])):
        if "type" not in ev:
            raise missing(f"events[{i}].type", _TYPE)
        typ = check_value(_TYPE, ev["type"], f"events[{i}].type")
        events.append(check_table(ev, EVENTS[typ], f"events[{i}].", fill=False))
    out["events"] = events
    return out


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
        c = check_config(cfg, where)
        csv_wind = None
        if "csv" in c:
            csv_wind = CsvWind(c["csv"])
            mean = csv_wind.mean_mps
            c = check_config(cfg, where, mean_mps=mean)      # the rules that depend on the record's mean
        else:
            mean = c["mean_mps"]
        min_mps = c.get("min_mps", 0.0)
        turb = None
        tc = c.get("turbulence")
        if tc is not None:
            i_ref = tc["i_ref"] if "i_ref" in tc else I_REF[tc.get("category", "A")]
            v_hub = mean if tc.get("v_hub_mps") is None else tc["v_hub_mps"]
            turb = KaimalTurbulence(v_hub, i_ref=i_ref, seed=tc.get("seed", 0), duration_s=tc.get("duration_s", 600.0),
                                    dt_s=tc.get("dt_s", 0.05), hub_height_m=tc.get("hub_height_m", 80.0),
                                    scale_to_sigma=tc.get("scale_to_sigma", True),
                                    rotor_diameter_m=tc.get("rotor_diameter_m"))
        events = []
        for ev in c["events"]:
            typ = ev["type"]
            if typ == "ramp":
                events.append(("ramp", ev["t_start_s"], ev["duration_s"], ev["delta_mps"]))
            elif typ == "step":
                events.append(("step", ev["t_s"], ev["delta_mps"]))
            elif typ == "gust_1mcos":
                events.append(("gust_1mcos", ev["t_start_s"], ev["duration_s"], ev["amplitude_mps"]))
            else:
                cl = ev.get("turbine_class", "I")
                v_hub = ev.get("v_hub_mps", mean)
                period = ev.get("period_s", 10.5)
                if ev.get("v_gust_mps") is not None:
                    vg = ev["v_gust_mps"]
                else:
                    i_ref = turb.i_ref if turb is not None else I_REF["A"]
                    hub = cfg.get("turbulence", {}).get("hub_height_m", 80.0) if turb is not None else 80.0
                    lam1 = integral_scale_m(hub) / 8.1
                    vg = eog_gust_mps(v_hub, sigma1_mps(v_hub, i_ref), ev.get("rotor_diameter_m", 80.0), lam1, cl)
                events.append(("eog", ev["t_start_s"], vg, period))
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
