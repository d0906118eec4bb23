"""ArmParams and Scenario validation, coupling graphs, trajectories, perturbations, presets (the
suite v0 table of docs/scenarios.md) and their realizations, the sensor model and parameter changes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from envs import robosync_v0
from envs.robosync.dynamics import ArmParams
from envs.robosync.episode import InitialState, ParameterChange, Perturbation, RandomTrajectory, Spread, Trajectory
from envs.robosync.scenario import NOMINAL_MODEL, PAPER_ROBOTS, PRESETS, Scenario, coupling_matrix
from envs.robosync.simulator import Simulator
from envs.robosync.suites import SUITES

# --- ArmParams -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "error", "field"),
    [
        ({"m1": -0.6}, ValueError, "m1"),
        ({"m2": 0.0}, ValueError, "m2"),
        ({"I2": -1e-3}, ValueError, "I2"),
        ({"l1": -0.35}, ValueError, "l1"),
        ({"lc1": 0.5}, ValueError, "lc1"),
        ({"lc2": -0.1}, ValueError, "lc2"),
        ({"g": -9.81}, ValueError, "g"),
        ({"Bv": (-0.05, 0.05)}, ValueError, "Bv"),
        ({"Bf1": (0.1, -0.1)}, ValueError, "Bf1"),
        ({"Bf2": (0.2, 0.05)}, ValueError, "Bf2"),
        ({"Bf2": (0.05, -0.2)}, ValueError, "Bf2"),
        ({"w1": (0.0, 20.0)}, ValueError, "w1"),
        ({"w2": (2.0, -2.0)}, ValueError, "w2"),
        ({"Bv": (0.1, 0.1, 0.1)}, ValueError, "Bv"),
        ({"m1": "heavy"}, TypeError, "m1"),
        ({"m1": math.nan}, TypeError, "m1"),
    ],
)
def test_invalid_arm_params_raise_naming_the_field(kwargs, error, field):
    with pytest.raises(error, match=rf"ArmParams\.{field}\b"):
        ArmParams(**kwargs)


def test_arm_params_defaults_are_paper_nominal_and_frozen():
    a = ArmParams()
    assert (a.l1, a.l2, a.lc1, a.lc2, a.I1, a.I2, a.g) == (0.35, 0.3, 0.175, 0.145, 0.0064, 0.004, 9.81)
    assert (a.m1, a.m2) == (0.6, 0.5)
    assert (a.Bv, a.Bf1, a.w1, a.Bf2, a.w2) == ((0.05, 0.05), (0.1, 0.1), (20, 20), (0.05, 0.05), (2, 2))
    assert ArmParams(Bv=0.2).Bv == (0.2, 0.2)  # a scalar means both joints
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.m1 = 1.0
    with pytest.raises(ValueError, match="m2"):
        dataclasses.replace(a, m2=-1.0)  # replace re-validates


def test_paper_robots_and_nominal_model_match_the_docs_table():
    table = [
        (0.60, 0.50, (0.05, 0.05), (0.10, 0.10), (20, 20), (0.05, 0.05), (2, 2)),
        (0.80, 0.40, (0.10, 0.08), (0.10, 0.10), (20, 20), (-0.03, -0.03), (2, 2)),
        (0.50, 0.60, (0.05, 0.05), (0.20, 0.15), (20, 20), (0.05, 0.05), (2, 2)),
        (0.70, 0.55, (0.02, 0.03), (0.10, 0.10), (50, 50), (-0.05, -0.04), (2, 2)),
    ]
    assert [(r.m1, r.m2, r.Bv, r.Bf1, r.w1, r.Bf2, r.w2) for r in PAPER_ROBOTS] == table
    assert all((r.l1, r.l2, r.lc1, r.lc2, r.I1, r.I2) == (0.35, 0.3, 0.175, 0.145, 0.0064, 0.004) for r in PAPER_ROBOTS)
    assert NOMINAL_MODEL == ArmParams(m1=0.65, m2=0.5)


# --- Scenario validation -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "error", "pattern"),
    [
        ({"coupling": np.eye(4)}, ValueError, r"Scenario\.coupling.*zero diagonal"),
        ({"coupling": -coupling_matrix(4, 1.0)}, ValueError, r"Scenario\.coupling.*>= 0"),
        ({"coupling": np.zeros((3, 3))}, ValueError, r"Scenario\.coupling must be \(4, 4\)"),
        ({"coupling": np.zeros(4)}, ValueError, r"Scenario\.coupling"),
        ({"coupling": np.full((4, 4), np.nan)}, ValueError, r"Scenario\.coupling.*finite"),
        ({"coupling": (10.0, "mesh")}, ValueError, r"coupling graph 'mesh'.*complete, ring, chain, star"),
        ({"physics_dt": 3e-4}, ValueError, r"control_dt .* integer multiple of physics_dt"),
        ({"control_dt": 1e-4}, ValueError, r"control_dt .* integer multiple of physics_dt"),
        ({"control_dt": 3.3e-3, "physics_dt": 1e-3}, ValueError, r"control_dt"),
        ({"physics_dt": 0.0}, ValueError, r"Scenario\.physics_dt"),
        ({"duration": -1.0}, ValueError, r"Scenario\.duration"),
        ({"torque_limit": math.inf}, ValueError, r"Scenario\.torque_limit"),
        ({"t_on": -0.1}, ValueError, r"Scenario\.t_on must lie in \[0, duration"),
        ({"t_on": 10.0}, ValueError, r"Scenario\.t_on must lie in \[0, duration"),
        ({"sensor_noise": -1e-4}, ValueError, r"Scenario\.sensor_noise"),
        ({"encoder_resolution": 1}, ValueError, r"Scenario\.encoder_resolution"),
        ({"robots": ArmParams()}, TypeError, r"Scenario\.robots"),
        ({"robots": ()}, TypeError, r"Scenario\.robots"),
        ({"trajectory": lambda t: t}, TypeError, r"Scenario\.trajectory"),
        ({"perturbations": ("step",)}, TypeError, r"Scenario\.perturbations"),
        ({"perturbations": (Perturbation(robots=(4,)),)}, ValueError, r"Perturbation\.robots"),
        (
            {"parameter_changes": (ParameterChange(1.0, "m2", 2.0, robots=(7,)),)},
            ValueError,
            r"ParameterChange\.robots",
        ),
        ({"initial_state": (0, 1)}, TypeError, r"Scenario\.initial_state"),
        ({"nominal": None}, TypeError, r"Scenario\.nominal"),
        ({"spread": (0.5, 2.0)}, TypeError, r"Scenario\.spread"),
    ],
)
def test_invalid_scenario_raises_naming_the_field(overrides, error, pattern):
    nominal = Scenario.preset("nominal")
    with pytest.raises(error, match=pattern):
        dataclasses.replace(nominal, **overrides)
    with pytest.raises(error, match=pattern):
        nominal.with_overrides(**overrides)


def test_unknown_preset_lists_the_valid_presets():
    with pytest.raises(ValueError, match=r"'papr'.*valid presets: " + ", ".join(PRESETS)):
        Scenario.preset("papr")
    with pytest.raises(ValueError, match="valid presets"):
        robosync_v0.parallel_env("papr")


def test_unknown_field_lists_the_valid_fields():
    valid = ", ".join(f.name for f in dataclasses.fields(Scenario))
    with pytest.raises(TypeError, match=rf"unknown Scenario field\(s\) torque_limt; valid fields: {valid}"):
        Scenario.preset("nominal").with_overrides(torque_limt=5.0)
    with pytest.raises(TypeError, match=r"torque_limt.*valid fields: robots, coupling"):
        robosync_v0.parallel_env("nominal", torque_limt=5.0)


def test_other_invalid_parts_name_themselves():
    with pytest.raises(ValueError, match=r"Perturbation\.kind 'ramp'.*step, pulse, sinusoid, random"):
        Perturbation(kind="ramp")
    with pytest.raises(ValueError, match="start < stop"):
        Perturbation(start=2.0, stop=1.0)
    with pytest.raises(ValueError, match="pulse.*finite stop"):
        Perturbation(kind="pulse", start=1.0)
    with pytest.raises(ValueError, match=r"ParameterChange\.field 'mass2' names no arm parameter; valid: m1, m2"):
        ParameterChange(1.0, "mass2", 1.5)
    with pytest.raises(ValueError, match=r"ParameterChange\.field 'm3' is no parameter of these 2-link robots"):
        Scenario.preset("payload").with_overrides(parameter_changes=(ParameterChange(5.0, "m3", 1.5),))
    with pytest.raises(ValueError, match=r"ParameterChange\.factor"):
        ParameterChange(1.0, "m2", 0.0)
    with pytest.raises(ValueError, match=r"unknown coupling graph 'mesh'; valid graphs: complete, ring, chain, star"):
        coupling_matrix(4, 10.0, "mesh")
    with pytest.raises(ValueError, match="coupling gain K"):
        coupling_matrix(4, -1.0)
    with pytest.raises(ValueError, match=r"Trajectory\.frequency"):
        Trajectory(amplitude=((0.1, 0.2), (0.1, 0.2)), frequency=((1.0,), (1.0,)))


def test_replace_makes_a_two_robot_variant():
    a, b = ArmParams(), ArmParams(m1=0.8, m2=0.4)
    two = dataclasses.replace(Scenario.preset("nominal"), robots=(a, b), coupling=np.zeros((2, 2)))
    assert two.n_robots == 2 and two.coupling_array.shape == (2, 2) and not two.coupling_array.any()
    env = robosync_v0.parallel_env(two)
    obs, _ = env.reset(seed=0)
    assert env.agents == ["robot_0", "robot_1"] and obs["robot_1"].shape == (2 * 2 + 6,)
    obs, rewards, *_ = env.step({"robot_0": np.zeros(2), "robot_1": np.ones(2)})
    assert env.state().shape == (2, 4) and set(rewards) == {"robot_0", "robot_1"}
    with pytest.raises(ValueError, match=r"Scenario\.coupling must be \(2, 2\) for 2 robots"):
        dataclasses.replace(Scenario.preset("nominal"), robots=(a, b))  # the 4x4 default no longer fits


# --- coupling graphs -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("graph", "degrees"),
    [
        ("complete", [5, 5, 5, 5, 5, 5]),
        ("ring", [2, 2, 2, 2, 2, 2]),
        ("chain", [1, 2, 2, 2, 2, 1]),
        ("star", [5, 1, 1, 1, 1, 1]),
    ],
)
def test_coupling_matrix_graphs(graph, degrees):
    K = coupling_matrix(6, 2.5, graph)
    assert K.shape == (6, 6)
    np.testing.assert_array_equal(K, K.T)
    np.testing.assert_array_equal(np.diag(K), 0.0)
    assert set(np.unique(K)) <= {0.0, 2.5}
    np.testing.assert_array_equal((K > 0).sum(axis=1), degrees)
    scenario = Scenario(robots=(ArmParams(),) * 6, coupling=(2.5, graph))
    np.testing.assert_array_equal(scenario.coupling_array, K)


def test_coupling_ring_neighbours_and_scalar_means_complete():
    K = coupling_matrix(5, 1.0, "ring")
    assert all(K[i, (i + 1) % 5] == K[i, (i - 1) % 5] == 1.0 for i in range(5))
    np.testing.assert_array_equal(Scenario(coupling=3.0).coupling_array, coupling_matrix(4, 3.0, "complete"))


# --- trajectories and perturbations --------------------------------------------------------------


@pytest.mark.parametrize("which", ["paper", "random"])
def test_trajectory_derivatives_match_finite_differences(which):
    traj = Trajectory.paper() if which == "paper" else RandomTrajectory().sample(np.random.default_rng(3))
    eps = 1e-5
    for t in np.linspace(0.0, 20.0, 17):
        lo, mid, hi = traj(t - eps), traj(t), traj(t + eps)
        assert mid.shape == (3, 2)
        np.testing.assert_allclose((hi[0] - lo[0]) / (2 * eps), mid[1], atol=1e-8)
        np.testing.assert_allclose((hi[1] - lo[1]) / (2 * eps), mid[2], atol=1e-8)
    assert np.ptp([traj(t)[0] for t in np.linspace(0, 20, 50)], axis=0).min() > 0.01  # not constant


def test_paper_trajectory_is_the_documented_formula():
    for t in (0.0, 1.3, 7.7):
        np.testing.assert_allclose(Trajectory.paper()(t)[0], (0.2 + 0.5 * np.sin(0.5 * t), 0.4 * np.cos(0.7 * t)),
                                   atol=1e-15)  # fmt: skip


def test_random_trajectory_stays_in_the_documented_ranges():
    for seed in range(20):
        traj = RandomTrajectory().sample(np.random.default_rng(seed))
        assert np.all(np.abs(traj.offset) <= 0.3)
        assert np.array(traj.amplitude).shape == (2, 2)
        assert np.all((np.array(traj.amplitude) >= 0) & (np.array(traj.amplitude) <= 0.4))
        assert np.all((np.array(traj.frequency) >= 0.2) & (np.array(traj.frequency) <= 1.0))


def _kernel_torque(p: Perturbation, times) -> np.ndarray:
    """The world kernel's perturbation torques ``(len(times), l, 2)`` of a nominal episode with ``p`` alone."""
    from envs.robosync.world import World

    sc = dataclasses.replace(Scenario.preset("nominal"), perturbations=(p,), duration=4.0)
    world = World(sc)
    world.reset_env(0, np.random.default_rng(0))
    return np.array([world.external_torque(0, t) for t in times])


