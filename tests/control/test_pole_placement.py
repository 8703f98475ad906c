"""Pole-shifting design (paper eqs. 31-39; DESIGN.md section 5 system). Reference: the target polynomial itself."""
import numpy as np
import pytest

from hil.control.plant import TurbinePlant, arx_from_ss, discretize
from hil.control.pole_placement import (closed_loop_poly, design, pid_to_rs, rs_to_pid, rs_to_pid_paper,
                                        target_coeffs)


def random_plants(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        # stable A with real or complex roots, B with a random zero
        if rng.random() < 0.5:
            p1, p2 = rng.uniform(-0.9, 0.99, 2)
            a1, a2 = -(p1 + p2), p1 * p2
        else:
            r, ang = rng.uniform(0.2, 0.99), rng.uniform(0.05, 3.0)
            a1, a2 = -2 * r * np.cos(ang), r * r
        b1 = rng.uniform(-2, 2)
        b2 = rng.uniform(-2, 2)
        out.append((a1, a2, b1, b2))
    return out


@pytest.mark.reference
@pytest.mark.parametrize("extra_pole", ["paper", 0.5, 0.9])
def test_closed_loop_equals_target_where_safeguards_idle(extra_pole):
    # Reference: A R + B S must equal T = (1 + c z)(1 + a1 al z + a2 al^2 z^2) coefficient by coefficient (1e-9).
    checked = 0
    for a1, a2, b1, b2 in random_plants(400, seed=11):
        alpha = 0.8
        d = design(a1, a2, b1, b2, alpha, extra_pole, r1_max=0.999999)
        if not d.ok or d.flags:
            continue  # a safeguard intervened (tested below)
        assert d.alpha_used == alpha
        cl = closed_loop_poly(a1, a2, b1, b2, d.r1, d.s0, d.s1, d.s2)
        t1, t2, t3 = target_coeffs(a1, a2, alpha, extra_pole)
        np.testing.assert_allclose(cl, [1.0, t1, t2, t3, 0.0], rtol=0, atol=1e-9)
        # independent check by roots: closed-loop poles = {-c, alpha x roots(A), 0}
        c = alpha if extra_pole == "paper" else -extra_pole
        poles = np.sort_complex(np.roots(cl))  # cl ascending in z = descending in q: roots in q
        want = np.sort_complex(np.concatenate([[-c, 0.0], alpha * np.roots([1.0, a1, a2])]))
        np.testing.assert_allclose(poles, want, atol=1e-6)
        checked += 1
    assert checked > 100  # the test must really exercise the design


def test_common_factor_is_refused():
    # A = (1 - 0.8z)(1 - 0.7z), B = z (1 - 0.7z): shared root q = 0.7 -> Sylvester matrix singular.
    a1, a2 = -1.5, 0.56
    d = design(a1, a2, 1.0, -0.7, 0.9, 0.9)
    assert not d.ok and "common_factor" in d.flags
    d_near = design(a1, a2, 1.0, -0.7 * (1 + 1e-10), 0.9, 0.9)
    assert not d_near.ok and "common_factor" in d_near.flags
    assert design(a1, a2, 1.0, -0.5, 0.9, 0.9).ok  # distinct roots: accepted


def test_zero_static_gain_is_refused():
    d = design(-1.5, 0.56, 0.4, -0.4, 0.9, 0.9)  # b1 + b2 = 0
    assert not d.ok and "b_sum_zero" in d.flags


def test_r1_bound_backs_alpha_off():
    # Plants whose nominal design has |r1| >= 1 (unstable R): with the default r1_max 0.95 the safeguard must
    # return |r1| < 0.95 with the closed loop equal to the target at the alpha it used, or refuse the model.
    hits = backed = 0
    for a1, a2, b1, b2 in random_plants(600, seed=5):
        raw = design(a1, a2, b1, b2, 0.5, 0.5, r1_max=1e9)
        if not raw.ok or abs(raw.r1) < 1.0:
            continue
        d = design(a1, a2, b1, b2, 0.5, 0.5)
        if d.ok:
            assert abs(d.r1) < 0.95 and "alpha_backed_off" in d.flags and d.alpha_used != 0.5
            cl = closed_loop_poly(a1, a2, b1, b2, d.r1, d.s0, d.s1, d.s2)
            np.testing.assert_allclose(cl, [1.0, *target_coeffs(a1, a2, d.alpha_used, 0.5), 0.0], atol=1e-9)
            backed += 1
        else:
            assert "r1_unstable" in d.flags
        hits += 1
    assert hits >= 10 and backed >= 5


def test_unstable_plant_alpha_capped_inside_unit_circle():
    # Open-loop pole at q = 1.05: target poles alpha * 1.05 must stay inside |q| <= 0.999.
    a1, a2 = -(1.05 + 0.9), 1.05 * 0.9
    d = design(a1, a2, 0.1, 0.08, 0.99, 0.5)
    assert d.ok and "alpha_capped" in d.flags and d.alpha_used * 1.05 <= 0.999 + 1e-12
    cl = closed_loop_poly(a1, a2, 0.1, 0.08, d.r1, d.s0, d.s1, d.s2)
    poles = np.roots(cl)
    assert np.max(np.abs(poles)) <= 0.999 + 1e-9


def test_pid_conversion_roundtrip_and_paper_split():
    rng = np.random.default_rng(2)
    for _ in range(50):
        kp, ki, kd, r1, ts = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-1, 1), rng.uniform(-0.9, 0.9), 0.01
        s = pid_to_rs(kp, ki, kd, r1, ts)
        np.testing.assert_allclose(rs_to_pid(r1, *s, ts), (kp, ki, kd), rtol=1e-9, atol=1e-9)
        # paper's structure (text under eq. 36) on S_e, then eqs. 37-39 on S_y = -S_e recover the same gains
        s_paper = (ts * ki + kd / ts + kp, -2 * kd / ts - kp + r1 * kp, kd / ts - r1 * kp)
        np.testing.assert_allclose(rs_to_pid_paper(r1, *(-np.array(s_paper)), ts), (kp, ki, kd), rtol=1e-9,
                                   atol=1e-9)


@pytest.mark.reference
def test_turbine_linearisation_design_places_shifted_poles():
    # Reference: ZOH linearisation of the one-mass turbine + 0.3 s servo at 18 m/s (Ts 10 ms); the designed
    # closed loop has poles 0.98 x the open-loop poles, the extra pole 0.98 and one at the origin.
    A, B, E, b0 = TurbinePlant().linearize(18.0)
    Ad, Bd = discretize(A, B, 0.01)
    a1, a2, b1, b2 = arx_from_ss(Ad, Bd, [1.0, 0.0])
    np.testing.assert_allclose(np.sort(np.roots([1, a1, a2]).real), np.sort(np.linalg.eigvals(Ad).real), rtol=1e-9)
    d = design(a1, a2, b1, b2, 0.98, 0.98)
    assert d.ok and not d.flags
    poles = np.sort(np.abs(np.roots(closed_loop_poly(a1, a2, b1, b2, d.r1, d.s0, d.s1, d.s2))))
    want = np.sort(np.abs(np.concatenate([[0.0, 0.98], 0.98 * np.linalg.eigvals(Ad)])))
    np.testing.assert_allclose(poles, want, atol=1e-6)
    kp, ki, kd = rs_to_pid(d.r1, d.s0, d.s1, d.s2, 0.01)
    assert kp < 0 and ki < 0  # e = -y convention: negative gains for a plant with d(speed)/d(pitch) < 0
