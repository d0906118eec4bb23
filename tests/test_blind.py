"""Blind policies stay blind: a factory that declares itself neither privileged nor scenario-aware is
built with what a deployed controller knows (``envs.robosync.blind``), on every path that builds one."""

from __future__ import annotations

import dataclasses
import operator

import pytest
from extras import with_rl_marks

from baselines.cli import main
from baselines.protocol.episodes import check_scenario, run_episode, run_policy
from baselines.protocol.policies import BUILTIN, is_blind, load_policy

BLIND = [spec for spec in BUILTIN if is_blind(load_policy(spec))]
UNSEEN = "unseen-7f3a"
"""a scenario name no policy can know"""


def _without(records, *keys):
    return [{k: v for k, v in r.items() if k not in keys} for r in records]


def test_the_built_in_controllers_are_blind_and_only_the_marked_ones_are_not():
    assert {"reference", "reference-no-eso", "zero", "pd", "tuned", "ppo-gains", "ppo-torque", "ppo-residual"} <= set(
        BLIND
    )
    assert not {"oracle", "tuned-per-scenario"} & set(BLIND)


@pytest.mark.parametrize("spec", with_rl_marks(BLIND))
@pytest.mark.parametrize(("scenario", "duration"), [("noisy", 1.4), ("ring16", 1.2)])
def test_a_blind_built_in_gives_the_same_records_under_an_unknown_name(spec, scenario, duration):
    """The scenario copied under a name no policy knows, and reached through that name: the same episodes
    (batched built-ins as one world, the others step by step)."""
    factory, overrides, seeds = load_policy(spec), {"duration": duration}, [1000, 3]
    sc = check_scenario(scenario, overrides)
    renamed = dataclasses.replace(sc, name=UNSEEN)
    known = run_policy(spec, factory, scenario, sc, seeds, overrides)
    unseen = run_policy(spec, factory, UNSEEN, renamed, seeds, overrides)
    assert [r["scenario"] for r in unseen] == [UNSEEN] * 2 and all(r["error"] is None for r in unseen)
    assert _without(unseen, "scenario", "wall_s") == _without(known, "scenario", "wall_s")


def test_a_policy_that_reads_the_name_cannot_run_under_an_unknown_one():
    """What the test above would catch: the scenario-aware tuned sets are chosen by the name."""
    sc = dataclasses.replace(check_scenario("noisy", {"duration": 1.4}), name=UNSEEN)
    records = run_policy("tuned-per-scenario", load_policy("tuned-per-scenario"), UNSEEN, sc, [0], {})
    assert f"no tuned gains for scenario {UNSEEN!r}" in records[0]["error"]


def _peeking(what: str, **markers):
    """A factory that reads ``env.<what>`` and then builds the zero policy."""

    def make(env):
        operator.attrgetter(what)(env)
        return load_policy("zero")(env)

    for k, v in markers.items():
        setattr(make, k, v)
    return make


HIDDEN = ["scenario.name", "scenario.robots", "scenario.perturbations", "scenario.sensor_noise",
          "scenario.parameter_changes", "scenario.duration", "task", "state"]  # fmt: skip


@pytest.mark.parametrize("what", HIDDEN)
def test_a_blind_policy_reading_what_a_controller_lacks_gets_a_clear_error(what):
    sc = check_scenario("nominal", {"duration": 1.2})
    record = run_episode("peek", _peeking(what), "nominal", sc, 0, {})
    error = record["error"]
    assert error.startswith(f"AttributeError: a blind policy cannot read env.{what}: ")
    assert "factory.scenario_aware = True" in error and "factory.privileged = True" in error and record["J"] == 1.0


@pytest.mark.parametrize(("what", "markers"), [("scenario.name", {"scenario_aware": True}),
                                               ("scenario.robots", {"privileged": True}),
                                               ("task.sim", {"privileged": True})])  # fmt: skip
def test_a_marked_policy_is_given_the_env_itself(what, markers):
    sc = check_scenario("nominal", {"duration": 1.2})
    assert run_episode("peek", _peeking(what, **markers), "nominal", sc, 0, {})["error"] is None


def test_the_batched_path_builds_a_blind_policy_blind_too():
    sc = check_scenario("nominal", {"duration": 1.2})
    records = run_policy("peek", _peeking("scenario.name", batched=True), "nominal", sc, [0, 1], {})
    assert all(r["error"].startswith("AttributeError: a blind policy cannot read env.scenario.name") for r in records)


def test_evaluate_names_what_a_blind_policy_read(tmp_path, monkeypatch, capsys):
    (tmp_path / "peek.py").write_text("def make(env):\n    return env.scenario.name\n")
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--policy", "peek:make", "--scenario", "nominal", "--duration", "1.2"]) == 2
    err = capsys.readouterr().err
    assert "a blind policy cannot read env.scenario.name" in err and "(at peek.py:2)" in err
