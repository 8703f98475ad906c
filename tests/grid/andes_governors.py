"""Kundur Example 12.6 (hil/grid/cases/kundur.json, no wind farm) with a governor on every machine, built in ANDES
as an independent oracle for the TSA engine's TGOV1 and IEEEG1 (tests/grid/test_andes_governors.py).

Both sides: GENROU machines without saturation (saturation is not what is tested here, and the two tools' curves
differ: docs/grid.md), the case's KA 200 exciter (ANDES EXST1) or constant field voltage, D = 0, constant-impedance loads, and a load step at
t_step_s modelled as a shunt conductance `g_step_pu` (system base) switched on by a Toggler at `bus` (ours: a
`fault` event with r_pu = 1/g, x_pu = 0 is exactly that admittance). Only used by tests (ANDES is a test extra).
"""
import math

import numpy as np

from hil.grid.case import load_case
from tests.grid.andes_kundur import run_tds

# ANDES' own IEEEG1 data for Kundur (andes/cases/kundur/kundur_ieeeg1.xlsx, units 1 and 2: single shaft), machine base
IEEEG1_ANDES = {"model": "ieeeg1", "k_pu": 10.0, "t1_s": 1.0, "t2_s": 2.0, "t3_s": 0.1, "uo_pu_s": 0.1,
                "uc_pu_s": -0.1, "p_max_pu": 10.0, "p_min_pu": 0.0, "t4_s": 0.4, "k1": 0.4, "t5_s": 10.0, "k3": 0.6,
                "t6_s": 0.05, "k5": 0.0, "t7_s": 0.1, "k7": 0.0}


def our_case(governor: dict):
    """Our Kundur case (no wind), saturation off, `governor` on every machine, exciters unlimited (the case's
    ST1A: TR 0.01 s, KA 200; ANDES' EXST1 2.0 cannot limit its output, docs/grid.md)."""
    case = load_case("kundur", wind=False)
    for g in case.generators:
        g.machine = dict(g.machine, sat_a=0.0, sat_b=0.0)
        g.governor = dict(governor)
        g.exciter = dict(g.exciter, efd_max_pu=99.0, efd_min_pu=-99.0)
    return case


