"""A Gymnasium vector env over the JAX world: ``gymnasium.make_vec("envs:RoboSyncJax-v0", num_envs=N)``.

Spaces, rewards and the ``NEXT_STEP`` autoreset are those of ``RoboSync-v0``'s batched env
(``envs.robosync.vector``); one jitted call per step (the autoreset inside it). Episodes are drawn
from JAX keys (``envs.robosync.jax.world.reset``): env ``i`` reset with ``seed=s`` starts from
``jax.random.key(s + i)``, so its episode has the scenario's distributions but is not the numba
env's episode of that seed. Arrays come back as NumPy (the Gymnasium contract); JAX RL code that keeps
everything on the device calls the functional API (``envs.robosync.jax.world``) instead.
"""

from __future__ import annotations

import contextlib

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.robosync.jax import world as jw
from envs.robosync.vector import check_actions, check_num_envs, info_dict


def _seeded(seed, num_envs: int):
    if seed is None:
        return None
    if isinstance(seed, (int, np.integer)):
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"seed must be an int, None or a list of {num_envs} seeds, got {len(seeds)}")
    return seeds


def _autoreset_step(params, states, keys, actions, again):
    """Reset the envs in ``again`` (from ``keys``), step the others: the batched ``NEXT_STEP`` step."""
    fresh = jax.vmap(jw.reset, in_axes=(0, None))(keys, params)
    stepped, _, rewards, _ = jax.vmap(jw.step)(states, actions)
    pick = lambda a, b: jnp.where(again.reshape(-1, *([1] * (a.ndim - 1))), a, b)  # noqa: E731
    states = jax.tree.map(pick, fresh, stepped)
    return states, jax.vmap(jw.observation)(states), jnp.where(again, 0.0, rewards)


class RoboSyncJaxVectorEnv(VectorEnv):
    """
    ## Description

    ``num_envs`` copies of the ``RoboSync-v0`` task stepped by the JAX engine (``envs.robosync.jax``),
    one compiled call per control step; float32 by default, ``dtype="float64"`` in JAX's 64-bit mode
    (switched on around this env's own calls only).

    ## Arguments

    ``gymnasium.make_vec("envs:RoboSyncJax-v0", num_envs=N, scenario="paper", dtype="float32",
    observe="position", w_sync=1.0, w_u=0.01, normalize_actions=False, **overrides)``.

    >>> import gymnasium, numpy as np
    >>> envs = gymnasium.make_vec("envs:RoboSyncJax-v0", num_envs=3, scenario="nominal", duration=0.01)
    >>> obs, infos = envs.reset(seed=0)
    >>> obs.shape, envs.action_space.shape
    ((3, 14), (3, 8))
    >>> obs, rewards, terminated, truncated, infos = envs.step(np.zeros((3, 8), np.float32))
    >>> infos["t"].round(6)
    array([0.001, 0.001, 0.001])

    ## Version History

    * v0: initial release (the task of ``RoboSync-v0``).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, scenario="paper", dtype: str = "float32", normalize_actions: bool = False,
                 render_mode=None, max_episode_steps=None, **kwargs):  # fmt: skip
        if render_mode is not None:
            raise ValueError(
                "the JAX vector env does not render; render one env with gymnasium.make('envs:RoboSync-v0')"
            )
        self.num_envs = check_num_envs(num_envs)
        self.params = jw.make_params(scenario, dtype, **kwargs)
        self.scenario = sc = self.params.scenario
        self._x64 = dtype == "float64"
        self.normalize_actions = bool(normalize_actions)
        lim = np.float32(1.0 if normalize_actions else sc.torque_limit)
        self._scale = sc.torque_limit if normalize_actions else 1.0
        size = sc.n_joints * sc.n_robots
        self.single_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.params.obs_size,), np.float32)
        self.single_action_space = gymnasium.spaces.Box(-lim, lim, (size,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._what = f"{sc.n_joints} joint torques per robot, " + ("in [-1, 1] x torque_limit" if normalize_actions
                                                                  else "N m")  # fmt: skip
        self._step = jax.jit(_autoreset_step, static_argnums=0)
        self._reset = jax.jit(jax.vmap(jw.reset, in_axes=(0, None)), static_argnums=1)
        self._keys = None
        self.states = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def _precision(self):
        return jax.enable_x64(True) if self._x64 else contextlib.nullcontext()

    def reset(self, *, seed=None, options=None):
        """Reset every env: env ``i`` from ``jax.random.key(seed + i)`` (an int), ``seed[i]`` (a list), or the
        keys going on (None)."""
        super().reset(seed=seed)
        if options:
            gymnasium.logger.warn(f"ignoring reset options {sorted(options)}: the JAX env draws every episode")
        seeds = _seeded(seed, self.num_envs)
        with self._precision():
            if seeds is not None:
                self._keys = jnp.stack([jax.random.key(s) for s in seeds])
            elif self._keys is None:
                self._keys = jax.random.split(jax.random.key(np.random.SeedSequence().entropy % 2**31), self.num_envs)
            self._keys, draw = self._split(self._keys)
            self.states = self._reset(draw, self.params)
            self._autoreset[:] = False
            return np.asarray(jax.vmap(jw.observation)(self.states)), self._infos()

    @staticmethod
    def _split(keys):
        both = jax.vmap(jax.random.split)(keys)
        return both[:, 0], both[:, 1]

    def step(self, actions):
        if self.states is None:
            raise RuntimeError("step() called before reset()")
        arr = check_actions(actions, self.action_space.shape, self._what) * self._scale
        again = self._autoreset.copy()
        with self._precision():
            self._keys, draw = self._split(self._keys)
            self.states, obs, rewards = self._step(self.params, self.states, draw, jnp.asarray(arr), jnp.asarray(again))
            s = self.states
            terminated = np.asarray(s.diverged) & ~again
            truncated = (np.asarray(s.step) >= self.scenario.n_steps) & ~np.asarray(s.diverged) & ~again
            self._autoreset = terminated | truncated
            return np.asarray(obs), np.asarray(rewards, np.float64), terminated, truncated, self._infos()

    def _infos(self) -> dict:
        s = self.states
        return info_dict({"t": np.asarray(s.step) * self.scenario.control_dt, "tracking_error": np.asarray(s.tracking_error),
                          "sync_error": np.asarray(s.sync_error), "applied_torque": np.asarray(s.applied),
                          "saturated": np.asarray(s.saturated), "controller_on": np.asarray(s.reward_on),
                          "diverged": np.asarray(s.diverged)})  # fmt: skip

    def close_extras(self, **kwargs):
        pass
