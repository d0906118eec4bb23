"""The reference controller on task-level properties: it tracks, synchronizes, rejects the paper's
perturbation, needs its extended state, and sees only what a real controller has."""

import dataclasses

import numpy as np
import pytest

from agents.reference import ReferenceController
from baselines.protocol.rollout import rollout, sync_rms, tracking_rms, window
from baselines.reference import phase_metrics, phases
from envs import ArmParams, Scenario, robosync_v0


def _run(scenario="nominal", seed=0, controller_kw=None, **overrides):
    env = robosync_v0.parallel_env(scenario, **overrides)
    ctl = ReferenceController.from_env(env, **(controller_kw or {}))
    return env, rollout(env, ctl, seed)


@pytest.fixture(scope="module")
def paper_runs():
    env, r = _run("paper")
    _, r_no_eso = _run("paper", controller_kw={"extended_state": False})
    return phase_metrics(r, phases(env.scenario, env.task.sim.episode)), r, r_no_eso


def test_tracks_on_nominal():
    _, r = _run("nominal", duration=4.0)
    assert not r.diverged
    assert tracking_rms(r, window(r, 1.0, 4.0)) < 0.01
    assert tracking_rms(r, window(r, 0.0, 0.2)) > 0.05  # it starts off the trajectory


def test_coupling_reduces_sync_error_under_disturbances():
    """Same heterogeneous robots, initial state and disturbances: K = 10 against K = 0."""
    _, coupled = _run("disturbance", duration=4.0)
    _, uncoupled = _run("disturbance", duration=4.0, controller_kw={"coupling": 0.0})
    w = window(coupled, 1.0, 4.0)
    assert sync_rms(coupled, w) < 0.25 * sync_rms(uncoupled, w)


@pytest.mark.slow  # the paper_runs fixture: two 20 s episodes (23 s on 2 loaded cores)
def test_paper_experiment_acceptance(paper_runs):
    m, r, _ = paper_runs
    assert not r.diverged
    assert [m[p]["window_s"] for p in ("before", "under", "after")] == [[7.0, 10.0], [11.0, 15.0], [17.0, 20.0]]
    assert m["before"]["tracking_rms_rad"] < 0.01
    assert m["before"]["sync_rms_rad"] < 0.001
    assert m["under"]["tracking_rms_rad"] < 0.03
    assert np.allclose(m["under"]["mean_torque_Nm"], -10.0, atol=1.5)  # it compensates the 10 N m
    assert m["after"]["tracking_rms_rad"] < 0.01


@pytest.mark.slow  # the paper_runs fixture: two 20 s episodes (23 s on 2 loaded cores)
def test_without_extended_state_the_perturbation_error_is_ten_times_larger(paper_runs):
    m, _, r_no_eso = paper_runs
    under = window(r_no_eso, 11.0, 15.0)
    assert tracking_rms(r_no_eso, under) > 10 * m["under"]["tracking_rms_rad"]


def test_observer_has_converged_when_the_controller_switches_on():
    env = robosync_v0.parallel_env("paper", duration=5.5)
    ctl = ReferenceController.from_env(env)
    obs, _ = env.reset(seed=1)
    ctl.reset()
    while env.task.sim.t < 4.999:
        obs, *_ = env.step(ctl.act(obs))
    ctl.act(obs)  # the observer update with the latest measurement
    v_err = ctl.estimate[1] - env.state()[:, 2:]
    assert np.abs(v_err).max() < 0.01  # rad/s, with the true velocities of order 0.1-1 rad/s


def test_controller_never_sees_the_true_robots():
    """Two scenarios that differ only in the true robots give identical controllers and actions."""
    base = Scenario.preset("nominal")
    other = dataclasses.replace(base, robots=tuple(ArmParams(m1=2.0, m2=0.1, Bv=0.5) for _ in range(4)))
    a = ReferenceController(base)
    b = ReferenceController(other)
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs = {f"robot_{i}": rng.normal(size=14).astype(np.float32) for i in range(4)}
        act_a, act_b = a.act(obs), b.act(obs)
        for agent in obs:
            np.testing.assert_array_equal(act_a[agent], act_b[agent])
    nominal_changed = dataclasses.replace(base, nominal=ArmParams(m1=2.0))
    c = ReferenceController(nominal_changed)
    obs = {f"robot_{i}": np.ones(14, np.float32) for i in range(4)}
    a.reset(), c.reset()
    assert not np.array_equal(a.act(obs)["robot_0"], c.act(obs)["robot_0"])  # the nominal model is used


def test_the_seed_alone_decides_a_noisy_episode():
    """The same env and controller, reused: seed 3 after seed 4 and after draws from NumPy's global generator is
    seed 3 in a fresh env, bit for bit (no state carried over between episodes, no global randomness), and
    seed 4 differs from it (the seed reaches the noise and the initial state)."""
    env = robosync_v0.parallel_env("noisy", duration=1.0)
    ctl = ReferenceController.from_env(env)
    first = rollout(env, ctl, 3)
    other = rollout(env, ctl, 4)
    np.random.normal(size=100)  # moves NumPy's global generator on
    again = rollout(env, ctl, 3)
    _, fresh = _run("noisy", seed=3, duration=1.0)
    for r in (again, fresh):
        np.testing.assert_array_equal(r.q, first.q)
        np.testing.assert_array_equal(r.applied, first.applied)
    assert not np.array_equal(other.q[0], first.q[0]) and not np.array_equal(other.applied, first.applied)


@pytest.mark.parametrize(
    "kw, exc, match",
    [({"L": 0.0}, ValueError, "L must be"), ({"kappa": (1, 1, 5)}, ValueError, "Hurwitz"),
     ({"rho": (20.0, -1.0)}, ValueError, "rho"), ({"coupling": np.eye(4)}, ValueError, "coupling"),
     ({"gain": 3}, TypeError, "unknown ReferenceController override")],
)  # fmt: skip
def test_invalid_gains_raise(kw, exc, match):
    env = robosync_v0.parallel_env("nominal")
    with pytest.raises(exc, match=match):
        ReferenceController.from_env(env, **kw)
