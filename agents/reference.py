"""The paper's controller: high-gain observer (13), linearizing-like feedback (14)-(15) and
mutual coupling (6). The reference policy every other policy is scored against.

It reads only what a real controller has: the measured positions and y_d in the observations,
the scenario's *nominal* model (for ``beta_e = M_nominal(q)^-1``), the coupling, the torque
limit, ``t_on`` and the control period, and its own torques. Never the true robots or
``env.state()``.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from agents.observer import DEFAULT_KAPPA, DEFAULT_L, DISCRETIZER, advance_channel, check_gains
from envs.robosync.arms import nominal_arrays
from envs.robosync.blind import DeployedScenario
from envs.robosync.chain import WORK_COLS, mass_matrix_in, solve_spd
from envs.robosync.dynamics import mass_matrix
from envs.robosync.layout import ObsLayout, agent_names
from envs.robosync.scenario import Scenario, parse_coupling
from envs.robosync.world import clip_torque, switched_on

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


def resolve_coupling(coupling, n: int) -> np.ndarray:
    """A coupling override: an (n, n) matrix, a scalar K (complete graph) or (K, graph), parsed and
    checked as ``Scenario.coupling`` is (``envs.robosync.scenario.parse_coupling``)."""
    return parse_coupling(coupling, n, "coupling")


class BankArrays(NamedTuple):
    """The arrays of a :class:`ControllerBank` that :func:`controller_step` reads and writes, as one
    bundle (passed to kernels as a plain tuple, ``ControllerBank.bundle``)."""

    est: np.ndarray
    y_prev: np.ndarray
    u: np.ndarray
    Ad: np.ndarray
    G: np.ndarray
    rho: np.ndarray
    K: np.ndarray
    steps: np.ndarray
    started: np.ndarray
    P_nominal: np.ndarray
    links_nominal: np.ndarray
    ccfg: np.ndarray


LIMIT, DT, T_ON, EXTENDED, CHAIN, ALLOCATION = range(6)
"""the columns of ``ControllerBank.ccfg``: torque limit, control period, t_on, eta^ used (1) or not (0),
nominal model an n-link chain (1: ``links_nominal``) or the paper's 2-link arm (0: ``P_nominal``), torque
allocation (the index of its name in ``ALLOCATIONS``)"""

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


@numba.njit(cache=True)
def coupled_reference(K, y, dy, ref, y_ref, dy_ref):
    """Eq. (6), the mutual coupling, into ``y_ref`` and ``dy_ref`` (l, n): ``y_ref,i = y_d - sum_j K_ij
    (y_i - y_j)``, ``dy_ref,i = dy_d - sum_j K_ij (dy_i - dy_j)`` from positions ``y`` and velocities
    (or their estimates) ``dy`` (l, n) and the reference rows ``ref`` (3, n). The reference controller
    and the classical baselines all couple through it."""
    n = y.shape[0]
    for i in range(n):
        for k in range(y.shape[1]):
            cy, cz = 0.0, 0.0
            for j in range(n):
                cy += K[i, j] * (y[i, k] - y[j, k])
                cz += K[i, j] * (dy[i, k] - dy[j, k])
            y_ref[i, k] = ref[0, k] - cy
            dy_ref[i, k] = ref[1, k] - cz


@numba.njit(cache=True)
def chain_input_term(M, tau, on, limit, applied, u):
    """The observer's input term ``beta_e(y) tau_applied = M_nominal(y)^-1 tau_applied`` of one robot of
    an n-link chain into ``u`` (n,): ``tau`` (n,) gated by ``on`` and saturated at ``limit`` (the plant's
    rules) into ``applied``, then a Cholesky solve with ``M = M_nominal(y)`` (overwritten)."""
    for r in range(tau.shape[0]):
        applied[r] = clip_torque(tau[r], limit)[0] if on else 0.0
    solve_spd(M, applied, u)


@numba.njit(cache=True)
def saturation_aware(tau, v, m11, m12, m22, limit):
    """The prioritized allocation of one 2-link robot's torque ``tau`` (2,) (eq. (14)'s ``M_nominal v``),
    in place: when exactly one joint would pass ``+-limit``, the other joint's torque is re-solved so that
    its own acceleration is still ``v`` (2,) under the clipped torque. With ``W = M^-1`` and joint 0
    clipped at ``c``: ``W_10 c + W_11 tau_1 = v_1`` gives ``tau_1 = (det v_1 + m12 c) / m11``
    (``det = m11 m22 - m12^2``); joint 1 clipped: ``tau_0 = (det v_0 + m12 c) / m22``. The clipped joint
    keeps its command (the plant clips it, and saturation counts stay as they were); the re-solved one
    is clipped by the plant if it passes the limit too. Both or neither past the limit: unchanged."""
    c0, s0 = clip_torque(tau[0], limit)
    c1, s1 = clip_torque(tau[1], limit)
    det = m11 * m22 - m12 * m12
    if s0 and not s1:
        tau[1] = (det * v[1] + m12 * c0) / m11
    elif s1 and not s0:
        tau[0] = (det * v[0] + m12 * c1) / m22


@numba.njit(cache=True)
def saturation_aware_chain(M, tau, v, limit):
    """:func:`saturation_aware` for one robot of an n-link chain, ``M = M_nominal(y)`` (n, n) (read only):
    with the joints past ``+-limit`` ``C`` (clipped to ``tau_C``) and the others ``F``, the accelerations
    ``ddq_F = v_F`` are kept: ``ddq_C = M_CC^-1 (tau_C - M_CF v_F)``, then ``tau_F = M_FC ddq_C + M_FF v_F``
    (the same law as ``W_FF^-1 (v_F - W_FC tau_C)`` with ``W = M^-1``, without inverting ``M``). ``C`` or
    ``F`` empty: unchanged."""
    nj = tau.shape[0]
    clipped = np.empty(nj, dtype=np.bool_)
    nc = 0
    for r in range(nj):
        clipped[r] = clip_torque(tau[r], limit)[1]
        if clipped[r]:
            nc += 1
    if nc == 0 or nc == nj:
        return
    C, F = np.empty(nc, dtype=np.int64), np.empty(nj - nc, dtype=np.int64)
    ic, jf = 0, 0
    for r in range(nj):
        if clipped[r]:
            C[ic] = r
            ic += 1
        else:
            F[jf] = r
            jf += 1
    A, rhs, ddq = np.empty((nc, nc)), np.empty(nc), np.empty(nc)
    for a in range(nc):
        t = clip_torque(tau[C[a]], limit)[0]
        for f in F:
            t -= M[C[a], f] * v[f]
        rhs[a] = t
        for c in range(nc):
            A[a, c] = M[C[a], C[c]]
    solve_spd(A, rhs, ddq)
    for f in F:
        t = 0.0
        for a in range(nc):
            t += M[f, C[a]] * ddq[a]
        for g in F:
            t += M[f, g] * v[g]
        tau[f] = t


@numba.njit(cache=True)
def controller_step(e, y, ref, b, tau):
    """One control period of env ``e``'s controllers (bundle ``b``: :class:`BankArrays`), all robots:
    the observer (13) advanced to the measurement ``y`` (l, n) (started at it on the first call),
    then eqs. (6), (15), (14) with the reference rows ``ref`` (3, n) into ``tau`` (l, n); the
    observer's input term ``beta_e(y) tau_applied`` for the torque the plant will receive (the
    plant's own rules: zero before t_on, saturated) is held for the next period. Gains per robot:
    ``Ad``, ``G`` (observer), ``rho`` (15), row ``K[e, i]`` (6). Observer channel ``n i + k`` is robot
    i's joint k."""
    n, nj = y.shape
    x, u, y_prev = b.est[e], b.u, b.y_prev
    if b.started[e]:
        for i in range(n):
            for k in range(nj):
                c = nj * i + k
                advance_channel(x, c, b.Ad[e, i], b.G[e, i], y_prev[e, c], y[i, k], u[e, c])
    else:
        x[:, :] = 0.0
        for i in range(n):
            for k in range(nj):
                x[0, nj * i + k] = y[i, k]
        u[e, :] = 0.0
        b.started[e] = True
    for i in range(n):
        for k in range(nj):
            y_prev[e, nj * i + k] = y[i, k]
    ccfg = b.ccfg
    limit, extended_state = ccfg[LIMIT], ccfg[EXTENDED] != 0.0
    on = switched_on(b.steps[e], ccfg[DT], ccfg[T_ON])
    z2 = x[1].reshape(n, nj)  # the velocity estimates, robot by joint
    y_ref, dy_ref = np.empty((n, nj)), np.empty((n, nj))
    coupled_reference(b.K[e], y, z2, ref, y_ref, dy_ref)  # (6)
    v = np.empty(nj)
    chain = ccfg[CHAIN] != 0.0
    m = nj if chain else 0  # the chain's scratch
    M, work, applied = np.empty((m, m)), np.zeros((m, WORK_COLS)), np.empty(m)
    for i in range(n):
        rho1, rho2 = b.rho[e, i, 0], b.rho[e, i, 1]
        for k in range(nj):
            v[k] = ref[2, k] - rho1 * (z2[i, k] - dy_ref[i, k]) - rho2 * (y[i, k] - y_ref[i, k])  # (15)
            if extended_state:
                v[k] -= x[2, nj * i + k]
        if chain:  # beta_e^-1 = M_nominal(y) of the n-link chain; the input term by a Cholesky solve
            mass_matrix_in(y[i], b.links_nominal, work, M)
            for r in range(nj):
                t = 0.0
                for k in range(nj):
                    t += M[r, k] * v[k]
                tau[i, r] = t  # (14)
            if on and ccfg[ALLOCATION] != 0.0:
                saturation_aware_chain(M, tau[i], v, limit)
            chain_input_term(M, tau[i], on, limit, applied, u[e, nj * i : nj * (i + 1)])
            continue
        m11, m12, m22 = mass_matrix(y[i, 1], b.P_nominal)  # beta_e^-1 = M_nominal(y), the paper's arm
        tau[i, 0] = m11 * v[0] + m12 * v[1]  # (14)
        tau[i, 1] = m12 * v[0] + m22 * v[1]
        if on and ccfg[ALLOCATION] != 0.0:
            saturation_aware(tau[i], v, m11, m12, m22, limit)
        a0 = clip_torque(tau[i, 0], limit)[0] if on else 0.0
        a1 = clip_torque(tau[i, 1], limit)[0] if on else 0.0
        det = m11 * m22 - m12 * m12
        u[e, 2 * i] = (m22 * a0 - m12 * a1) / det
        u[e, 2 * i + 1] = (m11 * a1 - m12 * a0) / det
    b.steps[e] += 1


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
    the default, is the paper's law bit for bit)."""

    def __init__(self, scenario: Scenario, n_envs: int = 1, L=DEFAULT_L, kappa=DEFAULT_KAPPA, rho=DEFAULT_RHO,
                 coupling=None, extended_state: bool = True, allocation: str = PLAIN):  # fmt: skip
        N, l = int(n_envs), scenario.n_robots
        nominal = scenario.nominal
        self.n_envs, self.n, self.n_joints = N, l, nj = N, l, nominal.n_links
        self.dt = scenario.control_dt
        self.P_nominal, self.links_nominal, chain = nominal_arrays(nominal)
        self.allocation = check_allocation(allocation)
        self.ccfg = np.array([scenario.torque_limit, scenario.control_dt, scenario.t_on, float(bool(extended_state)),
                              float(chain), float(ALLOCATIONS.index(allocation))])  # fmt: skip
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
        _, self.kappa = check_gains(L, kappa)
        self.set_gains(L=np.full((N, l), float(L)), rho=rho, K=resolve_coupling(
            scenario.coupling_array if coupling is None else coupling, l))  # fmt: skip
        self.bundle = tuple(BankArrays(*(getattr(self, f) for f in BankArrays._fields)))

    def replicate(self, n_envs: int) -> ControllerBank:
        """A fresh bank of ``n_envs`` envs, each with env 0's gains (copied, so bitwise the same) and
        no episode started: the batched form of a one-env controller."""
        bank = ControllerBank.__new__(ControllerBank)
        bank.n_envs, bank.n, bank.n_joints = int(n_envs), self.n, self.n_joints
        bank.dt, bank.kappa, bank.allocation = self.dt, self.kappa, self.allocation
        bank.P_nominal, bank.links_nominal, bank.ccfg = self.P_nominal, self.links_nominal, self.ccfg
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
        _, self.kappa = check_gains(float(self.L.flat[0]), kappa)
        self.set_gains(L=self.L.copy())

    def reset(self, envs=None) -> None:
        """Forget the episodes of all envs (or those in ``envs``): the next call starts the observer."""
        sel = slice(None) if envs is None else envs
        self.steps[sel] = 0
        self.started[sel] = False


