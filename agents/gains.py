"""Gains-level control: a policy schedules the reference controller's gains, which runs underneath.

This is where tuned or learned *coupling and gain* policies are benchmarked: the action does not
command torques, it sets the paper's controller gains for the next decision period, and the zero
action is exactly the paper's controller with its default gains.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from agents.observer import DEFAULT_L
from agents.reference import DEFAULT_RHO, ReferenceController
from envs.robosync.parallel import RoboSyncParallelEnv

GAIN_NAMES = ("L", "rho1", "rho2", "K_scale")


class RoboSyncGainsEnv(gymnasium.Env):
    """
    ## Description

    The robosync task with the paper's reference controller in the loop. Every ``decision_dt``
    seconds the agent chooses the controller's observer gain ``L``, feedback gains ``rho1``,
    ``rho2`` and a scale of the coupling matrix ``K_cp``; the controller then runs at the control
    period with those gains. Registered as ``RoboSyncGains-v0``.

    ## Action Space

    ``Box(-1, 1, (4,), float32)``, each a log-scale factor: ``gain = default * gain_range ** a``
    (``gain_range = 4`` by default, so ``a = 0`` is exactly the paper's gains and ``a = +-1``
    multiplies or divides by 4).

    | index | gain | default |
    |---|---|---|
    | 0 | L (observer) | 20 |
    | 1 | rho1 (velocity feedback) | 20 1/s |
    | 2 | rho2 (position feedback) | 100 1/s^2 |
    | 3 | scale of K_cp | 1 (the scenario's coupling) |

    ## Observation Space

    As ``RoboSync-v0``: every robot's measured q, then y_d, dy_d, ddy_d (``2 l + 6``, float32).

    ## Rewards

    The sum over robots and over the control steps of the decision period of the per-robot
    reward of the parallel env. ``info`` holds ``t``, ``tracking_error`` and ``sync_error`` (per
    robot, at the end of the period), ``gains`` and ``diverged``.

    ## Starting State, Episode End

    As the parallel env; the last decision period may be shorter.

    ## Arguments

    ``gymnasium.make("envs:RoboSyncGains-v0", scenario="paper", decision_dt=0.05, gain_range=4.0,
    **overrides)``.

    >>> import gymnasium, numpy as np
    >>> env = gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=0.2)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    >>> info["gains"]["L"], info["gains"]["rho1"], round(info["t"], 3)
    (20.0, 20.0, 0.05)

    ## Version History

    * v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(self, scenario="paper", decision_dt: float = 0.05, gain_range: float = 4.0, render_mode=None,
                 **overrides):  # fmt: skip
        self.env = RoboSyncParallelEnv(scenario, render_mode=render_mode, **overrides)
        self.scenario = self.env.scenario
        ratio = decision_dt / self.scenario.control_dt
        if not (np.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9 * ratio):
            raise ValueError(
                f"decision_dt ({decision_dt}) must be a positive multiple of control_dt ({self.scenario.control_dt})"
            )
        if not (np.isfinite(gain_range) and gain_range > 1):
            raise ValueError(f"gain_range must be a finite number > 1, got {gain_range!r}")
        self.steps_per_decision = int(round(ratio))
        self.gain_range = float(gain_range)
        self.render_mode = render_mode
        self.controller = ReferenceController(self.scenario)
        self._K0 = self.scenario.coupling_array
        n = self.scenario.n_robots
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2 * n + 6,), np.float32)

    def gains(self, action) -> dict:
        """The controller gains an action stands for."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite array of shape (4,) {GAIN_NAMES}, got {a.tolist()}")
        f = (self.gain_range ** np.clip(a, -1.0, 1.0)).tolist()
        return {"L": DEFAULT_L * f[0], "rho1": DEFAULT_RHO[0] * f[1], "rho2": DEFAULT_RHO[1] * f[2], "K_scale": f[3]}

    def _joint_obs(self) -> np.ndarray:
        return self.env.task.joint_observation()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        episode_seed = seed if seed is not None else int(self.np_random.integers(2**31))
        self._obs, _ = self.env.reset(seed=episode_seed, options=options)
        self.controller.reset()
        self._current = self.gains(np.zeros(4))
        self.controller.set_gains(L=self._current["L"], rho=(self._current["rho1"], self._current["rho2"]),
                                  coupling=self._K0)  # fmt: skip
        return self._joint_obs(), {"t": 0.0, "gains": dict(self._current), "diverged": False}

    def step(self, action):
        g = self.gains(action)
        self.controller.set_gains(L=g["L"], rho=(g["rho1"], g["rho2"]), coupling=self._K0 * g["K_scale"])
        self._current = g
        total, infos = 0.0, {}
        obs = self._obs
        for _ in range(self.steps_per_decision):
            obs, rewards, terms, truncs, infos = self.env.step(self.controller.act(obs))
            total += sum(rewards.values())
            if not self.env.agents:
                break
        self._obs = obs
        first = next(iter(infos.values()))
        info = {"t": first["t"], "tracking_error": np.array([i["tracking_error"] for i in infos.values()]),
                "sync_error": np.array([i["sync_error"] for i in infos.values()]), "gains": dict(g),
                "diverged": first["diverged"]}  # fmt: skip
        terminated = bool(first["diverged"])
        truncated = not self.env.agents and not terminated
        return self._joint_obs(), float(total), terminated, truncated, info

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()
