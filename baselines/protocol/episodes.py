"""Episodes and their metrics: the evaluation protocol every job runs episodes through.

One owner for: the seed splits (``SEED_SETS``), the metric window, the per-episode metrics and ``J``
(:func:`episode_metrics`), the failed record, the checks of seeds and scenarios, and the two ways an
episode runs: :func:`run_episode` (one episode, per step, through the PettingZoo env: any policy) and
:func:`run_policy` (every seed of a scenario; one batched world when the policy has a batched form,
bitwise the per-step records). The leaderboard, ``robosync evaluate``, ``robosync tune`` and
``robosync train`` import these; scores are ``baselines.protocol.scoring``'s.
Metrics over the window ``[t_on + 1 s, duration]`` of the true positions and applied torques
(the leaderboard's, per episode):

| metric | meaning | unit |
|---|---|---|
| ``e_track`` | RMS of ``q - y_d`` over robots, joints and time | rad |
| ``e_sync`` | RMS of ``q_i - q_j`` over unordered pairs i < j, joints and time | rad |
| ``e_max`` | largest ``abs(q - y_d)`` over robots, joints and time | rad |
| ``u_rms`` | RMS of the applied motor torque | N m |
| ``saturated`` | fraction of robot-steps with a joint at the torque limit | - |
| ``diverged`` | the episode ended by divergence | bool |
| ``J`` | ``min(e_track + e_sync, DIVERGED_COST)``; ``DIVERGED_COST`` = 1 rad if diverged | rad |

A diverged episode costs 1 rad, and every episode's J is capped there, so that failing never
scores better than staying finite with more than 1 rad RMS of error (a 10 N m step under PD
does that on ``paper``): 1 rad is the cost of failure, whichever way it fails. The raw
``e_track`` and ``e_sync`` stay uncapped beside it.

A policy whose factory or ``act`` raises, or that returns a bad action (NaN, wrong shape,
missing agent: the env raises), gives a record with ``error`` set (``Type: message``, then
`` (at path:line)``: the last line of the policy's own code in the traceback, when it raised),
``diverged = True`` and ``J = DIVERGED_COST``; the other metrics are None (ROBOSYNC_DEBUG=1 raises
the exception instead). An unknown policy or scenario, a negative
seed, or overrides that leave the window empty raise ValueError instead: those are the
caller's mistakes (``check_scenario`` and ``check_seed``, which the leaderboard shares).

Loading a policy imports and runs its code: evaluate only code you trust.
"""

from __future__ import annotations

import math
import time

import numpy as np

from baselines.protocol.policies import debugging, env_for, failure, load_policy
from baselines.protocol.rollout import (
    Rollout,
    batched_rollouts,
    rollout,
    saturated_fraction,
    sync_rms,
    torque_rms,
    tracking_max,
    tracking_rms,
    window,
)
from envs import robosync_v0
from envs.robosync.scenario import Scenario

METRICS = ("e_track", "e_sync", "e_max", "u_rms", "saturated", "diverged", "J")
DIVERGED_COST = 1.0
"""J of a diverged or failed episode, and the cap of every episode's J [rad]"""
SETTLE = 1.0
"""[s] after t_on before the metric window starts"""
SEED_SETS = {"train": tuple(range(10000, 20000)), "dev": tuple(range(5)), "test": tuple(range(1000, 1010))}
"""The seed splits: ``train`` (a pool of 10000 seeds) is what tuning and training learn from, ``dev``
chooses among candidates and draws curves, ``test`` scores the leaderboard and is never learned or
chosen on. ``train:N`` names the first N train seeds. ``test`` is suites v0's and v1's; a suite may
have its own, larger test split (:data:`SUITE_TEST`, :func:`seed_sets`)."""
V2_TEST_SEEDS = 80
"""test seeds per scenario of suite v2: the power calculation of ``baselines.protocol.power`` on the
v0 records (docs/evaluation.md, "How many test seeds")"""
SUITE_TEST = {"v2": tuple(range(5000, 5000 + V2_TEST_SEEDS))}
"""A suite's own test split, by suite name (a suite not named here is scored on ``SEED_SETS["test"]``).
Held out from ``train`` and ``dev`` and from the check sets 2000-2009 and 3000-3009 that no split
names (a contender is checked there after the board); seeds 6000 and up stay unnamed too."""


