"""The closed loop, compiled: the reference controller and the plants of ``N`` envs in one call.

One loop serves everything that runs the paper's controller over a batched world: the gains envs
(``agents.schedule.GainsCore``, a decision period at a time), the leaderboard's batched
evaluation (``baselines.protocol.rollout``, whole episodes with every step recorded) and gain
schedulers that reset the gains between decision periods (:func:`run_scheduled`, ``agents.adaptive``). Per control
step and env: the controller reads the agents' observation as the PettingZoo env hands it
(float32), :func:`scheduled_step` runs the observer and eqs. (6), (14), (15) and rounds the torque
to float32 as an action is, the world's :func:`env_step` applies it. So env ``e`` of the loop is,
bit for bit, the controller acting through ``robosync_v0.parallel_env`` on that episode.

A residual (``run(..., residual=...)``, ``agents.residual``) adds a torque per robot to the
controller's before the rounding; the observer is then fed the total applied torque.

A recorded run (``Recording`` with ``T > 0`` steps) stops an env whose command is not finite
(``bad[e] = 1``, nothing applied), as the env's action check would stop the per-step episode.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from agents.control import (
    CHAIN,
    DT,
    LIMIT,
    T_ON,
    BankArrays,
    arm_input_term,
    chain_input_term,
    controller_step,
    read_received,
)
from envs.robosync.chain import WORK_COLS, mass_matrix_in
from envs.robosync.dynamics import mass_matrix
from envs.robosync.layout import obs_offsets
from envs.robosync.plant import clip_torque, switched_on
from envs.robosync.world import (
    PARALLEL_FROM,
    STEP,
    WorldArrays,
    X,
    env_step,
    episode_over,
    noise_ready,
    observe,
    state_columns,
)

ACC_REWARD, ACC_SATURATED, ACC_INNOVATION = 0, 1, 2  # columns of Period.robot (innovation: one per joint)
ACC_STEP_TOTAL, ACC_STEPS = 0, 1  # columns of Period.env


@numba.njit(cache=True)
def acc_swings(n_joints):
    """The column of Period.robot that counts a robot's torque swings (after the ``n_joints`` innovations);
    the ``n_joints`` after it hold the torques it applied at the period's last step."""
    return ACC_INNOVATION + n_joints


class Period(NamedTuple):
    """What a decision period gathers: per robot (N, l, 3 + 2 n) its summed reward, the steps with a
    saturated joint, the summed squared innovation per joint, the steps whose applied torque swung by more
    than the torque limit on some joint since the step before (the period's first step is not compared)
    and, for that comparison, the torques per joint of the last step; per env (N, 2) the sum over the
    steps of the sum over robots of the reward (the order a loop over the PettingZoo env adds them
    in) and the steps taken. Passed to kernels as a plain tuple."""

    robot: np.ndarray
    env: np.ndarray

    @classmethod
    def zeros(cls, n_envs: int, n_robots: int, n_joints: int = 2) -> Period:
        return cls(np.zeros((n_envs, n_robots, acc_swings(n_joints) + 1 + n_joints)), np.zeros((n_envs, 2)))

    def clear(self, envs=slice(None)) -> None:
        self.robot[envs] = 0.0
        self.env[envs] = 0.0


class Recording(NamedTuple):
    """What a recorded run keeps of every control step (time after the step), per env (``n`` joints
    per robot): ``q`` (N, T, l, n) true positions, ``y_d`` (N, T, n), ``applied`` and ``pert`` (N, T,
    l, n) [N m], ``saturated`` (N, T, l) bool; ``bad`` (N,) 1 where the command was not finite (the env
    stopped before applying it) and ``bad_tau`` (N, l, n) that command. ``T = 0``: nothing recorded,
    nothing stopped."""

    q: np.ndarray
    y_d: np.ndarray
    applied: np.ndarray
    pert: np.ndarray
    saturated: np.ndarray
    bad: np.ndarray
    bad_tau: np.ndarray

    @classmethod
    def empty(cls, n_envs: int, n_robots: int, n_steps: int = 0, n_joints: int = 2) -> Recording:
        N, T, l, n = n_envs, n_steps, n_robots, n_joints
        return cls(np.zeros((N, T, l, n)), np.zeros((N, T, n)), np.zeros((N, T, l, n)), np.zeros((N, T, l, n)),
                   np.zeros((N, T, l), dtype=np.bool_), np.zeros(N, dtype=np.int64), np.zeros((N, l, n)))  # fmt: skip


@numba.njit(cache=True)
def read_obs(o, y, r):
    """Measured positions ``y`` (l, n) and reference rows ``r`` (3, n) from per-agent observations
    ``o`` (l, width) (``envs.robosync.layout``)."""
    nj = y.shape[1]
    own_q, y_d, _, _, _ = obs_offsets(nj)
    for i in range(y.shape[0]):
        for k in range(nj):
            y[i, k] = o[i, own_q + k]
    for row in range(3):
        for k in range(nj):
            r[row, k] = o[0, y_d + nj * row + k]


NO_RESIDUAL = np.zeros((0, 2))
"""the residual of the plain controller: none (``add_residual`` skips a robot whose residual is exactly 0)"""


