"""Run episodes of a policy and record what evaluation and plots need: one episode per step through
the PettingZoo env (any policy), or every seed of a scenario as one batched world (the built-ins'
batched forms), bitwise the same.

A policy has a batched form when its factory says ``batched = True`` and the policy it builds has
``batched(n_envs)``, which returns a :class:`BatchedForm`: an object that runs its ``N`` envs itself,
``run_batched(world, rec)`` (``agents.reference.ControllerBank``: the compiled closed loop of
``agents.loop``; ``agents.adaptive.Scheduler``: that loop a decision period at a time), or one whose
``act(obs)`` maps the per-agent observations ``(N, l, width)`` float32 of ``N`` envs to torques
``(N, l, n)``, which :func:`batched_rollouts` steps over the world (``n`` joints per robot, 2 for
the paper's arms). The rollout asks the form for its run path; it knows no controller class.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from agents import loop
from envs.robosync.layout import agent_names
from envs.robosync.parallel import RoboSyncParallelEnv, explain_actions
from envs.robosync.world import World


@dataclass
class Rollout:
    """Recorded episode; arrays over the ``T`` control steps taken (time after each step).

    ``q`` (T, l, n) true positions [rad]; ``y_d`` (T, n) [rad]; ``applied`` (T, l, n) motor torque
    [N m] during the step; ``perturbation`` (T, l, n) external torque [N m]; ``saturated`` (T, l).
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
    n_steps, n, nj = env.scenario.n_steps, env.scenario.n_robots, env.scenario.n_joints
    t = np.zeros(n_steps)
    q = np.zeros((n_steps, n, nj))
    y_d = np.zeros((n_steps, nj))
    applied = np.zeros((n_steps, n, nj))
    pert = np.zeros((n_steps, n, nj))
    sat = np.zeros((n_steps, n), dtype=bool)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed=seed)
    sim = env.task.sim
    k = 0
    while env.agents:
        obs, _, _, _, _ = env.step(policy.act(obs))
        t[k], q[k], y_d[k] = sim.t, sim.x[:, :nj], sim.ref[0]
        applied[k], pert[k], sat[k] = sim.applied, sim.perturbation, sim.saturated
        k += 1
        if progress is not None and k % 500 == 0:
            progress(500)
    if progress is not None and k % 500:
        progress(k % 500)
    return Rollout(t[:k], q[:k], y_d[:k], applied[:k], pert[:k], sat[:k], bool(sim.diverged),
                   env.scenario.t_on, env.scenario.duration, env.scenario.coupling_array)  # fmt: skip


class BatchedForm(Protocol):
    """A policy's batched form that runs itself (module docstring)."""

    def run_batched(self, world: World, rec: loop.Recording) -> None:
        """Run every env of ``world`` (a batched world, one env per seed, just reset) to the end of its
        episode, recording each step into ``rec`` (``agents.loop.Recording``) as the per-step episode
        would record it, and stopping an env whose command is not finite (``rec.bad``)."""


def batched_rollouts(scenario, batch, seeds) -> list:
    """Each seed's episode of the batched policy ``batch`` (module docstring) on ``scenario``, as
    :func:`rollout` records it: a :class:`Rollout`, or the ValueError of the env's own action check
    (``explain_actions``) where a command was not finite, which the per-step episode would raise."""
    seeds = [int(s) for s in seeds]
    N, l, T = len(seeds), scenario.n_robots, scenario.n_steps
    world = World(scenario, N)
    for e, seed in enumerate(seeds):
        world.reset_env(e, np.random.default_rng(seed))  # what env.reset(seed=seed) does
    nj = scenario.n_joints
    rec = loop.Recording.empty(N, l, T, nj)
    if hasattr(batch, "run_batched"):  # a BatchedForm
        batch.run_batched(world, rec)
    else:
        _run_python(world, batch, rec)
    out = []
    agents = agent_names(l)
    for e in range(N):
        if rec.bad[e]:
            try:
                explain_actions(dict(zip(agents, rec.bad_tau[e].astype(np.float32))), agents, (nj,))
            except ValueError as exc:
                out.append(exc)
            continue
        k = int(world.step_count[e])
        t = np.arange(1, k + 1) * scenario.control_dt
        out.append(Rollout(t, rec.q[e, :k], rec.y_d[e, :k], rec.applied[e, :k], rec.pert[e, :k],
                           rec.saturated[e, :k], bool(world.diverged[e]), scenario.t_on, scenario.duration,
                           scenario.coupling_array))  # fmt: skip
    return out


def _run_python(world: World, batch, rec) -> None:
    """Step ``world`` under ``batch.act`` until every episode ends, recording each step."""
    N = world.n_envs
    while True:
        live = ~world.done & (rec.bad == 0)
        if not live.any():
            return
        command = np.asarray(batch.act(world.obs), dtype=np.float32).astype(np.float64)
        bad = live & ~np.isfinite(command).reshape(N, -1).all(axis=1)
        rec.bad[bad], rec.bad_tau[bad] = 1, command[bad]
        live &= rec.bad == 0
        world.step(command, live)
        loop.record(live, world.bundle, rec)


def window(r: Rollout, start: float, stop: float) -> np.ndarray:
    """Boolean mask of the steps with ``start <= t < stop``."""
    return (r.t >= start - 1e-9) & (r.t < stop - 1e-9)


def tracking_rms(r: Rollout, mask: np.ndarray) -> float:
    """RMS of ``q - y_d`` over robots, joints and the masked steps [rad]."""
    e = r.q[mask] - r.y_d[mask][:, None, :]
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def pair_differences(q: np.ndarray) -> np.ndarray:
    """``q_i - q_j`` over the unordered pairs i < j in ``np.triu_indices`` order: ``(T, pairs, n)`` from
    positions ``(T, l, n)``. The score's synchronization error (``e_sync``, the reference run's errors
    plot) is its RMS."""
    return _pair_buffer(q, squared=False).transpose(1, 0, 2)


def _pair_buffer(q: np.ndarray, squared: bool) -> np.ndarray:
    """The pair differences (or their squares) laid out ``(pairs, T, n)`` in memory: the layout NumPy's
    fancy indexing ``q[:, i] - q[:, j]`` gave them, so that a mean over them sums in the same order."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    l = q.shape[1]
    out = np.empty((l * (l - 1) // 2, q.shape[0], q.shape[2]))
    _pairs(q, out, squared)
    return out


@numba.njit(cache=True)
def _pairs(q, out, squared):
    """``out[p, t] = q[t, i] - q[t, j]`` (squared if ``squared``) for the p-th pair i < j: the elements
    of NumPy's fancy indexing and ``*``, at a twentieth of the time on 16 robots."""
    l = q.shape[1]
    p = 0
    for i in range(l):
        for j in range(i + 1, l):
            for t in range(q.shape[0]):
                for k in range(q.shape[2]):
                    d = q[t, i, k] - q[t, j, k]
                    out[p, t, k] = d * d if squared else d
            p += 1


def sync_rms(r: Rollout, mask: np.ndarray) -> float:
    """RMS of ``q_i - q_j`` over unordered pairs i < j, joints and the masked steps [rad]."""
    squares = _pair_buffer(r.q[mask], squared=True)
    return float(np.sqrt(np.mean(squares))) if squares.size else 0.0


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
