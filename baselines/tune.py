"""Tune the paper's controller's gains with Optuna, scored by the leaderboard's own code.

``robosync tune [--scenarios all|a,b] [--seeds train:8] [--seeds-for SCENARIO=SEEDS] [--transients 32]
[--trials N] [--storage URL] [--study NAME] [--workers K] [--out DIR] [--duration S] [--sampler tpe|cmaes] [--per-scenario]
[--confirm N] [--speed-cap RAD_S] [--tail N] [--suite v0|v1] [--warm-start gains.json] [--guarded]
[--allocation plain|prioritized] [--ray [ADDRESS]]``. Needs the ``[tune]`` extra (in a clone: ``pip install -e '.[tune]'``).

**Search space.** Four numbers, each where it searches best:

| parameter | range | gains |
|---|---|---|
| ``p`` observer pole [rad/s], log | 100-3000 | ``kappa = (3a, 3a^2, a^3)`` with ``a = 20``, ``L = p / a`` |
| ``w`` feedback bandwidth [rad/s], log | 3-80 | ``rho1 = 2 z w``, ``rho2 = w^2`` |
| ``z`` feedback damping | 0.3-3 | |
| ``K_scale`` coupling factor, log | 0.01-3 | ``K_cp`` = K_scale x the scenario's |

With kappa as ``(s + a)^3`` the observer's error dynamics are ``(s + L a)^3``: ``L`` and ``a``
enter only as their product, so searching both would spend the sampler on a flat ridge;
``p = L a`` is the one observer parameter (``a`` stays the paper's 20). ``(rho1, rho2)`` are stable only
together (a cone in that plane); bandwidth and damping are independent, and ``w`` is a scale, so
it is searched on a log axis, as ``p`` and ``K_scale`` are. The paper's gains are ``p = 400,
w = 10, z = 1, K_scale = 1`` exactly (their trial scores 1.00).

**Seeds.** A trial runs its episodes on train seeds (``--seeds train:8``: 10000-10007), and for
the margin below ``--transients`` further train seeds per scenario (10008-10039) only through the
switch-on transient (``t_on + TRANSIENT``: the episode's first half second after the switch-on,
bitwise its start); candidates run ``--tail`` more (10040-10439 by default) through the same
transient; the best ``--confirm`` trials that hold the speed cap there are re-scored on the dev
seeds 0-4, which choose among them; the test seeds 1000-1009 (the leaderboard's) are refused, and
so are dev seeds as search seeds. ``gains.json`` names them all: ``search_seeds``,
``transient_seeds``, ``tail_seeds`` (first and last), ``confirm_seeds``. ``--seeds-for
SCENARIO=SEEDS`` (repeatable; train seeds, as ``--seeds``) searches one scenario's episodes on its
own seeds (``search_seeds_for`` in ``gains.json``): for a scenario whose mean J is made by rare
episodes, as ``saturated``'s is by the few where the torque limit binds (on about 1 train seed in
27, none of 10000-10007), a handful of seeds never shows the sampler what it is scored on. Its
transients and tail stay the shared ones (they may then overlap its own seeds: a transient run twice
adds nothing to the peak, nor takes anything from it).

**Objective** (lower is better): ``score x max(1, worst J_rel / 0.5) x margin(peak)``, where
``J_rel`` and ``score`` are the leaderboard's (``baselines.protocol.scoring``'s ratio of mean J and
geometric mean, on the records of ``baselines.protocol.episodes.episode_metrics``; the reference's J
per scenario and seed is computed once per study by the leaderboard's ``run_episodes`` and kept in
the study's user attributes). The first factor guards against trading one scenario badly for the
others: a set worse than half the reference's error anywhere pays for it in proportion.

The second is the **margin to divergence**. An episode ends as diverged (J = 1 rad) when a joint
passes 100 rad/s, and every divergence of a tuned set seen (the first ``tuned-per-scenario`` on
``ring16`` test seeds 1001 and 1008, ``disturbance`` and ``ring16`` sets on train seeds) happened
17-25 ms after the switch-on, in the transient that stiff feedback drives through the initial
error (the same gains hold on the other seeds: the loop is stable, the transient crosses the
bound; it grows with the feedback's bandwidth ``w`` over its damping ``z``, hardly with the
observer's ``p``). So closeness to divergence is the **peak joint speed**, a
continuous distance to the bound on every episode where J only sees the cliff once a seed has
fallen off it. ``peak`` is the fastest joint over every robot of the trial's episodes and
transients: 40 seeds' tail, not 3 seeds' (the old ``ring16`` set peaked at 85-93 rad/s on its 3
dev seeds and diverged on 2 of 40 train seeds), for a fifth more simulated time on the scenarios
that switch on at t = 0 (``paper``'s 5 s of free oscillation before its switch-on make its
transients cost as much as its episodes).

``margin(v)`` is a **cap**: 1 up to ``--speed-cap`` (default 80 rad/s), then ``10^(4 (v - cap) /
(100 - cap))`` (10x per 5 rad/s past 80), 10^4 at or past the bound (a diverged episode or
transient: a set that diverges on any seed loses to every set that holds). Below the cap a set
may use all the speed it has room for: the price is the tail, not the speed. The cap leaves 20 rad/s
of room because the peak is a maximum over sampled seeds and unseen seeds can go past it: over the
transients of 400 train seeds the peak of a set rose by up to 21 rad/s over its first 40 seeds'
and up to 16 over its first 240 (``docs/evaluation.md``). So the chosen set's peak is counted over
more than the search's 40 seeds: each confirmation candidate also runs ``--tail`` (default 400)
further train seeds per scenario through the transient, and is priced at the peak over its
search, its dev episodes and its tail (440 train seeds per scenario): a candidate that looked slow
only because its 40 searched seeds were lucky (the search prefers exactly those) is caught there.
The earlier margins: ``max(1, 50 / max(100 - v, 0.5))^2`` from 50 rad/s (4x at 75) cost the one
suite set that must serve every scenario half its bandwidth (the earlier ``tuned`` at 75 rad/s on
240 train seeds lost to a 64 rad/s set with twice its score); ``max(1, v / 50)^2`` on 3 seeds'
episodes was worth only 3.3x at 91 rad/s, less than the 10x in ``J_rel`` that the stiff sets won
on one scenario. Why not the alternatives: a worst seed or a
CVaR of J over seeds sees nothing until a seed diverges (J is flat up to the cliff); a perturbed
copy of each episode (parameters a few percent off) adds less than one more seed does, the
presets already drawing masses over 0.6-1.4x and friction over 0.5-2x per robot; a discrete-time stability margin of the linearized loop misses
a failure that happens under saturation, at speeds, not by instability.

**Controllers.** A trial runs its gains as the reference controller with fixed gains (``tuned``), or
with ``--guarded`` as one set under ``agents.adaptive``'s torque-limit guard (``guarded``): how the
``adaptive`` scheduler's regime sets are tuned, so that each is tuned as it will run. ``--allocation
prioritized`` runs the set, fixed or guarded, with the saturation-aware torque allocation
(``agents.reference.ALLOCATIONS``: where a joint's torque passes the limit, the robot's other joints
are re-solved for their own desired accelerations given the clipped torque) and writes
``"allocation"`` to ``gains.json``, so ``agents.tuned`` runs the set as it was tuned; the default
``plain`` writes nothing (eq. (14) as the paper has it, and the identity of the studies made before
the option).

**Trials.** Scenarios run in ``ORDER`` (cheap and discriminating first: ``noisy`` separates
bandwidth from noise); after each the partial objective is reported and the median pruner may
stop the trial. The first trials are the paper's gains and the hand-found sets in
``WARM_START`` (and ``--warm-start`` files'). ``--trials N`` is the study's total: a re-run with
the same ``--storage`` and ``--study`` continues (numbers go on, finished trials are not redone);
``--workers K`` runs K processes on the storage, and several ``robosync tune`` processes (or
machines, with a PostgreSQL/MySQL URL) may share a study (at most one trial per extra process
past N); ``--ray [ADDRESS]`` runs the trials in this process and each trial's scenarios as Ray tasks
(``docs/cluster.md``). Ctrl-C (or SIGTERM) keeps every finished trial. Storage: a path is an Optuna journal
file (default ``DIR/study.journal``), ``sqlite:///x.db`` or any SQLAlchemy URL an RDB.

**Outputs** in ``--out``: ``gains.json`` (the best gains, their parameters, the study, the
objective on the searched seeds (``search_objective``) and on the confirmation seeds
(``objective_value``), the score there, per-scenario ``J_rel`` and peak joint speed on all five dev seeds
(``seeds``; the searched ones with ``--confirm 0``), trial counts and wall time),
``history.png`` (objective per trial, best so far) and ``importance.png`` (Optuna's PED-ANOVA
parameter importances). The best ``--confirm`` trials are re-scored on the five dev seeds and the
best there wins (its margin at the larger of its dev peak and its search peak: five seeds alone
would forget the tail). ``--per-scenario``: one study per scenario (``NAME-<scenario>``), outputs
in ``DIR/<scenario>/``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import multiprocessing
import os
import re
import signal
import socket
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from agents import adaptive, tuned
from agents.loop import one_thread_each
from agents.reference import ALLOCATIONS, PLAIN
from agents.tuned import GainSet
from baselines.leaderboard import RAY_DEFAULT, check_scenarios, run_episodes
from baselines.protocol.episodes import METRICS, SEED_SETS, check_scenario, episode_metrics, parse_seeds, run_policy
from baselines.protocol.outputs import output_folder, png_bytes
from baselines.protocol.progress import Progress
from baselines.protocol.scoring import REFERENCE, geometric_mean, relative
from baselines.protocol.store import write_atomic as _write_atomic
from envs.robosync.scenario import DIVERGENCE_SPEED
from envs.robosync.suites import SUITES

SPACE = {"p": (100.0, 3000.0, True), "w": (3.0, 80.0, True), "z": (0.3, 3.0, False), "K_scale": (0.01, 3.0, True)}
"""name -> (low, high, log): the search space (see the module docstring)"""
KAPPA_ROOT = 20.0
"""``a`` of kappa = (s + a)^3 (the paper's), so L = p / a"""
WORST_CAP = 0.5
"""a scenario's J_rel above this multiplies the objective by J_rel / WORST_CAP"""
SPEED_CAP = 80.0
"""[rad/s] default ``--speed-cap``: the fastest joint a set may reach over the seeds it is priced on at
no cost (the trial's 8 + 32 train seeds per scenario in the search, 40 + ``--tail`` more when a
candidate is confirmed); past it the margin grows tenfold per fifth of the room left (:func:`margin`).
The 20 rad/s of room below the divergence bound: the peak over 400 train seeds' transients was seen
up to 16 rad/s above the peak over their first 240 and up to 21 above their first 40
(``docs/evaluation.md``)"""
DIVERGED_PRICE = 1e4
"""the margin of a peak at or past the divergence bound (a diverged episode or transient): a set that
diverges on any seed loses to every set that holds"""
TAIL = 400
"""default ``--tail``: further train seeds per scenario run through the switch-on transient for
each confirmation candidate, so that the peak a set is chosen by spans 440 seeds, not 40"""
TRANSIENT = 0.5
"""[s] after t_on that a transient episode runs: every peak speed seen comes within 0.25 s of the switch-on"""


def objective_text(cap: float = SPEED_CAP) -> str:
    """The objective, in words (part of a study's identity: another cap is another study)."""
    return (f"score * max(1, worst J_rel / {WORST_CAP}) * margin(peak), margin(v) = 1 up to {cap:g} rad/s, "
            f"then 10^(4 (v - {cap:g}) / ({DIVERGENCE_SPEED:g} - {cap:g})), {DIVERGED_PRICE:g} at or past "
            f"{DIVERGENCE_SPEED:g} (peak: the fastest joint over the episodes and the transients); "
            "score = geometric mean of J_rel over the scenarios")  # fmt: skip


OBJECTIVE = objective_text()
ORDER = ("noisy", "saturated", "disturbance", "nominal", "heterogeneous", "payload", "ring16", "paper")
"""scenario order within a trial (pruning reads the partial objective after each)"""
WARM_START = (
    ("the paper's gains", {"p": 400.0, "w": 10.0, "z": 1.0, "K_scale": 1.0}),
    ("rho x 2", {"p": 400.0, "w": 20.0, "z": 1.0, "K_scale": 1.0}),
    ("L 30, rho x 2", {"p": 600.0, "w": 20.0, "z": 1.0, "K_scale": 1.0}),
    ("grid, best score: L 40, rho x 2.5, K 5", {"p": 800.0, "w": 25.0, "z": 1.0, "K_scale": 0.5}),
    ("grid, best worst case: L 25, rho x 2.5, K 5", {"p": 500.0, "w": 25.0, "z": 1.0, "K_scale": 0.5}),
)
"""the first trials of a new study ("rho x k" scales the bandwidth: rho = (20 k, 100 k^2))"""
DEV_SEEDS = SEED_SETS["dev"]
SEARCH_SEEDS = 8
"""default number of train seeds a trial's episodes run on (``--seeds train:8``)"""
TRANSIENTS = 32
"""default number of further train seeds per scenario run through the switch-on transient only"""
SUITE = SUITES["v0"]
FINISHED = ("COMPLETE", "PRUNED")


def _optuna():
    try:
        import optuna
    except ImportError:
        raise ValueError(
            "this needs optuna, which is not installed; install the [tune] extra: pip install -e '.[tune]'"
        ) from None
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # a failed trial re-raises; no log traceback
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)  # RDB heartbeat
    return optuna


