"""The high-gain observer (paper eq. 13) against independent integrations and the paper's claims."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agents.observer import HighGainObserver, check_observer_gains, continuous_matrices, hold_discretize


def test_discretization_matches_fine_integration_of_eq13():
    """One period with y linear in time and u held equals a tight integration of eq. (13)."""
    A, B = continuous_matrices(20.0, (60.0, 1200.0, 8000.0))
    dt = 1e-3
    Ad, G0, G1 = hold_discretize(A, B, dt)
    x0 = np.array([0.3, -1.2, 4.0])
    w0, w1 = np.array([0.31, 2.0]), np.array([0.295, 2.0])  # y ramps, u held

    def f(t, x):
        return A @ x + B @ (w0 + (w1 - w0) * t / dt)

    ref = solve_ivp(f, (0, dt), x0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(Ad @ x0 + G0 @ w0 + G1 @ (w1 - w0), ref, rtol=1e-9, atol=1e-9)


def test_default_discrete_observer_is_stable_with_the_designed_poles():
    obs = HighGainObserver((1, 2), 1e-3)
    np.testing.assert_allclose(np.sort(obs.poles.real), [-400.0] * 3, rtol=1e-3)
    rho = np.max(np.abs(np.linalg.eigvals(obs.Ad)))
    assert rho == pytest.approx(np.exp(-400 * 1e-3), rel=1e-3)


def _track(L, t_end=1.5, dt=1e-3):
    """Feed y = sin(3t) + 0.2 sin(7t) (no input): eta = ddy. Return per-step errors of z2^ and eta^."""
    obs = HighGainObserver((1,), dt, L=L)
    t = np.arange(0, t_end, dt)
    y = np.sin(3 * t) + 0.2 * np.sin(7 * t)
    dy = 3 * np.cos(3 * t) + 1.4 * np.cos(7 * t)
    ddy = -9 * np.sin(3 * t) - 9.8 * np.sin(7 * t)
    obs.reset(y[:1])
    e_v, e_eta = [], []
    for k in range(1, len(t)):
        obs.update(y[k : k + 1])
        obs.hold(np.zeros(1))
        e_v.append(obs.estimate[1, 0] - dy[k])
        e_eta.append(obs.estimate[2, 0] - ddy[k])
    return t[1:], np.abs(e_v), np.abs(e_eta)


def test_velocity_and_uncertainty_estimates_converge():
    t, e_v, e_eta = _track(20.0)
    late = t > 0.5
    assert e_v[~late].max() > 1.0  # starts wrong (zero velocity estimate, true dy(0) = 4.4 rad/s)
    # What remains is the bounded error driven by Xi = d(eta)/dt (eqs. 16-18). From (16), the error
    # transfer functions Xi -> e are (s + L k1) / D(s) for z2 and (s^2 + L k1 s + L^2 k2) / D(s) for
    # eta, D = s^3 + L k1 s^2 + L^2 k2 s + L^3 k3; at these low frequencies ~ k1 / (L^2 k3) and
    # k2 / (L k3). Here Xi = d^3y/dt^3, |Xi| <= 27 + 68.6 rad/s^3.
    L, (k1, k2, k3), xi = 20.0, (60.0, 1200.0, 8000.0), 27 + 68.6
    assert e_v[late].max() < 1.1 * xi * k1 / (L**2 * k3)
    assert e_eta[late].max() < 1.1 * xi * k2 / (L * k3)


def test_error_bound_shrinks_as_L_grows():
    """Paper section 3: ||e|| <= sqrt(mu / L), so a larger L gives a smaller steady error."""
    bounds = [_track(L)[1][-500:].max() for L in (5.0, 10.0, 20.0, 40.0)]
    assert all(b2 < 0.5 * b1 for b1, b2 in zip(bounds, bounds[1:])), bounds


@pytest.mark.parametrize(
    "L, kappa, match",
    [(0.0, (60, 1200, 8000), "L must be"), (-1.0, (3, 3, 1), "L must be"), (20.0, (1, 1, 5), "kappa"),
     (20.0, (60, 1200), "kappa"), (20.0, (np.nan, 1, 1), "kappa"), (20.0, (-3, 3, 1), "not Hurwitz")],
)  # fmt: skip
def test_invalid_gains_raise(L, kappa, match):
    with pytest.raises(ValueError, match=match):
        check_observer_gains(L, kappa)


def test_discretizer_cache_overflow_keeps_answering():
    from agents.observer import Discretizer, hold_discretize

    d = Discretizer(max_size=3)
    d.gains(np.array([20.0, 21.0]), DEFAULT_KAPPA_FOR_TEST, 1e-3)
    Ad, G = d.gains(np.array([20.0, 22.0, 23.0]), DEFAULT_KAPPA_FOR_TEST, 1e-3)  # overflows: 20 was cached
    Ad0, G0, G1 = hold_discretize(*continuous_matrices(23.0, DEFAULT_KAPPA_FOR_TEST), 1e-3)
    np.testing.assert_array_equal(Ad[2], Ad0)
    np.testing.assert_array_equal(G[2], np.stack([G0[:, 0], G1[:, 0], G0[:, 1]]))


DEFAULT_KAPPA_FOR_TEST = (60.0, 1200.0, 8000.0)


@pytest.mark.parametrize("L", [1.0, 20.0, 39.4, 150.0, 400.0])
@pytest.mark.parametrize("kappa", [DEFAULT_KAPPA_FOR_TEST, (3.0, 3.0, 1.0), (90.0, 2700.0, 27000.0)])
def test_own_expm_agrees_with_scipy_on_the_observer_hold_matrices(L, kappa):
    import scipy.linalg

    from agents.observer import expm, hold_matrix

    M = hold_matrix(*continuous_matrices(L, kappa), 1e-3)
    want, got = scipy.linalg.expm(M), expm(M)
    # norm-wise, as expm accuracy is stated: the entries span 1e-14 to 1e6 (L^3 kappa3 dt), and SciPy's
    # small entries are off by up to 1e-4 relative; at L = 400 they part by 2e-12, and the next test, against an
    # exact exponential, puts that on SciPy's side
    assert np.abs(got - want).sum(0).max() <= 1e-11 * np.abs(want).sum(0).max()


@pytest.mark.parametrize("L", [20.0, 150.0, 400.0])
def test_own_expm_is_within_1e12_of_the_exact_exponential(L):
    """Against a 60-digit exponential: within 1e-12 relative, entry by entry where the entry
    is not cancellation noise (SciPy's misses the small entries by up to 1e-4 relative here)."""
    mpmath = pytest.importorskip("mpmath")
    from agents.observer import expm, hold_matrix

    M = hold_matrix(*continuous_matrices(L, DEFAULT_KAPPA_FOR_TEST), 1e-3)
    with mpmath.workdps(60):
        exact = np.array(mpmath.expm(mpmath.matrix(M.tolist())).tolist(), dtype=float)
    big = np.abs(exact) > 1e-12 * np.abs(exact).max(axis=0)
    rel = np.abs(expm(M) - exact)[big] / np.abs(exact)[big]
    assert rel.max() < 1e-12, rel.max()


def test_own_expm_of_known_matrices():
    from agents.observer import expm

    np.testing.assert_array_equal(expm(np.zeros((3, 3))), np.eye(3))
    t = 2.5  # a rotation generator: exp = [[cos, -sin], [sin, cos]], norm above the scaling threshold
    np.testing.assert_allclose(expm(np.array([[0.0, -t], [t, 0.0]])), [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]],
                               rtol=0, atol=1e-14)  # fmt: skip
    N = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]) * 7.0  # nilpotent: I + N + N^2 / 2 exactly
    np.testing.assert_allclose(expm(N), np.eye(3) + N + N @ N / 2, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_discretization_does_not_depend_on_the_blas_kernels(tmp_path):
    """The discretization is the same bits whichever OpenBLAS kernel set is in use (SciPy's expm
    is not: its Sandybridge and Haswell kernels differ in the last bits)."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np, hashlib; from agents.observer import DISCRETIZER; "
            "Ad, G = DISCRETIZER.gains(np.array([20.0, 39.4, 150.0]), (60.0, 1200.0, 8000.0), 1e-3); "
            "print(hashlib.sha256(Ad.tobytes() + G.tobytes()).hexdigest())")  # fmt: skip
    digests = set()
    for core in ("Prescott", "Sandybridge", "Haswell"):
        env = {**os.environ, "OPENBLAS_CORETYPE": core}
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        digests.add(out.stdout.strip())
    assert len(digests) == 1, digests
