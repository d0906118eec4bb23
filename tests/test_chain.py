"""The planar n-link arm (``envs.robosync.chain``): the 2-link case against the suite-v0 kernel,
invariants (symmetry, gravity as the gradient of the potential, power balance, energy conserved
by RK4), RK4 against a tight-tolerance scipy integration, and M, C dq + g, g and the forward
dynamics against pinocchio, an independent implementation."""

from __future__ import annotations

import dataclasses
import functools
import pathlib
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_docs import DOCS, table
from test_dynamics import frictionless, random_robots, random_states

from envs.robosync import arms, chain, dynamics
from envs.robosync.chain import ChainParams, link_table
from envs.robosync.dynamics import ArmParams, param_table

EXACT = {"rtol": 1e-12, "atol": 1e-12}


def random_chains(rng, count, n):
    """Valid, widely varied n-link arms (Stribeck drops included)."""
    arms = []
    for _ in range(count):
        length, bf1 = rng.uniform(0.1, 0.5, n), rng.uniform(0.0, 0.3, n)
        arms.append(ChainParams(
            m=rng.uniform(0.1, 2.0, n), l=length, lc=rng.uniform(0.1, 0.9, n) * length, I=rng.uniform(5e-4, 1e-2, n),
            g=rng.uniform(0.0, 10.0), Bv=rng.uniform(0.0, 0.2, n), Bf1=bf1, w1=rng.uniform(5.0, 60.0, n),
            Bf2=rng.uniform(-1.0, 1.0, n) * bf1, w2=rng.uniform(0.5, 5.0, n),
        ))  # fmt: skip
    return arms


def chain_states(rng, count, n, q=np.pi, dq=5.0):
    return np.concatenate([rng.uniform(-q, q, (count, n)), rng.uniform(-dq, dq, (count, n))], axis=1)


def friction(dq, arms):
    """Eq. (2) per joint, from the parameters (not the kernel's table)."""
    f = lambda name: np.array([getattr(a, name) for a in arms])  # noqa: E731
    return f("Bv") * dq + f("Bf1") * np.tanh(f("w1") * dq) + f("Bf2") * np.tanh(f("w2") * dq)


def without_friction(arms):
    return [dataclasses.replace(a, Bv=0.0, Bf1=0.0, Bf2=0.0) for a in arms]


# --- the parameters --------------------------------------------------------------------------------


def test_presets_the_paper_arm_and_one_entry_per_arm():
    assert ChainParams.preset("arm2") == ChainParams.from_arm(ArmParams())
    assert [ChainParams.preset(name).n_links for name in chain.PRESETS] == [2, 3, 4]
    arm4 = ChainParams.preset("arm4")
    assert arm4.m[:3] == ChainParams.preset("arm3").m and arm4.Bf1 == (ArmParams().Bf1[0],) * 4
    table = arm4.table()
    assert table.shape == (4, chain.LINK_COLS)
    np.testing.assert_array_equal(table[:, chain.INERTIA], arm4.I)
    np.testing.assert_array_equal(table[:, chain.GRAV], [arm4.g] * 4)
    with pytest.raises(ValueError, match=r"unknown arm preset 'arm9'; valid presets: arm2, arm3, arm4"):
        ChainParams.preset("arm9")


def test_preset_table_in_the_docs_is_the_presets():
    rows = table(DOCS / "robots.md", "| preset | links | m [kg] |")
    assert [r[0] for r in rows] == list(chain.PRESETS)
    for name, links, *columns in rows:
        arm = ChainParams.preset(name)
        assert int(links) == arm.n_links
        for field, cell in zip(chain.LINK_FIELDS, columns):
            assert tuple(float(v) for v in cell.split(",")) == getattr(arm, field), (name, field)