# --- gains and scoring -------------------------------------------------------------------------
def gains_of(params: dict) -> dict:
    """The controller's gains (``agents.tuned`` form) of search parameters ``p, w, z, K_scale``.

    >>> gains_of({"p": 400.0, "w": 10.0, "z": 1.0, "K_scale": 1.0})
    {'L': 20.0, 'kappa': [60.0, 1200.0, 8000.0], 'rho': [20.0, 100.0], 'K_scale': 1.0}
    """
    a, w = KAPPA_ROOT, params["w"]
    return {"L": params["p"] / a, "kappa": [3 * a, 3 * a**2, a**3], "rho": [2 * params["z"] * w, w**2],
            "K_scale": params["K_scale"]}  # fmt: skip


def objective_of(J_rel: dict, peak_speed: float = 0.0, cap: float = SPEED_CAP) -> float:
    """``score * max(1, worst / WORST_CAP) * margin(peak_speed, cap)`` of per-scenario ``J_rel`` and the
    fastest joint [rad/s] seen in the trial's episodes and transients (:func:`margin`).

    >>> objective_of({"a": 0.25, "b": 0.25}), round(objective_of({"a": 0.1, "b": 1.0}), 6)
    (0.25, 0.632456)
    >>> objective_of({"a": 0.25}, peak_speed=85.0)  # a quarter of the room past the cap: 10x
    2.5
    """
    return geometric_mean(J_rel.values()) * max(1.0, max(J_rel.values()) / WORST_CAP) * margin(peak_speed, cap)


