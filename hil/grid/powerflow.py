"""Sparse Newton-Raphson power flow (polar form) with PV-to-PQ switching at reactive limits."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .case import Case


def build_ybus(case: Case, sparse: bool = True, include_shunts: bool = True):
    """Bus admittance matrix (system pu) from branches (pi model, MATPOWER tap convention) and bus shunts."""
    idx = {b.id: i for i, b in enumerate(case.buses)}
    n = len(case.buses)
    rows, cols, vals = [], [], []
    for br in case.branches:
        if not br.in_service:
            continue
        f, t = idx[br.from_bus], idx[br.to_bus]
        ys = 1.0 / complex(br.r_pu, br.x_pu)
        tap = br.ratio * np.exp(1j * np.deg2rad(br.shift_deg))
        bc = 1j * br.b_pu / 2.0
        rows += [f, f, t, t]
        cols += [f, t, f, t]
        vals += [(ys + bc) / (tap * np.conj(tap)), -ys / np.conj(tap), -ys / tap, ys + bc]
    if include_shunts:
        for b in case.buses:
            if b.gs_mw or b.bs_mvar:
                i = idx[b.id]
                rows.append(i); cols.append(i); vals.append(complex(b.gs_mw, b.bs_mvar) / case.base_mva)
    Y = sp.csr_matrix((np.array(vals, dtype=complex), (rows, cols)), shape=(n, n))
    return Y if sparse else Y.toarray()


@dataclass
class PowerFlowResult:
    bus_ids: list
    vm_pu: np.ndarray
    va_deg: np.ndarray
    p_inj_mw: np.ndarray       # net injection per bus (generation - load)
    q_inj_mvar: np.ndarray
    gen_names: list
    gen_bus: list
    gen_p_mw: np.ndarray
    gen_q_mvar: np.ndarray
    iterations: int
    converged: bool
    mismatch_pu: float
    pv_to_pq: list             # bus ids switched to PQ at a reactive limit

    @property
    def v(self) -> np.ndarray:
        return self.vm_pu * np.exp(1j * np.deg2rad(self.va_deg))

    def to_dict(self) -> dict:
        return {
            "converged": self.converged, "iterations": self.iterations, "mismatch_pu": self.mismatch_pu,
            "pv_to_pq_buses": self.pv_to_pq,
            "buses": [{"bus": b, "vm_pu": float(m), "va_deg": float(a), "p_inj_mw": float(p), "q_inj_mvar": float(q)}
                      for b, m, a, p, q in zip(self.bus_ids, self.vm_pu, self.va_deg, self.p_inj_mw, self.q_inj_mvar)],
            "generators": [{"name": n, "bus": b, "p_mw": float(p), "q_mvar": float(q)}
                           for n, b, p, q in zip(self.gen_names, self.gen_bus, self.gen_p_mw, self.gen_q_mvar)],
        }


def _power(Y, V):
    return V * np.conj(Y @ V)


def solve_powerflow(case: Case, tol_pu: float = 1e-10, max_iter: int = 30, enforce_q_limits: bool = True,
                    flat_start: bool = False) -> PowerFlowResult:
    """Newton-Raphson with a sparse Jacobian (dS/dVa, dS/dVm in polar form); loads are taken at their P/Q values
    (ZIP behaviour matters only in dynamics). PV buses whose generators exceed Q limits are switched to PQ at the
    limit, and switched back to PV if their voltage later crosses the set point in the direction the limit allows."""
    base = case.base_mva
    ids = case.bus_ids()
    idx = {b: i for i, b in enumerate(ids)}
    n = len(ids)
    Y = build_ybus(case)
    sd = np.zeros(n, dtype=complex)
    for ld in case.loads:
        sd[idx[ld.bus]] += complex(ld.p_mw, ld.q_mvar) / base
    for w in case.wind_farms:
        sd[idx[w.bus]] -= complex(w.p_mw, w.q_mvar) / base
    types = {b.id: b.type for b in case.buses}
    gens = [g for g in case.generators if g.in_service]
    pg = np.zeros(n)
    vset = np.array([b.vm_pu for b in case.buses], dtype=float)
    qmax = np.zeros(n); qmin = np.zeros(n)
    has_gen = np.zeros(n, dtype=bool)
    for g in gens:
        i = idx[g.bus]
        pg[i] += g.p_mw / base
        vset[i] = g.vset_pu
        qmax[i] += g.qmax_mvar / base
        qmin[i] += g.qmin_mvar / base
        has_gen[i] = True
    va0 = np.deg2rad([b.va_deg for b in case.buses])
    kind = np.array([types[b] for b in ids])
    kind[(kind == "pv") & ~has_gen] = "pq"
    vm = np.where(kind == "pq", 1.0, vset)
    ref = int(np.where(kind == "slack")[0][0])
    va = np.zeros(n) + va0[ref]
    vm = vm.astype(float)
    q_fixed = np.zeros(n)
    switched = []
    outer = 0
    total_it = 0
    while True:
        pv = np.where(kind == "pv")[0]
        pq = np.where(kind == "pq")[0]
        pvpq = np.r_[pv, pq]
        sbus = pg - sd + 1j * q_fixed
        converged = False
        for it in range(max_iter):
            V = vm * np.exp(1j * va)
            mis = _power(Y, V) - sbus
            F = np.r_[mis.real[pvpq], mis.imag[pq]]
            err = float(np.max(np.abs(F))) if F.size else 0.0
            if err < tol_pu:
                converged = True
                break
            Ibus = Y @ V
            dV = sp.diags(V)
            dS_dVa = 1j * dV @ np.conj(sp.diags(Ibus) - Y @ dV)
            dS_dVm = dV @ np.conj(Y @ sp.diags(np.exp(1j * va))) + np.conj(sp.diags(Ibus)) @ sp.diags(np.exp(1j * va))
            dS_dVa = sp.csr_matrix(dS_dVa); dS_dVm = sp.csr_matrix(dS_dVm)
            J = sp.vstack([sp.hstack([dS_dVa.real[pvpq][:, pvpq], dS_dVm.real[pvpq][:, pq]]),
                           sp.hstack([dS_dVa.imag[pq][:, pvpq], dS_dVm.imag[pq][:, pq]])]).tocsc()
            dx = spla.spsolve(J, -F)
            va[pvpq] += dx[:len(pvpq)]
            vm[pq] += dx[len(pvpq):]
            total_it += 1
        V = vm * np.exp(1j * va)
        s = _power(Y, V)
        qg = s.imag + sd.imag   # generator Q at each bus
        if not (enforce_q_limits and converged):
            break
        viol = [i for i in np.where(kind == "pv")[0] if qg[i] > qmax[i] + 1e-9 or qg[i] < qmin[i] - 1e-9]
        # switched buses whose voltage crossed back over the set point return to PV (at Qmax with V > Vset, or at
        # Qmin with V < Vset); bounded number of outer passes against cycling
        back = [i for i in np.where(kind == "pq")[0] if ids[i] in switched and outer < 10 and
                ((q_fixed[i] >= qmax[i] - 1e-12 and vm[i] > vset[i] + 1e-9) or
                 (q_fixed[i] <= qmin[i] + 1e-12 and vm[i] < vset[i] - 1e-9))]
        if not viol and not back:
            break
        outer += 1
        for i in viol:
            q_fixed[i] = min(max(qg[i], qmin[i]), qmax[i])   # generator Q held at the limit
            kind[i] = "pq"
            if ids[i] not in switched:
                switched.append(ids[i])
        for i in back:
            kind[i] = "pv"
            q_fixed[i] = 0.0
            vm[i] = vset[i]
            switched.remove(ids[i])
    s = _power(Y, V)
    p_inj, q_inj = s.real * base, s.imag * base
    # generator outputs: bus generation = injection + load; split among generators at a bus by rating of P
    gp = np.zeros(len(gens)); gq = np.zeros(len(gens))
    bus_gen = {}
    for k, g in enumerate(gens):
        bus_gen.setdefault(idx[g.bus], []).append(k)
    for i, ks in bus_gen.items():
        ptot = (s[i].real + sd[i].real) * base
        qtot = (s[i].imag + sd[i].imag) * base
        for k in ks:
            share = 1.0 / len(ks)
            gp[k] = ptot * share if kind[i] == "slack" else gens[k].p_mw
            gq[k] = qtot * share
    return PowerFlowResult(ids, vm.copy(), np.rad2deg(va), p_inj, q_inj, [g.name for g in gens], [g.bus for g in gens],
                           gp, gq, total_it, converged, err, switched)
