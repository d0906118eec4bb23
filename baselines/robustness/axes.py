"""The robustness axes: what each one changes in a scenario, and its levels.

An axis is a family of scenarios: ``axis.apply(scenario, level)`` is ``scenario`` made worse by
``level`` through ``dataclasses.replace`` (on the Scenario and on its robots' ``ArmParams``), and
the first level is the identity, so level 0 of every axis is the scenario itself (the *nominal*
level; tested). Every axis adds to what the scenario has already (a preset's own sensor noise,
encoder, delay or perturbations stay), so the same axis applies to every preset of a suite.

Each axis carries a ``version``: the records of a sweep are stored under it, and it changes
whenever what a level means changes (a new shape of the torque noise, other robots' parameters
scaled), so a changed definition is evaluated again, never mixed with old records. Adding or
removing a level changes no version: records are keyed by the level's value.

| axis | level | unit | what it changes |
|---|---|---|---|
| ``mass`` | factor >= 1 on the true ``m1``, ``m2`` | - | the robots' link masses; the controller's ``nominal`` model stays |
| ``mass-light`` | factor <= 1 on the true ``m1``, ``m2`` | - | the same, lighter: the other side of the mismatch |
| ``inertia`` | factor on the true ``I1``, ``I2`` | - | the links' inertias about their centres of mass |
| ``friction`` | factor on the true ``Bv``, ``Bf1``, ``Bf2`` | - | viscous and Coulomb/Stribeck friction |
| ``sensor-noise`` | std added in quadrature | rad | Gaussian noise on every measured position |
| ``encoder`` | bits per revolution | bit | quantization (the coarser of the preset's and ``2**bits`` counts/rev) |
| ``delay`` | control steps added | step | the measurement's age (``sensor_delay_steps``) |
| ``torque-noise`` | amplitude | N m | on every joint, a torque ``U(-a, a)``, a fresh one every control step |
| ``actuator-bandwidth`` | current-loop bandwidth | Hz | the first-order lag between command and torque (``Scenario.actuator``) |
| ``latency`` | control steps added | step | every link's one-way latency (``Scenario.network``) |
| ``packet-loss`` | probability | - | every packet's independent loss (the channel's good state) |
| ``link-failures`` | failure rate | 1/s | links fail at this rate and recover at 2 /s (both directions) |

The network axes give a scenario without a network (suites v0, v1) the fieldbus of suite v2
(``Network()``: neighbours only, at once) at every level but the first, which stays the scenario itself;
the observation then has the networked layout. The ``torque-noise`` axis keeps its
uniform perturbation torques rather than the actuator's Gaussian noise (``Actuator.noise``): the committed
sweeps hold its records.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

from envs.robosync.actuator import Actuator
from envs.robosync.episode import Perturbation
from envs.robosync.network import Network
from envs.robosync.scenario import Scenario

TORQUE_NOISE_SEED = 7000
"""robot ``i``'s torque noise is drawn from seed ``TORQUE_NOISE_SEED + i``: the same sequence in every episode
and at every level (only scaled), so two levels or two policies differ by the amplitude alone"""
LINK_RECOVERY = 2.0
"""[1/s] the recovery rate of the ``link-failures`` axis's links (a failed link is down 0.5 s on average)"""
BANDWIDTH_LEVELS = (None, 1000.0, 500.0, 200.0, 100.0, 70.0, 50.0, 40.0)
"""the ``actuator-bandwidth`` levels [Hz]: from the instant actuator past where the reference controller breaks"""


@dataclass(frozen=True)
class Axis:
    """A robustness axis: ``levels`` (the first is the nominal one, the identity) and how a level changes a
    scenario (``apply``)."""

    name: str
    version: int
    unit: str
    what: str
    """one line: what a level is"""
    levels: tuple
    apply: Callable[[Scenario, object], Scenario]
    """``(scenario, level) -> scenario``; the identity at ``levels[0]``"""

    def scenario(self, scenario: Scenario, level) -> Scenario:
        """``scenario`` at ``level`` (one of ``levels``)."""
        return self.apply(scenario, level)

    def label(self, level) -> str:
        """The level as the tables and plots show it."""
        if level is None:
            return "ideal"
        return f"{level:g}" if isinstance(level, float) else str(level)


def _robots(scenario: Scenario, change: Callable) -> Scenario:
    return dataclasses.replace(scenario, robots=tuple(change(r) for r in scenario.robots))


def _mass(scenario: Scenario, factor: float) -> Scenario:
    return _robots(scenario, lambda r: dataclasses.replace(r, m1=r.m1 * factor, m2=r.m2 * factor))


def _inertia(scenario: Scenario, factor: float) -> Scenario:
    return _robots(scenario, lambda r: dataclasses.replace(r, I1=r.I1 * factor, I2=r.I2 * factor))


def _friction(scenario: Scenario, factor: float) -> Scenario:
    return _robots(scenario, lambda r: r.scaled(friction=factor))


def _sensor_noise(scenario: Scenario, std: float) -> Scenario:
    return dataclasses.replace(scenario, sensor_noise=math.hypot(scenario.sensor_noise, std))


def _encoder(scenario: Scenario, bits: int | None) -> Scenario:
    if bits is None:
        return scenario
    own = scenario.encoder_resolution
    return dataclasses.replace(scenario, encoder_resolution=min(own or 2**bits, 2**bits))


def _delay(scenario: Scenario, steps: int) -> Scenario:
    return dataclasses.replace(scenario, sensor_delay_steps=scenario.sensor_delay_steps + steps)


