"""`hil bench emt`: one JSON object whose figures are right (speed is never asserted: the machine is shared).

The timing arithmetic is checked against a clock whose readings are known (the benchmark's perf_counter replaced by a
counter that the kernel and advance_exchange advance by set amounts), the real run against its own wall time and the
physics of its steady state."""
import json
import time
import types

import pytest

from hil.cli import main

DT_US = 50.0              # EXAMPLE_CONFIG: dt_s 50e-6, 20 steps per 1 ms exchange
EXCHANGE_STEPS = 20


def _bench(capsys, *args):
    rc = main(["bench", "emt", "--json", *args])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    return json.loads(out[0])


def test_bench_emt_figures_from_a_known_clock(capsys, monkeypatch):
    """With a clock that advances exactly 1 us per kernel step (Simulator.run) and 20 us per advance_exchange call
    outside the kernel (1 us per step of its 20), the benchmark must report, worked out by hand: advance_exchange
    (20 + 20 x 1) us / 20 steps = 2.0 us/step, kernel 1.0 us/step, 40 us per exchange, 50 us / 2.0 us = 25x real time,
    the 2.5 us target met; --seconds 0.04 --blocks 2 times max(round(0.04 / 2 / 1 ms), 10) = 20 exchanges = 400 steps
    per block. Exact to 1e-9 (only float rounding)."""
    from hil.emt import commands, solver, study_area
    clock = [0.0]
    monkeypatch.setattr(commands, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    run, adv = solver.Simulator.run, study_area.StudyArea.advance_exchange

    def run_timed(self, n_steps, *a, **kw):
        clock[0] += 1e-6 * n_steps
        return run(self, n_steps, *a, **kw)

    def adv_timed(self, *a, **kw):
        clock[0] += 20e-6
        return adv(self, *a, **kw)
    monkeypatch.setattr(solver.Simulator, "run", run_timed)
    monkeypatch.setattr(study_area.StudyArea, "advance_exchange", adv_timed)
    r = _bench(capsys, "--seconds", "0.04", "--blocks", "2")
    expect = {"dt_us": DT_US, "exchange_steps": EXCHANGE_STEPS, "steps_per_block": 400, "blocks": 2,
              "us_per_step": 2.0, "us_per_step_min": 2.0, "kernel_us_per_step": 1.0, "kernel_us_per_step_min": 1.0,
              "us_per_exchange": 40.0, "speedup_x_realtime": 25.0, "speedup_x_realtime_best": 25.0}
    for k, v in expect.items():
        assert r[k] == pytest.approx(v, rel=1e-9, abs=1e-9), (k, r[k], v)
    assert r["meets_target"] is True and r["target_us_per_step"] == 2.5
    assert r["equivalent"] == "fdne" and r["turbines"] == 1


@pytest.mark.reference
def test_bench_emt_real_run_is_consistent(capsys):
    """A real (short) run: the figures agree with each other (us per exchange = 20 x us per step, speed-up = dt / us
    per step, best <= median, the target flag), the timed steps fit in the wall time the run took, and the study area
    it times is the 10 m/s steady state: P_e = 200 MW x (10 / 12)^3 = 115.74 MW, the MPPT curve of paper eq. 1-3
    (tolerance 2 %, losses included, as in tests/emt/test_dfig.py)."""
    t0 = time.perf_counter()
    r = _bench(capsys, "--seconds", "0.05", "--blocks", "1")
    wall_s = time.perf_counter() - t0
    assert r["dt_us"] == pytest.approx(DT_US) and r["exchange_steps"] == EXCHANGE_STEPS
    assert r["us_per_exchange"] == pytest.approx(EXCHANGE_STEPS * r["us_per_step"], rel=1e-12)
    assert r["speedup_x_realtime"] == pytest.approx(DT_US / r["us_per_step"], rel=1e-12)
    assert 0 < r["us_per_step_min"] <= r["us_per_step"] and 0 < r["kernel_us_per_step_min"] <= r["kernel_us_per_step"]
    assert r["meets_target"] == (r["us_per_step"] <= r["target_us_per_step"])
    timed_s = r["blocks"] * r["steps_per_block"] * (r["us_per_step"] + r["kernel_us_per_step"]) * 1e-6
    assert timed_s + r["build_and_compile_s"] <= wall_s
    assert abs(r["p_e_mw_check"] - 115.74) / 115.74 < 0.02
