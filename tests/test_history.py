"""Observation history (agents.history): frame stacks in the training slots and in the evaluated policies."""

import json

import numpy as np
import pytest

from agents.history import FrameStack, stacked_size
from agents.learned import torque_obs_size
from agents.schedule import gain_obs_size
from baselines.train.config import Args, check


def test_frame_stack_is_newest_first_and_restarts_per_env():
    stack = FrameStack(n_envs=2, n_robots=1, size=1, k=3)
    first = stack(np.array([[[1.0]], [[10.0]]]))
    assert first[:, 0].tolist() == [[1.0, 1.0, 1.0], [10.0, 10.0, 10.0]]  # no past: the first frame, k times
    stack(np.array([[[2.0]], [[20.0]]]))
    third = stack(np.array([[[3.0]], [[30.0]]]))
    assert third[:, 0].tolist() == [[3.0, 2.0, 1.0], [30.0, 20.0, 10.0]]
    stack.reset([1])
    only = stack(np.array([[[40.0]]]), envs=np.array([False, True]))  # env 1 alone, fresh: no frame of env 0
    assert only[:, 0].tolist() == [[40.0, 40.0, 40.0]]
    assert stack(np.array([[[4.0]], [[50.0]]]))[:, 0].tolist() == [[4.0, 3.0, 2.0], [50.0, 40.0, 40.0]]
    with pytest.raises(ValueError, match="k >= 1"):
        FrameStack(1, 1, 2, 0)


def test_torque_slots_stack_their_features_and_previous_actions():
    from baselines.sb3 import robot_vec_env

    one = robot_vec_env("RoboSync-v0", 2, seed=3, torque_features=2, scenario="nominal", duration=0.02)
    venv = robot_vec_env("RoboSync-v0", 2, seed=3, torque_features=2, history=3, history_actions=True,
                         scenario="nominal", duration=0.02)  # fmt: skip
    frame = torque_obs_size(2) + 2
    assert venv.observation_space.shape == (stacked_size(frame, 3),) == (54,)
    obs, single = venv.reset(), one.reset()
    np.testing.assert_array_equal(obs[:, :16], single)  # the newest frame holds the one-frame features
    assert np.all(obs[:, 16:18] == 0) and np.array_equal(obs[:, :frame], obs[:, frame : 2 * frame])
    rng = np.random.default_rng(0)
    frames = [obs[:, :frame]]
    for _ in range(30):
        action = rng.uniform(-1.5, 1.5, (venv.num_envs, 2)).astype(np.float32)
        obs, _, dones, _ = venv.step(action)
        single, *_ = one.step(action)
        if dones.any():
            break
        np.testing.assert_array_equal(obs[:, :16], single)
        np.testing.assert_array_equal(obs[:, 16:18], np.clip(action, -1, 1))  # the action just applied
        np.testing.assert_array_equal(obs[:, frame : 2 * frame], frames[-1])  # the frame a step earlier
        if len(frames) > 1:
            np.testing.assert_array_equal(obs[:, 2 * frame :], frames[-2])
        frames.append(obs[:, :frame])
    assert dones.all() and len(frames) == 20  # 20 steps of 1 ms: the episode ended, and the envs reset
    restarted = obs[:, :frame]
    np.testing.assert_array_equal(obs[:, frame : 2 * frame], restarted)  # a reset env's stack holds no old frame
    assert np.all(restarted[:, 16:18] == 0)


def test_gains_slots_stack_the_decisions_observations():
    from baselines.sb3 import robot_vec_env

    venv = robot_vec_env("RoboSyncGains-v0", 1, seed=0, history=2, scenario="noisy", duration=0.3)
    width = gain_obs_size(2)
    assert venv.observation_space.shape == (2 * width,)
    obs = venv.reset()
    previous = obs[:, :width]
    for _ in range(3):
        obs, *_ = venv.step(np.zeros((venv.num_envs, 4), np.float32))
        np.testing.assert_array_equal(obs[:, width:], previous)
        assert not np.array_equal(obs[:, :width], previous)  # the errors and innovations moved
        previous = obs[:, :width]


@pytest.mark.parametrize(
    "options, match",
    [({"history": 0}, "--history must be >= 1"), ({"mode": "residual", "history": 2}, "--history must be"),
     ({"history_actions": True}, "torque-mode option"), ({"net_arch": "64,x"}, "--net-arch"),
     ({"history": 2, "backend": "rllib"}, "--backend sb3")],
)  # fmt: skip
def test_history_options_are_checked(options, match):
    with pytest.raises(ValueError, match=match):
        check(Args(**options))


