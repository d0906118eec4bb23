"""Arms of any number of joints in the world, the envs, the controllers and suite v1."""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from agents import classical, reference
from baselines.protocol.policies import load_policy
from baselines.protocol.rollout import batched_rollouts, rollout
from envs import robosync_v0
from envs.robosync.chain import ChainParams, energy, link_table, rk4_chain, rk4_chain3
from envs.robosync.render import link_points
from envs.robosync.scenario import ParameterChange, Perturbation, Scenario
from envs.robosync.suites import SUITES
from envs.robosync.world import World


def as_chain(scenario: Scenario) -> Scenario:
    """The same scenario with its 2-link robots and nominal model given as ChainParams: the generic path."""
    return scenario.with_overrides(robots=tuple(ChainParams.from_arm(r) for r in scenario.robots),
                                   nominal=ChainParams.from_arm(scenario.nominal))  # fmt: skip


@pytest.mark.parametrize("name", ["heterogeneous", "payload", "disturbance"])
def test_the_generic_path_of_2_link_arms_is_the_v0_kernel_to_1e12(name):
    """The reference controller's closed loop over the v0 kernel and over the chain kernel (plant and
    nominal model as ChainParams) from the same seeds: positions and torques agree to 1e-12."""
    v0 = Scenario.preset(name).with_overrides(duration=0.6)
    records = {}
    for label, sc in (("v0", v0), ("chain", as_chain(v0))):
        env = robosync_v0.parallel_env(sc)
        records[label] = [rollout(env, reference.make(env), seed) for seed in (0, 1)]
    assert World(as_chain(v0)).chain and not World(v0).chain
    for a, b in zip(records["v0"], records["chain"]):
        assert np.max(np.abs(a.q - b.q)) < 1e-12
        assert np.max(np.abs(a.applied - b.applied)) < 1e-12 * 25  # N m: the same relative precision


def test_a_parameter_change_on_a_3_link_arm_scales_that_link():
    sc = Scenario.preset("nominal3").with_overrides(parameter_changes=(ParameterChange(0.002, "m3", 2.0),),
                                                    duration=0.01)  # fmt: skip
    env = robosync_v0.parallel_env(sc)
    env.reset(seed=0)
    sim = env.task.sim
    before = sim.table.copy()
    for _ in range(3):
        env.step({a: np.zeros(3, np.float32) for a in env.agents})
    after = sim.table
    np.testing.assert_array_equal(after[:, 2, 0], 2.0 * before[:, 2, 0])  # link 3's mass, column "m"
    np.testing.assert_array_equal(after[:, :2], before[:, :2])


def test_the_world_steps_a_3_link_arm_with_rk4_chain_and_conserves_its_energy():
    """Without friction or torque the world's plant is ``rk4_chain`` (same bits) and conserves energy."""
    arm = dataclasses.replace(ChainParams.preset("arm3"), Bv=0.0, Bf1=0.0, Bf2=0.0)
    sc = Scenario.preset("nominal3").with_overrides(robots=(arm,) * 2, coupling=0.0, nominal=arm, duration=1.0)
    world = World(sc)
    world.reset_env(0, np.random.default_rng(0), q0=[[0.5, -0.3, 1.0], [2.0, 0.1, -0.5]], dq0=np.zeros((2, 3)))
    x = world.x[0].copy()
    P = link_table([arm, arm])
    e0 = energy(x, P)
    for _ in range(1000):
        world.step(np.zeros((1, 2, 3)))
        for r in range(2):
            rk4_chain(x[r], np.zeros(3), P[r], sc.physics_dt, sc.substeps)
    np.testing.assert_array_equal(world.x[0], x)
    assert np.max(np.abs(energy(x, P) - e0) / e0) < 1e-8


def test_the_unrolled_3_link_kernel_is_the_generic_one_bit_for_bit():
    """``rk4_chain3`` (what the world steps 3-link arms with) against ``rk4_chain`` over random arms,
    states and torques, friction on: the same bits after 50 control periods."""
    rng = np.random.default_rng(1)
    for _ in range(40):
        arm = ChainParams.preset("arm3").scaled(mass=rng.uniform(0.6, 1.4), friction=rng.uniform(0.5, 2.0))
        P, u = arm.table(), rng.uniform(-5, 5, 3)
        a = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(-5, 5, 3)])
        b = a.copy()
        for _ in range(50):
            rk4_chain(a, u, P, 2.5e-4, 4)
            rk4_chain3(b, *u, P, 2.5e-4, 4)
        np.testing.assert_array_equal(a, b)