def _torque_noise(scenario: Scenario, amplitude: float) -> Scenario:
    if amplitude == 0:
        return scenario
    n = scenario.n_joints
    noise = tuple(Perturbation("random", 0.0, scenario.duration, (amplitude,) * n, robots=(i,),
                               period=scenario.control_dt, seed=TORQUE_NOISE_SEED + i)
                  for i in range(scenario.n_robots))  # fmt: skip
    return dataclasses.replace(scenario, perturbations=scenario.perturbations + noise)


def _actuator_bandwidth(scenario: Scenario, bandwidth: float | None) -> Scenario:
    if bandwidth is None:
        return scenario
    own = scenario.actuator or Actuator()
    slower = bandwidth if own.bandwidth is None else min(own.bandwidth, bandwidth)
    return dataclasses.replace(scenario, actuator=dataclasses.replace(own, bandwidth=slower))


def _network(scenario: Scenario, **change) -> Scenario:
    own = scenario.network or Network()
    return dataclasses.replace(scenario, network=dataclasses.replace(own, **change))


def _latency(scenario: Scenario, steps: int) -> Scenario:
    if steps == 0:
        return scenario
    own = scenario.network.latency_steps if scenario.network is not None else 0
    return _network(scenario, latency_steps=own + steps)


def _packet_loss(scenario: Scenario, p: float) -> Scenario:
    if p == 0:
        return scenario
    own = scenario.network.loss if scenario.network is not None else 0.0
    return _network(scenario, loss=1.0 - (1.0 - own) * (1.0 - p))


def _link_failures(scenario: Scenario, rate: float) -> Scenario:
    if rate == 0:
        return scenario
    own = scenario.network.failure_rate if scenario.network is not None else 0.0
    return _network(scenario, failure_rate=own + rate, recovery_rate=LINK_RECOVERY)


AXES = {
    axis.name: axis
    for axis in (
        Axis("mass", 1, "x", "factor on the true link masses m1, m2 (heavier)", (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0),
             _mass),
        Axis("mass-light", 1, "x", "factor on the true link masses m1, m2 (lighter)",
             (1.0, 0.7, 0.5, 0.4, 0.35, 0.3, 0.25, 0.2), _mass),
        Axis("inertia", 1, "x", "factor on the true link inertias I1, I2", (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0),
             _inertia),
        Axis("friction", 1, "x", "factor on the true friction Bv, Bf1, Bf2", (1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0),
             _friction),
        Axis("sensor-noise", 1, "rad", "std of Gaussian noise added to the measured positions",
             (0.0, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3), _sensor_noise),
        Axis("encoder", 1, "bit", "encoder bits per revolution (ideal: none)", (None, 16, 14, 13, 12, 11, 10, 8), _encoder),
        Axis("delay", 1, "step", "control steps (1 ms) of sensor delay added", (0, 1, 2, 3, 4, 5, 10, 20), _delay),
        Axis("torque-noise", 1, "N m", "amplitude a of a random torque U(-a, a) on every joint, a fresh one every "
             "control step", (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0), _torque_noise),
        Axis("actuator-bandwidth", 1, "Hz", "bandwidth of the joints' current loop, a first-order lag between "
             "command and torque (the slower of the preset's and this one; ideal: instant)",
             BANDWIDTH_LEVELS, _actuator_bandwidth),
        Axis("latency", 1, "step", "control steps (1 ms) of one-way latency added to every link of the robots' "
             "network", (0, 1, 2, 5, 10, 20, 40, 80), _latency),
        Axis("packet-loss", 1, "-", "probability that a packet is lost, independently, on top of the network's own",
             (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9), _packet_loss),
        Axis("link-failures", 1, "1/s", f"rate at which a link fails (it recovers at {LINK_RECOVERY:g} /s)",
             (0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0), _link_failures),
    )
}  # fmt: skip
"""The axes by name, in the order the tables show them."""

NOT_YET: dict[str, str] = {}
"""What the plant cannot vary yet, and why it is no axis (the docs and the page list it)."""


def check_axes(names) -> list[Axis]:
    """The axes named (in ``AXES``' order, once each); ValueError naming an unknown one and the valid ones."""
    names = list(dict.fromkeys(names))
    unknown = [n for n in names if n not in AXES]
    if unknown or not names:
        raise ValueError(f"--axes: unknown axis {', '.join(map(repr, unknown)) or '(none given)'}; "
                         f"valid axes: {', '.join(AXES)}")  # fmt: skip
    return [AXES[n] for n in AXES if n in names]


def check_levels(n: int | None, axes) -> int | None:
    """``n`` if every axis of ``axes`` has that many levels to choose from and ``n >= 2`` (the nominal and
    one more); None (all levels) passes. ValueError naming what was wrong."""
    if n is None:
        return None
    most = min(len(a.levels) for a in axes)
    if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= most:
        raise ValueError(f"--levels must be an integer from 2 (the nominal level and one more) to {most} (the levels "
                         f"every chosen axis has), got {n!r}")  # fmt: skip
    return n


def chosen_levels(axis: Axis, n: int | None) -> tuple:
    """``n`` of the axis's levels, spread evenly over its list by index, the first (nominal) and the last
    always among them; all of them for None.

    >>> chosen_levels(AXES["delay"], 4)
    (0, 2, 5, 20)
    """
    if n is None or n >= len(axis.levels):
        return axis.levels
    last = len(axis.levels) - 1
    return tuple(axis.levels[round(k * last / (n - 1))] for k in range(n))
