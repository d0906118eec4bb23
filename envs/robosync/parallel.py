"""The PettingZoo parallel environment: one agent per robot."""

from __future__ import annotations

import functools

import gymnasium
import numba
import numpy as np
from numba.core import types
from pettingzoo import ParallelEnv

from envs.robosync.core import resolve_scenario
from envs.robosync.layout import agent_names, read_observations  # noqa: F401 - re-exported
from envs.robosync.render import RENDER_FPS, RENDER_MODES, Renderer
from envs.robosync.task import W_SYNC, W_U, SyncTask, TaskViews
from envs.robosync.world import FLOAT32, FLOAT64


def stack_in_order(actions, agents: list[str], stacked: tuple[int, ...]) -> np.ndarray | None:
    """The usual actions stacked with the fewest checks: a dict of one entry per live agent, in the
    order of ``agents``, that stacks to float32 or float64 of exactly ``stacked`` (``(len(agents), *shape)``);
    None for anything else, which :func:`stack_actions` then checks and names (0.5 us of a step
    sooner than it). Finiteness is the caller's check (the one-env kernel's)."""
    if type(actions) is not dict or list(actions) != agents:
        return None
    try:
        arr = np.array(list(actions.values()))
    except (TypeError, ValueError):
        return None
    dtype = arr.dtype
    return arr if arr.shape == stacked and (dtype is FLOAT32 or dtype is FLOAT64) else None


def _no_fingerprint(value):
    raise NotImplementedError("this numba has no compute_fingerprint")


try:  # numba's fingerprint of a value's type (a few bytes per array: dimensions, layout, writeable, dtype), in C
    from numba._dispatcher import compute_fingerprint
except ImportError:  # pragma: no cover - a numba without it: NumPy's stacking, as before
    compute_fingerprint = _no_fingerprint

ROW_KINDS = 8
"""fingerprints of action tuples a :class:`RowStacker` learns, at most (the usual: one or two)"""
ROW_DTYPES = {types.float32: FLOAT32, types.float64: FLOAT64}


@numba.njit(cache=True)
def copy_rows(rows, out):
    """``out[i] = rows[i]`` for a tuple of 1-D arrays, one per robot; False (``out`` partly written) where a
    row's length is not ``out.shape[1]``."""
    n = out.shape[1]
    for i in range(out.shape[0]):
        row = rows[i]
        if row.shape[0] != n:
            return False
        for k in range(n):
            out[i, k] = row[k]
    return True


class RowStacker:
    """:func:`stack_in_order` with a compiled copy for the usual actions, a dict of one 1-D float32 or float64
    array per live agent in the order of ``agents``: the same array (the same bits, float32 kept), in a buffer
    of the stacker's own that its next call overwrites. numba's fingerprint of the tuple of values picks the
    copy (:func:`copy_rows`) compiled for their type, learned at the first call with each fingerprint (at most
    :data:`ROW_KINDS`); anything else (other or mixed dtypes, lists) goes to :func:`stack_in_order`. 16 robots'
    rows in about two thirds of the time of NumPy's stacking, which converts each array on its own
    (``docs/benchmarks.md``)."""

    def __init__(self, agents: list[str], stacked: tuple[int, ...]):
        self.agents, self.stacked = list(agents), tuple(stacked)
        self._copies: dict = {}  # fingerprint -> (compiled copy, buffer), or None: declined

    def __call__(self, actions) -> np.ndarray | None:
        if type(actions) is not dict or list(actions) != self.agents:
            return None
        rows = tuple(actions.values())
        try:
            key = compute_fingerprint(rows)
        except NotImplementedError:  # no fingerprint for strings, objects, float16
            return stack_in_order(actions, self.agents, self.stacked)
        found = self._copies.get(key, False)
        if found is False:
            found = self._learn(key, rows)
        if found is None:
            return stack_in_order(actions, self.agents, self.stacked)
        copy, out = found
        return out if copy(rows, out) else None

    def _learn(self, key: bytes, rows: tuple):
        """The compiled copy and buffer for the type of ``rows`` (remembered under its fingerprint ``key``), or
        None (remembered too) where that is not one float dtype's 1-D arrays, one per robot."""
        if len(self._copies) >= ROW_KINDS:
            return None
        try:
            kind = numba.typeof(rows)
        except ValueError:
            kind = None
        row = getattr(kind, "dtype", None)
        found = None
        if (isinstance(kind, types.UniTuple) and kind.count == self.stacked[0] and isinstance(row, types.Array)
                and row.ndim == 1 and row.dtype in ROW_DTYPES):  # fmt: skip
            out = np.empty(self.stacked, ROW_DTYPES[row.dtype])
            found = copy_rows.compile((kind, numba.typeof(out))), out
        self._copies[key] = found
        return found

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_copies": {}}  # compiled entry points do not pickle: learned again


