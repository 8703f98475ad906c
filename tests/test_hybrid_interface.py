"""Hybrid-interface validation (issue 7, item 5): the Kundur co-simulation with the wind farm replaced by a fixed power
injection (configs/validation/kundur_fixed_injection.toml: 200 MW, 0 Mvar at the PCC, bus 12; lockstep, the node
objects of `hil run` in the in-process harness, whose payloads are those of a run over the bus bit for bit:
tests/test_harness.py) against the full-system TSA run of the same case and event (hil.grid, the farm as
a constant-power injection of the same value, 1 ms, exciters as in the case, PSS on as configs/reduce/kundur.toml).
Event: three-phase bolted fault at bus 8 at 1.0 s for 0.1 s, 10 s (docs/reduction.md section 4's event, at 1.0 s).

Tolerances, stated before the measurement (docs/results.md, "Hybrid-interface validation"): the TSA-only
reduced-vs-full criteria of docs/reduction.md section 4 (2 % voltage, 10 % COI relative speed, 5 % mode frequency;
measured there 0.62 %, 4.4 %, 1.5 %) plus an allowance for the interface. The interface delays the TSA's view of the
boundary voltage by one exchange (1 ms) plus the EMT phasor DFT (group delay half a cycle, 8.3 ms; settled one cycle,
16.7 ms, after a step): on the 0.61 Hz inter-area swing ~9.3 ms is 2 pi 0.61 0.0093 = 3.6 % of its amplitude.
  (a) bus 7, 8, 9 RMS voltage: max error <= 3 % of pre-fault (2 % + 1 %), outside the 20 ms after the fault's
      application and clearing (one DFT cycle + the exchange + the ramp), where the TSA by construction still sees
      the boundary voltage of before the event; the max over the whole run is reported too.
  (b) relative speed of the two aggregates vs the full model's group COI speeds: max error <= 15 % of the full
      model's peak (10 % + 5 %).
  (c) inter-area mode (damped sinusoid fitted to the relative speed from 1.5 s to 10 s, the same fit on both):
      frequency within 5 %, damping ratio within 0.03 (3 x the reduction's own difference, 0.009).
Measured with the TSA node's default interface "current" (the EMT boundary current injected, V_b solved by the TSA):
all pass (bus 7/8/9 0.60/0.27/1.25 %, relative speed 8.2 %, mode 0.624 vs 0.615 Hz, damping 0.152 vs 0.143). With
interface "voltage" (V_b imposed; set HIL_HYBRID_INTERFACE=voltage) (a), (b) and the damping fail (2.7/5.1/6.0 %,
39 %, 0.176): the imposed, DFT-delayed boundary voltage acts as a stiff source for ~17 ms after each switching
event; the phasor-domain emulation below attributes it.
"""
import json
import os

import numpy as np
import pytest

from hil.hybrid_validation import (CONFIG, EVENT, FARM, T_CLEAR, T_END, T_FAULT, TOL_REL, TOL_V, TOL_ZETA,  # noqa: F401
                                   TOL_F, _at, compare, coi_rel, cosim_arrays, figures, fit_mode,
                                   full_reference)
from hil.runtime import config
from hil.runtime.harness import Harness

pytestmark = pytest.mark.reference

DT = 0.001                 # the phasor-domain emulation's exchange (emulate below)
# The run's exchange period: 1 ms (the default, as in CI). HIL_HYBRID_EXCHANGE_MS=2 (5, 8.35, ...) runs the same
# validation at another period with the settings of hil.runtime.period_study.period_settings (the controller, FDNE
# and TSA publishing rates kept in time); `hil bench periods` gives the figures at 1, 2, 5 and 8.35 ms in one table.
TX = float(os.environ.get("HIL_HYBRID_EXCHANGE_MS", "1")) / 1e3


# ----------------------------------------------------------------------------------- the co-simulation run
def _read_harness(h, exchange_s):
    """hil.hybrid_validation.read_cosim on the harness's messages instead of a recording's."""
    return cosim_arrays(h.messages["tsa/buses"], h.messages["tsa/machines"], exchange_s)


