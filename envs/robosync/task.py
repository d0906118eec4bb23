"""The one-env view of the torque task's core that the PettingZoo and the Gymnasium environments share.

:class:`SyncTask` is env 0 of a one-env ``TorqueCore`` (``envs.robosync.core``; the world computes
observations, errors and rewards in the same kernel as the physics): the single envs only translate
between agent names (or one flat vector) and its ``(l, ...)`` arrays, and read their infos from the
core's one schema (``Core.info_values``).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from envs.robosync.core import TorqueCore
from envs.robosync.layout import OBSERVE_MODES  # noqa: F401 - re-exported
from envs.robosync.scenario import Scenario
from envs.robosync.simulator import Simulator
from envs.robosync.world import DIVERGED, REWARD_ON, STEP, W_SYNC, W_U  # noqa: F401 - W_SYNC, W_U re-exported


class SyncTask:
    """Env 0 of a one-env :class:`TorqueCore` (``core``): its observations, rewards and per-robot
    diagnostics (layout: ``envs.robosync.layout.ObsLayout``); ``sim`` is the same env as a ``Simulator``."""

    def __init__(self, scenario: Scenario, observe: str = "position", w_sync: float = W_SYNC, w_u: float = W_U):
        self.core = TorqueCore(scenario, 1, observe=observe, w_sync=w_sync, w_u=w_u)
        self.world = self.core.world
        self.sim = Simulator(scenario, self.world)
        self.observe = observe
        self.layout = self.world.layout
        self.n = scenario.n_robots
        self.obs_size, self.joint_obs_size = self.layout.agent_size, self.layout.joint_size
        self.n_steps = scenario.n_steps
        self._dt = scenario.control_dt

    @property
    def scenario(self) -> Scenario:
        return self.world.scenario

    def reset(self, rng: np.random.Generator, options: dict | None = None) -> None:
        self.core.reset(0, rng, options)

    def step(self, torque: np.ndarray) -> bool:
        """One control period under ``torque`` (l, n) float64; False (nothing applied) if it is not finite."""
        return self.world.step_one(torque)

    def joint_observation(self) -> np.ndarray:
        """``(n (l + 3),)`` float32: every robot's measured q, then y_d, dy_d, ddy_d (then true dq)."""
        return self.world.joint_observation()[0]

    def joint_info(self) -> dict:
        """The Gymnasium env's info: env 0 of the core's infos (``Core.info_values``), per-robot arrays
        ``(l, ...)`` and Python scalars ``t``, ``controller_on``, ``diverged``."""
        return {k: v[0] if v.ndim > 1 else v[0].item() for k, v in self.core.info_values().items()}

    def infos(self) -> list[dict]:
        """Per-robot info dicts (``t``, ``tracking_error``, ``sync_error``, ``applied_torque``,
        ``saturated``, ``controller_on``, ``diverged``) after the last step (or reset)."""
        return list(self.outputs(range(self.n))[2].values())

    @cached_property
    def _rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Views of env 0 that ``outputs`` reads (observations, the ``TRACK .. SATURATED`` columns
        transposed, applied torques, flags); taken once, dropped on pickling (see ``__getstate__``)."""
        w = self.world
        s, c = w.state[0], w.columns
        return w.obs[0], s[:, c.TRACK : c.SATURATED + 1].T, w.applied[0], w.flags[0]

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_rows", None)  # unpickled views would be copies, not views of the unpickled world
        return state

    def outputs(self, keys) -> tuple[dict, dict, dict, bool, bool]:
        """What a step hands the agents, keyed by ``keys`` (one per robot, in robot order), with the
        fewest Python and array operations: observations (rows of one copy), rewards, info dicts (robot
        i's entries of ``Core.info_values``, in its order; each ``applied_torque`` a row of one copy),
        whether the episode diverged and whether it reached ``duration``."""
        obs, terms, applied, flags = self._rows
        track, sync, reward, saturated = terms.tolist()
        f = flags.tolist()
        on, div = f[REWARD_ON] != 0, f[DIVERGED] != 0
        base = {"t": f[STEP] * self._dt, "tracking_error": 0.0, "sync_error": 0.0,
                "applied_torque": None, "saturated": False, "controller_on": on, "diverged": div}  # fmt: skip
        infos = {}
        for key, e, y, u, sat in zip(keys, track, sync, applied.copy(), saturated):
            infos[key] = info = base.copy()  # a copy and four stores cost less than a dict display
            info["tracking_error"] = e
            info["sync_error"] = y
            info["applied_torque"] = u
            info["saturated"] = sat != 0.0
        return dict(zip(keys, obs.copy())), dict(zip(keys, reward)), infos, div, f[STEP] >= self.n_steps


class TaskViews:
    """What the single envs (PettingZoo and Gymnasium) share over their ``SyncTask`` (``self.task``)
    and renderer (``self._renderer``): the scenario (the core's), the true state, rendering and closing."""

    @property
    def scenario(self) -> Scenario:
        return self.task.scenario

    def state(self) -> np.ndarray:
        """The true ``(l, 2 n)`` float64 state ``[q, dq]`` per robot (``[q1, q2, dq1, dq2]`` for the paper's arms)."""
        return self.task.sim.x.copy()

    def render(self):
        return self._renderer.render(self.task.sim)

    def close(self):
        self._renderer.close()
