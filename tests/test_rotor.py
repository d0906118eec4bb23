"""Motor rotors in the arm model (``ArmParams.Ir``/``gr``, ``ChainParams.Ir``/``gr``) and the lumped form
(``LumpedArm``): M, the accelerations and RK4 against an independent Lagrangian derived in sympy for 2,
3 and 4 links (to 1e-12), zero rotors leaving every kernel's bits alone, and the well-posedness checks.

The sympy model covers the whole structure: each motor's rotor a body of inertia ``Ir_k`` on joint k's
axis, carried by link k - 1, turning at ``gr_k dq_k`` relative to it (the off-diagonal ``gr Ir`` and the
``Ir`` of the outer rotors in the inner joints' block included). Pinocchio's armature would check only
the diagonal ``gr^2 Ir`` (it models a rotor as an inertia added to its own joint), so it is not used here.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
import sympy as sp
from test_chain import chain_states, random_chains
from test_dynamics import random_robots, random_states

from envs.robosync import arms, chain, chain3, dynamics
from envs.robosync.chain import ChainParams, link_table
from envs.robosync.dynamics import ArmParams, LumpedArm, param_table

TIGHT = {"rtol": 1e-12, "atol": 1e-12}


def with_rotors(rng, arm):
    """``arm`` with random motors: rotor inertias a few 1e-5..1e-4 kg m^2, gear ratios of either sign up to 9."""
    n = arm.n_links
    gear = rng.uniform(1.0, 9.0, n) * rng.choice([-1.0, 1.0], n)
    return dataclasses.replace(arm, Ir=tuple(rng.uniform(1e-5, 2e-4, n)), gr=tuple(gear))


@functools.cache
def lagrangian_model(n: int):
    """``(M, h)`` of an n-link planar arm with rotors, from its Lagrangian in sympy, as numeric functions
    ``M(q, params) -> (n, n)``, ``h(q, dq, params) -> (n,)`` (``h = C dq + g``, no friction). ``params``:
    per link ``m, l, lc, I, Ir, gr`` arrays and ``g``."""
    q, dq = sp.symbols(f"q0:{n}"), sp.symbols(f"dq0:{n}")
    m, length, lc, inertia, rotor, gear = (sp.symbols(f"{name}0:{n}") for name in ("m", "l", "lc", "I", "Ir", "gr"))
    grav = sp.Symbol("g")
    th = [sum(q[: k + 1]) for k in range(n)]
    dth = [sum(dq[: k + 1]) for k in range(n)]
    kinetic, potential, joint = 0, 0, sp.Matrix([0, 0])
    for k in range(n):
        e = sp.Matrix([sp.sin(th[k]), -sp.cos(th[k])])
        com = joint + lc[k] * e
        vel = com.jacobian(q) * sp.Matrix(dq)
        kinetic += m[k] * (vel.T * vel)[0] / 2 + inertia[k] * dth[k] ** 2 / 2
        carrier = dth[k - 1] if k else 0  # the rotor of motor k rides on link k - 1
        kinetic += rotor[k] * (carrier + gear[k] * dq[k]) ** 2 / 2
        potential += m[k] * grav * com[1]
        joint = joint + length[k] * e
    M = sp.hessian(kinetic, dq)
    # h_i = sum_jk (dM_ij/dq_k - dM_jk/dq_i / 2) dq_j dq_k + dV/dq_i
    h = [sum((sp.diff(M[i, j], q[k]) - sp.diff(M[j, k], q[i]) / 2) * dq[j] * dq[k]
             for j in range(n) for k in range(n)) + sp.diff(potential, q[i]) for i in range(n)]  # fmt: skip
    symbols = (*m, *length, *lc, *inertia, *rotor, *gear, grav)
    M_f = sp.lambdify((q, symbols), M, "numpy")
    h_f = sp.lambdify((q, dq, symbols), h, "numpy")
    return M_f, h_f


def lagrangian_params(arm: ChainParams) -> tuple:
    return (*arm.m, *arm.l, *arm.lc, *arm.I, *arm.Ir, *arm.gr, arm.g)


def friction(arm, v):
    """Eq. (2) of one arm at joint speeds ``v`` (n,), from its fields."""
    f = {name: np.array(getattr(arm, name)) for name in ("Bv", "Bf1", "w1", "Bf2", "w2")}
    return f["Bv"] * v + f["Bf1"] * np.tanh(f["w1"] * v) + f["Bf2"] * np.tanh(f["w2"] * v)


def lagrangian_acceleration(arm: ChainParams, x, u):
    n = arm.n_links
    M_f, h_f = lagrangian_model(n)
    q, v, p = x[:n], x[n:], lagrangian_params(arm)
    return np.linalg.solve(np.array(M_f(q, p), dtype=float), u - np.array(h_f(q, v, p), dtype=float) - friction(arm, v))


# --- against the Lagrangian -----------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 4])
def test_chain_mass_matrix_and_accelerations_equal_the_lagrangian(n):
    rng = np.random.default_rng(n)
    robots = [with_rotors(rng, a) for a in random_chains(rng, 6, n)]
    P, x = link_table(robots), chain_states(rng, 6, n)
    u = rng.uniform(-3.0, 3.0, (6, n))
    M_f, _ = lagrangian_model(n)
    M = chain.mass_matrix(x[:, :n], P)
    for r, arm in enumerate(robots):
        expected = np.array(M_f(x[r, :n], lagrangian_params(arm)), dtype=float)
        np.testing.assert_allclose(M[r], expected, **TIGHT)
        assert not np.allclose(
            M[r], chain.mass_matrix(x[r : r + 1, :n], link_table([dataclasses.replace(arm, Ir=0.0)]))[0]
        )
    ddq = chain.acceleration(x[:, :n], x[:, n:], u, P)
    expected = np.array([lagrangian_acceleration(a, x[r], u[r]) for r, a in enumerate(robots)])
    np.testing.assert_allclose(ddq, expected, rtol=1e-11, atol=1e-11)


def test_two_link_kernel_with_rotors_equals_the_lagrangian():
    """The paper's closed-form kernel (the lumped row, ``a4`` apart from ``a3``) with rotors of either sign."""
    rng = np.random.default_rng(12)
    robots = [with_rotors(rng, a) for a in random_robots(rng, 8)]
    x, u = random_states(rng, 8), rng.uniform(-3.0, 3.0, (8, 2))
    M_f, _ = lagrangian_model(2)
    m11, m12, m22 = dynamics.mass_matrix(x[:, 1], param_table(robots).T)
    for r, arm in enumerate(robots):
        expected = np.array(M_f(x[r, :2], lagrangian_params(ChainParams.from_arm(arm))), dtype=float)
        np.testing.assert_allclose([[m11[r], m12[r]], [m12[r], m22[r]]], expected, **TIGHT)
    ddq = dynamics.state_derivative(x, u, param_table(robots))[:, 2:]
    expected = [lagrangian_acceleration(ChainParams.from_arm(a), x[r], u[r]) for r, a in enumerate(robots)]
    np.testing.assert_allclose(ddq, expected, rtol=1e-11, atol=1e-11)


