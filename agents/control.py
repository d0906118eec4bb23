"""The reference controller's compiled law: eqs. (6), (13)-(15) for one env's robots, one control period.

The kernels every compiled loop calls (``agents.loop``, ``agents.guard``, the gains envs): the
bundle of a controller bank's arrays (:class:`BankArrays`, the columns of its configuration row), the
mutual coupling (6) (:func:`coupled_reference`), the saturation-aware torque allocations, the
observer's input term ``beta_e(y) tau_applied`` of the paper's 2-link arm (:func:`arm_input_term`) and of
an n-link chain (:func:`chain_input_term`), and one control period of every robot
(:func:`controller_step`). ``agents.reference`` holds the bank and the policy around them.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from agents.observer import advance_channel
from envs.robosync.chain import WORK_COLS, mass_matrix_in, solve_spd
from envs.robosync.dynamics import mass_matrix
from envs.robosync.layout import obs_offsets, slot_width
from envs.robosync.plant import clip_torque, switched_on


class BankArrays(NamedTuple):
    """The arrays of an ``agents.reference.ControllerBank`` that :func:`controller_step` reads and writes,
    as one bundle (passed to kernels as a plain tuple, ``ControllerBank.bundle``)."""

    est: np.ndarray
    y_prev: np.ndarray
    u: np.ndarray
    Ad: np.ndarray
    G: np.ndarray
    rho: np.ndarray
    K: np.ndarray
    steps: np.ndarray
    started: np.ndarray
    P_nominal: np.ndarray
    links_nominal: np.ndarray
    ccfg: np.ndarray
    senders: np.ndarray
    rx: np.ndarray
    rx_age: np.ndarray
    rx_up: np.ndarray
    rx_step: np.ndarray
    z2_hist: np.ndarray


LIMIT, DT, T_ON, EXTENDED, CHAIN, ALLOCATION, PREDICT = range(7)
"""the columns of ``ControllerBank.ccfg``: torque limit, control period, t_on, eta^ used (1) or not (0),
nominal model an n-link chain (1: ``links_nominal``) or the paper's 2-link arm (0: ``P_nominal``), torque
allocation (the index of its name in ``agents.reference.ALLOCATIONS``), on a network a received position
extrapolated over its age with the sender's velocity estimate (1) or used as it is (0)"""


@numba.njit(cache=True)
def coupled_reference(K, y, dy, ref, y_ref, dy_ref):
    """Eq. (6), the mutual coupling, into ``y_ref`` and ``dy_ref`` (l, n): ``y_ref,i = y_d - sum_j K_ij
    (y_i - y_j)``, ``dy_ref,i = dy_d - sum_j K_ij (dy_i - dy_j)`` from positions ``y`` and velocities
    (or their estimates) ``dy`` (l, n) and the reference rows ``ref`` (3, n). The reference controller
    and the classical baselines all couple through it."""
    l = y.shape[0]
    for i in range(l):
        for k in range(y.shape[1]):
            cy, cz = 0.0, 0.0
            for j in range(l):
                cy += K[i, j] * (y[i, k] - y[j, k])
                cz += K[i, j] * (dy[i, k] - dy[j, k])
            y_ref[i, k] = ref[0, k] - cy
            dy_ref[i, k] = ref[1, k] - cz


@numba.njit(cache=True)
def slot_heard(sender, up, age, horizon):
    """Whether a neighbour slot enters eq. (6) on a network: it names a sender (``sender >= 0``; -1 pads a
    robot's slots to the graph's largest degree), its link is up (``up``) and its last packet is ``age``
    control steps old, less than ``horizon`` (the timeout + 1: ``Network.timeout_steps`` + 1, the length of
    a controller's history of sent velocities). Every controller that couples through received positions
    asks it (:func:`received_reference`, ``agents.schedule.received_disagreement``, ``agents.guard``,
    ``agents.classical``)."""
    return sender >= 0 and up and age < horizon


@numba.njit(cache=True)
def read_received(o, e, b):
    """On a network, what each robot of env ``e`` received, from its observation row ``o`` (l, width) into
    the bank ``b``: per neighbour slot the position, its age in control steps and whether the link is up
    (``envs.robosync.layout``); marks them read for this control step (``rx_step``)."""
    l, D = b.senders.shape
    if D == 0:
        return
    nj = b.rx.shape[3]
    others, width, dt = obs_offsets(nj)[4], slot_width(nj), b.ccfg[DT]
    for i in range(l):
        for m in range(D):
            base = others + width * m
            for k in range(nj):
                b.rx[e, i, m, k] = o[i, base + k]
            b.rx_age[e, i, m] = int(np.rint(o[i, base + nj] / dt))
            b.rx_up[e, i, m] = o[i, base + nj + 1] != 0.0
    b.rx_step[e] = b.steps[e]


