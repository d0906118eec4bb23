"""``robosync train`` without training: its checks, the dev scenarios it picks, and the training reward's
shaping (the window, the failure cost, the log reward, the per-scenario weights) on constructed cases.
None of these needs the ``[rl]`` extra."""

import math
import os
import signal
from types import SimpleNamespace

import numpy as np
import pytest

from agents.schedule import GainsCore, log_reward
from baselines.cli import main
from baselines.protocol.outputs import ctrl_c_held
from baselines.train import Args, check
from baselines.train import cli as train_cli
from baselines.train.dev import reward_scales, tuned_dev_score
from envs.robosync.core import charge_failures, delay_rewards
from envs.robosync.suites import SUITES


def test_bad_arguments_are_one_line_errors_and_leave_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--algo", "dqn", "--out", str(out)]) == 2
    assert "unknown --algo 'dqn'" in capsys.readouterr().err
    assert main(["train", "--scenarios", "papr", "--out", str(out)]) == 2
    assert "--scenarios must be all or" in capsys.readouterr().err
    assert main(["train", "--eval-seeds", "1000", "--out", str(out)]) == 2
    assert "--eval-seeds must be dev seeds (0-4" in (err := capsys.readouterr().err)
    assert "got test seed 1000 (the leaderboard's only: never learned or chosen on)" in err
    assert main(["train", "--eval-seeds", "train:2", "--out", str(out)]) == 2
    assert "got train seeds 10000, 10001 (what tuning and training learn from)" in capsys.readouterr().err
    assert main(["train", "--seed", "1000", "--out", str(out)]) == 2  # 8 scenarios x 8 envs: 156 blocks of train
    assert "--seed must be 0-155 here" in capsys.readouterr().err
    assert main(["train", "--mode", "torque", "--teacher", "pd", "--bc-learning-rate", "0", "--out", str(out)]) == 2
    assert "--bc-learning-rate must be a number > 0, got 0.0" in capsys.readouterr().err
    assert main(["train", "--mode", "torque", "--teacher", "pd", "--bc-label-scale", "joint", "--out", str(out)]) == 2
    assert "unknown --bc-label-scale 'joint'; valid: none, per-joint" in capsys.readouterr().err
    assert not out.exists()


