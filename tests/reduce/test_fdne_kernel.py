"""FDNE kernel, history class and hot swap (unit)."""
import numpy as np
import pytest
from scipy.signal import lfilter

from hil.reduce.fdne import (FdneState, FitOptions, enforce_passivity, fdne_history_current, fdne_response, fdne_step,
                             fit_errors, min_passivity_eig)
from hil.reduce.fit import identify

DT = 50e-6


def _siso():
    poles = [0.9998, 0.95 * np.exp(0.3j), 0.95 * np.exp(-0.3j)]
    a = np.real(np.poly(poles))[1:]
    b = np.array([2.0, -1.0, 0.3, 0.1]).reshape(-1, 1, 1)
    return a, b


def test_fdne_step_matches_lfilter_siso():
    a, b = _siso()
    v = np.sin(np.arange(3000) * 0.05)
    st = FdneState(a, b, phases=1)
    i = np.array([st.step([x])[0] for x in v])
    ref = lfilter(b[:, 0, 0], np.r_[1.0, a], v)
    assert np.max(np.abs(i - ref)) < 1e-9 * np.max(np.abs(ref))


def test_fdne_step_mimo_superposition_and_history_split():
    rng = np.random.default_rng(1)
    a = np.array([-0.5, 0.06])
    b = rng.normal(size=(3, 2, 2))
    v = rng.normal(size=(200, 2))
    st = FdneState(a, b, phases=1)
    out = np.array([st.step(x) for x in v])
    for p in range(2):      # each output is the common-denominator filter of both inputs
        ref = sum(lfilter(b[:, p, q], np.r_[1.0, a], v[:, q]) for q in range(2))
        assert np.allclose(out[:, p], ref, atol=1e-12)
    # the history current is the step minus the direct term (Dommel companion split)
    vh, ih = st.v_hist[0].copy(), st.i_hist[0][0].copy()     # one section: (n, N)
    vn = np.array([0.3, -0.7])
    assert np.allclose(fdne_step(a, b, vh, ih, vn), b[0] @ vn + fdne_history_current(a, b, vh, ih))


def test_three_phase_state_is_per_phase():
    a, b = _siso()
    st = FdneState(a, b, phases=3)
    t = np.arange(500)
    v = np.stack([np.sin(0.02 * t - 2 * np.pi * p / 3) for p in range(3)], axis=1)
    out = np.array([st.step(x.reshape(3, 1))[:, 0] for x in v])
    ref = lfilter(b[:, 0, 0], np.r_[1.0, a], v, axis=0)
    assert np.allclose(out, ref, atol=1e-10)


def test_hot_swap_same_coefficients_is_seamless_and_new_model_is_consistent():
    a, b = _siso()
    v = np.sin(np.arange(6000) * 0.03)
    ref = lfilter(b[:, 0, 0], np.r_[1.0, a], v)
    st = FdneState(a, b, phases=1, window=4000)
    out = [st.step([x])[0] for x in v[:3000]]
    st.set_coeffs(a, b)
    out += [st.step([x])[0] for x in v[3000:]]
    assert np.max(np.abs(np.array(out) - ref)) < 1e-8
    # swap to a different model (order 2): after the swap the output follows the new model driven by the same input
    a2 = np.array([-1.9, 0.9025])
    b2 = np.array([0.5, 0.2, -0.1]).reshape(-1, 1, 1)
    st = FdneState(a, b, phases=1, window=4000)
    for x in v[:5000]:
        st.step([x])
    st.set_coeffs(a2, b2)
    after = np.array([st.step([x])[0] for x in v[5000:]])
    ref2 = lfilter(b2[:, 0, 0], np.r_[1.0, a2], v)[5000:]
    assert np.max(np.abs(after - ref2)) < 1e-3 * np.max(np.abs(ref2))


def test_set_coeffs_rejects_bad_shapes():
    a, b = _siso()
    st = FdneState(a, b, phases=1)
    with pytest.raises(ValueError, match="need a"):
        st.set_coeffs(a, b[:-1])
    with pytest.raises(ValueError, match="port count"):
        st.set_coeffs(a, np.zeros((a.size + 1, 2, 2)))
    with pytest.raises(ValueError, match="finite"):
        st.set_coeffs(a * np.nan, b)


