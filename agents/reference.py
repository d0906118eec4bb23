"""The paper's controller: high-gain observer (13), linearizing-like feedback (14)-(15) and
mutual coupling (6). The reference policy every other policy is scored against.

It reads only what a real controller has: the measured positions and y_d in the observations,
the scenario's *nominal* model (for ``beta_e = M_nominal(q)^-1``), the coupling, the torque
limit, ``t_on`` and the control period, and its own torques. Never the true robots or
``env.state()``.

The compiled law of one control period is ``agents.control``'s (its names are public here too); this
module holds the controllers' state and gains (:class:`ControllerBank`, whose ``run_batched`` runs
``N`` envs through the compiled closed loop of ``agents.loop``) and the per-step policy
(:class:`ReferenceController`).
"""

from __future__ import annotations

import numba
import numpy as np

from agents import loop
from agents.control import (  # noqa: F401 - the law's kernels and columns, at home in agents.control, public here
    ALLOCATION,
    CHAIN,
    DT,
    EXTENDED,
    LIMIT,
    T_ON,
    BankArrays,
    arm_input_term,
    chain_input_term,
    controller_step,
    coupled_reference,
    read_received,
    saturation_aware,
    saturation_aware_chain,
)
from agents.observer import DEFAULT_KAPPA, DEFAULT_L, DISCRETIZER, check_observer_gains
from envs.robosync.arms import nominal_arrays  # noqa: F401 - public here too (agents.space, tests)
from envs.robosync.blind import DeployedScenario
from envs.robosync.layout import ObsLayout, agent_names
from envs.robosync.scenario import Scenario, parse_coupling

DEFAULT_RHO = (20.0, 100.0)  # rho1 (velocity), rho2 (position) of eq. (15): (s + 10)^2


def scenario_of(env) -> Scenario | DeployedScenario:
    """The scenario behind a robosync env (PettingZoo, AEC or Gymnasium, wrapped or not): a Scenario,
    or for a blind policy's env (``envs.robosync.blind.BlindEnv``) the DeployedScenario, which has
    only what the controllers here read (``n_robots``, ``control_dt``, ``torque_limit``, ``t_on``,
    ``coupling_array``, ``nominal``)."""
    for candidate in (env, getattr(env, "unwrapped", None), getattr(getattr(env, "env", None), "unwrapped", None)):
        if isinstance(getattr(candidate, "scenario", None), (Scenario, DeployedScenario)):
            return candidate.scenario
    raise TypeError(f"expected a robosync environment with a .scenario, got {type(env).__name__}")


def network_timeout(scenario) -> int:
    """The steps after which a controller drops a neighbour it has not heard from (``Network.timeout_steps``;
    0 without a network)."""
    network = getattr(scenario, "network", None)
    return network.timeout_steps if network is not None else int(getattr(scenario, "timeout_steps", 0))


def resolve_coupling(coupling, n: int) -> np.ndarray:
    """A coupling override: an (n, n) matrix, a scalar K (complete graph) or (K, graph), parsed and
    checked as ``Scenario.coupling`` is (``envs.robosync.scenario.parse_coupling``)."""
    return parse_coupling(coupling, n, "coupling")


PLAIN, PRIORITIZED = "plain", "prioritized"
ALLOCATIONS = (PLAIN, PRIORITIZED)
"""how eq. (14)'s torque is shared between a robot's joints when one would saturate. ``plain``: the
paper's ``tau = M_nominal(y) v``, each joint clipped by the plant on its own. ``prioritized``: when some
joints would pass the limit, the others' torques are re-solved for their own desired accelerations given
the clipped ones (``saturation_aware``: the paper's arm, closed form; ``saturation_aware_chain``: an n-link
chain), instead of carrying the inertial feedforward (``m12 v`` on the 2-link arm) for an acceleration of
a clipped joint that cannot happen. The observer's input term is the torque the plant then receives, as
always."""


def check_allocation(allocation: str) -> str:
    """``allocation`` if it is one of ``ALLOCATIONS``; ValueError naming them otherwise."""
    if allocation not in ALLOCATIONS:
        raise ValueError(f"allocation must be one of {', '.join(map(repr, ALLOCATIONS))}, got {allocation!r}")
    return allocation