def test_perturbation_shapes_and_windows_as_the_kernel_applies_them():
    amp = (2.0, -1.0)
    step = Perturbation("step", start=1.0, stop=3.0, amplitude=amp)
    pulse = Perturbation("pulse", start=1.0, stop=3.0, amplitude=amp, robots=(1,))
    sine = Perturbation("sinusoid", start=1.0, stop=3.0, amplitude=amp, frequency=0.25)
    rand = Perturbation("random", start=1.0, stop=3.0, amplitude=amp, period=0.5, seed=4)
    for p in (step, pulse, sine, rand):
        np.testing.assert_array_equal(_kernel_torque(p, (0.999, 3.0)), 0.0)  # [start, stop)
    np.testing.assert_array_equal(_kernel_torque(step, (1.0, 2.9)), np.broadcast_to(amp, (2, 4, 2)))
    top = _kernel_torque(pulse, (2.0, 1.5))
    np.testing.assert_allclose(top[0, 1], amp)  # the top of the half sine, on robot 1 only
    np.testing.assert_allclose(top[1, 1], np.array(amp) * np.sin(np.pi / 4))
    assert not top[:, [0, 2, 3]].any()
    np.testing.assert_allclose(
        _kernel_torque(sine, (2.0,))[0], np.broadcast_to(np.array(amp) * np.sin(np.pi / 2), (4, 2))
    )
    levels = _kernel_torque(rand, (1.0, 1.2, 1.5, 2.9))[:, 0]
    np.testing.assert_array_equal(levels[0], levels[1])  # held within a period
    assert not np.array_equal(levels[1], levels[2]) and np.all(np.abs(levels) <= np.abs(amp))
    np.testing.assert_array_equal(levels[2], np.array(amp) * rand._levels[1])  # the seeded table, period 1
    np.testing.assert_array_equal(_kernel_torque(dataclasses.replace(rand), (1.7,))[0, 0], levels[2])  # seeded


