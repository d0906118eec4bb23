"""Batched environments for training at scale: Gymnasium ``VectorEnv`` over the batched world.

``gymnasium.make_vec("envs:RoboSync-v0", num_envs=N, **kwargs)`` returns :class:`RoboSyncVectorEnv`
(through the registry's ``vector_entry_point``, never a SyncVectorEnv of N Python envs):
env ``i`` reset with ``seed=s`` is ``RoboSync-v0`` reset with ``seed=s + i``, step for step.
Autoreset is Gymnasium's ``NEXT_STEP``: the step after an episode ended resets that env (its
action is ignored, reward 0, not terminated nor truncated) from its own generator, as a single
env's ``reset()`` without a seed would.

The env is an adapter over a *core* (``envs.robosync.core``: ``N`` envs of ``l`` robots, per-robot
and joint spaces, rewards and the info schema), as the single envs and the stable-baselines3
``robot_vec_env`` are: :class:`~envs.robosync.core.TorqueCore` commands torques,
``agents.schedule.GainsCore`` schedules the reference controller's gains.
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.robosync.core import TorqueCore, check_actions


def info_dict(values: dict) -> dict:
    """Gymnasium's vector info layout: each key an array over envs, with its ``_key`` mask (all set)."""
    out = {}
    for k, v in values.items():
        out[k] = v
        out["_" + k] = np.ones(len(v), dtype=bool)
    return out


def check_num_envs(num_envs) -> int:
    """``num_envs`` of ``gymnasium.make_vec``, checked under that name (the world calls it ``n_envs``)."""
    if isinstance(num_envs, bool) or not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    return int(num_envs)


def check_max_episode_steps(max_episode_steps) -> int | None:
    """``max_episode_steps`` of ``gymnasium.make_vec`` (None: episodes end at ``duration`` only); ValueError
    unless None or an integer >= 1."""
    if max_episode_steps is None:
        return None
    if isinstance(max_episode_steps, bool) or not (
        isinstance(max_episode_steps, (int, np.integer)) and max_episode_steps >= 1
    ):
        raise ValueError(f"max_episode_steps must be None or an integer >= 1 (steps of this env), "
                         f"got {max_episode_steps!r}")  # fmt: skip
    return int(max_episode_steps)


class BatchedVectorEnv(VectorEnv):
    """A Gymnasium ``VectorEnv`` over a core (``NEXT_STEP`` autoreset); subclasses build the core.

    ``max_episode_steps`` truncates every episode after that many steps, as Gymnasium's ``TimeLimit``
    wrapper does a single env (``gymnasium.make(..., max_episode_steps=k)``): ``truncated`` is set at the
    ``k``-th step since the reset, diverged or not; without it, episodes end at ``duration`` only."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, core, max_episode_steps: int | None = None):
        self.core = core
        self.max_episode_steps = check_max_episode_steps(max_episode_steps)
        self.num_envs = core.n_envs
        self.single_observation_space = core.joint_observation_space
        self.single_action_space = core.joint_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)  # steps since each env's reset
        self._all = np.ones(self.num_envs, dtype=bool)
        self._started = False

    def reset(self, *, seed=None, options=None):
        """Reset every env (or those in ``options["reset_mask"]``): env ``i`` from ``seed + i`` (an
        int), ``seed[i]`` (a list), or its own generator going on (None)."""
        super().reset(seed=seed)
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", self._all), dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},), got {mask.shape}")
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int, None or a list of {self.num_envs} seeds, got {len(seeds)}")
        for e in np.flatnonzero(mask):
            if seeds[e] is not None or self._rngs[e] is None:
                self._rngs[e] = np.random.default_rng(seeds[e])
            self.core.reset(int(e), self._rngs[e], options)
        self._autoreset[mask] = False
        self._elapsed[mask] = 0
        self._started = True
        return self.core.joint_observations(), info_dict(self.core.info_values())

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() called before reset()")
        core = self.core
        arr = check_actions(actions, self.action_space.shape, core.action_what)
        again = self._autoreset.copy()
        for e in np.flatnonzero(again):
            core.reset(int(e), self._rngs[e])
        core.step(core.joint_to_robot(arr), ~again)
        rewards = core.joint_rewards() if hasattr(core, "joint_rewards") else core.robot_rewards().sum(axis=1)
        terminated = core.terminated() & ~again
        truncated = core.truncated() & ~again
        self._elapsed += 1
        self._elapsed[again] = 0
        if self.max_episode_steps is not None:
            truncated |= self._elapsed >= self.max_episode_steps
        rewards[again] = 0.0
        self._autoreset = terminated | truncated
        return core.joint_observations(), rewards, terminated, truncated, info_dict(core.info_values())

    @property
    def scenario(self):
        return self.core.scenario

    def close_extras(self, **kwargs):
        pass


class RoboSyncVectorEnv(BatchedVectorEnv):
    """
    ## Description

    ``num_envs`` copies of ``RoboSync-v0`` advanced by one compiled call per control step
    (``envs.robosync.world``), on every core for large batches. Spaces, rewards and infos are
    those of ``RoboSync-v0``, batched (infos: arrays over envs with ``_key`` masks).

    ## Arguments

    ``gymnasium.make_vec("envs:RoboSync-v0", num_envs=N, scenario="paper", observe="position",
    w_sync=1.0, w_u=0.01, normalize_actions=False, max_episode_steps=None, **overrides)``;
    ``max_episode_steps`` truncates as ``gymnasium.make(..., max_episode_steps=k)`` does (``TimeLimit``).

    >>> import gymnasium, numpy as np
    >>> envs = gymnasium.make_vec("envs:RoboSync-v0", num_envs=3, scenario="nominal", duration=0.01)
    >>> obs, infos = envs.reset(seed=0)
    >>> obs.shape, envs.action_space.shape
    ((3, 14), (3, 8))
    >>> obs, rewards, terminated, truncated, infos = envs.step(np.zeros((3, 8), np.float32))
    >>> infos["t"]
    array([0.001, 0.001, 0.001])

    ## Version History

    * v0: initial release.
    """

    def __init__(self, num_envs: int = 1, scenario="paper", render_mode=None, max_episode_steps=None, **kwargs):
        if render_mode is not None:
            raise ValueError("the batched env does not render; render one env with gymnasium.make('envs:RoboSync-v0')")
        super().__init__(TorqueCore(scenario, check_num_envs(num_envs), **kwargs), max_episode_steps)
