"""``robosync train``'s arguments, checked once, and what they derive: the training and dev scenarios, the
train seeds, the per-scenario overrides and the gains mode's schedule (base gains, tuner space)."""

from __future__ import annotations

import ast
import inspect
import json
import math
import textwrap
from dataclasses import dataclass, replace
from pathlib import Path

from agents.gainset import read_gains
from agents.schedule import DEFAULT_GAINS, REWARDS
from agents.space import TunerSpace
from baselines.protocol.episodes import DIVERGED_COST, SEED_SETS, SETTLE, check_split, parse_seeds
from baselines.protocol.policies import BUILTIN, is_privileged
from envs.robosync.episode import RandomPerturbations
from envs.robosync.suites import SUITES
from envs.robosync.task_kernels import SYNC_ERRORS

MODES = ("gains", "torque", "residual")
SPACES = ("paper", "tuner")
ALGOS = ("ppo", "sac", "recurrent-ppo")
BACKENDS = ("sb3", "rllib")
LABEL_SCALES = ("none", "per-joint")
"""``--bc-label-scale`` (baselines.imitate): the squared loss on the labels as they are, or each joint's error over
its RMS label"""


@dataclass
class Args:
    mode: str = "gains"
    """gains (the policy schedules the reference controller's gains), residual (a bounded torque added to the
    reference controller's) or torque (joint torques)"""
    algo: str = "ppo"
    """ppo, sac or recurrent-ppo (torque mode: sb3-contrib's RecurrentPPO, an LSTM between the features and the
    MLPs, its hidden state one per robot, zero at each episode's start; evaluated through agents.recurrent; gains
    mode with --backend rllib: RLlib's LSTM model, a tanh MLP of --net-arch before the LSTM, evaluated the same)"""
    suite: str = "v1"
    """the suite whose scenarios --scenarios and --eval-scenarios name (v1: v0's eight and three more; v2: real
    sensors, actuators and networks, gains mode)"""
    scenarios: str = "all"
    """training mixture: comma-separated scenarios of --suite (all of one joint count: a model is trained for
    one), or all (v1: suite v0's eight, torque mode its 4-robot ones; v2: its scenarios of 2-joint arms)"""
    num_envs: int = 8
    """batched envs per training scenario"""
    scenario_weights: str = ""
    """NAME=W,... (training scenarios; the others weigh 1): scenario NAME trains on round(W x num-envs) envs, so
    it gives that share of the samples (DAgger's labels, RL's experience) on its own train seeds (sb3 backend)"""
    total_timesteps: int = 200_000
    """slot decisions to train for (one robot, one decision period or control step); 0 with --teacher: the
    clone alone, no RL after it"""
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
    dense_perturbations: str = ""
    """comma-separated training scenarios whose random perturbations (``RandomPerturbations``) a training episode
    shorter than the scenario's (--duration) draws inside itself, all of them (their horizon = the episode's
    length): as many events as a whole episode has, in fewer seconds, so the states after them (overlapping
    steps beyond the torque limit, say) are seen more often; evaluation keeps the scenario's own"""
    n_robots: int = 0
    """robots per training env (0: each scenario's own)"""
    reward_start: float = SETTLE
    """rewards count from t_on + this [s] (the leaderboard's window starts 1 s after t_on)"""
    w_u: float = 0.0
    """weight of the torque term in the training reward (the leaderboard's J has none; with 0.01 it
    outweighed the errors once rewards were scaled, and the policy lowered the gains under noise)"""
    failure_cost: float = DIVERGED_COST**2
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
    bc_label_scale: str = "none"
    """behaviour cloning: none (the squared error of the torques over the common limit) or per-joint (each joint's
    error over its RMS label in the first round: a light link's small torques weigh as much as the others)"""
    torque_features: int = 2
    """torque mode: the feature set (agents.learned.TorqueView; 1: that of the first committed model; 3: set 2 and a
    leaky integral of the error)"""
    history: int = 1
    """torque and gains modes: slots observe their last k observations stacked, newest first (agents.history:
    k control steps of torque features, or k decisions of the gains observation: its errors and innovations)"""
    network_obs: bool = False
    """gains mode: each robot's observation also holds what the network does to it (the mean and largest age of
    its neighbours' last messages, the fraction it hears: agents.schedule.NetworkView; (0, 0, 1) without a network)"""
    history_actions: bool = False
    """torque mode: every frame also ends with the slot's action of the step before (its torque over the limit)"""
    torque_swings: bool = False
    """gains mode: each slot also observes the fraction of the last decision's control steps in which its robot's
    torque swung by more than the torque limit (agents.schedule.torque_swings: a chatter, e.g. a fast observer
    under a lagged measurement, which the saturation fraction cannot tell from a push against the limit)"""
    net_arch: str = "64,64"
    """PPO: the hidden layers' widths of the policy and value MLPs (comma-separated)"""
    lstm_hidden: int = 64
    """recurrent-ppo: the hidden units of the actor's LSTM (and of the critic's own LSTM)"""
    max_seq_len: int = 20
    """recurrent-ppo with --backend rllib: the longest stretch of decisions trained through the LSTM at once"""
    privileged_critic: bool = False
    """PPO, torque mode: an asymmetric actor-critic: in training the value net also reads each robot's true joint
    positions and velocities and the external torque on it (appended to its observation), the policy net only the
    blind features; the run folder's model.zip + vecnormalize.pkl are the blind actor alone, an ordinary PPO torque
    model (the whole model in privileged/; baselines.train.privileged)"""
    centralized_critic: bool = False
    """rllib: a centralized critic (MAPPO's): in training the value net reads every robot's gains observation of
    the env (its own, then the others' in ring order, zero-padded to the training scenarios' most robots), the
    policy net its own robot's only; actor.npz is the blind actor alone (baselines.train.rllib_models)"""
    zero_init: bool = False
    """PPO: zero the last layer of the policy's mean, so training starts from the zero action exactly (residual
    mode: the reference controller; the layer still learns, as the hidden layers below it are not zero)"""
    init_from: str = ""
    """a run folder of ``robosync train`` (e.g. a committed model in agents/artifacts) to start from: its policy's
    weights (log std included, so --log-std-init, --zero-init do not apply; --warm-log-std raises it) and its
    observation and reward normalization; its mode and algo must be this run's and its observation and action sizes this run's envs',
    except that a PPO gains model without the --torque-swings or --network-obs columns that this run adds at the
    frame's end is widened, the new inputs at zero weight (baselines.train.sb3.widen_inputs)"""
    warm_log_std: float = -math.inf
    """PPO, with --init-from: each action's log std starts at least at this (the saved model's where that is
    larger; -inf: the saved ones), so a warm start whose model stopped exploring explores again"""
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
    """scenarios of the evaluations, of the training scenarios' joint count (comma-separated, or all: v1: suite
    v0's eight for 2-joint arms, the board's dev score, else suite v1's of that joint count; v2: its scenarios of
    that joint count; torque mode: 4-robot ones)"""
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


