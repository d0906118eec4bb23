"""Smoke runs of ``robosync train`` on tiny budgets (8 batched envs), and the saved models as leaderboard policies."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from agents.learned import Actor, load  # noqa: E402
from agents.schedule import base_gains, gain_schedule  # noqa: E402
from baselines.cli import main  # noqa: E402
from baselines.protocol.rollout import rollout  # noqa: E402
from baselines.sb3 import robot_vec_env  # noqa: E402
from envs import robosync_v0  # noqa: E402


def _train(out, *extra):
    args = ["train", "--scenarios", "nominal", "--num-envs", "8", "--total-timesteps", "512", "--n-steps", "8",
            "--batch-size", "128", "--duration", "0.5", "--reward-start", "0.1", "--eval-every", "256",
            "--eval-seeds", "0", "--eval-scenarios", "nominal", "--save-every", "256", "--out", str(out), *extra]  # fmt: skip
    assert main(args) == 0
    return out


def _as_trained(run, venv):
    """The model saved in ``run`` (its portable :class:`Actor`, which the next test checks against
    torch) and ``venv`` (one env, one slot per robot) behind the saved observation normalization,
    frozen: what the model saw in training, through SB3's own code."""
    normalized = VecNormalize.load(str(run / "vecnormalize.pkl"), venv)
    normalized.training = False
    return Actor(PPO.load(run / "model.zip", device="cpu")), normalized


@pytest.mark.parametrize("name", ["ppo-gains", "ppo-torque"])
def test_the_portable_actor_is_torch_s_mean_action(name):
    """The float64 Actor against SB3's own ``predict`` (torch, float32) on the committed models, on
    inputs spread like normalized observations: within float32 rounding of torch's forward pass."""
    from agents.learned import ARTIFACTS

    model = PPO.load(ARTIFACTS / name / "model.zip", device="cpu")
    x = np.random.default_rng(0).normal(0.0, 2.0, (256, model.observation_space.shape[0])).astype(np.float32)
    want, _ = model.predict(x, deterministic=True)
    got, _ = Actor(model).predict(x)
    inside = np.abs(got) < 1.0  # predict clips to the action space; the policies clip to [-1, 1] themselves
    np.testing.assert_allclose(got[inside], want[inside], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.clip(got, -1, 1)[~inside], want[~inside])


@pytest.mark.slow
def test_train_writes_checkpoints_curve_and_metadata_and_its_gains_policy_sets_the_model_s_gains(tmp_path):
    """Both on one run: the training is the cost (as two tests on two xdist workers, it ran twice)."""
    gains_run = _train(tmp_path)
    for name in ("args.json", "model.zip", "vecnormalize.pkl", "eval.csv", "curve.png", "metadata.json",
                 "best/model.zip", "best/vecnormalize.pkl"):  # fmt: skip
        assert (gains_run / name).stat().st_size > 0, name
    meta = json.loads((gains_run / "metadata.json").read_text())
    assert meta["seed"] == 0 and meta["timesteps"] >= 512 and meta["versions"]["stable-baselines3"]
    assert meta["seeds"] == {"train": [10000, 10007], "train_per_scenario": {"nominal": [10000, 10007]}, "dev": [0]}
    rows = (gains_run / "eval.csv").read_text().splitlines()
    assert rows[0] == "timesteps,wall_s,dev_score,nominal" and len(rows) >= 3
    assert all(np.isfinite(float(r.split(",")[2])) for r in rows[1:])
    assert list((gains_run / "tb").iterdir()), "TensorBoard events"
    _assert_gains_policy_sets_the_model_s_gains(gains_run / "best")


def _assert_gains_policy_sets_the_model_s_gains(run):
    """In the PettingZoo env the loaded policy's gains, every decision, are the gain schedule of the
    model's action on the training env's observation of the same episode, and both run the same plant."""
    args = json.loads((run / "args.json").read_text())
    base = base_gains(args["base"])[0]  # None: the paper's gains
    env = robosync_v0.parallel_env("nominal", duration=0.3)
    policy = load(run)(env)
    model, venv = _as_trained(run, robot_vec_env("RoboSyncGains-v0", 1, seed=0, scenario="nominal", duration=0.3,
                                                 decision_dt=args["decision_dt"], gain_range=args["gain_range"],
                                                 base=args["base"]))  # fmt: skip
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    features = venv.reset()
    decisions = env.scenario.n_steps // policy.steps_per_decision
    for _ in range(decisions):
        np.testing.assert_array_equal(env.state(), venv.venv.core.world.x[0])  # the same plant at each decision
        action, _ = model.predict(features, deterministic=True)
        for _ in range(policy.steps_per_decision):
            obs, *_ = env.step(policy.act(obs))
        np.testing.assert_array_equal(policy.gains, gain_schedule(action, args["gain_range"], base))
        features, *_ = venv.step(action)
    assert decisions == 6 and not env.agents and not env.task.sim.diverged


