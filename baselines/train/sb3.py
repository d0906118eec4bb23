"""The stable-baselines3 backend of ``robosync train``: PPO or SAC on a mixture of robot ``VecEnv`` s
(``baselines.sb3``), one slot per robot, normalized by ``VecNormalize``, logged to TensorBoard.

Needs the ``[rl]`` extra, which it imports at once: ``robosync train`` imports this module only for
``--backend sb3`` (``baselines.train.cli``), where a missing extra is named before any work.
"""

from __future__ import annotations

import copy
import json
import math
import pickle
from pathlib import Path

import gymnasium
import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize
from tqdm import tqdm

from agents.learned import files_version
from agents.schedule import NETWORK_OBS
from baselines.imitate import clone
from baselines.protocol.outputs import ctrl_c_held, write_atomic
from baselines.protocol.policies import load_policy
from baselines.sb3 import MixtureVecEnv, robot_vec_env
from baselines.train import privileged
from baselines.train.config import (
    Args,
    base_of,
    env_kwargs,
    envs_per_scenario,
    gains_kwargs,
    hidden,
    suite_scenario,
    training_seeds,
)
from baselines.train.dev import DevScore, fixed_gains
from baselines.train.runfolder import EvalLog, gains_figure, saved_args


def make_vec_env(args: Args, names: list[str], reward_scales=None) -> MixtureVecEnv:
    """The training VecEnv: a mixture of the scenarios, ``num_envs`` batched envs each (``--scenario-weights``:
    ``envs_per_scenario``), one slot per robot, on the train seeds of ``training_seeds`` (also after
    ``seed(args.seed)``, which SB3 calls)."""
    counts = envs_per_scenario(args, names)

    def part_seeds(seed: int) -> list[int]:
        return [seeds[0] for seeds in training_seeds(seed, len(names), counts)]

    first = part_seeds(args.seed)
    parts = []
    for k, name in enumerate(names):
        kw = dict(scenario=suite_scenario(name, args.suite), **env_kwargs(args, name))
        if args.mode == "gains":
            env = robot_vec_env("RoboSyncGains-v0", counts[k], seed=first[k], decision_dt=args.decision_dt,
                                history=args.history, **gains_kwargs(args), **kw)  # fmt: skip
        elif args.mode == "residual":
            env = robot_vec_env("RoboSyncResidual-v0", counts[k], seed=first[k], decision_dt=args.decision_dt,
                                residual_limit=args.residual_limit, **kw)  # fmt: skip
        else:
            env = robot_vec_env("RoboSync-v0", counts[k], seed=first[k], torque_features=args.torque_features,
                                history=args.history, history_actions=args.history_actions, **kw)  # fmt: skip
            if args.privileged_critic:
                env = privileged.with_privileged(env)
        parts.append(env)
    return MixtureVecEnv(parts, reward_scales, part_seeds)


def prepare(args: Args, plan: dict) -> MixtureVecEnv:
    """What is built before the reference is scored: the training envs (a bad scenario or override stops here)
    and, with ``--init-from``, the model to start from, checked against them (:func:`init_model`)."""
    venv = make_vec_env(args, plan["train"])
    init_model(args, venv)
    return venv


def _policy_widths(model) -> list[int]:
    """The hidden layers' widths of a PPO model's policy MLP (from its weights: older runs saved no --net-arch)."""
    weights = model.policy.mlp_extractor.policy_net.state_dict()
    return [int(w.shape[0]) for k, w in weights.items() if k.endswith("weight")]


GAINS_SUFFIX = (("torque_swings", 1), ("network_obs", NETWORK_OBS))
"""the gains observation's optional blocks and their widths, in the order they end a frame
(``agents.schedule.gains_frame_size``)"""


def added_gains_columns(args: Args, saved: dict) -> int:
    """How many columns this gains run's frame adds at its end to that of the saved run's args ``saved``
    (``--torque-swings``, ``--network-obs`` turned on), or 0 where the saved frame is not a prefix of this
    run's: another ``--space`` or a ``--history`` above 1 on either side, or a new block that would go in
    front of one the saved frame has (swings before the network's columns)."""
    if args.mode != "gains" or args.history != 1 or (saved.get("history") or 1) != 1:
        return 0
    if isinstance(saved.get("space"), dict) != (args.space == "tuner"):  # args.json holds a tuner space itself
        return 0
    had = [name for name, _ in GAINS_SUFFIX if saved.get(name, False)]
    has = [name for name, _ in GAINS_SUFFIX if getattr(args, name)]
    if len(has) <= len(had) or has[: len(had)] != had:
        return 0
    return sum(width for name, width in GAINS_SUFFIX if name in has[len(had) :])