# --- scenarios and seeds ---------------------------------------------------------------------
TRAIN_SUITE = "v1"
"""the suite whose scenarios a run names by default (``--suite``; its ``all`` is suite v0's eight)"""
TRAIN_SUITES = ("v1", "v2")
"""the suites ``--suite`` takes (v1 holds v0's eight unchanged)"""


def suite_scenario(name: str, suite: str = TRAIN_SUITE):
    """A training or dev scenario of ``suite`` by name (default ``TRAIN_SUITE``; v1 holds v0's eight unchanged)."""
    return SUITES[suite].scenario(name)


def all_names(suite: str, torque: bool = False) -> list[str]:
    """What ``--scenarios all`` trains on: for v1 suite v0's eight (``torque``: its 4-robot ones), for a later
    suite its scenarios of the paper's 2-joint arms (``torque``: the 4-robot ones among them).

    >>> all_names("v2")[-3:]
    ['latency16', 'bursty', 'switching16']
    """
    s = SUITES["v0" if suite == TRAIN_SUITE else suite]
    return [n for n in s.names if s.scenario(n).n_joints == 2 and not (torque and s.scenario(n).n_robots != 4)]


def scenario_names(text: str, what: str, torque: bool = False, suite: str = TRAIN_SUITE) -> list[str]:
    """The scenarios that ``text`` names (``what``: the option, for the error): a comma-separated list of
    ``suite``'s, or all (:func:`all_names`)."""
    names = list(SUITES[suite].names)
    if text == "all":
        chosen = all_names(suite, torque)
    else:
        chosen = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [n for n in chosen if n not in names]
    if unknown or not chosen:
        raise ValueError(f"{what} must be all or a comma-separated list of {', '.join(names)}; got {text!r}")
    return chosen