def test_help_shows_each_option_s_docstring(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = " ".join(capsys.readouterr().out.split())  # the help's lines joined
    assert "slot decisions to train for" in out and "ppo, sac or recurrent" in out and "(default 'ppo')" in out


def test_the_dev_scenarios_follow_the_training_arms_and_the_run_says_which(tmp_path, monkeypatch, capsys):
    """``--eval-scenarios all`` (the default) is suite v0's eight for 2-joint arms and the suite's scenarios
    of the training arms' joint count otherwise; a joint-count mistake names only the scenarios the user
    gave; the run prints which dev scenarios it evaluates on, and why, before any work."""
    assert check(Args(scenarios="nominal"))["eval"] == list(SUITES["v0"].names)
    assert check(Args(scenarios="nominal3"))["eval"] == ["nominal3", "ring3link"]
    assert check(Args(scenarios="nominal3", mode="torque"))["eval"] == ["nominal3"]  # its 4-robot ones
    assert check(Args(scenarios="nominal3", eval_scenarios="ring3link"))["eval"] == ["ring3link"]
    out = tmp_path / "run"
    assert main(["train", "--scenarios", "nominal,nominal3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--scenarios mix arms of [2, 3] joints (nominal: 2, nominal3: 3)" in err and "noisy" not in err, err
    assert main(["train", "--scenarios", "nominal3", "--eval-scenarios", "nominal,noisy", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--eval-scenarios nominal,noisy are scenarios of 2-joint arms; the training scenarios' arms have 3" in err

    def no_work(*args, **kwargs):
        raise ValueError("stopped before the reference is scored")

    monkeypatch.setattr(train_cli, "DevScore", no_work)
    assert main(["train", "--scenarios", "nominal3", "--num-envs", "1", "--out", str(out)]) == 2  # [rl] or not
    said = capsys.readouterr().out
    assert "dev evaluations on nominal3, ring3link (--eval-scenarios all: suite v1's scenarios of 3-joint arms)" in said
    assert not out.exists()


def test_the_tuned_line_is_drawn_only_where_it_is_comparable():
    suite = list(SUITES["v0"].names)
    assert 0 < tuned_dev_score(suite[::-1], (0, 1, 2, 3, 4)) < 1  # the committed set's dev score, any order
    assert tuned_dev_score(suite[:2], (0, 1, 2, 3, 4)) is None  # other scenarios
    assert tuned_dev_score(suite, (0, 1)) is None  # other seeds


def test_a_ctrl_c_during_a_save_waits_for_the_save_to_finish(tmp_path):
    """The race the interrupted-run test once lost: Ctrl-C landing inside ``model.save``. The save (here a
    stand-in that signals itself mid-write) completes, then the KeyboardInterrupt comes, and the handler
    in force before is back."""
    before = signal.getsignal(signal.SIGINT)
    written = []
    with pytest.raises(KeyboardInterrupt):
        with ctrl_c_held():
            written.append("first half")
            os.kill(os.getpid(), signal.SIGINT)
            written.append("second half")
    assert written == ["first half", "second half"] and signal.getsignal(signal.SIGINT) is before
    with ctrl_c_held():  # no signal: nothing raised
        written.append("again")
    assert written[-1] == "again"


def test_the_reward_shaping_on_constructed_cases():
    """Each term of the training reward's shaping against numbers worked out by hand."""
    # the log reward of a 0.05 s period: log10(1 rad^2 / mean cost), 0 at 1 rad off, 12 (the floor) at none
    summed = np.array([[-0.01, -0.05, 0.0, -5e-5]])  # mean costs 0.2, 1, 0 and 1e-3 rad^2
    np.testing.assert_allclose(log_reward(summed, np.array([[0.05]])), [[0.69897000433, 0.0, 12.0, 3.0]],
                               rtol=1e-9, atol=1e-9)  # fmt: skip
    # rewards count from t_on + reward_start: an env whose clock is before it earns nothing
    rewards = delay_rewards(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]), np.array([0.5, 1.0, 1.5]), 1.0)
    np.testing.assert_array_equal(rewards, [[0.0, 0.0], [3.0, 4.0], [5.0, 6.0]])
    # an env diverging at this step pays failure_cost per second it had left (3 s episode, diverged at 1 s);
    # one that diverged at an earlier step, or not at all, pays nothing more
    world = SimpleNamespace(diverged=np.array([True, True, False]), flags=np.array([[1], [0], [1]]),
                            t=np.array([1.0, 2.0, 0.5]), scenario=SimpleNamespace(duration=3.0))  # fmt: skip
    np.testing.assert_array_equal(charge_failures(np.zeros((3, 2)), world, 0.5), [[-1.0, -1.0], [0, 0], [0, 0]])
    np.testing.assert_array_equal(charge_failures(np.zeros(3), world, 2.0), [-4.0, 0.0, 0.0])
    # each scenario weighed by 1 / (the reference's mean dev J)^2: J of 0.01 and 0.03 rad -> 1 / 0.02^2
    assert reward_scales({"a": [0.01, 0.03], "b": [0.5]}, ["b", "a"]) == pytest.approx([4.0, 2500.0], rel=1e-12)
    assert reward_scales({"a": [0.01, 0.03]}, ["a"], scale=False) == [1.0]


def test_a_gains_core_rewards_nothing_before_the_window_and_the_log_of_the_squared_after():
    """``nominal`` (t_on = 0) with ``reward_start`` 0.125 s, 0.05 s periods of the zero action: the two periods
    that end before 0.125 s earn 0, every later one ``-dt (e^2 + ...)`` summed (< 0) per robot, and the log
    reward of the same episode is ``log10(period / -summed)`` of those sums (floored at 1e-12 rad^2)."""
    cores = {r: GainsCore("nominal", 1, decision_dt=0.05, per_robot=True, reward_start=0.125, reward=r, duration=0.3)
             for r in ("squared", "log")}  # fmt: skip
    for core in cores.values():
        core.reset(0, np.random.default_rng(7))
    zero, one, periods = np.zeros((1, 4, 4)), np.ones(1, dtype=bool), 0
    while not cores["squared"].truncated()[0]:
        for core in cores.values():
            core.step(zero, one)
        squared, logged = cores["squared"].robot_rewards()[0], cores["log"].robot_rewards()[0]
        periods += 1
        if periods <= 2:
            assert np.all(squared == 0.0) and np.all(logged == 0.0)
            continue
        assert np.all(squared < 0.0)
        np.testing.assert_allclose(logged, [-math.log10(-s / 0.05 + 1e-12) for s in squared], rtol=1e-12)
        assert cores["squared"].joint_rewards()[0] == pytest.approx(squared.sum(), rel=1e-12)
    assert periods == 6


def test_init_from_refuses_a_folder_without_a_model_or_of_another_mode_before_anything_is_built(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--mode", "torque", "--init-from", "agents/artifacts/ppo-gains", "--out", str(out)]) == 2
    assert "holds a --mode gains model; this run is --mode torque" in capsys.readouterr().err
    assert main(["train", "--init-from", str(tmp_path), "--out", str(out)]) == 2
    assert "no args.json, model.zip, vecnormalize.pkl there" in capsys.readouterr().err
    assert main(["train", "--init-from", "agents/artifacts/ppo-gains", "--backend", "rllib", "--out", str(out)]) == 2
    assert "--init-from starts an SB3 run" in capsys.readouterr().err
    assert not out.exists()


def test_scenario_weights_set_each_scenario_s_env_count_and_train_seeds(capsys):
    """``--scenario-weights NAME=W``: the scenario trains on round(W x num-envs) envs, on its own consecutive
    train seeds; the others keep num-envs; without it the plan is the unweighted one; a bad weight, an unknown
    or untrained name, a count that rounds to 0 and the RLlib backend are refused, and args.json records it."""
    import json

    from baselines.train.config import envs_per_scenario
    from baselines.train.runfolder import saved_args

    plain = Args(scenarios="nominal,saturated,ring16", num_envs=2)
    assert envs_per_scenario(plain, ["nominal", "saturated", "ring16"]) == [2, 2, 2]
    assert check(plain)["train_seeds"] == [range(10000, 10002), range(10002, 10004), range(10004, 10006)]
    weighted = Args(scenarios="nominal,saturated,ring16", num_envs=2, scenario_weights="saturated=2,ring16=0.5", seed=1)
    assert envs_per_scenario(weighted, ["nominal", "saturated", "ring16"]) == [2, 4, 1]
    assert check(weighted)["train_seeds"] == [range(10007, 10009), range(10009, 10013), range(10013, 10014)]
    assert json.loads(saved_args(weighted))["scenario_weights"] == "saturated=2,ring16=0.5"
    for text, message in (("noisy=2", "each NAME one of the training scenarios (nominal, saturated, ring16)"),
                          ("saturated=0", "W a number > 0; got 'saturated=0'"),
                          ("saturated", "got 'saturated'"), ("ring16=0.2", "gives ring16 no env")):  # fmt: skip
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
            check(Args(scenarios="nominal,saturated,ring16", num_envs=2, scenario_weights=text))
    with pytest.raises(ValueError, match="--scenario-weights trains with --backend sb3"):
        check(Args(backend="rllib", scenario_weights="nominal=2"))
    assert main(["train", "--scenario-weights", "paper=-1", "--out", "unused"]) == 2
    assert "--scenario-weights takes NAME=W" in capsys.readouterr().err


def test_dense_perturbations_draw_a_scenario_s_random_events_inside_a_short_training_episode():
    """``--dense-perturbations saturated`` with ``--duration 3``: saturated's training episodes draw all six of its
    random steps inside their 3 s (the horizon is the episode's; count, amplitudes and kinds are the scenario's),
    the other scenarios keep theirs; a scenario without random perturbations, one that is not trained on, and
    the option without --duration are refused."""
    from baselines.train.config import overrides
    from envs import robosync_v0
    from envs.robosync.episode import RandomPerturbations

    given = dict(mode="torque", scenarios="saturated,disturbance", duration=3.0, dense_perturbations="saturated")
    args = Args(**given)
    check(args)
    (events,) = overrides(args, "saturated")["perturbations"]
    assert events == RandomPerturbations(count=6, max_amplitude=3.0, kinds=("step",), horizon=3.0)
    assert "perturbations" not in overrides(args, "disturbance")
    env = robosync_v0.parallel_env("saturated", **overrides(args, "saturated"))
    env.reset(seed=10000)
    starts = [p.start for p in env.task.sim.episode.perturbations]
    assert len(starts) == 6 and max(starts) < 3.0
    for bad, message in ((dict(scenarios="nominal,saturated", dense_perturbations="nominal"), "got 'nominal'"),
                         (dict(dense_perturbations="ring16"), "got 'ring16'"),
                         (dict(duration=0.0), "give --duration")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            check(Args(**{**given, **bad}))
