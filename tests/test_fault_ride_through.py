"""Fault ride-through of the coupled plant (issue 27): the farm comes back after a bolted fault next to it, and the
`hil metrics` figures that say so are right on a hand-made recording with known answers.

Regression cases, each of which failed on the code before the fix (measured 2026-12-25, the in-process harness, which
gives the payloads of `hil run --mode lockstep` bit for bit):
- Kundur, PI, bolted fault at bus 9 (10 km from the farm's boundary bus 10) for 0.1 s: the farm's power swung between
  -240 and +350 MW at 12 Hz for the rest of the run. Cause: the PLL's integrator wound up while its output sat at the
  1.2 pu frequency limit (the converters' frame then slipped 0.2 x 60 = 12 Hz against the grid, for good).
- Kundur, no pitch control (rotor at 1.35 pu), bus 9 for 0.05 s: the crowbar fired and never released (its release
  waited for 0.85 pu at the terminal, which the crowbarred machine, absorbing 100 Mvar, held at 0.78 pu); the farm
  stayed a squirrel-cage generator at 240-280 MW, 0.78 pu.
Acceptance (the issue's): power back within 10 % of its pre-fault value within 1 s of clearing, no oscillation above
5 % of rating from 2 s after clearing, PCC voltage above 0.9 pu within 0.5 s.
"""
import json
import math

import numpy as np
import pytest

from hil import metrics
from hil.runtime import config, wire
from hil.runtime.harness import Harness
from hil.runtime.recorder import McapRecorder
from tests.runtime.conftest import hil

KUNDUR = "configs/kundur_two_area.toml"


def _frt(controller: str, bus: int, duration_s: float, t_fault_s: float = 7.0) -> tuple[dict, dict]:
    """One lockstep run in the harness to 3.5 s after clearing (the oscillation window needs 2 s + 1 s); returns the
    ride-through figures of the farm and the turbine samples."""
    t_end = t_fault_s + duration_s + 3.5
    cfg = config.load(KUNDUR, [f"run.duration_s={t_end}", f'nodes.controller.controller="{controller}"', "run.seed=17",
                               f'nodes.tsa.events=[{{t_s={t_fault_s},type="fault",bus={bus},r_pu=0.0,x_pu=0.0,'
                               f'duration_s={duration_s}}}]'])
    h = Harness(cfg).run()
    ev = [(m.t_s, m.body["code"]) for m in h.messages["tsa/event"]]
    tb = h.messages["emt/turbine/wt1"]
    t = np.array([m.t_s for m in tb])
    pe, v = (np.array([m.body[f] for m in tb]) for f in ("p_e_mw", "v_pcc_pu"))
    (res,) = metrics.ride_through(t, pe, v, tb[0].body["rated_mw"], metrics.fault_clearings(ev))
    return res, {"t": t, "p": pe, "v": v}


@pytest.mark.parametrize("controller, bus, duration_s", [("pi", 9, 0.1), ("none", 9, 0.05)])
def test_the_farm_rides_through_a_bolted_fault_next_to_it(controller, bus, duration_s):
    res, s = _frt(controller, bus, duration_s)
    after = s["t"] >= res["t_clear_s"] + 2.0
    assert res["p_recovery_s"] <= 1.0, res
    assert res["post_fault_osc_pct"] <= 5.0, (res, s["p"][after].min(), s["p"][after].max())
    assert res["v_pcc_recovery_s"] <= 0.5, res
    assert abs(np.mean(s["p"][after]) - res["p_pre_mw"]) <= 0.05 * res["p_pre_mw"]


# ------------------------------------------------------------------------------------ the figures on known signals
RUN = "frt"
T_ON, T_CLEAR, RATED = 13.0, 13.1, 200.0


def _power(t):
    """200 MW before the fault; 20 MW during it; from clearing a ramp 90 -> 200 MW over 0.5 s (back within 10 %, i.e.
    >= 180 MW, from 0.40909 s: the first 10 ms sample in the band is at 0.41 s); from 1.5 s after clearing a 3 Hz
    oscillation of 6 MW amplitude (half peak-to-peak 6 MW = 3 % of 200 MW)."""
    tau = t - T_CLEAR
    p = np.where(t < T_ON, 200.0, np.where(tau < 0, 20.0, np.minimum(90.0 + 220.0 * np.maximum(tau, 0), 200.0)))
    return p + np.where(tau >= 1.5, 6.0 * np.sin(2 * np.pi * 3.0 * (tau - 1.5)), 0.0)


