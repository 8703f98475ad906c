"""FDNE kernel, history class and hot swap (unit)."""
import numpy as np
import pytest
from scipy.signal import lfilter

from hil.reduce.fdne import (FdneState, FitOptions, fdne_history_current, fdne_response, fdne_step, identify,
                             min_passivity_eig, enforce_passivity)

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
    vh, ih = st.v_hist[0].copy(), st.i_hist[0].copy()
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