def margin(peak_speed: float, cap: float = SPEED_CAP) -> float:
    """The price of a peak joint speed [rad/s]: nothing up to ``cap``, then tenfold for every fifth of
    the room from the cap to ``DIVERGENCE_SPEED`` (10x per 5 rad/s with the default cap 80), reaching
    ``DIVERGED_PRICE`` at the bound (a diverged episode or transient). A cap, not a soft slope: a set
    is free to use the speed it has room for, and a set past the cap loses to one within it unless
    it is ten times better per 5 rad/s.

    >>> margin(40.0), margin(80.0), margin(85.0), margin(90.0), margin(100.0), margin(130.0)
    (1.0, 1.0, 10.0, 100.0, 10000.0, 10000.0)
    >>> margin(75.0, cap=50.0), margin(50.0, cap=50.0)
    (100.0, 1.0)
    """
    if not 0.0 < cap < DIVERGENCE_SPEED:
        raise ValueError(f"the speed cap must be in (0, {DIVERGENCE_SPEED:g}) rad/s, got {cap}")
    if peak_speed >= DIVERGENCE_SPEED:
        return DIVERGED_PRICE
    past = max(peak_speed - cap, 0.0) / (DIVERGENCE_SPEED - cap)
    return float(DIVERGED_PRICE**past)


def peak_speed(r) -> float:
    """The fastest joint [rad/s] of a recorded episode (finite differences of the true positions
    over the control period); ``DIVERGENCE_SPEED`` for a diverged one."""
    if r.diverged or len(r.t) < 2:
        return DIVERGENCE_SPEED
    return float(np.abs(np.diff(r.q, axis=0)).max() / (r.t[1] - r.t[0]))


def trial_metrics(r) -> dict:
    """The leaderboard's metrics of an episode and its ``peak_speed``."""
    return {**episode_metrics(r), "peak_speed": peak_speed(r)}


CONTROLLERS = {tuned.FIXED: tuned.controller, tuned.GUARDED: adaptive.guarded}
"""what a trial's gains run in: the reference controller with fixed gains (``tuned``), or one set under
``agents.adaptive``'s torque-limit guard (``guarded``, ``--guarded``: the adaptive scheduler's regime sets)"""


def gains_factory(run: GainSet):
    """A policy factory of ``CONTROLLERS[run.controller]`` with ``run.gains`` (batched, as ``tuned`` and
    ``adaptive`` are), with the torque ``run.allocation`` (``--allocation``). A trial's set is
    ``Config.run(gains)``: how it runs is the study's, the gains the trial's."""
    tuned.check_run(run.controller, run.allocation)
    factory = functools.partial(CONTROLLERS[run.controller], gains=run.gains, allocation=run.allocation)
    factory.batched = True
    return factory


def _scenario_records(run: GainSet, scenario: str, seeds: tuple, overrides: dict) -> list[dict]:
    sc = check_scenario(scenario, overrides)  # the suite's, as the leaderboard runs it
    return run_policy(run.controller, gains_factory(run), scenario, sc, seeds, overrides, trial_metrics)


def transient(scenario: str, overrides: dict):
    """The scenario as the leaderboard runs it, cut at ``t_on + TRANSIENT`` (or its own end): the
    switch-on transient, where every divergence of a tuned set seen so far happened."""
    sc = check_scenario(scenario, overrides)
    return sc.with_overrides(duration=min(sc.duration, sc.t_on + TRANSIENT))


def transient_peak(run: GainSet, scenario: str, seeds: tuple, overrides: dict) -> float:
    """The fastest joint [rad/s] of the set ``run`` over the switch-on transients of ``seeds`` (one batched
    world; ``DIVERGENCE_SPEED`` where one diverged or failed); 0 for no seeds."""
    if not seeds:
        return 0.0
    peak = lambda r: {"peak_speed": peak_speed(r)}  # noqa: E731
    sc = transient(scenario, overrides)
    records = run_policy(run.controller, gains_factory(run), scenario, sc, seeds, overrides, peak)
    return max(record_peak(r) for r in records)


def record_peak(record: dict) -> float:
    """A record's peak joint speed; ``DIVERGENCE_SPEED`` for a failed one (it has none)."""
    peak = record.get("peak_speed")
    return DIVERGENCE_SPEED if peak is None else peak


def episodes(run: GainSet, pairs, overrides: dict, workers: int, ray=False) -> dict:
    """``(scenario, seed) ->`` the record (:func:`trial_metrics`) of the reference controller with the set
    ``run`` for each pair: each scenario's seeds as one batched world (``baselines.protocol.episodes.run_policy``,
    the leaderboard's path), the scenarios over ``workers`` spawned processes, or as Ray tasks when
    ``ray`` is an address (``baselines.distributed``; None: ``RAY_ADDRESS`` or a local Ray)."""
    by_scenario: dict = {}
    for s, seed in pairs:
        by_scenario.setdefault(s, []).append(seed)
    jobs = [(s, tuple(seeds)) for s, seeds in by_scenario.items()]
    if ray is not False:
        results = _ray_records(run, jobs, overrides, ray)
    elif workers <= 1 or len(jobs) <= 1:
        results = [_scenario_records(run, s, seeds, overrides) for s, seeds in jobs]
    else:
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"), **one_thread_each()
        ) as pool:
            futures = [pool.submit(_scenario_records, run, s, seeds, overrides) for s, seeds in jobs]
            results = [f.result() for f in futures]
    return {(r["scenario"], r["seed"]): r for records in results for r in records}


def _ray_records(run: GainSet, jobs, overrides: dict, address) -> list[list[dict]]:
    """Each ``(scenario, seeds)`` job's records, run as Ray tasks. A task whose worker died on every
    retry stops the trial with a RuntimeError (Optuna records it as FAIL; the finished trials stay in
    the storage and a re-run goes on): a lost worker is not the gains' fault, so it is not scored."""
    from baselines.distributed import TaskLost, connect, map_unordered

    connect(None if address == RAY_DEFAULT else address)
    order = {job: i for i, job in enumerate(jobs)}
    results: list = [None] * len(jobs)
    tasks = [(run, s, seeds, overrides) for s, seeds in jobs]
    for (_, s, seeds, *_), records in map_unordered(_scenario_records, tasks):
        if isinstance(records, TaskLost):
            raise RuntimeError(f"the episodes of {s} (seeds {list(seeds)}) were lost: {records.error}")
        results[order[(s, seeds)]] = records
    return results


def leaderboard_records(spec: str, pairs, overrides: dict, workers: int, ray=False, suite: str = "v0") -> dict:
    """``(scenario, seed) -> record`` of ``spec`` for each pair: the leaderboard's own path (and process
    pool, or Ray tasks: ``ray`` as in :func:`episodes`), the scenarios of ``suite``."""
    jobs = [(spec, s, seed) for s, seed in pairs]
    ray = None if ray == RAY_DEFAULT else ray
    return {(r["scenario"], r["seed"]): r for r in run_episodes(jobs, overrides, workers, suite=suite, ray=ray)}


