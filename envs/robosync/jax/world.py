"""The world in JAX: pure ``reset(key, params) -> state`` and ``step(state, action)``, jit- and vmap-ready.

The same rules as the numba world (``envs.robosync.world``), one control period per ``step``: the
parameter segment in force, the ``t_on`` gate and the saturation of the command, the perturbation
torques, RK4 substeps (``envs.robosync.jax.plant``), divergence, the measurement (noise, encoder,
delay), ``y_d`` and the per-robot errors and rewards. Written for one environment; ``jax.vmap`` maps it
over a batch (:func:`reset_batch`, :func:`step_batch`).

* :class:`EnvParams` (static: hashed into the compiled program) is what a scenario fixes; built by
  :func:`make_params` from a preset name or a ``Scenario``, in ``float32`` or ``float64``.
* :class:`EnvState` is one environment's episode: its tabulated random draws (:class:`Episode`) and
  the dynamic state. ``state.params`` rides along as static data, so ``step`` needs no other argument.
* :func:`reset` draws an episode from a JAX key with the scenario's distributions (robot spread,
  random trajectory, random perturbations, initial state; sensor noise per step from the key): the
  same distributions as ``Scenario.realize``, not the same numbers. :func:`states_from_seeds` instead
  builds the states of the numba world's episodes for given seeds (``Scenario.realize`` on NumPy's
  generators, the noise drawn from the same generator in the same order), which is how the tests
  compare the two engines.

A finished episode (diverged, or ``n_steps`` taken) is left as it is by ``step`` (reward 0, done);
:mod:`envs.robosync.jax.vector` resets finished envs as Gymnasium's ``NEXT_STEP`` autoreset does.

float64 needs JAX's 64-bit mode while the functions are traced (``jax.config.update("jax_enable_x64",
True)`` or ``with jax.enable_x64(True):``); this module never switches it on behind the caller's back and
raises a ValueError naming the fix when it is off.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial, reduce
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.robosync.arms import link_table
from envs.robosync.chain import BF1, BF2, BV, COM, GRAV, INERTIA, LENGTH, LINK_COLS, MASS
from envs.robosync.core import resolve_scenario
from envs.robosync.episode import Perturbation, RandomPerturbations, RandomTrajectory
from envs.robosync.jax import plant
from envs.robosync.layout import OBSERVE_MODES
from envs.robosync.plant import change_steps, switched_on
from envs.robosync.scenario import DIVERGENCE_SPEED, Scenario
from envs.robosync.state import (
    KIND_CODE,
    P_AMP,
    P_FREQ,
    P_KIND,
    P_NLEV,
    P_PERIOD,
    P_START,
    P_STOP,
    PULSE_KIND,
    RANDOM_KIND,
    SINUSOID_KIND,
)
from envs.robosync.task_kernels import W_SYNC, W_U, sync_weights
from envs.robosync.world import World

DTYPES = ("float32", "float64")
NEVER = 2**30
"""a window's stop step when it never stops (``stop = inf``)"""
PARAMETER_COLUMNS = {"m": MASS, "l": LENGTH, "lc": COM, "I": INERTIA}
"""link-table column of each per-link parameter a ``ParameterChange`` may scale (``g``: every link's GRAV)"""


# --- what a scenario fixes ----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class EnvParams:
    """The static description of one scenario's environments (hashable: the compiled program
    depends on it). Build it with :func:`make_params`."""

    scenario: Scenario
    dtype: str
    """``float32`` or ``float64``: every float array of the state and of the computation"""
    full_state: bool
    """``observe="full_state"``: the observation ends with every robot's true dq"""
    w_sync: float
    w_u: float
    sync_w: tuple
    """the (l, l) weights of the synchronization error (``envs.robosync.world.sync_weights``)"""
    seg_steps: tuple[int, ...]
    """the control step at whose start each parameter change applies"""
    on_step: int
    """the first control step whose command is applied (``t_on``, by ``envs.robosync.world.switched_on``)"""

    @property
    def n_robots(self) -> int:
        return self.scenario.n_robots

    @property
    def n_joints(self) -> int:
        return self.scenario.n_joints

    @property
    def obs_size(self) -> int:
        """Length of the joint observation: ``n (l + 3)``, plus ``n l`` with ``full_state``."""
        l, n = self.n_robots, self.n_joints
        return n * (l + 3) + (n * l if self.full_state else 0)

    @property
    def float(self):
        return jnp.dtype(self.dtype)


