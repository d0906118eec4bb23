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
``(N, FLAG_COLS)`` (``STEP``, ``DIVERGED``, ``REWARD_ON``, ``CURSOR``, ``FILLED``, ``TORQUE_SEED``); ``ref`` ``(N, 3, n)``
rows ``y_d, dy_d, ddy_d``; ``obs`` float32 ``(N, l, width)`` in the layout of
``envs.robosync.layout.ObsLayout``; ``history`` ``(N, d + 1, l, n)`` the last ``d + 1`` measurements,
``d`` the scenario's ``sensor_delay_steps`` (``MEASURED`` is the oldest: what the agents see); ``motor``
``(N, l, n)`` the actuator's lagged torque (``envs.robosync.actuator``; a one-element stand-in without one).

The plant: the paper's 2-link ``ArmParams`` robots step with suite v0's kernel
(``dynamics.rk4_robot``, parameter rows ``tables`` (N, segments, l, 15)), n-link ``ChainParams``
robots with the generic one (``chain.rk4_chain_in``; 3 links ``chain3.rk4_chain3``, the same
operations unrolled; link tables ``links`` (N, segments, l, n, LINK_COLS)); the unused table is a one-element stand-in. Everything else (perturbations,
measurement, trajectory, task terms, observations) is the same code for every ``n``.

