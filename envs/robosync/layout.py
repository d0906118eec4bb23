"""The observation layouts, written once: every reader (kernels, envs, controllers, learned policies)
asks these objects where a quantity lives instead of counting indices itself.

Per-agent torque observation (paper A.1, positions only) of robot ``i`` among ``l``::

    [ q_i measured (2) | y_d (2) | dy_d (2) | ddy_d (2) | q_{i+1}, ..., q_{i+l-1} measured (2 each) ]

then, with ``observe="full_state"`` (privileged), the true dq of robots i, i+1, ... (2 each).
The joint (Gymnasium, one agent) observation is every robot's measured q in robot order, then
``y_d, dy_d, ddy_d``, then (full_state) every robot's true dq.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OBSERVE_MODES = ("position", "full_state")
OWN_Q, Y_D, DY_D, DDY_D, OTHERS = 0, 2, 4, 6, 8
"""where each block of the per-agent observation starts (2 numbers each; OTHERS: 2 per other robot).
Compiled kernels read these constants; Python readers use the slices of :class:`ObsLayout`."""


@dataclass(frozen=True)
class ObsLayout:
    """Where each quantity sits in the per-agent and the joint observations of ``n_robots`` robots."""

    n_robots: int
    full_state: bool = False

    # --- per-agent observation ----------------------------------------------------------------
    own_q = slice(OWN_Q, OWN_Q + 2)
    """own measured q [rad]"""
    y_d = slice(Y_D, Y_D + 2)
    """desired output [rad]"""
    dy_d = slice(DY_D, DY_D + 2)
    """its derivative [rad/s]"""
    ddy_d = slice(DDY_D, DDY_D + 2)
    """its second derivative [rad/s^2]"""
    reference = slice(Y_D, DDY_D + 2)
    """y_d, dy_d, ddy_d as one block (reshape to (3, 2))"""
    OTHERS = OTHERS
    """first index of the other robots' measured q, in cyclic order i+1, i+2, ..."""

    @property
    def agent_size(self) -> int:
        return 2 * self.n_robots + 6 + (2 * self.n_robots if self.full_state else 0)

    def other_q(self, m: int) -> slice:
        """The measured q of robot ``(i + m) mod l`` (m = 1 .. l - 1) in robot i's observation."""
        if not 1 <= m < self.n_robots:
            raise ValueError(f"other robot offset m must lie in [1, {self.n_robots - 1}], got {m}")
        return slice(self.OTHERS + 2 * (m - 1), self.OTHERS + 2 * m)

    @property
    def velocities(self) -> slice:
        """full_state only: the true dq of robots i, i+1, ... [rad/s]."""
        start = 2 * self.n_robots + 6
        return slice(start, start + 2 * self.n_robots) if self.full_state else slice(start, start)

    # --- joint observation --------------------------------------------------------------------
    @property
    def joint_size(self) -> int:
        return self.agent_size

    def joint_q(self) -> slice:
        """Every robot's measured q, ``(l, 2)`` once reshaped."""
        return slice(0, 2 * self.n_robots)

    def joint_reference(self) -> slice:
        return slice(2 * self.n_robots, 2 * self.n_robots + 6)

    # --- readers ------------------------------------------------------------------------------
    def read(self, observations: dict, agents: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """What a controller reads from per-agent observations: measured positions ``(l, 2)`` of
        ``agents`` and the reference rows ``y_d, dy_d, ddy_d`` ``(3, 2)`` (shared by every agent)."""
        try:
            y = np.array([observations[a][self.own_q] for a in agents], dtype=np.float64)
        except KeyError as exc:
            raise ValueError(f"observations must hold every agent {agents}; missing {exc}") from None
        ref = np.asarray(observations[agents[0]][self.reference], dtype=np.float64).reshape(3, 2)
        return y, ref

    def read_joint(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured positions ``(l, 2)`` and the reference rows ``(3, 2)`` from a joint observation."""
        obs = np.asarray(obs, dtype=np.float64)
        return obs[self.joint_q()].reshape(self.n_robots, 2), obs[self.joint_reference()].reshape(3, 2)


def agent_names(n_robots: int) -> list[str]:
    """The agents of an env with ``n_robots`` robots: ``robot_0 ... robot_{l-1}``."""
    return [f"robot_{i}" for i in range(n_robots)]


def read_observations(observations: dict, agents: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """``ObsLayout(len(agents)).read(observations, agents)``: positions ``(l, 2)``, reference ``(3, 2)``."""
    return ObsLayout(len(agents)).read(observations, agents)
