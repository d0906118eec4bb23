"""Smoke run of ``robosync train`` on a tiny budget, and the trained model as a leaderboard policy."""

import json

import numpy as np
import pytest

from agents.learned import load
from baselines.cli import main
from baselines.rollout import rollout
from envs import robosync_v0


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    args = ["train", "--scenario", "nominal", "--timesteps", "64", "--duration", "0.5", "--save-every", "32",
            "--eval-seeds", "0", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    return out


def test_train_writes_model_and_evaluation(run_dir):
    for name in ("args.json", "model.zip", "eval.json", "progress.csv"):
        assert (run_dir / name).stat().st_size > 0, name
    result = json.loads((run_dir / "eval.json").read_text())
    assert set(result) == {"learned", "paper_gains"}
    assert all(np.isfinite(r["mean_return"]) and r["mean_return"] < 0 for r in result.values())


def test_trained_model_runs_as_a_policy(run_dir):
    env = robosync_v0.parallel_env("nominal", duration=0.3)
    policy = load(run_dir)(env)
    r = rollout(env, policy, seed=0)
    assert len(r.t) == 300 and not r.diverged
    assert policy.controller.observer.L > 0


def test_unknown_algo_is_a_clear_error(tmp_path, capsys):
    assert main(["train", "--algo", "dqn", "--out", str(tmp_path)]) == 2
    assert "unknown --algo 'dqn'" in capsys.readouterr().err


def test_help_shows_each_option_s_docstring(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    assert "decisions to train for" in out and "ppo or sac (default 'ppo')" in out
