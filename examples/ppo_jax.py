"""PPO on the JAX engine, PureJaxRL-style: rollouts, advantages and updates of every env inside one jit.

One agent commands every robot's torques (the ``RoboSync-v0`` task) through the functional API,
``envs.robosync.jax.world.step_autoreset``; a Gaussian MLP policy, GAE, the clipped objective and
Adam, written in plain JAX (no other dependency). Two choices make it learn: each action is held for
``--repeat`` control steps (a decision every 10 ms: at 1 kHz, with gamma 0.99, the agent would see 0.1 s
ahead and learn torques that pump energy in over the episode), and the policy reads the observation's change
since its last decision beside it (``--velocity``: the env gives positions only). At the end the
deterministic policy is scored on whole episodes of fresh envs, beside zero torque and the paper's
reference controller on the same envs (the mean reward per control step; the reward is minus the tracking and
synchronization errors and the effort, so closer to 0 is better).

    PYTHONPATH=. python examples/ppo_jax.py     # 1e7 control steps, about a minute on 2 CPU cores

It is a template of the loop, not a tuned result; ``docs/jax.md`` has the figures measured with it.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from agents.reference import ReferenceController
from envs.robosync.jax import reference as jr
from envs.robosync.jax import world as jw


@dataclass(frozen=True)
class Args:
    scenario: str = "nominal"
    """the preset trained on"""
    duration: float = 1.0
    """episode length [s]"""
    num_envs: int = 64
    """environments stepped together"""
    num_steps: int = 64
    """decisions per env per update"""
    repeat: int = 10
    """control steps each action is held (it must divide the episode's steps)"""
    velocity: int = 1
    """1: the policy also reads the observation's change since its last decision"""
    total_timesteps: int = 10_000_000
    """control steps in all (of every env)"""
    lr: float = 3e-4
    """Adam's step size"""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    """PPO's ratio clip"""
    epochs: int = 4
    minibatches: int = 4
    reward_scale: float = 100.0
    """rewards are -dt (errors): scaled up so that the value targets are of order one"""
    log_std: float = -1.5
    """the policy's initial log standard deviation (of actions in units of the torque limit)"""
    eval_envs: int = 256
    """fresh envs of the final scoring"""
    seed: int = 0


def parse() -> Args:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, default in Args.__dataclass_fields__.items():
        p.add_argument("--" + name.replace("_", "-"), type=type(default.default), default=default.default)
    return Args(**vars(p.parse_args()))


def init_mlp(key, sizes):
    layers = []
    for k, (m, n) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        layers.append((jax.random.normal(k, (m, n)) * jnp.sqrt(2.0 / m), jnp.zeros(n)))
    return layers


def mlp(layers, x):
    for w, b in layers[:-1]:
        x = jnp.tanh(x @ w + b)
    w, b = layers[-1]
    return x @ w + b


def policy(net, obs):
    """Mean action (in [-1, 1] x torque limit after clipping), log std, value."""
    return mlp(net["pi"], obs), net["log_std"], mlp(net["v"], obs)[..., 0]


def log_prob(mean, log_std, a):
    return jnp.sum(-0.5 * ((a - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)


def adam(grads, opt, lr, b1=0.9, b2=0.999, eps=1e-8):
    m, v, t = opt
    t = t + 1
    m = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, m, grads)
    v = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, v, grads)
    step = jax.tree.map(lambda m, v: lr * (m / (1 - b1**t)) / (jnp.sqrt(v / (1 - b2**t)) + eps), m, v)
    return step, (m, v, t)


def make_train(args: Args):
    params = jw.make_params(args.scenario, "float32", duration=args.duration)
    n_act, limit, n_obs = params.n_robots * params.n_joints, params.scenario.torque_limit, params.obs_size
    if params.scenario.n_steps % args.repeat:
        raise ValueError(f"--repeat must divide the episode's {params.scenario.n_steps} control steps, "
                         f"got {args.repeat}")  # fmt: skip
    env_step = jax.vmap(jw.step_autoreset)
    n_updates = args.total_timesteps // (args.num_envs * args.num_steps * args.repeat)

    def features(obs, last):
        """The policy's input: the observation, and (``--velocity``) its change since ``last``'s (x 100 / repeat:
        about unit scale)."""
        if not args.velocity:
            return obs
        return jnp.concatenate([obs, (obs - last[..., :n_obs]) * (100.0 / args.repeat)], -1)

    def held(step, states, torque, keys):
        """``args.repeat`` control steps of one action: the last observation, the mean reward, done."""

        def body(states, key):
            states, obs, reward, done = step(states, torque, key)
            return states, (obs, reward, done)

        states, (obs, reward, done) = jax.lax.scan(body, states, keys)
        return states, obs[-1], reward.mean(0), done.any(0)

    def rollout(carry, _):
        net, states, x, key = carry
        key, k_act, k_reset = jax.random.split(key, 3)
        mean, log_std, value = policy(net, x)
        action = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
        torque = jnp.clip(action, -1.0, 1.0) * limit
        keys = jax.random.split(k_reset, (args.repeat, args.num_envs))
        states, obs, reward, done = held(env_step, states, torque, keys)
        # episodes end on a decision (repeat divides their steps): a fresh one's first input has no change
        next_x = features(obs, jnp.where(done[:, None], obs, x[:, :n_obs]))
        step = (x, action, log_prob(mean, log_std, action), value, reward * args.reward_scale, done)
        return (net, states, next_x, key), step

    def loss(net, batch):
        obs, action, old_logp, adv, target = batch
        mean, log_std, value = policy(net, obs)
        ratio = jnp.exp(log_prob(mean, log_std, action) - old_logp)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - args.clip, 1 + args.clip) * adv).mean()
        return pg + 0.5 * ((value - target) ** 2).mean()

    def update(carry, _):
        net, opt, states, obs, key = carry
        (net, states, obs, key), (o, a, logp, value, reward, done) = jax.lax.scan(
            rollout, (net, states, obs, key), None, length=args.num_steps
        )
        _, _, last_value = policy(net, obs)

        def gae(next_, x):
            adv, next_value = next_
            r, v, d = x
            delta = r + args.gamma * next_value * (1 - d) - v
            adv = delta + args.gamma * args.gae_lambda * (1 - d) * adv
            return (adv, v), adv

        _, adv = jax.lax.scan(gae, (jnp.zeros_like(last_value), last_value), (reward, value, done), reverse=True)
        batch = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), (o, a, logp, adv, adv + value))

        def epoch(carry, k):
            net, opt = carry
            perm = jax.random.permutation(k, batch[0].shape[0]).reshape(args.minibatches, -1)

            def minibatch(carry, idx):
                net, opt = carry
                grads = jax.grad(loss)(net, jax.tree.map(lambda x: x[idx], batch))
                step, opt = adam(grads, opt, args.lr)
                return (jax.tree.map(lambda p, s: p - s, net, step), opt), None

            return jax.lax.scan(minibatch, (net, opt), perm)[0], None

        key, k_epochs = jax.random.split(key)
        (net, opt), _ = jax.lax.scan(epoch, (net, opt), jax.random.split(k_epochs, args.epochs))
        return (net, opt, states, obs, key), reward.mean() / args.reward_scale

    @jax.jit
    def train(key):
        k_net, k_pi, k_env, key = jax.random.split(key, 4)
        n_in = n_obs * (1 + args.velocity)
        net = {"pi": init_mlp(k_net, (n_in, 64, 64, n_act)), "v": init_mlp(k_pi, (n_in, 64, 64, 1)),
               "log_std": jnp.full(n_act, args.log_std)}  # fmt: skip
        net["pi"][-1] = (net["pi"][-1][0] * 0.01, net["pi"][-1][1])
        opt = (jax.tree.map(jnp.zeros_like, net), jax.tree.map(jnp.zeros_like, net), 0)
        states = jw.reset_batch(jax.random.split(k_env, args.num_envs), params)
        obs = jax.vmap(jw.observation)(states)
        (net, *_), rewards = jax.lax.scan(update, (net, opt, states, features(obs, obs), key), None, length=n_updates)
        return net, rewards

    cp = jr.controller_params(ReferenceController(params.scenario), params.scenario)

    @jax.jit
    def score(net, key):
        """Mean reward per control step over one whole episode of ``args.eval_envs`` fresh envs: the deterministic
        policy, zero torque, and the reference controller on the same envs."""
        states = jw.reset_batch(jax.random.split(key, args.eval_envs), params)
        obs = jax.vmap(jw.observation)(states)
        step = lambda s, u, _: jax.vmap(jw.step)(s, u)  # noqa: E731 - no autoreset: one episode each

        def decide(carry, _):
            states, x = carry
            torque = jnp.clip(policy(net, x)[0], -1.0, 1.0) * limit
            states, obs, reward, _ = held(step, states, torque, jnp.arange(args.repeat))
            return (states, features(obs, x)), reward

        n_decisions = params.scenario.n_steps // args.repeat
        learned = jax.lax.scan(decide, (states, features(obs, obs)), None, length=n_decisions)[1].mean()
        zeros = jnp.zeros((args.eval_envs, n_act))
        zero = held(step, states, zeros, jnp.arange(params.scenario.n_steps))[2].mean()
        reference = jr.closed_loop(states, cp, params.scenario.n_steps, record=False)[1].mean()
        return learned, zero, reference

    return train, score, n_updates


