"""The high-gain observer of paper eq. (13), batched over robots and joints.

Per robot i and joint k it estimates ``z1 = q``, ``z2 = dq`` and the lumped uncertainty
``eta = Theta(z, tau)`` (eq. 10) from the measured position ``y`` and the known input term
``u = (beta_e(q) tau)_k``:

    dz1^ = z2^ + L kappa1 (y - z1^)
    dz2^ = eta^ + u + L^2 kappa2 (y - z1^)
    deta^ = L^3 kappa3 (y - z1^)

This is linear in ``(z1^, z2^, eta^)`` with inputs ``(y, u)``. It is discretized exactly (the
matrix exponential of an augmented matrix, :func:`expm`) for the inputs the sampled loop really has: the
input term ``u`` is held over the control period (zero-order hold, as the torque is), and the
measurement ``y`` is interpolated linearly between samples (first-order hold). The estimate at
sample k therefore already uses ``y_k``, so the controller acts on it without a one-period
delay. The discrete observer has poles ``exp(lambda_i dt)``: it is stable at any control period
for any Hurwitz ``kappa`` and ``L > 0`` (forward Euler would need ``L |s_i| dt < 2``, i.e.
dt < 5 ms at the default poles of -400 rad/s, and loses accuracy well before).

The exponential is this module's own compiled :func:`expm` (scaling and squaring of a Taylor
series, loops in a fixed order), not ``scipy.linalg.expm``: SciPy's goes through OpenBLAS, whose
kernels differ by CPU (Haswell, SkylakeX, Sandybridge ...) in the last bits, and those bits grow
into different episodes, so a committed record would reproduce only on the CPU it was made on.
The tests check :func:`expm` against SciPy's to 1e-13.
"""

from __future__ import annotations

import math

import numba
import numpy as np

DEFAULT_L = 20.0
DEFAULT_KAPPA = (60.0, 1200.0, 8000.0)  # s^3 + 60 s^2 + 1200 s + 8000 = (s + 20)^3


def check_observer_gains(L: float, kappa) -> tuple[float, np.ndarray]:
    """Validate ``L > 0`` and a Hurwitz ``s^3 + kappa1 s^2 + kappa2 s + kappa3``."""
    if not (np.isscalar(L) and np.isfinite(L) and L > 0):
        raise ValueError(f"observer gain L must be a finite number > 0, got {L!r}")
    k = np.asarray(kappa, dtype=float)
    if k.shape != (3,) or not np.all(np.isfinite(k)):
        raise ValueError(f"kappa must be three finite numbers (kappa1, kappa2, kappa3), got {kappa!r}")
    roots = np.roots([1.0, *k])
    if np.any(roots.real >= 0):
        raise ValueError(
            f"kappa={tuple(k)} is not Hurwitz: s^3 + k1 s^2 + k2 s + k3 has roots {np.round(roots, 3).tolist()}; "
            "all need negative real parts (e.g. kappa=(3 p, 3 p^2, p^3) places them at -p)"
        )
    return float(L), k


def continuous_matrices(L: float, kappa) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (3, 3) and ``B`` (3, 2) of ``d/dt [z1^, z2^, eta^] = A [...] + B [y, u]`` (eq. 13)."""
    k1, k2, k3 = kappa
    A = np.array([[-L * k1, 1.0, 0.0], [-(L**2) * k2, 0.0, 1.0], [-(L**3) * k3, 0.0, 0.0]])
    B = np.array([[L * k1, 0.0], [L**2 * k2, 1.0], [L**3 * k3, 0.0]])
    return A, B


def hold_discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretization of ``dx = A x + B w`` over ``dt`` for an input linear in time,
    ``w(t_k + s) = w_k + (w_{k+1} - w_k) s / dt``:
    ``x_{k+1} = Ad x_k + G0 w_k + G1 (w_{k+1} - w_k)`` (G0 alone is the zero-order hold)."""
    n, m = B.shape
    E = expm(hold_matrix(A, B, dt))
    return E[:n, :n], E[:n, n : n + m], E[:n, n + m :]


