"""Tune the paper's controller's gains with Optuna, scored by the leaderboard's own code.

Needs the ``[tune]`` extra (in a clone: ``pip install -e '.[tune]'``). ``docs/tuning.md`` says why
the search space, the seeds and the objective are what they are.

A trial searches four numbers: the observer pole ``p`` (``L = p / 20``, kappa the paper's), the feedback
bandwidth ``w`` and damping ``z`` (``rho = (2 z w, w^2)``) and the coupling scale ``K_scale``; the paper's
gains are ``p = 400, w = 10, z = 1, K_scale = 1``, the first trial of a new study. It runs the
scenarios' episodes on train seeds (``--seeds``), and more train seeds through the switch-on transient
only (``--transients``), and is scored ``score x max(1, worst J_rel / 0.5) x margin(peak joint speed)``
(lower is better; the margin is 1 up to ``--speed-cap``, then 10x per fifth of the room to the
divergence bound). The best ``--confirm`` trials that hold the cap over a ``--tail`` of further train
seeds are re-scored on the dev seeds, which choose the winner; test seeds are never used.

Storage: a path (default ``DIR/study.journal``, or ``journal:PATH``) is an Optuna journal file, which
any number of processes on one machine share (``--workers K``, or several ``robosync tune`` runs);
``postgresql+psycopg2://user@host/db`` lets processes on several machines share a study (``docs/cluster.md``);
``sqlite:///x.db`` is for one process only (several are refused: SQLite loses concurrent updates).
``--trials N`` is the study's total: a re-run with the same ``--storage`` and ``--study`` continues.
Ctrl-C (or SIGTERM) keeps every finished trial. ``--ray [ADDRESS]`` runs each trial's scenarios as Ray
tasks.

Outputs in ``--out``: ``gains.json`` (the winner's gains and parameters, its objective and score on the
dev seeds, per-scenario ``J_rel`` and peak speeds, the seeds used), ``history.png`` and
``importance.png``; ``--per-scenario`` makes one study per scenario, in ``DIR/<scenario>/``.
"""

from __future__ import annotations

from baselines.tune.cli import add_parser, configs, run, search_seeds
from baselines.tune.objective import (
    CONTROLLERS,
    DEV_SEEDS,
    DIVERGED_PRICE,
    OBJECTIVE,
    ORDER,
    SPACE,
    SPEED_CAP,
    TAIL,
    TRANSIENT,
    WARM_START,
    WORST_CAP,
    episodes,
    gains_factory,
    gains_of,
    leaderboard_records,
    margin,
    objective_of,
    objective_text,
    peak_speed,
    record_peak,
    suggest,
    transient,
    transient_peak,
    transient_seeds,
    trial_metrics,
)
from baselines.tune.report import confirm, summary, tail_peaks, tail_seeds, write_outputs
from baselines.tune.study import Config, open_storage, reference_cache, require_optuna
from baselines.tune.workers import optimize

__all__ = [
    "CONTROLLERS", "DEV_SEEDS", "DIVERGED_PRICE", "OBJECTIVE", "ORDER", "SPACE", "SPEED_CAP", "TAIL",
    "TRANSIENT", "WARM_START", "WORST_CAP", "Config", "add_parser", "configs", "confirm", "episodes", "gains_factory",
    "gains_of", "leaderboard_records", "margin", "objective_of", "objective_text", "open_storage", "optimize",
    "peak_speed", "record_peak", "reference_cache", "require_optuna", "run", "search_seeds", "suggest", "summary",
    "tail_peaks", "tail_seeds", "transient", "transient_peak", "transient_seeds", "trial_metrics", "write_outputs",
]  # fmt: skip