@numba.njit(cache=True)
def add_residual(e, y, res, on, b, tau):
    """Add the residual torques ``res`` (l, n) [N m] to the controller's ``tau`` (l, n) of env ``e`` and
    feed the observer the total it will apply: the input term ``beta_e(y) tau_applied`` of
    :func:`controller_step`, recomputed from the saturated (and ``t_on``-gated, ``on``) sum (the paper
    arm's ``arm_input_term``, or the n-link chain's ``chain_input_term``). A robot whose residual is exactly
    zero is left as the controller made it, bit for bit."""
    if res.shape[0] == 0:
        return
    limit = b.ccfg[LIMIT]
    nj = tau.shape[1]
    chain = b.ccfg[CHAIN] != 0.0
    m = nj if chain else 0  # the chain's scratch
    M, work, applied = np.empty((m, m)), np.zeros((m, WORK_COLS)), np.empty(m)
    for i in range(res.shape[0]):
        zero = True
        for k in range(nj):
            zero = zero and res[i, k] == 0.0
        if zero:
            continue
        for k in range(nj):
            tau[i, k] += res[i, k]
        if chain:
            mass_matrix_in(y[i], b.links_nominal, work, M)
            chain_input_term(M, tau[i], on, limit, applied, b.u[e, nj * i : nj * (i + 1)])
            continue
        m11, m12, m22 = mass_matrix(y[i, 1], b.P_nominal)
        arm_input_term(tau[i], on, limit, m11, m12, m22, b.u[e, 2 * i : 2 * i + 2])


@numba.njit(cache=True)
def scheduled_step(e, y, r, b, p, res, tau):
    """One control period of env ``e``'s controllers (bundle ``b``) from the measurement ``y`` and
    reference rows ``r`` as an agent reads them: the innovation ``y - (z1^ + dt z2^)`` and the
    saturation counts of the decision period into ``p`` (:class:`Period`), then :func:`controller_step`
    (plus the residual torques ``res`` (l, n), or none: ``NO_RESIDUAL``) into ``tau``, rounded to
    float32 as an action is, and the torque swings (:class:`Period`). The loop and ``agents.learned`` both
    step with it."""
    l, nj = y.shape
    ccfg = b.ccfg
    if b.started[e]:
        for i in range(l):
            for k in range(nj):
                c = nj * i + k
                d = y[i, k] - (b.est[e, 0, c] + ccfg[DT] * b.est[e, 1, c])  # innovation: y_k - (z1^ + dt z2^)_{k-1}
                p.robot[e, i, ACC_INNOVATION + k] += d * d
    on = switched_on(b.steps[e], ccfg[DT], ccfg[T_ON])
    controller_step(e, y, r, b, tau)
    add_residual(e, y, res, on, b, tau)
    swings, first = acc_swings(nj), p.env[e, ACC_STEPS] == 0.0
    for i in range(l):
        sat, swung = False, False
        for k in range(nj):
            tau[i, k] = np.float32(tau[i, k])
            applied, clipped = clip_torque(tau[i, k], ccfg[LIMIT]) if on else (0.0, False)
            sat = sat or clipped
            swung = swung or (not first and abs(applied - p.robot[e, i, swings + 1 + k]) > ccfg[LIMIT])
            p.robot[e, i, swings + 1 + k] = applied
        if sat:
            p.robot[e, i, ACC_SATURATED] += 1.0
        if swung:
            p.robot[e, i, swings] += 1.0
    p.env[e, ACC_STEPS] += 1.0


@numba.njit(cache=True)
def scheduled_step_one(o, y, r, bt, pt, tau):
    """:func:`scheduled_step` of env 0 from Python from the agents' observations ``o`` (l, width), read into
    ``y``, ``r`` (``bt``: ``ControllerBank.bundle``, ``pt``: a Period)."""
    b = BankArrays(*bt)
    read_obs(o, y, r)
    read_received(o, 0, b)
    scheduled_step(0, y, r, b, Period(*pt), NO_RESIDUAL, tau)


@numba.njit(cache=True)
def residual_step_one(o, y, r, bt, pt, res, tau):
    """:func:`scheduled_step_one` with the residual torques ``res`` (l, n) [N m] (``agents.residual``)."""
    b = BankArrays(*bt)
    read_obs(o, y, r)
    read_received(o, 0, b)
    scheduled_step(0, y, r, b, Period(*pt), res, tau)


@numba.njit(cache=True)
def record_step(e, w, rec):
    """Record env ``e``'s step just taken into ``rec`` (:class:`Recording`): the true positions, the applied and
    external torques, the saturation and ``y_d``; every compiled closed loop records through it."""
    k = w.flags[e, STEP] - 1
    s = w.state[e]
    nj = w.ref.shape[2]
    col = state_columns(nj)
    for i in range(s.shape[0]):
        for c in range(nj):
            rec.q[e, k, i, c] = s[i, X + c]
            rec.applied[e, k, i, c] = s[i, col.APPLIED + c]
            rec.pert[e, k, i, c] = s[i, col.PERT + c]
        rec.saturated[e, k, i] = s[i, col.SATURATED] != 0.0
    for c in range(nj):
        rec.y_d[e, k, c] = w.ref[e, 0, c]


