"""RLS with forgetting (paper eqs. 25-30). Reference: known ARX plants (ground truth by construction)."""
import numpy as np
import pytest

from hil.control.rls import RLS


def simulate_arx(theta, u, noise, y0=(0.0, 0.0)):
    a1, a2, b1, b2 = theta
    y = np.zeros(len(u))
    y[0], y[1] = y0
    for k in range(2, len(u)):
        y[k] = -a1 * y[k - 1] - a2 * y[k - 2] + b1 * u[k - 1] + b2 * u[k - 2] + noise[k]
    return y


def identify(rls, y, u, start=2, stop=None):
    stop = len(y) if stop is None else stop
    hist = []
    for k in range(start, stop):
        rls.update([-y[k - 1], -y[k - 2], u[k - 1], u[k - 2]], y[k])
        hist.append(rls.theta.copy())
    return np.array(hist)


PLANTS = [(-1.5, 0.7, 1.0, 0.5), (-0.8, 0.15, 0.3, -0.2), (0.4, 0.2, -2.0, 0.7), (-1.9695, 0.9695, -3.7e-3, -3.6e-3)]


@pytest.mark.reference
@pytest.mark.parametrize("theta", PLANTS)
def test_rls_recovers_known_arx_within_1pct(theta):
    # Reference: the generating parameters. PRBS input (+-1), white equation error with RMS 1e-3 x (|b1| + |b2|)
    # (i.e. 0.1 % of the per-sample input contribution; the last plant is the turbine-like one with poles ~1).
    rng = np.random.default_rng(7)
    n = 4000
    u = np.sign(rng.standard_normal(n))
    noise = 1e-3 * (abs(theta[2]) + abs(theta[3])) * rng.standard_normal(n)
    y = simulate_arx(theta, u, noise)
    rls = RLS(4, forgetting=1.0, p0=1e4)
    identify(rls, y, u)
    err = np.abs(rls.theta - np.array(theta)) / np.abs(np.array(theta))
    assert np.all(err < 0.01), (rls.theta, theta, err)


@pytest.mark.reference
def test_rls_tracks_parameter_step_with_forgetting():
    # Plant jumps from PLANTS[0] to another plant at k = 2000; gamma = 0.98 (memory ~50 samples) must re-converge
    # to 1 % within 300 samples, while gamma = 1 (no forgetting) must not (proves the forgetting factor does it).
    th1, th2 = np.array(PLANTS[0]), np.array((-1.2, 0.5, 0.6, 0.9))
    rng = np.random.default_rng(3)
    n = 3000
    u = np.sign(rng.standard_normal(n))
    y = np.zeros(n)
    for k in range(2, n):
        a1, a2, b1, b2 = th1 if k < 2000 else th2
        y[k] = -a1 * y[k - 1] - a2 * y[k - 2] + b1 * u[k - 1] + b2 * u[k - 2] + 1e-4 * rng.standard_normal()
    fast = identify(RLS(4, forgetting=0.98, p0=1e3), y, u)
    slow = identify(RLS(4, forgetting=1.0, p0=1e3), y, u)
    k_check = 2300 - 2
    assert np.all(np.abs(fast[k_check] - th2) / np.abs(th2) < 0.01), fast[k_check]
    assert np.any(np.abs(slow[k_check] - th2) / np.abs(th2) > 0.05), slow[k_check]
    assert np.all(np.abs(fast[1990] - th1) / np.abs(th1) < 0.01)


def test_covariance_upper_bound_without_excitation():
    # Reference: eq. 30 with a constant regressor divides P by gamma each step in the unexcited directions
    # (covariance blow-up, ~0.9^-1000); the bound must hold it at trace_max.
    rls = RLS(4, forgetting=0.9, p0=1.0, trace_max=100.0)
    for _ in range(1000):
        rls.update([1.0, 0.0, 0.0, 0.0], 0.5)
    assert np.trace(rls.P) <= 100.0 * (1 + 1e-12)
    assert "cov_upper" in rls.flags
    unbounded = RLS(4, forgetting=0.9, p0=1.0, trace_max=np.inf)
    for _ in range(200):
        unbounded.update([1.0, 0.0, 0.0, 0.0], 0.5)
    assert np.trace(unbounded.P) > 1e8  # the bound is what prevents it


def test_covariance_lower_bound_and_reset():
    rls = RLS(2, forgetting=1.0, p0=1.0, trace_min=0.5)
    rng = np.random.default_rng(0)
    for _ in range(500):
        rls.update(rng.standard_normal(2), 0.0)
    assert np.trace(rls.P) >= 0.5 - 1e-12
    rls.reset()
    assert np.allclose(rls.P, np.eye(2)) and "cov_reset" in rls.flags


def test_dead_zone_freezes_estimate_and_covariance():
    rls = RLS(2, forgetting=0.95, p0=1.0, dead_zone=0.1, theta0=[1.0, 0.0])
    P0 = rls.P.copy()
    rls.update([1.0, 0.0], 1.05)  # error 0.05 inside the dead zone
    assert "dead_zone" in rls.flags and np.array_equal(rls.P, P0) and rls.theta[0] == 1.0
    rls.update([1.0, 0.0], 2.0)
    assert rls.theta[0] > 1.0


def test_projection_enforces_sign_constraint():
    rls = RLS(4, p0=10.0, theta0=[-1.5, 0.7, 0.2, 0.1])
    acted = rls.project([0, 0, -1, -1], 1e-3)  # require b1 + b2 <= -1e-3
    assert acted and -(rls.theta[2] + rls.theta[3]) >= 1e-3 - 1e-12
    assert not rls.project([0, 0, -1, -1], 1e-3)


def test_nonfinite_data_rejected():
    rls = RLS(2, theta0=[0.3, 0.4])
    rls.update([np.nan, 1.0], 1.0)
    assert "rejected" in rls.flags and np.array_equal(rls.theta, [0.3, 0.4])
    rls.update([1.0, 1.0], np.inf)
    assert "rejected" in rls.flags and np.all(np.isfinite(rls.P))


def test_outlier_clipping_limits_a_single_spike():
    rng = np.random.default_rng(1)
    th = np.array([0.5, -0.3])
    clip, raw = RLS(2, p0=1e3, outlier_sigma=4.0), RLS(2, p0=1e3)
    for k in range(400):
        phi = rng.standard_normal(2)
        y = phi @ th + 0.01 * rng.standard_normal() + (50.0 if k == 300 else 0.0)
        clip.update(phi, y)
        raw.update(phi, y)
    assert np.max(np.abs(clip.theta - th)) < 0.02 < np.max(np.abs(raw.theta - th))
