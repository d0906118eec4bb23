"""Gain scheduling of the reference controller, batched: the pure gain schedule and the core that
runs a whole decision period (controller + observer + plant) in one compiled call for N envs.

The schedule (:func:`gain_schedule`) maps an action ``a`` in ``[-1, 1]`` per gain to
``default * gain_range ** a`` for ``L`` (observer), ``rho1``, ``rho2`` (feedback) and the scale of
the robot's own row of ``K_cp`` (coupling); ``a = 0`` is the paper's controller bit for bit. Every
user of the mapping (the gains envs, ``agents.learned``) calls it. ``GainsCore(space=...)`` takes the
tuner's space instead (``agents.space.TunerSpace``: observer pole, bandwidth, damping and coupling
scale in a log box that holds every tuned gain set, zero action = its base set, rate-limited) and
then observes the innovation in decades plus its recent minimum (``agents.space``).

Per-robot observation (``GAIN_OBS`` = 18 for the paper's 2-joint arms, the same size whatever ``l``, so
one shared policy serves every scenario), all from what the controller itself has, never the true state.
The table is that of 2 joints; for arms of ``n`` joints each two-row block of a per-joint quantity
(rows 0-11) has ``n`` rows, one per joint, and the rest follows: ``gain_obs_size(n) = 6 n + 6``
numbers, where each block starts given by :func:`gain_offsets` (so the 2-joint layout is this table,
bit for bit, and a model sees the observation of the joint count it was trained for):

| index | quantity | unit |
|---|---|---|
| 0-1 | ``y - y_d``: measured tracking error | rad |
| 2-3 | ``z2^ - dy_d``: estimated velocity error | rad/s |
| 4-5 | ``eta^``: the observer's estimate of the lumped uncertainty | rad/s^2 |
| 6-7 | RMS innovation ``y_k - (z1^ + dt z2^)_{k-1}`` over the last decision period (reveals sensor noise) | rad |
| 8-9 | coupling-weighted disagreement ``sum_j Kn_ij (y_i - y_j)`` (``Kn``: rows of K_cp normalized) | rad |
| 10-11 | the same for ``z2^`` | rad/s |
| 12-15 | the action in force (``L``, ``rho1``, ``rho2``, ``K`` row scale, as log-factors in [-1, 1]) | - |
| 16 | fraction of the period's steps with a saturated joint | - |
| 17 | 1 once the controller is on (t >= t_on), else 0 | - |

``swings=True`` (``robosync train --torque-swings``; off by default) appends one number per robot, after
every other column but the network's (also after the tuner space's, ``agents.space``): :func:`torque_swings`,
the fraction of the period's step-to-step changes in which the robot's torque (clipped to the limit) swung by more than the
torque limit on some joint. A loop that chatters against the limit, as the fast observer does with a
measurement 2 ms late, swings every few steps; a smooth one never does, and the saturation of column 16
cannot tell them apart (the switch-on transient and a low torque limit saturate too, one way).

With ``network_obs`` (``robosync train --network-obs``, saved in the run's ``args.json``) the observation
ends (after the swings column, if any) with :class:`NetworkView`'s ``NETWORK_OBS`` = 3 numbers per robot:
what the network does to it (the mean and the largest age of its neighbours' last messages, the fraction of them its controller hears).
"""

from __future__ import annotations

import math

import gymnasium
import numba
import numpy as np

from agents import loop
from agents.control import slot_heard
from agents.gainset import check_gain_set
from agents.loop import ACC_INNOVATION, ACC_REWARD, ACC_SATURATED, ACC_STEP_TOTAL, ACC_STEPS, Period, acc_swings
from agents.observer import DEFAULT_L
from agents.reference import DEFAULT_RHO, DT, T_ON, BankArrays, ControllerBank, network_timeout
from agents.space import PARAM_NAMES, InnovationHistory, TorqueGuard, TunerSpace, extra_obs, guarded_gains
from envs.robosync.core import Core, charge_failures, delay_rewards, split_reset_options
from envs.robosync.layout import ObsLayout, agent_names, obs_offsets, slot_width
from envs.robosync.plant import switched_on
from envs.robosync.task_kernels import W_SYNC, W_U

