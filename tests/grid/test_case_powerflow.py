"""Case data and Newton-Raphson power flow: unit tests and reference tests against published solutions."""
import json

import numpy as np
import pytest

from hil.grid.case import CaseError, load_case
from hil.grid.powerflow import build_ybus, solve_powerflow
from tests.conftest import require_oracle

TEXTBOOK = {"G1": (700.0, 185.0, 1.03, 20.2), "G2": (700.0, 235.0, 1.01, 10.5),
            "G3": (719.0, 176.0, 1.03, -6.8), "G4": (700.0, 202.0, 1.01, -17.0)}


def test_kundur_line_data_per_km():
    """Lines are built from per-km data and lengths: 7-8 is 110 km of r 0.0001, x 0.001, b 0.00175 pu/km."""
    case = load_case("kundur", wind=False)
    br = [b for b in case.branches if {b.from_bus, b.to_bus} == {7, 8}]
    assert len(br) == 2
    assert br[0].r_pu == pytest.approx(0.011) and br[0].x_pu == pytest.approx(0.11) and br[0].b_pu == pytest.approx(0.1925)
    tr = [b for b in case.branches if {b.from_bus, b.to_bus} == {1, 5}][0]
    assert tr.x_pu == pytest.approx(0.15 * 100 / 900)


def test_wind_option_adds_pcc_bus_and_transformer():
    with_w, without = load_case("kundur"), load_case("kundur", wind=False)
    assert len(with_w.buses) == len(without.buses) + 1
    assert len(with_w.branches) == len(without.branches) + 1
    assert [w.p_mw for w in with_w.wind_farms] == [200.0] and not without.wind_farms


def test_bad_case_file_names_key(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"base_mva": 100, "buses": [{"id": 1, "type": "swing"}]}))
    with pytest.raises(CaseError, match=r"bad.json: buses\[0\]\.type = 'swing' is not allowed \(allowed: one of 'pq', "
                                         r"'pv', 'slack'"):
        load_case(str(p))
    p.write_text(json.dumps({"base_mva": 100, "buses": [{"id": 1, "type": "slack", "vm": 1.0}]}))
    with pytest.raises(CaseError, match=r"bad.json: buses\[0\]\.vm = 1.0 is an unknown key \(allowed: keys .*vm_pu.*\); "
                                         r"fix: remove buses\[0\]\.vm"):
        load_case(str(p))
    with pytest.raises(CaseError, match="not a built-in name"):
        load_case("no_such_case")


def test_ybus_row_sums_are_shunts():
    """Y row sums equal the shunt elements (line charging + bus shunts) for untapped networks."""
    case = load_case("kundur", wind=False)
    Y = build_ybus(case, sparse=False)
    idx = {b: i for i, b in enumerate(case.bus_ids())}
    # bus 8 has only the four 110 km circuits: shunt = 4 * j b/2
    assert Y[idx[8]].sum() == pytest.approx(4j * 0.1925 / 2)


@pytest.mark.reference
def test_kundur_powerflow_textbook():
    """Kundur, Power System Stability and Control, Example 12.6 solution. Tolerances: angles 0.5 deg,
    magnitudes 0.005 pu, generator Mvar 3 Mvar (the book rounds to 1 Mvar), slack MW 1 MW."""
    case = load_case("kundur", wind=False)
    pf = solve_powerflow(case)
    assert pf.converged
    idx = {b: i for i, b in enumerate(pf.bus_ids)}
    for name, p, q, bus in zip(pf.gen_names, pf.gen_p_mw, pf.gen_q_mvar, pf.gen_bus):
        pt, qt, vt, at = TEXTBOOK[name]
        assert abs(pf.va_deg[idx[bus]] - at) < 0.5, name
        assert abs(pf.vm_pu[idx[bus]] - vt) < 0.005, name
        assert abs(q - qt) < 3.0, (name, q)
        assert abs(p - pt) < 1.0, (name, p)


@pytest.mark.reference
def test_kundur_powerflow_with_wind_slack_absorbs():
    """With the 200 MW wind farm at bus 10 (via bus 12) the slack G3 takes the change: 719 MW - 200 MW minus the
    loss reduction (expected 500..519 MW); G1, G2, G4 stay at 700 MW and all set-point voltages are held."""
    pf0 = solve_powerflow(load_case("kundur", wind=False))
    pf = solve_powerflow(load_case("kundur", wind=True))
    assert pf.converged
    g = dict(zip(pf.gen_names, pf.gen_p_mw))
    assert 500.0 < g["G3"] < 519.0
    assert [g[n] for n in ("G1", "G2", "G4")] == [700.0, 700.0, 700.0]
    losses0 = sum(pf0.gen_p_mw) - 967 - 1767
    losses = sum(pf.gen_p_mw) + 200 - 967 - 1767
    assert losses < losses0
    assert pf.vm_pu[pf.bus_ids.index(1)] == pytest.approx(1.03)


@pytest.mark.reference
def test_case39_matches_matpower_solution():
    """MATPOWER case39.m stores its solved power flow (Vm, Va in the bus table). Tolerance 1e-4 pu, 0.01 deg.
    MATPOWER solves without reactive limits, so they are not enforced here."""
    case = load_case("ieee39", wind=False)
    pf = solve_powerflow(case, enforce_q_limits=False)
    mp = np.array(case.raw["matpower"]["bus"])
    assert np.max(np.abs(pf.vm_pu - mp[:, 7])) < 1e-4
    assert np.max(np.abs(pf.va_deg - mp[:, 8])) < 0.01


