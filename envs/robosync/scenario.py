"""What an experiment is: robots, coupling, desired trajectory, disturbances, sensing, timing.

A :class:`Scenario` is frozen and validated on construction. Its random parts (robot spread,
random trajectory, random perturbations, initial state) are distributions; :meth:`Scenario.realize`
draws them from an episode's generator into a concrete :class:`Episode`. Presets of suite ``v0``
come from :meth:`Scenario.preset`; ``dataclasses.replace`` makes variants (and re-validates).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from functools import cached_property

import numba
import numpy as np

from envs.robosync.actuator import SERVO_DRIVE, Actuator
from envs.robosync.arms import ARM_FIELDS, ARM_TYPES, parameter_names
from envs.robosync.chain import ChainParams
from envs.robosync.coupling import (
    GRAPHS,
    check_n_robots,
    coupling_graph,
    coupling_matrix,
    normalized_rows,
    parse_coupling,
)
from envs.robosync.dynamics import ArmParams
from envs.robosync.network import Network

PERTURBATION_KINDS = ("step", "pulse", "sinusoid", "random")


def require_joints(scenario, supported: tuple[int, ...], what: str) -> None:
    """ValueError unless the robots of ``scenario`` (a Scenario or the blind view of one) have a number
    of joints in ``supported``: for the parts that are defined for the paper's 2-link arms only."""
    n = scenario.nominal.n_links
    if n not in supported:
        raise ValueError(f"{what} supports arms of {' or '.join(map(str, supported))} joints; this scenario's have {n} "
                         "(the reference controller, pd, zero and the oracle drive arms of any number of joints)")  # fmt: skip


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
        return _sum_of_sines(float(t), *self._arrays)


@numba.njit(cache=True)
def _sum_of_sines(t, offset, amp, w, phase):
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


def _paper_robots() -> tuple[ArmParams, ...]:
    rows = (  # m1, m2, Bv, Bf1, w1, Bf2, w2  (docs/robots.md; geometry and inertia: ArmParams defaults)
        (0.60, 0.50, (0.05, 0.05), (0.10, 0.10), (20, 20), (0.05, 0.05), (2, 2)),
        (0.80, 0.40, (0.10, 0.08), (0.10, 0.10), (20, 20), (-0.03, -0.03), (2, 2)),
        (0.50, 0.60, (0.05, 0.05), (0.20, 0.15), (20, 20), (0.05, 0.05), (2, 2)),
        (0.70, 0.55, (0.02, 0.03), (0.10, 0.10), (50, 50), (-0.05, -0.04), (2, 2)),
    )
    return tuple(ArmParams(m1=a, m2=b, Bv=c, Bf1=d, w1=e, Bf2=f, w2=g) for a, b, c, d, e, f, g in rows)


PAPER_ROBOTS = _paper_robots()
NOMINAL_MODEL = ArmParams(m1=0.65, m2=0.5)
"""The model a model-based controller may assume (never the true robots)."""

DIVERGENCE_SPEED = 100.0
"""[rad/s] a joint faster than this (or a non-finite state) ends the episode as diverged."""


