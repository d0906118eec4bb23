"""The joints' actuator (``Scenario.actuator``): the current loop's first-order lag is the analytic one, an
ideal or absent actuator is today's plant bit for bit, the torque noise keeps batched = single and
reproduces from the seed, and bad values are named with their valid range."""

from __future__ import annotations

import math

import numpy as np
import pytest

import envs  # noqa: F401 - registers the envs
from envs.robosync.actuator import SERVO_DRIVE, Actuator
from envs.robosync.chain import ChainParams
from envs.robosync.episode import Trajectory
from envs.robosync.scenario import Scenario
from envs.robosync.world import World


def one_link(actuator: Actuator | None, duration: float = 0.02) -> Scenario:
    """One frictionless 1-link arm without gravity: ``J q'' = tau``, J = I + m lc^2."""
    arm = ChainParams(m=(1.0,), l=(0.5,), lc=(0.25,), I=(0.02,), g=0.0, Bv=0.0, Bf1=0.0, Bf2=0.0)
    return Scenario(robots=(arm,), nominal=arm, coupling=0.0, trajectory=Trajectory(offset=(0.0,), amplitude=((0.0,),),
                    frequency=((1.0,),), phase=((0.0,),)), actuator=actuator, duration=duration)  # fmt: skip


def rollout(scenario: Scenario, commands, seed: int = 0, n_envs: int = 1):
    """``(x, applied, motor)`` of env 0 after each command (T, l, ...), commands (T, l, n) the same for every env."""
    w = World(scenario, n_envs=n_envs)
    zeros = np.zeros((scenario.n_robots, scenario.n_joints))
    for e in range(n_envs):
        w.reset_env(e, np.random.default_rng(seed + e), q0=zeros, dq0=zeros)
    xs, applied, motor = [], [], []
    for u in commands:
        w.step(np.broadcast_to(u, (n_envs, *u.shape)).copy())
        xs.append(w.x[0].copy())
        applied.append(w.applied[0].copy())
        motor.append(w.motor[0].copy())
    return np.array(xs), np.array(applied), np.array(motor)


@pytest.mark.parametrize("bandwidth", [20.0, 200.0, 1000.0])
def test_the_lag_is_the_analytic_first_order_step_response(bandwidth):
    """From rest under a constant command c: the loop's torque c (1 - exp(-t/T)) at every control step, the
    period's mean torque in APPLIED and the joint's velocity its integral, to rounding; the angle to the bound of
    the substeps' hold."""
    c, J, T = 2.0, 0.02 + 0.25**2, 1 / (2 * math.pi * bandwidth)
    sc = one_link(Actuator(bandwidth=bandwidth))
    x, applied, motor = rollout(sc, np.full((sc.n_steps, 1, 1), c))
    t = sc.control_dt * np.arange(1, sc.n_steps + 1)
    decay = np.exp(-t / T)
    np.testing.assert_allclose(motor[:, 0, 0], c * (1 - decay), rtol=1e-12, atol=0)
    previous = np.concatenate([[1.0], decay[:-1]])
    np.testing.assert_allclose(applied[:, 0, 0], c - c * T / sc.control_dt * (previous - decay), rtol=1e-12, atol=0)
    velocity = c / J * (t - T * (1 - decay))
    angle = c / J * (t**2 / 2 - T * t + T**2 * (1 - decay))
    np.testing.assert_allclose(x[:, 0, 1], velocity, rtol=1e-9, atol=0)
    # the angle: the substep holds the lag's mean, whose impulse is exact but whose second moment is not; the
    # error is at most the sum over substeps of |torque change| h^2 / (4 J) <= c h^2 / (4 J), and not far below
    hold = c * sc.physics_dt**2 / (4 * J)
    assert 0.1 * hold < np.abs(x[:, 0, 0] - angle).max() <= hold