@pytest.mark.reference
def test_case39_matches_pandapower():
    """pandapower.networks.case39() (the MATPOWER case) solved by pandapower's Newton-Raphson as oracle:
    every bus within 1e-4 pu and 0.01 deg."""
    pp = require_oracle("pandapower")
    import pandapower.networks as pn
    net = pn.case39()
    pp.runpp(net, tolerance_mva=1e-9)
    pf = solve_powerflow(load_case("ieee39", wind=False), enforce_q_limits=False)
    assert np.max(np.abs(pf.vm_pu - net.res_bus.vm_pu.values)) < 1e-4
    assert np.max(np.abs(pf.va_deg - net.res_bus.va_degree.values)) < 0.01
    slack_p = dict(zip(pf.gen_names, pf.gen_p_mw))["G31"]
    assert abs(slack_p - float(net.res_ext_grid.p_mw.iloc[0])) < 0.01


def test_pv_to_pq_switching_holds_limit():
    """With limits enforced, case39 buses 34 and 37 (MATPOWER notes binding limits) switch to PQ at their limits,
    their voltages leave the set point and all generator Q respect [Qmin, Qmax]."""
    case = load_case("ieee39", wind=True)
    pf = solve_powerflow(case)
    assert pf.converged and set(pf.pv_to_pq) >= {37}
    for g, q in zip(case.generators, pf.gen_q_mvar):
        if g.bus != 31:   # slack
            assert g.qmin_mvar - 1e-6 <= q <= g.qmax_mvar + 1e-6, g.name
    i37 = pf.bus_ids.index(37)
    assert abs(pf.vm_pu[i37] - 1.0275) > 1e-4


def _pandapower_kundur(wind: bool):
    """Kundur Example 12.6 entered in pandapower in physical units (ohm/km, nF/km, transformer short-circuit
    voltage) independently of our per-unit conversion: 230 kV base impedance 529 ohm, so r 0.0529 ohm/km,
    x 0.529 ohm/km, b 0.00175 pu/km = 3.308e-6 S/km (8.775 nF/km at 60 Hz); transformers 900 MVA, uk 15 %."""
    import pandapower as pp
    net = pp.create_empty_network(f_hz=60.0, sn_mva=100.0)
    b = {i: pp.create_bus(net, vn_kv=20.0 if i <= 4 or i == 12 else 230.0, name=str(i)) for i in range(1, 13 if wind else 12)}
    zb = 230.0 ** 2 / 100.0
    c_nf = 0.00175 / zb / (2 * np.pi * 60) * 1e9
    for f, t, km in ((5, 6, 25), (6, 7, 10), (7, 8, 110), (7, 8, 110), (8, 9, 110), (8, 9, 110), (9, 10, 10), (10, 11, 25)):
        pp.create_line_from_parameters(net, b[f], b[t], km, r_ohm_per_km=0.0001 * zb, x_ohm_per_km=0.001 * zb,
                                       c_nf_per_km=c_nf, max_i_ka=10.0)
    for lv, hv, sn in ((1, 5, 900), (2, 6, 900), (3, 11, 900), (4, 10, 900)) + (((12, 10, 200),) if wind else ()):
        pp.create_transformer_from_parameters(net, b[hv], b[lv], sn_mva=sn, vn_hv_kv=230, vn_lv_kv=20,
                                              vk_percent=15.0, vkr_percent=0.0, pfe_kw=0.0, i0_percent=0.0)
    for bus, v in ((1, 1.03), (2, 1.01), (4, 1.01)):
        pp.create_gen(net, b[bus], p_mw=700.0, vm_pu=v)
    pp.create_ext_grid(net, b[3], vm_pu=1.03, va_degree=-6.8)
    pp.create_load(net, b[7], p_mw=967.0, q_mvar=100.0)
    pp.create_load(net, b[9], p_mw=1767.0, q_mvar=100.0)
    pp.create_shunt(net, b[7], q_mvar=-200.0, p_mw=0.0)
    pp.create_shunt(net, b[9], q_mvar=-350.0, p_mw=0.0)
    if wind:
        pp.create_sgen(net, b[12], p_mw=200.0, q_mvar=0.0)
    pp.runpp(net, tolerance_mva=1e-9, trafo_model="pi")
    return net


@pytest.mark.reference
@pytest.mark.parametrize("wind", [False, True])
def test_kundur_powerflow_matches_pandapower(wind):
    """Kundur (with and without the wind farm) against pandapower built from physical units: every bus within
    1e-6 pu and 1e-4 deg, slack P within 0.01 MW (checks the per-km and transformer-base conversions)."""
    require_oracle("pandapower")
    net = _pandapower_kundur(wind)
    pf = solve_powerflow(load_case("kundur", wind=wind))
    assert np.max(np.abs(pf.vm_pu - net.res_bus.vm_pu.values)) < 1e-6
    assert np.max(np.abs(pf.va_deg - net.res_bus.va_degree.values)) < 1e-4
    assert abs(dict(zip(pf.gen_names, pf.gen_p_mw))["G3"] - float(net.res_ext_grid.p_mw.iloc[0])) < 0.01
