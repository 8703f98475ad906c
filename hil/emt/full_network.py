"""The whole Kundur two-area network with the 200 MW DFIG farm in the EMT solver: an independent reference for the
co-simulation (configs/kundur_two_area.toml), sharing none of its interface (no FDNE, no TSA, no Norton current, no
phasor exchange). Only `hil.emt.StudyArea`, the case file and the project's power flow are used; the power flow is
passed in as plain data (`point`, see kundur_full_network), since hil.emt does not import hil.grid
(docs/architecture.md); tests/test_frt_cross_check.py shows the three lines that make it.

Sources of the numbers (all from hil/grid/cases/kundur.json, i.e. P. Kundur, Power System Stability and Control,
1994, Example 12.6, plus the wind farm of the reference paper at bus 12):

* Lines: line type `kundur_230kv`, r 0.0001, x 0.001, b 0.00175 pu/km on 100 MVA and 230 kV (Z_base 529 ohm), i.e.
  0.0529 ohm/km, 0.529 ohm/km, 3.308 uS/km; lengths 5-6 25 km, 6-7 10 km, 7-8 and 8-9 2 x 110 km (two lines each),
  9-10 10 km, 10-11 25 km; zero sequence = positive sequence (not given; a three-phase fault does not see it).
  Nominal pi sections (`km_per_section`, default one section per line: at 60 Hz the network of the power flow).
* Generator step-up transformers 1-5, 2-6, 3-11, 4-10: j0.15 pu on 900 MVA, 20/230 kV, YgYg (the power flow has no
  phase shift).
* Generators G1..G4: a Thevenin boundary at the 20 kV terminal bus, EMF E'' behind ra + j x''d of machine type
  `kundur_900mva` (ra 0.0025, x''d 0.25 pu on 900 MVA = 0.000278 + j0.02778 pu on 100 MVA), with
  E'' = V_t + (ra + j x''d) I_gen from the power flow (`hil.grid.powerflow.solve_powerflow` of
  `hil.grid.case.load_case("kundur", wind=True)`, as `hil reduce` gets its point in hil/reduce/equivalent.py; the farm
  a 200 MW, 0 Mvar injection at bus 12): G1 1.0977 pu at 35.07 deg, G2 1.0924 at 25.55, G3 1.0738 at 0.58, G4 1.0772
  at -1.74. The EMFs are constant: the machines do not swing, no AVR, no PSS.
* Loads at buses 7 (967 MW, 100 Mvar) and 9 (1767 MW, 100 Mvar) as constant impedances that draw the case's P, Q at
  their power-flow voltages (the StudyArea's loads are specified at rated voltage: P/|V|^2, Q/|V|^2). Shunt
  capacitors 200 Mvar at 7 and 350 Mvar at 9 (the case's `bs_mvar`, an admittance at 1 pu, as in the power flow):
  loads with negative Q (a grounded-wye capacitor; hil.emt.network.Network.add_shunt_rlc3).
* The farm: the turbine of configs/kundur_two_area.toml ([[nodes.emt.study_area.turbines]], `KUNDUR_TURBINE`: 100 x
  2 MW DFIG, 0.69/34.5 and 34.5/230 kV step-up transformers, PCC at 230 kV, connection j0.075 pu on 100 MVA = the
  case's 12-10 transformer j0.15 on 200 MVA).
  The StudyArea needs a turbine's connection to end at a boundary: it ends at bus `B10`, an open port (a Thevenin
  with X = 1e6 pu, its EMF at the power-flow voltage of bus 10: it carries < 1e-6 pu), joined to bus 10 by a 0.01 ohm
  sense resistor (1.9e-5 pu; 8 kW of loss at the 505 A before the fault). The current from the farm into bus 10 is
  measured on it: the one-cycle DFT is linear and a resistor has no memory, so (V_B10 - V_10) / R is the DFT phasor of
  that current, exactly, also in transients (the co-simulation's boundary current i_b is the same DFT of the same
  current).
* Faults: a three-phase switch (resistive, `fault_r_ohm`, default 0.01 ohm = 1.9e-5 pu: bolted) at `fault_bus`; it
  clears each phase at its current zero (up to half a cycle after the clearing command; the TSA's phasor fault clears
  all three at once).

Time: StudyArea time (t = 0 at the end of its 0.1 s warm-up); the series `run_fault_reference` returns are at the end
of each 1 ms exchange, relative to the fault command.
"""
from __future__ import annotations

