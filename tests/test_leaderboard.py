"""The leaderboard: the score rule, the resumable store, versioned reuse, failures, the CLI."""

from __future__ import annotations

import json
import math

import pytest

import baselines.leaderboard as lb
from baselines.cli import main
from baselines.evaluate import DIVERGED_COST, METRICS

SHORT = {"duration": 1.5}
POLICIES = ["zero", "oracle"]
SCENARIOS = ["nominal", "disturbance"]
SEEDS = (0, 1)
TEXT_OUTPUTS = ("leaderboard.md", "leaderboard.csv", "leaderboard.json")


def run(out, policies=POLICIES, scenarios=SCENARIOS, seeds=SEEDS, **kwargs):
    return lb.leaderboard(policies, scenarios, seeds, out, workers=1, overrides=SHORT, progress=False, **kwargs)


def outputs(out) -> dict:
    return {name: (out / name).read_text() for name in TEXT_OUTPUTS}


def scores(board) -> dict:
    return {e["policy"]: e["score"] for e in board["entries"]}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("lb") / "full"
    board = run(out)
    return out, board


def record(policy, scenario, seed, J):
    return {"policy": policy, "scenario": scenario, "seed": seed, **dict.fromkeys(METRICS, 0.0), "J": J,
            "diverged": False, "error": None}  # fmt: skip


def test_score_is_the_geometric_mean_of_ratios_to_the_reference():
    J = {"reference": (0.1, 0.02), "double": (0.2, 0.04), "mixed": (0.2, 0.01)}
    records = {(p, s, seed): record(p, s, seed, J[p][i] * (1 + seed)) for p in J for i, s in enumerate("ab")
               for seed in (0, 1)}  # fmt: skip
    board = lb.summarize(records, list(J), ["a", "b"], (0, 1), {"double": True})
    got = scores(board)
    assert got["reference"] == 1.0 and got["double"] == pytest.approx(2.0) and got["mixed"] == pytest.approx(1.0)
    double = next(e for e in board["entries"] if e["policy"] == "double")
    assert double["privileged"] is True
    assert double["scenarios"]["a"]["J"] == pytest.approx(0.3)  # mean over the seeds of 0.2 and 0.4
    assert double["scenarios"]["a"]["J_rel"] == pytest.approx(2.0)
    assert lb.geometric_mean([4.0, 1.0]) == pytest.approx(2.0)