jax.tree_util.register_static(EnvParams)


def make_params(scenario="paper", dtype: str = "float32", observe: str = "position", w_sync: float = W_SYNC,
                w_u: float = W_U, sync_error: str = "coupling", **overrides) -> EnvParams:  # fmt: skip
    """:class:`EnvParams` of a preset name or ``Scenario`` with field ``overrides`` (as the envs take them)."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    if observe not in OBSERVE_MODES:
        raise ValueError(f"unknown observe mode {observe!r}; valid modes: {', '.join(OBSERVE_MODES)}")
    sc = resolve_scenario(scenario, overrides)
    if sc.actuator is not None and not sc.actuator.ideal:
        raise ValueError(f"the JAX engine models the instant actuator of suites v0 and v1 only; scenario {sc.name!r} "
                         f"has Scenario.actuator={sc.actuator!r}: run it on the numba envs (envs:RoboSync-v0 and "
                         "the others), or pass actuator=None")  # fmt: skip
    if sc.network is not None:
        raise ValueError(f"the JAX engine has no network yet: scenario {sc.name!r} has one (Scenario.network); "
                         "run it on the numba world (envs:RoboSync-v0, robosync_v0)")  # fmt: skip
    _, seg = change_steps(sc)
    on = max(0, int(math.ceil(sc.t_on / sc.control_dt)) - 2)
    while not switched_on(on, sc.control_dt, sc.t_on):
        on += 1
    W = sync_weights(sc, sync_error)
    return EnvParams(sc, dtype, observe == "full_state", float(w_sync), float(w_u),
                     tuple(map(tuple, W.tolist())), tuple(int(s) for s in seg), on)  # fmt: skip


def check_precision(params: EnvParams) -> None:
    """ValueError unless JAX can trace ``params``' dtype now (float64 needs the 64-bit mode)."""
    if params.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("float64 needs JAX's 64-bit mode while tracing: call jax.config.update('jax_enable_x64', "
                         "True) first, or run inside `with jax.enable_x64(True):`; or use dtype='float32'")  # fmt: skip


# --- one episode's draws, tabulated -------------------------------------------------------------
class Perturbations(NamedTuple):
    """An episode's perturbation slots (``p``) as arrays: kind code (``envs.robosync.world.KIND_CODE``,
    -1 unused), window in seconds and in control steps ``[start_step, stop_step)``, sinusoid
    frequency [Hz], random period [s] and number of levels, amplitude (p, n) [N m], robot mask (p, l)
    and the random levels (p, levels, n)."""

    kind: jnp.ndarray
    start: jnp.ndarray
    stop: jnp.ndarray
    start_step: jnp.ndarray
    stop_step: jnp.ndarray
    freq: jnp.ndarray
    period: jnp.ndarray
    n_levels: jnp.ndarray
    amp: jnp.ndarray
    mask: jnp.ndarray
    levels: jnp.ndarray


class Episode(NamedTuple):
    """What an episode drew, as arrays: link tables per parameter segment (S, l, n, LINK_COLS), the
    perturbations, the trajectory's offset (n,) and sinusoids (n, terms) and the sensor noise table
    (n_steps + 1, l, n) of the matched path (``(0, l, n)``: noise drawn from the state's key)."""

    links: jnp.ndarray
    pert: Perturbations
    offset: jnp.ndarray
    amp: jnp.ndarray
    freq: jnp.ndarray
    phase: jnp.ndarray
    noise: jnp.ndarray


@partial(jax.tree_util.register_dataclass,
         data_fields=["episode", "key", "q", "dq", "step", "diverged", "history", "measured", "ref", "applied",
                      "perturbation", "saturated", "tracking_error", "sync_error", "reward", "reward_on"],
         meta_fields=["params"])  # fmt: skip
