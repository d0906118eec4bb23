"""Gains-level environments: a policy schedules the reference controller's gains, which runs underneath.

This is where tuned or learned *coupling and gain* policies are benchmarked: the action does not
command torques, it sets the paper's controller gains for the next decision period, and the zero
action is exactly the paper's controller with its default gains. Three views of one batched core
(``agents.schedule.GainsCore``): Gymnasium ``RoboSyncGains-v0`` (one agent), its vector form
(``gymnasium.make_vec("envs:RoboSyncGains-v0", num_envs=N)``) and the PettingZoo
:func:`parallel_env` (one agent per robot, registry id ``robosync/RoboSyncGains-v0``).
"""

from __future__ import annotations

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from agents.schedule import GAIN_NAMES, GainsCore, gain_schedule  # noqa: F401 - re-exported
from envs.robosync.layout import agent_names
from envs.robosync.parallel import AgentSpaces, stack_actions
from envs.robosync.render import Renderer
from envs.robosync.simulator import Simulator
from envs.robosync.vector import BatchedVectorEnv, check_actions, check_num_envs


class RoboSyncGainsEnv(gymnasium.Env):
    """
    ## Description

    The robosync task with the paper's reference controller in the loop. Every ``decision_dt``
    seconds the agent chooses the controller's observer gain ``L``, feedback gains ``rho1``,
    ``rho2`` and a scale of the coupling matrix ``K_cp``; the controller then runs at the control
    period with those gains. Registered as ``RoboSyncGains-v0``.

    ## Action Space

    ``Box(-1, 1, (4,), float32)`` (``per_robot=True``: ``(l, 4)``, a row per robot, the coupling
    scale acting on the robot's own row of ``K_cp``), each a log-scale factor:
    ``gain = default * gain_range ** a`` (``gain_range = 4`` by default, so ``a = 0`` is exactly the
    paper's gains and ``a = +-1`` multiplies or divides by 4; ``agents.schedule.gain_schedule``).

    | index | gain | default |
    |---|---|---|
    | 0 | L (observer) | 20 |
    | 1 | rho1 (velocity feedback) | 20 1/s |
    | 2 | rho2 (position feedback) | 100 1/s^2 |
    | 3 | scale of K_cp | 1 (the scenario's coupling) |

    ## Observation Space

    ``Box(-inf, inf, (18 l,), float32)``: per robot, in robot order, the 18 quantities the
    controller itself has (``agents.schedule``: tracking and velocity-estimate errors, ``eta^``,
    RMS innovation, coupling disagreement, the gains in force, saturation, controller on); never
    the true state. 18 for the paper's 2-joint arms; arms of ``n`` joints have ``6 n + 6``
    (``agents.schedule.gain_obs_size``: the per-joint quantities once per joint).

    ## Rewards

    The sum over robots and over the control steps of the decision period of the per-robot
    reward of the parallel env. ``info`` holds ``t``, ``tracking_error`` and ``sync_error`` (per
    robot, at the end of the period), ``gains`` ``(l, 4)`` and ``diverged``.

    ## Starting State, Episode End

    As the parallel env; the last decision period may be shorter.

    ## Arguments

    ``gymnasium.make("envs:RoboSyncGains-v0", scenario="paper", decision_dt=0.05, gain_range=4.0,
    per_robot=False, **overrides)``. ``space=agents.space.TunerSpace.from_gains(base)`` makes the actions
    the tuner's parameters (observer pole, bandwidth, damping, coupling scale) in a log box holding every
    tuned gain set, rate-limited, with a 20-wide observation per robot (``agents.space``);
    ``reward="log"``: per period the log of the mean cost (``agents.schedule.log_reward``).

    >>> import gymnasium, numpy as np
    >>> env = gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=0.2)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    >>> info["gains"][0].tolist(), round(info["t"], 3)
    ([20.0, 20.0, 100.0, 1.0], 0.05)

    ## Version History

    * v0: initial release (observation: the controller's own quantities per robot).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(self, scenario="paper", decision_dt: float = 0.05, gain_range: float = 4.0, per_robot: bool = False,
                 render_mode=None, **overrides):  # fmt: skip
        self.core = GainsCore(scenario, 1, decision_dt=decision_dt, gain_range=gain_range, per_robot=per_robot,
                              **overrides)  # fmt: skip
        self.scenario = self.core.scenario
        self.steps_per_decision = self.core.steps_per_decision
        self.gain_range = self.core.gain_range
        self.render_mode = render_mode
        self._renderer = Renderer(render_mode)
        self._sim = Simulator(self.scenario, self.core.world)
        self.action_space = self.core.joint_action_space
        self.observation_space = self.core.joint_observation_space
        self._one = np.ones(1, dtype=bool)

    def gains(self, action) -> dict:
        """The controller gains an action stands for (the first robot's, for a per-robot action)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1, 4)[0]
        space = self.core.space
        g = gain_schedule(a, self.gain_range, self.core.base) if space is None else space.gains(a)
        return dict(zip(GAIN_NAMES, g.tolist()))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.core.reset(0, self.np_random, options)
        return self.core.joint_observations()[0], self._info()

    def step(self, action):
        core = self.core
        arr = check_actions(action, self.action_space.shape, core.action_what)
        core.step(core.joint_to_robot(arr[None]), self._one)
        if self.render_mode == "human":
            self.render()
        return (core.joint_observations()[0], float(core.joint_rewards()[0]), bool(core.terminated()[0]),
                bool(core.truncated()[0]), self._info())  # fmt: skip

    def _info(self) -> dict:
        v = self.core.info_values()
        return {"t": float(v["t"][0]), "tracking_error": v["tracking_error"][0], "sync_error": v["sync_error"][0],
                "gains": v["gains"][0], "diverged": bool(v["diverged"][0])}  # fmt: skip

    def render(self):
        return self._renderer.render(self._sim)

    def close(self):
        self._renderer.close()


class RoboSyncGainsVectorEnv(BatchedVectorEnv):
    """``num_envs`` copies of ``RoboSyncGains-v0``; each step runs one decision period of every env
    in one compiled call (``agents.schedule``). ``NEXT_STEP`` autoreset.

    >>> import gymnasium, numpy as np
    >>> envs = gymnasium.make_vec("envs:RoboSyncGains-v0", num_envs=2, scenario="nominal", duration=0.2)
    >>> obs, infos = envs.reset(seed=0)
    >>> obs.shape, envs.action_space.shape
    ((2, 72), (2, 4))
    """

    def __init__(self, num_envs: int = 1, scenario="paper", render_mode=None, max_episode_steps=None, **kwargs):
        if render_mode is not None:
            raise ValueError("the batched env does not render; render one env with gymnasium.make()")
        super().__init__(GainsCore(scenario, check_num_envs(num_envs), **kwargs), max_episode_steps)


class GainsParallelEnv(AgentSpaces, ParallelEnv):
    """
    ## Description

    PettingZoo view of the gains task: every robot ``robot_i`` schedules its own controller's
    ``L``, ``rho1``, ``rho2`` and the scale of its own row of ``K_cp`` every ``decision_dt``.

    ## Spaces

    Action ``Box(-1, 1, (4,), float32)`` per agent (log-factors, ``a = 0``: the paper's gains);
    observation ``Box(-inf, inf, (18,), float32)`` per agent (``agents.schedule``; ``6 n + 6`` for arms
    of ``n`` joints), the same size whatever ``l``. Reward per agent: its own reward summed over the period.

    >>> from agents import gains
    >>> env = gains.parallel_env("nominal", duration=0.1)
    >>> obs, infos = env.reset(seed=0)
    >>> env.agents, obs["robot_0"].shape
    (['robot_0', 'robot_1', 'robot_2', 'robot_3'], (18,))
    """

    metadata = {"name": "robosync_gains_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenario="paper", decision_dt: float = 0.05, gain_range: float = 4.0, render_mode=None,
                 **overrides):  # fmt: skip
        if render_mode is not None:
            raise ValueError("the gains PettingZoo env does not render; use gymnasium.make('envs:RoboSyncGains-v0')")
        self.core = GainsCore(scenario, 1, decision_dt=decision_dt, gain_range=gain_range, per_robot=True,
                              **overrides)  # fmt: skip
        self.scenario = self.core.scenario
        self.render_mode = None
        self.possible_agents = agent_names(self.scenario.n_robots)
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space, self._action_space = self.core.robot_observation_space, self.core.robot_action_space
        self._np_random = np.random.default_rng()
        self._one = np.ones(1, dtype=bool)

    def reset(self, seed=None, options=None):
        self._seed(seed)
        self.core.reset(0, self._np_random, options)
        self.agents = list(self.possible_agents)
        return dict(zip(self.agents, self.core.robot_observations()[0])), self._infos()

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        arr = stack_actions(actions, self.agents, (4,), what="log-factors in [-1, 1] of L, rho1, rho2, K_scale")
        core = self.core
        core.step(arr[None], self._one)
        agents = self.agents
        terminated, truncated = bool(core.terminated()[0]), bool(core.truncated()[0])
        out = (dict(zip(agents, core.robot_observations()[0])), dict(zip(agents, core.robot_rewards()[0].tolist())),
               dict.fromkeys(agents, terminated), dict.fromkeys(agents, truncated), self._infos())  # fmt: skip
        if terminated or truncated:
            self.agents = []
        return out

    def _infos(self) -> dict:
        v = self.core.info_values()
        return {a: {"t": float(v["t"][0]), "tracking_error": float(v["tracking_error"][0, i]),
                    "sync_error": float(v["sync_error"][0, i]), "gains": v["gains"][0, i],
                    "diverged": bool(v["diverged"][0])} for i, a in enumerate(self.possible_agents)}  # fmt: skip

    def state(self) -> np.ndarray:
        """The true ``(l, 4)`` state (for diagnostics; no agent observes it)."""
        return self.core.world.x[0].copy()


def parallel_env(scenario="paper", decision_dt: float = 0.05, gain_range: float = 4.0, **kwargs) -> GainsParallelEnv:
    """The PettingZoo gains env (registry id ``robosync/RoboSyncGains-v0``)."""
    return GainsParallelEnv(scenario, decision_dt=decision_dt, gain_range=gain_range, **kwargs)