NETWORK_OBS = 3
"""numbers :class:`NetworkView` adds to each robot's gains observation (mean age, largest age, fraction heard)"""
GAIN_NAMES = ("L", "rho1", "rho2", "K_scale")
DEFAULT_GAINS = np.array([DEFAULT_L, DEFAULT_RHO[0], DEFAULT_RHO[1], 1.0])
"""the paper's gains: ``L = 20``, ``rho = (20, 100)``, the scenario's coupling"""
GAIN_ACTION_WIDTH = 4
"""columns of the action in force (or, in the residual mode, of its applied torque and residual)"""


@numba.njit(cache=True)
def gain_offsets(n_joints, action_width):
    """Where each block of the per-robot gains observation starts for arms of ``n_joints`` joints:
    ``(track, velocity, eta, innovation, disagreement of y, of z2^, action, saturated, on)``; the
    first six blocks have ``n_joints`` numbers each, the action ``action_width`` (the gains mode's
    ``GAIN_ACTION_WIDTH``; the residual mode's applied torque and residual, ``2 n_joints``)."""
    n, a = n_joints, action_width
    return 0, n, 2 * n, 3 * n, 4 * n, 5 * n, 6 * n, 6 * n + a, 6 * n + a + 1


def gain_obs_size(n_joints: int = 2, action_width: int = GAIN_ACTION_WIDTH) -> int:
    """Size of the per-robot gains-mode observation of arms of ``n_joints`` joints (18 for 2)."""
    return gain_offsets(n_joints, action_width)[-1] + 1


def gains_frame_size(n_joints: int = 2, space: TunerSpace | None = None, swings: bool = False,
                     network_obs: bool = False) -> int:
    """Width of one robot's gains observation frame, in the order :class:`GainsCore` builds it: the
    :func:`gain_obs_size` block, the tuner space's innovation history (``agents.space.extra_obs``), the
    :func:`torque_swings` column and :class:`NetworkView`'s ``NETWORK_OBS`` columns. The training env and
    the evaluated policy (``agents.learned.GainScheduledPolicy``) both size their frames here."""
    return gain_obs_size(n_joints) + (0 if space is None else extra_obs(n_joints)) + bool(swings) + (
        NETWORK_OBS if network_obs else 0
    )


G_TRACK, G_VELOCITY, G_ETA, G_INNOVATION, G_DISAGREE_Y, G_DISAGREE_Z, G_ACTION, G_SATURATED, G_ON = gain_offsets(
    2, GAIN_ACTION_WIDTH
)
"""where each row of the table above starts in the per-robot observation of the paper's 2-joint arms"""
GAIN_OBS = gain_obs_size(2)
"""size of the per-robot gains-mode observation of the paper's 2-joint arms (:func:`gain_obs_size`)"""
REWARDS = ("squared", "log")
"""the gains envs' rewards: the step rewards' sum over a period, or its log (:func:`log_reward`)"""
LOG_COST_FLOOR = 1e-12
"""[rad^2] added to a period's mean cost before its log"""


def log_reward(summed: np.ndarray, seconds: np.ndarray) -> np.ndarray:
    """``log10(1 rad^2 / (c + LOG_COST_FLOOR))`` of the mean cost rate ``c = -summed / seconds`` [rad^2]
    over a period (``summed``: the step rewards' sum, ``-dt (e^2 + w_sync e_sync^2 + ...)``). A
    geometric-mean score rewards halving a small error as much as a large one, and so does this;
    it is 0 at 1 rad off (the leaderboard's cost of a diverged episode), up to 12 at a perfect period."""
    c = np.maximum(-summed, 0.0) / np.maximum(seconds, 1e-12)
    logs = [math.log10(v + LOG_COST_FLOOR) for v in c.ravel().tolist()]  # libm: the same bits on every CPU
    return -np.array(logs).reshape(c.shape)


