"""Speed references: the paper's sensorless reference (section V, steps 1-3) and the GE 1.5 MW curve.

Sensorless reference (all powers in pu of the turbine rating, speeds in pu of synchronous speed):

* step 2 (paper's second eq. labelled 39): ``P_e = V_pcc V_B / X * sin(delta_pcc - delta_B)``. The paper prints
  ``sin(delta_B - delta_pcc)``, which is negative for a generator exporting power towards the boundary; we use the
  export-positive sign. If X is on a system base S_x [MVA], ``P_e [turbine pu] = P_e [S_x pu] * S_x / P_rated``.
* step 1 (eq. 6 at MPPT, c_p = lambda = 1 pu): ``P_m(omega) = k_p (omega / r_gear)^3``.
* step 3: the speed at which the MPPT mechanical power equals the delivered power, ``P_m(omega_ref) = P_e``:
  closed form ``omega_ref = r_gear (P_e / k_p)^(1/3)``, capped at the rated speed (1.2 pu), floored at omega_min.

The paper's step-3 update ``omega(t+1) = (P_m - P_e) / (J (omega(t) - omega(t-1)) / dt)`` is 0/0 at convergence.
Its intent is to run the rotor equation to equilibrium; :func:`omega_ref_iterative` does that robustly with a
virtual rotor driven by P_e and loaded by the MPPT characteristic, ``J omega d(omega)/d(tau) = P_e - P_m(omega)``,
integrated in pseudo-time with the self-scaled step J w / P_m'(w) (which makes each step a Newton step, so J and
the step size cancel out), kept within the same cap.
"""
from __future__ import annotations

import math


def pe_from_phasors(v_pcc_mag_pu, v_pcc_ang_rad, v_b_mag_pu, v_b_ang_rad, x_pu) -> float:
    """Active power PCC -> boundary over reactance X, export positive [pu on the base of X]."""
    return v_pcc_mag_pu * v_b_mag_pu / x_pu * math.sin(v_pcc_ang_rad - v_b_ang_rad)


def mppt_power_pu(omega_r_pu, k_p_pu, r_gear) -> float:
    """Step 1: P_m = k_p (omega_r / r_gear)^3 [pu]."""
    return k_p_pu * (omega_r_pu / r_gear) ** 3


def omega_ref_closed_form(p_e_pu, k_p_pu=1.0, r_gear=1.2, omega_rated_pu=1.2, omega_min_pu=0.7) -> float:
    """Fixed point of P_m(omega) = P_e: r_gear (P_e / k_p)^(1/3), clipped to [omega_min_pu, omega_rated_pu]."""
    if not math.isfinite(p_e_pu) or p_e_pu <= 0.0:
        return omega_min_pu
    w = r_gear * (p_e_pu / k_p_pu) ** (1.0 / 3.0)
    return min(max(w, omega_min_pu), omega_rated_pu)


def omega_ref_iterative(p_e_pu, k_p_pu=1.0, r_gear=1.2, omega_rated_pu=1.2, omega_min_pu=0.7, omega0_pu=1.0,
                        relax=1.0, tol_pu=1e-13, max_iter=100) -> tuple[float, int]:
    """Steps 1-3 iterated to the fixed point; returns (omega_ref, iterations).

    Virtual rotor ``J w dw/dtau = P_e - P_m(w)``, one explicit pseudo-time step per iteration with the step
    ``dtau = relax * J w / P_m'(w)`` (the step that reaches the equilibrium of the linearised virtual rotor), i.e.
    ``w <- w + relax (P_e - P_m(w)) / P_m'(w)`` (Newton's method on P_m(w) = P_e; J and the time step cancel).
    P_m is convex and increasing for w > 0, so it converges monotonically (quadratically for relax = 1) from any
    start; the iterate is kept inside [omega_min, omega_rated] (the cap of the closed form).
    """
    if not math.isfinite(p_e_pu) or p_e_pu <= 0.0:
        return omega_min_pu, 0
    if not 0.0 < relax <= 1.0:
        raise ValueError(f"relax = {relax!r} must be in (0, 1]")
    w = min(max(float(omega0_pu), omega_min_pu), omega_rated_pu)
    for it in range(1, max_iter + 1):
        dp = p_e_pu - mppt_power_pu(w, k_p_pu, r_gear)
        if abs(dp) <= tol_pu * max(1.0, p_e_pu):
            return w, it
        dpm = 3.0 * k_p_pu * w * w / r_gear ** 3
        w_new = min(max(w + relax * dp / dpm, omega_min_pu), omega_rated_pu)
        if w_new == w:  # pinned at a bound (fixed point outside the range)
            return w, it
        w = w_new
    return w, max_iter


def paper_step3_literal(p_m_pu, p_e_pu, omega_now_pu, omega_prev_pu, j_pu, dt_s) -> float:
    """The paper's printed step-3 update (kept only to document that it is 0/0 at convergence)."""
    accel = (omega_now_pu - omega_prev_pu) / dt_s
    if accel == 0.0:
        return math.nan
    return (p_m_pu - p_e_pu) / (j_pu * accel)


def omega_ref_ge(p_pu: float) -> float:
    """GE 1.5 MW speed reference (Miller et al. 2003): -0.67 P^2 + 1.42 P + 0.51 for P < 0.75, else 1.2 pu."""
    if not math.isfinite(p_pu):
        return 1.2
    p = max(p_pu, 0.0)
    if p < 0.75:
        return -0.67 * p * p + 1.42 * p + 0.51
    return 1.2