def seed_sets(suite=None) -> dict:
    """The seed splits of ``suite`` (a Suite or its name; None: v0's): ``SEED_SETS`` with ``test``
    replaced by the suite's own test split where :data:`SUITE_TEST` has one.

    >>> len(seed_sets("v2")["test"]), seed_sets("v0")["test"] == SEED_SETS["test"]
    (80, True)
    """
    name = getattr(suite, "name", suite)
    return {**SEED_SETS, "test": SUITE_TEST[name]} if name in SUITE_TEST else SEED_SETS


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def episode_metrics(r: Rollout) -> dict:
    """The metrics of a recorded episode over ``[t_on + SETTLE, duration]`` (None where the
    window holds no step, e.g. after an early divergence)."""
    mask = window(r, r.t_on + SETTLE, math.inf)
    e_track = tracking_rms(r, mask)
    e_sync = sync_rms(r, mask) if mask.any() else math.nan  # sync_rms of no steps is 0
    out = {
        "e_track": e_track,
        "e_sync": e_sync,
        "e_max": tracking_max(r, mask),
        "u_rms": torque_rms(r, mask),
        "saturated": saturated_fraction(r, mask),
    }
    out = {k: _finite_or_none(v) for k, v in out.items()}
    J = e_track + e_sync
    out["diverged"] = bool(r.diverged or not math.isfinite(J))
    out["J"] = DIVERGED_COST if out["diverged"] else min(float(J), DIVERGED_COST)
    return out


def failed_metrics() -> dict:
    """The metrics recorded for an episode the policy broke."""
    return {**dict.fromkeys(METRICS[:5]), "diverged": True, "J": DIVERGED_COST}


