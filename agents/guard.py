"""The torque-limit guard of the reference controller's feedback, for every gain scheduler that runs it.

Stiff gain sets drive the arms through a large initial error at 50-100 rad/s: the feedback then asks
for far more torque than the motors give, and clipping each joint on its own turns the command's
direction. The guard scales a robot's feedback bandwidth by ``s`` in ``[S_MIN, 1]`` (``rho1 s``,
``rho2 s^2``): the largest ``s`` for which the predicted feedback torque ``s^2 A + s B`` (``A =
|M_nominal(y) rho2 e|``, ``B = |M_nominal(y) rho1 de|`` per joint, ``e = y - y_ref`` and ``de = z2^ -
dy_ref`` of eq. (6), :func:`feedback_torques`) stays within ``EXCESS`` times the torque limit ``C`` in
every joint, the positive root of ``s^2 A + s B = C`` (:func:`guard_scale`); ``s`` falls at once and
rises by at most ``RISE`` per decision. ``agents.adaptive``'s scheduler and the tuner space's
``agents.space.TorqueGuard`` both call it.

>>> guard_scale(np.array([[[4.0, 0.0]]]), np.array([[[0.0, 0.0]]]), 0.1, np.ones((1, 1))).tolist()
[[0.5]]
"""

from __future__ import annotations

import numba
import numpy as np

from agents import loop
from agents.control import coupled_reference, slot_heard
from envs.robosync.chain import WORK_COLS, mass_matrix_in
from envs.robosync.dynamics import mass_matrix
from envs.robosync.layout import obs_offsets, slot_width

EXCESS = 10.0
"""how many times the torque limit the predicted feedback torque may ask for. The prediction is a bound
(absolute values, every joint's worst); on four train seeds of ``nominal``, ``heterogeneous`` and
``ring16`` at 1x the transient lasts 2 s (J_rel 7-17), from 8x on J_rel is the set's own, and at
10x the peaks are 28-48 rad/s (the same set as fixed gains: 85-100)"""
RISE = 1.25
"""the guard's scale ``s`` grows by at most this factor per decision"""
S_MIN = 0.05
"""the guard's smallest scale of the bandwidth"""


def guard_scale(A: np.ndarray, B: np.ndarray, limit: float, previous: np.ndarray) -> np.ndarray:
    """The guard's scale ``s`` (N, l) of the bandwidth from the feedback torques ``A`` (the ``rho2`` part)
    and ``B`` (the ``rho1`` part) (N, l, n) [N m] at ``s = 1``: per joint the positive root of ``s^2 A + s
    B = EXCESS limit`` (``C / B`` where ``A = 0``, 1 where both are 0), the smallest over the joints,
    clipped to ``[S_MIN, 1]`` and at most ``RISE`` times the ``previous`` scale (N, l)."""
    C = EXCESS * limit
    with np.errstate(divide="ignore", invalid="ignore"):  # s^2 A + s B <= C, per joint
        root = np.where(A > 0, (-B + np.sqrt(B * B + 4 * A * C)) / (2 * A), np.where(B > 0, C / B, 1.0))
    return np.minimum(np.clip(root.min(axis=2), S_MIN, 1.0), previous * RISE)


@numba.njit(cache=True)
def received_positions(o, K, senders, y, dy, ref, y_ref, dy_ref):
    """The guard's eq. (6) on a network (:func:`feedback_torques`): the positions received in the agents'
    observations ``o`` (l, width) from slots that name a sender over links that are up
    (``agents.control.slot_heard`` at age 0 of a horizon 1), however old: the guard keeps no timeout, so a
    position older than the controllers' timeout still enters its torque prediction (dropping it would move
    the guarded rows' records); the
    neighbours' velocities taken equal to the robot's own (their term left out)."""
    l, nj = y.shape
    others, width = obs_offsets(nj)[4], slot_width(nj)
    for i in range(l):
        for k in range(nj):
            cy = 0.0
            for m in range(senders.shape[1]):
                j = senders[i, m]
                base = others + width * m
                if slot_heard(j, o[i, base + nj + 1] != 0.0, 0, 1):  # no age read: no timeout
                    cy += K[i, j] * (y[i, k] - o[i, base + k])
            y_ref[i, k] = ref[0, k] - cy
            dy_ref[i, k] = ref[1, k]


@numba.njit(cache=True)
def feedback_torques(obs, est, K, w, z, P, links, chain, A, B, senders):
    """Per env and robot, ``|M_nominal(y) w^2 (y - y_ref)|`` into ``A`` and ``|M_nominal(y) 2 z w (z2^ - dy_ref)|``
    into ``B`` (N, l, n): the two parts of the feedback torque of eqs. (14), (15), from the observations
    ``obs`` (N, l, width), the observer estimates ``est`` (N, 3, n l), the coupling ``K`` (N, l, l) and
    the bandwidth ``w`` and damping ``z`` (N,), with eq. (6) and M from their owners. The nominal model is
    the reference controller's (``agents.reference.ControllerBank``): the paper's 2-link arm ``P`` in closed form, or with
    ``chain`` the n-link chain ``links`` (``envs.robosync.chain.mass_matrix_in``). On a network (``senders``
    (l, D), D > 0: ``Scenario.senders``) eq. (6)'s positions are those each robot received (its observation's
    neighbour slots, links that are up) and the neighbours' velocities are left out of the prediction: a
    robot does not know them now.)"""
    l, nj = A.shape[1], A.shape[2]
    y, ref = np.empty((l, nj)), np.empty((3, nj))
    y_ref, dy_ref = np.empty((l, nj)), np.empty((l, nj))
    m = nj if chain else 0  # the chain's scratch
    M, work = np.empty((m, m)), np.zeros((m, WORK_COLS))
    a, b = np.empty(nj), np.empty(nj)
    for e in range(obs.shape[0]):
        loop.read_obs(obs[e], y, ref)
        z2 = est[e, 1].reshape(l, nj)
        if senders.shape[1] == 0:
            coupled_reference(K[e], y, z2, ref, y_ref, dy_ref)
        else:
            received_positions(obs[e], K[e], senders, y, z2, ref, y_ref, dy_ref)
        ka, kb = w[e] * w[e], 2.0 * z[e] * w[e]
        for i in range(l):
            if chain:
                mass_matrix_in(y[i], links, work, M)
                for k in range(nj):
                    a[k], b[k] = ka * (y[i, k] - y_ref[i, k]), kb * (z2[i, k] - dy_ref[i, k])
                for r in range(nj):
                    ta, tb = 0.0, 0.0
                    for k in range(nj):
                        ta += M[r, k] * a[k]
                        tb += M[r, k] * b[k]
                    A[e, i, r], B[e, i, r] = abs(ta), abs(tb)
                continue
            m11, m12, m22 = mass_matrix(y[i, 1], P)
            a0, a1 = ka * (y[i, 0] - y_ref[i, 0]), ka * (y[i, 1] - y_ref[i, 1])
            b0, b1 = kb * (z2[i, 0] - dy_ref[i, 0]), kb * (z2[i, 1] - dy_ref[i, 1])
            A[e, i, 0], A[e, i, 1] = abs(m11 * a0 + m12 * a1), abs(m12 * a0 + m22 * a1)
            B[e, i, 0], B[e, i, 1] = abs(m11 * b0 + m12 * b1), abs(m12 * b0 + m22 * b1)
