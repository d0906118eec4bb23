"""The batched evaluation path (every seed of a scenario as one world) gives the per-step path's
records bit for bit, for each built-in with a batched form, and the committed leaderboard's."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from baselines.protocol.episodes import check_scenario, run_episode, run_policy
from baselines.protocol.policies import load_policy

BOARD = Path(__file__).resolve().parents[1] / "baselines/results/leaderboard/results.jsonl"
BATCHED = ("reference", "reference-no-eso", "tuned", "tuned-per-scenario", "adaptive", "zero")


def _without_wall(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


CASES = [(spec, scenario, duration) for spec in BATCHED for scenario, duration in (("noisy", 1.6), ("ring16", 1.2))]
CASES += [(spec, scenario, duration) for spec in ("reference", "zero") for scenario, duration in (("paper", 1.6),
          ("payload", 6.1))]  # the switch-on, the m2 step at 5 s  # fmt: skip
EARLIER = {"paper": {"t_on": 0.5}}
"""overrides that bring a case's event into its short episode: paper's switch-on, at 5 s of its own"""


@pytest.mark.parametrize("spec, scenario, duration", CASES)
def test_batched_records_are_the_per_step_ones(spec, scenario, duration):
    factory = load_policy(spec)
    assert factory.batched
    overrides = {"duration": duration, **EARLIER.get(scenario, {})}
    sc = check_scenario(scenario, overrides)
    seeds = [1000, 7] if duration > 6 else [1000, 7, 1003]
    batched = run_policy(spec, factory, scenario, sc, seeds, overrides)
    alone = [run_episode(spec, factory, scenario, sc, s, overrides) for s in seeds]
    assert _without_wall(batched) == _without_wall(alone)


def test_a_full_scenario_reproduces_the_committed_records():
    stored = [json.loads(line) for line in BOARD.read_text().splitlines()]
    for spec, scenario in (("reference", "disturbance"), ("tuned", "saturated")):
        want = sorted((r for r in stored if r["policy"] == spec and r["scenario"] == scenario), key=lambda r: r["seed"])
        seeds = [r["seed"] for r in want]
        got = run_policy(spec, load_policy(spec), scenario, check_scenario(scenario, {}), seeds, {})
        keep = ("J", "e_track", "e_sync", "e_max", "u_rms", "saturated", "diverged", "error")
        assert [{k: r[k] for k in keep} for r in got] == [{k: r[k] for k in keep} for r in want]


def test_a_guarded_tuned_per_scenario_set_runs_batched_as_per_step(tmp_path, monkeypatch):
    """A per-scenario set tuned with ``--guarded`` runs under the guard in the batched world too (the
    scheduler's form), with the per-step records."""
    from agents import adaptive, tuned

    monkeypatch.setattr(tuned, "PER_SCENARIO", tmp_path)
    (tmp_path / "noisy").mkdir()
    doc = {"gains": adaptive.read_sets()["quiet"], "controller": tuned.GUARDED}
    (tmp_path / "noisy" / "gains.json").write_text(json.dumps(doc))
    spec, factory, overrides = "tuned-per-scenario", load_policy("tuned-per-scenario"), {"duration": 1.6}
    sc = check_scenario("noisy", overrides)
    from envs import robosync_v0

    assert isinstance(factory(robosync_v0.parallel_env(sc)).batched(2), adaptive.Scheduler)
    seeds = [7, 10000, 3]
    batched = run_policy(spec, factory, "noisy", sc, seeds, overrides)
    alone = [run_episode(spec, factory, "noisy", sc, s, overrides) for s in seeds]
    assert _without_wall(batched) == _without_wall(alone)
    fixed = run_policy("tuned", functools.partial(tuned.controller, gains=doc["gains"]), "noisy", sc, seeds, overrides)
    assert [r["J"] for r in fixed] != [r["J"] for r in batched]


class NaNAfter:
    """Commands zero torque, then NaN for robot 1 from control step ``k`` of the episodes whose seed is
    odd; its batched form does the same for each env of a batch."""

    def __init__(self, env, k=5):
        self.n, self.k = env.scenario.n_robots, k
        self.agents = env.possible_agents

    def reset(self, seed=None):
        self.odd, self.steps = seed % 2 == 1, 0

    def act(self, observations):
        tau = np.zeros((self.n, 2), dtype=np.float32)
        if self.odd and self.steps >= self.k:
            tau[1, 0] = np.nan
        self.steps += 1
        return dict(zip(self.agents, tau))

    def batched(self, n_envs):
        return _BatchedNaN(self)


class _BatchedNaN:
    def __init__(self, policy):
        self.policy, self.steps = policy, 0

    def act(self, obs):
        tau = np.zeros((*obs.shape[:2], 2), dtype=np.float32)
        if self.steps >= self.policy.k:
            tau[self.odd, 1, 0] = np.nan
        self.steps += 1
        return tau


def test_a_non_finite_command_fails_the_episode_with_the_envs_own_error():
    sc = check_scenario("nominal", {"duration": 1.2})
    seeds = [2, 3, 4, 5]

    def factory(env):
        return NaNAfter(env)

    factory.batched = True
    _BatchedNaN.odd = np.array([s % 2 == 1 for s in seeds])
    alone = [run_episode("nan", factory, "nominal", sc, s, {}) for s in seeds]
    batched = run_policy("nan", factory, "nominal", sc, seeds, {})
    assert _without_wall(batched) == _without_wall(alone)
    assert [r["error"] is not None for r in batched] == [False, True, False, True]
    assert "action of robot_1 must be finite" in batched[1]["error"]
