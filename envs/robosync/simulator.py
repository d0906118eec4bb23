"""One episode of a scenario stepped at the control period: true state, torques, measurement.

The simulator owns the physics side of an episode (RK4 kernel, torque gating and saturation,
perturbations, parameter changes, sensor model, divergence). It knows nothing of agents,
observations or rewards; the environments build those from its arrays.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

from envs.robosync.dynamics import param_table, rk4_advance
from envs.robosync.scenario import DIVERGENCE_SPEED, Episode, Scenario


def check_initial_state(name: str, value, n_robots: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n_robots, 2) or not np.all(np.isfinite(arr)):
        raise ValueError(f"reset option {name!r} must be a finite array of shape ({n_robots}, 2), got {arr.shape}")
    return arr.copy()


@numba.njit(cache=True)
def _control_step(x, command, external, table, h, n_sub, limit, on, applied, saturated, max_speed):
    """Saturate (or zero, when ``on`` is False) the command into ``applied``, add ``external``,
    advance ``x`` one control period; a non-finite result restores ``x``. Returns diverged."""
    n = x.shape[0]
    total = np.empty((n, 2))
    for i in range(n):
        sat = False
        for k in range(2):
            c = command[i, k] if on else 0.0
            if c > limit:
                c, sat = limit, True
            elif c < -limit:
                c, sat = -limit, True
            applied[i, k] = c
            total[i, k] = c + external[i, k]
        saturated[i] = sat
    x_prev = x.copy()
    rk4_advance(x, total, table, h, n_sub)
    if not np.all(np.isfinite(x)):
        x[:] = x_prev
        return True
    return np.max(np.abs(x[:, 2:])) > max_speed


class Simulator:
    """The true plant of ``l`` robots for one episode.

    Arrays: ``x`` (l, 4) = ``[q1, q2, dq1, dq2]``; torques (l, 2). ``t`` is the time of ``x``.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.n = scenario.n_robots
        self._h = scenario.physics_dt
        self._sub = scenario.substeps
        self._dt = scenario.control_dt
        self._resolution = None
        if scenario.encoder_resolution:
            self._resolution = 2 * np.pi / scenario.encoder_resolution
        self.episode: Episode | None = None
        self._no_torque = np.zeros((self.n, 2))
        self._no_torque.flags.writeable = False

    def reset(self, rng: np.random.Generator, q0=None, dq0=None) -> None:
        """Draw an episode from ``rng`` (which also drives the sensor noise) and set the state."""
        self.rng = rng
        self.episode = self.scenario.realize(rng)
        q = self.episode.q0 if q0 is None else check_initial_state("q0", q0, self.n)
        dq = self.episode.dq0 if dq0 is None else check_initial_state("dq0", dq0, self.n)
        self.x = np.concatenate([q, dq], axis=1)
        self.robots = list(self.episode.robots)
        self.table = param_table(self.robots)
        self._changes = sorted(self.scenario.parameter_changes, key=lambda c: c.time)
        self.step_count = 0
        self.t = 0.0
        self.diverged = False
        self.applied = np.zeros((self.n, 2))
        self.perturbation = np.zeros((self.n, 2))
        self.saturated = np.zeros(self.n, dtype=bool)
        self.measured = self._measure()
        self.ref = self.episode.trajectory(0.0)

    @property
    def controller_on(self) -> bool:
        """Whether a command issued now is applied (t >= t_on)."""
        return self.t >= self.scenario.t_on - 1e-12

    def external_torque(self, t: float) -> np.ndarray:
        """Sum of the perturbation torques (l, 2) at time ``t``."""
        total = self._no_torque
        for p in self.episode.perturbations:
            tau = p.torque(t)
            if tau is not None:
                if total is self._no_torque:
                    total = np.zeros((self.n, 2))
                if p.robots is None:
                    total += tau
                else:
                    total[list(p.robots)] += tau
        return total

    def _apply_parameter_changes(self) -> None:
        while self._changes and self._changes[0].time <= self.t + 1e-12:
            c = self._changes.pop(0)
            for i in range(self.n) if c.robots is None else c.robots:
                r = self.robots[i]
                self.robots[i] = dataclasses.replace(r, **{c.field: getattr(r, c.field) * c.factor})
            self.table = param_table(self.robots)

    def _measure(self) -> np.ndarray:
        q = self.x[:, :2]
        if self.scenario.sensor_noise:
            q = q + self.rng.normal(0.0, self.scenario.sensor_noise, q.shape)
        if self._resolution:
            q = np.round(q / self._resolution) * self._resolution
        return q

    def step(self, command: np.ndarray) -> None:
        """Apply ``command`` (l, 2) [N m] for one control period (zero before t_on, clipped to the
        torque limit, plus the perturbations), then measure. Divergence sets ``diverged`` and
        leaves the last finite state."""
        self._apply_parameter_changes()
        on = self.controller_on
        self.applied = np.empty((self.n, 2))
        self.saturated = np.empty(self.n, dtype=bool)
        self.perturbation = self.external_torque(self.t)
        diverged = _control_step(self.x, command, self.perturbation, self.table, self._h, self._sub,
                                 self.scenario.torque_limit, on, self.applied, self.saturated, DIVERGENCE_SPEED)  # fmt: skip
        self.diverged = self.diverged or diverged
        self.step_count += 1
        self.t = self.step_count * self._dt
        self.measured = self._measure()
        self.ref = self.episode.trajectory(self.t)

    @property
    def truncated(self) -> bool:
        return self.step_count >= self.scenario.n_steps