import copy
import math

import numpy as np

#: the farm of configs/kundur_two_area.toml, [[nodes.emt.study_area.turbines]] (wind and pitch set per run)
KUNDUR_TURBINE = {
    "name": "wt1", "boundary": "B10", "pcc_bus": "PCC", "pcc_kv": 230.0,
    "connection": {"r_pu": 0.0, "x_pu": 0.075},
    "transformers": [{"s_mva": 250.0, "v1_kv": 0.69, "v2_kv": 34.5, "r_pu": 0.005, "x_pu": 0.06, "conn": "DYg"},
                     {"s_mva": 250.0, "v1_kv": 34.5, "v2_kv": 230.0, "r_pu": 0.003, "x_pu": 0.08, "conn": "DYg"}],
}
SENSE_R_OHM = 0.01           # bus B10 (the farm's connection) to bus 10
OPEN_PORT_X_PU = 1e6         # the Thevenin of the open port B10


def machine_impedance_pu(case: dict, gen: dict) -> complex:
    """ra + j x''d (GENROU, sixth order; x'd otherwise) of a generator of the case file (its `machine`: a name in
    `machine_types` or the data itself), on the machine's MVA converted to the system base: the impedance
    hil.reduce.partition.machine_impedance_pu gives the FDNE (tests/test_frt_cross_check.py checks they agree)."""
    m = case["machine_types"][gen["machine"]] if isinstance(gen["machine"], str) else gen["machine"]
    base = float(case["base_mva"])
    x = m["xd2_pu"] if m.get("model", "genrou") in ("genrou", "sixth_order") else m["xd1_pu"]
    return complex(float(m.get("ra_pu", 0.0) or 0.0), float(x)) * base / float(m.get("mbase_mva", base))


def generator_emfs(point: dict) -> dict:
    """Per generator of point["case"]: its bus, E'' = V_t + (ra + j x''d) I_gen with I_gen = conj(S_gen / V_t) (pu on
    the system base at the terminal kV) and ra + j x''d. point: see kundur_full_network."""
    case, v = point["case"], point["v_pu"]
    out = {}
    for g in case["generators"]:
        bus = int(g["bus"])
        s = complex(point["s_gen_mva"][g["name"]]) / float(case["base_mva"])
        z = machine_impedance_pu(case, g)
        vt = complex(v[bus])
        out[g["name"]] = {"bus": bus, "e": vt + z * (s / vt).conjugate(), "z": z}
    return out