def check_rho(rho) -> np.ndarray:
    rho = np.asarray(rho, dtype=float)
    if rho.shape[-1:] != (2,) or not np.all(np.isfinite(rho)) or np.any(rho <= 0):
        raise ValueError(f"rho must be two numbers > 0 (rho1 velocity, rho2 position), got {rho.tolist()}")
    return rho


class ControllerBank:
    """The reference controller's state and gains for ``n_envs`` environments x ``l`` robots:
    eqs. (6), (13)-(15) per robot, advanced by :func:`controller_step` (one env) from a kernel
    over environments (``agents.schedule``) or from :class:`ReferenceController` (one env).

    Gains may differ per env and per robot: ``L`` (N, l), ``rho`` (N, l, 2), ``K`` (N, l, l)
    (row i: robot i's coupling weights); ``kappa`` is shared, and so is ``allocation`` (one of
    ``ALLOCATIONS``: how eq. (14)'s torque is shared between the joints when one saturates; ``plain``,
    the default, is the paper's law bit for bit), and so is ``predict`` (on a network: extrapolate each
    received position over its age with its sender's velocity estimate, ``agents.control.received_reference``)."""

    def __init__(self, scenario: Scenario, n_envs: int = 1, L=DEFAULT_L, kappa=DEFAULT_KAPPA, rho=DEFAULT_RHO,
                 coupling=None, extended_state: bool = True, allocation: str = PLAIN, predict: bool = False):  # fmt: skip
        N, l = int(n_envs), scenario.n_robots
        nominal = scenario.nominal
        self.n_envs, self.n, self.n_joints = N, l, nj = N, l, nominal.n_links
        self.dt = scenario.control_dt
        self.P_nominal, self.links_nominal, chain = nominal_arrays(nominal)
        self.allocation = check_allocation(allocation)
        self.ccfg = np.array([scenario.torque_limit, scenario.control_dt, scenario.t_on, float(bool(extended_state)),
                              float(chain), float(ALLOCATIONS.index(allocation)), float(bool(predict))])  # fmt: skip
        self.est = np.zeros((N, 3, nj * l))
        self.y_prev = np.zeros((N, nj * l))
        self.u = np.zeros((N, nj * l))
        self.Ad = np.zeros((N, l, 3, 3))
        self.G = np.zeros((N, l, 3, 3))
        self.L = np.zeros((N, l))
        self.rho = np.zeros((N, l, 2))
        self.K = np.zeros((N, l, l))
        self.steps = np.zeros(N, dtype=np.int64)
        self.started = np.zeros(N, dtype=np.bool_)
        # who each robot hears on a network (none without one, or for a view that does not say)
        self.senders = np.asarray(getattr(scenario, "senders", ()), dtype=np.int64).reshape(l, -1)
        self._network_arrays(N, network_timeout(scenario))
        _, self.kappa = check_observer_gains(L, kappa)
        self.set_gains(L=np.full((N, l), float(L)), rho=rho, K=resolve_coupling(
            scenario.coupling_array if coupling is None else coupling, l))  # fmt: skip
        self.bundle = tuple(BankArrays(*(getattr(self, f) for f in BankArrays._fields)))

    def _network_arrays(self, N: int, timeout: int) -> None:
        """What each robot received on a network (``agents.control.read_received``) and the ring of
        velocity estimates its packets' senders had (``timeout + 1`` steps); zero-size without a network."""
        l, D, nj = self.n, self.senders.shape[1], self.n_joints
        self.rx = np.zeros((N, l, D, nj))
        self.rx_age = np.zeros((N, l, D), dtype=np.int64)
        self.rx_up = np.zeros((N, l, D), dtype=np.bool_)
        self.rx_step = np.full(N, -1, dtype=np.int64)
        self.z2_hist = np.zeros((N, timeout + 1 if D else 0, nj * l))

    def replicate(self, n_envs: int) -> ControllerBank:
        """A fresh bank of ``n_envs`` envs, each with env 0's gains (copied, so bitwise the same) and
        no episode started: the batched form of a one-env controller."""
        bank = ControllerBank.__new__(ControllerBank)
        bank.n_envs, bank.n, bank.n_joints = int(n_envs), self.n, self.n_joints
        bank.dt, bank.kappa, bank.allocation = self.dt, self.kappa, self.allocation
        bank.P_nominal, bank.links_nominal, bank.ccfg = self.P_nominal, self.links_nominal, self.ccfg
        bank.senders = self.senders
        bank._network_arrays(bank.n_envs, max(self.z2_hist.shape[1] - 1, 0))
        for name in ("est", "y_prev", "u", "steps", "started"):
            setattr(bank, name, np.zeros((bank.n_envs, *getattr(self, name).shape[1:]), getattr(self, name).dtype))
        for name in ("Ad", "G", "L", "rho", "K"):
            setattr(bank, name, np.repeat(getattr(self, name)[:1], bank.n_envs, axis=0))
        bank.bundle = tuple(BankArrays(*(getattr(bank, f) for f in BankArrays._fields)))
        return bank

    def set_gains(self, L=None, rho=None, K=None, envs=None) -> None:
        """Set gains (``None`` keeps one) for all envs or those selected by ``envs`` (index or mask):
        ``L`` broadcast to (N, l), ``rho`` to (N, l, 2), ``K`` to (N, l, l). The observer keeps its estimate."""
        sel = slice(None) if envs is None else envs
        if L is not None:
            L = np.broadcast_to(np.asarray(L, dtype=float), self.L[sel].shape)
            if not (np.all(np.isfinite(L)) and np.all(L > 0)):
                raise ValueError(f"observer gain L must be finite and > 0, got {np.unique(L).tolist()[:8]}")
            Ad, G = DISCRETIZER.gains(L, self.kappa, self.dt)
            self.L[sel] = L
            self.Ad[sel] = Ad.reshape(*L.shape, 3, 3)
            self.G[sel] = G.reshape(*L.shape, 3, 3)
        if rho is not None:
            self.rho[sel] = check_rho(rho)
        if K is not None:
            self.K[sel] = K

    def retune_kappa(self, kappa) -> None:
        """A new observer polynomial for every robot (the estimates are kept)."""
        _, self.kappa = check_observer_gains(float(self.L.flat[0]), kappa)
        self.set_gains(L=self.L.copy())

    def reset(self, envs=None) -> None:
        """Forget the episodes of all envs (or those in ``envs``): the next call starts the observer."""
        sel = slice(None) if envs is None else envs
        self.steps[sel] = 0
        self.started[sel] = False

    def run_batched(self, world, rec: loop.Recording) -> None:
        """The batched form's run path (``baselines.protocol.rollout.BatchedForm``): every env of ``world``
        (one per env of this bank) to the end of its episode, ``rec``'s steps at most, under these
        controllers with their gains fixed, through the compiled closed loop (``agents.loop.run``),
        recording each step into ``rec``."""
        N = world.n_envs
        left = np.full(N, rec.q.shape[1], dtype=np.int64)
        loop.run(world, self, left, loop.Period.zeros(N, self.n, self.n_joints), rec)


