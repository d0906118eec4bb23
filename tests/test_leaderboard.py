"""The leaderboard: the score rule, the resumable store, versioned reuse, failures, the CLI."""

from __future__ import annotations

import json
import math

import pytest

import baselines.leaderboard as lb
from baselines.cli import main
from baselines.protocol import report
from baselines.protocol.episodes import DIVERGED_COST, METRICS
from baselines.protocol.policies import BUILTIN, builtins_for, describe
from baselines.protocol.scoring import geometric_mean

SHORT = {"duration": 1.5}
POLICIES = ["zero", "oracle"]
SCENARIOS = ["nominal", "disturbance"]
SEEDS = (0, 1)
TEXT_OUTPUTS = ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.html")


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
    board = lb.summarize(records, list(J), ["a", "b"], (0, 1), {"double": {"privileged": True}})
    got = scores(board)
    assert got["reference"] == 1.0 and got["double"] == pytest.approx(2.0) and got["mixed"] == pytest.approx(1.0)
    double = next(e for e in board["entries"] if e["policy"] == "double")
    assert double["privileged"] is True and double["scenario_aware"] is False
    assert double["scenarios"]["a"]["J"] == pytest.approx(0.3)  # mean over the seeds of 0.2 and 0.4
    assert double["scenarios"]["a"]["J_rel"] == pytest.approx(2.0)
    mixed = next(e for e in board["entries"] if e["policy"] == "mixed")
    assert mixed["worst_ratio"] == pytest.approx(2.0) and mixed["worst_scenario"] == "a"
    assert [mixed["scenarios"][s]["worse"] for s in "ab"] == [True, False]
    assert geometric_mean([4.0, 1.0]) == pytest.approx(2.0)


def bootstrap_board(J: dict) -> dict:
    """A board from ``J[policy][scenario]`` = per-seed J values."""
    seeds = range(len(next(iter(next(iter(J.values())).values()))))
    records = {(p, s, seed): record(p, s, seed, v[seed]) for p, per in J.items() for s, v in per.items()
               for seed in seeds}  # fmt: skip
    return lb.summarize(records, list(J), list(next(iter(J.values()))), seeds)


def entry(board: dict, policy: str) -> dict:
    return next(e for e in board["entries"] if e["policy"] == policy)


def test_intervals_are_the_bootstrap_percentiles():
    # two seeds: a resample has the means of (0, 0), (0, 1), (1, 0) or (1, 1); with 2000 replicates the
    # 2.5 and 97.5 percentiles are the smallest and largest of them
    board = bootstrap_board({"reference": {"a": (1.0, 1.0)}, "p": {"a": (1.0, 3.0)}})
    p = entry(board, "p")
    assert p["scenarios"]["a"]["J_rel"] == 2.0
    assert p["scenarios"]["a"]["J_rel_ci"] == [1.0, 3.0] and p["score_ci"] == pytest.approx([1.0, 3.0])
    assert entry(board, "reference")["score_ci"] == [1.0, 1.0]
    assert bootstrap_board({"reference": {"a": (1.0, 1.0)}, "p": {"a": (1.0, 3.0)}}) == board  # fixed seed


def test_intervals_pair_the_seeds_and_stratify_by_scenario():
    # the policy is twice the reference on every seed, however much the seeds differ: each resample
    # draws the same seeds for both, so the ratio is exactly 2 (an unpaired resample would spread it)
    board = bootstrap_board({"reference": {"a": (1.0, 3.0), "b": (1.0, 1.0)}, "p": {"a": (2.0, 6.0), "b": (1.0, 3.0)}})
    p = entry(board, "p")
    assert p["scenarios"]["a"]["J_rel_ci"] == [2.0, 2.0]
    assert p["scenarios"]["b"]["J_rel_ci"] == [1.0, 3.0]
    lo, hi = p["score_ci"]  # each replicate: sqrt(2 * b's ratio), b resampled on its own
    assert lo == pytest.approx(math.sqrt(2.0)) and hi == pytest.approx(math.sqrt(6.0))


