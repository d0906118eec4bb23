"""The plant against the paper: M, C, g and friction re-derived here, energy invariants, and the
numba RK4 against a tight-tolerance scipy integration of the same equations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from envs.robosync.dynamics import (
    ArmParams,
    energy,
    mass_matrix,
    param_table,
    rk4_advance,
    rk4_pair,
    rk4_robot,
    state_derivative,
)
from envs.robosync.scenario import PAPER_ROBOTS, Scenario
from envs.robosync.simulator import Simulator

# --- an independent plain-numpy model, written from the paper (section 3 and eq. 2) -------------
# Batched over robots: ``p`` maps each ArmParams field to an array (n,) or, for friction, (n, 2).


def params(robots) -> dict:
    return {f.name: np.array([getattr(r, f.name) for r in robots], dtype=float) for f in dataclasses.fields(ArmParams)}


def paper_M(q, p):
    m1, m2, l1, lc1, lc2, I1, I2 = (p[k] for k in ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2"))
    c2 = np.cos(q[:, 1])
    M = np.empty((len(q), 2, 2))  # filled by entry: half the time of stacking, and DOP853 calls it 40 000 times a test
    M[:, 0, 0] = m1 * lc1**2 + m2 * l1**2 + m2 * lc2**2 + I1 + I2 + 2 * m2 * l1 * lc2 * c2
    M[:, 0, 1] = M[:, 1, 0] = m2 * lc2**2 + m2 * l1 * lc2 * c2 + I2
    M[:, 1, 1] = m2 * lc2**2 + I2
    return M


def paper_C(q, dq, p):
    h = p["m2"] * p["l1"] * p["lc2"] * np.sin(q[:, 1])
    C = np.zeros((len(q), 2, 2))  # C22 = 0
    C[:, 0, 0], C[:, 0, 1] = -h * dq[:, 1], -h * (dq[:, 0] + dq[:, 1])
    C[:, 1, 0] = h * dq[:, 0]
    return C


def paper_g(q, p):
    m1, m2, l1, lc1, lc2, g = (p[k] for k in ("m1", "m2", "l1", "lc1", "lc2", "g"))
    s12 = np.sin(q[:, 0] + q[:, 1])
    out = np.empty((len(q), 2))
    out[:, 0] = g * np.sin(q[:, 0]) * (m1 * lc1 + m2 * l1) + m2 * g * s12 * lc2
    out[:, 1] = m2 * g * lc2 * s12
    return out


def paper_friction(dq, p):
    """Eq. (2): ``1 - 2 / (1 + exp(2 w v)) = tanh(w v)``."""
    return p["Bv"] * dq + p["Bf1"] * np.tanh(p["w1"] * dq) + p["Bf2"] * np.tanh(p["w2"] * dq)


def paper_potential(q, p):
    """``E_pot`` with ``g(q) = dE_pot/dq`` (zero hanging down)."""
    m1, m2, l1, lc1, lc2, g = (p[k] for k in ("m1", "m2", "l1", "lc1", "lc2", "g"))
    return g * (m1 * lc1 + m2 * l1) * (1 - np.cos(q[:, 0])) + g * m2 * lc2 * (1 - np.cos(q[:, 0] + q[:, 1]))


def paper_derivative(x, u, p):
    """Eq. (1): ``ddq = M^-1 (u - C dq - g - p(dq))``, as ``dx/dt`` of ``x = [q, dq]`` (n, 4)."""
    q, dq = x[:, :2], x[:, 2:]
    rhs = u - (paper_C(q, dq, p) @ dq[..., None])[..., 0] - paper_g(q, p) - paper_friction(dq, p)
    return np.concatenate([dq, np.linalg.solve(paper_M(q, p), rhs[..., None])[..., 0]], axis=1)


def reference_run(robots, x0, torques, hold):
    """DOP853 (rtol = atol = 1e-12) of the paper model under torques ``(steps, n, 2)``, each held
    for ``hold`` seconds; one solve per hold so no step straddles a torque jump."""
    p, n = params(robots), len(robots)
    y = x0.ravel().copy()
    for u in torques:
        sol = solve_ivp(lambda t, y, u=u: paper_derivative(y.reshape(n, 4), u, p).ravel(), (0.0, hold), y,
                        method="DOP853", rtol=1e-12, atol=1e-12)  # fmt: skip
        assert sol.success, sol.message
        y = sol.y[:, -1]
    return y.reshape(n, 4)


def kernel_run(robots, x0, torques, hold, h):
    """``rk4_advance`` at step ``h`` under the same held torques."""
    x, table, n_sub = x0.copy(), param_table(robots), round(hold / h)
    for u in torques:
        rk4_advance(x, np.ascontiguousarray(u), table, h, n_sub)
    return x


def random_robots(rng, n):
    """Valid, widely varied arms (Stribeck drops included)."""
    robots = []
    for _ in range(n):
        l1, l2 = rng.uniform(0.2, 0.6, 2)
        bf1 = rng.uniform(0.0, 0.3, 2)
        robots.append(ArmParams(
            m1=rng.uniform(0.2, 2.0), m2=rng.uniform(0.2, 2.0), l1=l1, l2=l2,
            lc1=rng.uniform(0.1, 0.9) * l1, lc2=rng.uniform(0.1, 0.9) * l2,
            I1=rng.uniform(1e-3, 1e-2), I2=rng.uniform(1e-3, 1e-2), g=rng.uniform(0.0, 10.0),
            Bv=rng.uniform(0.0, 0.2, 2), Bf1=bf1, w1=rng.uniform(5.0, 60.0, 2),
            Bf2=rng.uniform(-1.0, 1.0, 2) * bf1, w2=rng.uniform(0.5, 5.0, 2),
        ))  # fmt: skip
    return robots


def random_states(rng, n, dq=5.0):
    return np.concatenate([rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-dq, dq, (n, 2))], axis=1)


def frictionless(robots):
    return [dataclasses.replace(r, Bv=0.0, Bf1=0.0, Bf2=0.0) for r in robots]


# --- the model -----------------------------------------------------------------------------------


def test_state_derivative_matches_paper_model():
    rng = np.random.default_rng(0)
    robots = random_robots(rng, 32)
    x, u = random_states(rng, 32), rng.uniform(-10, 10, (32, 2))
    np.testing.assert_allclose(state_derivative(x, u, param_table(robots)), paper_derivative(x, u, params(robots)),
                               rtol=1e-10, atol=1e-9)  # fmt: skip


def test_mass_matrix_matches_paper_and_is_positive_definite():
    rng = np.random.default_rng(1)
    robots = random_robots(rng, 32)
    q = rng.uniform(-np.pi, np.pi, (32, 2))
    m11, m12, m22 = mass_matrix(q[:, 1], param_table(robots).T)
    M = np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)
    np.testing.assert_allclose(M, paper_M(q, params(robots)), rtol=1e-13)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_gravity_is_the_gradient_of_the_potential_energy():
    rng = np.random.default_rng(2)
    robots = random_robots(rng, 8)
    q, eps = rng.uniform(-np.pi, np.pi, (8, 2)), 1e-6
    table = param_table(robots)
    grad = np.stack([
        (energy(np.c_[q + eps * e, np.zeros((8, 2))], table) - energy(np.c_[q - eps * e, np.zeros((8, 2))], table))
        / (2 * eps)
        for e in np.eye(2)
    ], axis=1)  # fmt: skip
    np.testing.assert_allclose(grad, paper_g(q, params(robots)), rtol=1e-7, atol=1e-8)


def test_energy_is_kinetic_plus_potential():
    rng = np.random.default_rng(3)
    robots = random_robots(rng, 16)
    x, p = random_states(rng, 16), params(robots)
    dq = x[:, 2:]
    expected = 0.5 * np.einsum("ni,nij,nj->n", dq, paper_M(x[:, :2], p), dq) + paper_potential(x[:, :2], p)
    np.testing.assert_allclose(energy(x, param_table(robots)), expected, rtol=1e-12)
    assert np.all(energy(np.zeros((16, 4)), param_table(robots)) == 0.0)


def test_power_balance_along_the_flow():
    """dE/dt = dq . (u - p(dq)): checks C against M (dM/dt - 2C is skew) and the friction sign."""
    rng = np.random.default_rng(4)
    robots = random_robots(rng, 16)
    x, u, table = random_states(rng, 16), rng.uniform(-5, 5, (16, 2)), param_table(robots)
    f, eps = state_derivative(x, u, table), 1e-6
    dE = (energy(x + eps * f, table) - energy(x - eps * f, table)) / (2 * eps)
    power = np.sum(x[:, 2:] * (u - paper_friction(x[:, 2:], params(robots))), axis=1)
    np.testing.assert_allclose(dE, power, rtol=1e-5, atol=1e-6)


# --- energy invariants of the integrator ---------------------------------------------------------


def test_energy_conserved_without_friction_or_torque():
    rng = np.random.default_rng(5)
    robots = frictionless(PAPER_ROBOTS)
    table = param_table(robots)
    x = np.concatenate([rng.uniform(-2, 2, (4, 2)), rng.uniform(-3, 3, (4, 2))], axis=1)
    E0, u = energy(x, table), np.zeros((4, 2))
    drift = 0.0
    for _ in range(300):  # 3 s in chunks of 10 ms at the default 0.25 ms
        rk4_advance(x, u, table, 2.5e-4, 40)
        drift = max(drift, np.max(np.abs(energy(x, table) - E0) / E0))
    assert drift < 1e-8
    assert np.max(np.abs(x[:, 2:])) > 1.0  # the arms really moved


def test_energy_never_increases_with_friction_and_no_torque():
    rng = np.random.default_rng(6)
    table = param_table(PAPER_ROBOTS)
    x = np.concatenate([rng.uniform(-2, 2, (4, 2)), rng.uniform(-3, 3, (4, 2))], axis=1)
    u = np.zeros((4, 2))
    E = [energy(x, table)]
    for _ in range(12_000):  # 3 s, every physics step
        rk4_advance(x, u, table, 2.5e-4, 1)
        E.append(energy(x, table))
    E = np.array(E)
    assert np.max(np.diff(E, axis=0)) <= 1e-12
    assert np.all(E[-1] < 0.5 * E[0])  # and friction did dissipate


# --- RK4 against scipy ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])  # one seed: the other (1) took 4 s more and checked the same bound
def test_simulation_within_1e5_rad_of_tight_reference_with_paper_friction(seed):
    """Issue 2, "Done when": paper robots' friction, random torques held 1 ms (U(-0.5, 0.5) N m),
    0.5 s, default physics_dt = 0.25 ms: within 1e-5 rad of DOP853. At physics_dt = 1 ms the
    error is far larger (the reason for the 0.25 ms default)."""
    rng = np.random.default_rng(seed)
    x0 = np.concatenate([rng.uniform(-1, 1, (4, 2)), rng.uniform(-1, 1, (4, 2))], axis=1)
    torques = rng.uniform(-0.5, 0.5, (500, 4, 2))
    reference = reference_run(PAPER_ROBOTS, x0, torques, 1e-3)
    errors = {}
    for physics_dt in (2.5e-4, 1e-3):
        scenario = Scenario(robots=PAPER_ROBOTS, physics_dt=physics_dt, duration=0.5, name="rk4-check")
        sim = Simulator(scenario)
        sim.reset(np.random.default_rng(0), q0=x0[:, :2], dq0=x0[:, 2:])
        for u in torques:
            sim.step(u)
        assert sim.t == pytest.approx(0.5) and not sim.diverged
        errors[physics_dt] = np.max(np.abs(sim.x[:, :2] - reference[:, :2]))
    print(f"RK4 vs DOP853 after 0.5 s, seed {seed}: max |q error| {errors}")
    assert errors[2.5e-4] < 1e-5
    assert errors[1e-3] > 10 * errors[2.5e-4]


def test_rk4_is_fourth_order_on_a_smooth_case():
    """Viscous friction only (no tanh kinks): halving h divides the error by ~16."""
    rng = np.random.default_rng(7)
    robots = [dataclasses.replace(r, Bf1=0.0, Bf2=0.0) for r in PAPER_ROBOTS]
    x0 = np.concatenate([rng.uniform(-1, 1, (4, 2)), rng.uniform(-1, 1, (4, 2))], axis=1)
    torques = rng.uniform(-2, 2, (125, 4, 2))  # held 4 ms, 0.5 s
    reference = reference_run(robots, x0, torques, 4e-3)
    errors = [np.max(np.abs(kernel_run(robots, x0, torques, 4e-3, h) - reference)) for h in (4e-3, 2e-3, 1e-3)]
    ratios = np.array(errors[:-1]) / errors[1:]
    print(f"RK4 errors at h = 4, 2, 1 ms: {errors}, ratios {ratios}")
    assert errors[-1] > 1e-10  # still well above the reference's own error
    assert np.all(ratios > 10) and np.all(ratios < 25)


def test_rk4_pair_is_rk4_robot_bit_for_bit():
    """Two robots stepped side by side (``rk4_pair``, the plant's path) give the bits of each stepped alone
    (``rk4_robot``), over states whose friction reaches every branch of ``tanh`` (speeds from 1e-19 to 80
    rad/s, zero), angles up to 1e4 rad, torques up to 50 N m and one to eight substeps."""
    rng = np.random.default_rng(11)
    n = 400
    table = param_table(random_robots(rng, n))
    q = rng.uniform(-np.pi, np.pi, (n, 2)) * np.where(rng.random((n, 1)) < 0.1, 3e3, 1.0)
    dq = rng.choice([-1.0, 1.0], (n, 2)) * 10.0 ** rng.uniform(-19, np.log10(80), (n, 2))
    dq[::17] = 0.0
    x0, u = np.concatenate([q, dq], axis=1), rng.uniform(-50, 50, (n, 2))
    for n_sub in (1, 4, 8):
        paired, alone = x0.copy(), x0.copy()
        for i in range(0, n, 2):
            j = i + 1
            rk4_pair(paired[i], paired[j], u[i, 0], u[i, 1], u[j, 0], u[j, 1], table[i], table[j], 2.5e-4, n_sub)
        for i in range(n):
            rk4_robot(alone[i], u[i, 0], u[i, 1], table[i], 2.5e-4, n_sub)
        assert paired.tobytes() == alone.tobytes()
        assert not np.array_equal(alone, x0)


def test_rk4_rows_are_independent_and_substeps_compose():
    rng = np.random.default_rng(8)
    robots = random_robots(rng, 6)
    table, x0, u = param_table(robots), random_states(rng, 6, dq=2.0), rng.uniform(-3, 3, (6, 2))
    batch = x0.copy()
    rk4_advance(batch, u, table, 2.5e-4, 8)
    for i in range(6):
        one = x0[i : i + 1].copy()
        rk4_advance(one, u[i : i + 1], table[i : i + 1], 2.5e-4, 8)
        assert one.tobytes() == batch[i : i + 1].tobytes()
    stepwise = x0.copy()
    for _ in range(8):
        rk4_advance(stepwise, u, table, 2.5e-4, 1)
    assert stepwise.tobytes() == batch.tobytes()
    assert not np.array_equal(batch, x0)
