"""Plot the gains the ``adaptive`` scheduler picks over one episode of each scenario of suite v0.

``robosync adaptive [--seed 0] [--out docs/adaptive.png]``: per scenario, over time, the observer
pole ``p = L a`` and the feedback bandwidth ``w s`` actually in force (log axis, rad/s; mean over the
robots, the guard's scale ``s`` per robot), and on the right axis the noisy set's weight ``u`` and the
smallest ``s`` over the robots. The rule is in ``agents/adaptive.py``; the seed is a dev seed by
default (the board's test seeds choose nothing, and neither does a figure).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from agents import adaptive
from agents.gainset import check_gain_set
from agents.reference import scenario_of
from baselines.protocol.outputs import output_folder
from baselines.protocol.rollout import rollout
from envs import robosync_v0
from envs.robosync.suites import SUITES


def schedule(scenario: str, seed: int) -> dict:
    """The trace of one episode of ``adaptive`` on a suite scenario: arrays over the decisions."""
    env = robosync_v0.parallel_env(SUITES["v0"].scenario(scenario))
    policy = adaptive.AdaptiveController(scenario_of(env), adaptive.read_sets(), trace=True)
    r = rollout(env, policy, seed)
    env.close()
    t, L, rho1, rho2, K_scale, u, s = (np.array([d[k][0] for d in policy.scheduler.trace]) for k in range(7))
    kappa = check_gain_set(adaptive.read_sets()["quiet"])["kappa"]
    return {"t": t, "p": L.mean(axis=1) * kappa[0] / 3, "w": np.sqrt(rho2).mean(axis=1), "u": u,
            "s_min": s.min(axis=1), "diverged": r.diverged, "t_on": env.scenario.t_on}  # fmt: skip


def figure(seed: int):
    import matplotlib  # when a figure is drawn (tenths of a second --help need not pay), Agg before pyplot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = SUITES["v0"].names
    rows = (len(names) + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(11, 2.3 * rows), dpi=100, sharex=True, squeeze=False)
    handles = []
    for ax, name in zip(axes.flat, names):
        tr = schedule(name, seed)
        t = np.maximum(tr["t"], 1e-3)
        ax.plot(t, tr["p"], color="C0", label="observer pole p = L a [rad/s]")
        ax.plot(t, tr["w"], color="C1", label="bandwidth w s, mean over the robots [rad/s]")
        ax.set_yscale("log")
        ax.set_xscale("log")
        ax.set_ylim(1, 5000)
        ax.set_ylabel("rad/s")
        if tr["t_on"] > 0:
            ax.axvline(tr["t_on"], color="k", lw=0.6, ls=":")
        right = ax.twinx()
        right.plot(t, tr["u"], color="C2", lw=1.2, label="noisy set weight u")
        right.plot(t, tr["s_min"], color="C3", lw=0.8, ls="--", label="guard s (smallest)")
        right.set_ylim(-0.05, 1.05)
        ax.set_title(f"{name} (seed {seed}){' - diverged' if tr['diverged'] else ''}", fontsize=9)
        handles = handles or [h for h in (*ax.get_lines(), *right.get_lines()) if not h.get_label().startswith("_")]
    for ax in axes[-1]:
        ax.set_xlabel("t [s] (log)")
    fig.legend(handles, [h.get_label() for h in handles], loc="lower center", ncol=4, fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return fig


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0, a dev seed)")
    parser.add_argument("--out", default="docs/adaptive.png", help="the PNG to write (default docs/adaptive.png)")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    with output_folder(str(out.parent)):
        fig = figure(args.seed)
        fig.savefig(out)
    print(f"wrote {out}")
    return 0
