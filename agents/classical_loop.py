"""The classical baselines' compiled closed loop: ``pd`` and the privileged oracles over a batched world.

``agents.classical`` defines the policies step by step (NumPy, one env); this module runs the same
operations, in the same order, inside one compiled call per kernel for every env of a batched world
(``envs.robosync.world``), as ``agents.loop`` does for the reference controller. Per control step and
env: the policy's torque (:func:`pd_torque` from the agents' observations, :func:`oracle_torque` from
the true state, the parameter table in force and the coming perturbation), rounded to float32 as an
action is, then the world's ``env_step``. So env ``e`` is, bit for bit, the per-step policy acting
through the PettingZoo env on that episode (``tests/test_classical_batched.py``).

The arrays (:class:`ClassicalArrays`, ``N`` envs, ``l`` robots, ``n`` joints): ``gains`` (the policy's
constants, columns ``PD_*`` or ``ORACLE_*``), the coupling ``K`` (l, l), the network's ``senders``
(l, D; D = 0 without one), the nominal model (``P`` (N_PARAMS, l) columns of the paper's arm or
``links`` (l, n, LINK_COLS) of a chain; the oracle reads the world's true tables), and the PD's state:
``velocity`` and ``y_prev`` (N, l, n), ``steps`` (N,) and, on a network, ``history`` (N, timeout + 1,
l, n) of the velocity estimates sent.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from agents import loop
from agents.control import coupled_reference, slot_heard
from envs.robosync.chain import WORK_COLS, bias_in, mass_matrix_in
from envs.robosync.dynamics import bias_torque, mass_matrix
from envs.robosync.layout import obs_offsets, slot_width
from envs.robosync.plant import external_torque, segment
from envs.robosync.state import C_CHAIN, C_DT, STEP, X
from envs.robosync.world import WorldArrays, env_step, episode_over, noise_ready, observe

PD, ORACLE = 0, 1
"""which policy a :class:`ClassicalArrays` holds"""
PD_KP, PD_KD, PD_A, PD_DT = range(4)
"""columns of a PD's ``gains``: ``Kp``, ``Kd``, the velocity filter's ``a = exp(-cutoff dt)``, the control period"""
ORACLE_KP, ORACLE_KD, ORACLE_CANCEL, ORACLE_RIPPLE, ORACLE_PERIODS = range(5)
"""columns of an oracle's ``gains``: ``Kp``, ``Kd``, perturbation cancelled (1) or not (0), the actuator's
ripple amplitude [N m] (0: none) and its periods per revolution"""


class ClassicalArrays(NamedTuple):
    """What the compiled classical policies read and write (module docstring); passed to kernels as a plain
    tuple (:meth:`bundle`)."""

    kind: int
    gains: np.ndarray
    K: np.ndarray
    senders: np.ndarray
    P: np.ndarray
    links: np.ndarray
    velocity: np.ndarray
    y_prev: np.ndarray
    steps: np.ndarray
    history: np.ndarray

    @classmethod
    def create(cls, kind: int, gains, K, senders, n_envs: int, n_joints: int, P=None, links=None,
               history: int = 0) -> ClassicalArrays:  # fmt: skip
        """Fresh arrays of ``n_envs`` envs (nothing measured yet); ``history``: the PD's velocity history
        length on a network (timeout + 1; 0 without one)."""
        l = len(K)
        shape = (n_envs, l, n_joints)
        return cls(int(kind), np.asarray(gains, dtype=np.float64), np.ascontiguousarray(K, dtype=np.float64),
                   np.ascontiguousarray(senders, dtype=np.int64),
                   np.zeros((1, 1)) if P is None else np.ascontiguousarray(P, dtype=np.float64),
                   np.zeros((1, 1, 1)) if links is None else np.ascontiguousarray(links, dtype=np.float64),
                   np.zeros(shape), np.zeros(shape), np.zeros(n_envs, dtype=np.int64),
                   np.zeros((n_envs, history, l, n_joints)))  # fmt: skip

    @property
    def bundle(self) -> tuple:
        return tuple(self)


@numba.njit(cache=True)
def pd_received(o, K, senders, history, now, y, dy, ref, dt, y_ref, dy_ref):
    """The PD's eq. (6) on a network, into ``y_ref`` and ``dy_ref`` (l, n): robot i's neighbour j enters with
    the position received from it (the neighbour slots of the agents' observations ``o`` (l, width)) and the
    velocity estimate j had when it sent it (``history`` (H, l, n), written here with this step's ``dy`` at
    ``now``; the reference controller's assumption, ``agents.control.received_reference``); a slot
    ``agents.control.slot_heard`` refuses (no sender, link down, older than ``H - 1`` steps) is left out."""
    l, nj = y.shape
    H = history.shape[0]
    others, width = obs_offsets(nj)[4], slot_width(nj)
    history[now % H] = dy
    for i in range(l):
        for k in range(nj):
            cy, cz = 0.0, 0.0
            for m in range(senders.shape[1]):
                j = senders[i, m]
                base = others + width * m
                age = int(np.rint(o[i, base + nj] / dt))
                if not slot_heard(j, o[i, base + nj + 1] != 0.0, age, H):
                    continue
                cy += K[i, j] * (y[i, k] - o[i, base + k])
                cz += K[i, j] * (dy[i, k] - history[max(now - age, 0) % H, j, k])
            y_ref[i, k] = ref[0, k] - cy
            dy_ref[i, k] = ref[1, k] - cz


@numba.njit(cache=True)
def _model_torque(i, q, dq, v, P, links, chain, work, M, bias, tau):
    """``M(q) v + C(q, dq) dq + g(q) + p(dq)`` of robot ``i`` into ``tau[i]``: the paper's arm with parameter
    row ``P`` (N_PARAMS,), or with ``chain`` the n-link chain ``links`` (n, LINK_COLS) (``agents.classical``'s
    ``model_torque`` and ``chain_model_torque``, one robot)."""
    nj = q.shape[1]
    if chain:
        mass_matrix_in(q[i], links, work, M)
        bias_in(q[i], dq[i], links, work, bias)
        for r in range(nj):
            t = 0.0
            for k in range(nj):
                t += M[r, k] * v[k]
            tau[i, r] = t + bias[r]
        return
    m11, m12, m22 = mass_matrix(q[i, 1], P)
    n1, n2 = bias_torque(q[i, 0], q[i, 1], dq[i, 0], dq[i, 1], P)
    tau[i, 0] = m11 * v[0] + m12 * v[1] + n1
    tau[i, 1] = m12 * v[0] + m22 * v[1] + n2


@numba.njit(cache=True)
def model_torques(q, dq, v, P, links, chain, tau):
    """:func:`_model_torque` of every robot into ``tau`` (l, n), with ``v`` (l, n): the paper's arms with
    parameter columns ``P`` (N_PARAMS, l), or with ``chain`` the n-link chains ``links`` (l, n, LINK_COLS)
    (the other table is not read; ``agents.classical.model_torque`` and ``chain_model_torque``)."""
    l, nj = q.shape
    m = nj if chain else 0  # the chain's scratch
    work, M, bias = np.zeros((m, WORK_COLS)), np.empty((m, m)), np.empty(m)
    for i in range(l):
        _model_torque(i, q, dq, v[i], P[:, 0] if chain else P[:, i], links[i] if chain else links[0], chain, work,
                      M, bias, tau)  # fmt: skip


@numba.njit(cache=True)
def pd_torque(e, o, c, chain, tau):
    """``agents.classical.PDController.act`` of env ``e`` from its agents' observations ``o`` (l, width) into
    ``tau`` (l, n): the filtered finite difference, eq. (6) (on a network :func:`pd_received`) and the nominal
    model at rest (``chain``: the nominal model is the n-link ``c.links``, else the paper arm's ``c.P``)."""
    l, nj = tau.shape
    y, ref = np.empty((l, nj)), np.empty((3, nj))
    loop.read_obs(o, y, ref)
    g = c.gains
    a, dt = g[PD_A], g[PD_DT]
    dy, y_prev = c.velocity[e], c.y_prev[e]
    if c.steps[e] > 0:
        for i in range(l):
            for k in range(nj):
                dy[i, k] = a * dy[i, k] + (1.0 - a) * (y[i, k] - y_prev[i, k]) / dt
    y_prev[:, :] = y
    y_ref, dy_ref = np.empty((l, nj)), np.empty((l, nj))
    if c.senders.shape[1] == 0:
        coupled_reference(c.K, y, dy, ref, y_ref, dy_ref)
    else:
        pd_received(o, c.K, c.senders, c.history[e], c.steps[e], y, dy, ref, dt, y_ref, dy_ref)
    c.steps[e] += 1
    zero = np.zeros((l, nj))
    m = nj if chain else 0  # the chain's scratch
    work, M, bias, v = np.zeros((m, WORK_COLS)), np.empty((m, m)), np.empty(m), np.empty(nj)
    for i in range(l):
        for k in range(nj):
            v[k] = ref[2, k] - g[PD_KD] * (dy[i, k] - dy_ref[i, k]) - g[PD_KP] * (y[i, k] - y_ref[i, k])
        _model_torque(i, y, zero, v, c.P[:, i] if not chain else c.P[:, 0], c.links[i] if chain else c.links[0],
                      chain, work, M, bias, tau)  # fmt: skip


@numba.njit(cache=True)
def oracle_torque(e, w, c, chain, tau):
    """``agents.classical.ComputedTorqueOracle.act`` of env ``e`` of the world ``w`` into ``tau`` (l, n): eq. (6)
    on the true state, computed torque with the parameter table of the last step's segment, minus the
    perturbation of the coming period and the actuator's ripple at the current angle (if cancelled)."""
    l, nj = tau.shape
    y, ref = np.empty((l, nj)), np.empty((3, nj))
    loop.read_obs(w.obs[e], y, ref)
    q, dq = np.empty((l, nj)), np.empty((l, nj))
    for i in range(l):
        for k in range(nj):
            q[i, k], dq[i, k] = w.state[e, i, X + k], w.state[e, i, X + nj + k]
    y_ref, dy_ref = np.empty((l, nj)), np.empty((l, nj))
    coupled_reference(c.K, q, dq, ref, y_ref, dy_ref)
    g = c.gains
    step = w.flags[e, STEP]
    seg = segment(w.seg_steps, step - 1) if step > 0 else 0  # the table in force (``Simulator.table``)
    m = nj if chain else 0  # the chain's scratch
    work, M, bias, v = np.zeros((m, WORK_COLS)), np.empty((m, m)), np.empty(m), np.empty(nj)
    for i in range(l):
        for k in range(nj):
            v[k] = ref[2, k] - g[ORACLE_KD] * (dq[i, k] - dy_ref[i, k]) - g[ORACLE_KP] * (q[i, k] - y_ref[i, k])
        _model_torque(i, q, dq, v, w.tables[e, seg, i] if not chain else w.tables[0, 0, 0],
                      w.links[e, seg, i] if chain else w.links[0, 0, 0], chain, work, M, bias, tau)  # fmt: skip
    if g[ORACLE_CANCEL] == 0.0:
        return
    ext = np.empty((l, nj))
    external_torque(e, step * w.cfg[C_DT], w.pert, w.levels, ext)
    ripple, periods = g[ORACLE_RIPPLE], g[ORACLE_PERIODS]
    for i in range(l):
        for k in range(nj):
            tau[i, k] = tau[i, k] - ext[i, k]
            if ripple != 0.0:
                tau[i, k] = tau[i, k] - ripple * math.sin(periods * q[i, k])


@numba.njit(cache=True)
def _run_env(e, w, c, rec):
    """Env ``e`` under the policy of ``c`` until its episode ends, its noise block is used up (the caller
    refills and calls again) or its command is not finite (``rec.bad``)."""
    l, nj = w.state.shape[1], w.ref.shape[2]
    chain = w.cfg[C_CHAIN] != 0.0
    tau = np.empty((l, nj))
    while not episode_over(e, w) and noise_ready(e, w) and rec.bad[e] == 0:
        if c.kind == PD:
            pd_torque(e, w.obs[e], c, chain, tau)
        else:
            oracle_torque(e, w, c, chain, tau)
        for i in range(l):
            for k in range(nj):
                tau[i, k] = np.float32(tau[i, k])  # as an action is
        if not np.all(np.isfinite(tau)):
            rec.bad[e] = 1
            rec.bad_tau[e] = tau
            break
        env_step(e, tau, w)
        observe(e, w)
        loop.record_step(e, w, rec)


@numba.njit(cache=True)
def _run_serial(wt, ct, rec):
    w, c = WorldArrays(*wt), ClassicalArrays(*ct)
    for e in range(w.state.shape[0]):
        _run_env(e, w, c, rec)


@numba.njit(cache=True, parallel=True)
def _run_parallel(wt, ct, rec):
    w, c = WorldArrays(*wt), ClassicalArrays(*ct)
    for e in numba.prange(w.state.shape[0]):
        _run_env(e, w, c, rec)


class BatchedClassical:
    """The batched form of a classical policy (``baselines.protocol.rollout.BatchedForm``): its arrays for
    ``N`` envs, run to the end of every episode by the compiled loop."""

    def __init__(self, arrays: ClassicalArrays):
        self.arrays = arrays

    def run_batched(self, world, rec: loop.Recording) -> None:
        """Every env of ``world`` (one per env of these arrays, just reset) to the end of its episode,
        recording each step into ``rec``; noise blocks are refilled between kernel calls."""
        left = np.full(world.n_envs, rec.q.shape[1], dtype=np.int64)
        kernel = _run_parallel if loop.worth_threads(world.n_envs, left) else _run_serial
        while True:
            kernel(world.bundle, self.arrays.bundle, rec)
            waiting = ~world.done & (rec.bad == 0)
            if not waiting.any():
                return
            world.refill_where_needed(waiting)
