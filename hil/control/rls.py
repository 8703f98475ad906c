"""Recursive least squares with exponential forgetting (paper eqs. 25-30) and practical safeguards.

Model: ``y(k) = phi(k)' theta + eps(k)``. For the ARX of eq. 31,
``phi(k) = [-y(k-1), -y(k-2), u(k-1), u(k-2)]`` and ``theta = [a1, a2, b1, b2]``.

Update (eq. 29, 30 with forgetting factor gamma)::

    K(k) = P(k-1) phi / (gamma + phi' P(k-1) phi)
    theta(k) = theta(k-1) + K(k) [y(k) - phi' theta(k-1)]           (eq. 28)
    P(k) = [I - K(k) phi'] P(k-1) / gamma

Safeguards (each reported in ``flags`` of the last update):

* dead zone: if |a-priori error| <= dead_zone, no update and no forgetting (P cannot wind up without information);
* covariance upper bound: trace(P) <= trace_max (scaled down otherwise: no covariance blow-up when unexcited);
* covariance lower bound: trace(P) >= trace_min (identity added otherwise: keeps the ability to track);
* outlier clipping (``outlier_sigma`` > 0): the error used in eq. 28 is limited to outlier_sigma x the running
  RMS of past a-priori errors (a wind step or a fault is not a plant change);
* ``reset()``: P back to p0 * I (e.g. after a detected parameter jump);
* ``project(c, d)``: keeps ``c' theta >= d`` by projection in the P-metric (sign constraint on b1 + b2).
"""
from __future__ import annotations

import math

import numpy as np


class RLS:
    def __init__(self, n_params: int, forgetting: float = 0.98, p0: float = 1e3, theta0=None,
                 trace_max: float = 1e6, trace_min: float = 0.0, dead_zone: float = 0.0,
                 outlier_sigma: float = 0.0):
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting = {forgetting!r} must be in (0, 1]; practitioners use 0.95-0.995")
        self.n = int(n_params)
        self.gamma = float(forgetting)
        self.p0 = float(p0)
        self.trace_max = float(trace_max)
        self.trace_min = float(trace_min)
        self.dead_zone = float(dead_zone)
        self.outlier_sigma = float(outlier_sigma)
        self.err_var = 0.0
        self.theta = np.zeros(self.n) if theta0 is None else np.array(theta0, dtype=float).reshape(self.n)
        self.P = self.p0 * np.eye(self.n)
        self.n_updates = 0
        self.flags: set[str] = set()
        self.last_error = 0.0

    def reset(self, theta=None, p0: float | None = None):
        """Covariance reset (and optionally the estimate)."""
        if p0 is not None:
            self.p0 = float(p0)
        self.P = self.p0 * np.eye(self.n)
        if theta is not None:
            self.theta = np.array(theta, dtype=float).reshape(self.n)
        self.flags = {"cov_reset"}

    def predict(self, phi) -> float:
        return float(np.dot(phi, self.theta))

    def update(self, phi, y: float) -> float:
        """One RLS step; returns the a-priori prediction error. Non-finite data are rejected (flag 'rejected')."""
        self.flags = set()
        phi = np.asarray(phi, dtype=float).reshape(self.n)
        if not (np.all(np.isfinite(phi)) and np.isfinite(y)):
            self.flags.add("rejected")
            return float("nan")
        eps = float(y - phi @ self.theta)
        self.last_error = eps
        if abs(eps) <= self.dead_zone:
            self.flags.add("dead_zone")
            return eps
        if self.outlier_sigma > 0.0 and self.n_updates >= 10:
            lim = self.outlier_sigma * math.sqrt(self.err_var)
            e_used = min(max(eps, -lim), lim)
            if e_used != eps:
                self.flags.add("outlier")
        else:
            e_used = eps
        # running a-priori error variance (for outlier clipping and convergence tests)
        self.err_var = eps * eps if self.n_updates == 0 else 0.99 * self.err_var + 0.01 * min(eps * eps, 25.0 * max(
            self.err_var, 1e-300))
        Pphi = self.P @ phi
        denom = self.gamma + float(phi @ Pphi)
        K = Pphi / denom                                   # eq. 29
        theta = self.theta + K * e_used                    # eq. 28
        P = (self.P - np.outer(K, Pphi)) / self.gamma      # eq. 30 ([I - K phi'] P = P - K (P phi)')
        P = 0.5 * (P + P.T)
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(P))):
            self.flags.add("rejected")
            return eps
        self.theta = theta
        self.P = P
        tr = float(np.trace(P))
        if tr > self.trace_max:
            self.P *= self.trace_max / tr
            self.flags.add("cov_upper")
        elif tr < self.trace_min:
            self.P += (self.trace_min - tr) / self.n * np.eye(self.n)
            self.flags.add("cov_lower")
        self.n_updates += 1
        return eps

    def project(self, c, d: float) -> bool:
        """Enforce ``c' theta >= d`` (P-metric projection onto the boundary). Returns True if it acted."""
        c = np.asarray(c, dtype=float).reshape(self.n)
        g = float(c @ self.theta)
        if g >= d:
            return False
        Pc = self.P @ c
        cPc = float(c @ Pc)
        if cPc <= 0.0 or not np.isfinite(cPc):
            self.theta = self.theta + c * (d - g) / float(c @ c)
        else:
            self.theta = self.theta + Pc * (d - g) / cPc
        self.flags.add("projected")
        return True
