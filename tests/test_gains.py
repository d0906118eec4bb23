"""RoboSyncGains-v0: the zero action is exactly the paper's controller; actions reach the gains."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agents.gains import RoboSyncGainsEnv
from agents.reference import ReferenceController
from envs import robosync_v0


def test_zero_action_is_the_reference_controller():
    env = RoboSyncGainsEnv("paper", duration=5.5, decision_dt=0.05)
    env.reset(seed=4)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        done = term or trunc
    twin = robosync_v0.parallel_env("paper", duration=5.5)
    ctl = ReferenceController.from_env(twin)
    obs, _ = twin.reset(seed=4)
    while twin.agents:
        obs, *_ = twin.step(ctl.act(obs))
    np.testing.assert_array_equal(env.env.state(), twin.state())
    assert info["t"] == pytest.approx(5.5)


def test_actions_set_the_gains_and_change_the_motion():
    env = RoboSyncGainsEnv("nominal", duration=1.0, gain_range=4.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1, -1, 0.5, -1], np.float32))
    g = info["gains"]
    assert g["L"] == pytest.approx(80.0) and g["rho1"] == pytest.approx(5.0)
    assert g["rho2"] == pytest.approx(200.0) and g["K_scale"] == pytest.approx(0.25)
    assert env.controller.observer.L == pytest.approx(80.0)
    assert env.controller.K[0, 1] == pytest.approx(2.5)
    other = RoboSyncGainsEnv("nominal", duration=1.0)
    other.reset(seed=0)
    other.step(np.zeros(4, np.float32))
    assert not np.array_equal(env.env.state(), other.env.state())


def test_checkers_and_registry():
    check_env(gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=0.3).unwrapped)
    env = gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=0.1)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (14,) and env.action_space.shape == (4,)


def test_bad_input():
    env = RoboSyncGainsEnv("nominal", duration=0.1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, np.nan, 0, 0]))
    with pytest.raises(ValueError, match="decision_dt"):
        RoboSyncGainsEnv("nominal", decision_dt=0.0015)
    with pytest.raises(ValueError, match="gain_range"):
        RoboSyncGainsEnv("nominal", gain_range=1.0)
