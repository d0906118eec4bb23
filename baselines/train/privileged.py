"""``robosync train --privileged-critic``: an asymmetric actor-critic for PPO in torque mode (the critic reads
the true state in training only, the actor stays blind).

The training envs append each robot's privileged state to its slot's observation (:class:`PrivilegedFeatures`):

| columns (after the blind features) | quantity | unit |
|---|---|---|
| ``n`` | true joint positions ``q`` | rad |
| ``n`` | true joint velocities ``dq`` | rad/s |
| ``n`` | the external torque on the robot during the last step (the scenario's disturbance) | N m |

(``n`` joints per robot), what no deployed policy measures. :class:`PrivilegedCriticPolicy` is SB3's
actor-critic with one change: its policy net reads the first ``blind`` columns only (the features the
evaluated policy computes, ``agents.learned.TorqueView``), its value net all of them. ``VecNormalize``'s
statistics are per column, so those of the blind columns are what they would be without the others.

What a run folder holds as ``model.zip`` + ``vecnormalize.pkl`` is the blind actor alone
(:func:`blind_export`): an ordinary PPO ``MlpPolicy`` model of the blind width (policy net, action net and log
std copied; its value net is a fresh one, not the critic, which needs the true state) and the normalization
of the blind columns. It loads and evaluates as any PPO torque model (``agents.learned``), the same through the
leaderboard's blind view. The whole model (the critic with it) is saved beside it in ``privileged/``.

Needs the ``[rl]`` extra (SB3, torch), as ``baselines.train.sb3``, which imports this module.
"""

from __future__ import annotations

import copy
import warnings

import gymnasium
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.torch_layers import MlpExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

PRIVILEGED_PER_JOINT = 3
"""privileged columns per joint: true q, true dq, the external torque"""


class PrivilegedFeatures:
    """A robot VecEnv's slot features (``baselines.sb3.SlotFeatures``: ``space``, ``__call__``, ``restart``,
    ``acted``) with each robot's privileged state (module docstring) read from the env's world and appended."""

    def __init__(self, features, core):
        self.features, self.world = features, core.world
        self.blind = int(features.space.shape[0])
        width = self.blind + PRIVILEGED_PER_JOINT * self.world.n_joints
        self.space = gymnasium.spaces.Box(-np.inf, np.inf, (width,), np.float32)

    def truth(self, envs=None) -> np.ndarray:
        """``(N, l, 3 n)`` float32: every robot's true q, dq and external torque (only the envs of the mask ``envs``)."""
        w = self.world
        rows = slice(None) if envs is None else np.flatnonzero(envs)
        return np.concatenate([w.x[rows], w.perturbation[rows]], axis=-1).astype(np.float32)

    def __call__(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        return np.concatenate([self.features(obs, fresh), self.truth()], axis=-1)

    def restart(self, obs: np.ndarray, envs: np.ndarray) -> np.ndarray:
        return np.concatenate([self.features.restart(obs, envs), self.truth(envs)], axis=-1)

    def acted(self, actions: np.ndarray) -> None:
        self.features.acted(actions)


def with_privileged(part):
    """The robot VecEnv ``part`` (torque mode: its slots observe features) observing the privileged columns too."""
    if part.features is None:
        raise ValueError("--privileged-critic appends to the torque features; this env's slots observe no features")
    part.features = PrivilegedFeatures(part.features, part.core)
    part.observation_space = part.features.space
    return part


def blind_width(venv) -> int:
    """The blind columns of a (normalized) mixture of privileged robot VecEnvs: what the actor reads."""
    while not hasattr(venv, "parts"):
        venv = venv.venv
    return venv.parts[0].features.blind


class BlindActorExtractor(MlpExtractor):
    """SB3's ``MlpExtractor`` whose policy net reads the first ``blind`` features, its value net all of them."""

    def __init__(self, feature_dim: int, net_arch, activation_fn, device, blind: int):
        super().__init__(feature_dim, net_arch, activation_fn, device)
        self.blind = int(blind)
        self.policy_net = MlpExtractor(self.blind, net_arch, activation_fn, device).policy_net

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self.policy_net(features[..., : self.blind])


class PrivilegedCriticPolicy(ActorCriticPolicy):
    """PPO's actor-critic with a blind actor (:class:`BlindActorExtractor`; ``blind``: its columns)."""

    def __init__(self, *args, blind: int, **kwargs):
        self.blind = int(blind)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = BlindActorExtractor(self.features_dim, self.net_arch, self.activation_fn, self.device,
                                                 self.blind)  # fmt: skip

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "blind": self.blind}


class _Spaces(gymnasium.Env):
    """An env that is only its spaces: what SB3 needs to build a model or a normalization of them."""

    def __init__(self, observation_space, action_space):
        self.observation_space, self.action_space = observation_space, action_space


def blind_export(model: PPO, venv) -> tuple[PPO, VecNormalize | None]:
    """The blind actor of a :class:`PrivilegedCriticPolicy` model (module docstring) and, where ``venv`` is a
    ``VecNormalize``, the normalization of its blind columns."""
    policy, blind = model.policy, model.policy.blind
    box = model.observation_space
    spaces = DummyVecEnv([lambda: _Spaces(gymnasium.spaces.Box(box.low[:blind], box.high[:blind], dtype=box.dtype),
                                          model.action_space)])  # fmt: skip
    kwargs = {k: v for k, v in model.policy_kwargs.items() if k != "blind"}
    with torch.random.fork_rng(), warnings.catch_warnings():  # saving moves no RNG of the run; one env, one batch
        warnings.simplefilter("ignore", UserWarning)
        out = PPO("MlpPolicy", spaces, learning_rate=model.learning_rate, n_steps=model.n_steps,
                  batch_size=model.batch_size, gamma=model.gamma, use_sde=model.use_sde, policy_kwargs=kwargs,
                  device="cpu")  # fmt: skip
    for mine, theirs in ((out.policy.mlp_extractor.policy_net, policy.mlp_extractor.policy_net),
                         (out.policy.action_net, policy.action_net)):  # fmt: skip
        mine.load_state_dict(theirs.state_dict())
    with torch.no_grad():
        out.policy.log_std.copy_(policy.log_std)
    out.num_timesteps = model.num_timesteps
    if not isinstance(venv, VecNormalize):
        return out, None
    norm = VecNormalize(spaces, norm_obs=venv.norm_obs, norm_reward=venv.norm_reward, clip_obs=venv.clip_obs,
                        clip_reward=venv.clip_reward, gamma=venv.gamma, epsilon=venv.epsilon)  # fmt: skip
    norm.obs_rms = RunningMeanStd(shape=(blind,))
    norm.obs_rms.mean, norm.obs_rms.var = venv.obs_rms.mean[:blind].copy(), venv.obs_rms.var[:blind].copy()
    norm.obs_rms.count = venv.obs_rms.count
    norm.ret_rms = copy.deepcopy(venv.ret_rms)
    return out, norm
