"""Sensorless and GE speed references (paper section V steps 1-3; Miller et al. 2003)."""
import cmath
import math

import numpy as np
import pytest

from hil.control.speed_ref import (mppt_power_pu, omega_ref_closed_form, omega_ref_ge, omega_ref_iterative,
                                   paper_step3_literal, pe_from_phasors)


@pytest.mark.reference
def test_closed_form_hand_values():
    """Step 3 at points worked out by hand, where P_e / k_p is a cube: omega_ref = r_gear (P_e / k_p)^(1/3) with
    r_gear = rated speed 1.2 pu (paper section V; the MPPT law delivers the rating, 1 pu, at 1.2 pu):
    k_p 1: P_e 0.343 = 0.7^3 -> 1.2 x 0.7 = 0.84; 0.512 = 0.8^3 -> 0.96; 0.729 = 0.9^3 -> 1.08; 1.0 -> 1.2 (rated);
    1.331 = 1.1^3 -> 1.32, capped at 1.2; 0.125 = 0.5^3 -> 0.6, floored at omega_min 0.7.
    k_p 0.73: P_e 0.73 x 0.729 = 0.53217 -> 1.08. Step 1 at the same points: P_m(0.96) = (0.96 / 1.2)^3 = 0.512,
    P_m(1.2) = 1, 0.73 x P_m(1.08) = 0.53217. Tolerance 1e-12 (rounding of the cube root)."""
    for pe, w in ((0.343, 0.84), (0.512, 0.96), (0.729, 1.08), (1.0, 1.2), (1.331, 1.2), (0.125, 0.7)):
        assert omega_ref_closed_form(pe) == pytest.approx(w, abs=1e-12), pe
        assert omega_ref_iterative(pe)[0] == pytest.approx(w, abs=1e-12), pe
    assert omega_ref_closed_form(0.53217, k_p_pu=0.73) == pytest.approx(1.08, abs=1e-12)
    assert omega_ref_iterative(0.53217, k_p_pu=0.73)[0] == pytest.approx(1.08, abs=1e-12)
    assert mppt_power_pu(0.96, 1.0, 1.2) == pytest.approx(0.512, abs=1e-12)
    assert mppt_power_pu(1.2, 1.0, 1.2) == pytest.approx(1.0, abs=1e-12)
    assert mppt_power_pu(1.08, 0.73, 1.2) == pytest.approx(0.53217, abs=1e-12)


@pytest.mark.parametrize("k_p", [1.0, 0.73])
def test_iteration_agrees_with_closed_form(k_p):
    """The iteration (Newton on P_m(omega) = P_e) reaches the closed form's fixed point within 1e-9 pu from every
    start, the fixed point inverts step 1 inside [omega_min, omega_rated], and both are capped at 1.2 pu above."""
    for pe in np.linspace(0.2, 1.3, 45):
        wc = omega_ref_closed_form(pe, k_p_pu=k_p)
        for w0 in (0.8, 1.0, 1.2):
            wi, it = omega_ref_iterative(pe, k_p_pu=k_p, omega0_pu=w0)
            assert abs(wi - wc) < 1e-9, (pe, w0, wi, wc, it)
        if 0.7 < wc < 1.2:
            assert abs(mppt_power_pu(wc, k_p, 1.2) - pe) < 1e-12
    assert omega_ref_closed_form(1.0, k_p_pu=0.73) == 1.2


def test_iteration_converges_from_any_start_and_relaxation():
    for w0 in (0.01, 0.7, 1.19, 5.0):
        for relax in (0.3, 1.0):
            w, it = omega_ref_iterative(0.5, omega0_pu=w0, relax=relax, max_iter=500)
            assert abs(w - omega_ref_closed_form(0.5)) < 1e-9 and it < 500
    _, it_newton = omega_ref_iterative(0.5, omega0_pu=1.2)
    assert it_newton <= 8  # quadratic convergence


def test_paper_literal_step3_is_ill_posed_at_convergence():
    # At the fixed point P_m = P_e and d(omega)/dt = 0: the printed update is 0/0.
    assert math.isnan(paper_step3_literal(0.5, 0.5, 1.0, 1.0, 3.0, 0.01))


def test_nonpositive_or_nan_power_gives_floor():
    assert omega_ref_closed_form(0.0) == 0.7 and omega_ref_closed_form(-0.3) == 0.7
    assert omega_ref_closed_form(float("nan")) == 0.7 and omega_ref_iterative(-1.0)[0] == 0.7


@pytest.mark.reference
def test_pe_from_phasors_against_complex_power():
    """Step 2 against the complex power of a lossless reactance, computed independently of the sin formula:
    P = Re(V1 conj((V1 - V2) / jX)) with V1 = 1.02 at 0.3 rad (PCC), V2 = 0.98 at 0.1 rad (boundary), X = 0.25 pu,
    by hand: 1.02 x 0.98 / 0.25 x sin(0.2) = 3.9984 x 0.198669331 = 0.794359452 pu exported by the PCC (and the same
    received at the boundary: no loss in X). Importing (boundary angle ahead) gives the negative of the same figure.
    Tolerance 1e-12."""
    v1, v2 = cmath.rect(1.02, 0.3), cmath.rect(0.98, 0.1)
    p_sent = (v1 * ((v1 - v2) / 0.25j).conjugate()).real
    p_recv = (v2 * ((v1 - v2) / 0.25j).conjugate()).real
    assert p_sent == pytest.approx(0.794359452, abs=1e-9) and p_recv == pytest.approx(p_sent, abs=1e-12)
    assert pe_from_phasors(1.02, 0.3, 0.98, 0.1, 0.25) == pytest.approx(p_sent, abs=1e-12)
    assert pe_from_phasors(1.02, 0.1, 0.98, 0.3, 0.25) == pytest.approx(-p_sent, abs=1e-12)
    assert pe_from_phasors(1.0, 0.2, 1.0, 0.2, 0.25) == 0.0


@pytest.mark.reference
def test_ge_reference_curve():
    """GE 1.5 MW speed reference (Miller, Sanchez-Gasca, Price, Delmerico 2003): omega_ref = -0.67 P^2 + 1.42 P + 0.51
    below 0.75 pu power, 1.2 pu (rated speed) above. Values worked out by hand: P 0 -> 0.51; 0.2 -> -0.0268 + 0.284
    + 0.51 = 0.7672; 0.5 -> -0.1675 + 0.71 + 0.51 = 1.0525; 0.7499 -> -0.376774 + 1.064858 + 0.51 = 1.198083 (the
    curve meets rated speed at 0.75 pu within 0.002, as published); increasing on [0, 0.75) (vertex at
    1.42 / 1.34 = 1.06 pu). Negative power is read as 0, NaN gives rated speed. Tolerance 1e-6 (the hand rounding)."""
    for p, w in ((0.0, 0.51), (0.2, 0.7672), (0.5, 1.0525), (0.7499, 1.198083)):
        assert omega_ref_ge(p) == pytest.approx(w, abs=1e-6), p
    assert omega_ref_ge(0.75) == 1.2 and omega_ref_ge(1.1) == 1.2
    assert abs(omega_ref_ge(0.7499) - 1.2) < 2e-3
    assert np.all(np.diff([omega_ref_ge(p) for p in np.linspace(0.0, 0.7499, 200)]) > 0)
    assert omega_ref_ge(-0.2) == pytest.approx(0.51, abs=1e-12) and omega_ref_ge(float("nan")) == 1.2