def test_a_3_link_scenario_runs_through_the_pettingzoo_env():
    env = robosync_v0.parallel_env("nominal3", duration=0.05)
    parallel_api_test(env, num_cycles=20)
    obs, _ = env.reset(seed=0)
    assert env.action_space("robot_0").shape == (3,)
    assert obs["robot_0"].shape == (3 * (4 + 3),)  # n (l + 3)
    assert env.state().shape == (4, 6)
    with pytest.raises(ValueError, match=r"action of robot_1 must have shape \(3,\)"):
        env.step({a: np.zeros(2 if a == "robot_1" else 3, np.float32) for a in env.agents})


def test_a_3_link_scenario_runs_through_the_gymnasium_env():
    env = gymnasium.make("envs:RoboSync-v0", scenario="ring3link", duration=0.02)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3 * (8 + 3),) and env.action_space.shape == (24,)
    with pytest.raises(ValueError, match=r"shape \(24,\) \(3 joint torques per robot"):
        env.step(np.zeros(16, np.float32))


def test_the_reference_controller_tracks_and_synchronizes_3_link_arms():
    """On nominal3 the observer-based controller brings every joint of four 3-link arms to y_d and
    together: over [2.5, 3] s, tracking below 0.01 rad and synchronization below 0.002 rad (joint 3, the
    lightest, settles last: 0.013 rad off at 2 s on this seed)."""
    env = robosync_v0.parallel_env("nominal3", duration=3.0)
    policy = reference.make(env)
    r = rollout(env, policy, seed=1000)
    assert not r.diverged
    late = r.t >= 2.5
    assert np.max(np.abs(r.q[late] - r.y_d[late][:, None])) < 0.01
    assert np.max(np.abs(r.q[late] - r.q[late].mean(axis=1, keepdims=True))) < 0.002
    assert policy.estimate.shape == (3, 4, 3)


@pytest.mark.parametrize("policy", ["reference", "pd", "zero", "tuned"])
def test_batched_3_link_episodes_are_the_per_step_ones_bit_for_bit(policy):
    sc = SUITES["v1"].scenario("ring3link", duration=0.3)
    factory = load_policy(policy)
    env = robosync_v0.parallel_env(sc)
    per_step = [rollout(env, factory(env), seed) for seed in (3, 4)]
    if getattr(factory, "batched", False):
        batch = factory(env).batched(2)
        for a, b in zip(per_step, batched_rollouts(sc, batch, (3, 4))):
            np.testing.assert_array_equal(a.q, b.q)
            np.testing.assert_array_equal(a.applied, b.applied)
    assert all(np.all(np.isfinite(r.q)) for r in per_step)


def test_the_oracle_cancels_a_perturbation_on_3_link_arms():
    """The privileged computed torque with the true chain model: the arms track a 3-joint target under a
    step on every joint to within 0.05 rad once the initial error has decayed (Kp = 400)."""
    sc = Scenario.preset("nominal3").with_overrides(
        duration=1.5, perturbations=(Perturbation("step", start=0.5, stop=1.5, amplitude=(2.0, 2.0, 1.0)),)
    )
    env = robosync_v0.parallel_env(sc)
    r = rollout(env, classical.make_oracle(env), seed=0)
    late = r.t >= 1.0
    assert not r.diverged and np.max(np.abs(r.q[late] - r.y_d[late][:, None])) < 0.05


def test_the_renderer_draws_every_link():
    q = np.array([[0.0, 0.0, 0.0], [np.pi / 2, 0.0, -np.pi / 2]])
    pts = link_points(q, np.array([[0.35, 0.3, 0.25]] * 2))
    assert pts.shape == (2, 4, 2)
    np.testing.assert_allclose(pts[0, -1], (0.0, -0.9), atol=1e-15)  # hanging down
    np.testing.assert_allclose(pts[1, -1], (0.65, -0.25), atol=1e-15)  # two links out, the third down
    env = robosync_v0.parallel_env("nominal3", render_mode="rgb_array", duration=0.01)
    env.reset(seed=0)
    assert env.render().shape == (400, 400, 3)


