"""Gains mode: the zero action is exactly the paper's controller; actions reach the gains (globally or
per robot); the per-robot observation is the controller's own and the same size whatever l."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from agents import gains
from agents.gains import RoboSyncGainsEnv
from agents.reference import ReferenceController
from agents.schedule import DEFAULT_GAINS, GAIN_OBS, gain_schedule
from envs import robosync_v0


def test_zero_action_is_the_reference_controller():
    env = RoboSyncGainsEnv("paper", duration=5.5, decision_dt=0.05)
    env.reset(seed=4)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        done = term or trunc
    twin = robosync_v0.parallel_env("paper", duration=5.5)
    ctl = ReferenceController.from_env(twin)
    obs, _ = twin.reset(seed=4)
    while twin.agents:
        obs, *_ = twin.step(ctl.act(obs))
    np.testing.assert_array_equal(env.core.world.x[0], twin.state())
    assert info["t"] == pytest.approx(5.5)


def test_gain_schedule_is_exact_at_zero_and_log_symmetric():
    assert gain_schedule(np.zeros(4)).tolist() == DEFAULT_GAINS.tolist()
    up, down = gain_schedule(np.full(4, 0.5), 9.0), gain_schedule(np.full(4, -0.5), 9.0)
    np.testing.assert_allclose(up * down, DEFAULT_GAINS**2)
    np.testing.assert_allclose(gain_schedule(np.full((2, 3, 4), 7.0)), np.broadcast_to(DEFAULT_GAINS * 4, (2, 3, 4)))
    with pytest.raises(ValueError, match="last axis of 4"):
        gain_schedule(np.zeros(3))
    with pytest.raises(ValueError, match="gain_range"):
        gain_schedule(np.zeros(4), 1.0)


def test_actions_set_the_gains_and_change_the_motion():
    env = RoboSyncGainsEnv("nominal", duration=1.0, gain_range=4.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1, -1, 0.5, -1], np.float32))
    np.testing.assert_allclose(info["gains"], np.broadcast_to([80.0, 5.0, 200.0, 0.25], (4, 4)))
    bank = env.core.bank
    assert bank.L[0].tolist() == [80.0] * 4 and bank.K[0, 0, 1] == pytest.approx(2.5)
    other = RoboSyncGainsEnv("nominal", duration=1.0)
    other.reset(seed=0)
    other.step(np.zeros(4, np.float32))
    assert not np.array_equal(env.core.world.x, other.core.world.x)


def test_per_robot_actions_reach_only_their_robot():
    env = gains.parallel_env("nominal", duration=0.5)
    obs, _ = env.reset(seed=0)
    actions = {a: np.zeros(4, np.float32) for a in env.agents}
    actions["robot_2"] = np.array([1, 0, 0, 1], np.float32)
    obs, rewards, *_, infos = env.step(actions)
    bank = env.core.bank
    assert bank.L[0].tolist() == [20.0, 20.0, 80.0, 20.0]
    K0 = env.scenario.coupling_array
    np.testing.assert_array_equal(bank.K[0, 2], 4.0 * K0[2])
    np.testing.assert_array_equal(np.delete(bank.K[0], 2, axis=0), np.delete(K0, 2, axis=0))
    assert obs["robot_2"][12:16].tolist() == [1, 0, 0, 1] and obs["robot_0"][12:16].tolist() == [0, 0, 0, 0]
    assert infos["robot_2"]["gains"].tolist() == [80.0, 20.0, 100.0, 4.0]


@pytest.mark.parametrize("scenario", ["nominal", "ring16"])
def test_per_robot_observation_is_the_same_size_whatever_l(scenario):
    env = gains.parallel_env(scenario, duration=0.2)
    obs, _ = env.reset(seed=0)
    assert len(obs) == env.scenario.n_robots
    assert {o.shape for o in obs.values()} == {(GAIN_OBS,)}


def test_innovation_reveals_sensor_noise():
    rms = {}
    for scenario in ("heterogeneous", "noisy"):
        env = gains.parallel_env(scenario, duration=0.5)
        env.reset(seed=3)
        for _ in range(4):
            obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
        rms[scenario] = np.mean([o[6:8] for o in obs.values()])
    assert rms["noisy"] > 5 * rms["heterogeneous"]


def test_checkers_and_registries(only_expected_warnings):
    with only_expected_warnings():
        check_env(gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=0.3).unwrapped)
        parallel_api_test(gains.parallel_env("nominal", duration=0.3), num_cycles=10)
    env = gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=0.1)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (4 * GAIN_OBS,) and env.action_space.shape == (4,)
    per_robot = gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=0.1, per_robot=True)
    assert per_robot.action_space.shape == (4, 4)
    import pettingzoo

    if hasattr(pettingzoo, "make"):
        pz = pettingzoo.make("parallel", "robosync/RoboSyncGains-v0", scenario="nominal", duration=0.1)
        assert pz.possible_agents == ["robot_0", "robot_1", "robot_2", "robot_3"]


def test_bad_input():
    env = RoboSyncGainsEnv("nominal", duration=0.1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, np.nan, 0, 0]))
    with pytest.raises(ValueError, match="decision_dt"):
        RoboSyncGainsEnv("nominal", decision_dt=0.0015)
    with pytest.raises(ValueError, match="gain_range"):
        RoboSyncGainsEnv("nominal", gain_range=1.0)


def test_zero_action_around_base_gains_is_that_controller():
    """Scheduling around another gain set (e.g. a tuned one): a = 0 is that controller, bitwise."""
    from agents.schedule import GainsCore

    base = {"L": 30.0, "kappa": [45.0, 675.0, 3375.0], "rho": [60.0, 900.0], "K_scale": 0.5}
    core = GainsCore("heterogeneous", 1, base=base, per_robot=True, duration=0.3)
    core.reset(0, np.random.default_rng(2))
    twin = robosync_v0.parallel_env("heterogeneous", duration=0.3)
    ctl = ReferenceController.from_env(twin, L=30.0, kappa=(45.0, 675.0, 3375.0), rho=(60.0, 900.0),
                                       coupling=0.5 * twin.scenario.coupling_array)  # fmt: skip
    obs, _ = twin.reset(seed=2)
    for _ in range(6):
        core.step(np.zeros((1, 4, 4)), np.ones(1, dtype=bool))
        for _ in range(50):
            obs, *_ = twin.step(ctl.act(obs))
        np.testing.assert_array_equal(core.world.x[0], twin.state())
    assert core.gains[0, 0].tolist() == [30.0, 60.0, 900.0, 0.5]


def test_the_batched_gains_env_truncates_at_max_episode_steps():
    """``make_vec("envs:RoboSyncGains-v0", ..., max_episode_steps=k)`` truncates every env at its k-th
    step after reset, as Gymnasium's TimeLimit does, long before the scenario's own end."""
    env = gymnasium.make_vec("envs:RoboSyncGains-v0", num_envs=2, scenario="nominal", max_episode_steps=3)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
    truncated = [env.step(zero)[3].tolist() for _ in range(3)]
    assert truncated == [[False, False], [False, False], [True, True]]
    env.close()


def _swings_core(scenario, swings=True, n_envs=2):
    """A tuner-space gains core around ``adaptive``'s quiet set (its fast observer), recording every step."""
    from agents import loop
    from agents.gainset import read_gains
    from agents.schedule import GainsCore
    from agents.space import TunerSpace

    space = TunerSpace.from_gains(read_gains("agents/artifacts/adaptive/quiet/gains.json"), guard=True)
    core = GainsCore(scenario, n_envs, space=space, reward="log", swings=swings, duration=0.5)
    core._unrecorded = loop.Recording.empty(n_envs, core.n_robots, core.scenario.n_steps, core.n_joints)
    for e in range(n_envs):
        core.reset(e, np.random.default_rng(e))
    return core


