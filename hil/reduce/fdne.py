"""Frequency-dependent network equivalent (FDNE): identification by the paper's weighted RLS, checks, evaluation.

Model (paper eq. 7, multi-port, with a direct term), per-unit phase quantities on the system MVA base:

    I(k) = -sum_{i=1..n} a[i-1] I(k-i) + sum_{i=0..n} b[i] @ V(k-i)        a: (n,), b: (n+1, N, N)

so Y(z) = (sum_i b[i] z^-i) / (1 + sum_i a[i-1] z^-i), z = exp(j w dt). Current is positive into the external
network from the boundary bus. Identification (docs/reduction.md):
1. the exact passive admittance Y(jw) of the external area (PassiveExternal) drives a simulated constant-amplitude
   logarithmic frequency sweep at the EMT step: every port gets the sweep, shifted in time by 1/N of its period, the
   boundary currents are the exact periodic steady-state response (FFT over one period);
2. weighted RLS (paper eqs. 25-30, forgetting factor gamma) identifies a and b from the sampled V, I;
3. frequency weighting: V and I are both passed through the same first-order low-pass (corner prefilter_hz) before
   RLS; this leaves the V -> I relation unchanged but weights the equation error A I - B V by |L|^2 ~ 1/f^2 and
   undoes its bias towards high frequencies (|A| is ~ f at low frequency: a pole sits near z = 1);
4. stability: poles outside |z| < r_max are reflected, b is re-identified by RLS with a fixed (output error);
5. passivity: if min eig Re Y(e^{jw dt}) < 0 on the unit circle, the numerator is perturbed (poles fixed) by
   constrained least squares (enforce_passivity_ls); if that has not converged, the remaining (small) violation
   is removed by adding a passive term D H(z) (enforce_passivity).

Parallel form (`FitOptions.form = "sections"`, hil.reduce.vfit): the same rational Y(z) as a sum of S low-order
sections, each of the eq. 7 form,

    Y(z) = sum_s (sum_{m=0..M} b[s, m] z^-m) / (1 + sum_{m=1..M} a[s, m-1] z^-m)    a: (S, M), b: (S, M+1, N, N),

evaluated section by section (each section keeps its own current history). At high order the direct form is
ill-conditioned in double precision (tens of poles near z = 1 at 50 us); the parallel form is not. A direct-form
model is the one-section case (`as_sections`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit


# ---------------------------------------------------------------------------------------------- kernel (EMT side)
@njit(cache=True)
def fdne_history_current(a, b, v_hist, i_hist):
    """History part h(k) = I(k) - b[0] V(k) (known before V(k)): for a Dommel companion, stamp b[0] as a
    conductance matrix and inject -h(k)."""
    n = a.shape[0]
    N = b.shape[1]
    out = np.zeros(N)
    for p in range(N):
        s = 0.0
        for i in range(n):
            s -= a[i] * i_hist[i, p]
            for q in range(N):
                s += b[i + 1, p, q] * v_hist[i, q]
        out[p] = s
    return out


@njit(cache=True)
def fdne_step(a, b, v_hist, i_hist, v_now):
    """One step of the recursion. a (n,), b (n+1, N, N), v_hist/i_hist (n, N) with row 0 = sample k-1,
    v_now (N,). Returns i_now (N,) = b[0] v_now + the history current. Does not modify the histories (fdne_push)."""
    out = fdne_history_current(a, b, v_hist, i_hist)
    N = v_now.shape[0]
    for p in range(N):
        for q in range(N):
            out[p] += b[0, p, q] * v_now[q]
    return out


@njit(cache=True)
def fdne_push(v_hist, i_hist, v_now, i_now):
    """Shift the histories by one sample (row 0 becomes v_now / i_now), in place."""
    n = v_hist.shape[0]
    for i in range(n - 1, 0, -1):
        for p in range(v_hist.shape[1]):
            v_hist[i, p] = v_hist[i - 1, p]
            i_hist[i, p] = i_hist[i - 1, p]
    if n > 0:
        for p in range(v_hist.shape[1]):
            v_hist[0, p] = v_now[p]
            i_hist[0, p] = i_now[p]


def as_sections(a, b):
    """(a (S, M), b (S, M+1, N, N)) of either form; a direct-form model (a (n,), b (n+1, N, N)) is one section."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
        b = b.reshape(-1, 1, 1)[None] if b.ndim == 1 else b[None]
    return np.ascontiguousarray(a), np.ascontiguousarray(b)


