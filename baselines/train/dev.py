"""The dev score of a training run: the leaderboard's score of a policy on the dev seeds, the reward
weights it gives each training scenario, and the lines a curve is drawn against."""

from __future__ import annotations

import json

from tqdm import tqdm

from agents.tuned import SUITE_GAINS, controller
from baselines.protocol.episodes import check_scenario, run_policy
from baselines.protocol.policies import load_policy
from baselines.protocol.scoring import J_rel, geometric_mean, mean
from envs.robosync.suites import SUITES


class DevScore:
    """The leaderboard's score of a policy factory on the dev seeds (``baselines.protocol.scoring``'s ``J_rel``
    and geometric mean on ``baselines.protocol.episodes.run_policy``'s records: the leaderboard's path, the
    reference as batched worlds). The reference is scored on ``scenarios`` and ``also`` (the training ones),
    scenarios of ``suite`` (a name of ``envs.robosync.suites.SUITES``; None: the presets, v0's and v1's)."""

    def __init__(self, scenarios: list[str], seeds, progress: bool = True, also=(), suite: str | None = None):
        self.scenarios, self.seeds = scenarios, tuple(seeds)
        self.suite = None if suite is None else SUITES[suite]
        self.reference = self._J(load_policy("reference"), "reference", progress, [*scenarios, *also])

    def _J(self, factory, spec: str, progress: bool = False, scenarios=None) -> dict:
        """Per scenario: the J of each dev seed."""
        out = {}
        for s in tqdm(list(dict.fromkeys(scenarios or self.scenarios)), desc=f"dev scenarios ({spec})",
                      unit="scenario", disable=not progress, leave=False):  # fmt: skip
            out[s] = [r["J"] for r in run_policy(spec, factory, s, check_scenario(s, {}, self.suite), self.seeds, {})]
        return out

    def __call__(self, factory, spec: str = "learned") -> tuple[float, dict]:
        J = self._J(factory, spec)
        rel = {s: J_rel(J[s], self.reference[s]) for s in self.scenarios}
        return geometric_mean(rel.values()), rel


def reward_scales(reference: dict, names: list[str], scale: bool = True) -> list[float]:
    """The weight of each training scenario's rewards: ``1 / (the reference's mean dev J)^2`` (J floored at
    1e-6 rad), so that every scenario counts as it does in a score of ratios; all 1 without ``scale``.

    >>> reward_scales({"a": [0.01, 0.03], "b": [0.0, 0.0]}, ["a", "b"])
    [2500.0, 1000000000000.0]
    """
    if not scale:
        return [1.0] * len(names)
    return [1.0 / max(mean(reference[s]), 1e-6) ** 2 for s in names]


def fixed_gains(gains: dict):
    """A policy factory: the reference controller with one fixed gain set (``agents.tuned.controller``)."""

    def make(env):
        return controller(env, gains)

    make.batched = True
    return make


def tuned_dev_score(scenarios, seeds) -> float | None:
    """The committed ``tuned`` gain set's score, if its file records one on exactly these dev
    ``scenarios`` (any order) and ``seeds``: only then is it comparable with a run's curve."""
    try:
        data = json.loads(SUITE_GAINS.read_text())
    except (OSError, ValueError):
        return None
    same = sorted(data.get("scenarios", [])) == sorted(scenarios) and list(data.get("seeds", [])) == list(seeds)
    return float(data["score"]) if same and isinstance(data.get("score"), (int, float)) else None