def test_iqm_is_the_mean_of_the_middle_half_of_the_paired_episode_ratios():
    # per episode J / J_reference of the same seed: a gives 1, 2, 3, 100 and b 4, 5, 6, 0.001; the middle
    # half of the eight (2, 3, 4, 5) has the mean 3.5, whatever the 100 or the 0.001
    board = bootstrap_board({"reference": {"a": (1.0, 2.0, 4.0, 1.0), "b": (1.0, 1.0, 1.0, 1.0)},
                             "p": {"a": (1.0, 4.0, 12.0, 100.0), "b": (4.0, 5.0, 6.0, 0.001)}})  # fmt: skip
    assert entry(board, "p")["iqm"] == pytest.approx(3.5)
    assert entry(board, "reference")["iqm"] == 1.0 and entry(board, "reference")["iqm_ci"] == [1.0, 1.0]
    # two seeds: the middle half of two values is both, so a resample's IQM is 1, 2 or 3: the interval is [1, 3]
    two = entry(bootstrap_board({"reference": {"a": (1.0, 1.0)}, "p": {"a": (1.0, 3.0)}}), "p")
    assert two["iqm"] == 2.0 and two["iqm_ci"] == [1.0, 3.0]


def test_probability_of_improvement_pairs_the_episodes_and_counts_ties_half():
    J = {"reference": {"a": (1.0, 1.0, 1.0, 1.0), "b": (2.0, 2.0, 2.0, 2.0)},
         "dominant": {"a": (0.4, 0.9, 0.1, 0.99), "b": (1.0, 1.9, 0.2, 1.5)},
         "tuned": {"a": (0.5, 1.0, 0.8, 1.0), "b": (2.0, 2.0, 2.0, 2.0)}}  # fmt: skip
    board = bootstrap_board(J)
    dominant, tuned, ref = entry(board, "dominant"), entry(board, "tuned"), entry(board, "reference")
    assert dominant["p_improvement"] == {"reference": 1.0, "tuned": 1.0}
    assert dominant["p_improvement_ci"] == {"reference": [1.0, 1.0], "tuned": [1.0, 1.0]}  # in every resample
    assert ref["p_improvement"] == {"reference": 0.5, "tuned": 0.375}  # a: (0 + 1/2 + 0 + 1/2) / 4, b: four ties
    assert tuned["p_improvement"]["reference"] == 0.625 and board["statistics"]["over"] == ["reference", "tuned"]
    # a coin flip on two seeds: a resample holds the win twice (1), the loss twice (0) or both (1/2)
    flip = entry(bootstrap_board({"reference": {"a": (1.0, 1.0)}, "p": {"a": (0.5, 2.0)}}), "p")
    assert flip["p_improvement"] == {"reference": 0.5} and flip["p_improvement_ci"] == {"reference": [0.0, 1.0]}


def test_the_statistics_are_columns_of_every_output():
    board = bootstrap_board({"reference": {"a": (1.0, 1.0)}, "p": {"a": (0.5, 2.0)}})
    md = report.to_markdown(board)
    assert "| policy | IQM [95 % CI] | P(< reference) [95 % CI] | P(< tuned) [95 % CI] |" in md
    assert "| p | 1.25 [0.500, 2.00] | 0.500 [0.00, 1.00] | - |" in md  # no tuned on this board
    rows = report.to_csv(board).splitlines()
    head, p = rows[0].split(","), next(r for r in rows if r.startswith("p,")).split(",")
    assert dict(zip(head, p))["iqm"] == "1.25" and dict(zip(head, p))["p_improvement_reference_hi"] == "1.0"
    assert dict(zip(head, p))["p_improvement_tuned"] == ""
    page = report.to_html(board, b"")
    assert "P(&lt; tuned) [95 % CI]</th>" in page and '<td data-value="1.25">1.25 [0.500, 2.00]</td>' in page


def test_overlapping_intervals_are_not_separated():
    board = bootstrap_board({"reference": {"a": (1.0, 1.0)}, "p": {"a": (1.0, 3.0)}, "q": {"a": (2.5, 3.5)},
                             "r": {"a": (9.0, 9.5)}})  # fmt: skip
    assert [e["policy"] for e in board["entries"]] == ["reference", "p", "q", "r"]
    assert board["not_separated"] == [["reference", "p"], ["p", "q"]]
    md = report.to_markdown(board)
    assert "Not separated (95 % score intervals overlap): reference and p; p and q." in md
    assert "| p | 2.00 [1.00, 3.00] | 2.00 (a) | 2.00 ▲ |" in md


