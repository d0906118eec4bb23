"""Arms of any number of joints in the world, the envs, the controllers and suite v1."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from extras import needs_rl
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from agents import classical, reference
from baselines.protocol.policies import load_policy
from baselines.protocol.rollout import batched_rollouts, rollout
from envs import robosync_v0
from envs.robosync.chain import ChainParams, energy, link_table, rk4_chain
from envs.robosync.chain3 import rk4_chain3
from envs.robosync.episode import ParameterChange, Perturbation
from envs.robosync.render import link_points
from envs.robosync.scenario import Scenario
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


@pytest.mark.parametrize("policy", ["reference", "pd", "zero", "tuned", "adaptive"])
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


@needs_rl
@pytest.mark.parametrize("name", ["ppo-gains", "ppo-residual", "ppo-torque", "ppo-gains-v2", "dagger-adaptive"])
def test_a_learned_built_in_drives_each_arm_with_the_model_of_its_joint_count_and_refuses_others(name):
    from agents.learned import ARTIFACTS, COMMITTED_MODELS, check_model_joints
    from envs.robosync import scenario as scenario_module

    make, models = load_policy(name), COMMITTED_MODELS[name]
    for n, scenario in ((2, "nominal"), (3, "nominal3")):
        args = json.loads((ARTIFACTS / models[n] / "args.json").read_text())
        check_model_joints(args.get("n_joints", 2), Scenario.preset(scenario), models[n])  # the model's own count
        env = robosync_v0.parallel_env(scenario, duration=0.05)
        obs, _ = env.reset(seed=0)
        policy = make(env)
        for _ in range(20):
            actions = policy.act(obs)
            assert all(a.shape == (n,) and np.isfinite(a).all() for a in actions.values())
            obs, *_ = env.step(actions)
    four = scenario_module._identical("four", "arm4")
    with pytest.raises(
        ValueError, match=rf"{name} has models for arms of \[2, 3\] joints; this scenario's arms have 4"
    ):
        make(robosync_v0.parallel_env(four, duration=0.01))


def test_a_model_of_another_input_width_names_the_joint_count_it_was_made_for():
    """Without args.json (a model handed over directly) the width of its input tells its joint count."""
    from agents.learned import MLPActor, TorquePolicy

    env = robosync_v0.parallel_env("nominal3", duration=0.01)
    actor = MLPActor([np.zeros((2, 16))], [np.zeros(2)])  # feature set 2 of 2-joint arms: 16 inputs
    with pytest.raises(ValueError, match=r"trained for arms of 2 joints; this scenario's arms have 3 joints"):
        TorquePolicy(env, actor, features=2)
    TorquePolicy(env, MLPActor([np.zeros((3, 24))], [np.zeros(3)]), features=2)  # 8 n = 24: accepted


def test_the_adaptive_guard_predicts_the_torque_through_the_chain_model_as_through_the_2_link_one():
    """The guard's feedback torques ``|M_nominal(y) ...|`` of a 2-link scenario given with its nominal
    model as a ChainParams (the n-joint path: the chain's mass matrix) agree with the closed form to 1e-12."""
    from agents import adaptive, guard
    from envs.robosync import portable

    v0 = Scenario.preset("heterogeneous").with_overrides(duration=0.3)
    seen = {}
    for label, sc in (("arm", v0), ("chain", as_chain(v0))):
        env = robosync_v0.parallel_env(sc)
        policy = adaptive.make(env)
        obs, _ = env.reset(seed=2)
        for _ in range(150):
            obs, *_ = env.step(policy.act(obs))
        sch = policy.scheduler
        x = sch.blend(sch.u)
        w, z = portable.exp(x[:, 1]), x[:, 2]
        o = np.stack([obs[a] for a in sch.agents])[None]
        A, B = np.empty((1, sch.n, 2)), np.empty((1, sch.n, 2))
        bank = sch.bank
        guard.feedback_torques(o, bank.est, x[:, 3, None, None] * sch.coupling, w, z, bank.P_nominal,
                                   bank.links_nominal, bank.ccfg[reference.CHAIN] != 0.0, A, B, bank.senders)  # fmt: skip
        seen[label] = A, B
    assert np.all(seen["arm"][0] > 0) and np.all(seen["arm"][1] > 0)
    for a, b in zip(seen["arm"], seen["chain"]):
        np.testing.assert_allclose(b, a, rtol=1e-12)


def test_adaptive_scores_3_link_arms_without_diverging():
    from agents import adaptive

    env = robosync_v0.parallel_env("nominal3", duration=3.0)
    r = rollout(env, adaptive.make(env), seed=1000)
    late = r.t >= 2.5
    assert not r.diverged and np.max(np.abs(r.q[late] - r.y_d[late][:, None])) < 0.01


def test_the_gains_observation_repeats_its_per_joint_columns_per_joint():
    """2 joints: the committed 18-number layout; 3 joints: 24, each per-joint block 3 wide, read from what
    the controller has (here the tracking error against the observation itself)."""
    from agents import gains
    from agents.schedule import G_ACTION, G_INNOVATION, G_ON, GAIN_OBS, gain_obs_size, gain_offsets

    widths = [last - first + 1 for first, last in _documented_gain_rows()]  # docs/envs.md's table, 2 joints
    assert "(with `n` joints each two-row block below has `n` rows, one\nper joint: `6 n + 6` numbers" in ENVS_MD
    for n in (2, 3, 4):  # each two-row block n rows wide, the others as they are
        starts = np.cumsum([0] + [n if w == 2 else w for w in widths]).tolist()
        assert list(gain_offsets(n, 4)) == starts[:-1] and gain_obs_size(n) == starts[-1] == 6 * n + 6
    assert (GAIN_OBS, G_INNOVATION, G_ACTION, G_ON) == (gain_obs_size(2), *(gain_offsets(2, 4)[i] for i in (3, 6, 8)))
    env = gains.parallel_env("nominal3", duration=0.2)
    obs, _ = env.reset(seed=0)
    assert env.observation_space("robot_0").shape == (24,) and env.action_space("robot_0").shape == (4,)
    inner = robosync_v0.parallel_env("nominal3", duration=0.2)
    q_obs, _ = inner.reset(seed=0)
    for _ in range(3):
        obs, rewards, *_ = env.step({a: np.full(4, 0.2, np.float32) for a in env.agents})
    assert all(np.isfinite(r) for r in rewards.values())
    g = obs["robot_1"]
    assert g[G_ON + 6] == 1.0 and np.all(g[18:22] == np.float32(0.2))  # on (t_on = 0), the action in force
    assert np.all(g[9:12] > 0)  # the RMS innovation of each of the 3 joints
    tuner = gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal3", duration=0.2, per_robot=True,
                           space=_tuner_space())  # fmt: skip
    o, _ = tuner.reset(seed=0)
    assert o.shape == (4 * 27,)  # 24 + the 3 joints' smallest recent log innovation


