"""Batched environments for training at scale: Gymnasium ``VectorEnv`` over the batched world.

``gymnasium.make_vec("envs:RoboSync-v0", num_envs=N, **kwargs)`` returns :class:`RoboSyncVectorEnv`
(through the registry's ``vector_entry_point``, never a SyncVectorEnv of N Python envs):
env ``i`` reset with ``seed=s`` is ``RoboSync-v0`` reset with ``seed=s + i``, step for step.
Autoreset is Gymnasium's ``NEXT_STEP``: the step after an episode ended resets that env (its
action is ignored, reward 0, not terminated nor truncated) from its own generator, as a single
env's ``reset()`` without a seed would.

A *core* is what the vector envs here, the per-robot PettingZoo views and the stable-baselines3
``robot_vec_env`` share: ``N`` envs of ``l`` robots, per-robot observations and actions, and the
joint (one agent per env) view. :class:`TorqueCore` commands torques; ``agents.schedule.GainsCore``
schedules the reference controller's gains.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.robosync.task import resolve_scenario, split_reset_options
from envs.robosync.world import W_SYNC, W_U, World


def check_actions(actions, shape: tuple[int, ...], what: str) -> np.ndarray:
    """``actions`` as float64 of exactly ``shape``, all finite; ValueError naming the shape, what an
    action is and the offending envs otherwise (nothing is applied)."""
    try:
        arr = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"actions must be numbers of shape {shape} ({what}), got {type(actions).__name__}") from None
    if arr.shape != shape:
        raise ValueError(f"actions must have shape {shape} ({what}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr.reshape(shape[0], -1)).all(axis=1)).tolist()
        raise ValueError(f"actions must be finite ({what}); env(s) {bad} have NaN or inf")
    return arr


def check_reward_start(reward_start: float, scenario) -> float:
    """The time from which rewards count: ``t_on + reward_start`` (a training option that matches the
    leaderboard's metric window, which starts 1 s after t_on); ValueError unless ``reward_start >= 0``."""
    if not (np.isfinite(reward_start) and reward_start >= 0):
        raise ValueError(f"reward_start must be a finite number of seconds >= 0, got {reward_start!r}")
    return scenario.t_on + float(reward_start)


def delay_rewards(rewards: np.ndarray, t: np.ndarray, start: float) -> np.ndarray:
    """``rewards`` (N, ...) with the envs whose time ``t`` (N,) is before ``start`` zeroed (in place)."""
    if start > 0:
        rewards[t < start - 1e-9] = 0.0
    return rewards


def charge_failures(rewards: np.ndarray, world, failure_cost: float) -> np.ndarray:
    """A training option: an env that diverges at this step pays ``failure_cost`` [rad^2] per second
    it had left, as if it had stayed 1 rad off (the leaderboard's cost of failure); without it,
    ending an episode early by diverging *saves* negative reward, and a learner finds that out."""
    if failure_cost:
        hit = world.diverged & (world.flags[:, 0] > 0)
        left = np.maximum(world.scenario.duration - world.t, 0.0)
        rewards[hit] -= failure_cost * left[hit][:, None] if rewards.ndim == 2 else failure_cost * left[hit]
    return rewards


def info_dict(values: dict) -> dict:
    """Gymnasium's vector info layout: each key an array over envs, with its ``_key`` mask (all set)."""
    out = {}
    for k, v in values.items():
        out[k] = v
        out["_" + k] = np.ones(len(v), dtype=bool)
    return out


class Core:
    """What every core shares: the episode ends and the task's infos of its ``world``."""

    world: World

    def terminated(self) -> np.ndarray:
        return self.world.diverged

    def truncated(self) -> np.ndarray:
        return self.world.truncated & ~self.world.diverged

    def task_info(self) -> dict:
        w = self.world
        return {"t": w.t, "tracking_error": w.tracking_error.copy(), "sync_error": w.sync_error.copy(),
                "diverged": w.diverged}  # fmt: skip


class TorqueCore(Core):
    """``N`` envs of the torque task: per robot an ``(n,)`` torque action (``n`` joints), the per-agent
    observation of the PettingZoo env; jointly ``(n l,)`` and the observation of ``RoboSync-v0``.

    ``normalize_actions=True`` takes actions in ``[-1, 1]`` (times ``torque_limit`` gives N m), the
    scale stable-baselines3 expects; the default is N m, as the PettingZoo env and the leaderboard."""

    def __init__(self, scenario, n_envs: int = 1, observe: str = "position", w_sync: float = W_SYNC,
                 w_u: float = W_U, normalize_actions: bool = False, reward_start: float = 0.0,
                 failure_cost: float = 0.0, sync_error: str = "coupling", **overrides):  # fmt: skip
        self.scenario = resolve_scenario(scenario, overrides)
        self.reward_from = check_reward_start(reward_start, self.scenario)
        self.failure_cost = float(failure_cost)
        self.world = World(self.scenario, n_envs, observe=observe, w_sync=w_sync, w_u=w_u, sync_error=sync_error)
        self.n_envs, self.n_robots = self.world.n_envs, self.scenario.n_robots
        self.normalize_actions = bool(normalize_actions)
        lim = np.float32(1.0 if self.normalize_actions else self.scenario.torque_limit)
        nj = self.scenario.n_joints
        self.robot_action_space = gymnasium.spaces.Box(-lim, lim, (nj,), np.float32)
        size = self.world.layout.agent_size
        self.robot_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.joint_action_space = gymnasium.spaces.Box(-lim, lim, (nj * self.n_robots,), np.float32)
        self.joint_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_what = f"{'two' if nj == 2 else nj} joint torques per robot, " + (
            "in [-1, 1] x torque_limit" if normalize_actions else "N m"
        )
        self._scale = self.scenario.torque_limit if self.normalize_actions else 1.0

    def reset(self, e: int, rng: np.random.Generator, options: dict | None = None) -> None:
        q0, dq0 = split_reset_options(options)
        self.world.reset_env(e, rng, q0=q0, dq0=dq0)

    def joint_to_robot(self, actions: np.ndarray) -> np.ndarray:
        return actions.reshape(self.n_envs, self.n_robots, -1)

    def step(self, actions: np.ndarray, active: np.ndarray) -> None:
        """Advance the ``active`` envs one control period; ``actions`` (N, l, n) already checked."""
        self.world.step(actions * self._scale if self.normalize_actions else actions, active)

    def robot_observations(self) -> np.ndarray:
        return self.world.obs.copy()

    def joint_observations(self) -> np.ndarray:
        return self.world.joint_observation()

    def robot_rewards(self) -> np.ndarray:
        rewards = delay_rewards(self.world.reward.copy(), self.world.t, self.reward_from)
        return charge_failures(rewards, self.world, self.failure_cost)

    def info_values(self) -> dict:
        w = self.world
        info = self.task_info()
        diverged = info.pop("diverged")
        return {**info, "applied_torque": w.applied.copy(), "saturated": w.saturated, "controller_on": w.reward_on,
                "diverged": diverged}  # fmt: skip


def check_num_envs(num_envs) -> int:
    """``num_envs`` of ``gymnasium.make_vec``, checked under that name (the world calls it ``n_envs``)."""
    if isinstance(num_envs, bool) or not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    return int(num_envs)


class BatchedVectorEnv(VectorEnv):
    """A Gymnasium ``VectorEnv`` over a core (``NEXT_STEP`` autoreset); subclasses build the core."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, core):
        self.core = core
        self.num_envs = core.n_envs
        self.scenario = core.scenario
        self.single_observation_space = core.joint_observation_space
        self.single_action_space = core.joint_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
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
        rewards[again] = 0.0
        self._autoreset = terminated | truncated
        return core.joint_observations(), rewards, terminated, truncated, info_dict(core.info_values())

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
    w_sync=1.0, w_u=0.01, normalize_actions=False, **overrides)``.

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
        super().__init__(TorqueCore(scenario, check_num_envs(num_envs), **kwargs))
