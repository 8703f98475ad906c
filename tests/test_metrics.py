"""Metrics: analytic signals with known answers, and a recording end to end."""
import json
import math

import numpy as np
import pytest

from hil import metrics
from tests.runtime.conftest import hil


def test_time_above_counts_sample_intervals():
    t = np.arange(0, 10.001, 0.01)
    y = np.where((t >= 2.0) & (t < 3.5), 1.3, 1.0)
    assert metrics.time_above(t, y, 1.25) == pytest.approx(1.5, abs=0.011)


def test_damage_equivalent_load_of_a_sine_is_its_range_times_cycle_rate():
    """Analytic: a sine of amplitude A at f Hz has f*T full cycles of range 2A; DEL(1 Hz) = 2A f^(1/m)."""
    t = np.arange(0, 100, 0.001)
    y = 0.2 * np.sin(2 * np.pi * 0.5 * t) + 1.0
    del_ = metrics.damage_equivalent_load(y, 100.0, m=4)
    assert del_ == pytest.approx(0.4 * 0.5 ** 0.25, rel=0.01)


def test_damping_ratio_of_a_damped_sinusoid():
    """Analytic: y = e^(-sigma t) cos(w t), zeta = sigma / sqrt(sigma^2 + w^2); within 2 %."""
    t = np.arange(0, 10, 0.01)
    w, zeta = 2 * np.pi * 0.6, 0.05
    sigma = zeta * w / math.sqrt(1 - zeta ** 2)
    res = metrics.damping_ratio(t, 0.01 * np.exp(-sigma * t) * np.cos(w * t + 0.3) + 1.0)
    assert res["zeta"] == pytest.approx(zeta, rel=0.02) and res["f_hz"] == pytest.approx(0.6, rel=0.01)


def test_fault_windows_from_events():
    ev = [(13.0, "fault_applied"), (13.1, "fault_cleared"), (20.0, "other")]
    assert metrics.fault_windows(ev) == [(13.0, 14.1)]


def test_metrics_of_a_recording():
    r = hil("metrics", "tests/runtime/data/turbine_str.mcap", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    m = res["turbines"]["wt1"]
    assert res["controller"] == "str" and m["samples"] == 200
    assert 1.0 < m["omega_r_max_pu"] < 2.0 and m["pitch_rate_max_deg_s"] <= 10.0 + 1e-6
    assert res["timing"]["emt"]["steps"] == 2000