# --- configuration and storage -----------------------------------------------------------------
@dataclass(frozen=True)
class Config:
    """One study's settings (picklable: worker processes get a copy)."""

    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    trials: int
    storage: str
    study: str
    out: str
    overrides: dict
    sampler: str = "tpe"
    seed: int = 0
    workers: int = 1
    confirm: int = 3
    warm_start: tuple = ()
    transients: tuple[int, ...] = ()
    controller: str = "tuned"
    suite: str = "v0"
    """the suite the scenarios are of (``--suite``; its scenarios are the presets of the same names)"""
    speed_cap: float = SPEED_CAP
    """[rad/s] where the margin starts (``--speed-cap``; part of the objective, so of the study's identity)"""
    tail: int = TAIL
    """train seeds per scenario past the transients' run through the transient for each confirmation
    candidate (``--tail``; the choice, not the search: not part of the identity)"""
    ray: object = False
    """False, or where the trials' episodes run as Ray tasks (``--ray``; not part of the study's identity)"""
    seeds_for: tuple = ()
    """``((scenario, seeds), ...)``: scenarios searched on their own train seeds instead of ``seeds``
    (``--seeds-for``; part of the identity when given)"""
    allocation: str = PLAIN
    """how the set's torque is allocated (``--allocation``: ``agents.reference.ALLOCATIONS``; part of the
    identity when not ``plain``, so the studies made before the option resume)"""

    def run(self, gains: dict) -> GainSet:
        """``gains`` as this study runs them: as ``controller``, with ``allocation``."""
        return GainSet(self.controller, gains, self.allocation)

    def seeds_of(self, scenario: str) -> tuple[int, ...]:
        """The train seeds ``scenario``'s episodes are searched on: its ``--seeds-for``, else ``seeds``."""
        return dict(self.seeds_for).get(scenario, self.seeds)

    def pairs(self) -> list[tuple[str, int]]:
        """Every searched ``(scenario, seed)``."""
        return [(s, seed) for s in self.scenarios for seed in self.seeds_of(s)]

    def identity(self) -> dict:
        """What a study is defined by: a re-run must match it to resume."""
        own = {"seeds_for": {s: list(seeds) for s, seeds in self.seeds_for}} if self.seeds_for else {}
        own |= {"allocation": self.allocation} if self.allocation != PLAIN else {}
        return {"scenarios": list(self.scenarios), "seeds": list(self.seeds), **own,
                "transients": list(self.transients), "controller": self.controller, "overrides": self.overrides,
                "space": {k: list(v) for k, v in SPACE.items()},
                "objective": objective_text(self.speed_cap)}  # fmt: skip


def open_storage(url: str, attempts: int = 5):
    """An Optuna storage: ``scheme://...`` is an RDB URL (stale trials failed by heartbeat), anything
    else a journal file path. ValueError if it cannot be opened. Processes that start together on a
    new database race to create its tables: the losers retry (the tables are there by then)."""
    optuna = _optuna()
    for attempt in range(attempts):
        try:
            if "://" in url:
                return optuna.storages.RDBStorage(url, heartbeat_interval=60, grace_period=300)
            Path(url).parent.mkdir(parents=True, exist_ok=True)
            return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(url))
        except Exception as exc:  # SQLAlchemy and the file backends raise many types; all mean "bad storage"
            if "://" in url and type(exc).__name__ in ("IntegrityError", "OperationalError") and attempt + 1 < attempts:
                time.sleep(0.5 * (attempt + 1))
                continue
            raise ValueError(
                f"cannot open the storage {redact(url)!r}: {type(exc).__name__}: {exc}".split("\n")[0]
            ) from None


def redact(url: str) -> str:
    """``url`` without a password."""
    return re.sub(r"(//[^:/@]+):[^@/]*@", r"\1:***@", url)


def make_sampler(name: str, seed: int):
    optuna = _optuna()
    if name == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=len(WARM_START) + 5)


def load(cfg: Config, index: int = 0):
    """The study with this process's sampler (seeded ``seed + index``) and the median pruner."""
    optuna = _optuna()
    pruner = optuna.pruners.MedianPruner(n_startup_trials=len(WARM_START) + 3, n_warmup_steps=0)
    return optuna.load_study(study_name=cfg.study, storage=open_storage(cfg.storage),
                             sampler=make_sampler(cfg.sampler, cfg.seed + index), pruner=pruner)  # fmt: skip


def _key(scenario: str, seed: int) -> str:
    return f"{scenario}/{seed}"


def reference_cache(study, cfg: Config) -> dict:
    """The reference's records ``(scenario, seed) -> record`` for the searched pairs (``cfg.pairs()``),
    computed once per study (the leaderboard's ``evaluate_episode``) and kept in its user attributes."""
    cached = dict(study.user_attrs.get("reference", {}))
    missing = [(s, seed) for s, seed in cfg.pairs() if _key(s, seed) not in cached]
    if missing:
        for (s, seed), rec in leaderboard_records(
            REFERENCE, missing, cfg.overrides, cfg.workers, cfg.ray, cfg.suite
        ).items():
            cached[_key(s, seed)] = {k: rec[k] for k in METRICS}
        study.set_user_attr("reference", cached)
    return {(s, seed): cached[_key(s, seed)] for s, seed in cfg.pairs()}


def create_or_join(cfg: Config):
    """Create the study (reference cache, warm-start trials) or join the existing one after checking
    that it is the same search; wait for a creator running elsewhere to finish setting it up."""
    optuna = _optuna()
    storage = open_storage(cfg.storage)
    try:
        study = optuna.create_study(study_name=cfg.study, storage=storage, direction="minimize")
    except optuna.exceptions.DuplicatedStudyError:
        study = load(cfg)
        deadline = time.monotonic() + 600
        while "identity" not in study.user_attrs:
            if time.monotonic() > deadline:
                raise ValueError(f"study {cfg.study!r} exists but was never set up (its creator died?); "
                                 "use another --study") from None  # fmt: skip
            time.sleep(1.0)
        if study.user_attrs["identity"] != cfg.identity():
            raise ValueError(f"study {cfg.study!r} in this storage was made for {study.user_attrs['identity']}; "
                             f"this run asks {cfg.identity()}: use another --study or the same settings") from None  # fmt: skip
        return study
    reference_cache(study, cfg)
    for name, params in (*WARM_START, *cfg.warm_start):
        study.enqueue_trial(params, user_attrs={"warm_start": name}, skip_if_exists=True)
    study.set_user_attr("identity", cfg.identity())
    return study


# --- trials and workers ------------------------------------------------------------------------
def suggest(trial) -> dict:
    return {name: trial.suggest_float(name, lo, hi, log=log) for name, (lo, hi, log) in SPACE.items()}


