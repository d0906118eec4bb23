"""Suite v2's committed board is what the current code produces, and the README shows it."""

from __future__ import annotations

import json
from itertools import combinations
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
POLICIES = ("reference", "zero", "tuned", "tuned-v2", "adaptive", "pd", "oracle-v2", "adaptive-v2", "ppo-gains-v2")
"""the v2 board's rows: the built-ins with a batched form, v2's privileged row ``oracle-v2`` in place of v0's
``oracle`` (the learned rows run step by step and are not on it yet)"""
PRIVILEGED = "oracle-v2"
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
    assert lb.default_robustness(SUITE) == lb.SUITE_ROBUSTNESS["v2"]  # the page shows v2's own profiles
    write_outputs(board, tmp_path, lb.robustness_sections(lb.default_robustness(SUITE), list(POLICIES)))
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.html"):
        assert (tmp_path / name).read_text() == (BOARD / name).read_text(), f"{name}: {RERUN}"


STABLE = ("reference", "tuned", "tuned-v2", "adaptive", "oracle-v2", "adaptive-v2", "ppo-gains-v2")
"""the rows that diverge on no v2 test seed (issue 29 asks it of reference, tuned and adaptive); ``zero`` and
``pd`` do (the board's ✗n)"""


def test_no_diverged_episode_of_the_controllers_on_the_v2_test_seeds():
    assert not [(r["policy"], r["scenario"], r["seed"]) for r in stored() if r["policy"] in STABLE and r["diverged"]]


@pytest.mark.slow
@pytest.mark.parametrize(("policy", "scenario", "seed"), [
    ("reference", "latency16", 5000), ("tuned-v2", "bursty", 5003), ("adaptive", "switching16", 5001),
    ("reference", "nominal3", 5002), ("pd", "bursty", 5001), ("oracle-v2", "ring3link", 5002),
    ("adaptive-v2", "noisy", 5004), ("adaptive-v2", "saturated", 5000),
])  # fmt: skip
def test_v2_episodes_reproduce_exactly(policy, scenario, seed):
    rec = next(r for r in stored() if (r["policy"], r["scenario"], r["seed"]) == (policy, scenario, seed))
    now = evaluate_episode(policy, SUITE.scenario(scenario), seed)
    assert {k: now[k] for k in METRICS} == {k: rec[k] for k in METRICS}


def board() -> dict:
    return json.loads((BOARD / "leaderboard.json").read_text())


def test_the_top_four_rows_are_mostly_separated():
    """Issue 29's bar for the v2 board: at least four of the six pairs among its four best rows separated."""
    doc = board()
    top = [e["policy"] for e in sorted(doc["entries"], key=lambda e: e["score"])[:4]]
    tied = {frozenset(pair) for pair in doc["not_separated"]}
    assert sum(frozenset(pair) not in tied for pair in combinations(top, 2)) >= 4, (top, doc["not_separated"])


def test_the_privileged_row_is_called_an_upper_bound_only_where_it_is_one():
    """Where a blind row scores below the privileged one, the README and the evaluation page say the privileged
    row is no upper bound, and name the rows that beat it; neither calls it a ceiling."""
    entries = {e["policy"]: e for e in board()["entries"]}
    assert entries[PRIVILEGED]["privileged"] and not any(e["privileged"] for p, e in entries.items() if p != PRIVILEGED)
    below = [p for p, e in entries.items() if e["score"] < entries[PRIVILEGED]["score"]]
    for page in (ROOT / "README.md", ROOT / "docs/evaluation.md"):
        text = " ".join(page.read_text().split())  # a phrase may wrap
        v2 = text[text.index("leaderboard-v2/") :]
        assert "ceiling" not in v2, page
        if below:
            assert "no upper bound" in v2 and all(f"`{p}`" in v2 for p in below), (page, below)
