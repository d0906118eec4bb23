"""Behaviour cloning with DAgger: a warm start for a torque policy from a teacher policy, before RL.

``robosync train --mode torque --teacher pd`` runs it before PPO: the teacher (a built-in policy that
commands torques from the observations, e.g. ``pd``) labels every control step of the training envs
with its torques (in ``[-1, 1]`` x torque limit, clipped: what the plant would apply), and the PPO
policy's mean action is fitted to them (mean squared error, Adam) on the normalized features. Round
0 lets the teacher drive; rounds 1, 2, ... let the student drive while the teacher labels the states
the student reaches (DAgger, Ross, Gordon and Bagnell 2011), and every round fits on all the data
gathered so far. The observation statistics of the normalization (``VecNormalize``) are set to those
of the first round's data, with a count (``FROZEN``) that RL's samples cannot move: the cloned policy
keeps seeing its inputs as it was fitted on them (the reward statistics still adapt).

``--bc-label-scale per-joint`` divides each joint's error in the squared loss by that joint's RMS label in the
first round's data (:func:`label_scales`): a joint whose torques are small next to the common limit (a 3-link
arm's light third link) weighs as much in the fit as the others, instead of hardly at all.

Episodes are the training envs' own (the train seed split), so cloning sees no dev or test seed.
"""

from __future__ import annotations

import numpy as np
import torch  # the [rl] extra: only the SB3 backend (baselines.train.sb3) imports this module

from baselines.protocol.policies import env_for, load_policy
from baselines.train.config import LABEL_SCALES
from envs import robosync_v0
from envs.robosync.layout import agent_names

FROZEN = 1e15
"""the count given to the data's observation statistics: RL's samples no longer move them"""

SCALE_FLOOR = 1e-3
"""the smallest per-joint label scale (a fraction of the torque limit): a joint the teacher never moves is not
weighed a million times"""


def _teachers(spec: str, part) -> list:
    """One teacher per env of a robot VecEnv part, built as the leaderboard builds a policy for a blind env."""
    factory = load_policy(spec)
    env = robosync_v0.parallel_env(part.core.scenario)
    return [factory(env_for(factory, env)) for _ in range(part.n_envs)]


def _labels(part, teachers) -> np.ndarray:
    """The teachers' torques for the part's current observations, per slot (n_envs * l, n) in [-1, 1]."""
    obs, agents = part.core.world.obs, agent_names(part.l)
    limit = part.core.scenario.torque_limit
    tau = np.stack([np.stack(list(t.act(dict(zip(agents, obs[e]))).values())) for e, t in enumerate(teachers)])
    return np.clip(tau.reshape(-1, tau.shape[-1]).astype(np.float64) / limit, -1.0, 1.0)