def widen_inputs(model, added: int) -> None:
    """``model`` (PPO) reads ``added`` more inputs at the end of its observation, each with zero weight into the
    policy's and the value's first layers: it acts and values as before, and the new inputs start to count as
    training moves those weights."""
    for net in (model.policy.mlp_extractor.policy_net, model.policy.mlp_extractor.value_net):
        first = net[0]
        wider = torch.nn.Linear(first.in_features + added, first.out_features)
        with torch.no_grad():
            wider.weight.zero_()
            wider.weight[:, : first.in_features] = first.weight
            wider.bias.copy_(first.bias)
        net[0] = wider
    box = model.observation_space
    low = np.concatenate([box.low, np.full(added, -np.inf, box.dtype)])
    high = np.concatenate([box.high, np.full(added, np.inf, box.dtype)])
    model.observation_space = gymnasium.spaces.Box(low, high, dtype=box.dtype)
    model.policy.observation_space = model.observation_space


def init_model(args: Args, venv) -> tuple:
    """The model of ``--init-from`` and how many inputs it gained ((None, 0) without it); ValueError unless it
    reads this run's observations and writes its actions (the same sizes) through an MLP of ``--net-arch``'s
    widths (PPO). A PPO gains model whose frame this run's only extends at the end (:func:`added_gains_columns`)
    is widened first (:func:`widen_inputs`)."""
    if not args.init_from:
        return None, 0
    folder = Path(args.init_from)
    model = algo_class(args.algo).load(folder / "model.zip", device="cpu")
    added = added_gains_columns(args, json.loads((folder / "args.json").read_text())) if args.algo == "ppo" else 0
    if added and model.observation_space.shape[0] + added == venv.observation_space.shape[0]:
        widen_inputs(model, added)
    else:
        added = 0
    for what, theirs, ours in (("observation", model.observation_space.shape, venv.observation_space.shape),
                               ("action", model.action_space.shape, venv.action_space.shape)):  # fmt: skip
        if theirs != ours:
            raise ValueError(f"--init-from {folder}: its model reads {what}s of shape {theirs}, this run's envs give "
                             f"{ours}; train with the options that shaped its {what} (its args.json: --space, "
                             f"--history, --torque-features, --history-actions, the feature options)")  # fmt: skip
    if args.algo != "sac" and _policy_widths(model) != hidden(args):
        raise ValueError(f"--init-from {folder}: its policy's hidden layers are {_policy_widths(model)} wide; give "
                         f"--net-arch {','.join(map(str, _policy_widths(model)))}")  # fmt: skip
    return model, added


def warm_start(args: Args, model, venv) -> dict:
    """``--init-from``: the saved model's policy weights into ``model`` and its normalization statistics into
    ``venv`` (a ``VecNormalize``, with ``--normalize``); returns what ``metadata.json`` records of it."""
    source, widened = init_model(args, venv)
    model.policy.load_state_dict(source.policy.state_dict())
    raised = args.warm_log_std > -math.inf
    if raised:
        with torch.no_grad():
            model.policy.log_std.clamp_(min=args.warm_log_std)
    folder = Path(args.init_from)
    if args.normalize:
        with open(folder / "vecnormalize.pkl", "rb") as f:
            saved = pickle.load(f)
        venv.obs_rms, venv.ret_rms = copy.deepcopy(saved.obs_rms), copy.deepcopy(saved.ret_rms)
        added = venv.observation_space.shape[0] - venv.obs_rms.mean.shape[0]
        if added:  # the widened inputs: raw values (mean 0, variance 1) until the running statistics move them
            venv.obs_rms.mean = np.concatenate([venv.obs_rms.mean, np.zeros(added)])
            venv.obs_rms.var = np.concatenate([venv.obs_rms.var, np.ones(added)])
    record = {"folder": str(folder), "sha256": files_version(folder)}
    record |= {"warm_log_std": model.policy.log_std.tolist()} if raised else {}
    return record | ({"widened_inputs": widened} if widened else {})


def save(model, venv, folder: Path, args: Args) -> None:
    """The model, its normalization and the args into ``folder``; a Ctrl-C waits until they are written. With
    ``--privileged-critic`` those are the blind actor's (``baselines.train.privileged.blind_export``), the whole
    model in ``folder/privileged``."""
    if args.privileged_critic:
        _save(model, venv, folder / "privileged", args)
        model, venv = privileged.blind_export(model, venv)
    _save(model, venv, folder, args)


def _save(model, venv, folder: Path, args: Args) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with ctrl_c_held():
        model.save(folder / "model.tmp.zip")  # then renamed: an interruption never leaves half a model
        (folder / "model.tmp.zip").replace(folder / "model.zip")
        if venv is not None and hasattr(venv, "save"):
            venv.save(str(folder / "vecnormalize.pkl.tmp"))
            (folder / "vecnormalize.pkl.tmp").replace(folder / "vecnormalize.pkl")
        write_atomic(folder / "args.json", saved_args(args))


def algo_class(algo: str):
    """The SB3 class of ``--algo algo`` (recurrent-ppo: sb3-contrib's ``RecurrentPPO``, in the [rl] extra)."""
    if algo == "recurrent-ppo":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    return {"ppo": PPO, "sac": SAC}[algo]