@pytest.mark.parametrize(
    "change, pattern",
    [
        ({"m": ()}, r"ChainParams\.m must be a non-empty sequence"),
        ({"l": (0.3, 0.3)}, r"ChainParams\.l must have one entry per link \(3, as m\)"),
        ({"I": (0.01, -0.01, 0.01)}, r"ChainParams\.I must be > 0"),
        ({"lc": (0.2, 0.4, 0.1)}, r"ChainParams\.lc must lie in \[0, l\]"),
        ({"Bv": (0.1, 0.1)}, r"ChainParams\.Bv must be a number or a sequence of 3"),
        ({"Bf1": -0.1}, r"ChainParams\.Bf1 must be >= 0"),
        ({"Bf2": 0.5}, r"ChainParams\.Bf2 must satisfy \|Bf2\| <= Bf1"),
        ({"w2": (1.0, 0.0, 1.0)}, r"ChainParams\.w2 must be > 0"),
        ({"g": -9.81}, r"ChainParams\.g must be a finite number >= 0"),
        ({"m": (1.0, np.nan, 1.0)}, r"ChainParams\.m must be finite"),
    ],
)
def test_invalid_chain_params_name_the_field(change, pattern):
    with pytest.raises(ValueError, match=pattern):
        dataclasses.replace(ChainParams.preset("arm3"), **change)


def test_scaled_scales_masses_inertias_and_friction_levels():
    arm = ChainParams.preset("arm3")
    s = arm.scaled(mass=2.0, friction=0.5)
    assert s.m == tuple(2 * m for m in arm.m) and s.I == tuple(2 * i for i in arm.I) and s.l == arm.l
    assert s.Bf1 == tuple(0.5 * b for b in arm.Bf1) and s.w1 == arm.w1
    assert ChainParams.from_arm(ArmParams().scaled(2.0, 0.5)) == ChainParams.from_arm(ArmParams()).scaled(2.0, 0.5)


def test_one_module_tells_the_two_arm_kinds_apart():
    """The 2-link/n-link fork has one home (``envs.robosync.arms``): its tables are the arms' own rows and
    link tables, bit for bit; the ``arm2`` preset is the paper's arm without a fork of its own; and no
    other module of the package asks which kind an arm is (a second copy of the fork fails here)."""
    robots = random_robots(np.random.default_rng(3), 4)
    chains = [ChainParams.from_arm(r) for r in robots]
    assert arms.kernel_tables(robots)[0].tobytes() == param_table(robots).tobytes()
    assert arms.kernel_tables(chains)[0].tobytes() == link_table(chains).tobytes()
    P, links, is_chain = arms.nominal_arrays(robots[0])
    assert (P.tobytes(), links.shape, is_chain) == (robots[0].row().tobytes(), (1, 1), False)
    P, links, is_chain = arms.nominal_arrays(chains[0])
    assert (P.shape, links.tobytes(), is_chain) == ((dynamics.N_PARAMS,), chains[0].table().tobytes(), True)
    assert arms.nominal_tables(robots[0], 3)[0].tobytes() == np.tile(robots[0].row(), (3, 1)).T.tobytes()
    assert arms.parameter_names(robots[0]) == arms.ARM_FIELDS and "m2" in arms.parameter_names(chains[0])
    assert ChainParams.preset("arm2") == ChainParams.from_arm(ArmParams())
    with pytest.raises(TypeError, match="one kind"):
        arms.kernel_tables([robots[0], chains[0]])
    root = pathlib.Path(arms.__file__).parents[2]
    fork = re.compile(r"isinstance\([^)]*\b(ArmParams|ChainParams)\b")
    forks = [str(f.relative_to(root)) for pkg in ("envs", "agents", "baselines") for f in (root / pkg).rglob("*.py")
             if f.name != "arms.py" and fork.search(f.read_text())]  # fmt: skip
    assert forks == []


# --- the 2-link case through the generic path ------------------------------------------------------