def kundur_full_network(point: dict, wind_mps: float = 12.0, pitch_deg: float = 0.0, *, turbine: dict | None = None,
                        fault_bus: int | None = 9, fault_r_ohm: float = 0.01, km_per_section: float | None = None,
                        angle_deg: float = 0.0, dt_s: float = 50e-6, exchange_steps: int = 20) -> dict:
    """StudyArea config of the whole Kundur network with the farm (module docstring for every number).

    point: the power-flow operating point as plain data, {"case": the case file's JSON dict (hil/grid/cases/kundur.json,
    e.g. hil.grid.case.load_case("kundur", wind=True).raw), "v_pu": {bus id: complex voltage}, "s_gen_mva": {generator
    name: complex P + jQ}} (hil.grid.powerflow.solve_powerflow's result; hil.emt does not import hil.grid,
    docs/architecture.md). Buses are named by their case number ("1".."11"), the farm's PCC "PCC", its connection's end
    "B10"; meters at 7, 8, 9, 10 and B10. wind_mps, pitch_deg: the turbine's initial (steady) wind and pitch.
    fault_bus: a three-phase fault switch "F<bus>" there (None: none). km_per_section: nominal pi sections of at most
    that length (None: one per line). angle_deg: every EMF rotated by this angle (the whole network's phasor frame
    against w0 t; it moves the point on wave of a fault at a given time, nothing else)."""
    case, v = point["case"], {int(b): complex(x) for b, x in point["v_pu"].items()}
    base = float(case["base_mva"])
    kv = {int(b["id"]): float(b.get("base_kv", 230.0)) for b in case["buses"]}
    deg = lambda z: math.degrees(math.atan2(z.imag, z.real)) + angle_deg     # noqa: E731
    boundaries, transformers, lines, loads = [], [], [], []
    for g in generator_emfs(point).values():
        boundaries.append({"name": str(g["bus"]), "kv": kv[g["bus"]], "equivalent": "thevenin",
                           "thevenin": {"e_pu": abs(g["e"]), "e_deg": deg(g["e"]), "r_pu": g["z"].real,
                                        "x_pu": g["z"].imag}})
    boundaries.append({"name": "B10", "kv": kv[10], "equivalent": "thevenin",
                       "thevenin": {"e_pu": abs(v[10]), "e_deg": deg(v[10]), "r_pu": 0.0, "x_pu": OPEN_PORT_X_PU}})
    zb = {k: (x * 1e3) ** 2 / (base * 1e6) for k, x in kv.items()}     # ohm
    circuits: dict[tuple[int, int], int] = {}
    for br in case["branches"]:
        f, t = int(br["from"]), int(br["to"])
        if br.get("wind"):
            continue        # 12-10: the turbine's connection
        if br.get("kind") == "transformer":
            transformers.append({"name": f"T{f}-{t}", "from": str(f), "to": str(t),
                                 "s_mva": float(br.get("base_mva", base)), "v1_kv": kv[f], "v2_kv": kv[t],
                                 "r_pu": float(br.get("r_pu", 0.0)), "x_pu": float(br["x_pu"]), "conn": "YgYg"})
            continue
        lt = case["line_types"][br["line_type"]]
        km = float(br["length_km"])
        n = 1 if km_per_section is None else max(1, math.ceil(km / km_per_section - 1e-9))
        circuits[(f, t)] = circuits.get((f, t), 0) + 1
        lines.append({"name": f"L{f}-{t}.{circuits[(f, t)]}", "from": str(f), "to": str(t), "length_km": km,
                      "r1_ohm_km": lt["r_pu_per_km"] * zb[f], "x1_ohm_km": lt["x_pu_per_km"] * zb[f],
                      "b1_us_km": lt["b_pu_per_km"] / zb[f] * 1e6, "sections": n})
    lines.append({"name": "sense", "from": "B10", "to": "10", "length_km": 1.0, "r1_ohm_km": SENSE_R_OHM,
                  "x1_ohm_km": 0.0, "b1_us_km": 0.0})
    for ld in case["loads"]:
        vm2 = abs(v[int(ld["bus"])]) ** 2
        loads.append({"name": f"load{ld['bus']}", "bus": str(ld["bus"]), "p_mw": float(ld["p_mw"]) / vm2,
                      "q_mvar": float(ld.get("q_mvar", 0.0)) / vm2})
    for b in case["buses"]:
        if b.get("bs_mvar") or b.get("gs_mw"):
            loads.append({"name": f"shunt{b['id']}", "bus": str(b["id"]), "p_mw": float(b.get("gs_mw", 0.0)),
                          "q_mvar": -float(b.get("bs_mvar", 0.0))})
    wt = copy.deepcopy(turbine if turbine is not None else KUNDUR_TURBINE)
    wt.update({"boundary": "B10", "wind_mps": float(wind_mps), "pitch_deg": float(pitch_deg)})
    faults = []
    if fault_bus is not None:
        faults.append({"name": f"F{fault_bus}", "bus": str(fault_bus), "kind": "3ph", "r_ohm": float(fault_r_ohm),
                       "switch": "resistive"})
    return {"name": "kundur-full-network", "dt_s": dt_s, "f0_hz": float(case.get("f_hz", 60.0)),
            "exchange_steps": exchange_steps, "s_base_mva": base, "warmup_s": 0.1, "boundaries": boundaries,
            "turbines": [wt], "loads": loads, "faults": faults, "lines": lines, "transformers": transformers,
            "meters": ["7", "8", "9", "10", "B10"]}


