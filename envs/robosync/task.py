"""The synchronization task of one environment: what its agents observe and are rewarded for.

A thin view over env 0 of a one-env ``World`` (``envs.robosync.world`` computes observations,
errors and rewards in the same kernel as the physics), shared by the PettingZoo and the
Gymnasium environments, which only translate between agent names (or one flat vector) and these
``(l, ...)`` arrays.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from envs.robosync.layout import OBSERVE_MODES  # noqa: F401 - re-exported
from envs.robosync.scenario import Scenario
from envs.robosync.simulator import Simulator
from envs.robosync.world import (  # noqa: F401 - W_SYNC, W_U re-exported
    APPLIED,
    DIVERGED,
    REWARD,
    REWARD_ON,
    SATURATED,
    STEP,
    SYNC,
    TRACK,
    W_SYNC,
    W_U,
    World,
)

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

    def reset(self, rng: np.random.Generator, options: dict | None = None) -> None:
        q0, dq0 = split_reset_options(options)
        self.sim.reset(rng, q0=q0, dq0=dq0)

    def step(self, torque: np.ndarray) -> bool:
        """One control period under ``torque`` (l, 2) float64; False (nothing applied) if it is not finite."""
        return self.world.step_one(torque)

    @property
    def reward_on(self) -> bool:
        return bool(self.world.flags[0, REWARD_ON])

    def compute(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-agent observations ``(l, obs_size)`` float32, tracking and synchronization errors
        ``(l,)`` [rad] and rewards ``(l,)`` after the last step (or reset); copies."""
        w = self.world
        s = w.state[0]
        return w.obs[0].copy(), s[:, TRACK].copy(), s[:, SYNC].copy(), s[:, REWARD].copy()

    def joint_observation(self) -> np.ndarray:
        """``(2 l + 6,)`` float32: every robot's measured q, then y_d, dy_d, ddy_d (then true dq)."""
        return self.world.joint_observation()[0]

    def infos(self) -> list[dict]:
        """Per-robot info dicts (``t``, ``tracking_error``, ``sync_error``, ``applied_torque``,
        ``saturated``, ``controller_on``, ``diverged``) after the last step (or reset)."""
        return self.outputs()[2]

    def outputs(self) -> tuple[np.ndarray, list, list[dict]]:
        """What a step hands the agents, with the fewest array calls: observations ``(l, obs_size)``
        (a copy), rewards (a list over robots) and the info dicts."""
        w = self.world
        s = w.state[0]
        track, sync, reward, saturated = s[:, TRACK : SATURATED + 1].T.tolist()
        f = w.flags[0].tolist()
        t, on, div = f[STEP] * self.scenario.control_dt, f[REWARD_ON] != 0, f[DIVERGED] != 0
        infos = [
            {"t": t, "tracking_error": e, "sync_error": y, "applied_torque": u, "saturated": sat != 0.0,
             "controller_on": on, "diverged": div}
            for e, y, u, sat in zip(track, sync, list(s[:, APPLIED : APPLIED + 2].copy()), saturated)
        ]  # fmt: skip
        return w.obs[0].copy(), reward, infos