def hold_matrix(A: np.ndarray, B: np.ndarray, dt: float) -> np.ndarray:
    """The augmented matrix whose ``expm`` holds ``Ad``, ``G0``, ``G1`` of :func:`hold_discretize`."""
    n, m = B.shape
    aug = np.zeros((n + 2 * m, n + 2 * m))
    aug[:n, :n], aug[:n, n : n + m], aug[n : n + m, n + m :] = A * dt, B * dt, np.eye(m)
    return aug


TAYLOR_TERMS = 18
"""terms of the Taylor series of exp(X / 2^s), with s chosen so that ||X / 2^s||_1 <= 1/4: the
remainder is below 0.25^19 / 19! (1e-29), far under a double's rounding"""


@numba.njit(cache=True)
def _matmul(a, b, out):
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@numba.njit(cache=True)
def _balance(M):
    """Powers of two ``d`` (n,) that make row and column norms of ``diag(d)^-1 M diag(d)`` alike
    (Parlett and Reinsch's balancing, radix 2, so exact): the observer's matrices span 1 to L^3 kappa3."""
    n = M.shape[0]
    d = np.ones(n)
    B = M.copy()
    converged = False
    while not converged:
        converged = True
        for i in range(n):
            c = 0.0
            r = 0.0
            for j in range(n):
                if j != i:
                    c += abs(B[j, i])
                    r += abs(B[i, j])
            if c == 0.0 or r == 0.0:
                continue
            f = 1.0
            total = c + r
            while c < r / 2.0:
                c, r, f = c * 2.0, r / 2.0, f * 2.0
            while c >= r * 2.0:
                c, r, f = c / 2.0, r * 2.0, f / 2.0
            if c + r < 0.95 * total:
                converged = False
                d[i] *= f
                for j in range(n):
                    B[i, j] /= f
                    B[j, i] *= f
    return d


@numba.njit(cache=True)
def expm(M):
    """``exp(M)`` of a square matrix: balancing by powers of two (:func:`_balance`), scaling by a
    power of two, a Taylor series summed by Horner's rule, then squaring; every scaling is exact.
    Plain loops in a fixed order, so the result is the same bits on every CPU (no BLAS, no fused
    multiply-add); the tests compare SciPy's and exact exponentials."""
    n = M.shape[0]
    d = _balance(M)
    X = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            X[i, j] = M[i, j] * d[j] / d[i]
    norm = 0.0
    for j in range(n):
        col = 0.0
        for i in range(n):
            col += abs(X[i, j])
        norm = max(norm, col)
    s = 0
    if norm > 0.25:
        s = math.frexp(norm / 0.25)[1]  # 2^(s-1) <= norm / 0.25 < 2^s
    X *= 0.5**s
    E = np.eye(n)
    T = np.empty((n, n))
    for k in range(TAYLOR_TERMS, 0, -1):  # E <- I + X E / k
        _matmul(X, E, T)
        for i in range(n):
            for j in range(n):
                E[i, j] = (1.0 if i == j else 0.0) + T[i, j] / k
    for _ in range(s):
        _matmul(E, E, T)
        E[:, :] = T
    for i in range(n):
        for j in range(n):
            E[i, j] = E[i, j] * d[i] / d[j]
    return E


@numba.njit(cache=True)
def expm_many(Ms):
    """:func:`expm` of each ``Ms[r]`` (r, n, n)."""
    out = np.empty_like(Ms)
    for r in range(Ms.shape[0]):
        out[r] = expm(Ms[r])
    return out


