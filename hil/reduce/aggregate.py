"""Inertial aggregation of coherent machine groups and Kron reduction of the external network.

Terminal-bus aggregation (Chow 2013, ch. 3): the terminal buses k of a group are tied to a new common bus t through
ideal phase-shifting transformers of ratio a_k = V_k / V_t fixed at the power-flow point (V_t: inertia-weighted mean
magnitude and angle of the terminal voltages), i.e. V_full = T V_new and Y_new = T^H Y T (power invariant). The
group's machines move to bus t as one machine of rating S = sum S_k: H and D are rating-weighted (sum H_k S_k / S),
reactances and resistances combine in parallel (S / x = sum S_k |a_k|^2 / x_k), time constants and control
parameters are rating-weighted means. Governors (`aggregate_governor`): one of the model of the largest governed
unit, on the summed turbine rating Tn = sum Tn_k (tn_mva, default the machine rating), with the droop gains added,
Tn / R = sum Tn_k / R_k (IEEEG1: Tn K = sum Tn_k K_k), and every other parameter (time constants, limits and rates
on the turbine base, IEEEG1 fractions) the Tn-weighted mean over the units of that model. Single-machine groups stay
at their own terminal bus. Kron reduction then eliminates every external bus that is not a boundary bus, an extra
retained bus or an aggregated/machine bus; loads at eliminated (or merged) buses become constant impedances at the
power-flow voltage, loads at retained buses keep their ZIP model in the TSA. Loads at boundary buses are constant
impedances (they are part of the external passive network seen by the FDNE).
"""
from __future__ import annotations

import numpy as np

from hil.grid.case import Case
from hil.grid.powerflow import PowerFlowResult

from .partition import Partition, ReductionError

MACHINE_X = ("xd_pu", "xq_pu", "xd1_pu", "xq1_pu", "xd2_pu", "xq2_pu", "xl_pu", "ra_pu")
MACHINE_T = ("td01_s", "tq01_s", "td02_s", "tq02_s", "sat_a", "sat_b", "sat_psi_t1_pu")


def _wmean(vals, w):
    vals = np.asarray(vals, dtype=float); w = np.asarray(w, dtype=float)
    return float(np.sum(vals * w) / np.sum(w))


def _agg_control(dicts, ratings, name):
    """Rating-weighted mean of numeric parameters of controls of one model; None if the largest machine has none."""
    big = int(np.argmax(ratings))
    if dicts[big] is None:
        return None
    model = dicts[big].get("model")
    sel = [(d, s) for d, s in zip(dicts, ratings) if d is not None and d.get("model") == model]
    out = dict(dicts[big])
    for k, v in dicts[big].items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            vals = [float(d.get(k, v)) for d, _ in sel]
            out[k] = _wmean(vals, [s for _, s in sel])
    out["note"] = f"aggregate of {name}"
    return out


def aggregate_governor(gens, ratings, name: str = "group"):
    """Equivalent governor of coherent units (None if none has one in service): model of the largest governed unit
    (turbine rating), tn_mva = sum of the governed units' ratings, droop gain Tn / R = sum Tn_k g_k (g = 1/R for
    tgov1, K for ieeeg1: every governed unit contributes, whatever its model), the other parameters Tn-weighted means
    over the units of the chosen model (defaults filled in). Units without a governor add no gain."""
    from hil.grid.governors import Tgov1, gain_pu, governor_class

    gov = [(g.governor, float(g.governor.get("tn_mva") or s)) for g, s in zip(gens, ratings)
           if g.governor and g.governor.get("in_service", True)]
    if not gov:
        return None
    big = int(np.argmax([tn for _, tn in gov]))
    cls = governor_class(gov[big][0], name)
    same = [(cls.values(d, name), tn) for d, tn in gov if governor_class(d, name) is cls]
    tn_eq = float(sum(tn for _, tn in gov))
    gain = float(sum(tn * gain_pu(d) for d, tn in gov)) / tn_eq
    out = {"model": cls.model, "tn_mva": tn_eq}
    for p in cls.params:
        out[p.key] = _wmean([v[p.key] for v, _ in same], [tn for _, tn in same])
    if cls is Tgov1:
        out["r_pu"] = 1.0 / gain
    else:
        out["k_pu"] = gain
    out["note"] = f"aggregate of {name}"
    return out


