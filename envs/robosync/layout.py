"""The observation layouts, written once: every reader (kernels, envs, controllers, learned policies)
asks these objects where a quantity lives instead of counting indices itself.

Per-agent torque observation (paper A.1, positions only) of robot ``i`` among ``l``, ``n`` joints each::

    [ q_i measured (n) | y_d (n) | dy_d (n) | ddy_d (n) | q_{i+1}, ..., q_{i+l-1} measured (n each) ]

then, with ``observe="full_state"`` (privileged), the true dq of robots i, i+1, ... (n each).
The joint (Gymnasium, one agent) observation is every robot's measured q in robot order, then
``y_d, dy_d, ddy_d``, then (full_state) every robot's true dq. The paper's arms have ``n = 2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

OBSERVE_MODES = ("position", "full_state")


@numba.njit(cache=True)
def obs_offsets(n_joints):
    """Where each block of the per-agent observation starts for ``n_joints`` joints: ``(own q, y_d,
    dy_d, ddy_d, other robots' q)`` (``n_joints`` numbers each; the others' q: ``n_joints`` per robot).
    Compiled kernels call it; Python readers use the slices of :class:`ObsLayout`."""
    n = n_joints
    return 0, n, 2 * n, 3 * n, 4 * n


OWN_Q, Y_D, DY_D, DDY_D, OTHERS = obs_offsets(2)
"""the offsets of the paper's 2-joint arms, for the gains observation (``agents.schedule``), which is
defined for them only"""


class _Block:
    """A per-agent block (``index`` into :func:`obs_offsets`) as a slice: of the layout's ``n_joints`` on
    an instance, of the paper's 2 joints on the class itself (``ObsLayout.own_q``)."""

    def __init__(self, index: int, doc: str):
        self.index, self.__doc__ = index, doc

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, layout, owner=None) -> slice:
        n = 2 if layout is None else layout.n_joints
        start = obs_offsets(n)[self.index]
        block = slice(start, start + n)
        if layout is not None:  # once per layout: a controller reads it every step (a frozen dataclass: no setattr)
            layout.__dict__[self.name] = block
        return block


@dataclass(frozen=True)
class ObsLayout:
    """Where each quantity sits in the per-agent and the joint observations of ``n_robots`` robots
    of ``n_joints`` joints each."""

    n_robots: int
    full_state: bool = False
    n_joints: int = 2

    # --- per-agent observation ----------------------------------------------------------------
    own_q = _Block(0, "own measured q [rad]")
    y_d = _Block(1, "desired output [rad]")
    dy_d = _Block(2, "its derivative [rad/s]")
    ddy_d = _Block(3, "its second derivative [rad/s^2]")

    @cached_property
    def reference(self) -> slice:
        """y_d, dy_d, ddy_d as one block (reshape to (3, n_joints))"""
        return slice(self.y_d.start, self.ddy_d.stop)

    @property
    def OTHERS(self) -> int:
        """first index of the other robots' measured q, in cyclic order i+1, i+2, ..."""
        return obs_offsets(self.n_joints)[4]

    @property
    def agent_size(self) -> int:
        n, nj = self.n_robots, self.n_joints
        return nj * (n + 3) + (nj * n if self.full_state else 0)

    def other_q(self, m: int) -> slice:
        """The measured q of robot ``(i + m) mod l`` (m = 1 .. l - 1) in robot i's observation."""
        if not 1 <= m < self.n_robots:
            raise ValueError(f"other robot offset m must lie in [1, {self.n_robots - 1}], got {m}")
        nj = self.n_joints
        return slice(self.OTHERS + nj * (m - 1), self.OTHERS + nj * m)

    @property
    def velocities(self) -> slice:
        """full_state only: the true dq of robots i, i+1, ... [rad/s]."""
        start = self.n_joints * (self.n_robots + 3)
        return slice(start, start + self.n_joints * self.n_robots) if self.full_state else slice(start, start)

    # --- joint observation --------------------------------------------------------------------
    @property
    def joint_size(self) -> int:
        return self.agent_size

    def joint_q(self) -> slice:
        """Every robot's measured q, ``(l, n_joints)`` once reshaped."""
        return slice(0, self.n_joints * self.n_robots)

    def joint_reference(self) -> slice:
        start = self.n_joints * self.n_robots
        return slice(start, start + 3 * self.n_joints)

    # --- readers ------------------------------------------------------------------------------
    def read(self, observations: dict, agents: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """What a controller reads from per-agent observations: measured positions ``(l, n_joints)``
        of ``agents`` and the reference rows ``y_d, dy_d, ddy_d`` ``(3, n_joints)`` (shared by every agent)."""
        own = self.own_q
        try:
            y = np.array([observations[a][own] for a in agents], dtype=np.float64)
        except KeyError as exc:
            raise ValueError(f"observations must hold every agent {agents}; missing {exc}") from None
        ref = np.asarray(observations[agents[0]][self.reference], dtype=np.float64).reshape(3, self.n_joints)
        return y, ref

    def read_joint(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured positions ``(l, n_joints)`` and the reference rows ``(3, n_joints)`` from a joint observation."""
        obs = np.asarray(obs, dtype=np.float64)
        nj = self.n_joints
        return obs[self.joint_q()].reshape(self.n_robots, nj), obs[self.joint_reference()].reshape(3, nj)


def agent_names(n_robots: int) -> list[str]:
    """The agents of an env with ``n_robots`` robots: ``robot_0 ... robot_{l-1}``."""
    return [f"robot_{i}" for i in range(n_robots)]


def read_observations(observations: dict, agents: list[str], n_joints: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``ObsLayout(len(agents), n_joints=n_joints).read(observations, agents)``: positions ``(l, n)``,
    reference ``(3, n)``."""
    return ObsLayout(len(agents), n_joints=n_joints).read(observations, agents)