def stack_actions(actions: dict, agents: list[str], shape: tuple[int, ...], agent_set=None, check_finite: bool = True,
                  what: str = "joint torques [N m]", keep_float32: bool = False) -> np.ndarray:  # fmt: skip
    """Validate a dict of per-agent actions and stack it into ``(len(agents), *shape)`` float64 (with
    ``keep_float32``, float32 actions stay float32: the world's step casts them exactly, 1.5 us sooner).

    Raises ValueError naming the agent and the expected shape for a missing or unknown agent, a
    wrong shape or a non-finite value; nothing is applied when it raises. ``agent_set``: the set of
    ``agents``, if the caller keeps one; ``check_finite=False`` leaves the NaN/inf check to a caller
    that does it where it is cheaper (then :func:`explain_actions` names the culprit)."""
    if not isinstance(actions, dict):
        raise ValueError(f"actions must be a dict {{agent: array of shape {shape}}}, got {type(actions).__name__}")
    if list(actions) == agents:  # the usual order: no look-ups
        values = list(actions.values())
    elif actions.keys() == (set(agents) if agent_set is None else agent_set):
        values = [actions[a] for a in agents]
    else:
        missing = [a for a in agents if a not in actions]
        unknown = [a for a in actions if a not in agents]
        raise ValueError(
            f"actions must have exactly one entry per live agent {agents}, each of shape {shape}; "
            f"missing {missing}, unknown {unknown}"
        )
    try:
        arr = np.array(values)  # then one cast, if any: less than converting each row on the way in
        if arr.dtype is not FLOAT64 and not (keep_float32 and arr.dtype is FLOAT32):
            arr = arr.astype(np.float64) if arr.dtype.kind in "biuf" else None
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (len(agents), *shape) or (check_finite and not np.isfinite(arr).all()):
        explain_actions(actions, agents, shape, what)
    return arr


def explain_actions(
    actions: dict, agents: list[str], shape: tuple[int, ...], what: str = "joint torques [N m]"
) -> None:
    """Raise the ValueError that names the first agent whose action has the wrong shape, is not
    numbers or is not finite."""
    for a in agents:
        v = np.asarray(actions[a])
        if v.shape != shape:
            raise ValueError(f"action of {a} must have shape {shape} ({what}), got shape {v.shape}")
        try:
            finite = bool(np.all(np.isfinite(v.astype(np.float64))))
        except (TypeError, ValueError):
            raise ValueError(f"action of {a} must be numbers ({what}), shape {shape}, got {v.tolist()}") from None
        if not finite:
            raise ValueError(f"action of {a} must be finite, shape {shape}, got {v.tolist()}")


class AgentSpaces:
    """What the PettingZoo envs share: one observation and one action space for every agent (the same
    objects on every call, as PettingZoo requires), the agent-name check and the seeded generator.
    A subclass sets ``possible_agents``, ``_index`` (agent -> robot), ``_obs_space`` and ``_action_space``."""

    def observation_space(self, agent):
        self._check_agent(agent)
        return self._obs_space

    def action_space(self, agent):
        self._check_agent(agent)
        return self._action_space

    def _check_agent(self, agent) -> None:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}; agents: {self.possible_agents}")

    def _seed(self, seed) -> None:
        """A new generator from ``seed``; ``None`` keeps the current one (the episode after goes on from it)."""
        if seed is not None:
            self._np_random = np.random.default_rng(seed)