def test_rerun_evaluates_nothing_and_gives_identical_outputs(uninterrupted):
    out, _ = uninterrupted
    before = outputs(out)
    board = run(out)
    assert board["evaluated"] == 0 and outputs(out) == before


def test_interrupted_run_resumes_to_identical_outputs(tmp_path, monkeypatch, uninterrupted):
    full, board = uninterrupted
    finished = []
    real = lb.run_policy

    def interrupt_at_the_fifth_task(*args, **kwargs):
        if len(finished) == 4:
            raise KeyboardInterrupt
        records = real(*args, **kwargs)
        finished.append(len(records))
        return records

    monkeypatch.setattr(lb, "run_policy", interrupt_at_the_fifth_task)
    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        run(out)
    stored = (out / lb.RESULTS).read_text().splitlines()
    assert len(stored) == sum(finished) > 4  # the four finished tasks' episodes are on disk (batched: several each)
    with (out / lb.RESULTS).open("a") as f:
        f.write('{"policy": "zero", "scen')  # and a write cut in the middle
    monkeypatch.setattr(lb, "run_policy", real)
    resumed = run(out)
    assert resumed["evaluated"] == board["evaluated"] - sum(finished)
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
                                  "error": f"RuntimeError: cannot build (at {tmp_path / 'crashy.py'}:2)"}]  # fmt: skip
    assert "Failed episodes" in (tmp_path / "out" / "leaderboard.md").read_text()


@pytest.mark.slow
def test_parallel_workers_give_the_same_records(tmp_path):
    one = run(tmp_path / "one", policies=["zero"], scenarios=["nominal"], seeds=(0, 1))
    two = lb.leaderboard(["zero"], ["nominal"], (0, 1), tmp_path / "two", workers=2, overrides=SHORT, progress=False)
    one.pop("evaluated"), two.pop("evaluated")
    assert one == two


def test_seed_sets_and_bad_arguments():
    assert lb.parse_seeds("test") == tuple(range(1000, 1010)) and lb.parse_seeds("dev") == (0, 1, 2, 3, 4)
    assert lb.parse_seeds("1000,1001") == (1000, 1001) and lb.parse_seeds("0-2,2") == (0, 1, 2)
    for bad in ("", "a", "-1", "3-x"):
        with pytest.raises(ValueError, match="--seeds must be train, dev, test"):
            lb.parse_seeds(bad)
    with pytest.raises(ValueError, match="unknown scenario 'papr'; suite v0 scenarios: paper"):
        lb.check_scenarios(["papr"], {})
    with pytest.raises(ValueError, match="metric window .* is empty"):
        lb.check_scenarios(["nominal"], {"duration": 0.5})
    with pytest.raises(ValueError, match="unknown suite 'v9'; suites: v0, v1, v2"):
        lb.leaderboard(["zero"], ["nominal"], (0,), "unused", suite="v9")
    with pytest.raises(ValueError, match="seed must be an integer >= 0, got -1"):
        lb.leaderboard(["zero"], ["nominal"], (-1,), "unused")