# --- presets -------------------------------------------------------------------------------------

PRESET_TABLE = {  # robots, graph, t_on, duration, torque_limit, random robots, random trajectory
    "paper": (4, "complete", 5.0, 20.0, 25.0, False, False),
    "nominal": (4, "complete", 0.0, 10.0, 25.0, False, False),
    "heterogeneous": (4, "complete", 0.0, 10.0, 25.0, True, True),
    "disturbance": (4, "complete", 0.0, 10.0, 25.0, True, True),
    "noisy": (4, "complete", 0.0, 10.0, 25.0, True, True),
    "payload": (4, "complete", 0.0, 10.0, 25.0, True, True),
    "ring16": (16, "ring", 0.0, 10.0, 25.0, True, True),
    "saturated": (4, "complete", 0.0, 10.0, 5.0, True, True),
}


def test_presets_are_suite_v0_then_v1s():
    assert list(PRESETS) == [*PRESET_TABLE, "nominal3", "ring3link", "delayed", "latency16", "bursty", "switching16"]
    assert list(SUITES["v0"].names) == list(PRESET_TABLE)


@pytest.mark.parametrize("name", list(PRESET_TABLE))
def test_preset_matches_the_docs_table(name):
    n, graph, t_on, duration, limit, random_robots, random_traj = PRESET_TABLE[name]
    s = Scenario.preset(name)
    assert s.name == name and s.n_robots == n
    np.testing.assert_array_equal(s.coupling_array, coupling_matrix(n, 10.0, graph))
    assert (s.t_on, s.duration, s.torque_limit, s.physics_dt, s.control_dt) == (t_on, duration, limit, 2.5e-4, 1e-3)
    assert (s.spread is not None) == random_robots and isinstance(s.trajectory, RandomTrajectory) == random_traj
    assert s.initial_state == InitialState(-1.0, 1.0, -1.0, 1.0) and s.nominal == NOMINAL_MODEL
    if random_robots:
        assert s.spread == Spread(mass=(0.6, 1.4), friction=(0.5, 2.0))
    if not random_traj:
        assert s.trajectory == Trajectory.paper()