@pytest.mark.parametrize("scenario", ["delayed", "nominal"])
def test_torque_swings_are_the_steps_whose_applied_torque_swung_past_the_limit(scenario):
    """``swings=True``: the last column is, per robot and decision, the fraction of the period's step-to-step
    changes in which the applied torque (the recorded one) moved by more than the torque limit on some joint;
    every other column, and the plant, are those of the core without it. The fast observer chatters on
    ``delayed``'s 2 ms lag and not on ``nominal``."""
    core, plain = _swings_core(scenario), _swings_core(scenario, swings=False)
    assert core.robot_observation_space.shape == (21,) and plain.robot_observation_space.shape == (20,)
    limit, k0, fractions = core.scenario.torque_limit, 0, []
    zero = np.zeros((2, core.n_robots, 4))
    for _ in range(8):
        core.step(zero, np.ones(2, bool))
        plain.step(zero, np.ones(2, bool))
        np.testing.assert_array_equal(core.world.x, plain.world.x)
        np.testing.assert_array_equal(core.obs[..., :-1], plain.obs)
        applied = core._unrecorded.applied[:, k0 : k0 + core.steps_per_decision]  # (N, steps, l, n)
        swung = (np.abs(np.diff(applied, axis=1)) > limit).any(axis=3).sum(axis=1)
        np.testing.assert_array_equal(core.obs[..., -1], (swung / (applied.shape[1] - 1)).astype(np.float32))
        fractions.append(core.obs[..., -1])
        k0 += core.steps_per_decision
    if scenario == "delayed":
        assert np.mean(fractions[2:]) > 0.2, np.mean(fractions, axis=(1, 2))
    else:
        assert np.all(np.array(fractions[2:]) == 0.0), np.mean(fractions, axis=(1, 2))


