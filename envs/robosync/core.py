"""The cores: one per task, the arrays of ``N`` envs of ``l`` robots that every adapter translates.

A core holds the batched world (``envs.robosync.world``), the scenario (once, in the world), the
per-robot and the joint (one agent per env) spaces, the reward window and the info schema
(:meth:`Core.info_values`). The adapters over it only translate: the Gymnasium vector env
(``envs.robosync.vector``), the single Gymnasium and PettingZoo envs (``envs.robosync.task.SyncTask``,
the one-env view), the stable-baselines3 slots (``baselines.sb3``). :class:`TorqueCore` commands
torques; ``agents.schedule.GainsCore`` schedules the reference controller's gains and
``agents.residual.ResidualCore`` adds a residual to its torque.
"""

from __future__ import annotations

import difflib

import gymnasium
import numpy as np

from envs.robosync.scenario import Scenario
from envs.robosync.task_kernels import W_SYNC, W_U
from envs.robosync.world import World

RESET_OPTIONS = ("q0", "dq0")


def resolve_scenario(scenario, overrides: dict) -> Scenario:
    """A Scenario from a preset name or a Scenario, with field overrides applied."""
    if isinstance(scenario, str):
        scenario = Scenario.preset(scenario)
    elif not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a preset name or a Scenario, got {scenario!r}")
    return scenario.with_overrides(**overrides)


def split_reset_options(options: dict | None) -> tuple:
    """``(q0, dq0)`` from reset options (None where not given).

    The options dict is shared down a stack of wrappers and the vector envs (``reset_mask``), and
    PettingZoo's API tests pass ``{"options": 1}`` only to check that ``reset`` takes an ``options``
    argument: a key that is not ours belongs to someone else and is ignored silently, as
    Gymnasium's own envs do. A near miss of ours (``"q_0"``, ``"Q0"``, ``"dq"``) is a typo, and warns.
    """
    if not options:
        return None, None
    for key in options:
        if key not in RESET_OPTIONS:
            near = difflib.get_close_matches(str(key).lower(), RESET_OPTIONS, n=1, cutoff=0.6)
            if near:
                gymnasium.logger.warn(f"ignoring reset option {key!r}: did you mean {near[0]!r}? "
                                      f"valid options: {', '.join(RESET_OPTIONS)}")  # fmt: skip
    return options.get("q0"), options.get("dq0")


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


class Core:
    """What every core shares: the scenario (held by its world, once), the reward window, the episode
    ends and the info schema of the task over its ``world``. A subclass builds itself with :meth:`_build`
    and names its own infos in :meth:`own_info`."""

    world: World

    def _build(self, scenario, overrides: dict, n_envs: int, *, observe: str = "position", w_sync: float = W_SYNC,
               w_u: float = W_U, reward_start: float = 0.0, failure_cost: float = 0.0,
               sync_error: str = "coupling") -> None:  # fmt: skip
        """The scenario (a preset name or a Scenario, with ``overrides``), its reward window and failure
        cost, and the world of ``n_envs`` envs that holds it."""
        scenario = resolve_scenario(scenario, overrides)
        self.reward_from = check_reward_start(reward_start, scenario)
        self.failure_cost = float(failure_cost)
        self.world = World(scenario, n_envs, observe=observe, w_sync=w_sync, w_u=w_u, sync_error=sync_error)
        self.n_envs, self.n_robots = self.world.n_envs, scenario.n_robots

    @property
    def scenario(self) -> Scenario:
        return self.world.scenario

    def terminated(self) -> np.ndarray:
        return self.world.diverged

    def truncated(self) -> np.ndarray:
        return self.world.truncated & ~self.world.diverged

    def own_info(self) -> dict:
        """The core's own infos (arrays over envs), between ``sync_error`` and ``diverged``."""
        raise NotImplementedError

    def info_values(self) -> dict:
        """The infos of every env, arrays over envs, in the schema's order: ``t``, ``tracking_error``,
        ``sync_error`` (N, l), the core's own (:meth:`own_info`), ``diverged``. Every adapter reads these
        (the vector envs as they are, the single envs env 0's, the PettingZoo env robot i's)."""
        w = self.world
        return {"t": w.t, "tracking_error": w.tracking_error.copy(), "sync_error": w.sync_error.copy(),
                **self.own_info(), "diverged": w.diverged}  # fmt: skip


class TorqueCore(Core):
    """``N`` envs of the torque task: per robot an ``(n,)`` torque action (``n`` joints), the per-agent
    observation of the PettingZoo env; jointly ``(n l,)`` and the observation of ``RoboSync-v0``.

    ``normalize_actions=True`` takes actions in ``[-1, 1]`` (times ``torque_limit`` gives N m), the
    scale stable-baselines3 expects; the default is N m, as the PettingZoo env and the leaderboard."""

    def __init__(self, scenario, n_envs: int = 1, observe: str = "position", w_sync: float = W_SYNC,
                 w_u: float = W_U, normalize_actions: bool = False, reward_start: float = 0.0,
                 failure_cost: float = 0.0, sync_error: str = "coupling", **overrides):  # fmt: skip
        self._build(scenario, overrides, n_envs, observe=observe, w_sync=w_sync, w_u=w_u, reward_start=reward_start,
                    failure_cost=failure_cost, sync_error=sync_error)  # fmt: skip
        self.normalize_actions = bool(normalize_actions)
        lim = np.float32(1.0 if self.normalize_actions else self.scenario.torque_limit)
        nj = self.scenario.n_joints
        self.robot_action_space = gymnasium.spaces.Box(-lim, lim, (nj,), np.float32)
        size = self.world.layout.agent_size
        self.robot_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.joint_action_space = gymnasium.spaces.Box(-lim, lim, (nj * self.n_robots,), np.float32)
        joint_size = self.world.layout.joint_size
        self.joint_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (joint_size,), np.float32)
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

    def own_info(self) -> dict:
        w = self.world
        return {"applied_torque": w.applied.copy(), "saturated": w.saturated, "controller_on": w.reward_on}