def test_preset_specific_parts():
    paper = Scenario.preset("paper")
    assert paper.robots == PAPER_ROBOTS
    assert paper.perturbations == (Perturbation("step", start=10.0, stop=15.0, amplitude=(10.0, 10.0)),)
    assert Scenario.preset("nominal").robots == (ArmParams(),) * 4
    noisy = Scenario.preset("noisy")
    assert (noisy.sensor_noise, noisy.encoder_resolution) == (1e-4, 2**14)
    assert Scenario.preset("payload").parameter_changes == (ParameterChange(5.0, "m2", 1.5),)
    for name, kinds, amp in (("disturbance", {"step", "pulse", "sinusoid"}, 10.0), ("saturated", {"step"}, 3.0)):
        seen = set()
        for seed in range(5):
            perts = Scenario.preset(name).realize(np.random.default_rng(seed)).perturbations
            assert perts and all(np.all(np.abs(p.amplitude) <= amp) for p in perts)
            seen |= {p.kind for p in perts}
        assert seen == kinds, name


@pytest.mark.parametrize("name", list(PRESET_TABLE))
def test_realization_is_deterministic_per_seed_and_varies_across_seeds(name):
    s = Scenario.preset(name)
    a, b, c = (s.realize(np.random.default_rng(seed)) for seed in (11, 11, 12))
    assert a.robots == b.robots and a.trajectory == b.trajectory and a.perturbations == b.perturbations
    np.testing.assert_array_equal(a.q0, b.q0)
    np.testing.assert_array_equal(a.dq0, b.dq0)
    assert a.q0.shape == a.dq0.shape == (s.n_robots, 2)
    assert np.all(np.abs(a.q0) <= 1) and np.all(np.abs(a.dq0) <= 1)
    assert not np.array_equal(a.q0, c.q0) and not np.array_equal(a.dq0, c.dq0)
    _, _, _, _, _, random_robots, random_traj = PRESET_TABLE[name]
    assert (a.robots != c.robots) == random_robots
    assert (a.trajectory != c.trajectory) == random_traj
    if s.perturbations and name != "paper":
        assert a.perturbations != c.perturbations