def test_two_links_through_the_generic_path_are_the_v0_kernel():
    rng = np.random.default_rng(10)
    robots = random_robots(rng, 64)
    x, u = random_states(rng, 64), rng.uniform(-10, 10, (64, 2))
    P, T = link_table([ChainParams.from_arm(r) for r in robots]), param_table(robots).T
    q, dq = x[:, :2], x[:, 2:]
    m11, m12, m22 = dynamics.mass_matrix(q[:, 1], T)
    np.testing.assert_allclose(chain.mass_matrix(q, P), np.stack([np.c_[m11, m12], np.c_[m12, m22]], 1), **EXACT)
    np.testing.assert_allclose(chain.bias_torque(q, dq, P), np.c_[dynamics.bias_torque(*x.T, T)], **EXACT)
    ddq = np.c_[dynamics.acceleration(*x.T, u[:, 0], u[:, 1], T)]
    assert np.max(np.abs(ddq)) > 100  # light, fast arms: a relative check of large accelerations too
    np.testing.assert_allclose(chain.acceleration(q, dq, u, P), ddq, **EXACT)
    np.testing.assert_allclose(chain.energy(x, P), dynamics.energy(x, param_table(robots)), **EXACT)


def test_two_link_rk4_is_rk4_robot():
    rng = np.random.default_rng(11)
    robots = random_robots(rng, 16)
    x, u = random_states(rng, 16, dq=2.0), rng.uniform(-3, 3, (16, 2))
    v0, generic = x.copy(), x.copy()
    dynamics.rk4_advance(v0, u, param_table(robots), 2.5e-4, 40)
    chain.rk4_chain_advance(generic, u, link_table([ChainParams.from_arm(r) for r in robots]), 2.5e-4, 40)
    assert np.max(np.abs(v0 - x)) > 1e-3
    np.testing.assert_allclose(generic, v0, **EXACT)


# --- invariants ------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 4])
def test_mass_matrix_is_symmetric_positive_definite(n):
    rng = np.random.default_rng(n)
    P = link_table(random_chains(rng, 32, n))
    M = chain.mass_matrix(rng.uniform(-np.pi, np.pi, (32, n)), P)
    np.testing.assert_array_equal(M, np.swapaxes(M, 1, 2))
    assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.parametrize("n", [3, 4])
def test_gravity_is_the_gradient_of_the_potential_energy(n):
    rng = np.random.default_rng(20 + n)
    P = link_table(random_chains(rng, 8, n))
    q, eps = rng.uniform(-np.pi, np.pi, (8, n)), 1e-6
    grad = np.stack([(chain.potential_energy(q + eps * e, P) - chain.potential_energy(q - eps * e, P)) / (2 * eps)
                     for e in np.eye(n)], axis=1)  # fmt: skip
    np.testing.assert_allclose(grad, chain.gravity_torque(q, P), rtol=1e-7, atol=1e-8)
    assert np.all(chain.energy(np.zeros((8, 2 * n)), P) == 0.0)


@pytest.mark.parametrize("n", [3, 4])
def test_power_balance_along_the_flow(n):
    """dE/dt = dq . (u - p(dq)): checks C dq against M (dM/dt - 2C is skew) and the friction sign."""
    rng = np.random.default_rng(30 + n)
    arms = random_chains(rng, 16, n)
    P, x, u = link_table(arms), chain_states(rng, 16, n), rng.uniform(-5, 5, (16, n))
    f, eps = chain.state_derivative(x, u, P), 1e-6
    dE = (chain.energy(x + eps * f, P) - chain.energy(x - eps * f, P)) / (2 * eps)
    power = np.sum(x[:, n:] * (u - friction(x[:, n:], arms)), axis=1)
    np.testing.assert_allclose(dE, power, rtol=1e-5, atol=1e-6)


def test_three_links_conserve_energy_without_friction_or_torque():
    """As ``test_dynamics.test_energy_conserved_without_friction_or_torque``: 3 s in 10 ms chunks of
    RK4 at 0.25 ms, relative drift below 1e-8."""
    rng = np.random.default_rng(5)
    arms = without_friction([ChainParams.preset("arm3")] * 2 + random_chains(rng, 2, 3))
    P = link_table(arms)
    x = chain_states(rng, 4, 3, q=2.0, dq=3.0)
    E0, u = chain.energy(x, P), np.zeros((4, 3))
    drift = 0.0
    for _ in range(300):
        chain.rk4_chain_advance(x, u, P, 2.5e-4, 40)
        drift = max(drift, np.max(np.abs(chain.energy(x, P) - E0) / E0))
    print(f"3-link energy drift over 3 s: {drift:.2e}")
    assert drift < 1e-8
    assert np.max(np.abs(x[:, 3:])) > 1.0  # the arms really moved


