"""FDNE identification in parallel form: z-domain vector fitting on the simulated sweep, coefficients by RLS.

Why: a direct-form (eq. 7) model of 40-60 poles at 50 us has most poles within 1e-3 of z = 1; its polynomial
coefficients cannot represent them in double precision (the IEEE 39 two-port stalled at 16 % band error). The same
rational Y(z) written as a sum of first/second-order sections is well conditioned (docs/reduction.md section 5).

The data are the same as for the direct form (hil.reduce.fdne.sweep_data): the constant-amplitude logarithmic sweep
at the EMT step and the exact periodic boundary currents. With poles q_j, the real partial-fraction basis

    pair q, q*:  phi_1 = (2 - 2 Re(q) z^-1) / D(z),  phi_2 = -2 Im(q) z^-1 / D(z),  D = 1 - 2 Re(q) z^-1 + |q|^2 z^-2
    real q:      phi = 1 / (1 - q z^-1)

filters the sampled V and I (exactly, in periodic steady state). Then

1. pole relocation (vector fitting, Gustavsen & Semlyen 1999, in z; time-domain form as Grivet-Talocia 2004): the
   linear least-squares problem  I_p(k) + sum_j c_j (phi_j I_p)(k) = sum_q D_pq V_q(k) + sum_j R_jpq (phi_j V_q)(k)
   over all samples; the new poles are the zeros of sigma(z) = 1 + sum_j c_j phi_j(z) (eigenvalues of a real state
   space realisation). Unstable zeros are reflected, radii limited to r_max. Solved in batch (QR per output, the
   c-rows stacked): RLS with gamma = 1 gives the same solution, and the passes are only the pole search;
2. the residues with the poles fixed, by the paper's weighted RLS (eqs. 26, 28-30) over the samples: for output p
   the regressor is [V_q(k), (phi_j V_q)(k)] (scaled to unit RMS per column);
3. the pass with the lowest band error is kept.

Frequency weighting: V and I both pass through s/(s + 2 pi weight_hz) (periodically, bilinear): the V -> I relation
is unchanged, and the equation error is weighted by ~ f below weight_hz, which offsets |Y| ~ 1/f of the inductive
external network (relative error, as the fit is judged).

Result: a (S, 2), b (S, 3, N, N) sections (hil.reduce.fdne.as_sections layout), section 0 the direct term D.
"""
from __future__ import annotations

import numpy as np

from .fdne import FdneFit, finish_fit, fit_errors, rls_regress, sweep_data


# ---------------------------------------------------------------------------------------------- basis
def pole_basis(q) -> list:
    """Real partial-fraction basis filters (num, den) in z^-1 for poles q (complex with Im > 0: one pair each)."""
    out = []
    for p in q:
        if p.imag > 0:
            den = np.array([1.0, -2 * p.real, abs(p) ** 2])
            out += [(np.array([2.0, -2 * p.real]), den), (np.array([0.0, -2 * p.imag]), den)]
        else:
            out.append((np.array([1.0]), np.array([1.0, -p.real])))
    return out


def basis_response(basis, f_hz, dt_s) -> np.ndarray:
    """(F, nb) frequency response of the basis filters on the unit circle."""
    zi = np.exp(-1j * 2 * np.pi * np.asarray(f_hz, dtype=float) * dt_s)
    return np.stack([np.polyval(nu[::-1], zi) / np.polyval(de[::-1], zi) for nu, de in basis], axis=1)


def periodic_filter(x, H_bins) -> np.ndarray:
    """Periodic steady-state response of one period x (K, ...) to a filter given at the rfft bins (F,) or (F, nb)
    (result (nb, K, ...) for a bank)."""
    X = np.fft.rfft(x, axis=0)
    K = x.shape[0]
    if H_bins.ndim == 1:
        return np.fft.irfft(H_bins.reshape((-1,) + (1,) * (x.ndim - 1)) * X, n=K, axis=0)
    return np.fft.irfft(H_bins.T.reshape(H_bins.shape[1], -1, *([1] * (x.ndim - 1))) * X[None], n=K, axis=1)