def check_gain_range(gain_range: float) -> float:
    if not (np.isfinite(gain_range) and gain_range > 1):
        raise ValueError(f"gain_range must be a finite number > 1, got {gain_range!r}")
    return float(gain_range)


def base_gains(base: dict | None) -> tuple[np.ndarray | None, tuple | None]:
    """``(L, rho1, rho2, K_scale)`` and kappa of a gain set (``agents.tuned`` format: ``L``, ``kappa``,
    ``rho``, ``K_scale``) to schedule around, or ``(None, None)`` for the paper's."""
    if base is None:
        return None, None
    g = check_gain_set(base, "base gains")
    return np.array([g["L"], g["rho"][0], g["rho"][1], g["K_scale"]]), tuple(g["kappa"])


def gain_schedule(action, gain_range: float = 4.0, base: np.ndarray | None = None) -> np.ndarray:
    """Gains ``(..., 4)`` = ``(L, rho1, rho2, K_scale)`` for actions ``(..., 4)`` in ``[-1, 1]``
    (clipped): ``DEFAULT_GAINS * gain_range ** a``; ``a = 0`` gives exactly the paper's gains.
    With ``base`` (4,), ``base * gain_range ** a``: a schedule around another gain set (e.g. tuned).

    >>> gain_schedule([0.0, 0.5, -1.0, 1.0]).tolist()
    [20.0, 40.0, 25.0, 4.0]
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape[-1:] != (4,) or not np.all(np.isfinite(a)):
        raise ValueError(f"gain actions must be finite with a last axis of 4 {GAIN_NAMES}, got shape {a.shape}")
    factor = check_gain_range(gain_range) ** np.clip(a, -1.0, 1.0)
    return DEFAULT_GAINS * factor if base is None else np.asarray(base, dtype=np.float64) * factor


def check_decision_dt(decision_dt: float, control_dt: float) -> int:
    """Control steps per decision; ValueError unless ``decision_dt`` is a positive multiple of ``control_dt``."""
    ratio = decision_dt / control_dt
    if not (np.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9 * ratio):
        raise ValueError(f"decision_dt ({decision_dt}) must be a positive multiple of control_dt ({control_dt})")
    return int(round(ratio))


def torque_swings(period: Period, n_joints: int) -> np.ndarray:
    """Per robot ``(N, l)`` float32: the steps of the period whose torque swung by more than the torque limit on
    some joint since the step before (``agents.loop.scheduled_step``), over the step-to-step changes compared
    (its steps less the first; 0 for a period of one step or none)."""
    changes = np.maximum(period.env[:, ACC_STEPS, None] - 1.0, 1.0)
    return (period.robot[:, :, acc_swings(n_joints)] / changes).astype(np.float32)


def with_swings(seen: np.ndarray, period: Period, n_joints: int) -> np.ndarray:
    """The per-robot observations ``seen`` (N, l, width) with :func:`torque_swings` as one more column."""
    return np.concatenate([seen, torque_swings(period, n_joints)[:, :, None]], axis=2)


class ControllerPolicy:
    """What the per-step policies that drive every robot's reference controller through the
    PettingZoo env share (``agents.learned.GainScheduledPolicy``, ``agents.residual.ResidualPolicy``):
    the agents, the model and its normalizer, the decision period in control steps, a one-env
    controller bank, the period's statistics, the action in force ``(1, l, width)`` and the scratch
    of a control step."""

    def _setup(self, scenario, model, normalizer, decision_dt: float, width: int, **bank) -> None:
        self.n = scenario.n_robots
        self.agents = agent_names(self.n)
        self.model, self.normalize = model, normalizer or (lambda o: o)
        self.steps_per_decision = check_decision_dt(decision_dt, scenario.control_dt)
        self.bank = ControllerBank(scenario, 1, **bank)
        self.n_joints = nj = self.bank.n_joints
        self.Kn = scenario.coupling_weights
        self.period = Period.zeros(1, self.n, nj)
        self.action = np.zeros((1, self.n, width))
        self._y, self._r, self._tau = np.empty((self.n, nj)), np.empty((3, nj)), np.empty((self.n, nj))

    def reset(self, seed=None) -> None:
        """Forget the episode (deterministic: ``seed`` is not used)."""
        self.bank.reset()
        self.steps = 0
        self.period.clear()
        self.action[:] = 0.0


@numba.njit(cache=True)
def received_disagreement(o, e, i, k, y, Kn, b):
    """On a network, robot ``i``'s coupling-weighted disagreement on joint ``k`` (rows 8-11) from what it
    received: the positions in its observation ``o`` (width,) over links that are up and not timed out, and
    the velocity estimate each packet's sender had when it was sent (``agents.control.received_reference``'s
    assumption; a packet of this step: the sender's latest)."""
    nj = b.rx.shape[3]
    others, width, dt = obs_offsets(nj)[4], slot_width(nj), b.ccfg[DT]
    H, now = b.z2_hist.shape[1], b.steps[e]
    c = nj * i + k
    dy, dz = 0.0, 0.0
    for m in range(b.senders.shape[1]):
        j = b.senders[i, m]
        base = others + width * m
        age = int(np.rint(o[base + nj] / dt))
        if not slot_heard(j, o[base + nj + 1] != 0.0, age, H):
            continue
        z2j = b.est[e, 1, nj * j + k] if age == 0 else b.z2_hist[e, max(now - age, 0) % H, nj * j + k]
        dy += Kn[i, j] * (y - o[base + k])
        dz += Kn[i, j] * (b.est[e, 1, c] - z2j)
    return dy, dz


