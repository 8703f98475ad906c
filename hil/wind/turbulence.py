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

Rotor-effective wind (``rotor_diameter_m`` given): the aerodynamic torque responds to the wind averaged over the
swept disc, not to the hub point. With the IEC coherence of the longitudinal component (IEC 61400-1 ed. 3, Annex B,
Kaimal model: ``Coh(r, f) = exp(-12 sqrt((f r / V_hub)^2 + (0.12 r / L_c)^2))``, ``L_c = 8.1 Lambda1``), the spectrum
of the disc average is ``S_u(f) chi^2(f)`` with the rotor admittance

    chi^2(f) = (1 / A^2) int_A int_A Coh(|x1 - x2|, f) dA1 dA2 = int_0^D p(r) Coh(r, f) dr,

where ``p(r)`` is the density of the distance between two uniform points of a disc of radius R = D/2:
``p(r) = (4 r / (pi R^2)) [acos(r / 2R) - (r / 2R) sqrt(1 - (r / 2R)^2)]``. The point record (scaled to sigma1 as
above) is filtered in the frequency domain by ``sqrt(chi^2(f_k))``; its sigma drops accordingly (category A, 15 m/s,
D = 71 m: 2.01 m/s over 10 min and 1.84 m/s on a 120 s record, instead of 2.70 m/s). This is the uniformly weighted
disc average (the "rotor wind" of power-system turbine models, e.g. Soerensen et al. 2002); rotational sampling (3P)
is not modelled.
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


def _disc_distance_pdf(r_m, radius_m):
    """Density of the distance between two independent uniform points of a disc [1/m]."""
    x = np.clip(r_m / (2.0 * radius_m), 0.0, 1.0)
    return 4.0 * r_m / (math.pi * radius_m ** 2) * (np.arccos(x) - x * np.sqrt(1.0 - x * x))


def rotor_admittance_sq(f_hz, v_hub_mps: float, rotor_diameter_m: float, l_c_m: float = 340.2, n_r: int = 2000):
    """chi^2(f): rotor-disc average of the IEC 61400-1 (ed. 3, Annex B) coherence (see the module docstring).
    ``l_c_m`` is the coherence scale L_c = 8.1 Lambda1 (340.2 m for hubs above 60 m). Midpoint rule in r."""
    radius = 0.5 * float(rotor_diameter_m)
    h = 2.0 * radius / n_r
    r = (np.arange(n_r) + 0.5) * h
    w = _disc_distance_pdf(r, radius) * h
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    out = np.empty(f.size)
    for i0 in range(0, f.size, 512):  # chunks: bounded memory for long records
        ff = f[i0:i0 + 512, None]
        coh = np.exp(-12.0 * np.sqrt((ff * r[None, :] / v_hub_mps) ** 2 + (0.12 * r[None, :] / l_c_m) ** 2))
        out[i0:i0 + 512] = coh @ w
    return out if np.ndim(f_hz) else float(out[0])


def kaimal_psd(f_hz, v_hub_mps: float, sigma_mps: float, l_u_m: float):
    """One-sided Kaimal PSD [(m/s)^2/Hz]."""
    f = np.asarray(f_hz, dtype=float)
    tl = l_u_m / v_hub_mps
    return 4.0 * sigma_mps ** 2 * tl / (1.0 + 6.0 * f * tl) ** (5.0 / 3.0)


class KaimalTurbulence:
    """Seeded longitudinal turbulence u'(t) [m/s] (zero mean) on a periodic record of duration_s at dt_s."""

    def __init__(self, v_hub_mps: float, i_ref: float = 0.16, seed: int = 0, duration_s: float = 600.0,
                 dt_s: float = 0.05, hub_height_m: float = 80.0, scale_to_sigma: bool = True,
                 rotor_diameter_m: float | None = None):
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
        self.point_sigma_mps = float(np.std(u))
        self.rotor_diameter_m = None if rotor_diameter_m is None else float(rotor_diameter_m)
        if self.rotor_diameter_m is not None:
            if not self.rotor_diameter_m > 0:
                raise ValueError(f"rotor_diameter_m = {rotor_diameter_m!r} must be > 0")
            spec = np.fft.rfft(u)
            fk = np.arange(spec.size) / self.duration_s
            # IEC ed. 3 Annex B: coherence scale L_c = 8.1 Lambda1, numerically the same as L_u
            chi2 = rotor_admittance_sq(fk, self.v_hub_mps, self.rotor_diameter_m, l_c_m=self.l_u_m)
            u = np.fft.irfft(spec * np.sqrt(chi2), n=n)
        self.u_mps = u
        self.record_sigma_mps = float(np.std(u))

    def fluctuation_mps(self, t_s):
        """u'(t), linear interpolation on the periodic record (scalar or array)."""
        if isinstance(t_s, (float, int)):   # the EMT node's call every exchange: the same arithmetic on floats
            x = (float(t_s) / self.dt_s) % self.n
            fl = math.floor(x)
            i0 = fl % self.n
            frac = x - fl
            return float(self.u_mps[i0] * (1.0 - frac) + self.u_mps[(i0 + 1) % self.n] * frac)
        t = np.asarray(t_s, dtype=float)
        x = np.mod(t / self.dt_s, self.n)
        i0 = np.floor(x).astype(int) % self.n
        frac = x - np.floor(x)
        i1 = (i0 + 1) % self.n
        out = self.u_mps[i0] * (1.0 - frac) + self.u_mps[i1] * frac
        return float(out) if out.ndim == 0 else out