def test_cli_smoke_and_errors(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["leaderboard", "--policies", "zero", "--scenarios", "nominal", "--seeds", "0", "--duration", "1.5",
            "--workers", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "evaluated 2 episode(s)" in printed and "| reference | 1.00 [1.00, 1.00] |" in printed
    assert "episodes 2/2 (100%)" in printed  # not a terminal: progress lines
    assert all((out / name).exists() for name in report.OUTPUTS)
    assert main(["leaderboard", "--policies", "zero,bogus", "--out", str(out)]) == 2
    assert (
        "unknown built-in policy bogus; valid: reference, reference-no-eso, zero, pd, oracle" in capsys.readouterr().err
    )
    assert main(["leaderboard", "--suite", "v9", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "robosync leaderboard: error: unknown suite 'v9'; suites: v0, v1, v2"
    ]
    assert main(["evaluate", "--policy", "zero", "--scenario", "nominal", "--duration", "1.5", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["policy"] == "zero" and math.isfinite(rec["J"])


def test_a_failing_policy_prints_its_count_and_first_error(tmp_path, monkeypatch, capsys):
    (tmp_path / "halfway.py").write_text(
        "from agents.classical import make_zero\n\n\ndef make(env):\n"
        "    if env.scenario.name == 'disturbance':\n        raise RuntimeError('no gains for disturbance')\n"
        "    return make_zero(env)\n\n\nmake.scenario_aware = True  # it reads the scenario's name\n"
    )
    monkeypatch.chdir(tmp_path)
    argv = ["leaderboard", "--policies", "zero", "--policy", "halfway:make", "--scenarios", "nominal,disturbance",
            "--seeds", "0,1", "--duration", "1.5", "--workers", "1", "--out", "out"]  # fmt: skip
    assert main(argv) == 2  # the board is written, and the exit status says a policy failed
    assert "| halfway:make ‡ |" in capsys.readouterr().out and (tmp_path / "out" / "leaderboard.md").exists()
    assert main(argv) == 2  # a re-run reads the stored error, with its line
    assert capsys.readouterr().err.splitlines() == [
        "robosync leaderboard: error: halfway:make: 2 of 4 episodes failed (scored 1 rad); first, on disturbance "
        "seed 0: RuntimeError: no gains for disturbance (at halfway.py:6)"
    ]
    with pytest.raises(RuntimeError, match="no gains for disturbance"):  # --debug: the exception, its traceback
        main([*argv, "--out", "debug", "--debug"])


def test_each_policy_is_loaded_once_per_run(tmp_path, monkeypatch):
    import baselines.protocol.policies as policies

    loads, versions = [], []
    real = policies.load_policy
    (tmp_path / "counted.py").write_text(
        "from agents.classical import make_zero\n\n\ndef make(env):\n    return make_zero(env)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import counted

    counted.make.version = lambda: versions.append(1) or "1"
    monkeypatch.setattr(policies, "load_policy", lambda spec: loads.append(spec) or real(spec))
    monkeypatch.setattr(lb, "load_policy", lambda spec: loads.append(spec) or real(spec))
    lb._FACTORIES.clear()
    run(tmp_path / "out", policies=["zero", "counted:make"], scenarios=["nominal"], seeds=(0, 1))
    assert sorted(loads) == ["counted:make", "reference", "zero"] and versions == [1]


def test_a_factory_version_hook_is_the_policy_version(tmp_path, monkeypatch):
    (tmp_path / "versioned.py").write_text(
        "import os\nfrom agents.classical import make_zero\n\n\ndef make(env):\n    return make_zero(env)\n\n\n"
        "make.version = lambda: os.environ['WEIGHTS']\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("WEIGHTS", "a")
    a = describe("versioned:make").version
    monkeypatch.setenv("WEIGHTS", "b")
    assert describe("versioned:make").version != a
    monkeypatch.setenv("WEIGHTS", "a")
    assert describe("versioned:make").version == a and a.startswith("version-")
    with (tmp_path / "versioned.py").open("a") as f:
        f.write("# a comment: the factory's version() decides, not the source\n")
    assert describe("versioned:make").version == a


def test_without_a_version_hook_the_module_source_is_the_version(tmp_path, monkeypatch):
    src = tmp_path / "plain.py"
    src.write_text("from agents.classical import make_zero\n\n\ndef make(env):\n    return make_zero(env)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = describe("plain:make").version
    assert before.startswith("source-")
    src.write_text(src.read_text() + "# edited\n")
    assert describe("plain:make").version != before


def test_builtin_versions_are_explicit():
    assert describe("pd").version == "v2" and describe("oracle").version == "v3" and describe("oracle").privileged


def test_help_leads_with_usage_and_cites_no_file_a_user_lacks(capsys):
    with pytest.raises(SystemExit):
        main(["leaderboard", "--help"])
    text = capsys.readouterr().out
    assert (
        text.index("robosync leaderboard --policy mypol:make") < text.index("**Score.**") < text.index("**Storage.**")
    )
    for internal in ("SP" + "EC", "sha" + "red/", "tests/", "baselines/", "agents/", "envs/", ".py`"):  # no self-hit
        assert internal not in text, internal


def test_off_a_terminal_progress_is_a_line_every_five_percent(capsys):
    bar = lb.Progress(100, None)  # capsys' stdout is not a terminal
    for _ in range(100):
        bar.update()
    bar.close()
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 20 and lines[0].startswith("episodes 5/100 (5%)") and lines[-1].startswith("episodes 100/100")
    quiet = lb.Progress(10, False)
    quiet.update()
    assert capsys.readouterr().out == ""


def test_your_policy_is_ranked_on_the_committed_episodes_of_the_built_ins(tmp_path, monkeypatch, capsys):
    """A fresh out folder evaluates only the new policy; the built-ins' records are the committed ones."""
    (tmp_path / "mypol.py").write_text(
        "class Zero:\n    def __init__(self, env):\n        self.agents = env.possible_agents\n\n"
        "    def reset(self, seed=None):\n        pass\n\n"
        "    def act(self, observations):\n        return {a: [0.0, 0.0] for a in self.agents}\n\n\n"
        "def make(env):\n    return Zero(env)\n"
    )
    monkeypatch.chdir(tmp_path)
    argv = ["leaderboard", "--policy", "mypol:make", "--scenarios", "disturbance", "--seeds", "1000,1001",
            "--workers", "1"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    n_builtin = len(builtins_for("v0")) * 2
    assert f"evaluated 2 episode(s), re-used {n_builtin} of the committed board" in printed
    committed = {lb.version_key(r): r for r in map(json.loads, lb.COMMITTED.read_text().splitlines())}
    records = [json.loads(line) for line in (tmp_path / "leaderboard" / lb.RESULTS).read_text().splitlines()]
    builtin = [r for r in records if r["policy"] != "mypol:make"]
    assert len(builtin) == n_builtin and all(r == committed[lb.version_key(r)] for r in builtin)
    mine = [r for r in records if r["policy"] == "mypol:make"]
    zero = [committed[("zero", "disturbance", s, "v1", mine[0]["scenario_version"])] for s in (1000, 1001)]
    assert [r["J"] for r in sorted(mine, key=lambda r: r["seed"])] == [r["J"] for r in zero]  # same episodes
    assert main([*argv, "--out", "all", "--policies", "zero", "--no-reuse"]) == 0
    assert "evaluated 6 episode(s);" in capsys.readouterr().out


def test_a_one_policy_board_says_so():
    board = lb.summarize({("reference", "nominal", 0): record("reference", "nominal", 0, 0.1)}, ["reference"],
                         ["nominal"], (0,), {}, {}, lb.suite_named("v0"))  # fmt: skip
    text = report.terminal_summary(board)
    assert ": 1 scenario, 1 episode per policy." in text and "One policy only: there is no pair" in text
    assert "Every pair" not in text


def test_a_plain_suite_run_scores_the_builtins_that_run_every_one_of_its_scenarios_and_names_the_others(
    monkeypatch,
):
    import dataclasses

    from baselines.leaderboard import default_policies
    from baselines.protocol import policies

    # the rows tuned for one suite (tuned-v2, oracle-v2 for v2; ppo-gains-lag for v1) and dagger-adaptive (a row of
    # v0 and v1, not trained on v2) are left out of the others' boards, silently
    v0, v1 = ([n for n in BUILTIN if not BUILTIN[n].boards or board in BUILTIN[n].boards] for board in ("v0", "v1"))
    assert "tuned-v2" not in v0 and "tuned-v2" in default_policies("v2")[0]
    assert "ppo-gains-lag" in v1 and "ppo-gains-lag" not in v0 and "ppo-gains-lag" not in default_policies("v2")[0]
    assert "dagger-adaptive" in v0 and "dagger-adaptive" in v1 and "dagger-adaptive" not in default_policies("v2")[0]
    assert default_policies("v0") == (v0, "") and default_policies("v1") == (v1, "")
    monkeypatch.setitem(policies.BUILTIN, "ppo-torque", dataclasses.replace(BUILTIN["ppo-torque"], suites=("v0",)))
    names, note = default_policies("v1")
    assert names == [n for n in v1 if n != "ppo-torque"]
    assert note == "suite v1: leaving out ppo-torque (runs v0 only); name them in --policies to score them anyway"
    assert default_policies("v0") == (v0, "")


def tiny_run(folder, scale: float):
    """A run folder of ``robosync train --backend rllib``'s format: a gains model of one tanh layer whose
    output is ``scale`` x tanh(obs[0])  (scale 0: the reference controller's gains)."""
    import numpy as np

    from agents.learned import MLPActor, save_actor
    from agents.schedule import gain_obs_size

    width = gain_obs_size(2)
    hidden, out = np.zeros((1, width)), np.full((4, 1), scale)
    hidden[0, 0] = 1.0
    folder.mkdir(parents=True)
    (folder / "args.json").write_text(json.dumps({"mode": "gains", "decision_dt": 0.05, "gain_range": 4.0}))
    save_actor(folder / "actor.npz", MLPActor([hidden, out], [np.zeros(1), np.zeros(4)]), np.zeros(width),
               np.ones(width))  # fmt: skip
    return folder


def test_a_run_folder_is_a_policy_named_after_it_and_two_models_are_two_rows(tmp_path):
    small, large = tiny_run(tmp_path / "runs" / "small" / "best", 0.0), tiny_run(tmp_path / "runs" / "large", 0.5)
    out = tmp_path / "board"
    first = run(out, policies=[str(small)], scenarios=["nominal"], seeds=(0,))
    board = run(out, policies=[str(small), f"mine={large}"], scenarios=["nominal"], seeds=(0,))
    assert list(scores(first)) == ["reference", "small"] and list(scores(board)) == ["reference", "small", "mine"]
    assert board["evaluated"] == 1  # small's episode was stored by the first run
    assert scores(board)["small"] == scores(first)["small"] != scores(board)["mine"]
    records = lb.ResultStore(out / lb.RESULTS).load()
    assert {r["policy"]: r.get("model") for r in records} == {"reference": None, "small": str(small),
                                                               "mine": str(large)}  # fmt: skip


def test_another_model_under_a_stored_name_is_refused_unless_replaced(tmp_path, monkeypatch, capsys):
    first, second = tiny_run(tmp_path / "a" / "best", 0.0), tiny_run(tmp_path / "b" / "best", 0.5)
    monkeypatch.setenv("ROBOSYNC_MODEL", str(first))
    argv = ["leaderboard", "--policies", "zero", "--policy", "agents.learned:make", "--scenarios", "nominal",
            "--seeds", "0", "--duration", "1.5", "--workers", "1", "--out", str(tmp_path / "board")]  # fmt: skip
    assert main(argv) == 0
    before = (tmp_path / "board" / lb.RESULTS).read_bytes()
    monkeypatch.setenv("ROBOSYNC_MODEL", str(second))  # a second model, the same row name
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "holds the row 'agents.learned:make' of another model" in err and "--replace" in err
    assert "NAME=agents.learned:make" in err and (tmp_path / "board" / lb.RESULTS).read_bytes() == before
    assert main([*argv, "--replace"]) == 0
    records = lb.ResultStore(tmp_path / "board" / lb.RESULTS).load()
    assert len({r["policy_version"] for r in records if r["policy"] == "agents.learned:make"}) == 1
    with pytest.raises(ValueError, match="would both be the row 'b'"):
        run(tmp_path / "two", policies=[str(second), f"b={first}"], scenarios=["nominal"], seeds=(0,))


def test_an_edited_module_policy_is_re_scored_in_place_not_refused(tmp_path, monkeypatch):
    src = tmp_path / "edited.py"
    src.write_text("from agents.classical import make_zero\n\n\ndef make(env):\n    return make_zero(env)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    run(tmp_path / "out", policies=["edited:make"], scenarios=["nominal"], seeds=(0,))
    src.write_text(src.read_text() + "# edited\n")
    assert run(tmp_path / "out", policies=["edited:make"], scenarios=["nominal"], seeds=(0,))["evaluated"] == 1
