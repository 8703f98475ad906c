"""Turbine plant: Cp(lambda, beta) of paper eq. 3 and the linearisation. References: DESIGN.md section 5 values."""
import numpy as np
import pytest

from hil.control.plant import TurbinePlant, cp
from hil.control.sim import LinearPlant


@pytest.mark.reference
def test_cp_published_values():
    # DESIGN.md section 5 (checked): lambda_opt 8.1, Cp_max 0.48 at 0 deg; Cp_max 0.358 at 5 deg, 0.256 at 10 deg.
    lam = np.linspace(2.0, 14.0, 24001)
    c0 = cp(lam, 0.0)
    assert lam[np.argmax(c0)] == pytest.approx(8.1, abs=0.01)
    assert c0.max() == pytest.approx(0.48, abs=5e-4)
    assert cp(lam, 5.0).max() == pytest.approx(0.358, abs=5e-4)
    assert cp(lam, 10.0).max() == pytest.approx(0.256, abs=5e-4)


def test_trim_balances_power():
    pl = TurbinePlant()
    for v in (13.0, 16.0, 21.0):
        b = pl.trim_pitch_deg(v)
        assert 0 < b < 27
        assert pl.p_mech_pu(1.2, b, v) == pytest.approx(1.0, abs=1e-9)
    assert pl.trim_pitch_deg(10.0) == 0.0


@pytest.mark.reference
def test_linearisation_matches_nonlinear_small_signal():
    # Reference: the nonlinear plant itself; -0.2 deg pitch-command step from trim at 18 m/s (speed rises, so the
    # torque law stays on its constant-power branch, the branch linearised): speed deviation after 2 s within 1 %.
    # (A +0.2 deg step slows the rotor onto the MPPT cubic branch, which the linear model does not represent.)
    v = 18.0
    pl = TurbinePlant()
    b0 = pl.trim_pitch_deg(v)
    pl.pitch_deg = b0
    lin = LinearPlant(v)
    for _ in range(200):
        pl.step(b0 - 0.2, v, 0.01)
        m = lin.step(b0 - 0.2)
    dn = pl.omega_r_pu - 1.2
    dl = m["omega_r_pu"] - 1.2
    assert dn > 0 and dl == pytest.approx(dn, rel=0.01)
