"""The batched world: ``n_envs`` environments x ``l`` robots, one compiled call per control step.

Everything random in an episode is drawn at reset, from that environment's own generator, and
tabulated as arrays (parameter tables per payload segment, perturbation windows and levels, the
trajectory's sinusoids), so a step runs no Python per environment or robot. One step of one
environment (:func:`env_step`) is: the parameter segment in force, the ``t_on`` gate and the
saturation of the command, the perturbation torques, RK4 substeps (``dynamics.rk4_robot``),
divergence, the measurement (noise, encoder, delay), ``y_d`` and the per-robot errors and
rewards. The kernels loop it over environments (``prange`` on both cores for large batches);
the gains mode (``agents.gains``) calls the same :func:`env_step` inside its own kernel, after
the controller.

Arrays (leading axes ``(n_envs, l)``, ``n`` joints per robot): ``state`` float64 ``(N, l, 5 n + 4)``
with named columns computed from ``n`` (:func:`state_columns`: ``X`` = ``[q, dq]`` (2 n), ``APPLIED``,
``PERT``, ``MEASURED`` (n each), ``TRACK``, ``SYNC``, ``REWARD``, ``SATURATED``); ``flags`` int64
``(N, FLAG_COLS)`` (``STEP``, ``DIVERGED``, ``REWARD_ON``, ``CURSOR``, ``FILLED``); ``ref`` ``(N, 3, n)``
rows ``y_d, dy_d, ddy_d``; ``obs`` float32 ``(N, l, width)`` in the layout of
``envs.robosync.layout.ObsLayout``; ``history`` ``(N, d + 1, l, n)`` the last ``d + 1`` measurements,
``d`` the scenario's ``sensor_delay_steps`` (``MEASURED`` is the oldest: what the agents see).

The plant: the paper's 2-link ``ArmParams`` robots step with suite v0's kernel
(``dynamics.rk4_robot``, parameter rows ``tables`` (N, segments, l, 15)), n-link ``ChainParams``
robots with the generic one (``chain.rk4_chain_in``; 3 links ``chain.rk4_chain3``, the same
operations unrolled; link tables ``links`` (N, segments, l, n, LINK_COLS)); the unused table is a one-element stand-in. Everything else (perturbations,
measurement, trajectory, task terms, observations) is the same code for every ``n``.

Sensor noise comes from each environment's generator, in the single env's order (the block of
the next ``min(noise_block, steps left)`` measurements is drawn at once; an episode that ends
early rewinds the generator to just after the draws it used), so environment ``i`` of a batch
reset with seed ``s`` is the single env reset with ``s + i``, bit for bit, whatever ``n_envs``.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

import numba
import numpy as np

from envs.robosync.chain import (
    LINK_COLS,
    STAGE_ROWS,
    WORK_COLS,
    ChainParams,
    link_table,
    rk4_chain3,
    rk4_chain_in,
)
from envs.robosync.dynamics import N_PARAMS, param_table, rk4_robot
from envs.robosync.layout import OBSERVE_MODES, ObsLayout, obs_offsets
from envs.robosync.scenario import (
    DIVERGENCE_SPEED,
    PERTURBATION_KINDS,
    Episode,
    RandomPerturbations,
    RandomTrajectory,
    Scenario,
    _sum_of_sines,
)


# --- named columns ---------------------------------------------------------------------------
class Columns(NamedTuple):
    """Where each quantity of a robot's ``state`` row starts, for ``n`` joints (:func:`state_columns`)."""

    X: int
    """q (n) then dq (n) [rad, rad/s]"""
    APPLIED: int
    """applied torque (n) [N m]"""
    PERT: int
    """perturbation torque (n) [N m]"""
    MEASURED: int
    """measured q (n) [rad], what the agents see"""
    TRACK: int
    SYNC: int
    REWARD: int
    SATURATED: int
    width: int
    """columns in all"""


@numba.njit(cache=True)
def state_columns(n):
    """The :class:`Columns` of a state row of robots with ``n`` joints (the paper's arms: 0, 4, 6, 8, 10-13, 14)."""
    track = 5 * n
    return Columns(0, 2 * n, 3 * n, 4 * n, track, track + 1, track + 2, track + 3, track + 4)