@dataclasses.dataclass(frozen=True)
class EnvState:
    """One environment (vmapped: a leading axis of envs on every array). Units as the numba world's views:
    ``q``, ``dq`` (l, n) [rad, rad/s]; ``history`` (d + 1, l, n) the last measurements, oldest first
    (``measured``, what the agents see, is ``history[0]``); ``ref`` (3, n) ``y_d, dy_d, ddy_d``;
    ``applied``, ``perturbation`` (l, n) [N m]; ``saturated`` (l,) bool; ``tracking_error``,
    ``sync_error``, ``reward`` (l,) per robot; ``step`` int32, ``diverged``, ``reward_on`` bool."""

    params: EnvParams
    episode: Episode
    key: jnp.ndarray
    q: jnp.ndarray
    dq: jnp.ndarray
    step: jnp.ndarray
    diverged: jnp.ndarray
    history: jnp.ndarray
    measured: jnp.ndarray
    ref: jnp.ndarray
    applied: jnp.ndarray
    perturbation: jnp.ndarray
    saturated: jnp.ndarray
    tracking_error: jnp.ndarray
    sync_error: jnp.ndarray
    reward: jnp.ndarray
    reward_on: jnp.ndarray

    @property
    def done(self) -> jnp.ndarray:
        return self.diverged | (self.step >= self.params.scenario.n_steps)

    @property
    def t(self) -> jnp.ndarray:
        return self.step * self.params.scenario.control_dt


DYNAMIC = tuple(f for f in EnvState.__dataclass_fields__ if f not in ("params", "episode"))


# --- the plant's rules --------------------------------------------------------------------------
def fold(op, x):
    """``op`` over the last axis of ``x`` (a small static one: joints, robots) as a chain of element-wise
    operations, first to last. XLA's CPU backend hands ``jnp.sum``, ``max`` and ``all`` over such an axis to its
    YNNPACK fusions, which took a quarter of a float32 step at N = 8192 (``docs/jax.md``); the chain fuses into
    the step's loops."""
    return reduce(op, [x[..., i] for i in range(x.shape[-1])])


def segment_links(params: EnvParams, links, step):
    """The link tables (l, n, LINK_COLS) in force during control step ``step`` (no gather: a select per change)."""
    out = links[0]
    for c, s in enumerate(params.seg_steps):
        out = jnp.where(step >= s, links[c + 1], out)
    return out


def external_torque(pert: Perturbations, step, t):
    """The sum of the perturbation torques (l, n) at control step ``step`` (time ``t``)."""
    active = (pert.kind >= 0) & (step >= pert.start_step) & (step < pert.stop_step)  # (p,)
    since = t - pert.start
    shape = jnp.where(pert.kind == PULSE_KIND, jnp.sin(math.pi * since / (pert.stop - pert.start)), 1.0)
    shape = jnp.where(pert.kind == SINUSOID_KIND, jnp.sin(2 * math.pi * pert.freq * since), shape)
    width = pert.levels.shape[1]
    idx = jnp.minimum(jnp.minimum(jnp.floor(since / pert.period).astype(jnp.int32), pert.n_levels - 1), width - 1)
    level = jnp.sum(jnp.where((jnp.arange(width) == jnp.maximum(idx, 0)[:, None])[..., None], pert.levels, 0.0), 1)
    per_joint = pert.amp * jnp.where((pert.kind == RANDOM_KIND)[:, None], level, shape[:, None])  # (p, n)
    weight = jnp.where(active[:, None], pert.mask, 0.0)  # (p, l)
    return jnp.einsum("pl,pn->ln", weight, per_joint)


def trajectory_at(ep: Episode, t):
    """``y_d, dy_d, ddy_d`` (3, n) at time ``t``."""
    arg = ep.freq * t + ep.phase
    s, c = jnp.sin(arg), jnp.cos(arg)
    return jnp.stack([ep.offset + fold(jnp.add, ep.amp * s), fold(jnp.add, ep.amp * ep.freq * c),
                      -fold(jnp.add, ep.amp * ep.freq * ep.freq * s)])  # fmt: skip


def quantize(params: EnvParams, q, noise):
    """A measurement of the true ``q``: plus the noise sample, rounded to the encoder's counts."""
    sc = params.scenario
    v = q + noise if sc.sensor_noise else q
    if sc.encoder_resolution:
        res = 2 * np.pi / sc.encoder_resolution
        v = jnp.rint(v / res) * res
    return v


