"""What the agents observe and are rewarded for, computed from the simulator's arrays.

Shared by the PettingZoo and the Gymnasium environments, which only translate between agent
names (or one flat vector) and these ``(l, ...)`` arrays.
"""

from __future__ import annotations

import gymnasium
import numba
import numpy as np

from envs.robosync.scenario import Scenario
from envs.robosync.simulator import Simulator

W_SYNC = 1.0
"""weight of the synchronization term in the reward"""
W_U = 0.01
"""weight of the normalized torque term in the reward"""
OBSERVE_MODES = ("position", "full_state")


def resolve_scenario(scenario, overrides: dict) -> Scenario:
    """A Scenario from a preset name or a Scenario, with field overrides applied."""
    if isinstance(scenario, str):
        scenario = Scenario.preset(scenario)
    elif not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a preset name or a Scenario, got {scenario!r}")
    return scenario.with_overrides(**overrides)


class SyncTask:
    """Observations, rewards and per-robot diagnostics of the synchronization task.

    ``observe="position"`` (paper A.1): per robot ``[q_i (2), y_d (2), dy_d (2), ddy_d (2),
    q_{i+1}, ..., q_{i+l-1} (2 each)]``, the q measured. ``observe="full_state"`` (privileged)
    appends the true ``dq_i`` and the other robots' true dq in the same cyclic order.
    """

    def __init__(self, scenario: Scenario, observe: str = "position", w_sync: float = W_SYNC, w_u: float = W_U):
        if observe not in OBSERVE_MODES:
            raise ValueError(f"unknown observe mode {observe!r}; valid modes: {', '.join(OBSERVE_MODES)}")
        for name, w in (("w_sync", w_sync), ("w_u", w_u)):
            if not (np.isfinite(w) and w >= 0):
                raise ValueError(f"reward weight {name} must be finite and >= 0, got {w!r}")
        self.scenario = scenario
        self.observe = observe
        self.w_sync, self.w_u = float(w_sync), float(w_u)
        self.sim = Simulator(scenario)
        l = scenario.n_robots
        self.n = l
        self.K = scenario.coupling_array
        ksum = self.K.sum(1)
        self._Kn = np.divide(self.K, ksum[:, None], out=np.zeros_like(self.K), where=ksum[:, None] > 0)
        self._cyclic = (np.arange(l)[:, None] + np.arange(l)[None, :]) % l  # row i: i, i+1, ...
        self.obs_size = 2 * l + 6 + (2 * l if observe == "full_state" else 0)
        self.joint_obs_size = 2 * l + 6 + (2 * l if observe == "full_state" else 0)

    def reset(self, rng: np.random.Generator, options: dict | None = None) -> None:
        options = dict(options or {})
        q0, dq0 = options.pop("q0", None), options.pop("dq0", None)
        if options:  # ignored, as Gymnasium envs do (PettingZoo's api tests pass {"options": 1})
            gymnasium.logger.warn(f"ignoring unknown reset option(s) {sorted(options)}; valid options: q0, dq0")
        self.sim.reset(rng, q0=q0, dq0=dq0)
        self.reward_on = False

    def step(self, torque: np.ndarray) -> None:
        self.reward_on = self.sim.controller_on
        self.sim.step(torque)

    def compute(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-agent observations ``(l, obs_size)`` float32, tracking and synchronization errors
        ``(l,)`` [rad] and rewards ``(l,)`` after the last step (or reset)."""
        sim = self.sim
        return _task_arrays(sim.x, sim.measured, sim.ref, self._Kn, self._cyclic, sim.applied,
                            self.scenario.torque_limit, self.scenario.control_dt, self.w_sync, self.w_u,
                            self.reward_on, self.observe == "full_state")  # fmt: skip

    def joint_observation(self) -> np.ndarray:
        """``(2 l + 6,)`` float32: every robot's measured q, then y_d, dy_d, ddy_d (then true dq)."""
        sim = self.sim
        parts = [sim.measured.ravel(), sim.ref.ravel()]
        if self.observe == "full_state":
            parts.append(sim.x[:, 2:].ravel())
        return np.concatenate(parts).astype(np.float32)

    def infos(self, track: np.ndarray, sync: np.ndarray) -> list[dict]:
        sim = self.sim
        t, on, div = sim.t, self.reward_on, sim.diverged
        return [
            {"t": t, "tracking_error": e, "sync_error": s, "applied_torque": u, "saturated": sat,
             "controller_on": on, "diverged": div}
            for e, s, u, sat in zip(track.tolist(), sync.tolist(), sim.applied, sim.saturated.tolist())
        ]  # fmt: skip


@numba.njit(cache=True)
def _task_arrays(x, measured, ref, Kn, cyclic, applied, limit, dt, w_sync, w_u, reward_on, full_state):
    """Observations (layout in SyncTask), errors ``|q_i - y_d|``, ``sqrt(sum_j Kn_ij |q_i - q_j|^2)``
    from the true q, and ``-dt (track^2 + w_sync sync^2 + w_u |u / limit|^2)`` (0 when off)."""
    n = x.shape[0]
    width = 2 * n + 6 + (2 * n if full_state else 0)
    obs = np.empty((n, width), dtype=np.float32)
    track = np.empty(n)
    sync = np.empty(n)
    reward = np.zeros(n)
    for i in range(n):
        for k in range(2):
            obs[i, k] = measured[i, k]
            for r in range(3):
                obs[i, 2 + 2 * r + k] = ref[r, k]
        for m in range(1, n):
            j = cyclic[i, m]
            obs[i, 6 + 2 * m] = measured[j, 0]
            obs[i, 7 + 2 * m] = measured[j, 1]
        if full_state:
            for m in range(n):
                j = cyclic[i, m]
                obs[i, 2 * n + 6 + 2 * m] = x[j, 2]
                obs[i, 2 * n + 7 + 2 * m] = x[j, 3]
        e1, e2 = x[i, 0] - ref[0, 0], x[i, 1] - ref[0, 1]
        t2 = e1 * e1 + e2 * e2
        s2 = 0.0
        for j in range(n):
            if Kn[i, j] != 0.0:
                d1, d2 = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
                s2 += Kn[i, j] * (d1 * d1 + d2 * d2)
        track[i] = np.sqrt(t2)
        sync[i] = np.sqrt(s2)
        if reward_on:
            u1, u2 = applied[i, 0] / limit, applied[i, 1] / limit
            reward[i] = -dt * (t2 + w_sync * s2 + w_u * (u1 * u1 + u2 * u2))
    return obs, track, sync, reward