def test_leaderboard_scores_and_schema(uninterrupted):
    out, board = uninterrupted
    got = scores(board)
    assert got["reference"] == 1.0
    assert got["zero"] > 1.0 > got["oracle"]
    assert board["evaluated"] == 3 * len(SCENARIOS) * len(SEEDS)  # the reference is always added
    data = json.loads((out / "leaderboard.json").read_text())
    assert {"suite", "seeds", "entries"} <= set(data) and data["suite"] == "v0" and data["seeds"] == list(SEEDS)
    for e in data["entries"]:
        assert set(e) == {"policy", "score", "privileged", "scenarios"}
        assert list(e["scenarios"]) == SCENARIOS
        for m in e["scenarios"].values():
            assert set(m) == {"e_track", "e_sync", "e_max", "u_rms", "saturated", "diverged", "J", "J_rel"}
    assert [e["privileged"] for e in data["entries"] if e["policy"] == "oracle"] == [True]
    md = (out / "leaderboard.md").read_text()
    assert "| oracle † |" in md and "| reference | 1.00 |" in md
    assert (out / "leaderboard.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = (out / lb.RESULTS).read_text().splitlines()
    assert len(lines) == board["evaluated"] and all(json.loads(line)["policy_version"] for line in lines)


def test_rerun_evaluates_nothing_and_gives_identical_outputs(uninterrupted):
    out, _ = uninterrupted
    before = outputs(out)
    board = run(out)
    assert board["evaluated"] == 0 and outputs(out) == before


def test_interrupted_run_resumes_to_identical_outputs(tmp_path, monkeypatch, uninterrupted):
    full, board = uninterrupted
    calls = []
    real = lb.evaluate_episode

    def interrupt_at_the_fifth(*args, **kwargs):
        calls.append(args)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(lb, "evaluate_episode", interrupt_at_the_fifth)
    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        run(out)
    stored = (out / lb.RESULTS).read_text().splitlines()
    assert len(stored) == 4  # the four finished episodes are on disk
    with (out / lb.RESULTS).open("a") as f:
        f.write('{"policy": "zero", "scen')  # and a write cut in the middle
    monkeypatch.setattr(lb, "evaluate_episode", real)
    resumed = run(out)
    assert resumed["evaluated"] == board["evaluated"] - 4
    assert outputs(out) == outputs(full)


def test_a_changed_definition_is_re_evaluated_not_reused(tmp_path, uninterrupted):
    full, _ = uninterrupted
    out = tmp_path / "changed"
    out.mkdir()
    records = [json.loads(line) for line in (full / lb.RESULTS).read_text().splitlines()]
    for r in records:
        if r["policy"] == "zero":
            r["policy_version"] = "an-older-zero"
            r["J"] = 123.0
    (out / lb.RESULTS).write_text("".join(json.dumps(r) + "\n" for r in records))
    board = run(out)
    assert board["evaluated"] == len(SCENARIOS) * len(SEEDS)
    assert outputs(out) == outputs(full)
    kept = [json.loads(line) for line in (out / lb.RESULTS).read_text().splitlines()]
    assert len(kept) == len(records) and "an-older-zero" not in {r["policy_version"] for r in kept}


def test_a_failing_policy_is_on_the_board_not_fatal(tmp_path, monkeypatch):
    (tmp_path / "crashy.py").write_text("def make(env):\n    raise RuntimeError('cannot build')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    board = run(tmp_path / "out", policies=["crashy:make"], scenarios=["nominal"], seeds=(0,))
    entry = next(e for e in board["entries"] if e["policy"] == "crashy:make")
    assert entry["scenarios"]["nominal"]["J"] == DIVERGED_COST and entry["scenarios"]["nominal"]["diverged"] == 1.0
    assert board["failures"] == [{"policy": "crashy:make", "scenario": "nominal", "seed": 0,
                                  "error": "RuntimeError: cannot build"}]  # fmt: skip
    assert "Failed episodes" in (tmp_path / "out" / "leaderboard.md").read_text()


def test_parallel_workers_give_the_same_records(tmp_path):
    one = run(tmp_path / "one", policies=["zero"], scenarios=["nominal"], seeds=(0, 1))
    two = lb.leaderboard(["zero"], ["nominal"], (0, 1), tmp_path / "two", workers=2, overrides=SHORT, progress=False)
    one.pop("evaluated"), two.pop("evaluated")
    assert one == two


def test_seed_sets_and_bad_arguments():
    assert lb.parse_seeds("test") == tuple(range(1000, 1010)) and lb.parse_seeds("dev") == (0, 1, 2, 3, 4)
    assert lb.parse_seeds("1000,1001") == (1000, 1001) and lb.parse_seeds("0-2,2") == (0, 1, 2)
    for bad in ("", "a", "-1", "3-x"):
        with pytest.raises(ValueError, match="--seeds must be dev or test"):
            lb.parse_seeds(bad)
    with pytest.raises(ValueError, match="unknown scenario 'papr'; suite v0 scenarios: paper"):
        lb.check_scenarios(["papr"], {})
    with pytest.raises(ValueError, match="leaves no metric window"):
        lb.check_scenarios(["nominal"], {"duration": 0.5})


def test_cli_smoke_and_errors(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["leaderboard", "--policies", "zero", "--scenarios", "nominal", "--seeds", "0", "--duration", "1.5",
            "--workers", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "evaluated 2 episode(s)" in printed and "| reference | 1.00 |" in printed
    assert all((out / name).exists() for name in lb.OUTPUTS)
    assert main(["leaderboard", "--policies", "zero,bogus", "--out", str(out)]) == 2
    assert (
        "unknown built-in policy bogus; valid: reference, reference-no-eso, zero, pd, oracle" in capsys.readouterr().err
    )
    assert main(["evaluate", "--policy", "zero", "--scenario", "nominal", "--duration", "1.5", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["policy"] == "zero" and math.isfinite(rec["J"])


def test_a_factory_version_hook_enters_the_policy_version(tmp_path, monkeypatch):
    (tmp_path / "versioned.py").write_text(
        "import os\nfrom agents.classical import make_zero\n\n\ndef make(env):\n    return make_zero(env)\n\n\n"
        "make.version = lambda: os.environ['WEIGHTS']\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("WEIGHTS", "a")
    a = lb.policy_version("versioned:make")
    monkeypatch.setenv("WEIGHTS", "b")
    assert lb.policy_version("versioned:make") != a
    monkeypatch.setenv("WEIGHTS", "a")
    assert lb.policy_version("versioned:make") == a
