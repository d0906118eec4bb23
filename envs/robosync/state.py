"""The layout of the batched world's arrays, written once: the named columns of a robot's ``state`` row,
the ``flags`` of an env, the rows of the perturbation table, the configuration vector, and the bundle of
arrays the kernels take (:class:`WorldArrays`, and :class:`Held` holding it by reference). Shapes:
``envs.robosync.world``."""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref
from numba.extending import overload

from envs.robosync.episode import PERTURBATION_KINDS
from envs.robosync.network import NET_COLS
from envs.robosync.scenario import DIVERGENCE_SPEED, Scenario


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
TORQUE_SEED = 5  # the episode's counter-based seed of the actuator's torque noise (0 without noise)
FLAG_COLS = 6
# perturbation rows: kind code (-1: unused slot), window, frequency, period, number of random levels,
# then the amplitude per joint (n) and a 0/1 mask over the robots (from P_AMP + n)
P_KIND, P_START, P_STOP, P_FREQ, P_PERIOD, P_NLEV, P_AMP = range(7)
KIND_CODE = {kind: code for code, kind in enumerate(PERTURBATION_KINDS)}  # step, pulse, sinusoid, random
STEP_KIND, PULSE_KIND, SINUSOID_KIND, RANDOM_KIND = (KIND_CODE[k] for k in ("step", "pulse", "sinusoid", "random"))
# configuration vector
C_LIMIT, C_DT, C_H, C_NSUB, C_TON, C_MAX_SPEED, C_RESOLUTION, C_NOISE, C_WSYNC, C_WU, C_FULL, C_NSTEPS = range(12)
C_CHAIN = 12  # 1: ChainParams robots (the generic kernel), 0: the paper's ArmParams (suite v0's)
# the actuator (envs.robosync.actuator): on (0: the instant, exact one), the lag's state and mean gains per
# substep, the ripple's amplitude [N m] and periods per revolution, the torque noise's std [N m]
C_ACTUATOR, C_LAG_STATE, C_LAG_MEAN, C_RIPPLE, C_RIPPLE_PERIODS, C_TORQUE_NOISE = range(13, 19)
C_NET = 19  # 1: the robots talk over a Network (envs.robosync.network), 0: every agent sees every robot at once
NET_CFG = 20  # the network's columns (envs.robosync.network.N_*) start here
N_CFG = NET_CFG + NET_COLS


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
    motor: np.ndarray
    """the actuator's lagged torque (N, l, n) [N m], the current loop's state across control steps (a
    one-element stand-in without an actuator)"""
    senders: np.ndarray
    net_seed: np.ndarray
    link: np.ndarray
    held: np.ndarray
    ring: np.ndarray


@structref.register
class HeldType(types.StructRef):
    """numba's type of a :class:`Held`: one field, ``wt``, the bundle's tuple type."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class Held(structref.StructRefProxy):
    """A world's bundle (the tuple of :class:`WorldArrays`) held by reference (:func:`hold`): a compiled
    kernel's entry takes it in one unboxing, where the tuple costs one per array (0.7 us of a 16-robot one-env
    step: ``World.step_one``). It holds the arrays it was made from; an array replaced needs a new one."""


structref.define_boxing(HeldType, Held)


def _held(wt):
    raise NotImplementedError("compiled only (hold)")


@overload(_held)
def _held_impl(wt):
    held_type = HeldType([("wt", wt)])

    def impl(wt):
        held = structref.new(held_type)
        held.wt = wt
        return held

    return impl


@numba.njit(cache=True)
def hold(wt):
    """The :class:`Held` of the bundle ``wt`` (``World.bundle``); a kernel reads the arrays back with
    ``WorldArrays(*held.wt)``."""
    return _held(wt)


def config_vector(scenario: Scenario, w_sync: float, w_u: float, full_state: bool, chain: bool) -> np.ndarray:
    """The configuration vector ``cfg`` (``N_CFG``,) of a world of ``scenario``: the columns ``C_*``."""
    cfg = np.zeros(N_CFG)
    cfg[C_LIMIT], cfg[C_DT], cfg[C_H] = scenario.torque_limit, scenario.control_dt, scenario.physics_dt
    cfg[C_NSUB], cfg[C_TON], cfg[C_MAX_SPEED] = scenario.substeps, scenario.t_on, DIVERGENCE_SPEED
    cfg[C_RESOLUTION] = 2 * np.pi / scenario.encoder_resolution if scenario.encoder_resolution else 0.0
    cfg[C_NOISE], cfg[C_WSYNC], cfg[C_WU] = scenario.sensor_noise, w_sync, w_u
    cfg[C_FULL], cfg[C_NSTEPS] = float(full_state), scenario.n_steps
    cfg[C_CHAIN] = float(chain)
    act = scenario.actuator
    if act is not None and not act.ideal:
        cfg[C_ACTUATOR] = 1.0
        cfg[C_LAG_STATE], cfg[C_LAG_MEAN] = act.lag_coefficients(scenario.physics_dt)
        cfg[C_RIPPLE], cfg[C_RIPPLE_PERIODS] = act.ripple * scenario.torque_limit, act.ripple_periods
        cfg[C_TORQUE_NOISE] = act.noise
    if scenario.network is not None:
        cfg[C_NET] = 1.0
        cfg[NET_CFG:] = scenario.network.config(scenario.control_dt)
    return cfg


def clear_perturbations(pert: np.ndarray) -> None:
    """Mark every row of a perturbation table (..., P_AMP + n + l) unused (kind -1, zeros)."""
    pert[...] = 0.0
    pert[..., P_KIND] = -1.0


def perturbation_row(row: np.ndarray, p, n_robots: int) -> None:
    """Write the ``Perturbation`` ``p`` into ``row`` (P_AMP + n + l,): its kind code, window, frequency,
    period, amplitude per joint and the 0/1 mask of the robots it acts on (the random levels, and their
    count ``P_NLEV``, are the world's)."""
    nj = len(p.amplitude)
    mask = P_AMP + nj
    row[P_KIND], row[P_START], row[P_STOP] = KIND_CODE[p.kind], p.start, p.stop
    row[P_AMP : P_AMP + nj] = p.amplitude
    row[P_FREQ], row[P_PERIOD] = p.frequency, p.period
    row[mask : mask + n_robots] = 1.0 if p.robots is None else 0.0
    if p.robots is not None:
        row[[mask + i for i in p.robots]] = 1.0
