"""The paper's controller: high-gain observer (13), linearizing-like feedback (14)-(15) and
mutual coupling (6). The reference policy every other policy is scored against.

It reads only what a real controller has: the measured positions and y_d in the observations,
the scenario's *nominal* model (for ``beta_e = M_nominal(q)^-1``), the coupling, the torque
limit, ``t_on`` and the control period, and its own torques. Never the true robots or
``env.state()``.
"""

from __future__ import annotations

import numba
import numpy as np

from agents.observer import DEFAULT_KAPPA, DEFAULT_L, HighGainObserver
from envs.robosync.dynamics import mass_matrix
from envs.robosync.parallel import agent_names, read_observations
from envs.robosync.scenario import Scenario, coupling_matrix

DEFAULT_RHO = (20.0, 100.0)  # rho1 (velocity), rho2 (position) of eq. (15): (s + 10)^2


def scenario_of(env) -> Scenario:
    """The Scenario behind a robosync env (PettingZoo, AEC or Gymnasium, wrapped or not)."""
    for candidate in (env, getattr(env, "unwrapped", None), getattr(getattr(env, "env", None), "unwrapped", None)):
        if isinstance(getattr(candidate, "scenario", None), Scenario):
            return candidate.scenario
    raise TypeError(f"expected a robosync environment with a .scenario, got {type(env).__name__}")


def resolve_coupling(coupling, n: int) -> np.ndarray:
    """A coupling override: an (n, n) matrix, a scalar K (complete graph) or (K, graph)."""
    if isinstance(coupling, (int, float)):
        return coupling_matrix(n, float(coupling))
    if isinstance(coupling, tuple) and len(coupling) == 2 and isinstance(coupling[1], str):
        return coupling_matrix(n, float(coupling[0]), coupling[1])
    K = np.asarray(coupling, dtype=float)
    if K.shape != (n, n) or not np.all(np.isfinite(K)) or np.any(K < 0) or np.any(np.diag(K) != 0):
        raise ValueError(f"coupling must be an ({n}, {n}) matrix, >= 0 with zero diagonal, a scalar K or (K, graph)")
    return K


def nominal_mass(y: np.ndarray, P_nominal: np.ndarray) -> np.ndarray:
    """``M_nominal(y)`` as ``(l, 2, 2)`` for measured positions ``y`` (l, 2) and a parameter row."""
    m11, m12, m22 = mass_matrix(y[:, 1], P_nominal)
    return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)


@numba.njit(cache=True)
def control_law(y, z2, eta, ref, K, rho1, rho2, P_nominal, limit, on, extended_state):
    """Eqs. (6), (15), (14) for every robot: the commanded torque ``tau`` (l, 2) and the observer's
    input term ``beta_e(y) tau_applied`` (l, 2) for the torque the plant will actually get."""
    n = y.shape[0]
    tau = np.empty((n, 2))
    u = np.empty((n, 2))
    for i in range(n):
        v = np.empty(2)
        for k in range(2):
            cy, cz = 0.0, 0.0
            for j in range(n):
                cy += K[i, j] * (y[i, k] - y[j, k])
                cz += K[i, j] * (z2[i, k] - z2[j, k])
            y_ref = ref[0, k] - cy  # (6)
            dy_ref = ref[1, k] - cz
            v[k] = ref[2, k] - rho1 * (z2[i, k] - dy_ref) - rho2 * (y[i, k] - y_ref)  # (15)
            if extended_state:
                v[k] -= eta[i, k]
        m11, m12, m22 = mass_matrix(y[i, 1], P_nominal)  # beta_e^-1 = M_nominal(y)
        tau[i, 0] = m11 * v[0] + m12 * v[1]  # (14)
        tau[i, 1] = m12 * v[0] + m22 * v[1]
        a0 = min(max(tau[i, 0], -limit), limit) if on else 0.0
        a1 = min(max(tau[i, 1], -limit), limit) if on else 0.0
        det = m11 * m22 - m12 * m12
        u[i, 0] = (m22 * a0 - m12 * a1) / det
        u[i, 1] = (m11 * a1 - m12 * a0) / det
    return tau, u


