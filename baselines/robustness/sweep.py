"""Running a robustness sweep: the episodes of every (policy, axis, level, scenario, seed), stored and resumable.

The records go to the leaderboard's results store (``baselines.protocol.store.ResultStore``): one JSON
line per episode, appended as each finishes, so an interrupted sweep loses only the episodes in flight
and a re-run evaluates only what is missing. A record is the protocol's (``run_policy``: the
leaderboard's J, one batched world per level where the policy has a batched form) with, in its
``overrides``, the ``axis`` and ``level`` it ran at (none at the nominal level) and the episode
``duration`` when one was set. It is re-used only under the same versions: the policy's
(``policy_version``), and in ``scenario_version`` the env's, the suite's, the scoring rules' (the
leaderboard's key of the same episode) and, past the nominal level, the axis's version and the level. A
changed policy or axis definition is evaluated again; its old records leave the store.

A policy may not be able to run an axis at all: the learned torque policies (``ppo-torque``) refuse a
scenario with a network (their features read every robot's own measurement, not what each robot
received), so the network axes do not apply to them. Before it evaluates an axis, the sweep builds the policy on the axis's first
level past the nominal one and takes one step (:func:`refusal`); a ValueError there makes the axis *not
applicable* to the policy, with that message as the reason: none of its episodes is run or stored, and
the summary scores the policy over the axes it can run. A refusal at a later level is an ordinary
failure of that level.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from baselines.distributed import local_unordered
from baselines.protocol.episodes import check_scenario, check_seed, run_policy
from baselines.protocol.policies import describe, env_for, load_policy
from baselines.protocol.store import ResultStore, scenario_version, version_key
from baselines.robustness.axes import Axis, chosen_levels
from envs import robosync_v0
from envs.robosync.suites import Suite


@dataclass(frozen=True)
class Sweep:
    """What a sweep runs: ``scenarios`` of ``suite`` (with ``duration`` [s] if not None), each axis at
    ``chosen_levels(axis, levels)``, every seed."""

    suite: Suite
    scenarios: tuple[str, ...]
    axes: tuple[Axis, ...]
    levels: int | None
    seeds: tuple[int, ...]
    duration: float | None

    def __post_init__(self):
        object.__setattr__(self, "seeds", tuple(check_seed(s) for s in self.seeds))
        if not self.seeds:
            raise ValueError("a robustness sweep needs at least one seed")
        for name in self.scenarios:  # unknown names, and a duration that leaves no metric window, stop it here
            check_scenario(name, self.overrides, self.suite)

    @property
    def overrides(self) -> dict:
        return {} if self.duration is None else {"duration": self.duration}

    def levels_of(self, axis: Axis) -> tuple:
        return chosen_levels(axis, self.levels)

    def points(self) -> list[tuple[Axis | None, object]]:
        """``(axis, level)`` of every distinct scenario variant: ``(None, None)`` (the nominal level, shared
        by every axis) first, then each axis's levels past its first."""
        return [(None, None)] + [(a, v) for a in self.axes for v in self.levels_of(a)[1:]]

    def record_overrides(self, axis: Axis | None, level) -> dict:
        """What a record of the point says it ran with (its ``overrides``)."""
        return self.overrides if axis is None else {**self.overrides, "axis": axis.name, "level": level}

    def version(self, axis: Axis | None, level) -> str:
        """The point's ``scenario_version``: the leaderboard's for the nominal level, then the axis's version
        and the level."""
        key = scenario_version(self.suite, self.overrides)
        return key if axis is None else f"{key}-{axis.name}.v{axis.version}@{json.dumps(level)}"

    def scenario(self, name: str, axis: Axis | None, level):
        base = check_scenario(name, self.overrides, self.suite)
        return base if axis is None else check_scenario(axis.scenario(base, level))

    def config(self) -> dict:
        """The sweep as the outputs record it."""
        return {"suite": self.suite.name, "suite_version": self.suite.version, "scenarios": list(self.scenarios),
                "seeds": list(self.seeds), "duration": self.duration, "levels": self.levels,
                "axes": [{"name": a.name, "version": a.version, "unit": a.unit, "what": a.what,
                          "levels": list(self.levels_of(a)), "labels": [a.label(v) for v in self.levels_of(a)]}
                         for a in self.axes]}  # fmt: skip


_FACTORIES: dict = {}
"""factories loaded in this process, by spec (a worker process loads each policy once)"""


def _task(spec: str, name: str, scenario, seeds: tuple, overrides: dict) -> list[dict]:
    if spec not in _FACTORIES:
        _FACTORIES[spec] = load_policy(spec)
    return run_policy(spec, _FACTORIES[spec], name, scenario, seeds, overrides)


def _run_tasks(tasks: list[tuple], workers: int):
    """Yield the records of each ``_task`` argument tuple as it finishes (in order when ``workers`` is 1)."""
    yield from local_unordered(_task, tasks, workers)