@numba.njit(cache=True)
def gain_observations(obs, Kn, bt, pt, action, gobs):
    """The per-robot observation (module docstring) of every env into ``gobs`` (N, l, gain_obs_size(n)), from
    the agents' observations ``obs`` (N, l, width), the controllers (``ControllerBank.bundle``; ``n`` joints
    per robot) and the period's statistics (``agents.loop.Period``); ``action`` (N, l, GAIN_ACTION_WIDTH) (the
    residual mode: its (N, l, 2 n) of applied torque and residual)."""
    b, p = BankArrays(*bt), Period(*pt)
    N, n = obs.shape[0], obs.shape[1]
    est = b.est
    nj = est.shape[2] // n
    own_q, y_d, dy_d, _, _ = obs_offsets(nj)
    width = action.shape[2]
    g_track, g_velocity, g_eta, g_innovation, g_disagree_y, g_disagree_z, g_action, g_saturated, g_on = (
        gain_offsets(nj, width))  # fmt: skip
    networked = b.senders.shape[1] > 0
    for e in range(N):
        count = max(p.env[e, ACC_STEPS], 1.0)
        on = switched_on(b.steps[e], b.ccfg[DT], b.ccfg[T_ON])
        for i in range(n):
            g = gobs[e, i]
            for k in range(nj):
                c = nj * i + k
                y = np.float64(obs[e, i, own_q + k])
                g[g_track + k] = y - obs[e, 0, y_d + k]
                g[g_velocity + k] = est[e, 1, c] - obs[e, 0, dy_d + k]
                g[g_eta + k] = est[e, 2, c]
                g[g_innovation + k] = np.sqrt(p.robot[e, i, ACC_INNOVATION + k] / count)
                dy, dz = 0.0, 0.0
                if networked:
                    dy, dz = received_disagreement(obs[e, i], e, i, k, y, Kn, b)
                else:
                    for j in range(n):
                        if Kn[i, j] != 0.0:
                            dy += Kn[i, j] * (y - obs[e, j, own_q + k])
                            dz += Kn[i, j] * (est[e, 1, c] - est[e, 1, nj * j + k])
                g[g_disagree_y + k] = dy
                g[g_disagree_z + k] = dz
            for m in range(width):
                g[g_action + m] = action[e, i, m]
            g[g_saturated] = p.robot[e, i, ACC_SATURATED] / count
            g[g_on] = 1.0 if on else 0.0


