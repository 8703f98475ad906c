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


def _relative_angles(A, labels):
    """The state matrix with rotor angles relative to the first machine's (its angle state dropped; Kundur, Power
    System Stability and Control, 12.1: with no infinite bus the absolute angles are not independent): the
    eigenvalues of A less the zero eigenvalue of the angle reference, whose eigenvector is the uniform angle shift v0
    (A v0 = 0: the network equations only see angle differences)."""
    d = [k for k, (_, s) in enumerate(labels) if s == "delta_rad"]
    n = A.shape[0]
    T = np.eye(n)
    T[d[1:], d[0]] = -1.0                 # delta_i - delta_1
    keep = [k for k in range(n) if k != d[0]]
    return T[keep] @ A[:, keep]           # the dropped column multiplies delta_1 = 0 in relative angles


@pytest.mark.reference
def test_pss_damps_inter_area_mode():
    """Kundur Example 12.6 PSS (K 20, TW 10, T1 0.05, T2 0.02, T3 3, T4 5.4) on all units damps every
    electromechanical mode (damping ratio > 0.05 for the inter-area mode) and no eigenvalue is unstable.
    Without governors (and D = 0) the angle reference and the common speed form a double zero eigenvalue (a Jordan
    block: A v1 = w_b v0 for the common speed v1); the finite-difference Jacobian's small error (|A v0| = 1.2e-8
    instead of 0) splits it into a real pair +-2.78e-5 (numpy 2.4 / scipy 1.17: a defective eigenvalue moves by the
    square root of a perturbation), which a fixed threshold on the largest real part mistakes for an unstable mode. So the pair is identified, not thresholded: v0 is checked
    to be a null vector within the central difference's rounding bound eta = |A| eps / h (h = 1e-6, the step of
    linearize: eta = 2.8e-7 here), then removed exactly by taking angles relative to G1; what is left of the pair is
    a simple zero (the common speed, computed to 1.8e-14). Then every eigenvalue must have a real part below eta
    (zero within rounding, or damped: the next largest is -0.102). A negative damping D = -0.002 pu on all units
    (common-speed mode +1.05e-5 /s) fails this, as it should; the |lambda| < 1e-3 exclusion it replaces passed it."""
    sim = TransientSimulator.from_case("kundur", wind=False, excitation="case", pss="on")
    lam, modes = analyse(sim)
    assert modes[0].damping_ratio > 0.05
    A, labels = linearize(sim)
    eta = np.linalg.norm(A, 2) * np.finfo(float).eps / 1e-6
    v0 = np.array([1.0 if s == "delta_rad" else 0.0 for _, s in labels])
    assert np.linalg.norm(A @ v0) / np.linalg.norm(v0) < eta
    lam_r = np.linalg.eigvals(_relative_angles(A, labels))
    assert len(lam_r) == len(lam) - 1
    assert np.max(lam_r.real) < eta, lam_r[np.argsort(-lam_r.real)[:3]]


@pytest.mark.reference
def test_participation_factors_are_eigenvalue_sensitivities():
    """Participation factors against their definition as eigenvalue sensitivities (Perez-Arriaga, Verghese, Schweppe,
    IEEE Trans. PAS 101(9), 1982; Kundur 12.3.3): p_ki = d lambda_i / d a_kk, computed here without eigenvectors by
    perturbing each diagonal entry of A by 1e-6 |lambda_i| and re-solving the eigenvalues; normalised as
    participation() does (|p_ki| / sum_k |p_ki|) for the three electromechanical modes of Kundur with constant field
    voltage. The unnormalised sensitivities sum to 1 (A + e I shifts every eigenvalue by e), which checks the
    reference itself. Tolerances: 1e-6 on each normalised factor (measured 1.5e-8: the first-order finite-difference
    error), 1e-5 on the sum (measured 1.2e-6)."""
    sim = TransientSimulator.from_case("kundur", wind=False, excitation="manual")
    A, labels = linearize(sim)
    lam, P = participation(A)
    rotor = [k for k, (_, s) in enumerate(labels) if s in ("delta_rad", "omega_pu")]
    em = [i for i, l in enumerate(lam) if 0.1 < l.imag / (2 * np.pi) < 3.0 and P[rotor, i].sum() > 0.3]
    assert len(em) == 3
    n = A.shape[0]
    for i in em:
        e = 1e-6 * abs(lam[i])
        s = np.zeros(n, complex)
        for k in range(n):
            Ak = A.copy()
            Ak[k, k] += e
            lk = np.linalg.eigvals(Ak)
            s[k] = (lk[np.argmin(np.abs(lk - lam[i]))] - lam[i]) / e
        assert abs(s.sum() - 1.0) < 1e-5
        assert np.max(np.abs(P[:, i] - np.abs(s) / np.abs(s).sum())) < 1e-6, lam[i]


def test_linearisation_matches_time_domain():
    """The linear model predicts the early response of the nonlinear engine to a small speed perturbation
    (x(t) = expm(A t) x0, 2 % of the peak after 0.5 s)."""
    import scipy.linalg as sl
    sim = TransientSimulator.from_case("kundur", wind=False, excitation="manual", dt_s=0.001)
    A, labels = linearize(sim)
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
