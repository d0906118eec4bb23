"""robosync tune: smoke run, resume after SIGINT, bad input, the
scorer against the leaderboard's path, and the committed tuned policies."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

from agents import adaptive, gainset, tuned  # noqa: E402
from agents.reference import ReferenceController  # noqa: E402
from baselines import tune  # noqa: E402
from baselines.cli import main  # noqa: E402
from baselines.protocol.episodes import METRICS, SEED_SETS, episode_metrics, evaluate_episode  # noqa: E402
from baselines.protocol.rollout import rollout  # noqa: E402
from baselines.protocol.scoring import relative  # noqa: E402
from envs import robosync_v0  # noqa: E402
from envs.robosync.scenario import DIVERGENCE_SPEED, PRESETS  # noqa: E402
from envs.robosync.suites import SUITES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--scenarios", "nominal", "--seeds", "10000", "--transients", "2", "--duration", "1.5", "--confirm", "1",
        "--tail", "2"]  # fmt: skip
PAPER = dict(tune.WARM_START)["the paper's gains"]


def tune_args(argv: list[str]):
    parser = argparse.ArgumentParser()
    tune.add_parser(parser)
    return parser.parse_args(argv)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "baselines.cli", "tune", *args]


def _trials(storage: str, study: str) -> list:
    st = tune.open_storage(storage)
    return optuna.load_study(study_name=study, storage=st).get_trials(deepcopy=False)


def _finished(trials) -> dict[int, float]:
    return {t.number: t.value for t in trials if t.state.name == "COMPLETE"}


def test_smoke_run_writes_the_outputs_and_the_paper_trial_scores_one(tmp_path, capsys):
    assert main(["tune", *TINY, "--trials", "3", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "gains.json").read_text())
    assert (
        doc["trials"]["complete"] == 3 and doc["search_seeds"] == [10000] and doc["transient_seeds"] == [10001, 10002]
    )
    assert doc["seeds"] == doc["confirm_seeds"] == [0, 1, 2, 3, 4]  # searched on train, chosen on dev
    assert doc["tail_seeds"] == [10003, 10004] and set(doc["tail_peaks"]) == {"nominal"}  # after the transients
    assert doc["peak_speed"] <= doc["speed_cap"] == tune.SPEED_CAP
    assert set(doc["J_rel"]) == {"nominal"} and doc["score"] == pytest.approx(doc["J_rel"]["nominal"])
    assert doc["gains"] == tune.gains_of(doc["params"]) and gainset.check_gain_set(doc["gains"]) == doc["gains"]
    assert (tmp_path / "history.png").read_bytes()[:4] == b"\x89PNG"
    trials = _trials(str(tmp_path / "study.journal"), "tune")
    first = trials[0]
    assert first.params == PAPER and first.user_attrs["J_rel"] == {"nominal": 1.0}  # the reference, bitwise
    assert first.value == 1.0 / tune.WORST_CAP
    printed = capsys.readouterr().out
    assert f"score {doc['score']:.4g} on seeds 0,1,2,3,4" in printed
    assert "tune: trials 3/3 (100%)" in printed  # not a terminal: a progress line per 5 % (here per trial)


def test_the_trial_scorer_and_the_leaderboard_path_agree(tmp_path, monkeypatch):
    gains = tune.gains_of({"p": 700.0, "w": 22.0, "z": 0.8, "K_scale": 0.4})
    (tmp_path / "gains.json").write_text(json.dumps({"gains": gains}))
    monkeypatch.setenv(tuned.GAINS_ENV_VAR, str(tmp_path / "gains.json"))
    pairs = [("noisy", 0), ("ring16", 3)]
    ours = tune.episodes(tuned.GainSet("tuned", gains), pairs, {"duration": 1.5}, workers=2)
    for scenario, seed in pairs:
        theirs = evaluate_episode("agents.tuned:from_file", scenario, seed, duration=1.5)
        assert {k: ours[(scenario, seed)][k] for k in METRICS} == {k: theirs[k] for k in METRICS}
        assert 0 < ours[(scenario, seed)]["peak_speed"] < DIVERGENCE_SPEED
    ref = evaluate_episode("reference", "noisy", 3, duration=1.5)
    paper = tuned.GainSet("tuned", tune.gains_of(PAPER))
    assert tune.episodes(paper, [("noisy", 3)], {"duration": 1.5}, 1)[("noisy", 3)]["J"] == ref["J"]


def test_peak_speed_is_the_fastest_joint_and_a_divergence_counts_as_the_limit():
    from baselines.protocol.rollout import Rollout

    t = np.arange(1, 4) * 1e-3
    q = np.zeros((3, 2, 2))
    q[1, 1, 0], q[2, 1, 0] = 0.01, 0.07  # 10 then 60 rad/s on robot 1, joint 1
    r = Rollout(t, q, np.zeros((3, 2)), q * 0, q * 0, np.zeros((3, 2), bool), False, 0.0, 1.0, np.zeros((2, 2)))
    assert tune.peak_speed(r) == pytest.approx(60.0)
    assert tune.peak_speed(dataclasses.replace(r, diverged=True)) == DIVERGENCE_SPEED


def test_objective_penalizes_the_worst_scenario_and_the_closeness_to_divergence():
    assert tune.objective_of({"a": 0.2, "b": 0.2}) == pytest.approx(0.2)
    assert tune.objective_of({"a": 0.1, "b": 0.4}) == pytest.approx(0.2)
    # same score 0.2, but one scenario at 0.8 > 0.5: paid for by 0.8 / 0.5
    assert tune.objective_of({"a": 0.05, "b": 0.8}) == pytest.approx(0.2 * 0.8 / 0.5)
    # nothing up to the cap (80 rad/s): the earlier suite set's 75 rad/s is free
    assert tune.SPEED_CAP == 80.0
    assert tune.objective_of({"a": 0.2}, peak_speed=75.0) == pytest.approx(0.2)
    assert tune.objective_of({"a": 0.2}, peak_speed=tune.SPEED_CAP) == pytest.approx(0.2)
    # past it, 10x per 5 rad/s, and a divergence costs 10^4
    assert tune.objective_of({"a": 0.2}, peak_speed=85.0) == pytest.approx(2.0)
    assert tune.objective_of({"a": 0.2}, peak_speed=90.0) == pytest.approx(20.0)
    assert tune.objective_of({"a": 0.2}, peak_speed=DIVERGENCE_SPEED) == pytest.approx(2000.0)  # diverged
    # a 3x better J_rel at 88 rad/s (the old ring16 set's dev peaks: 85-93) loses to a third of it at 79 rad/s
    assert tune.objective_of({"a": 0.003}, peak_speed=88.0) > tune.objective_of({"a": 0.01}, peak_speed=79.0)
    # another cap moves the knee
    assert tune.objective_of({"a": 0.2}, peak_speed=75.0, cap=50.0) == pytest.approx(20.0)


@pytest.mark.parametrize("cap", [60.0, 80.0, 90.0])
def test_the_margin_is_one_to_the_cap_then_grows_monotonically_to_the_diverged_price(cap):
    speeds = np.linspace(0.0, 120.0, 241)
    m = np.array([tune.margin(v, cap) for v in speeds])
    assert (m[speeds <= cap] == 1.0).all()
    assert (np.diff(m) >= 0).all() and (np.diff(m[(speeds > cap) & (speeds <= 100.0)]) > 0).all()
    assert m[speeds >= 100.0].tolist() == [tune.DIVERGED_PRICE] * int((speeds >= 100.0).sum())
    assert tune.margin(100.0 - 1e-9, cap) == pytest.approx(tune.DIVERGED_PRICE)  # continuous at the bound
    assert tune.margin(cap + (100.0 - cap) / 4, cap) == pytest.approx(10.0)  # 10x per fifth of the room
    with pytest.raises(ValueError):
        tune.margin(50.0, 100.0)


def test_the_tail_seeds_follow_the_transients_and_never_overlap_search_dev_or_test():
    cfg = tune.Config(("ring16",), (10000, 10001), 1, "", "s", "", {}, transients=tune.transient_seeds((10000, 10001), 4),
                      tail=5)  # fmt: skip
    tail = tune.tail_seeds(cfg)
    assert tail == (10006, 10007, 10008, 10009, 10010)
    assert not set(tail) & ({*cfg.seeds, *cfg.transients} | set(tune.DEV_SEEDS) | set(SEED_SETS["test"]))
    assert tune.tail_seeds(dataclasses.replace(cfg, tail=0)) == ()


def test_the_confirmation_tail_catches_a_candidate_whose_searched_seeds_ran_slow(tmp_path, monkeypatch):
    """Two complete trials: the better one on the search seeds peaks past the cap on the tail's seeds
    (faked: the tail's transients are the only thing replaced), so the other one wins, and gains.json
    names the tail."""
    cfg = tune.Config(("nominal",), (10000,), 2, str(tmp_path / "s.journal"), "t", str(tmp_path), {"duration": 1.5},
                      confirm=2, transients=(10001,), tail=3)  # fmt: skip
    study = optuna.create_study(study_name="t", storage=tune.open_storage(cfg.storage))
    for params, value in (({"p": 800.0, "w": 40.0, "z": 2.0, "K_scale": 0.1}, 0.1),
                          ({"p": 400.0, "w": 10.0, "z": 1.0, "K_scale": 1.0}, 0.3)):  # fmt: skip
        study.enqueue_trial(params)
        trial = study.ask()
        tune.suggest(trial)
        trial.set_user_attr("J_rel", {"nominal": value})
        trial.set_user_attr("score", value)
        trial.set_user_attr("peak_speed", 60.0)
        study.tell(trial, value)
    monkeypatch.setattr(tune.report, "transient_peak", lambda run, s, seeds, *a: 99.0 if run.gains["rho"][1] > 1000 else 50.0)
    best = tune.confirm(study, cfg)  # the dev seeds' episodes are real: the paper's gains score J_rel 1 there
    assert best["trial"] == 1 and best["tail_peak_speed"] == 50.0 and best["J_rel"]["nominal"] == pytest.approx(1.0)
    doc = tune.summary(study, cfg, best, 0.0)
    assert doc["tail_seeds"] == [10002, 10004] and doc["tail_peaks"] == {"nominal": 50.0} and doc["speed_cap"] == 80.0
    # without the tail the faster set would have won on its searched seeds
    assert tune.confirm(study, dataclasses.replace(cfg, tail=0))["trial"] == 0


def test_the_margin_ranks_a_set_at_the_edge_worse_on_its_own_episodes():
    """The first ``ring16`` per-scenario winner (3 dev seeds, 85-93 rad/s there) diverged on 2 of 10
    test seeds. On train seeds, with the transients of more seeds, it scores a better J_rel than a
    slower set but a worse objective: the margin sees the edge it sits on."""
    edge = {"p": 2643.94, "w": 77.265, "z": 2.629, "K_scale": 0.05066}
    calm = {"p": 2600.0, "w": 50.0, "z": 3.0, "K_scale": 0.1}
    seeds, transients, short = (10000, 10001), tune.transient_seeds((10000, 10001), 16), {"duration": 1.5}
    pairs = [("ring16", s) for s in seeds]
    reference = tune.leaderboard_records("reference", pairs, short, 1)
    rows = {}
    for name, params in (("edge", edge), ("calm", calm)):
        run = tuned.GainSet("tuned", tune.gains_of(params))
        records = tune.episodes(run, pairs, short, 1)
        J_rel, _ = relative(records, reference, ["ring16"], seeds)
        peak = max(
            tune.transient_peak(run, "ring16", transients, short), *(tune.record_peak(r) for r in records.values())
        )
        rows[name] = (J_rel, peak, tune.objective_of(J_rel, peak))
    assert rows["edge"][0]["ring16"] < rows["calm"][0]["ring16"]  # better J_rel ...
    assert rows["edge"][1] == DIVERGENCE_SPEED > 90.0 > rows["calm"][1]  # ... at the edge: a transient diverged
    assert rows["edge"][2] > rows["calm"][2], rows


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


@pytest.mark.slow
def test_sigint_keeps_finished_trials_and_a_rerun_continues(tmp_path):
    storage = str(tmp_path / "study.journal")
    args = [*TINY, "--out", str(tmp_path), "--storage", storage]
    proc = subprocess.Popen(_cli(*args, "--trials", "10000"), cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: Path(storage).exists() and len(_finished(_trials(storage, "tune"))) >= 3, 60, "3 trials")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err[-2000:]
    before = _finished(_trials(storage, "tune"))
    # the rerun in-process: only the run that is signalled needs a process of its own
    assert main(["tune", *args, "--trials", str(len(before) + 2)]) == 0
    after = _trials(storage, "tune")
    done = _finished(after)
    assert len(done) == len(before) + 2
    assert {n: done[n] for n in before} == before  # nothing finished was redone or changed
    assert min(set(done) - set(before)) > max(before)  # numbers continue
    assert [t.number for t in after] == list(range(len(after)))


BAD_INPUT = """
--scenarios nowhere                                    | unknown scenario 'nowhere'
--scenarios ' , '                                      | --scenarios is empty
--seeds 1000,1001                                      | holds test seeds [1000, 1001]: the test seeds 1000-1009 score the leaderboard
--seeds test                                           | are never tuned or chosen on
--seeds 0-2                                            | holds dev seeds [0, 1, 2]: the dev seeds 0-4 choose among the candidates
--seeds 500                                            | --seeds must be train seeds (10000-19999)
--seeds ''                                             | --seeds must be train seeds
--seeds-for saturated                                  | --seeds-for 'saturated': expected SCENARIO=SEEDS
--scenarios nominal --seeds-for noisy=train:4          | 'noisy' is not among the searched scenarios
--seeds-for noisy=10001 --seeds-for noisy=10002        | --seeds-for names 'noisy' twice
--seeds-for saturated=1004                             | --seeds-for saturated: '1004' holds test seeds [1004]
--seeds-for saturated=1                                | --seeds-for saturated: '1' holds dev seeds [1]
--transients -1                                        | --transients must be >= 0
--tail -1                                              | --tail must be >= 0
--speed-cap 100                                        | --speed-cap must be between 0 and 100 rad/s
--speed-cap 0                                          | --speed-cap must be between 0 and 100 rad/s
--trials 0                                             | --trials must be >= 1
--workers 0                                            | --workers must be >= 1
--storage sqlite:///x.db --workers 2                   | a SQLite file holds one process's trials
--storage nosuchdb://host/x                            | cannot open the storage
--scenarios nominal --duration 0.5                     | metric window
--warm-start /nonexistent/gains.json                   | --warm-start /nonexistent/gains.json
--out /etc/passwd                                      | --out /etc/passwd: cannot create or write this folder (/etc/passwd is a file
"""
"""``robosync tune`` arguments (split as a shell would) | what the one-line error says"""


@pytest.mark.parametrize("line", BAD_INPUT.strip().splitlines(), ids=lambda line: line.split(" | ")[0].strip())
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, line):
    argv, message = shlex.split(line.split(" | ", 1)[0]), line.split(" | ", 1)[1]
    assert main(["tune", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "study.journal").exists() or "storage" in message


def test_resuming_with_other_settings_is_refused(tmp_path, capsys):
    assert main(["tune", *TINY, "--trials", "1", "--out", str(tmp_path), "--confirm", "0"]) == 0
    capsys.readouterr()
    assert main(["tune", "--scenarios", "noisy", *TINY[2:], "--trials", "2", "--out", str(tmp_path)]) == 2
    assert "use another --study" in capsys.readouterr().err


def test_without_optuna_the_error_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "optuna", None)
    assert main(["tune", *TINY, "--out", str(tmp_path)]) == 2
    assert "pip install -e '.[tune]'" in capsys.readouterr().err  # a clone's install, as the README's


# --- the committed tuned policies --------------------------------------------------------------
def _assert_controller_has(ctl: ReferenceController, env, gains: dict, allocation: str = "plain") -> None:
    """``ctl`` is the reference controller with ``gains`` and ``allocation``: same L and coupling, and the
    same episode (bitwise) as one built with them spelled out, which differs from the paper's gains' episode."""
    K = gains["K_scale"] * env.scenario.coupling_array
    assert ctl.L == gains["L"] and (ctl.K == K).all() and ctl.bank.allocation == allocation
    spelled = ReferenceController.from_env(env, L=gains["L"], kappa=tuple(gains["kappa"]), rho=tuple(gains["rho"]),
                                           coupling=K, allocation=allocation)  # fmt: skip
    J = [episode_metrics(rollout(env, c, 0))["J"] for c in (ctl, spelled, ReferenceController.from_env(env))]
    assert J[0] == J[1] != J[2]


def test_tuned_loads_the_committed_suite_gains():
    doc = json.loads(tuned.SUITE_GAINS.read_text())
    run = tuned.read_set(tuned.SUITE_GAINS)
    assert run == (doc.get("controller", gainset.FIXED_GAINS), doc["gains"], doc.get("allocation", "plain"))
    for name in ("nominal", "ring16"):
        env = robosync_v0.parallel_env(name, duration=1.5)
        _assert_runs_as(tuned.make(env), env, *run)
    assert doc["gains"] == tune.gains_of(doc["params"]) and set(doc["J_rel"]) == set(SUITES["v0"].names)
    assert tuned.make.version() == tuned.set_version(*run)


def _assert_runs_as(policy, env, kind: str, gains: dict, allocation: str = "plain") -> None:
    """``policy`` runs ``gains`` as ``kind`` says with ``allocation``: fixed gains (:func:`_assert_controller_has`),
    or under the guard, bitwise ``agents.adaptive.guarded``'s episode, which differs from the fixed gains' one."""
    if kind == gainset.FIXED_GAINS:
        _assert_controller_has(policy, env, gains, allocation)
        return
    runs = (policy, adaptive.guarded(env, gains, allocation), tuned.controller(env, gains, allocation))
    q = [rollout(env, c, 0).q for c in runs]
    assert np.array_equal(q[0], q[1]) and not np.array_equal(q[0], q[2])


def test_tuned_per_scenario_picks_the_scenarios_own_gains():
    assert tuned.make_per_scenario.scenario_aware is True
    sets = {name: tuned.read_set(tuned.per_scenario_file(name)) for name in SUITES["v0"].names}
    assert len({json.dumps(g) for _, g, _ in sets.values()}) > 1  # not one set copied eight times
    for name, short in (("noisy", {}), ("paper", {"t_on": 0.5})):
        env = robosync_v0.parallel_env(name, duration=1.5, **short)
        _assert_runs_as(tuned.make_per_scenario(env), env, *sets[name])
    with pytest.raises(ValueError, match="no tuned gains for scenario 'custom'"):
        tuned.make_per_scenario(robosync_v0.parallel_env(PRESETS["nominal"]().with_overrides(name="custom")))


def test_a_guarded_per_scenario_set_runs_under_the_guard_and_versions_by_its_controller(tmp_path, monkeypatch):
    gains = adaptive.read_sets()["quiet"]  # stiff: tuned under the guard
    monkeypatch.setattr(tuned, "PER_SCENARIO", tmp_path)
    path = tmp_path / "ring16" / "gains.json"
    path.parent.mkdir()
    env = robosync_v0.parallel_env("ring16", duration=1.2)
    versions = {}
    for kind, doc in (("guarded", {"controller": "guarded"}), ("tuned", {"controller": "tuned"}), ("absent", {})):
        path.write_text(json.dumps({"gains": gains, **doc}))
        versions[kind] = tuned.make_per_scenario.version()
        _assert_runs_as(tuned.make_per_scenario(env), env, doc.get("controller", gainset.FIXED_GAINS), gains)
    assert versions["guarded"] != versions["tuned"] == versions["absent"]
    path.write_text(json.dumps({"gains": gains, "controller": "gaurded"}))
    with pytest.raises(ValueError, match="'controller' must be one of 'tuned', 'guarded'.*got 'gaurded'"):
        tuned.make_per_scenario(env)


def test_from_file_reads_the_env_var_or_the_argument_and_versions_by_gains(tmp_path, monkeypatch):
    gains = tune.gains_of({"p": 500.0, "w": 25.0, "z": 1.0, "K_scale": 0.5})
    path = tmp_path / "gains.json"
    path.write_text(json.dumps({"gains": gains, "note": "a"}))
    env = robosync_v0.parallel_env("nominal", duration=1.5)
    monkeypatch.delenv(tuned.GAINS_ENV_VAR, raising=False)
    assert tuned.from_file.version() == "unset"
    with pytest.raises(ValueError, match=tuned.GAINS_ENV_VAR):
        tuned.from_file(env)
    _assert_controller_has(tuned.from_file(env, gains=path), env, gains)
    monkeypatch.setenv(tuned.GAINS_ENV_VAR, str(path))
    _assert_controller_has(tuned.from_file(env), env, gains)
    v = tuned.from_file.version()
    path.write_text(json.dumps({"gains": gains, "note": "another note"}))
    assert tuned.from_file.version() == v  # notes beside the gains do not re-score
    path.write_text(json.dumps({"gains": {**gains, "K_scale": 0.6}}))
    assert tuned.from_file.version() != v
    path.write_text(json.dumps({"gains": {**gains, "rho": [1.0]}}))
    with pytest.raises(ValueError, match="rho must be 2 finite number"):
        tuned.from_file(env)


def test_suite_v1_scenarios_are_tuned_only_with_suite_v1():
    import argparse

    parser = argparse.ArgumentParser()
    tune.add_parser(parser)
    (cfg,) = tune.configs(parser.parse_args(["--suite", "v1", "--scenarios", "nominal3,delayed,noisy"]))
    assert cfg.scenarios == ("noisy", "nominal3", "delayed")  # ORDER first, then the suite's others
    with pytest.raises(ValueError, match="nominal3"):
        tune.configs(parser.parse_args(["--scenarios", "nominal3"]))
    per = tune.configs(parser.parse_args(["--suite", "v1", "--per-scenario", "--out", "o"]))
    assert [c.scenarios for c in per][-3:] == [("nominal3",), ("ring3link",), ("delayed",)] and len(per) == 11
    assert tune.configs(parser.parse_args([]))[0].scenarios == tuple(tune.ORDER)  # v0 stays the default


def _study_of(tmp_path, trials):
    """A study of complete trials ``(params, J_rel of nominal, search peak)``, told in order."""
    study = optuna.create_study(study_name="t", storage=tune.open_storage(str(tmp_path / "s.journal")))
    for params, value, peak in trials:
        study.enqueue_trial(params)
        trial = study.ask()
        tune.suggest(trial)
        trial.set_user_attr("J_rel", {"nominal": value})
        trial.set_user_attr("score", value)
        trial.set_user_attr("peak_speed", peak)
        study.tell(trial, value)
    return study


def test_the_confirmation_walks_down_the_ranking_until_a_trial_holds_the_cap_over_its_tail(tmp_path, monkeypatch):
    ws = (40.0, 30.0, 20.0, 10.0)
    study = _study_of(tmp_path, [({"p": 800.0, "w": w, "z": 2.0, "K_scale": 0.1}, 0.1 * (i + 1), 60.0)
                                 for i, w in enumerate(ws)])  # fmt: skip
    cfg = tune.Config(("nominal",), (10000,), 4, str(tmp_path / "s.journal"), "t", str(tmp_path), {}, confirm=0,
                      transients=(10001,), tail=3)  # fmt: skip
    ran = []

    def fake(run, s, seeds, *a):
        ran.append(run.gains["rho"][1])
        return 90.0 if run.gains["rho"][1] > 500 else 70.0  # w 40 and 30 run past the cap on their tail

    monkeypatch.setattr(tune.report, "transient_peak", fake)
    best = tune.confirm(study, cfg)
    assert best["trial"] == 2 and best["looked_at"] == 3 and best["tail_peak_speed"] == 70.0
    assert best["objective"] == pytest.approx(0.3) and ran == [1600.0, 900.0, 400.0]  # the 4th never ran
    # none holds: the best priced at its tail (every one 100x here, so the search's order decides)
    monkeypatch.setattr(tune.report, "transient_peak", lambda *a: 90.0)
    best = tune.confirm(study, cfg)
    assert best["trial"] == 0 and best["objective"] == pytest.approx(0.1 * 100) and best["looked_at"] == 4


def test_a_tail_stops_at_the_first_scenario_past_the_cap(monkeypatch):
    cfg = tune.Config(("noisy", "saturated", "ring16"), (10000,), 1, "", "s", "", {}, transients=(10001,), tail=2)
    peaks = {"noisy": 60.0, "saturated": 85.0, "ring16": 99.0}
    monkeypatch.setattr(tune.report, "transient_peak", lambda run, s, seeds, *a: peaks[s])
    assert tune.tail_peaks({}, cfg, stop=80.0) == {"noisy": 60.0, "saturated": 85.0}
    assert tune.tail_peaks({}, cfg) == peaks


def test_seeds_for_searches_a_scenario_on_its_own_seeds_and_records_them(tmp_path, capsys):
    """``--seeds-for noisy=10005,10006``: noisy's episodes (and the reference's, cached) run on its own
    seeds, nominal's on ``--seeds``; each J_rel is over its own seeds, as ``relative`` gives it."""
    argv = ["--scenarios", "nominal,noisy", "--seeds", "10000", "--seeds-for", "noisy=10005,10006", "--transients", "1",
            "--duration", "1.5", "--confirm", "0", "--tail", "0", "--trials", "2", "--out", str(tmp_path)]  # fmt: skip
    assert main(["tune", *argv]) == 0
    assert "on the searched seeds 10000, noisy on 10005,10006)" in capsys.readouterr().out
    doc = json.loads((tmp_path / "gains.json").read_text())
    assert doc["search_seeds"] == [10000] and doc["search_seeds_for"] == {"noisy": [10005, 10006]}
    study = optuna.load_study(study_name="tune", storage=tune.open_storage(str(tmp_path / "study.journal")))
    assert set(study.user_attrs["reference"]) == {"nominal/10000", "noisy/10005", "noisy/10006"}
    assert study.user_attrs["identity"]["seeds_for"] == {"noisy": [10005, 10006]}
    t = next(t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE" and t.params != PAPER)
    cfg = tune.configs(tune_args(argv))[0]
    records = tune.episodes(cfg.run(tune.gains_of(t.params)), cfg.pairs(), cfg.overrides, 1)
    reference = tune.reference_cache(study, cfg)
    for s in ("nominal", "noisy"):
        assert t.user_attrs["J_rel"][s] == relative(records, reference, [s], cfg.seeds_of(s))[0][s]
    assert cfg.seeds_of("noisy") == (10005, 10006) and cfg.seeds_of("nominal") == (10000,)
    # per scenario, each study searches its scenario's own seeds
    per = tune.configs(tune_args([*argv, "--per-scenario"]))
    assert {c.scenarios[0]: c.seeds for c in per} == {"nominal": (10000,), "noisy": (10005, 10006)}
    # a study made without --seeds-for is not resumed with it
    assert main(["tune", *argv[:4], *argv[6:], "--study", "tune"]) == 2