@pytest.mark.parametrize("arm", ["paper", "arm3", "arm4"])
def test_every_kernel_lags_the_clipped_command(arm):
    """The 2-link (suite v0's), 3-link (unrolled) and generic kernels: the loop's state follows the clipped
    command (the limit, 25 N m, for a command of 100) by the first-order law, whatever the arm does."""
    sc = Scenario.preset("nominal").with_overrides(duration=0.005, actuator=Actuator(bandwidth=300.0), n_robots=2)
    if arm != "paper":
        robots = ChainParams.preset(arm)
        n = robots.n_links
        sc = sc.with_overrides(robots=(robots,) * 2, nominal=robots, trajectory=Trajectory(
            offset=(0.0,) * n, amplitude=((0.0,),) * n, frequency=((1.0,),) * n, phase=((0.0,),) * n))  # fmt: skip
    n = sc.n_joints
    _, applied, motor = rollout(sc, np.full((sc.n_steps, 2, n), 100.0))
    t = sc.control_dt * np.arange(1, sc.n_steps + 1)
    expected = 25.0 * (1 - np.exp(-2 * math.pi * 300.0 * t))
    np.testing.assert_allclose(motor, np.broadcast_to(expected[:, None, None], motor.shape), rtol=1e-12)
    assert np.all(applied < motor) and np.all(applied > 0)  # the period's mean lags its end


def test_an_ideal_actuator_is_no_actuator_bit_for_bit():
    sc = Scenario.preset("noisy").with_overrides(duration=0.05)
    commands = np.random.default_rng(3).uniform(-40, 40, (50, 4, 2))
    none, ideal = rollout(sc, commands), rollout(sc.with_overrides(actuator=Actuator()), commands)
    for a, b in zip(none[:2], ideal[:2]):
        np.testing.assert_array_equal(a, b)
    assert World(sc.with_overrides(actuator=Actuator())).motor.shape == (1, 1, 1)


def test_a_fast_loop_approaches_the_ideal_actuator():
    """The same open-loop commands: the state's distance to the ideal actuator's falls like 1 / bandwidth."""
    sc = Scenario.preset("nominal").with_overrides(duration=0.05)
    commands = np.random.default_rng(4).uniform(-20, 20, (sc.n_steps, 4, 2))
    ideal = rollout(sc, commands)[0]
    gaps = [np.abs(rollout(sc.with_overrides(actuator=Actuator(bandwidth=f)), commands)[0] - ideal).max()
            for f in (1e3, 1e4, 1e5, 1e6, 1e7)]  # fmt: skip
    assert all(9 < a / b < 11 for a, b in zip(gaps, gaps[1:])), gaps  # 1.0, 0.1, ... 1e-4 rad (random torques)
    assert gaps[-1] < 2e-4


def test_ripple_follows_the_joint_angle():
    """With the joint held still (no command, at rest), the ripple is a constant torque at the angle: the
    delivered torque is ``ripple * limit * sin(periods * q0)``."""
    sc = one_link(Actuator(ripple=0.04, ripple_periods=6), duration=0.001)
    w = World(sc)
    w.reset_env(0, np.random.default_rng(0), q0=np.array([[0.3]]), dq0=np.zeros((1, 1)))
    w.step(np.zeros((1, 1, 1)))
    assert w.applied[0, 0, 0] == pytest.approx(0.04 * 25.0 * math.sin(6 * 0.3), rel=1e-3)  # q moves a little


def torque_noise(seed: int, actuator: Actuator = SERVO_DRIVE) -> np.ndarray:
    sc = Scenario.preset("nominal").with_overrides(duration=0.02, actuator=actuator)
    return rollout(sc, np.zeros((sc.n_steps, 4, 2)), seed=seed)[1]


