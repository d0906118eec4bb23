"""PPO on the JAX engine, PureJaxRL-style: rollouts, advantages and updates of every env inside one jit.

One agent commands every robot's torques (the ``RoboSync-v0`` task) through the functional API,
``envs.robosync.jax.world.step_autoreset``; a Gaussian MLP policy, GAE, the clipped objective and
Adam, written in plain JAX (no other dependency). On 2 CPU cores the default budget (196,608 env steps)
runs in about 25 s, compile included. It shows the loop; it does not learn the task yet: at the default
budget the mean reward per step falls 7-14x below the untrained policy's (``--lr 0``) at the same point
of the episode (updates 31 and 47: -1.38 and -1.17 against -0.10 and -0.17). The envs reset together, so the printed figure
follows the episode's phase: compare updates about 16 apart (an episode of 1 s is 15.6 updates of 64 steps).

    PYTHONPATH=. python examples/ppo_jax.py --total-timesteps 200000
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp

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
    """steps per env per update"""
    total_timesteps: int = 200_000
    """env steps in all"""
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
    n_act, limit = params.n_robots * params.n_joints, params.scenario.torque_limit
    env_step = jax.vmap(jw.step_autoreset)
    n_updates = args.total_timesteps // (args.num_envs * args.num_steps)

    def rollout(carry, _):
        net, states, obs, key = carry
        key, k_act, k_reset = jax.random.split(key, 3)
        mean, log_std, value = policy(net, obs)
        action = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
        torque = jnp.clip(action, -1.0, 1.0) * limit
        states, next_obs, reward, done = env_step(states, torque, jax.random.split(k_reset, args.num_envs))
        step = (obs, action, log_prob(mean, log_std, action), value, reward * args.reward_scale, done)
        return (net, states, next_obs, key), step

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
        net = {"pi": init_mlp(k_net, (params.obs_size, 64, 64, n_act)), "v": init_mlp(k_pi, (params.obs_size, 64, 64, 1)),
               "log_std": jnp.full(n_act, -1.0)}  # fmt: skip
        net["pi"][-1] = (net["pi"][-1][0] * 0.01, net["pi"][-1][1])
        opt = (jax.tree.map(jnp.zeros_like, net), jax.tree.map(jnp.zeros_like, net), 0)
        states = jw.reset_batch(jax.random.split(k_env, args.num_envs), params)
        obs = jax.vmap(jw.observation)(states)
        _, rewards = jax.lax.scan(update, (net, opt, states, obs, key), None, length=n_updates)
        return rewards

    return train, n_updates


def main() -> None:
    args = parse()
    train, n_updates = make_train(args)
    start = time.perf_counter()
    rewards = jax.block_until_ready(train(jax.random.key(args.seed)))
    wall = time.perf_counter() - start
    for k, r in enumerate(rewards.tolist()):
        if n_updates <= 20 or k % max(1, n_updates // 20) == 0 or k == n_updates - 1:
            print(f"update {k + 1}/{n_updates} return {r:.6f} (mean reward per step)")
    steps = n_updates * args.num_envs * args.num_steps
    print(f"{steps} env steps in {wall:.1f} s (compile included): {steps / wall:.0f} env steps/s")


if __name__ == "__main__":
    main()
