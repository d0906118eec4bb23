"""Open-loop prediction from a log's measured states: how well an arm model foresees its robot.

From the measured state at window starts every ``every`` seconds, the plant's RK4 kernel
(``envs.robosync.dynamics.rk4_robot``) is driven by the logged torques (held from one sample to the
next) and its positions are compared with the measured ones ``H`` seconds later: the RMS over the
windows and both joints, per horizon. A constant-velocity predictor (``q + dq H``) is the yardstick.
"""

from __future__ import annotations

import numba
import numpy as np

from baselines.identify.logs import Log
from envs.robosync.dynamics import rk4_robot

HORIZONS = (0.05, 0.1, 0.2)
"""open-loop horizons [s] of the reports"""
N_SUB = 2
"""RK4 steps per log sample (2 ms samples: 1 ms steps)"""


def windows(log: Log, horizons=HORIZONS, every: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, offsets)``: sample indices of the window starts (W,), every ``every`` seconds while the
    longest horizon fits in the log, and per window the sample offset nearest each horizon (W, H)."""
    t = log.t
    last = t[-1] - max(horizons)
    starts = np.unique(np.searchsorted(t, np.arange(t[0], last, every)))
    if starts.size == 0:
        raise ValueError(
            f"log {log.name!r} ({t[-1] - t[0]:.3f} s) is shorter than the longest horizon {max(horizons)} s"
        )
    targets = t[starts, None] + np.asarray(horizons)[None, :]
    after = np.minimum(np.searchsorted(t, targets), len(t) - 1)
    before = np.maximum(after - 1, 0)
    nearest = np.where(np.abs(t[after] - targets) <= np.abs(t[before] - targets), after, before)
    return starts, nearest - starts[:, None]


@numba.njit(cache=True)
def _rollouts(t, q, dq, u, starts, steps, P, n_sub, out):
    x = np.empty(4)
    for w in range(starts.shape[0]):
        i = starts[w]
        x[0], x[1], x[2], x[3] = q[i, 0], q[i, 1], dq[i, 0], dq[i, 1]
        out[w, 0, 0], out[w, 0, 1] = x[0], x[1]
        for k in range(steps):
            j = i + k
            rk4_robot(x, u[j, 0], u[j, 1], P, (t[j + 1] - t[j]) / n_sub, n_sub)
            out[w, k + 1, 0], out[w, k + 1, 1] = x[0], x[1]


def rollouts(log: Log, row: np.ndarray, starts: np.ndarray, steps: int, n_sub: int = N_SUB) -> np.ndarray:
    """Predicted positions ``(W, steps + 1, 2)`` of the arm with parameter row ``row`` from each start's
    measured state, over the next ``steps`` samples (``[:, 0]``: the measured start)."""
    out = np.empty((len(starts), steps + 1, 2))
    _rollouts(log.t, log.q, log.dq, log.u, starts.astype(np.int64), steps, np.ascontiguousarray(row, float), n_sub, out)
    return out


def measured(log: Log, starts: np.ndarray, steps: int) -> np.ndarray:
    """The measured positions ``(W, steps + 1, 2)`` on the windows of :func:`rollouts`."""
    return log.q[starts[:, None] + np.arange(steps + 1)[None, :]]


def constant_velocity(log: Log, starts: np.ndarray, steps: int) -> np.ndarray:
    """The constant-velocity prediction ``q_i + dq_i (t - t_i)`` on the windows of :func:`rollouts`."""
    idx = starts[:, None] + np.arange(steps + 1)[None, :]
    dt = log.t[idx] - log.t[starts][:, None]
    return log.q[starts][:, None, :] + log.dq[starts][:, None, :] * dt[..., None]


def horizon_errors(predicted: np.ndarray, actual: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Squared position errors at each window's horizon offsets: ``(W, H, 2)``."""
    w = np.arange(len(offsets))[:, None]
    return (predicted[w, offsets] - actual[w, offsets]) ** 2


def rms_by_horizon(logs, predict, horizons=HORIZONS, every: float = 0.1) -> np.ndarray:
    """RMS position error [rad] per horizon ``(H,)`` over every window of every log (both joints);
    ``predict(log, starts, steps)`` gives the predicted positions ``(W, steps + 1, 2)``."""
    errors = []
    for log in logs:
        starts, offsets = windows(log, horizons, every)
        steps = int(offsets.max())
        errors.append(horizon_errors(predict(log, starts, steps), measured(log, starts, steps), offsets))
    return np.sqrt(np.concatenate(errors).mean(axis=(0, 2)))


def model_predictor(row: np.ndarray, n_sub: int = N_SUB):
    """``predict`` of :func:`rms_by_horizon` for the plant with parameter row ``row``."""
    return lambda log, starts, steps: rollouts(log, row, starts, steps, n_sub)