def one_joint_count(names: list[str], what: str, suite: str = TRAIN_SUITE) -> int:
    """The joint count of the arms of every scenario in ``names``; ValueError naming each where they mix."""
    joints = {name: suite_scenario(name, suite).n_joints for name in names}
    if len(set(joints.values())) > 1:
        raise ValueError(f"a model is trained for one joint count (its observation's size depends on it): {what} "
                         f"mix arms of {sorted(set(joints.values()))} joints "
                         f"({', '.join(f'{k}: {v}' for k, v in joints.items())})")  # fmt: skip
    return joints[names[0]]


def eval_names(text: str, n_joints: int, torque: bool = False, suite: str = TRAIN_SUITE) -> tuple[list[str], str]:
    """The dev evaluations' scenarios of ``--eval-scenarios text`` for a model of arms of ``n_joints`` joints,
    and why those: for v1 ``all`` is suite v0's eight for 2-joint arms (the board's dev score), else every
    scenario of ``suite`` of that joint count (``torque``: the 4-robot ones); a list must match the joint count.

    >>> eval_names("all", 3)
    (['nominal3', 'ring3link'], "--eval-scenarios all: suite v1's scenarios of 3-joint arms")
    """
    if text != "all":
        names = scenario_names(text, "--eval-scenarios", torque, suite)
        if one_joint_count(names, "--eval-scenarios", suite) != n_joints:
            raise ValueError(f"--eval-scenarios {text} are scenarios of {suite_scenario(names[0], suite).n_joints}"
                             f"-joint arms; the training scenarios' arms have {n_joints} joints")  # fmt: skip
        return names, "--eval-scenarios, as given"
    if suite == TRAIN_SUITE and {suite_scenario(n).n_joints for n in SUITES["v0"].names} == {n_joints}:
        return scenario_names("all", "--eval-scenarios", torque), "--eval-scenarios all: suite v0's, the board's dev score"
    s = SUITES[suite]
    names = [n for n in s.names if s.scenario(n).n_joints == n_joints
             and not (torque and s.scenario(n).n_robots != 4)]  # fmt: skip
    return names, f"--eval-scenarios all: suite {suite}'s scenarios of {n_joints}-joint arms"


def scenario_weights(text: str, names: list[str]) -> dict[str, float]:
    """The weight of each training scenario in ``names`` that ``--scenario-weights text`` gives (NAME=W, comma-
    separated; a scenario it does not name weighs 1); ValueError for a name outside ``names`` or a W not > 0.

    >>> scenario_weights("saturated=2, ring16=0.5", ["nominal", "saturated", "ring16"])
    {'nominal': 1.0, 'saturated': 2.0, 'ring16': 0.5}
    """
    weights = dict.fromkeys(names, 1.0)
    for item in filter(None, (i.strip() for i in text.split(","))):
        name, _, value = (part.strip() for part in item.partition("="))
        try:
            w = float(value)
        except ValueError:
            w = math.nan
        if name not in names or not (math.isfinite(w) and w > 0):
            raise ValueError(f"--scenario-weights takes NAME=W, comma-separated, each NAME one of the training "
                             f"scenarios ({', '.join(names)}) and W a number > 0; got {item!r}")  # fmt: skip
        weights[name] = w
    return weights


