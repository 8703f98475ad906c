"""Reduced against full, both in the TSA engine, for the paper's validation event (Kundur, bolted three-phase fault
at bus 8 at 0.1 s for 0.1 s), and the decomposition check at the power-flow point."""
import numpy as np
import pytest

from hil.grid.smallsignal import analyse
from hil.grid.tsa import TransientSimulator
from hil.reduce.tsa_equivalent import TsaEquivalent, reduced_simulator

EVENT = [{"t_s": 0.1, "type": "fault", "bus": 8}, {"t_s": 0.2, "type": "clear_fault", "bus": 8}]
H = {"G1": 6.5, "G2": 6.5, "G3": 6.175, "G4": 6.175}


@pytest.fixture(scope="module")
def runs(kundur_built):
    cfg, eq, ex = kundur_built
    o = cfg.tsa_options
    full = TransientSimulator.from_case(ex["case"], pf=ex["pf"], dt_s=o["dt_s"], excitation=o["excitation"],
                                        pss=o["pss"])
    red = reduced_simulator(eq, ex["case"], dt_s=o["dt_s"])
    modes = (analyse(full)[1], analyse(red)[1])
    tf, tr = full.simulate(10.0, EVENT), red.simulate(10.0, EVENT)
    assert full.failed_steps == 0 and red.failed_steps == 0
    assert np.array_equal(tf.t_s, tr.t_s)
    return eq, tf, tr, modes


@pytest.mark.reference
def test_bus7_rms_voltage_follows_full_model(runs):
    """Issue 4: bus 7 RMS voltage error <= 2 % of its pre-fault value over 10 s (measured ~0.6 %)."""
    eq, tf, tr, _ = runs
    v_f, v_r = tf.vm(7), tr.vm(7)
    assert abs(v_r[0] - v_f[0]) < 1e-9
    assert np.max(np.abs(v_f - v_r)) / v_f[0] <= 0.02


def _coi(tf, names):
    return sum(H[n] * tf.state(n, "omega_pu") for n in names) / sum(H[n] for n in names)


@pytest.mark.reference
def test_relative_speed_of_aggregates_follows_full_model(runs):
    """Issue 4: relative speed of G3's aggregate w.r.t. G2's aggregate; the full model's counterpart of an aggregate
    is its group's inertia-weighted centre-of-inertia speed. Error <= 10 % of the full model's peak (measured ~4 %)."""
    eq, tf, tr, _ = runs
    full_rel = _coi(tf, ["G3", "G4"]) - _coi(tf, ["G1", "G2"])
    red_rel = tr.state("G3+G4", "omega_pu") - tr.state("G1+G2", "omega_pu")
    assert np.max(np.abs(full_rel)) > 5e-4          # the event does excite the inter-area swing
    assert np.max(np.abs(full_rel - red_rel)) <= 0.10 * np.max(np.abs(full_rel))


@pytest.mark.reference
@pytest.mark.xfail(strict=True, reason="the full model's w3 - w2 carries the two local modes (1.13, 1.14 Hz) that a "
                                        "two-machine aggregate cannot have: error ~31 % of peak (docs/reduction.md)")
def test_relative_speed_g3_g2_literal(runs):
    eq, tf, tr, _ = runs
    full_rel = tf.state("G3", "omega_pu") - tf.state("G2", "omega_pu")
    red_rel = tr.state("G3+G4", "omega_pu") - tr.state("G1+G2", "omega_pu")
    assert np.max(np.abs(full_rel - red_rel)) <= 0.10 * np.max(np.abs(full_rel))


@pytest.mark.reference
def test_inter_area_mode_within_5_percent(runs):
    """Issue 4: inter-area mode frequency of the reduced model within 5 % of the full model's (measured 1.5 %)."""
    _, _, _, (mf, mr) = runs
    inter_full = min(mf, key=lambda m: m.freq_hz)
    inter_red = min(mr, key=lambda m: m.freq_hz)
    assert set(inter_full.dominant_machines) == {"G1", "G2", "G3", "G4"}
    assert len(mr) == 1        # the aggregates keep only the inter-area mode
    assert inter_red.freq_hz == pytest.approx(inter_full.freq_hz, rel=0.05)