class NetworkView:
    """What the network does to each robot of a ``scenario``, per decision, from its observation's
    neighbour slots (``envs.robosync.layout``: received q, age [s], link up; the padding left out):

    | column | quantity | unit |
    |---|---|---|
    | 0 | mean over the robot's neighbours of the age of the last message received | s |
    | 1 | the largest such age | s |
    | 2 | the fraction of its neighbours its controller hears (``agents.control.slot_heard``: link up, not timed out) | - |

    Ages are capped at the controller's timeout + 1 step (``agents.reference.network_timeout``): an older
    message is one the controller no longer uses, whatever its age. An age is itself a memory of the link (it
    grows by one control step per step without a packet), so the instant of the decision tells a period of
    losses or a failed link. Without a network (suites v0, v1), on a perfect one (v2's non-networked scenarios)
    and for a robot that hears no one, every robot reads ``(0, 0, 1)``: one policy serves every suite."""

    def __init__(self, scenario):
        n, nj = scenario.n_robots, scenario.nominal.n_links
        self.senders = np.asarray(scenario.senders, dtype=np.int64).reshape(n, -1)
        self.layout = ObsLayout(n, n_joints=nj, degree=self.senders.shape[1])
        self.horizon = network_timeout(scenario) + 1 if self.senders.shape[1] else 0
        self.dt = float(scenario.control_dt)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``(N, l, NETWORK_OBS)`` float32 of the per-agent observations ``obs`` (N, l, width)."""
        N, n = obs.shape[0], obs.shape[1]
        out = np.zeros((N, n, NETWORK_OBS))
        out[..., 2] = 1.0
        D, nj = self.senders.shape[1], self.layout.n_joints
        if D == 0:
            return out.astype(np.float32)
        slots = obs[:, :, self.layout.slots].astype(np.float64).reshape(N, n, D, slot_width(nj))
        steps = np.rint(slots[..., nj] / self.dt)  # as the controllers read an age (agents.control.read_received)
        heard = (self.senders >= 0) & (slots[..., nj + 1] != 0.0) & (steps < self.horizon)
        age = np.minimum(steps, self.horizon) * self.dt
        total, largest, count, n_heard = np.zeros((N, n)), np.zeros((N, n)), np.zeros(n), np.zeros((N, n))
        for m in range(D):  # in slot order: the same sums on every CPU
            real = self.senders[:, m] >= 0
            total += np.where(real, age[:, :, m], 0.0)
            largest = np.maximum(largest, np.where(real, age[:, :, m], 0.0))
            n_heard += heard[:, :, m]
            count += real
        some = count > 0
        out[:, some, 0] = total[:, some] / count[some]
        out[:, some, 1] = largest[:, some]
        out[:, some, 2] = n_heard[:, some] / count[some]
        return out.astype(np.float32)


class ControllerCore(Core):
    """What the batched training cores that run every robot's reference controller share
    (:class:`GainsCore`, ``agents.residual.ResidualCore``): the scenario and its reward window, the
    decision period, the world, the controller bank, the period's statistics, the action in force
    ``(N, l, width)`` (``width=None``: one per joint) and the (unused) recording; and the first steps of a reset."""

    INFO: str
    """the name of the attribute that ``own_info`` reports (the gains or the residual in force)"""

    def _setup(self, scenario, overrides: dict, n_envs: int, decision_dt: float, width: int | None, *, w_sync: float,
               w_u: float, reward_start: float, failure_cost: float, sync_error: str, **bank) -> None:  # fmt: skip
        """The envs' core (``envs.robosync.core.Core._build``: scenario, reward window, world), then the
        decision period, the controller bank, the action in force and the period's statistics."""
        self._build(scenario, overrides, n_envs, w_sync=w_sync, w_u=w_u, reward_start=reward_start,
                    failure_cost=failure_cost, sync_error=sync_error)  # fmt: skip
        self.steps_per_decision = check_decision_dt(decision_dt, self.scenario.control_dt)
        self.decision_dt = float(decision_dt)
        self.bank = ControllerBank(self.scenario, n_envs, **bank)
        N, l = self.n_envs, self.n_robots
        self.n_joints = nj = self.bank.n_joints
        self.action = np.zeros((N, l, nj if width is None else width))
        self.period = Period.zeros(N, l, nj)
        self._unrecorded = loop.Recording.empty(N, l, n_joints=nj)  # training records nothing; made once

    def _reset_episode(self, e: int, rng: np.random.Generator, options: dict | None) -> None:
        """Env ``e``'s new episode: the world drawn from ``rng`` (``options``: ``q0``, ``dq0``), its
        controllers restarted, no action in force."""
        q0, dq0 = split_reset_options(options)
        self.world.reset_env(e, rng, q0=q0, dq0=dq0)
        self.bank.reset([e])
        self.action[e] = 0.0

    def joint_rewards(self) -> np.ndarray:
        """Per env: the sum over the period's steps of the sum over robots (the order a loop over
        the PettingZoo env adds them in)."""
        rewards = delay_rewards(self.period.env[:, ACC_STEP_TOTAL].copy(), self.world.t, self.reward_from)
        return charge_failures(rewards, self.world, self.failure_cost * self.n_robots)

    def own_info(self) -> dict:
        """The core's action in force, under ``INFO`` (its attribute's name)."""
        return {self.INFO: getattr(self, self.INFO).copy()}


