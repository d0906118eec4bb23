"""The task's kernels: what the agents measure and observe, the desired output, and the per-robot
errors and rewards, after each plant step (``envs.robosync.plant``) of the batched world."""

from __future__ import annotations

import numba
import numpy as np

from envs.robosync.episode import sum_of_sines
from envs.robosync.layout import obs_offsets, slot_width
from envs.robosync.network import DOWN, HELD_SEND
from envs.robosync.scenario import Scenario
from envs.robosync.state import (
    C_DT,
    C_FULL,
    C_LIMIT,
    C_NET,
    C_NOISE,
    C_RESOLUTION,
    C_WSYNC,
    C_WU,
    CURSOR,
    STEP,
    X,
    state_columns,
)

W_SYNC = 1.0
"""weight of the synchronization term in the reward"""
W_U = 0.01
"""weight of the normalized torque term in the reward"""
SYNC_ERRORS = ("coupling", "pairs")
"""The per-robot synchronization error ``sqrt(sum_j W_ij |q_i - q_j|^2)`` of the reward and of
``infos["sync_error"]``, by its weights ``W``: ``coupling`` (the default) ``W = Kn``, the rows of
K_cp normalized (the coupled neighbours); ``pairs`` ``W_ij = 1 / (l - 1)`` for every other robot, so
that the mean over robots of its square is twice (joints) the mean over the unordered pairs of the
leaderboard's ``e_sync``: what the score measures (on the complete graph with one K the two agree)."""


def sync_weights(scenario: Scenario, sync_error: str = "coupling") -> np.ndarray:
    """The weights ``W`` (l, l) of the synchronization error named ``sync_error`` (:data:`SYNC_ERRORS`)."""
    if sync_error == "coupling":
        return scenario.coupling_weights
    if sync_error == "pairs":
        l = scenario.n_robots
        return (np.ones((l, l)) - np.eye(l)) / max(l - 1, 1)
    raise ValueError(f"unknown sync_error {sync_error!r}; valid: {', '.join(SYNC_ERRORS)}")


@numba.njit(cache=True)
def task_terms(e, w, reward_on):
    """Per robot: ``|q_i - y_d|``, ``sqrt(sum_j W_ij |q_i - q_j|^2)`` from the true q (``W``: the
    world's ``sync_w``, see :data:`SYNC_ERRORS`), and the reward ``-dt (track^2 + w_sync sync^2 +
    w_u |u / limit|^2)`` (0 when ``reward_on`` is False)."""
    state, ref, Kn, cfg = w.state, w.ref, w.sync_w, w.cfg
    n, nj = state.shape[1], ref.shape[2]
    col = state_columns(nj)
    s = state[e]
    for i in range(n):
        t2 = 0.0
        for k in range(nj):
            d = s[i, X + k] - ref[e, 0, k]
            t2 += d * d
        s2 = 0.0
        for j in range(n):
            if Kn[i, j] != 0.0:
                dd = 0.0
                for k in range(nj):
                    d = s[i, X + k] - s[j, X + k]
                    dd += d * d
                s2 += Kn[i, j] * dd
        s[i, col.TRACK] = np.sqrt(t2)
        s[i, col.SYNC] = np.sqrt(s2)
        r = 0.0
        if reward_on:
            uu = 0.0
            for k in range(nj):
                u = s[i, col.APPLIED + k] / cfg[C_LIMIT]
                uu += u * u
            r = -cfg[C_DT] * (t2 + cfg[C_WSYNC] * s2 + cfg[C_WU] * uu)
        s[i, col.REWARD] = r


@numba.njit(cache=True)
def measure(e, w):
    """Env ``e``'s measurement: true q, plus the next noise sample, quantized by the encoder, into
    its ring of past measurements (``history``, slot ``step mod (d + 1)``); ``MEASURED`` gets the one
    taken ``d`` control steps ago, or the first of the episode while fewer than ``d`` steps have
    passed (``d``: the scenario's ``sensor_delay_steps``; with ``d = 0`` the one just taken)."""
    flags, noise, cfg = w.flags, w.noise, w.cfg
    s = w.state[e]
    ring = w.history[e]
    use_noise = cfg[C_NOISE] != 0.0
    res = cfg[C_RESOLUTION]
    cur = flags[e, CURSOR]
    step, slots = flags[e, STEP], ring.shape[0]
    nj = ring.shape[2]
    measured = state_columns(nj).MEASURED
    now, then = step % slots, max(step - (slots - 1), 0) % slots
    for i in range(s.shape[0]):
        for k in range(nj):
            v = s[i, X + k]
            if use_noise:
                v = v + noise[e, cur, i, k]
            if res > 0.0:
                v = np.rint(v / res) * res
            ring[now, i, k] = v
    for i in range(s.shape[0]):
        for k in range(nj):
            s[i, measured + k] = ring[then, i, k]
    if use_noise:
        flags[e, CURSOR] = cur + 1


@numba.njit(cache=True)
def trajectory_at(e, t, w):
    """``y_d, dy_d, ddy_d`` of env ``e`` at ``t`` into ``ref[e]``."""
    traj = w.traj
    w.ref[e, :, :] = sum_of_sines(t, traj[e, 0, :, 0], traj[e, 1], traj[e, 2], traj[e, 3])


@numba.njit(cache=True)
def observe(e, w):
    """Per-agent observations of env ``e`` (layout: ``ObsLayout``) into ``obs[e]``."""
    n, nj = w.state.shape[1], w.ref.shape[2]
    measured = state_columns(nj).MEASURED
    own_q, y_d, _, _, others = obs_offsets(nj)
    s = w.state[e]
    o = w.obs[e]
    ref, cyclic = w.ref, w.cyclic
    networked = w.cfg[C_NET] != 0.0
    D, width = w.senders.shape[1], slot_width(nj)
    # full_state: the true dq of robots i, i+1, ... after the others' q (or the neighbour slots)
    velocities = others + (D * width if networked else nj * (n - 1))
    step, dt = w.flags[e, STEP], w.cfg[C_DT]
    for i in range(n):
        for k in range(nj):
            o[i, own_q + k] = s[i, measured + k]
            for r in range(3):
                o[i, y_d + nj * r + k] = ref[e, r, k]  # y_d, dy_d, ddy_d
        if networked:
            for m in range(D):
                base = others + width * m
                if w.senders[i, m] < 0:
                    o[i, base : base + width] = 0.0
                    continue
                link = w.link[e, i, m]
                for k in range(nj):
                    o[i, base + k] = w.held[e, i, m, k]
                o[i, base + nj] = (step - link[HELD_SEND]) * dt
                o[i, base + nj + 1] = 1.0 if link[DOWN] == 0.0 else 0.0
        else:
            for m in range(1, n):
                j = cyclic[i, m]
                for k in range(nj):
                    o[i, others + nj * (m - 1) + k] = s[j, measured + k]
        if w.cfg[C_FULL] != 0.0:
            for m in range(n):
                j = cyclic[i, m]
                for k in range(nj):
                    o[i, velocities + nj * m + k] = s[j, X + nj + k]