def build(governor: dict, bus: int, g_step_pu: float, t_step_s: float, exciter: bool):
    import andes
    andes.config_logger(stream_level=40)
    case = our_case(governor)
    ss = andes.System()
    vn = {b.id: b.base_kv for b in case.buses}
    for b in case.buses:
        ss.add("Bus", {"idx": b.id, "name": f"B{b.id}", "Vn": b.base_kv, "v0": b.vm_pu, "a0": math.radians(b.va_deg)})
    for i, br in enumerate(case.branches):
        ss.add("Line", {"idx": f"L{i}", "bus1": br.from_bus, "bus2": br.to_bus, "r": br.r_pu, "x": br.x_pu,
                        "b": br.b_pu, "trans": 1 if br.kind == "transformer" else 0, "tap": br.ratio,
                        "Vn1": vn[br.from_bus], "Vn2": vn[br.to_bus]})
    for b in case.buses:
        if b.bs_mvar:
            ss.add("Shunt", {"idx": f"SH{b.id}", "bus": b.id, "b": b.bs_mvar / 100.0, "Vn": b.base_kv})
    ss.add("Shunt", {"idx": "STEP", "bus": bus, "g": g_step_pu, "Vn": vn[bus], "u": 0})
    ss.add("Toggler", {"idx": "T1", "model": "Shunt", "dev": "STEP", "t": t_step_s})
    for k, ld in enumerate(case.loads):
        ss.add("PQ", {"idx": f"PQ{k}", "bus": ld.bus, "p0": ld.p_mw / 100, "q0": ld.q_mvar / 100, "Vn": vn[ld.bus]})
    for g in case.generators:
        md = g.machine
        common = {"idx": g.name, "bus": g.bus, "Sn": md["mbase_mva"], "Vn": 20.0, "v0": g.vset_pu, "p0": g.p_mw / 100}
        if g.bus == 3:
            ss.add("Slack", dict(common, a0=math.radians(-6.8)))
        else:
            ss.add("PV", common)
        ss.add("GENROU", {"idx": f"GR{g.name}", "bus": g.bus, "gen": g.name, "Sn": md["mbase_mva"], "Vn": 20.0,
                          "M": 2 * md["h_s"], "D": 0.0, "ra": md["ra_pu"], "xl": md["xl_pu"], "xd": md["xd_pu"],
                          "xq": md["xq_pu"], "xd1": md["xd1_pu"], "xq1": md["xq1_pu"], "xd2": md["xd2_pu"],
                          "xq2": md["xq2_pu"], "Td10": md["td01_s"], "Tq10": md["tq01_s"], "Td20": md["td02_s"],
                          "Tq20": md["tq02_s"], "S10": 0.0, "S12": 0.0})
        if exciter:
            ex = g.exciter
            ss.add("EXST1", {"idx": f"EX{g.name}", "syn": f"GR{g.name}", "TR": ex["tr_s"], "VIMAX": 99.0,
                             "VIMIN": -99.0, "TC": 1.0, "TB": 1.0, "KA": ex["ka"], "TA": 0.001,
                             "VRMAX": 99.0, "VRMIN": -99.0, "KC": 0.0, "KF": 0.0, "TF": 1.0})
        gv = g.governor
        if gv["model"] == "tgov1":
            ss.add("TGOV1", {"idx": f"TG{g.name}", "syn": f"GR{g.name}", "R": gv["r_pu"], "T1": gv["t1_s"],
                             "T2": gv["t2_s"], "T3": gv["t3_s"], "VMAX": gv["v_max_pu"], "VMIN": gv["v_min_pu"],
                             "Dt": gv.get("dt_pu", 0.0)})
        else:
            # ANDES 2.0 converts K, PMAX, PMIN to the system base (power=True) but takes UO, UC as given, i.e. on
            # the 100 MVA system base: convert our machine-base rates so both limit the same MW/s
            sn = md["mbase_mva"]
            ss.add("IEEEG1", {"idx": f"TG{g.name}", "syn": f"GR{g.name}", "K": gv["k_pu"], "T1": gv["t1_s"],
                              "T2": gv["t2_s"], "T3": gv["t3_s"], "UO": gv["uo_pu_s"] * sn / 100.0,
                              "UC": gv["uc_pu_s"] * sn / 100.0,
                              "PMAX": gv["p_max_pu"], "PMIN": gv["p_min_pu"], "T4": gv["t4_s"], "K1": gv["k1"],
                              "K2": 0.0, "T5": gv["t5_s"], "K3": gv["k3"], "K4": 0.0, "T6": gv["t6_s"],
                              "K5": gv["k5"], "K6": 0.0, "T7": gv["t7_s"], "K7": gv["k7"], "K8": 0.0})
    ss.setup()
    return ss


def run(governor: dict, bus: int = 7, g_step_pu: float = 2.0, t_step_s: float = 1.0, t_end_s: float = 20.0,
        h_s: float = 0.005, exciter: bool = True):
    """ANDES run: dict with t_s, omega_pu (time x 4), pm_pu (time x 4, machine base), names. exciter: EXST1
    (TA 0.001 s, ANDES needs TA > 0) or none (constant field voltage)."""
    ss = build(governor, bus, g_step_pu, t_step_s, exciter)
    ts = run_tds(ss, t_end_s, h_s)
    t = np.asarray(ts.t)
    w = np.asarray(ts.x[:, ss.GENROU.omega.a])
    tm = np.asarray(ts.y[:, ss.GENROU.tm.a]) * 100.0 / np.asarray(ss.GENROU.Sn.v)   # system -> machine base
    return {"t_s": t, "omega_pu": w, "pm_pu": tm, "names": list(ss.GENROU.gen.v)}
