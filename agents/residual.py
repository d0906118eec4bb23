"""Residual torques: a policy adds a bounded torque to the reference controller's, batched.

Per robot, every ``decision_dt`` the policy picks ``a`` in ``[-1, 1]^n`` (``n`` joints) and the residual
``a * residual_limit`` [N m] is held (action repeat) and added to the torque the paper's controller
commands at every control step; the observer is fed the total applied torque, so ``eta^`` does not
absorb the residual as a disturbance (``agents.loop.add_residual``). ``a = 0`` is the reference
controller bit for bit. :class:`ResidualCore` runs a whole decision period of ``N`` envs
(controller + residual + observer + plant) in one compiled call (``agents.loop.run``) for training;
:class:`ResidualPolicy` is the same controller acting through the PettingZoo env, one step at a time.

Per-robot observation (``RESIDUAL_OBS``, the same size whatever ``l``; what the controller has, never
the true state or the scenario's name). Rows 0-11 and 16-17 are those of the gains mode
(``agents.schedule.gain_observations``, which computes them):

| index | quantity | unit |
|---|---|---|
| 0-1 | ``y - y_d``: measured tracking error | rad |
| 2-3 | ``z2^ - dy_d``: estimated velocity error | rad/s |
| 4-5 | ``eta^`` | rad/s^2 |
| 6-7 | RMS innovation over the last decision period | rad |
| 8-9 | coupling-weighted disagreement of ``y`` | rad |
| 10-11 | the same for ``z2^`` | rad/s |
| 12-13 | the torque applied at the last control step / torque_limit (controller + residual, saturated) | - |
| 14-15 | the residual in force / residual_limit | - |
| 16 | fraction of the period's steps with a saturated joint | - |
| 17 | 1 once the controller is on (t >= t_on), else 0 | - |

The table is that of the paper's 2-joint arms. With ``n`` joints every two-row block has ``n`` rows
(:func:`residual_obs_size`: ``8 n + 2``; the applied torque from ``6 n``, the residual from ``7 n``),
and the observer's input term is the n-link chain's (``agents.loop.add_residual``).
"""

from __future__ import annotations

import gymnasium
import numpy as np

from agents import loop
from agents.actor import check_model_width
from agents.loop import ACC_REWARD, residual_step_one
from agents.reference import scenario_of
from agents.schedule import (
    GAIN_OBS,
    ControllerCore,
    ControllerPolicy,
    gain_obs_size,
    gain_observations,
)
from envs.robosync.core import charge_failures, delay_rewards
from envs.robosync.plant import switched_on
from envs.robosync.task_kernels import W_SYNC, W_U

RESIDUAL_OBS = GAIN_OBS
"""size of the per-robot residual-mode observation of the paper's 2-joint arms (the table above)"""
R_APPLIED, R_RESIDUAL = 12, 14
"""where the applied torque and the residual in force start in the observation of 2-joint arms"""


def residual_obs_size(n_joints: int = 2) -> int:
    """Size of the per-robot residual-mode observation of arms of ``n_joints`` joints (18 for 2)."""
    return gain_obs_size(n_joints, 2 * n_joints)


DEFAULT_RESIDUAL_LIMIT = 1.0
"""[N m]: the largest residual per joint (a = +-1)"""


def check_residual_limit(residual_limit: float, torque_limit: float) -> float:
    """``residual_limit`` as a float; ValueError unless it is finite, > 0 and at most ``torque_limit``."""
    if not (np.isfinite(residual_limit) and 0 < residual_limit <= torque_limit):
        raise ValueError(f"residual_limit must be a number of N m in (0, torque_limit = {torque_limit}], "
                         f"got {residual_limit!r}")  # fmt: skip
    return float(residual_limit)


