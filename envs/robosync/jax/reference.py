"""The paper's controller in JAX, and the closed loop of N envs in one ``jax.lax.scan``.

The high-gain observer (13) discretized exactly (its matrices ``Ad``, ``G`` are the reference
controller's own, taken from an ``agents.reference.ReferenceController`` or ``ControllerBank``, so the
gains have one owner), the mutual coupling (6), the control law (15) and the linearizing-like
feedback (14) with the nominal model's ``M(q)`` (``envs.robosync.jax.plant``), fed the torque the
plant will receive (zero before ``t_on``, saturated), exactly as ``agents.reference.controller_step``.
The closed loop reads the observation as the PettingZoo env hands it (float32) and rounds the torque
to float32, as ``agents.loop`` does; so a float64 loop follows the numba loop's episode to rounding.

Only the ``plain`` torque allocation is here (the paper's law); ``prioritized`` raises ValueError.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.robosync.arms import link_table
from envs.robosync.jax import plant
from envs.robosync.jax.world import EnvParams, EnvState, check_precision, step


@dataclasses.dataclass(frozen=True)
class ControllerParams:
    """Gains of every robot (static: compiled in): observer ``Ad`` (l, 3, 3) and ``G`` (l, 3, 3) (rows
    ``gy0``, ``gy1``, ``gu``: first-order hold on y, zero-order hold on the input term), ``rho`` (l, 2)
    of eq. (15), ``K`` (l, l) of eq. (6), whether ``eta^`` enters the law, and the nominal model's link
    table (n, LINK_COLS)."""

    Ad: tuple
    G: tuple
    rho: tuple
    K: tuple
    extended_state: bool
    nominal: tuple

    def arrays(self, dtype) -> tuple:
        return tuple(jnp.asarray(np.array(a), dtype) for a in (self.Ad, self.G, self.rho, self.K, self.nominal))


jax.tree_util.register_static(ControllerParams)


def _frozen(a) -> tuple:
    return tuple(map(_frozen, a)) if np.ndim(a) else float(a)


def controller_params(controller, scenario) -> ControllerParams:
    """The gains of env 0 of a ``ReferenceController`` (its ``bank``) or of a ``ControllerBank``, for the
    robots of ``scenario`` (its nominal model)."""
    bank = getattr(controller, "bank", controller)
    if bank.allocation != "plain":
        raise ValueError(f"the JAX controller has the plain allocation only (the paper's law), got {bank.allocation!r}")
    extended = bool(getattr(controller, "extended_state", bank.ccfg[3] != 0.0))
    nominal = scenario.nominal
    table = link_table(nominal)
    return ControllerParams(_frozen(bank.Ad[0]), _frozen(bank.G[0]), _frozen(bank.rho[0]), _frozen(bank.K[0]),
                            extended, _frozen(table))  # fmt: skip


class ControllerState(NamedTuple):
    """One env's controller: the estimates ``z1^, z2^, eta^`` (3, l, n), the last measurement ``y_prev``
    and the input term ``u`` held since (l, n), whether it has started."""

    est: jnp.ndarray
    y_prev: jnp.ndarray
    u: jnp.ndarray
    started: jnp.ndarray


def controller_init(params: EnvParams) -> ControllerState:
    z = jnp.zeros((params.n_robots, params.n_joints), params.float)
    return ControllerState(jnp.zeros((3, *z.shape), params.float), z, z, jnp.bool_(False))


def jax_controller_step(params: EnvParams, cp: ControllerParams, cs: ControllerState, y, ref, step_count):
    """One control period at control step ``step_count``: the observer advanced to the measurement ``y``
    (l, n) (started at it on the first call), then eqs. (6), (15), (14) with the reference rows ``ref``
    (3, n): ``(state, tau (l, n))``."""
    sc = params.scenario
    Ad, G, rho, K, nominal = cp.arrays(params.float)
    x = cs.est  # (3, l, n)
    dy = y - cs.y_prev
    adv = (jnp.einsum("lrc,cln->rln", Ad, x) + G[:, 0].T[:, :, None] * cs.y_prev + G[:, 1].T[:, :, None] * dy
           + G[:, 2].T[:, :, None] * cs.u)  # fmt: skip
    est = jnp.where(cs.started, adv, jnp.stack([y, jnp.zeros_like(y), jnp.zeros_like(y)]))
    z2 = est[1]
    y_ref = ref[0] - jnp.einsum("ij,ijn->in", K, y[:, None] - y[None])  # (6)
    dy_ref = ref[1] - jnp.einsum("ij,ijn->in", K, z2[:, None] - z2[None])
    v = ref[2] - rho[:, :1] * (z2 - dy_ref) - rho[:, 1:] * (y - y_ref)  # (15)
    if cp.extended_state:
        v = v - est[2]
    M = plant.mass_matrix_of(y, jnp.broadcast_to(nominal, (sc.n_robots, *nominal.shape)))  # beta_e^-1 = M_nominal(y)
    n = sc.n_joints
    tau = plant.stacked([sum(M[r][k] * v[:, k] for k in range(n)) for r in range(n)])  # (14)
    on = step_count >= params.on_step
    applied = jnp.where(on, jnp.clip(tau, -sc.torque_limit, sc.torque_limit), 0.0)
    u = plant.stacked(plant.cholesky_solve(M, plant.joints(applied)))  # beta_e(y) tau_applied
    return ControllerState(est, y, u, jnp.bool_(True)), tau


class Record(NamedTuple):
    """What :func:`closed_loop` keeps of each control step (time after the step), leading axes (T, N):
    true ``q`` (l, n), ``y_d`` (n,), ``applied`` (l, n) [N m], ``saturated`` (l,); ``step`` (the step count
    after it, frozen once the episode ended)."""

    q: jnp.ndarray
    y_d: jnp.ndarray
    applied: jnp.ndarray
    saturated: jnp.ndarray
    step: jnp.ndarray


def read_observation(state: EnvState):
    """The measured positions ``y`` (l, n) and reference rows (3, n) a controller reads: the float32 of the
    observation, in the state's dtype."""
    f = state.params.float
    return state.measured.astype(jnp.float32).astype(f), state.ref.astype(jnp.float32).astype(f)


def _loop_step(cp: ControllerParams, carry, _):
    state, cs = carry
    y, ref = read_observation(state)
    cs_new, tau = jax_controller_step(state.params, cp, cs, y, ref, state.step)
    cs = jax.tree.map(lambda a, b: jnp.where(state.done, a, b), cs, cs_new)
    state, _, reward, _ = step(state, tau.astype(jnp.float32))
    return (state, cs), (reward, Record(state.q, state.ref[0], state.applied, state.saturated, state.step))


@partial(jax.jit, static_argnums=(1, 2, 3))
def closed_loop(states: EnvState, cp: ControllerParams, n_steps: int, record: bool = True):
    """``n_steps`` control steps of the controller ``cp`` on the batch ``states`` (N envs), in one scan:
    ``(final states, rewards (T, N), Record (T, N, ...) or None)``."""
    check_precision(states.params)
    cs = jax.vmap(lambda s: controller_init(s.params))(states)
    body = jax.vmap(partial(_loop_step, cp), in_axes=((0, 0), None))

    def scan_body(carry, x):
        carry, (reward, rec) = body(carry, x)
        return carry, (reward, rec if record else None)

    (final, _), (rewards, rec) = jax.lax.scan(scan_body, (states, cs), None, length=n_steps)
    return final, rewards, rec