def check_seed(seed) -> int:
    """``seed`` as an int, or ValueError unless it is an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def parse_seeds(text: str, suite=None) -> tuple[int, ...]:
    """A split name (``train``, ``dev``, ``test``: ``suite``'s splits, :func:`seed_sets`), ``train:N``
    (the first N train seeds; ``test:N`` the first N of the test split), a comma list ``1000,1001`` or a
    range ``0-4`` (inclusive); each seed passes :func:`check_seed`.

    >>> parse_seeds("train:3"), parse_seeds("0-2,7"), parse_seeds("test:2", "v2")
    ((10000, 10001, 10002), (0, 1, 2, 7), (5000, 5001))
    """
    text = text.strip()
    splits = seed_sets(suite)
    if text in splits:
        return splits[text]
    name, colon, count = text.partition(":")
    if colon and name in splits:
        if not count.isdigit() or not 1 <= int(count) <= len(splits[name]):
            raise ValueError(f"--seeds {text!r}: the count after '{name}:' must be 1-{len(splits[name])}")
        return splits[name][: int(count)]
    seeds = []
    try:
        for part in text.split(","):
            lo, dash, hi = part.strip().partition("-")
            seeds.extend(range(int(lo), int(hi) + 1) if dash else [int(lo)])
        seeds = [check_seed(s) for s in seeds]
    except ValueError:
        seeds = []
    if not seeds:
        raise ValueError(
            f"--seeds must be {', '.join(SEED_SETS)}, train:N, a list like 1000,1001 or a range 0-4; got {text!r}"
        )
    return tuple(dict.fromkeys(seeds))


SPLIT_USE = {"train": "what tuning and training learn from", "dev": "for choosing among candidates and for curves",
             "test": "the leaderboard's only: never learned or chosen on"}  # fmt: skip


def _split_of(seed: int) -> str | None:
    """The split ``seed`` is in: v0's, or a suite's own test split; None for a seed no split names."""
    tests = (s for s in SUITE_TEST.values() if seed in s)
    return next((k for k, v in SEED_SETS.items() if seed in v), "test" if any(tests) else None)


def check_split(seeds, split: str, option: str) -> tuple[int, ...]:
    """``seeds`` if each is in ``SEED_SETS[split]``, else a ValueError naming ``option`` (the flag that
    gave them), the seeds outside and the split each belongs to.

    >>> check_split(parse_seeds("0-2"), "dev", "--eval-seeds")
    (0, 1, 2)
    """
    seeds = tuple(seeds)
    outside = [s for s in seeds if s not in SEED_SETS[split]]
    if not outside:
        return seeds
    by_split: dict = {}
    for s in outside:
        by_split.setdefault(_split_of(s), []).append(s)
    found = ", ".join((f"{k} seed{'s' * (len(v) > 1)} " if k else "")
                      + ", ".join(map(str, v)) + (f" ({SPLIT_USE[k]})" if k else " (in no split)")
                      for k, v in by_split.items())  # fmt: skip
    pool = SEED_SETS[split]
    raise ValueError(f"{option} must be {split} seeds ({pool[0]}-{pool[-1]}: {SPLIT_USE[split]}); got {found}")


def check_scenario(scenario, overrides: dict | None = None, suite=None) -> Scenario:
    """The scenario an episode runs: ``scenario`` (a name of ``suite``'s scenarios, or of the
    presets when ``suite`` is None; or a Scenario) with the env keyword ``overrides``, validated
    by the env itself. ValueError for an unknown name, a bad override or an empty metric window
    ``[t_on + SETTLE, duration]``."""
    overrides = dict(overrides or {})
    if isinstance(scenario, Scenario):
        base = scenario
    else:
        base = suite.scenario(scenario) if suite is not None else Scenario.preset(scenario)
    try:
        env = robosync_v0.parallel_env(base, **overrides)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scenario {base.name!r} with overrides {overrides}: {exc}") from None
    sc = env.scenario
    env.close()
    if sc.t_on + SETTLE >= sc.duration:
        raise ValueError(
            f"scenario {base.name!r}: the metric window [t_on + {SETTLE} s, duration] = "
            f"[{sc.t_on + SETTLE}, {sc.duration}] s is empty; use a duration > {sc.t_on + SETTLE} s"
        )
    return sc


def run_episode(spec: str, factory, name: str, scenario: Scenario, seed: int, overrides: dict,
                metrics=episode_metrics) -> dict:  # fmt: skip
    """The record of one episode of ``factory``'s policy on the checked ``scenario`` (overrides
    already applied; ``name`` and ``overrides`` are recorded), step by step through the PettingZoo
    env; a blind factory (neither privileged nor scenario-aware) is given the env's blind view
    (``policies.env_for``). A policy that breaks gives a failed record, never an exception. ``metrics(rollout) -> dict``
    (default :func:`episode_metrics`)."""
    env = robosync_v0.parallel_env(scenario)
    record = _record(spec, name, seed, overrides)
    start = time.perf_counter()
    try:
        r = rollout(env, factory(env_for(factory, env)), seed)
    except Exception as exc:  # the policy's code broke: record it, the run goes on (--debug: raise it)
        if debugging():
            raise
        record.update(failed_metrics(), error=failure(exc))
    else:
        record.update(metrics(r), error=None)
    record["wall_s"] = round(time.perf_counter() - start, 3)
    env.close()
    return record


def _record(spec: str, name: str, seed: int, overrides: dict) -> dict:
    return {"policy": spec, "scenario": name, "seed": seed, "overrides": dict(overrides)}


def failed_records(spec: str, name: str, seeds, overrides: dict, error: str) -> list[dict]:
    """The records of episodes that could not run (scored as failed), one per seed, with ``error``."""
    return [{**_record(spec, name, int(seed), overrides), **failed_metrics(), "error": error, "wall_s": 0.0}
            for seed in seeds]  # fmt: skip


def run_policy(spec: str, factory, name: str, scenario: Scenario, seeds, overrides: dict,
               metrics=episode_metrics) -> list[dict]:  # fmt: skip
    """The records of ``factory``'s policy on every seed of ``seeds``: as one batched world when the
    policy has a batched form (``baselines.protocol.rollout``), else one :func:`run_episode` per seed. Both
    give the same records, bit for bit, but ``wall_s`` (a batched run's share of the wall time)."""
    seeds = [int(s) for s in seeds]
    batch = None
    if getattr(factory, "batched", False) and seeds:
        env = robosync_v0.parallel_env(scenario)
        start = time.perf_counter()
        try:
            policy = factory(env_for(factory, env))
            batch = policy.batched(len(seeds)) if hasattr(policy, "batched") else None
            results = None if batch is None else batched_rollouts(scenario, batch, seeds)
        except Exception as exc:  # the policy's code broke: every seed's episode fails as it would alone
            if debugging():
                raise
            return failed_records(spec, name, seeds, overrides, failure(exc))
        finally:
            env.close()
    if batch is None:
        return [run_episode(spec, factory, name, scenario, seed, overrides, metrics) for seed in seeds]
    wall = round((time.perf_counter() - start) / len(seeds), 3)
    records = []
    for seed, r in zip(seeds, results):
        record = _record(spec, name, seed, overrides)
        if isinstance(r, Exception):
            record.update(failed_metrics(), error=failure(r))
        else:
            record.update(metrics(r), error=None)
        record["wall_s"] = wall
        records.append(record)
    return records


def evaluate_episode(policy_spec: str, scenario, seed: int, **overrides) -> dict:
    """Run ``policy_spec`` (built-in name or ``package.module:factory``) on ``scenario`` (a
    preset name or a Scenario) with ``seed`` (and env keyword ``overrides``) and return its
    record: ``policy, scenario, seed, overrides``, the ``METRICS``, ``error`` (None or the
    message) and ``wall_s``. Pure in its arguments (all picklable), so episodes map over
    processes.

    >>> rec = evaluate_episode("zero", "nominal", 0, duration=1.5)
    >>> rec["J"] > 0.1, rec["u_rms"], rec["error"]
    (True, 0.0, None)
    """
    sc = check_scenario(scenario, overrides)
    seed = check_seed(seed)
    name = scenario.name if isinstance(scenario, Scenario) else scenario
    return run_episode(policy_spec, load_policy(policy_spec), name, sc, seed, overrides)
