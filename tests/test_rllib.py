"""``robosync train --backend rllib`` on a tiny budget, and its checkpoint as a leaderboard policy; its LSTM
(``--algo recurrent-ppo``) and centralized critic (``--centralized-critic``) modules and their portable actors.

Marked ``ray``: needs the ``[ray]`` extra (skipped without it; CI runs it in a venv of its own).
"""

import csv
import json

import gymnasium
import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import torch  # noqa: E402

from agents.learned import MLPActor, load, load_actor, save_actor  # noqa: E402
from agents.recurrent import RecurrentActor  # noqa: E402
from baselines.cli import main  # noqa: E402
from baselines.protocol.episodes import check_scenario, run_policy  # noqa: E402
from baselines.protocol.policies import load_policy  # noqa: E402
from baselines.train.config import Args  # noqa: E402
from baselines.train.rllib_models import CentralCriticModule, actor_of, model_config  # noqa: E402

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rllib") / "run"
    args = ["train", "--backend", "rllib", "--scenarios", "nominal", "--num-env-runners", "1", "--envs-per-runner",
            "2", "--total-timesteps", "256", "--n-steps", "16", "--batch-size", "64", "--duration", "2.0",
            "--eval-every", "128", "--save-every", "128", "--eval-seeds", "0", "--eval-scenarios", "nominal",
            "--address", "local", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    return out


def test_rllib_writes_the_sb3_backend_s_outputs(run):
    for name in ("args.json", "actor.npz", "eval.csv", "curve.png", "metadata.json", "best/actor.npz", "checkpoint"):
        assert (run / name).exists(), name
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["args"]["backend"] == "rllib" and meta["timesteps"] >= 256 and meta["versions"]["ray"]
    assert meta["seeds"]["train"] == [10000, 10001]  # two envs on the one runner, train seeds only
    rows = list(csv.DictReader(open(run / "eval.csv")))
    assert [int(r["timesteps"]) for r in rows][0] == 0 and len(rows) >= 3
    # the starting point is the reference's gains but for the head's 1 % initial weights
    assert abs(float(rows[0]["dev_score"]) - 1.0) < 0.1


def test_the_checkpoint_is_a_leaderboard_policy_with_the_curve_s_score(run):
    """``best/`` loads through ``agents.learned`` (no Ray needed) and scores what the curve's best row says."""
    rows = list(csv.DictReader(open(run / "eval.csv")))
    best = min(float(r["dev_score"]) for r in rows)
    factory = load(run / "best")
    J = [r["J"] for r in run_policy("learned", factory, "nominal", check_scenario("nominal", {}), (0,), {})]
    ref = [r["J"] for r in run_policy("reference", load_policy("reference"), "nominal", check_scenario("nominal", {}),
                                      (0,), {})]  # fmt: skip
    assert J[0] / ref[0] == pytest.approx(best, rel=1e-12)


def test_the_exported_actor_is_the_module_s_mean_action():
    """``actor_of`` against RLlib's own forward pass of a fresh module: the mean half of the action inputs."""
    import gymnasium
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
    from ray.rllib.core.columns import Columns

    space = gymnasium.spaces.Box(-np.inf, np.inf, (18,), np.float32)
    model = {"fcnet_hiddens": [64, 64], "fcnet_activation": "tanh", "vf_share_layers": False, "free_log_std": True}
    module = DefaultPPOTorchRLModule(observation_space=space, action_space=gymnasium.spaces.Box(-1, 1, (4,)),
                                     model_config=model)  # fmt: skip
    x = np.random.default_rng(0).normal(0.0, 2.0, (64, 18)).astype(np.float32)
    with torch.no_grad():
        want = module.forward_inference({Columns.OBS: torch.from_numpy(x)})[Columns.ACTION_DIST_INPUTS][:, :4].numpy()
    got, _ = actor_of(module).predict(x)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_actor_npz_round_trips(run):
    actor, normalize = load_actor(run / "actor.npz")
    assert len(actor.weights) == 3 and actor.n_out == 4 and normalize.rms.mean.shape == (18,)


OBS = gymnasium.spaces.Box(-np.inf, np.inf, (18,), np.float32)  # the gains observation of 2-joint arms
ACTIONS = gymnasium.spaces.Box(-1, 1, (4,))


def _jiggled(module):
    """``module`` with every weight moved by noise (its biases no longer zero), so that every layer counts."""
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    return module


def test_the_lstm_actor_is_the_module_s_mean_action_over_a_sequence(tmp_path):
    """RLlib's LSTM module (tanh tokenizer, LSTM, head of means and log stds) over 40 steps of 5 robots, its state
    carried from one call to the next, against agents.recurrent's float64 forward pass step by step: within 1e-5;
    the same actor after a round trip through actor.npz."""
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
    from ray.rllib.core.columns import Columns

    args = Args(backend="rllib", algo="recurrent-ppo", net_arch="32,16", lstm_hidden=8)
    module = _jiggled(DefaultPPOTorchRLModule(observation_space=OBS, action_space=ACTIONS,
                                              model_config=model_config(args)))  # fmt: skip
    x = np.random.default_rng(0).normal(0.0, 2.0, (5, 40, 18)).astype(np.float32)
    state = torch.utils._pytree.tree_map(lambda s: s[None].repeat(5, 1, 1), module.get_initial_state())
    want = []
    with torch.no_grad():
        for part in (x[:, :15], x[:, 15:]):
            out = module.forward_inference({Columns.OBS: torch.from_numpy(part), Columns.STATE_IN: state})
            state = out[Columns.STATE_OUT]
            want.append(out[Columns.ACTION_DIST_INPUTS][..., :4].numpy())
    want = np.concatenate(want, axis=1)
    actor = actor_of(module)
    assert isinstance(actor, RecurrentActor) and actor.n_in == 18 and actor.n_out == 4 and len(actor.pre[0]) == 2
    got = np.stack([actor.predict(x[:, t])[0] for t in range(40)], axis=1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    assert np.abs(want[:, 1:] - want[:, :1]).max() > 1e-2  # the memory moves the actions
    save_actor(tmp_path / "actor.npz", actor, np.zeros(18), np.ones(18))
    again, _ = load_actor(tmp_path / "actor.npz")
    np.testing.assert_array_equal(np.stack([again.predict(x[:, t])[0] for t in range(40)], axis=1), got)


def test_the_centralized_critic_s_actor_reads_only_its_robot_s_columns():
    """:class:`CentralCriticModule` on 4 robots' columns: the action inputs (inference and training) do not move
    with the other robots' columns, the values do; the exported MLP actor of 18 inputs is the mean action."""
    from ray.rllib.core.columns import Columns

    args = Args(backend="rllib", centralized_critic=True, net_arch="16,16")
    wide = gymnasium.spaces.Box(-np.inf, np.inf, (72,), np.float32)
    module = _jiggled(CentralCriticModule(observation_space=wide, action_space=ACTIONS,
                                          model_config=model_config(args, blind=18)))  # fmt: skip
    x = np.random.default_rng(1).normal(0.0, 2.0, (64, 72)).astype(np.float32)
    other = x.copy()
    other[:, 18:] += np.random.default_rng(2).normal(0.0, 3.0, (64, 54)).astype(np.float32)
    with torch.no_grad():
        seen = [{Columns.OBS: torch.from_numpy(a)} for a in (x, other)]
        inputs = [module.forward_inference(b)[Columns.ACTION_DIST_INPUTS].numpy() for b in seen]
        trained = [module.forward_train(b)[Columns.ACTION_DIST_INPUTS].numpy() for b in seen]
        values = [module.compute_values(b).numpy() for b in seen]
    np.testing.assert_array_equal(inputs[0], inputs[1])
    np.testing.assert_array_equal(trained[0], inputs[0])
    assert np.abs(values[0] - values[1]).min() > 0  # the critic reads every robot
    actor = actor_of(module)
    assert isinstance(actor, MLPActor) and actor.weights[0].shape == (16, 18)
    np.testing.assert_allclose(actor.predict(x[:, :18])[0], inputs[0][:, :4], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="reads more than the actor's 18 columns"):
        CentralCriticModule(observation_space=OBS, action_space=ACTIONS, model_config=model_config(args, blind=18))


def test_the_centralized_critic_s_env_appends_the_other_robots_observations():
    """A training env of ``nominal`` (4 robots) with and without the critic's columns, from the same seed: each
    robot's observation, then those of robots i+1, i+2, i+3 (mod 4), normalized alike."""
    from ray.rllib.env.env_context import EnvContext

    from baselines.train.rllib import make_train_env

    config = {"scenarios": ["nominal"], "seeds": [[10000]], "envs_per_runner": 1, "reward_scales": [1.0],
              "env_kwargs": [{"duration": 2.0}], "obs_mean": np.full(18, 0.5), "obs_var": np.full(18, 4.0)}  # fmt: skip
    plain = make_train_env(EnvContext({**config, "robots": 0}, worker_index=0, vector_index=0))
    central = make_train_env(EnvContext({**config, "robots": 4}, worker_index=0, vector_index=0))
    assert central.observation_space["robot_0"].shape == (72,)
    zero = {a: np.zeros(4, np.float32) for a in plain.possible_agents}
    for a, b in zip(plain.reset()[:1] + (plain.step(zero)[0],), central.reset()[:1] + (central.step(zero)[0],)):
        names = list(a)
        for i, name in enumerate(names):
            ring = np.concatenate([a[names[(i + j) % 4]] for j in range(4)])
            np.testing.assert_array_equal(b[name], ring)
            assert central.observation_space[name].contains(b[name].astype(np.float32))


TINY = ["train", "--backend", "rllib", "--scenarios", "nominal", "--num-env-runners", "0", "--envs-per-runner", "2",
        "--total-timesteps", "256", "--n-steps", "16", "--batch-size", "64", "--duration", "2.0", "--net-arch", "16",
        "--eval-every", "0", "--save-every", "100000", "--eval-seeds", "0", "--eval-scenarios", "nominal",
        "--address", "local"]  # fmt: skip
LEARNERS = {"lstm": ["--algo", "recurrent-ppo", "--lstm-hidden", "8", "--max-seq-len", "8"],
            "central": ["--centralized-critic"]}  # fmt: skip


@pytest.fixture(scope="module", params=list(LEARNERS))
def learner_run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param) / "run"
    assert main([*TINY, *LEARNERS[request.param], "--out", str(out)]) == 0
    return request.param, out


def test_a_learner_s_run_is_a_blind_leaderboard_policy_with_the_curve_s_score(learner_run):
    """An LSTM and a centralized-critic run: ``best/`` loads through ``agents.learned`` (no Ray) as a policy of the
    18 blind gains inputs, scores what the curve says, and the leaderboard's blind view gives the same records
    batched and episode by episode (the LSTM's memory one per robot of every env)."""
    from baselines.protocol.episodes import run_episode

    kind, run = learner_run
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["args"]["algo"] == ("recurrent-ppo" if kind == "lstm" else "ppo") and meta["timesteps"] >= 256
    assert meta["args"]["centralized_critic"] is (kind == "central")
    actor, normalize = load_actor(run / "best" / "actor.npz")
    assert isinstance(actor, RecurrentActor if kind == "lstm" else MLPActor) and normalize.rms.mean.shape == (18,)
    rows = list(csv.DictReader(open(run / "eval.csv")))
    factory = load(run / "best")
    sc = check_scenario("nominal", {})
    J = run_policy("learned", factory, "nominal", sc, (0,), {})[0]["J"]
    ref = run_policy("reference", load_policy("reference"), "nominal", sc, (0,), {})[0]["J"]
    assert J / ref == pytest.approx(min(float(r["dev_score"]) for r in rows), rel=1e-12)
    short = check_scenario("nominal", {"duration": 1.2})
    batched = run_policy("learned", factory, "nominal", short, [0, 1], {})
    alone = [run_episode("learned", factory, "nominal", short, s, {}) for s in (0, 1)]
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in batched] == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in alone]  # fmt: skip
    assert all(r["error"] is None and np.isfinite(r["J"]) for r in batched)