def rollout(venv, teacher: str, steps: int, student=None) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` control steps of every part of the mixture ``venv`` (its robot VecEnvs, un-normalized
    features): the slot features and the teacher's labels of each step; the teacher drives, or
    ``student`` (features -> actions in [-1, 1]) where given."""
    X, Y = [], []
    for part in venv.parts:
        teachers = _teachers(teacher, part)
        features = part.reset()
        for _ in range(steps):
            labels = _labels(part, teachers)
            X.append(features)
            Y.append(labels)
            action = labels if student is None else np.clip(student(features), -1.0, 1.0)
            features, _, dones, _ = part.step(action.astype(np.float32))
            for e in np.flatnonzero(dones[:: part.l]):
                teachers[e].reset()
    return np.concatenate(X).astype(np.float32), np.concatenate(Y).astype(np.float32)


def label_scales(Y: np.ndarray) -> np.ndarray:
    """Each joint's RMS label over the slot steps of ``Y`` (n_samples, n), at least :data:`SCALE_FLOOR`.

    >>> label_scales(np.array([[0.5, 0.01, 0.0], [-0.5, 0.01, 0.0]]))
    array([0.5  , 0.01 , 0.001])
    """
    return np.maximum(np.sqrt(np.mean(np.square(Y.astype(np.float64)), axis=0)), SCALE_FLOOR)


NORMALIZE_ROWS = 1 << 16
"""rows normalized at a time by :func:`normalized`"""


def normalized(venv, X: np.ndarray, rows: int = NORMALIZE_ROWS) -> np.ndarray:
    """``venv.normalize_obs(X)`` as float32, the same bits, a block of ``rows`` at a time: ``VecNormalize`` copies
    its input and works in float64, several times the memory of a DAgger store of millions of samples at once."""
    out = np.empty(X.shape, dtype=np.float32)
    for lo in range(0, len(X), rows):
        out[lo : lo + rows] = venv.normalize_obs(X[lo : lo + rows])
    return out


def fit(policy, X: np.ndarray, Y: np.ndarray, epochs: int, rng: np.random.Generator, batch_size: int = 4096,
        learning_rate: float = 1e-3, scale: np.ndarray | None = None) -> float:  # fmt: skip
    """Fit the SB3 policy's mean action to ``Y`` on the (normalized) features ``X``; returns the last epoch's MSE,
    each joint's error divided by its entry of ``scale`` where given (:func:`label_scales`)."""
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    opt = torch.optim.Adam(params, lr=learning_rate)
    x, y = torch.as_tensor(X), torch.as_tensor(Y)
    inverse = torch.as_tensor(1.0 / (np.ones(Y.shape[-1]) if scale is None else scale), dtype=y.dtype)
    loss_sum = 0.0
    for _ in range(epochs):
        order = torch.as_tensor(rng.permutation(len(x)))
        loss_sum = 0.0
        for lo in range(0, len(x), batch_size):
            idx = order[lo : lo + batch_size]
            mean = policy.action_net(policy.mlp_extractor.forward_actor(x[idx]))
            loss = torch.mean(((mean - y[idx]) * inverse) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach()) * len(idx)
    return loss_sum / len(x)


def clone(model, venv, teacher: str, rounds: int, steps: int, epochs: int, seed: int, log=print,
          learning_rate: float = 1e-3, label_scale: str = "none") -> list[dict]:  # fmt: skip
    """DAgger (module docstring) on ``model`` (SB3 PPO) and its ``VecNormalize`` ``venv`` over the mixture, each
    round's fit by Adam at ``learning_rate``, its loss scaled per ``label_scale`` (:data:`LABEL_SCALES`); returns
    per round the samples gathered so far and the fit's MSE (per joint over its scale with ``per-joint``)."""
    if label_scale not in LABEL_SCALES:
        raise ValueError(f"unknown label scale {label_scale!r}; valid: {', '.join(LABEL_SCALES)}")
    rng = np.random.default_rng(seed)
    mixture = venv.venv
    X, Y = rollout(mixture, teacher, steps)
    scale = label_scales(Y) if label_scale == "per-joint" else None
    venv.obs_rms.mean = X.astype(np.float64).mean(axis=0)
    venv.obs_rms.var = X.astype(np.float64).var(axis=0)
    venv.obs_rms.count = FROZEN
    policy = model.policy

    def student(features: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(venv.normalize_obs(features).astype(np.float32))
            return policy.action_net(policy.mlp_extractor.forward_actor(x)).numpy()

    if scale is not None:
        log(f"behaviour cloning: per-joint label scales {np.array2string(scale, precision=4)}")
    history = []
    for r in range(rounds):
        if r > 0:
            Xr, Yr = rollout(mixture, teacher, steps, student)
            X, Y = np.concatenate([X, Xr]), np.concatenate([Y, Yr])
        mse = fit(policy, normalized(venv, X), Y, epochs, rng, learning_rate=learning_rate, scale=scale)
        history.append({"round": r, "samples": int(len(X)), "mse": mse})
        log(f"behaviour cloning round {r}: {len(X)} samples, mse {mse:.3g}")
    return history
