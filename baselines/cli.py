"""The ``robosync`` command: one subcommand per job module, each with ``add_parser`` and ``run``."""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "reference": "baselines.reference",
    "bench": "baselines.bench",
    "evaluate": "baselines.evaluate",
    "leaderboard": "baselines.leaderboard",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="robosync", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        mod = importlib.import_module(module)
        p = sub.add_parser(name, help=mod.__doc__.splitlines()[0], description=mod.__doc__)
        mod.add_parser(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (ValueError, TypeError) as exc:  # bad input: a clear message, not a traceback
        print(f"robosync {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
