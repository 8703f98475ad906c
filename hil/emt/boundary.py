"""Boundary-interface helpers: the one-cycle DFT phasor estimator (same code as in the kernel) and FDNE
utilities (frequency response of eq. 7, coefficients of simple discrete admittances)."""
from __future__ import annotations

import math

import numpy as np

from .kernel import dft_push
from .solver import fdne_admittance

__all__ = ["PhasorEstimator", "fdne_admittance", "fdne_rl_trapezoidal", "fdne_rl_forward_euler",
           "dft_off_nominal"]


class PhasorEstimator:
    """One-cycle DFT of a three-phase signal: positive-sequence phasor (RMS, phase a) in the frame w0 t.
    Delay: a full cycle T0 to settle, group delay T0/2. Off-nominal frequency f: see dft_off_nominal."""

    def __init__(self, f0_hz: float = 60.0, dt_s: float = 50e-6):
        L = 1.0 / (f0_hz * dt_s)
        self.nwin = int(math.floor(L + 1e-9))
        self.frac = L - self.nwin
        self.w0, self.dt = 2 * math.pi * f0_hz, dt_s
        self.buf = np.zeros((1, self.nwin + 2), complex)
        self.sum = np.zeros(1, complex)
        self.pos = 0
        self.k = 0

    def push(self, xa: float, xb: float, xc: float) -> complex:
        """Sample at t = k dt (k counts pushes from 0)."""
        self.pos = (self.pos + 1) % (self.nwin + 2)
        wt = self.w0 * self.k * self.dt
        self.k += 1
        return complex(dft_push(self.buf, self.sum, 0, self.pos, xa, xb, xc, math.cos(wt), math.sin(wt),
                                self.nwin, self.frac))


def dft_off_nominal(df_hz: float, f0_hz: float = 60.0) -> tuple[float, float]:
    """(magnitude factor, phase lag rad) of the one-cycle average for a balanced signal at f0 + df:
    sinc(pi df/f0) and pi df/f0 (the estimate is the phasor at t - T0/2)."""
    x = math.pi * df_hz / f0_hz
    return (math.sin(x) / x if x else 1.0), x


def fdne_rl_trapezoidal(r_pu: float, x_pu: float, dt_s: float = 50e-6, f0_hz: float = 60.0) -> dict:
    """FDNE coefficients (with direct term) of a series R + jX admittance, trapezoidal rule."""
    l = x_pu / (2 * math.pi * f0_hz)
    g = 1.0 / (r_pu + 2 * l / dt_s)
    return {"a": [-g * (2 * l / dt_s - r_pu)], "b": [g], "b0": g, "units": "pu"}


def fdne_rl_forward_euler(r_pu: float, x_pu: float, dt_s: float = 50e-6, f0_hz: float = 60.0) -> dict:
    """Strictly proper FDNE (paper eq. 7 form, b0 = 0) of a series R + jX admittance, forward Euler."""
    l = x_pu / (2 * math.pi * f0_hz)
    return {"a": [-(1 - r_pu * dt_s / l)], "b": [dt_s / l], "b0": 0.0, "units": "pu"}
