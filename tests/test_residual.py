"""Residual torques on the reference controller (``agents.residual``): the zero residual is the paper's
controller bit for bit, the policy acts in evaluation as the batched core trains it, and the observer
is fed the total torque."""

import dataclasses

import numpy as np
import pytest

from agents.reference import ReferenceController
from agents.residual import R_APPLIED, R_RESIDUAL, ResidualCore, ResidualPolicy, residual_torque
from envs import robosync_v0
from envs.robosync.dynamics import mass_matrix
from envs.robosync.suites import SUITES


class Model:
    """A stand-in for a trained model: ``predict`` of a fixed function of the observations."""

    def __init__(self, f):
        self.f = f

    def predict(self, obs, deterministic=True):
        return self.f(obs).astype(np.float32), None


def joints(obs):
    """The joint count of residual observations (``residual_obs_size(n) = 8 n + 2``)."""
    return (obs.shape[1] - 2) // 8


def zero(obs):
    return np.zeros((len(obs), joints(obs)))


def feedback(obs):  # a residual that depends on what the policy observes, its own residual included
    return np.tanh(40.0 * obs[:, 0:2] + 0.5 * obs[:, R_RESIDUAL : R_RESIDUAL + 2] - obs[:, R_APPLIED : R_APPLIED + 2])


def _scenario(name, duration):
    return dataclasses.replace(SUITES["v1"].scenario(name), duration=duration)


ZERO_RESIDUAL_EPISODES = {"paper": {"duration": 1.0, "t_on": 0.5}, "saturated": {"duration": 2.0},
                          "nominal3": {"duration": 1.0}}  # fmt: skip
"""what each case of the zero residual runs: paper's switch-on brought forward from 5 s (off 0.5 s, then on
0.5 s); saturated for 2 s, in which the 5 N m limit binds (the start) and a random perturbation of seed 2
starts and ends (1.06-1.36 s)"""


@pytest.mark.parametrize("name", ZERO_RESIDUAL_EPISODES)
def test_the_zero_residual_is_the_reference_controller_bit_for_bit(name):
    """Every torque of the zero-residual policy equals the reference controller's (paper: off until
    t_on, then on; saturated: the 5 N m limit binds; nominal3: 3-link arms), and the batched core's
    plant equals the env's."""
    sc = dataclasses.replace(SUITES["v1"].scenario(name), **ZERO_RESIDUAL_EPISODES[name])
    env = robosync_v0.parallel_env(sc)
    policy, reference = ResidualPolicy(env, Model(zero)), ReferenceController.from_env(env)
    obs, _ = env.reset(seed=2)
    core = ResidualCore(sc, 2)
    core.reset(0, np.random.default_rng(2))
    core.reset(1, np.random.default_rng(3))
    steps = 0
    while env.agents:
        a, b = policy.act(obs), reference.act(obs)
        for agent in env.agents:
            np.testing.assert_array_equal(a[agent], b[agent])
        if steps % core.steps_per_decision == 0:
            core.step(np.zeros((2, sc.n_robots, sc.n_joints)), np.ones(2, dtype=bool))
        obs, *_ = env.step(a)
        steps += 1
    np.testing.assert_array_equal(core.world.x[0], env.state())


@pytest.mark.parametrize("name", ["disturbance", "ring16"])
def test_the_policy_sees_and_does_in_evaluation_what_the_core_trains_on(name):
    """With a residual that depends on the observation, the per-step policy in the PettingZoo env and
    the batched core (one decision period per call) see the same observations at every decision and
    reach the same state, bit for bit."""
    sc = _scenario(name, 0.6)
    env = robosync_v0.parallel_env(sc)
    policy = ResidualPolicy(env, Model(feedback), residual_limit=2.0)
    core = ResidualCore(sc, 1, residual_limit=2.0)
    obs, _ = env.reset(seed=4)
    core.reset(0, np.random.default_rng(4))
    seen, residuals = [], []
    while env.agents:
        decision = policy.steps % policy.steps_per_decision == 0
        action = policy.act(obs)
        if decision:
            seen.append(policy.robs[0].copy())
            residuals.append(policy.residual.copy())
        obs, *_ = env.step(action)
    for k, want in enumerate(seen):
        got = core.robot_observations()[0]
        np.testing.assert_array_equal(got, want)
        core.step(feedback(got)[None].astype(np.float32).astype(np.float64), np.ones(1, dtype=bool))
        np.testing.assert_array_equal(core.residual[0], residuals[k])
    assert len(seen) == 60 and np.abs(np.array(residuals)).max() > 0.5
    np.testing.assert_array_equal(core.world.x[0], env.state())