@pytest.fixture(scope="module")
def cosim():
    extra = [f"nodes.tsa.interface={os.environ['HIL_HYBRID_INTERFACE']}"] \
        if os.environ.get("HIL_HYBRID_INTERFACE") else []
    if os.environ.get("HIL_HYBRID_EXCHANGE_MS"):
        from hil.runtime.period_study import period_settings

        extra += list(period_settings(CONFIG, TX)[0])
    h = Harness(config.load(CONFIG, [f"run.duration_s={T_END}", *extra])).run()
    assert h.k == h.ctx.n_steps and h.rejects == {n: {} for n in h.rt}, h.rejects
    # the TSA node's reply to exchange k (stamped t_k) is its state at t_k + 1 exchange (TX)
    t, v, rel = _read_harness(h, TX)
    sim, tr = full_reference()
    figs = figures(t, v, rel, (sim, tr), TX)
    print(json.dumps(figs, indent=1))
    if os.environ.get("HIL_HYBRID_FIGURE"):
        _figure(os.environ["HIL_HYBRID_FIGURE"], t, v, rel, tr, figs)
    return t, v, rel, tr, figs


def test_cosim_covers_the_run_and_starts_at_the_power_flow(cosim):
    t, v, rel, tr, figs = cosim
    assert figs["t_end_s"] == pytest.approx(T_END, abs=0.02) and t.size >= 990
    for b in (7, 8, 9):                                     # same starting point as the full model
        assert abs(v[b][0] - tr.vm(b)[0]) < 1e-6
        pre = t < T_FAULT
        assert np.max(np.abs(v[b][pre] - tr.vm(b)[0])) < 1e-4
    assert np.max(np.abs(rel[t < T_FAULT])) < 1e-6


def test_retained_bus_voltages_follow_the_full_tsa(cosim):
    """(a) Source: full-system TSA run (hil.grid). Bus 7, 8, 9 |V| error <= 3 % of pre-fault outside the 20 ms
    interface settling after the fault's application and clearing."""
    figs = cosim[4]
    for b in (7, 8, 9):
        assert figs["v_err_pct"][b] <= 100 * TOL_V, (b, figs["v_err_pct"])


def test_retained_bus_voltages_after_the_interface_transient(cosim):
    """Regression guard, chosen after the measurement (not the acceptance criterion (a)): from 0.1 s after the
    clearing on, and before the fault, bus 7, 8, 9 |V| within 2 % of pre-fault of the full TSA run (measured
    ~1.3 %)."""
    t, v, _, tr, _ = cosim
    m = (t < T_FAULT) | (t >= T_CLEAR + 0.1)
    for b in (7, 8, 9):
        vf = _at(tr.t_s, tr.vm(b), t)
        assert np.max(np.abs(v[b] - vf)[m]) / vf[0] <= 0.02, b


def test_relative_speed_follows_the_full_tsa_coi(cosim):
    """(b) Source: full-system TSA run, group COI speeds {G1, G2}, {G3, G4}. Error <= 15 % of the full peak."""
    figs = cosim[4]
    assert figs["rel_err_pct"] <= 100 * TOL_REL, figs["rel_err_pct"]


def test_inter_area_mode_frequency(cosim):
    """(c) Source: the same damped-sinusoid fit on the full TSA run's COI relative speed. Within 5 %."""
    figs = cosim[4]
    (ff, _), (fc, _) = figs["mode_full"], figs["mode_cosim"]
    assert fc == pytest.approx(ff, rel=TOL_F)
    assert ff == pytest.approx(figs["mode_full_eig"][0], rel=0.02)     # the fit finds the eigenvalue's mode


def test_inter_area_mode_damping(cosim):
    """(c) Source: the same fit on the full TSA run. Damping ratio within 0.03."""
    figs = cosim[4]
    (_, zf), (_, zc) = figs["mode_full"], figs["mode_cosim"]
    assert abs(zc - zf) <= TOL_ZETA


