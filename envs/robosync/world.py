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

Arrays (leading axes ``(n_envs, l)``): ``state`` float64 ``(N, l, STATE_COLS)`` with named
columns (``X`` = ``[q1, q2, dq1, dq2]``, ``APPLIED``, ``PERT``, ``MEASURED``, ``TRACK``, ``SYNC``,
``REWARD``, ``SATURATED``); ``flags`` int64 ``(N, FLAG_COLS)`` (``STEP``, ``DIVERGED``,
``REWARD_ON``, ``CURSOR``, ``FILLED``); ``ref`` ``(N, 3, 2)`` rows ``y_d, dy_d, ddy_d``; ``obs``
float32 ``(N, l, width)`` in the layout of ``envs.robosync.layout.ObsLayout``; ``history``
``(N, d + 1, l, 2)`` the last ``d + 1`` measurements, ``d`` the scenario's ``sensor_delay_steps``
(``MEASURED`` is the oldest: what the agents see).

Sensor noise comes from each environment's generator, in the single env's order (the block of
the next ``min(noise_block, steps left)`` measurements is drawn at once; an episode that ends
early rewinds the generator to just after the draws it used), so environment ``i`` of a batch
reset with seed ``s`` is the single env reset with ``s + i``, bit for bit, whatever ``n_envs``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import NamedTuple

import numba
import numpy as np

from envs.robosync.dynamics import N_PARAMS, param_table, rk4_robot
from envs.robosync.layout import OBSERVE_MODES, OTHERS, OWN_Q, Y_D, ObsLayout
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
X, APPLIED, PERT, MEASURED = 0, 4, 6, 8  # q1, q2, dq1, dq2 | applied torque (2) | perturbation (2) | measured q (2)
TRACK, SYNC, REWARD, SATURATED = 10, 11, 12, 13
STATE_COLS = 14
STEP, DIVERGED, REWARD_ON, CURSOR, FILLED = 0, 1, 2, 3, 4
FLAG_COLS = 5
# perturbation rows: kind code (-1: unused slot), window, amplitude per joint, frequency, period,
# number of random levels, then a 0/1 mask over the robots
P_KIND, P_START, P_STOP, P_AMP1, P_AMP2, P_FREQ, P_PERIOD, P_NLEV, P_MASK = range(9)
KIND_CODE = {kind: code for code, kind in enumerate(PERTURBATION_KINDS)}  # step, pulse, sinusoid, random
STEP_KIND, PULSE_KIND, SINUSOID_KIND, RANDOM_KIND = (KIND_CODE[k] for k in ("step", "pulse", "sinusoid", "random"))
# configuration vector
C_LIMIT, C_DT, C_H, C_NSUB, C_TON, C_MAX_SPEED, C_RESOLUTION, C_NOISE, C_WSYNC, C_WU, C_FULL, C_NSTEPS = range(12)
N_CFG = 12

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


def check_initial_state(name: str, value, n_robots: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n_robots, 2) or not np.all(np.isfinite(arr)):
        raise ValueError(f"reset option {name!r} must be a finite array of shape ({n_robots}, 2), got {arr.shape}")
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
    """Sum of env ``e``'s perturbation torques at time ``t`` into ``out`` (l, 2)."""
    out[:] = 0.0
    for p in range(pert.shape[1]):
        row = pert[e, p]
        kind = int(row[P_KIND])
        start, stop = row[P_START], row[P_STOP]
        if kind < 0 or not (start <= t < stop):
            continue
        f1, f2 = row[P_AMP1], row[P_AMP2]
        if kind == PULSE_KIND:
            s = math.sin(math.pi * (t - start) / (stop - start))
            f1, f2 = f1 * s, f2 * s
        elif kind == SINUSOID_KIND:
            s = math.sin(2 * math.pi * row[P_FREQ] * (t - start))
            f1, f2 = f1 * s, f2 * s
        elif kind == RANDOM_KIND:
            idx = min(int((t - start) / row[P_PERIOD]), int(row[P_NLEV]) - 1, levels.shape[2] - 1)
            f1, f2 = f1 * levels[e, p, idx, 0], f2 * levels[e, p, idx, 1]
        for i in range(out.shape[0]):
            if row[P_MASK + i] != 0.0:
                out[i, 0] += f1
                out[i, 1] += f2


