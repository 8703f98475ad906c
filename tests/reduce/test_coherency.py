"""Slow coherency and aggregation."""
import numpy as np
import pytest

from hil.grid.case import load_case
from hil.grid.powerflow import solve_powerflow
from hil.reduce.aggregate import ExternalReduction
from hil.reduce.coherency import slow_coherency
from hil.reduce.partition import partition


@pytest.mark.reference
def test_kundur_two_areas_by_eigen_gap():
    """Chow's slow coherency on Kundur's system gives the two areas {G1, G2}, {G3, G4}; the classical-model
    inter-area mode is 0.54 Hz (Kundur Example 12.6, manual excitation: 0.545 Hz; tolerance 5 %)."""
    c = load_case("kundur")
    coh = slow_coherency(c, solve_powerflow(c))
    assert coh.chosen_by == "eigen-gap" and coh.n_groups == 2
    assert sorted(map(sorted, coh.groups)) == [["G1", "G2"], ["G3", "G4"]]
    assert coh.mode_freq_hz[0] == pytest.approx(0.0, abs=1e-3)
    assert coh.mode_freq_hz[1] == pytest.approx(0.545, rel=0.05)
    assert coh.eigen_gap > 1.5


def test_set_number_of_groups_and_bounds():
    c = load_case("ieee39")
    pf = solve_powerflow(c)
    coh = slow_coherency(c, pf, n_groups=4)
    assert coh.n_groups == 4 and sorted(n for g in coh.groups for n in g) == sorted(coh.machine_names)
    with pytest.raises(ValueError):
        slow_coherency(c, pf, n_groups=11)


def test_aggregation_identical_machines_and_pf_preserved():
    """Identical machines aggregate to the same per-unit data on the summed rating; H is inertia-weighted; the
    Kron-reduced network keeps the power-flow voltages (boundary currents are exact, checked elsewhere)."""
    c = load_case("kundur")
    pf = solve_powerflow(c)
    p = partition(c, [12], [7, 8])
    red = ExternalReduction(c, pf, p, [["G1", "G2"], ["G3", "G4"]])
    m1, m2 = red.machines
    assert m1["machine"]["mbase_mva"] == 1800.0
    assert m1["machine"]["h_s"] == pytest.approx(6.5) and m2["machine"]["h_s"] == pytest.approx(6.175)
    for k in ("xd_pu", "xd1_pu", "xd2_pu", "ra_pu"):     # parallel of two equal ones on a doubled base (|a_k| ~ 1)
        assert m1["machine"][k] == pytest.approx(c.generators[0].machine[k], rel=0.03)
    s = {n: complex(pp, q) / 100 for n, pp, q in zip(pf.gen_names, pf.gen_p_mw, pf.gen_q_mvar)}
    assert m1["s_pu"] == pytest.approx(s["G1"] + s["G2"])
    # current balance at the retained buses with the machines' injections and the kept ZIP loads (at PF voltage)
    inj = red.y_red @ red.v0
    nb = len(p.boundary)
    for m in red.machines:
        k = red.retained.index(m["bus"])
        assert inj[k] == pytest.approx(np.conj(m["s_pu"] / red.v0[k]), abs=1e-9)
    assert set(red.merged_to) == {1, 2, 3, 4} and set(red.eliminated) == {5, 6, 9, 11}
    assert red.retained == [10, 7, 8, 101, 102]
