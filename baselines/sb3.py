"""stable-baselines3 with parameter sharing: every robot of every env is one slot of a ``VecEnv``.

``robot_vec_env("RoboSync-v0" | "RoboSyncGains-v0", num_envs, seed=0, **kwargs)`` has
``num_envs * l`` slots; slot ``e * l + i`` is robot ``i`` of env ``e``, with that robot's own
observation and action (the PettingZoo per-agent spaces), so one policy is shared by all robots.
An episode ends for all robots of an env at once: their ``infos`` carry ``terminal_observation``
and ``TimeLimit.truncated`` (truncated, not diverged) as SB3 expects, and the env is reset in the
same step from its own generator. ``seed(s)`` (which ``PPO(seed=...)`` calls) seeds env ``e``
with ``s + e`` at the next reset, so a seeded run is reproducible.

Torque mode takes actions in ``[-1, 1]`` (times the torque limit: SB3's Gaussian policies want a
normalized box); pass ``normalize_actions=False`` for N m. Gains mode is per robot (``(4,)`` each).

>>> from baselines.sb3 import robot_vec_env
>>> venv = robot_vec_env("RoboSyncGains-v0", 2, scenario="nominal", duration=0.2)
>>> venv.num_envs, venv.observation_space.shape, venv.action_space.shape
(8, (18,), (4,))
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from envs.robosync.vector import TorqueCore, check_actions

ENV_IDS = ("RoboSync-v0", "RoboSyncGains-v0")


def make_core(env_id: str, num_envs: int, **kwargs):
    """The batched core behind an env id (per-robot actions)."""
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; robot_vec_env supports {', '.join(ENV_IDS)}")
    if env_id == "RoboSync-v0":
        kwargs.setdefault("normalize_actions", True)
        return TorqueCore(kwargs.pop("scenario", "paper"), num_envs, **kwargs)
    from agents.schedule import GainsCore

    if kwargs.pop("per_robot", True) is not True:
        raise ValueError("robot_vec_env gives every robot its own slot: per_robot must be True")
    return GainsCore(kwargs.pop("scenario", "paper"), num_envs, per_robot=True, **kwargs)


class RobotVecEnv(VecEnv):
    """A ``VecEnv`` of robot slots over a batched core (see the module docstring)."""

    render_mode = None

    def __init__(self, core, seed: int | None = 0):
        self.core = core
        self.n_envs, self.l = core.n_envs, core.n_robots
        super().__init__(self.n_envs * self.l, core.robot_observation_space, core.robot_action_space)
        self._base_seed = seed
        self._rngs: list[np.random.Generator | None] = [None] * self.n_envs
        self._actions = None
        self._all = np.ones(self.n_envs, dtype=bool)

    # --- VecEnv ------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if self._seeds[0] is not None else self._base_seed
        for e in range(self.n_envs):
            if seed is not None:
                self._rngs[e] = np.random.default_rng(int(seed) + e)
            elif self._rngs[e] is None:
                self._rngs[e] = np.random.default_rng()
            self.core.reset(e, self._rngs[e], self._options[0] or None)
        self._base_seed = None  # later resets go on with each env's generator
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._flat(self.core.robot_observations())

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        core = self.core
        shape = (self.num_envs, *core.robot_action_space.shape)
        arr = check_actions(self._actions, shape, core.action_what + " per robot slot")
        core.step(arr.reshape(self.n_envs, self.l, -1), self._all)
        obs = self._flat(core.robot_observations())
        rewards = core.robot_rewards().reshape(-1).astype(np.float32)
        terminated, truncated = core.terminated(), core.truncated()
        done_env = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        for e in np.flatnonzero(done_env):
            for i in range(self.l):
                slot = e * self.l + i
                infos[slot]["terminal_observation"] = obs[slot].copy()
                infos[slot]["TimeLimit.truncated"] = bool(truncated[e])
            core.reset(int(e), self._rngs[e])
        if done_env.any():
            fresh = self._flat(core.robot_observations())
            rows = np.repeat(done_env, self.l)
            obs[rows] = fresh[rows]
        return obs, rewards, np.repeat(done_env, self.l), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        raise AttributeError(f"robot slots share one batched env; it has no per-slot method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def _flat(self, per_robot: np.ndarray) -> np.ndarray:
        return per_robot.reshape(self.num_envs, -1)


def robot_vec_env(env_id: str, num_envs: int, seed: int | None = 0, **kwargs) -> RobotVecEnv:
    """A parameter-sharing SB3 ``VecEnv`` of ``num_envs`` batched envs of ``env_id``, one slot per
    robot; ``kwargs`` go to the env (``scenario``, Scenario overrides, ``decision_dt``, ...)."""
    return RobotVecEnv(make_core(env_id, num_envs, **kwargs), seed=seed)