def model_poles(a) -> np.ndarray:
    """All poles of a model in either form (roots of every section's denominator)."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    out = [np.roots(np.r_[1.0, np.trim_zeros(row, "b")]) for row in a if np.any(row != 0.0)]
    return np.concatenate(out) if out else np.zeros(0, complex)


def model_order(a) -> int:
    """Number of poles (the denominator order of the equivalent single transfer function)."""
    return int(model_poles(a).size)


@njit(cache=True)
def fdne_sections_step(a, b, v_hist, i_hist, v_now, i_sec):
    """One step of a parallel-form model: a (S, M), b (S, M+1, N, N), v_hist (M, N) (row 0 = k-1), i_hist (S, M, N)
    section currents, v_now (N,). Writes the section currents into i_sec (S, N), returns their sum (N,)."""
    S, M = a.shape
    N = v_now.shape[0]
    out = np.zeros(N)
    for s in range(S):
        for p in range(N):
            acc = 0.0
            for i in range(M):
                acc -= a[s, i] * i_hist[s, i, p]
                for q in range(N):
                    acc += b[s, i + 1, p, q] * v_hist[i, q]
            for q in range(N):
                acc += b[s, 0, p, q] * v_now[q]
            i_sec[s, p] = acc
            out[p] += acc
    return out


@njit(cache=True)
def fdne_sections_push(v_hist, i_hist, v_now, i_sec):
    """Shift the voltage history (M, N) and the section current histories (S, M, N) by one sample, in place."""
    M = v_hist.shape[0]
    for i in range(M - 1, 0, -1):
        for p in range(v_hist.shape[1]):
            v_hist[i, p] = v_hist[i - 1, p]
            for s in range(i_hist.shape[0]):
                i_hist[s, i, p] = i_hist[s, i - 1, p]
    if M > 0:
        for p in range(v_hist.shape[1]):
            v_hist[0, p] = v_now[p]
            for s in range(i_hist.shape[0]):
                i_hist[s, 0, p] = i_sec[s, p]


@njit(cache=True)
def _run_sections(a, b, v, v_hist, i_hist):
    """Run a parallel-form model over v (K, N) from the given histories (modified in place); returns (K, N)."""
    K = v.shape[0]
    out = np.zeros((K, v.shape[1]))
    i_sec = np.zeros((a.shape[0], v.shape[1]))
    for k in range(K):
        out[k] = fdne_sections_step(a, b, v_hist, i_hist, v[k], i_sec)
        fdne_sections_push(v_hist, i_hist, v[k], i_sec)
    return out


@njit(cache=True)
def _run(a, b, v, i0_hist, v0_hist):
    """Run the recursion over v (K, N) from given histories; returns currents (K, N) and final histories."""
    K = v.shape[0]
    vh = v0_hist.copy()
    ih = i0_hist.copy()
    out = np.zeros((K, v.shape[1]))
    for k in range(K):
        i = fdne_step(a, b, vh, ih, v[k])
        fdne_push(vh, ih, v[k], i)
        out[k] = i
    return out, vh, ih


class FdneState:
    """Holds the history of one FDNE (N ports, `phases` independent phase copies) and steps it; either form
    (a one-section direct-form model or a parallel-form model, `as_sections`).

    Hot swap: `set_coeffs(a, b)` between steps. The voltage history is physical and is kept (a window of
    `window` past samples is stored). Direct form: the current history is made consistent with the new model by
    replaying the new recursion over that voltage window, started from the physical (old-model) currents at the
    window's start. Parallel form: section currents are model states, not measurements; they are replayed from zero
    over the window. With equal coefficients the swap changes nothing. Orders may differ."""

    def __init__(self, a, b, phases: int = 3, window: int = 2000, dt_s: float = 50e-6):
        self.phases = int(phases)
        self.window = int(window)
        self.dt_s = float(dt_s)
        self._set(a, b)
        S, M, N = self.S, self.M, self.N
        self.v_hist = np.zeros((self.phases, M, N))
        self.i_hist = np.zeros((self.phases, S, M, N))
        self.v_win = np.zeros((self.phases, self.window, N))   # oldest first
        self.i_win = np.zeros((self.phases, self.window, N))
        self.k = 0

    def _set(self, a, b):
        a, b = as_sections(a, b)
        if a.ndim != 2 or b.ndim != 4 or b.shape[:2] != (a.shape[0], a.shape[1] + 1) or b.shape[2] != b.shape[3]:
            raise ValueError(f"FDNE coefficients: a shape {a.shape}, b shape {b.shape}; need a (n,), b (n+1, N, N) "
                             "or a (S, M), b (S, M+1, N, N)")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("FDNE coefficients are not finite")
        if hasattr(self, "N") and b.shape[2] != self.N:
            raise ValueError(f"hot swap cannot change the port count ({self.N} -> {b.shape[2]})")
        self.a, self.b = a, b
        self.S, self.M, self.N = a.shape[0], a.shape[1], b.shape[2]
        self.n = model_order(a)

    def step(self, v_now) -> np.ndarray:
        """v_now: (phases, N) or (N,) if phases == 1, pu. Returns the currents (same shape), pu, into the network."""
        v = np.asarray(v_now, dtype=float).reshape(self.phases, self.N)
        out = np.zeros_like(v)
        i_sec = np.zeros((self.S, self.N))
        for p in range(self.phases):
            out[p] = fdne_sections_step(self.a, self.b, self.v_hist[p], self.i_hist[p], v[p], i_sec)
            fdne_sections_push(self.v_hist[p], self.i_hist[p], v[p], i_sec)
        self.v_win = np.roll(self.v_win, -1, axis=1); self.v_win[:, -1] = v
        self.i_win = np.roll(self.i_win, -1, axis=1); self.i_win[:, -1] = out
        self.k += 1
        return out if self.phases > 1 else out[0]

    def run(self, v_block) -> np.ndarray:
        """Step over a block v_block (K, N, phases) pu; returns the currents (K, N, phases)."""
        v = np.asarray(v_block, dtype=float)
        out = np.zeros_like(v)
        for p in range(self.phases):
            out[:, :, p] = _run_sections(self.a, self.b, np.ascontiguousarray(v[:, :, p]), self.v_hist[p],
                                         self.i_hist[p])
        K = v.shape[0]
        for win, new in ((self.v_win, v), (self.i_win, out)):
            m = min(K, self.window)
            win[:, :self.window - m] = win[:, m:].copy()
            win[:, self.window - m:] = np.transpose(new[K - m:], (2, 0, 1))
        self.k += K
        return out

    def init_steady_state(self, v_peak, f_hz: float) -> None:
        """Histories of the sinusoidal steady state at f_hz for port voltages Re(v_peak e^{j w t}), v_peak
        (phases, N) complex, such that the next sample is at t = 0 (each section at its own response)."""
        v_peak = np.asarray(v_peak, dtype=complex).reshape(self.phases, self.N)
        dt = self.dt_s
        rot = np.exp(-1j * 2 * np.pi * f_hz * dt * (np.arange(self.M) + 1))        # samples k-1 .. k-M
        ys = [fdne_response(self.a[s:s + 1], self.b[s:s + 1], [f_hz], dt)[0] for s in range(self.S)]
        for p in range(self.phases):
            self.v_hist[p] = np.real(rot[:, None] * v_peak[p][None, :])
            for s in range(self.S):
                self.i_hist[p, s] = np.real(rot[:, None] * (ys[s] @ v_peak[p])[None, :])

    def set_coeffs(self, a, b):
        """Swap coefficients between steps keeping the history consistent (class docstring)."""
        a2, b2 = as_sections(a, b)
        if a2.shape == self.a.shape and b2.shape == self.b.shape and np.array_equal(a2, self.a) \
                and np.array_equal(b2, self.b):
            return
        self._set(a2, b2)
        S, M, N = self.S, self.M, self.N
        m = min(self.window, self.k)
        nv = np.zeros((self.phases, M, N)); ni = np.zeros((self.phases, S, M, N))
        for p in range(self.phases):
            if m == 0:
                continue
            start = self.window - m
            vh = np.zeros((M, N)); ih = np.zeros((S, M, N))
            for i in range(M):          # seed: physical samples just before the window start (zero if not stored)
                j = start - 1 - i
                if j >= 0:
                    vh[i] = self.v_win[p, j]
                    if S == 1:
                        ih[0, i] = self.i_win[p, j]
            _run_sections(self.a, self.b, np.ascontiguousarray(self.v_win[p, start:]), vh, ih)
            nv[p], ni[p] = vh, ih
        self.v_hist, self.i_hist = nv, ni


def fdne_response(a, b, f_hz, dt_s) -> np.ndarray:
    """Y(e^{j 2 pi f dt}) of the recursion (either form, summed over sections), shape (len(f), N, N)."""
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    a, b = as_sections(a, b)
    zi = np.exp(-1j * 2 * np.pi * f * dt_s)
    pw = zi[:, None] ** np.arange(b.shape[1])[None, :]          # (F, M+1)
    num = np.einsum("fm,smij->fsij", pw, b)
    den = 1.0 + pw[:, 1:] @ a.T                                 # (F, S)
    return np.sum(num / den[:, :, None, None], axis=1)


# ---------------------------------------------------------------------------------------------- identification
@njit(cache=True)
def rls_identify(I, V, na, nb, gamma, p0):
    """Weighted RLS (paper eqs. 26, 28-30) for the multi-port model with a common denominator.
    I, V: (K, N) samples. Parameters theta = [a_1..a_na, b[m, p, q] for m in 0..nb, p, q]; output p at sample k has
    regressor x = [-I_p(k-1..k-na), V_q(k-m) in slots (m, p, q)]. The N outputs of a sample are processed as N scalar
    observations; forgetting (gamma) is applied once per sample. Returns (theta, P)."""
    K, N = I.shape
    npar = na + (nb + 1) * N * N
    th = np.zeros(npar)
    P = np.eye(npar) * p0
    start = max(na, nb)
    idx = np.zeros(na + (nb + 1) * N, dtype=np.int64)
    xv = np.zeros(idx.size)
    for m in range(na):
        idx[m] = m
    for k in range(start, K):
        for p in range(N):
            g = gamma if p == 0 else 1.0
            c = na
            for m in range(nb + 1):
                for q in range(N):
                    idx[c] = na + (m * N + p) * N + q
                    xv[c] = V[k - m, q]
                    c += 1
            for m in range(na):
                xv[m] = -I[k - 1 - m, p]
            # Px = P x (x sparse)
            Px = np.zeros(npar)
            for r in range(npar):
                s = 0.0
                for c2 in range(idx.size):
                    s += P[r, idx[c2]] * xv[c2]
                Px[r] = s
            xPx = 0.0
            pred = 0.0
            for c2 in range(idx.size):
                xPx += xv[c2] * Px[idx[c2]]
                pred += xv[c2] * th[idx[c2]]
            den = g + xPx                       # eq. 29
            _rls_update(th, P, Px, den, I[k, p] - pred, g)
        if k % 4096 == 0:
            _symmetrise(P)
    return th, P


@njit(cache=True)
def _rls_update(th, P, Px, den, err, gamma):
    """In place: theta += K err (eq. 28, K = P x / den, den from eq. 29); P = (P - K x' P) / gamma (eq. 30)."""
    n = th.size
    inv_g = 1.0 / gamma
    for r in range(n):
        kr = Px[r] / den
        th[r] += kr * err
        for c in range(n):
            P[r, c] = (P[r, c] - kr * Px[c]) * inv_g


@njit(cache=True)
def _symmetrise(P):
    """Keep the covariance symmetric against rounding (every few thousand updates)."""
    n = P.shape[0]
    for r in range(n):
        for c in range(r + 1, n):
            s = 0.5 * (P[r, c] + P[c, r])
            P[r, c] = s
            P[c, r] = s


@njit(cache=True)
def rls_regress(X, y, gamma, p0):
    """Weighted RLS (paper eqs. 26, 28-30) for y(k) = X[k] . theta with dense regressors X (K, n), one scalar
    observation per sample (used with fixed poles by hil.reduce.vfit). Returns theta (n,)."""
    K, n = X.shape
    th = np.zeros(n)
    P = np.eye(n) * p0
    Px = np.zeros(n)
    for k in range(K):
        x = X[k]
        den = gamma
        pred = 0.0
        for r in range(n):
            s = 0.0
            for c in range(n):
                s += P[r, c] * x[c]
            Px[r] = s
        for r in range(n):
            den += x[r] * Px[r]                 # eq. 29
            pred += x[r] * th[r]
        _rls_update(th, P, Px, den, y[k] - pred, gamma)
        if k % 4096 == 4095:
            _symmetrise(P)
    return th


def log_sweep(f_lo_hz: float, f_hi_hz: float, duration_s: float, dt_s: float, amplitude_pu: float = 1.0) -> np.ndarray:
    """Constant-amplitude exponential frequency sweep f(t) = f_lo (f_hi/f_lo)^(t/T), sampled at dt."""
    t = np.arange(int(round(duration_s / dt_s))) * dt_s
    tau = duration_s / math.log(f_hi_hz / f_lo_hz)
    return amplitude_pu * np.sin(2 * np.pi * f_lo_hz * tau * (np.exp(t / tau) - 1.0))


def periodic_response(admittance, v: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact periodic steady-state currents (K, N) of the multi-port admittance for periodic port voltages v (K, N):
    I = IFFT(Y(f_k) FFT(V)) with Y evaluated at the FFT bins (Hermitian extension)."""
    K, N = v.shape
    f = np.fft.rfftfreq(K, dt_s)
    Y = admittance(f)                                  # (F, N, N)
    Vf = np.fft.rfft(v, axis=0)                        # (F, N)
    If = np.einsum("fij,fj->fi", Y, Vf)
    if K % 2 == 0:                                     # Nyquist bin must be real
        If[-1] = If[-1].real
    If[0] = If[0].real
    return np.fft.irfft(If, n=K, axis=0)


def _split(theta, na, nb, N):
    a = theta[:na].copy()
    b = theta[na:].reshape(nb + 1, N, N).copy()
    return a, b


def _stabilise(a, r_max):
    """Reflect poles with |p| > r_max into the disc (|p| -> r_max^2/|p| for p beyond 1, else clip to r_max)."""
    if a.size == 0:
        return a, 0
    poles = np.roots(np.r_[1.0, a])
    moved = 0
    for k, p in enumerate(poles):
        r = abs(p)
        if r > r_max:
            poles[k] = p / r * min(1.0 / r, r_max)
            moved += 1
    return np.real(np.poly(poles))[1:], moved


def min_passivity_eig(a, b, dt_s, n_points: int = 20000) -> tuple:
    """Minimum eigenvalue of Re Y = (Y + Y^H)/2 on the unit circle (0 .. Nyquist, grid plus local refinement around
    the lowest minima) and its frequency."""
    f, lam, _ = _min_eig_refined(a, b, dt_s, n_points)
    k = int(np.argmin(lam))
    return float(lam[k]), float(f[k])


@dataclass
class FitOptions:
    order: int = 16                 # n (number of poles); direct form: numerator has n + 1 taps (b0 .. bn)
    form: str = "direct"            # "direct" (eq. 7, one common denominator) or "sections" (parallel form, vfit)
    vf_iters: int = 12              # sections: pole-relocation passes
    weight_hz: float = 300.0        # sections: equation weighting, V and I through s/(s + 2 pi weight_hz)
    vf_stride: int = 4              # sections: pole passes use every vf_stride-th sample's equation (final RLS: all)
    dt_s: float = 50e-6             # EMT time step
    f_lo_hz: float = 2.0            # sweep start
    f_hi_hz: float = 3000.0         # sweep end
    sweep_s: float = 2.0            # sweep period, s
    amplitude_pu: float = 1.0       # sweep voltage amplitude (constant)
    forgetting: float = 1.0         # gamma of eqs. 29-30 (1 = ordinary RLS)
    p0: float = 1e6                 # initial covariance P(0) = p0 I
    prefilter_hz: float = 5.0       # equation-error weighting: V and I both through (1-r)/(1-r z^-1), 0 = none
    sm_passes: int = 0              # optional Steiglitz-McBride passes (prefilter 1/A of the previous pass)
    r_max: float = 0.99995          # pole radius bound (stability margin)
    band_hz: tuple = (5.0, 2000.0)  # error band
    passivity_margin: float = 1e-4  # added on top of the violation, pu
    match_f0: bool = True           # numerator correction so that Y_fdne(f0) equals the exact Y(f0)
    target_60hz: float = 0.005      # order selection targets (identify_auto)
    target_band_rms: float = 0.03


@dataclass
class FdneFit:
    a: np.ndarray
    b: np.ndarray
    dt_s: float
    ports: list
    order: int
    err_60hz: float                 # |Y_fit - Y| / |Y| at f0 (matrix 2-norms)
    err_band_rms: float             # RMS over 200 log-spaced band frequencies of the same relative error
    band_hz: tuple
    stable: bool
    passive: bool
    max_pole_radius: float
    min_re_eig_pu: float            # min eigenvalue of Re Y on the unit circle after enforcement
    passivity_added_pu: float       # size of the passivity correction: max |db| (numerator perturbation) or the
                                    # conductance D of the fallback D H(z) term; 0 if none was needed
    poles_moved: int
    raw_err_band_rms: float = float("nan")   # before stability/passivity enforcement
    tried: list = field(default_factory=list)
    min_re_eig_hz: float = float("nan")      # where min_re_eig_pu is (Hz)

    def response(self, f_hz):
        return fdne_response(self.a, self.b, f_hz, self.dt_s)


def fit_errors(Yfit, Yex, f_hz=None):
    """(relative error per frequency, RMS of it): matrix 2-norm of the difference over that of the exact Y."""
    r = np.linalg.norm(Yfit - Yex, ord=2, axis=(1, 2)) / np.linalg.norm(Yex, ord=2, axis=(1, 2))
    return r, float(np.sqrt(np.mean(r ** 2)))


def _highpass(dt_s, fc_hz):
    """Bilinear first-order high-pass s/(s + wc): (1 - z^-1) / ((1 + c) - (1 - c) z^-1), Re >= 0 on |z| = 1."""
    c = 2 * np.pi * fc_hz * dt_s / 2.0
    return np.array([1.0, -1.0]) / (1 + c), np.array([1.0, -(1 - c) / (1 + c)])


def enforce_passivity(a, b, dt_s, band_hz, margin=1e-4, n_points=20000):
    """Make min eig Re Y(e^{jw dt}) >= 0 on the unit circle by adding a passive term D H(z) I, H = 1 (constant
    conductance) or a first-order high-pass with corner fc >= the band top (chosen to disturb the band least).
    The order grows by one for a high-pass term. Returns (a, b, D, fc_hz or 0)."""
    f, ev, _ = _min_eig_refined(a, b, dt_s, n_points)
    if ev.min() >= 0:
        return a, b, 0.0, 0.0
    N = np.asarray(b).shape[-1] if np.asarray(b).ndim > 1 else 1
    fb = np.logspace(np.log10(band_hz[0]), np.log10(band_hz[1]), 100)
    Yb = fdne_response(a, b, fb, dt_s)
    best = None
    for fc in [0.0] + list(band_hz[1] * np.array([1.0, 1.5, 2.0, 3.0, 4.0])):
        if fc >= 0.45 / dt_s:
            continue
        if fc == 0.0:
            reh = np.ones_like(f)
        else:
            nh, dh = _highpass(dt_s, fc)
            zi = np.exp(-1j * 2 * np.pi * f * dt_s)
            reh = ((nh[0] + nh[1] * zi) / (dh[0] + dh[1] * zi)).real
        need = np.where(ev < 0, -ev, 0.0) / np.maximum(reh, 1e-12)
        D = float(need.max()) + margin
        if fc == 0.0:
            dband = D * np.ones_like(fb)
        else:
            zb = np.exp(-1j * 2 * np.pi * fb * dt_s)
            dband = D * np.abs((nh[0] + nh[1] * zb) / (dh[0] + dh[1] * zb))
        cost = float(np.sqrt(np.mean((dband / np.linalg.norm(Yb, 2, axis=(1, 2))) ** 2)))
        if best is None or cost < best[0]:
            best = (cost, fc, D)
    _, fc, D = best
    if np.asarray(a).ndim == 2:         # parallel form: the passive term is one more section
        a_s, b_s = as_sections(a, b)
        M = max(a_s.shape[1], 1)
        a_s = np.pad(a_s, ((0, 0), (0, M - a_s.shape[1])))
        b_s = np.pad(b_s, ((0, 0), (0, M - b_s.shape[1] + 1), (0, 0), (0, 0)))
        a_new = np.zeros((1, M))
        b_new = np.zeros((1, M + 1, N, N))
        if fc == 0.0:
            b_new[0, 0] = D * np.eye(N)
        else:
            nh, dh = _highpass(dt_s, fc)
            a_new[0, 0] = dh[1]
            b_new[0, 0], b_new[0, 1] = D * nh[0] * np.eye(N), D * nh[1] * np.eye(N)
        return np.vstack([a_s, a_new]), np.concatenate([b_s, b_new]), D, fc
    n = a.size
    if fc == 0.0:
        b2 = b.copy()
        ap = np.r_[1.0, a]
        for m in range(n + 1):
            b2[m] += D * ap[m] * np.eye(N)
        return a, b2, D, 0.0
    nh, dh = _highpass(dt_s, fc)
    ap = np.r_[1.0, a]
    a2 = np.convolve(ap, dh)[1:]
    b2 = np.zeros((n + 2, N, N))
    for m in range(n + 1):
        b2[m] += b[m] * dh[0]
        b2[m + 1] += b[m] * dh[1]
    hp = np.convolve(ap, nh)
    for m in range(n + 2):
        b2[m] += D * hp[m] * np.eye(N)
    return a2, b2, D, fc


def _min_eig_refined(a, b, dt_s, n_points, n_refine=40):
    """Smallest eigenvalue of Re Y on the unit circle: a grid of n_points over 0 .. Nyquist, then a 64-point local
    grid around each of the n_refine lowest local minima (narrow dips between grid points are found).
    Returns (f, lam, U) of the grid points and the refined points together, sorted by frequency."""
    fny = 0.5 / dt_s
    f = np.linspace(0.0, fny, n_points)
    Y = fdne_response(a, b, f, dt_s)
    ev, U = np.linalg.eigh(0.5 * (Y + np.conj(np.swapaxes(Y, 1, 2))))
    lam = ev[:, 0]
    loc = np.where((lam <= np.r_[np.inf, lam[:-1]]) & (lam <= np.r_[lam[1:], np.inf]))[0]
    loc = loc[np.argsort(lam[loc])[:n_refine]]
    h = fny / (n_points - 1)
    if loc.size:
        fr = np.clip((f[loc][:, None] + h * np.linspace(-1.0, 1.0, 64)[None, :]).ravel(), 0.0, fny)
        Yr = fdne_response(a, b, fr, dt_s)
        evr, Ur = np.linalg.eigh(0.5 * (Yr + np.conj(np.swapaxes(Yr, 1, 2))))
        f = np.r_[f, fr]
        lam = np.r_[lam, evr[:, 0]]
        U = np.concatenate([U, Ur])
    o = np.argsort(f, kind="stable")
    return f[o], lam[o], U[o]


def _violations(a, b, dt_s, n_points, max_points: int = 12):
    f, lam, U = _min_eig_refined(a, b, dt_s, n_points)
    bad = np.where(lam < 0)[0]
    if bad.size == 0:
        return f, lam, []
    # local minima of the smallest eigenvalue inside each violating stretch, plus its edges
    picks = set()
    for k in bad:
        lo, hi = max(k - 1, 0), min(k + 1, f.size - 1)
        if lam[k] <= lam[lo] and lam[k] <= lam[hi]:
            picks.add(k)
    picks |= {int(bad[0]), int(bad[-1])}
    picks = sorted(picks, key=lambda k: lam[k])[:max_points]
    return f, lam, [(float(f[k]), float(lam[k]), U[k][:, 0]) for k in sorted(picks)]


def enforce_passivity_ls(a, b, dt_s, band_hz, margin=1e-4, n_points=20000, max_iter=15, y_target=None):
    """Passivity by numerator perturbation (fixed poles; cf. Gustavsen's residue perturbation): minimise the
    in-band relative change sum_f ||dY(f)||^2 / ||Y(f)||^2 subject to u^H Re dY(f_v) u >= -lambda_v + margin at the
    violating local minima f_v (u: eigenvector of the smallest eigenvalue lambda_v of Re Y). Constraints accumulate
    over iterations; each iteration is a quadratic programme (SLSQP). The perturbation keeps b[m] symmetric.
    Either form: the numerator taps that are present (non-zero) in a section are perturbed, with its denominator.
    y_target = (f0_hz, Y0): also make Y(f0) equal Y0 exactly (fundamental-frequency match). Returns (b, passive)."""
    direct = np.asarray(a).ndim == 1
    a, b = as_sections(a, b)
    N = b.shape[2]
    cols = [(s_, m) for s_ in range(b.shape[0]) for m in range(b.shape[1]) if np.any(b[s_, m] != 0.0)]
    n1 = len(cols)
    pairs = [(p, q) for p in range(N) for q in range(p, N)]
    fb = np.logspace(np.log10(band_hz[0]), np.log10(band_hz[1]), 200)

    def basis(f):
        zi = np.exp(-1j * 2 * np.pi * np.asarray(f) * dt_s)
        pw = zi[:, None] ** np.arange(b.shape[1])[None, :]
        den = 1.0 + pw[:, 1:] @ a.T                     # (F, S)
        return np.stack([pw[:, m] / den[:, s_] for s_, m in cols], axis=1)     # (F, n1): z^-m / A_s

    def perturbed(x):
        bb = b.copy()
        for k, (p, q) in enumerate(pairs):
            for c, (s_, m) in enumerate(cols):
                bb[s_, m, p, q] += x[k * n1 + c]
                if p != q:
                    bb[s_, m, q, p] += x[k * n1 + c]
        return bb

    def delta(bb):
        return np.concatenate([np.array([(bb - b)[s_, m, p, q] for s_, m in cols]) for p, q in pairs])

    def out(bb):
        return bb[0] if direct else bb

    # cost frequencies: the band (weight 1) and the whole unit circle (weight 0.1, keeps out-of-band changes small)
    fo = np.linspace(0.0, 0.5 / dt_s, 400)
    wb = np.r_[np.ones(fb.size), 0.1 * np.ones(fo.size)]
    fb = np.r_[fb, fo]
    phb = basis(fb)
    w = wb / np.linalg.norm(fdne_response(a, b, fb, dt_s), 2, axis=(1, 2))
    # cost rows: for each band frequency and pair (p, q) the complex dY_pq, weighted
    npar = n1 * len(pairs)
    rows = []
    for k, (p, q) in enumerate(pairs):
        R = np.zeros((fb.size, npar), dtype=complex)
        R[:, k * n1:(k + 1) * n1] = phb * w[:, None] * (1.0 if p == q else np.sqrt(2.0))
        rows.append(R)
    Mc = np.vstack(rows)
    M = np.vstack([Mc.real, Mc.imag])
    cons_C, cons_d = [], []
    eq_C, eq_d = [], []
    if y_target is not None:
        f0, Y0 = y_target
        ph0 = basis([f0])[0]
        dY0 = np.asarray(Y0) - fdne_response(a, b, [f0], dt_s)[0]
        for k, (p, q) in enumerate(pairs):
            for part in (np.real, np.imag):
                row = np.zeros(npar)
                row[k * n1:(k + 1) * n1] = part(ph0)
                eq_C.append(row)
                eq_d.append(float(part(dY0[p, q])))
    bb = b.copy()
    first = True
    for _ in range(max_iter):
        _, _, viol = _violations(a, bb, dt_s, n_points)
        if not viol and not (first and eq_C):
            return out(bb), True
        first = False
        x_now = delta(bb)
        for fv, lam, u in viol:
            ph = basis([fv])[0]
            row = np.zeros(npar)
            for k, (p, q) in enumerate(pairs):
                coef = np.conj(u[p]) * u[q] + (np.conj(u[q]) * u[p] if p != q else 0.0)
                row[k * n1:(k + 1) * n1] = np.real(coef * ph)
            cons_C.append(row)
            # required total change from the original b at this point: current margin deficit + earlier changes
            cons_d.append(float(row @ x_now) - lam + margin)
        x = _qp(M, np.array(cons_C).reshape(-1, npar), np.array(cons_d), np.array(eq_C).reshape(-1, npar),
                np.array(eq_d), x_now)
        bb = perturbed(x)
    _, _, viol = _violations(a, bb, dt_s, n_points)
    return out(bb), not viol


def _qp(M, C, d, E, e, x0):
    """min ||M x||^2 subject to C x >= d and E x = e, as a least-distance programme (Lawson & Hanson, "Solving
    Least Squares Problems", ch. 23): with Q = M'M = L L', y = L' x the cost is ||y||^2; the equalities are removed
    by y = y_p + Z w (y_p the minimum-norm particular solution, Z an orthonormal null-space basis); the remaining
    min ||w|| s.t. G w >= h is solved by NNLS. Falls back to penalised least squares if infeasible."""
    from scipy.linalg import cholesky, null_space, solve_triangular
    from scipy.optimize import nnls
    n = M.shape[1]
    Q = M.T @ M
    Q = Q + 1e-12 * np.trace(Q) / n * np.eye(n)
    L = cholesky(Q, lower=True)

    def lt_inv(X):      # X L^-T, row-wise
        return solve_triangular(L, X.T, lower=True).T if X.size else X.reshape(0, n)

    Cp, Ep = lt_inv(C.reshape(-1, n)), lt_inv(E.reshape(-1, n))
    if Ep.shape[0]:
        y_p = np.linalg.lstsq(Ep, e, rcond=None)[0]
        Z = null_space(Ep)
    else:
        y_p, Z = np.zeros(n), np.eye(n)
    x = None
    if Cp.shape[0]:
        G = Cp @ Z
        h = d - Cp @ y_p
        sc = np.maximum(np.linalg.norm(G, axis=1), 1e-300)      # row scaling (same feasible set)
        G, h = G / sc[:, None], h / sc
        Aug = np.vstack([G.T, h[None, :]])
        rhs = np.r_[np.zeros(G.shape[1]), 1.0]
        u, _ = nnls(Aug, rhs, maxiter=50 * Aug.shape[1])
        r = Aug @ u - rhs
        if abs(r[-1]) > 1e-12:
            w = -r[:-1] / r[-1]
            x = solve_triangular(L.T, y_p + Z @ w, lower=False)
    else:
        x = solve_triangular(L.T, y_p, lower=False)
    if x is not None and (not C.size or np.all(C @ x - d >= -1e-9 * (1 + np.abs(d)))):
        return x
    A = np.vstack([M, 1e3 * np.vstack([C, E])]) if E.size else np.vstack([M, 1e3 * C])
    rhs = np.r_[np.zeros(M.shape[0]), 1e3 * np.r_[d, e]]
    return np.linalg.lstsq(A, rhs, rcond=None)[0]


def _prefilter(x, rho):
    from scipy.signal import lfilter
    if rho <= 0:
        return np.ascontiguousarray(x)
    return np.ascontiguousarray(lfilter([1.0 - rho], [1.0, -rho], x, axis=0))


def sweep_data(admittance, N, opts: FitOptions):
    """The simulated sweep: port voltages V (K, N) and exact boundary currents I (K, N), one period."""
    s = log_sweep(opts.f_lo_hz, opts.f_hi_hz, opts.sweep_s, opts.dt_s, opts.amplitude_pu)
    K = s.size
    V = np.stack([np.roll(s, (K * p) // N) for p in range(N)], axis=1)
    return V, periodic_response(admittance, V, opts.dt_s)


def identify_direct(admittance, ports, opts: FitOptions, f0_hz: float = 60.0, progress=None, data=None) -> FdneFit:
    """The direct (common-denominator) form of the FDNE of `admittance(f_hz) -> (F, N, N)` (exact response) from a
    simulated sweep by weighted RLS (module doc). hil.reduce.fit.identify chooses between this and vector fitting."""
    dt = opts.dt_s
    N = len(ports)
    n = int(opts.order)
    V, I = data if data is not None else sweep_data(admittance, N, opts)
    K = V.shape[0]
    # two periods: the identification runs over period 2 with period-1 history (exact periodic steady state)
    V2 = np.vstack([V, V])
    scale = float(np.max(np.abs(admittance(np.array([f0_hz])))))
    I2s = np.vstack([I, I]) / scale
    rho = 1.0 - 2 * np.pi * opts.prefilter_hz * dt if opts.prefilter_hz > 0 else 0.0
    Vf, If = _prefilter(V2, rho), _prefilter(I2s, rho)
    sl = slice(K - n, None)
    if progress:
        progress(f"FDNE: weighted RLS, order {n}, {N} port(s), {K} samples at {dt * 1e6:.0f} us")
    th, _ = rls_identify(If[sl], Vf[sl], n, n, opts.forgetting, opts.p0)
    a, b = _split(th, n, n, N)
    from scipy.signal import lfilter
    for it in range(opts.sm_passes):
        a_st, _ = _stabilise(a, opts.r_max)
        den = np.r_[1.0, a_st]
        Vs = np.ascontiguousarray(lfilter([np.sum(den)], den, Vf, axis=0))
        Is = np.ascontiguousarray(lfilter([np.sum(den)], den, If, axis=0))
        th, _ = rls_identify(Is[sl], Vs[sl], n, n, opts.forgetting, opts.p0)
        a, b = _split(th, n, n, N)
    b = b * scale
    fb = np.logspace(np.log10(opts.band_hz[0]), np.log10(opts.band_hz[1]), 200)
    Yex = admittance(fb)
    _, raw_rms = fit_errors(fdne_response(a, b, fb, dt), Yex)
    a, moved = _stabilise(a, opts.r_max)
    if moved:
        # numerator with the stable denominator fixed: output-error RLS on 1/A-filtered (weighted) voltages
        Vo = np.ascontiguousarray(lfilter([1.0], np.r_[1.0, a], Vf, axis=0))
        th, _ = rls_identify(np.ascontiguousarray(If[sl]), Vo[sl], 0, n, opts.forgetting, opts.p0)
        b = th.reshape(n + 1, N, N) * scale
    return finish_fit(a, b, admittance, ports, opts, f0_hz, raw_rms, moved)


def finish_fit(a, b, admittance, ports, opts: FitOptions, f0_hz, raw_rms, poles_moved=0) -> FdneFit:
    """Either form: passivity and the 60 Hz match by numerator perturbation (then the small D H(z) term if that has
    not converged), and the figures of the result against the exact admittance."""
    dt = opts.dt_s
    fb = np.logspace(np.log10(opts.band_hz[0]), np.log10(opts.band_hz[1]), 200)
    added = 0.0
    y0 = admittance(np.array([f0_hz]))[0]
    if opts.match_f0 or min_passivity_eig(a, b, dt)[0] < 0:
        b_ls, ok = enforce_passivity_ls(a, b, dt, opts.band_hz, opts.passivity_margin,
                                        y_target=(f0_hz, y0) if opts.match_f0 else None)
        added = float(np.max(np.abs(b_ls - b)))
        b = b_ls
        if not ok:      # close to passive after the numerator perturbation: finish with the small D H(z) term
            a, b, d_add, _ = enforce_passivity(a, b, dt, opts.band_hz, opts.passivity_margin)
            added = max(added, d_add)
    mn, f_mn = min_passivity_eig(a, b, dt)
    _, rms = fit_errors(fdne_response(a, b, fb, dt), admittance(fb))
    r60, _ = fit_errors(fdne_response(a, b, [f0_hz], dt), y0[None])
    poles = model_poles(a)
    rad = float(np.max(np.abs(poles))) if poles.size else 0.0
    return FdneFit(a=a, b=b, dt_s=dt, ports=list(ports), order=int(poles.size), err_60hz=float(r60[0]),
                   err_band_rms=rms, band_hz=tuple(opts.band_hz), stable=rad < 1.0, passive=mn >= -1e-9,
                   max_pole_radius=rad, min_re_eig_pu=mn, passivity_added_pu=added, poles_moved=poles_moved,
                   raw_err_band_rms=float(raw_rms), min_re_eig_hz=f_mn)