@numba.njit(cache=True)
def _act_one(y, ref, bt):
    tau = np.empty(y.shape)
    controller_step(0, y, ref, BankArrays(*bt), tau)
    return tau


@numba.njit(cache=True)
def read_received_one(o, bt):
    """``agents.control.read_received`` of env 0 from Python: ``o`` (l, width) the agents' observations."""
    read_received(o, 0, BankArrays(*bt))


class ReferenceController:
    """Eqs. (6), (13)-(15) for every robot of a scenario: the one-env case of :class:`ControllerBank`.

    Per robot i: ``y_ref,i = y_d - sum_j K_ij (y_i - y_j)``, ``dy_ref,i = dy_d - sum_j K_ij
    (z2^_i - z2^_j)``, ``ddy_ref = ddy_d``; ``v = ddy_ref - rho1 (z2^ - dy_ref) - rho2 (y - y_ref)``;
    ``tau = M_nominal(y) (v - eta^)``. The observer runs from t = 0 and is fed the torque the
    plant actually receives (zero before ``t_on``, saturated at the limit). ``allocation="prioritized"``
    re-solves the joints that do not saturate for their own accelerations given the clipped ones
    (``ALLOCATIONS``); the default ``plain`` is the paper's law. On a network (``Scenario.network``) the
    coupling uses what each robot received (``agents.control.received_reference``); ``predict=True``
    extrapolates each received position over its age.
    """

    def __init__(self, scenario: Scenario, L=DEFAULT_L, kappa=DEFAULT_KAPPA, rho=DEFAULT_RHO, coupling=None,
                 extended_state: bool = True, allocation: str = PLAIN, predict: bool = False):  # fmt: skip
        self.n = scenario.n_robots
        self.agents = agent_names(self.n)
        self.extended_state = bool(extended_state)
        self.limit = scenario.torque_limit
        self.dt = scenario.control_dt
        self.t_on = scenario.t_on
        self.bank = ControllerBank(scenario, 1, L=L, kappa=kappa, rho=rho, coupling=coupling,
                                   extended_state=extended_state, allocation=allocation, predict=predict)  # fmt: skip
        self.layout = ObsLayout(self.n, n_joints=scenario.nominal.n_links, degree=self.bank.senders.shape[1])
        self.reset()

    def set_gains(self, L=None, kappa=None, rho=None, coupling=None) -> None:
        """Change any of the gains, also mid-episode (gain scheduling); the observer keeps its estimate.
        ``None`` keeps a gain as it is."""
        if kappa is not None:
            self.bank.retune_kappa(kappa)
        if L is not None:
            check_observer_gains(L, self.bank.kappa)
        self.bank.set_gains(L=L, rho=rho, K=None if coupling is None else resolve_coupling(coupling, self.n))

    @property
    def K(self) -> np.ndarray:
        """The coupling ``K_cp`` in force (l, l)."""
        return self.bank.K[0]

    @property
    def L(self) -> float:
        return float(self.bank.L[0, 0])

    @property
    def estimate(self) -> np.ndarray:
        """``(3, l, n)``: ``z1^``, ``z2^``, ``eta^`` after the last measurement."""
        return self.bank.est[0].reshape(3, self.n, self.bank.n_joints)

    @classmethod
    def from_env(cls, env, **overrides) -> ReferenceController:
        """Build for an env; overrides: ``L``, ``kappa``, ``rho``, ``coupling``, ``extended_state``,
        ``allocation`` (``ALLOCATIONS``), ``predict`` (on a network)."""
        valid = ("L", "kappa", "rho", "coupling", "extended_state", "allocation", "predict")
        unknown = sorted(set(overrides) - set(valid))
        if unknown:
            raise TypeError(f"unknown ReferenceController override(s) {unknown}; valid: {', '.join(valid)}")
        return cls(scenario_of(env), **overrides)

    def reset(self, seed=None) -> None:
        """Forget the episode (deterministic: ``seed`` is accepted for the policy interface)."""
        self.bank.reset()

    def parse(self, observations: dict) -> tuple[np.ndarray, np.ndarray]:
        """Measured positions ``(l, n)`` and the reference rows ``(3, n)`` from the observations."""
        return self.layout.read(observations, self.agents)

    def act(self, observations: dict) -> dict:
        y, ref = self.parse(observations)
        if self.layout.networked:
            read_received_one(np.stack([observations[a] for a in self.agents]), self.bank.bundle)
        return dict(zip(self.agents, self.torque(y, ref).astype(np.float32)))

    def torque(self, y: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One control period: observer update with ``y``, then the commanded torque ``(l, n)``."""
        return _act_one(np.ascontiguousarray(y, dtype=np.float64), np.ascontiguousarray(ref, dtype=np.float64),
                        self.bank.bundle)  # fmt: skip

    def batched(self, n_envs: int) -> ControllerBank:
        """The batched form: this controller (its gains, no episode) for ``n_envs`` envs, whose
        ``run_batched`` runs the compiled closed loop (``agents.loop``) bitwise as this object runs in the env."""
        return self.bank.replicate(n_envs)


def make(env, **overrides) -> ReferenceController:
    """Policy factory (``module:factory`` form for the leaderboard)."""
    return ReferenceController.from_env(env, **overrides)


def make_no_eso(env) -> ReferenceController:
    """The ablation without the extended state (eta^ = 0 in the control law)."""
    return ReferenceController.from_env(env, extended_state=False)


def make_predict(env) -> ReferenceController:
    """The paper's controller that, on a network, extrapolates each received position over its age with its
    sender's velocity estimate (``predict=True``); without a network it is the reference, bit for bit. On
    suite v2's dev seeds it is 9.6x the reference on ``latency16`` (the extrapolated coupling oscillates at
    the torque limit) and 0.90x on ``bursty``: ``agents.reference:make_predict`` for a leaderboard row."""
    return ReferenceController.from_env(env, predict=True)


make.batched = make_no_eso.batched = make_predict.batched = True  # their policies run as batched worlds (ReferenceController.batched)
