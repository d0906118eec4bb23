"""A board with statistical power: per-suite test splits, scoring version 2 (the IQM column), the
column without its worst seed, the power calculation, the robustness profiles on the page."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import baselines.leaderboard as lb
from baselines.protocol import power, report
from baselines.protocol.episodes import METRICS, SEED_SETS, SUITE_TEST, V2_TEST_SEEDS, check_split, parse_seeds
from baselines.protocol.scoring import column, relative, scoring_version, summarize, without_worst, worst_seed
from baselines.protocol.store import scenario_version
from envs.robosync.scenario import Scenario
from envs.robosync.suites import SUITES, Suite

ROOT = Path(__file__).resolve().parents[1]
V2 = Suite("v2", 1, {"nominal": Scenario.preset("nominal"), "saturated": Scenario.preset("saturated")})
"""a stand-in for suite v2 (the protocol knows a suite by its name): two v0 presets"""


# --- the splits ----------------------------------------------------------------------------------
def test_v0_and_v1_keep_their_splits_and_keys_and_v2_has_its_own_held_out_test_split():
    for suite in ("v0", "v1"):
        assert parse_seeds("test", suite) == tuple(range(1000, 1010)) == SEED_SETS["test"]
        assert scenario_version(SUITES[suite], {}) == f"env0-{suite}.1-scoring1"
    test = parse_seeds("test", "v2")
    assert test == SUITE_TEST["v2"] and len(test) == V2_TEST_SEEDS >= 50 and parse_seeds("test", V2) == test
    named = {*SEED_SETS["train"], *SEED_SETS["dev"], *SEED_SETS["test"], *range(2000, 2010), *range(3000, 3010)}
    assert not named & set(test)  # held out from train, dev, v0's test and the check sets no split names
    assert parse_seeds("test:3", "v2") == (5000, 5001, 5002) and scenario_version(V2, {}) == "env0-v2.1-scoring2"
    with pytest.raises(ValueError, match=r"--eval-seeds must be dev seeds .*got test seed 5003"):
        check_split((0, 5003), "dev", "--eval-seeds")


def test_the_cli_seeds_default_is_the_suite_test_split():
    parser = __import__("argparse").ArgumentParser()
    lb.add_parser(parser)
    args = parser.parse_args(["--suite", "v2"])
    assert parse_seeds(args.seeds, args.suite) == SUITE_TEST["v2"]


# --- the column statistic ------------------------------------------------------------------------
def committed_J(policy: str, scenario: str):
    J = power.stored_J(policies=("reference", policy))
    return J[policy][scenario], J["reference"][scenario]


@pytest.mark.parametrize("policy", power.TOP)
def test_one_seed_makes_the_v1_saturated_column_of_the_top_rows_and_not_the_v2_one(policy):
    """On the committed v0 test seeds, seed 1004 (the torque limit binds) is every top row's worst seed on
    ``saturated``: without it the ratio of means drops by more than half; the IQM moves by less than 25 %."""
    J, ref = committed_J(policy, "saturated")
    assert worst_seed(J, ref) == 4  # seed 1004
    v1, v2 = float(column(J, ref, 1)), float(column(J, ref, 2))
    committed = json.loads((ROOT / "baselines/results/leaderboard/leaderboard.json").read_text())
    assert v1 == pytest.approx(next(e for e in committed["entries"] if e["policy"] == policy)["scenarios"]["saturated"]["J_rel"], rel=1e-12)
    assert without_worst(J, ref, 1) < 0.4 * v1
    assert abs(without_worst(J, ref, 2) / v2 - 1) < 0.25


def test_the_iqm_column_is_paired_and_one_seed_moves_it_little():
    ref = np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.2])
    pol = ref * np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.95])
    assert float(column(pol, ref, 2)) == pytest.approx(0.1) and float(column(pol, ref, 1)) > 0.7
    assert float(column(pol[::-1], ref[::-1], 2)) == pytest.approx(0.1)  # pairing, not order
    assert float(column(pol, pol[::-1], 2)) != float(column(pol, ref, 2))  # unpaired seeds give another value
    assert without_worst(pol, ref, 2) == pytest.approx(0.1) and without_worst(pol[:1], ref[:1], 2) is None
    replicates = np.stack([pol, pol * 2])
    assert column(replicates, np.stack([ref, ref]), 2) == pytest.approx([0.1, 0.2])


def records(J: dict, diverged=()) -> dict:
    return {(p, s, seed): {"policy": p, "scenario": s, "seed": seed, **dict.fromkeys(METRICS, 0.0), "J": v,
                           "diverged": (p, s, seed) in diverged, "error": None}
            for p, per in J.items() for s, values in per.items() for seed, v in enumerate(values)}  # fmt: skip


def v2_board():
    rng = np.random.default_rng(1)
    ref = {s: rng.uniform(0.01, 0.02, 12) for s in V2.names}
    ref["saturated"][3] = 0.2  # one seed where the limit binds, for every policy
    J = {"reference": ref, "good": {s: v * 0.1 for s, v in ref.items()}, "half": {s: v * 0.5 for s, v in ref.items()}}
    J["good"]["saturated"][3] = 0.19
    return summarize(records(J, {("half", "nominal", 5)}), list(J), list(V2.names), range(12), suite=V2)


def test_a_v2_board_scores_by_the_iqm_and_shows_each_column_without_its_worst_seed():
    board = v2_board()
    assert board["scoring_version"] == 2 and "interquartile mean" in board["column"]
    e = {x["policy"]: x for x in board["entries"]}
    ref, good = e["reference"], e["good"]
    assert ref["score"] == 1.0 and ref["score_ci"] == [1.0, 1.0]
    cell = good["scenarios"]["saturated"]
    assert cell["worst_seed"] == 3 and cell["J_rel"] == pytest.approx(0.1)
    assert cell["J_rel_without_worst"] == pytest.approx(0.1) and good["score"] == pytest.approx(0.1)
    assert cell["J_rel_ci"][0] <= cell["J_rel"] <= cell["J_rel_ci"][1]
    assert e["half"]["scenarios"]["nominal"]["diverged_episodes"] == 1
    assert board["not_separated"] == []
    md = report.to_markdown(board)
    assert "IQM (mean of the middle half)" in md and "| 0.100 (0.100) | 0.100 (0.100) |" in md
    assert "0.500 (0.500) ✗1" in md and "suite v2" in md
    v0 = summarize(records({p: {"a": (0.1, 0.2)} for p in ("reference", "x")}), ["reference", "x"], ["a"], (0, 1))
    assert v0["scoring_version"] == 1 and "column" not in v0 and "worst_seed" not in v0["entries"][0]["scenarios"]["a"]


def test_scoring_version_is_by_suite_name_and_the_dev_score_follows_it():
    assert scoring_version(SUITES["v0"]) == scoring_version("v1") == 1 and scoring_version(V2) == 2
    ref = {("a", seed): {"J": J} for seed, J in enumerate((0.01, 0.01, 0.01, 0.2))}
    pol = {("a", seed): {"J": J} for seed, J in enumerate((0.001, 0.001, 0.001, 0.19))}
    assert relative(pol, ref, ["a"], range(4))[1] == pytest.approx(0.19300 / 0.23, rel=1e-3)
    assert relative(pol, ref, ["a"], range(4), version=2) == ({"a": pytest.approx(0.1)}, pytest.approx(0.1))


# --- the power calculation -----------------------------------------------------------------------
def test_power_grows_with_the_seeds_and_a_pair_far_apart_is_always_separated():
    J = power.stored_J()
    few = power.power(J, "ppo-gains", "adaptive", 10, 2, trials=20, replicates=200)
    many = power.power(J, "ppo-gains", "adaptive", 64, 2, trials=20, replicates=200)
    assert few < many
    assert power.power(J, "ppo-gains", "adaptive", 10, 2, factor=20.0, trials=5, replicates=200) == 1.0
    scaled = power.score(J, "ppo-gains", 2) * 1.2
    rows = {**J, "b": {s: J["adaptive"][s] * scaled / power.score(J, "adaptive", 2) for s in J["adaptive"]}}
    assert power.score(rows, "b", 2) == pytest.approx(scaled)  # the column is homogeneous in J


@pytest.mark.slow
def test_the_v2_split_separates_rows_20_percent_apart_with_80_percent_power_as_documented(capsys):
    """``python -m baselines.protocol.power`` at suite v2's split size under scoring version 2: the row that
    docs/evaluation.md quotes, and every pair of the top four separated in at least 80 % of the splits."""
    power.main(["--sizes", str(V2_TEST_SEEDS), "--versions", "2"])
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith(f"| {V2_TEST_SEEDS} |"))
    assert row in (ROOT / "docs/evaluation.md").read_text()
    assert min(float(x) for x in row.strip("| ").split(" | ")[1:]) >= 0.8


# --- the page ------------------------------------------------------------------------------------
def test_the_page_shows_the_committed_robustness_profiles_of_its_rows(tmp_path):
    board = committed_board()
    sections = lb.robustness_sections(lb.ROBUSTNESS, [e["policy"] for e in board["entries"]])
    report.write_outputs(board, tmp_path, sections)
    text = (tmp_path / "leaderboard.html").read_text()
    profiles = json.loads(lb.ROBUSTNESS.read_text())
    shown = re.findall(r'<tr data-policy="([^"]+)">', text.split('id="robustness"')[1])
    assert shown == [e["policy"] for e in profiles["entries"]] and len(shown) >= 7
    runs = sum(a["score"] is not None for e in profiles["entries"] for a in e["axes"].values())
    assert text.count('<svg class="curve"') == runs < len(shown) * len(profiles["axes"])  # ppo-torque: no network
    assert text.count('<td class="na"') == len(shown) * len(profiles["axes"]) - runs and 'id="not-applicable"' in text
    assert 'id="robustness-curves"' in text and "robosync robustness --policy" in text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", text)
    assert lb.default_robustness("v0") is None and lb.default_robustness(V2) == lb.SUITE_ROBUSTNESS["v2"]
    with pytest.raises(ValueError, match="no robustness summary there"):
        lb.robustness_sections(tmp_path / "nothing", ["reference"])


def committed_board() -> dict:
    from baselines.protocol.policies import builtins_for, describe

    BUILTIN = builtins_for("v0")
    stored = [json.loads(line) for line in (lb.COMMITTED).read_text().splitlines()]
    current = {(r["policy"], r["scenario"], r["seed"]): r for r in stored}
    info = {p: describe(p) for p in BUILTIN}
    markers = {p: {"privileged": i.privileged, "scenario_aware": i.scenario_aware} for p, i in info.items()}
    policies = [lb.REFERENCE, *(p for p in BUILTIN if p != lb.REFERENCE)]
    return summarize(current, policies, list(SUITES["v0"].names), SEED_SETS["test"], markers, {}, SUITES["v0"])


def test_a_v2_run_writes_the_iqm_board_with_the_profiles_and_a_v0_run_keeps_its_page(tmp_path):
    board = lb.leaderboard(["zero"], ["nominal"], (0, 1, 2), tmp_path / "v2", workers=1, overrides={"duration": 1.5},
                           progress=False, suite=V2)  # fmt: skip
    assert board["scoring_version"] == 2 and board["seeds"] == [0, 1, 2]
    page = (tmp_path / "v2" / "leaderboard.html").read_text()
    assert '<table id="robustness">' in page and 'data-policy="zero"' in page.split('id="robustness"')[1]
    stored = [json.loads(line) for line in (tmp_path / "v2" / lb.RESULTS).read_text().splitlines()]
    assert {r["scenario_version"] for r in stored} == {scenario_version(V2, {"duration": 1.5})}
    lb.leaderboard(["zero"], ["nominal"], (0,), tmp_path / "v0", workers=1, overrides={"duration": 1.5}, progress=False)
    assert 'id="robustness"' not in (tmp_path / "v0" / "leaderboard.html").read_text()