def _worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def objective(trial, cfg: Config, reference: dict) -> float:
    """Run the scenarios in order (each: its episodes on the searched seeds, then its transients),
    reporting the partial objective after each (pruning point)."""
    optuna = _optuna()
    trial.set_user_attr("worker", _worker_id())
    run = cfg.run(gains_of(suggest(trial)))
    records, done, peak = {}, [], 0.0
    for step, s in enumerate(cfg.scenarios):
        with interruptible():
            pairs = [(s, seed) for seed in cfg.seeds_of(s)]
            records.update(episodes(run, pairs, cfg.overrides, 1))
            peak = max(peak, transient_peak(run, s, cfg.transients, cfg.overrides))
        done.append(s)
        J_rel, score = searched_relative(records, reference, done, cfg)
        peak = max(peak, *(record_peak(r) for r in records.values()))
        value = objective_of(J_rel, peak, cfg.speed_cap)
        trial.set_user_attr("J_rel", J_rel)
        trial.set_user_attr("score", score)
        trial.set_user_attr("peak_speed", peak)
        trial.report(value, step)
        if step + 1 < len(cfg.scenarios) and trial.should_prune():
            raise optuna.TrialPruned(f"partial objective {value:.4g} after {', '.join(done)}")
    return value


def searched_relative(records: dict, reference: dict, scenarios, cfg: Config) -> tuple[dict, float]:
    """Per-scenario ``J_rel`` (each over its own searched seeds, ``cfg.seeds_of``) and their geometric mean."""
    J_rel = {s: relative(records, reference, [s], cfg.seeds_of(s))[0][s] for s in scenarios}
    return J_rel, geometric_mean(J_rel.values())


def started(study) -> int:
    """Trials finished (complete or pruned) or running: what counts towards ``--trials``."""
    return sum(t.state.name in (*FINISHED, "RUNNING") for t in study.get_trials(deepcopy=False))


def work(cfg: Config, index: int = 0, on_trial=None) -> int:
    """Run trials until the study has ``cfg.trials`` started; returns how many this process ran."""
    study = load(cfg, index)
    with interruptible():
        reference = reference_cache(study, cfg)
    ran = 0
    while started(study) < cfg.trials:
        raise_pending()
        try:
            study.optimize(lambda t: objective(t, cfg, reference), n_trials=1, gc_after_trial=False)
            ran += 1
        except ValueError as exc:
            if not str(exc).startswith("Cannot tell a "):  # e.g. "Cannot tell a COMPLETE trial."
                raise
            # two processes popped the same enqueued (warm-start) trial: Optuna's queue is not atomic on
            # SQLite (no SELECT FOR UPDATE); the other process told it first, and this run of it is a duplicate
            # (it once failed tests/test_tune.py::test_two_processes_share_one_sqlite_study_without_losing_trials)
        if on_trial is not None:
            on_trial(study)
    raise_pending()
    return ran


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


_PENDING: list = []
"""signals that arrived while the study's storage was being written, raised once the write is done"""
_OPEN = [False]
"""whether a signal may interrupt now (inside a trial's episodes)"""


def _deferred(signum, frame):
    if _OPEN[0]:
        raise KeyboardInterrupt(f"signal {signum}")
    _PENDING.append(signum)


def raise_pending() -> None:
    if _PENDING:
        raise KeyboardInterrupt(f"signal {_PENDING[0]}")


@contextlib.contextmanager
def interruptible():
    """Ctrl-C and SIGTERM interrupt the body (episodes) at once; elsewhere in :func:`deferring_signals`
    (Optuna writing a trial to its storage: a journal file's lock, a database row) they wait until the
    write is done, so a study is never left with a half-written trial or a stale lock."""
    raise_pending()
    _OPEN[0] = True
    try:
        yield
    finally:
        _OPEN[0] = False


