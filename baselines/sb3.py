"""stable-baselines3 with parameter sharing: every robot of every env is one slot of a ``VecEnv``.

``robot_vec_env("RoboSync-v0" | "RoboSyncGains-v0", num_envs, seed=0, **kwargs)`` has
``num_envs * l`` slots; slot ``e * l + i`` is robot ``i`` of env ``e``, with that robot's own
observation and action (the PettingZoo per-agent spaces), so one policy is shared by all robots.
An episode ends for all robots of an env at once: their ``infos`` carry ``terminal_observation``
and ``TimeLimit.truncated`` (truncated, not diverged) as SB3 expects, and the env is reset in the
same step from its own generator. ``seed(s)`` (which ``PPO(seed=...)`` calls) seeds env ``e``
with ``s + e`` at the next reset, so a seeded run is reproducible.

Torque mode takes actions in ``[-1, 1]`` (times the torque limit: SB3's Gaussian policies want a
normalized box); pass ``normalize_actions=False`` for N m. Gains mode is per robot (``(4,)`` each), and
so is the residual mode (``RoboSyncResidual-v0``: ``(n,)`` each for ``n`` joints, in ``[-1, 1]`` x ``residual_limit``).

>>> from baselines.sb3 import robot_vec_env
>>> venv = robot_vec_env("RoboSyncGains-v0", 2, scenario="nominal", duration=0.2)
>>> venv.num_envs, venv.observation_space.shape, venv.action_space.shape
(8, (18,), (4,))
"""

from __future__ import annotations

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from agents.history import StackedView
from agents.learned import TorqueView
from agents.residual import ResidualCore
from agents.schedule import GainsCore
from envs.robosync.vector import TorqueCore, check_actions

ENV_IDS = ("RoboSync-v0", "RoboSyncGains-v0", "RoboSyncResidual-v0")
"""``RoboSyncResidual-v0`` (``agents.residual``) exists as these slots only, not in Gymnasium's registry"""


def make_core(env_id: str, num_envs: int, **kwargs):
    """The batched core behind an env id (per-robot actions)."""
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; robot_vec_env supports {', '.join(ENV_IDS)}")
    if env_id == "RoboSync-v0":
        kwargs.setdefault("normalize_actions", True)
        return TorqueCore(kwargs.pop("scenario", "paper"), num_envs, **kwargs)
    if env_id == "RoboSyncResidual-v0":
        return ResidualCore(kwargs.pop("scenario", "paper"), num_envs, **kwargs)
    if kwargs.pop("per_robot", True) is not True:
        raise ValueError("robot_vec_env gives every robot its own slot: per_robot must be True")
    return GainsCore(kwargs.pop("scenario", "paper"), num_envs, per_robot=True, **kwargs)


class _Own:
    """The per-robot observation itself as a view (``reset``, ``view(obs, envs)``, ``size``), to be stacked."""

    def __init__(self, size: int):
        self.size = int(size)

    def reset(self, envs=slice(None)) -> None:
        pass

    def __call__(self, obs: np.ndarray, envs=None) -> np.ndarray:
        return obs if envs is None else obs[np.flatnonzero(envs)]


