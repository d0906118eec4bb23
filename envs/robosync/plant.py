"""The plant's rules, one function each (the controllers and the envs call these), and its kernels: the
parameter segment in force, the perturbation torques and one control period of RK4 (``dynamics.rk4_robot``
for the paper's 2-link arms, ``chain.rk4_chain_in`` / ``chain.rk4_chain3`` for n links) under the gated,
saturated command, through the joints' actuator if the scenario has one (:func:`actuated_period`). Nothing
here knows what is observed or rewarded (``envs.robosync.task_kernels``)."""

from __future__ import annotations

import math

import numba
import numpy as np

from envs.robosync.actuator import TORQUE_NOISE_STREAM
from envs.robosync.chain import STAGE_ROWS, WORK_COLS, rk4_chain3, rk4_chain_in
from envs.robosync.counter_rng import centred
from envs.robosync.dynamics import rk4_pair, rk4_robot
from envs.robosync.scenario import Scenario
from envs.robosync.state import (
    C_ACTUATOR,
    C_CHAIN,
    C_DT,
    C_H,
    C_LAG_MEAN,
    C_LAG_STATE,
    C_LIMIT,
    C_MAX_SPEED,
    C_NSUB,
    C_RIPPLE,
    C_RIPPLE_PERIODS,
    C_TON,
    C_TORQUE_NOISE,
    DIVERGED,
    P_AMP,
    P_FREQ,
    P_KIND,
    P_NLEV,
    P_PERIOD,
    P_START,
    P_STOP,
    PULSE_KIND,
    RANDOM_KIND,
    REWARD_ON,
    SINUSOID_KIND,
    STEP,
    TORQUE_SEED,
    X,
    state_columns,
)


def change_steps(scenario: Scenario) -> tuple[list, np.ndarray]:
    """The parameter changes sorted by time and the control step at whose start each applies
    (the first ``s`` with ``time <= s dt``, to 1e-12 s)."""
    changes = sorted(scenario.parameter_changes, key=lambda c: c.time)
    dt = scenario.control_dt
    steps = []
    for c in changes:
        s = max(0, int(math.ceil((c.time - 1e-12) / dt)) - 2)
        while not c.time <= s * dt + 1e-12:
            s += 1
        steps.append(s)
    return changes, np.array(steps, dtype=np.int64)


@numba.njit(cache=True)
def switched_on(step, dt, t_on):
    """The ``t_on`` gate: whether a command issued at control step ``step`` (time ``step dt``) is
    applied; before ``t_on`` the plant gets zero torque whatever is commanded (to 1e-12 s)."""
    return step * dt >= t_on - 1e-12


@numba.njit(cache=True)
def clip_torque(c, limit):
    """``(applied, saturated)``: the commanded torque ``c`` clipped to ``+-limit``."""
    if c > limit:
        return limit, True
    if c < -limit:
        return -limit, True
    return c, False


@numba.njit(cache=True)
def segment(seg_steps, step):
    """Index of the parameter table in force during control step ``step``."""
    seg = 0
    for c in range(seg_steps.shape[0]):
        if seg_steps[c] <= step:
            seg += 1
    return seg


@numba.njit(cache=True)
def external_torque(e, t, pert, levels, out):
    """Sum of env ``e``'s perturbation torques at time ``t`` into ``out`` (l, n)."""
    out[:] = 0.0
    nj = out.shape[1]
    mask = P_AMP + nj
    for p in range(pert.shape[1]):
        row = pert[e, p]
        kind = int(row[P_KIND])
        start, stop = row[P_START], row[P_STOP]
        if kind < 0 or not (start <= t < stop):
            continue
        s, idx = 1.0, 0
        if kind == PULSE_KIND:
            s = math.sin(math.pi * (t - start) / (stop - start))
        elif kind == SINUSOID_KIND:
            s = math.sin(2 * math.pi * row[P_FREQ] * (t - start))
        elif kind == RANDOM_KIND:
            idx = min(int((t - start) / row[P_PERIOD]), int(row[P_NLEV]) - 1, levels.shape[2] - 1)
        for k in range(nj):
            f = row[P_AMP + k]  # a step: the amplitude itself
            if kind == PULSE_KIND or kind == SINUSOID_KIND:
                f = f * s
            elif kind == RANDOM_KIND:
                f = f * levels[e, p, idx, k]
            for i in range(out.shape[0]):
                if row[mask + i] != 0.0:
                    out[i, k] += f


