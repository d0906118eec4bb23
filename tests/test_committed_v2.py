"""Suite v2's committed board is what the current code produces, and the README shows it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import baselines.leaderboard as lb
from baselines.protocol.episodes import METRICS, evaluate_episode, seed_sets
from baselines.protocol.policies import describe
from baselines.protocol.report import write_outputs
from baselines.protocol.store import scenario_version
from envs.robosync.suites import SUITES

ROOT = Path(__file__).resolve().parents[1]
BOARD = ROOT / "baselines/results/leaderboard-v2"
SUITE = SUITES["v2"]
POLICIES = ("reference", "zero", "tuned", "tuned-v2", "adaptive")
"""the v2 board's rows: the built-ins with a batched form (the per-step ones are not on it yet)"""
SEEDS = seed_sets(SUITE)["test"]
RERUN = (f"re-run `robosync leaderboard --suite v2 --policies {','.join(POLICIES)} --robustness none "
         "--out baselines/results/leaderboard-v2` and commit it")  # fmt: skip


def stored() -> list[dict]:
    return [json.loads(line) for line in (BOARD / lb.RESULTS).read_text().splitlines()]


def test_the_v2_store_holds_every_episode_under_the_current_versions():
    records = stored()
    assert len(SEEDS) == 80 and len(records) == len(SEEDS) * len(SUITE.names) * len(POLICIES)
    assert {r["scenario_version"] for r in records} == {scenario_version(SUITE, {})}, RERUN
    assert {r["policy"]: r["policy_version"] for r in records} == {p: describe(p).version for p in POLICIES}, RERUN
    assert lb.COMMITTED_STORES["v2"] == BOARD / lb.RESULTS


def test_the_v2_outputs_are_the_summary_of_the_store(tmp_path):
    current = {(r["policy"], r["scenario"], r["seed"]): r for r in stored()}
    info = {p: describe(p) for p in POLICIES}
    markers = {p: {"privileged": i.privileged, "scenario_aware": i.scenario_aware} for p, i in info.items()}
    board = lb.summarize(current, list(POLICIES), list(SUITE.names), SEEDS, markers, {}, SUITE)
    write_outputs(board, tmp_path)
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.html"):
        assert (tmp_path / name).read_text() == (BOARD / name).read_text(), f"{name}: {RERUN}"


def test_no_diverged_episode_of_the_controllers_on_the_v2_test_seeds():
    assert not [(r["policy"], r["scenario"], r["seed"]) for r in stored() if r["policy"] != "zero" and r["diverged"]]


@pytest.mark.slow
@pytest.mark.parametrize(("policy", "scenario", "seed"), [
    ("reference", "latency16", 5000), ("tuned-v2", "bursty", 5003), ("adaptive", "switching16", 5001),
    ("reference", "nominal3", 5002),
])  # fmt: skip
def test_v2_episodes_reproduce_exactly(policy, scenario, seed):
    rec = next(r for r in stored() if (r["policy"], r["scenario"], r["seed"]) == (policy, scenario, seed))
    now = evaluate_episode(policy, SUITE.scenario(scenario), seed)
    assert {k: now[k] for k in METRICS} == {k: rec[k] for k in METRICS}