@pytest.mark.slow
def test_a_tuner_space_policy_sets_the_training_env_s_guarded_rate_limited_gains(tmp_path):
    """``--space tuner --guard --reward log``: the loaded policy (through the blind view) sees the training
    env's 20-wide observation and sets, every decision, the gains the training env sets for the model's
    action: rate-limited, and under the torque guard in the switch-on transient."""
    from agents.space import TunerSpace
    from baselines.protocol.policies import env_for

    run = _train(tmp_path / "tuner", "--space", "tuner", "--guard", "--reward", "log", "--max-step", "0.001",
                 "--base-gains", "agents/artifacts/adaptive/quiet/gains.json", "--eval-every", "0") / "best"  # fmt: skip
    args = json.loads((run / "args.json").read_text())
    space = TunerSpace.from_json(args["space"])
    assert space.guard and space.max_step == 0.001
    env = robosync_v0.parallel_env("nominal", duration=0.3)
    factory = load(run)
    policy = factory(env_for(factory, env))
    model, venv = _as_trained(run, robot_vec_env("RoboSyncGains-v0", 1, seed=0, scenario="nominal", duration=0.3,
                                                 decision_dt=args["decision_dt"], space=space, reward="log"))  # fmt: skip
    core = venv.venv.core
    assert venv.observation_space.shape == (20,)
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    features, in_force, held, guarded = venv.reset(), np.zeros((4, 4)), 0, 0
    for _ in range(env.scenario.n_steps // policy.steps_per_decision):
        np.testing.assert_array_equal(env.state(), core.world.x[0])
        action, _ = model.predict(features, deterministic=True)
        for _ in range(policy.steps_per_decision):
            obs, *_ = env.step(policy.act(obs))
        features, _, done, _ = venv.step(action)
        in_force = space.limit(in_force, action)
        if not done[0]:  # (at the end the training env has reset already)
            np.testing.assert_array_equal(core.action[0], in_force)
            np.testing.assert_array_equal(policy.gains, core.gains[0])
        held += int(np.any(np.abs(np.clip(action, -1, 1) - in_force) > 1e-12))  # the rate limit held it back
        guarded += int(np.any(policy.gains != space.gains(in_force)))  # the guard scaled the bandwidth
    assert held > 0 and guarded > 0 and not env.agents and not env.task.sim.diverged


@pytest.mark.slow
def test_torque_policy_commands_the_model_s_action_on_the_training_features(tmp_path):
    """A torque model trained on 4 robots plays ring16 (the features do not depend on l): every step
    the policy's torques are the model's action on the training env's features, times the torque limit."""
    out = _train(tmp_path / "torque", "--mode", "torque", "--eval-every", "0")  # one dev evaluation, at the end
    env = robosync_v0.parallel_env("ring16", duration=0.05)
    policy = load(out)(env)
    features = json.loads((out / "args.json").read_text())["torque_features"]
    assert features == 2  # the default: a low-passed velocity, K-weighted disagreements (agents.learned.TorqueView)
    training = robot_vec_env("RoboSync-v0", 1, seed=1, torque_features=features, normalize_actions=False,
                             scenario="ring16", duration=0.05)  # fmt: skip
    model, venv = _as_trained(out, training)
    obs, _ = env.reset(seed=1)
    policy.reset(seed=1)
    features = venv.reset()
    limit = env.scenario.torque_limit
    for _ in range(env.scenario.n_steps):
        action, _ = model.predict(features, deterministic=True)
        tau = np.stack(list(policy.act(obs).values()))
        np.testing.assert_array_equal(tau, (action.astype(np.float64) * limit).astype(np.float32))
        obs, *_ = env.step(dict(zip(env.agents, tau)))
        features, *_ = venv.step(tau)  # N m (normalize_actions=False): the same float32 torques
    assert env.scenario.n_steps == 50 and not env.agents


@pytest.mark.slow
def test_a_gains_scheduler_trains_on_3_link_arms_and_its_model_refuses_2_link_ones(tmp_path, capsys):
    """A few hundred PPO steps of ``robosync train`` on ``nominal3`` (24-number observation per robot):
    the model loads, acts on 3-link arms and refuses the 2-link ones naming both counts; a mixture of
    joint counts is refused before anything is written."""
    run = tmp_path / "g3"
    args = ["train", "--scenarios", "nominal3", "--num-envs", "2", "--total-timesteps", "256", "--n-steps", "32",
            "--batch-size", "64", "--duration", "0.3", "--reward-start", "0.1", "--eval-every", "0", "--eval-seeds",
            "0", "--eval-scenarios", "nominal3", "--save-every", "256", "--out", str(run)]  # fmt: skip
    assert main(args) == 0
    saved = json.loads((run / "args.json").read_text())
    assert saved["n_joints"] == 3 and PPO.load(run / "model.zip", device="cpu").observation_space.shape == (24,)
    env = robosync_v0.parallel_env("nominal3", duration=0.2)
    r = rollout(env, load(run)(env), seed=0)
    assert r.q.shape[1:] == (4, 3) and np.all(np.isfinite(r.q))
    with pytest.raises(ValueError, match=r"trained for arms of 3 joints; this scenario's arms have 2 joints"):
        load(run)(robosync_v0.parallel_env("nominal", duration=0.2))
    out = tmp_path / "mixed"
    assert main(["train", "--scenarios", "nominal,nominal3", "--out", str(out)]) == 2
    assert "mix arms of [2, 3] joints" in capsys.readouterr().err and not out.exists()


def test_training_episodes_are_train_seeds_after_sb3_seeds_the_env():
    """PPO(seed=s) calls the env's seed(s): every training env still first resets with its train seed,
    the block of ``s`` (two scenarios x two envs per block)."""
    from baselines.train import Args
    from baselines.train.sb3 import make_vec_env

    args = Args(scenarios="nominal,noisy", num_envs=2, seed=3, duration=0.3)
    venv = make_vec_env(args, ["nominal", "noisy"])
    venv.seed(args.seed)
    venv.reset()
    for k, name in enumerate(["nominal", "noisy"]):
        for e in range(2):
            env = robosync_v0.parallel_env(name, duration=0.3)
            env.reset(seed=10012 + 2 * k + e)
            np.testing.assert_array_equal(venv.parts[k].core.world.x[e], env.state())


def test_scenario_weights_scale_a_scenario_s_envs_and_keep_them_on_their_train_seeds():
    """``--scenario-weights noisy=1.5``: noisy's part has 3 envs (12 slots), on the 3 train seeds after
    nominal's 2, also after SB3's ``seed(s)``."""
    from baselines.train import Args
    from baselines.train.sb3 import make_vec_env

    args = Args(scenarios="nominal,noisy", num_envs=2, scenario_weights="noisy=1.5", seed=3, duration=0.3)
    venv = make_vec_env(args, ["nominal", "noisy"])
    assert [p.num_envs for p in venv.parts] == [8, 12] and venv.num_envs == 20
    venv.seed(args.seed)
    venv.reset()
    for k, (name, n) in enumerate([("nominal", 2), ("noisy", 3)]):
        for e in range(n):
            env = robosync_v0.parallel_env(name, duration=0.3)
            env.reset(seed=10015 + 2 * k + e)
            np.testing.assert_array_equal(venv.parts[k].core.world.x[e], env.state())


@pytest.mark.slow
def test_an_interrupted_run_keeps_its_last_checkpoint(tmp_path):
    """Ctrl-C (SIGINT) during training: the run saves what it learned and says it was interrupted."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "baselines.cli", "train", "--scenarios", "nominal", "--num-envs", "8",
           "--total-timesteps", "10000000", "--n-steps", "8", "--batch-size", "128", "--duration", "0.5",
           "--reward-start", "0.1", "--eval-every", "0", "--eval-seeds", "0", "--eval-scenarios", "nominal",
           "--save-every", "256", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 240
    while not (out / "model.zip").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.5)
    assert (out / "model.zip").exists(), proc.stdout.read().decode()[-2000:] if proc.poll() is not None else "no save"
    proc.send_signal(signal.SIGINT)
    text = proc.communicate(timeout=240)[0].decode()
    assert proc.returncode == 0, text[-2000:]
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["interrupted"] is True and 0 < meta["timesteps"] < 10_000_000
    assert "interrupted: saving the model learned so far" in text
    env = robosync_v0.parallel_env("nominal", duration=0.05)
    assert len(rollout(env, load(out)(env), seed=0).t) == 50


def _saved_run(folder, args):
    """A model of ``args`` as ``robosync train`` saves it, untrained, behind a normalization that has seen a few
    steps (so that its statistics are not the defaults): what ``--init-from`` reads, without a training run."""
    from baselines.train.sb3 import build_model, make_vec_env, save

    venv = VecNormalize(make_vec_env(args, args.scenarios.split(",")), gamma=args.gamma)
    venv.reset()
    for _ in range(3):
        venv.step(np.full((venv.num_envs, 4), 0.3, np.float32))
    model = build_model(args, venv, folder)
    save(model, venv, folder, args)
    return model, venv


def test_init_from_starts_a_run_at_a_saved_model_s_weights_and_normalization(tmp_path, capsys):
    """``--init-from``: the new run's policy (log std included) and observation and reward statistics are the
    saved run's, bit for bit, and metadata records the folder's hash; a model of other observation sizes is
    refused at once, naming both shapes, before the reference is scored or anything is written."""
    import dataclasses

    from agents.learned import files_version
    from baselines.train import Args
    from baselines.train.sb3 import build_model, make_vec_env, warm_start

    args = Args(scenarios="nominal", num_envs=2, duration=0.3, space="tuner", reward="log", log_std_init=-2.0)
    source, source_venv = _saved_run(tmp_path / "a", args)
    warm = dataclasses.replace(args, seed=1, log_std_init=-1.0, init_from=str(tmp_path / "a"))
    venv = VecNormalize(make_vec_env(warm, ["nominal"]), gamma=warm.gamma)
    model = build_model(warm, venv, tmp_path / "b")
    assert not np.array_equal(model.policy.log_std.detach(), source.policy.log_std.detach())
    record = warm_start(warm, model, venv)
    assert record == {"folder": str(tmp_path / "a"), "sha256": files_version(tmp_path / "a")}
    want, got = source.policy.state_dict(), model.policy.state_dict()
    assert want.keys() == got.keys() and all(np.array_equal(want[k], got[k]) for k in want)
    for stats in ("obs_rms", "ret_rms"):
        mine, theirs = getattr(venv, stats), getattr(source_venv, stats)
        assert np.array_equal(mine.mean, theirs.mean) and np.array_equal(mine.var, theirs.var)
        assert mine is not theirs and mine.count == theirs.count
    assert np.any(venv.obs_rms.mean != 0.0)

    out = tmp_path / "refused"
    base = ["train", "--scenarios", "nominal", "--space", "tuner", "--reward", "log", "--init-from",
            str(tmp_path / "a"), "--out", str(out)]  # fmt: skip
    assert main([*base, "--history", "2"]) == 2
    err = capsys.readouterr().err
    assert "its model reads observations of shape (20,), this run's envs give (40,)" in err, err
    assert main([*base, "--net-arch", "32"]) == 2
    assert "its policy's hidden layers are [64, 64] wide; give --net-arch 64,64" in capsys.readouterr().err
    assert not out.exists()


def test_warm_log_std_raises_the_saved_log_std_to_its_floor_and_nothing_else(tmp_path, capsys):
    """``--warm-log-std``: each action's log std starts at the larger of the saved one and the floor, every
    other weight is the saved model's, metadata records the log std it started at; without --init-from, or
    for SAC, it is refused."""
    import dataclasses

    from baselines.train import Args
    from baselines.train.sb3 import build_model, make_vec_env, warm_start

    args = Args(scenarios="nominal", num_envs=2, duration=0.3, space="tuner", reward="log", log_std_init=-2.0)
    source, _ = _saved_run(tmp_path / "a", args)
    saved = source.policy.state_dict()
    for floor, want in ((-1.5, [-1.5] * 4), (-3.0, [-2.0] * 4)):
        warm = dataclasses.replace(args, seed=1, init_from=str(tmp_path / "a"), warm_log_std=floor)
        venv = VecNormalize(make_vec_env(warm, ["nominal"]), gamma=warm.gamma)
        model = build_model(warm, venv, tmp_path / "b")
        assert warm_start(warm, model, venv)["warm_log_std"] == want
        got = model.policy.state_dict()
        assert got["log_std"].tolist() == want
        assert all(np.array_equal(saved[k], got[k]) for k in saved if k != "log_std")
    base = ["train", "--scenarios", "nominal", "--space", "tuner", "--reward", "log", "--warm-log-std", "-2",
            "--out", str(tmp_path / "refused")]  # fmt: skip
    assert main(base) == 2
    assert "--warm-log-std applies to a warm start: give --init-from" in capsys.readouterr().err
    assert main([*base, "--init-from", str(tmp_path / "a"), "--algo", "sac"]) == 2
    assert "--warm-log-std raises a PPO model's log std; got --algo sac" in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()


def test_init_from_widens_a_gains_model_whose_frame_the_run_extends_at_its_end(tmp_path):
    """``--init-from`` a gains model without the network's columns into a ``--network-obs`` (and ``--torque-swings``)
    run: the new inputs get zero weights, so the warm model's actions and values on any observation are the
    saved model's on its first columns; their normalization starts at mean 0, variance 1; metadata records the
    widening. A frame that is not an extension at the end (a swings column in front of saved network columns,
    another --history) is still refused."""
    import dataclasses

    import torch

    from baselines.train import Args
    from baselines.train.sb3 import added_gains_columns, build_model, make_vec_env, warm_start

    args = Args(scenarios="nominal", num_envs=2, duration=0.3, space="tuner", reward="log", log_std_init=-2.0)
    source, source_venv = _saved_run(tmp_path / "a", args)
    saved = json.loads((tmp_path / "a" / "args.json").read_text())
    for options, added in (({"network_obs": True}, 3), ({"torque_swings": True}, 1),
                           ({"torque_swings": True, "network_obs": True}, 4)):  # fmt: skip
        warm = dataclasses.replace(args, seed=1, init_from=str(tmp_path / "a"), **options)
        assert added_gains_columns(warm, saved) == added
        venv = VecNormalize(make_vec_env(warm, ["nominal"]), gamma=warm.gamma)
        model = build_model(warm, venv, tmp_path / "b")
        assert warm_start(warm, model, venv)["widened_inputs"] == added
        np.testing.assert_array_equal(venv.obs_rms.mean[:20], source_venv.obs_rms.mean)
        assert venv.obs_rms.mean[20:].tolist() == [0.0] * added and venv.obs_rms.var[20:].tolist() == [1.0] * added
        obs = np.random.default_rng(0).normal(size=(5, 20 + added)).astype(np.float32)
        with torch.no_grad():
            ours = model.policy.predict_values(torch.as_tensor(obs))
            theirs = source.policy.predict_values(torch.as_tensor(obs[:, :20]))
        np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(model.predict(obs, deterministic=True)[0],
                                   source.predict(obs[:, :20], deterministic=True)[0], rtol=1e-6, atol=1e-7)  # fmt: skip
    networked = dict(saved, network_obs=True)
    assert added_gains_columns(dataclasses.replace(args, torque_swings=True, network_obs=True), networked) == 0
    assert added_gains_columns(dataclasses.replace(args, network_obs=True, history=2), saved) == 0
    assert added_gains_columns(dataclasses.replace(args, network_obs=True, space="paper"), saved) == 0
    assert added_gains_columns(args, saved) == 0


def test_a_torque_swings_policy_sees_what_its_training_env_saw(tmp_path):
    """``--torque-swings``: in the PettingZoo env the loaded policy's observation, every decision, is the training
    env's of the same episode (21 wide, bit for bit), and on ``delayed`` under the fast observer the swings
    column is not all 0."""
    from agents.space import TunerSpace
    from baselines.protocol.policies import env_for
    from baselines.train import Args

    args = Args(scenarios="delayed", num_envs=2, duration=0.3, space="tuner", guard=True, reward="log",
                base_gains="agents/artifacts/adaptive/quiet/gains.json", torque_swings=True)  # fmt: skip
    _saved_run(tmp_path / "a", args)
    saved = json.loads((tmp_path / "a" / "args.json").read_text())
    assert saved["torque_swings"] is True
    env = robosync_v0.parallel_env("delayed", duration=0.5)
    factory = load(tmp_path / "a")
    policy = factory(env_for(factory, env))
    seen, normalize = [], policy.normalize
    policy.normalize = lambda o: normalize(seen.append(o.copy()) or o)
    model, venv = _as_trained(tmp_path / "a", robot_vec_env("RoboSyncGains-v0", 1, seed=0, scenario="delayed",
                                                            duration=0.5, space=TunerSpace.from_json(saved["space"]),
                                                            reward="log", swings=True))  # fmt: skip
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    features, swings = venv.reset(), []
    for _ in range(env.scenario.n_steps // policy.steps_per_decision):
        action, _ = model.predict(features, deterministic=True)
        for _ in range(policy.steps_per_decision):
            obs, *_ = env.step(policy.act(obs))
        np.testing.assert_array_equal(seen[-1], venv.get_original_obs())
        assert seen[-1].shape == (4, 21)
        swings.append(seen[-1][:, -1])
        features, *_ = venv.step(action)
    assert len(seen) == 10 and np.max(swings) > 0.0
