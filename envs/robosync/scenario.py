"""What an experiment is: robots, coupling, desired trajectory, disturbances, sensing, timing.

A :class:`Scenario` is frozen and validated on construction. Its random parts (robot spread,
random trajectory, random perturbations, initial state) are distributions; :meth:`Scenario.realize`
draws them from an episode's generator into a concrete :class:`Episode`. Presets of suite ``v0``
come from :meth:`Scenario.preset`; ``dataclasses.replace`` makes variants (and re-validates).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from envs.robosync.actuator import SERVO_DRIVE, Actuator
from envs.robosync.arms import ARM_TYPES, parameter_names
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
from envs.robosync.episode import (
    Episode,
    InitialState,
    ParameterChange,
    Perturbation,
    RandomPerturbations,
    RandomTrajectory,
    Spread,
    Trajectory,
)
from envs.robosync.network import Network


def require_joints(scenario, supported: tuple[int, ...], what: str) -> None:
    """ValueError unless the robots of ``scenario`` (a Scenario or the blind view of one) have a number
    of joints in ``supported``: for the parts that are defined for the paper's 2-link arms only."""
    n = scenario.nominal.n_links
    if n not in supported:
        raise ValueError(f"{what} supports arms of {' or '.join(map(str, supported))} joints; this scenario's have {n} "
                         "(the reference controller, pd, zero and the oracle drive arms of any number of joints)")  # fmt: skip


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
