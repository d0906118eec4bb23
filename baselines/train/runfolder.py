"""A training run's folder: its saved arguments and metadata, the dev evaluations' log (``eval.csv``, the
best checkpoint so far in ``best/``) and its figures (``curve.png``, ``gains.png``). Both backends write it."""

from __future__ import annotations

import csv
import dataclasses
import importlib.metadata
import json
import math
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents.learned import load
from agents.schedule import DEFAULT_GAINS, GAIN_NAMES
from baselines.protocol.outputs import save_png, write_atomic
from baselines.protocol.policies import env_for
from baselines.train.config import Args, base_of, scenario_names, space_of, suite_scenario
from baselines.train.dev import DevScore, tuned_dev_score
from envs import robosync_v0
from envs.robosync.suites import SUITES

VERSIONED = ("robosync", "numpy", "numba", "gymnasium", "pettingzoo", "stable-baselines3", "sb3-contrib", "torch", "ray")
"""the packages whose versions ``metadata.json`` records (None where not installed)"""


def saved_args(args: Args) -> str:
    """``args.json``: the arguments, and the base gain set's values (so a model loads without the file);
    with ``--space tuner``, ``space`` is the space itself (``agents.space.TunerSpace.to_json``)."""
    space = space_of(args)
    extra = {"base": base_of(args)} if space is None else {"base": None, "space": space.to_json()}
    first = scenario_names(args.scenarios, "--scenarios", args.mode == "torque", args.suite)[0]
    extra["n_joints"] = suite_scenario(first, args.suite).n_joints
    return json.dumps({**dataclasses.asdict(args), **extra}, indent=2)


def seeds_used(plan: dict) -> dict:
    """What ``metadata.json`` records of the seeds: the train seeds the training envs first reset with
    (their range, and per scenario) and the dev seeds of the evaluations."""
    per = {name: [r[0], r[-1]] for name, r in zip(plan["train"], plan["train_seeds"])}
    return {"train": [plan["train_seeds"][0][0], plan["train_seeds"][-1][-1]], "train_per_scenario": per,
            "dev": list(plan["seeds"])}  # fmt: skip


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def metadata(args: Args, wall_s: float, timesteps: int) -> dict:
    """The command, the arguments, the packages' versions, the seed, the wall time and the timesteps of a run."""
    command = "robosync " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("robosync") else " ".join(sys.argv)
    return {"command": command, "args": dataclasses.asdict(args), "versions": {p: _version(p) for p in VERSIONED},
            "python": platform.python_version(), "seed": args.seed, "wall_s": round(wall_s, 1),
            "timesteps": int(timesteps)}  # fmt: skip


class EvalLog:
    """The dev evaluations of a run: each saves the policy into the run folder, scores it (:class:`DevScore`),
    adds a row to ``eval.csv`` and to the curve, and keeps the best so far in ``best/``; the clock of the run
    starts at its creation."""

    def __init__(self, out: Path, scorer: DevScore):
        self.out, self.scorer = out, scorer
        self.rows: list[dict] = []
        self.best = math.inf
        self.start = time.perf_counter()
        self._file = open(out / "eval.csv", "w", newline="")
        self._writer = csv.DictWriter(self._file, ["timesteps", "wall_s", "dev_score", *scorer.scenarios])
        self._writer.writeheader()

    def wall_s(self) -> float:
        return time.perf_counter() - self.start

    def evaluate(self, timesteps: int, save: Callable[[Path], None]) -> dict:
        """``save(folder)`` writes the policy as it is now; returns the new row (``dev_score`` and per scenario ``J_rel``)."""
        save(self.out)
        score, rel = self.scorer(load(self.out), "learned")
        row = {"timesteps": timesteps, "wall_s": round(self.wall_s(), 1), "dev_score": score, **rel}
        self.rows.append(row)
        self._writer.writerow(row)
        self._file.flush()
        if score < self.best:
            self.best = score
            save(self.out / "best")
        tqdm.write(f"[{timesteps} timesteps, {row['wall_s']:.0f} s] dev score {score:.3f} (best {self.best:.3f})")
        return row

    def close(self) -> None:
        self._file.close()

    def finish(self, args: Args, plan: dict, timesteps: int, title: str, extra: dict, lines: dict | None = None,
               unit: str = "timesteps") -> Path:  # fmt: skip
        """The curve (``title``; ``lines``: other policies' dev scores) and ``metadata.json`` (``extra`` added);
        returns the run folder."""
        self.close()
        if self.rows:
            plot_curve(self.rows, self.out / "curve.png", title, tuned_dev_score(plan["eval"], plan["seeds"]), lines)
        wall = self.wall_s()
        meta = {**metadata(args, wall, timesteps), "seeds": seeds_used(plan), "best_dev_score": self.best, **extra}
        write_atomic(self.out / "metadata.json", json.dumps(meta, indent=2))
        print(f"wrote {self.out}: best dev score {self.best:.3f} in {wall:.0f} s ({timesteps} {unit})")
        return self.out