@numba.njit(cache=True)
def task_terms(e, w, reward_on):
    """Per robot: ``|q_i - y_d|``, ``sqrt(sum_j W_ij |q_i - q_j|^2)`` from the true q (``W``: the
    world's ``sync_w``, see :data:`SYNC_ERRORS`), and the reward ``-dt (track^2 + w_sync sync^2 +
    w_u |u / limit|^2)`` (0 when ``reward_on`` is False)."""
    state, ref, Kn, cfg = w.state, w.ref, w.sync_w, w.cfg
    n = state.shape[1]
    s = state[e]
    for i in range(n):
        e1, e2 = s[i, X] - ref[e, 0, 0], s[i, X + 1] - ref[e, 0, 1]
        t2 = e1 * e1 + e2 * e2
        s2 = 0.0
        for j in range(n):
            if Kn[i, j] != 0.0:
                d1, d2 = s[i, X] - s[j, X], s[i, X + 1] - s[j, X + 1]
                s2 += Kn[i, j] * (d1 * d1 + d2 * d2)
        s[i, TRACK] = np.sqrt(t2)
        s[i, SYNC] = np.sqrt(s2)
        r = 0.0
        if reward_on:
            u1, u2 = s[i, APPLIED] / cfg[C_LIMIT], s[i, APPLIED + 1] / cfg[C_LIMIT]
            r = -cfg[C_DT] * (t2 + cfg[C_WSYNC] * s2 + cfg[C_WU] * (u1 * u1 + u2 * u2))
        s[i, REWARD] = r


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
    now, then = step % slots, max(step - (slots - 1), 0) % slots
    for i in range(s.shape[0]):
        for k in range(2):
            v = s[i, X + k]
            if use_noise:
                v = v + noise[e, cur, i, k]
            if res > 0.0:
                v = np.rint(v / res) * res
            ring[now, i, k] = v
    for i in range(s.shape[0]):
        for k in range(2):
            s[i, MEASURED + k] = ring[then, i, k]
    if use_noise:
        flags[e, CURSOR] = cur + 1


@numba.njit(cache=True)
def trajectory_at(e, t, w):
    """``y_d, dy_d, ddy_d`` of env ``e`` at ``t`` into ``ref[e]``."""
    traj = w.traj
    w.ref[e, :, :] = _sum_of_sines(t, traj[e, 0, :, 0], traj[e, 1], traj[e, 2], traj[e, 3])


