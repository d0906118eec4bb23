"""The observation layouts, written once: every reader (kernels, envs, controllers, learned policies)
asks these objects where a quantity lives instead of counting indices itself.

Per-agent torque observation (paper A.1, positions only) of robot ``i`` among ``l``, ``n`` joints each::

    [ q_i measured (n) | y_d (n) | dy_d (n) | ddy_d (n) | q_{i+1}, ..., q_{i+l-1} measured (n each) ]

then, with ``observe="full_state"`` (privileged), the true dq of robots i, i+1, ... (n each).
On a network (``Scenario.network``, ``degree`` D > 0: the graph's largest in-degree) the others' q
are replaced by one slot per neighbour that robot ``i`` hears (ascending robot order,
``Scenario.senders``; padded slots are zeros)::

    [ q_i measured (n) | y_d | dy_d | ddy_d | slot 0: q received (n), age [s], link up (0/1) | slot 1 ... ]

The joint (Gymnasium, one agent) observation is every robot's measured q in robot order, then
``y_d, dy_d, ddy_d``, then (full_state) every robot's true dq, then (network) every robot's slots in
robot order. The paper's arms have ``n = 2``.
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


@numba.njit(cache=True)
def slot_width(n_joints):
    """Numbers per neighbour slot of a networked observation: the received q (n), its age, link up."""
    return n_joints + 2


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
    degree: int = 0
    """neighbour slots of a networked observation (0: no network, every other robot's q)"""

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
        return 4 * nj + self._neighbours() + (nj * n if self.full_state else 0)

    @property
    def networked(self) -> bool:
        return self.degree > 0

    def _neighbours(self) -> int:
        """Numbers of the others' block: the others' q, or the network's slots."""
        nj = self.n_joints
        return self.degree * slot_width(nj) if self.networked else nj * (self.n_robots - 1)

    def slot(self, m: int) -> slice:
        """Networked only: neighbour slot ``m`` (0 .. degree - 1) of robot i's observation, ``slot_width``
        numbers: the received q (n), its age [s], link up (0/1)."""
        if not 0 <= m < self.degree:
            raise ValueError(f"neighbour slot m must lie in [0, {self.degree - 1}] (degree {self.degree}), got {m}")
        start = self.OTHERS + slot_width(self.n_joints) * m
        return slice(start, start + slot_width(self.n_joints))

    @property
    def slots(self) -> slice:
        """Networked only: every neighbour slot, ``(degree, slot_width)`` once reshaped."""
        return slice(self.OTHERS, self.OTHERS + self._neighbours() if self.networked else self.OTHERS)

    def other_q(self, m: int) -> slice:
        """The measured q of robot ``(i + m) mod l`` (m = 1 .. l - 1) in robot i's observation (no network)."""
        if self.networked:
            raise ValueError("a networked observation has neighbour slots (ObsLayout.slot), not every robot's q")
        if not 1 <= m < self.n_robots:
            raise ValueError(f"other robot offset m must lie in [1, {self.n_robots - 1}], got {m}")
        nj = self.n_joints
        return slice(self.OTHERS + nj * (m - 1), self.OTHERS + nj * m)

    @property
    def velocities(self) -> slice:
        """full_state only: the true dq of robots i, i+1, ... [rad/s]."""
        start = self.OTHERS + self._neighbours()
        return slice(start, start + self.n_joints * self.n_robots) if self.full_state else slice(start, start)

    # --- joint observation --------------------------------------------------------------------
    @property
    def joint_size(self) -> int:
        nj, n = self.n_joints, self.n_robots
        network = n * self.degree * slot_width(nj)
        return nj * (n + 3) + (nj * n if self.full_state else 0) + network

    def joint_q(self) -> slice:
        """Every robot's measured q, ``(l, n_joints)`` once reshaped."""
        return slice(0, self.n_joints * self.n_robots)

    def joint_reference(self) -> slice:
        start = self.n_joints * self.n_robots
        return slice(start, start + 3 * self.n_joints)

    def joint_slots(self) -> slice:
        """Networked only: every robot's neighbour slots, ``(l, degree, slot_width)`` once reshaped."""
        end = self.joint_size
        return slice(end - self.n_robots * self.degree * slot_width(self.n_joints), end)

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

    def read_slots(self, observations: dict, agents: list[str]) -> np.ndarray:
        """Networked only: every agent's neighbour slots ``(l, degree, slot_width)`` float64 (received q,
        age [s], link up), as a controller on the network reads them."""
        nj = self.n_joints
        return np.array([observations[a][self.slots] for a in agents], dtype=np.float64).reshape(
            len(agents), self.degree, slot_width(nj))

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