def _pyplot():
    """matplotlib's pyplot on the Agg backend (no display); imported when a figure is drawn, as it takes a
    few tenths of a second that a run's checks and ``--help`` need not pay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curve(rows: list[dict], path: Path, title: str, tuned: float | None = None, lines: dict | None = None) -> None:
    """The dev score over training; ``tuned``: the committed tuned set's score on the same scenarios and
    seeds, drawn as a line (None: not comparable, not drawn); ``lines``: other policies' scores on them
    (name -> score), drawn as lines too."""
    fig, ax = _pyplot().subplots(figsize=(6.4, 3.6), dpi=110)
    x = [r["timesteps"] for r in rows]
    ax.plot(x, [r["dev_score"] for r in rows], "o-", label="learned (dev seeds)")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="reference = 1")
    if tuned is not None:
        ax.axhline(tuned, color="tab:green", ls=":", lw=1.5, label=f"tuned ({tuned:.3g}, dev)")
    for (name, value), color in zip((lines or {}).items(), ("tab:purple", "tab:brown", "tab:gray")):
        ax.axhline(value, color=color, ls="-.", lw=1.2, label=f"{name} ({value:.3g}, dev)")
    ax.set_yscale("log")
    ax.set_xlabel("slot decisions (env steps x robots)")
    ax.set_ylabel("score (geo. mean J / J_ref)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_png(fig, path)


def gains_trace(factory, scenario: str, seed: int) -> tuple[list, np.ndarray, np.ndarray, np.ndarray]:
    """One dev episode of a gains policy on ``scenario`` (a name of suite v0's, or a Scenario): the decision times, the gains in force at each
    ``(decisions, l, 4)``, whether each is after the switch-on, and the zero action's gains."""
    env = robosync_v0.parallel_env(scenario)
    policy = factory(env_for(factory, env))
    obs, _ = env.reset(seed=seed)
    policy.reset(seed=seed)
    zero = policy.gains[0].copy()
    times, gains = [], []
    while env.agents:
        decision = policy.steps % policy.steps_per_decision == 0
        action = policy.act(obs)
        if decision:
            times.append(env.task.sim.t)
            gains.append(policy.gains.copy())
        obs, *_ = env.step(action)
    return times, np.array(gains), np.array(times) >= env.scenario.t_on, zero


def gains_figure(run: Path, path: Path, scenarios=None, seed: int = 0) -> dict:
    """What the learned gains policy does: its gains over one dev episode of each scenario (default: every
    suite v0 scenario; names or Scenarios; the mean over the robots), against the paper's gains and the zero action's;
    returns the mean gains per scenario after the switch-on."""
    factory = load(run)
    scenarios = list(SUITES["v0"].names) if scenarios is None else list(scenarios)
    plt = _pyplot()
    fig, axes = plt.subplots(len(GAIN_NAMES), 1, figsize=(7.5, 8.0), dpi=100, sharex=True)
    colors = plt.get_cmap("tab10").colors
    summary, zero = {}, None
    for k_s, scenario in enumerate(scenarios):
        times, g, on, first = gains_trace(factory, scenario, seed)  # g: (decisions, l, 4)
        zero = first if zero is None else zero
        name = getattr(scenario, "name", scenario)
        summary[name] = dict(zip(GAIN_NAMES, g[on].mean(axis=(0, 1)).round(3).tolist()))
        for k, ax in enumerate(axes):
            ax.plot(times, g[:, :, k].mean(axis=1), color=colors[k_s % len(colors)], lw=1.1, label=name)
    for k, ax in enumerate(axes):
        ax.axhline(DEFAULT_GAINS[k], color="k", ls="--", lw=1, label="paper" if k == 0 else None)
        ax.axhline(zero[k], color="0.5", ls=":", lw=1.2, label="zero action" if k == 0 else None)
        ax.set_ylabel(GAIN_NAMES[k])
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, 1.45))
    axes[-1].set_xlabel(f"t [s] (dev seed {seed}; mean over the robots)")
    fig.suptitle("learned gains over one episode of each scenario", fontsize=10, y=0.995)
    fig.tight_layout()
    save_png(fig, path)
    return summary
