"""Measured / prescribed wind records from CSV: header with columns time_s and wind_mps (others ignored).

Validation (ValueError naming file and line): file readable, header present with both columns, every value a
finite number, wind_mps >= 0, time_s strictly increasing, at least two rows. Between samples: linear
interpolation; before the first / after the last sample: the end value is held.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np


def load_wind_csv(path) -> tuple[np.ndarray, np.ndarray]:
    p = Path(path)
    try:
        fh = p.open(newline="")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read wind CSV ({exc.strerror}). Fix: check the path.") from None
    with fh:
        rows = csv.reader(line for line in fh)
        t, v = [], []
        header = None
        line_no = 0
        for line_no, row in enumerate(rows, start=1):
            if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                continue
            if header is None:
                header = [c.strip() for c in row]
                missing = [c for c in ("time_s", "wind_mps") if c not in header]
                if missing:
                    raise ValueError(f"{p}:{line_no}: header {header} lacks column(s) {missing}. Fix: first "
                                     f"non-comment line must name the columns, e.g. 'time_s,wind_mps'.")
                it, iv = header.index("time_s"), header.index("wind_mps")
                continue
            vals = []
            for col, idx in (("time_s", it), ("wind_mps", iv)):
                try:
                    x = float(row[idx])
                except (IndexError, ValueError):
                    cell = row[idx] if idx < len(row) else "<missing>"
                    raise ValueError(f"{p}:{line_no}: {col} = {cell!r} is not a number. Fix: write a decimal "
                                     f"number.") from None
                if not math.isfinite(x):
                    raise ValueError(f"{p}:{line_no}: {col} = {x!r} is not finite. Fix: remove or repair the row.")
                vals.append(x)
            ts, ws = vals
            if ws < 0.0:
                raise ValueError(f"{p}:{line_no}: wind_mps = {ws!r} is negative. Fix: wind speeds must be >= 0.")
            if t and ts <= t[-1]:
                raise ValueError(f"{p}:{line_no}: time_s = {ts!r} is not after the previous {t[-1]!r}; time must "
                                 f"increase strictly. Fix: sort the rows / remove duplicates.")
            t.append(ts)
            v.append(ws)
    if header is None:
        raise ValueError(f"{p}: empty wind CSV. Fix: header 'time_s,wind_mps' and at least two rows.")
    if len(t) < 2:
        raise ValueError(f"{p}:{line_no}: only {len(t)} data row(s); need at least two.")
    return np.array(t), np.array(v)


class CsvWind:
    def __init__(self, path):
        self.path = str(path)
        self.t_s, self.v_mps = load_wind_csv(path)

    def speed_mps(self, t_s):
        out = np.interp(t_s, self.t_s, self.v_mps)
        return float(out) if np.ndim(out) == 0 else out

    @property
    def mean_mps(self) -> float:
        return float(np.trapezoid(self.v_mps, self.t_s) / (self.t_s[-1] - self.t_s[0]))