class SlotFeatures:
    """Slot observations of a fixed size from a per-robot view with memory: torque mode's
    ``agents.learned.TorqueView`` of feature set ``version``, or (``version`` 0) the core's own per-robot
    observation; ``history`` > 1 stacks the last ``history`` frames (``agents.history``), each ending with the
    slot's previous action where ``actions``."""

    def __init__(self, core, version: int = 1, history: int = 1, actions: bool = False):
        view = TorqueView(core.n_envs, core.scenario, version) if version else _Own(core.robot_observation_space.shape[0])
        n_actions = core.robot_action_space.shape[0] if actions else 0
        self.unit = 1.0 if getattr(core, "normalize_actions", True) else core.scenario.torque_limit  # N m: over the limit
        self.view = StackedView(view, core.n_envs, core.n_robots, history, n_actions)
        self.space = gymnasium.spaces.Box(-np.inf, np.inf, (self.view.size,), np.float32)

    def __call__(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        """Features of ``obs`` (N, l, width); envs in ``fresh`` just reset (their memory restarts)."""
        self.view.reset(fresh)
        return self.view(obs)

    def restart(self, obs: np.ndarray, envs: np.ndarray) -> np.ndarray:
        """Features ``(n, l, size)`` of the envs in the mask ``envs`` alone, which just reset; the others' memory stays."""
        self.view.reset(envs)
        return self.view(obs, envs)

    def acted(self, actions: np.ndarray) -> None:
        """The slots' actions ``(N, l, width)`` of this step, in [-1, 1] (torques over the limit), clipped to it:
        what the next frames hold."""
        self.view.acted(np.clip(np.asarray(actions, dtype=np.float64) / self.unit, -1.0, 1.0))


class RobotVecEnv(VecEnv):
    """A ``VecEnv`` of robot slots over a batched core (see the module docstring); ``features``
    (e.g. :class:`SlotFeatures`) turns the per-robot observations into the slots' ones."""

    render_mode = None

    def __init__(self, core, seed: int | None = 0, features=None):
        self.core = core
        self.features = features
        self.n_envs, self.l = core.n_envs, core.n_robots
        space = core.robot_observation_space if features is None else features.space
        super().__init__(self.n_envs * self.l, space, core.robot_action_space)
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
        return self._flat(self.core.robot_observations(), self._all)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        core = self.core
        shape = (self.num_envs, *core.robot_action_space.shape)
        arr = check_actions(self._actions, shape, core.action_what + " per robot slot")
        core.step(arr.reshape(self.n_envs, self.l, -1), self._all)
        if self.features is not None:
            self.features.acted(arr.reshape(self.n_envs, self.l, -1))
        per_robot = core.robot_observations()
        obs = self._flat(per_robot, ~self._all)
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
            per_robot[done_env] = core.robot_observations()[done_env]
            if self.features is None:
                obs = self._flat(per_robot, done_env)
            else:  # the features' memory restarts for the reset envs only
                obs[np.repeat(done_env, self.l)] = self.features.restart(per_robot, done_env).reshape(-1, obs.shape[1])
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

    def _flat(self, per_robot: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        if self.features is not None:
            per_robot = self.features(per_robot, fresh)
        return per_robot.reshape(self.num_envs, -1)


def robot_vec_env(env_id: str, num_envs: int, seed: int | None = 0, torque_features: int = 0, history: int = 1,
                  history_actions: bool = False, **kwargs) -> RobotVecEnv:  # fmt: skip
    """A parameter-sharing SB3 ``VecEnv`` of ``num_envs`` batched envs of ``env_id``, one slot per
    robot; ``kwargs`` go to the env (``scenario``, Scenario overrides, ``decision_dt``, ...).
    ``torque_features=1`` (or True) or ``2`` (torque mode): slots observe that feature set of
    ``agents.learned.TorqueView``, the same size whatever ``l``; 0: the per-agent observation.
    ``history=k`` (any env id): slots observe their last ``k`` observations, newest first (``agents.history``);
    ``history_actions``: each of them ends with the slot's action of the step before."""
    core = make_core(env_id, num_envs, **kwargs)
    if torque_features and env_id != "RoboSync-v0":
        raise ValueError("torque_features applies to RoboSync-v0 only")
    if int(history) < 1:
        raise ValueError(f"history is the number of frames a slot observes, >= 1; got {history!r}")
    own = torque_features or int(history) > 1 or history_actions
    features = SlotFeatures(core, int(torque_features), int(history), bool(history_actions)) if own else None
    return RobotVecEnv(core, seed=seed, features=features)


class MixtureVecEnv(VecEnv):
    """Several robot ``VecEnv`` s (e.g. one per scenario) side by side as one: their slots concatenated.
    They must share the slot observation and action spaces; ``reward_scales`` (one per part) weigh
    their rewards (e.g. by 1 / the reference's J^2, so every scenario counts as in a score of ratios).
    ``seed(s)`` seeds part ``k`` with ``part_seeds(s)[k]`` (default ``s + 1000 k``)."""

    render_mode = None

    def __init__(self, parts: list[VecEnv], reward_scales=None, part_seeds=None):
        if not parts:
            raise ValueError("a mixture needs at least one VecEnv")
        self.reward_scales = [1.0] * len(parts) if reward_scales is None else [float(x) for x in reward_scales]
        if len(self.reward_scales) != len(parts) or not all(np.isfinite(self.reward_scales)):
            raise ValueError(f"reward_scales must be one finite number per part, got {reward_scales!r}")
        first = parts[0]
        for p in parts[1:]:
            if p.observation_space != first.observation_space or p.action_space != first.action_space:
                raise ValueError("the parts of a mixture must share their slot observation and action spaces")
        self.parts = parts
        self.part_seeds = part_seeds or (lambda seed: [seed + 1000 * k for k in range(len(parts))])
        self._bounds = np.cumsum([0] + [p.num_envs for p in parts])
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)

    def seed(self, seed: int | None = None):
        for p, first in zip(self.parts, [None] * len(self.parts) if seed is None else self.part_seeds(seed)):
            p.seed(first)
        return [seed] * self.num_envs

    def reset(self) -> np.ndarray:
        return np.concatenate([p.reset() for p in self.parts])

    def step_async(self, actions: np.ndarray) -> None:
        for p, lo, hi in zip(self.parts, self._bounds[:-1], self._bounds[1:]):
            p.step_async(actions[lo:hi])

    def step_wait(self):
        outs = [p.step_wait() for p in self.parts]
        return (np.concatenate([o[0] for o in outs]),
                np.concatenate([o[1] * scale for o, scale in zip(outs, self.reward_scales)]),
                np.concatenate([o[2] for o in outs]), [i for o in outs for i in o[3]])  # fmt: skip

    def close(self) -> None:
        for p in self.parts:
            p.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self, attr_name, None)] * (self.num_envs if indices is None else len(list(indices)))

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        raise AttributeError(f"a mixture of batched envs has no per-slot method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * (self.num_envs if indices is None else len(list(indices)))
