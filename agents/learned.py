"""Learned policies: stable-baselines3 models trained by ``robosync train`` act in the PettingZoo env,
so they enter the leaderboard like any policy.

* gains mode (``GainScheduledPolicy``): every decision period each robot's slot of the shared
  policy reads the 18 quantities its controller has (``agents.schedule``; ``6 n + 6`` for arms of
  ``n`` joints) and sets that robot's
  ``L``, ``rho1``, ``rho2`` and coupling-row scale; the reference controller acts in between. A model
  trained with ``--space tuner`` (its ``args.json`` holds the space) acts in the tuner's space,
  rate-limited and guarded as in training, on the 20-wide observation of ``agents.space`` (``7 n + 6``); one
  trained with ``--network-obs`` (``network_obs`` in its ``args.json``) also reads the network's ages
  (``agents.schedule.NetworkView``, 3 more). The
  observation and the controller step are the very kernels the training env runs
  (``gain_observations``, ``agents.loop.scheduled_step``), so the policy sees in evaluation what it saw in
  training.
* torque mode (``TorquePolicy``): pure joint torques from a fixed-size per-robot view of the
  position-only observation (:class:`TorqueView`): RL without the paper's structure. Feature set 1
  (:func:`torque_features`): own error to y_d, its change over one control period, y_d and its
  derivatives, the coupling-weighted disagreement. Feature set 2 adds a memory: a low-passed finite
  difference velocity and the coupling's sums of both disagreements (what a PD with the coupling (6) reads).
  Every feature is per joint, so arms of ``n`` joints have ``6 n`` and ``8 n`` (:func:`torque_obs_size`).

A model's observation size depends on the joint count: a model trained for arms of one joint count
refuses a scenario of another (:func:`check_model_joints`: ``args.json``'s ``n_joints``, 2 when absent,
and the model's input width), with a ValueError naming both.
* residual mode (``agents.residual.ResidualPolicy``): a bounded torque added to the reference controller's.

**Portable arithmetic.** A PPO model acts through ``agents.actor.Actor``: its mean action from the
network's weights in float64 loops of a fixed order, not through torch, the same bits on every CPU
(``agents.actor``); a recurrent torque model (``robosync train --algo recurrent-ppo``: sb3-contrib's
``RecurrentPPO``) or gains model (``--backend rllib --algo recurrent-ppo``: RLlib's LSTM) through
``agents.recurrent.RecurrentActor``, its LSTM's hidden state one per robot, zero at each episode's start
(``reset``), step by step or batched alike. Other algorithms (SAC) act through
``predict``: their records reproduce on the CPU they were made on.

Built-in ``ppo-gains``, ``ppo-torque``, ``ppo-residual``, ``ppo-gains-v2`` and ``dagger-adaptive`` load the committed models in
``agents/artifacts/``; ``ROBOSYNC_MODEL=<run folder> robosync leaderboard --policy agents.learned:make`` scores any run.
Loading a model unpickles parts of it (stable-baselines3 ``load``, VecNormalize statistics): load
only files you trust.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import numba
import numpy as np

from agents import loop
from agents.actor import (  # noqa: F401 - MLPActor, model_width, save_actor: this module's public names, at home in actor
    Actor,
    MLPActor,
    Normalizer,
    check_model_joints,
    check_model_width,
    load_actor,
    model_width,
    save_actor,
)
from agents.control import coupled_reference
from agents.history import FrameStack, StackedView, stacked_size
from agents.loop import Period, scheduled_step_one
from agents.recurrent import RecurrentActor
from agents.reference import ControllerBank, scenario_of
from agents.residual import ResidualPolicy
from agents.schedule import (
    ControllerPolicy,
    NetworkView,
    base_gains,
    gain_obs_size,
    gain_observations,
    gain_schedule,
    gains_frame_size,
    with_swings,
)
from agents.space import InnovationHistory, TorqueGuard, TunerSpace, guarded_gains
from envs.robosync.layout import ObsLayout, agent_names

MODEL_ENV_VAR = "ROBOSYNC_MODEL"
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
"""the committed models (``ppo-gains``, ``ppo-torque``, ``ppo-residual``), beside the code that loads them"""
MODEL_FILES = ("args.json", "model.zip", "vecnormalize.pkl")
ACTOR_FILES = ("args.json", "actor.npz")
"""the files of an RLlib run's policy (``robosync train --backend rllib``)"""
TORQUE_OBS = 12
"""size of the per-robot torque-mode features of set 1 for the paper's 2-joint arms"""
TORQUE_OBS_2 = 16
"""size of feature set 2 (:class:`TorqueView`) for the paper's 2-joint arms"""
TORQUE_PER_JOINT = {1: 6, 2: 8, 3: 9}
"""per feature set, its numbers per joint: every feature is a per-joint quantity (:func:`torque_obs_size`)"""