@dataclass(frozen=True)
class Scenario:
    """A synchronization experiment. Field units: s, rad, N m (the presets: ``docs/scenarios.md``).

    Besides its fields, :meth:`with_overrides` (and so every env's ``**overrides``) takes
    ``n_robots``, which :meth:`resized` applies."""

    robots: tuple = (ArmParams(),) * 4
    """the true robots (before ``spread``): 2-link ``ArmParams`` or n-link ``ChainParams``, all of one
    number of joints"""
    coupling: tuple = field(default_factory=lambda: coupling_matrix(4, 10.0))
    """K_cp of eq. (6): an (l, l) matrix (zero diagonal, >= 0), a scalar K (complete graph) or (K, graph)"""
    trajectory: Trajectory | RandomTrajectory = field(default_factory=Trajectory.paper)
    """the desired output y_d, or a distribution drawn per episode"""
    perturbations: tuple = ()
    """Perturbation or RandomPerturbations entries; their torques add to the joint torque"""
    spread: Spread | None = None
    """per-episode heterogeneity of the robots, or None"""
    sensor_noise: float = 0.0
    """std of Gaussian noise on the measured positions [rad]"""
    encoder_resolution: int | None = None
    """encoder counts per revolution (quantizes the measurement), None for ideal"""
    sensor_delay_steps: int = 0
    """the measurement reaches the agents this many control steps late (noise and encoder applied
    when it is taken); until that many steps have passed, the first measurement is repeated"""
    actuator: Actuator | None = None
    """the joints' actuator between the saturated command and the joint torque (current-loop lag, torque
    ripple and noise: ``envs.robosync.actuator.Actuator``); None: instant and exact"""
    network: Network | None = None
    """how the robots hear each other's measurements (``envs.robosync.network``): None, every agent sees
    every robot's measurement at once (suites v0, v1); a Network, neighbours only, late, lossy"""
    parameter_changes: tuple[ParameterChange, ...] = ()
    """time-varying true parameters (e.g. a payload step on m2)"""
    torque_limit: float = 25.0
    """|torque| per joint [N m]; commands beyond it saturate"""
    physics_dt: float = 2.5e-4
    """RK4 step [s]"""
    control_dt: float = 1e-3
    """control period [s], an integer multiple of physics_dt"""
    duration: float = 10.0
    """episode length [s] (truncation)"""
    t_on: float = 0.0
    """before t_on the applied torque is zero whatever the action [s]"""
    initial_state: InitialState = InitialState()
    """distribution of q0, dq0"""
    nominal: ArmParams | ChainParams = NOMINAL_MODEL
    """the model a model-based controller may assume (as many joints as the robots)"""
    name: str = "custom"

    def __post_init__(self):
        robots = self.robots
        if isinstance(robots, ARM_TYPES) or not robots or not all(isinstance(r, ARM_TYPES) for r in robots):
            raise TypeError(f"Scenario.robots must be a non-empty sequence of ArmParams or ChainParams, got {robots!r}")
        object.__setattr__(self, "robots", tuple(robots))
        n = len(robots)
        joints = sorted({r.n_links for r in robots})
        if len(joints) > 1:
            raise ValueError(f"Scenario.robots must all have the same number of joints, got {joints}")
        nj = joints[0]
        K = parse_coupling(self.coupling, n)
        object.__setattr__(self, "coupling", tuple(tuple(row) for row in K.tolist()))
        if not isinstance(self.trajectory, (Trajectory, RandomTrajectory)):
            raise TypeError(f"Scenario.trajectory must be a Trajectory or RandomTrajectory, got {self.trajectory!r}")
        if isinstance(self.trajectory, Trajectory) and self.trajectory.n_joints != nj:
            raise ValueError(f"Scenario.trajectory has {self.trajectory.n_joints} joints, the robots {nj}")
        object.__setattr__(self, "perturbations", tuple(self.perturbations))
        for p in self.perturbations:
            if not isinstance(p, (Perturbation, RandomPerturbations)):
                raise TypeError(
                    f"Scenario.perturbations entries must be Perturbation or RandomPerturbations, got {p!r}"
                )
            if isinstance(p, Perturbation) and p.robots and not all(0 <= i < n for i in p.robots):
                raise ValueError(f"Perturbation.robots {p.robots} out of range for {n} robots")
            if isinstance(p, Perturbation) and len(p.amplitude) != nj:
                raise ValueError(f"Perturbation.amplitude must have one entry per joint ({nj}), got {p.amplitude}")
        object.__setattr__(self, "parameter_changes", tuple(self.parameter_changes))
        for c in self.parameter_changes:
            if not isinstance(c, ParameterChange):
                raise TypeError(f"Scenario.parameter_changes entries must be ParameterChange, got {c!r}")
            if c.robots and not all(0 <= i < n for i in c.robots):
                raise ValueError(f"ParameterChange.robots {c.robots} out of range for {n} robots")
            if c.field not in parameter_names(robots[0]):
                raise ValueError(f"ParameterChange.field {c.field!r} is no parameter of these {nj}-link robots; "
                                 f"valid: {', '.join(parameter_names(robots[0]))}")  # fmt: skip
        for f in ("torque_limit", "physics_dt", "control_dt", "duration"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Scenario.{f} must be a finite number > 0, got {v!r}")
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(
                f"Scenario.control_dt ({self.control_dt}) must be an integer multiple of physics_dt ({self.physics_dt})"
            )
        if not 0 <= self.t_on < self.duration:
            raise ValueError(f"Scenario.t_on must lie in [0, duration={self.duration}), got {self.t_on}")
        if not (math.isfinite(self.sensor_noise) and self.sensor_noise >= 0):
            raise ValueError(f"Scenario.sensor_noise must be >= 0 [rad], got {self.sensor_noise}")
        if self.encoder_resolution is not None and not (
            isinstance(self.encoder_resolution, int) and self.encoder_resolution >= 2
        ):
            raise ValueError(
                f"Scenario.encoder_resolution must be None or an int >= 2 counts/rev, got {self.encoder_resolution!r}"
            )
        d = self.sensor_delay_steps
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= d < self.n_steps:
            raise ValueError(
                f"Scenario.sensor_delay_steps must be an int in [0, n_steps={self.n_steps}) control steps, got {d!r}"
            )
        object.__setattr__(self, "sensor_delay_steps", int(d))
        if self.actuator is not None and not isinstance(self.actuator, Actuator):
            raise TypeError(f"Scenario.actuator must be an Actuator or None, got {self.actuator!r}")
        if self.network is not None:
            if not isinstance(self.network, Network):
                raise TypeError(f"Scenario.network must be a Network or None, got {self.network!r}")
            self.network.senders(self.coupling_array)  # a hears matrix of another size: ValueError
        if not isinstance(self.initial_state, InitialState):
            raise TypeError(f"Scenario.initial_state must be an InitialState, got {self.initial_state!r}")
        if not isinstance(self.nominal, ARM_TYPES):
            raise TypeError(f"Scenario.nominal must be an ArmParams or ChainParams, got {self.nominal!r}")
        if self.nominal.n_links != nj:
            raise ValueError(f"Scenario.nominal has {self.nominal.n_links} joints, the robots {nj}: pass a nominal "
                             f"model of {nj} links")  # fmt: skip
        if self.spread is not None and not isinstance(self.spread, Spread):
            raise TypeError(f"Scenario.spread must be a Spread or None, got {self.spread!r}")

    # --- derived -------------------------------------------------------------------------------
    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    def n_joints(self) -> int:
        """Joints per robot (2 for the paper's arms)."""
        return self.robots[0].n_links

    @property
    def coupling_array(self) -> np.ndarray:
        """K_cp as a float64 ``(l, l)`` array."""
        return np.array(self.coupling)

    @property
    def coupling_weights(self) -> np.ndarray:
        """``Kn``: the rows of K_cp normalized to sum 1 (a robot without neighbours keeps a zero row):
        the weights of the neighbour disagreement in the reward and in the gains observation."""
        return normalized_rows(self.coupling_array)

    @property
    def senders(self) -> np.ndarray:
        """``(l, D)`` int64: the robots each robot hears (``Network.senders``, -1 padding); ``(l, 0)`` without
        a network, where every agent sees every robot."""
        if self.network is None:
            return np.zeros((self.n_robots, 0), dtype=np.int64)
        return self.network.senders(self.coupling_array)

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt / self.physics_dt))

    @property
    def n_steps(self) -> int:
        """Control steps in an episode."""
        return int(round(self.duration / self.control_dt))

    # --- construction --------------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str) -> Scenario:
        """A named preset of suite v0 (``PRESETS``)."""
        if name not in PRESETS:
            raise ValueError(f"unknown scenario preset {name!r}; valid presets: {', '.join(PRESETS)}")
        return PRESETS[name]()

    def with_overrides(self, **overrides) -> Scenario:
        """``dataclasses.replace`` that names an unknown field and lists the valid ones; ``n_robots=n``
        resizes the scenario first (:meth:`resized`), with the other overrides applied at once."""
        valid = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(overrides) - set(valid) - {"n_robots"})
        if unknown:
            raise TypeError(
                f"unknown Scenario field(s) {', '.join(unknown)}; valid fields: {', '.join(valid)} "
                "(and n_robots, which resizes the scenario)"
            )
        if "n_robots" in overrides:
            return self.resized(**overrides)
        return dataclasses.replace(self, **overrides) if overrides else self

    def resized(self, n_robots: int, **overrides) -> Scenario:
        """This scenario with ``n_robots`` robots, drawn as its own are.

        Robot ``i`` is ``robots[i % l]``: identical robots stay identical, the spread (if any) draws
        every robot's masses and friction from the episode seed, as do the initial states; the
        four different ``paper`` robots repeat in order (robot 4 is robot 0 again). The coupling
        keeps its graph and gain (:func:`coupling_graph`): complete stays complete, a ring a ring.
        Perturbations and parameter changes that name robots keep their indices, so shrinking below
        an index they name is an error unless ``overrides`` replaces them. ``overrides`` are
        other fields, applied in the same step (``coupling`` there is built for ``n_robots``).
        The same size returns the scenario unchanged (same draws from the same seed).

        >>> big = Scenario.preset("ring16").resized(24)
        >>> big.n_robots, coupling_graph(big.coupling_array)
        (24, (10.0, 'ring'))
        """
        check_n_robots("Scenario.resized", n_robots)
        n, l = int(n_robots), self.n_robots
        changes = {}
        if n != l:
            changes["robots"] = tuple(self.robots[i % l] for i in range(n))
            if "coupling" not in overrides:
                graph = coupling_graph(self.coupling_array)
                if graph is None:
                    raise ValueError(
                        f"cannot resize scenario {self.name!r} to {n} robots: its coupling is no named graph "
                        f"({', '.join(GRAPHS)}) with one gain; pass coupling=(K, graph) or a ({n}, {n}) matrix too"
                    )
                changes["coupling"] = graph
        changes.update(overrides)
        try:
            return self.with_overrides(**changes)
        except ValueError as exc:
            hint = "; pass the fields naming robots (perturbations, parameter_changes) along with n_robots"
            raise ValueError(
                f"scenario {self.name!r} with n_robots={n}: {exc}{hint if '.robots' in str(exc) else ''}"
            ) from None

    def realize(self, rng: np.random.Generator) -> Episode:
        """Draw the random parts of one episode, in a fixed order, from ``rng``."""
        nj = self.n_joints
        robots = self.spread.sample(rng, self.robots) if self.spread else self.robots
        traj = self.trajectory.sample(rng, nj) if isinstance(self.trajectory, RandomTrajectory) else self.trajectory
        perts = []
        for p in self.perturbations:
            perts.extend(p.sample(rng, self.n_robots, nj) if isinstance(p, RandomPerturbations) else (p,))
        q0, dq0 = self.initial_state.sample(rng, self.n_robots, nj)
        return Episode(robots=robots, trajectory=traj, perturbations=tuple(perts), q0=q0, dq0=dq0)