def aggregate_group(gens, s_gen_pu, v_term, base_mva):
    """Aggregate machine data of one group. gens: Generator objects, s_gen_pu: complex powers (system pu),
    v_term: terminal voltages. Returns (machine, exciter, governor, pss, v_t, ratios a_k, S_total)."""
    S = np.array([float(g.machine.get("mbase_mva", base_mva)) for g in gens])
    H = np.array([float(g.machine["h_s"]) for g in gens])
    w = H * S
    vm = _wmean(np.abs(v_term), w)
    va = _wmean(np.unwrap(np.angle(v_term)), w)
    vt = vm * np.exp(1j * va)
    a = np.asarray(v_term) / vt
    big = int(np.argmax(S))
    model = gens[big].machine.get("model", "genrou")
    Stot = float(S.sum())
    m = {"model": model, "mbase_mva": Stot}
    m["h_s"] = float(np.sum(H * S) / Stot)
    m["d_pu"] = float(np.sum([float(g.machine.get("d_pu", 0.0) or 0.0) * s for g, s in zip(gens, S)]) / Stot)
    for k in MACHINE_X:
        vals = [g.machine.get(k) for g in gens]
        if k == "xd2_pu" or k == "xq2_pu":
            vals = [g.machine.get(k, g.machine.get(k.replace("2", "1"))) for g in gens]
        if any(v is None for v in vals):
            if gens[big].machine.get(k) is not None:
                m[k] = float(gens[big].machine[k])
            continue
        vals = np.array(vals, dtype=float)
        if np.all(vals > 0):
            m[k] = float(Stot / np.sum(S * np.abs(a) ** 2 / vals))
        else:
            m[k] = _wmean(vals, S)
    for k in MACHINE_T:
        vals = [g.machine.get(k) for g in gens]
        if all(v is not None for v in vals):
            m[k] = _wmean(vals, S)
        elif gens[big].machine.get(k) is not None:
            m[k] = float(gens[big].machine[k])
    name = "+".join(g.name for g in gens)
    exc = _agg_control([g.exciter for g in gens], S, name)
    gov = aggregate_governor(gens, S, name)
    pss = _agg_control([g.pss if g.pss_in_service else None for g in gens], S, name)
    if pss is None and gens[big].pss is not None:
        pss = dict(_agg_control([g.pss for g in gens], S, name), in_service=False)
    return m, exc, gov, pss, vt, a, complex(np.sum(s_gen_pu))