def torque_obs_size(version: int, n_joints: int = 2) -> int:
    """Size of the per-robot torque features of set ``version`` for arms of ``n_joints`` joints (12 and 16
    for 2)."""
    return TORQUE_PER_JOINT[version] * int(n_joints)


VELOCITY_CUTOFF = 500.0
"""[rad/s]: the low-pass of feature set 2's finite-difference velocity (that of the ``pd`` baseline)"""
INTEGRAL_LEAK = 2.0
"""[1/s]: feature set 3's integral of the error forgets at this rate (a time constant of 0.5 s)"""


def torque_features(obs: np.ndarray, q_prev: np.ndarray, Kn: np.ndarray, control_dt: float) -> np.ndarray:
    """Per-robot torque-mode features ``(l, 6 n)`` from per-agent observations ``obs`` (l, width) and the
    measured q one control period earlier ``q_prev`` (l, n), ``n`` joints: ``[q - y_d (n), (q - q_prev) /
    control_dt (n), y_d, dy_d, ddy_d (3 n), sum_j Kn_ij (q_i - q_j) (n)]`` (``n = 2``: 12 numbers)."""
    nj = q_prev.shape[1]
    layout = ObsLayout(len(obs), n_joints=nj)
    q = obs[:, layout.own_q].astype(np.float64)
    ref = obs[0, layout.reference].astype(np.float64)
    out = np.empty((len(q), torque_obs_size(1, nj)), dtype=np.float32)
    out[:, 0:nj] = q - ref[0:nj]
    out[:, nj : 2 * nj] = (q - q_prev) * (1.0 / control_dt)  # 1 / 1e-3 is 1000.0 exactly, as the committed model saw
    out[:, 2 * nj : 5 * nj] = ref
    _disagreement(Kn, q, out)
    return out


@numba.njit(cache=True)
def _disagreement(Kn, q, out):
    """``out[:, 5 n : 6 n] = sum_j Kn_ij (q_i - q_j)`` as ``(sum_j Kn_ij) q_i - sum_j Kn_ij q_j``, summed in
    index order (``Kn @ q`` would go through BLAS, whose kernels differ by CPU in the last bits)."""
    n, nj = q.shape
    for i in range(n):
        deg = 0.0
        for j in range(n):
            deg += Kn[i, j]
        for k in range(nj):
            acc = 0.0
            for j in range(n):
                acc += Kn[i, j] * q[j, k]
            out[i, 5 * nj + k] = np.float32(deg * q[i, k] - acc)


@numba.njit(cache=True)
def _coupling_sums(K, q, w, out_q, out_w):
    """``out_q[e, i] = sum_j K_ij (q_i - q_j)`` and the same of ``w`` (N, l, n), eq. (6)'s sums
    (``coupled_reference`` with a zero reference gives their negatives)."""
    nj = q.shape[2]
    zero = np.zeros((3, nj))
    for e in range(q.shape[0]):
        coupled_reference(K, q[e], w[e], zero, out_q[e], out_w[e])
        for i in range(q.shape[1]):
            for k in range(nj):
                out_q[e, i, k] = -out_q[e, i, k]
                out_w[e, i, k] = -out_w[e, i, k]