def envs_per_scenario(args: Args, names: list[str]) -> list[int]:
    """The batched envs of each training scenario in ``names``: ``round(W x num_envs)`` for its weight W
    (``--scenario-weights``), ``num_envs`` for all without weights; ValueError where one rounds to 0."""
    weights = scenario_weights(args.scenario_weights, names)
    counts = [round(weights[n] * args.num_envs) for n in names]
    empty = [n for n, c in zip(names, counts) if c < 1]
    if empty:
        raise ValueError(f"--scenario-weights with --num-envs {args.num_envs} gives {', '.join(empty)} no env "
                         f"(round(W x num-envs) < 1): raise its weight or --num-envs, or leave it out of --scenarios")  # fmt: skip
    return counts


def training_seeds(seed: int, n_parts: int, num_envs: int | list[int]) -> list[range]:
    """The train seeds the envs of each training scenario first reset with: a block of consecutive seeds of
    ``SEED_SETS["train"]`` as long as all the parts' envs (``num_envs`` each, or ``num_envs[k]`` for part
    ``k``), the ``seed``-th such block, the parts' envs in order (equal counts: env ``e`` of scenario ``k``
    resets with ``train[(seed * n_parts + k) * num_envs + e]``). Later episodes of an env go on with that
    env's generator. ValueError where the block runs past the split.

    >>> training_seeds(1, 2, 3)
    [range(10006, 10009), range(10009, 10012)]
    >>> training_seeds(0, 2, [1, 3])
    [range(10000, 10001), range(10001, 10004)]
    """
    counts = [num_envs] * n_parts if isinstance(num_envs, int) else list(num_envs)
    assert len(counts) == n_parts, (counts, n_parts)
    pool, block = SEED_SETS["train"], sum(counts)
    if seed < 0 or (seed + 1) * block > len(pool):
        per = f"{num_envs} envs" if isinstance(num_envs, int) else f"{counts} envs"
        raise ValueError(
            f"--seed {seed}: a run of {n_parts} scenario(s) x {per} trains on the seed-th block of "
            f"{block} train seeds ({pool[0]}-{pool[-1]}); --seed must be 0-{len(pool) // block - 1} here"
        )
    first = pool[seed * block]
    assert pool[seed * block + block - 1] == first + block - 1  # consecutive: env e of a part resets with first + e
    starts = [first + sum(counts[:k]) for k in range(n_parts + 1)]
    return [range(a, b) for a, b in zip(starts, starts[1:])]


