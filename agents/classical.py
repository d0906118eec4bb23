"""Classical baselines for the leaderboard: zero torque, PD with gravity compensation, and the
computed-torque oracle.

They share the reference controller's interface (``reset(seed=None)``, ``act(observations) ->
dict``, a factory ``make_*(env)``) and its mutual coupling (6)

    y_ref,i = y_d - sum_j K_ij (y_i - y_j),   dy_ref,i = dy_d - sum_j K_ij (dy_i - dy_j),

with the scenario's ``K_cp``, so on the leaderboard they differ from the paper's controller only
in how they obtain velocities and model knowledge. ``ZeroTorque`` and ``PDController`` read
what a real controller has (measured positions, y_d, the *nominal* model); the
``ComputedTorqueOracle`` reads the true state and parameters and is privileged.

Before ``t_on`` the env applies zero torque whatever they command (as for the reference); the
PD's finite difference runs from t = 0, so it switches on with a settled velocity estimate.
"""

from __future__ import annotations

import math

import numpy as np

from agents.classical_loop import ORACLE, PD, BatchedClassical, ClassicalArrays, model_torques, pd_received
from agents.control import coupled_reference
from agents.reference import network_timeout, scenario_of
from envs.robosync.arms import nominal_tables
from envs.robosync.layout import ObsLayout, agent_names, read_observations
from envs.robosync.portable import elementwise