def sigma_zeros(q, c) -> np.ndarray:
    """Zeros of sigma(z) = 1 + sum_j c_j phi_j(z): eigenvalues of A - B C / D of a real state-space realisation
    (per section: w = u / D, states w(k-1), w(k-2); output n0 w(k) + n1 w(k-1))."""
    n = sum(2 if p.imag > 0 else 1 for p in q)
    A = np.zeros((n, n)); B = np.zeros(n); C = np.zeros(n); D = 1.0
    i = j = 0
    for p in q:
        if p.imag > 0:
            a1, a2 = -2 * p.real, abs(p) ** 2
            A[i:i + 2, i:i + 2] = [[-a1, -a2], [1.0, 0.0]]
            B[i] = 1.0
            for cj, (n0, n1) in ((c[j], (2.0, -2 * p.real)), (c[j + 1], (0.0, -2 * p.imag))):
                C[i:i + 2] += cj * np.array([-n0 * a1 + n1, -n0 * a2])
                D += cj * n0
            i += 2; j += 2
        else:
            A[i, i] = p.real; B[i] = 1.0; C[i] += c[j] * p.real; D += c[j]
            i += 1; j += 1
    return np.linalg.eigvals(A - np.outer(B, C) / D)


def initial_poles(n: int, f_lo_hz: float, f_hi_hz: float, dt_s: float) -> np.ndarray:
    """n starting poles: (n - 2) // 2 lightly damped pairs (damping 1 %) log-spaced over the sweep, the rest real."""
    n_pairs = max(0, (n - 2) // 2)
    n_real = n - 2 * n_pairs
    fr = np.logspace(np.log10(f_lo_hz), np.log10(f_hi_hz), n_pairs) if n_pairs else np.zeros(0)
    pairs = np.exp((-2 * np.pi * fr / 100 + 2j * np.pi * fr) * dt_s)
    reals = np.exp(-2 * np.pi * np.logspace(np.log10(f_lo_hz), np.log10(f_hi_hz), n_real) * dt_s)
    return np.r_[pairs, reals.astype(complex)]


def _clean_poles(z, r_max) -> np.ndarray:
    """Reflect unstable zeros, limit the radius, keep one of each conjugate pair (Im > 0) and the real ones."""
    z = np.where(np.abs(z) > 1.0, 1.0 / np.conj(z), z)
    r = np.abs(z)
    z = np.where(r > r_max, z / r * r_max, z)
    tol = 1e-9
    pairs = z[z.imag > tol]
    reals = z[np.abs(z.imag) <= tol].real
    return np.r_[pairs, reals.astype(complex)]


# ---------------------------------------------------------------------------------------------- least squares
def _regressors(XV, V):
    """Output-independent regressor matrix [V (K, N), phi_j V_q (K, nb N)]."""
    nb, K, N = XV.shape
    return np.concatenate([V, XV.transpose(1, 0, 2).reshape(K, nb * N)], axis=1)


def _relocate(q, basis, Vw, Iw, H, stride=1):
    """One vector-fitting pass: returns the zeros of sigma. H: basis at the rfft bins. stride: use every stride-th
    sample's equation (the equation holds sample by sample; the regressors are computed at the full rate)."""
    XV = periodic_filter(Vw, H)[:, ::stride]           # (nb, K, N)
    XI = periodic_filter(Iw, H)[:, ::stride]
    Vw, Iw = Vw[::stride], Iw[::stride]
    N = Vw.shape[1]
    A_v = _regressors(XV, Vw)
    rows, rhs = [], []
    for p in range(N):
        A = np.concatenate([A_v, -XI[:, :, p].T], axis=1)
        sc = np.linalg.norm(A, axis=0)
        sc[sc == 0] = 1.0
        Q, R = np.linalg.qr(A / sc)
        qy = Q.T @ Iw[:, p]
        m = A_v.shape[1]
        rows.append(R[m:, m:] * sc[m:][None, :])      # (B diag(1/sc)) (sc c): columns back to c
        rhs.append(qy[m:])
    c = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return sigma_zeros(q, c)


def _residues(basis, Vw, Iw, H, rls=False, gamma=1.0, p0=1e8, stride=1):
    """D (N, N) and residues R (nb, N, N) with the poles fixed: batch LS, or the paper's RLS when rls=True."""
    XV = periodic_filter(Vw, H)[:, ::stride]
    Vw, Iw = Vw[::stride], Iw[::stride]
    K, N = Vw.shape
    nb = len(basis)
    A = _regressors(XV, Vw)
    sc = np.sqrt(np.mean(A ** 2, axis=0))
    sc[sc == 0] = 1.0
    As = np.ascontiguousarray(A / sc)
    D = np.zeros((N, N)); R = np.zeros((nb, N, N))
    for p in range(N):
        y = np.ascontiguousarray(Iw[:, p])
        th = rls_regress(As, y, gamma, p0) if rls else np.linalg.lstsq(As, y, rcond=None)[0]
        th = th / sc
        D[p] = th[:N]
        R[:, p, :] = th[N:].reshape(nb, N)
    return D, R


def _model_response(q, D, R, f_hz, dt_s):
    return D[None] + np.einsum("fj,jpq->fpq", basis_response(pole_basis(q), f_hz, dt_s), R)


def sections_from_residues(q, D, R):
    """(a (S, 2), b (S, 3, N, N)): section 0 the direct term, then one section per pair / real pole."""
    N = D.shape[0]
    a, b = [np.zeros(2)], [np.zeros((3, N, N))]
    b[0][0] = D
    j = 0
    for p in q:
        bs = np.zeros((3, N, N))
        if p.imag > 0:
            a.append(np.array([-2 * p.real, abs(p) ** 2]))
            bs[0] = 2.0 * R[j]
            bs[1] = -2 * p.real * R[j] - 2 * p.imag * R[j + 1]
            j += 2
        else:
            a.append(np.array([-p.real, 0.0]))
            bs[0] = R[j]
            j += 1
        b.append(bs)
    a, b = np.array(a), np.array(b)
    b = 0.5 * (b + np.swapaxes(b, 2, 3))        # reciprocal network: symmetric
    return a, b


def identify_sections(admittance, ports, opts, f0_hz: float = 60.0, progress=None, data=None) -> FdneFit:
    """Parallel-form FDNE of `admittance(f_hz) -> (F, N, N)` from the simulated sweep (module doc)."""
    from scipy.signal import bilinear

    dt = opts.dt_s
    N = len(ports)
    n = int(opts.order)
    V, I = data if data is not None else sweep_data(admittance, N, opts)
    K = V.shape[0]
    scale = float(np.max(np.abs(admittance(np.array([f0_hz])))))
    fk = np.fft.rfftfreq(K, dt)
    zk = np.exp(-2j * np.pi * fk * dt)
    bw, aw = bilinear([1.0, 0.0], [1.0, 2 * np.pi * opts.weight_hz], fs=1.0 / dt)
    W = np.polyval(bw[::-1], zk) / np.polyval(aw[::-1], zk) if opts.weight_hz > 0 else np.ones_like(zk)
    Vw = periodic_filter(V, W)
    Iw = periodic_filter(I / scale, W)
    fb = np.logspace(np.log10(opts.band_hz[0]), np.log10(opts.band_hz[1]), 200)
    Yex = admittance(fb)
    q = initial_poles(n, max(opts.f_lo_hz, 1.0), opts.f_hi_hz, dt)
    best = None
    basis = pole_basis(q)
    H = basis_response(basis, fk, dt)
    for it in range(int(opts.vf_iters)):
        q = _clean_poles(_relocate(q, basis, Vw, Iw, H, opts.vf_stride), opts.r_max)
        basis = pole_basis(q)
        H = basis_response(basis, fk, dt)          # the new poles' basis: this pass's fit, the next pass's start
        D, R = _residues(basis, Vw, Iw, H, stride=opts.vf_stride)
        _, rms = fit_errors(_model_response(q, D, R, fb, dt) * scale, Yex)
        if progress:
            progress(f"FDNE sections: pass {it + 1}/{opts.vf_iters}, {n} poles, band RMS {rms:.2%}")
        if best is None or rms < best[0]:
            best = (rms, q, basis, H)
    raw_rms, q, basis, H = best
    if progress:
        progress(f"FDNE sections: weighted RLS for the residues ({N * (N + len(basis) * N)} parameters)")
    D, R = _residues(basis, Vw, Iw, H, rls=True, gamma=opts.forgetting, p0=opts.p0)
    a, b = sections_from_residues(q, D * scale, R * scale)
    return finish_fit(a, b, admittance, ports, opts, f0_hz, raw_rms)
