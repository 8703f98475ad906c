"""Partition and the exact passive external admittance."""
import numpy as np
import pytest

from hil.grid.case import load_case
from hil.grid.powerflow import solve_powerflow
from hil.reduce.partition import PassiveExternal, ReductionError, branch_stamp, partition


def _pe(name, study, retained=()):
    c = load_case(name)
    pf = solve_powerflow(c)
    p = partition(c, study, retained)
    return c, pf, p, PassiveExternal(c, p, dict(zip(pf.bus_ids, pf.v)))


def test_boundaries_follow_from_study_area():
    c = load_case("kundur")
    p = partition(c, [12], [7, 8])
    assert p.boundary == [10] and p.retained == [7, 8] and 12 not in p.external
    assert [(b.from_bus, b.to_bus) for b in p.study_branches] == [(12, 10)]
    p = partition(load_case("ieee39"), [40, 41], [14])
    assert p.boundary == [17, 26]
    p = partition(c, [12, 10], [])            # a larger study area: three boundary buses (multi-port)
    assert p.boundary == [4, 9, 11]


@pytest.mark.parametrize("study,retained,match", [([99], [], "not in case"), ([12], [12], "in the study area"),
                                                  ([1, 12], [], "inside the study area"), ([], [], "empty")])
def test_partition_errors_are_clear(study, retained, match):
    with pytest.raises(ReductionError, match=match):
        partition(load_case("kundur"), study, retained)


@pytest.mark.reference
def test_distributed_line_equals_fine_pi_cascade():
    """Independent check of the exact two-port: a cascade of 400 pi sections of the 110 km Kundur line converges to
    the distributed-parameter stamp (tolerance 0.1 % up to 2 kHz; the pi-section error falls as 1/sections^2)."""
    c = load_case("kundur")
    br = next(b for b in c.branches if {b.from_bus, b.to_bus} == {7, 8})
    for f in (60.0, 500.0, 2000.0):
        w = f / c.f_hz
        ex = branch_stamp(br, w)
        m = 400
        z = complex(br.r_pu, br.x_pu * w) / m
        y = 1j * br.b_pu * w / m
        # ABCD of one section, cascade, convert to Y
        abcd = np.array([[1 + z * y / 2, z], [y * (1 + z * y / 4), 1 + z * y / 2]])
        T = np.linalg.matrix_power(abcd, m)
        A, B, C, D = T.ravel()
        Ycas = np.array([[D / B, -1 / B], [-1 / B, A / B]])   # det T = 1
        assert np.max(np.abs(ex - Ycas)) / np.max(np.abs(ex)) < 1e-3


@pytest.mark.reference
def test_passive_admittance_at_60hz_matches_network_with_shorted_sources():
    """At 60 Hz the exact (distributed) admittance is within 0.5 % of the pi-section network with machines as
    R + jX'' and loads as impedances, built independently from the full case Ybus (Schur complement)."""
    c, pf, p, pe = _pe("kundur", [12])
    from hil.grid.powerflow import build_ybus
    Y = build_ybus(c, sparse=False).astype(complex)
    idx = {b: i for i, b in enumerate(pf.bus_ids)}
    V = pf.v
    for ld in c.loads:
        i = idx[ld.bus]
        Y[i, i] += complex(ld.p_mw, -ld.q_mvar) / 100 / abs(V[i]) ** 2
    for g in c.generators:
        i = idx[g.bus]
        Y[i, i] += 1 / (complex(g.machine["ra_pu"], g.machine["xd2_pu"]) / 9.0)
    keep = [idx[b] for b in p.external]
    # remove the study area: drop bus 12 and the 12-10 transformer
    i10, i12 = idx[10], idx[12]
    Y[i10, i10] -= -Y[i10, i12]
    Ye = Y[np.ix_(keep, keep)]
    b = [p.external.index(10)]
    e = [k for k in range(len(keep)) if k not in b]
    y_ref = Ye[np.ix_(b, b)] - Ye[np.ix_(b, e)] @ np.linalg.solve(Ye[np.ix_(e, e)], Ye[np.ix_(e, b)])
    y = pe.admittance([60.0])[0]
    assert abs(y[0, 0] - y_ref[0, 0]) / abs(y_ref[0, 0]) < 5e-3
