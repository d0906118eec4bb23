"""Smoke runs of the reference and bench jobs through the ``robosync`` entry point."""

import json
import os
import sys

import pytest

from baselines.cli import main
from envs.robosync.kernel_cache import NOTICE


def test_reference_writes_figures_and_metrics(tmp_path, capsys):
    assert main(["reference", "--scenario", "nominal", "--seed", "2", "--out", str(tmp_path)]) == 0
    for name in ("fig1_outputs.png", "fig2_torques.png", "errors.png", "metrics.json", "rollout.npz"):
        assert (tmp_path / name).stat().st_size > 0, name
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["seed"] == 2 and not metrics["diverged"]
    assert metrics["phases"]["controlled"]["window_s"] == [1.0, 10.0]
    assert metrics["phases"]["controlled"]["tracking_rms_rad"] < 0.01
    assert "tracking RMS" in capsys.readouterr().out


def test_reference_gain_overrides_reach_the_controller(tmp_path):
    assert main(["reference", "--scenario", "nominal", "--L", "10", "--rho", "10", "25", "--K", "2",
                 "--no-plots", "--out", str(tmp_path)]) == 0  # fmt: skip
    gains = json.loads((tmp_path / "metrics.json").read_text())["gains"]
    assert gains["L"] == 10 and gains["rho"] == [10, 25] and gains["coupling"][0][1] == 2
    assert not (tmp_path / "fig1_outputs.png").exists()


