"""``robosync train --backend rllib`` on a tiny budget, and its checkpoint as a leaderboard policy.

Marked ``ray``: needs the ``[ray]`` extra (skipped without it; CI runs it in a venv of its own).
"""

import csv
import json

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import torch  # noqa: E402

from agents.learned import load, load_actor  # noqa: E402
from baselines.cli import main  # noqa: E402
from baselines.protocol.episodes import check_scenario, run_policy  # noqa: E402
from baselines.protocol.policies import load_policy  # noqa: E402
from baselines.train.rllib import actor_of  # noqa: E402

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
