"""Sensor delay (``Scenario.sensor_delay_steps``): the measurement is the undelayed one d steps late,
the first one repeated at the start of every episode; batched envs and the batched evaluation
give the single env's and the per-step path's results bit for bit with a delay, as without."""

from __future__ import annotations

import json

import numpy as np
import pytest

import envs  # noqa: F401 - registers the envs
from baselines.cli import main
from baselines.protocol.episodes import check_scenario, run_episode, run_policy
from baselines.protocol.policies import load_policy
from envs import robosync_v0
from envs.robosync.scenario import Scenario
from envs.robosync.simulator import Simulator


def measurements(scenario: Scenario, seed: int, commands) -> np.ndarray:
    """The measured q after reset and after each command, and the true q, stacked ``(2, T + 1, l, 2)``."""
    sim = Simulator(scenario)
    sim.reset(np.random.default_rng(seed))
    seen, true = [sim.measured.copy()], [sim.x[:, :2].copy()]
    for u in commands:
        sim.step(u)
        seen.append(sim.measured.copy())
        true.append(sim.x[:, :2].copy())
    return np.array([seen, true])


@pytest.mark.parametrize("d", [1, 3, 7])
def test_the_measurement_is_the_undelayed_one_d_steps_late(d):
    """Noise and encoder are applied when the sample is taken: the delayed stream is the undelayed
    one shifted by d steps, bit for bit, the first sample repeated until d steps have passed."""
    base = Scenario.preset("noisy").with_overrides(duration=0.03)
    commands = np.random.default_rng(1).uniform(-5, 5, (30, 4, 2))
    (now, true), (late, late_true) = (
        measurements(base, 3, commands),
        measurements(base.with_overrides(sensor_delay_steps=d), 3, commands),
    )
    np.testing.assert_array_equal(late_true, true)  # open loop: the plant does not see the delay
    steps = np.arange(len(now))
    np.testing.assert_array_equal(late, now[np.maximum(steps - d, 0)])
    assert not np.array_equal(late, now)


def test_every_episode_starts_with_its_own_first_measurement():
    env = robosync_v0.parallel_env("nominal", duration=0.02, sensor_delay_steps=5)
    zero = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        first = obs["robot_0"][:2].copy()
        for _ in range(5):
            obs, *_ = env.step(zero)
            np.testing.assert_array_equal(obs["robot_0"][:2], first)  # the previous episode's samples never show
        obs, *_ = env.step(zero)
        assert not np.array_equal(obs["robot_0"][:2], first)


@pytest.mark.parametrize("value", [-1, 1.5, True, 10_000])
def test_invalid_delays_are_named(value):
    with pytest.raises(ValueError, match=r"Scenario\.sensor_delay_steps must be an int in \[0, n_steps=10000\)"):
        Scenario.preset("nominal").with_overrides(sensor_delay_steps=value)


@pytest.mark.parametrize("env_id", ["RoboSync-v0", "RoboSyncGains-v0"])
def test_batched_envs_with_a_delay_are_the_single_envs(env_id, batch_and_singles, lockstep):
    """Two episodes and a bit: the autoreset restarts every env's delay line."""
    overrides = {"duration": 0.1, "sensor_delay_steps": 4}
    vec, singles = batch_and_singles(env_id, 4, "noisy", overrides)
    steps = 2 * round(0.1 / (0.05 if env_id == "RoboSyncGains-v0" else 1e-3)) + 3
    lockstep(vec, singles, steps, np.random.default_rng(2), seed=20)


@pytest.mark.parametrize("spec", ["reference", "zero"])
def test_batched_evaluation_with_a_delay_is_the_per_step_one(spec):
    overrides = {"duration": 1.3, "sensor_delay_steps": 3}
    factory, sc = load_policy(spec), check_scenario("noisy", overrides)
    batched = run_policy(spec, factory, "noisy", sc, [0, 4], overrides)
    alone = [run_episode(spec, factory, "noisy", sc, s, overrides) for s in (0, 4)]
    drop = lambda records: [{k: v for k, v in r.items() if k != "wall_s"} for r in records]  # noqa: E731
    assert drop(batched) == drop(alone)


def test_bad_delays_are_named(capsys):
    assert main(["delay", "--delays", "0,-1"]) == 2
    assert "--delays must be a comma list of integers >= 0 (control steps), got '0,-1'" in capsys.readouterr().err


def test_delay_command_writes_the_table_and_the_plot(tmp_path, capsys):
    out = tmp_path / "delay.png"
    assert main(["delay", "--delays", "3,0", "--scenarios", "nominal", "--seeds", "0", "--duration", "3",
                 "--out", str(out)]) == 0  # fmt: skip
    assert out.stat().st_size > 0
    table = json.loads(out.with_suffix(".json").read_text())
    assert [row["delay_steps"] for row in table["rows"]] == [0, 3]
    J = [row["J"]["nominal"] for row in table["rows"]]
    assert 0 < 100 * J[0] < J[1]  # 3 ms is past what the observer (poles at -400 rad/s) stands
    assert "| delay [ms] |" in capsys.readouterr().out