def test_bad_input_is_one_clear_line(tmp_path, capsys):
    assert main(["reference", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario preset 'nope'" in err and "paper" in err
    assert main(["reference", "--scenario", "nominal", "--kappa", "1", "1", "5", "--out", str(tmp_path)]) == 2
    assert "Hurwitz" in capsys.readouterr().err


BENCH_ROBOTS = {
    "Acrobot-v1": 1,
    "parallel, 4 robots": 4,
    "parallel, 16 robots": 16,
    "parallel, 4 robots, reference controller": 4,
    "batched torque env, 1 x 4 robots": 4,
    "batched torque env, 64 x 4 robots": 256,
    "batched torque env, 1024 x 4 robots": 4096,
    "batched torque env, 1024 x 4 3-link robots": 4096,
    "batched torque env, 1024 x 4 robots, servo actuator": 4096,
    "batched torque env, 256 x 16 robots (ring16)": 4096,
    "batched torque env, 256 x 16 robots, networked": 4096,
    "bare RK4 kernel, 1024 x 4 robots": 4096,
    "gains env, one env (decisions)": 1,
    "batched gains env, 64 envs (decisions)": 1,
}
"""robots per step of each case of ``robosync bench --no-vmas`` (the gains cases count decisions)"""


def test_bench_derived_figures_are_those_of_its_measured_ones(capsys):
    """Robot-steps/s, the ratios to Acrobot-v1 and the other ratios are the quotients they name."""
    assert main(["bench", "--steps", "100", "--rounds", "1", "--no-vmas", "--json"]) == 0  # the smallest budget
    res = json.loads(capsys.readouterr().out)
    sps, robot = res["steps_per_s"], res["robot_steps_per_s"]
    assert list(sps) == list(robot) == list(BENCH_ROBOTS)
    assert all(0 < v < float("inf") for v in sps.values())
    assert {k: robot[k] / sps[k] for k in sps} == pytest.approx(BENCH_ROBOTS)
    to_acrobot = {k: v / sps["Acrobot-v1"] for k, v in sps.items() if "decisions" not in k}
    assert res["ratio_to_acrobot"] == pytest.approx(to_acrobot)
    b1024, bare = robot["batched torque env, 1024 x 4 robots"], robot["bare RK4 kernel, 1024 x 4 robots"]
    one, batch = sps["gains env, one env (decisions)"], sps["batched gains env, 64 envs (decisions)"]
    expected = {"batched 1024 / bare kernel (robot-steps)": b1024 / bare,
                "batched 1024, 3-link / 2-link arms (robot-steps)": robot["batched torque env, 1024 x 4 3-link robots"]
                / b1024, "batched 1024, servo actuator / instant (robot-steps)":
                robot["batched torque env, 1024 x 4 robots, servo actuator"] / b1024,
                "batched gains 64 / one-env gains (decisions)": batch / one,
                "batched ring16, network on / off (robot-steps)": robot["batched torque env, 256 x 16 robots, networked"]
                / robot["batched torque env, 256 x 16 robots (ring16)"]}  # fmt: skip
    assert res["ratios"] == pytest.approx(expected)
    step_us = 1e6 / sps["parallel, 4 robots, reference controller"]
    assert res["env_step_us_4_robots"] == pytest.approx(step_us)
    assert res["reference_act_us"] > 0 and res["act_over_step"] == pytest.approx(res["reference_act_us"] / step_us)
    assert (res["steps"], res["rounds"]) == (100, 1)


def test_bench_profile_splits_each_step_into_its_parts(capsys, tmp_path):
    """Every part of both cases is a positive time per step; ``rest`` is the step less the parts it sums;
    ``--save`` writes the figures printed."""
    saved = tmp_path / "profile.json"
    assert main(["bench", "--profile", "--steps", "100", "--rounds", "1", "--json", "--save", str(saved)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert json.loads(saved.read_text()) == res
    assert list(res["split_us"]) == ["parallel, 4 robots", "parallel, 16 robots"]
    for parts in res["split_us"].values():
        assert list(parts) == ["step", "kernel call", "of which RK4", "actions -> array", "outputs", "rest"]
        assert all(0 < v < 1e6 for k, v in parts.items() if k != "rest")
        summed = parts["kernel call"] + parts["actions -> array"] + parts["outputs"] + parts["rest"]
        assert summed == pytest.approx(parts["step"])
    assert res["step_us_for_1.2x"] == pytest.approx(res["acrobot_step_us"] / 1.2)
    assert (res["steps"], res["rounds"]) == (100, 1)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--jax-sizes", "64"], "--jax-sizes and --jax-platforms go with --jax"),
        (["--jax", "--jax-sizes", "0"], "--jax-sizes must be env counts >= 1, comma-separated (e.g. 1024,8192), got '0'"),
        (["--jax", "--jax-sizes", "1k"], "--jax-sizes must be env counts >= 1"),
        (["--jax", "--jax-platforms", "tpu"], "--jax-platforms must be cpu and/or gpu, comma-separated, got 'tpu'"),
    ],
)
def test_bench_jax_mistakes_are_one_line(argv, message, capsys):
    assert main(["bench", *argv]) == 2
    assert message in _one_line_error(capsys, "bench")


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for cmd in ("reference", "evaluate", "leaderboard", "bench"):
        assert cmd in out


# --- what a user's mistakes look like: one line on stderr, exit code 2, nothing left behind --------


def _one_line_error(capsys, command: str) -> str:
    captured = capsys.readouterr()
    # a cold kernel cache adds the compile notice first (kernel_cache.NOTICE): information, not the error
    lines = [line for line in captured.err.strip().splitlines() if line != NOTICE]
    assert len(lines) == 1 and lines[0].startswith(f"robosync {command}: error: "), captured.err
    assert "Traceback" not in captured.err
    return lines[0]


@pytest.mark.parametrize(
    ("out", "why"),
    [("/proc/forbidden", "No such file or directory"), ("/etc/passwd/x", "/etc/passwd is a file, not a folder")],
)
def test_unwritable_out_is_one_line_before_the_run(out, why, capsys):
    assert main(["reference", "--scenario", "nominal", "--out", out]) == 2
    line = _one_line_error(capsys, "reference")
    assert f"--out {out}: cannot create or write this folder ({why}); expected a folder path" in line
    assert "tracking RMS" not in capsys.readouterr().out  # it failed before simulating anything


def test_a_failed_job_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "new" / "run"
    assert main(["reference", "--scenario", "nope", "--out", str(out)]) == 2
    _one_line_error(capsys, "reference")
    assert list(tmp_path.iterdir()) == []


def test_reference_takes_n_robots(tmp_path):
    assert main(["reference", "--scenario", "nominal", "--n-robots", "6", "--no-plots", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["n_robots"] == 6 and len(metrics["gains"]["coupling"]) == 6
    assert metrics["phases"]["controlled"]["sync_rms_rad"] < 0.002
    assert main(["reference", "--n-robots", "0", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenarios", "papr"], "--scenarios must be all or a comma-separated list of paper, nominal"),
        (["--n-robots", "-2"], "--n-robots must be >= 1 (0: each scenario's own), got -2"),
        (["--eval-seeds", "a,b"], "--seeds must be train, dev, test, train:N, a list like 1000,1001 or a range 0-4"),
        (["--algo", "dqn"], "unknown --algo 'dqn'; valid: ppo, sac"),
    ],
)
def test_train_mistakes_leave_no_run_folder(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--total-timesteps", "10", *argv]) == 2
    assert message in _one_line_error(capsys, "train")
    assert list(tmp_path.iterdir()) == []


def test_train_without_stable_baselines3_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # what an install without [rl] sees
    assert main(["train", "--total-timesteps", "10"]) == 2
    line = _one_line_error(capsys, "train")
    assert "needs stable_baselines3" in line and "pip install -e '.[rl]'" in line
    assert list(tmp_path.iterdir()) == []


def test_evaluate_takes_n_robots(capsys):
    assert main(["evaluate", "--policy", "reference", "--scenario", "nominal", "--n-robots", "8", "--duration", "2",
                 "--json"]) == 0  # fmt: skip
    record = json.loads(capsys.readouterr().out)
    assert record["overrides"] == {"duration": 2.0, "n_robots": 8} and record["e_sync"] < 0.01
    assert main(["evaluate", "--policy", "reference", "--scenario", "nominal", "--n-robots", "0"]) == 2
    assert "n_robots must be an integer >= 1, got 0" in _one_line_error(capsys, "evaluate")


def test_any_os_error_is_one_line(capsys, monkeypatch):
    """The CLI's fallback for an OSError that no job checked for first."""
    import baselines.evaluate

    def unreadable(*args, **kwargs):
        raise PermissionError(13, "Permission denied", "/some/file")

    monkeypatch.setattr(baselines.evaluate, "evaluate_episode", unreadable)
    assert main(["evaluate", "--policy", "zero", "--scenario", "nominal"]) == 2
    line = _one_line_error(capsys, "evaluate")
    assert "/some/file: Permission denied; expected a path you can read or write" in line
    assert main(["leaderboard", "--out", "/proc/forbidden", "--policies", "zero", "--scenarios", "nominal"]) == 2
    line = _one_line_error(capsys, "leaderboard")  # the leaderboard checks its --out before any episode
    assert "--out /proc/forbidden: cannot create or write this folder (No such file or directory)" in line


BOOM = """import numpy as np


class Mine:
    def __init__(self, env):
        self.agents = env.possible_agents

    def reset(self, seed=None):
        pass

    def act(self, observations):
        return self.torques()

    def torques(self):
        raise RuntimeError("boom")


def make(env):
    return Mine(env)
"""


ONE_SHORT_EPISODE = ["--seeds", "0", "--duration", "1.5", "--workers", "1"]
GIF = ["--out", "x.gif"]


@pytest.mark.parametrize(
    "argv",
    [
        ["evaluate", "--policy", "mine:make", "--scenario", "nominal", "--duration", "1.5"],
        ["render", "--policy", "mine:make", "--scenario", "nominal", "--duration", "2", "--stop", "0.2", *GIF],
        ["leaderboard", "--policy", "mine:make", "--policies", "zero", "--scenarios", "nominal", *ONE_SHORT_EPISODE],
    ],
)
def test_a_failing_policy_is_one_line_at_its_own_line(argv, tmp_path, monkeypatch, capsys):
    (tmp_path / "mine.py").write_text(BOOM)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "mine", raising=False)  # this test's file, not a previous parameter's
    assert main(argv) == 2
    line = _one_line_error(capsys, argv[0])
    assert "mine:make" in line and "RuntimeError: boom (at mine.py:15)" in line, line  # torques(), not act()
    assert not (tmp_path / "x.gif").exists()
    with pytest.raises(RuntimeError, match="boom"):
        main([*argv, "--debug", *(["--out", "fresh"] if argv[0] == "leaderboard" else [])])  # not the stored one
    assert "ROBOSYNC_DEBUG" not in os.environ  # --debug lasts one command


def test_a_subcommand_mistake_gets_that_subcommands_usage(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["render", "--durration", "2"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.startswith("usage: robosync render") and "--durration 2" in err


def test_train_checks_its_out_before_any_work(tmp_path, monkeypatch, capsys):
    import baselines.train.cli as train

    def no_work(*args, **kwargs):
        raise AssertionError("the reference was scored before --out was checked")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(train, "DevScore", no_work)
    (tmp_path / "afile").write_text("x")
    run = tmp_path / "run"
    run.mkdir()
    (run / "args.json").write_text("{}")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    for out, message in [
        ("afile", "--out afile is a file; expected a run folder"),
        ("run", "--out run holds a run already; give --overwrite to replace it"),
        ("other", "--out other is a folder that holds other files, not a run (no args.json)"),
    ]:
        assert main(["train", "--total-timesteps", "10", "--out", out]) == 2
        assert message in _one_line_error(capsys, "train")
    assert main(["train", "--total-timesteps", "10", "--out", "other", "--overwrite"]) == 2  # never deletes those
    _one_line_error(capsys, "train")
    pytest.importorskip("stable_baselines3")  # past the check, train needs the [rl] extra
    with pytest.raises(AssertionError, match="reference was scored"):  # --overwrite passes the check ...
        main(["train", "--total-timesteps", "10", "--out", "run", "--overwrite"])
    assert (run / "args.json").is_file()  # ... and the old run stays until the new one starts writing
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine" and (tmp_path / "afile").read_text() == "x"


def test_leaderboard_out_a_file_and_evaluate_help_name_what_is_valid(tmp_path, capsys):
    from baselines.protocol.policies import BUILTIN

    (tmp_path / "afile").write_text("")
    assert main(["leaderboard", "--out", str(tmp_path / "afile"), "--policies", "zero", "--scenarios", "nominal"]) == 2
    assert f"--out {tmp_path / 'afile'}: cannot create or write this folder" in _one_line_error(capsys, "leaderboard")
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text.replace("- ", "-") for name in BUILTIN), text  # every built-in, from the registry


def test_a_module_without_its_factory_is_answered_with_module_make(tmp_path, monkeypatch, capsys):
    from baselines.protocol.policies import BUILTIN

    (tmp_path / "mypd.py").write_text("def make(env):\n    raise AssertionError('not imported')\n")
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--policy", "mypd", "--scenario", "nominal"]) == 2
    err = _one_line_error(capsys, "evaluate")
    assert "unknown policy 'mypd'; did you mean 'mypd:make'?" in err and all(name in err for name in BUILTIN)
    assert main(["leaderboard", "--policy", "nosuchmodule", "--scenarios", "nominal"]) == 2
    err = _one_line_error(capsys, "leaderboard")
    assert "unknown policy 'nosuchmodule'; built-in policies: reference," in err and ":make" not in err
    assert main(["leaderboard", "--policy", "runs/none/best", "--scenarios", "nominal"]) == 2
    assert "no folder runs/none/best; expected a run folder of robosync train" in _one_line_error(capsys, "leaderboard")
    assert main(["leaderboard", "--policy", "pd=mypd:make", "--scenarios", "nominal"]) == 2
    assert "'pd' is a built-in policy's name" in _one_line_error(capsys, "leaderboard")


def test_a_negative_reference_seed_names_the_seed(tmp_path, capsys):
    assert main(["reference", "--scenario", "nominal", "--seed", "-1", "--no-plots", "--out", str(tmp_path / "r")]) == 2
    assert "seed must be an integer >= 0, got -1" in _one_line_error(capsys, "reference")  # was numpy's, unnamed
    assert not (tmp_path / "r").exists()


def test_identify_names_a_missing_log_and_an_unknown_compare_before_fitting(tmp_path, monkeypatch, capsys):
    pytest.importorskip("scipy")
    import numpy as np

    from baselines.identify import cli as identify_cli
    from baselines.identify.logs import from_columns, save_log

    missing = tmp_path / "run1.csv"
    assert main(["identify", str(missing)]) == 2
    assert f"log '{missing}': no such file; expected a .csv or .npz log" in _one_line_error(capsys, "identify")
    t = np.linspace(0.0, 1.0, 101)
    save_log(from_columns({"t": t, "q1": np.sin(t), "q2": np.cos(t), "u1": t, "u2": -t}), tmp_path / "run.csv")
    monkeypatch.setattr(identify_cli, "fit", lambda *a, **k: pytest.fail("fitted before --compare was checked"))
    assert main(["identify", str(tmp_path / "run.csv"), "--compare", "realaigym_A1", "--out", str(tmp_path / "a")]) == 2
    err = _one_line_error(capsys, "identify")
    assert "--compare 'realaigym_A1': no such parameter file nor hardware preset" in err and "realaigym_A0" in err
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize(("spec", "meant"), [("mypol.py", "'mypol:make'"), ("./mypol.py:act", "'mypol:act'"),
                                             ("pkg/mypol.py", "'pkg.mypol:make'")])  # fmt: skip
def test_a_policy_given_as_its_file_is_answered_with_its_module(spec, meant, tmp_path, monkeypatch, capsys):
    (tmp_path / "mypol.py").write_text("def make(env):\n    raise AssertionError('not imported')\n")
    monkeypatch.chdir(tmp_path)
    for command in ("evaluate", "leaderboard"):  # ./mypol.py:act was read as a run folder, mypol.py as no policy
        assert main([command, "--policy", spec, "--scenario" + ("s" if command == "leaderboard" else ""), "nominal"]) == 2
        err = _one_line_error(capsys, command)
        assert f"policy '{spec}': a policy is named by its module, not its file: did you mean {meant}?" in err, err


def test_a_robustness_file_that_is_no_summary_is_one_line_before_the_run(tmp_path, capsys):
    (tmp_path / "notjson.json").write_text("not json")
    gains = tmp_path / "gains.json"  # valid JSON of another kind: was a KeyError traceback from the page's section
    gains.write_text('{"gains": {"L": 20.0}}')
    for path, why in ((tmp_path / "notjson.json", "not JSON"), (gains, "not a robustness summary")):
        argv = ["leaderboard", "--robustness", str(path), "--policies", "pd", "--scenarios", "nominal",
                "--seeds", "0", "--out", str(tmp_path / "board")]  # fmt: skip
        assert main(argv) == 2
        err = _one_line_error(capsys, "leaderboard")
        assert f"--robustness {path}: {why}" in err and "give a robustness.json" in err, err
        assert not (tmp_path / "board").exists()  # refused before any episode ran