Sensor noise comes from each environment's generator, in the single env's order (the block of
the next ``min(noise_block, steps left)`` measurements is drawn at once; an episode that ends
early rewinds the generator to just after the draws it used), so environment ``i`` of a batch
reset with seed ``s`` is the single env reset with ``s + i``, bit for bit, whatever ``n_envs``. The
actuator's torque noise is counter-based (``envs.robosync.counter_rng``) from a seed each episode draws at
reset (``TORQUE_SEED``; only when its actuator has noise), so it needs no such bookkeeping.
"""

from __future__ import annotations

import os

import numba
import numpy as np

from envs.robosync.arms import is_chain, kernel_tables
from envs.robosync.chain import LINK_COLS
from envs.robosync.counter_rng import episode_seed
from envs.robosync.dynamics import N_PARAMS
from envs.robosync.episode import Episode, RandomPerturbations, RandomTrajectory
from envs.robosync.layout import OBSERVE_MODES, ObsLayout
from envs.robosync.network import LINK_STATE, network_reset, network_step
from envs.robosync.plant import change_steps, external_torque, plant_step, segment
from envs.robosync.scenario import Scenario
from envs.robosync.state import (
    C_ACTUATOR,
    C_DT,
    C_NET,
    C_NOISE,
    C_NSTEPS,
    CURSOR,
    DIVERGED,
    FILLED,
    FLAG_COLS,
    NET_CFG,
    P_AMP,
    P_NLEV,
    REWARD_ON,
    STEP,
    TORQUE_SEED,
    WorldArrays,
    X,
    clear_perturbations,
    config_vector,
    hold,
    perturbation_row,
    state_columns,
)
from envs.robosync.task_kernels import (
    W_SYNC,
    W_U,
    measure,
    observe,
    sync_weights,
    task_terms,
    trajectory_at,
)

NOISE_BLOCK = 256
"""measurements of noise drawn per generator call"""


def check_initial_state(name: str, value, n_robots: int, n_joints: int = 2) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n_robots, n_joints) or not np.all(np.isfinite(arr)):
        raise ValueError(f"reset option {name!r} must be a finite array of shape ({n_robots}, {n_joints}) "
                         f"(robots, joints), got {arr.shape}")  # fmt: skip
    return arr.copy()


def _inlined(kernel):
    """``kernel`` compiled to be inlined where it is called (numba's ``inline="always"``): a call passes the world's
    21 arrays field by field through the stack and counts a reference to each (compiled, ``env_step`` made about
    1500 stack moves and 43 atomic reference counts a call), about 1 us of a 16-robot step; inlined, neither
    happens, and the operations are the same. Into :func:`env_step` (a function of its own, which the batched
    kernels and the agents' loops call) and, with it, into the one-env step (:func:`_step_one`); never into the
    ``prange`` loop of :func:`_step_parallel` itself, where the same kernels gave a batch other bits than the
    single env (``tests/test_parallel_kernels.py``)."""
    return numba.njit(cache=True, inline="always")(kernel.py_func)


_plant_step, _measure, _trajectory_at, _task_terms, _observe = map(
    _inlined, (plant_step, measure, trajectory_at, task_terms, observe)
)


@numba.njit(cache=True)
def env_step(e, command, w):
    """One control period of env ``e`` under the commanded torque ``command`` (l, n) [N m]: the plant
    (``plant.plant_step``: gate, saturation, perturbations, RK4, divergence), the clock, then the
    measurement, y_d at the new time and the task terms. The one body of a step: the batched kernels and
    the agents' loops call it, the one-env step inlines it (``_env_step``)."""
    on = _plant_step(e, command, w)
    step = w.flags[e, STEP] + 1
    w.flags[e, STEP] = step
    _measure(e, w)
    if w.cfg[C_NET] != 0.0:
        send(e, step, w)
    _trajectory_at(e, step * w.cfg[C_DT], w)
    _task_terms(e, w, on)


@numba.njit(cache=True)
def send(e, step, w):
    """Env ``e``'s network at ``step`` (``network.network_step``) carries the measurements just taken."""
    nj = w.ref.shape[2]
    measured = state_columns(nj).MEASURED
    packet = np.empty(2 + nj)
    network_step(e, step, w.net_seed[e], w.cfg[NET_CFG:], w.senders, w.state[e, :, measured : measured + nj],
                 w.link, w.held, w.ring, packet)  # fmt: skip


@numba.njit(cache=True)
def episode_over(e, w):
    return w.flags[e, DIVERGED] != 0 or w.flags[e, STEP] >= int(w.cfg[C_NSTEPS])


@numba.njit(cache=True)
def noise_ready(e, w):
    """Whether env ``e`` has a noise sample for its next measurement (always, without noise)."""
    return w.cfg[C_NOISE] == 0.0 or w.flags[e, CURSOR] < w.flags[e, FILLED]


_env_step, _episode_over = _inlined(env_step), _inlined(episode_over)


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
def _step_one(command, held):
    """The one-env step: False (nothing applied) if ``command`` is not finite, else step env 0 (if
    its episode is not over) and True. ``command`` may be float32 (a policy's actions as they come):
    it is cast to float64 here, exactly, so the step's own kernels are compiled for float64 only.
    ``held``: the world's bundle held by reference (``state.hold``), one unboxing instead of one per array."""
    w = WorldArrays(*held.wt)
    torque = np.empty(command.shape)
    for i in range(command.shape[0]):
        for k in range(command.shape[1]):
            torque[i, k] = command[i, k]
            if not np.isfinite(torque[i, k]):
                return False
    if _episode_over(0, w):
        return True
    _env_step(0, torque, w)
    _observe(0, w)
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
        self.chain = is_chain(scenario.robots[0])
        self.observe_mode = observe
        self.senders = scenario.senders
        self.layout = ObsLayout(l, full_state=observe == "full_state", n_joints=nj, degree=self.senders.shape[1])
        self.w_sync, self.w_u = float(w_sync), float(w_u)
        self.Kn = scenario.coupling_weights
        self.sync_w = sync_weights(scenario, sync_error)
        self.cyclic = (np.arange(l)[:, None] + np.arange(l)[None, :]) % l  # row i: i, i+1, ...
        self.cfg = config_vector(scenario, self.w_sync, self.w_u, self.layout.full_state, self.chain)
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
        self.pert = np.zeros((N, max(n_pert, 1), P_AMP + nj + l))
        clear_perturbations(self.pert)
        self.levels = np.zeros((N, max(n_pert, 1), 1, nj))
        self.traj = np.zeros((N, 4, nj, n_terms))
        self.noise_block = int(noise_block)
        self.noise = np.zeros((N, self.noise_block if scenario.sensor_noise else 1, l, nj))
        self.history = np.zeros((N, scenario.sensor_delay_steps + 1, l, nj))
        self.actuated = self.cfg[C_ACTUATOR] != 0.0
        self.motor = np.zeros((N, l, nj) if self.actuated else (1, 1, 1))
        # the network's links (a one-element stand-in without one): state, packet held, packets in flight
        net, D = scenario.network, self.senders.shape[1]
        Ne, Le, De, R = (N, l, D, net.max_delay + 1) if net is not None else (1, 1, 1, 1)
        self.net_seed = np.zeros(Ne, dtype=np.uint64)
        self.link = np.zeros((Ne, Le, De, LINK_STATE))
        self.held = np.zeros((Ne, Le, De, nj))
        self.ring = np.zeros((Ne, Le, De, R, 2 + nj))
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
        self._held = None  # the bundle held by reference (state.hold), made again after a change

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_step_one_compiled"] = {}  # compiled entry points do not pickle; they are looked up again
        state["_held"] = None  # nor does the held bundle; it is made again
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
        if self.actuated:
            self.motor[e] = 0.0  # the current loop starts at rest, with the joint's zero torque
            if self.scenario.actuator.noise:
                self.flags[e, TORQUE_SEED] = episode_seed(rng)
        if self.scenario.network is not None:
            self.net_seed[e] = episode_seed(rng)
        if self.scenario.sensor_noise:
            self.refill_noise(e)
        w = self.arrays
        measure(e, w)
        if self.scenario.network is not None:
            nj, col = self.n_joints, self.columns.MEASURED
            network_reset(e, self.senders, self.state[e, :, col : col + nj], self.link, self.held, self.ring)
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
        plant = self.links if self.chain else self.tables
        for seg, rows in enumerate(segments):
            plant[e, seg] = kernel_tables(rows)[0]
        self.robots[e] = segments
        pert = self.pert[e]
        clear_perturbations(pert)
        horizon, nj = self.scenario.duration, self.n_joints
        for k, p in enumerate(episode.perturbations):
            perturbation_row(pert[k], p, self.n)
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
        held = self._held
        if held is None:
            held = self._held = hold(self.bundle)
        if command.ndim == 2 and command.flags.carray:
            # the usual commands (the PettingZoo env's stacked actions): call the kernel compiled for their
            # dtype, without numba's dispatch on their type and the held bundle's (0.8 us of a 16-robot step's 60)
            compiled = self._step_one_compiled.get(command.dtype)
            if compiled is None and command.dtype in COMMAND_DTYPES:
                compiled = _step_one.compile((numba.typeof(command), numba.typeof(held)))
                self._step_one_compiled[command.dtype] = compiled
            if compiled is not None:
                return compiled(command, held)
        return _step_one(command, held)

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
        """``(N, n (l + 3))`` float32: every robot's measured q, y_d, dy_d, ddy_d (then true dq, then on a
        network every robot's neighbour slots)."""
        parts = [self.measured.reshape(self.n_envs, -1), self.ref.reshape(self.n_envs, -1)]
        if self.layout.full_state:
            parts.append(self.x[:, :, self.n_joints :].reshape(self.n_envs, -1))
        out = np.concatenate(parts, axis=1).astype(np.float32)
        if self.layout.networked:
            out = np.concatenate([out, self.obs[:, :, self.layout.slots].reshape(self.n_envs, -1)], axis=1)
        return out