class TorqueView:
    """Per-robot torque-mode features of ``n_envs`` envs and the memory they need; ``version`` 1:
    :func:`torque_features` (12); version 2 (16, per robot):

    | index | quantity | unit |
    |---|---|---|
    | 0-1 | ``q - y_d`` (measured) | rad |
    | 2-3 | ``w - dy_d``, ``w``: finite difference of q low-passed at ``VELOCITY_CUTOFF`` (0 on the first sample) | rad/s |
    | 4-9 | ``y_d``, ``dy_d``, ``ddy_d`` | rad, rad/s, rad/s^2 |
    | 10-11 | ``sum_j K_ij (q_i - q_j)`` (the scenario's ``K_cp``) | rad |
    | 12-13 | ``sum_j K_ij (w_i - w_j)`` | rad/s |
    | 14-15 | ``q`` (measured) | rad |
    | 16-17 | version 3 only: ``integral of (q - y_d) dt``, leaking at ``INTEGRAL_LEAK`` (0 on the first sample) | rad s |

    The tables are those of the paper's 2-joint arms; with ``n`` joints every two-row block has ``n``
    rows (:func:`torque_obs_size`: ``6 n``, ``8 n`` and ``9 n`` numbers). Version 3's integral gives a
    policy integral action: what a model mismatch (a payload, heterogeneous arms) needs beyond a PD. ``reset(envs)`` forgets the memory of those envs (their next sample is a first one)."""

    def __init__(self, n_envs: int, scenario, version: int = 2):
        if version not in TORQUE_PER_JOINT:
            raise ValueError(f"torque feature set must be one of {sorted(TORQUE_PER_JOINT)}, got {version!r}")
        n, nj = scenario.n_robots, scenario.nominal.n_links
        if np.asarray(scenario.senders).size:
            raise ValueError("the torque features read every robot's own measurement; on a network (Scenario.network, "
                             "suite v2) each robot has only what it received, which they do not model yet")  # fmt: skip
        self.n_joints = nj
        self.version, self.size = version, torque_obs_size(version, nj)
        self.K, self.Kn, self.dt = scenario.coupling_array, scenario.coupling_weights, scenario.control_dt
        self.a = math.exp(-VELOCITY_CUTOFF * self.dt)  # libm: the same bits on every CPU
        self.layout = ObsLayout(n, n_joints=nj)
        self.leak = math.exp(-INTEGRAL_LEAK * self.dt)
        self.q_prev, self.w, self.i = np.zeros((n_envs, n, nj)), np.zeros((n_envs, n, nj)), np.zeros((n_envs, n, nj))
        self.fresh = np.ones(n_envs, dtype=bool)

    def reset(self, envs=slice(None)) -> None:
        self.fresh[envs] = True

    def __call__(self, obs: np.ndarray, envs=None) -> np.ndarray:
        """Features ``(N, l, size)`` float32 of per-agent observations ``obs`` (N, l, width); ``envs``
        (a mask): only those envs' features, and only their memory moves on."""
        sel = slice(None) if envs is None else np.flatnonzero(envs)
        obs = obs[sel]
        q = obs[:, :, self.layout.own_q].astype(np.float64)
        nj = self.n_joints
        fresh = self.fresh[sel]
        q_prev = np.where(fresh[:, None, None], q, self.q_prev[sel])
        if self.version == 1:
            out = np.stack([torque_features(obs[e], q_prev[e], self.Kn, self.dt) for e in range(len(obs))])
        else:
            ref = obs[:, :, self.layout.reference].astype(np.float64)  # y_d, dy_d, ddy_d
            w = self.a * self.w[sel] + (1.0 - self.a) * (q - q_prev) * (1.0 / self.dt)
            w[fresh] = 0.0
            sq, sw = np.empty_like(q), np.empty_like(q)
            _coupling_sums(self.K, q, w, sq, sw)
            parts = [q - ref[..., 0:nj], w - ref[..., nj : 2 * nj], ref, sq, sw, q]
            if self.version == 3:
                i = self.leak * self.i[sel] + self.dt * parts[0]
                i[fresh] = 0.0
                parts.append(i)
                self.i[sel] = i
            out = np.concatenate(parts, axis=-1).astype(np.float32)
            self.w[sel] = w
        self.q_prev[sel] = q
        self.fresh[sel] = False
        return out


