"""The joint's actuator: what stands between the saturated torque command and the torque the joint gets.

A real servo joint does not deliver its command at once and exactly. The drive's current loop closes
on the motor current with a finite bandwidth (torque is current times the torque constant, so the
delivered torque lags the command like a first-order low-pass), the motor's cogging and commutation
add a torque ripple that repeats with the rotor angle, and the current measurement's noise reaches the
torque. :class:`Actuator` is that model, one per scenario (``Scenario.actuator``; None or an ideal
``Actuator()`` is the instant, exact actuator of suites v0 and v1). Per joint and RK4 substep ``h``:

- lag: ``tau += (1 - exp(-2 pi f h)) (tau_cmd - tau)``, the exact discretization of
  ``T dtau/dt = tau_cmd - tau`` (``T = 1 / (2 pi f)``, ``f`` the ``bandwidth``) under the command held
  over the control period; the substep applies the lag's exact mean over the substep,
  ``tau + (1 - T/h (1 - exp(-h/T))) (tau_cmd - tau)``, so the impulse it gives the joint is exact;
- ripple: ``+ ripple * torque_limit * sin(ripple_periods * q)``, ``q`` the joint angle at the substep's
  start (deterministic in the angle, like cogging);
- noise: ``+ noise * z``, ``z`` zero-mean and of unit variance, one per joint and control step, drawn
  with ``envs.robosync.counter_rng.centred`` from the episode's seed, so an env's draws do not depend on
  its batch.

The typical values (``docs/robots.md``, "Actuators"): :data:`SERVO_DRIVE`.

>>> Actuator(bandwidth=1000.0).lag_coefficients(2.5e-4)[0]  # 1 - exp(-2 pi 1000 2.5e-4)
0.7921...
>>> Actuator(ripple=2.0)
Traceback (most recent call last):
...
ValueError: Actuator.ripple must be a finite number in [0, 1) (a fraction of the torque limit), got 2.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TORQUE_NOISE_STREAM = 1
"""the ``stream`` of the actuator's torque-noise draws (``counter_rng``); key: robot ``i``'s joint ``k`` is
``i n + k``, counter: the control step"""


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Actuator:
    """A first-order current (torque) loop with torque ripple and noise, per joint (module docstring).

    Every default is the ideal part: ``Actuator()`` delivers the saturated command exactly, as
    ``Scenario.actuator = None`` does, bit for bit."""

    bandwidth: float | None = None
    """-3 dB bandwidth of the current loop [Hz], a finite number > 0; None: instant"""
    ripple: float = 0.0
    """torque ripple amplitude as a fraction of ``Scenario.torque_limit``, in [0, 1)"""
    ripple_periods: int = 24
    """ripple periods per revolution of the joint, an int >= 1 (24: the cogging of a 12-slot, 8-pole motor
    driving the joint directly)"""
    noise: float = 0.0
    """standard deviation of the torque noise [N m], >= 0, a fresh draw per joint every control step"""

    def __post_init__(self):
        f = self.bandwidth
        if f is not None and not (_number(f) and f > 0):
            raise ValueError(f"Actuator.bandwidth must be None (an instant current loop) or a finite number > 0 "
                             f"[Hz], got {f!r}")  # fmt: skip
        if not (_number(self.ripple) and 0 <= self.ripple < 1):
            raise ValueError(f"Actuator.ripple must be a finite number in [0, 1) (a fraction of the torque limit), "
                             f"got {self.ripple!r}")  # fmt: skip
        p = self.ripple_periods
        if isinstance(p, bool) or not isinstance(p, int) or p < 1:
            raise ValueError(f"Actuator.ripple_periods must be an int >= 1 (periods per revolution), got {p!r}")
        if not (_number(self.noise) and self.noise >= 0):
            raise ValueError(f"Actuator.noise must be a finite number >= 0 [N m] (a standard deviation), "
                             f"got {self.noise!r}")  # fmt: skip

    @property
    def ideal(self) -> bool:
        """Whether this actuator delivers the command exactly (no lag, ripple or noise)."""
        return self.bandwidth is None and self.ripple == 0 and self.noise == 0

    def lag_coefficients(self, h: float) -> tuple[float, float]:
        """``(a, b)`` of one substep of ``h`` seconds: the state's gain ``a = 1 - exp(-h/T)`` and the mean's
        ``b = 1 - a T/h`` (``tau_next = tau + a (cmd - tau)``, mean over the substep ``tau + b (cmd - tau)``);
        ``(1, 1)`` for an instant loop (and, to rounding, for a bandwidth too high to tell from one)."""
        if self.bandwidth is None:
            return 1.0, 1.0
        x = 2 * math.pi * self.bandwidth * h  # h / T
        a = -math.expm1(-x)
        return a, 1.0 - a / x


SERVO_DRIVE = Actuator(bandwidth=1000.0, ripple=0.02, ripple_periods=24, noise=0.05)
"""A realistic direct-drive servo joint (sources in ``docs/robots.md``, "Actuators"): an industrial drive's
1 kHz current loop, 2 % torque ripple of the limit at 24 periods per revolution and 0.05 N m of torque
noise (0.2 % of the 25 N m limit)."""