def main() -> None:
    args = parse()
    try:
        train, score, n_updates = make_train(args)
    except ValueError as e:
        raise SystemExit(f"ppo_jax.py: error: {e}") from None
    if n_updates < 1:
        raise SystemExit(f"--total-timesteps {args.total_timesteps} is less than one update "
                         f"({args.num_envs * args.num_steps * args.repeat} control steps)")  # fmt: skip
    start = time.perf_counter()
    net, rewards = jax.block_until_ready(train(jax.random.key(args.seed)))
    wall = time.perf_counter() - start
    for k, r in enumerate(rewards.tolist()):
        if n_updates <= 20 or k % max(1, n_updates // 20) == 0 or k == n_updates - 1:
            print(f"update {k + 1}/{n_updates} return {r:.6f} (mean reward per step, exploring)")
    steps = n_updates * args.num_envs * args.num_steps * args.repeat
    print(f"{steps} env steps in {wall:.1f} s (compile included): {steps / wall:.0f} env steps/s")
    # fresh envs from a key training never drew from (its keys all descend from key(seed))
    learned, zero, reference = (float(x) for x in score(net, jax.random.key(10_000 + args.seed)))
    print(f"score on {args.eval_envs} fresh episodes (mean reward per step): PPO {learned:.6f}, zero torque "
          f"{zero:.6f}, reference controller {reference:.6f}")  # fmt: skip


if __name__ == "__main__":
    main()
