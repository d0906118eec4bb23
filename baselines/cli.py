"""The ``robosync`` command: one subcommand per job module, each with ``add_parser`` and ``run``.

A subcommand's module is imported only when that subcommand runs, so ``robosync --help`` is fast
and one job's dependencies do not load for another.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from baselines.protocol.policies import PolicyFailed, debugging
from envs.robosync.kernel_cache import compile_notices

COMMANDS = {
    "reference": ("baselines.reference", "run the paper's experiment with the reference controller; figures + metrics"),
    "evaluate": ("baselines.evaluate", "score one policy on one scenario and seed"),
    "leaderboard": (
        "baselines.leaderboard",
        "score policies on a suite (v0 by default, --suite v1 or v2) against the reference controller",
    ),
    "train": (
        "baselines.train",
        "train a shared policy (gains, residual or torque mode; stable-baselines3 or RLlib), scored on dev seeds",
    ),
    "tune": (
        "baselines.tune",
        "tune the reference controller's gains with Optuna on train seeds, chosen on dev (extra [tune])",
    ),
    "adaptive": ("baselines.adaptive", "plot the gains the adaptive scheduler picks over an episode of each scenario"),
    "render": ("baselines.render", "write a GIF or MP4 of one episode: the arms, the target pose and the errors"),
    "bench": ("baselines.bench", "environment steps/s beside Gymnasium's Acrobot-v1, measured in the same run"),
    "delay": ("baselines.delay", "how a policy's J grows with the sensor delay: a table and a plot"),
    "identify": (
        "baselines.identify",
        "fit a 2-link arm's parameters to its logs; open-loop prediction errors and a parameter file a scenario takes",
    ),
    "robustness": (
        "baselines.robustness",
        "per axis (model mismatch, sensor noise, delay, torque noise ...): J over "
        "8 levels, a bounded score and the level where a policy breaks",
    ),
}


DEBUG_HELP = "on an error, show the full traceback instead of one line (also: ROBOSYNC_DEBUG=1)"


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (none when it is None)."""
    parser = argparse.ArgumentParser(
        prog="robosync", description="robosync: benchmark controllers that synchronize robot arms."
    )
    parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        if name == command:
            mod = importlib.import_module(module)
            p = sub.add_parser(name, help=help_, description=mod.__doc__,
                               formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
            mod.add_parser(p)
            p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
            p.set_defaults(_run=mod.run, _parser=p)
        else:
            sub.add_parser(name, help=help_, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if a in COMMANDS), None)
    args, extra = build_parser(command).parse_known_args(argv)
    if extra:  # a subcommand's mistake is answered with that subcommand's usage, not the top-level one
        args._parser.error(f"unrecognized arguments: {' '.join(extra)}")
    previous = os.environ.get("ROBOSYNC_DEBUG")
    if getattr(args, "debug", False):
        os.environ["ROBOSYNC_DEBUG"] = "1"  # spawned workers inherit it
    try:
        with compile_notices():  # the first kernel compile of the command says so, on stderr
            return int(args._run(args) or 0)
    except BrokenPipeError:  # `robosync ... | head`: the reader left; not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (ValueError, TypeError, OSError, ImportError, PolicyFailed) as exc:  # bad input: one line
        if debugging() or (isinstance(exc, ImportError) and exc.name not in (*RL_EXTRA, "ray")):
            raise
        print(f"robosync {args.command}: error: {_user_message(exc)}", file=sys.stderr)
        return 2
    finally:
        if previous is None:
            os.environ.pop("ROBOSYNC_DEBUG", None)
        else:
            os.environ["ROBOSYNC_DEBUG"] = previous


RL_EXTRA = ("stable_baselines3", "torch")
"""Import names of the optional dependencies that the ``[rl]`` extra installs."""


def _user_message(exc: Exception) -> str:
    if isinstance(exc, ImportError) and exc.name == "ray":  # baselines.distributed's message names the extra
        return str(exc)
    if isinstance(exc, ImportError):
        return (f"this needs {exc.name}, which is not installed; install the [rl] extra (CPU torch first): "
                "pip install torch==2.13.0 && pip install -e '.[rl]'")  # fmt: skip
    if isinstance(exc, PolicyFailed):
        return f"{exc}; --debug shows the traceback"
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.filename}: {exc.strerror or exc}; expected a path you can read or write"
    return str(exc)


if __name__ == "__main__":
    sys.exit(main())