@pytest.mark.slow
def test_dagger_with_history_trains_and_its_policy_sees_the_training_frames(tmp_path):
    """A tiny DAgger run with a 3-frame history and actions: the saved model takes 3 x 18 numbers, and in
    evaluation the torque policy commands the model's action on what the training slots would observe."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.learned import Actor, load
    from baselines.cli import main
    from baselines.sb3 import robot_vec_env
    from envs import robosync_v0

    out = tmp_path / "student"
    args = ["train", "--mode", "torque", "--teacher", "pd", "--history", "3", "--history-actions", "--net-arch",
            "16", "--bc-rounds", "2", "--bc-steps", "30", "--bc-epochs", "2", "--scenarios", "nominal",
            "--eval-scenarios", "nominal", "--num-envs", "1", "--duration", "0.3", "--reward-start", "0.1",
            "--total-timesteps", "64", "--n-steps", "16", "--batch-size", "64", "--eval-every", "0", "--eval-seeds",
            "0", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    saved = json.loads((out / "args.json").read_text())
    assert (saved["history"], saved["history_actions"]) == (3, True)
    meta = json.loads((out / "metadata.json").read_text())
    assert [r["round"] for r in meta["behaviour_cloning"]] == [0, 1]
    ppo = PPO.load(out / "model.zip", device="cpu")
    assert ppo.observation_space.shape == (54,)
    env = robosync_v0.parallel_env("nominal", duration=0.05)
    policy = load(out)(env)
    training = robot_vec_env("RoboSync-v0", 1, seed=1, torque_features=2, history=3, history_actions=True,
                             normalize_actions=False, scenario="nominal", duration=0.05)  # fmt: skip
    venv = VecNormalize.load(str(out / "vecnormalize.pkl"), training)
    venv.training = False
    model = Actor(ppo)
    obs, _ = env.reset(seed=1)
    policy.reset(seed=1)
    features = venv.reset()
    limit = env.scenario.torque_limit
    for _ in range(env.scenario.n_steps):
        action, _ = model.predict(features)
        tau = np.stack(list(policy.act(obs).values()))
        # the slots are fed N m here (the policy's own torques), so the action they keep is tau / limit, within
        # float32 rounding of the policy's; in training both are the same [-1, 1] action
        want = (np.clip(action.astype(np.float64), -1, 1) * limit).astype(np.float32)
        np.testing.assert_allclose(tau, want, rtol=1e-5, atol=1e-6)
        obs, *_ = env.step(dict(zip(env.agents, tau)))
        features, *_ = venv.step(tau)
    assert not env.agents


def test_feature_set_3_adds_a_leaky_integral_of_the_error():
    from agents.learned import INTEGRAL_LEAK, TorqueView
    from envs.robosync.layout import ObsLayout
    from envs.robosync.suites import SUITES

    scenario = SUITES["v0"].scenario("payload")
    v2, v3 = TorqueView(1, scenario, 2), TorqueView(1, scenario, 3)
    layout = ObsLayout(scenario.n_robots)
    rng = np.random.default_rng(5)
    dt, integral = scenario.control_dt, np.zeros((scenario.n_robots, 2))
    for t in range(6):
        obs = rng.normal(size=(1, scenario.n_robots, layout.agent_size)).astype(np.float32)
        f2, f3 = v2(obs), v3(obs)
        assert f3.shape == (1, scenario.n_robots, 18)
        np.testing.assert_array_equal(f3[..., :16], f2)  # set 2, then the integral
        error = obs[0][:, layout.own_q].astype(np.float64) - obs[0][:, layout.y_d].astype(np.float64)
        integral = 0.0 * integral if t == 0 else np.exp(-INTEGRAL_LEAK * dt) * integral + dt * error
        np.testing.assert_allclose(f3[0, :, 16:], integral, rtol=1e-6)
    assert np.abs(integral).max() > 1e-3
    v3.reset()
    assert np.all(v3(obs)[..., 16:] == 0)


class _Recorder:
    """A gains model that records what it is given and keeps the base gains (zero action)."""

    def __init__(self, width: int):
        import gymnasium

        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (width,), np.float32)
        self.inputs = []

    def predict(self, obs, deterministic=True):
        self.inputs.append(np.array(obs))
        return np.zeros((len(obs), 4), np.float32), None


def test_the_gains_policy_stacks_its_decisions_as_training_does():
    from agents.learned import GainScheduledPolicy
    from baselines.protocol.rollout import rollout
    from envs import robosync_v0

    env = robosync_v0.parallel_env("noisy", duration=0.3)
    width = gain_obs_size(2)
    model = _Recorder(2 * width)
    rollout(env, GainScheduledPolicy(env, model, history=2), seed=0)
    seen = model.inputs
    assert len(seen) == 6  # one decision every 0.05 s
    np.testing.assert_array_equal(seen[0][:, width:], seen[0][:, :width])  # the first: no past
    for now, before in zip(seen[1:], seen):
        np.testing.assert_array_equal(now[:, width:], before[:, :width])
    with pytest.raises(ValueError, match="this gains model"):
        GainScheduledPolicy(env, _Recorder(2 * width))  # a stacked model without its history


@pytest.mark.parametrize("model", ["ppo-torque", "ppo-torque-3link"])
def test_a_torque_run_folder_runs_batched_with_the_per_step_records(model):
    """``agents.learned.load``'s torque policies have a batched form: every seed of a scenario as one world,
    with the records of one episode per seed, bit for bit."""
    pytest.importorskip("stable_baselines3")
    from agents.learned import ARTIFACTS, load
    from baselines.protocol.episodes import run_episode, run_policy
    from envs.robosync.suites import SUITES

    factory = load(ARTIFACTS / model)
    assert factory.batched
    name = "noisy" if model == "ppo-torque" else "nominal3"
    scenario = SUITES["v1"].scenario(name).with_overrides(duration=1.6)
    batched = run_policy("x", factory, "x", scenario, [0, 1, 7], {})
    alone = [run_episode("x", factory, "x", scenario, seed, {}) for seed in (0, 1, 7)]
    for a, b in zip(batched, alone):
        assert {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}
    assert len({a["J"] for a in batched}) == 3
