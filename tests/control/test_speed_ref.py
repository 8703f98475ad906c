"""Sensorless and GE speed references (paper section V steps 1-3; Miller et al. 2003)."""
import math

import numpy as np
import pytest

from hil.control.speed_ref import (mppt_power_pu, omega_ref_closed_form, omega_ref_ge, omega_ref_iterative,
                                   paper_step3_literal, pe_from_phasors)


@pytest.mark.reference
@pytest.mark.parametrize("k_p", [1.0, 0.73])
def test_iteration_agrees_with_closed_form(k_p):
    # Reference: closed form r_gear (P_e/k_p)^(1/3) (fixed point of P_m = P_e); agreement 1e-9 pu where the
    # fixed point lies inside [omega_min, omega_rated]; both capped at 1.2 pu above.
    for pe in np.linspace(0.2, 1.3, 45):
        wc = omega_ref_closed_form(pe, k_p_pu=k_p)
        for w0 in (0.8, 1.0, 1.2):
            wi, it = omega_ref_iterative(pe, k_p_pu=k_p, omega0_pu=w0)
            assert abs(wi - wc) < 1e-9, (pe, w0, wi, wc, it)
        if 0.7 < wc < 1.2:
            assert abs(mppt_power_pu(wc, k_p, 1.2) - pe) < 1e-12
    assert omega_ref_closed_form(1.0, k_p_pu=0.73) == 1.2
    assert omega_ref_closed_form(0.73 * (1.1 / 1.2) ** 3, k_p_pu=0.73) == pytest.approx(1.1, abs=1e-12)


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
def test_pe_from_phasors_analytic():
    # P = V1 V2 / X sin(d1 - d2): 1.02 * 0.98 / 0.25 * sin(0.2) (export positive)
    assert pe_from_phasors(1.02, 0.3, 0.98, 0.1, 0.25) == pytest.approx(1.02 * 0.98 / 0.25 * math.sin(0.2), rel=1e-15)
    assert pe_from_phasors(1.0, 0.0, 1.0, 0.1, 0.1) < 0  # importing


@pytest.mark.reference
def test_ge_reference_curve():
    # Miller et al. 2003: -0.67 P^2 + 1.42 P + 0.51 below 0.75 pu, 1.2 pu above.
    assert omega_ref_ge(0.0) == pytest.approx(0.51)
    assert omega_ref_ge(0.5) == pytest.approx(-0.67 * 0.25 + 0.71 + 0.51)
    assert omega_ref_ge(0.7499) == pytest.approx(1.198, abs=1e-3)
    assert omega_ref_ge(0.75) == 1.2 and omega_ref_ge(1.1) == 1.2