def run_sweep(sweep: Sweep, policies: list[str], store: ResultStore, workers: int = 1,
              reuse: Path | None = None, on_record: Callable[[dict], None] | None = None,
              full: Callable[[str], bool] = lambda spec: True) -> dict:  # fmt: skip
    """Evaluate what ``store`` lacks of ``sweep`` for ``policies`` and return ``{"records": {(policy, axis
    name or None, level, scenario, seed): record}, "policies": {spec: Policy}, "not_applicable": {spec:
    {axis name: reason}}, "evaluated": n, "reused": n}`` (module docstring: an axis a policy refuses).
    ``full(spec)``: whether the policy runs every point (else only the nominal level: the reference, whose
    nominal J every ratio divides by, when it is not itself asked for). ``reuse``: a store whose records of
    the same versions are copied instead of evaluated. ``on_record(record)`` is called after each record is
    stored (a test interrupts the sweep there)."""
    loaded = {p: describe(p) for p in dict.fromkeys(policies)}  # unknown names and failed imports stop here
    stored = store.load()
    index = {version_key(r): r for r in stored}
    wanted = {}  # (policy, axis, level, scenario, seed) -> version key
    for p, info in loaded.items():
        for axis, level in sweep.points() if full(p) else [(None, None)]:
            sv = sweep.version(axis, level)
            for name in sweep.scenarios:
                for seed in sweep.seeds:
                    wanted[(p, axis and axis.name, level, name, seed)] = (p, name, seed, info.version, sv)
    reused = _copy(reuse, store, index, [k for k in wanted.values() if k not in index])
    refused = _refused(sweep, loaded, {w for w, k in wanted.items() if k not in index})
    wanted = {w: k for w, k in wanted.items() if w[1] not in refused.get(w[0], {})}
    tasks, groups = [], {}
    for (p, axis_name, level, name, seed), key in wanted.items():
        if key not in index:
            group = (p, axis_name, json.dumps(level), name) + (() if getattr(loaded[p].factory, "batched", False)
                                                                else (seed,))  # fmt: skip
            groups.setdefault(group, (p, axis_name, level, name, []))[4].append(seed)
    axes = {a.name: a for a in sweep.axes}
    for p, axis_name, level, name, seeds in groups.values():
        axis = axes.get(axis_name)
        tasks.append((p, name, sweep.scenario(name, axis, level), tuple(seeds), sweep.record_overrides(axis, level)))
    evaluated = 0
    for rec in _run_tasks(tasks, workers):
        o = rec["overrides"]
        axis = axes.get(o.get("axis"))
        rec.update(policy_version=loaded[rec["policy"]].version, scenario_version=sweep.version(axis, o.get("level")))
        store.append(rec)
        index[version_key(rec)] = rec
        evaluated += 1
        if on_record is not None:
            on_record(rec)
    current = {w: index[k] for w, k in wanted.items()}
    kept = store.merge(stored, list(current.values()))
    if evaluated or reused or len(kept) != len(stored):
        store.rewrite(kept)
    return {"records": current, "policies": loaded, "not_applicable": refused, "evaluated": evaluated, "reused": reused}


def refusal(factory, scenario, seed: int) -> str | None:
    """Why the policy of ``factory`` cannot run ``scenario``: the message of the ValueError it raises when it
    is built on the scenario's env, reset with ``seed`` or takes its first step; None when it runs (or breaks
    otherwise: any other exception is a failure of its episodes, not a refusal)."""
    env = robosync_v0.parallel_env(scenario)
    try:
        policy = factory(env_for(factory, env))
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        env.step(policy.act(obs))
    except ValueError as exc:
        return str(exc)
    except Exception:  # the policy breaks there: its episodes run, and fail, as on the leaderboard
        return None
    finally:
        env.close()
    return None


def _refused(sweep: Sweep, loaded: dict, missing: set) -> dict:
    """``{spec: {axis name: reason}}``: the axes with ``missing`` points whose first level past the nominal
    one the policy refuses (:func:`refusal`, on the first scenario and seed)."""
    out = {}
    for p, axis_name in dict.fromkeys((w[0], w[1]) for w in missing if w[1] is not None):
        axis = next(a for a in sweep.axes if a.name == axis_name)
        scenario = sweep.scenario(sweep.scenarios[0], axis, sweep.levels_of(axis)[1])
        reason = refusal(loaded[p].factory, scenario, sweep.seeds[0])
        if reason is not None:
            out.setdefault(p, {})[axis_name] = reason
    return out


def _copy(reuse: Path | None, store: ResultStore, index: dict, missing: list[tuple]) -> int:
    """Copy into ``store`` (and ``index``) the records of the store at ``reuse`` whose version key is
    ``missing``; how many."""
    if reuse is None or not missing or not Path(reuse).is_file() or Path(reuse).resolve() == store.path.resolve():
        return 0
    found = {version_key(r): r for r in ResultStore(reuse).load()}
    n = 0
    for key in missing:
        if key in found:
            store.append(found[key])
            index[key] = found[key]
            n += 1
    return n


def mean_J(records: list[dict]) -> float:
    """The mean J of ``records`` (``math.fsum``, as ``robosync delay``)."""
    return math.fsum(r["J"] for r in records) / len(records)
