"""``robosync tune``'s arguments, their checks (which seeds may be searched on, the studies an invocation
asks for) and the run: each study optimized, then its outputs written."""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

from agents.gainset import FIXED_GAINS, GUARDED
from agents.reference import ALLOCATIONS, PLAIN
from baselines.leaderboard import RAY_DEFAULT, check_scenarios
from baselines.protocol.episodes import SEED_SETS, parse_seeds
from baselines.protocol.outputs import output_folder
from baselines.tune.objective import (
    DEV_SEEDS,
    ORDER,
    SEARCH_SEEDS,
    SPACE,
    SPEED_CAP,
    SUITE,
    TAIL,
    TRANSIENTS,
    transient_seeds,
)
from baselines.tune.report import report_line, write_outputs
from baselines.tune.study import Config, check_workers, redact, require_optuna
from baselines.tune.workers import optimize, raise_interrupt
from envs.robosync.scenario import DIVERGENCE_SPEED
from envs.robosync.suites import SUITES


def add_parser(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--scenarios", default="all", help=f"all (the --suite's scenarios) or a comma list of them (v0: "
      f"{', '.join(SUITE.names)}; v1 adds {', '.join(n for n in SUITES['v1'].names if n not in SUITE.names)}; "
      f"v2 adds {', '.join(n for n in SUITES['v2'].names if n not in SUITES['v1'].names)})")  # fmt: skip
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
    a("--storage", default=None, help="where the study lives: a journal file (a path or journal:PATH; default "
      "DIR/study.journal), shared by any number of processes on one machine; postgresql+psycopg2://user@host/db for "
      "several machines (docs/cluster.md); sqlite:///x.db for one process only")  # fmt: skip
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
    controller, allocation = (GUARDED if args.guarded else FIXED_GAINS), args.allocation
    warm = tuple((f"from {f}", _params_of(f)) for f in args.warm_start)
    storage = args.storage or str(Path(args.out) / "study.journal")
    check_workers(storage, args.workers)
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
    require_optuna()
    cfgs = configs(args)
    with contextlib.ExitStack() as folders:
        for cfg in cfgs:  # a bad --out fails here, before any trial runs; a failed run leaves no empty folder
            folders.enter_context(output_folder(cfg.out))
        previous = signal.signal(signal.SIGTERM, raise_interrupt)  # a kill ends like Ctrl-C: finished trials stay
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
