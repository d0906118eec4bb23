"""What one episode of a scenario is made of: the desired trajectory (fixed or drawn), the external
torques (fixed or drawn), changes of the robots' parameters, the spread the robots are drawn with, the
initial state, and :class:`Episode`, one realization with everything drawn. ``envs.robosync.scenario``'s
:class:`~envs.robosync.scenario.Scenario` holds these and draws an :class:`Episode` from them."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

from envs.robosync.arms import ARM_FIELDS

PERTURBATION_KINDS = ("step", "pulse", "sinusoid", "random")


def _joint_rows(name: str, value, n_joints: int, n_terms: int | None = None) -> tuple:
    """``value`` as ``n_joints`` rows of ``n_terms`` floats (a number: every entry; one number per
    joint: one term); ValueError naming ``name`` and the shape expected."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full((n_joints, n_terms or 1), float(arr))
    if arr.ndim == 1 and arr.shape[0] == n_joints:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] != n_joints or (n_terms is not None and arr.shape[1] != n_terms):
        raise ValueError(f"{name} must have shape ({n_joints}, {n_terms or 'k'}) (joint, term), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return tuple(tuple(float(v) for v in row) for row in arr)


def _per_joint(name: str, value) -> tuple[float, ...]:
    """One finite float per joint from a sequence, or a number for both joints of a 2-link arm."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(2, float(arr))
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a number (2 joints) or a finite sequence, one entry per joint, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Trajectory:
    """Desired output ``y_d(t)`` per joint k: ``offset_k + sum_j amplitude_kj sin(frequency_kj t + phase_kj)``.

    Smooth, with analytic first and second derivatives. Angles in rad, frequencies in rad/s. The
    offset's length is the number of joints (a number: 2 joints); the other fields are
    ``(joints, terms)``."""

    offset: tuple[float, ...] = (0.0, 0.0)
    amplitude: tuple = ((0.0,), (0.0,))
    frequency: tuple = ((1.0,), (1.0,))
    phase: tuple = ((0.0,), (0.0,))

    def __post_init__(self):
        offset = _per_joint("Trajectory.offset", self.offset)
        nj = len(offset)
        object.__setattr__(self, "offset", offset)
        amp = _joint_rows("Trajectory.amplitude", self.amplitude, nj)
        n = len(amp[0])
        object.__setattr__(self, "amplitude", amp)
        object.__setattr__(self, "frequency", _joint_rows("Trajectory.frequency", self.frequency, nj, n))
        object.__setattr__(self, "phase", _joint_rows("Trajectory.phase", self.phase, nj, n))

    @property
    def n_joints(self) -> int:
        return len(self.offset)

    @classmethod
    def paper(cls) -> Trajectory:
        """``y_d(t) = (0.2 + 0.5 sin(0.5 t), 0.4 cos(0.7 t))``."""
        return cls(offset=(0.2, 0.0), amplitude=((0.5,), (0.4,)), frequency=((0.5,), (0.7,)),
                   phase=((0.0,), (math.pi / 2,)))  # fmt: skip

    @cached_property
    def _arrays(self):
        return (np.array(self.offset), np.array(self.amplitude), np.array(self.frequency), np.array(self.phase))

    def __call__(self, t: float) -> np.ndarray:
        """``(3, n_joints)``: rows ``y_d``, ``dy_d``, ``ddy_d`` at time ``t`` [s]."""
        return sum_of_sines(float(t), *self._arrays)


@numba.njit(cache=True)
def sum_of_sines(t, offset, amp, w, phase):
    out = np.zeros((3, offset.shape[0]))
    for k in range(offset.shape[0]):
        out[0, k] = offset[k]
        for j in range(amp.shape[1]):
            arg = w[k, j] * t + phase[k, j]
            s, c = math.sin(arg), math.cos(arg)
            out[0, k] += amp[k, j] * s
            out[1, k] += amp[k, j] * w[k, j] * c
            out[2, k] -= amp[k, j] * w[k, j] * w[k, j] * s
    return out


@dataclass(frozen=True)
class RandomTrajectory:
    """Distribution of trajectories: per joint an offset ``U(-offset, offset)`` plus ``n_terms``
    sinusoids with amplitude ``U(0, amplitude)``, frequency ``U(*frequency)``, phase ``U(0, 2 pi)``."""

    offset: float = 0.3
    amplitude: float = 0.4
    frequency: tuple[float, float] = (0.2, 1.0)
    n_terms: int = 2

    def sample(self, rng: np.random.Generator, n_joints: int = 2) -> Trajectory:
        k, nj = self.n_terms, n_joints
        return Trajectory(
            offset=tuple(rng.uniform(-self.offset, self.offset, nj)),
            amplitude=rng.uniform(0.0, self.amplitude, (nj, k)),
            frequency=rng.uniform(*self.frequency, (nj, k)),
            phase=rng.uniform(0.0, 2 * math.pi, (nj, k)),
        )


@dataclass(frozen=True)
class Perturbation:
    """External torque added to the joint torque of the robots in ``robots`` (None: all) during
    ``[start, stop)`` [s]. ``amplitude`` [N m] per joint (a number: both joints of a 2-link arm).
    Shapes over the window:

    ``step``: constant; ``pulse``: half-sine bump; ``sinusoid``: ``sin(2 pi frequency (t - start))``;
    ``random``: piecewise constant, a fresh ``U(-1, 1)`` factor per joint every ``period`` s,
    drawn from ``seed``."""

    kind: str = "step"
    start: float = 0.0
    stop: float = math.inf
    amplitude: tuple[float, ...] = (0.0, 0.0)
    robots: tuple[int, ...] | None = None
    frequency: float = 1.0
    """[Hz], sinusoid only"""
    period: float = 0.5
    """[s], random only"""
    seed: int = 0
    """random only"""

    def __post_init__(self):
        if self.kind not in PERTURBATION_KINDS:
            raise ValueError(f"unknown Perturbation.kind {self.kind!r}; valid kinds: {', '.join(PERTURBATION_KINDS)}")
        if not self.start < self.stop:
            raise ValueError(f"Perturbation window must have start < stop, got [{self.start}, {self.stop})")
        if self.kind == "pulse" and not math.isfinite(self.stop):
            raise ValueError("a pulse Perturbation needs a finite stop")
        object.__setattr__(self, "amplitude", _per_joint("Perturbation.amplitude", self.amplitude))
        if self.robots is not None:
            object.__setattr__(self, "robots", tuple(int(i) for i in self.robots))
        if self.frequency <= 0 or self.period <= 0:
            raise ValueError("Perturbation.frequency and Perturbation.period must be > 0")

    @cached_property
    def _levels(self) -> np.ndarray:
        n = int(math.ceil((min(self.stop, 1e6) - self.start) / self.period)) + 1
        return np.random.default_rng(self.seed).uniform(-1.0, 1.0, (min(n, 100_000), len(self.amplitude)))


@dataclass(frozen=True)
class RandomPerturbations:
    """Distribution of ``count`` perturbations of random kind (among ``kinds``), robot, window
    inside ``[0, horizon)`` s and amplitude ``U(-max_amplitude, max_amplitude)`` per joint."""

    count: int = 4
    max_amplitude: float = 10.0
    kinds: tuple[str, ...] = ("step", "pulse", "sinusoid")
    horizon: float = 10.0
    max_length: float = 2.0

    def sample(self, rng: np.random.Generator, n_robots: int, n_joints: int = 2) -> tuple[Perturbation, ...]:
        out = []
        for _ in range(self.count):
            start = rng.uniform(0.0, self.horizon - 0.1)
            length = rng.uniform(0.1, self.max_length)
            out.append(Perturbation(
                kind=str(rng.choice(self.kinds)), start=start, stop=start + length,
                amplitude=tuple(rng.uniform(-self.max_amplitude, self.max_amplitude, n_joints)),
                robots=(int(rng.integers(n_robots)),), frequency=float(rng.uniform(0.2, 2.0)),
                seed=int(rng.integers(2**31)),
            ))  # fmt: skip
        return tuple(out)


PARAMETER_NAME = re.compile(r"(m|l|lc|I)[1-9][0-9]*|g")


@dataclass(frozen=True)
class ParameterChange:
    """At ``time`` [s], multiply the parameter ``field`` of the robots in ``robots`` (None: all) by ``factor``
    (e.g. a payload: ``ParameterChange(5.0, "m2", 1.5)``). ``field``: a scalar ``ArmParams`` field
    (``m1``, ``m2``, ``l1``, ``l2``, ``lc1``, ``lc2``, ``I1``, ``I2``, ``g``), or for an n-link arm a
    link's ``m``, ``l``, ``lc`` or ``I`` with its number (``m3``); the scenario checks it exists."""

    time: float
    field: str
    factor: float
    robots: tuple[int, ...] | None = None

    def __post_init__(self):
        if not (isinstance(self.field, str) and PARAMETER_NAME.fullmatch(self.field)):
            raise ValueError(
                f"ParameterChange.field {self.field!r} names no arm parameter; valid: {', '.join(ARM_FIELDS)} "
                "(and m3, lc3, ... on arms of more links)"
            )
        if not (math.isfinite(self.factor) and self.factor > 0):
            raise ValueError(f"ParameterChange.factor must be finite and > 0, got {self.factor}")


@dataclass(frozen=True)
class Spread:
    """Per-episode heterogeneity: each robot's masses times ``U(*mass)`` and friction times ``U(*friction)``."""

    mass: tuple[float, float] = (0.6, 1.4)
    friction: tuple[float, float] = (0.5, 2.0)

    def sample(self, rng: np.random.Generator, robots) -> tuple:
        n = len(robots)
        ms, fs = rng.uniform(*self.mass, n), rng.uniform(*self.friction, n)
        return tuple(r.scaled(mass=m, friction=f) for r, m, f in zip(robots, ms, fs))


@dataclass(frozen=True)
class InitialState:
    """``q0 ~ U(q_low, q_high)`` [rad] and ``dq0 ~ U(dq_low, dq_high)`` [rad/s] per joint."""

    q_low: float = -1.0
    q_high: float = 1.0
    dq_low: float = -1.0
    dq_high: float = 1.0

    def sample(self, rng: np.random.Generator, n_robots: int, n_joints: int = 2) -> tuple[np.ndarray, np.ndarray]:
        shape = (n_robots, n_joints)
        return rng.uniform(self.q_low, self.q_high, shape), rng.uniform(self.dq_low, self.dq_high, shape)


@dataclass(frozen=True)
class Episode:
    """One realization of a scenario: everything random has been drawn."""

    robots: tuple
    trajectory: Trajectory
    perturbations: tuple[Perturbation, ...]
    q0: np.ndarray
    dq0: np.ndarray