# --- checks ----------------------------------------------------------------------------------
def _check_choices(args: Args) -> None:
    """The options that name one of a few choices, and the combinations a backend or mode trains."""
    for option, value, valid in (("mode", args.mode, MODES), ("algo", args.algo, ALGOS),
                                 ("backend", args.backend, BACKENDS), ("space", args.space, SPACES),
                                 ("reward", args.reward, REWARDS), ("sync-error", args.sync_error, SYNC_ERRORS),
                                 ("bc-label-scale", args.bc_label_scale, LABEL_SCALES)):  # fmt: skip
        if value not in valid:
            raise ValueError(f"unknown --{option} {value!r}; valid: {', '.join(valid)}")
    if args.backend == "rllib" and args.history > 1:
        raise ValueError("--history trains with --backend sb3 (the RLlib backend's policy reads one frame)")
    if args.backend == "rllib" and (args.mode != "gains" or args.algo not in ("ppo", "recurrent-ppo")):
        raise ValueError(f"--backend rllib trains --mode gains --algo ppo or recurrent-ppo; got --mode {args.mode} "
                         f"--algo {args.algo}")  # fmt: skip
    if args.backend == "rllib" and args.scenario_weights:
        raise ValueError("--scenario-weights trains with --backend sb3 (the RLlib backend spreads its envs evenly)")
    if args.num_env_runners < 0 or args.envs_per_runner < 1:
        raise ValueError(f"--num-env-runners must be >= 0 and --envs-per-runner >= 1, got {args.num_env_runners} "
                         f"and {args.envs_per_runner}")  # fmt: skip
    if args.mode != "gains" and (args.space, args.reward) != ("paper", "squared"):
        raise ValueError(f"--space and --reward are gains-mode options; got --mode {args.mode}")
    if args.space == "tuner" and args.backend != "sb3":
        raise ValueError("--space tuner trains with --backend sb3")
    if args.history < 1 or (args.history > 1 and args.mode == "residual"):
        raise ValueError(f"--history must be >= 1 (torque and gains modes: frames a slot observes), got {args.history} "
                         f"with --mode {args.mode}")  # fmt: skip
    if args.suite not in TRAIN_SUITES:
        raise ValueError(f"unknown --suite {args.suite!r}; valid: {', '.join(TRAIN_SUITES)}")
    if args.suite != TRAIN_SUITE and (args.mode, args.backend) != ("gains", "sb3"):
        raise ValueError(f"--suite {args.suite} trains --mode gains with --backend sb3 (the torque features do not "
                         f"read a network yet); got --mode {args.mode} --backend {args.backend}")  # fmt: skip
    if args.network_obs and (args.mode, args.backend) != ("gains", "sb3"):
        raise ValueError(f"--network-obs is a gains-mode option of --backend sb3; got --mode {args.mode} "
                         f"--backend {args.backend}")  # fmt: skip
    if args.history_actions and args.mode != "torque":
        raise ValueError(f"--history-actions is a torque-mode option (the gains observation holds its action); got "
                         f"--mode {args.mode}")  # fmt: skip
    if args.torque_swings and (args.mode != "gains" or args.backend != "sb3"):
        raise ValueError(f"--torque-swings is an option of the gains observation, trained with --backend sb3; got "
                         f"--mode {args.mode} --backend {args.backend}")  # fmt: skip
    hidden(args)
    _check_learner(args)
    _check_init_from(args)
    if args.torque_features not in (1, 2, 3):
        raise ValueError(f"--torque-features must be 1, 2 or 3, got {args.torque_features}")
    if args.teacher:
        if args.mode != "torque" or not args.normalize or args.algo != "ppo":
            raise ValueError("--teacher clones a torque policy before PPO: give --mode torque --algo ppo --normalize")
        if args.teacher not in BUILTIN or is_privileged(args.teacher):
            blind = [n for n in BUILTIN if not is_privileged(n)]
            raise ValueError(f"--teacher must be a built-in policy that is not privileged ({', '.join(blind)}), "
                             f"got {args.teacher!r}")  # fmt: skip


def _check_learner(args: Args) -> None:
    """``--algo recurrent-ppo`` and ``--privileged-critic``: the modes and backends that train them."""
    if args.algo == "recurrent-ppo" and (args.mode, args.backend) not in (("torque", "sb3"), ("gains", "rllib")):
        raise ValueError(f"--algo recurrent-ppo trains --mode torque with --backend sb3 or --mode gains with --backend "
                         f"rllib (its portable LSTM actor runs in agents.learned's torque and gains policies); got "
                         f"--mode {args.mode} --backend {args.backend}")  # fmt: skip
    if args.lstm_hidden < 1:
        raise ValueError(f"--lstm-hidden must be >= 1 (the LSTM's units), got {args.lstm_hidden}")
    if args.max_seq_len < 1:
        raise ValueError(f"--max-seq-len must be >= 1 (decisions trained through at once), got {args.max_seq_len}")
    if args.centralized_critic and (args.backend, args.algo) != ("rllib", "ppo"):
        raise ValueError(f"--centralized-critic trains --backend rllib --algo ppo (an MLP critic over every robot "
                         f"beside a blind MLP actor; not yet with RLlib's LSTM, nor on the sb3 backend, whose "
                         f"--privileged-critic reads the true state); got --backend {args.backend} --algo {args.algo}")  # fmt: skip
    if not args.privileged_critic:
        return
    if (args.mode, args.algo, args.backend) != ("torque", "ppo", "sb3"):
        raise ValueError(f"--privileged-critic trains --mode torque --algo ppo with --backend sb3 (a critic that reads "
                         f"the true state beside a blind MLP actor); got --mode {args.mode} --algo {args.algo} "
                         f"--backend {args.backend}")  # fmt: skip
    if args.init_from:
        raise ValueError("--privileged-critic starts from a fresh critic: give no --init-from (a run folder's model is "
                         "the blind actor alone, without the critic that reads the true state)")  # fmt: skip