def coupled(K: np.ndarray, y: np.ndarray, dy: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (6) (``agents.control.coupled_reference``): ``y_ref`` and ``dy_ref`` ``(l, n)`` from positions
    and velocities ``(l, n)``."""
    y_ref, dy_ref = np.empty_like(y), np.empty_like(y)
    coupled_reference(K, np.ascontiguousarray(y, dtype=np.float64), np.ascontiguousarray(dy, dtype=np.float64),
                      np.ascontiguousarray(ref, dtype=np.float64), y_ref, dy_ref)  # fmt: skip
    return y_ref, dy_ref


def model_torque(q: np.ndarray, dq: np.ndarray, v: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``M(q) v + C(q, dq) dq + g(q) + p(dq)`` ``(l, 2)`` for the parameter columns ``P`` (N_PARAMS, l) of
    the paper's arms (``agents.classical_loop.model_torques``, the compiled controllers' own)."""
    return _model_torques(q, dq, v, P, _NO_LINKS, False)


def chain_model_torque(q: np.ndarray, dq: np.ndarray, v: np.ndarray, links: np.ndarray) -> np.ndarray:
    """``M(q) v + C(q, dq) dq + g(q) + p(dq)`` ``(l, n)`` for n-link arms with link tables ``links``
    (l, n, LINK_COLS) (``envs.robosync.chain``; ``agents.classical_loop.model_torques``)."""
    return _model_torques(q, dq, v, _NO_PARAMS, links, True)


_NO_LINKS, _NO_PARAMS = np.zeros((1, 1, 1)), np.zeros((1, 1))
"""the table a call of the other arm kind does not read"""


def _model_torques(q, dq, v, P, links, chain: bool) -> np.ndarray:
    def f64(a):
        return np.ascontiguousarray(a, dtype=np.float64)

    tau = np.empty(np.shape(q))
    model_torques(f64(q), f64(dq), f64(v), f64(P), f64(links), chain, tau)
    return tau


def nominal_torque(nominal, y: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M_nominal(y) v + g_nominal(y)`` ``(l, n)``: the nominal model at rest (friction vanishes at
    dq = 0, so the bias is gravity alone)."""
    params, is_chain = nominal_tables(nominal, len(y))
    return (chain_model_torque if is_chain else model_torque)(y, np.zeros_like(y), v, params)


def _check_pd_gains(Kp, Kd) -> tuple[float, float]:
    for name, v in (("Kp", Kp), ("Kd", Kd)):
        if not (np.isscalar(v) and np.isfinite(v) and v > 0):
            raise ValueError(f"gain {name} must be a finite number > 0, got {v!r}")
    return float(Kp), float(Kd)


class ZeroTorque:
    """Commands zero torque: the free (friction-damped) arms, the floor of the leaderboard."""

    def __init__(self, n_robots: int, n_joints: int = 2):
        self.agents = agent_names(n_robots)
        self.n_joints = n_joints

    def reset(self, seed=None) -> None:
        """Stateless; ``seed`` is accepted for the policy interface."""

    def act(self, observations: dict) -> dict:
        return {a: np.zeros(self.n_joints, dtype=np.float32) for a in self.agents}

    def batched(self, n_envs: int) -> _BatchedZero:
        """The batched form: ``act`` of ``(N, l, width)`` observations is zeros ``(N, l, n)``."""
        return _BatchedZero(self.n_joints)


class _BatchedZero:
    def __init__(self, n_joints: int):
        self.n_joints = n_joints

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((*obs.shape[:2], self.n_joints), dtype=np.float32)


class PDController:
    """PD with finite-difference velocity, the coupling (6) and nominal gravity compensation.

    Per robot i, with ``y`` the measured positions and ``dy`` their filtered finite difference:
    ``v = ddy_d - Kd (dy - dy_ref) - Kp (y - y_ref)``, ``tau = M_nominal(y) v + g_nominal(y)``
    (``g_nominal`` = ``bias_torque`` of the nominal model at zero velocity: gravity only, since
    friction vanishes at rest). No friction compensation, no disturbance estimate.

    Velocity: ``dy_k = a dy_{k-1} + (1 - a) (y_k - y_{k-1}) / dt`` with ``a = exp(-cutoff dt)``,
    a first-order low-pass ("dirty derivative") that keeps encoder steps and sensor noise out
    of the D term; ``velocity_cutoff=inf`` is the raw backward difference. The first sample
    gives ``dy = 0``.

    Gains ``Kp = 250 s^-2``, ``Kd = 18 s^-1`` (tracking poles ``s^2 + 18 s + 250``, damping
    0.57) and ``velocity_cutoff = 500 rad/s``: among the grid ``Kp`` 50-1600, ``Kd`` 10-40,
    cutoff 300 rad/s to none, the lowest mean ``J`` on the ``dev`` seeds 0-4 of
    ``heterogeneous``, ``noisy``, ``disturbance``, ``saturated`` and ``payload`` with no
    divergence on any dev seed of any v0 scenario. What limits them is the coupling (6): the
    synchronization modes see both gains times ``1 + lambda(L_K)`` (41 on the complete graph
    with K = 10), so the D term acts at ~740 rad/s on a lagged velocity, and a large initial
    spread saturates every joint at switch-on. ``Kp = 300`` already diverges on one dev seed
    of ``heterogeneous`` in that start-up transient; ``Kd`` near 40 chatters at the torque
    limit; a raw difference (no filter) chatters on the 14-bit encoders of ``noisy``. Without
    integral action or friction compensation the tracking error stays near friction and model
    error over ``M Kp`` (~0.05-0.1 rad), and under the 10 N m steps of ``paper`` it is of
    order 1 rad: that is where a PD honestly lands against the observer-based controller.
    """

    def __init__(self, scenario, Kp: float = 250.0, Kd: float = 18.0, velocity_cutoff: float = 500.0):
        self.Kp, self.Kd = _check_pd_gains(Kp, Kd)
        if not (velocity_cutoff > 0):
            raise ValueError(f"velocity_cutoff must be > 0 [rad/s] (inf: no filter), got {velocity_cutoff!r}")
        self.n = scenario.n_robots
        self.agents = agent_names(self.n)
        self.K = scenario.coupling_array
        self.nominal = scenario.nominal
        self.n_joints = self.nominal.n_links
        self.dt = scenario.control_dt
        self._a = math.exp(-velocity_cutoff * self.dt)
        self.senders = np.asarray(getattr(scenario, "senders", ()), dtype=np.int64).reshape(self.n, -1)
        self.layout = ObsLayout(self.n, n_joints=self.n_joints, degree=self.senders.shape[1])
        self.timeout = network_timeout(scenario)
        self.reset()

    def reset(self, seed=None) -> None:
        """Forget the finite-difference history (deterministic: ``seed`` is not used)."""
        self._y_prev = None
        self.velocity = np.zeros((self.n, self.n_joints))
        self._step = 0
        self._history = np.zeros((self.timeout + 1, self.n, self.n_joints))  # on a network: the velocities sent

    def act(self, observations: dict) -> dict:
        y, ref = read_observations(observations, self.agents, self.n_joints)
        if self._y_prev is not None:
            self.velocity = self._a * self.velocity + (1.0 - self._a) * (y - self._y_prev) / self.dt
        self._y_prev = y
        dy = self.velocity
        if self.layout.networked:
            y_ref, dy_ref = np.empty_like(y), np.empty_like(y)  # eq. (6) from what each robot received
            received = np.stack([observations[a] for a in self.agents])
            pd_received(received, self.K, self.senders, self._history, self._step, y, dy, ref, self.dt, y_ref, dy_ref)
        else:
            y_ref, dy_ref = coupled(self.K, y, dy, ref)
        self._step += 1
        v = ref[2] - self.Kd * (dy - dy_ref) - self.Kp * (y - y_ref)
        tau = nominal_torque(self.nominal, y, v)
        return dict(zip(self.agents, tau.astype(np.float32)))

    def batched(self, n_envs: int) -> BatchedClassical:
        """The batched form: these gains for ``n_envs`` envs, nothing measured yet, run by the compiled loop
        (``agents.classical_loop``) bitwise as this object runs in the env."""
        params, chain = nominal_tables(self.nominal, self.n)
        return BatchedClassical(ClassicalArrays.create(
            PD, (self.Kp, self.Kd, self._a, self.dt), self.K, self.senders, n_envs,
            self.n_joints, P=None if chain else params, links=params if chain else None,
            history=len(self._history) if self.layout.networked else 0))  # fmt: skip


class ComputedTorqueOracle:
    """Exact computed torque from the true state and the true current parameters (privileged).

    ``tau = M(q) (ddy_d - Kd (dq - dy_ref) - Kp (q - y_ref)) + C(q, dq) dq + g(q) + p(dq)``
    with ``q, dq`` from ``env.state()``, ``M, C, g, p`` from the simulator's parameter table
    (``env.task.sim.table``, which follows the payload changes) and the coupling (6) on the true
    ``q, dq``. With ``cancel_perturbation`` (default) it also subtracts the external torque the
    simulator will apply during the coming control period, so all that is left is the decay of
    the initial error, the torque limit and the sampling: an upper reference for what perfect
    knowledge buys. ``cancel_perturbation=False`` is computed torque with a perfect model but
    no disturbance knowledge. On a real actuator (``Scenario.actuator``, suite v2) it cancels the torque
    ripple at the current angle as well; the current loop's lag and the torque noise it cannot cancel.

    Gains ``Kp = 400 s^-2, Kd = 40 s^-1``, tuned as a tuned copy of the paper's controller would
    be, so that the oracle stays an upper reference: on the ``dev`` seeds 0-4 of every v0
    scenario, the grid ``Kp`` 100-6400 (x4), ``Kd`` 10, 20, 40, refined at (200, 30), (200, 40),
    (400, 30), (600, 40), (800, 40). (600, 40) scores best (0.0079 against the paper's
    controller) but its neighbour (800, 40) diverges on dev seeds of ``heterogeneous``, ``noisy``,
    ``payload`` and ``ring16``, and so does (400, 20); (400, 40) scores 0.0116 with every grid
    neighbour stable. What bounds the gains is the coupling (6): the synchronization modes see
    them times ``1 + K lambda`` (41 on these graphs with K = 10), so ``Kd = 40`` already acts at
    1640 rad/s against a 1 ms control period. The paper's ``rho`` (``Kp = 100, Kd = 20``) scored
    0.140 on the same seeds: its slow synchronization root ``-Kp / Kd = -5 /s`` leaves the
    initial disagreement in the metric window.
    """

    privileged = True

    def __init__(self, env, Kp: float = 400.0, Kd: float = 40.0, cancel_perturbation: bool = True):
        self.Kp, self.Kd = _check_pd_gains(Kp, Kd)
        scenario = scenario_of(env)
        self.env = env.unwrapped if hasattr(env, "unwrapped") else env
        self.sim = self.env.task.sim
        self.n = scenario.n_robots
        self.n_joints = scenario.n_joints
        self.agents = agent_names(self.n)
        self.K = scenario.coupling_array
        self.cancel_perturbation = bool(cancel_perturbation)
        actuator = scenario.actuator
        self.ripple = actuator.ripple * scenario.torque_limit if actuator is not None else 0.0
        self.ripple_periods = actuator.ripple_periods if actuator is not None else 0

    def reset(self, seed=None) -> None:
        """Stateless; ``seed`` is accepted for the policy interface."""

    def batched(self, n_envs: int) -> BatchedClassical:
        """The batched form: these gains for ``n_envs`` envs, run by the compiled loop (``agents.classical_loop``,
        which reads each env's true state, tables and perturbations from the batched world) bitwise as this
        object runs in the env."""
        gains = (self.Kp, self.Kd, float(self.cancel_perturbation), float(self.ripple), float(self.ripple_periods))
        return BatchedClassical(ClassicalArrays.create(ORACLE, gains, self.K, np.zeros((self.n, 0)), n_envs,
                                                       self.n_joints))  # fmt: skip

    def act(self, observations: dict) -> dict:
        nj = self.n_joints
        _, ref = read_observations(observations, self.agents, nj)
        x = self.env.state()
        q, dq = x[:, :nj], x[:, nj:]
        y_ref, dy_ref = coupled(self.K, q, dq, ref)
        v = ref[2] - self.Kd * (dq - dy_ref) - self.Kp * (q - y_ref)
        if self.sim.world.chain:
            tau = chain_model_torque(q, dq, v, self.sim.table)
        else:
            tau = model_torque(q, dq, v, self.sim.table.T)
        if self.cancel_perturbation:
            tau = tau - self.sim.external_torque(self.sim.t)
            if self.ripple:  # a real actuator's ripple is a known function of the angle: cancel it too
                tau = tau - self.ripple * elementwise(math.sin, self.ripple_periods * q)
        return dict(zip(self.agents, tau.astype(np.float32)))


def make_zero(env) -> ZeroTorque:
    """Policy factory: zero torque."""
    scenario = scenario_of(env)
    return ZeroTorque(scenario.n_robots, scenario.nominal.n_links)


def make_pd(env, **gains) -> PDController:
    """Policy factory: PD + nominal gravity compensation; ``gains``: ``Kp``, ``Kd``, ``velocity_cutoff``."""
    return PDController(scenario_of(env), **gains)


def make_oracle(env, **gains) -> ComputedTorqueOracle:
    """Policy factory: the privileged computed-torque oracle; ``gains``: ``Kp``, ``Kd``, ``cancel_perturbation``."""
    return ComputedTorqueOracle(env, **gains)


ORACLE_V2_GAINS = {2: (400.0, 40.0), 3: (100.0, 20.0)}
"""``oracle-v2``'s ``(Kp, Kd)`` by joint count, chosen on suite v2's train seeds 10000-10001 (``robosync
leaderboard --suite v2 --seeds train:2`` over Kp 100-1600 and Kd 20-80, with the ripple cancelled): the
largest that diverged on none of them; (400, 40) diverges on a 3-link ``ring3link`` seed, (1600, 80) on
2-link ones (``docs/evaluation.md``)."""


def make_oracle_v2(env, **gains) -> ComputedTorqueOracle:
    """Policy factory: the privileged computed-torque oracle with suite v2's gains (:data:`ORACLE_V2_GAINS`,
    by the arms' joint count; other counts take the 3-link gains)."""
    kp, kd = ORACLE_V2_GAINS.get(scenario_of(env).n_joints, ORACLE_V2_GAINS[3])
    return ComputedTorqueOracle(env, **{"Kp": kp, "Kd": kd, **gains})


make_oracle.privileged = make_oracle_v2.privileged = True
make_zero.batched = make_pd.batched = make_oracle.batched = make_oracle_v2.batched = True