def test_rows_of_a_batch_are_independent_and_substeps_compose():
    rng = np.random.default_rng(12)
    P, x0, u = link_table(random_chains(rng, 5, 3)), chain_states(rng, 5, 3, dq=2.0), rng.uniform(-3, 3, (5, 3))
    batch = x0.copy()
    chain.rk4_chain_advance(batch, u, P, 2.5e-4, 8)
    for i in range(5):
        one = x0[i].copy()
        chain.rk4_chain(one, u[i], P[i], 2.5e-4, 8)
        assert one.tobytes() == batch[i].tobytes()
    stepwise = x0.copy()
    for _ in range(8):
        chain.rk4_chain_advance(stepwise, u, P, 2.5e-4, 1)
    assert stepwise.tobytes() == batch.tobytes() and not np.array_equal(batch, x0)


# --- RK4 against scipy -----------------------------------------------------------------------------


RK4_CASES = [
    # arm, friction kept, torque amplitude [N m], RK4 step [s], bound on |q error| after 1 s [rad]
    ("arm3", "none", 0.0, 2.5e-4, 1e-6),  # the case: no friction, no torque
    ("arm4", "none", 0.0, 2.5e-4, 1e-6),
    ("arm3", "viscous", 0.5, 2.5e-4, 1e-6),  # Bv and random held torques
    ("arm4", "viscous", 0.5, 2.5e-4, 1e-6),
    ("arm3", "eq2", 0.5, 2.5e-4, 1e-5),  # the whole of eq. 2: tanh(20 dq) on a light outer link is stiff
    ("arm3", "eq2", 0.5, 1.25e-4, 1e-7),
]


@functools.cache
def tight_run(name: str, kept: str, amplitude: float) -> tuple:
    """Three arms ``name`` (friction ``kept``) from random states under torques U(-amplitude, amplitude)
    held 1 ms for 1 s: the link table, the initial states, the torques and DOP853's final states (rtol =
    atol = 1e-12, one solve per hold). Cached: the two step sizes of a case share the costly solve."""
    rng = np.random.default_rng(13)
    arm = ChainParams.preset(name)
    arm = {"none": without_friction([arm])[0], "viscous": dataclasses.replace(arm, Bf1=0.0, Bf2=0.0), "eq2": arm}[kept]
    n, P = arm.n_links, link_table([arm] * 3)
    x0 = chain_states(rng, 3, n, q=1.0, dq=1.0)
    torques = rng.uniform(-amplitude, amplitude, (1000, 3, n))
    y = x0.ravel().copy()
    for u in torques:
        sol = solve_ivp(lambda t, y, u=u: chain.state_derivative(y.reshape(3, 2 * n), u, P).ravel(), (0.0, 1e-3), y,
                        method="DOP853", rtol=1e-12, atol=1e-12)  # fmt: skip
        assert sol.success, sol.message
        y = sol.y[:, -1]
    return P, x0, torques, y.reshape(3, 2 * n)


@pytest.mark.parametrize("name, kept, amplitude, h, bound", RK4_CASES)
def test_rk4_against_a_tight_integration_after_1_s(name, kept, amplitude, h, bound):
    """RK4 against DOP853 (rtol = atol = 1e-12, one solve per 1 ms torque hold) of the same
    equations, three arms from random states, torques U(-amplitude, amplitude) held 1 ms. The
    Coulomb term is what costs accuracy: its time constant ``(I + m lc^2) / (Bf1 w1)`` is 3 ms on
    arm3's last joint (7 ms on the paper arm's second), so the default arm's friction there needs
    a finer step than the world's 0.25 ms for 1e-6 rad."""
    P, x0, torques, y = tight_run(name, kept, amplitude)
    n, x = x0.shape[1] // 2, x0.copy()
    for u in torques:
        chain.rk4_chain_advance(x, u, P, h, round(1e-3 / h))
    error = np.max(np.abs(x[:, :n] - y[:, :n]))
    print(f"{name}, friction {kept}, h = {h * 1e3} ms: RK4 vs DOP853 after 1 s, max |q error| {error:.2e} rad")
    assert error < bound
    assert np.max(np.abs(x[:, :n] - x0[:, :n])) > 0.1  # it moved


