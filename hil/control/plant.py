"""Small turbine plant for controller studies (numpy; Cp from the leaf module hil.emt.aero; no wire code).

One-mass rotor, aerodynamic power from Cp(lambda, beta) (paper eq. 3, c1..c6 = 0.5176, 116, 0.4, 5, 21, 0.0068),
first-order pitch servo with position and rate limits, electrical power from the MPPT / rated-power torque law.

Per-unit conventions (all on the turbine's rated power and the generator's synchronous speed):

* ``omega_r_pu``: generator rotor speed; rated speed ``omega_rated_pu`` = r_gear = 1.2 pu.
* tip-speed ratio ``lambda = lambda_nom * (omega_r / omega_rated) / (v / v_base)``: at base wind speed and rated
  speed the turbine runs at lambda_nom = 8.1 = lambda_opt (Cp_max = 0.48 at beta = 0).
* aerodynamic power ``P_m = p_base_wind_pu * Cp(lambda, beta) / Cp(lambda_nom, 0) * (v / v_base)**3`` [pu]:
  ``p_base_wind_pu`` is the paper's k_p (maximum power at base wind speed, eq. 4-5).
* torque law (converter, not the pitch controller): ``P_e = min(p_rated_pu, k_p * (omega_r / r_gear)**3)``,
  i.e. MPPT cubic below rated speed, constant rated power above it.
* ``p_e_scale`` (attribute, default 1) scales P_e: a crude grid fault (voltage dip limits the export).
* swing equation: ``2 H d(omega_r)/dt = (P_m - P_e) / omega_r`` (torques in pu), H in s.
* optional two-mass drive train (``two_mass=True``): ``2 H_t dw_t/dt = T_m - T_sh``, ``2 H_g dw_g/dt = T_sh - T_e``,
  ``T_sh = K theta + D (w_t - w_g)``, ``d(theta)/dt = 2 pi f_base (w_t - w_g)``; speeds in generator pu, Cp uses w_t,
  the measured ``omega_r_pu`` is w_g.
* pitch servo: ``d(beta)/dt = clip((beta_cmd - beta) / tau_servo_s, -rate, +rate)``, beta clipped to [min, max].
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from hil.emt.aero import CP_COEFFS, cp_ufunc  # the one Cp formula (leaf module: math + numba)


def cp(lam, beta_deg, coeffs=CP_COEFFS):
    """Power coefficient Cp(lambda, beta) of paper eq. (3); beta in degrees; clipped at 0. Works on arrays.
    The formula is `hil.emt.aero.cp_coefficient` (the EMT kernel's), so lambda is clipped at 1e-3 as there."""
    out = cp_ufunc(lam, beta_deg, *coeffs)
    return float(out) if np.ndim(out) == 0 else out


@dataclass
class TurbineParams:
    """Parameters of :class:`TurbinePlant` (units in the names)."""

    h_s: float = 1.5                 # inertia constant of the one-mass rotor [s] (paper Table 2: 1.5 MWs/MVA)
    omega_rated_pu: float = 1.2      # rated generator speed = r_gear [pu]
    lambda_nom: float = 8.1          # tip-speed ratio at base wind and rated speed (= lambda_opt)
    v_base_mps: float = 12.0         # base (rated) wind speed [m/s] (paper Table 1)
    p_base_wind_pu: float = 1.0      # k_p: aerodynamic power at base wind, lambda_nom, beta 0 [pu]
    p_rated_pu: float = 1.0          # converter power limit [pu]
    tau_servo_s: float = 0.3         # pitch servo time constant [s] (GE, Miller et al. 2003)
    pitch_min_deg: float = 0.0
    pitch_max_deg: float = 27.0
    pitch_rate_max_deg_s: float = 10.0
    rated_mw: float = 2.0            # rated turbine power [MW] (paper Table 1), for p_e_mw in measurements
    two_mass: bool = False           # two-mass drive train instead of the one-mass rotor
    h_t_s: float = 1.295             # turbine inertia [s] (two-mass; MATLAB DFIG split 4.32/0.685 scaled to 1.5 s)
    h_g_s: float = 0.205             # generator inertia [s] (two-mass)
    k_shaft_pu_per_rad: float = 1.11  # shaft stiffness [pu torque / electrical rad] (two-mass)
    d_shaft_pu: float = 1.5          # shaft damping [pu torque / pu speed] (two-mass)
    f_base_hz: float = 60.0          # electrical base frequency for the shaft twist angle
    cp_coeffs: tuple = field(default=CP_COEFFS)

    @property
    def cp_nom(self) -> float:
        return cp(self.lambda_nom, 0.0, self.cp_coeffs)


class TurbinePlant:
    """Nonlinear one-mass turbine; ``step(pitch_cmd_deg, wind_mps, dt_s)`` integrates with fixed sub-steps."""

    def __init__(self, params: TurbineParams | None = None, omega_r_pu: float = 1.2, pitch_deg: float = 0.0,
                 substep_s: float = 1e-3):
        self.p = params or TurbineParams()
        self.omega_r_pu = float(omega_r_pu)
        self.pitch_deg = float(pitch_deg)
        self.substep_s = float(substep_s)
        self.t_s = 0.0
        self.p_e_scale = 1.0  # grid-side limitation of the delivered power (e.g. 0.2 during a voltage dip)
        self.omega_t_pu = float(omega_r_pu)  # turbine-side speed (two-mass)
        self.twist_rad = self._twist_eq(self.omega_r_pu) if self.p.two_mass else 0.0

    # --- static relations -------------------------------------------------------------------------------------
    def p_mech_pu(self, omega_r_pu, pitch_deg, wind_mps):
        p = self.p
        v = max(float(wind_mps), 1e-3)
        lam = p.lambda_nom * (omega_r_pu / p.omega_rated_pu) / (v / p.v_base_mps)
        return p.p_base_wind_pu * cp(lam, pitch_deg, p.cp_coeffs) / p.cp_nom * (v / p.v_base_mps) ** 3

    def p_elec_pu(self, omega_r_pu):
        p = self.p
        return self.p_e_scale * min(p.p_rated_pu, p.p_base_wind_pu * (max(omega_r_pu, 0.0) / p.omega_rated_pu) ** 3)

    def wind_from_power(self, omega_r_pu: float, pitch_deg: float, p_e_pu: float) -> float:
        """Wind speed [m/s] at which P_m(omega_r, pitch) = p_e_pu: the rotor in balance, its wind read from its power
        (no anemometer). Raises ValueError when no wind in [1, 60] m/s gives that power."""
        f = lambda v: self.p_mech_pu(omega_r_pu, pitch_deg, v) - p_e_pu  # noqa: E731
        if not f(1.0) < 0.0 < f(60.0):
            raise ValueError(f"no wind in [1, 60] m/s gives P_m = {p_e_pu:.3f} pu at {omega_r_pu:.3f} pu, "
                             f"{pitch_deg:.1f} deg")
        return float(brentq(f, 1.0, 60.0, xtol=1e-9))

    def linearize_at(self, omega_r_pu: float, pitch_deg: float, wind_mps: float, eps: float = 1e-6,
                     p_e_pu: float | None = None):
        """(A, B, E) of ``dx/dt = A x + B u + E d`` at any operating point (x = [d_omega_r_pu, d_pitch_deg], u =
        d_pitch_cmd_deg, d = d_wind_mps), the servo unlimited; P_e from the torque law (MPPT cubic or its power
        limit), or held at p_e_pu (a saturated torque controller)."""
        p = self.p

        def f(w, b, v):
            pe = self.p_elec_pu(w) if p_e_pu is None else p_e_pu
            return (self.p_mech_pu(w, b, v) - pe) / w / (2.0 * p.h_s)

        w0, b0, v0 = omega_r_pu, pitch_deg, wind_mps
        a11 = (f(w0 + eps, b0, v0) - f(w0 - eps, b0, v0)) / (2 * eps)
        a12 = (f(w0, b0 + eps, v0) - f(w0, b0 - eps, v0)) / (2 * eps)
        e1 = (f(w0, b0, v0 + eps) - f(w0, b0, v0 - eps)) / (2 * eps)
        A = np.array([[a11, a12], [0.0, -1.0 / p.tau_servo_s]])
        return A, np.array([[0.0], [1.0 / p.tau_servo_s]]), np.array([[e1], [0.0]])

    def derivatives(self, omega_r_pu, pitch_deg, pitch_cmd_deg, wind_mps):
        p = self.p
        w = max(omega_r_pu, 0.05)
        d_omega = (self.p_mech_pu(w, pitch_deg, wind_mps) - self.p_elec_pu(w)) / w / (2.0 * p.h_s)
        d_beta = (pitch_cmd_deg - pitch_deg) / p.tau_servo_s
        d_beta = min(max(d_beta, -p.pitch_rate_max_deg_s), p.pitch_rate_max_deg_s)
        return d_omega, d_beta

    def _twist_eq(self, omega_pu):
        """Shaft twist [el rad] carrying the electrical torque in steady state."""
        return self.p_elec_pu(omega_pu) / max(omega_pu, 0.05) / self.p.k_shaft_pu_per_rad

    def _derivs2(self, wt, wg, th, b, cmd, v):
        p = self.p
        wt_, wg_ = max(wt, 0.05), max(wg, 0.05)
        t_sh = p.k_shaft_pu_per_rad * th + p.d_shaft_pu * (wt - wg)
        d_wt = (self.p_mech_pu(wt_, b, v) / wt_ - t_sh) / (2.0 * p.h_t_s)
        d_wg = (t_sh - self.p_elec_pu(wg_) / wg_) / (2.0 * p.h_g_s)
        d_th = 2.0 * math.pi * p.f_base_hz * (wt - wg)
        d_b = min(max((cmd - b) / p.tau_servo_s, -p.pitch_rate_max_deg_s), p.pitch_rate_max_deg_s)
        return d_wt, d_wg, d_th, d_b

    # --- dynamics -----------------------------------------------------------------------------------------------
    def step(self, pitch_cmd_deg: float, wind_mps: float, dt_s: float) -> dict:
        """Advance by dt_s holding pitch_cmd_deg and wind_mps (zero-order hold); return the measurements."""
        p = self.p
        n = max(1, int(round(dt_s / self.substep_s)))
        h = dt_s / n
        cmd = min(max(float(pitch_cmd_deg), p.pitch_min_deg), p.pitch_max_deg)
        if p.two_mass:
            clip = lambda b: min(max(b, p.pitch_min_deg), p.pitch_max_deg)  # noqa: E731
            for _ in range(n):  # Heun
                x0 = (self.omega_t_pu, self.omega_r_pu, self.twist_rad, self.pitch_deg)
                k1 = self._derivs2(*x0, cmd, wind_mps)
                x1 = [a + h * d for a, d in zip(x0, k1)]
                x1[3] = clip(x1[3])
                k2 = self._derivs2(*x1, cmd, wind_mps)
                wt, wg, th, b = (a + 0.5 * h * (d1 + d2) for a, d1, d2 in zip(x0, k1, k2))
                self.omega_t_pu, self.omega_r_pu, self.twist_rad, self.pitch_deg = wt, wg, th, clip(b)
            self.t_s += dt_s
            return self.measurements(wind_mps)
        for _ in range(n):  # Heun (explicit trapezoid)
            w0, b0 = self.omega_r_pu, self.pitch_deg
            dw1, db1 = self.derivatives(w0, b0, cmd, wind_mps)
            w1, b1 = w0 + h * dw1, min(max(b0 + h * db1, p.pitch_min_deg), p.pitch_max_deg)
            dw2, db2 = self.derivatives(w1, b1, cmd, wind_mps)
            self.omega_r_pu = w0 + 0.5 * h * (dw1 + dw2)
            self.pitch_deg = min(max(b0 + 0.5 * h * (db1 + db2), p.pitch_min_deg), p.pitch_max_deg)
        self.t_s += dt_s
        return self.measurements(wind_mps)

    def measurements(self, wind_mps: float, x_pu: float = 0.1, v_b_mag_pu: float = 1.0) -> dict:
        """Controller measurement dict (hil.control keys); PCC/boundary phasors consistent with P_e over X."""
        pe = self.p_elec_pu(self.omega_r_pu)
        v_pcc = 1.0
        s = max(-1.0, min(1.0, pe * x_pu / (v_pcc * v_b_mag_pu)))
        delta = math.asin(s)
        w_aero = self.omega_t_pu if self.p.two_mass else self.omega_r_pu
        pm = self.p_mech_pu(w_aero, self.pitch_deg, wind_mps)
        return {
            "t_s": self.t_s, "omega_r_pu": self.omega_r_pu, "pitch_deg": self.pitch_deg,
            "p_e_mw": pe * self.p.rated_mw, "rated_mw": self.p.rated_mw,
            "t_mech_pu": pm / max(w_aero, 0.05), "v_pcc_pu": v_pcc,
            "v_pcc_mag_pu": v_pcc, "v_pcc_ang_rad": delta, "v_b_mag_pu": v_b_mag_pu, "v_b_ang_rad": 0.0,
            "x_pu": x_pu,
        }

    # --- operating points and linearisation ----------------------------------------------------------------------
    def trim_pitch_deg(self, wind_mps: float, omega_r_pu: float | None = None) -> float:
        """Pitch [deg] that balances P_m = P_e at omega_r (default rated) for wind_mps (0 if below rated)."""
        p = self.p
        w = p.omega_rated_pu if omega_r_pu is None else omega_r_pu
        pe = self.p_elec_pu(w)
        f = lambda b: self.p_mech_pu(w, b, wind_mps) - pe  # noqa: E731
        if f(p.pitch_min_deg) <= 0.0:
            return p.pitch_min_deg
        if f(p.pitch_max_deg) > 0.0:
            raise ValueError(f"wind {wind_mps} m/s: no trim pitch within {p.pitch_max_deg} deg")
        return float(brentq(f, p.pitch_min_deg, p.pitch_max_deg, xtol=1e-12))

    def linearize(self, wind_mps: float, omega_r_pu: float | None = None, eps: float = 1e-6):
        """Continuous linear model around the trim point (above rated: constant-power branch of the torque law).

        States x = [d_omega_r_pu, d_pitch_deg], input u = d_pitch_cmd_deg, disturbance d = d_wind_mps:
        ``dx/dt = A x + B u + E d``. Returns (A, B, E, pitch0_deg).
        """
        p = self.p
        w0 = p.omega_rated_pu if omega_r_pu is None else omega_r_pu
        b0 = self.trim_pitch_deg(wind_mps, w0)
        # constant electrical power at the trim point (saturated torque controller)
        A, B, E = self.linearize_at(w0, b0, wind_mps, eps, p_e_pu=self.p_elec_pu(w0))
        return A, B, E, b0


def discretize(A, B, ts_s: float):
    """Zero-order-hold discretisation (Ad, Bd) of dx/dt = A x + B u."""
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * ts_s
    M[:n, n:] = B * ts_s
    Me = expm(M)
    return Me[:n, :n], Me[:n, n:]


def arx_from_ss(Ad, Bd, C):
    """Second-order ARX (a1, a2, b1, b2) of y = C x for a 2-state discrete system (exact transfer function)."""
    Ad = np.asarray(Ad, float)
    Bd = np.asarray(Bd, float).reshape(2)
    C = np.asarray(C, float).reshape(2)
    a1 = -np.trace(Ad)
    a2 = np.linalg.det(Ad)
    # B(z)/A(z) with z = q^-1: b1 = C B, b2 = C (A + a1 I) B
    b1 = C @ Bd
    b2 = C @ ((Ad + a1 * np.eye(2)) @ Bd)
    return float(a1), float(a2), float(b1), float(b2)


def prior_arx(params: TurbineParams, omega_r_pu: float, pitch_deg: float, p_e_pu: float,
              ts_s: float) -> tuple[float, float, float, float]:
    """Second-order ARX (a1, a2, b1, b2) from the pitch command to the rotor speed [pu/deg], sampled at ts_s, of the
    one-mass model linearised where the turbine runs (wind from P_e = P_m): a starting estimate for the STR's RLS.
    ValueError when no wind fits the measured power."""
    plant = TurbinePlant(params, omega_r_pu, pitch_deg)
    wind = plant.wind_from_power(omega_r_pu, pitch_deg, p_e_pu)
    A, B, _ = plant.linearize_at(omega_r_pu, pitch_deg, wind)
    Ad, Bd = discretize(A, B, ts_s)
    return arx_from_ss(Ad, Bd, [1.0, 0.0])