class GainScheduledPolicy(ControllerPolicy):
    """The shared gains policy of every robot driving its own reference controller (module docstring)."""

    def __init__(self, env, model, normalizer=None, decision_dt: float = 0.05, gain_range: float = 4.0,
                 base: dict | None = None, space: TunerSpace | None = None, history: int = 1, swings: bool = False,
                 network_obs: bool = False):  # fmt: skip
        scenario = scenario_of(env)
        nj = scenario.nominal.n_links
        self.swings = bool(swings)
        self.network_obs = bool(network_obs)

        def frame_of(n: int) -> int:
            return gains_frame_size(n, space, self.swings, self.network_obs)

        check_model_width(model, lambda n: stacked_size(frame_of(n), history), scenario, "this gains model")
        self.space = space
        self.history = None if space is None else InnovationHistory(1, scenario.n_robots, nj)
        self.network = NetworkView(scenario) if network_obs else None
        self.stack = FrameStack(1, scenario.n_robots, frame_of(nj), history) if history > 1 else None
        self.guard = TorqueGuard(scenario, 1) if space is not None and space.guard else None
        self.gain_range = float(gain_range)
        self.base, kappa = base_gains(base)
        self.scenario, self.kappa = scenario, {} if kappa is None else {"kappa": kappa}
        self._setup(scenario, _own_state(model), normalizer, decision_dt, 4, **self.kappa)
        self.K0 = scenario.coupling_array
        self.gobs = np.zeros((1, self.n, gain_obs_size(nj)), dtype=np.float32)
        self.gains = np.zeros((self.n, 4))
        self.reset()

    def reset(self, seed=None) -> None:
        """Forget the episode (deterministic: ``seed`` is not used)."""
        super().reset()
        if hasattr(self.model, "reset"):  # a recurrent actor (an RLlib LSTM run) forgets its hidden state
            self.model.reset()
        self._set(np.zeros((self.n, 4)))
        if self.stack is not None:
            self.stack.reset()
        if self.guard is not None:
            self.guard.reset([0])

    def _set(self, action: np.ndarray, obs: np.ndarray | None = None) -> None:
        """The gains of ``action`` (l, 4); the guard's, if any, at the observations ``obs`` (1, l, width)."""
        if self.space is None:
            g = gain_schedule(action, self.gain_range, self.base)
        else:
            guard = None if obs is None else self.guard
            g = guarded_gains(self.space, guard, [0], action[None], obs, self.bank, self.K0)[0]
        self.gains = g
        self.bank.set_gains(L=g[:, 0], rho=g[:, 1:3], K=self.K0 * g[:, 3:4], envs=[0])

    def act(self, observations: dict) -> dict:
        obs = np.stack([observations[a] for a in self.agents])[None]
        if self.steps % self.steps_per_decision == 0:
            b = self.bank
            gain_observations(obs, self.Kn, b.bundle, tuple(self.period), self.action, self.gobs)
            seen = self.gobs if self.history is None else self.history.observe(self.gobs, [0], self.steps == 0)
            if self.swings:
                seen = with_swings(seen, self.period, self.n_joints)
            if self.network is not None:  # as the training env appends it (agents.schedule.GainsCore)
                seen = np.concatenate([seen, self.network(obs)], axis=2)
            if self.stack is not None:
                seen = self.stack(seen)
            action, _ = self.model.predict(self.normalize(seen[0]), deterministic=True)
            action = np.asarray(action, dtype=np.float64).reshape(self.n, 4)
            if self.space is None:
                action = np.clip(action, -1.0, 1.0)
            else:  # rate-limited, as in training (agents.space)
                action = self.space.limit(self.action[0], action)
            self.action[0] = action
            self._set(action, obs)
            self.period.clear()
        scheduled_step_one(obs[0], self._y, self._r, self.bank.bundle, tuple(self.period), self._tau)
        self.steps += 1
        return dict(zip(self.agents, self._tau.astype(np.float32)))


    def batched(self, n_envs: int) -> BatchedGains:
        """The same policy on ``n_envs`` envs at once (``baselines.protocol.rollout``'s batched form)."""
        return BatchedGains(self, n_envs)


