"""Learned gain-scheduling policies: a stable-baselines3 model trained on RoboSyncGains-v0 drives
the reference controller's gains in the PettingZoo env, so it can enter the leaderboard.

Loading a model unpickles parts of it (stable-baselines3 ``load``): load only files you trust.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from agents.gains import RoboSyncGainsEnv
from agents.reference import ReferenceController, scenario_of

MODEL_ENV_VAR = "ROBOSYNC_MODEL"


class GainScheduledPolicy:
    """Every ``steps_per_decision`` control steps, ask ``model`` for gains (the RoboSyncGains-v0
    action) from the joint observation; the reference controller acts with them in between."""

    def __init__(self, env, model, decision_dt: float = 0.05, gain_range: float = 4.0):
        scenario = scenario_of(env)
        self._gains = RoboSyncGainsEnv(scenario, decision_dt=decision_dt, gain_range=gain_range)
        self.controller = ReferenceController(scenario)
        self.model = model
        self.agents = self.controller.agents
        self._K0 = scenario.coupling_array
        self.reset()

    def reset(self, seed=None) -> None:
        self.controller.reset()
        self.steps = 0

    def act(self, observations: dict) -> dict:
        if self.steps % self._gains.steps_per_decision == 0:
            y, ref = self.controller.parse(observations)
            joint = np.concatenate([y.ravel(), ref.ravel()]).astype(np.float32)
            action, _ = self.model.predict(joint, deterministic=True)
            g = self._gains.gains(action)
            self.controller.set_gains(L=g["L"], rho=(g["rho1"], g["rho2"]), coupling=self._K0 * g["K_scale"])
        self.steps += 1
        return self.controller.act(observations)


def load(path: str | os.PathLike):
    """A policy factory ``make(env)`` for the model saved by ``robosync train`` in ``path`` (a run folder)."""
    from stable_baselines3 import PPO, SAC

    run = Path(path)
    args = json.loads((run / "args.json").read_text())
    model = {"ppo": PPO, "sac": SAC}[args["algo"]].load(run / "model.zip", device="cpu")

    def make(env):
        return GainScheduledPolicy(env, model, decision_dt=args["decision_dt"], gain_range=args["gain_range"])

    return make


def make(env):
    """Leaderboard entry: ``--policy agents.learned:make`` with ``ROBOSYNC_MODEL=<run folder>``."""
    path = os.environ.get(MODEL_ENV_VAR)
    if not path:
        raise ValueError(f"set {MODEL_ENV_VAR} to the run folder written by `robosync train` (holding model.zip)")
    return load(path)(env)


def _model_version() -> str:
    """sha256 of the run folder's ``args.json`` and ``model.zip`` named by ``ROBOSYNC_MODEL``: the
    leaderboard keys stored results by it, so a retrained model is re-evaluated."""
    path = os.environ.get(MODEL_ENV_VAR)
    if not path:
        return "unset"
    h = hashlib.sha256()
    for name in ("args.json", "model.zip"):
        f = Path(path) / name
        h.update(name.encode() + b"\0" + (f.read_bytes() if f.is_file() else b"missing") + b"\0")
    return h.hexdigest()


make.version = _model_version
