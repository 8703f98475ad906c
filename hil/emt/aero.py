"""Rotor aerodynamics: the power coefficient Cp(lambda, beta) of the paper's eq. 3, written once.

Used by the EMT kernel (`hil.emt.kernel`, inlined into the DFIG step), by `hil.emt.dfig` (steady state, lambda_opt)
and by the controller-study plant (`hil.control.plant`, through `cp_ufunc` for arrays). A leaf module: math and
numba only.

    1/lambda_i = 1/(lambda + 0.08 beta) - 0.035/(beta^3 + 1)
    Cp = c1 (c2/lambda_i - c3 beta - c4) exp(-c5/lambda_i) + c6 lambda,   clipped at 0

lambda: tip-speed ratio (dimensionless, clipped below at 1e-3), beta: pitch angle in degrees; c1..c6 =
0.5176, 116, 0.4, 5, 21, 0.0068 (`CP_COEFFS`): the maximum is Cp = 0.480 at lambda = 8.1, beta = 0.

Numba's on-disk cache does not follow calls into other files (each file's cache is stamped by that file's content
only): after changing `cp_coefficient`, delete hil/emt/__pycache__/*.nbi and *.nbc, or the cached kernel keeps the
old formula (touching kernel.py is not enough). tests/emt/test_aero.py fails on such a stale kernel.
"""
from __future__ import annotations

import math

from numba import njit, vectorize

CP_COEFFS = (0.5176, 116.0, 0.4, 5.0, 21.0, 0.0068)


@njit(cache=True)
def cp_coefficient(lam, beta_deg, c1, c2, c3, c4, c5, c6):
    """Power coefficient Cp(lambda, beta), paper eq. 3 (clipped at 0). lam: tip-speed ratio (clipped at 1e-3 so
    lambda -> 0 stays finite); beta_deg: pitch angle in degrees; c1..c6: the eq. 3 coefficients (`CP_COEFFS`)."""
    if lam < 1e-3:
        lam = 1e-3
    inv_li = 1.0 / (lam + 0.08 * beta_deg) - 0.035 / (beta_deg ** 3 + 1.0)
    cp = c1 * (c2 * inv_li - c3 * beta_deg - c4) * math.exp(-c5 * inv_li) + c6 * lam
    return cp if cp > 0.0 else 0.0


@vectorize(["float64(float64, float64, float64, float64, float64, float64, float64, float64)"], cache=True)
def cp_ufunc(lam, beta_deg, c1, c2, c3, c4, c5, c6):
    """`cp_coefficient` as a numpy ufunc (arrays and scalars, broadcasting); the same compiled formula."""
    return cp_coefficient(lam, beta_deg, c1, c2, c3, c4, c5, c6)
