"""The committed results are what the current code produces, and the README shows them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import baselines.leaderboard as lb
from baselines.evaluate import METRICS, evaluate_episode

ROOT = Path(__file__).resolve().parents[1]
BOARD = ROOT / "baselines/results/leaderboard"
RERUN = "re-run `robosync leaderboard --out baselines/results/leaderboard` and commit it"


def table_rows(text: str, header: str) -> list[str]:
    lines = text.splitlines()
    rows = []
    for line in lines[lines.index(header) :]:
        if not line.startswith("|"):
            break
        rows.append(line)
    return rows


def stored() -> list[dict]:
    return [json.loads(line) for line in (BOARD / lb.RESULTS).read_text().splitlines()]


def test_readme_leaderboard_is_the_committed_one():
    board = (BOARD / "leaderboard.md").read_text()
    header = next(line for line in board.splitlines() if line.startswith("| policy | score |"))
    readme = (ROOT / "README.md").read_text()
    assert table_rows(readme, header) == table_rows(board, header)


def test_committed_store_is_from_the_current_code():
    records = stored()
    assert len(records) == len(lb.SEED_SETS["test"]) * len(lb.PRESETS) * len(lb.BUILTIN)
    policies = {p: lb.policy_version(p) for p in lb.BUILTIN}
    scenarios = {s: lb.scenario_version(s, {}) for s in lb.PRESETS}
    stale = {(r["policy"], r["scenario"]) for r in records
             if r["policy_version"] != policies[r["policy"]] or r["scenario_version"] != scenarios[r["scenario"]]}  # fmt: skip
    assert not stale, f"{len(stale)} (policy, scenario) pairs were scored by other code; {RERUN}"


def test_committed_outputs_are_the_summary_of_the_store(tmp_path):
    current = {(r["policy"], r["scenario"], r["seed"]): r for r in stored()}
    board = lb.summarize(current, list(lb.BUILTIN), list(lb.PRESETS), lb.SEED_SETS["test"],
                         {p: lb.is_privileged(p) for p in lb.BUILTIN})  # fmt: skip
    lb.write_outputs(board, tmp_path)
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json"):
        assert (tmp_path / name).read_text() == (BOARD / name).read_text(), f"{name}: {RERUN}"


@pytest.mark.parametrize(("policy", "scenario", "seed"), [("reference", "paper", 1000), ("pd", "ring16", 1003)])
def test_committed_episodes_reproduce_exactly(policy, scenario, seed):
    rec = next(r for r in stored() if (r["policy"], r["scenario"], r["seed"]) == (policy, scenario, seed))
    now = evaluate_episode(policy, scenario, seed)
    assert {k: now[k] for k in METRICS} == {k: rec[k] for k in METRICS}