ENVS_MD = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()


def _documented_gain_rows() -> list[tuple[int, int]]:
    """The index column of docs/envs.md's gains-observation table, as (first, last) per row."""
    lines = ENVS_MD.splitlines()
    start = lines.index("| index | quantity | unit |")
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        first, _, last = line.strip("|").split("|")[0].strip().partition("-")
        rows.append((int(first), int(last or first)))
    return rows


def _tuner_space():
    from agents.space import TunerSpace

    return TunerSpace.from_gains({"L": 20.0, "kappa": [60.0, 1200.0, 8000.0], "rho": [20.0, 100.0], "K_scale": 1.0},
                                 guard=True)  # fmt: skip


def test_an_arm_preset_is_one_entry_of_chain_presets_and_a_scenario_of_it_runs_the_reference(monkeypatch):
    """Without ``arm4`` in ``envs.robosync.chain.PRESETS`` no 4-link arm exists; its one entry there (the
    line chain.py holds) is all the world, the layout, the nominal model, the trajectory and the reference
    controller need: four of them track y_d and the batched loop is the per-step episode bit for bit."""
    from envs.robosync import chain
    from envs.robosync import scenario as scenario_module

    entry = chain.PRESETS["arm4"]
    monkeypatch.delitem(chain.PRESETS, "arm4")
    with pytest.raises(ValueError, match="unknown arm preset 'arm4'"):
        scenario_module._identical("four", "arm4")
    monkeypatch.setitem(chain.PRESETS, "arm4", entry)
    sc = scenario_module._identical("four", "arm4").with_overrides(duration=1.5)
    assert (sc.n_joints, sc.n_robots, sc.nominal.n_links, len(sc.trajectory.amplitude)) == (4, 4, 4, 4)
    env = robosync_v0.parallel_env(sc)
    r = rollout(env, reference.make(env), seed=1)
    assert not r.diverged and np.max(np.abs(r.q[-1] - r.y_d[-1])) < 0.05
    np.testing.assert_array_equal(batched_rollouts(sc, reference.make(env).batched(1), (1,))[0].q, r.q)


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


@needs_rl
def test_the_torque_features_of_3_link_arms_are_per_joint_and_the_plain_robot_slots_take_them():
    from agents.learned import TORQUE_OBS, TORQUE_OBS_2, TorqueView, torque_obs_size
    from baselines.sb3 import robot_vec_env

    assert "`6 n`, `8 n` or `9 n` torque features\n(`agents.learned.torque_obs_size`, sets 1, 2 and 3)" in ENVS_MD
    for scenario in ("nominal", "nominal3"):  # what TorqueView makes is as wide as the page and the sizes say
        env = robosync_v0.parallel_env(scenario, duration=0.01)
        o, _ = env.reset(seed=0)
        raw, n = np.stack([o[a] for a in env.agents])[None], env.scenario.n_joints
        for features, per_joint in ((1, 6), (2, 8), (3, 9)):
            width = TorqueView(1, env.scenario, features)(raw).shape[-1]
            assert width == torque_obs_size(features, n) == per_joint * n, (scenario, features)
    assert (TORQUE_OBS, TORQUE_OBS_2) == (torque_obs_size(1), torque_obs_size(2))  # the 2-joint sizes models use
    for features, size in ((1, 18), (2, 24)):
        venv = robot_vec_env("RoboSync-v0", 2, scenario="nominal3", torque_features=features)
        assert venv.observation_space.shape == (size,) and venv.action_space.shape == (3,)
        venv.reset()
        obs, *_ = venv.step(np.zeros((8, 3), np.float32))
        assert obs.shape == (8, size) and np.all(np.isfinite(obs))
    env = robosync_v0.parallel_env("nominal3", duration=0.01)
    o, _ = env.reset(seed=0)
    raw = np.stack([o[a] for a in env.agents])[None]
    f = TorqueView(1, env.scenario, 2)(raw)[0]
    np.testing.assert_array_equal(f[:, 0:3], (raw[0, :, 0:3].astype(np.float64) - raw[0, 0, 3:6]).astype(np.float32))
    np.testing.assert_array_equal(f[:, 21:24], raw[0, :, 0:3])  # the measured q, last
    assert np.all(f[:, 3:6] == -raw[0, 0, 6:9])  # w = 0 on the first sample: w - dy_d
    venv = robot_vec_env("RoboSync-v0", 2, scenario="nominal3")
    assert venv.observation_space.shape == (21,) and venv.action_space.shape == (3,)
    obs = venv.reset()
    obs, *_ = venv.step(np.zeros((8, 3), np.float32))
    assert obs.shape == (8, 21)