def _check_init_from(args: Args) -> None:
    """``--init-from``: a folder holding an SB3 model of this run's mode and algo (the sizes are checked against
    the envs once they are built, ``baselines.train.sb3.warm_start``)."""
    if not args.init_from:
        if args.warm_log_std > -math.inf:
            raise ValueError("--warm-log-std applies to a warm start: give --init-from")
        return
    folder = Path(args.init_from)
    if args.warm_log_std > -math.inf and args.algo != "ppo":
        raise ValueError(f"--warm-log-std raises a PPO model's log std; got --algo {args.algo}")
    if args.backend != "sb3" or args.teacher:
        raise ValueError("--init-from starts an SB3 run from a saved model: give --backend sb3 and no --teacher "
                         "(behaviour cloning would replace its weights)")  # fmt: skip
    needed = ("args.json", "model.zip") + (("vecnormalize.pkl",) if args.normalize else ())
    missing = [name for name in needed if not (folder / name).is_file()]
    if missing:
        raise ValueError(f"--init-from {args.init_from}: no {', '.join(missing)} there; give a run folder written by "
                         f"`robosync train` (or its best/)")  # fmt: skip
    saved = json.loads((folder / "args.json").read_text())
    for option in ("mode", "algo"):
        if saved.get(option) != getattr(args, option):
            raise ValueError(f"--init-from {args.init_from} holds a --{option} {saved.get(option)} model; this run is "
                             f"--{option} {getattr(args, option)}")  # fmt: skip


def _check_numbers(args: Args) -> None:
    for name in ("num_envs", "total_timesteps", "n_steps", "batch_size", "save_every", "bc_rounds", "bc_steps",
                 "bc_epochs"):  # fmt: skip
        if name == "total_timesteps" and args.teacher and args.total_timesteps == 0:
            continue  # the clone alone
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not (math.isfinite(args.bc_learning_rate) and args.bc_learning_rate > 0):
        raise ValueError(f"--bc-learning-rate must be a number > 0, got {args.bc_learning_rate}")
    for name in ("eval_every", "n_robots", "duration"):
        if getattr(args, name) < 0:
            what = {"n_robots": ">= 1 (0: each scenario's own)"}.get(name, ">= 0 (0: the default)")
            raise ValueError(f"--{name.replace('_', '-')} must be {what}, got {getattr(args, name)}")