class BatchedGains:
    """:class:`GainScheduledPolicy` on ``n_envs`` envs of a batched world at once, each env as the policy alone
    would act in it: its own controllers, period, memory, guard and action in force, the model on every live
    env's rows (row by row, ``agents.actor``: the same bits), and the compiled closed loop of ``agents.loop``
    between decisions, as ``agents.loop.run_scheduled`` runs ``adaptive``'s."""

    def __init__(self, policy: GainScheduledPolicy, n_envs: int):
        p, N = policy, int(n_envs)
        n, nj = p.n, p.n_joints
        self.policy, self.n_envs = p, N
        self.bank = ControllerBank(p.scenario, N, **p.kappa)
        self.period = Period.zeros(N, n, nj)
        self.action = np.zeros((N, n, 4))
        self.gobs = np.zeros((N, n, gain_obs_size(nj)), dtype=np.float32)
        self.history = None if p.history is None else InnovationHistory(N, n, nj)
        self.stack = None if p.stack is None else FrameStack(N, n, p.stack.size, p.stack.k)
        self.guard = None if p.guard is None else TorqueGuard(p.scenario, N)
        # a recurrent actor's memory: one row per robot of every env, zero at the start, moved on where it decides
        self.memory = p.model.initial_state(N * n) if hasattr(p.model, "initial_state") else None
        self.decisions = 0
        self._set(np.arange(N), self.action, None)

    def _set(self, envs: np.ndarray, action: np.ndarray, obs: np.ndarray | None) -> None:
        """The gains of ``action`` (len(envs), l, 4) for the envs ``envs``, guarded at ``obs`` (None: unguarded)."""
        p = self.policy
        if p.space is None:
            g = gain_schedule(action, p.gain_range, p.base)
        else:
            g = guarded_gains(p.space, None if obs is None else self.guard, envs, action, obs, self.bank, p.K0)
        self.bank.set_gains(L=g[..., 0], rho=g[..., 1:3], K=p.K0 * g[..., 3:4], envs=envs)

    def decide(self, obs: np.ndarray, envs: np.ndarray) -> None:
        """A decision of the live envs ``envs`` (indices) from the observations ``obs`` (N, l, width)."""
        p = self.policy
        gain_observations(obs, p.Kn, self.bank.bundle, tuple(self.period), self.action, self.gobs)
        seen = self.gobs if self.history is None else self.history.observe(self.gobs, envs, self.decisions == 0)
        if p.swings:  # the period just run, of every env (the live ones' rows are taken below)
            seen = with_swings(seen, self.period, p.n_joints)
        if p.network is not None:
            seen = np.concatenate([seen, p.network(obs)], axis=2)
        if self.stack is None:
            seen = seen[envs]
        else:
            live = np.zeros(self.n_envs, dtype=bool)
            live[envs] = True
            seen = self.stack(seen[envs], live)
        x = p.normalize(seen.reshape(-1, seen.shape[-1]))
        if self.memory is None:
            action, _ = p.model.predict(x, deterministic=True)
        else:  # the live envs' robots' rows of the memory
            rows = (np.asarray(envs)[:, None] * p.n + np.arange(p.n)).ravel()
            action, state = p.model.predict(x, tuple(s[rows] for s in self.memory), deterministic=True)
            for mine, moved in zip(self.memory, state):
                mine[rows] = moved
        action = np.asarray(action, dtype=np.float64).reshape(len(envs), p.n, 4)
        action = np.clip(action, -1.0, 1.0) if p.space is None else p.space.limit(self.action[envs], action)
        self.action[envs] = action
        self._set(envs, action, obs[envs])
        self.decisions += 1

    def run_batched(self, world, rec: loop.Recording) -> None:
        """The batched form's run path (``baselines.protocol.rollout.BatchedForm``): every env of ``world`` to the
        end of its episode, a decision then ``steps_per_decision`` compiled control steps at a time."""
        steps = self.policy.steps_per_decision
        while True:
            live = ~world.done & (rec.bad == 0)
            if not live.any():
                return
            self.decide(world.obs, np.flatnonzero(live))
            self.period.clear()
            loop.run(world, self.bank, np.where(live, steps, 0).astype(np.int64), self.period, rec)