CHAIN_START = InitialState(-0.5, 0.5, -0.5, 0.5)
"""The initial states of the n-link presets, half the 2-link range: from ``U(-1, 1)`` the reference
controller's switch-on saturates every joint and whips the light third link of ``arm3`` past the
divergence speed (2 of 15 ``nominal3`` episodes diverged; none of 30 from this range)."""


def _heterogeneous(name: str, n: int = 4, graph: str = "complete", arm=None, spread=None, **kw) -> Scenario:
    """``n`` robots (the paper's arm, or the arm preset ``arm`` with its nominal model and
    :data:`CHAIN_START`) spread as ``spread`` (default: ``Spread()``), coupled by ``graph`` with K = 10,
    a random trajectory."""
    if arm is not None:
        kw.update(robots=(ChainParams.preset(arm),) * n, nominal=nominal_model(arm), initial_state=CHAIN_START)
    else:
        kw.update(robots=(ArmParams(),) * n)
    return Scenario(coupling=coupling_matrix(n, 10.0, graph), spread=spread or Spread(), trajectory=RandomTrajectory(),
                    name=name, **kw)  # fmt: skip


def nominal_model(arm: str) -> ChainParams:
    """The nominal model of the arm preset ``arm`` (``envs.robosync.chain.PRESETS``) in the n-link
    presets: link 1 is 0.05 kg heavier than the true arm's, as the paper arm's nominal model is."""
    true = ChainParams.preset(arm)
    return dataclasses.replace(true, m=(true.m[0] + 0.05, *true.m[1:]))