class ReferenceController:
    """Eqs. (6), (13)-(15) for every robot of a scenario, batched.

    Per robot i: ``y_ref,i = y_d - sum_j K_ij (y_i - y_j)``, ``dy_ref,i = dy_d - sum_j K_ij
    (z2^_i - z2^_j)``, ``ddy_ref = ddy_d``; ``v = ddy_ref - rho1 (z2^ - dy_ref) - rho2 (y - y_ref)``;
    ``tau = M_nominal(y) (v - eta^)``. The observer runs from t = 0 and is fed the torque the
    plant actually receives (zero before ``t_on``, saturated at the limit).
    """

    def __init__(self, scenario: Scenario, L=DEFAULT_L, kappa=DEFAULT_KAPPA, rho=DEFAULT_RHO, coupling=None,
                 extended_state: bool = True):  # fmt: skip
        self.n = scenario.n_robots
        self.agents = agent_names(self.n)
        self.K = scenario.coupling_array
        self.extended_state = bool(extended_state)
        self.P_nominal = scenario.nominal.row()
        self.limit = scenario.torque_limit
        self.dt = scenario.control_dt
        self.t_on = scenario.t_on
        self.observer = HighGainObserver((self.n, 2), self.dt, L=L, kappa=kappa)
        self.set_gains(rho=rho, coupling=coupling)
        self.reset()

    def set_gains(self, L=None, kappa=None, rho=None, coupling=None) -> None:
        """Change any of the gains, also mid-episode (gain scheduling); the observer keeps its estimate.
        ``None`` keeps a gain as it is."""
        if coupling is not None:
            self.K = resolve_coupling(coupling, self.n)
        if rho is not None:
            rho = np.asarray(rho, dtype=float)
            if rho.shape != (2,) or not np.all(np.isfinite(rho)) or np.any(rho <= 0):
                raise ValueError(f"rho must be two numbers > 0 (rho1 velocity, rho2 position), got {rho.tolist()}")
            self.rho1, self.rho2 = float(rho[0]), float(rho[1])
        if L is not None or kappa is not None:
            obs = self.observer
            obs.retune(obs.L if L is None else L, obs.kappa if kappa is None else kappa)

    @classmethod
    def from_env(cls, env, **overrides) -> ReferenceController:
        """Build for an env; overrides: ``L``, ``kappa``, ``rho``, ``coupling``, ``extended_state``."""
        valid = ("L", "kappa", "rho", "coupling", "extended_state")
        unknown = sorted(set(overrides) - set(valid))
        if unknown:
            raise TypeError(f"unknown ReferenceController override(s) {unknown}; valid: {', '.join(valid)}")
        return cls(scenario_of(env), **overrides)

    def reset(self, seed=None) -> None:
        """Forget the episode (deterministic: ``seed`` is accepted for the policy interface)."""
        self.steps = 0
        self._started = False

    def parse(self, observations: dict) -> tuple[np.ndarray, np.ndarray]:
        """Measured positions ``(l, 2)`` and the reference rows ``(3, 2)`` from the observations."""
        return read_observations(observations, self.agents)

    def act(self, observations: dict) -> dict:
        y, ref = self.parse(observations)
        return dict(zip(self.agents, self.torque(y, ref).astype(np.float32)))

    def torque(self, y: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One control period: observer update with ``y``, then the commanded torque ``(l, 2)``."""
        obs = self.observer
        if self._started:
            obs.update(y)
        else:
            obs.reset(y)
            self._started = True
        on = self.steps * self.dt >= self.t_on - 1e-12
        tau, u = control_law(y, obs.estimate[1], obs.estimate[2], ref, self.K, self.rho1, self.rho2,
                             self.P_nominal, self.limit, on, self.extended_state)  # fmt: skip
        obs.hold(u)  # (13): the input term beta_e(y) tau of the torque the plant receives
        self.steps += 1
        return tau


def make(env, **overrides) -> ReferenceController:
    """Policy factory (``module:factory`` form for the leaderboard)."""
    return ReferenceController.from_env(env, **overrides)


def make_no_eso(env) -> ReferenceController:
    """The ablation without the extended state (eta^ = 0 in the control law)."""
    return ReferenceController.from_env(env, extended_state=False)