def test_suite_v1_is_v0_plus_the_new_presets():
    v0, v1 = SUITES["v0"], SUITES["v1"]
    assert v1.names == (*v0.names, "nominal3", "ring3link", "delayed")
    for name in v0.names:
        assert v1.scenario(name) == v0.scenario(name)
    assert v1.scenario("nominal3").n_joints == v1.scenario("ring3link").n_joints == 3
    assert v1.scenario("delayed").sensor_delay_steps == 2 and v1.scenario("delayed").sensor_noise > 0


def test_mismatched_joints_name_themselves():
    sc = Scenario.preset("nominal3")
    with pytest.raises(ValueError, match=r"Scenario\.nominal has 2 joints, the robots 3"):
        sc.with_overrides(nominal=Scenario.preset("nominal").nominal)
    with pytest.raises(ValueError, match=r"Perturbation\.amplitude must have one entry per joint \(3\)"):
        sc.with_overrides(perturbations=(Perturbation("step", amplitude=(1.0, 1.0)),))
    with pytest.raises(ValueError, match=r"Scenario\.trajectory has 2 joints, the robots 3"):
        sc.with_overrides(trajectory=Scenario.preset("nominal").trajectory)
    with pytest.raises(ValueError, match=r"ParameterChange\.field 'm3' is no parameter of these 2-link robots; "
                                         r"valid: m1, m2"):  # fmt: skip
        Scenario.preset("payload").with_overrides(parameter_changes=(ParameterChange(5.0, "m3", 1.5),))
    with pytest.raises(ValueError, match=r"same number of joints, got \[2, 3\]"):
        Scenario(robots=(ChainParams.preset("arm2"), ChainParams.preset("arm3")), coupling=0.0)
    env = robosync_v0.parallel_env(sc, duration=0.01)
    with pytest.raises(ValueError, match=r"'q0' must be a finite array of shape \(4, 3\)"):
        env.reset(seed=0, options={"q0": np.zeros((4, 2))})


@pytest.mark.parametrize("policy", ["ppo-gains", "ppo-torque", "adaptive"])
def test_2_joint_policies_refuse_3_link_arms_by_name(policy):
    env = robosync_v0.parallel_env("nominal3", duration=0.01)
    with pytest.raises(ValueError, match=r"supports arms of 2 joints; this scenario's have 3"):
        load_policy(policy)(env)


def test_the_gains_env_refuses_3_link_arms():
    with pytest.raises(ValueError, match=r"the gains env .* supports arms of 2 joints; this scenario's have 3"):
        gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal3")


def test_a_4_link_preset_is_one_entry_and_runs_on_the_generic_kernel(monkeypatch):
    """The entry docs/scenarios.md shows: four 4-link arms, the reference controller tracking them
    through the PettingZoo env, and the batched loop bitwise the per-step episode."""
    from envs.robosync import scenario as scenario_module

    monkeypatch.setitem(scenario_module.PRESETS, "nominal4", lambda: scenario_module._identical("nominal4", "arm4"))
    sc = Scenario.preset("nominal4").with_overrides(duration=1.5)
    assert (sc.n_joints, sc.n_robots) == (4, 4)
    env = robosync_v0.parallel_env(sc)
    r = rollout(env, reference.make(env), seed=0)
    assert not r.diverged and np.max(np.abs(r.q[-1] - r.y_d[-1])) < 0.05
    batched = batched_rollouts(sc, reference.make(env).batched(1), (0,))[0]
    np.testing.assert_array_equal(batched.q, r.q)


def test_the_torque_features_refuse_3_link_arms_and_the_plain_robot_slots_take_them():
    from baselines.sb3 import robot_vec_env

    with pytest.raises(ValueError, match=r"torque features of robot_vec_env supports arms of 2 joints"):
        robot_vec_env("RoboSync-v0", 2, scenario="nominal3", torque_features=True)
    venv = robot_vec_env("RoboSync-v0", 2, scenario="nominal3")
    assert venv.observation_space.shape == (21,) and venv.action_space.shape == (3,)
    obs = venv.reset()
    obs, *_ = venv.step(np.zeros((8, 3), np.float32))
    assert obs.shape == (8, 21)
