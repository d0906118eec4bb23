"""What a deployed controller knows of its task: the blind view a policy is built with.

A controller on real arms is designed with the robots it drives, its control period, its
actuators' torque limit, the time it is switched on, the coupling graph and a nominal model of
the arms. It does not know which experiment it is in, the true masses and friction, the noise,
or when a disturbance will hit. :class:`DeployedScenario` holds exactly the first list, and
:class:`BlindEnv` is an env reduced to it: the agents, their observation and action spaces and
``scenario`` (a :class:`DeployedScenario`). The evaluation protocol gives a ``BlindEnv`` to the
factory of every policy that declares itself neither privileged nor scenario-aware
(``baselines.protocol.policies.env_for``); anything else read from it raises an AttributeError
that says so and how to declare what the policy reads.

>>> from envs import robosync_v0
>>> blind = BlindEnv(robosync_v0.parallel_env("noisy"))
>>> blind.scenario.n_robots, blind.scenario.control_dt, blind.possible_agents[:2]
(4, 0.001, ['robot_0', 'robot_1'])
>>> blind.scenario.name  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
AttributeError: a blind policy cannot read env.scenario.name: ...
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.robosync.chain import ChainParams
from envs.robosync.coupling import normalized_rows
from envs.robosync.dynamics import ArmParams
from envs.robosync.scenario import Scenario

KNOWN = ("n_robots", "n_joints", "control_dt", "torque_limit", "t_on", "coupling_array", "nominal", "senders",
         "timeout_steps")
"""what a blind policy may read of ``env.scenario``"""


def _refuse(what: str) -> AttributeError:
    return AttributeError(
        f"a blind policy cannot read {what}: its factory is given what a deployed controller knows, "
        f"env.possible_agents, env.observation_space(agent), env.action_space(agent) and env.scenario."
        f"{{{', '.join(KNOWN)}}}. A policy that is configured per scenario (by its name) sets "
        "factory.scenario_aware = True (marked ‡ on the leaderboard); one that reads the true state, "
        "parameters or perturbations sets factory.privileged = True (marked †)"
    )


@dataclass(frozen=True)
class DeployedScenario:
    """The part of a :class:`~envs.robosync.scenario.Scenario` a deployed controller is designed with."""

    n_robots: int
    """robots driven, one agent each"""
    control_dt: float
    """control period [s]: one ``act`` per period"""
    torque_limit: float
    """|torque| per joint [N m] beyond which commands saturate"""
    t_on: float
    """switch-on time [s]: the applied torque is zero before it"""
    coupling: tuple
    """K_cp of eq. (6), (l, l) rows: the coupling graph and its gains"""
    nominal: ArmParams | ChainParams
    """the model the controller is designed with (never the true robots)"""
    receives: tuple = ()
    """on a network, row i: the robots robot i hears (``Scenario.senders``, -1 padding); () without one"""
    timeout_steps: int = 0
    """on a network, the steps after which a neighbour not heard from is dropped (``Network.timeout_steps``)"""

    @classmethod
    def of(cls, scenario: Scenario) -> DeployedScenario:
        net = scenario.network
        return cls(scenario.n_robots, scenario.control_dt, scenario.torque_limit, scenario.t_on, scenario.coupling,
                   scenario.nominal, tuple(map(tuple, scenario.senders.tolist())) if net else (),
                   net.timeout_steps if net else 0)  # fmt: skip

    @property
    def senders(self) -> np.ndarray:
        """``(l, D)`` int64 as ``Scenario.senders`` (``(l, 0)`` without a network)."""
        return np.array(self.receives, dtype=np.int64).reshape(self.n_robots, -1)

    @property
    def n_joints(self) -> int:
        """joints per robot: those of the nominal model"""
        return self.nominal.n_links

    @property
    def coupling_array(self) -> np.ndarray:
        """K_cp as a float64 ``(l, l)`` array (as ``Scenario.coupling_array``)."""
        return np.array(self.coupling)

    @property
    def coupling_weights(self) -> np.ndarray:
        """``Kn``, the rows of K_cp normalized (as ``Scenario.coupling_weights``): the graph's own weights."""
        return normalized_rows(self.coupling_array)

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        raise _refuse(f"env.scenario.{name}")


class BlindEnv:
    """An env as a blind policy's factory sees it (module docstring): built from a PettingZoo parallel
    env, it keeps no reference to it, so neither the simulator nor the true scenario is reachable."""

    def __init__(self, env):
        self.scenario = DeployedScenario.of(env.scenario)
        self.possible_agents = list(env.possible_agents)
        self._spaces = {a: (env.observation_space(a), env.action_space(a)) for a in self.possible_agents}

    def observation_space(self, agent):
        return self._space(agent)[0]

    def action_space(self, agent):
        return self._space(agent)[1]

    def _space(self, agent):
        if agent not in self._spaces:
            raise ValueError(f"unknown agent {agent!r}; agents: {self.possible_agents}")
        return self._spaces[agent]

    @property
    def unwrapped(self) -> BlindEnv:
        return self

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        raise _refuse(f"env.{name}")