@numba.njit(cache=True)
def received_reference(e, y, dy, ref, b, y_ref, dy_ref):
    """Eq. (6) on a network: :func:`coupled_reference` where robot i's neighbour j enters with the last
    position received from it (``b.rx``) and, for ``dy_ref``, the velocity estimate of j's observer at the
    step that position was sent (``b.z2_hist``: the packet carries the sender's estimate with its
    measurement); a neighbour whose link is down or whose last packet is older than the timeout
    (``z2_hist``'s length - 1 steps) is left out. With ``PREDICT`` on, the position received is
    extrapolated to now with that velocity, ``y_j + age dt z2_j``. On a perfect network (no latency, no
    loss, every neighbour heard) the same operations in the same order as :func:`coupled_reference`."""
    l, nj = y.shape
    D, H = b.senders.shape[1], b.z2_hist.shape[1]
    now = b.steps[e]
    K = b.K[e]
    predict, dt = b.ccfg[PREDICT] != 0.0, b.ccfg[DT]
    for i in range(l):
        for k in range(nj):
            cy, cz = 0.0, 0.0
            for m in range(D):
                j = b.senders[i, m]
                age = b.rx_age[e, i, m]
                if not slot_heard(j, b.rx_up[e, i, m], age, H):
                    continue
                zj = b.z2_hist[e, max(now - age, 0) % H, nj * j + k]
                yj = b.rx[e, i, m, k] + age * dt * zj if predict else b.rx[e, i, m, k]
                cy += K[i, j] * (y[i, k] - yj)
                cz += K[i, j] * (dy[i, k] - zj)
            y_ref[i, k] = ref[0, k] - cy
            dy_ref[i, k] = ref[1, k] - cz


@numba.njit(cache=True)
def chain_input_term(M, tau, on, limit, applied, u):
    """The observer's input term ``beta_e(y) tau_applied = M_nominal(y)^-1 tau_applied`` of one robot of
    an n-link chain into ``u`` (n,): ``tau`` (n,) gated by ``on`` and saturated at ``limit`` (the plant's
    rules) into ``applied``, then a Cholesky solve with ``M = M_nominal(y)`` (overwritten)."""
    for r in range(tau.shape[0]):
        applied[r] = clip_torque(tau[r], limit)[0] if on else 0.0
    solve_spd(M, applied, u)


@numba.njit(cache=True)
def arm_input_term(tau, on, limit, m11, m12, m22, u):
    """The observer's input term ``beta_e(y) tau_applied = M_nominal(y)^-1 tau_applied`` of one robot of
    the paper's 2-link arm into ``u`` (2,): ``tau`` (2,) gated by ``on`` and saturated at ``limit`` (the
    plant's rules), then the closed-form inverse of ``M_nominal(y) = [[m11, m12], [m12, m22]]``."""
    a0 = clip_torque(tau[0], limit)[0] if on else 0.0
    a1 = clip_torque(tau[1], limit)[0] if on else 0.0
    det = m11 * m22 - m12 * m12
    u[0] = (m22 * a0 - m12 * a1) / det
    u[1] = (m11 * a1 - m12 * a0) / det


@numba.njit(cache=True)
def saturation_aware(tau, v, m11, m12, m22, limit):
    """The prioritized allocation of one 2-link robot's torque ``tau`` (2,) (eq. (14)'s ``M_nominal v``),
    in place: when exactly one joint would pass ``+-limit``, the other joint's torque is re-solved so that
    its own acceleration is still ``v`` (2,) under the clipped torque. With ``W = M^-1`` and joint 0
    clipped at ``c``: ``W_10 c + W_11 tau_1 = v_1`` gives ``tau_1 = (det v_1 + m12 c) / m11``
    (``det = m11 m22 - m12^2``); joint 1 clipped: ``tau_0 = (det v_0 + m12 c) / m22``. The clipped joint
    keeps its command (the plant clips it, and saturation counts stay as they were); the re-solved one
    is clipped by the plant if it passes the limit too. Both or neither past the limit: unchanged."""
    c0, s0 = clip_torque(tau[0], limit)
    c1, s1 = clip_torque(tau[1], limit)
    det = m11 * m22 - m12 * m12
    if s0 and not s1:
        tau[1] = (det * v[1] + m12 * c0) / m11
    elif s1 and not s0:
        tau[0] = (det * v[0] + m12 * c1) / m22


