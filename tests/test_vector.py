"""The batched world through its public doors: make_vec equals N single envs, bit for bit, across
autoresets, divergence and sensor noise; bad input; the SB3 parameter-sharing VecEnv."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import envs  # noqa: F401 - registers the envs
from agents.reference import ReferenceController
from envs import robosync_v0
from envs.robosync.scenario import PRESETS
from envs.robosync.vector import RoboSyncVectorEnv

N = 8


@pytest.mark.parametrize("scenario", list(PRESETS))
def test_env_i_is_the_single_env_seeded_s_plus_i(scenario, short, batch_and_singles, lockstep):
    vec, singles = batch_and_singles("RoboSync-v0", N, scenario, short(scenario, 0.08))
    n = singles[0].scenario.n_steps
    lockstep(vec, singles, 2 * n + 3, np.random.default_rng(0), seed=10)  # two episodes and a bit


def test_a_diverged_env_ends_alone_and_noise_streams_stay_aligned(assert_identical, batch_and_singles, lockstep):
    """Env 2 of a noisy batch diverges on its first step; it autoresets alone, the others go on, and
    its next episode (noise included) is the single env's."""
    vec, singles = batch_and_singles("RoboSync-v0", N, "noisy", {"duration": 0.05})
    vec.reset(seed=5)
    for i, env in enumerate(singles):
        env.reset(seed=5 + i)
    mask = np.zeros(N, dtype=bool)
    mask[2] = True
    fast = np.full((4, 2), 99.9)
    obs, _ = vec.reset(options={"reset_mask": mask, "dq0": fast})
    assert_identical(obs[2], singles[2].reset(options={"dq0": fast})[0])
    lim = 25.0
    actions = np.full(vec.action_space.shape, lim, np.float32)
    obs, rewards, terminated, truncated, infos = vec.step(actions)
    assert terminated.tolist() == [i == 2 for i in range(N)] and infos["diverged"][2]
    pending = [False] * N
    for i, env in enumerate(singles):
        s_obs, _, s_term, _, _ = env.step(actions[i])
        assert_identical(obs[i], s_obs)
        pending[i] = s_term
    lockstep(vec, singles, 60, np.random.default_rng(1), pending)


def test_zero_gain_action_of_the_vector_env_is_the_reference_controller():
    vec = gymnasium.make_vec("envs:RoboSyncGains-v0", num_envs=3, scenario="disturbance", duration=0.4)
    vec.reset(seed=7)
    twins = [robosync_v0.parallel_env("disturbance", duration=0.4) for _ in range(3)]
    obs = [t.reset(seed=7 + i)[0] for i, t in enumerate(twins)]
    controllers = [ReferenceController.from_env(t) for t in twins]
    for _ in range(8):
        _, rewards, *_ = vec.step(np.zeros((3, 4), np.float32))
        for i, twin in enumerate(twins):
            total = 0.0
            for _ in range(50):
                obs[i], r, *_ = twin.step(controllers[i].act(obs[i]))
                total += sum(r.values())
            np.testing.assert_array_equal(vec.unwrapped.core.world.x[i], twin.state())
            assert rewards[i] == total


def test_make_vec_returns_the_batched_env_with_next_step_autoreset():
    vec = gymnasium.make_vec("envs:RoboSync-v0", num_envs=4, scenario="nominal", duration=0.01)
    assert isinstance(vec.unwrapped, RoboSyncVectorEnv)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert vec.observation_space.shape == (4, 14) and vec.single_action_space.shape == (8,)


def test_max_episode_steps_truncates_as_gymnasiums_time_limit(lockstep):
    """``make_vec(..., max_episode_steps=k)`` is N envs of ``make(..., max_episode_steps=k)`` (TimeLimit):
    truncated at the k-th step of every episode, then the NEXT_STEP autoreset; it was accepted and ignored."""
    kw = {"scenario": "disturbance", "duration": 0.05, "max_episode_steps": 7}
    vec = gymnasium.make_vec("envs:RoboSync-v0", num_envs=3, **kw)
    singles = [gymnasium.make("envs:RoboSync-v0", **kw) for _ in range(3)]
    lockstep(vec, singles, 20, np.random.default_rng(1), seed=3)
    vec.reset(seed=0)
    ends = [vec.step(np.zeros(vec.action_space.shape, np.float32))[3].all() for _ in range(8)]
    assert ends == [False] * 6 + [True, False]  # step 7 truncates; step 8 is the reset
    for bad in (0, 2.5, True, -1):
        with pytest.raises(ValueError, match=f"max_episode_steps must be None or an integer >= 1.*{bad!r}"):
            gymnasium.make_vec("envs:RoboSync-v0", num_envs=2, scenario="nominal", max_episode_steps=bad)


