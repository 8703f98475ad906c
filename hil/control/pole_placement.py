"""Pole-shifting self-tuning PID design (paper eqs. 31-39, system of DESIGN.md section 5).

Notation (z = q^-1):  plant ``A y = B u`` with ``A = 1 + a1 z + a2 z^2``, ``B = b1 z + b2 z^2``;
controller ``R u = S e`` with ``e = -y`` (the regulated error), ``R = (1 - z)(1 + r1 z)``, ``S = s0 + s1 z + s2 z^2``.
Closed loop: ``A R + B S = T`` with the target

* ``extra_pole="paper"``: ``T = (1 + alpha z)(1 + a1 alpha z + a2 alpha^2 z^2)`` (eq. 33 literally: the extra pole
  sits at q = -alpha, on the negative real axis);
* ``extra_pole=p`` (a number in [0, 1)): ``T = (1 - p z)(1 + a1 alpha z + a2 alpha^2 z^2)`` (extra pole at q = +p).

The second factor is A with every root multiplied by alpha (pole shifting). ``T = 1 + t1 z + t2 z^2 + t3 z^3``;
the z^4 coefficient of A R + B S must vanish, giving the 4x4 system of DESIGN.md section 5.

PID form (DESIGN.md): ``u = [Kp + Ki Ts/(1 - z) + (Kd/Ts)(1 - z)/(1 + r1 z)] e``, i.e.
``s0 = Kp + Ki Ts + Kd/Ts``, ``s1 = Kp (r1 - 1) + Ki Ts r1 - 2 Kd/Ts``, ``s2 = Kd/Ts - r1 Kp`` and back
``Ki = (s0+s1+s2)/(Ts (1+r1))``, ``Kp = (s0 - s2 - Ki Ts)/(1+r1)``, ``Kd = Ts (s2 + r1 Kp)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def target_coeffs(a1: float, a2: float, alpha: float, extra_pole="paper") -> tuple[float, float, float]:
    """(t1, t2, t3) of the target T = (1 + c z)(1 + a1 alpha z + a2 alpha^2 z^2); c = alpha ('paper') or -p."""
    c = alpha if extra_pole == "paper" else -float(extra_pole)
    f1, f2 = a1 * alpha, a2 * alpha * alpha
    return c + f1, f2 + c * f1, c * f2


def sylvester(a1, a2, b1, b2) -> np.ndarray:
    """Matrix of the linear system for (r1, s0, s1, s2) (DESIGN.md section 5)."""
    return np.array([[1.0, b1, 0.0, 0.0],
                     [a1 - 1.0, b2, b1, 0.0],
                     [a2 - a1, 0.0, b2, b1],
                     [-a2, 0.0, 0.0, b2]])


def solve_rs(a1, a2, b1, b2, t) -> tuple[float, float, float, float]:
    """Solve A R + B S = T for (r1, s0, s1, s2); raises numpy.linalg.LinAlgError if singular."""
    t1, t2, t3 = t
    rhs = np.array([t1 + 1.0 - a1, t2 + a1 - a2, t3 + a2, 0.0])
    r1, s0, s1, s2 = np.linalg.solve(sylvester(a1, a2, b1, b2), rhs)
    return float(r1), float(s0), float(s1), float(s2)


def closed_loop_poly(a1, a2, b1, b2, r1, s0, s1, s2) -> np.ndarray:
    """Coefficients [1, c1, c2, c3, c4] (ascending powers of z = q^-1) of A R + B S."""
    AR = np.convolve([1.0, a1, a2], [1.0, r1 - 1.0, -r1])
    BS = np.convolve([0.0, b1, b2], [s0, s1, s2])
    return AR + np.concatenate([BS, np.zeros(len(AR) - len(BS))])


def rs_to_pid(r1, s0, s1, s2, ts_s) -> tuple[float, float, float]:
    """(Kp, Ki, Kd) on e = -y, DESIGN.md section 5 structure."""
    ki = (s0 + s1 + s2) / (ts_s * (1.0 + r1))
    kp = (s0 - s2 - ki * ts_s) / (1.0 + r1)
    kd = ts_s * (s2 + r1 * kp)
    return kp, ki, kd


def pid_to_rs(kp, ki, kd, r1, ts_s) -> tuple[float, float, float]:
    """(s0, s1, s2) of the PID with derivative filter 1/(1 + r1 z) (inverse of :func:`rs_to_pid`)."""
    s0 = kp + ki * ts_s + kd / ts_s
    s1 = kp * (r1 - 1.0) + ki * ts_s * r1 - 2.0 * kd / ts_s
    s2 = kd / ts_s - r1 * kp
    return s0, s1, s2


def rs_to_pid_paper(r1, s0, s1, s2, ts_s) -> tuple[float, float, float]:
    """The paper's eqs. 37-39 (the second 'K_p' read as K_d), for S defined on y (u = -S/R y).

    They invert the paper's s0..s2 expressions (text under eq. 36), which correspond to
    ``u = Kp e + [Ki Ts/(1 - z) + (Kd/Ts)(1 - z)] e / (1 + r1 z)`` (integral term also filtered by 1/(1 + r1 z));
    with ``S_y = -S_e`` the signs of eqs. 37-39 follow. Same R and S, different split into gains.
    """
    ki = -(s0 + s1 + s2) / ts_s
    kp = (s1 + 2.0 * s2) / (1.0 + r1)
    kd = ts_s * (r1 * s1 - (1.0 - r1) * s2) / (1.0 + r1)
    return kp, ki, kd


@dataclass
class Design:
    """Result of :func:`design`. ``ok`` False means: do not use (flags/reason say why)."""

    ok: bool
    r1: float = 0.0
    s0: float = 0.0
    s1: float = 0.0
    s2: float = 0.0
    alpha_used: float = float("nan")
    cond: float = float("inf")
    flags: set = field(default_factory=set)
    reason: str = ""


def design(a1, a2, b1, b2, alpha: float, extra_pole="paper", r1_max: float = 0.95, cond_max: float = 1e8,
           pole_max: float = 0.999, n_backoff: int = 20, b_sum_rel_min: float = 1e-3) -> Design:
    """Pole-shifting design with safeguards.

    * ``b1 + b2 = 0`` (relative to |b1| + |b2| below ``b_sum_rel_min``): zero static gain, the integral action of
      R cannot be placed -> refused, flag ``b_sum_zero``.
    * common factor of A and B (the scaled system matrix has condition number above ``cond_max``) -> refused,
      flag ``common_factor``.
    * target poles must lie inside |q| <= pole_max: alpha is capped at pole_max / max|root of A| (flag ``alpha_capped``).
    * |r1| < r1_max (stable, non-ringing R): alpha is backed off towards 1 (less aggressive) in ``n_backoff`` steps,
      then towards 0; flag ``alpha_backed_off``; none works -> refused, flag ``r1_unstable``.
    """
    flags: set = set()
    vals = (a1, a2, b1, b2, alpha)
    if not all(math.isfinite(v) for v in vals):
        return Design(False, flags={"nonfinite"}, reason="non-finite model or alpha")
    bn = abs(b1) + abs(b2)
    if bn == 0.0 or abs(b1 + b2) < b_sum_rel_min * bn:
        return Design(False, flags={"b_sum_zero"}, reason="b1 + b2 = 0: no static gain, integral action impossible")
    M = sylvester(a1, a2, b1, b2)
    scale = np.diag([1.0, 1.0 / bn, 1.0 / bn, 1.0 / bn])  # column scaling: b-columns to unit size
    sv = np.linalg.svd(M @ scale, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not math.isfinite(cond) or cond > cond_max:
        return Design(False, cond=cond, flags={"common_factor"},
                      reason=f"A and B (nearly) share a root: condition number {cond:.3g} > {cond_max:g}")
    disc = a1 * a1 - 4.0 * a2  # roots in q of q^2 + a1 q + a2
    if disc >= 0.0:
        sq = math.sqrt(disc)
        rho = max(abs(-a1 + sq), abs(-a1 - sq)) / 2.0
    else:
        rho = math.sqrt(a2)
    alpha0 = float(alpha)
    if rho * alpha0 > pole_max:
        alpha0 = pole_max / rho
        flags.add("alpha_capped")
    alpha_hi = min(1.0, pole_max / rho) if rho > 0 else 1.0
    candidates = [alpha0]
    candidates += [alpha0 + (alpha_hi - alpha0) * k / n_backoff for k in range(1, n_backoff + 1)]
    candidates += [alpha0 * (1.0 - k / n_backoff) for k in range(1, n_backoff)]
    for i, al in enumerate(candidates):
        if extra_pole != "paper" and float(extra_pole) > pole_max:
            return Design(False, cond=cond, flags=flags | {"bad_extra_pole"}, reason="extra pole outside pole_max")
        t = target_coeffs(a1, a2, al, extra_pole)
        try:
            r1, s0, s1, s2 = solve_rs(a1, a2, b1, b2, t)
        except np.linalg.LinAlgError:
            return Design(False, cond=cond, flags=flags | {"common_factor"}, reason="singular system")
        if all(math.isfinite(v) for v in (r1, s0, s1, s2)) and abs(r1) < r1_max:
            if i > 0:
                flags.add("alpha_backed_off")
            return Design(True, r1, s0, s1, s2, al, cond, flags)
    return Design(False, cond=cond, flags=flags | {"r1_unstable"},
                  reason=f"no alpha gives |r1| < {r1_max}")


def resample_arx(a1, a2, b1, b2, n: int, imag_tol: float = 1e-6) -> tuple[float, float, float, float] | None:
    """The second-order ARX identified at the sample time n Ts, expressed at Ts (``None`` if it has no LTI
    continuous-time equivalent, e.g. a real negative pole).

    Exact for a plant that is LTI between the samples with a zero-order-hold input: the slow model's state space
    (observable canonical form) with the input as an extra, constant state is ``M = [[Ad, Bd], [0, 1]]``; the same
    plant over Ts is ``M^(1/n)`` (principal root: the matrix exponential of the continuous model times Ts).
    """
    if n == 1:
        return float(a1), float(a2), float(b1), float(b2)
    M = np.array([[-a1, 1.0, b1], [-a2, 0.0, b2], [0.0, 0.0, 1.0]])
    try:
        lam, V = np.linalg.eig(M)
        if np.linalg.cond(V) < 1e8:   # diagonalisable: principal n-th root of each eigenvalue
            Mf = (V * lam.astype(complex) ** (1.0 / n)) @ np.linalg.inv(V)
        else:                         # (nearly) repeated poles: Schur-Pade
            from scipy.linalg import fractional_matrix_power

            Mf = np.asarray(fractional_matrix_power(M, 1.0 / n))
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(Mf)) or np.max(np.abs(np.imag(Mf))) > imag_tol * max(1.0, np.max(np.abs(Mf))):
        return None
    Mf = np.real(Mf)
    Ad, Bd = Mf[:2, :2], Mf[:2, 2]
    f1 = -float(np.trace(Ad))
    f2 = float(np.linalg.det(Ad))
    C = np.array([1.0, 0.0])
    g1 = float(C @ Bd)
    g2 = float(C @ ((Ad + f1 * np.eye(2)) @ Bd))
    return f1, f2, g1, g2