def residual_torque(action, residual_limit: float, n_joints: int = 2) -> np.ndarray:
    """The residual [N m] of actions ``(..., n_joints)`` in ``[-1, 1]`` (clipped): ``a * residual_limit``.

    >>> residual_torque([[0.0, -2.0]], 0.5).tolist()
    [[0.0, -0.5]]
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape[-1:] != (n_joints,) or not np.all(np.isfinite(a)):
        raise ValueError(f"residual actions must be finite with a last axis of {n_joints} (joints), got shape "
                         f"{a.shape}")  # fmt: skip
    return np.clip(a, -1.0, 1.0) * residual_limit


def observe(obs, Kn, bank, period, applied, action, limit, out) -> None:
    """The per-robot observations (module docstring) of every env into ``out`` (N, l, residual_obs_size(n)):
    ``applied`` (N, l, n) [N m] the torque of the last control step, ``action`` (N, l, n) the residual
    action in force, ``limit`` the torque limit."""
    extra = np.concatenate([applied / limit, action], axis=-1)
    gain_observations(obs, Kn, bank.bundle, tuple(period), extra, out)


class ResidualCore(ControllerCore):
    """``N`` envs of the residual task: per robot an ``(n,)`` action in ``[-1, 1]`` (the residual over
    ``residual_limit``, ``n`` joints) and the ``residual_obs_size(n)`` observation; a step is one decision period."""

    INFO = "residual"

    def __init__(self, scenario, n_envs: int = 1, decision_dt: float = 0.01,
                 residual_limit: float = DEFAULT_RESIDUAL_LIMIT, w_sync: float = W_SYNC, w_u: float = W_U,
                 reward_start: float = 0.0, failure_cost: float = 0.0, sync_error: str = "coupling", **overrides):  # fmt: skip
        self._setup(scenario, overrides, n_envs, decision_dt, None, w_sync=w_sync, w_u=w_u, reward_start=reward_start,
                    failure_cost=failure_cost, sync_error=sync_error)  # fmt: skip
        N, l, nj = self.n_envs, self.n_robots, self.n_joints
        self.residual_limit = check_residual_limit(residual_limit, self.scenario.torque_limit)
        self.residual = np.zeros((N, l, nj))
        self.robs = np.zeros((N, l, residual_obs_size(nj)), dtype=np.float32)
        box = gymnasium.spaces.Box
        self.robot_action_space = box(-1.0, 1.0, (nj,), np.float32)
        self.robot_observation_space = box(-np.inf, np.inf, (residual_obs_size(nj),), np.float32)
        self.action_what = f"residual torques in [-1, 1] x residual_limit ({self.residual_limit} N m)"

    def reset(self, e: int, rng: np.random.Generator, options: dict | None = None) -> None:
        self._reset_episode(e, rng, options)
        self.residual[e] = 0.0
        self.period.clear(e)
        self._observe()

    def step(self, actions: np.ndarray, active: np.ndarray) -> None:
        """One decision period for the ``active`` envs; ``actions`` (N, l, n) already checked."""
        active = active & ~self.world.done
        idx = np.flatnonzero(active)
        if len(idx):
            self.action[idx] = np.clip(actions[idx], -1.0, 1.0)
            self.residual[idx] = residual_torque(actions[idx], self.residual_limit, self.n_joints)
        self.period.clear(idx)
        left = np.where(active, self.steps_per_decision, 0).astype(np.int64)
        loop.run(self.world, self.bank, left, self.period, self._unrecorded, residual=self.residual)
        self._observe()

    def _observe(self) -> None:
        w = self.world
        observe(w.obs, w.Kn, self.bank, self.period, w.applied, self.action, self.scenario.torque_limit, self.robs)

    def robot_observations(self) -> np.ndarray:
        return self.robs.copy()

    def robot_rewards(self) -> np.ndarray:
        """Per robot: its reward summed over the period (zero for periods ending before ``reward_start``)."""
        rewards = delay_rewards(self.period.robot[:, :, ACC_REWARD].copy(), self.world.t, self.reward_from)
        return charge_failures(rewards, self.world, self.failure_cost)


class ResidualPolicy(ControllerPolicy):
    """Every robot's reference controller plus the shared residual policy ``model`` (``predict`` on the
    normalized observations of all robots), acting through the PettingZoo env as :class:`ResidualCore`
    trains it: the same observation kernel, the same controller step (``agents.loop.scheduled_step``)."""

    def __init__(self, env, model, normalizer=None, decision_dt: float = 0.01,
                 residual_limit: float = DEFAULT_RESIDUAL_LIMIT):  # fmt: skip
        scenario = scenario_of(env)
        check_model_width(model, residual_obs_size, scenario, "this residual model")
        self.limit, self.dt, self.t_on = scenario.torque_limit, scenario.control_dt, scenario.t_on
        self.residual_limit = check_residual_limit(residual_limit, self.limit)
        nj = scenario.nominal.n_links
        self._setup(scenario, model, normalizer, decision_dt, nj)
        self.residual = np.zeros((self.n, nj))
        self.applied = np.zeros((1, self.n, nj))
        self.robs = np.zeros((1, self.n, residual_obs_size(nj)), dtype=np.float32)
        self.reset()

    def reset(self, seed=None) -> None:
        """Forget the episode (deterministic: ``seed`` is not used)."""
        super().reset()
        self.residual[:] = 0.0
        self.applied[:] = 0.0

    def act(self, observations: dict) -> dict:
        obs = np.stack([observations[a] for a in self.agents])
        if self.steps % self.steps_per_decision == 0:
            observe(obs[None], self.Kn, self.bank, self.period, self.applied, self.action, self.limit, self.robs)
            action, _ = self.model.predict(self.normalize(self.robs[0]), deterministic=True)
            action = np.asarray(action, dtype=np.float64).reshape(self.n, self.n_joints)
            self.action[0] = np.clip(action, -1.0, 1.0)
            self.residual[:] = residual_torque(action, self.residual_limit, self.n_joints)
            self.period.clear()
        residual_step_one(obs, self._y, self._r, self.bank.bundle, tuple(self.period), self.residual, self._tau)
        on = switched_on(self.steps, self.dt, self.t_on)
        self.applied[0] = np.clip(self._tau, -self.limit, self.limit) if on else 0.0
        self.steps += 1
        return dict(zip(self.agents, self._tau.astype(np.float32)))
