"""Build Kundur Example 12.6 (from hil/grid/cases/kundur.json, no wind farm) in ANDES as an independent oracle.

Only used by tests (ANDES is a test extra). Loads are constant impedance (ANDES' TDS default) and the comparison run
of our engine uses load_model="z" to match. Exciter: ANDES EXST1 with TR 0.01, KA 200, TA 0.001 (ANDES needs TA > 0),
no input limit, lead-lag cancelled (TB = TC), KC = KF = 0, output limits as in our case. Saturation: our exponential
Kundur curve evaluated at 1.0 and 1.2 pu gives ANDES' S10 and S12 (ANDES fits a quadratic through them).
"""
import math

import numpy as np

from hil.grid.case import load_case


def sat_points(a, b, t1):
    """S(psi) = psi_I(psi) / psi of Kundur's exponential saturation at psi = 1.0 and 1.2 pu."""
    f = lambda p: a * math.exp(b * (p - t1)) / p if p > t1 else 0.0
    return f(1.0), f(1.2)


def build(manual_excitation: bool = False, tf_s: float = 1.0, tc_s: float = 1.1, fault_bus: int = 8,
          exciter: str = "exst1"):
    """exciter: "exst1" (TR 0.01, KA 200, TA 0.001; its output limiter acts on the rate-feedback signal in ANDES 2.0,
    so it never binds with KF = 0) or "sexs" (KA 200 with a 0.01 s anti-windup lag limited to the case ceiling;
    compare with our ST1A with TR = 0, TA = 0.01 s)."""
    import andes
    andes.config_logger(stream_level=40)
    case = load_case("kundur", wind=False)
    ss = andes.System()
    for b in case.buses:
        ss.add("Bus", {"idx": b.id, "name": f"B{b.id}", "Vn": b.base_kv, "v0": b.vm_pu, "a0": math.radians(b.va_deg)})
    for i, br in enumerate(case.branches):
        trans = 1 if br.kind == "transformer" else 0
        vn = {b.id: b.base_kv for b in case.buses}
        ss.add("Line", {"idx": f"L{i}", "bus1": br.from_bus, "bus2": br.to_bus, "r": br.r_pu, "x": br.x_pu,
                        "b": br.b_pu, "trans": trans, "tap": br.ratio, "Vn1": vn[br.from_bus], "Vn2": vn[br.to_bus]})
    for b in case.buses:
        if b.bs_mvar:
            ss.add("Shunt", {"idx": f"SH{b.id}", "bus": b.id, "b": b.bs_mvar / 100.0, "Vn": b.base_kv})
    for k, ld in enumerate(case.loads):
        ss.add("PQ", {"idx": f"PQ{k}", "bus": ld.bus, "p0": ld.p_mw / 100, "q0": ld.q_mvar / 100, "Vn": 230.0})
    for g in case.generators:
        md = g.machine
        common = {"idx": g.name, "bus": g.bus, "Sn": md["mbase_mva"], "Vn": 20.0, "v0": g.vset_pu, "p0": g.p_mw / 100}
        if g.bus == 3:
            ss.add("Slack", dict(common, a0=math.radians(-6.8)))
        else:
            ss.add("PV", common)
        s10, s12 = sat_points(md["sat_a"], md["sat_b"], md["sat_psi_t1_pu"])
        ss.add("GENROU", {"idx": f"GR{g.name}", "bus": g.bus, "gen": g.name, "Sn": md["mbase_mva"], "Vn": 20.0,
                          "M": 2 * md["h_s"], "D": 0.0, "ra": md["ra_pu"], "xl": md["xl_pu"], "xd": md["xd_pu"],
                          "xq": md["xq_pu"], "xd1": md["xd1_pu"], "xq1": md["xq1_pu"], "xd2": md["xd2_pu"],
                          "xq2": md["xq2_pu"], "Td10": md["td01_s"], "Tq10": md["tq01_s"], "Td20": md["td02_s"],
                          "Tq20": md["tq02_s"], "S10": s10, "S12": s12})
        if not manual_excitation and exciter == "sexs":
            ex = g.exciter
            ss.add("SEXS", {"idx": f"EX{g.name}", "syn": f"GR{g.name}", "TATB": 1.0, "TB": 1.0, "K": ex["ka"],
                            "TE": ex["tr_s"], "EMIN": ex["efd_min_pu"], "EMAX": ex["efd_max_pu"]})
        elif not manual_excitation:
            ex = g.exciter
            ss.add("EXST1", {"idx": f"EX{g.name}", "syn": f"GR{g.name}", "TR": ex["tr_s"], "VIMAX": 99.0,
                             "VIMIN": -99.0, "TC": 1.0, "TB": 1.0, "KA": ex["ka"], "TA": 0.001,
                             "VRMAX": ex["efd_max_pu"], "VRMIN": ex["efd_min_pu"], "KC": 0.0, "KF": 0.0, "TF": 1.0})
    ss.add("Fault", {"idx": "F1", "bus": fault_bus, "tf": tf_s, "tc": tc_s, "xf": 1e-4, "rf": 0.0})
    ss.setup()
    return ss


def run_tds(ss, t_end_s: float, h_s: float):
    """Power flow, then ANDES' time-domain simulation at a fixed step h_s to t_end_s; its time series."""
    ss.PFlow.run()
    ss.TDS.config.tf = t_end_s
    ss.TDS.config.tstep = h_s
    ss.TDS.config.no_tqdm = 1
    ss.TDS.config.fixt = 1
    ss.TDS.config.shrinkt = 0
    ss.TDS.run()
    return ss.dae.ts


def run(t_end_s: float = 5.0, h_s: float = 0.002, manual_excitation: bool = False, tf_s: float = 1.0,
        tc_s: float = 1.1, exciter: str = "exst1"):
    """Run ANDES: returns dict with t_s, delta_rad (time x 4), omega_pu, v7_pu, and the power-flow result."""
    ss = build(manual_excitation, tf_s, tc_s, exciter=exciter)
    ts = run_tds(ss, t_end_s, h_s)
    t = np.asarray(ts.t)
    d = np.asarray(ts.x[:, ss.GENROU.delta.a])
    w = np.asarray(ts.x[:, ss.GENROU.omega.a])
    v7 = np.asarray(ts.y[:, ss.Bus.v.a[list(ss.Bus.idx.v).index(7)]])
    exm = ss.SEXS if exciter == "sexs" else ss.EXST1
    efd = np.asarray(ts.y[:, exm.vout.a]) if not manual_excitation else np.zeros_like(d)
    return {"t_s": t, "delta_rad": d, "omega_pu": w, "v7_pu": v7, "efd_pu": efd, "names": list(ss.GENROU.gen.v),
            "pf_v": np.asarray(ss.Bus.v.v), "pf_a": np.asarray(ss.Bus.a.v)}