def test_rls_recovers_a_rational_discrete_admittance():
    """Identification on sweep data of a known passive rational model of the assumed order recovers its
    coefficients (1e-6) and response; no stability or passivity correction is needed. (The RLS start P(0) = p0 I
    acts as a 1/p0 regularisation: the bias scales with 1/p0, hence the large p0 for this exact-data check.)"""
    from scipy.signal import invresz
    poles = [0.9995, 0.97 * np.exp(0.2j), 0.97 * np.exp(-0.2j)]
    num, den = invresz([0.05, 0.1 * np.exp(0.1j), 0.1 * np.exp(-0.1j)], poles, [1.0])
    a, b = np.real(den)[1:], np.real(num).reshape(-1, 1, 1)
    assert min_passivity_eig(a, b, DT)[0] > 0
    adm = lambda f: fdne_response(a, b, f, DT)   # noqa: E731
    ft = identify(adm, [1], FitOptions(order=3, sweep_s=1.0, p0=1e10, prefilter_hz=0.0, match_f0=False))
    assert ft.passivity_added_pu == 0.0 and ft.poles_moved == 0
    assert np.allclose(ft.a, a, atol=1e-6)
    assert np.allclose(ft.b, b, atol=1e-6)
    assert ft.err_band_rms < 1e-6 and ft.stable and ft.passive


def test_passivity_enforcement_makes_re_y_nonnegative():
    a = np.array([-1.8, 0.85])
    b = np.array([0.2, -0.5, 0.31]).reshape(-1, 1, 1)
    mn, _ = min_passivity_eig(a, b, DT)
    assert mn < 0
    a2, b2, D, fc = enforce_passivity(a, b, DT, (5.0, 2000.0))
    assert D > 0
    assert min_passivity_eig(a2, b2, DT)[0] >= 0


def test_rls_recovers_a_two_port_common_denominator_model():
    """Multi-port: time-shifted sweeps on both ports identify a known passive 2 x 2 common-denominator model
    (coefficients to 1e-6)."""
    from scipy.signal import invresz
    poles = [0.9995, 0.97 * np.exp(0.2j), 0.97 * np.exp(-0.2j)]
    a = np.real(np.poly(poles))[1:]
    b = np.zeros((4, 2, 2))
    for (p, q), (r1, r2, d) in {(0, 0): (0.05, 0.1, 2.0), (1, 1): (0.03, 0.05, 2.0), (0, 1): (0.01, 0.02, -0.5)}.items():
        num, _ = invresz([r1, r2 * np.exp(0.1j), r2 * np.exp(-0.1j)], poles, [d])
        b[:, p, q] = b[:, q, p] = np.real(num)
    assert min_passivity_eig(a, b, DT)[0] > 0
    adm = lambda f: fdne_response(a, b, f, DT)   # noqa: E731
    ft = identify(adm, [1, 2], FitOptions(order=3, sweep_s=1.0, p0=1e10, prefilter_hz=0.0, match_f0=False))
    assert ft.passivity_added_pu == 0.0
    assert np.allclose(ft.a, a, atol=1e-6) and np.allclose(ft.b, b, atol=1e-6)


# ---------------------------------------------------------------------------------------------- parallel form
def _two_port_sections():
    """A known passive two-port in parallel form: direct term + two resonant pairs + one real pole (common poles,
    symmetric residues), built from partial fractions."""
    from hil.reduce.vfit import sections_from_residues
    q = np.array([0.999 * np.exp(2j * np.pi * 60 * DT), 0.995 * np.exp(2j * np.pi * 700 * DT), 0.9995 + 0j])
    D = np.array([[3.0, -0.5], [-0.5, 2.0]])
    R = np.zeros((5, 2, 2))
    R[0] = [[0.02, 0.005], [0.005, 0.01]]
    R[1] = [[0.001, 0.0], [0.0, 0.002]]
    R[2] = [[0.05, -0.01], [-0.01, 0.04]]
    R[3] = [[0.01, 0.0], [0.0, 0.005]]
    R[4] = [[0.02, 0.01], [0.01, 0.03]]
    return q, D, R, sections_from_residues(q, D, R)