@numba.njit(cache=True)
def actuated_period(e, seg, w):
    """One control period of env ``e``'s plants through the actuator (``envs.robosync.actuator``): per robot
    and RK4 substep, the current loop's lag toward the clipped command in ``APPLIED`` (its state in
    ``w.motor``), plus the ripple at the substep's joint angle and the period's torque noise, held over the
    substep with the perturbations; ``APPLIED`` becomes the mean torque the motor delivered."""
    s, cfg, motor = w.state[e], w.cfg, w.motor[e]
    n, nj = s.shape[0], w.ref.shape[2]
    col = state_columns(nj)
    a, p = col.APPLIED, col.PERT
    h, n_sub = cfg[C_H], int(cfg[C_NSUB])
    lag_state, lag_mean = cfg[C_LAG_STATE], cfg[C_LAG_MEAN]
    instant = lag_mean == 1.0  # no bandwidth (then lag_state is 1 too), or one too high to tell from none
    ripple, periods, sigma = cfg[C_RIPPLE], cfg[C_RIPPLE_PERIODS], cfg[C_TORQUE_NOISE]
    noise = np.zeros(nj)
    u, delivered = np.empty(nj), np.empty(nj)
    chain, three = cfg[C_CHAIN] != 0.0, nj == 3
    m = nj if chain and not three else 0  # the generic chain kernel's scratch
    work, M, st = np.zeros((m, WORK_COLS)), np.empty((m, m)), np.empty((STAGE_ROWS, m))
    seed, step = np.uint64(w.flags[e, TORQUE_SEED]), w.flags[e, STEP]
    for i in range(n):
        for k in range(nj):
            if sigma != 0.0:
                noise[k] = sigma * centred(seed, TORQUE_NOISE_STREAM, i * nj + k, step)
            delivered[k] = 0.0
        for _ in range(n_sub):
            for k in range(nj):
                cmd, tau = s[i, a + k], motor[i, k]
                if instant:
                    held = cmd
                    motor[i, k] = cmd
                else:
                    held = tau + lag_mean * (cmd - tau)
                    motor[i, k] = tau + lag_state * (cmd - tau)
                held += ripple * math.sin(periods * s[i, X + k]) + noise[k]
                delivered[k] += held
                u[k] = held + s[i, p + k]
            if not chain:
                rk4_robot(s[i, X : X + 4], u[0], u[1], w.tables[e, seg, i], h, 1)
            elif three:
                rk4_chain3(s[i, X : X + 6], u[0], u[1], u[2], w.links[e, seg, i], h, 1)
            else:
                rk4_chain_in(s[i, X : X + 2 * nj], u, w.links[e, seg, i], h, 1, work, M, st)
        for k in range(nj):
            s[i, a + k] = delivered[k] / n_sub


@numba.njit(cache=True)
def plant_step(e, command, w):
    """One control period of env ``e``'s plants under the commanded torque ``command`` (l, n) [N m]: zero
    before t_on, clipped to the limit (``SATURATED``), through the actuator if any (``APPLIED``: the torque
    it delivered), plus the perturbations, RK4 substeps; a non-finite
    result restores the state and, like a joint above the speed bound, sets ``DIVERGED``. Returns whether
    the command was switched on; the clock (``STEP``) is the caller's."""
    state, flags, cfg = w.state, w.flags, w.cfg
    n, nj = state.shape[1], w.ref.shape[2]
    col = state_columns(nj)
    s = state[e]
    step = flags[e, STEP]
    dt = cfg[C_DT]
    t = step * dt
    seg = segment(w.seg_steps, step)
    on = switched_on(step, dt, cfg[C_TON])
    flags[e, REWARD_ON] = 1 if on else 0
    external_torque(e, t, w.pert, w.levels, s[:, col.PERT : col.PERT + nj])
    limit = cfg[C_LIMIT]
    for i in range(n):
        sat = False
        for k in range(nj):
            c, clipped = clip_torque(command[i, k] if on else 0.0, limit)
            s[i, col.APPLIED + k] = c
            sat = sat or clipped
        s[i, col.SATURATED] = 1.0 if sat else 0.0
    x_prev = s[:, X : X + 2 * nj].copy()
    h, n_sub = cfg[C_H], int(cfg[C_NSUB])
    finite = True
    fastest = 0.0
    if cfg[C_ACTUATOR] != 0.0:
        actuated_period(e, seg, w)
    elif cfg[C_CHAIN] != 0.0:
        links = w.links[e, seg]
        a, p = col.APPLIED, col.PERT
        if nj == 3:  # the generic kernel unrolled: the same bits
            for i in range(n):
                rk4_chain3(s[i, X : X + 6], s[i, a] + s[i, p], s[i, a + 1] + s[i, p + 1], s[i, a + 2] + s[i, p + 2],
                           links[i], h, n_sub)  # fmt: skip
        else:
            u = np.empty(nj)
            work, M, st = np.zeros((nj, WORK_COLS)), np.empty((nj, nj)), np.empty((STAGE_ROWS, nj))
            for i in range(n):
                for k in range(nj):
                    u[k] = s[i, a + k] + s[i, p + k]
                rk4_chain_in(s[i, X : X + 2 * nj], u, links[i], h, n_sub, work, M, st)
    else:
        table, a, p = w.tables[e, seg], col.APPLIED, col.PERT
        for i in range(0, n - 1, 2):  # robots in pairs, the same bits in less time (``dynamics.rk4_pair``)
            j = i + 1
            rk4_pair(s[i, X : X + 4], s[j, X : X + 4], s[i, a] + s[i, p], s[i, a + 1] + s[i, p + 1], s[j, a] + s[j, p],
                     s[j, a + 1] + s[j, p + 1], table[i], table[j], h, n_sub)  # fmt: skip
        if n % 2:
            i = n - 1
            rk4_robot(s[i, X : X + 4], s[i, a] + s[i, p], s[i, a + 1] + s[i, p + 1], table[i], h, n_sub)
    for i in range(n):
        for k in range(2 * nj):
            if not np.isfinite(s[i, X + k]):
                finite = False
        for k in range(nj):
            fastest = max(fastest, abs(s[i, X + nj + k]))
    if not finite:
        s[:, X : X + 2 * nj] = x_prev
        flags[e, DIVERGED] = 1
    elif fastest > cfg[C_MAX_SPEED]:
        flags[e, DIVERGED] = 1
    return on