def paper_trajectory(n_joints: int) -> Trajectory:
    """The paper's ``y_d`` on joints 1 and 2, and on each further joint k a sinusoid of 0.3 rad at
    ``0.9 + 0.2 (k - 3)`` rad/s: ``y_d3 = 0.3 sin(0.9 t)``, ``y_d4 = 0.3 sin(1.1 t)``, ..."""
    paper = Trajectory.paper()
    extra = range(n_joints - 2)
    return Trajectory(offset=paper.offset + (0.0,) * len(extra),
                      amplitude=paper.amplitude + tuple((0.3,) for _ in extra),
                      frequency=paper.frequency + tuple((0.9 + 0.2 * k,) for k in extra),
                      phase=paper.phase + tuple((0.0,) for _ in extra))  # fmt: skip


def _identical(name: str, arm: str) -> Scenario:
    """Four identical arms of the preset ``arm`` on the paper's trajectory: ``nominal`` for n links."""
    true = ChainParams.preset(arm)
    return Scenario(robots=(true,) * 4, trajectory=paper_trajectory(true.n_links), nominal=nominal_model(arm),
                    initial_state=CHAIN_START, name=name)  # fmt: skip


PRESETS = {
    "paper": lambda: Scenario(
        robots=PAPER_ROBOTS,
        duration=20.0,
        t_on=5.0,
        name="paper",
        perturbations=(Perturbation("step", start=10.0, stop=15.0, amplitude=(10.0, 10.0)),),
    ),
    "nominal": lambda: Scenario(name="nominal"),
    "heterogeneous": lambda: _heterogeneous("heterogeneous"),
    "disturbance": lambda: _heterogeneous(
        "disturbance", perturbations=(RandomPerturbations(count=6, max_amplitude=10.0),)
    ),
    "noisy": lambda: _heterogeneous("noisy", sensor_noise=1e-4, encoder_resolution=2**14),
    "payload": lambda: _heterogeneous("payload", parameter_changes=(ParameterChange(5.0, "m2", 1.5),)),
    "ring16": lambda: _heterogeneous("ring16", n=16, graph="ring"),
    "saturated": lambda: _heterogeneous(
        "saturated",
        torque_limit=5.0,
        perturbations=(RandomPerturbations(count=6, max_amplitude=3.0, kinds=("step",)),),
    ),
    # suite v1 adds these: n-link arms and a lagging sensor
    "nominal3": lambda: _identical("nominal3", "arm3"),
    "ring3link": lambda: _heterogeneous("ring3link", n=8, graph="ring", arm="arm3"),
    "delayed": lambda: _heterogeneous(
        "delayed", spread=Spread(mass=(0.9, 1.1)), sensor_delay_steps=2, sensor_noise=1e-4, encoder_resolution=2**14
    ),
}
"""The presets by name: suite v0's eight, then those suite v1 adds, then suite v2's networked ones
(``envs.robosync.suites``; suite v2's other scenarios are v1's on :func:`real_hardware`)."""