def test_the_residual_is_applied_and_the_observer_is_told():
    """A constant residual reaches the plant on top of the controller's torque, and the observer's input
    term is beta_e(y) times the total applied torque. So eta^ does not take the residual for a
    disturbance and cancel it: the tracking error moves by the residual's acceleration over rho2,
    ``M^-1 r / 100`` (an observer told the controller's torque alone would leave no offset)."""
    sc = _scenario("nominal", 3.0)
    r = np.array([0.01, -0.008])

    def run(residual):
        core = ResidualCore(sc, 1, residual_limit=1.0)
        core.reset(0, np.random.default_rng(0))
        errors = []
        for _ in range(250):  # 2.5 s: the start-up transient is over after 1.5 s
            core.step(np.broadcast_to(residual, (1, sc.n_robots, 2)).copy(), np.ones(1, dtype=bool))
            errors.append(core.robot_observations()[0, :, 0:2])
        return core, np.array(errors[150:])

    (_, e_plain), (pushed, e_pushed) = run(np.zeros(2)), run(r)
    bank, world = pushed.bank, pushed.world
    for i in range(sc.n_robots):
        m11, m12, m22 = mass_matrix(bank.y_prev[0, 2 * i + 1], bank.P_nominal)  # at the measurement it acted on
        np.testing.assert_allclose(np.array([[m11, m12], [m12, m22]]) @ bank.u[0, 2 * i : 2 * i + 2],
                                   world.applied[0, i], rtol=1e-6, atol=1e-9)  # fmt: skip
    offset = (e_pushed - e_plain).mean(axis=(0, 1))
    q2 = world.obs[0, :, 1].mean()
    m11, m12, m22 = mass_matrix(q2, bank.P_nominal)
    want = np.linalg.solve([[m11, m12], [m12, m22]], r) / 100.0
    assert np.all(np.abs(want) > 0.005)
    np.testing.assert_allclose(offset, want, rtol=0.3)


def test_bad_residual_settings_are_clear_errors():
    with pytest.raises(ValueError, match=r"residual_limit must be a number of N m in \(0, torque_limit = 25"):
        ResidualCore("nominal", 1, residual_limit=30.0)
    with pytest.raises(ValueError, match="residual_limit"):
        ResidualCore("nominal", 1, residual_limit=0.0)
    with pytest.raises(ValueError, match="last axis of 2"):
        residual_torque(np.zeros((4, 3)), 1.0)
    with pytest.raises(ValueError, match="must be finite"):
        residual_torque([np.nan, 0.0], 1.0)
    with pytest.raises(ValueError, match="decision_dt"):
        ResidualCore("nominal", 1, decision_dt=0.0015)
    with pytest.raises(ValueError, match="last axis of 3"):
        residual_torque(np.zeros((4, 2)), 1.0, 3)


def test_on_3_link_arms_the_policy_is_the_core_and_the_observer_is_told_the_total_torque():
    """ring3link, a residual that depends on the observation: the per-step policy and the batched core see
    the same 26-number observations and reach the same state bit for bit, and the observer's input term u
    is M_nominal(y)^-1 of the applied torque (the chain's mass matrix)."""
    from agents.residual import residual_obs_size
    from envs.robosync.chain import mass_matrix as chain_mass_matrix

    def feedback3(obs):  # 3 joints: the applied torque from 18, the residual from 21
        return np.tanh(40.0 * obs[:, 0:3] + 0.5 * obs[:, 21:24] - obs[:, 18:21])

    sc = _scenario("ring3link", 0.4)
    env = robosync_v0.parallel_env(sc)
    policy = ResidualPolicy(env, Model(feedback3), residual_limit=2.0)
    core = ResidualCore(sc, 1, residual_limit=2.0)
    assert residual_obs_size(3) == 26 and core.robot_observation_space.shape == (26,)
    assert core.robot_action_space.shape == (3,)
    obs, _ = env.reset(seed=4)
    core.reset(0, np.random.default_rng(4))
    seen = []
    while env.agents:
        decision = policy.steps % policy.steps_per_decision == 0
        action = policy.act(obs)
        if decision:
            seen.append(policy.robs[0].copy())
        obs, *_ = env.step(action)
    for want in seen:
        got = core.robot_observations()[0]
        np.testing.assert_array_equal(got, want)
        core.step(feedback3(got)[None].astype(np.float32).astype(np.float64), np.ones(1, dtype=bool))
    assert np.abs(core.residual).max() > 0.5
    np.testing.assert_array_equal(core.world.x[0], env.state())
    bank, l = core.bank, sc.n_robots
    y = bank.y_prev[0].reshape(l, 3)
    M = chain_mass_matrix(y, np.repeat(bank.links_nominal[None], l, axis=0))
    np.testing.assert_allclose(np.einsum("ijk,ik->ij", M, bank.u[0].reshape(l, 3)), core.world.applied[0],
                               rtol=1e-6, atol=1e-9)  # fmt: skip


@pytest.mark.slow
def test_train_residual_mode_gives_a_policy_of_the_board(tmp_path):
    """``robosync train --mode residual`` on a tiny budget: the saved model loads as a residual policy that
    starts, with ``--zero-init``, as the reference controller would (zero residual before any update)
    and acts through the env with its decision period and residual limit."""
    pytest.importorskip("stable_baselines3")
    import json

    from agents.learned import load
    from baselines.cli import main

    out = tmp_path / "run"
    args = ["train", "--mode", "residual", "--scenarios", "nominal", "--num-envs", "2", "--total-timesteps", "256",
            "--n-steps", "8", "--batch-size", "64", "--duration", "0.5", "--reward-start", "0.1", "--eval-every", "0",
            "--eval-seeds", "0", "--eval-scenarios", "nominal", "--decision-dt", "0.02", "--residual-limit", "0.5",
            "--zero-init", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    saved = json.loads((out / "args.json").read_text())
    assert (saved["mode"], saved["decision_dt"], saved["residual_limit"], saved["zero_init"]) == (
        "residual",
        0.02,
        0.5,
        True,
    )
    env = robosync_v0.parallel_env("ring16", duration=0.1)
    policy = load(out)(env)
    assert isinstance(policy, ResidualPolicy) and policy.steps_per_decision == 20 and policy.residual_limit == 0.5
    obs, _ = env.reset(seed=0)
    policy.reset()
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
    assert np.abs(policy.residual).max() <= 0.5
