"""IEC 61400-1 (ed. 3) normal turbulence model, longitudinal component, Kaimal spectrum.

* sigma1 = I_ref (0.75 V_hub + 5.6) [m/s], I_ref = 0.16 / 0.14 / 0.12 for categories A / B / C (eq. 11 of the
  standard, NTM, 90 % quantile).
* longitudinal turbulence scale parameter Lambda1 = 0.7 z_hub for z_hub <= 60 m, 42 m above; integral scale
  L_u = 8.1 Lambda1 (= 340.2 m for hubs above 60 m).
* one-sided Kaimal PSD: S_u(f) = 4 sigma1^2 (L_u / V_hub) / (1 + 6 f L_u / V_hub)^(5/3)  [(m/s)^2/Hz];
  its integral over 0..inf is exactly sigma1^2.

Synthesis (Shinozuka/FFT): on the record of length T = N dt, component k (f_k = k / T, k = 1..N/2 - 1) has amplitude
sqrt(2 S(f_k) / T) and a uniformly random phase from ``numpy.random.default_rng(seed)``; the series is the inverse
real FFT (periodic with period T). Deterministic amplitudes make the record's variance exactly sum S(f_k)/T; the
finite record lacks the part of the spectrum below 1/T and above Nyquist, so its sigma is below sigma1 by the
factor sqrt(sum S(f_k)/T / sigma1^2) (0.96 for 10 min at 15 m/s, 0.99 for 1 h). ``scale_to_sigma=True`` rescales the
record so that its standard deviation equals sigma1 (the IEC definition of sigma1 as the 10-minute value).
"""
from __future__ import annotations

import math

import numpy as np

I_REF = {"A+": 0.18, "A": 0.16, "B": 0.14, "C": 0.12}


def sigma1_mps(v_hub_mps: float, i_ref: float) -> float:
    """NTM standard deviation sigma1 = I_ref (0.75 V_hub + 5.6) [m/s]."""
    return i_ref * (0.75 * v_hub_mps + 5.6)


def integral_scale_m(hub_height_m: float) -> float:
    """Kaimal integral scale L_u = 8.1 Lambda1, Lambda1 = 0.7 z (z <= 60 m) or 42 m [m]."""
    lam1 = 0.7 * hub_height_m if hub_height_m <= 60.0 else 42.0
    return 8.1 * lam1


def kaimal_psd(f_hz, v_hub_mps: float, sigma_mps: float, l_u_m: float):
    """One-sided Kaimal PSD [(m/s)^2/Hz]."""
    f = np.asarray(f_hz, dtype=float)
    tl = l_u_m / v_hub_mps
    return 4.0 * sigma_mps ** 2 * tl / (1.0 + 6.0 * f * tl) ** (5.0 / 3.0)


class KaimalTurbulence:
    """Seeded longitudinal turbulence u'(t) [m/s] (zero mean) on a periodic record of duration_s at dt_s."""

    def __init__(self, v_hub_mps: float, i_ref: float = 0.16, seed: int = 0, duration_s: float = 600.0,
                 dt_s: float = 0.05, hub_height_m: float = 80.0, scale_to_sigma: bool = True):
        if v_hub_mps <= 0:
            raise ValueError(f"turbulence needs a positive mean speed, got v_hub_mps = {v_hub_mps!r}")
        self.v_hub_mps = float(v_hub_mps)
        self.i_ref = float(i_ref)
        self.sigma_mps = sigma1_mps(self.v_hub_mps, self.i_ref)
        self.l_u_m = integral_scale_m(hub_height_m)
        self.dt_s = float(dt_s)
        n = int(math.ceil(duration_s / dt_s))
        n += n % 2  # even length
        self.n = n
        self.duration_s = n * self.dt_s
        rng = np.random.default_rng(seed)
        k = np.arange(1, n // 2 + 1)
        f = k / self.duration_s
        s = kaimal_psd(f, self.v_hub_mps, self.sigma_mps, self.l_u_m)
        amp = np.sqrt(2.0 * s / self.duration_s)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=k.size)
        spec = np.zeros(n // 2 + 1, dtype=complex)
        spec[1:] = amp * np.exp(1j * phase) * (n / 2.0)
        spec[-1] = 0.0  # Nyquist bin left empty (a real-valued bin would carry a cos-only component)
        u = np.fft.irfft(spec, n=n)
        if scale_to_sigma:
            sd = float(np.std(u))
            if sd > 0:
                u *= self.sigma_mps / sd
        self.u_mps = u
        self.record_sigma_mps = float(np.std(u))

    def fluctuation_mps(self, t_s):
        """u'(t), linear interpolation on the periodic record (scalar or array)."""
        t = np.asarray(t_s, dtype=float)
        x = np.mod(t / self.dt_s, self.n)
        i0 = np.floor(x).astype(int) % self.n
        frac = x - np.floor(x)
        i1 = (i0 + 1) % self.n
        out = self.u_mps[i0] * (1.0 - frac) + self.u_mps[i1] * frac
        return float(out) if out.ndim == 0 else out
