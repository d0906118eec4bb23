"""Fitting a 2-link arm's lumped parameters (``envs.robosync.dynamics.LumpedArm``) to logs.

Two stages:

1. **Regression** (the start): eq. (1) is linear in the lumped constants, so a least-squares fit of
   the logged torques to ``Y(q, dq, ddq) theta`` gives ``theta = (a1, a2, a3, a4, b1, b2, Bv1, Bv2,
   Bf1_1, Bf1_2)``; positions are smoothed and differentiated by a Savitzky-Golay filter, the torques
   smoothed by the same filter. On gently driven data the acceleration noise biases it towards small
   inertias and gravity constants (errors in the regressors), the less the longer the filter, the
   more the filter's own lag: of the filters in ``spans`` the start is the one whose parameters
   predict the fitted logs best.
2. **Simulation error over short windows** (multiple shooting with measured starts): from the measured
   state every ``stride`` seconds, the plant's RK4 kernel runs open loop for ``window`` seconds under the
   logged torques; ``scipy.optimize.least_squares`` fits ``theta`` to the measured positions on every
   sample of every window, on windows of a quarter, half, then the whole ``window`` (each from the
   last: short windows are nearly linear in ``theta``, so the start need not be close). The residual is the quantity the fit is judged on (the open-loop
   prediction error), so noise in the accelerations no longer enters.

The friction model is eq. (2) with one tanh per joint of fixed sharpness ``w1`` and no second term.
Parameters that make M(q) singular somewhere are rejected on the way (``LumpedArm``'s checks).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from baselines.identify import predict
from baselines.identify.logs import Log
from envs.robosync.dynamics import LUMPED_FIELDS, LumpedArm

THETA = LUMPED_FIELDS + ("Bv1", "Bv2", "Bf1_1", "Bf1_2")
"""the fitted parameters, in order"""


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How :func:`fit` works."""

    window: float = 0.2
    """length of each simulation window [s]"""
    stride: float = 0.1
    """time between window starts [s]"""
    sharpness: float = 50.0
    """w1 of the friction's tanh [s/rad] (fixed; RealAIGym's arctan(100 v) is about 64)"""
    g: float = 9.81
    """gravitational acceleration [m/s^2], for reporting only (b1, b2 carry it)"""
    max_nfev: int = 60
    """simulation-error iterations at most, per window length"""
    spans: tuple[float, ...] = (0.1, 0.2, 0.3)
    """lengths of the regression's Savitzky-Golay filters [s] to start from"""


def arm_of(theta, options: FitOptions, lengths=(0.3, 0.3)) -> LumpedArm:
    """The ``LumpedArm`` of a parameter vector ``theta`` (:data:`THETA`); ValueError if ill-posed."""
    a1, a2, a3, a4, b1, b2, bv1, bv2, bf1, bf2 = (float(v) for v in theta)
    return LumpedArm(a1=a1, a2=a2, a3=a3, a4=a4, b1=b1, b2=b2, Bv=(bv1, bv2), Bf1=(bf1, bf2), w1=options.sharpness,
                     Bf2=0.0, w2=1.0, l1=lengths[0], l2=lengths[1])  # fmt: skip


