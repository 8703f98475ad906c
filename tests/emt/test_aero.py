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
    t = dfig.DfigTurbine("WT", {}, "LV", "PCC", 34.5)
    assert t.cp_max == cp_coefficient(t.lam_opt, 0.0, *CP_COEFFS)      # the kernel's Cp_max is eq. 3's optimum
    # the kernel's inlined Cp is the present one (a kernel cached with an old aero.py fails here): its aerodynamic
    # power against hil.emt.dfig's steady-state one, which calls cp_coefficient through its dispatcher (to rounding:
    # numba's x**3 is x*x*x, Python's is pow)
    tp = t.params_array()
    for v, wt, b in ((8.0, 0.8, 0.0), (11.0, 1.1, 2.0), (16.0, 1.2, 12.5)):
        assert K._aero_torque(tp, v, wt, b) * wt == pytest.approx(t.p_aero_pu(wt, v, b), rel=1e-14)


# The turbine data the aerodynamic torque is checked against (hil.emt.dfig.DEFAULTS, paper Table 1): 100 units of
# 2.0 MW / 2.2 MVA, rated wind 12 m/s at rated turbine speed 1.2 pu (generator side, machine base).
D = dfig.DEFAULTS
P_RATED_PU = D["n_units"] * D["unit_mw"] / (D["n_units"] * D["unit_mva"])      # 200 MW / 220 MVA = 0.90909 pu
V_RATED, W_RATED = D["v_rated_mps"], D["w_rated_pu"]


def _torque(v_mps, w_pu, beta_deg=0.0):
    tp = dfig.DfigTurbine("WT", {}, "LV", "PCC", 34.5).params_array()
    return K._aero_torque(tp, v_mps, w_pu, beta_deg)


def test_aerodynamic_torque_at_rated_wind_is_the_rating_over_the_speed():
    """At rated wind (12 m/s), beta = 0 and rated speed (1.2 pu: the tip-speed ratio is the optimum of eq. 3) the
    turbine delivers its rating: T_m = P_rated / w_t = (200 / 220) / 1.2 = 0.757576 pu, to rounding (1e-12). That
    point is the maximum of the power over speed (+-1 % speed: less power), pitching lowers it, and at half the
    wind and half the speed (the same tip-speed ratio) the power is 1/8 of it (P ~ v^3): T_m = 0.909091 / 8 / 0.6 =
    0.189394 pu."""
    assert _torque(V_RATED, W_RATED) == pytest.approx(P_RATED_PU / W_RATED, rel=1e-12)
    assert _torque(V_RATED, W_RATED) == pytest.approx(0.7575758, abs=1e-7)
    for w in (0.99 * W_RATED, 1.01 * W_RATED):
        assert _torque(V_RATED, w) * w < P_RATED_PU
    assert _torque(V_RATED, W_RATED, 5.0) < _torque(V_RATED, W_RATED)
    assert _torque(V_RATED / 2, W_RATED / 2) == pytest.approx(P_RATED_PU / 8 / (W_RATED / 2), rel=1e-12)
    assert _torque(6.0, 0.6) == pytest.approx(0.1893939, abs=1e-7)


def test_aerodynamic_torque_at_low_wind_and_low_speed():
    """Low wind: no power at or below 0.1 m/s (T_m = 0 at any speed); at 0.2 m/s and rated speed the tip-speed ratio
    is 8.1 x 12 / 0.2 = 486, where eq. 3 gives Cp = -1.4 (by hand: 1/lambda_i = 1/486 - 0.035 = -0.0329), clipped
    to 0. Standstill at rated wind: lambda is clipped at 1e-3 (Cp = c6 x 1e-3 = 6.8e-6, the exponential term is
    exp(-21 x 1000) = 0) and the speed at 0.05 pu: T_m = 0.909091 x (6.8e-6 / 0.48) / 0.05 = 2.576e-4 pu, within the
    published Cp_max's half digit (0.48 +- 0.005: 1.1 %); at 0.2 m/s, standstill, that times (0.2 / 12)^3."""
    for w in (0.0, 0.6, W_RATED):
        assert _torque(0.1, w) == 0.0 and _torque(0.05, w) == 0.0
    assert _torque(0.2, W_RATED) == 0.0
    assert _torque(V_RATED, 0.0) == pytest.approx(P_RATED_PU * (0.0068e-3 / 0.48) / 0.05, rel=0.011)
    # at standstill the same Cp holds at any wind (lambda = 0): just above the 0.1 m/s threshold, the cube law
    assert _torque(0.2, 0.0) > 0.0
    assert _torque(0.2, 0.0) == pytest.approx(_torque(V_RATED, 0.0) * (0.2 / V_RATED) ** 3, rel=1e-12)