# ---------------------------------------------------------- the comparison can fail: a phasor-domain interface
def emulate(t_end_s=2.0, norton="ok", dft_cycles=0.0):
    """The co-simulation's interface in the phasor domain (no EMT): the TSA node's object (TsaEquivalent) advanced
    each 1 ms with V_b imposed, its I_N returned to a 60 Hz study area (FDNE Y_fdne(60 Hz) at bus 10, the case's
    j0.15/200 MVA transformer, the fixed injection of hil.emt.StudyArea.source_current_pu at the PCC), one exchange
    of latency; optionally V_b averaged over `dft_cycles` cycles (the EMT DFT). norton: 'ok'; 'dropped' (I_N = 0);
    'double' (I_N = the TSA's whole boundary current: the passive part counted twice)."""
    from hil.emt.study_area import StudyArea
    from hil.reduce.config import ReduceConfig
    from hil.reduce.tsa_equivalent import TsaEquivalent
    from hil.nodes import equivalent_cache

    eq = equivalent_cache.load({"equivalent": "", "reduce_config": "configs/reduce/kundur.toml",
                                "cache_dir": "recordings/cache"}, lambda *_: None)
    assert list(ReduceConfig.load("configs/reduce/kundur.toml").study_buses) == [FARM["bus"]]
    y60 = complex(eq.fdnes[0].response([eq.f_hz])[0][0, 0])
    src = {"s_pu": complex(FARM["p_mw"], FARM["q_mvar"]) / 100.0, "v_brk": 0.7}
    zt = 0.15j / 2.0
    te = TsaEquivalent(eq)
    vb = complex(te.vb0[0])
    nwin = max(1, round(dft_cycles / (60.0 * DT)))
    hist = [vb] * nwin
    rel, vr = [], {7: [], 8: [], 9: []}
    for k in range(round(t_end_s / DT)):
        for ev in EVENT:
            if abs(k * DT - ev["t_s"]) < 1e-9:
                te.apply_event(ev)
        r = te.advance(np.array([np.mean(hist[-nwin:])]), DT)
        i_n = {"ok": r.i_norton_pu[10], "dropped": 0j, "double": r.i_boundary_pu[10]}[norton]
        for _ in range(200):                     # study area at 60 Hz: Y_fdne V_b + I_N = i_src, V_pcc = V_b + Zt i
            vp = vb
            for _ in range(60):
                vp = vb + zt * StudyArea.source_current_pu(src, vp)
            vb_new = (StudyArea.source_current_pu(src, vp) - i_n) / y60
            if abs(vb_new - vb) < 1e-12:
                break
            vb = 0.5 * (vb + vb_new)
        vb = vb_new
        hist.append(vb)
        rel.append(r.speed_pu["G3+G4"] - r.speed_pu["G1+G2"])
        for b, trace in vr.items():
            trace.append(abs(r.v_retained_pu[b]))
    t = (np.arange(len(rel)) + 1) * DT
    return t, {b: np.array(x) for b, x in vr.items()}, np.array(rel)


@pytest.fixture(scope="module")
def reference_2s():
    return full_reference(2.0)[1]


def test_emulated_interface_meets_the_tolerances_without_the_dft_delay(reference_2s):
    """The same comparison on the phasor-domain interface with the exchange latency only: it meets (a) and (b), so
    the (b) shortfall of the real run is the DFT delay (with a one-cycle average it exceeds 15 %)."""
    f = compare(*emulate(2.0, "ok", 0.0), reference_2s)
    assert max(f["v_err_pct"].values()) <= 100 * TOL_V and f["rel_err_pct"] <= 100 * TOL_REL, f
    f_dft = compare(*emulate(2.0, "ok", 1.0), reference_2s)
    assert f_dft["rel_err_pct"] > 100 * TOL_REL, f_dft


@pytest.mark.parametrize("norton", ["dropped", "double"])
def test_broken_interface_fails_the_voltage_criterion(reference_2s, norton):
    """Dropping the Norton current, or counting the passive part twice, breaks criterion (a) grossly."""
    t, v, rel = emulate(0.5, norton, 1.0)
    f = compare(t, v, rel, reference_2s)
    assert min(f["v_err_pct"].values()) > 100 * TOL_V * 3, f


# ---------------------------------------------------------------------------------------------------- figure
def _figure(path, t, v, rel, tr, figs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 10))
    ax[0].plot(t, 1e3 * rel, label="co-simulation: aggregate G3+G4 - aggregate G1+G2")
    ax[0].plot(t, 1e3 * coi_rel(tr, t), "--", label="full TSA: COI{G3,G4} - COI{G1,G2}")
    ax[0].set_ylabel("relative speed [1e-3 pu]")
    ax[0].set_title(f"Kundur, farm as fixed 200 MW injection; 3ph fault bus 8, 1.0-1.1 s; max error "
                    f"{figs['rel_err_pct']:.1f} % of peak")
    for a, (lo, hi) in ((ax[1], (0, T_END)), (ax[2], (0.95, 1.5))):
        m = (t >= lo) & (t <= hi)
        for b, c in ((7, "C0"), (8, "C1"), (9, "C2")):
            a.plot(t[m], v[b][m], c, label=f"bus {b} co-simulation")
            a.plot(t[m], _at(tr.t_s, tr.vm(b), t)[m], c + "--", label=f"bus {b} full TSA")
        a.set_ylabel("|V| [pu]")
    ax[2].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
