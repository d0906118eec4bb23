"""The Gymnasium environment: one agent commands every robot."""

from __future__ import annotations

import gymnasium
import numpy as np

from envs.robosync.core import resolve_scenario
from envs.robosync.render import RENDER_FPS, RENDER_MODES, Renderer
from envs.robosync.task import W_SYNC, W_U, SyncTask, TaskViews


class RoboSyncEnv(TaskViews, gymnasium.Env):
    """
    ## Description

    The robosync task (see ``envs.robosync_v0.parallel_env``) with a single agent that commands
    all ``l`` robots: the centralized view, for single-agent RL libraries (stable-baselines3).

    ## Action Space

    ``Box(-torque_limit, torque_limit, (2 l,), float32)``: ``[tau_1 of robot 0, tau_2 of robot 0,
    tau_1 of robot 1, ...]`` [N m]; larger commands saturate. Arms of ``n`` joints: ``(n l,)``, the
    ``n`` torques of each robot in turn. With ``normalize_actions=True`` the
    box is ``[-1, 1]`` and an action is a fraction of ``torque_limit`` (what stable-baselines3's
    Gaussian policies expect); the PettingZoo env and the leaderboard's policies stay in N m.

    ## Observation Space

    ``Box(-inf, inf, (2 l + 6,), float32)`` (``n (l + 3)`` for n joints, each "2" below an ``n``):

    | index | observation | unit |
    |---|---|---|
    | 2i, 2i + 1 | measured q of robot i | rad |
    | 2l .. 2l + 1 | y_d | rad |
    | 2l + 2 .. 2l + 3 | dy_d | rad/s |
    | 2l + 4 .. 2l + 5 | ddy_d | rad/s^2 |

    ``observe="full_state"`` appends every robot's true dq (``2 l`` entries, rad/s).

    ## Rewards

    The sum over robots of the per-robot reward of the parallel env; ``info`` holds the per-robot
    arrays ``tracking_error``, ``sync_error``, ``applied_torque`` (l, 2), ``saturated`` and the
    scalars ``t``, ``controller_on``, ``diverged``.

    ## Starting State

    As the parallel env; ``reset(options={"q0", "dq0"})`` overrides it.

    ## Episode End

    Truncated at ``duration``; terminated with ``info["diverged"] = True`` on divergence.

    ## Arguments

    ``gymnasium.make("envs:RoboSync-v0", scenario="paper", render_mode=None,
    observe="position", w_sync=1.0, w_u=0.01, normalize_actions=False, **overrides)``;
    ``gymnasium.make_vec("envs:RoboSync-v0", num_envs=N, ...)`` is the batched form
    (``envs.robosync.vector``).

    >>> import gymnasium
    >>> env = gymnasium.make("envs:RoboSync-v0", scenario="nominal", duration=0.01)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space.shape
    ((14,), (8,))

    ## Version History

    * v0: initial release.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": RENDER_FPS}

    def __init__(self, scenario="paper", render_mode=None, observe="position", w_sync=W_SYNC, w_u=W_U,
                 normalize_actions: bool = False, **overrides):  # fmt: skip
        self._renderer = Renderer(render_mode)
        scenario = resolve_scenario(scenario, overrides)
        self.task = SyncTask(scenario, observe=observe, w_sync=w_sync, w_u=w_u)
        self.render_mode = render_mode
        self._width = scenario.n_joints * scenario.n_robots
        self.normalize_actions = bool(normalize_actions)
        self._scale = scenario.torque_limit
        lim = np.float32(1.0 if self.normalize_actions else scenario.torque_limit)
        self.action_space = gymnasium.spaces.Box(-lim, lim, (self._width,), np.float32)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.task.joint_obs_size,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.task.reset(self.np_random, options)
        return self.task.joint_observation(), self.task.joint_info()

    def step(self, action):
        n, width, nj = self.scenario.n_robots, self._width, self.scenario.n_joints
        arr = np.asarray(action, dtype=np.float64)
        joints = "two" if nj == 2 else str(nj)
        what = f"{joints} joint torques per robot, {'in [-1, 1] x torque_limit' if self.normalize_actions else 'N m'}"
        if arr.shape != (width,):
            raise ValueError(f"action must be a finite array of shape ({width},) ({what}), got shape {arr.shape}")
        task = self.task
        if not task.step(arr.reshape(n, nj) * self._scale if self.normalize_actions else arr.reshape(n, nj)):
            raise ValueError(f"action must be finite, shape ({width},) ({what}), got non-finite values {arr.tolist()}")
        reward = float(task.world.reward[0].copy().sum())
        sim = task.sim
        if self.render_mode == "human":
            self.render()
        return (
            task.joint_observation(),
            reward,
            sim.diverged,
            sim.truncated and not sim.diverged,
            task.joint_info(),
        )