def regressor(log: Log, options: FitOptions, span: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Y, tau)``: eq. (1) as ``Y theta = tau`` on every sample, both joints stacked ``(2 T, 10)``, ``(2 T,)``;
    positions, velocities and accelerations from a cubic Savitzky-Golay filter of the positions ``span``
    seconds long, the torques through the same filter."""
    dt = float(np.median(np.diff(log.t)))
    n = min(2 * round(span / dt / 2) + 1, len(log.t) - (1 - len(log.t) % 2))
    smooth = lambda x, k=0: savgol_filter(x, n, 3, deriv=k, delta=dt, axis=0)  # noqa: E731
    (q1, q2), (v1, v2), (d1, d2) = smooth(log.q).T, smooth(log.q, 1).T, smooth(log.q, 2).T
    c, s, s1, s12 = np.cos(q2), np.sin(q2), np.sin(q1), np.sin(q1 + q2)
    z = np.zeros_like(q1)
    w = options.sharpness
    rows1 = [d1, 2 * c * d1 + c * d2 - s * (2 * v1 * v2 + v2 * v2), z, d2, s1, s12, v1, z, np.tanh(w * v1), z]
    rows2 = [z, c * d1 + s * v1 * v1, d2, d1, z, s12, z, v2, z, np.tanh(w * v2)]
    return np.concatenate([np.stack(rows1, 1), np.stack(rows2, 1)]), np.concatenate(smooth(log.u).T)


def _make_valid(theta: np.ndarray) -> np.ndarray:
    """``theta`` moved into the well-posed set where the regression left it, with a margin: positive a3,
    a determinant of M positive at both ends of cos q2 (a1 raised to twice the least it may be),
    friction levels >= 0."""
    a1, a2, a3, a4 = theta[:4]
    a3 = max(a3, 1e-4)
    a1 = max(a1, 2.0 * (2 * abs(a2) + (abs(a4) + abs(a2)) ** 2 / a3))
    theta = theta.copy()
    theta[:4] = a1, a2, a3, a4
    theta[6:] = np.maximum(theta[6:], 0.0)
    return theta


def regression(logs, options: FitOptions, span: float) -> np.ndarray:
    """Stage 1: the least-squares ``theta`` of the torque equation over every log (filters ``span`` seconds
    long), made well-posed."""
    parts = [regressor(log, options, span) for log in logs]
    Y, tau = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    theta, *_ = np.linalg.lstsq(Y, tau, rcond=None)
    return _make_valid(theta)


def _window_sets(logs, options: FitOptions):
    sets = []
    for log in logs:
        starts, offsets = predict.windows(log, (options.window,), options.stride)
        steps = int(offsets.max())
        sets.append((log, starts, steps, predict.measured(log, starts, steps)))
    return sets


def simulation_error(theta, sets, options: FitOptions) -> np.ndarray:
    """Stage 2's residuals [rad]: predicted minus measured positions on every window sample."""
    try:
        row = arm_of(theta, options).row()
    except ValueError:
        return np.concatenate([np.full(actual.size, 10.0) for *_, actual in sets])
    out = [(predict.rollouts(log, row, starts, steps) - actual).ravel() for log, starts, steps, actual in sets]
    res = np.concatenate(out)
    return np.where(np.isfinite(res), res, 10.0)


@dataclasses.dataclass(frozen=True)
class Fit:
    """What :func:`fit` found: the arm, the regression's start, and the simulation-error RMS of both."""

    arm: LumpedArm
    start: LumpedArm
    rms: float
    """RMS of stage 2's residuals at the end [rad]"""
    start_rms: float
    """the same at the regression's parameters [rad]"""


def _rms(r) -> float:
    return float(np.sqrt(np.mean(r**2)))


def fit(logs, options: FitOptions = FitOptions(), start=None) -> Fit:
    """Fit a ``LumpedArm`` to ``logs`` (module docstring); ``start``: a ``LumpedArm`` to start stage 2 from
    instead of the regression."""
    logs = list(logs)
    sets = _window_sets(logs, options)
    if start is None:
        starts = [regression(logs, options, span) for span in options.spans]
        theta0 = min(starts, key=lambda th: _rms(simulation_error(th, sets, options)))
    else:
        theta0 = _theta_of(start)
    lower = np.array([0.0, -np.inf, 0.0, -np.inf, -np.inf, -np.inf, 0.0, 0.0, 0.0, 0.0])
    theta = theta0
    for part in (0.25, 0.5, 1.0):
        short = dataclasses.replace(
            options, window=part * options.window, stride=min(options.stride, part * options.window)
        )
        scale = np.maximum(np.abs(theta), 1e-3)
        theta = least_squares(simulation_error, theta, args=(_window_sets(logs, short), short), x_scale=scale,
                              bounds=(lower, np.inf), max_nfev=options.max_nfev, diff_step=1e-4).x  # fmt: skip
    rms = _rms(simulation_error(theta, sets, options))
    return Fit(arm_of(theta, options), arm_of(theta0, options), rms, _rms(simulation_error(theta0, sets, options)))


def _theta_of(arm: LumpedArm) -> np.ndarray:
    return np.array([*(getattr(arm, f) for f in LUMPED_FIELDS), *arm.Bv, *arm.Bf1])
