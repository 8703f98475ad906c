"""Small-signal analysis of the Kundur system against Kundur, Power System Stability and Control, Example 12.6."""
import numpy as np
import pytest

from hil.grid.smallsignal import analyse, linearize, participation
from hil.grid.tsa import TransientSimulator


def _modes(**kw):
    sim = TransientSimulator.from_case("kundur", wind=False, **kw)
    return analyse(sim)[1]


@pytest.mark.reference
def test_manual_excitation_modes():
    """Kundur Example 12.6, constant field voltage: inter-area mode 0.545 Hz, local modes 1.08-1.12 Hz (area 1 with
    G1/G2, area 2 with G3/G4). Tolerance 3 % on frequency (range ends widened by 3 % for the local modes)."""
    modes = _modes(excitation="manual")
    assert len(modes) == 3
    inter, loc1, loc2 = modes
    assert inter.freq_hz == pytest.approx(0.545, rel=0.03)
    assert set(inter.dominant_machines) >= {"G1", "G3"}
    for m in (loc1, loc2):
        assert 1.08 * 0.97 <= m.freq_hz <= 1.12 * 1.03
        assert m.damping_ratio > 0
    areas = sorted(tuple(sorted(m.dominant_machines)) for m in (loc1, loc2))
    assert areas == [("G1", "G2"), ("G3", "G4")]


@pytest.mark.reference
def test_thyristor_exciter_destabilises_inter_area_mode():
    """Kundur Example 12.6: KA = 200 thyristor exciters without PSS make the inter-area mode unstable (about
    0.6 Hz, positive real part); local modes stay damped."""
    modes = _modes(excitation="case", pss="off")
    inter = modes[0]
    assert inter.eigenvalue.real > 0
    assert inter.freq_hz == pytest.approx(0.61, rel=0.05)
    assert all(m.eigenvalue.real < 0 for m in modes[1:])


@pytest.mark.reference
def test_pss_damps_inter_area_mode():
    """Kundur Example 12.6 PSS (K 20, TW 10, T1 0.05, T2 0.02, T3 3, T4 5.4) on all units damps every
    electromechanical mode (damping ratio > 0.05 for the inter-area mode) and no eigenvalue is unstable.
    Without governors the angle reference and the common speed form a double zero eigenvalue; the finite-difference
    Jacobian splits it into a pair of about +-3e-5 (seen with numpy 2.4 / scipy 1.17), so that pair (|lambda| < 1e-3,
    at most two of them) is not a mode and is left out of the stability check."""
    sim = TransientSimulator.from_case("kundur", wind=False, excitation="case", pss="on")
    lam, modes = analyse(sim)
    assert modes[0].damping_ratio > 0.05
    structural = np.abs(lam) < 1e-3
    assert structural.sum() <= 2
    assert np.max(lam[~structural].real) < 1e-6


def test_participation_factors_sum_to_one_and_linearisation_matches_time_domain():
    """Participation columns sum to 1; the linear model predicts the early response of the nonlinear engine to a
    small speed perturbation (x(t) = expm(A t) x0, 2 % of the peak after 0.5 s)."""
    import scipy.linalg as sl
    sim = TransientSimulator.from_case("kundur", wind=False, excitation="manual", dt_s=0.001)
    A, labels = linearize(sim)
    lam, P = participation(A)
    assert np.allclose(P.sum(axis=0), 1.0)
    k = labels.index(("G1", "omega_pu"))
    dx = np.zeros(A.shape[0]); dx[k] = 1e-5
    x0 = sim.x.copy()
    sim.x[sim.act[k]] += 1e-5
    sim._needs_reinit = True
    sim.advance(t_to_s=0.5)
    lin = sl.expm(A * 0.5) @ dx
    nonlin = sim.x[sim.act] - x0[sim.act]
    assert np.max(np.abs(lin - nonlin)) < 0.02 * np.max(np.abs(lin))


def test_ieee39_has_nine_electromechanical_modes():
    """Ten machines give N - 1 = 9 oscillatory rotor modes (the tenth rotor mode is the zero/real common mode); with
    constant field voltage and two-axis machines all are in 0.5..2 Hz and damped; the slowest is G39 (the large
    equivalent, H 500 s) swinging against the rest. Without governors (the case's TGOV1 add a tenth, slow and well
    damped governor mode, about 0.12 Hz)."""
    sim = TransientSimulator.from_case("ieee39", wind=False, excitation="manual", governor="off")
    lam, modes = analyse(sim)
    assert len(modes) == 9
    assert all(0.5 < m.freq_hz < 2.0 and m.damping_ratio > 0 for m in modes)
    assert modes[0].dominant_machines[0] == "G39"