class ExternalReduction:
    """Coherency-aggregated, Kron-reduced external area (the TSA equivalent's network and machines)."""

    def __init__(self, case: Case, pf: PowerFlowResult, part: Partition, groups: list, agg_bus_start: int | None = None):
        self.case, self.pf, self.part = case, pf, part
        base = case.base_mva
        self.base_mva = base
        ids = pf.bus_ids
        vmap = dict(zip(ids, pf.v))
        ext = list(part.external)
        eidx = {b: i for i, b in enumerate(ext)}
        gens = {g.name: g for g in case.generators if g.in_service}
        sg = {n: complex(p, q) / base for n, p, q in zip(pf.gen_names, pf.gen_p_mw, pf.gen_q_mvar)}
        for g in gens.values():
            if g.bus not in eidx:
                raise ReductionError(f"generator {g.name} at bus {g.bus} is not in the external area")
        named = [n for grp in groups for n in grp]
        missing = sorted(set(gens) - set(named))
        if missing:
            raise ReductionError(f"machines {missing} are in no coherent group")
        start = agg_bus_start or (10 ** len(str(max(ids))) + 1 if max(ids) >= 10 else 101)
        # --- machines: one per group
        self.machines = []          # dicts: name, bus, members, machine, exciter, governor, pss, s_pu, v_pu
        merged_to = {}              # terminal bus -> (agg bus, ratio)
        new_buses = []
        for gi, grp in enumerate(groups):
            gl = [gens[n] for n in grp]
            tb = sorted({g.bus for g in gl})
            if len(gl) == 1 or len(tb) == 1:
                # same terminal bus (or single machine): no transformer needed
                m, exc, gov, pss, vt, a, s = aggregate_group(gl, [sg[g.name] for g in gl],
                                                             np.array([vmap[g.bus] for g in gl]), base)
                if len(gl) == 1:
                    g = gl[0]
                    m, exc, gov = dict(g.machine), g.exciter, g.governor
                    pss = g.pss if g.pss_in_service else (dict(g.pss, in_service=False) if g.pss else None)
                bus, vt = tb[0], vmap[tb[0]]
            else:
                m, exc, gov, pss, vt, a, s = aggregate_group(gl, [sg[g.name] for g in gl],
                                                             np.array([vmap[g.bus] for g in gl]), base)
                bus = start + gi
                while bus in ids or bus in new_buses:
                    bus += 1
                new_buses.append(bus)
                for g, ak in zip(gl, a):
                    if g.bus in merged_to:
                        raise ReductionError(f"terminal bus {g.bus} holds machines of two coherent groups; "
                                             f"set n_groups so that machines on one bus stay together")
                    merged_to[g.bus] = (bus, complex(ak))
                bad = [g.bus for g in gl if g.bus in part.boundary or g.bus in part.retained]
                if bad:
                    raise ReductionError(f"terminal buses {bad} of group {grp} are boundary/retained buses; a merged "
                                         f"terminal bus cannot be retained (remove it from retained_buses)")
            self.machines.append(dict(name="+".join(grp), members=list(grp), bus=int(bus), machine=m, exciter=exc,
                                      governor=gov, pss=pss, s_pu=complex(sum(sg[n] for n in grp)),
                                      v_pu=complex(vt)))
        self.groups = [list(g) for g in groups]
        # --- external Y with eliminated-bus loads as impedances
        n = len(ext)
        Y = np.zeros((n, n), dtype=complex)
        for br in part.external_branches:
            ys = 1.0 / complex(br.r_pu, br.x_pu)
            tap = br.ratio * np.exp(1j * np.deg2rad(br.shift_deg))
            bc = 1j * br.b_pu / 2.0
            i, j = eidx[br.from_bus], eidx[br.to_bus]
            Y[i, i] += (ys + bc) / (tap * np.conj(tap)); Y[i, j] += -ys / np.conj(tap)
            Y[j, i] += -ys / tap; Y[j, j] += ys + bc
        for b in case.buses:
            if b.id in eidx and (b.gs_mw or b.bs_mvar):
                Y[eidx[b.id], eidx[b.id]] += complex(b.gs_mw, b.bs_mvar) / base
        machine_buses = [mm["bus"] for mm in self.machines]
        keep_load = set(part.retained) | {b for b in machine_buses if b in eidx}
        self.loads = []             # loads kept with their ZIP model: (bus, p_mw, q_mvar, zip_p, zip_q)
        for ld in case.loads:
            if ld.bus not in eidx:
                continue
            if ld.bus in keep_load and ld.bus not in merged_to:
                self.loads.append((ld.bus, ld.p_mw, ld.q_mvar, tuple(ld.zip_p), tuple(ld.zip_q)))
            else:
                Y[eidx[ld.bus], eidx[ld.bus]] += complex(ld.p_mw, -ld.q_mvar) / base / abs(vmap[ld.bus]) ** 2
        # --- transformation T: [ext buses not merged] + new agg buses
        keep = [b for b in ext if b not in merged_to]
        cols = keep + new_buses
        cidx = {b: i for i, b in enumerate(cols)}
        T = np.zeros((n, len(cols)), dtype=complex)
        for b in ext:
            if b in merged_to:
                ab, ak = merged_to[b]
                T[eidx[b], cidx[ab]] = ak
            else:
                T[eidx[b], cidx[b]] = 1.0
        Yt = T.conj().T @ Y @ T
        vcols = np.array([vmap[b] if b in vmap else next(mm["v_pu"] for mm in self.machines if mm["bus"] == b)
                          for b in cols])
        # --- Kron reduction
        retained = list(part.boundary) + [b for b in part.retained] + [b for b in machine_buses
                                                                        if b not in part.boundary and b not in part.retained]
        rpos = [cidx[b] for b in retained]
        epos = [i for i in range(len(cols)) if i not in set(rpos)]
        Yrr = Yt[np.ix_(rpos, rpos)]
        if epos:
            Yrr = Yrr - Yt[np.ix_(rpos, epos)] @ np.linalg.solve(Yt[np.ix_(epos, epos)], Yt[np.ix_(epos, rpos)])
        self.retained = retained
        self.y_red = Yrr
        self.v0 = vcols[rpos]
        self.eliminated = [cols[i] for i in epos]
        self.new_buses = new_buses
        self.merged_to = {int(k): (int(v[0]), v[1]) for k, v in merged_to.items()}

    def boundary_current_pf(self) -> np.ndarray:
        """Boundary currents (into the external area) of the reduced model at the power-flow point, system pu."""
        nb = len(self.part.boundary)
        return self.y_red[:nb] @ self.v0