@contextlib.contextmanager
def deferring_signals():
    """SIGINT and SIGTERM held outside :func:`interruptible` bodies (restored afterwards)."""
    _PENDING.clear()
    previous = {sig: signal.signal(sig, _deferred) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _PENDING.clear()


def _child(cfg: Config, index: int) -> None:
    with contextlib.suppress(KeyboardInterrupt), deferring_signals():  # the parent reports the interruption
        work(cfg, index)


def fail_dead_trials(study) -> int:
    """Mark FAIL the RUNNING trials whose worker process on this host is gone (killed, not
    interrupted), so they stop counting as started. Returns how many."""
    optuna = _optuna()
    host, n = socket.gethostname(), 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        worker_host, _, pid = str(t.user_attrs.get("worker", "")).rpartition(":")
        if worker_host == host and pid.isdigit() and not _alive(int(pid)):
            study._storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
            n += 1
    return n


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def optimize(cfg: Config, progress: bool | None = None) -> tuple[object, int]:
    """Run the study to ``cfg.trials`` with ``cfg.workers`` processes (this one and K - 1 spawned);
    returns the study and the number of trials this run's processes finished. KeyboardInterrupt
    stops every worker (their running trials end as FAIL; finished ones stay) and is re-raised."""
    study = create_or_join(cfg)
    fail_dead_trials(study)
    count = lambda: sum(t.state.name in FINISHED for t in study.get_trials(deepcopy=False))  # noqa: E731
    bar = Progress(cfg.trials, progress, unit=f"{cfg.study}: trials", initial=count())

    def refresh(_=None):
        best = [t.value for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
        bar.set(count(), note=f"best objective {min(best):.4g}" if best else "")

    ctx = multiprocessing.get_context("spawn")
    # with --ray the trials run here, one after another, and each spreads its scenarios over the cluster
    children = [] if cfg.ray is not False else [ctx.Process(target=_child, args=(cfg, i), daemon=False)
                                                for i in range(1, cfg.workers)]  # fmt: skip
    try:
        with deferring_signals():
            for c in children:
                c.start()
            work(cfg, 0, on_trial=refresh)
            while any(c.is_alive() for c in children):
                for c in children:
                    c.join(timeout=2.0)
                raise_pending()
                refresh()
    except KeyboardInterrupt:
        for c in children:
            if c.is_alive():
                os.kill(c.pid, signal.SIGTERM)  # the child's running trial ends as FAIL
        for c in children:
            c.join()
        raise
    finally:
        bar.close()
    ours = {_worker_id(), *(f"{socket.gethostname()}:{c.pid}" for c in children)}
    trials = study.get_trials(deepcopy=False)
    return study, sum(t.state.name in FINISHED and t.user_attrs.get("worker") in ours for t in trials)


# --- the winner and the outputs ----------------------------------------------------------------
def tail_seeds(cfg: Config) -> tuple[int, ...]:
    """The confirmation's tail: the ``cfg.tail`` train seeds after the searched and the transients' seeds.

    >>> tail_seeds(Config(("nominal",), (10000,), 1, "", "s", "", {}, transients=(10001, 10002), tail=2))
    (10003, 10004)
    """
    return transient_seeds(cfg.seeds, len(cfg.transients) + cfg.tail)[len(cfg.transients) :]


def tail_peaks(gains: dict, cfg: Config, stop: float = math.inf) -> dict:
    """``scenario ->`` the fastest joint [rad/s] over the switch-on transients of :func:`tail_seeds`,
    the scenarios in ``cfg.scenarios``' order; once one passes ``stop`` the rest are not run (a
    candidate past the cap on one scenario is past it: its peak is then at least the value given)."""
    seeds, peaks, run = tail_seeds(cfg), {}, cfg.run(gains)
    for s in cfg.scenarios:
        peaks[s] = transient_peak(run, s, seeds, cfg.overrides)
        if peaks[s] > stop:
            break
    return peaks


LOOK = 5
"""the confirmation looks at up to ``LOOK x --confirm`` of the best trials to find ``--confirm`` that
hold the cap over their tail"""


def confirm(study, cfg: Config) -> dict:
    """The winner: the best complete trials, by search value, that hold the speed cap over a tail of
    ``cfg.tail`` further train seeds per scenario run through the switch-on transient
    (:func:`tail_seeds`), re-scored on the dev seeds (the reference afresh, by the leaderboard's
    ``run_episodes``): choosing among candidates is what dev is for. Down the ranking, each trial
    runs its tail until ``cfg.confirm`` trials hold the cap (peak over the search and the tail at
    most ``cfg.speed_cap``), at most ``LOOK x cfg.confirm`` trials looked at; if none holds, the
    ``cfg.confirm`` best priced at their tail are the candidates. The best by objective on dev wins,
    its margin counted at the largest of the dev episodes' peak speed, the trial's own (its train
    episodes and transients) and the tail's: the cap then bounds the peak over 40 + ``tail`` train
    seeds per scenario, and a trial whose searched seeds happened to run slow (the winner's curse of
    a search that prices the peak) is caught before it is chosen. Returns ``{"trial", "params",
    "J_rel", "score", "peak_speed", "search_peak_speed", "tail_peak_speed", "tail_peaks", "seeds",
    "objective", "search_value", "looked_at"}``. With ``--confirm 0`` the trial's own values (on the
    searched seeds) decide among the trials that hold the cap over the tail, one of them wanted."""
    done = sorted((t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"), key=lambda t: t.value)
    if not done:
        raise ValueError(f"study {cfg.study!r} has no complete trial yet (all pruned or failed); run more --trials")
    want = max(1, cfg.confirm)
    tails, held, looked = {}, [], []
    for t in done[: LOOK * want]:
        tails[t.number] = tail_peaks(gains_of(t.params), cfg, stop=cfg.speed_cap) if cfg.tail else {}
        looked.append(t)
        if max([t.user_attrs["peak_speed"], *tails[t.number].values()]) <= cfg.speed_cap:
            held.append(t)
            if len(held) == want:
                break
    tail = lambda t: max(tails[t.number].values(), default=0.0)  # noqa: E731
    searched = lambda t: objective_of(t.user_attrs["J_rel"], max(t.user_attrs["peak_speed"], tail(t)), cfg.speed_cap)  # noqa: E731
    top = held or sorted(looked, key=lambda t: (searched(t), t.number))[:want]
    if cfg.confirm == 0:
        seeds = cfg.seeds
        rows = [(t, t.user_attrs["J_rel"], t.user_attrs["score"], t.user_attrs["peak_speed"]) for t in top]
    else:
        seeds, pairs = DEV_SEEDS, [(s, seed) for s in cfg.scenarios for seed in DEV_SEEDS]
        reference = leaderboard_records(REFERENCE, pairs, cfg.overrides, cfg.workers, cfg.ray, cfg.suite)
        rows = []
        for t in top:
            records = episodes(cfg.run(gains_of(t.params)), pairs, cfg.overrides, cfg.workers, cfg.ray)
            J_rel, score = relative(records, reference, cfg.scenarios, DEV_SEEDS)
            rows.append((t, J_rel, score, max(record_peak(r) for r in records.values())))
    worst = lambda r: max(r[3], r[0].user_attrs["peak_speed"], tail(r[0]))  # noqa: E731
    ranked = lambda r: objective_of(r[1], worst(r), cfg.speed_cap)  # noqa: E731
    best = min(rows, key=lambda r: (ranked(r), r[0].number))
    t, J_rel, score, peak = best
    return {"trial": t.number, "params": dict(t.params), "J_rel": J_rel, "score": score, "peak_speed": peak,
            "search_peak_speed": t.user_attrs["peak_speed"], "tail_peak_speed": tail(t),
            "tail_peaks": tails[t.number], "seeds": list(seeds), "objective": ranked(best),
            "search_value": t.value, "looked_at": len(looked)}  # fmt: skip


def summary(study, cfg: Config, best: dict, run_wall_s: float) -> dict:
    """The ``gains.json`` document."""
    trials = study.get_trials(deepcopy=False)
    states = {s: sum(t.state.name == s for t in trials) for s in ("COMPLETE", "PRUNED", "FAIL", "WAITING")}
    timed = [t for t in trials if t.datetime_start and t.datetime_complete]
    trial_s = math.fsum((t.datetime_complete - t.datetime_start).total_seconds() for t in timed)
    span = (max(t.datetime_complete for t in timed) - min(t.datetime_start for t in timed)).total_seconds()
    J_rel = best["J_rel"]
    return {
        "gains": gains_of(best["params"]),
        "params": best["params"],
        "parametrization": f"kappa = (3a, 3a^2, a^3), a = {KAPPA_ROOT}, L = p / a (observer poles at -p); "
        "rho = (2 z w, w^2); coupling = K_scale * the scenario's K_cp",
        "objective": objective_text(cfg.speed_cap),
        "worst_cap": WORST_CAP,
        "speed_cap": cfg.speed_cap,
        "diverged_price": DIVERGED_PRICE,
        "controller": cfg.controller,
        **({"allocation": cfg.allocation} if cfg.allocation != PLAIN else {}),
        "study": cfg.study,
        "storage": redact(cfg.storage),
        "sampler": cfg.sampler,
        "scenarios": list(cfg.scenarios),
        "search_seeds": list(cfg.seeds),
        **({"search_seeds_for": {s: list(seeds) for s, seeds in cfg.seeds_for}} if cfg.seeds_for else {}),
        "transient_seeds": list(cfg.transients),
        "transient_s": TRANSIENT,
        "tail_seeds": _span(tail_seeds(cfg)) if cfg.tail else [],
        "confirm_seeds": list(DEV_SEEDS) if cfg.confirm else [],
        "overrides": cfg.overrides,
        "trial": best["trial"],
        "search_objective": best["search_value"],
        "seeds": best["seeds"],
        "objective_value": best["objective"],
        "score": best["score"],
        "worst": {"scenario": max(J_rel, key=J_rel.get), "J_rel": max(J_rel.values())},
        "J_rel": J_rel,
        "peak_speed": best["peak_speed"],
        "search_peak_speed": best["search_peak_speed"],
        "tail_peak_speed": best["tail_peak_speed"],
        "tail_peaks": best["tail_peaks"],
        "tail_looked_at": best["looked_at"],
        "trials": {**{k.lower(): v for k, v in states.items()}, "total": len(trials)},
        "trial_wall_s": round(trial_s, 1),
        "study_wall_s": round(span, 1),
        "last_run_wall_s": round(run_wall_s, 1),
    }


def _span(seeds: tuple[int, ...]) -> list[int]:
    """``[first, last]`` of a run of consecutive seeds (the tail's 200 would fill a page)."""
    return [seeds[0], seeds[-1]] if seeds else []


def history_png(study, title: str) -> bytes:
    """Objective per trial (complete: dots; pruned: the last partial value, crosses) and the best so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = study.get_trials(deepcopy=False)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    complete = [(t.number, t.value) for t in trials if t.state.name == "COMPLETE"]
    pruned = [(t.number, t.intermediate_values[max(t.intermediate_values)]) for t in trials
              if t.state.name == "PRUNED" and t.intermediate_values]  # fmt: skip
    if pruned:
        ax.scatter(*zip(*pruned), marker="x", s=14, color="0.6", label="pruned (partial objective)")
    if complete:
        ax.scatter(*zip(*complete), s=14, color="C0", label="complete")
        best, xs, ys = math.inf, [], []
        for n, v in complete:
            best = min(best, v)
            xs.append(n)
            ys.append(best)
        ax.step(xs, ys, where="post", color="C3", label=f"best so far ({best:.3g})")
    paper = objective_of({s: 1.0 for s in SUITE.names})
    ax.axhline(paper, color="k", lw=0.6, ls=":", label=f"the paper's gains ({paper:g}: J_rel 1 everywhere)")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (lower is better)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def importance_png(study, title: str) -> bytes | None:
    """Optuna's PED-ANOVA importances as bars; None where it has too few complete trials to tell
    (it then warns and returns equal importances, which would read as a finding)."""
    optuna = _optuna()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            imp = optuna.importance.get_param_importances(
                study, evaluator=optuna.importance.PedAnovaImportanceEvaluator()
            )
        except (RuntimeError, ValueError):
            return None
    if any("too small" in str(w.message) for w in caught):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 2.6), dpi=110)
    names = list(imp)[::-1]
    ax.barh(names, [imp[n] for n in names], color="C0")
    ax.set_xlabel("importance (PED-ANOVA, normalized to sum 1)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _png(fig)


def _png(fig) -> bytes:
    return png_bytes(fig)


def write_outputs(study, cfg: Config, run_wall_s: float) -> dict:
    """Confirm the winner, then write gains.json, history.png and importance.png atomically."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = summary(study, cfg, confirm(study, cfg), run_wall_s)
    _write_atomic(out / "gains.json", json.dumps(doc, indent=2) + "\n")
    which = ", ".join(cfg.scenarios) if len(cfg.scenarios) <= 3 else f"{len(cfg.scenarios)} scenarios"
    title = f"study {cfg.study}: {which}, seeds {','.join(map(str, cfg.seeds))}"
    _write_atomic(out / "history.png", history_png(study, title))
    png = importance_png(study, title)
    if png is not None:
        _write_atomic(out / "importance.png", png)
    return doc


# --- CLI ---------------------------------------------------------------------------------------
def add_parser(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--scenarios", default="all", help=f"all (the --suite's scenarios) or a comma list of them (v0: "
      f"{', '.join(SUITE.names)}; v1 adds {', '.join(n for n in SUITES['v1'].names if n not in SUITE.names)})")  # fmt: skip
    a("--suite", choices=sorted(SUITES), default="v0", help="the suite whose scenarios --scenarios names (default v0; "
      "v1's 3-link and delayed-sensor scenarios run as the leaderboard's --suite v1 runs them)")  # fmt: skip
    a(
        "--seeds",
        default=f"train:{SEARCH_SEEDS}",
        help=f"train seeds to search on: train:N (the first N train seeds; "
        f"default train:{SEARCH_SEEDS}), a list or a range of them; never dev (it chooses) or test (it scores)",
    )
    a("--seeds-for", action="append", default=[], metavar="SCENARIO=SEEDS",
      help="search SCENARIO on its own train seeds (as --seeds: train:N, a list or a range) instead of --seeds, "
           "e.g. saturated=train:128 for a scenario whose cost is rare episodes; repeatable")  # fmt: skip
    a("--transients", type=int, default=TRANSIENTS, help="train seeds per scenario, after the searched ones, run "
      f"through the switch-on transient only, for the margin (default {TRANSIENTS})")  # fmt: skip
    a(
        "--trials",
        type=int,
        default=60,
        help="trials the study should have finished, counting earlier runs (default 60)",
    )
    a("--storage", default=None, help="journal file path or RDB URL (sqlite:///x.db, postgresql://...); "
      "default DIR/study.journal")  # fmt: skip
    a("--study", default="tune", help="study name (default tune; --per-scenario adds -<scenario>)")
    a("--workers", type=int, default=1, help="processes running trials on the storage (default 1)")
    a("--ray", nargs="?", const=RAY_DEFAULT, default=False, metavar="ADDRESS",
      help="run each trial's scenarios as Ray tasks (the [ray] extra): alone, on RAY_ADDRESS or a new local Ray; "
           "auto: the cluster `ray start` runs here; host:port: that head. Trials then run one at a time in this "
           "process (no --workers processes); share the study across machines through an RDB --storage")  # fmt: skip
    a("--out", default="tune", help="output folder (default ./tune)")
    a("--duration", type=float, default=None, help="override every episode's length [s] (quick runs)")
    a("--sampler", choices=("tpe", "cmaes"), default="tpe", help="Optuna sampler (default tpe, seeded)")
    a("--seed", type=int, default=0, help="sampler seed (worker i uses seed + i; default 0)")
    a("--per-scenario", action="store_true", help="one study and gain set per scenario, in DIR/<scenario>/")
    a("--guarded", action="store_true", help="run the gains under agents.adaptive's torque-limit guard (the "
      "adaptive scheduler's regime sets) instead of as fixed gains")  # fmt: skip
    a("--allocation", choices=ALLOCATIONS, default=PLAIN, help="how the set's torque is allocated when a joint "
      "saturates: plain (eq. (14), default) or prioritized (the other joints re-solved for their own accelerations "
      "given the clipped torque; agents.reference.ALLOCATIONS); written to gains.json")  # fmt: skip
    a(
        "--confirm",
        type=int,
        default=3,
        help="re-score the best N trials on the dev seeds; the best there wins (default 3; 0: the search decides)",
    )
    a("--speed-cap", type=float, default=SPEED_CAP, metavar="RAD_S",
      help=f"the peak joint speed [rad/s] over a trial's episodes and transients (and a candidate's --tail) that "
           f"costs nothing; past it the objective grows 10x per fifth of the room to {DIVERGENCE_SPEED:g} "
           f"(default {SPEED_CAP:g}; part of the study's identity)")  # fmt: skip
    a("--tail", type=int, default=TAIL, help="train seeds per scenario, after the transients', run through the "
      f"switch-on transient for each confirmation candidate; their peak counts in its margin (default {TAIL}; "
      "0: none)")  # fmt: skip
    a("--warm-start", action="append", default=[], metavar="GAINS_JSON",
      help="also enqueue the parameters of a gains.json written by robosync tune (repeatable)")  # fmt: skip


def configs(args: argparse.Namespace) -> list[Config]:
    """The studies an invocation asks for (one, or one per scenario); ValueError for bad input."""
    suite = SUITES[getattr(args, "suite", "v0")]
    names = (
        list(suite.names)
        if args.scenarios.strip() == "all"
        else [s.strip() for s in args.scenarios.split(",") if s.strip()]
    )
    if not names:
        raise ValueError(f"--scenarios is empty: give all or a comma list of {', '.join(suite.names)}")
    overrides = {} if args.duration is None else {"duration": args.duration}
    names = sorted(
        check_scenarios(names, overrides, suite.name), key=lambda s: ORDER.index(s) if s in ORDER else len(ORDER)
    )
    seeds = search_seeds(args.seeds)
    own = seeds_for(args.seeds_for, names)
    for flag, value, low in (
        ("--trials", args.trials, 1),
        ("--workers", args.workers, 1),
        ("--confirm", args.confirm, 0),
        ("--transients", args.transients, 0),
        ("--tail", args.tail, 0),
    ):
        if value < low:
            raise ValueError(f"{flag} must be >= {low}, got {value}")
    if not 0.0 < args.speed_cap < DIVERGENCE_SPEED:
        raise ValueError(f"--speed-cap must be between 0 and {DIVERGENCE_SPEED:g} rad/s (the divergence bound), "
                         f"got {args.speed_cap:g}")  # fmt: skip
    controller, allocation = (tuned.GUARDED if args.guarded else tuned.FIXED), args.allocation
    warm = tuple((f"from {f}", _params_of(f)) for f in args.warm_start)
    storage = args.storage or str(Path(args.out) / "study.journal")
    base = Config(scenarios=tuple(names), seeds=tuple(sorted(seeds)), trials=args.trials, storage=storage,
                  study=args.study, out=args.out, overrides=overrides, sampler=args.sampler, seed=args.seed,
                  workers=args.workers, confirm=args.confirm, warm_start=warm,
                  transients=transient_seeds(seeds, args.transients),
                  controller=controller, allocation=allocation, ray=args.ray,
                  speed_cap=args.speed_cap, tail=args.tail, suite=suite.name, seeds_for=own)  # fmt: skip
    if not args.per_scenario:
        return [base]
    return [replace(base, scenarios=(s,), study=f"{args.study}-{s}", out=str(Path(args.out) / s),
                    seeds=base.seeds_of(s), seeds_for=()) for s in names]  # fmt: skip


def seeds_for(texts, scenarios) -> tuple:
    """``--seeds-for SCENARIO=SEEDS`` (repeatable) as ``((scenario, seeds), ...)`` in ``scenarios``'
    order; ValueError for a malformed one, a scenario not searched or given twice, or seeds that
    :func:`search_seeds` refuses."""
    own = {}
    for text in texts:
        name, sep, seeds = text.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--seeds-for {text!r}: expected SCENARIO=SEEDS, e.g. saturated=train:32")
        if name not in scenarios:
            raise ValueError(f"--seeds-for {text!r}: {name!r} is not among the searched scenarios "
                             f"({', '.join(scenarios)})")  # fmt: skip
        if name in own:
            raise ValueError(f"--seeds-for names {name!r} twice; give its seeds once")
        try:
            own[name] = search_seeds(seeds)
        except ValueError as exc:
            raise ValueError(f"--seeds-for {name}: {str(exc).replace('--seeds ', '', 1)}") from None
    return tuple((s, own[s]) for s in scenarios if s in own)


def search_seeds(text: str) -> tuple[int, ...]:
    """The ``--seeds`` to search on, sorted: train seeds only; ValueError naming the split a seed
    belongs to otherwise (dev chooses among the candidates, test scores the leaderboard)."""
    seeds = parse_seeds(text) if text.strip() else ()
    test, dev = set(seeds) & set(SEED_SETS["test"]), set(seeds) & set(DEV_SEEDS)
    train = SEED_SETS["train"]
    if test:
        raise ValueError(f"--seeds {text!r} holds test seeds {sorted(test)}: the test seeds {SEED_SETS['test'][0]}-"
                         f"{SEED_SETS['test'][-1]} score the leaderboard and are never tuned or chosen on; "
                         f"search on train seeds, e.g. --seeds train:{SEARCH_SEEDS}")  # fmt: skip
    if dev:
        raise ValueError(f"--seeds {text!r} holds dev seeds {sorted(dev)}: the dev seeds {DEV_SEEDS[0]}-{DEV_SEEDS[-1]} "
                         f"choose among the candidates (--confirm); search on train seeds, e.g. --seeds "
                         f"train:{SEARCH_SEEDS}")  # fmt: skip
    if not seeds or not set(seeds) <= set(train):
        raise ValueError(f"--seeds must be train seeds ({train[0]}-{train[-1]}), e.g. train:{SEARCH_SEEDS} or "
                         f"{train[0]}-{train[SEARCH_SEEDS - 1]}; got {text!r}")  # fmt: skip
    return tuple(sorted(seeds))


def transient_seeds(seeds: tuple[int, ...], count: int) -> tuple[int, ...]:
    """The first ``count`` train seeds that are not searched on (the transients' seeds).

    >>> transient_seeds((10000, 10001), 3)
    (10002, 10003, 10004)
    """
    taken = set(seeds)
    return tuple(s for s in SEED_SETS["train"] if s not in taken)[:count]


def _params_of(path: str) -> dict:
    """The search parameters stored in a gains.json, checked against the search space."""
    try:
        params = json.loads(Path(path).read_text())["params"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"--warm-start {path}: expected a gains.json written by robosync tune ({exc})") from None
    if not isinstance(params, dict) or set(params) != set(SPACE):
        raise ValueError(f"--warm-start {path}: 'params' must have exactly {', '.join(SPACE)}")
    for name, (lo, hi, _) in SPACE.items():
        if not lo <= params[name] <= hi:
            raise ValueError(f"--warm-start {path}: {name} = {params[name]} is outside the search range [{lo}, {hi}]")
    return {k: float(params[k]) for k in SPACE}


def run(args: argparse.Namespace) -> int:
    _optuna()
    cfgs = configs(args)
    with contextlib.ExitStack() as folders:
        for cfg in cfgs:  # a bad --out fails here, before any trial runs; a failed run leaves no empty folder
            folders.enter_context(output_folder(cfg.out))
        previous = signal.signal(signal.SIGTERM, _interrupt)  # a kill ends like Ctrl-C: finished trials stay
        try:
            for cfg in cfgs:
                start = time.perf_counter()
                try:
                    study, ran = optimize(cfg)
                except KeyboardInterrupt:
                    print(f"interrupted: finished trials are kept in {redact(cfg.storage)}; re-run with the same "
                          f"--storage and --study {cfg.study} to continue", file=sys.stderr)  # fmt: skip
                    return 130
                doc = write_outputs(study, cfg, time.perf_counter() - start)
                print(report_line(cfg, doc, ran))
        finally:
            signal.signal(signal.SIGTERM, previous)
    return 0


def report_line(cfg: Config, doc: dict, ran: int) -> str:
    """What a finished study prints: trials, the winner's score and worst scenario, its gains."""
    worst, trials = doc["worst"], doc["trials"]
    return (f"{cfg.study}: ran {ran} trial(s) ({trials['complete']} complete, {trials['pruned']} pruned in all); "
            f"best trial {doc['trial']}: score {doc['score']:.4g} on seeds {','.join(map(str, doc['seeds']))}, "
            f"worst {worst['scenario']} {worst['J_rel']:.3g}, objective {doc['objective_value']:.4g} there (score x "
            f"penalties; peak {max(doc['peak_speed'], doc['search_peak_speed'], doc['tail_peak_speed']):.1f} rad/s over "
            f"dev, search and tail, cap {doc['speed_cap']:g}; search objective {doc['search_objective']:.4g} on the "
            "searched seeds "
            f"{','.join(map(str, doc['search_seeds']))}"
            f"{''.join(f', {s} on {_range(v)}' for s, v in doc.get('search_seeds_for', {}).items())}); "
            f"gains {json.dumps(doc['gains'])}; wrote {Path(cfg.out) / 'gains.json'}")  # fmt: skip


def _range(seeds: list[int]) -> str:
    """``10100-10131`` for a run of consecutive seeds, else the list."""
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))
