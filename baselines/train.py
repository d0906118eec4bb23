"""Train a gain-scheduling policy with stable-baselines3 on RoboSyncGains-v0, then compare it with
the paper's fixed gains on the dev seeds.

The policy chooses the reference controller's L, rho1, rho2 and coupling scale every
``--decision-dt`` seconds (the zero action is the paper's controller). Writes to ``--out``
(default ``runs/{scenario}__{algo}__{seed}__{time}``): ``args.json``, ``model.zip`` (also saved
every ``--save-every`` steps and on Ctrl-C, so an interrupted run keeps what it learned),
``progress.csv`` (episode returns) and ``eval.json``. Enter the result on the leaderboard with
``ROBOSYNC_MODEL=<out> robosync leaderboard --policy agents.learned:make``.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import inspect
import json
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from baselines.outputs import output_folder, write_atomic


@dataclass
class Args:
    scenario: str = "heterogeneous"
    """training scenario (a suite v0 preset)"""
    algo: str = "ppo"
    """ppo or sac"""
    timesteps: int = 20_000
    """decisions to train for (each is decision_dt of simulated time)"""
    seed: int = 0
    """seed of the learner and of the training episodes"""
    n_robots: int = 0
    """robots per episode (0: the scenario's own)"""
    decision_dt: float = 0.05
    """seconds between gain decisions"""
    gain_range: float = 4.0
    """an action of +-1 multiplies or divides a gain by this"""
    duration: float = 4.0
    """training episode length [s] (evaluation uses the scenario's own)"""
    save_every: int = 5_000
    """checkpoint period [decisions]"""
    eval_seeds: str = "0,1,2,3,4"
    """dev seeds for the final comparison"""
    out: str = ""
    """run folder (default runs/{scenario}__{algo}__{seed}__{time})"""


def field_docs(cls) -> dict[str, str]:
    """The string literal under each annotated field of a dataclass: its docstring."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    return {
        a.target.id: b.value.value
        for a, b in zip(body, body[1:])
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
    }


def add_parser(p) -> None:
    docs = field_docs(Args)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        p.add_argument(
            flag, type=type(f.default), default=f.default, help=f"{docs.get(f.name, '')} (default {f.default!r})"
        )


def _make_env(args: Args, **overrides):
    """The training env of ``args`` (``overrides``: Scenario fields such as ``duration``)."""
    from agents.gains import RoboSyncGainsEnv

    if args.n_robots:
        overrides["n_robots"] = args.n_robots
    return RoboSyncGainsEnv(args.scenario, decision_dt=args.decision_dt, gain_range=args.gain_range, **overrides)


def _evaluate(args: Args, model, seeds: list[int]) -> dict:
    """Mean return per seed of the learned policy and of the zero action (the paper's gains)."""
    out = {}
    for name in ("learned", "paper_gains"):
        returns = []
        for seed in seeds:
            env = _make_env(args)
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                action = model.predict(obs, deterministic=True)[0] if name == "learned" else np.zeros(4)
                obs, r, term, trunc, _ = env.step(action)
                total += r
                done = term or trunc
            returns.append(total)
        out[name] = {"returns": returns, "mean_return": float(np.mean(returns))}
    return out


def _eval_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0:
        raise ValueError(f"--eval-seeds must be comma-separated integers >= 0 (e.g. 0,1,2), got {text!r}")
    return seeds


def train(args: Args) -> Path:
    """Train, save and compare (see the module docstring); every argument is checked, and the
    training env built, before the run folder is created."""
    if args.algo not in ("ppo", "sac"):
        raise ValueError(f"unknown --algo {args.algo!r}; valid: ppo, sac")
    if args.timesteps < 1 or args.save_every < 1:
        raise ValueError("--timesteps and --save-every must be >= 1")
    if args.n_robots < 0:
        raise ValueError(f"--n-robots must be >= 1 (or 0 for the scenario's own), got {args.n_robots}")
    seeds = _eval_seeds(args.eval_seeds)
    env = _make_env(args, duration=args.duration)  # a bad scenario, duration or n_robots stops here
    import stable_baselines3  # noqa: F401  (without the [rl] extra the CLI says which to install)

    with output_folder(args.out or f"runs/{args.scenario}__{args.algo}__{args.seed}__{int(time.time())}") as out:
        write_atomic(out / "args.json", json.dumps(dataclasses.asdict(args), indent=2))
        return _learn(args, env, seeds, out)


def _learn(args: Args, env, seeds: list[int], out: Path) -> Path:
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from tqdm import tqdm

    env = Monitor(env)
    env.reset(seed=args.seed)
    if args.algo == "ppo":
        model = PPO("MlpPolicy", env, n_steps=min(512, max(64, args.timesteps)), batch_size=64, seed=args.seed,
                    device="cpu", verbose=0)  # fmt: skip
    else:
        model = SAC(
            "MlpPolicy", env, seed=args.seed, device="cpu", verbose=0, learning_starts=min(1000, args.timesteps)
        )

    class Progress(BaseCallback):
        def _on_training_start(self):
            self.bar = tqdm(total=args.timesteps, desc=f"train {args.algo}", unit="decision")
            self.log = open(out / "progress.csv", "w", newline="")  # closed in _on_training_end
            self.writer = csv.writer(self.log)
            self.writer.writerow(["timesteps", "episode_return", "episode_length"])

        def _on_step(self):
            self.bar.update(1)
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    self.writer.writerow([self.num_timesteps, info["episode"]["r"], info["episode"]["l"]])
                    self.log.flush()
            if self.num_timesteps % args.save_every == 0:
                self.model.save(out / "model.zip")
            return True

        def _on_training_end(self):
            self.bar.close()
            self.log.close()

    try:
        model.learn(args.timesteps, callback=Progress())
    except KeyboardInterrupt:
        print("interrupted: saving the model learned so far")
    model.save(out / "model.zip")
    result = _evaluate(args, model, seeds)
    write_atomic(out / "eval.json", json.dumps(result, indent=2))
    print(f"\nreturn on {args.scenario}, dev seeds {seeds} (higher is better):")
    for name, r in result.items():
        print(f"  {name:<12} {r['mean_return']:.5f}")
    print(f"wrote {out}/model.zip, eval.json, progress.csv")
    return out


def run(ns) -> int:
    args = Args(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(Args)})
    train(args)
    return 0