X = 0
"""q starts every state row, whatever the number of joints"""
STEP, DIVERGED, REWARD_ON, CURSOR, FILLED = 0, 1, 2, 3, 4
FLAG_COLS = 5
# perturbation rows: kind code (-1: unused slot), window, frequency, period, number of random levels,
# then the amplitude per joint (n) and a 0/1 mask over the robots (from P_AMP + n)
P_KIND, P_START, P_STOP, P_FREQ, P_PERIOD, P_NLEV, P_AMP = range(7)
KIND_CODE = {kind: code for code, kind in enumerate(PERTURBATION_KINDS)}  # step, pulse, sinusoid, random
STEP_KIND, PULSE_KIND, SINUSOID_KIND, RANDOM_KIND = (KIND_CODE[k] for k in ("step", "pulse", "sinusoid", "random"))
# configuration vector
C_LIMIT, C_DT, C_H, C_NSUB, C_TON, C_MAX_SPEED, C_RESOLUTION, C_NOISE, C_WSYNC, C_WU, C_FULL, C_NSTEPS = range(12)
C_CHAIN = 12  # 1: ChainParams robots (the generic kernel), 0: the paper's ArmParams (suite v0's)
N_CFG = 13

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
NOISE_BLOCK = 256
"""measurements of noise drawn per generator call"""


def sync_weights(scenario: Scenario, sync_error: str = "coupling") -> np.ndarray:
    """The weights ``W`` (l, l) of the synchronization error named ``sync_error`` (:data:`SYNC_ERRORS`)."""
    if sync_error == "coupling":
        return scenario.coupling_weights
    if sync_error == "pairs":
        l = scenario.n_robots
        return (np.ones((l, l)) - np.eye(l)) / max(l - 1, 1)
    raise ValueError(f"unknown sync_error {sync_error!r}; valid: {', '.join(SYNC_ERRORS)}")


def check_initial_state(name: str, value, n_robots: int, n_joints: int = 2) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n_robots, n_joints) or not np.all(np.isfinite(arr)):
        raise ValueError(f"reset option {name!r} must be a finite array of shape ({n_robots}, {n_joints}) "
                         f"(robots, joints), got {arr.shape}")  # fmt: skip
    return arr.copy()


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


class WorldArrays(NamedTuple):
    """The arrays of a :class:`World` that the kernels read and write, as one bundle (shapes in the
    module docstring). Python passes it as a plain tuple (``World.bundle``), which numba dispatches
    as fast as positional arrays; a kernel rebuilds the names with ``WorldArrays(*wt)``. A new
    array is a new field here and in ``World.__init__``, nowhere else."""

    state: np.ndarray
    ref: np.ndarray
    flags: np.ndarray
    obs: np.ndarray
    tables: np.ndarray
    links: np.ndarray
    seg_steps: np.ndarray
    pert: np.ndarray
    levels: np.ndarray
    traj: np.ndarray
    noise: np.ndarray
    history: np.ndarray
    sync_w: np.ndarray
    cyclic: np.ndarray
    cfg: np.ndarray


# --- the plant's rules, one function each (the controllers and the envs call these) ---------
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


# --- kernels ---------------------------------------------------------------------------------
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
    w.ref[e, :, :] = _sum_of_sines(t, traj[e, 0, :, 0], traj[e, 1], traj[e, 2], traj[e, 3])


@numba.njit(cache=True)
def env_step(e, command, w):
    """One control period of env ``e`` under the commanded torque ``command`` (l, n) [N m]: zero
    before t_on, clipped to the limit (``SATURATED``), plus the perturbations, RK4 substeps; a
    non-finite result restores the state and, like a joint above the speed bound, sets ``DIVERGED``.
    Then the measurement, y_d at the new time and the task terms."""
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
    if cfg[C_CHAIN] != 0.0:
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
        table = w.tables[e, seg]
        for i in range(n):
            rk4_robot(s[i, X : X + 4], s[i, col.APPLIED] + s[i, col.PERT], s[i, col.APPLIED + 1] + s[i, col.PERT + 1],
                      table[i], h, n_sub)  # fmt: skip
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
    step += 1
    flags[e, STEP] = step
    measure(e, w)
    trajectory_at(e, step * dt, w)
    task_terms(e, w, on)


