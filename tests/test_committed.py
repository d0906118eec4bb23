"""The committed results are what the current code produces, and the README shows them."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import baselines.leaderboard as lb
from baselines.protocol.episodes import METRICS, SEED_SETS, evaluate_episode
from baselines.protocol.policies import builtins_for, describe
from baselines.protocol.report import write_outputs
from baselines.protocol.store import scenario_version
from envs.robosync.suites import SUITES

ROOT = Path(__file__).resolve().parents[1]
BOARD = ROOT / "baselines/results/leaderboard"
SUITE = SUITES["v0"]
BUILTIN = builtins_for("v0")
"""the built-ins of the v0 board (those of later suites only are not on it)"""
RERUN = "re-run `robosync leaderboard --out baselines/results/leaderboard` and commit it"
KEYS = """
import json
from baselines.protocol.policies import builtins_for, describe
from baselines.protocol.store import scenario_version
from envs.robosync.suites import SUITES
from envs.robosync.scenario import PRESETS
print(json.dumps({"policies": {p: describe(p).version for p in builtins_for("v0")}, "scenario": scenario_version(SUITES["v0"], {}),
                  "suite": list(SUITES["v0"].names), "presets": len(PRESETS)}))
"""
NEW_PRESET = '\nPRESETS["extra"] = lambda: Scenario(name="extra", duration=3.0)\n'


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


def stored_keys() -> dict:
    records = stored()
    policies = {r["policy"]: r["policy_version"] for r in records}
    scenarios = {r["scenario_version"] for r in records}
    assert len(scenarios) == 1, f"the committed store mixes scenario versions {scenarios}; {RERUN}"
    return {"policies": policies, "scenario": scenarios.pop()}


def test_readme_leaderboard_is_the_committed_one():
    board = (BOARD / "leaderboard.md").read_text()
    header = next(line for line in board.splitlines() if line.startswith("| policy | score"))
    readme = (ROOT / "README.md").read_text()
    assert table_rows(readme, header) == table_rows(board, header)


def test_committed_store_is_from_the_current_code():
    records = stored()
    assert len(records) == len(SEED_SETS["test"]) * len(SUITE.names) * len(BUILTIN)
    now = {"policies": {p: describe(p).version for p in BUILTIN}, "scenario": scenario_version(SUITE, {})}
    assert stored_keys() == now, f"the committed store was scored by other versions; {RERUN}"


def test_a_comment_in_any_module_or_a_new_preset_leaves_the_committed_store_valid(tmp_path):
    """Versions, not bytes: a copy of the packages with a comment added to every module and a
    preset added to the registry gives the committed store's keys and the same suite."""
    for package in ("envs", "agents", "baselines"):
        shutil.copytree(
            ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__")
        )  # results too:
        # the learned built-ins are versioned by their committed model files
    edited = 0
    for f in tmp_path.rglob("*.py"):
        f.write_text(f.read_text() + "\n# a comment that changes no behaviour\n")
        edited += 1
    scenario_py = tmp_path / "envs/robosync/scenario.py"
    scenario_py.write_text(scenario_py.read_text() + NEW_PRESET)
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    done = subprocess.run([sys.executable, "-c", KEYS], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    from envs.robosync.scenario import PRESETS

    assert got.pop("presets") == len(PRESETS) + 1  # the copy's registry has the new preset
    assert got.pop("suite") == list(SUITE.names) and got == stored_keys() and edited > 20


def test_committed_outputs_are_the_summary_of_the_store(tmp_path):
    current = {(r["policy"], r["scenario"], r["seed"]): r for r in stored()}
    info = {p: describe(p) for p in BUILTIN}
    markers = {p: {"privileged": i.privileged, "scenario_aware": i.scenario_aware} for p, i in info.items()}
    policies = [lb.REFERENCE, *(p for p in BUILTIN if p != lb.REFERENCE)]
    board = lb.summarize(current, policies, list(SUITE.names), SEED_SETS["test"], markers, {}, SUITE)
    write_outputs(board, tmp_path)
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.html"):
        assert (tmp_path / name).read_text() == (BOARD / name).read_text(), f"{name}: {RERUN}"


@pytest.mark.parametrize(("policy", "scenario", "seed"), [("reference", "paper", 1000), ("pd", "ring16", 1003)])
def test_committed_episodes_reproduce_exactly(policy, scenario, seed):
    rec = next(r for r in stored() if (r["policy"], r["scenario"], r["seed"]) == (policy, scenario, seed))
    now = evaluate_episode(policy, SUITE.scenario(scenario), seed)
    assert {k: now[k] for k in METRICS} == {k: rec[k] for k in METRICS}
