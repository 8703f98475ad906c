"""Small-signal analysis: numerical linearisation of the TSA engine's DAE, eigenvalues, participation factors."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels as K
from .tsa import TransientSimulator


@dataclass
class Mode:
    eigenvalue: complex
    freq_hz: float
    damping_ratio: float
    rotor_share: float              # participation share of rotor angle/speed states
    machine_participation: dict     # machine name -> normalised participation (sum 1)
    dominant_machines: list

    def to_dict(self) -> dict:
        return {"real_per_s": self.eigenvalue.real, "imag_rad_per_s": self.eigenvalue.imag, "freq_hz": self.freq_hz,
                "damping_ratio": self.damping_ratio, "rotor_share": self.rotor_share,
                "dominant_machines": self.dominant_machines,
                "machine_participation": {k: round(v, 4) for k, v in self.machine_participation.items()}}


def linearize(sim: TransientSimulator, eps: float = 1e-6):
    """State matrix A = fx - fy gy^-1 gx at the present point (active states only), by central differences.
    Returns (A, state labels)."""
    nb = sim.nb
    act = sim.act
    na = act.size
    y0 = sim.V.copy()

    def ev(x, y):
        f = np.zeros_like(x); g = np.zeros(2 * nb)
        K.eval_all(x, y[:nb].copy(), y[nb:].copy(), sim.P, sim.mbus, sim.ws, sim.G, sim.B, sim.lbus, sim.L,
                   sim.vbrk, sim.iext, f, g)
        return f[act], g

    fx = np.zeros((na, na)); gx = np.zeros((2 * nb, na))
    fy = np.zeros((na, 2 * nb)); gy = np.zeros((2 * nb, 2 * nb))
    for k, j in enumerate(act):
        xp = sim.x.copy(); xm = sim.x.copy()
        h = eps * (1 + abs(sim.x[j]))
        xp[j] += h; xm[j] -= h
        (f1, g1), (f2, g2) = ev(xp, y0), ev(xm, y0)
        fx[:, k] = (f1 - f2) / (2 * h); gx[:, k] = (g1 - g2) / (2 * h)
    for k in range(2 * nb):
        yp = y0.copy(); ym = y0.copy()
        h = eps * (1 + abs(y0[k]))
        yp[k] += h; ym[k] -= h
        (f1, g1), (f2, g2) = ev(sim.x, yp), ev(sim.x, ym)
        fy[:, k] = (f1 - f2) / (2 * h); gy[:, k] = (g1 - g2) / (2 * h)
    A = fx - fy @ np.linalg.solve(gy, gx)
    labels = [(sim.names[j // K.NS], K.STATE_NAMES[j % K.NS]) for j in act]
    return A, labels


def participation(A):
    """Eigenvalues and participation factors p[k, i] = |v_ki w_ik| normalised per mode (columns sum to 1)."""
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    P = np.abs(V * W.T)
    P = P / P.sum(axis=0, keepdims=True)
    return lam, P


def analyse(sim: TransientSimulator, f_min_hz: float = 0.1, f_max_hz: float = 3.0, rotor_min: float = 0.3):
    """All modes plus the electromechanical ones (frequency in [f_min_hz, f_max_hz], rotor-state share >= rotor_min),
    sorted by frequency. Returns (eigenvalues, electromechanical Mode list)."""
    A, labels = linearize(sim)
    lam, P = participation(A)
    rotor = np.array([s in ("delta_rad", "omega_pu") for _, s in labels])
    out = []
    for i, l in enumerate(lam):
        if l.imag <= 0:
            continue
        f = l.imag / (2 * np.pi)
        share = float(P[rotor, i].sum())
        if not (f_min_hz <= f <= f_max_hz and share >= rotor_min):
            continue
        mp = {}
        for (nm, s), p in zip(labels, P[:, i]):
            if s in ("delta_rad", "omega_pu"):
                mp[nm] = mp.get(nm, 0.0) + float(p)
        tot = sum(mp.values())
        mp = {k: v / tot for k, v in mp.items()}
        dom = [k for k, v in sorted(mp.items(), key=lambda kv: -kv[1]) if v >= 0.15]
        zeta = float(-l.real / abs(l))
        out.append(Mode(complex(l), float(f), zeta, share, mp, dom))
    out.sort(key=lambda m: m.freq_hz)
    return lam, out
