"""Portable actors: a trained policy's mean action in float64 loops of a fixed order, and whether a
model fits a scenario.

A PPO model acts through :class:`Actor`: its mean action (what ``predict(deterministic=True)``
returns) from the network's weights, not through torch. torch's CPU kernels (MKL, oneDNN) pick code
by CPU (AVX2, AVX-512) and differ in the last bits, which grow into different episodes; the Actor
gives the same bits on every CPU, within 1e-5 of torch's float32 forward pass (tested). An RLlib
run's policy is saved as plain arrays (:func:`save_actor`, :func:`load_actor`: ``actor.npz``), loaded
without Ray or torch. :class:`Normalizer` is SB3's ``VecNormalize`` observation normalization.

A model's observation size depends on the arms' joint count: :func:`check_model_width` refuses a model
trained for another joint count with a ValueError naming both (``agents.learned``, ``agents.residual``).
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np

from agents.mlp import mlp_forward
from agents.recurrent import RecurrentActor


def check_model_joints(trained: int, scenario, what: str) -> None:
    """ValueError unless a model trained for arms of ``trained`` joints is given a scenario of such arms:
    its observation (gains, residual, torque features) has a size set by the joint count."""
    n = scenario.nominal.n_links
    if int(trained) != n:
        raise ValueError(f"{what} was trained for arms of {int(trained)} joints; this scenario's arms have {n} "
                         f"joints (its observation has another size): train a model on {n}-joint arms")  # fmt: skip


def model_width(model) -> int | None:
    """The observation width a model takes (an :class:`MLPActor`'s first layer, an SB3 model's
    observation space), or None where it cannot be told."""
    if isinstance(model, MLPActor):
        return int(model.weights[0].shape[1])
    if hasattr(model, "n_in"):  # agents.recurrent.RecurrentActor
        return int(model.n_in)
    shape = getattr(getattr(model, "observation_space", None), "shape", None)
    return int(np.prod(shape)) if shape else None


def check_model_width(model, width_of, scenario, what: str) -> None:
    """ValueError naming both joint counts when ``model`` takes another observation width than the one
    ``width_of(n)`` gives for this scenario's ``n`` joints (a model trained for another joint count)."""
    width, n = model_width(model), scenario.nominal.n_links
    if width is None or width == width_of(n):
        return
    trained = [k for k in range(1, 33) if width_of(k) == width]
    if trained:
        check_model_joints(trained[0], scenario, what)
    raise ValueError(f"{what} takes observations of {width} numbers; this scenario's arms of {n} joints give "
                     f"{width_of(n)}")  # fmt: skip


class MLPActor:
    """The mean action of an MLP of tanh layers (linear output) from its float64 ``weights`` (out, in) and
    ``biases``, the same bits on every CPU (module docstring). ``predict`` mimics an SB3 model's."""

    def __init__(self, weights, biases):
        self.weights = numba.typed.List([np.asarray(w, dtype=np.float64) for w in weights])
        self.biases = numba.typed.List([np.asarray(b, dtype=np.float64) for b in biases])
        self.n_out = self.weights[-1].shape[0]

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.weights[0].shape[1])
        out = np.empty((len(x), self.n_out))
        mlp_forward(x, self.weights, self.biases, out)
        return out.astype(np.float32), None


class Actor(MLPActor):
    """The mean action of a stable-baselines3 PPO (or A2C) policy with an MLP of tanh layers, from its
    weights (:class:`MLPActor`)."""

    def __init__(self, model):
        import torch
        from stable_baselines3.common.torch_layers import FlattenExtractor

        policy = model.policy
        layers = [m for m in policy.mlp_extractor.policy_net] + [policy.action_net]
        linear = [m for m in layers if isinstance(m, torch.nn.Linear)]
        others = [m for m in layers if not isinstance(m, (torch.nn.Linear, torch.nn.Tanh))]
        tanh_after = [
            isinstance(b, torch.nn.Tanh) for a, b in zip(layers, layers[1:]) if isinstance(a, torch.nn.Linear)
        ]
        if (
            others
            or tanh_after != [True] * (len(linear) - 1)
            or policy.squash_output
            or not isinstance(policy.pi_features_extractor, FlattenExtractor)
        ):
            raise ValueError(f"Actor needs an MLP policy of Linear + Tanh layers, got {layers}")
        super().__init__([m.weight.detach().double().numpy() for m in linear],
                         [m.bias.detach().double().numpy() for m in linear])  # fmt: skip


class _Stats(NamedTuple):
    mean: np.ndarray
    var: np.ndarray


class Normalizer:
    """The observation normalization of SB3's ``VecNormalize``, as saved with the model."""

    def __init__(self, vecnormalize_path: Path | None):
        self.rms = None
        if vecnormalize_path is not None and vecnormalize_path.is_file():
            with open(vecnormalize_path, "rb") as f:
                vn = pickle.load(f)
            if vn.norm_obs:
                self.rms, self.clip, self.eps = vn.obs_rms, vn.clip_obs, vn.epsilon

    @classmethod
    def fixed(cls, mean, var, clip: float = 10.0, eps: float = 1e-8) -> Normalizer:
        """The same normalization with fixed statistics (an ``actor.npz``'s)."""
        self = cls(None)
        self.rms, self.clip, self.eps = _Stats(np.asarray(mean), np.asarray(var)), float(clip), float(eps)
        return self

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self.rms is None:
            return obs
        z = (obs - self.rms.mean) / np.sqrt(self.rms.var + self.eps)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)


def save_actor(path: Path, actor: MLPActor, mean, var, clip: float = 10.0) -> None:
    """``actor.npz``: an actor's layers and its observation statistics (``robosync train --backend rllib``);
    an ``agents.recurrent.RecurrentActor``'s cell weights too."""
    arrays = {f"W{k}": w for k, w in enumerate(actor.weights)} | {f"b{k}": b for k, b in enumerate(actor.biases)}
    arrays |= actor.arrays() if hasattr(actor, "arrays") else {}
    tmp = Path(path).with_suffix(".tmp.npz")
    np.savez(tmp, layers=len(actor.weights), obs_mean=mean, obs_var=var, clip=clip, **arrays)
    tmp.replace(path)


def load_actor(path: Path) -> tuple[MLPActor, Normalizer]:
    """The actor and normalizer of an ``actor.npz`` (plain arrays: nothing is unpickled); one that holds a
    ``cell`` is an ``agents.recurrent.RecurrentActor``."""
    with np.load(path, allow_pickle=False) as f:
        n = int(f["layers"])
        head = [f[f"W{k}"] for k in range(n)], [f[f"b{k}"] for k in range(n)]
        if "cell" in f:
            pre = int(f["pre"]) if "pre" in f else 0  # an MLP before the cell (RLlib's LSTM encoder)
            actor = RecurrentActor(str(f["cell"]), f["W_ih"], f["W_hh"], f["b_ih"], f["b_hh"], *head,
                                   [f[f"PW{k}"] for k in range(pre)], [f[f"Pb{k}"] for k in range(pre)])  # fmt: skip
        else:
            actor = MLPActor(*head)
        return actor, Normalizer.fixed(f["obs_mean"], f["obs_var"], float(f["clip"]))
