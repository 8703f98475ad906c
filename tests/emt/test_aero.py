"""The one Cp(lambda, beta) formula (hil.emt.aero): published values, and every user computes with it."""
import numpy as np
import pytest

from hil.emt import dfig
from hil.emt import kernel as K
from hil.emt.aero import CP_COEFFS, cp_coefficient, cp_ufunc


@pytest.mark.reference
def test_cp_maximum_matches_published_value():
    # Source: MathWorks, Simscape Electrical Specialized Power Systems, "Wind Turbine" block reference (the same
    # c1..c6 = 0.5176, 116, 0.4, 5, 21, 0.0068, after Heier, Grid Integration of Wind Energy Conversion Systems,
    # 1998): "The maximum value of cp (cp_max = 0.48) is achieved for beta = 0 degree and for lambda = 8.1".
    # Tolerance: half a unit of the last published digit (0.005 on Cp, 0.05 on lambda).
    lam = np.linspace(2.0, 14.0, 120001)
    c = cp_ufunc(lam, 0.0, *CP_COEFFS)
    assert c.max() == pytest.approx(0.48, abs=0.005)
    assert lam[np.argmax(c)] == pytest.approx(8.1, abs=0.05)
    # pitching only lowers the curve (the maximum over lambda falls with beta)
    peaks = [cp_ufunc(lam, b, *CP_COEFFS).max() for b in (0.0, 5.0, 10.0, 20.0)]
    assert all(a > b for a, b in zip(peaks, peaks[1:]))


def test_cp_is_clipped():
    assert cp_coefficient(0.0, 0.0, *CP_COEFFS) == cp_coefficient(1e-3, 0.0, *CP_COEFFS)   # lambda clipped at 1e-3
    assert cp_coefficient(14.0, 20.0, *CP_COEFFS) == 0.0                                     # eq. 3 gives -0.65


def test_every_user_computes_with_the_one_formula():
    """The EMT kernel, hil.emt.dfig and hil.control.plant all give bit-identical Cp (one source)."""
    from hil.control import plant

    assert K.cp_coefficient is cp_coefficient
    rng = np.random.default_rng(7)
    lam = rng.uniform(0.5, 16.0, 20000)   # a numpy copy of eq. 3 differs in ~0.1 % of them (pow vs x*x*x)
    beta = rng.uniform(0.0, 30.0, 20000)
    ref = np.array([cp_coefficient(a, b, *CP_COEFFS) for a, b in zip(lam, beta)])
    assert plant.cp(lam, beta).tobytes() == ref.tobytes()
    assert np.array([plant.cp(float(a), float(b)) for a, b in zip(lam, beta)]).tobytes() == ref.tobytes()
    assert np.array([dfig.cp(a, b) for a, b in zip(lam, beta)]).tobytes() == ref.tobytes()
    # the kernel's aerodynamic torque uses it: T_m = P_rated (Cp/Cp_max) (v/v_rated)^3 / w_t (to rounding: numba's
    # x**3 is x*x*x, Python's is pow)
    t = dfig.DfigTurbine("WT", {}, "LV", "PCC", 34.5)
    tp = t.params_array()
    for v, wt, b in ((8.0, 0.8, 0.0), (11.0, 1.1, 2.0), (16.0, 1.2, 12.5)):
        lam1 = tp[K.P_LOPT] * (wt / tp[K.P_WTRATED]) * (tp[K.P_VRATED] / v)
        c = cp_coefficient(lam1, b, *CP_COEFFS)
        tm = tp[K.P_PRATED] * (c / tp[K.P_CPMAX]) * (v / tp[K.P_VRATED]) ** 3 / wt
        assert K._aero_torque(tp, v, wt, b) == pytest.approx(tm, rel=1e-14)