class Discretizer:
    """Exact hold discretizations (``hold_discretize``) for many observer gains at once, cached.

    ``gains(Ls, kappa, dt)`` returns ``Ad`` (n, 3, 3) and ``G`` (n, 3, 3) with rows ``gy0``, ``gy1``,
    ``gu`` (FOH on y, ZOH on u) for the gains ``Ls`` (n,): one batched ``expm`` over the gains not seen
    before. The results equal ``hold_discretize`` of each gain bit for bit."""

    def __init__(self, max_size: int = 100_000):
        self._cache: dict = {}
        self.max_size = max_size

    def gains(self, Ls: np.ndarray, kappa, dt: float) -> tuple[np.ndarray, np.ndarray]:
        kappa = tuple(float(k) for k in kappa)
        keys = [(float(L), kappa, float(dt)) for L in np.asarray(Ls, dtype=float).ravel()]
        missing = list(dict.fromkeys(k for k in keys if k not in self._cache))
        if missing:
            if len(self._cache) + len(missing) > self.max_size:  # start afresh: every gain asked is computed now
                self._cache.clear()
                missing = list(dict.fromkeys(keys))
            E = expm_many(np.stack([hold_matrix(*continuous_matrices(L, kap), h) for L, kap, h in missing]))
            for r, key in enumerate(missing):
                G = np.stack([E[r, :3, 3], E[r, :3, 5], E[r, :3, 4]])  # gy0 (FOH start) | gy1 (FOH slope) | gu (ZOH)
                self._cache[key] = (E[r, :3, :3].copy(), G)
        Ad = np.stack([self._cache[k][0] for k in keys])
        G = np.stack([self._cache[k][1] for k in keys])
        return Ad, G


DISCRETIZER = Discretizer()
"""The process-wide cache of observer discretizations."""


@numba.njit(cache=True)
def advance_channel(est, c, Ad, g, y_prev, y, u):
    """One period of eq. (13) for channel ``c`` of ``est`` (3, C), in place:
    ``est <- Ad est + gy0 y_prev + gy1 (y - y_prev) + gu u`` (``g`` rows: gy0, gy1, gu)."""
    x0, x1, x2 = est[0, c], est[1, c], est[2, c]
    dy = y - y_prev
    for r in range(3):
        est[r, c] = Ad[r, 0] * x0 + Ad[r, 1] * x1 + Ad[r, 2] * x2 + g[0, r] * y_prev + g[1, r] * dy + g[2, r] * u


class HighGainObserver:
    """Eq. (13) for a batch of ``shape`` channels (e.g. ``(l, 2)``: robots x joints), one gain for all.

    ``estimate`` is ``(3, *shape)``: ``z1^``, ``z2^``, ``eta^`` at the time of the last
    measurement. Per control period: ``update(y)`` with the new measurement, then ``hold(u)``
    with the input term that will act until the next one. (The reference controller keeps the
    same state batched over environments and robots and advances it with ``advance_channel``.)
    """

    def __init__(self, shape: tuple[int, ...], dt: float, L: float = DEFAULT_L, kappa=DEFAULT_KAPPA):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"observer period dt must be > 0 [s], got {dt!r}")
        self.shape, self.dt = tuple(shape), float(dt)
        self.retune(L, kappa)
        self.reset(np.zeros(self.shape))

    def retune(self, L: float, kappa) -> None:
        """Set new gains; the estimate is kept (it is in unscaled coordinates)."""
        self.L, self.kappa = check_observer_gains(L, kappa)
        Ad, G = DISCRETIZER.gains(np.array([self.L]), self.kappa, self.dt)
        self.Ad, self.G = Ad[0], G[0]

    @property
    def poles(self) -> np.ndarray:
        """Continuous-time poles of the error dynamics: ``L`` times the roots of the kappa polynomial."""
        return self.L * np.roots([1.0, *self.kappa])

    def reset(self, y0: np.ndarray) -> None:
        """Start at the measurement ``y0`` with zero velocity and uncertainty estimates."""
        self.estimate = np.zeros((3, *self.shape))
        self.estimate[0] = y0
        self._y = np.array(y0, dtype=float).reshape(-1)
        self._u = np.zeros(self._y.shape[0])

    def update(self, y: np.ndarray) -> None:
        """Advance one period to the measurement ``y``, the input term held since ``hold``."""
        y = np.asarray(y, dtype=float).reshape(-1)
        _advance(self.estimate.reshape(3, -1), self.Ad, self.G, self._y, y, self._u)
        self._y = y.copy()

    def hold(self, u: np.ndarray) -> None:
        """The input term ``u = beta_e(q) tau`` acting from now until the next ``update``."""
        self._u = np.asarray(u, dtype=float).reshape(-1).copy()


@numba.njit(cache=True)
def _advance(est, Ad, G, y_prev, y, u):
    for c in range(est.shape[1]):
        advance_channel(est, c, Ad, G, y_prev[c], y[c], u[c])
