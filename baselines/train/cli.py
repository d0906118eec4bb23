"""``robosync train``'s command line and its run: the arguments checked, the backend's envs built and the
reference scored before the run folder is created, then the backend trains into it."""

from __future__ import annotations

import dataclasses
import importlib
import time
from pathlib import Path

from baselines.distributed import require_ray
from baselines.protocol.outputs import check_run_folder, empty_run_folder, output_folder, write_atomic
from baselines.train.config import TRAIN_SUITE, Args, check, field_docs
from baselines.train.dev import DevScore, reward_scales
from baselines.train.runfolder import saved_args

BACKEND_MODULES = {"sb3": "baselines.train.sb3", "rllib": "baselines.train.rllib"}
"""the module of each ``--backend``: imported by name when that backend runs, as the SB3 one imports the
[rl] extra at once (and needs it), so that the checks, ``--help`` and the RLlib backend run without it"""


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


def add_parser(p) -> None:
    """One option per field of :class:`Args`, its docstring as the help."""
    docs = field_docs(Args)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        kind = _bool if isinstance(f.default, bool) else type(f.default)
        alone = {"nargs": "?", "const": True} if kind is _bool else {}  # --overwrite alone means true
        help_ = f"{docs.get(f.name, '')} (default {f.default!r})"
        p.add_argument(flag, type=kind, default=f.default, help=help_, **alone)


def load_backend(name: str):
    """The module of ``--backend name``, its extra looked up first (an ImportError naming it, which the CLI
    turns into the install line), also where the module was imported before."""
    if name == "rllib":
        require_ray()
    else:
        import stable_baselines3  # noqa: F401 - the [rl] extra; optional, so looked up only here

    return importlib.import_module(BACKEND_MODULES[name])


def run_name(args: Args) -> str:
    """The default run folder's name: ``{mode}__{algo}__{seed}__{YYYYmmdd-HHMMSS}`` (RLlib: ``rllib-{algo}``)."""
    algo = f"rllib-{args.algo}" if args.backend == "rllib" else args.algo
    return f"{args.mode}__{algo}__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"


def train(args: Args) -> Path:
    """Train, evaluate and save (``baselines.train``'s docstring); arguments are checked and the envs built
    before the run folder is created."""
    plan = check(args)
    replace = args.out and check_run_folder(args.out, args.overwrite)  # before any work: nothing is lost yet
    print(f"dev evaluations on {', '.join(plan['eval'])} ({plan['eval_why']})", flush=True)
    backend = load_backend(args.backend)  # a missing extra is named here
    prepared = backend.prepare(args, plan)  # a bad scenario or override stops here, before the reference runs
    print("scoring the reference on the dev seeds (once per run) ...", flush=True)
    suite = None if args.suite == TRAIN_SUITE else args.suite  # v1: the presets, as before --suite
    scorer = DevScore(plan["eval"], plan["seeds"], also=plan["train"], suite=suite)
    squared = args.scale_rewards and args.reward == "squared"  # a log reward is relative already
    scales = reward_scales(scorer.reference, plan["train"], squared)
    if replace:
        empty_run_folder(args.out)
    with output_folder(args.out or f"runs/{run_name(args)}") as out:
        write_atomic(out / "args.json", saved_args(args))
        return backend.learn(args, plan, prepared, scorer, scales, out)


def run(ns) -> int:
    args = Args(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(Args)})
    train(args)
    return 0
