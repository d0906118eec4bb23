"""Benchmark versions: the env's version and the frozen scenario suites.

As Gymnasium and PettingZoo do, behaviour carries an explicit version that changes when the
behaviour changes, never for a comment or a refactor:

* ``ENV_VERSION``: the ``-v0`` of ``RoboSync-v0`` and ``robosync_v0`` (the physics, the sensing,
  the observations and rewards). A change of behaviour is a new version (and a new id).
* a :class:`Suite` (``SUITES["v0"]``): a frozen, ordered set of scenario definitions with its
  own ``version``. The preset registry (``Scenario.preset``, ``PRESETS``) stays open: adding a
  preset touches ``scenario.py`` only and changes no suite. A suite's scenarios are taken from
  the presets once, at import; the golden rollouts (``tests/test_golden.py``) fail if a preset
  a suite uses changes behaviour without a bump of that suite's ``version``.

The leaderboard keys every stored episode by these versions (and the policy's and the scoring
rules' own), so a result is re-used exactly as long as the behaviour that produced it is
unchanged.

>>> suite = SUITES["v0"]
>>> suite.name, suite.version, len(suite.names)
('v0', 1, 8)
>>> suite.scenario("ring16").n_robots, suite.scenario("nominal", duration=2.0).duration
(16, 2.0)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from envs.robosync.scenario import Scenario, real_hardware

ENV_VERSION = 0
"""The env's behaviour version: the ``-v0`` of ``RoboSync-v0``, ``RoboSyncGains-v0`` and
``robosync_v0``."""


@dataclass(frozen=True)
class Suite:
    """A frozen, versioned set of scenarios, by name, in the order the leaderboard shows them.

    ``version`` changes whenever one of its scenarios' behaviour does (a fixed bug in a
    preset it uses, say); a new selection of scenarios is a new suite."""

    name: str
    version: int
    scenarios: Mapping[str, Scenario]

    def __post_init__(self):
        object.__setattr__(self, "scenarios", MappingProxyType(dict(self.scenarios)))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.scenarios)

    def scenario(self, name: str, **overrides) -> Scenario:
        """The suite's scenario ``name`` with Scenario field ``overrides``; ValueError naming the
        suite's scenarios for an unknown name, TypeError/ValueError for bad overrides."""
        if name not in self.scenarios:
            raise ValueError(f"unknown scenario {name!r}; suite {self.name} scenarios: {', '.join(self.names)}")
        return self.scenarios[name].with_overrides(**overrides)


def _frozen(name: str, version: int, presets: tuple[str, ...]) -> Suite:
    return Suite(name, version, {p: Scenario.preset(p) for p in presets})


def _on_real_hardware(name: str, version: int, presets: tuple[str, ...], networked: tuple[str, ...]) -> Suite:
    return Suite(name, version, {**{p: real_hardware(Scenario.preset(p)) for p in presets},
                                 **{p: Scenario.preset(p) for p in networked}})  # fmt: skip


V0 = ("paper", "nominal", "heterogeneous", "disturbance", "noisy", "payload", "ring16", "saturated")
V1 = (*V0, "nominal3", "ring3link", "delayed")
SUITES = {
    "v0": _frozen("v0", 1, V0),
    "v1": _frozen("v1", 1, V1),
    "v2": _on_real_hardware("v2", 1, V1, ("latency16", "bursty", "switching16")),
}
"""Suites by name. ``v0``: the paper's experiment and seven variations of it (robot spread,
disturbances, sensor noise, a payload, 16 robots on a ring, a tight torque limit). ``v1``: v0's
eight, four identical 3-link arms (``nominal3``), eight heterogeneous 3-link arms on a ring
(``ring3link``) and a sensor that lags 2 ms behind, with noise (``delayed``). ``v2``: v1's eleven on real sensors and actuators
(``envs.robosync.scenario.real_hardware``: 16-bit joint encoders, a sensor delay of at least one control
step, a servo drive's current-loop lag, torque ripple and noise, and a network over the coupling graph),
plus three scenarios whose robots talk over a lossy network: 20-30 ms of latency on a ring of 16
(``latency16``), bursts of loss on a complete graph of 4 (``bursty``) and links of a ring of 16 that fail and
recover (``switching16``)."""