@pytest.mark.parametrize("tuner", [False, True])
@pytest.mark.parametrize("swings", [False, True])
@pytest.mark.parametrize("network_obs", [False, True])
def test_the_env_and_the_policy_size_one_gains_frame_alike(tuner, swings, network_obs):
    """Every combination of the gains options: ``gains_frame_size`` is the training env's per-robot width,
    the evaluated policy accepts a model of exactly that width and refuses one column more, and gives a
    batched form."""
    from agents.gainset import read_gains
    from agents.learned import GainScheduledPolicy
    from agents.schedule import GainsCore, gains_frame_size
    from agents.space import TunerSpace
    from tests.test_history import _Recorder

    space = TunerSpace.from_gains(read_gains("agents/artifacts/adaptive/quiet/gains.json"), guard=True) if tuner else None
    width = gains_frame_size(2, space, swings, network_obs)
    core = GainsCore("nominal", 1, space=space, swings=swings, network_obs=network_obs, duration=0.2)
    assert core.robot_observation_space.shape == (width,)
    env = robosync_v0.parallel_env("nominal", duration=0.2)
    policy = GainScheduledPolicy(env, _Recorder(width), space=space, swings=swings, network_obs=network_obs)
    with pytest.raises(ValueError, match="gains model"):
        GainScheduledPolicy(env, _Recorder(width + 1), space=space, swings=swings, network_obs=network_obs)
    assert policy.batched(2) is not None


class _Seeing:
    """A gains model that acts as ``model`` does and keeps the largest value it saw in column ``column``."""

    def __init__(self, model, column: int):
        self.model, self.column, self.largest = model, column, 0.0

    def __getattr__(self, name):
        return getattr(self.model, name)

    def predict(self, obs, deterministic=True):
        self.largest = max(self.largest, float(np.max(obs[:, self.column])))
        return self.model.predict(obs, deterministic=deterministic)


@pytest.mark.parametrize("history", [1, 2])
def test_a_torque_swings_policy_runs_batched_with_the_per_step_records(history):
    """A ``swings`` gains policy's batched form (every seed of ``delayed`` as one world) gives each seed's
    per-step records bit for bit: its swings column is the step-by-step policy's, and it is not zero there
    (the fast observer chatters under the lag)."""
    from agents.actor import MLPActor
    from agents.gainset import read_gains
    from agents.learned import GainScheduledPolicy
    from agents.schedule import gains_frame_size
    from agents.space import TunerSpace
    from baselines.protocol.episodes import run_episode, run_policy
    from envs.robosync.suites import SUITES

    space = TunerSpace.from_gains(read_gains("agents/artifacts/adaptive/quiet/gains.json"), guard=True)
    width = gains_frame_size(2, space, swings=True)
    rng = np.random.default_rng(3)
    actor = MLPActor([rng.normal(0, 0.3, (16, width * history)), rng.normal(0, 0.3, (4, 16))],
                     [np.zeros(16), np.zeros(4)])  # fmt: skip
    sc = SUITES["v1"].scenario("delayed").with_overrides(duration=1.6)
    models = []

    def make(env):
        models.append(_Seeing(actor, width - 1))
        return GainScheduledPolicy(env, models[-1], space=space, history=history, swings=True)

    make.batched = True
    seeds = [0, 1, 2]
    together = run_policy("swings", make, "delayed", sc, seeds, {})
    make.batched = False
    alone = [run_episode("swings", make, "delayed", sc, s, {}) for s in seeds]
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in together] == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in alone]  # fmt: skip
    assert len({r["J"] for r in together}) == 3
    assert all(m.largest > 0.1 for m in models), [m.largest for m in models]
