"""Smoke runs of ``robosync train`` on tiny budgets (8 batched envs), and the saved models as leaderboard policies."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.learned import load  # noqa: E402
from baselines.cli import main  # noqa: E402
from baselines.rollout import rollout  # noqa: E402
from envs import robosync_v0  # noqa: E402


def _train(out, *extra):
    args = ["train", "--scenarios", "nominal", "--num-envs", "8", "--total-timesteps", "512", "--n-steps", "8",
            "--batch-size", "128", "--duration", "0.5", "--reward-start", "0.1", "--eval-every", "256",
            "--eval-seeds", "0", "--eval-scenarios", "nominal", "--save-every", "256", "--out", str(out), *extra]  # fmt: skip
    assert main(args) == 0
    return out


@pytest.fixture(scope="module")
def gains_run(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("gains"))


def test_train_writes_checkpoints_curve_and_metadata(gains_run):
    for name in ("args.json", "model.zip", "vecnormalize.pkl", "eval.csv", "curve.png", "metadata.json",
                 "best/model.zip", "best/vecnormalize.pkl"):  # fmt: skip
        assert (gains_run / name).stat().st_size > 0, name
    meta = json.loads((gains_run / "metadata.json").read_text())
    assert meta["seed"] == 0 and meta["timesteps"] >= 512 and meta["versions"]["stable-baselines3"]
    rows = (gains_run / "eval.csv").read_text().splitlines()
    assert rows[0] == "timesteps,wall_s,dev_score,nominal" and len(rows) >= 3
    assert all(np.isfinite(float(r.split(",")[2])) for r in rows[1:])
    assert list((gains_run / "tb").iterdir()), "TensorBoard events"


def test_saved_gains_model_is_a_leaderboard_policy(gains_run):
    env = robosync_v0.parallel_env("nominal", duration=0.3)
    policy = load(gains_run / "best")(env)
    r = rollout(env, policy, seed=0)
    assert len(r.t) == 300 and not r.diverged
    assert policy.gains.shape == (4, 4) and np.all(policy.gains > 0)


def test_torque_mode_trains_and_plays(tmp_path):
    out = _train(tmp_path / "torque", "--mode", "torque")
    env = robosync_v0.parallel_env("ring16", duration=0.05)  # features do not depend on l
    r = rollout(env, load(out)(env), seed=1)
    assert len(r.t) == 50 and np.all(np.abs(r.applied) <= env.scenario.torque_limit)


def test_bad_arguments_are_one_line_errors_and_leave_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--algo", "dqn", "--out", str(out)]) == 2
    assert "unknown --algo 'dqn'" in capsys.readouterr().err
    assert main(["train", "--scenarios", "papr", "--out", str(out)]) == 2
    assert "--scenarios must be all or" in capsys.readouterr().err
    assert main(["train", "--eval-seeds", "1000", "--out", str(out)]) == 2
    assert "never sees test seeds" in capsys.readouterr().err
    assert not out.exists()


def test_help_shows_each_option_s_docstring(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    assert "slot decisions to train for" in out and "ppo or sac (default 'ppo')" in out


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