def noise_at(params: EnvParams, episode: Episode, key, k):
    """The noise sample (l, n) of the ``k``-th measurement (0: at reset): from the episode's table on the
    matched path, else a normal draw from ``key`` folded with ``k``."""
    sc = params.scenario
    if not sc.sensor_noise:
        return 0.0
    if episode.noise.shape[0]:
        return jax.lax.dynamic_index_in_dim(episode.noise, k, keepdims=False)
    draw = jax.random.normal(jax.random.fold_in(key, k), (sc.n_robots, sc.n_joints), params.float)
    return sc.sensor_noise * draw


def task_terms(params: EnvParams, q, ref, applied, on):
    """Per robot: ``|q_i - y_d|``, ``sqrt(sum_j W_ij |q_i - q_j|^2)`` and the reward ``-dt (track^2 +
    w_sync sync^2 + w_u |u / limit|^2)`` (0 while ``on`` is False)."""
    sc = params.scenario
    t2 = fold(jnp.add, (q - ref[0]) ** 2)
    d2 = fold(jnp.add, (q[:, None, :] - q[None, :, :]) ** 2)  # (l, l)
    s2 = fold(jnp.add, jnp.asarray(params.sync_w, params.float) * d2)
    uu = fold(jnp.add, (applied / sc.torque_limit) ** 2)
    reward = jnp.where(on, -sc.control_dt * (t2 + params.w_sync * s2 + params.w_u * uu), 0.0)
    return jnp.sqrt(t2), jnp.sqrt(s2), reward


def _start(params: EnvParams, episode: Episode, key, q0, dq0) -> EnvState:
    """The state at the start of ``episode``: the first measurement (filling the delay line), y_d(0), the task terms."""
    check_precision(params)
    sc, f = params.scenario, params.float
    l, n = sc.n_robots, sc.n_joints
    q0, dq0 = jnp.asarray(q0, f), jnp.asarray(dq0, f)
    m0 = quantize(params, q0, noise_at(params, episode, key, 0))
    ref = trajectory_at(episode, jnp.asarray(0.0, f))
    zeros = jnp.zeros((l, n), f)
    track, sync, reward = task_terms(params, q0, ref, zeros, False)
    history = jnp.broadcast_to(m0, (sc.sensor_delay_steps + 1, l, n))
    return EnvState(params, episode, key, q0, dq0, jnp.int32(0), jnp.bool_(False), history, m0, ref, zeros, zeros,
                    jnp.zeros(l, bool), track, sync, reward, jnp.bool_(False))  # fmt: skip