def check(args: Args) -> dict:
    """Every argument checked before anything is built or written; returns the derived settings (the plan):
    the training scenarios ``train``, the dev ones ``eval`` and ``eval_why`` (how they were chosen), the arms'
    ``n_joints``, the dev ``seeds`` and the ``train_seeds`` (:func:`training_seeds`; one range per training
    scenario, as long as its env count)."""
    _check_choices(args)
    space_of(args)  # a bad --max-step or a base outside the box stops here
    _check_numbers(args)
    torque = args.mode == "torque"
    train = scenario_names(args.scenarios, "--scenarios", torque, args.suite)
    n_joints = one_joint_count(train, "--scenarios", args.suite)
    evals, why = eval_names(args.eval_scenarios, n_joints, torque, args.suite)
    dense_names(args, train)
    # rllib: the envs of all runners, spread over the scenarios (env k plays scenario k mod n)
    runner_envs = max(args.num_env_runners, 1) * args.envs_per_runner
    per_part = envs_per_scenario(args, train) if args.backend == "sb3" else -(-runner_envs // len(train))
    return {"train": train, "eval": evals, "eval_why": why, "n_joints": n_joints,
            "seeds": check_split(parse_seeds(args.eval_seeds), "dev", "--eval-seeds"),
            "train_seeds": training_seeds(args.seed, len(train), per_part)}  # fmt: skip


# --- what the arguments derive ---------------------------------------------------------------
def overrides(args: Args, name: str) -> dict:
    """The Scenario overrides of training scenario ``name`` (``--n-robots``, ``--duration``; evaluations use none)."""
    over = {}
    if args.n_robots:
        over["n_robots"] = args.n_robots
    if args.duration:
        sc = suite_scenario(name, args.suite)
        over["duration"] = max(args.duration, sc.t_on + args.reward_start + 2 * args.decision_dt)
        if name in dense_names(args):
            over["perturbations"] = tuple(
                replace(p, horizon=min(p.horizon, over["duration"])) if isinstance(p, RandomPerturbations) else p
                for p in sc.perturbations)  # fmt: skip
    return over


def dense_names(args: Args, train: list[str] | None = None) -> list[str]:
    """The scenarios of ``--dense-perturbations`` (ValueError where one is not among the training scenarios
    ``train`` or has no random perturbations, or --duration is not given)."""
    names = [n.strip() for n in args.dense_perturbations.split(",") if n.strip()]
    if train is None:
        return names
    for n in names:
        perturbations = suite_scenario(n, args.suite).perturbations
        if n not in train or not any(isinstance(p, RandomPerturbations) for p in perturbations):
            raise ValueError(f"--dense-perturbations names training scenarios with random perturbations; got {n!r}")
    if names and not args.duration:
        raise ValueError("--dense-perturbations draws the perturbations inside shorter episodes: give --duration")
    return names


def hidden(args: Args) -> list[int]:
    """The hidden layers' widths of ``--net-arch`` (ValueError unless a comma-separated list of numbers >= 1)."""
    try:
        widths = [int(w) for w in args.net_arch.split(",")]
    except ValueError:
        widths = []
    if not widths or min(widths) < 1:
        raise ValueError(f"--net-arch must be comma-separated widths >= 1 (e.g. 64,64), got {args.net_arch!r}")
    return widths


def base_of(args: Args) -> dict | None:
    """The gain set a gains policy is scheduled around (None: the paper's)."""
    return read_gains(args.base_gains) if args.base_gains else None


def space_of(args: Args):
    """The tuner space of ``--space tuner`` (``agents.space.TunerSpace`` around the base gains, the
    paper's without ``--base-gains``), else None."""
    if args.space != "tuner":
        return None
    paper = {"L": DEFAULT_GAINS[0], "kappa": [60.0, 1200.0, 8000.0], "rho": DEFAULT_GAINS[1:3].tolist(), "K_scale": 1.0}
    return TunerSpace.from_gains(base_of(args) or paper, max_step=args.max_step, guard=args.guard)


def gains_kwargs(args: Args) -> dict:
    """The gains env's schedule (around the base gains, paper space, or the tuner space) and its reward and
    observation options."""
    space = space_of(args)
    network = {"network_obs": True} if args.network_obs else {}
    if space is None:
        return {"gain_range": args.gain_range, "base": base_of(args), "reward": args.reward,
                "swings": args.torque_swings, **network}
    return {"space": space, "reward": args.reward, "swings": args.torque_swings, **network}


def env_kwargs(args: Args, name: str) -> dict:
    """The training env's task of scenario ``name``: the reward window and terms, and its overrides."""
    return dict(reward_start=args.reward_start, failure_cost=args.failure_cost, w_u=args.w_u,
                sync_error=args.sync_error, **overrides(args, name))  # fmt: skip