def test_torque_noise_reproduces_from_the_seed_and_has_its_std():
    a, b, c = torque_noise(5), torque_noise(5), torque_noise(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    quiet = Actuator(bandwidth=1000.0, noise=0.5)
    draws = torque_noise(7, quiet) - torque_noise(7, Actuator(bandwidth=1000.0))
    assert np.std(draws) == pytest.approx(0.5, rel=0.1)


def test_the_noise_seed_is_drawn_only_with_noise():
    """A scenario's generator is consumed as before unless its actuator has torque noise."""
    states = []
    for actuator in (None, Actuator(bandwidth=500.0, ripple=0.03), SERVO_DRIVE):
        rng = np.random.default_rng(9)
        World(Scenario.preset("nominal").with_overrides(actuator=actuator)).reset_env(0, rng)
        states.append(rng.bit_generator.state["state"]["state"])
    assert states[0] == states[1] != states[2]


@pytest.mark.parametrize("env_id", ["RoboSync-v0", "RoboSyncGains-v0"])
def test_batched_envs_with_an_actuator_are_the_single_envs(env_id, batch_and_singles, lockstep):
    """Torque noise, ripple and lag on, two episodes and a bit: env i of the batch is single env i."""
    overrides = {"duration": 0.1, "actuator": Actuator(bandwidth=400.0, ripple=0.03, noise=0.3)}
    vec, singles = batch_and_singles(env_id, 3, "noisy", overrides)
    steps = 2 * round(0.1 / (0.05 if env_id == "RoboSyncGains-v0" else 1e-3)) + 3
    lockstep(vec, singles, steps, np.random.default_rng(2), seed=30)


def test_a_big_batch_is_its_envs_alone():
    """The parallel kernel (16 envs and more) draws every env's noise as the env alone does."""
    sc = Scenario.preset("nominal").with_overrides(duration=0.01, actuator=SERVO_DRIVE)
    commands = np.random.default_rng(1).uniform(-30, 30, (sc.n_steps, 4, 2))
    batch = World(sc, n_envs=17)
    for e in range(17):
        batch.reset_env(e, np.random.default_rng(100 + e))
    for u in commands:
        batch.step(np.broadcast_to(u, (17, 4, 2)).copy())
    for e in (0, 16):
        alone = World(sc)
        alone.reset_env(0, np.random.default_rng(100 + e))
        for u in commands:
            alone.step(u[None].copy())
        np.testing.assert_array_equal(alone.state[0], batch.state[e])


@pytest.mark.parametrize(("fields", "message"), [
    ({"bandwidth": 0.0}, r"Actuator\.bandwidth must be None \(an instant current loop\) or a finite number > 0 "
                         r"\[Hz\], got 0\.0"),
    ({"bandwidth": math.inf}, r"Actuator\.bandwidth .* got inf"),
    ({"ripple": -0.1}, r"Actuator\.ripple must be a finite number in \[0, 1\)"),
    ({"ripple": 1.0}, r"Actuator\.ripple must be a finite number in \[0, 1\)"),
    ({"ripple_periods": 0}, r"Actuator\.ripple_periods must be an int >= 1"),
    ({"ripple_periods": 2.5}, r"Actuator\.ripple_periods must be an int >= 1"),
    ({"noise": -1.0}, r"Actuator\.noise must be a finite number >= 0 \[N m\]"),
    ({"noise": math.nan}, r"Actuator\.noise must be a finite number >= 0"),
])  # fmt: skip
def test_bad_actuator_values_are_named(fields, message):
    with pytest.raises(ValueError, match=message):
        Actuator(**fields)


def test_a_scenario_takes_only_an_actuator():
    with pytest.raises(TypeError, match=r"Scenario\.actuator must be an Actuator or None, got 1000\.0"):
        Scenario.preset("nominal").with_overrides(actuator=1000.0)


def test_the_jax_engine_refuses_an_actuator():
    pytest.importorskip("jax")
    from envs.robosync.jax.world import make_params

    with pytest.raises(ValueError, match=r"the JAX engine models the instant actuator .* Scenario\.actuator="):
        make_params("nominal", actuator=SERVO_DRIVE)
    assert make_params("nominal", actuator=Actuator()).scenario.actuator == Actuator()  # ideal: the same plant
