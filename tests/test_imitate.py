"""Behaviour cloning before RL (``robosync train --mode torque --teacher pd``, ``baselines.imitate``)."""

import json

import numpy as np
import pytest

from agents.classical import PDController
from agents.learned import TorquePolicy, TorqueView, load
from baselines.cli import main
from baselines.protocol.policies import load_policy
from envs import robosync_v0


@pytest.mark.slow
def test_a_cloned_torque_policy_commands_what_its_teacher_does(tmp_path):
    """Two DAgger rounds on ``nominal`` (100 epochs each, ``--bc-learning-rate 5e-3``) and no RL to speak of
    (64 steps at a learning rate of 1e-9): on the first training episode (train seed 10000), driven by the
    ``pd`` teacher, the student's torques are the teacher's to a few percent of the torque limit; the run
    records the rounds and scores the clone before RL (timestep 0)."""
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    out = tmp_path / "run"
    args = ["train", "--mode", "torque", "--teacher", "pd", "--scenarios", "nominal", "--num-envs", "2",
            "--bc-rounds", "2", "--bc-steps", "400", "--bc-epochs", "100", "--bc-learning-rate", "5e-3",
            "--total-timesteps", "64", "--n-steps", "8",
            "--batch-size", "64", "--duration", "0.4", "--reward-start", "0.1", "--eval-every", "0",
            "--eval-seeds", "0", "--eval-scenarios", "nominal", "--learning-rate", "1e-9", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    meta = json.loads((out / "metadata.json").read_text())
    rounds = meta["behaviour_cloning"]
    assert [r["samples"] for r in rounds] == [3200, 6400] and rounds[-1]["mse"] < 0.005
    assert (out / "eval.csv").read_text().splitlines()[1].startswith("0,")
    env = robosync_v0.parallel_env("nominal", duration=0.4)
    student, teacher = load(out)(env), load_policy("pd")(env)
    assert isinstance(student, TorquePolicy) and student.view.version == 2
    obs, _ = env.reset(seed=10000)
    student.reset()
    teacher.reset()
    gaps = []
    while env.agents:
        mine, theirs = student.act(obs), teacher.act(obs)
        limit = env.scenario.torque_limit
        gaps += [np.abs(mine[a] - np.clip(theirs[a], -limit, limit)).mean() / limit for a in env.agents]
        obs, *_ = env.step(theirs)
    assert np.mean(gaps) < 0.05, np.mean(gaps)


@pytest.mark.slow
def test_the_teacher_labels_3_link_arms_with_3_torques_per_robot(tmp_path):
    """DAgger on ``nominal3``: the teacher's torques are labelled per joint (3 a robot, 4 robots, 2 envs),
    and the clone commands 3-link arms. ``--total-timesteps 0``: the clone alone, scored on dev once, saved as
    the run's model and its ``best/``."""
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    out = tmp_path / "run"
    args = ["train", "--mode", "torque", "--teacher", "pd", "--scenarios", "nominal3", "--num-envs", "2",
            "--bc-rounds", "1", "--bc-steps", "100", "--bc-epochs", "2", "--total-timesteps", "0", "--n-steps", "8",
            "--batch-size", "64", "--duration", "0.4", "--reward-start", "0.1", "--eval-every", "0",
            "--eval-seeds", "0", "--eval-scenarios", "nominal3", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    meta = json.loads((out / "metadata.json").read_text())
    assert [r["samples"] for r in meta["behaviour_cloning"]] == [800] and meta["timesteps"] == 0
    assert [line.split(",")[0] for line in (out / "eval.csv").read_text().splitlines()[1:]] == ["0"]
    assert (out / "model.zip").is_file() and (out / "best" / "model.zip").is_file() and (out / "curve.png").is_file()
    env = robosync_v0.parallel_env("nominal3", duration=0.05)
    obs, _ = env.reset(seed=0)
    assert {a.shape for a in load(out)(env).act(obs).values()} == {(3,)}


def test_a_teacher_must_be_a_blind_built_in_and_torque_mode(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--mode", "torque", "--teacher", "oracle", "--out", str(out)]) == 2
    assert "--teacher must be a built-in policy that is not privileged" in capsys.readouterr().err
    assert main(["train", "--mode", "gains", "--teacher", "pd", "--out", str(out)]) == 2
    assert "--teacher clones a torque policy before PPO" in capsys.readouterr().err
    assert main(["train", "--mode", "torque", "--total-timesteps", "0", "--out", str(out)]) == 2  # RL needs steps
    assert "--total-timesteps must be >= 1" in capsys.readouterr().err
    assert not out.exists()


def test_feature_set_2_holds_what_the_pd_teacher_reads():
    """Along a pd episode of ring16 (sensor noise off, 16 robots on a ring): the low-passed velocity of
    the features is the pd's own velocity estimate, and the coupling sums are eq. (6)'s, so the teacher's
    torque is a function of the student's inputs."""
    env = robosync_v0.parallel_env("ring16", duration=0.05)
    pd, view = PDController(env.scenario), TorqueView(1, env.scenario, 2)
    obs, _ = env.reset(seed=3)
    pd.reset()
    K = env.scenario.coupling_array
    while env.agents:
        action = pd.act(obs)
        f = view(np.stack([obs[a] for a in env.agents])[None])[0].astype(np.float64)
        q, dy_d = f[:, 14:16], f[:, 6:8]
        np.testing.assert_allclose(f[:, 2:4] + dy_d, pd.velocity, rtol=1e-5, atol=1e-4)
        sums = K.sum(axis=1)[:, None] * q - K @ q
        np.testing.assert_allclose(f[:, 10:12], sums, rtol=1e-5, atol=1e-5)
        obs, *_ = env.step(action)



class _Bottleneck:
    """An SB3-like policy (``mlp_extractor`` and ``action_net``) whose mean action is a rank-1 linear map of the
    features: one hidden unit that the joints share, starting at a zero action."""

    def __init__(self, seed: int = 0):
        torch = pytest.importorskip("torch")
        torch.manual_seed(seed)
        self.mlp_extractor = torch.nn.Module()
        self.mlp_extractor.policy_net = torch.nn.Linear(2, 1, bias=False)
        self.mlp_extractor.forward_actor = self.mlp_extractor.policy_net
        self.action_net = torch.nn.Linear(1, 2, bias=False)
        torch.nn.init.zeros_(self.action_net.weight)


def test_the_per_joint_label_scale_weighs_each_joint_s_error_over_its_rms_label():
    """``--bc-label-scale per-joint``: the loss is each joint's error over its RMS label (the first epoch's, from a
    zero mean action, is exactly 1 a joint), where the plain one is the labels' mean square. With one hidden unit
    for two joints that need different features, the plain fit serves the joint with 100 times larger labels
    and leaves the other at its full RMS; the scaled one weighs both alike (each at about 1/sqrt(2) of its RMS)."""
    torch = pytest.importorskip("torch")
    from baselines.imitate import fit, label_scales

    rng = np.random.default_rng(0)
    X = rng.normal(size=(1024, 2)).astype(np.float32)
    Y = np.stack([0.5 * X[:, 0], 0.005 * X[:, 1]], axis=1).astype(np.float32)
    scale = label_scales(Y)
    np.testing.assert_allclose(scale, np.sqrt(np.mean(np.square(Y.astype(np.float64)), axis=0)))
    first = fit(_Bottleneck(), X, Y, 1, np.random.default_rng(0), batch_size=1024, learning_rate=1e-9, scale=scale)
    assert first == pytest.approx(1.0, rel=1e-5)
    plain = fit(_Bottleneck(), X, Y, 1, np.random.default_rng(0), batch_size=1024, learning_rate=1e-9)
    assert plain == pytest.approx(np.mean(np.square(Y)), rel=1e-5)
    relative = {}
    for name, s in (("plain", None), ("per-joint", scale)):
        policy = _Bottleneck()
        fit(policy, X, Y, 300, np.random.default_rng(0), batch_size=128, learning_rate=1e-2, scale=s)
        with torch.no_grad():
            error = policy.action_net(policy.mlp_extractor.forward_actor(torch.as_tensor(X))).numpy() - Y
        relative[name] = np.sqrt(np.mean(np.square(error), axis=0)) / scale
    assert relative["plain"][0] < 0.05 and relative["plain"][1] > 0.95, relative
    assert np.all(np.abs(relative["per-joint"] - np.sqrt(0.5)) < 0.1), relative


def test_the_store_is_normalized_block_by_block_to_the_bits_of_one_pass():
    """``imitate.normalized`` (blocks of rows, for a store of millions of samples) equals ``VecNormalize``'s one pass
    over the whole store cast to float32, in every bit, clipping included, whatever the block size."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from baselines.imitate import normalized

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), norm_reward=False, clip_obs=3.0)
    rng = np.random.default_rng(1)
    X = (rng.normal(size=(1000, 3)) * [1.0, 5.0, 0.01]).astype(np.float32)
    venv.obs_rms.mean, venv.obs_rms.var = X.astype(np.float64).mean(axis=0), X.astype(np.float64).var(axis=0)
    whole = venv.normalize_obs(X).astype(np.float32)
    assert np.abs(whole).max() == 3.0  # some entries clipped
    for rows in (7, 999, 1000, 4096):
        blocks = normalized(venv, X, rows)
        assert blocks.dtype == np.float32 and np.array_equal(blocks.view(np.uint32), whole.view(np.uint32)), rows
