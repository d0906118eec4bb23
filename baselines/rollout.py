"""Run one episode of a policy in the PettingZoo env and record what evaluation and plots need."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.robosync.parallel import RoboSyncParallelEnv


@dataclass
class Rollout:
    """Recorded episode; arrays over the ``T`` control steps taken (time after each step).

    ``q`` (T, l, 2) true positions [rad]; ``y_d`` (T, 2) [rad]; ``applied`` (T, l, 2) motor torque
    [N m] during the step; ``perturbation`` (T, l, 2) external torque [N m]; ``saturated`` (T, l).
    """

    t: np.ndarray
    q: np.ndarray
    y_d: np.ndarray
    applied: np.ndarray
    perturbation: np.ndarray
    saturated: np.ndarray
    diverged: bool
    t_on: float
    duration: float
    coupling: np.ndarray


def rollout(env: RoboSyncParallelEnv, policy, seed: int, progress=None) -> Rollout:
    """Reset ``env`` and ``policy`` with ``seed`` and run to the end of the episode.

    ``progress``: an optional callable of the number of steps just taken (a progress bar)."""
    n_steps, n = env.scenario.n_steps, env.scenario.n_robots
    t = np.zeros(n_steps)
    q = np.zeros((n_steps, n, 2))
    y_d = np.zeros((n_steps, 2))
    applied = np.zeros((n_steps, n, 2))
    pert = np.zeros((n_steps, n, 2))
    sat = np.zeros((n_steps, n), dtype=bool)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed=seed)
    sim = env.task.sim
    k = 0
    while env.agents:
        obs, _, _, _, _ = env.step(policy.act(obs))
        t[k], q[k], y_d[k] = sim.t, sim.x[:, :2], sim.ref[0]
        applied[k], pert[k], sat[k] = sim.applied, sim.perturbation, sim.saturated
        k += 1
        if progress is not None and k % 500 == 0:
            progress(500)
    if progress is not None and k % 500:
        progress(k % 500)
    return Rollout(t[:k], q[:k], y_d[:k], applied[:k], pert[:k], sat[:k], bool(sim.diverged),
                   env.scenario.t_on, env.scenario.duration, env.scenario.coupling_array)  # fmt: skip


def window(r: Rollout, start: float, stop: float) -> np.ndarray:
    """Boolean mask of the steps with ``start <= t < stop``."""
    return (r.t >= start - 1e-9) & (r.t < stop - 1e-9)


def tracking_rms(r: Rollout, mask: np.ndarray) -> float:
    """RMS of ``q - y_d`` over robots, joints and the masked steps [rad]."""
    e = r.q[mask] - r.y_d[mask][:, None, :]
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def sync_rms(r: Rollout, mask: np.ndarray) -> float:
    """RMS of ``q_i - q_j`` over unordered pairs i < j, joints and the masked steps [rad]."""
    q = r.q[mask]
    i, j = np.triu_indices(q.shape[1], 1)
    d = q[:, i] - q[:, j]
    return float(np.sqrt(np.mean(d * d))) if d.size else 0.0


def tracking_max(r: Rollout, mask: np.ndarray) -> float:
    """Largest ``|q - y_d|`` over robots, joints and the masked steps [rad]."""
    e = r.q[mask] - r.y_d[mask][:, None, :]
    return float(np.max(np.abs(e))) if e.size else float("nan")


def torque_rms(r: Rollout, mask: np.ndarray) -> float:
    """RMS of the applied motor torque over robots, joints and the masked steps [N m]."""
    u = r.applied[mask]
    return float(np.sqrt(np.mean(u * u))) if u.size else float("nan")


def saturated_fraction(r: Rollout, mask: np.ndarray) -> float:
    """Fraction of the masked robot-steps in which a joint torque was clipped at the limit."""
    s = r.saturated[mask]
    return float(np.mean(s)) if s.size else float("nan")
