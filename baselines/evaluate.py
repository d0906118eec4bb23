"""Evaluate a policy on one episode of a scenario and print its metrics.

``robosync evaluate --policy NAME|package.module:factory --scenario S --seed N [--json]``.

Metrics (SPEC, "Evaluation and leaderboard"), over the window ``[t_on + 1 s, duration]`` of
the true positions and applied torques:

| metric | meaning | unit |
|---|---|---|
| ``e_track`` | RMS of ``q - y_d`` over robots, joints and time | rad |
| ``e_sync`` | RMS of ``q_i - q_j`` over unordered pairs i < j, joints and time | rad |
| ``e_max`` | largest ``abs(q - y_d)`` over robots, joints and time | rad |
| ``u_rms`` | RMS of the applied motor torque | N m |
| ``saturated`` | fraction of robot-steps with a joint at the torque limit | - |
| ``diverged`` | the episode ended by divergence | bool |
| ``J`` | ``min(e_track + e_sync, DIVERGED_COST)``; ``DIVERGED_COST`` = 1 rad if diverged | rad |

SPEC fixes the cost of a diverged episode at 1 rad; robosync also caps every episode's J there,
so that failing never scores better than staying finite with more than 1 rad RMS of error
(a 10 N m step under PD does that on ``paper``): 1 rad is the cost of failure, whichever way
it fails. The raw ``e_track`` and ``e_sync`` stay uncapped beside it.

A policy whose factory or ``act`` raises, or that returns a bad action (NaN, wrong shape,
missing agent: the env raises), gives a record with ``error`` set, ``diverged = True`` and
``J = DIVERGED_COST``; the other metrics are None. An unknown policy or scenario, or overrides
that leave the window empty, raise ValueError instead: those are the caller's mistakes.

Loading a policy imports and runs its code: evaluate only code you trust.
"""

from __future__ import annotations

import argparse
import json
import math
import time

from baselines.policies import load_policy
from baselines.rollout import (
    Rollout,
    rollout,
    saturated_fraction,
    sync_rms,
    torque_rms,
    tracking_max,
    tracking_rms,
    window,
)
from envs import robosync_v0
from envs.robosync.scenario import PRESETS

METRICS = ("e_track", "e_sync", "e_max", "u_rms", "saturated", "diverged", "J")
DIVERGED_COST = 1.0
"""J of a diverged or failed episode, and the cap of every episode's J [rad]"""
SETTLE = 1.0
"""[s] after t_on before the metric window starts"""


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


def evaluate_episode(policy_spec: str, scenario: str, seed: int, **overrides) -> dict:
    """Run ``policy_spec`` (built-in name or ``package.module:factory``) on the preset
    ``scenario`` with ``seed`` (and Scenario field ``overrides``) and return its record:
    ``policy, scenario, seed, overrides``, the ``METRICS``, ``error`` (None or the message)
    and ``wall_s``. Pure in its arguments (all picklable), so episodes map over processes.

    >>> rec = evaluate_episode("zero", "nominal", 0, duration=1.5)
    >>> rec["J"] > 0.1, rec["u_rms"], rec["error"]
    (True, 0.0, None)
    """
    if scenario not in PRESETS:
        raise ValueError(f"unknown scenario {scenario!r}; suite v0 scenarios: {', '.join(PRESETS)}")
    factory = load_policy(policy_spec)
    env = robosync_v0.parallel_env(scenario, **overrides)
    sc = env.scenario
    if sc.t_on + SETTLE >= sc.duration:
        raise ValueError(
            f"scenario {scenario!r}: the metric window [t_on + {SETTLE} s, duration] = "
            f"[{sc.t_on + SETTLE}, {sc.duration}] s is empty; use a duration > {sc.t_on + SETTLE} s"
        )
    record = {"policy": policy_spec, "scenario": scenario, "seed": int(seed), "overrides": dict(overrides)}
    start = time.perf_counter()
    try:
        r = rollout(env, factory(env), int(seed))
    except Exception as exc:  # the policy's code broke: record it, the run goes on
        record.update(failed_metrics(), error=f"{type(exc).__name__}: {exc}")
    else:
        record.update(episode_metrics(r), error=None)
    record["wall_s"] = round(time.perf_counter() - start, 3)
    env.close()
    return record


def format_record(record: dict) -> str:
    """A human-readable summary of one record."""
    head = f"{record['policy']} on {record['scenario']} (seed {record['seed']})"
    lines = [head]
    for k in METRICS:
        v = record[k]
        lines.append(f"  {k:<10} {v:.4g}" if isinstance(v, float) else f"  {k:<10} {v}")
    if record.get("error"):
        lines.append(f"  error      {record['error']}")
    return "\n".join(lines)


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", required=True, help="built-in name (reference, reference-no-eso, zero, pd, "
                        "oracle) or package.module:factory (imports and runs that code)")  # fmt: skip
    parser.add_argument("--scenario", required=True, help=f"suite v0 preset: {', '.join(PRESETS)}")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument("--duration", type=float, default=None, help="override the episode length [s]")
    parser.add_argument("--n-robots", type=int, default=None, help="number of robots (default: the scenario's)")
    parser.add_argument("--json", action="store_true", help="print the record as one JSON line")


def run(args: argparse.Namespace) -> int:
    overrides = {k: v for k, v in (("duration", args.duration), ("n_robots", args.n_robots)) if v is not None}
    record = evaluate_episode(args.policy, args.scenario, args.seed, **overrides)
    print(json.dumps(record) if args.json else format_record(record))
    return 1 if record["error"] else 0