@numba.njit(cache=True)
def _act_one(y, ref, bt):
    tau = np.empty(y.shape)
    controller_step(0, y, ref, BankArrays(*bt), tau)
    return tau


class ReferenceController:
    """Eqs. (6), (13)-(15) for every robot of a scenario: the one-env case of :class:`ControllerBank`.

    Per robot i: ``y_ref,i = y_d - sum_j K_ij (y_i - y_j)``, ``dy_ref,i = dy_d - sum_j K_ij
    (z2^_i - z2^_j)``, ``ddy_ref = ddy_d``; ``v = ddy_ref - rho1 (z2^ - dy_ref) - rho2 (y - y_ref)``;
    ``tau = M_nominal(y) (v - eta^)``. The observer runs from t = 0 and is fed the torque the
    plant actually receives (zero before ``t_on``, saturated at the limit). ``allocation="prioritized"``
    re-solves the joints that do not saturate for their own accelerations given the clipped ones
    (``ALLOCATIONS``); the default ``plain`` is the paper's law.
    """

    def __init__(self, scenario: Scenario, L=DEFAULT_L, kappa=DEFAULT_KAPPA, rho=DEFAULT_RHO, coupling=None,
                 extended_state: bool = True, allocation: str = PLAIN):  # fmt: skip
        self.n = scenario.n_robots
        self.agents = agent_names(self.n)
        self.layout = ObsLayout(self.n, n_joints=scenario.nominal.n_links)
        self.extended_state = bool(extended_state)
        self.limit = scenario.torque_limit
        self.dt = scenario.control_dt
        self.t_on = scenario.t_on
        self.bank = ControllerBank(scenario, 1, L=L, kappa=kappa, rho=rho, coupling=coupling,
                                   extended_state=extended_state, allocation=allocation)  # fmt: skip
        self.reset()

    def set_gains(self, L=None, kappa=None, rho=None, coupling=None) -> None:
        """Change any of the gains, also mid-episode (gain scheduling); the observer keeps its estimate.
        ``None`` keeps a gain as it is."""
        if kappa is not None:
            self.bank.retune_kappa(kappa)
        if L is not None:
            check_gains(L, self.bank.kappa)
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
        ``allocation`` (``ALLOCATIONS``)."""
        valid = ("L", "kappa", "rho", "coupling", "extended_state", "allocation")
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
        return dict(zip(self.agents, self.torque(y, ref).astype(np.float32)))

    def torque(self, y: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One control period: observer update with ``y``, then the commanded torque ``(l, n)``."""
        return _act_one(np.ascontiguousarray(y, dtype=np.float64), np.ascontiguousarray(ref, dtype=np.float64),
                        self.bank.bundle)  # fmt: skip

    def batched(self, n_envs: int) -> ControllerBank:
        """The batched form: this controller (its gains, no episode) for ``n_envs`` envs, which the
        compiled closed loop (``agents.loop``) runs bitwise as this object runs in the env."""
        return self.bank.replicate(n_envs)


def make(env, **overrides) -> ReferenceController:
    """Policy factory (``module:factory`` form for the leaderboard)."""
    return ReferenceController.from_env(env, **overrides)


def make_no_eso(env) -> ReferenceController:
    """The ablation without the extended state (eta^ = 0 in the control law)."""
    return ReferenceController.from_env(env, extended_state=False)


make.batched = make_no_eso.batched = True  # their policies run as batched worlds (ReferenceController.batched)
