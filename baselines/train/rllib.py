"""``robosync train --backend rllib``: multi-agent PPO (RLlib) on the PettingZoo gains env, one policy shared by every robot.

Needs the ``[ray]`` extra. Every robot of every training env is an agent of RLlib's multi-agent API,
all mapped to the one module ``shared``; ``--num-env-runners`` Ray actors sample, each stepping
``--envs-per-runner`` envs (RLlib vectorizes multi-agent envs synchronously), on the Ray that
``--address`` names (default: a new local one). The training task is the SB3 backend's (gains mode,
``baselines.train.sb3``): the same scenario mixture, train seeds, reward weights and starting point
(zero-mean output, ``--log-std-init``), and the same dev-score evaluation, curve and metadata.

Two things differ, both written down in ``args.json``: observations are normalized by fixed statistics
of the reference's own episodes on the training scenarios (:func:`observation_stats`) instead of
running ones, and rewards by the per-scenario weights only (RLlib's PPO has no reward normalization).
``--algo recurrent-ppo`` trains RLlib's LSTM model, ``--centralized-critic`` a value function over every robot
of the env (MAPPO's): ``baselines.train.rllib_models``. Each evaluation writes ``actor.npz`` (the actor's layers,
an LSTM's cell too, and those statistics, ``agents.learned``), so a run loads as a leaderboard policy without Ray
or torch:
``ROBOSYNC_MODEL=<out>/best robosync leaderboard --policy agents.learned:make``. RLlib's own
checkpoint (``checkpoint/``, every ``--save-every`` agent steps) is for ``Algorithm.from_checkpoint``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents.gains import parallel_env
from agents.learned import Normalizer, save_actor
from agents.schedule import GainsCore
from baselines.distributed import connect
from baselines.protocol.outputs import ctrl_c_held, write_atomic
from baselines.train.config import Args, base_of, env_kwargs, overrides, suite_scenario
from baselines.train.dev import DevScore
from baselines.train.runfolder import EvalLog, saved_args

# Ray (RLlib) and torch are imported inside the functions that need them: this module must import without the
# [ray] extra (the doctests import every module; robosync train names the missing extra before it runs any).

MODULE = "shared"
ENV_NAME = "robosync_gains_train"


def observation_stats(args, names: list[str], seeds: list[range]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of the gains observations over the reference's episodes (zero action) of each
    training scenario, from the first train seed of each."""
    rows = []
    for name, block in zip(names, seeds):
        core = GainsCore(suite_scenario(name), 1, decision_dt=args.decision_dt, gain_range=args.gain_range,
                         per_robot=True, base=base_of(args), **overrides(args, name))  # fmt: skip
        core.reset(0, np.random.default_rng(block[0]))
        zero, one = np.zeros((1, core.n_robots, 4)), np.ones(1, dtype=bool)
        while not (core.terminated()[0] or core.truncated()[0]):
            core.step(zero, one)
            rows.append(core.robot_observations()[0].astype(np.float64))
    obs = np.concatenate(rows)
    return obs.mean(axis=0), obs.var(axis=0)


def env_slots(args) -> int:
    """How many envs sample: ``--envs-per-runner`` on each runner (the driver's one when there are none)."""
    return max(args.num_env_runners, 1) * args.envs_per_runner


def robots_of(args, name: str) -> int:
    """The robots of an env of scenario ``name``: ``--n-robots`` where given, else the scenario's."""
    return args.n_robots or suite_scenario(name).n_robots


def robot_slots(args, names: list[str]) -> int:
    """Robots over all the sampling envs (env ``k`` plays scenario ``k mod n``): SB3's slots."""
    return sum(robots_of(args, names[k % len(names)]) for k in range(env_slots(args)))


def most_robots(args, names: list[str]) -> int:
    """The most robots of an env of the training scenarios (a centralized critic's observations are as many)."""
    return max(robots_of(args, name) for name in names)


def with_others(obs: dict, robots: int) -> dict:
    """Each robot's observation followed by those of the other robots of its env, in ring order from the next
    one, zero-padded to ``robots`` observations (the most robots of any training scenario): a centralized
    critic's input (``--centralized-critic``), its first columns the robot's own.

    >>> with_others({"a": np.array([1.0]), "b": np.array([2.0])}, 3)["b"].tolist()
    [2.0, 1.0, 0.0]
    """
    names = list(obs)
    pad = [np.zeros_like(obs[names[0]])] * (robots - len(names))
    return {a: np.concatenate([obs[names[(i + j) % len(names)]] for j in range(len(names))] + pad)
            for i, a in enumerate(names)}  # fmt: skip