class RoboSyncParallelEnv(TaskViews, AgentSpaces, ParallelEnv):
    """
    ## Description

    ``l`` coupled robot arms (paper: "Robust Synchronization of a Class of Robot
    Manipulators") must follow a desired trajectory ``y_d(t)`` and stay synchronized with each
    other, observed through their joint positions only. Each robot is an agent ``robot_i``.
    The physics is the paper's eqs. (1), (2) with its M, C, g (2-DOF arms; planar n-link arms
    through ``envs.robosync.chain``), integrated with RK4 at ``physics_dt`` (0.25 ms) under a
    zero-order-hold torque held for ``control_dt`` (1 ms). The tables below are for the paper's
    2-DOF arms; with ``n`` joints per arm (``Scenario.n_joints``) every "2" is ``n``.

    ## Action Space

    ``Box(-torque_limit, torque_limit, (2,), float32)`` per agent; larger commands saturate
    (reported in ``infos[a]["saturated"]``). Before ``t_on`` the applied torque is zero.

    | index | action | unit |
    |---|---|---|
    | 0 | torque on joint 1 | N m |
    | 1 | torque on joint 2 | N m |

    ## Observation Space

    ``Box(-inf, inf, (2 l + 6,), float32)`` per agent (``n (l + 3)`` for n joints; paper A.1: positions only):

    | index | observation | unit |
    |---|---|---|
    | 0-1 | own measured q (noise and encoder quantization applied) | rad |
    | 2-3 | y_d | rad |
    | 4-5 | dy_d | rad/s |
    | 6-7 | ddy_d | rad/s^2 |
    | 8 + 2k, 9 + 2k | measured q of robot (i + 1 + k) mod l, k = 0 .. l - 2 | rad |

    With ``observe="full_state"`` (privileged) ``2 l`` entries follow: the true dq of robot i,
    then of robots i + 1, i + 2, ... [rad/s]. ``state()`` is the true ``(l, 4)`` float64
    ``[q1, q2, dq1, dq2]``.

    ## Rewards

    Per robot per step: ``-dt (|q_i - y_d|^2 + w_sync sum_j K_ij |q_i - q_j|^2 / sum_j K_ij +
    w_u |tau_i / torque_limit|^2)``, true positions, applied torque, zero before ``t_on``;
    ``w_sync = 1``, ``w_u = 0.01`` by default. ``infos[a]`` holds the terms: ``t``,
    ``tracking_error``, ``sync_error`` [rad], ``applied_torque`` [N m], ``saturated``,
    ``controller_on``, ``diverged``.

    ## Starting State

    ``q0, dq0 ~ U(-1, 1)`` per joint from the seed (``Scenario.initial_state``);
    ``reset(options={"q0": (l, 2), "dq0": (l, 2)})`` overrides them.

    ## Episode End

    Truncation of every agent at ``duration``. Termination of every agent, with
    ``infos[a]["diverged"] = True``, when the state becomes non-finite or a joint exceeds
    100 rad/s (``DIVERGENCE_SPEED``).

    ## Arguments

    ``parallel_env(scenario="paper", render_mode=None, observe="position", w_sync=1.0,
    w_u=0.01, **overrides)``: a preset name (``Scenario.preset``) or a ``Scenario``; overrides
    are Scenario fields (``duration=2.0``, ``torque_limit=10.0``, ...).

    >>> from envs import robosync_v0
    >>> env = robosync_v0.parallel_env("nominal", duration=0.01)
    >>> obs, infos = env.reset(seed=0)
    >>> env.agents, obs["robot_0"].shape
    (['robot_0', 'robot_1', 'robot_2', 'robot_3'], (14,))
    >>> obs["robot_0"][:2]
    array([ 0.27392337, -0.46042657], dtype=float32)

    ## Version History

    * v0: initial release (suite v0 presets); arms of any number of joints (suite v1) added
      without changing the 2-DOF behaviour.

    ## References

    "Robust Synchronization of a Class of Robot Manipulators" (the paper: eqs. 1, 2, 6, 13-15);
    ``docs/`` in the repository (parameters, presets, protocol, API).
    """

    metadata = {"name": "robosync_v0", "render_modes": list(RENDER_MODES), "render_fps": RENDER_FPS,
                "is_parallelizable": True}  # fmt: skip

    def __init__(self, scenario="paper", render_mode=None, observe="position", w_sync=W_SYNC, w_u=W_U, **overrides):
        self._renderer = Renderer(render_mode)
        self.task = SyncTask(resolve_scenario(scenario, overrides), observe=observe, w_sync=w_sync, w_u=w_u)
        self.render_mode = render_mode
        self.possible_agents = agent_names(self.scenario.n_robots)
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        lim = np.float32(self.scenario.torque_limit)
        self._action_shape = (self.scenario.n_joints,)
        self._stacked = (self.scenario.n_robots, *self._action_shape)
        self._action_space = gymnasium.spaces.Box(-lim, lim, self._action_shape, np.float32)
        self._obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.task.obs_size,), np.float32)
        self._np_random = np.random.default_rng()
        self._agent_set = set(self.possible_agents)
        self._stack = RowStacker(self.possible_agents, self._stacked)
        # every possible agent is live until the episode ends; copying a dict costs less than building it
        self._all = {flag: dict.fromkeys(self.possible_agents, flag) for flag in (False, True)}

    def reset(self, seed=None, options=None):
        self._seed(seed)
        self.task.reset(self._np_random, options)
        self.agents = list(self.possible_agents)
        obs, _, infos, _, _ = self.task.outputs(self.agents)
        return obs, infos

    def step(self, actions):
        agents = self.agents
        if not agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        torque = self._stack(actions)
        if torque is None:
            torque = stack_actions(actions, agents, self._action_shape, self._agent_set, check_finite=False,
                                   keep_float32=True)  # fmt: skip
        task = self.task
        if not task.world.step_one(torque):  # task.step, one call less
            explain_actions(actions, agents, self._action_shape)
        obs, rewards, infos, diverged, truncated = task.outputs(agents)
        terminations, truncations = self._all[diverged].copy(), self._all[truncated and not diverged].copy()
        if diverged or truncated:
            self.agents = []
        if self.render_mode == "human" and task.sim.step_count % self._human_every == 0:
            self.render()
        return obs, rewards, terminations, truncations, infos

    @functools.cached_property
    def _human_every(self) -> int:
        return max(1, round(1.0 / (RENDER_FPS * self.scenario.control_dt)))