def test_rotors_keep_energy_without_friction():
    """Rotors add kinetic energy only: RK4 without friction keeps ``energy`` (M's quadratic form) constant."""
    rng = np.random.default_rng(3)
    robots = [dataclasses.replace(with_rotors(rng, a), Bv=0.0, Bf1=0.0, Bf2=0.0) for a in random_robots(rng, 4)]
    table, x = param_table(robots), random_states(rng, 4, dq=2.0)
    e0 = dynamics.energy(x, table)
    dynamics.rk4_advance(x, np.zeros((4, 2)), table, 2.5e-4, 2000)
    np.testing.assert_allclose(dynamics.energy(x, table), e0, rtol=1e-8)


# --- zero rotors: the bits of every record ------------------------------------------------------


def test_zero_rotors_are_todays_row_and_kernels_bit_for_bit():
    arm = ArmParams()
    row = arm.row()
    assert row[dynamics.A4] == row[dynamics.A3] and row.shape == (dynamics.N_PARAMS,)
    rotor = dataclasses.replace(arm, Ir=(1e-4, 1e-4), gr=(6.0, -6.0)).row()
    assert rotor[dynamics.A4] < rotor[dynamics.A3] and rotor[dynamics.A1] > row[dynamics.A1]
    assert LumpedArm.from_arm(arm).row().tobytes() == row.tobytes()
    # an arm with rotors of zero inertia steps exactly as one with none, whatever its gear ratios
    rng = np.random.default_rng(5)
    for robots in (random_robots(rng, 4), random_chains(rng, 4, 3), random_chains(rng, 4, 4)):
        geared = [dataclasses.replace(a, gr=tuple(rng.uniform(-9, 9, a.n_links))) for a in robots]
        (t0, is_chain), (t1, _) = arms.kernel_tables(robots), arms.kernel_tables(geared)
        n = robots[0].n_links
        x0 = chain_states(rng, 4, n)
        u = rng.uniform(-3.0, 3.0, (4, n))
        runs = []
        for table in (t0, t1):
            x = x0.copy()
            (chain.rk4_chain_advance if is_chain else dynamics.rk4_advance)(x, u, table, 1e-3, 50)
            runs.append(x.tobytes())
        assert runs[0] == runs[1]


def test_three_link_unrolled_kernel_equals_the_generic_one_with_rotors():
    rng = np.random.default_rng(8)
    robots = [with_rotors(rng, a) for a in random_chains(rng, 5, 3)]
    P, x0, u = link_table(robots), chain_states(rng, 5, 3), rng.uniform(-3.0, 3.0, (5, 3))
    a, b = x0.copy(), x0.copy()
    chain.rk4_chain_advance(a, u, P, 1e-3, 30)
    for r in range(5):
        chain3.rk4_chain3(b[r], u[r, 0], u[r, 1], u[r, 2], P[r], 1e-3, 30)
    assert a.tobytes() == b.tobytes()