class TorquePolicy:
    """The shared torque policy of every robot (module docstring), actions in [-1, 1] x torque limit,
    on the features of :class:`TorqueView` (``features``: its version), the last ``history`` of them stacked
    (``agents.history``)."""

    def __init__(self, env, model, normalizer=None, features: int = 1, history: int = 1, actions: bool = False):
        scenario = scenario_of(env)
        check_model_width(model, lambda n: stacked_size((torque_obs_size(features, n) + n * actions), history),
                          scenario, "this torque model")  # fmt: skip
        self.n, self.n_joints = scenario.n_robots, scenario.nominal.n_links
        self.agents = agent_names(self.n)
        self.model, self.normalize = _own_state(model), normalizer or (lambda o: o)
        self.limit = scenario.torque_limit
        self.scenario, self.frames = scenario, (features, history, self.n_joints * actions)
        self.view = self._view(1)
        self.reset()

    def _view(self, n_envs: int) -> StackedView:
        features, history, n_actions = self.frames
        return StackedView(TorqueView(n_envs, self.scenario, features), n_envs, self.n, history, n_actions)

    def batched(self, n_envs: int) -> BatchedTorque:
        """The same policy on ``n_envs`` envs at once (``baselines.protocol.rollout``'s batched form)."""
        return BatchedTorque(self, n_envs)

    def reset(self, seed=None) -> None:
        self.view.reset()
        if hasattr(self.model, "reset"):  # a recurrent actor forgets its hidden state
            self.model.reset()

    def act(self, observations: dict) -> dict:
        obs = np.stack([observations[a] for a in self.agents])
        feats = self.view(obs[None])[0]
        return dict(zip(self.agents, self.torques(self.view, feats[None])[0].astype(np.float32)))

    def torques(self, view: StackedView, feats: np.ndarray, model=None) -> np.ndarray:
        """The torques [N m] (N, l, n) float64 of the model (``model``: that one, e.g. a batched form's own
        recurrent state) on the features ``feats`` (N, l, size) of ``view``, which is told the actions (its
        frames may end with them)."""
        model = self.model if model is None else model
        action, _ = model.predict(self.normalize(feats.reshape(-1, feats.shape[-1])), deterministic=True)
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(len(feats), self.n, self.n_joints), -1.0, 1.0)
        view.acted(action)
        return action * self.limit


class BatchedTorque:
    """:class:`TorquePolicy` on ``n_envs`` envs of a batched world at once, each env as the policy alone
    would act in it (rows of the MLP, of a recurrent actor's cell and every feature are per env: the same
    bits). A recurrent actor keeps one hidden state per robot of every env, its own, zero at the start."""

    def __init__(self, policy: TorquePolicy, n_envs: int):
        self.policy, self.view = policy, policy._view(n_envs)
        self.model = _own_state(policy.model)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Torques (N, l, n) [N m] of the world's observations ``obs`` (N, l, width)."""
        return self.policy.torques(self.view, self.view(obs), self.model)