def test_parallel_form_response_kernel_and_steady_state_start():
    """Sections: the kernel (FdneState on both forms' layout) matches the summed frequency response in periodic
    steady state, and init_steady_state starts a 60 Hz sine with no transient (1e-9)."""
    q, D, R, (a, b) = _two_port_sections()
    from hil.reduce.vfit import _model_response
    f = np.array([10.0, 60.0, 700.0, 1500.0])
    assert np.allclose(fdne_response(a, b, f, DT), _model_response(q, D, R, f, DT), rtol=1e-12)
    vp = np.array([1.0 + 0.2j, 0.8 - 0.3j])
    st = FdneState(a, b, phases=1, dt_s=DT)
    st.init_steady_state(vp[None], 60.0)
    k = np.arange(2000)
    v = np.real(np.exp(2j * np.pi * 60 * DT * k)[:, None] * vp[None])
    out = st.run(v[:, :, None])[:, :, 0]
    ip = fdne_response(a, b, [60.0], DT)[0] @ vp
    ref = np.real(np.exp(2j * np.pi * 60 * DT * k)[:, None] * ip[None])
    assert np.max(np.abs(out - ref)) < 1e-9 * np.max(np.abs(ref))
    st2 = FdneState(a, b, phases=1, dt_s=DT)                   # step() and run() agree
    blk = FdneState(a, b, phases=1, dt_s=DT).run(v[:50, :, None])[:, :, 0]
    assert np.allclose(np.array([st2.step(x) for x in v[:50]]), blk, atol=1e-14)


def test_vector_fitting_rls_recovers_a_known_parallel_model():
    """Identification in parallel form (hil.reduce.vfit) from the simulated sweep of a known 6-pole two-port
    recovers its response to 1e-6 over the band, stable and passive with no correction needed beyond rounding."""
    q, D, R, (a, b) = _two_port_sections()
    assert min_passivity_eig(a, b, DT)[0] > 0
    adm = lambda f: fdne_response(a, b, f, DT)   # noqa: E731
    ft = identify(adm, [1, 2], FitOptions(order=5, form="sections", vf_iters=8, sweep_s=1.0, p0=1e12,
                                          match_f0=False))
    f = np.logspace(np.log10(5), np.log10(2000), 300)
    _, rms = fit_errors(ft.response(f), adm(f))
    assert rms < 1e-6 and ft.stable and ft.passive and ft.order == 5


def test_rls_regress_equals_batch_least_squares():
    """The paper's RLS (eqs. 28-30, gamma = 1) over a fixed record gives the batch least-squares solution (the
    1/p0 regularisation aside): 1e-6 relative. (A very large p0 costs precision: the first updates cancel.)"""
    from hil.reduce.fdne import rls_regress
    rng = np.random.default_rng(3)
    X = rng.normal(size=(3000, 12)) * np.logspace(0, 2, 12)
    y = X @ rng.normal(size=12) + 0.01 * rng.normal(size=3000)
    th = rls_regress(np.ascontiguousarray(X), y, 1.0, 1e6)
    ref = np.linalg.lstsq(X, y, rcond=None)[0]
    assert np.max(np.abs(th - ref)) < 1e-6 * np.max(np.abs(ref))
    th_f = rls_regress(np.ascontiguousarray(X), y, 0.99, 1e6)      # forgetting weights the end of the record
    assert np.max(np.abs(th_f - ref)) > 1e-6 * np.max(np.abs(ref))


def test_passivity_enforcement_parallel_form():
    """A non-passive parallel-form model is made passive by the numerator perturbation (sections kept)."""
    q, D, R, (a, b) = _two_port_sections()
    b = b.copy()
    b[0, 0] = [[-0.002, 0.0], [0.0, 2.0]]          # direct term made slightly negative on port 1
    mn, _ = min_passivity_eig(a, b, DT)
    assert mn < 0
    from hil.reduce.fdne import enforce_passivity_ls
    b2, ok = enforce_passivity_ls(a, b, DT, (5.0, 2000.0))
    assert ok and b2.shape == b.shape
    assert min_passivity_eig(a, b2, DT)[0] >= 0
    a3, b3, Dd, fc = enforce_passivity(a, b, DT, (5.0, 2000.0))      # fallback: one more (passive) section
    assert a3.shape[0] == a.shape[0] + 1 and min_passivity_eig(a3, b3, DT)[0] >= 0