@numba.njit(cache=True)
def observe(e, w):
    """Per-agent observations of env ``e`` (layout: ``ObsLayout``) into ``obs[e]``."""
    n, nj = w.state.shape[1], w.ref.shape[2]
    measured = state_columns(nj).MEASURED
    own_q, y_d, _, _, others = obs_offsets(nj)
    s = w.state[e]
    o = w.obs[e]
    ref, cyclic = w.ref, w.cyclic
    velocities = others + nj * (n - 1)  # full_state: the true dq of robots i, i+1, ... after the others' q
    for i in range(n):
        for k in range(nj):
            o[i, own_q + k] = s[i, measured + k]
            for r in range(3):
                o[i, y_d + nj * r + k] = ref[e, r, k]  # y_d, dy_d, ddy_d
        for m in range(1, n):
            j = cyclic[i, m]
            for k in range(nj):
                o[i, others + nj * (m - 1) + k] = s[j, measured + k]
        if w.cfg[C_FULL] != 0.0:
            for m in range(n):
                j = cyclic[i, m]
                for k in range(nj):
                    o[i, velocities + nj * m + k] = s[j, X + nj + k]


@numba.njit(cache=True)
def episode_over(e, w):
    return w.flags[e, DIVERGED] != 0 or w.flags[e, STEP] >= int(w.cfg[C_NSTEPS])


@numba.njit(cache=True)
def noise_ready(e, w):
    """Whether env ``e`` has a noise sample for its next measurement (always, without noise)."""
    return w.cfg[C_NOISE] == 0.0 or w.flags[e, CURSOR] < w.flags[e, FILLED]


@numba.njit(cache=True)
def _step_serial(active, command, wt):
    w = WorldArrays(*wt)
    for e in range(w.state.shape[0]):
        if active[e]:
            env_step(e, command[e], w)
            observe(e, w)


@numba.njit(cache=True, parallel=True)
def _step_parallel(active, command, wt):
    w = WorldArrays(*wt)
    for e in numba.prange(w.state.shape[0]):
        if active[e]:
            env_step(e, command[e], w)
            observe(e, w)


@numba.njit(cache=True)
def _step_one(command, wt):
    """The one-env step: False (nothing applied) if ``command`` is not finite, else step env 0 (if
    its episode is not over) and True. ``command`` may be float32 (a policy's actions as they come):
    it is cast to float64 here, exactly, so the step's own kernels are compiled for float64 only."""
    w = WorldArrays(*wt)
    torque = np.empty(command.shape)
    for i in range(command.shape[0]):
        for k in range(command.shape[1]):
            torque[i, k] = command[i, k]
            if not np.isfinite(torque[i, k]):
                return False
    if not episode_over(0, w):
        env_step(0, torque, w)
        observe(0, w)
    return True


FLOAT64, FLOAT32 = np.dtype(np.float64), np.dtype(np.float32)
COMMAND_DTYPES = (FLOAT64, FLOAT32)
"""the dtypes a one-env command comes in: float64, or a policy's float32 actions, which the step casts
exactly (``arr.dtype is FLOAT64`` is the cheap check: builtin dtypes are singletons)"""

PARALLEL_FROM = 16
"""batches of at least this many environments run on every core (below, threads cost more than they give)"""
if "NUMBA_THREADING_LAYER" not in os.environ:
    # OpenMP's spinning workers made a 64-env step 5x slower than serial on a busy 2-core machine; numba's own
    # workqueue layer does not spin. Set NUMBA_THREADING_LAYER to choose another.
    numba.config.THREADING_LAYER = "workqueue"