def test_two_link_chain_with_rotors_agrees_with_the_closed_form():
    rng = np.random.default_rng(9)
    robots = [with_rotors(rng, a) for a in random_robots(rng, 6)]
    x, u = random_states(rng, 6), rng.uniform(-3.0, 3.0, (6, 2))
    closed = dynamics.state_derivative(x, u, param_table(robots))
    generic = chain.state_derivative(x, u, link_table([ChainParams.from_arm(a) for a in robots]))
    np.testing.assert_allclose(generic, closed, rtol=1e-12, atol=1e-12)


def test_jax_plant_follows_the_rotors():
    pytest.importorskip("jax")
    import jax

    from envs.robosync.jax import plant as jplant

    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(10)
    robots = [with_rotors(rng, a) for a in random_chains(rng, 4, 3)]
    P, x = link_table(robots), chain_states(rng, 4, 3)
    M = np.array(jplant.mass_matrix_of(x[:, :3], P), dtype=float).transpose(2, 0, 1)
    np.testing.assert_allclose(M, chain.mass_matrix(x[:, :3], P), **TIGHT)


# --- the lumped form and its checks ---------------------------------------------------------------


def test_lumped_arm_from_joint_axis_is_the_mass_distribution_arm():
    rng = np.random.default_rng(11)
    for arm in (with_rotors(rng, a) for a in random_robots(rng, 5)):
        lumped = LumpedArm.from_joint_axis(
            m=(arm.m1, arm.m2), l=(arm.l1, arm.l2), r=(arm.lc1, arm.lc2),
            J=(arm.I1 + arm.m1 * arm.lc1**2, arm.I2 + arm.m2 * arm.lc2**2), Ir=arm.Ir, gr=arm.gr, g=arm.g,
            Bv=arm.Bv, Bf1=arm.Bf1, w1=arm.w1, Bf2=arm.Bf2, w2=arm.w2,
        )  # fmt: skip
        np.testing.assert_allclose(lumped.row(), arm.row(), rtol=1e-13)


def test_lumped_arm_accepts_a_negative_central_inertia_the_mass_form_refuses():
    """The testbed's design C: link 2's inertia about its joint is below m2 r2^2, a well-posed model."""
    m, r, J = (0.642, 0.564), (0.2, 0.321), (0.0267, 0.0539)
    assert J[1] - m[1] * r[1] ** 2 < 0
    with pytest.raises(ValueError, match="I2 must be > 0"):
        ArmParams(m1=m[0], m2=m[1], l1=0.2, l2=0.3, lc1=r[0], lc2=r[1], I1=J[0] - m[0] * r[0] ** 2,
                  I2=J[1] - m[1] * r[1] ** 2)  # fmt: skip
    arm = LumpedArm.from_joint_axis(m=m, l=(0.2, 0.3), r=r, J=J, Ir=9.9e-5, gr=(6.0, -6.0))
    assert arms.kernel_tables([arm])[0].shape == (1, dynamics.N_PARAMS)
    assert arms.parameter_names(arm) == dynamics.LUMPED_FIELDS
    assert arm.with_factor("a2", 1.1).a2 == 1.1 * arm.a2
    with pytest.raises(ValueError, match="not positive definite"):
        arm.with_factor("a2", 2.0)  # a parameter change is checked as well


@pytest.mark.parametrize("change, message", [
    ({"a3": -0.01}, "M22 = a3 = -0.01 <= 0"),
    ({"a2": 0.2}, "not positive definite at q2 = 0"),
    ({"a4": -0.03}, "not positive definite at q2 = pi"),
    ({"a4": 0.3}, "not positive definite at q2 = 0"),
    ({"Bv": (-0.1, 0.0)}, "LumpedArm.Bv must be finite and >= 0"),
    ({"w1": 0.0}, "LumpedArm.w1 must be finite and > 0"),
    ({"Bf2": (0.5, 0.0)}, r"LumpedArm.Bf2 must satisfy \|Bf2\| <= Bf1"),
    ({"a1": float("nan")}, "LumpedArm.a1 must be a finite number"),
])  # fmt: skip
def test_lumped_arm_names_the_failed_condition(change, message):
    base = LumpedArm.from_arm(ArmParams())
    error = TypeError if "finite number" in message else ValueError
    with pytest.raises(error, match=message):
        dataclasses.replace(base, **change)


def test_rotor_fields_are_validated():
    with pytest.raises(ValueError, match="ArmParams.Ir must be finite and >= 0"):
        ArmParams(Ir=(-1e-5, 0.0))
    with pytest.raises(ValueError, match="ChainParams.Ir must be >= 0"):
        ChainParams(m=(1.0, 1.0), l=(0.5, 0.5), lc=(0.2, 0.2), I=(0.01, 0.01), Ir=(-1e-4, 0.0))
    with pytest.raises(ValueError, match="link table of an n-link engine"):
        arms.link_table(LumpedArm.from_arm(ArmParams()))
