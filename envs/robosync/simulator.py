"""One environment of the batched world seen on its own: the ``(l, ...)`` arrays of one episode.

The single envs (PettingZoo, Gymnasium) are the ``n_envs = 1`` case of ``envs.robosync.world``;
this view gives them, the rollout recorder, the renderer and the privileged oracle the arrays of
env ``e`` without copying the physics. It knows nothing of agents.
"""

from __future__ import annotations

import numpy as np

from envs.robosync.plant import switched_on
from envs.robosync.scenario import Scenario
from envs.robosync.world import World, check_initial_state  # noqa: F401 - check_initial_state re-exported


class _EnvRow:
    """A read-only attribute of a :class:`Simulator`: env ``e``'s entry of the world's ``name``."""

    def __init__(self, name: str, doc: str):
        self.name, self.__doc__ = name, doc

    def __set_name__(self, owner, attribute: str) -> None:
        self.attribute = attribute

    def __get__(self, sim, owner=None):
        return self if sim is None else getattr(sim.world, self.name)[sim.e]

    def __set__(self, sim, value):
        raise AttributeError(f"Simulator.{self.attribute} is read-only (a view of World.{self.name})")


class Simulator:
    """Env ``e`` of a :class:`World` (its own one-env world by default).

    Arrays (``n`` joints per robot): ``x`` (l, 2 n) = ``[q, dq]``; torques (l, n). ``t`` is the time of ``x``.
    """

    def __init__(self, scenario: Scenario, world: World | None = None, e: int = 0):
        self.n = scenario.n_robots
        self.n_joints = scenario.n_joints
        self.world = World(scenario) if world is None else world
        self.e = e

    @property
    def scenario(self) -> Scenario:
        return self.world.scenario

    def reset(self, rng: np.random.Generator, q0=None, dq0=None) -> None:
        """Draw an episode from ``rng`` (which also drives the sensor noise) and set the state."""
        self.world.reset_env(self.e, rng, q0=q0, dq0=dq0)

    def step(self, command: np.ndarray) -> None:
        """Apply ``command`` (l, n) [N m] for one control period (zero before t_on, clipped to the
        torque limit, plus the perturbations), then measure. Divergence sets ``diverged`` and
        leaves the last finite state."""
        w = self.world
        full = np.zeros((w.n_envs, self.n, self.n_joints))
        full[self.e] = command
        active = np.zeros(w.n_envs, dtype=bool)
        active[self.e] = True
        w.step(full, active)

    # --- the arrays of env e ------------------------------------------------------------------
    episode = _EnvRow("episodes", "the episode drawn at the last reset (``envs.robosync.episode.Episode``)")
    rng = _EnvRow("rngs", "the generator of the last reset, which keeps driving the sensor noise")
    x = _EnvRow("x", "(l, 2 n) true state ``[q, dq]``")
    applied = _EnvRow("applied", "(l, n) motor torque of the last step, after the gate and the limit [N m]")
    perturbation = _EnvRow("perturbation", "(l, n) external torque of the last step [N m]")
    measured = _EnvRow("measured", "(l, n) the last measurement of q [rad]")
    saturated = _EnvRow("saturated", "(l,) whether a joint was at the torque limit in the last step")
    ref = _EnvRow("ref", "(3, n) y_d, dy_d, ddy_d at ``t``")

    @property
    def step_count(self) -> int:
        return int(self.world.flags[self.e, 0])

    @property
    def t(self) -> float:
        return self.step_count * self.scenario.control_dt

    @property
    def diverged(self) -> bool:
        return bool(self.world.diverged[self.e])

    @property
    def truncated(self) -> bool:
        return self.step_count >= self.scenario.n_steps

    @property
    def controller_on(self) -> bool:
        """Whether a command issued now is applied (t >= t_on)."""
        return bool(switched_on(self.step_count, self.scenario.control_dt, self.scenario.t_on))

    @property
    def robots(self) -> list:
        """The true robots in force (they follow the parameter changes)."""
        return self.world.robots[self.e][self.world.segment_of(self.e)]

    @property
    def table(self) -> np.ndarray:
        """The true parameter table in force (it follows the parameter changes): ``(l, N_PARAMS)`` rows of the
        2-link kernel for ``ArmParams`` robots, ``(l, n, LINK_COLS)`` link tables for ``ChainParams``."""
        w = self.world
        return (w.links if w.chain else w.tables)[self.e, w.segment_of(self.e)]

    def external_torque(self, t: float) -> np.ndarray:
        """Sum of the perturbation torques (l, n) at time ``t``."""
        return self.world.external_torque(self.e, t)