def test_spread_stays_in_the_documented_ranges():
    base = ArmParams()
    for seed in range(10):
        for r in Scenario.preset("heterogeneous").realize(np.random.default_rng(seed)).robots:
            mass, friction = r.m1 / base.m1, r.Bv[0] / base.Bv[0]
            assert 0.6 <= mass <= 1.4 and 0.5 <= friction <= 2.0
            assert r.m2 / base.m2 == pytest.approx(mass) and r.Bf1[1] / base.Bf1[1] == pytest.approx(friction)


# --- sensing and parameter changes (the simulator's share of the scenario) -----------------------


def test_noisy_preset_quantizes_and_perturbs_the_measurement():
    sim = Simulator(Scenario.preset("noisy").with_overrides(duration=0.05))
    sim.reset(np.random.default_rng(0))
    resolution = 2 * np.pi / 2**14
    errors = []
    for _ in range(20):
        sim.step(np.zeros((4, 2)))
        counts = sim.measured / resolution
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
        errors.append(sim.measured - sim.x[:, :2])
    errors = np.array(errors)
    assert np.all(np.abs(errors) <= 6e-4 + resolution / 2)
    assert np.any(errors != 0)


def test_payload_change_scales_m2_at_its_time():
    scenario = Scenario.preset("nominal").with_overrides(
        duration=0.05, parameter_changes=(ParameterChange(0.01, "m2", 1.5, robots=(2,)),)
    )
    sim, twin = Simulator(scenario), Simulator(scenario.with_overrides(parameter_changes=()))
    for s in (sim, twin):
        s.reset(np.random.default_rng(0))
    for k in range(20):
        sim.step(np.ones((4, 2)))
        twin.step(np.ones((4, 2)))
        if k < 10:
            assert sim.x.tobytes() == twin.x.tobytes()
    assert sim.robots[2].m2 == pytest.approx(0.75) and sim.robots[1].m2 == 0.5
    assert not np.array_equal(sim.x[2], twin.x[2])
    np.testing.assert_array_equal(np.delete(sim.x, 2, axis=0), np.delete(twin.x, 2, axis=0))