def make_train_env(config: dict):
    """The env of one RLlib env slot: the gains parallel env of scenario ``k % n`` (``k`` this slot's index
    over the runners), first reset with its train seed whatever seed RLlib passes, observations normalized
    and rewards weighted as the module docstring says (``config["robots"]``: a centralized critic's, each
    observation followed by the other robots', :func:`with_others`)."""
    import gymnasium
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    k = max(config.worker_index - 1, 0) * config["envs_per_runner"] + config.vector_index
    part = k % len(config["scenarios"])
    normalize = Normalizer.fixed(config["obs_mean"], config["obs_var"])
    robots = config["robots"]

    def seen(obs: dict) -> dict:
        obs = {a: normalize(o) for a, o in obs.items()}
        return with_others(obs, robots) if robots else obs

    class TrainEnv(ParallelPettingZooEnv):
        first_seed = config["seeds"][part][k // len(config["scenarios"])]
        scale = config["reward_scales"][part]

        def __init__(self, env):
            super().__init__(env)
            if robots:  # the critic's columns: every robot's observation
                width = robots * len(config["obs_mean"])
                box = gymnasium.spaces.Box(-np.inf, np.inf, (width,), np.float32)
                self.observation_space = gymnasium.spaces.Dict({a: box for a in self._agent_ids})

        def reset(self, *, seed=None, options=None):
            seed, self.first_seed = self.first_seed, None  # later episodes go on with the env's generator
            obs, infos = super().reset(seed=seed, options=options)
            return seen(obs), infos

        def step(self, actions):
            obs, rewards, terminated, truncated, infos = super().step(actions)
            return (seen(obs), {a: r * self.scale for a, r in rewards.items()}, terminated, truncated,
                    infos)  # fmt: skip

    return TrainEnv(parallel_env(config["scenarios"][part], **config["env_kwargs"][part]))


def build(args, plan: dict, reward_scales: list[float], stats):
    """The PPO algorithm (module docstring), its actor starting at the reference."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    from baselines.train.rllib_models import module_spec

    seeds = [list(r) for r in plan["train_seeds"]]
    kw = dict(decision_dt=args.decision_dt, gain_range=args.gain_range, base=base_of(args))
    per_part = [{**kw, **env_kwargs(args, name)} for name in plan["train"]]  # --duration, --n-robots: as SB3's
    register_env(ENV_NAME, make_train_env)
    env_config = {"scenarios": plan["train"], "seeds": seeds, "envs_per_runner": args.envs_per_runner,
                  "reward_scales": reward_scales, "env_kwargs": per_part, "obs_mean": stats[0], "obs_var": stats[1],
                  "robots": most_robots(args, plan["train"]) if args.centralized_critic else 0}  # fmt: skip
    config = (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .env_runners(
            num_env_runners=args.num_env_runners,
            num_envs_per_env_runner=args.envs_per_runner,
            rollout_fragment_length=args.n_steps,
        )  # fmt: skip
        .multi_agent(
            policies={MODULE}, policy_mapping_fn=lambda agent_id, *a, **k: MODULE, count_steps_by="agent_steps"
        )
        .rl_module(rl_module_spec=module_spec(args, MODULE, blind=len(stats[0])))
        .training(
            lr=args.learning_rate,
            gamma=args.gamma,
            lambda_=0.95,
            clip_param=0.2,
            num_epochs=4,
            minibatch_size=args.batch_size,
            entropy_coeff=0.0,
            train_batch_size_per_learner=args.n_steps * robot_slots(args, plan["train"]),  # agent steps, as SB3's
        )  # fmt: skip
        .debugging(seed=args.seed)
    )
    algo = config.build_algo()
    log_std = float(args.log_std_init)

    def start_at_the_reference(learner):
        import torch

        module = learner.module[MODULE]
        with torch.no_grad():
            last = [m for m in module.pi.modules() if isinstance(m, torch.nn.Linear)][-1]
            last.weight.mul_(0.01)
            last.bias.zero_()
            if hasattr(module.pi, "log_std"):
                module.pi.log_std.fill_(log_std)
            else:  # the LSTM module's head gives the means, then the log stds (baselines.train.rllib_models)
                last.bias[last.out_features // 2 :] = log_std

    algo.learner_group.foreach_learner(start_at_the_reference)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group)
    return algo


def agent_steps(result: dict) -> int:
    """Agent steps (slot decisions, as the SB3 backend counts) sampled so far."""
    steps = result["env_runners"]["num_agent_steps_sampled_lifetime"]
    return int(sum(steps.values()) if isinstance(steps, dict) else steps)


def prepare(args: Args, plan: dict) -> None:
    """Nothing is built before the reference is scored (the envs are built on the runners)."""


def learn(args: Args, plan: dict, prepared: None, scorer: DevScore, reward_scales: list[float], out: Path) -> Path:
    """Train, evaluate and save as ``baselines.train.sb3.learn`` does, with RLlib (module docstring)."""
    from baselines.train.rllib_models import actor_of

    log = EvalLog(out, scorer)
    connect(args.address or None, num_cpus=args.num_env_runners + 1)
    stats = observation_stats(args, plan["train"], plan["train_seeds"])
    algo = build(args, plan, reward_scales, stats)

    def save(folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        save_actor(folder / "actor.npz", actor_of(algo.get_module(MODULE)), *stats)
        write_atomic(folder / "args.json", saved_args(args))

    log.evaluate(0, save)  # the starting point: the reference's gains, up to the head's 1 % initial weights
    steps, next_eval, next_save, interrupted = 0, args.eval_every or math.inf, args.save_every, False
    try:
        while steps < args.total_timesteps:
            steps = agent_steps(algo.train())
            if steps >= next_save:
                with ctrl_c_held():  # a Ctrl-C waits until the checkpoint is written
                    algo.save_to_path(str((out / "checkpoint").resolve()))
                next_save += args.save_every
            if steps >= next_eval:
                log.evaluate(steps, save)
                next_eval += args.eval_every
    except KeyboardInterrupt:
        interrupted = True
        tqdm.write("interrupted: saving the policy learned so far")
    algo.save_to_path(str((out / "checkpoint").resolve()))
    if not interrupted and log.rows[-1]["timesteps"] != steps:
        log.evaluate(steps, save)
    algo.stop()
    what = args.algo + (", centralized critic" if args.centralized_critic else "")
    return log.finish(args, plan, steps, f"gains rllib {what}, seed {args.seed}: {', '.join(plan['train'])}",
                      {"interrupted": interrupted, "observation_stats": "fixed: the reference's episodes"},
                      unit="agent steps")  # fmt: skip
