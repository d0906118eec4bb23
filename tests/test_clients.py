"""The PettingZoo env's real clients keep working: SuperSuit's vector route into stable-baselines3
and TorchRL's PettingZooWrapper (BenchMARL's route). Skipped, saying so, where they are not
installed (both are among the test extras)."""

import warnings

import numpy as np
import pytest

from envs import robosync_v0


def test_supersuit_vec_env_trains_with_sb3():
    ss = pytest.importorskip("supersuit")
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        venv = ss.pettingzoo_env_to_vec_env_v1(robosync_v0.parallel_env("nominal", duration=0.05))
        venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
        model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, device="cpu").learn(64)
    assert venv.num_envs == 8 and model.num_timesteps >= 64


def test_torchrl_pettingzoo_wrapper_rolls_out():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = PettingZooWrapper(env=robosync_v0.parallel_env("nominal", duration=0.05), use_mask=False)
    rollout = env.rollout(10)
    assert rollout.batch_size == (10,)
    obs = rollout["robot", "observation"]  # the four robots form one group
    assert obs.shape == (10, 4, 14) and np.isfinite(obs.numpy()).all()
    assert rollout["robot", "info", "t"].shape == (10, 4)