@numba.njit(cache=True)
def record(active, wt, rec):
    """Record the step just taken by the ``active`` envs (a step loop over the world from Python)."""
    w = WorldArrays(*wt)
    for e in range(w.state.shape[0]):
        if active[e]:
            record_step(e, w, rec)


@numba.njit(cache=True)
def _run_env(e, left, w, b, p, rec, res):
    """Up to ``left[e]`` control steps of env ``e`` (fewer when its episode ends or its noise block
    is used up: the caller refills and calls again); ``res`` (N, l, n): residual torques, or (N, 0, n): none."""
    l, nj = w.state.shape[1], w.ref.shape[2]
    reward = state_columns(nj).REWARD
    tau = np.empty((l, nj))
    y = np.empty((l, nj))
    r = np.empty((3, nj))
    recording = rec.q.shape[1] > 0
    while left[e] > 0 and not episode_over(e, w) and noise_ready(e, w) and rec.bad[e] == 0:
        read_obs(w.obs[e], y, r)
        read_received(w.obs[e], e, b)
        scheduled_step(e, y, r, b, p, res[e], tau)
        if recording and not np.all(np.isfinite(tau)):
            rec.bad[e] = 1
            rec.bad_tau[e] = tau
            break
        env_step(e, tau, w)
        observe(e, w)
        total = 0.0
        for i in range(l):
            total += w.state[e, i, reward]
            p.robot[e, i, ACC_REWARD] += w.state[e, i, reward]
        p.env[e, ACC_STEP_TOTAL] += total
        if recording:
            record_step(e, w, rec)
        left[e] -= 1


@numba.njit(cache=True)
def _run_serial(left, wt, bt, pt, rec, res):
    w, b, p = WorldArrays(*wt), BankArrays(*bt), Period(*pt)
    for e in range(w.state.shape[0]):
        _run_env(e, left, w, b, p, rec, res)


@numba.njit(cache=True, parallel=True)
def _run_parallel(left, wt, bt, pt, rec, res):
    w, b, p = WorldArrays(*wt), BankArrays(*bt), Period(*pt)
    for e in numba.prange(w.state.shape[0]):
        _run_env(e, left, w, b, p, rec, res)


LOOP_PARALLEL_STEPS = 2_000
"""a loop call that runs at least this many env-steps in all goes on every core: unlike the world's
one-step kernels (``PARALLEL_FROM``), a call here runs many control steps per env, so two envs of a
whole episode are already worth the threads (the leaderboard's and tune's process pools set one
thread per worker, as they already fill the cores)"""


def worth_threads(n_envs: int, left: np.ndarray) -> bool:
    """Whether a loop call over ``n_envs`` envs with ``left`` (N,) steps to run goes on every core."""
    return n_envs >= PARALLEL_FROM or (n_envs >= 2 and int(left.sum()) >= LOOP_PARALLEL_STEPS)


def _one_thread() -> None:
    numba.set_num_threads(1)


def one_thread_each() -> dict:
    """``ProcessPoolExecutor`` keywords that give each worker one numba thread: a pool of a process
    per core fills the cores already, and threads on top of it would only wait on each other."""
    return {"initializer": _one_thread}


def run(world, bank, left: np.ndarray, period: Period, rec: Recording, residual: np.ndarray | None = None) -> None:
    """Run the closed loop of ``bank``'s controllers on ``world`` until every env has taken its
    ``left`` (N,) int64 steps or ended (``left`` is counted down in place); noise blocks are refilled
    between kernel calls. ``period`` gathers the period's statistics; ``rec`` records (``T = 0``: nothing);
    ``residual`` (N, l, n) [N m], held over the call, is added to the controllers' torques (None: none)."""
    kernel = _run_parallel if worth_threads(world.n_envs, left) else _run_serial
    res = np.zeros((world.n_envs, 0, bank.n_joints)) if residual is None else residual
    while True:
        kernel(left, world.bundle, bank.bundle, tuple(period), rec, res)
        waiting = (left > 0) & ~world.done & (rec.bad == 0)
        if not waiting.any():
            return
        world.refill_where_needed(waiting)


def run_scheduled(world, scheduler, rec: Recording) -> None:
    """Run every env of ``world`` to the end of its episode under a gain scheduler: before each
    decision period ``scheduler.decide(world.obs)`` reads the observations, the period just
    gathered (``scheduler.period``, :class:`Period`, then cleared) and the estimates of
    ``scheduler.bank`` (a ``ControllerBank``) and sets the bank's gains; the compiled loop then runs
    ``scheduler.decision_steps`` control steps. Env ``e`` steps and decides as a scheduler of one
    env acting through the PettingZoo env does (``agents.adaptive``)."""
    while True:
        live = ~world.done & (rec.bad == 0)
        if not live.any():
            return
        scheduler.decide(world.obs)
        scheduler.period.clear()
        run(world, scheduler.bank, np.where(live, scheduler.decision_steps, 0).astype(np.int64), scheduler.period, rec)