class World:
    """The true plants of ``n_envs`` episodes of one scenario, with observations and rewards.

    ``reset_env(e, rng)`` draws env ``e``'s episode from ``rng`` (which keeps driving its sensor
    noise); ``step(command)`` advances every active env one control period. Views (``n`` joints per
    robot): ``x`` (N, l, 2 n) = ``[q, dq]``, ``applied``, ``perturbation``, ``measured`` (N, l, n),
    ``tracking_error``, ``sync_error``, ``reward`` (N, l), ``saturated`` (N, l) bool, ``t``,
    ``step_count``, ``diverged``, ``done`` (N,).
    """

    def __init__(self, scenario: Scenario, n_envs: int = 1, observe: str = "position", w_sync: float = W_SYNC,
                 w_u: float = W_U, noise_block: int = NOISE_BLOCK, sync_error: str = "coupling"):  # fmt: skip
        if observe not in OBSERVE_MODES:
            raise ValueError(f"unknown observe mode {observe!r}; valid modes: {', '.join(OBSERVE_MODES)}")
        for name, w in (("w_sync", w_sync), ("w_u", w_u)):
            if not (np.isfinite(w) and w >= 0):
                raise ValueError(f"reward weight {name} must be finite and >= 0, got {w!r}")
        if not (isinstance(n_envs, (int, np.integer)) and n_envs >= 1):
            raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
        self.scenario = scenario
        self.n_envs, self.n = N, l = int(n_envs), scenario.n_robots
        self.n_joints = nj = scenario.n_joints
        self.columns = state_columns(nj)
        self.chain = isinstance(scenario.robots[0], ChainParams)
        self.observe_mode = observe
        self.layout = ObsLayout(l, full_state=observe == "full_state", n_joints=nj)
        self.w_sync, self.w_u = float(w_sync), float(w_u)
        self.Kn = scenario.coupling_weights
        self.sync_w = sync_weights(scenario, sync_error)
        self.cyclic = (np.arange(l)[:, None] + np.arange(l)[None, :]) % l  # row i: i, i+1, ...
        cfg = np.zeros(N_CFG)
        cfg[C_LIMIT], cfg[C_DT], cfg[C_H] = scenario.torque_limit, scenario.control_dt, scenario.physics_dt
        cfg[C_NSUB], cfg[C_TON], cfg[C_MAX_SPEED] = scenario.substeps, scenario.t_on, DIVERGENCE_SPEED
        cfg[C_RESOLUTION] = 2 * np.pi / scenario.encoder_resolution if scenario.encoder_resolution else 0.0
        cfg[C_NOISE], cfg[C_WSYNC], cfg[C_WU] = scenario.sensor_noise, self.w_sync, self.w_u
        cfg[C_FULL], cfg[C_NSTEPS] = float(self.layout.full_state), scenario.n_steps
        cfg[C_CHAIN] = float(self.chain)
        self.cfg = cfg
        self._changes, self.seg_steps = change_steps(scenario)
        n_pert = sum(p.count if isinstance(p, RandomPerturbations) else 1 for p in scenario.perturbations)
        traj = scenario.trajectory
        n_terms = traj.n_terms if isinstance(traj, RandomTrajectory) else len(traj.amplitude[0])
        segments = len(self._changes) + 1
        self.state = np.zeros((N, l, self.columns.width))
        self.flags = np.zeros((N, FLAG_COLS), dtype=np.int64)
        self.ref = np.zeros((N, 3, nj))
        self.obs = np.zeros((N, l, self.layout.agent_size), dtype=np.float32)
        # the plant's parameters: rows of the v0 kernel for ArmParams robots, link tables for ChainParams
        self.tables = np.zeros((N, segments, l, N_PARAMS) if not self.chain else (1, 1, 1, N_PARAMS))
        self.links = np.zeros((N, segments, l, nj, LINK_COLS) if self.chain else (1, 1, 1, 1, LINK_COLS))
        self.pert = np.full((N, max(n_pert, 1), P_AMP + nj + l), 0.0)
        self.pert[:, :, P_KIND] = -1.0
        self.levels = np.zeros((N, max(n_pert, 1), 1, nj))
        self.traj = np.zeros((N, 4, nj, n_terms))
        self.noise_block = int(noise_block)
        self.noise = np.zeros((N, self.noise_block if scenario.sensor_noise else 1, l, nj))
        self.history = np.zeros((N, scenario.sensor_delay_steps + 1, l, nj))
        self.rngs: list[np.random.Generator | None] = [None] * N
        self._noise_mark: list = [None] * N  # generator state before the block in use
        self._drawn = np.zeros(N, dtype=np.int64)  # noise samples drawn for the episode so far
        self.episodes: list[Episode | None] = [None] * N
        self.robots: list[list] = [[] for _ in range(N)]  # per env: the robots of each parameter segment
        self._bundle()

    def _bundle(self) -> None:
        """``self.arrays`` (named) and ``self.bundle`` (the plain tuple the kernels take): rebuilt
        whenever an array is replaced (the random levels grow with a longer episode)."""
        self.arrays = WorldArrays(*(getattr(self, f) for f in WorldArrays._fields))
        self.bundle = tuple(self.arrays)
        self._step_one_compiled: dict = {}  # command dtype -> compiled step_one, looked up again after a change

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_step_one_compiled"] = {}  # compiled entry points do not pickle; they are looked up again
        return state

    # --- episodes ----------------------------------------------------------------------------
    def reset_env(self, e: int, rng: np.random.Generator, q0=None, dq0=None) -> None:
        """Start env ``e``'s next episode, drawn from ``rng`` (``q0``, ``dq0`` (l, n) override the draw)."""
        self._rewind_noise(e)
        self.rngs[e] = rng
        episode = self.scenario.realize(rng)
        self.episodes[e] = episode
        nj = self.n_joints
        q = episode.q0 if q0 is None else check_initial_state("q0", q0, self.n, nj)
        dq = episode.dq0 if dq0 is None else check_initial_state("dq0", dq0, self.n, nj)
        self._tabulate(e, episode)
        s = self.state[e]
        s[:] = 0.0
        s[:, X : X + nj], s[:, X + nj : X + 2 * nj] = q, dq
        self.flags[e] = 0
        self._drawn[e] = 0
        if self.scenario.sensor_noise:
            self.refill_noise(e)
        w = self.arrays
        measure(e, w)
        trajectory_at(e, 0.0, w)
        task_terms(e, w, False)
        observe(e, w)

    def _tabulate(self, e: int, episode: Episode) -> None:
        robots = list(episode.robots)
        segments = [list(robots)]
        for c in self._changes:
            for i in range(self.n) if c.robots is None else c.robots:
                robots[i] = robots[i].with_factor(c.field, c.factor)
            segments.append(list(robots))
        for seg, rows in enumerate(segments):
            if self.chain:
                self.links[e, seg] = link_table(rows)
            else:
                self.tables[e, seg] = param_table(rows)
        self.robots[e] = segments
        pert = self.pert[e]
        pert[:] = 0.0
        pert[:, P_KIND] = -1.0
        horizon = self.scenario.duration
        nj, mask = self.n_joints, P_AMP + self.n_joints
        for k, p in enumerate(episode.perturbations):
            pert[k, P_KIND], pert[k, P_START], pert[k, P_STOP] = KIND_CODE[p.kind], p.start, p.stop
            pert[k, P_AMP : P_AMP + nj] = p.amplitude
            pert[k, P_FREQ], pert[k, P_PERIOD] = p.frequency, p.period
            pert[k, mask : mask + self.n] = 1.0 if p.robots is None else 0.0
            if p.robots is not None:
                pert[k, [mask + i for i in p.robots]] = 1.0
            if p.kind == "random":
                lv = p._levels
                needed = min(len(lv), int((min(p.stop, horizon) - p.start) / p.period) + 2)
                if needed > self.levels.shape[2]:
                    grown = np.zeros((self.n_envs, self.levels.shape[1], needed, nj))
                    grown[:, :, : self.levels.shape[2]] = self.levels
                    self.levels = grown
                    self._bundle()
                pert[k, P_NLEV] = len(lv)
                self.levels[e, k, :needed] = lv[:needed]
        tr = episode.trajectory
        self.traj[e, 0, :, 0] = tr.offset
        self.traj[e, 1], self.traj[e, 2], self.traj[e, 3] = tr.amplitude, tr.frequency, tr.phase

    # --- sensor noise ------------------------------------------------------------------------
    def refill_noise(self, e: int) -> None:
        """Draw env ``e``'s next block of measurement noise (at most what its episode has left)."""
        rng = self.rngs[e]
        left = self.scenario.n_steps + 1 - self._drawn[e]  # one sample per measurement: at reset and after each step
        count = max(1, min(self.noise_block, left))
        self._drawn[e] += count
        self._noise_mark[e] = (rng.bit_generator.state, count)
        self.noise[e, :count] = rng.normal(0.0, self.scenario.sensor_noise, (count, self.n, self.n_joints))
        self.flags[e, CURSOR], self.flags[e, FILLED] = 0, count

    def refill_where_needed(self, envs=None) -> None:
        """Refill the noise blocks of the envs (all, or those in ``envs``) that have used theirs up."""
        if not self.scenario.sensor_noise:
            return
        need = (self.flags[:, CURSOR] >= self.flags[:, FILLED]) & ~self.done
        if envs is not None:
            need &= envs
        for e in np.flatnonzero(need):
            self.refill_noise(int(e))

    def _rewind_noise(self, e: int) -> None:
        """An episode that ended before using its noise block: leave the generator just after the
        samples it used, where the single env (one draw per measurement) would have left it."""
        mark = self._noise_mark[e]
        self._noise_mark[e] = None
        if mark is None or self.flags[e, CURSOR] >= self.flags[e, FILLED]:
            return
        state, _ = mark
        rng = self.rngs[e]
        rng.bit_generator.state = state
        rng.normal(0.0, self.scenario.sensor_noise, (int(self.flags[e, CURSOR]), self.n, self.n_joints))

    # --- stepping ----------------------------------------------------------------------------
    def step(self, command: np.ndarray, active: np.ndarray | None = None) -> None:
        """Advance the envs in ``active`` (all by default) one control period under ``command``
        (N, l, n) float64 [N m]; envs whose episode is over are left as they are."""
        active = ~self.done if active is None else active & ~self.done
        self.refill_where_needed(active)
        kernel = _step_parallel if self.n_envs >= PARALLEL_FROM else _step_serial
        kernel(active, command, self.bundle)

    def step_one(self, command: np.ndarray) -> bool:
        """The one-env world's step under ``command`` (l, n) float64 or float32: False, with nothing
        applied, if a command is not finite (the caller names it), else True."""
        if self.scenario.sensor_noise:
            self.refill_where_needed()
        if command.ndim == 2 and command.flags.carray:
            # the usual commands (the PettingZoo env's stacked actions): call the kernel compiled for their
            # dtype, without numba's dispatch on the types of 15 arrays (0.8 us of a 16-robot step's 60)
            compiled = self._step_one_compiled.get(command.dtype)
            if compiled is None and command.dtype in COMMAND_DTYPES:
                compiled = _step_one.compile((numba.typeof(command), numba.typeof(self.bundle)))
                self._step_one_compiled[command.dtype] = compiled
            if compiled is not None:
                return compiled(command, self.bundle)
        return _step_one(command, self.bundle)

    def external_torque(self, e: int, t: float) -> np.ndarray:
        """Env ``e``'s perturbation torques (l, n) at time ``t`` [N m]."""
        out = np.zeros((self.n, self.n_joints))
        external_torque(e, float(t), self.pert, self.levels, out)
        return out

    def segment_of(self, e: int) -> int:
        """The parameter segment the last step of env ``e`` ran with (0 before the first step)."""
        step = int(self.flags[e, STEP])
        return segment(self.seg_steps, step - 1) if step > 0 else 0

    # --- views -------------------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        return self.state[:, :, X : X + 2 * self.n_joints]

    @property
    def applied(self) -> np.ndarray:
        return self._block(self.columns.APPLIED)

    @property
    def perturbation(self) -> np.ndarray:
        return self._block(self.columns.PERT)

    @property
    def measured(self) -> np.ndarray:
        return self._block(self.columns.MEASURED)

    def _block(self, start: int) -> np.ndarray:
        return self.state[:, :, start : start + self.n_joints]

    @property
    def saturated(self) -> np.ndarray:
        return self.state[:, :, self.columns.SATURATED] != 0.0

    @property
    def tracking_error(self) -> np.ndarray:
        return self.state[:, :, self.columns.TRACK]

    @property
    def sync_error(self) -> np.ndarray:
        return self.state[:, :, self.columns.SYNC]

    @property
    def reward(self) -> np.ndarray:
        return self.state[:, :, self.columns.REWARD]

    @property
    def step_count(self) -> np.ndarray:
        return self.flags[:, STEP]

    @property
    def t(self) -> np.ndarray:
        return self.flags[:, STEP] * self.scenario.control_dt

    @property
    def diverged(self) -> np.ndarray:
        return self.flags[:, DIVERGED] != 0

    @property
    def truncated(self) -> np.ndarray:
        return self.flags[:, STEP] >= self.scenario.n_steps

    @property
    def done(self) -> np.ndarray:
        return self.diverged | self.truncated

    @property
    def reward_on(self) -> np.ndarray:
        return self.flags[:, REWARD_ON] != 0

    def joint_observation(self) -> np.ndarray:
        """``(N, n (l + 3))`` float32: every robot's measured q, y_d, dy_d, ddy_d (then true dq)."""
        parts = [self.measured.reshape(self.n_envs, -1), self.ref.reshape(self.n_envs, -1)]
        if self.layout.full_state:
            parts.append(self.x[:, :, self.n_joints :].reshape(self.n_envs, -1))
        return np.concatenate(parts, axis=1).astype(np.float32)
