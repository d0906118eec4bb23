"""Smoke runs of the reference and bench jobs through the ``robosync`` entry point."""

import json

import pytest

from baselines.cli import main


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


def test_bench_reports_ratios_to_acrobot(capsys):
    assert main(["bench", "--steps", "300", "--rounds", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["ratio_to_acrobot"]["Acrobot-v1"] == 1.0
    assert all(v > 0 for v in res["steps_per_s"].values())
    assert res["reference_act_us"] > 0


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for cmd in ("reference", "evaluate", "leaderboard", "bench"):
        assert cmd in out
