"""What a trial is scored by: the search space, the objective (the leaderboard's score, the worst
scenario and the margin to divergence) and the episodes a set of gains runs, on the leaderboard's own
path (``docs/tuning.md`` says why each piece is what it is)."""

from __future__ import annotations

import functools
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from agents import adaptive, tuned
from agents.gainset import FIXED_GAINS, GUARDED, KAPPA_ROOT, GainSet, check_run, gains_from_params
from agents.loop import one_thread_each
from baselines.distributed import TaskLost, connect, map_unordered
from baselines.leaderboard import RAY_DEFAULT, run_episodes
from baselines.protocol.episodes import SEED_SETS, check_scenario, episode_metrics, run_policy
from baselines.protocol.scoring import geometric_mean
from envs.robosync.scenario import DIVERGENCE_SPEED
from envs.robosync.suites import SUITES

SPACE = {"p": (100.0, 3000.0, True), "w": (3.0, 80.0, True), "z": (0.3, 3.0, False), "K_scale": (0.01, 3.0, True)}
"""name -> (low, high, log): the search space (``docs/tuning.md``)"""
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


def gains_of(params: dict) -> dict:
    """The controller's gains (``agents.gainset``'s form and mapping, ``a = KAPPA_ROOT``) of a trial's search
    parameters ``{"p", "w", "z", "K_scale"}``.

    >>> gains_of({"p": 400.0, "w": 10.0, "z": 1.0, "K_scale": 1.0})
    {'L': 20.0, 'kappa': [60.0, 1200.0, 8000.0], 'rho': [20.0, 100.0], 'K_scale': 1.0}
    """
    return gains_from_params(params["p"], params["w"], params["z"], params["K_scale"], KAPPA_ROOT)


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


CONTROLLERS = {FIXED_GAINS: tuned.controller, GUARDED: adaptive.guarded}
"""what a trial's gains run in: the reference controller with fixed gains (``tuned``), or one set under
``agents.adaptive``'s torque-limit guard (``guarded``, ``--guarded``: the adaptive scheduler's regime sets)"""


def gains_factory(run: GainSet):
    """A policy factory of ``CONTROLLERS[run.controller]`` with ``run.gains`` (batched, as ``tuned`` and
    ``adaptive`` are), with the torque ``run.allocation`` (``--allocation``). A trial's set is
    ``Config.run(gains)``: how it runs is the study's, the gains the trial's."""
    check_run(run.controller, run.allocation)
    factory = functools.partial(CONTROLLERS[run.controller], gains=run.gains, allocation=run.allocation)
    factory.batched = True
    return factory


def _scenario_records(run: GainSet, scenario: str, seeds: tuple, overrides: dict, suite: str = "v0") -> list[dict]:
    sc = check_scenario(scenario, overrides, SUITES[suite])  # the suite's, as the leaderboard runs it
    return run_policy(run.controller, gains_factory(run), scenario, sc, seeds, overrides, trial_metrics)


def transient(scenario: str, overrides: dict, suite: str = "v0"):
    """The scenario of ``suite`` as the leaderboard runs it, cut at ``t_on + TRANSIENT`` (or its own end): the
    switch-on transient, where every divergence of a tuned set seen so far happened."""
    sc = check_scenario(scenario, overrides, SUITES[suite])
    return sc.with_overrides(duration=min(sc.duration, sc.t_on + TRANSIENT))


def transient_peak(run: GainSet, scenario: str, seeds: tuple, overrides: dict, suite: str = "v0") -> float:
    """The fastest joint [rad/s] of the set ``run`` over the switch-on transients of ``seeds`` (one batched
    world; ``DIVERGENCE_SPEED`` where one diverged or failed); 0 for no seeds."""
    if not seeds:
        return 0.0
    peak = lambda r: {"peak_speed": peak_speed(r)}  # noqa: E731
    sc = transient(scenario, overrides, suite)
    records = run_policy(run.controller, gains_factory(run), scenario, sc, seeds, overrides, peak)
    return max(record_peak(r) for r in records)


def record_peak(record: dict) -> float:
    """A record's peak joint speed; ``DIVERGENCE_SPEED`` for a failed one (it has none)."""
    peak = record.get("peak_speed")
    return DIVERGENCE_SPEED if peak is None else peak


def episodes(run: GainSet, pairs, overrides: dict, workers: int, ray=False, suite: str = "v0") -> dict:
    """``(scenario, seed) ->`` the record (:func:`trial_metrics`) of the reference controller with the set
    ``run`` for each pair: each scenario's seeds as one batched world (``baselines.protocol.episodes.run_policy``,
    the leaderboard's path), the scenarios over ``workers`` spawned processes, or as Ray tasks when
    ``ray`` is an address (``baselines.distributed``; None: ``RAY_ADDRESS`` or a local Ray)."""
    by_scenario: dict = {}
    for s, seed in pairs:
        by_scenario.setdefault(s, []).append(seed)
    jobs = [(s, tuple(seeds)) for s, seeds in by_scenario.items()]
    if ray is not False:
        results = _ray_records(run, jobs, overrides, ray, suite)
    elif workers <= 1 or len(jobs) <= 1:
        results = [_scenario_records(run, s, seeds, overrides, suite) for s, seeds in jobs]
    else:
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"), **one_thread_each()
        ) as pool:
            futures = [pool.submit(_scenario_records, run, s, seeds, overrides, suite) for s, seeds in jobs]
            results = [f.result() for f in futures]
    return {(r["scenario"], r["seed"]): r for records in results for r in records}


def _ray_records(run: GainSet, jobs, overrides: dict, address, suite: str = "v0") -> list[list[dict]]:
    """Each ``(scenario, seeds)`` job's records, run as Ray tasks. A task whose worker died on every
    retry stops the trial with a RuntimeError (Optuna records it as FAIL; the finished trials stay in
    the storage and a re-run goes on): a lost worker is not the gains' fault, so it is not scored."""
    connect(None if address == RAY_DEFAULT else address)
    order = {job: i for i, job in enumerate(jobs)}
    results: list = [None] * len(jobs)
    tasks = [(run, s, seeds, overrides, suite) for s, seeds in jobs]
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


def suggest(trial) -> dict:
    return {name: trial.suggest_float(name, lo, hi, log=log) for name, (lo, hi, log) in SPACE.items()}


def transient_seeds(seeds: tuple[int, ...], count: int) -> tuple[int, ...]:
    """The first ``count`` train seeds that are not searched on (the transients' seeds).

    >>> transient_seeds((10000, 10001), 3)
    (10002, 10003, 10004)
    """
    taken = set(seeds)
    return tuple(s for s in SEED_SETS["train"] if s not in taken)[:count]
