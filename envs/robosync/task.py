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
from envs.robosync.world import REWARD, REWARD_ON, SYNC, TRACK, W_SYNC, W_U, World  # noqa: F401 - re-exported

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

    def step(self, torque: np.ndarray) -> None:
        self.world.step(torque.reshape(1, self.n, 2))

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

    def infos(self, track: np.ndarray, sync: np.ndarray) -> list[dict]:
        sim = self.sim
        t, on, div = sim.t, self.reward_on, sim.diverged
        applied = sim.applied.copy()
        return [
            {"t": t, "tracking_error": e, "sync_error": s, "applied_torque": u, "saturated": sat,
             "controller_on": on, "diverged": div}
            for e, s, u, sat in zip(track.tolist(), sync.tolist(), applied, sim.saturated.tolist())
        ]  # fmt: skip