def _full_boundary_current(case, pf, part):
    """Boundary currents into the external area from the full network (external branches, shunts, loads at the
    boundary as impedances), computed branch by branch from the case data."""
    idx = {b: i for i, b in enumerate(pf.bus_ids)}
    V = pf.v
    out = []
    for b in part.boundary:
        s = 0j
        for br in part.external_branches:
            ys = 1 / complex(br.r_pu, br.x_pu)
            tap = br.ratio * np.exp(1j * np.deg2rad(br.shift_deg))
            bc = 1j * br.b_pu / 2
            f, t = idx[br.from_bus], idx[br.to_bus]
            if br.from_bus == b:
                s += (ys + bc) / abs(tap) ** 2 * V[f] - ys / np.conj(tap) * V[t]
            if br.to_bus == b:
                s += -ys / tap * V[f] + (ys + bc) * V[t]
        bus = next(x for x in case.buses if x.id == b)
        s += complex(bus.gs_mw, bus.bs_mvar) / case.base_mva * V[idx[b]]
        for ld in case.loads:
            if ld.bus == b:
                s += complex(ld.p_mw, -ld.q_mvar) / case.base_mva / abs(V[idx[b]]) ** 2 * V[idx[b]]
        out.append(s)
    return np.array(out)


@pytest.mark.reference
def test_decomposition_fdne_plus_norton_equals_full_boundary_current(kundur_built):
    """Issue 4: Y_fdne(60 Hz) V_b + I_N = the full network's boundary current at the power-flow point (0.5 %),
    after the TSA equivalent has run 0.5 s at that point (it must stay there)."""
    cfg, eq, ex = kundur_built
    te = TsaEquivalent(eq)
    V = dict(zip(ex["pf"].bus_ids, ex["pf"].v))
    vb = np.array([V[b] for b in eq.boundary])
    for _ in range(50):
        r = te.advance(vb, 0.01)
    i_full = _full_boundary_current(ex["case"], ex["pf"], ex["partition"])
    y60 = eq.fdnes[0].response([eq.f_hz])[0]
    total = y60 @ vb + np.array([r.i_norton_pu[b] for b in eq.boundary])
    assert np.max(np.abs(total - i_full)) / np.max(np.abs(i_full)) < 5e-3
    # the FDNE part is large and the Norton part is not a small correction: both are needed (no double counting
    # would show as total = 2 x passive part)
    assert np.abs(y60 @ vb)[0] > 5 * np.abs(i_full)[0]
    assert all(abs(w - 1.0) < 1e-8 for w in r.speed_pu.values())
    assert abs(r.v_retained_pu[7] - V[7]) < 1e-8


@pytest.mark.reference
def test_tsa_equivalent_driven_by_full_model_boundary_voltage(kundur_built):
    """Co-simulation use: drive the equivalent with the full model's bus-10 voltage through the fault event;
    its boundary current follows the full model's (exact before the fault, within 10 % of the pre-fault current
    from 0.5 s on; during the fault the aggregate's sub-transient response differs, ~30 %)."""
    cfg, eq, ex = kundur_built
    full = TransientSimulator.from_case(ex["case"], pf=ex["pf"], dt_s=0.001, pss="on")
    te = TsaEquivalent(eq)
    i10, i12 = full.net.index[10], full.net.index[12]
    Y = full.net.y_pu
    err = []
    i0 = None
    for k in range(2000):
        if k == 100:
            full.apply_fault(8); te.apply_fault(8)
        if k == 200:
            full.clear_fault(8); te.clear_fault(8)
        full.advance(dt_s=0.001)
        Vf = full.bus_voltages()
        r = te.advance({10: Vf[i10]}, 0.001)
        ib = Y[i10] @ Vf - (Y[i10, i12] * Vf[i12] - Y[i10, i12] * Vf[i10])   # drop the study-area transformer
        i0 = abs(ib) if i0 is None else i0
        err.append(abs(r.i_boundary_pu[10] - ib) / i0)
    err = np.array(err)
    assert err[:100].max() < 1e-8
    assert err[500:].max() < 0.10
    with pytest.raises(Exception, match="boundary"):
        te.apply_fault(10)
    with pytest.raises(Exception, match="not retained"):
        te.apply_fault(5)