# --- changing the number of robots ---------------------------------------------------------------


def test_n_robots_override_draws_more_robots_the_preset_way():
    env = robosync_v0.parallel_env("heterogeneous", n_robots=8, duration=0.01)
    obs, _ = env.reset(seed=3)
    assert env.agents == [f"robot_{i}" for i in range(8)] and obs["robot_7"].shape == (2 * 8 + 6,)
    np.testing.assert_array_equal(env.scenario.coupling_array, coupling_matrix(8, 10.0, "complete"))
    robots = env.scenario.realize(np.random.default_rng(3)).robots
    assert len(set(robots)) == 8  # the spread draws every robot, as for the preset's four
    assert all(0.6 <= r.m1 / ArmParams().m1 <= 1.4 for r in robots)
    assert env.state().shape == (8, 4)


def test_n_robots_keeps_the_graph_and_the_gain():
    for name, n, graph in (("ring16", 5, "ring"), ("ring16", 40, "ring"), ("nominal", 2, "complete")):
        s = Scenario.preset(name).with_overrides(n_robots=n)
        np.testing.assert_array_equal(s.coupling_array, coupling_matrix(n, 10.0, graph))
    star = Scenario(coupling=(2.0, "star")).resized(6)
    np.testing.assert_array_equal(star.coupling_array, coupling_matrix(6, 2.0, "star"))
    assert Scenario.preset("nominal").with_overrides(n_robots=3, coupling=(1.0, "chain")).coupling[0] == (0.0, 1.0, 0.0)


def test_n_robots_of_paper_repeats_its_four_robots_in_order():
    s = Scenario.preset("paper").with_overrides(n_robots=6, duration=8.0)
    assert s.robots == PAPER_ROBOTS + PAPER_ROBOTS[:2] and s.duration == 8.0
    assert s.perturbations == Scenario.preset("paper").perturbations  # robots=None: all six
    assert Scenario.preset("paper").resized(2).robots == PAPER_ROBOTS[:2]


def test_same_n_robots_changes_nothing():
    for name in PRESETS:
        s = Scenario.preset(name)
        assert s.with_overrides(n_robots=s.n_robots) == s
        a, b = (x.realize(np.random.default_rng(5)) for x in (s, s.resized(s.n_robots)))
        np.testing.assert_array_equal(a.q0, b.q0)
        assert a.robots == b.robots


def test_bad_n_robots_and_robot_indices_are_named():
    for bad in (0, -3, 2.5, True, "8"):
        with pytest.raises(ValueError, match=rf"n_robots must be an integer >= 1, got {bad!r}"):
            robosync_v0.parallel_env("nominal", n_robots=bad)
    with pytest.raises(ValueError, match=r"coupling_matrix: n_robots must be an integer >= 1, got -1"):
        coupling_matrix(-1, 10.0)
    named = Scenario.preset("nominal").with_overrides(perturbations=(Perturbation(robots=(3,)),))
    with pytest.raises(ValueError, match=r"n_robots=2: Perturbation\.robots \(3,\) out of range.*along with n_robots"):
        named.with_overrides(n_robots=2)
    assert named.with_overrides(n_robots=2, perturbations=()).n_robots == 2
    assert named.with_overrides(n_robots=8).perturbations == named.perturbations
    custom = coupling_matrix(4, 1.0)
    custom[0, 1] = custom[1, 0] = 2.0
    with pytest.raises(ValueError, match=r"coupling is no named graph.*pass coupling=\(K, graph\)"):
        Scenario(coupling=custom).resized(5)
