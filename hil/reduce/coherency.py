"""Slow-coherency grouping of generators (Chow's method) from the classical electromechanical model.

Linearised classical model: M d2(dd)/dt2 = -K dd, K = dP/d(delta) of the network reduced to the machine internal
nodes (EMF behind x'd, loads as impedances at the power-flow voltage), M_i = 2 H_i S_i / (S_base w_s). The r slowest
modes (eigenvalues of M^-1 K nearest zero, the zero mode included) give the slow eigenbasis V (n x r). Reference
machines: Gaussian elimination with complete pivoting on V^T; L = V V_ref^-1; machine i joins the group of the
reference with the largest L_ij (J. H. Chow et al., "Power System Coherency and Model Reduction", Springer 2013, ch. 2).
The number of groups is set or chosen at the largest eigen-gap: r maximising w_{r+1} / w_r (r >= 2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.grid.case import Case
from hil.grid.powerflow import PowerFlowResult, build_ybus


@dataclass
class Coherency:
    machine_names: list
    groups: list                # list of lists of machine names; each group's first name is its reference machine
    mode_freq_hz: list          # electromechanical mode frequencies of the classical model (ascending, incl. 0)
    n_groups: int
    chosen_by: str              # "config" or "eigen-gap"
    eigen_gap: float            # w_{r+1} / w_r at the chosen r (inf if r = 1 or r = n)

    def to_dict(self) -> dict:
        return {"groups": self.groups, "n_groups": self.n_groups, "chosen_by": self.chosen_by,
                "eigen_gap": self.eigen_gap if np.isfinite(self.eigen_gap) else None,
                "mode_freq_hz": [round(f, 4) for f in self.mode_freq_hz]}


def classical_linearisation(case: Case, pf: PowerFlowResult, machine_names=None):
    """(M, K, names): inertia (s^2/rad, system pu) and synchronising-power matrices of the classical model."""
    base = case.base_mva
    ws = 2 * np.pi * case.f_hz
    idx = {b: i for i, b in enumerate(pf.bus_ids)}
    V = pf.v
    gens = [g for g in case.generators if g.in_service]
    s_gen = {g.name: complex(p, q) / base for g, p, q in zip(gens, pf.gen_p_mw, pf.gen_q_mvar)}
    if machine_names is not None:
        gens = [g for g in gens if g.name in set(machine_names)]
    Y = build_ybus(case, sparse=False).astype(complex)
    for ld in case.loads:
        i = idx[ld.bus]
        Y[i, i] += complex(ld.p_mw, -ld.q_mvar) / base / abs(V[i]) ** 2
    for w in case.wind_farms:
        i = idx[w.bus]
        Y[i, i] += complex(-w.p_mw, w.q_mvar) / base / abs(V[i]) ** 2
    allg = [g for g in case.generators if g.in_service]
    for g in allg:                      # machines outside the selection: their EMF is held (impedance to ground)
        if g in gens:
            continue
        i = idx[g.bus]
        xd1 = float(g.machine.get("xd1_pu", 0.3)) * base / float(g.machine.get("mbase_mva", base))
        Y[i, i] += 1.0 / (1j * xd1)
    n, m = len(pf.bus_ids), len(gens)
    E = np.zeros(m, dtype=complex)
    M = np.zeros(m)
    Ya = np.zeros((n + m, n + m), dtype=complex)
    Ya[:n, :n] = Y
    for k, g in enumerate(gens):
        mbase = float(g.machine.get("mbase_mva", base))
        xd1 = float(g.machine.get("xd1_pu", 0.3)) * base / mbase
        i = idx[g.bus]
        it = np.conj(s_gen[g.name] / V[i])
        E[k] = V[i] + 1j * xd1 * it
        y = 1.0 / (1j * xd1)
        Ya[i, i] += y; Ya[n + k, n + k] += y; Ya[i, n + k] -= y; Ya[n + k, i] -= y
        M[k] = 2.0 * float(g.machine["h_s"]) * mbase / base / ws
    Yr = Ya[n:, n:] - Ya[n:, :n] @ np.linalg.solve(Ya[:n, :n], Ya[:n, n:])
    G, B = Yr.real, Yr.imag
    Em, d = np.abs(E), np.angle(E)
    Kmat = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            if i != j:
                dij = d[i] - d[j]
                Kmat[i, j] = Em[i] * Em[j] * (G[i, j] * np.sin(dij) - B[i, j] * np.cos(dij))
        Kmat[i, i] = -np.sum(Kmat[i]) + Kmat[i, i]
    return M, Kmat, [g.name for g in gens]


def _reference_machines(Vs: np.ndarray) -> list:
    """Gaussian elimination with complete pivoting on Vs^T (r x n): the pivot columns are the reference machines."""
    A = Vs.T.copy()
    r, n = A.shape
    cols = list(range(n))
    refs = []
    for k in range(r):
        sub = np.abs(A[k:, k:])
        i, j = np.unravel_index(np.argmax(sub), sub.shape)
        i += k; j += k
        A[[k, i]] = A[[i, k]]
        A[:, [k, j]] = A[:, [j, k]]
        cols[k], cols[j] = cols[j], cols[k]
        refs.append(cols[k])
        for ii in range(k + 1, r):
            A[ii] -= A[ii, k] / A[k, k] * A[k]
    return refs


def slow_coherency(case: Case, pf: PowerFlowResult, machine_names=None, n_groups: int | None = None,
                   max_groups: int | None = None) -> Coherency:
    """Group the machines (all in-service ones, or `machine_names`) into slow-coherent areas."""
    M, Km, names = classical_linearisation(case, pf, machine_names)
    m = len(names)
    A = Km / M[:, None]
    lam, vec = np.linalg.eig(A)
    lam = lam.real
    order = np.argsort(np.abs(lam))
    lam, vec = lam[order], vec[:, order].real
    w = np.sqrt(np.abs(lam))
    freqs = list(w / (2 * np.pi))
    chosen_by = "config"
    gap = float("inf")
    if n_groups is None:
        chosen_by = "eigen-gap"
        top = min(m - 1, max_groups or m - 1)
        best, n_groups = -1.0, 1
        for r in range(2, top + 1):
            g = w[r] / max(w[r - 1], 1e-12)
            if g > best:
                best, n_groups = g, r
        gap = best if best > 0 else float("inf")
    else:
        n_groups = int(n_groups)
        if not 1 <= n_groups <= m:
            raise ValueError(f"n_groups {n_groups} must be between 1 and the number of machines {m}")
        if n_groups < m:
            gap = float(w[n_groups] / max(w[n_groups - 1], 1e-12))
    if n_groups == 1:
        groups = [list(names)]
    else:
        Vs = vec[:, :n_groups]
        refs = _reference_machines(Vs)
        L = Vs @ np.linalg.inv(Vs[refs])
        assign = np.argmax(L, axis=1)
        groups = []
        for gi, ref in enumerate(refs):
            members = [names[i] for i in range(m) if assign[i] == gi]
            members.sort(key=lambda nm: (nm != names[ref], names.index(nm)))
            groups.append(members)
        groups = [g for g in groups if g]
        groups.sort(key=lambda g: names.index(sorted(g, key=names.index)[0]))
    return Coherency(names, groups, freqs, len(groups), chosen_by, gap)