JOINT_ENCODER = 2**16
"""counts per revolution of suite v2's joint encoders: a 16-bit absolute encoder (``docs/robots.md``)"""
FIELDBUS = Network()
"""suite v2's default network: each robot hears its coupled neighbours in the control period their
measurement is taken (a synchronous real-time fieldbus), and nothing of the others"""


def real_hardware(scenario: Scenario) -> Scenario:
    """``scenario`` on suite v2's real sensors and actuators, keeping whichever of its own is harsher: joint
    encoders of :data:`JOINT_ENCODER` counts, a sensor delay of at least one control step, the servo drive
    ``envs.robosync.actuator.SERVO_DRIVE`` (1 kHz current loop, 2 % ripple, torque noise) and, unless it has
    a network, :data:`FIELDBUS` (neighbours only)."""
    enc = scenario.encoder_resolution
    return scenario.with_overrides(
        encoder_resolution=min(enc, JOINT_ENCODER) if enc else JOINT_ENCODER,
        sensor_delay_steps=max(scenario.sensor_delay_steps, 1),
        actuator=scenario.actuator or SERVO_DRIVE,
        network=scenario.network or FIELDBUS,
    )


def _networked(name: str, network: Network, n: int = 16, graph: str = "ring") -> Scenario:
    return real_hardware(_heterogeneous(name, n=n, graph=graph, network=network))


PRESETS.update({
    # suite v2 adds these, on real sensors and actuators: robots that talk over a network
    "latency16": lambda: _networked("latency16", Network(latency_steps=20, jitter_steps=10)),
    "bursty": lambda: _networked("bursty", Network(latency_steps=2, jitter_steps=2, loss=0.01, burst_enter=0.005,
                                                   burst_exit=0.05, burst_loss=0.9), n=4, graph="complete"),
    "switching16": lambda: _networked("switching16", Network(latency_steps=2, failure_rate=0.5, recovery_rate=2.0)),
})  # fmt: skip
