"""``robosync evaluate --policy NAME|package.module:factory --scenario S --seed N [--json]``: one
episode of a policy, its metrics printed (``baselines.protocol.episodes`` defines them and runs it).
A policy that raises ends the command with one line naming it, the error and the policy's own
file:line (exit status 2; ``--debug`` shows the full traceback).

Loading a policy imports and runs its code: evaluate only code you trust.
"""

from __future__ import annotations

import argparse
import json

from baselines.protocol.episodes import METRICS, evaluate_episode
from baselines.protocol.policies import BUILTIN, PolicyFailed
from envs.robosync.scenario import PRESETS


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
    parser.add_argument("--policy", required=True, help=f"built-in name ({', '.join(BUILTIN)}) or "
                        "package.module:factory or a run folder of robosync train (imports and runs that code)")  # fmt: skip
    parser.add_argument("--scenario", required=True, help=f"a preset: {', '.join(PRESETS)}")
    parser.add_argument("--seed", type=int, default=0, help="episode seed, an integer >= 0 (default 0)")
    parser.add_argument("--duration", type=float, default=None, help="override the episode length [s]")
    parser.add_argument("--n-robots", type=int, default=None, help="number of robots (default: the scenario's)")
    parser.add_argument("--json", action="store_true", help="print the record as one JSON line")


def run(args: argparse.Namespace) -> int:
    overrides = {k: v for k, v in (("duration", args.duration), ("n_robots", args.n_robots)) if v is not None}
    record = evaluate_episode(args.policy, args.scenario, args.seed, **overrides)
    if args.json or not record["error"]:
        print(json.dumps(record) if args.json else format_record(record))
    if record["error"]:
        raise PolicyFailed(f"policy {args.policy} failed on {args.scenario} seed {args.seed}: {record['error']}")
    return 0