@numba.njit(cache=True)
def saturation_aware_chain(M, tau, v, limit):
    """:func:`saturation_aware` for one robot of an n-link chain, ``M = M_nominal(y)`` (n, n) (read only):
    with the joints past ``+-limit`` ``C`` (clipped to ``tau_C``) and the others ``F``, the accelerations
    ``ddq_F = v_F`` are kept: ``ddq_C = M_CC^-1 (tau_C - M_CF v_F)``, then ``tau_F = M_FC ddq_C + M_FF v_F``
    (the same law as ``W_FF^-1 (v_F - W_FC tau_C)`` with ``W = M^-1``, without inverting ``M``). ``C`` or
    ``F`` empty: unchanged."""
    nj = tau.shape[0]
    clipped = np.empty(nj, dtype=np.bool_)
    nc = 0
    for r in range(nj):
        clipped[r] = clip_torque(tau[r], limit)[1]
        if clipped[r]:
            nc += 1
    if nc == 0 or nc == nj:
        return
    C, F = np.empty(nc, dtype=np.int64), np.empty(nj - nc, dtype=np.int64)
    ic, jf = 0, 0
    for r in range(nj):
        if clipped[r]:
            C[ic] = r
            ic += 1
        else:
            F[jf] = r
            jf += 1
    A, rhs, ddq = np.empty((nc, nc)), np.empty(nc), np.empty(nc)
    for a in range(nc):
        t = clip_torque(tau[C[a]], limit)[0]
        for f in F:
            t -= M[C[a], f] * v[f]
        rhs[a] = t
        for c in range(nc):
            A[a, c] = M[C[a], C[c]]
    solve_spd(A, rhs, ddq)
    for f in F:
        t = 0.0
        for a in range(nc):
            t += M[f, C[a]] * ddq[a]
        for g in F:
            t += M[f, g] * v[g]
        tau[f] = t


@numba.njit(cache=True)
def controller_step(e, y, ref, b, tau):
    """One control period of env ``e``'s controllers (bundle ``b``: :class:`BankArrays`), all robots:
    the observer (13) advanced to the measurement ``y`` (l, n) (started at it on the first call),
    then eqs. (6), (15), (14) with the reference rows ``ref`` (3, n) into ``tau`` (l, n); the
    observer's input term ``beta_e(y) tau_applied`` for the torque the plant will receive (the
    plant's own rules: zero before t_on, saturated) is held for the next period. Gains per robot:
    ``Ad``, ``G`` (observer), ``rho`` (15), row ``K[e, i]`` (6). Observer channel ``n i + k`` is robot
    i's joint k."""
    l, nj = y.shape
    x, u, y_prev = b.est[e], b.u, b.y_prev
    if b.started[e]:
        for i in range(l):
            for k in range(nj):
                c = nj * i + k
                advance_channel(x, c, b.Ad[e, i], b.G[e, i], y_prev[e, c], y[i, k], u[e, c])
    else:
        x[:, :] = 0.0
        for i in range(l):
            for k in range(nj):
                x[0, nj * i + k] = y[i, k]
        u[e, :] = 0.0
        b.started[e] = True
    for i in range(l):
        for k in range(nj):
            y_prev[e, nj * i + k] = y[i, k]
    ccfg = b.ccfg
    limit, extended_state = ccfg[LIMIT], ccfg[EXTENDED] != 0.0
    on = switched_on(b.steps[e], ccfg[DT], ccfg[T_ON])
    z2 = x[1].reshape(l, nj)  # the velocity estimates, robot by joint
    y_ref, dy_ref = np.empty((l, nj)), np.empty((l, nj))
    if b.senders.shape[1] == 0:
        coupled_reference(b.K[e], y, z2, ref, y_ref, dy_ref)  # (6)
    else:  # (6) on a network, from what each robot received
        if b.rx_step[e] != b.steps[e]:
            raise ValueError("on a network the controller needs what each robot received: call "
                             "agents.control.read_received on the observations before controller_step")
        b.z2_hist[e, b.steps[e] % b.z2_hist.shape[1], :] = x[1]
        received_reference(e, y, z2, ref, b, y_ref, dy_ref)
    v = np.empty(nj)
    chain = ccfg[CHAIN] != 0.0
    m = nj if chain else 0  # the chain's scratch
    M, work, applied = np.empty((m, m)), np.zeros((m, WORK_COLS)), np.empty(m)
    for i in range(l):
        rho1, rho2 = b.rho[e, i, 0], b.rho[e, i, 1]
        for k in range(nj):
            v[k] = ref[2, k] - rho1 * (z2[i, k] - dy_ref[i, k]) - rho2 * (y[i, k] - y_ref[i, k])  # (15)
            if extended_state:
                v[k] -= x[2, nj * i + k]
        if chain:  # beta_e^-1 = M_nominal(y) of the n-link chain; the input term by a Cholesky solve
            mass_matrix_in(y[i], b.links_nominal, work, M)
            for r in range(nj):
                t = 0.0
                for k in range(nj):
                    t += M[r, k] * v[k]
                tau[i, r] = t  # (14)
            if on and ccfg[ALLOCATION] != 0.0:
                saturation_aware_chain(M, tau[i], v, limit)
            chain_input_term(M, tau[i], on, limit, applied, u[e, nj * i : nj * (i + 1)])
            continue
        m11, m12, m22 = mass_matrix(y[i, 1], b.P_nominal)  # beta_e^-1 = M_nominal(y), the paper's arm
        tau[i, 0] = m11 * v[0] + m12 * v[1]  # (14)
        tau[i, 1] = m12 * v[0] + m22 * v[1]
        if on and ccfg[ALLOCATION] != 0.0:
            saturation_aware(tau[i], v, m11, m12, m22, limit)
        arm_input_term(tau[i], on, limit, m11, m12, m22, u[e, 2 * i : 2 * i + 2])
    b.steps[e] += 1