def _voltage(t):
    """0.95 pu; 0.2 pu in the fault; 0.85 pu for 0.25 s after clearing, then 0.97 pu (>= 0.9 pu from 0.25 s)."""
    tau = t - T_CLEAR
    return np.where(t < T_ON, 0.95, np.where(tau < 0, 0.2, np.where(tau < 0.25 - 1e-9, 0.85, 0.97)))


def _recording(path, t_end=20.0):
    rec = McapRecorder(path, {"run_id": RUN, "purpose": "hand-made ride-through test"})
    ts = np.round(np.arange(0.0, t_end + 1e-9, 0.01), 6)
    p, v = _power(ts), _voltage(ts)
    for i, (t, pe, vp) in enumerate(zip(ts, p, v)):
        body = {"omega_r_pu": 1.2, "p_e_mw": float(pe), "q_mvar": 0.0, "rated_mw": RATED, "pitch_deg": 5.0,
                "t_mech_pu": 0.8, "t_shaft_pu": 0.8, "v_pcc_pu": float(vp), "v_pcc_ang_rad": 0.0,
                "v_b_mag_pu": float(vp), "v_b_ang_rad": 0.0, "x_pu": 0.075, "x_base_mva": 100.0}
        k = int(round(t * 1000))
        rec.write(f"hil/{RUN}/emt/turbine/wt1", wire.encode(wire.Message(type="turbine", body=body, run=RUN,
                                                                            src="emt", k=k, t_s=float(t), seq=i + 1)),
                  k)
    for j, (t, code) in enumerate([(T_ON, "fault_applied"), (T_CLEAR, "fault_cleared")]):
        k = int(round(t * 1000))
        rec.write(f"hil/{RUN}/tsa/event", wire.encode(wire.Message(type="event", body={
            "level": "info", "code": code, "text": f"{code} at bus 9"}, run=RUN, src="tsa", k=k, t_s=t, seq=j + 1)), k)
    rec.close()


def test_ride_through_figures_of_a_hand_made_recording(tmp_path):
    """Known answers (module helpers _power, _voltage): power back within 10 % after 0.41 s (10 ms samples), the
    oscillation 3.0 % of rating (sampled at 100 Hz a 3 Hz sine's peaks are met within 0.2 %), the PCC voltage at or
    above 0.9 pu after 0.25 s. `hil metrics` (the command a user runs; --force: a hand-made file has no
    completeness record) gives the same figures."""
    path = tmp_path / "frt.mcap"
    _recording(path)
    m = metrics.metrics(path)["turbines"]["wt1"]
    assert m["p_recovery_s"] == pytest.approx(0.41, abs=1e-6)
    assert m["post_fault_osc_pct"] == pytest.approx(3.0, rel=2e-3)
    assert m["v_pcc_recovery_s"] == pytest.approx(0.25, abs=1e-6)
    (f,) = m["fault_recovery"]
    assert f["t_on_s"] == T_ON and f["t_clear_s"] == pytest.approx(T_CLEAR) and f["p_pre_mw"] == pytest.approx(200.0)
    r = hil("metrics", str(path), "--json", "--force")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["turbines"]["wt1"]["p_recovery_s"] == pytest.approx(0.41, abs=1e-6)
    r = hil("metrics", str(path), "--force")
    assert "power back within 10 % after 0.410 s" in r.stdout, r.stdout


def test_a_farm_that_never_recovers_and_a_run_without_faults():
    """A power that stays at half its pre-fault value never recovers (inf); the oscillation of a 12 Hz swing of
    +-100 MW is 50 % of rating; a run without a fault has no clearing and every figure 0."""
    t = np.round(np.arange(0.0, 20.0, 0.01), 6)
    p = np.where(t < T_ON, 200.0, 100.0 + 100.0 * np.sin(2 * np.pi * 12.0 * t))
    v = np.full_like(t, 0.8)
    (f,) = metrics.ride_through(t, p, v, RATED, [(T_ON, T_CLEAR)])
    assert math.isinf(f["p_recovery_s"]) and math.isinf(f["v_pcc_recovery_s"])
    assert f["post_fault_osc_pct"] == pytest.approx(50.0, rel=0.01)
    b = {"omega_r_pu": np.full_like(t, 1.2), "p_e_mw": p, "pitch_deg": np.zeros_like(t), "t_mech_pu": np.ones_like(t),
         "v_pcc_pu": v}
    m = metrics.turbine_metrics(t, b, RATED, None, [], [])
    assert m["p_recovery_s"] == m["post_fault_osc_pct"] == m["v_pcc_recovery_s"] == 0.0 and m["fault_recovery"] == []
