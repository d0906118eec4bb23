"""The synchronization task of one environment: what its agents observe and are rewarded for.

A thin view over env 0 of a one-env ``World`` (``envs.robosync.world`` computes observations,
errors and rewards in the same kernel as the physics), shared by the PettingZoo and the
Gymnasium environments, which only translate between agent names (or one flat vector) and these
``(l, ...)`` arrays.
"""

from __future__ import annotations

from functools import cached_property

import gymnasium
import numpy as np

from envs.robosync.layout import OBSERVE_MODES  # noqa: F401 - re-exported
from envs.robosync.scenario import Scenario
from envs.robosync.simulator import Simulator
from envs.robosync.world import DIVERGED, REWARD_ON, STEP, W_SYNC, W_U, World  # noqa: F401 - W_SYNC, W_U re-exported

RESET_OPTIONS = ("q0", "dq0")


def resolve_scenario(scenario, overrides: dict) -> Scenario:
    """A Scenario from a preset name or a Scenario, with field overrides applied."""
    if isinstance(scenario, str):
        scenario = Scenario.preset(scenario)
    elif not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a preset name or a Scenario, got {scenario!r}")
    return scenario.with_overrides(**overrides)


def split_reset_options(options: dict | None) -> tuple:
    """``(q0, dq0)`` from reset options; unknown options are ignored with a warning, as Gymnasium
    envs do (PettingZoo's api tests pass ``{"options": 1}``)."""
    options = dict(options or {})
    q0, dq0 = options.pop("q0", None), options.pop("dq0", None)
    if options:
        gymnasium.logger.warn(f"ignoring unknown reset option(s) {sorted(options)}; valid options: q0, dq0")
    return q0, dq0


class SyncTask:
    """Observations, rewards and per-robot diagnostics of one environment (layout:
    ``envs.robosync.layout.ObsLayout``)."""

    def __init__(self, scenario: Scenario, observe: str = "position", w_sync: float = W_SYNC, w_u: float = W_U):
        self.world = World(scenario, 1, observe=observe, w_sync=w_sync, w_u=w_u)
        self.sim = Simulator(scenario, self.world)
        self.scenario = scenario
        self.observe = observe
        self.layout = self.world.layout
        self.n = scenario.n_robots
        self.obs_size = self.joint_obs_size = self.layout.agent_size
        self.n_steps = scenario.n_steps

    def reset(self, rng: np.random.Generator, options: dict | None = None) -> None:
        q0, dq0 = split_reset_options(options)
        self.sim.reset(rng, q0=q0, dq0=dq0)

    def step(self, torque: np.ndarray) -> bool:
        """One control period under ``torque`` (l, n) float64; False (nothing applied) if it is not finite."""
        return self.world.step_one(torque)

    @property
    def reward_on(self) -> bool:
        return bool(self.world.flags[0, REWARD_ON])

    def compute(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-agent observations ``(l, obs_size)`` float32, tracking and synchronization errors
        ``(l,)`` [rad] and rewards ``(l,)`` after the last step (or reset); copies."""
        w = self.world
        s, c = w.state[0], w.columns
        return w.obs[0].copy(), s[:, c.TRACK].copy(), s[:, c.SYNC].copy(), s[:, c.REWARD].copy()

    def joint_observation(self) -> np.ndarray:
        """``(n (l + 3),)`` float32: every robot's measured q, then y_d, dy_d, ddy_d (then true dq)."""
        return self.world.joint_observation()[0]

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
        fewest Python and array operations: observations (rows of one copy), rewards, info dicts (each
        ``applied_torque`` a row of one copy), whether the episode diverged and whether it reached
        ``duration``."""
        obs, terms, applied, flags = self._rows
        track, sync, reward, saturated = terms.tolist()
        f = flags.tolist()
        on, div = f[REWARD_ON] != 0, f[DIVERGED] != 0
        base = {"t": f[STEP] * self.scenario.control_dt, "tracking_error": 0.0, "sync_error": 0.0,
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
    and renderer (``self._renderer``): the true state, rendering and closing."""

    def state(self) -> np.ndarray:
        """The true ``(l, 2 n)`` float64 state ``[q, dq]`` per robot (``[q1, q2, dq1, dq2]`` for the paper's arms)."""
        return self.task.sim.x.copy()

    def render(self):
        return self._renderer.render(self.task.sim)

    def close(self):
        self._renderer.close()
