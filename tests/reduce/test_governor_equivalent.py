"""Governors in the reduced equivalent: the aggregation rule (hil.reduce.aggregate.aggregate_governor), the
[tsa] governors key of the reduction config, and the reduced model's frequency response against the full model."""
import os

import numpy as np
import pytest

from hil.grid import kernels as K
from hil.grid.case import Generator
from hil.grid.tsa import TransientSimulator
from hil.reduce.aggregate import aggregate_governor
from hil.reduce.config import ReduceConfig
from hil.reduce.equivalent import declared
from hil.reduce.equivalent import build_equivalent
from hil.reduce.partition import ReductionError
from hil.reduce.tsa_equivalent import reduced_simulator

from .conftest import CONFIGS


def _gen(name, gv, mbase=100.0):
    return Generator(name, 1, 100.0, machine={"mbase_mva": mbase, "h_s": 5.0}, governor=gv)


def test_aggregate_governor_adds_droop_gains_and_weights_by_turbine_rating():
    """Tn = sum Tn_k; Tn / R = sum Tn_k / R_k (an IEEEG1 unit adds its K); the rest Tn-weighted over the units of
    the model of the largest one; a unit without governor adds nothing."""
    a = {"model": "tgov1", "tn_mva": 1000.0, "r_pu": 0.05, "t1_s": 0.5, "t2_s": 1.0, "t3_s": 3.0, "v_max_pu": 1.0}
    b = {"model": "tgov1", "tn_mva": 500.0, "r_pu": 0.04, "t1_s": 0.2, "t2_s": 2.0, "t3_s": 6.0, "v_max_pu": 1.1}
    c = {"model": "ieeeg1", "tn_mva": 500.0, "k_pu": 10.0, "t3_s": 0.1}
    gens = [_gen("A", a), _gen("B", b, mbase=50.0), _gen("C", c), _gen("D", None)]
    g = aggregate_governor(gens, [100.0, 50.0, 100.0, 100.0], "A+B+C+D")
    assert g["model"] == "tgov1" and g["tn_mva"] == 2000.0
    assert 2000.0 / g["r_pu"] == pytest.approx(1000 / 0.05 + 500 / 0.04 + 500 * 10.0)
    assert g["t1_s"] == pytest.approx((1000 * 0.5 + 500 * 0.2) / 1500)
    assert g["t3_s"] == pytest.approx((1000 * 3.0 + 500 * 6.0) / 1500)
    assert g["v_max_pu"] == pytest.approx((1000 * 1.0 + 500 * 1.1) / 1500)
    assert g["v_min_pu"] == -99.0 and g["dt_pu"] == 0.0          # defaults filled in
    # no tn_mva: the machine rating is the turbine rating
    g2 = aggregate_governor([_gen("A", dict(a, tn_mva=None)), _gen("B", dict(b, tn_mva=None), 300.0)],
                            [100.0, 300.0], "A+B")
    assert g2["tn_mva"] == 400.0 and g2["t1_s"] == pytest.approx(0.275)
    assert aggregate_governor([_gen("D", None)], [100.0]) is None


def _kundur_cfg(governors=None):
    raw = dict(ReduceConfig.load(os.path.join(CONFIGS, "kundur.toml")).raw)
    if governors is not None:
        raw["tsa"] = dict(raw["tsa"], governors=governors)
    return ReduceConfig(raw, "kundur-gov.toml")


def test_kundur_equivalent_has_governors_only_when_asked():
    eq, _ = build_equivalent(_kundur_cfg(), fit=False)
    assert all(m["governor"] is None for m in eq.machines)
    assert "governors" not in eq.tsa_options          # default equivalents are unchanged
    eq, _ = build_equivalent(_kundur_cfg("tgov1_typical"), fit=False)
    assert [m["name"] for m in eq.machines] == ["G1+G2", "G3+G4"]
    for m in eq.machines:
        assert m["governor"]["tn_mva"] == 1800.0 and m["governor"]["r_pu"] == pytest.approx(0.05)
    assert eq.tsa_options["governors"] == "tgov1_typical"


def test_governors_key_is_validated(tmp_path):
    with pytest.raises(ReductionError, match="tsa.governors"):
        _kundur_cfg(3)
    text = open(os.path.join(CONFIGS, "kundur.toml")).read().replace('pss = "on"', 'pss = "on"\ngovernors = "tgov9"')
    p = tmp_path / "k.toml"
    p.write_text(text)
    with pytest.raises(ReductionError, match=r"k.toml: tsa.governors = 'tgov9'.*tgov1_typical"):
        declared(str(p))
    p.write_text(text.replace("tgov9", "off"))
    assert declared(str(p))["boundary"] == [10]


@pytest.mark.reference
def test_reduced_kundur_with_governors_follows_full_model_frequency():
    """Kundur with tgov1_typical on every unit ([tsa] governors = "tgov1_typical"), 200 MW constant-impedance load
    step at the retained bus 9 at 1 s, 30 s at 5 ms, full case against the reduced model (two aggregates with one
    equivalent governor each, study area in the TSA too): the inertia-weighted centre-of-inertia speeds agree within
    5 % of the full model's largest deviation (measured 1.8 %: 3.6e-5 of 2.0e-3 pu) and settle within 2e-5 pu of
    each other."""
    cfg = _kundur_cfg("tgov1_typical")
    eq, ex = build_equivalent(cfg, fit=False)
    o = cfg.tsa_options
    full = TransientSimulator.from_case(ex["case"], pf=ex["pf"], dt_s=0.005, excitation=o["excitation"], pss=o["pss"])
    red = reduced_simulator(eq, ex["case"], dt_s=0.005)
    ev = [{"t_s": 1.0, "type": "load_step", "bus": 9, "dp_mw": 200.0}]
    tf, tr = full.simulate(30.0, ev), red.simulate(30.0, ev)
    assert full.failed_steps == 0 and red.failed_steps == 0

    def coi(traj, sim):
        h = sim.P[:, K.P_H] * sim.P[:, K.P_MSCALE]            # H * machine rating / system base
        return sum(hk * traj.state(n, "omega_pu") for hk, n in zip(h, sim.names)) / h.sum()

    cf, cr = coi(tf, full), coi(tr, red)
    dev = np.abs(cf - 1.0).max()
    assert dev > 1e-3
    assert np.abs(cf - cr).max() <= 0.05 * dev
    assert abs(cf[-1] - cr[-1]) < 2e-5
