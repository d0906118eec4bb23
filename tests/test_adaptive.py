"""The adaptive scheduler: reproducible records, blind to the scenario, finite through its switches,
the noise regime told apart, the guard keeps the switch-on transient slow, and the figure."""

from __future__ import annotations

import types

import numpy as np
import pytest

from agents import adaptive, gainset, tuned
from baselines.cli import main
from baselines.protocol.episodes import check_scenario, run_episode, run_policy
from baselines.protocol.rollout import rollout
from envs import robosync_v0
from envs.robosync.scenario import PRESETS

BLIND = ("n_robots", "control_dt", "torque_limit", "t_on", "coupling_array", "nominal")
"""what a deployed controller knows of its plant: all the scheduler may read"""
STIFF = {"L": 132.2, "kappa": [60.0, 1200.0, 8000.0], "rho": [406.3, 5970.0], "K_scale": 0.0507}
"""a set that, as fixed gains, drives ``ring16`` arms to the divergence bound in the transient"""


def _records(factory, scenario, seeds, overrides):
    records = run_policy("adaptive", factory, scenario, check_scenario(scenario, overrides), seeds, overrides)
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def test_records_are_reproducible_and_the_batched_ones_are_the_per_step_ones():
    overrides = {"duration": 1.6}
    sc = check_scenario("noisy", overrides)
    batched = _records(adaptive.make, "noisy", [10000, 7], overrides)
    assert batched == _records(adaptive.make, "noisy", [10000, 7], overrides)
    alone = [run_episode("adaptive", adaptive.make, "noisy", sc, s, overrides) for s in (10000, 7)]
    assert batched == [{k: v for k, v in r.items() if k != "wall_s"} for r in alone]
    assert not any(r["diverged"] for r in batched)


def test_it_runs_blind_on_the_six_fields_a_deployed_controller_knows(monkeypatch):
    """Through a view with only those fields, and on a renamed scenario, the records are the same."""
    overrides = {"duration": 1.2}
    seen = _records(adaptive.make, "ring16", [3, 4], overrides)

    def blind(env):
        sc = env.scenario
        return types.SimpleNamespace(**{f: getattr(sc, f) for f in BLIND})

    monkeypatch.setattr(adaptive, "scenario_of", blind)
    assert _records(adaptive.make, "ring16", [3, 4], overrides) == seen
    renamed = PRESETS["ring16"]().with_overrides(name="somewhere", duration=1.2)
    again = run_policy("adaptive", adaptive.make, "ring16", check_scenario(renamed), [3, 4], overrides)
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in again] == seen


def _trace(scenario: str, seed: int, duration: float, sets=None):
    env = robosync_v0.parallel_env(scenario, duration=duration)
    policy = adaptive.AdaptiveController(env.scenario, sets or adaptive.read_sets(), trace=True)
    r = rollout(env, policy, seed)
    return r, policy


def test_the_noisy_set_takes_over_under_sensor_noise_and_not_on_a_quiet_plant():
    r, policy = _trace("noisy", 10001, 1.0)
    assert policy.scheduler.u[0] == 1.0 and not r.diverged
    for name in ("heterogeneous", "disturbance"):
        r, policy = _trace(name, 10001, 1.5)
        assert max(d[5][0] for d in policy.scheduler.trace) == 0.0, name


def test_switching_sets_every_period_keeps_the_states_finite(monkeypatch):
    """The worst switching there is: the noisy set's weight jumps 0 -> 1 -> 0 every period (the
    rule itself moves it by 0.1 a period), through a switch-on transient and sensor noise."""
    flip = lambda self: 1.0 - self.u  # noqa: E731
    monkeypatch.setattr(adaptive.Scheduler, "noise_weight", flip)
    r, policy = _trace("noisy", 10002, 1.5)
    assert not r.diverged and np.isfinite(r.q).all() and np.isfinite(policy.scheduler.bank.est).all()
    assert len({round(float(d[1][0, 0]), 6) for d in policy.scheduler.trace}) == 2  # it did switch


def test_the_guard_keeps_a_stiff_set_below_the_speed_it_reaches_as_fixed_gains():
    from baselines import tune

    sc = tune.transient("ring16", {})
    seeds = range(10000, 10008)
    fixed = tune.gains_factory(tuned.GainSet("tuned", STIFF))
    guarded = tune.gains_factory(tuned.GainSet("guarded", STIFF))
    peaks = {
        name: max(r["peak_speed"] for r in run_policy(name, f, "ring16", sc, seeds, {}, tune.trial_metrics))
        for name, f in (("fixed", fixed), ("guarded", guarded))
    }
    assert peaks["fixed"] >= 90.0 and peaks["guarded"] < 60.0, peaks


def test_guarded_is_one_set_under_the_guard():
    env = robosync_v0.parallel_env("nominal", duration=1.5)
    policy = adaptive.guarded(env, STIFF)
    assert set(policy.sets) == {"quiet"}
    r = rollout(env, policy, 0)
    assert policy.scheduler.s.min() == 1.0 and policy.scheduler.bank.rho[0, 0].tolist() == pytest.approx(STIFF["rho"])
    assert not r.diverged
    with pytest.raises(ValueError, match="must share kappa"):
        adaptive.Scheduler(env.scenario, 1, {"quiet": STIFF, "noisy": {**STIFF, "kappa": [30.0, 300.0, 1000.0]}})
    assert gainset.check_gain_set(adaptive.read_sets()["quiet"])


def test_the_plot_command_writes_a_png(tmp_path, monkeypatch):
    import baselines.adaptive as plot

    monkeypatch.setattr(plot, "SUITES", {"v0": types.SimpleNamespace(
        names=("nominal", "noisy"), scenario=lambda n: PRESETS[n]().with_overrides(duration=0.5))})  # fmt: skip
    out = tmp_path / "a.png"
    assert main(["adaptive", "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