def test_bad_actions_are_named_and_nothing_is_applied():
    vec = gymnasium.make_vec("envs:RoboSync-v0", num_envs=3, scenario="nominal", duration=0.1)
    vec.reset(seed=0)
    before = vec.unwrapped.core.world.state.copy()
    bad = np.zeros((3, 8))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"finite .*env\(s\) \[1\]"):
        vec.step(bad)
    with pytest.raises(ValueError, match=r"shape \(3, 8\).*got shape \(3, 7\)"):
        vec.step(np.zeros((3, 7)))
    with pytest.raises(ValueError, match="numbers"):
        vec.step([["a"] * 8] * 3)
    np.testing.assert_array_equal(vec.unwrapped.core.world.state, before)
    gains = gymnasium.make_vec("envs:RoboSyncGains-v0", num_envs=2, scenario="nominal", duration=0.1)
    gains.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        gains.step(np.zeros((2, 3)))
    for env_id in ("envs:RoboSync-v0", "envs:RoboSyncGains-v0"):  # named as the caller named it
        with pytest.raises(ValueError, match="num_envs must be an integer >= 1, got 0"):
            gymnasium.make_vec(env_id, num_envs=0)


def test_normalized_actions_scale_by_the_torque_limit():
    a = gymnasium.make_vec("envs:RoboSync-v0", num_envs=2, scenario="nominal", duration=0.1, normalize_actions=True)
    b = gymnasium.make_vec("envs:RoboSync-v0", num_envs=2, scenario="nominal", duration=0.1)
    assert a.single_action_space.high.tolist() == [1.0] * 8
    a.reset(seed=0)
    b.reset(seed=0)
    act = np.full((2, 8), 0.2, np.float32)
    a.step(act)
    b.step(act.astype(np.float64) * 25.0)  # the scaling happens in float64
    np.testing.assert_array_equal(a.unwrapped.core.world.state, b.unwrapped.core.world.state)


def test_robot_vec_env_slots_terminal_observations_and_seeding():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    from baselines.sb3 import robot_vec_env

    venv = robot_vec_env("RoboSync-v0", 3, seed=4, scenario="nominal", duration=0.003)
    assert isinstance(venv, VecEnv) and venv.num_envs == 12 and venv.action_space.shape == (2,)
    obs = venv.reset()
    single = robosync_v0.parallel_env("nominal", duration=0.003)
    ref, _ = single.reset(seed=5)
    np.testing.assert_array_equal(obs[4:8], np.stack([ref[a] for a in single.agents]))
    for _ in range(3):
        obs, rewards, dones, infos = venv.step(np.zeros((12, 2), np.float32))
    assert dones.all() and all(info["TimeLimit.truncated"] for info in infos)
    assert all("terminal_observation" in info for info in infos)
    assert not np.array_equal(obs[0], infos[0]["terminal_observation"])  # obs is the next episode's first
    with pytest.raises(ValueError, match="unknown env id"):
        robot_vec_env("Acrobot-v1", 2)


def test_ppo_on_robot_vec_env_is_reproducible():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from baselines.sb3 import robot_vec_env

    buffers = []
    for _ in range(2):
        venv = robot_vec_env("RoboSyncGains-v0", 2, scenario="heterogeneous", duration=0.5)
        model = PPO("MlpPolicy", venv, seed=0, n_steps=16, batch_size=64, n_epochs=1, device="cpu")
        model.learn(16 * venv.num_envs)
        buffers.append((model.rollout_buffer.observations.copy(), model.rollout_buffer.actions.copy()))
    np.testing.assert_array_equal(buffers[0][0], buffers[1][0])
    np.testing.assert_array_equal(buffers[0][1], buffers[1][1])


def test_the_pairs_sync_error_is_the_scores_and_coupling_the_neighbours():
    from baselines.protocol.rollout import pair_differences
    from envs.robosync.vector import TorqueCore

    rng = np.random.default_rng(0)
    ring = {k: TorqueCore("ring16", 2, sync_error=k, duration=0.2) for k in ("pairs", "coupling")}
    for core in ring.values():
        for e in range(2):
            core.reset(e, np.random.default_rng(e))
        core.step(rng.uniform(-5, 5, (2, 16, 2)), np.ones(2, dtype=bool))
    q = ring["pairs"].world.x[:, :, :2]
    for e in range(2):
        d = pair_differences(q[e][None])
        score = np.mean(d * d)  # e_sync^2 of this step
        np.testing.assert_allclose(np.mean(ring["pairs"].world.sync_error[e] ** 2), 2 * score, rtol=1e-12)
        assert not np.isclose(np.mean(ring["coupling"].world.sync_error[e] ** 2), 2 * score, rtol=1e-3)
    complete = {k: TorqueCore("nominal", 1, sync_error=k, duration=0.2) for k in ("pairs", "coupling")}
    for core in complete.values():
        core.reset(0, np.random.default_rng(3))
        core.step(np.full((1, 4, 2), 2.0), np.ones(1, dtype=bool))
    np.testing.assert_allclose(complete["pairs"].world.reward, complete["coupling"].world.reward, rtol=1e-14)
    with pytest.raises(ValueError, match="unknown sync_error 'all'; valid: coupling, pairs"):
        TorqueCore("nominal", 1, sync_error="all")