def _own_state(model):
    """``model``, or for a recurrent actor (``agents.recurrent.RecurrentActor``) a copy with a hidden state of
    its own (its weights shared): policies built from one loaded model never share a memory."""
    return model.fresh() if hasattr(model, "fresh") else model


def load(path: str | os.PathLike):
    """A policy factory ``make(env)`` for the model saved by ``robosync train`` in ``path`` (a run folder
    or its ``best/`` checkpoint holding ``args.json`` and ``model.zip`` + ``vecnormalize.pkl`` (SB3) or
    ``actor.npz`` (RLlib: the actor's layers and observation statistics, loaded without Ray or torch))."""
    run = Path(path)
    if (run / "actor.npz").is_file() and not (run / "model.zip").is_file():
        args = json.loads((run / "args.json").read_text())
        model, normalizer = load_actor(run / "actor.npz")
        files = ACTOR_FILES
    else:
        from stable_baselines3 import PPO, SAC

        if not (run / "model.zip").is_file():
            raise ValueError(f"no model.zip or actor.npz in {run}: give a run folder written by `robosync train`")
        args = json.loads((run / "args.json").read_text())
        if args["algo"] == "recurrent-ppo":  # the [rl] extra's sb3-contrib
            from sb3_contrib import RecurrentPPO

            model = RecurrentActor.from_recurrent_ppo(RecurrentPPO.load(run / "model.zip", device="cpu"))
        else:
            model = {"ppo": PPO, "sac": SAC}[args["algo"]].load(run / "model.zip", device="cpu")
        if args["algo"] == "ppo":
            model = Actor(model)
        normalizer = Normalizer(run / "vecnormalize.pkl")
        files = MODEL_FILES

    space = args.get("space")  # a tuner run saves the space itself; "paper" or absent: the paper-style schedule
    space = TunerSpace.from_json(space) if isinstance(space, dict) else None

    def make(env):
        check_model_joints(args.get("n_joints", 2), scenario_of(env), f"the model in {run}")
        if args["mode"] == "torque":
            return TorquePolicy(env, model, normalizer, features=args.get("torque_features", 1),
                                history=args.get("history", 1), actions=args.get("history_actions", False))  # fmt: skip
        if args["mode"] == "residual":
            return ResidualPolicy(env, model, normalizer, decision_dt=args["decision_dt"],
                                  residual_limit=args["residual_limit"])  # fmt: skip
        return GainScheduledPolicy(env, model, normalizer, decision_dt=args["decision_dt"],
                                   gain_range=args["gain_range"], base=args.get("base"), space=space,
                                   history=args.get("history", 1), swings=args.get("torque_swings", False),
                                   network_obs=args.get("network_obs", False))  # fmt: skip

    make.version = lambda: files_version(run, files)
    make.batched = args["mode"] in ("torque", "gains")  # .batched(n_envs): every seed of a scenario as one world
    return make


def files_version(run: Path, files=MODEL_FILES) -> str:
    """sha256 of a run folder's model files: the leaderboard keys stored results by it."""
    h = hashlib.sha256()
    for name in files:
        f = Path(run) / name
        h.update(name.encode() + b"\0" + (f.read_bytes() if f.is_file() else b"missing") + b"\0")
    return h.hexdigest()


def make(env):
    """Leaderboard entry: ``--policy agents.learned:make`` with ``ROBOSYNC_MODEL=<run folder>``."""
    path = os.environ.get(MODEL_ENV_VAR)
    if not path:
        raise ValueError(f"set {MODEL_ENV_VAR} to the run folder written by `robosync train` (holding model.zip)")
    return load(path)(env)


