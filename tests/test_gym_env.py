"""The Gymnasium environment RoboSync-v0: gymnasium's and stable-baselines3's checkers on every
preset, registration (also in a fresh interpreter), the joint observation, agreement with the
parallel env, bad input and divergence."""

from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs import robosync_v0
from envs.robosync.scenario import PRESETS
from envs.robosync.single import RoboSyncEnv


def make(name="nominal", **overrides) -> RoboSyncEnv:
    return gymnasium.make("envs:RoboSync-v0", scenario=name, **overrides).unwrapped


@pytest.mark.parametrize("name", list(PRESETS))
def test_gymnasium_check_env(name, short, only_expected_warnings):
    env = make(name, **short(name))
    assert isinstance(env, RoboSyncEnv) and env.scenario.name == name
    with only_expected_warnings():
        check_env(env)


def test_gymnasium_check_env_with_rendering(short, only_expected_warnings):
    with only_expected_warnings():
        check_env(make("paper", render_mode="rgb_array", **short("paper")))


def test_stable_baselines3_check_env(short, only_expected_warnings):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with only_expected_warnings():
        sb3_check_env(gymnasium.make("envs:RoboSync-v0", scenario="paper", **short("paper")), warn=True)


def test_make_works_in_a_fresh_interpreter(tmp_path):
    code = textwrap.dedent("""
        import sys
        import gymnasium
        assert "envs" not in sys.modules
        env = gymnasium.make("envs:RoboSync-v0", scenario="nominal", duration=0.01)
        obs, info = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        print(obs.shape, env.action_space.shape, type(env.unwrapped).__name__)
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["(14,)", "(8,)", "RoboSyncEnv"]


def test_unknown_keyword_lists_the_valid_fields():
    with pytest.raises(TypeError, match=r"unknown Scenario field\(s\) dt; valid fields: robots, coupling"):
        gymnasium.make("envs:RoboSync-v0", scenario="nominal", dt=0.01)


def test_spaces_and_joint_observation_layout(short):
    env = make("paper", **short("paper"))
    assert env.action_space.shape == (8,) and env.action_space.dtype == np.float32
    assert np.all(env.action_space.high == 25.0) and env.observation_space.shape == (14,)
    obs, info = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    state = env.state()
    np.testing.assert_array_equal(obs[:8], state[:, :2].astype(np.float32).ravel())
    np.testing.assert_array_equal(obs[8:], env.task.sim.episode.trajectory(env.task.sim.t).ravel().astype(np.float32))
    full = make("paper", observe="full_state", **short("paper"))
    obs, _ = full.reset(seed=3)
    assert full.observation_space.shape == obs.shape == (22,)
    np.testing.assert_array_equal(obs[14:], full.state()[:, 2:].astype(np.float32).ravel())


def test_agrees_with_the_parallel_env(short, assert_identical):
    gym_env = make("disturbance", **short("disturbance"))
    par_env = robosync_v0.parallel_env("disturbance", **short("disturbance"))
    q0 = np.full((4, 2), 0.3)
    obs, info = gym_env.reset(seed=5, options={"q0": q0})
    par_obs, _ = par_env.reset(seed=5, options={"q0": q0})
    rng = np.random.default_rng(0)
    while par_env.agents:
        action = rng.uniform(-30, 30, 8)
        obs, reward, terminated, truncated, info = gym_env.step(action)
        par_obs, rewards, _, truncations, infos = par_env.step(dict(zip(par_env.agents, action.reshape(4, 2))))
        assert_identical(gym_env.state(), par_env.state())
        np.testing.assert_array_equal(obs[:2], par_obs["robot_0"][:2])
        assert reward == pytest.approx(sum(rewards.values()), rel=1e-12)
        np.testing.assert_array_equal(info["saturated"], [infos[a]["saturated"] for a in infos])
        np.testing.assert_array_equal(info["applied_torque"], [infos[a]["applied_torque"] for a in infos])
        assert truncated == truncations["robot_0"] and not terminated
    assert truncated and info.keys() >= {"t", "tracking_error", "sync_error", "controller_on", "diverged"}


def test_seeded_runs_and_pickling_are_exact(short, assert_identical):
    def run(env, seed):
        out = [env.reset(seed=seed)]
        rng = np.random.default_rng(1)
        return out + [env.step(rng.uniform(-10, 10, 8)) for _ in range(20)]

    a, b = make("noisy", **short("noisy")), make("noisy", **short("noisy"))
    assert_identical(run(a, 4), run(b, 4))
    clone = pickle.loads(pickle.dumps(a))
    action = np.linspace(-3, 3, 8)
    assert_identical(a.step(action), clone.step(action))


@pytest.mark.parametrize(
    ("action", "pattern"),
    [
        (np.zeros(7), r"shape \(8,\).*got shape \(7,\)"),
        (np.zeros((4, 2)), r"shape \(8,\).*got shape \(4, 2\)"),
        (np.r_[np.zeros(7), np.nan], r"finite.*\(8,\).*non-finite"),
        (np.r_[np.inf, np.zeros(7)], r"finite.*\(8,\).*non-finite"),
    ],
)
def test_bad_action_raises_and_changes_nothing(action, pattern, short, assert_identical):
    env, twin = make("noisy", **short("noisy")), make("noisy", **short("noisy"))
    env.reset(seed=2)
    twin.reset(seed=2)
    before = env.state()
    with pytest.raises(ValueError, match=pattern):
        env.step(action)
    assert_identical(env.state(), before)
    good = np.full(8, 0.5)
    assert_identical(env.step(good), twin.step(good))


def test_divergence_terminates_with_diverged_info():
    env = make("nominal", duration=0.05, torque_limit=1e9)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.full(8, 1e9))
    assert terminated and not truncated and info["diverged"] is True
    assert np.all(np.isfinite(env.state())) and np.all(np.isfinite(obs))
    env.reset(seed=0, options={"dq0": np.full((4, 2), 500.0)})
    _, _, terminated, truncated, info = env.step(np.zeros(8))
    assert terminated and not truncated and info["diverged"]


def test_rgb_array_render(short):
    env = make("nominal", render_mode="rgb_array", **short("nominal"))
    env.reset(seed=0, options={"dq0": np.full((4, 2), 5.0)})
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and len(np.unique(first)) > 2
    for _ in range(20):
        env.step(np.zeros(8))
    assert not np.array_equal(env.render(), first)


def test_every_adapter_reports_the_cores_one_info_schema(assert_identical):
    """One info schema (``Core.info_values``): the vector env's infos (less the masks), the Gymnasium
    env's and every PettingZoo agent's have its keys, in its order, and the same values (robot i's
    entries for agent i)."""
    kw = {"scenario": "saturated", "duration": 0.02}
    vec = gymnasium.make_vec("envs:RoboSync-v0", num_envs=1, **kw)
    single = gymnasium.make("envs:RoboSync-v0", **kw).unwrapped
    par = robosync_v0.parallel_env(**kw)
    keys = list(vec.unwrapped.core.info_values())
    assert keys == ["t", "tracking_error", "sync_error", "applied_torque", "saturated", "controller_on", "diverged"]
    vec.reset(seed=3), single.reset(seed=3), par.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-10, 10, 8).astype(np.float32)
        *_, vinfo = vec.step(action[None])
        *_, info = single.step(action)
        *_, infos = par.step(dict(zip(par.agents, action.reshape(4, 2))))
        assert [k for k in vinfo if not k.startswith("_")] == keys == list(info)
        for k in keys:
            assert_identical(np.asarray(vinfo[k][0]), np.asarray(info[k]))
        for i, agent in enumerate(infos):
            assert list(infos[agent]) == keys
            for k in keys:
                assert_identical(np.asarray(infos[agent][k]), np.asarray(info[k][i] if np.ndim(info[k]) else info[k]))
    assert any(info["saturated"]), "the test should see a saturated joint"
