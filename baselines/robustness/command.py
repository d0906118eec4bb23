"""The ``robosync robustness`` command line: arguments, the run, what it prints."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from baselines.distributed import default_workers
from baselines.protocol.episodes import parse_seeds
from baselines.protocol.outputs import output_folder
from baselines.protocol.policies import BUILTIN
from baselines.protocol.scoring import REFERENCE
from baselines.protocol.store import RESULTS, ResultStore
from baselines.robustness.axes import AXES, check_axes, check_levels
from baselines.robustness.report import OUTPUTS, summarize, to_markdown, write_outputs
from baselines.robustness.sweep import Sweep, run_sweep
from envs.robosync.suites import SUITES

DURATION = 4.0
"""[s] the default episode length: a metric window of 3 s on ``nominal`` (``--duration full``: the preset's)"""
COMMITTED = Path(__file__).resolve().parents[1] / "results" / "robustness" / RESULTS
"""the committed sweeps' store, re-used by default"""


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", action="append", default=[], metavar="NAME_OR_MODULE:FACTORY",
                        help=f"a built-in ({', '.join(BUILTIN)}) or package.module:factory or a run folder of robosync train "
                             "(repeatable, or a comma list; default reference)")  # fmt: skip
    parser.add_argument("--suite", default="v0", help=f"the suite whose scenarios are swept: {', '.join(SUITES)} "
                        "(default v0)")  # fmt: skip
    parser.add_argument("--scenarios", default="nominal", help="comma list of the suite's scenarios (default nominal)")
    parser.add_argument("--axes", default=",".join(AXES), help=f"comma list of axes (default all: {','.join(AXES)})")
    parser.add_argument(
        "--levels",
        type=int,
        default=None,
        help="levels per axis, the nominal one included, spread over its list (default: all, 8)",
    )
    parser.add_argument("--seeds", default="dev", help="dev (0-4, default), 1000,1001 or 0-4")
    parser.add_argument(
        "--duration", default=f"{DURATION:g}", help=f"episode length [s] (default {DURATION:g}); full: the preset's own"
    )
    parser.add_argument("--out", default="robustness", help="output folder, also holding the results store "
                        "(default ./robustness)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    parser.add_argument("--no-reuse", action="store_true", help="evaluate every episode, also those the committed "
                        "sweeps hold")  # fmt: skip


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _duration(text: str) -> float | None:
    if text == "full":
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise ValueError(f"--duration must be a number of seconds > 0 or 'full', got {text!r}")
    return value


def build(args: argparse.Namespace) -> tuple[Sweep, list[str]]:
    """The sweep and the policies the arguments ask for; ValueError naming a bad one."""
    if args.suite not in SUITES:
        raise ValueError(f"--suite: unknown suite {args.suite!r}; suites: {', '.join(SUITES)}")
    axes = check_axes(_split(args.axes))
    sweep = Sweep(SUITES[args.suite], tuple(dict.fromkeys(_split(args.scenarios))), tuple(axes),
                  check_levels(args.levels, axes), parse_seeds(args.seeds, args.suite), _duration(args.duration))  # fmt: skip
    if not sweep.scenarios:
        raise ValueError("--scenarios: give at least one of the suite's scenarios")
    policies = [p for text in (args.policy or [REFERENCE]) for p in _split(text)]
    return sweep, policies


def run(args: argparse.Namespace) -> int:
    sweep, policies = build(args)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    try:
        with output_folder(args.out) as out:  # removed again if nothing could run (an unknown policy, say)
            done = run_sweep(sweep, list(dict.fromkeys([REFERENCE, *policies])), ResultStore(out / RESULTS),
                             args.workers or default_workers(), None if args.no_reuse else COMMITTED,
                             full=lambda p: p in policies)  # fmt: skip
    except KeyboardInterrupt:
        print(f"interrupted: finished episodes are in {Path(args.out) / RESULTS}; re-run to resume", file=sys.stderr)
        return 130
    summary = summarize(sweep, done["records"], done["policies"], done["not_applicable"])
    write_outputs(summary, out)
    print(to_markdown(summary).split("\n## Levels")[0].rstrip())
    reused = f", re-used {done['reused']} of the committed sweeps" if done["reused"] else ""
    print(f"evaluated {done['evaluated']} episode(s){reused}; wrote {', '.join(str(out / f) for f in OUTPUTS)}")
    return 0