def wind_for_speed(omega_r_pu: float, pitch_deg: float, turbine: dict | None = None, f0_hz: float = 60.0) -> float:
    """The steady wind [m/s] whose equilibrium (P_aero = the MPPT tracking power) is at rotor speed omega_r_pu with the
    pitch held at pitch_deg (below rated speed): the held wind that starts the turbine at a given operating point."""
    from scipy.optimize import brentq

    from .dfig import DfigTurbine

    t = turbine if turbine is not None else KUNDUR_TURBINE
    d = DfigTurbine(t["name"], dict(t.get("dfig", {})), "lv", "pcc", 230.0, f0_hz)
    if not 0.3 < omega_r_pu < d.cfg["w_rated_pu"]:
        raise ValueError(f"omega_r_pu={omega_r_pu}: the held-wind equilibrium is defined between 0.3 pu and rated "
                         f"speed {d.cfg['w_rated_pu']} pu")
    f = lambda v: d.p_aero_pu(omega_r_pu, v, pitch_deg) - d.p_ref_pu(omega_r_pu)     # noqa: E731
    return float(brentq(f, d.cfg["v_cut_in_mps"] * 0.5, d.cfg["v_cut_out_mps"] * 2.0, xtol=1e-10))


def _value(x, t_rel: float) -> float:
    return float(x(t_rel) if callable(x) else x)


def run_fault_reference(point: dict, bus: int = 9, duration_s: float = 0.1, *, wind_mps=12.0, pitch_deg=0.0,
                        wind_pre_mps: float | None = None, pitch_pre_deg: float | None = None,
                        t_pre_s: float = 2.0, t_post_s: float = 1.6,
                        turbine: dict | None = None, **network) -> dict:
    """Run the whole network in EMT (point: see kundur_full_network) with a three-phase fault at `bus` commanded at
    t_pre_s for duration_s, to t_post_s after clearing.

    wind_mps, pitch_deg: numbers (held) or functions of the time relative to the fault command (read at the start of
    each exchange from the fault on: a replay of another run's wind and pitch command). Before the fault the turbine
    runs in its steady state at wind_pre_mps and pitch_pre_deg (defaults: wind_mps and pitch_deg at 0). **network:
    kundur_full_network's keyword arguments.

    Returns numpy arrays, one sample per exchange (1 ms) at its end: t_s (relative to the fault command), p_mw, q_mvar
    (turbine terminal, generator convention, averaged over the exchange), v_pcc_pu, v_b10_pu (|V| at bus 10),
    i_b10_pu (|I| from the farm into bus 10, pu on 100 MVA at 230 kV; DFT phasors), i_b10 and v_b10 (complex),
    omega_r_pu, pitch_deg (applied), crowbar (1 when on); plus "sa" (the StudyArea) and "config"."""
    from .study_area import StudyArea

    w_pre = _value(wind_mps, 0.0) if wind_pre_mps is None else float(wind_pre_mps)
    b_pre = _value(pitch_deg, 0.0) if pitch_pre_deg is None else float(pitch_pre_deg)
    cfg = kundur_full_network(point, w_pre, b_pre, turbine=turbine, fault_bus=bus, **network)
    sa = StudyArea(cfg)
    name = cfg["turbines"][0]["name"]
    t_fault = sa.t_s + t_pre_s
    sa.schedule_fault(f"F{bus}", t_fault, t_fault + duration_s)
    kv = cfg["boundaries"][-1]["kv"]
    r_pu = SENSE_R_OHM / ((kv * 1e3) ** 2 / sa.s_base_va)
    n = int(round((t_pre_s + duration_s + t_post_s) / (sa.dt_s * sa.exchange_steps)))
    keys = ("t_s", "p_mw", "q_mvar", "v_pcc_pu", "v_b10_pu", "i_b10_pu", "omega_r_pu", "pitch_deg", "crowbar")
    out = {k: np.zeros(n) for k in keys}
    out["i_b10"], out["v_b10"] = np.zeros(n, complex), np.zeros(n, complex)
    for k in range(n):
        t_rel = sa.t_s - t_fault        # start of this exchange
        inp = {}
        if t_rel >= -1e-9:
            inp = {"wind_mps": {name: _value(wind_mps, t_rel)}, "pitch_cmd_deg": {name: _value(pitch_deg, t_rel)}}
        m = sa.advance_exchange(inp)
        tb, bs = m["turbines"][name], m["buses"]
        i10 = (bs["B10"] - bs["10"]) / r_pu
        row = (m["t_s"] - t_fault, tb["p_e_mw"], tb["q_mvar"], tb["v_pcc_pu"], abs(bs["10"]), abs(i10),
               tb["omega_r_pu"], tb["pitch_deg"], float(tb["crowbar_on"]))
        for key, x in zip(keys, row):
            out[key][k] = x
        out["i_b10"][k], out["v_b10"][k] = i10, bs["10"]
    out["sa"], out["config"] = sa, cfg
    return out