# --- against pinocchio -----------------------------------------------------------------------------


def pinocchio_model(arm: ChainParams):
    """The same chain in pinocchio: revolute joints about z (the plane normal), link k along its
    frame's -y (hanging down at q = 0), the next joint at -l_k y, gravity -g y."""
    pin = pytest.importorskip("pinocchio", reason="pinocchio is not installed (pip install pin)")
    model = pin.Model()
    parent, placement = 0, pin.SE3.Identity()
    for k in range(arm.n_links):
        joint = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{k + 1}")
        body = pin.Inertia(arm.m[k], np.array([0.0, -arm.lc[k], 0.0]), np.eye(3) * arm.I[k])  # I about the com
        model.appendBodyToJoint(joint, body, pin.SE3.Identity())
        parent, placement = joint, pin.SE3(np.eye(3), np.array([0.0, -arm.l[k], 0.0]))
    model.gravity = pin.Motion(np.array([0.0, -arm.g, 0.0]), np.zeros(3))
    return pin, model


@pytest.mark.parametrize("n", [2, 3, 4])
def test_agrees_with_pinocchio(n):
    """M (crba), C dq + g (rnea with zero ddq), g (computeGeneralizedGravity) and the forward
    dynamics (aba, under u - p(dq): pinocchio has no eq. 2 friction) to 1e-12."""
    rng = np.random.default_rng(40 + n)
    arms = [ChainParams.preset(f"arm{n}")] + random_chains(rng, 4, n)
    worst = dict.fromkeys(("M", "C dq + g", "g", "ddq"), 0.0)
    for arm in arms:
        pin, model = pinocchio_model(arm)
        data = model.createData()
        P = link_table([arm] * 8)
        x, u = chain_states(rng, 8, n), rng.uniform(-5, 5, (8, n))
        q, dq = x[:, :n], x[:, n:]
        ours = {"M": chain.mass_matrix(q, P), "C dq + g": chain.inverse_dynamics(q, dq, np.zeros_like(q), P),
                "g": chain.gravity_torque(q, P), "ddq": chain.acceleration(q, dq, u, P)}  # fmt: skip
        theirs = {k: [] for k in ours}
        for i in range(8):
            M = pin.crba(model, data, q[i])  # the upper triangle
            theirs["M"].append(np.triu(M) + np.triu(M, 1).T)
            theirs["C dq + g"].append(pin.rnea(model, data, q[i], dq[i], np.zeros(n)))
            theirs["g"].append(pin.computeGeneralizedGravity(model, data, q[i]))
            theirs["ddq"].append(pin.aba(model, data, q[i], dq[i], u[i] - friction(dq[i : i + 1], [arm])[0]))
        for k in ours:
            np.testing.assert_allclose(ours[k], np.array(theirs[k]), err_msg=k, **EXACT)
            worst[k] = max(worst[k], float(np.max(np.abs(ours[k] - theirs[k]) / np.maximum(1.0, np.abs(theirs[k])))))
    print(f"n = {n}: largest difference to pinocchio (relative above 1): {worst}")


def test_two_link_friction_is_eq_2():
    rng = np.random.default_rng(14)
    robots = frictionless(random_robots(rng, 4)) + random_robots(rng, 4)
    arms = [ChainParams.from_arm(r) for r in robots]
    x = random_states(rng, 8)
    p = chain.bias_torque(x[:, :2], x[:, 2:], link_table(arms)) - chain.inverse_dynamics(
        x[:, :2], x[:, 2:], np.zeros((8, 2)), link_table(arms)
    )
    np.testing.assert_allclose(p, friction(x[:, 2:], arms), **EXACT)
    assert np.all(p[:4] == 0.0) and np.all(p[4:] != 0.0)