@numba.njit(cache=True)
def env_step(e, command, w):
    """One control period of env ``e`` under the commanded torque ``command`` (l, 2) [N m]: zero
    before t_on, clipped to the limit (``SATURATED``), plus the perturbations, RK4 substeps; a
    non-finite result restores the state and, like a joint above the speed bound, sets ``DIVERGED``.
    Then the measurement, y_d at the new time and the task terms."""
    state, flags, cfg = w.state, w.flags, w.cfg
    n = state.shape[1]
    s = state[e]
    step = flags[e, STEP]
    dt = cfg[C_DT]
    t = step * dt
    table = w.tables[e, segment(w.seg_steps, step)]
    on = switched_on(step, dt, cfg[C_TON])
    flags[e, REWARD_ON] = 1 if on else 0
    external_torque(e, t, w.pert, w.levels, s[:, PERT : PERT + 2])
    limit = cfg[C_LIMIT]
    for i in range(n):
        sat = False
        for k in range(2):
            c, clipped = clip_torque(command[i, k] if on else 0.0, limit)
            s[i, APPLIED + k] = c
            sat = sat or clipped
        s[i, SATURATED] = 1.0 if sat else 0.0
    x_prev = s[:, X : X + 4].copy()
    h, n_sub = cfg[C_H], int(cfg[C_NSUB])
    finite = True
    fastest = 0.0
    for i in range(n):
        rk4_robot(s[i, X : X + 4], s[i, APPLIED] + s[i, PERT], s[i, APPLIED + 1] + s[i, PERT + 1], table[i], h, n_sub)
        for k in range(4):
            if not np.isfinite(s[i, X + k]):
                finite = False
        fastest = max(fastest, abs(s[i, X + 2]), abs(s[i, X + 3]))
    if not finite:
        s[:, X : X + 4] = x_prev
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
    n = w.state.shape[1]
    s = w.state[e]
    o = w.obs[e]
    ref, cyclic = w.ref, w.cyclic
    velocities = OTHERS + 2 * (n - 1)  # full_state: the true dq of robots i, i+1, ... after the others' q
    for i in range(n):
        for k in range(2):
            o[i, OWN_Q + k] = s[i, MEASURED + k]
            for r in range(3):
                o[i, Y_D + 2 * r + k] = ref[e, r, k]  # y_d, dy_d, ddy_d
        for m in range(1, n):
            j = cyclic[i, m]
            o[i, OTHERS + 2 * (m - 1)] = s[j, MEASURED]
            o[i, OTHERS + 2 * (m - 1) + 1] = s[j, MEASURED + 1]
        if w.cfg[C_FULL] != 0.0:
            for m in range(n):
                j = cyclic[i, m]
                o[i, velocities + 2 * m] = s[j, X + 2]
                o[i, velocities + 2 * m + 1] = s[j, X + 3]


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
    its episode is not over) and True."""
    w = WorldArrays(*wt)
    for i in range(command.shape[0]):
        for k in range(2):
            if not np.isfinite(command[i, k]):
                return False
    if not episode_over(0, w):
        env_step(0, command, w)
        observe(0, w)
    return True


PARALLEL_FROM = 16
"""batches of at least this many environments run on every core (below, threads cost more than they give)"""
if "NUMBA_THREADING_LAYER" not in os.environ:
    # OpenMP's spinning workers made a 64-env step 5x slower than serial on a busy 2-core machine; numba's own
    # workqueue layer does not spin. Set NUMBA_THREADING_LAYER to choose another.
    numba.config.THREADING_LAYER = "workqueue"


class World:
    """The true plants of ``n_envs`` episodes of one scenario, with observations and rewards.

    ``reset_env(e, rng)`` draws env ``e``'s episode from ``rng`` (which keeps driving its sensor
    noise); ``step(command)`` advances every active env one control period. Views: ``x`` (N, l, 4),
    ``applied``, ``perturbation``, ``measured`` (N, l, 2), ``tracking_error``, ``sync_error``,
    ``reward`` (N, l), ``saturated`` (N, l) bool, ``t``, ``step_count``, ``diverged``, ``done`` (N,).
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
        self.observe_mode = observe
        self.layout = ObsLayout(l, full_state=observe == "full_state")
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
        self.cfg = cfg
        self._changes, self.seg_steps = change_steps(scenario)
        n_pert = sum(p.count if isinstance(p, RandomPerturbations) else 1 for p in scenario.perturbations)
        traj = scenario.trajectory
        n_terms = traj.n_terms if isinstance(traj, RandomTrajectory) else len(traj.amplitude[0])
        self.state = np.zeros((N, l, STATE_COLS))
        self.flags = np.zeros((N, FLAG_COLS), dtype=np.int64)
        self.ref = np.zeros((N, 3, 2))
        self.obs = np.zeros((N, l, self.layout.agent_size), dtype=np.float32)
        self.tables = np.zeros((N, len(self._changes) + 1, l, N_PARAMS))
        self.pert = np.full((N, max(n_pert, 1), P_MASK + l), 0.0)
        self.pert[:, :, P_KIND] = -1.0
        self.levels = np.zeros((N, max(n_pert, 1), 1, 2))
        self.traj = np.zeros((N, 4, 2, n_terms))
        self.noise_block = int(noise_block)
        self.noise = np.zeros((N, self.noise_block if scenario.sensor_noise else 1, l, 2))
        self.history = np.zeros((N, scenario.sensor_delay_steps + 1, l, 2))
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

    # --- episodes ----------------------------------------------------------------------------
    def reset_env(self, e: int, rng: np.random.Generator, q0=None, dq0=None) -> None:
        """Start env ``e``'s next episode, drawn from ``rng`` (``q0``, ``dq0`` (l, 2) override the draw)."""
        self._rewind_noise(e)
        self.rngs[e] = rng
        episode = self.scenario.realize(rng)
        self.episodes[e] = episode
        q = episode.q0 if q0 is None else check_initial_state("q0", q0, self.n)
        dq = episode.dq0 if dq0 is None else check_initial_state("dq0", dq0, self.n)
        self._tabulate(e, episode)
        s = self.state[e]
        s[:] = 0.0
        s[:, X : X + 2], s[:, X + 2 : X + 4] = q, dq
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
        self.tables[e, 0] = param_table(robots)
        for c_idx, c in enumerate(self._changes):
            for i in range(self.n) if c.robots is None else c.robots:
                robots[i] = dataclasses.replace(robots[i], **{c.field: getattr(robots[i], c.field) * c.factor})
            segments.append(list(robots))
            self.tables[e, c_idx + 1] = param_table(robots)
        self.robots[e] = segments
        pert = self.pert[e]
        pert[:] = 0.0
        pert[:, P_KIND] = -1.0
        horizon = self.scenario.duration
        for k, p in enumerate(episode.perturbations):
            pert[k, P_KIND], pert[k, P_START], pert[k, P_STOP] = KIND_CODE[p.kind], p.start, p.stop
            pert[k, P_AMP1], pert[k, P_AMP2] = p.amplitude
            pert[k, P_FREQ], pert[k, P_PERIOD] = p.frequency, p.period
            pert[k, P_MASK : P_MASK + self.n] = 1.0 if p.robots is None else 0.0
            if p.robots is not None:
                pert[k, [P_MASK + i for i in p.robots]] = 1.0
            if p.kind == "random":
                lv = p._levels
                needed = min(len(lv), int((min(p.stop, horizon) - p.start) / p.period) + 2)
                if needed > self.levels.shape[2]:
                    grown = np.zeros((self.n_envs, self.levels.shape[1], needed, 2))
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
        self.noise[e, :count] = rng.normal(0.0, self.scenario.sensor_noise, (count, self.n, 2))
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
        rng.normal(0.0, self.scenario.sensor_noise, (int(self.flags[e, CURSOR]), self.n, 2))

    # --- stepping ----------------------------------------------------------------------------
    def step(self, command: np.ndarray, active: np.ndarray | None = None) -> None:
        """Advance the envs in ``active`` (all by default) one control period under ``command``
        (N, l, 2) float64 [N m]; envs whose episode is over are left as they are."""
        active = ~self.done if active is None else active & ~self.done
        self.refill_where_needed(active)
        kernel = _step_parallel if self.n_envs >= PARALLEL_FROM else _step_serial
        kernel(active, command, self.bundle)

    def step_one(self, command: np.ndarray) -> bool:
        """The one-env world's step under ``command`` (l, 2) float64: False, with nothing applied, if
        a command is not finite (the caller names it), else True."""
        if self.scenario.sensor_noise:
            self.refill_where_needed()
        return _step_one(command, self.bundle)

    def external_torque(self, e: int, t: float) -> np.ndarray:
        """Env ``e``'s perturbation torques (l, 2) at time ``t`` [N m]."""
        out = np.zeros((self.n, 2))
        external_torque(e, float(t), self.pert, self.levels, out)
        return out

    def segment_of(self, e: int) -> int:
        """The parameter segment the last step of env ``e`` ran with (0 before the first step)."""
        step = int(self.flags[e, STEP])
        return segment(self.seg_steps, step - 1) if step > 0 else 0

    # --- views -------------------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        return self.state[:, :, X : X + 4]

    @property
    def applied(self) -> np.ndarray:
        return self.state[:, :, APPLIED : APPLIED + 2]

    @property
    def perturbation(self) -> np.ndarray:
        return self.state[:, :, PERT : PERT + 2]

    @property
    def measured(self) -> np.ndarray:
        return self.state[:, :, MEASURED : MEASURED + 2]

    @property
    def saturated(self) -> np.ndarray:
        return self.state[:, :, SATURATED] != 0.0

    @property
    def tracking_error(self) -> np.ndarray:
        return self.state[:, :, TRACK]

    @property
    def sync_error(self) -> np.ndarray:
        return self.state[:, :, SYNC]

    @property
    def reward(self) -> np.ndarray:
        return self.state[:, :, REWARD]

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
        """``(N, 2 l + 6)`` float32: every robot's measured q, y_d, dy_d, ddy_d (then true dq)."""
        parts = [self.measured.reshape(self.n_envs, -1), self.ref.reshape(self.n_envs, -1)]
        if self.layout.full_state:
            parts.append(self.x[:, :, 2:].reshape(self.n_envs, -1))
        return np.concatenate(parts, axis=1).astype(np.float32)
