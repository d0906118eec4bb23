"""Train a shared policy with stable-baselines3 on the batched envs, scored by the leaderboard on the dev seeds.

``--mode gains``: every robot of every env is a slot of one shared policy that schedules its own
reference controller's ``L``, ``rho1``, ``rho2`` and coupling-row scale every ``--decision-dt``
(``agents.schedule``; the zero action is the paper's controller); ``--space tuner`` gives it the tuner's
parameters instead (observer pole, bandwidth, damping, coupling scale: ``agents.space``), around
``--base-gains``, rate-limited by ``--max-step``, optionally under the torque guard (``--guard``), and
``--reward log`` rewards each period with the log of its cost. ``--mode residual``: the shared policy
adds a bounded torque (``--residual-limit``) to the reference controller's every ``--decision-dt``
(``agents.residual``; the zero action is the paper's controller). ``--mode torque``: the shared
policy commands the robot's joint torques from position-only features (``agents.learned``);
``--teacher pd`` first clones a teacher's torques (behaviour cloning with DAgger, ``baselines.imitate``)
and scores the clone before RL (timestep 0 of the curve). The
training envs are a mixture of suite v0 scenarios (``--scenarios``), ``--num-envs`` batched envs each,
on episodes of the ``train`` seed split (:func:`training_seeds`: a block of it chosen by ``--seed``), never
a dev or test seed.

What makes it learn (see the README's "Learning"): the policy starts at the reference (zero-mean
output, small ``--log-std-init``), observations and rewards are normalized (``VecNormalize``, saved
with the model), and rewards count from ``t_on + --reward-start`` s, where the leaderboard's window
starts.

Every ``--eval-every`` timesteps the leaderboard's own evaluation code scores the policy on the
dev seeds (``--eval-seeds``) of ``--eval-scenarios``; the best checkpoint so far is kept in
``best/``. Writes to ``--out`` (default ``runs/{mode}__{algo}__{seed}__{YYYYmmdd-HHMMSS}``):
``args.json``, ``metadata.json`` (command, versions, seed, the train and dev seeds used, wall time), ``model.zip`` +
``vecnormalize.pkl`` (also every ``--save-every`` timesteps and on Ctrl-C), ``best/``, ``eval.csv``,
``curve.png`` (dev score vs env steps, with the reference = 1 and ``tuned``) and TensorBoard logs in
``tb/`` (``charts/``, ``losses/``, ``eval/``). An ``--out`` that is a file or a non-empty folder is
refused before any work; ``--overwrite`` replaces a previous run there. Enter a run on the leaderboard with
``ROBOSYNC_MODEL=<out>/best robosync leaderboard --policy agents.learned:make``.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import inspect
import json
import math
import platform
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from baselines.protocol.outputs import (
    check_run_folder,
    ctrl_c_held,
    empty_run_folder,
    output_folder,
    save_png,
    write_atomic,
)
from envs.robosync.world import SYNC_ERRORS

MODES = ("gains", "torque", "residual")
SPACES = ("paper", "tuner")
ALGOS = ("ppo", "sac")
BACKENDS = ("sb3", "rllib")


@dataclass
class Args:
    mode: str = "gains"
    """gains (the policy schedules the reference controller's gains) or torque (joint torques)"""
    algo: str = "ppo"
    """ppo or sac"""
    scenarios: str = "all"
    """training mixture: comma-separated suite v1 presets (all of one joint count: a model is trained for
    one), or all (suite v0's; torque mode: its 4-robot ones)"""
    num_envs: int = 8
    """batched envs per training scenario"""
    total_timesteps: int = 200_000
    """slot decisions to train for (one robot, one decision period or control step)"""
    seed: int = 0
    """seed of the learner; it also picks the training episodes' block of train seeds (10000 + seed x
    scenarios x num_envs onwards), so a run never sees a dev or test seed"""
    decision_dt: float = 0.05
    """gains and residual modes: seconds between decisions (the action is held in between)"""
    residual_limit: float = 1.0
    """residual mode: the largest residual torque per joint [N m] (an action of +-1)"""
    gain_range: float = 4.0
    """gains mode: an action of +-1 multiplies or divides a gain by this"""
    base_gains: str = ""
    """gains mode: a gains.json (robosync tune) to schedule around instead of the paper's gains"""
    space: str = "paper"
    """gains mode: paper (each gain = base x gain-range^a) or tuner (the tuner's observer pole, bandwidth,
    damping and coupling scale in a log box holding every tuned set, zero action = the base gains,
    rate-limited; agents.space)"""
    max_step: float = 0.25
    """gains mode, --space tuner: the largest change of an action in force per decision"""
    guard: bool = False
    """gains mode, --space tuner: under adaptive's torque-limit guard (each robot's bandwidth scaled down
    where its feedback would ask for more than 10x the torque limit: the switch-on transient)"""
    reward: str = "squared"
    """gains mode: squared (the step rewards' sum) or log (per period, log10 of 1 rad^2 over the mean cost:
    relative, as a geometric-mean score counts, so --scale-rewards does not apply; 0 at 1 rad off, so a
    diverged env loses what it would have earned, and --failure-cost comes on top, per second left)"""
    duration: float = 0.0
    """training episode length [s] (0: the scenario's own; evaluation always uses the scenario's)"""
    n_robots: int = 0
    """robots per training env (0: each scenario's own)"""
    reward_start: float = 1.0
    """rewards count from t_on + this [s] (the leaderboard's window starts 1 s after t_on)"""
    w_u: float = 0.0
    """weight of the torque term in the training reward (the leaderboard's J has none; with 0.01 it
    outweighed the errors once rewards were scaled, and the policy lowered the gains under noise)"""
    failure_cost: float = 1.0
    """a diverging env pays this [rad^2] per second it had left (else diverging saves negative reward)"""
    sync_error: str = "pairs"
    """the synchronization error of the reward: pairs (every other robot, what the score's e_sync
    measures) or coupling (the coupled neighbours, the envs' default; the committed models' runs)"""
    log_std_init: float = -1.0
    """initial log std of the Gaussian policy (exp(-1) = 0.37: gains explored within x/1.7 of the reference)"""
    learning_rate: float = 1e-3
    """optimizer step size"""
    teacher: str = ""
    """torque mode: a built-in policy to clone before RL (behaviour cloning with DAgger, baselines.imitate; e.g. pd)"""
    bc_rounds: int = 4
    """behaviour cloning: DAgger rounds (round 0: the teacher drives; then the student, the teacher labels)"""
    bc_steps: int = 3000
    """behaviour cloning: control steps of every training env per round"""
    bc_epochs: int = 10
    """behaviour cloning: passes over the data gathered so far, per round"""
    bc_learning_rate: float = 1e-3
    """behaviour cloning: Adam's step size for the fit to the teacher's torques (RL's is --learning-rate)"""
    torque_features: int = 2
    """torque mode: the feature set (agents.learned.TorqueView; 1: that of the first committed model)"""
    zero_init: bool = False
    """PPO: zero the last layer of the policy's mean, so training starts from the zero action exactly (residual
    mode: the reference controller; the layer still learns, as the hidden layers below it are not zero)"""
    sde: bool = False
    """PPO: state-dependent exploration (gSDE), its noise drawn once per rollout: gains explored as a
    steady offset instead of a per-decision jitter"""
    gamma: float = 0.9
    """discount per decision (gains: 0.9 = a horizon of about 10 decisions, 0.5 s)"""
    scale_rewards: bool = True
    """weigh each scenario's rewards by 1 / (the reference's dev J)^2, so that every scenario counts as in the score"""
    n_steps: int = 64
    """PPO: steps per slot per rollout"""
    batch_size: int = 1024
    """minibatch size"""
    normalize: bool = True
    """normalize observations and rewards (VecNormalize, saved with the model)"""
    eval_every: int = 100_000
    """timesteps between dev-seed evaluations (0: only at the end)"""
    eval_seeds: str = "dev"
    """dev seeds of the evaluations (dev, or a list within 0-4; test seeds are refused)"""
    eval_scenarios: str = "all"
    """scenarios of the evaluations (comma-separated, or all: suite v0's; of the training scenarios' joint count)"""
    save_every: int = 50_000
    """checkpoint period [timesteps]"""
    out: str = ""
    """run folder (default runs/{mode}__{algo}__{seed}__{YYYYmmdd-HHMMSS})"""
    overwrite: bool = False
    """replace the run in --out if it holds one (without it, a non-empty --out is refused at once)"""
    backend: str = "sb3"
    """sb3 (stable-baselines3, one process) or rllib (RLlib multi-agent PPO on Ray, gains mode; the [ray] extra)"""
    num_env_runners: int = 1
    """rllib: Ray actors that sample (each takes a CPU; 0: the driver samples)"""
    envs_per_runner: int = 8
    """rllib: envs each runner steps (training scenarios spread over all runners' envs)"""
    address: str = ""
    """rllib: the Ray cluster (auto, host:port; empty: RAY_ADDRESS, else a new local Ray)"""


def field_docs(cls) -> dict[str, str]:
    """The string literal under each annotated field of a dataclass: its docstring."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    return {
        a.target.id: b.value.value
        for a, b in zip(body, body[1:])
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
    }


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


def add_parser(p) -> None:
    docs = field_docs(Args)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        kind = _bool if isinstance(f.default, bool) else type(f.default)
        alone = {"nargs": "?", "const": True} if kind is _bool else {}  # --overwrite alone means true
        help_ = f"{docs.get(f.name, '')} (default {f.default!r})"
        p.add_argument(flag, type=kind, default=f.default, help=help_, **alone)


# --- checks ----------------------------------------------------------------------------------
TRAIN_SUITE = "v1"
"""the suite whose scenarios a run may name (``all`` is suite v0's eight)"""


def suite_scenario(name: str):
    """A training or dev scenario by name (``TRAIN_SUITE``; v1 holds v0's eight unchanged)."""
    from envs.robosync.suites import SUITES

    return SUITES[TRAIN_SUITE].scenario(name)


def _names(text: str, what: str, torque: bool = False) -> list[str]:
    from envs.robosync.suites import SUITES

    v0 = SUITES["v0"]
    names = list(SUITES[TRAIN_SUITE].names)
    if text == "all":
        chosen = [n for n in v0.names if not (torque and v0.scenario(n).n_robots != 4)]
    else:
        chosen = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [n for n in chosen if n not in names]
    if unknown or not chosen:
        raise ValueError(f"{what} must be all or a comma-separated list of {', '.join(names)}; got {text!r}")
    return chosen


def training_seeds(seed: int, n_parts: int, num_envs: int) -> list[range]:
    """The train seeds the envs of each training scenario first reset with: a block of ``n_parts *
    num_envs`` consecutive seeds of ``SEED_SETS["train"]``, the ``seed``-th such block, ``num_envs`` per
    scenario in order (env ``e`` of scenario ``k``: ``train[(seed * n_parts + k) * num_envs + e]``).
    Later episodes of an env go on with that env's generator. ValueError where the block runs past
    the split.

    >>> training_seeds(1, 2, 3)
    [range(10006, 10009), range(10009, 10012)]
    """
    from baselines.protocol.episodes import SEED_SETS

    pool, block = SEED_SETS["train"], n_parts * num_envs
    if seed < 0 or (seed + 1) * block > len(pool):
        raise ValueError(
            f"--seed {seed}: a run of {n_parts} scenario(s) x {num_envs} envs trains on the seed-th block of "
            f"{block} train seeds ({pool[0]}-{pool[-1]}); --seed must be 0-{len(pool) // block - 1} here"
        )
    first = pool[seed * block]
    assert pool[seed * block + block - 1] == first + block - 1  # consecutive: env e of a part resets with first + e
    return [range(first + k * num_envs, first + (k + 1) * num_envs) for k in range(n_parts)]


def check(args: Args) -> dict:
    """Every argument checked before anything is built or written; returns the derived settings."""
    if args.mode not in MODES:
        raise ValueError(f"unknown --mode {args.mode!r}; valid: {', '.join(MODES)}")
    if args.algo not in ALGOS:
        raise ValueError(f"unknown --algo {args.algo!r}; valid: {', '.join(ALGOS)}")
    if args.backend not in BACKENDS:
        raise ValueError(f"unknown --backend {args.backend!r}; valid: {', '.join(BACKENDS)}")
    if args.backend == "rllib" and (args.mode, args.algo) != ("gains", "ppo"):
        raise ValueError(f"--backend rllib trains --mode gains --algo ppo; got --mode {args.mode} --algo {args.algo}")
    if args.num_env_runners < 0 or args.envs_per_runner < 1:
        raise ValueError(f"--num-env-runners must be >= 0 and --envs-per-runner >= 1, got {args.num_env_runners} "
                         f"and {args.envs_per_runner}")  # fmt: skip
    if args.space not in SPACES:
        raise ValueError(f"unknown --space {args.space!r}; valid: {', '.join(SPACES)}")
    from agents.schedule import REWARDS

    if args.reward not in REWARDS:
        raise ValueError(f"unknown --reward {args.reward!r}; valid: {', '.join(REWARDS)}")
    if args.mode != "gains" and (args.space, args.reward) != ("paper", "squared"):
        raise ValueError(f"--space and --reward are gains-mode options; got --mode {args.mode}")
    if args.space == "tuner" and args.backend != "sb3":
        raise ValueError("--space tuner trains with --backend sb3")
    space_of(args)  # a bad --max-step or a base outside the box stops here
    if args.sync_error not in SYNC_ERRORS:
        raise ValueError(f"unknown --sync-error {args.sync_error!r}; valid: {', '.join(SYNC_ERRORS)}")
    for name in ("num_envs", "total_timesteps", "n_steps", "batch_size", "save_every", "bc_rounds", "bc_steps",
                 "bc_epochs"):  # fmt: skip
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not (math.isfinite(args.bc_learning_rate) and args.bc_learning_rate > 0):
        raise ValueError(f"--bc-learning-rate must be a number > 0, got {args.bc_learning_rate}")
    for name in ("eval_every", "n_robots", "duration"):
        if getattr(args, name) < 0:
            what = {"n_robots": ">= 1 (0: each scenario's own)"}.get(name, ">= 0 (0: the default)")
            raise ValueError(f"--{name.replace('_', '-')} must be {what}, got {getattr(args, name)}")
    if args.teacher:
        from baselines.protocol.policies import BUILTIN, is_privileged

        if args.mode != "torque" or not args.normalize or args.algo != "ppo":
            raise ValueError("--teacher clones a torque policy before PPO: give --mode torque --algo ppo --normalize")
        if args.teacher not in BUILTIN or is_privileged(args.teacher):
            blind = [n for n in BUILTIN if not is_privileged(n)]
            raise ValueError(f"--teacher must be a built-in policy that is not privileged ({', '.join(blind)}), "
                             f"got {args.teacher!r}")  # fmt: skip
    if args.torque_features not in (1, 2):
        raise ValueError(f"--torque-features must be 1 or 2, got {args.torque_features}")
    from baselines.protocol.episodes import check_split, parse_seeds

    train = _names(args.scenarios, "--scenarios", torque=args.mode == "torque")
    evals = _names(args.eval_scenarios, "--eval-scenarios", torque=args.mode == "torque")
    joints = {name: suite_scenario(name).n_joints for name in [*train, *evals]}
    if len(set(joints.values())) > 1:
        raise ValueError("a model is trained for one joint count (its observation's size depends on it): "
                         f"--scenarios and --eval-scenarios mix arms of {sorted(set(joints.values()))} joints "
                         f"({', '.join(f'{k}: {v}' for k, v in joints.items())})")  # fmt: skip
    # rllib: the envs of all runners, spread over the scenarios (env k plays scenario k mod n)
    per_part = (
        args.num_envs
        if args.backend == "sb3"
        else -(-max(args.num_env_runners, 1) * args.envs_per_runner // len(train))
    )
    return {"train": train, "eval": evals, "n_joints": joints[train[0]], "seeds": check_split(parse_seeds(args.eval_seeds), "dev", "--eval-seeds"),
            "train_seeds": training_seeds(args.seed, len(train), per_part)}  # fmt: skip


# --- environments ----------------------------------------------------------------------------
def _overrides(args: Args, name: str) -> dict:

    over = {}
    if args.n_robots:
        over["n_robots"] = args.n_robots
    if args.duration:
        sc = suite_scenario(name)
        over["duration"] = max(args.duration, sc.t_on + args.reward_start + 2 * args.decision_dt)
    return over


def base_of(args: Args) -> dict | None:
    """The gain set a gains policy is scheduled around (None: the paper's)."""
    if not args.base_gains:
        return None
    from agents.tuned import read_gains

    return read_gains(args.base_gains)


def space_of(args: Args):
    """The tuner space of ``--space tuner`` (``agents.space.TunerSpace`` around the base gains, the
    paper's without ``--base-gains``), else None."""
    if args.space != "tuner":
        return None
    from agents.schedule import DEFAULT_GAINS
    from agents.space import TunerSpace

    paper = {"L": DEFAULT_GAINS[0], "kappa": [60.0, 1200.0, 8000.0], "rho": DEFAULT_GAINS[1:3].tolist(), "K_scale": 1.0}
    return TunerSpace.from_gains(base_of(args) or paper, max_step=args.max_step, guard=args.guard)


def gains_kwargs(args: Args) -> dict:
    """The gains env's schedule: around the base gains (paper space) or the tuner space."""
    space = space_of(args)
    if space is None:
        return {"gain_range": args.gain_range, "base": base_of(args), "reward": args.reward}
    return {"space": space, "reward": args.reward}


def saved_args(args: Args) -> str:
    """``args.json``: the arguments, and the base gain set's values (so a model loads without the file);
    with ``--space tuner``, ``space`` is the space itself (``agents.space.TunerSpace.to_json``)."""
    space = space_of(args)
    extra = {"base": base_of(args)} if space is None else {"base": None, "space": space.to_json()}
    extra["n_joints"] = suite_scenario(_names(args.scenarios, "--scenarios", args.mode == "torque")[0]).n_joints
    return json.dumps({**dataclasses.asdict(args), **extra}, indent=2)


def make_vec_env(args: Args, names: list[str], reward_scales=None):
    """The training VecEnv: a mixture of the scenarios, ``num_envs`` batched envs each, one slot per robot,
    on the train seeds of :func:`training_seeds` (also after ``seed(args.seed)``, which SB3 calls)."""
    from baselines.sb3 import MixtureVecEnv, robot_vec_env

    def part_seeds(seed: int) -> list[int]:
        return [seeds[0] for seeds in training_seeds(seed, len(names), args.num_envs)]

    first = part_seeds(args.seed)
    parts = []
    for k, name in enumerate(names):
        sc = suite_scenario(name)
        kw = dict(scenario=sc, reward_start=args.reward_start, failure_cost=args.failure_cost, w_u=args.w_u,
                  sync_error=args.sync_error, **_overrides(args, name))  # fmt: skip
        if args.mode == "gains":
            env = robot_vec_env("RoboSyncGains-v0", args.num_envs, seed=first[k], decision_dt=args.decision_dt,
                                **gains_kwargs(args), **kw)  # fmt: skip
        elif args.mode == "residual":
            env = robot_vec_env("RoboSyncResidual-v0", args.num_envs, seed=first[k], decision_dt=args.decision_dt,
                                residual_limit=args.residual_limit, **kw)  # fmt: skip
        else:
            env = robot_vec_env("RoboSync-v0", args.num_envs, seed=first[k], torque_features=args.torque_features, **kw)
        parts.append(env)
    return MixtureVecEnv(parts, reward_scales, part_seeds)


# --- evaluation ------------------------------------------------------------------------------
class DevScore:
    """The leaderboard's score of a policy factory on the dev seeds (``baselines.protocol.scoring``'s ``J_rel``
    and geometric mean on ``baselines.protocol.episodes.run_policy``'s records: the leaderboard's path, the
    reference as batched worlds)."""

    def __init__(self, scenarios: list[str], seeds, progress: bool = True, also=()):
        from baselines.protocol.policies import load_policy

        self.scenarios, self.seeds = scenarios, tuple(seeds)
        self.reference = self._J(load_policy("reference"), "reference", progress, [*scenarios, *also])

    def _J(self, factory, spec: str, progress: bool = False, scenarios=None) -> dict:
        """Per scenario: the J of each dev seed."""
        from tqdm import tqdm

        from baselines.protocol.episodes import check_scenario, run_policy

        out = {}
        for s in tqdm(list(dict.fromkeys(scenarios or self.scenarios)), desc=f"dev scenarios ({spec})",
                      unit="scenario", disable=not progress, leave=False):  # fmt: skip
            out[s] = [r["J"] for r in run_policy(spec, factory, s, check_scenario(s, {}), self.seeds, {})]
        return out

    def __call__(self, factory, spec: str = "learned") -> tuple[float, dict]:
        from baselines.protocol.scoring import J_rel, geometric_mean

        J = self._J(factory, spec)
        rel = {s: J_rel(J[s], self.reference[s]) for s in self.scenarios}
        return geometric_mean(rel.values()), rel


def fixed_gains(gains: dict):
    """A policy factory: the reference controller with one fixed gain set (``agents.tuned.controller``)."""
    from agents.tuned import controller

    def make(env):
        return controller(env, gains)

    make.batched = True
    return make


def tuned_dev_score(scenarios, seeds) -> float | None:
    """The committed ``tuned`` gain set's score, if its file records one on exactly these dev
    ``scenarios`` (any order) and ``seeds``: only then is it comparable with a run's curve."""
    from agents.tuned import SUITE_GAINS as path

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    same = sorted(data.get("scenarios", [])) == sorted(scenarios) and list(data.get("seeds", [])) == list(seeds)
    return float(data["score"]) if same and isinstance(data.get("score"), (int, float)) else None


def plot_curve(rows: list[dict], path: Path, title: str, tuned: float | None = None, lines: dict | None = None) -> None:
    """The dev score over training; ``tuned``: the committed tuned set's score on the same scenarios and
    seeds, drawn as a line (None: not comparable, not drawn); ``lines``: other policies' scores on them
    (name -> score), drawn as lines too."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=110)
    x = [r["timesteps"] for r in rows]
    ax.plot(x, [r["dev_score"] for r in rows], "o-", label="learned (dev seeds)")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="reference = 1")
    if tuned is not None:
        ax.axhline(tuned, color="tab:green", ls=":", lw=1.5, label=f"tuned ({tuned:.3g}, dev)")
    for (name, value), color in zip((lines or {}).items(), ("tab:purple", "tab:brown", "tab:gray")):
        ax.axhline(value, color=color, ls="-.", lw=1.2, label=f"{name} ({value:.3g}, dev)")
    ax.set_yscale("log")
    ax.set_xlabel("slot decisions (env steps x robots)")
    ax.set_ylabel("score (geo. mean J / J_ref)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_png(fig, path)


def gains_figure(run: Path, path: Path, scenarios=None, seed: int = 0) -> dict:
    """What the learned gains policy does: its gains over one dev episode of each scenario (default: every
    suite v0 scenario; the mean over the robots), against the paper's gains and the zero action's;
    returns the mean gains per scenario after the switch-on."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.learned import load
    from agents.schedule import DEFAULT_GAINS, GAIN_NAMES
    from baselines.protocol.policies import env_for
    from envs import robosync_v0
    from envs.robosync.suites import SUITES

    factory = load(run)
    scenarios = list(SUITES["v0"].names) if scenarios is None else list(scenarios)
    fig, axes = plt.subplots(len(GAIN_NAMES), 1, figsize=(7.5, 8.0), dpi=100, sharex=True)
    colors = plt.get_cmap("tab10").colors
    summary, zero = {}, None
    for k_s, scenario in enumerate(scenarios):
        env = robosync_v0.parallel_env(scenario)
        policy = factory(env_for(factory, env))
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        zero = policy.gains[0].copy() if zero is None else zero
        times, gains = [], []
        while env.agents:
            decision = policy.steps % policy.steps_per_decision == 0
            action = policy.act(obs)
            if decision:
                times.append(env.task.sim.t)
                gains.append(policy.gains.copy())
            obs, *_ = env.step(action)
        g = np.array(gains)  # (decisions, l, 4)
        on = np.array(times) >= env.scenario.t_on
        summary[scenario] = dict(zip(GAIN_NAMES, g[on].mean(axis=(0, 1)).round(3).tolist()))
        for k, ax in enumerate(axes):
            ax.plot(times, g[:, :, k].mean(axis=1), color=colors[k_s % len(colors)], lw=1.1, label=scenario)
    for k, ax in enumerate(axes):
        ax.axhline(DEFAULT_GAINS[k], color="k", ls="--", lw=1, label="paper" if k == 0 else None)
        ax.axhline(zero[k], color="0.5", ls=":", lw=1.2, label="zero action" if k == 0 else None)
        ax.set_ylabel(GAIN_NAMES[k])
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, 1.45))
    axes[-1].set_xlabel(f"t [s] (dev seed {seed}; mean over the robots)")
    fig.suptitle("learned gains over one episode of each scenario", fontsize=10, y=0.995)
    fig.tight_layout()
    save_png(fig, path)
    return summary


# --- the run ---------------------------------------------------------------------------------
def seeds_used(plan: dict) -> dict:
    """What ``metadata.json`` records of the seeds: the train seeds the training envs first reset with
    (their range, and per scenario) and the dev seeds of the evaluations."""
    per = {name: [r[0], r[-1]] for name, r in zip(plan["train"], plan["train_seeds"])}
    return {"train": [plan["train_seeds"][0][0], plan["train_seeds"][-1][-1]], "train_per_scenario": per,
            "dev": list(plan["seeds"])}  # fmt: skip


def metadata(args: Args, wall_s: float, timesteps: int) -> dict:
    import importlib.metadata as md

    versions = {}
    for pkg in ("robosync", "numpy", "numba", "gymnasium", "pettingzoo", "stable-baselines3", "torch", "ray"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    return {"command": "robosync " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("robosync") else " ".join(sys.argv),
            "args": dataclasses.asdict(args), "versions": versions, "python": platform.python_version(),
            "seed": args.seed, "wall_s": round(wall_s, 1), "timesteps": int(timesteps)}  # fmt: skip


def train(args: Args) -> Path:
    """Train, evaluate and save (module docstring); arguments are checked and the envs built before the
    run folder is created."""
    plan = check(args)
    replace = args.out and check_run_folder(args.out, args.overwrite)  # before any work: nothing is lost yet
    if args.backend == "rllib":
        from baselines.distributed import require_ray

        require_ray()  # without the [ray] extra the CLI names it, before anything is built
        venv = None
    else:
        import stable_baselines3  # noqa: F401  (without the [rl] extra the CLI names it, before anything is built)

        venv = make_vec_env(args, plan["train"])  # a bad scenario or override stops here, before the reference runs
    print("scoring the reference on the dev seeds (once per run) ...", flush=True)
    scorer = DevScore(plan["eval"], plan["seeds"], also=plan["train"])
    scales = [1.0] * len(plan["train"])
    if args.scale_rewards and args.reward == "squared":  # a log reward is relative already
        from baselines.protocol.scoring import mean

        scales = [1.0 / max(mean(scorer.reference[s]), 1e-6) ** 2 for s in plan["train"]]
    name = f"{args.mode}__{args.algo}__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    if args.backend == "rllib":
        name = f"{args.mode}__rllib-{args.algo}__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    if replace:
        empty_run_folder(args.out)
    with output_folder(args.out or f"runs/{name}") as out:
        write_atomic(out / "args.json", saved_args(args))
        if venv is None:
            from baselines.rllib import learn

            return learn(args, plan, scorer, scales, out)
        venv.reward_scales = scales
        return _learn(args, plan, venv, scorer, out)


def _save(model, venv, folder: Path, args: Args) -> None:
    """The model, its normalization and the args into ``folder``; a Ctrl-C waits until they are written."""
    folder.mkdir(parents=True, exist_ok=True)
    with ctrl_c_held():
        model.save(folder / "model.tmp.zip")  # then renamed: an interruption never leaves half a model
        (folder / "model.tmp.zip").replace(folder / "model.zip")
        if hasattr(venv, "save"):
            venv.save(str(folder / "vecnormalize.pkl.tmp"))
            (folder / "vecnormalize.pkl.tmp").replace(folder / "vecnormalize.pkl")
        write_atomic(folder / "args.json", saved_args(args))


def _learn(args: Args, plan: dict, venv, scorer: DevScore, out: Path) -> Path:
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize
    from tqdm import tqdm

    from agents.learned import load

    start = time.perf_counter()
    torch.set_num_threads(1)
    if args.normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=args.gamma)
    policy_kwargs = {"log_std_init": args.log_std_init, "net_arch": [64, 64]}
    if args.algo == "ppo":
        model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=4,
                    learning_rate=args.learning_rate, gamma=args.gamma, gae_lambda=0.95, ent_coef=0.0, clip_range=0.2,
                    use_sde=args.sde, sde_sample_freq=-1, policy_kwargs=policy_kwargs, seed=args.seed, device="cpu",
                    verbose=0)  # fmt: skip
    else:
        model = SAC("MlpPolicy", venv, learning_rate=args.learning_rate, batch_size=args.batch_size, gamma=args.gamma,
                    learning_starts=min(5000, args.total_timesteps), policy_kwargs={"log_std_init": args.log_std_init},
                    seed=args.seed, device="cpu", verbose=0)  # fmt: skip
    if args.zero_init and args.algo == "ppo":
        with torch.no_grad():
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
    model.set_logger(configure(str(out / "tb"), ["tensorboard"]))
    cloned = []
    if args.teacher:
        from baselines.imitate import clone

        cloned = clone(model, venv, args.teacher, args.bc_rounds, args.bc_steps, args.bc_epochs, args.seed, tqdm.write,
                       learning_rate=args.bc_learning_rate)  # fmt: skip
    rows: list[dict] = []
    best = {"score": math.inf}
    evals = open(out / "eval.csv", "w", newline="")
    writer = csv.DictWriter(evals, ["timesteps", "wall_s", "dev_score", *plan["eval"]])
    writer.writeheader()

    def evaluate(timesteps: int) -> None:
        _save(model, model.get_env(), out, args)
        score, rel = scorer(load(out), "learned")
        row = {"timesteps": timesteps, "wall_s": round(time.perf_counter() - start, 1), "dev_score": score, **rel}
        rows.append(row)
        writer.writerow(row)
        evals.flush()
        model.logger.record("eval/dev_score", score)
        for s, v in rel.items():
            model.logger.record(f"eval/J_rel_{s}", v)
        model.logger.dump(timesteps)
        if score < best["score"]:
            best["score"] = score
            _save(model, model.get_env(), out / "best", args)
        tqdm.write(f"[{timesteps} timesteps, {row['wall_s']:.0f} s] dev score {score:.3f} (best {best['score']:.3f})")

    class Callback(BaseCallback):
        def _on_training_start(self):
            self.bar = tqdm(total=args.total_timesteps, desc=f"train {args.mode} {args.algo}", unit="step",
                            mininterval=2.0)  # fmt: skip
            self.next_eval = args.eval_every or math.inf
            self.next_save = args.save_every

        def _on_rollout_start(self):
            for k, v in list(self.model.logger.name_to_value.items()):
                if k.startswith("train/") and "loss" in k:
                    self.model.logger.record("losses/" + k[6:], v)

        def _on_step(self):
            self.bar.update(self.training_env.num_envs)
            rewards = self.locals.get("rewards")
            if rewards is not None:
                self.model.logger.record_mean("charts/slot_reward", float(np.mean(rewards)))
            if self.num_timesteps >= self.next_save:
                _save(self.model, self.model.get_env(), out, args)
                self.next_save += args.save_every
            if self.num_timesteps >= self.next_eval:
                evaluate(self.num_timesteps)
                self.next_eval += args.eval_every
            return True

        def _on_training_end(self):
            self.bar.close()

    if args.teacher:
        evaluate(0)  # the cloned policy, before RL
    interrupted = False
    try:
        model.learn(args.total_timesteps, callback=Callback())
    except KeyboardInterrupt:
        interrupted = True
        tqdm.write("interrupted: saving the model learned so far")
    _save(model, model.get_env(), out, args)
    if not interrupted and (not rows or rows[-1]["timesteps"] != model.num_timesteps):
        evaluate(model.num_timesteps)
    evals.close()
    lines = {}
    if args.mode == "gains":  # the hand-written scheduler on the same dev scenarios and seeds
        from baselines.protocol.policies import load_policy

        lines["adaptive"] = scorer(load_policy("adaptive"), "adaptive")[0]
        if base_of(args) is not None:  # where the policy started: its zero action, as fixed gains
            lines["base gains"] = scorer(fixed_gains(base_of(args)), "base gains")[0]
    if rows:
        plot_curve(rows, out / "curve.png", f"{args.mode} {args.algo}, seed {args.seed}: {', '.join(plan['train'])}",
                   tuned_dev_score(plan["eval"], plan["seeds"]), lines)  # fmt: skip
    if args.mode == "gains" and (out / "best" / "model.zip").is_file():
        gains_figure(out / "best", out / "gains.png", plan["eval"])
    wall = time.perf_counter() - start
    write_atomic(out / "metadata.json", json.dumps({**metadata(args, wall, model.num_timesteps),
                                                     "seeds": seeds_used(plan), "best_dev_score": best["score"],
                                                     "dev_lines": lines, "behaviour_cloning": cloned,
                                                     "interrupted": interrupted}, indent=2))  # fmt: skip
    print(f"wrote {out}: best dev score {best['score']:.3f} in {wall:.0f} s ({model.num_timesteps} timesteps)")
    return out


def run(ns) -> int:
    args = Args(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(Args)})
    train(args)
    return 0