def step(state: EnvState, action) -> tuple[EnvState, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """One control period under the commanded torque ``action`` (l, n) [N m] (or flat, ``(l n,)``):
    ``(state, joint observation, reward summed over robots, done)``. A finished episode stays as it is."""
    params, ep = state.params, state.episode
    sc, f = params.scenario, params.float
    l, n = sc.n_robots, sc.n_joints
    action = jnp.reshape(action, (l, n)).astype(f)
    k = state.step
    t = k.astype(f) * sc.control_dt
    on = k >= params.on_step
    pert = external_torque(ep.pert, k, t).astype(f)
    command = jnp.where(on, action, 0.0)
    applied = jnp.clip(command, -sc.torque_limit, sc.torque_limit)
    saturated = fold(jnp.logical_or, (command > sc.torque_limit) | (command < -sc.torque_limit))
    links = segment_links(params, ep.links, k)
    q, dq = plant.advance(state.q, state.dq, applied + pert, links, sc.physics_dt, sc.substeps)
    finite = fold(jnp.logical_and, jnp.isfinite(jnp.concatenate([q.reshape(-1), dq.reshape(-1)])))
    diverged = ~finite | (fold(jnp.maximum, jnp.abs(dq).reshape(-1)) > DIVERGENCE_SPEED)
    q, dq = jnp.where(finite, q, state.q), jnp.where(finite, dq, state.dq)
    k1 = k + 1
    m = quantize(params, q, noise_at(params, ep, state.key, k1))
    history = jnp.concatenate([state.history[1:], m[None]], 0)
    ref = trajectory_at(ep, k1.astype(f) * sc.control_dt)
    track, sync, reward = task_terms(params, q, ref, applied, on)
    new = dict(q=q, dq=dq, step=k1, diverged=diverged, history=history, measured=history[0], ref=ref,
               applied=applied, perturbation=pert, saturated=saturated, tracking_error=track, sync_error=sync,
               reward=reward, reward_on=on)  # fmt: skip
    finished = state.done
    new = {name: jnp.where(finished, getattr(state, name), v) for name, v in new.items()}
    new["reward"] = jnp.where(finished, 0.0, new["reward"]).astype(f)
    out = dataclasses.replace(state, **new)
    return out, observation(out), fold(jnp.add, out.reward), out.done


def observation(state: EnvState) -> jnp.ndarray:
    """The joint observation of ``RoboSync-v0`` (float32): every robot's measured q, then ``y_d, dy_d,
    ddy_d``, then (``full_state``) every robot's true dq."""
    parts = [state.measured.reshape(-1), state.ref.reshape(-1)]
    if state.params.full_state:
        parts.append(state.dq.reshape(-1))
    return jnp.concatenate(parts).astype(jnp.float32)


def agent_observations(state: EnvState) -> jnp.ndarray:
    """The per-agent observations (l, width) float32 of the PettingZoo env (``envs.robosync.layout.ObsLayout``):
    own measured q, ``y_d, dy_d, ddy_d``, the others' measured q in cyclic order (then the true dq of robots
    i, i+1, ... with ``full_state``)."""
    l = state.params.n_robots
    order = (np.arange(l)[:, None] + np.arange(l)[None, :]) % l  # row i: i, i+1, ... (static)
    ring = state.measured[order]  # (l, l, n)
    parts = [ring[:, 0], jnp.broadcast_to(state.ref.reshape(-1), (l, state.ref.size)), ring[:, 1:].reshape(l, -1)]
    if state.params.full_state:
        parts.append(state.dq[order].reshape(l, -1))
    return jnp.concatenate(parts, 1).astype(jnp.float32)


# --- episodes drawn in JAX ----------------------------------------------------------------------
def _change_column(field: str) -> tuple[int, slice]:
    """``(column, links)`` of the link table a ``ParameterChange.field`` scales."""
    if field == "g":
        return GRAV, slice(None)
    name = field.rstrip("0123456789")
    k = int(field[len(name) :]) - 1
    return PARAMETER_COLUMNS[name], slice(k, k + 1)


def _segments(params: EnvParams, links):
    """The link tables (S, l, n, LINK_COLS) of every parameter segment from the first one's (l, n, LINK_COLS)."""
    changes, _ = change_steps(params.scenario)
    out = [links]
    for c in changes:
        col, ks = _change_column(c.field)
        robots = np.zeros(params.n_robots, bool)
        robots[list(range(params.n_robots)) if c.robots is None else list(c.robots)] = True
        scale = np.ones((params.n_robots, params.n_joints, LINK_COLS))
        scale[robots, ks, col] = c.factor
        links = links * scale
        out.append(links)
    return jnp.stack(out)


def _fixed_rows(params: EnvParams, p: Perturbation, horizon: float) -> dict:
    """One fixed ``Perturbation``'s slot, as the numba world tabulates it."""
    sc = params.scenario
    mask = np.zeros(sc.n_robots) if p.robots is not None else np.ones(sc.n_robots)
    if p.robots is not None:
        mask[list(p.robots)] = 1.0
    lv = p._levels if p.kind == "random" else np.zeros((1, sc.n_joints))
    needed = min(len(lv), int((min(p.stop, horizon) - p.start) / p.period) + 2) if p.kind == "random" else 1
    return dict(kind=KIND_CODE[p.kind], start=p.start, stop=p.stop, freq=p.frequency, period=p.period,
                n_levels=len(lv), amp=np.array(p.amplitude), mask=mask, levels=lv[:needed])  # fmt: skip


def _window_steps(start, stop, dt: float):
    """``[start_step, stop_step)``: the first control steps ``s`` with ``s dt >= start`` and ``>= stop``."""
    first = lambda t: jnp.where(jnp.isfinite(t), jnp.ceil(t / dt - 1e-9), NEVER).astype(jnp.int32)  # noqa: E731
    return first(start), first(stop)


def _stack_slots(params: EnvParams, slots: list[dict]) -> Perturbations:
    """Perturbation slots (dicts of arrays) as :class:`Perturbations`, the levels padded to one width."""
    sc, f = params.scenario, params.float
    if not slots:
        z = jnp.zeros((0,), f)
        return Perturbations(jnp.zeros((0,), jnp.int32), z, z, jnp.zeros((0,), jnp.int32), jnp.zeros((0,), jnp.int32),
                             z, z, jnp.zeros((0,), jnp.int32), jnp.zeros((0, sc.n_joints), f),
                             jnp.zeros((0, sc.n_robots), f), jnp.zeros((0, 1, sc.n_joints), f))  # fmt: skip
    width = max(s["levels"].shape[0] for s in slots)
    levels = [jnp.pad(jnp.asarray(s["levels"], f), ((0, width - s["levels"].shape[0]), (0, 0))) for s in slots]
    col = lambda name, dtype=f: jnp.stack([jnp.asarray(s[name], dtype) for s in slots])  # noqa: E731
    start, stop = col("start"), col("stop")
    start_step, stop_step = _window_steps(start, stop, sc.control_dt)
    if "start_step" in slots[0]:  # tabulated exactly in NumPy (the matched path)
        start_step, stop_step = col("start_step", jnp.int32), col("stop_step", jnp.int32)
    return Perturbations(col("kind", jnp.int32), start, stop, start_step, stop_step, col("freq"), col("period"),
                         col("n_levels", jnp.int32), col("amp"), col("mask"), jnp.stack(levels))  # fmt: skip


def _random_slots(params: EnvParams, rp: RandomPerturbations, key) -> list[dict]:
    """``rp.count`` slots drawn as ``RandomPerturbations.sample`` draws them (kind, window, amplitude, robot,
    frequency), the random kind's levels from the key instead of a NumPy seed."""
    sc = params.scenario
    f, l, n = params.float, sc.n_robots, sc.n_joints
    width = int(math.ceil(rp.max_length / Perturbation.period)) + 2
    codes = jnp.array([KIND_CODE[k] for k in rp.kinds], jnp.int32)
    out = []
    for key_p in jax.random.split(key, rp.count):
        ks = jax.random.split(key_p, 7)
        start = jax.random.uniform(ks[0], (), f, 0.0, rp.horizon - 0.1)
        length = jax.random.uniform(ks[1], (), f, 0.1, rp.max_length)
        robot = jax.random.randint(ks[4], (), 0, l)
        out.append(dict(kind=codes[jax.random.randint(ks[2], (), 0, len(rp.kinds))], start=start, stop=start + length,
                        amp=jax.random.uniform(ks[3], (n,), f, -rp.max_amplitude, rp.max_amplitude),
                        mask=(jnp.arange(l) == robot).astype(f), freq=jax.random.uniform(ks[5], (), f, 0.2, 2.0),
                        period=Perturbation.period, n_levels=width,
                        levels=jax.random.uniform(ks[6], (width, n), f, -1.0, 1.0)))  # fmt: skip
    return out


def reset(key, params: EnvParams) -> EnvState:
    """A fresh episode drawn from ``key`` with the scenario's distributions (module docstring)."""
    check_precision(params)
    sc, f = params.scenario, params.float
    l, n = sc.n_robots, sc.n_joints
    k_spread, k_traj, k_pert, k_init, k_noise = jax.random.split(key, 5)
    links = jnp.asarray(np.stack([link_table(r) for r in sc.robots]), f)
    if sc.spread is not None:
        km, kf = jax.random.split(k_spread)
        mass = jax.random.uniform(km, (l,), f, *sc.spread.mass)[:, None]
        fric = jax.random.uniform(kf, (l,), f, *sc.spread.friction)[:, None]
        for col, by in ((MASS, mass), (INERTIA, mass), (BV, fric), (BF1, fric), (BF2, fric)):
            links = links.at[:, :, col].multiply(by)
    traj = sc.trajectory
    if isinstance(traj, RandomTrajectory):
        k1, k2, k3, k4 = jax.random.split(k_traj, 4)
        shape = (n, traj.n_terms)
        offset = jax.random.uniform(k1, (n,), f, -traj.offset, traj.offset)
        amp = jax.random.uniform(k2, shape, f, 0.0, traj.amplitude)
        freq = jax.random.uniform(k3, shape, f, *traj.frequency)
        phase = jax.random.uniform(k4, shape, f, 0.0, 2 * math.pi)
    else:
        offset, amp, freq, phase = (jnp.asarray(a, f) for a in traj._arrays)
    slots = []
    for i, p in enumerate(sc.perturbations):
        if isinstance(p, RandomPerturbations):
            slots.extend(_random_slots(params, p, jax.random.fold_in(k_pert, i)))
        else:
            slots.append(_fixed_rows(params, p, sc.duration))
    init = sc.initial_state
    kq, kd = jax.random.split(k_init)
    q0 = jax.random.uniform(kq, (l, n), f, init.q_low, init.q_high)
    dq0 = jax.random.uniform(kd, (l, n), f, init.dq_low, init.dq_high)
    episode = Episode(_segments(params, links), _stack_slots(params, slots), offset, amp, freq, phase,
                      jnp.zeros((0, l, n), f))  # fmt: skip
    return _start(params, episode, k_noise, q0, dq0)


def step_autoreset(state: EnvState, action, key) -> tuple[EnvState, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """:func:`step`, then a fresh episode from ``key`` where this step ended one (the returned observation is
    then the new episode's first; ``reward`` and ``done`` are the ended step's): the autoreset of JAX RL
    loops (Brax's and gymnax's), for training inside one ``jax.lax.scan``."""
    state, obs, reward, done = step(state, action)
    fresh = reset(key, state.params)
    state = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, state)
    return state, jnp.where(done, observation(fresh), obs), reward, done


reset_batch = jax.jit(jax.vmap(reset, in_axes=(0, None)))
"""``reset`` of a batch: keys (N,) -> states (N, ...)"""
step_batch = jax.jit(jax.vmap(step))
"""``step`` of a batch: states (N, ...), actions (N, l, n) or (N, l n)"""


# --- the numba world's episodes ---------------------------------------------------------------------
def states_from_seeds(params: EnvParams, seeds) -> EnvState:
    """The batched state (N = len(seeds)) of the numba world's episodes: env ``i`` is what
    ``World.reset_env(i, np.random.default_rng(seeds[i]))`` draws (robots, trajectory, perturbations,
    initial state, tabulated by that world), its sensor noise the generator's next ``n_steps + 1``
    normal draws after ``Scenario.realize``, which is what the numba world measures with."""
    check_precision(params)
    sc, f = params.scenario, params.float
    world = World(sc, len(seeds))
    states = []
    for e, seed in enumerate(seeds):
        rng = np.random.default_rng(int(seed))
        world.reset_env(e, rng)
        rng = np.random.default_rng(int(seed))
        sc.realize(rng)
        noise = rng.normal(0.0, sc.sensor_noise, (sc.n_steps + 1, sc.n_robots, sc.n_joints)) if sc.sensor_noise else (
            np.zeros((0, sc.n_robots, sc.n_joints)))  # fmt: skip
        links = jnp.asarray(np.stack([np.stack([link_table(r) for r in seg]) for seg in world.robots[e]]), f)
        slots = []
        for row, lv in zip(world.pert[e], world.levels[e]):
            if row[P_KIND] < 0:
                continue
            start_step, stop_step = (_first_step(row[c], sc.control_dt) for c in (P_START, P_STOP))
            slots.append(dict(kind=int(row[P_KIND]), start=row[P_START], stop=row[P_STOP], freq=row[P_FREQ],
                              period=row[P_PERIOD], n_levels=int(row[P_NLEV]), amp=row[P_AMP : P_AMP + sc.n_joints],
                              mask=row[P_AMP + sc.n_joints :], levels=lv, start_step=start_step,
                              stop_step=stop_step))  # fmt: skip
        traj = world.traj[e]
        episode = Episode(links, _stack_slots(params, slots), jnp.asarray(traj[0, :, 0], f), *(jnp.asarray(a, f) for a in traj[1:]),
                          jnp.asarray(noise, f))  # fmt: skip
        x = world.x[e]
        states.append(_start(params, episode, jax.random.key(int(seed)), x[:, : sc.n_joints], x[:, sc.n_joints :]))
    return jax.tree.map(lambda *a: jnp.stack(a), *states)


def _first_step(t: float, dt: float) -> int:
    """The first control step ``s`` whose time ``s dt`` (float64, as the numba world computes it) is >= ``t``."""
    if not math.isfinite(t):
        return NEVER
    s = max(0, int(math.ceil(t / dt)) - 2)
    while s * dt < t:
        s += 1
    return s