class GainsCore(ControllerCore):
    """``N`` envs of the gains task: per robot a ``(4,)`` gain action and the ``gain_obs_size(n)`` observation
    (``n`` joints per arm; tuner space: ``n`` more, ``agents.space``; ``network_obs``: :class:`NetworkView`'s
    ``NETWORK_OBS`` more at the end);
    jointly one ``(4,)`` action for all robots (``per_robot=True``: ``(l, 4)``) and the robots'
    observations concatenated. A step is one decision period of ``decision_dt`` seconds."""

    INFO = "gains"

    def __init__(self, scenario, n_envs: int = 1, decision_dt: float = 0.05, gain_range: float = 4.0,
                 per_robot: bool = False, w_sync: float = W_SYNC, w_u: float = W_U, reward_start: float = 0.0,
                 failure_cost: float = 0.0, base: dict | None = None, sync_error: str = "coupling",
                 space: TunerSpace | None = None, reward: str = "squared", swings: bool = False,
                 network_obs: bool = False, **overrides):  # fmt: skip
        if space is not None and base is not None:
            raise ValueError("give the base gains as base= (paper-style schedule) or inside space=, not both")
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; valid: {', '.join(REWARDS)}")
        self.space, self.reward = space, reward
        self.gain_range = check_gain_range(gain_range)
        self.per_robot = bool(per_robot)
        self.base, kappa = base_gains(base)
        self._setup(scenario, overrides, n_envs, decision_dt, 4, w_sync=w_sync, w_u=w_u, reward_start=reward_start,
                    failure_cost=failure_cost, sync_error=sync_error, **({} if kappa is None else {"kappa": kappa}))  # fmt: skip
        N, l, nj = self.n_envs, self.n_robots, self.n_joints
        self.K0 = self.scenario.coupling_array
        self.gains = np.broadcast_to(DEFAULT_GAINS, (N, l, 4)).copy()
        self.gobs = np.zeros((N, l, gain_obs_size(nj)), dtype=np.float32)
        self.history = None if space is None else InnovationHistory(N, l, nj)
        self.guard = TorqueGuard(self.scenario, N) if space is not None and space.guard else None
        self.swings = bool(swings)
        self.network = NetworkView(self.scenario) if network_obs else None
        width = gains_frame_size(nj, space, self.swings, network_obs)
        self.obs = self.gobs if width == self.gobs.shape[2] else np.zeros((N, l, width), dtype=np.float32)
        box = gymnasium.spaces.Box
        self.robot_action_space = box(-1.0, 1.0, (4,), np.float32)
        self.robot_observation_space = box(-np.inf, np.inf, (width,), np.float32)
        self.joint_action_space = box(-1.0, 1.0, (l, 4) if self.per_robot else (4,), np.float32)
        self.joint_observation_space = box(-np.inf, np.inf, (l * width,), np.float32)
        names = GAIN_NAMES if space is None else PARAM_NAMES
        self.action_what = f"{'per robot ' if self.per_robot else ''}log-factors in [-1, 1] of {names}"

    def reset(self, e: int, rng: np.random.Generator, options: dict | None = None) -> None:
        self._reset_episode(e, rng, options)
        self._apply([e], np.zeros((1, self.n_robots, 4)), guarded=False)  # the first step sets the gains again
        if self.guard is not None:
            self.guard.reset([e])
        self.period.clear(e)
        self._observe([e], fresh=True)

    def joint_to_robot(self, actions: np.ndarray) -> np.ndarray:
        if self.per_robot:
            return actions
        return np.repeat(actions[:, None, :], self.n_robots, axis=1)

    def _apply(self, envs, actions: np.ndarray, guarded: bool = True) -> None:
        if self.space is None:
            g = gain_schedule(actions, self.gain_range, self.base)
        else:
            guard = self.guard if guarded else None
            g = guarded_gains(self.space, guard, envs, actions, self.world.obs[envs], self.bank, self.K0)
        self.gains[envs] = g
        self.bank.set_gains(L=g[..., 0], rho=g[..., 1:3], K=self.K0 * g[..., 3:4], envs=envs)

    def step(self, actions: np.ndarray, active: np.ndarray) -> None:
        """One decision period for the ``active`` envs; ``actions`` (N, l, 4) already checked."""
        active = active & ~self.world.done
        idx = np.flatnonzero(active)
        if len(idx):
            if self.space is None:
                self.action[idx] = np.clip(actions[idx], -1.0, 1.0)
                self._apply(idx, actions[idx])
            else:  # rate-limited: the gains in force approach the command (agents.space)
                self.action[idx] = self.space.limit(self.action[idx], actions[idx])
                self._apply(idx, self.action[idx])
        self.period.clear(idx)
        left = np.where(active, self.steps_per_decision, 0).astype(np.int64)
        loop.run(self.world, self.bank, left, self.period, self._unrecorded)
        self._observe(idx)

    def _observe(self, envs, fresh: bool = False) -> None:
        gain_observations(self.world.obs, self.world.Kn, self.bank.bundle, tuple(self.period), self.action, self.gobs)
        seen = self.gobs if self.history is None else self.history.observe(self.gobs, envs, fresh)
        if self.swings:
            seen = with_swings(seen, self.period, self.n_joints)
        if self.network is not None:
            seen = np.concatenate([seen, self.network(self.world.obs)], axis=2)
        if seen is not self.obs:
            self.obs[:] = seen

    def robot_observations(self) -> np.ndarray:
        return self.obs.copy()

    def joint_observations(self) -> np.ndarray:
        return self.obs.reshape(self.n_envs, -1).copy()

    def robot_rewards(self) -> np.ndarray:
        """Per robot: its reward over the period (zero for periods ending before ``reward_start``):
        the sum of its step rewards, or with ``reward="log"`` :func:`log_reward` of them."""
        rewards = self.period.robot[:, :, ACC_REWARD].copy()
        if self.reward == "log":
            rewards = log_reward(rewards, self.period.env[:, ACC_STEPS, None] * self.scenario.control_dt)
        return charge_failures(delay_rewards(rewards, self.world.t, self.reward_from), self.world, self.failure_cost)

    def joint_rewards(self) -> np.ndarray:
        """Per env: the sum over the period's steps of the sum over robots (the order a loop over
        the PettingZoo env adds them in); with ``reward="log"`` the sum over robots of theirs."""
        if self.reward == "log":
            return self.robot_rewards().sum(axis=1)
        return super().joint_rewards()