def _env_model_version() -> str:
    run = Path(os.environ.get(MODEL_ENV_VAR, "unset"))
    rllib = (run / "actor.npz").is_file() and not (run / "model.zip").is_file()
    return files_version(run, ACTOR_FILES if rllib else MODEL_FILES)


make.version = _env_model_version

_COMMITTED: dict = {}


def _committed(name: str):
    if name not in _COMMITTED:
        _COMMITTED[name] = load(ARTIFACTS / name)
    return _COMMITTED[name]


COMMITTED_MODELS = {
    "ppo-gains": {2: "ppo-gains", 3: "ppo-gains-3link"},
    "ppo-gains-lag": {2: "ppo-gains-lag", 3: "ppo-gains-3link"},
    "ppo-torque": {2: "ppo-torque", 3: "ppo-torque-3link"},
    "ppo-residual": {2: "ppo-residual", 3: "ppo-residual-3link"},
    "ppo-gains-v2": {2: "ppo-gains-v2", 3: "ppo-gains-v2-3link"},
    "dagger-adaptive": {2: "dagger-adaptive", 3: "dagger-adaptive-3link"},
}
"""The learned built-ins' committed models (folders of ``agents/artifacts``) by the arms' joint count:
the observation's size is set by the joint count, so each arm type has its own network. The 2-joint
models were trained on suite v0's scenarios (``ppo-gains-lag``'s on v1's nine 2-joint ones, ``delayed`` weighted),
the 3-joint ones on ``nominal3`` and ``ring3link``; ``ppo-gains-v2``'s on suite v2's (its twelve scenarios of
2-joint arms; ``nominal3`` and ``ring3link``), warm started from ``ppo-gains``' and scheduled around
``adaptive-v2``'s quiet set, the network's ages in their view. ``dagger-adaptive`` is a torque policy distilled
from ``adaptive`` by DAgger, with no RL step: its 2-joint model on suite v1's eight 2-joint scenarios of four or
sixteen robots, its 3-joint one on ``nominal3`` and ``ring3link`` in 10 s episodes (docs/experiments.md)."""


def _builtin(name: str, what: str, batched: bool = False):
    """The factory of the learned built-in ``name``: the committed model of the scenario's joint count.
    Its ``version()`` hashes every model it holds, so a new or retrained one re-scores its records.
    ``batched``: the board runs its models in their batched form (every seed of a scenario as one world, the
    records bit for bit those of the episodes one by one, ``BatchedGains``); without it, episode by episode."""
    models = COMMITTED_MODELS[name]

    def make(env):
        n = scenario_of(env).nominal.n_links
        if n not in models:
            raise ValueError(f"{name} has models for arms of {sorted(models)} joints; this scenario's arms have {n} "
                             f"joints: train one with `robosync train` on {n}-joint arms")  # fmt: skip
        return _committed(models[n])(env)

    make.__name__ = make.__qualname__ = "make_" + name.replace("-", "_")
    make.__doc__ = (f"Built-in ``{name}``: {what}, the committed model for the scenario's joint count "
                    f"(``agents/artifacts/``: {', '.join(f'{models[n]} for {n} joints' for n in sorted(models))}).")  # fmt: skip
    make.version = lambda: " ".join(files_version(ARTIFACTS / models[n]) for n in sorted(models))
    make.batched = batched
    return make


make_ppo_gains = _builtin("ppo-gains", "the per-robot gains of the reference controller")
make_ppo_gains_lag = _builtin("ppo-gains-lag", "ppo-gains warm-started with delayed weighted and the torque swings")
make_ppo_torque = _builtin("ppo-torque", "joint torques from position-only features")
make_ppo_residual = _builtin("ppo-residual", "a bounded torque added to the reference controller's")
make_dagger_adaptive = _builtin("dagger-adaptive", "joint torques from positions, adaptive distilled by DAgger",
                                batched=True)
make_ppo_gains_v2 = _builtin("ppo-gains-v2", "the per-robot gains of the reference controller, trained on suite v2",
                             batched=True)