def build_model(args: Args, venv, out: Path):
    """PPO, RecurrentPPO or SAC on ``venv``, starting at the zero action (module docstring), logging to ``out/tb``;
    ``--privileged-critic``: PPO's actor reads the blind columns only (``baselines.train.privileged``)."""
    policy_kwargs = {"log_std_init": args.log_std_init, "net_arch": hidden(args)}
    policy = "MlpPolicy"
    if args.algo == "recurrent-ppo":
        policy, policy_kwargs["lstm_hidden_size"] = "MlpLstmPolicy", args.lstm_hidden
    if args.privileged_critic:
        policy, policy_kwargs["blind"] = privileged.PrivilegedCriticPolicy, privileged.blind_width(venv)
    if args.algo != "sac":
        model = algo_class(args.algo)(policy, venv, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=4,
                                      learning_rate=args.learning_rate, gamma=args.gamma, gae_lambda=0.95,
                                      ent_coef=0.0, clip_range=0.2, use_sde=args.sde, sde_sample_freq=-1,
                                      policy_kwargs=policy_kwargs, seed=args.seed, device="cpu", verbose=0)  # fmt: skip
    else:
        model = SAC("MlpPolicy", venv, learning_rate=args.learning_rate, batch_size=args.batch_size, gamma=args.gamma,
                    learning_starts=min(5000, args.total_timesteps), policy_kwargs={"log_std_init": args.log_std_init},
                    seed=args.seed, device="cpu", verbose=0)  # fmt: skip
    if args.zero_init and args.algo != "sac":
        with torch.no_grad():
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
    model.set_logger(configure(str(out / "tb"), ["tensorboard"]))
    return model


class Progress(BaseCallback):
    """SB3's hooks during ``learn``: the progress bar, the losses under ``losses/`` and the slot reward under
    ``charts/``, a checkpoint every ``--save-every`` and ``evaluate(timesteps)`` every ``--eval-every`` timesteps."""

    def __init__(self, args: Args, out: Path, evaluate):
        super().__init__()
        self.args, self.out, self.evaluate = args, out, evaluate

    def _on_training_start(self):
        self.bar = tqdm(total=self.args.total_timesteps, desc=f"train {self.args.mode} {self.args.algo}", unit="step",
                        mininterval=2.0)  # fmt: skip
        self.next_eval = self.args.eval_every or math.inf
        self.next_save = self.args.save_every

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
            save(self.model, self.model.get_env(), self.out, self.args)
            self.next_save += self.args.save_every
        if self.num_timesteps >= self.next_eval:
            self.evaluate(self.num_timesteps)
            self.next_eval += self.args.eval_every
        return True

    def _on_training_end(self):
        self.bar.close()


def dev_lines(args: Args, scorer: DevScore) -> dict:
    """The dev scores a gains run's curve is drawn against: the hand-written scheduler (``adaptive``) and,
    with ``--base-gains``, where the policy started (its zero action, as fixed gains)."""
    if args.mode != "gains":
        return {}
    lines = {"adaptive": scorer(load_policy("adaptive"), "adaptive")[0]}
    if base_of(args) is not None:
        lines["base gains"] = scorer(fixed_gains(base_of(args)), "base gains")[0]
    return lines


def learn(args: Args, plan: dict, venv: MixtureVecEnv, scorer: DevScore, reward_scales: list[float], out: Path) -> Path:
    """Train, evaluate and save (``baselines.train``'s docstring) into the run folder ``out``."""
    log = EvalLog(out, scorer)
    venv.reward_scales = reward_scales
    torch.set_num_threads(1)
    if args.normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=args.gamma)
    model = build_model(args, venv, out)
    started = warm_start(args, model, venv) if args.init_from else None
    cloned = []
    if args.teacher:
        cloned = clone(model, venv, args.teacher, args.bc_rounds, args.bc_steps, args.bc_epochs, args.seed, tqdm.write,
                       learning_rate=args.bc_learning_rate, label_scale=args.bc_label_scale)  # fmt: skip

    def evaluate(timesteps: int) -> None:
        row = log.evaluate(timesteps, lambda folder: save(model, model.get_env(), folder, args))
        model.logger.record("eval/dev_score", row["dev_score"])
        for s in scorer.scenarios:
            model.logger.record(f"eval/J_rel_{s}", row[s])
        model.logger.dump(timesteps)

    if args.teacher:
        evaluate(0)  # the cloned policy, before RL
    interrupted = False
    try:
        if args.total_timesteps:  # 0 with --teacher: the clone alone
            model.learn(args.total_timesteps, callback=Progress(args, out, evaluate))
    except KeyboardInterrupt:
        interrupted = True
        tqdm.write("interrupted: saving the model learned so far")
    save(model, model.get_env(), out, args)
    if not interrupted and (not log.rows or log.rows[-1]["timesteps"] != model.num_timesteps):
        evaluate(model.num_timesteps)
    lines = dev_lines(args, scorer)
    if args.mode == "gains" and (out / "best" / "model.zip").is_file():
        gains_figure(out / "best", out / "gains.png", [suite_scenario(n, args.suite) for n in plan["eval"]])
    return log.finish(args, plan, model.num_timesteps, f"{args.mode} {args.algo}, seed {args.seed}: "
                      f"{', '.join(plan['train'])}", {"dev_lines": lines, "behaviour_cloning": cloned,
                      "init_from": started, "interrupted": interrupted}, lines)  # fmt: skip
