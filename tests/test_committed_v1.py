"""Suite v1's committed board is what the current code produces, and the README shows it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import baselines.leaderboard as lb
from baselines.protocol.episodes import METRICS, SEED_SETS, evaluate_episode
from baselines.protocol.policies import builtins_for, describe
from baselines.protocol.report import write_outputs
from baselines.protocol.store import scenario_version
from envs.robosync.suites import SUITES

ROOT = Path(__file__).resolve().parents[1]
BOARD = ROOT / "baselines/results/leaderboard-v1"
SUITE = SUITES["v1"]
POLICIES = tuple(builtins_for("v1"))
"""the built-ins that drive arms of any number of joints: the v1 board's rows"""
RERUN = (f"re-run `robosync leaderboard --suite v1 --policies {','.join(POLICIES)} --no-reuse "
         "--out baselines/results/leaderboard-v1` and commit it")  # fmt: skip


def stored() -> list[dict]:
    return [json.loads(line) for line in (BOARD / lb.RESULTS).read_text().splitlines()]


def test_the_v1_store_holds_every_episode_under_the_current_versions():
    records = stored()
    assert len(records) == len(SEED_SETS["test"]) * len(SUITE.names) * len(POLICIES)
    assert {r["scenario_version"] for r in records} == {scenario_version(SUITE, {})}, RERUN
    assert {r["policy"]: r["policy_version"] for r in records} == {p: describe(p).version for p in POLICIES}, RERUN
    assert lb.COMMITTED_STORES["v1"] == BOARD / lb.RESULTS


def test_the_v1_outputs_are_the_summary_of_the_store(tmp_path):
    current = {(r["policy"], r["scenario"], r["seed"]): r for r in stored()}
    info = {p: describe(p) for p in POLICIES}
    markers = {p: {"privileged": i.privileged, "scenario_aware": i.scenario_aware} for p, i in info.items()}
    board = lb.summarize(current, list(POLICIES), list(SUITE.names), SEED_SETS["test"], markers, {}, SUITE)
    write_outputs(board, tmp_path)
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.html"):
        assert (tmp_path / name).read_text() == (BOARD / name).read_text(), f"{name}: {RERUN}"


def test_the_readme_shows_the_v1_board():
    board = (BOARD / "leaderboard.md").read_text().splitlines()
    header = next(line for line in board if line.startswith("| policy | score"))
    readme = (ROOT / "README.md").read_text().splitlines()
    start = readme.index(header)
    rows = board[board.index(header) : board.index(header) + 2 + len(POLICIES)]
    assert readme[start : start + len(rows)] == rows


@pytest.mark.parametrize(("policy", "scenario", "seed"), [
    ("reference", "nominal3", 1000), ("oracle", "nominal3", 1004), ("pd", "ring3link", 1002),
    ("tuned", "delayed", 1005),
])  # fmt: skip
def test_v1_episodes_reproduce_exactly(policy, scenario, seed):
    rec = next(r for r in stored() if (r["policy"], r["scenario"], r["seed"]) == (policy, scenario, seed))
    now = evaluate_episode(policy, SUITE.scenario(scenario), seed)
    assert {k: now[k] for k in METRICS} == {k: rec[k] for k in METRICS}
