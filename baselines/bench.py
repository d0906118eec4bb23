"""Benchmark: environment steps per second beside Gymnasium's Acrobot-v1, measured in the same run.

Acrobot-v1 is a 2-link arm integrated with RK4 in pure Python/NumPy: the natural yardstick for
one robosync arm. Each figure is the median over ``--rounds`` interleaved rounds of ``--steps``
steps with pre-sampled actions (episodes reset as they end, outside the timed region for
robosync, inside for Acrobot as Gymnasium does it). Quote the ratios: this machine is shared.
"""

from __future__ import annotations

import json
import time

import gymnasium
import numpy as np

from envs import robosync_v0

SCENARIOS = (("parallel, 4 robots", "nominal"), ("parallel, 16 robots", "ring16"))


def add_parser(p) -> None:
    p.add_argument("--steps", type=int, default=20_000, help="steps per round and case (default 20000)")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds; the median is reported (default 5)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def _acrobot(steps: int, rng: np.random.Generator) -> float:
    env = gymnasium.make("Acrobot-v1").unwrapped  # no wrappers: the bare simulation, as ours
    env.reset(seed=0)
    actions = rng.integers(0, 3, steps)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, _, _ = env.step(a)
        if terminated:
            env.reset()
    return steps / (time.perf_counter() - start)


def _parallel(scenario: str, steps: int, rng: np.random.Generator, policy=None) -> tuple[float, float]:
    """(steps/s of env.step, mean seconds of policy.act) with random torques or ``policy``."""
    env = robosync_v0.parallel_env(scenario)
    n = env.scenario.n_robots
    actions = rng.uniform(-5, 5, (steps, n, 2)).astype(np.float32)
    obs, _ = env.reset(seed=0)
    if policy is not None:
        policy = policy(env)
        policy.reset(seed=0)
    step_time = act_time = 0.0
    agents = env.possible_agents
    for k in range(steps):
        if not env.agents:
            obs, _ = env.reset()
            if policy is not None:
                policy.reset()
        if policy is None:
            act = dict(zip(agents, actions[k]))
        else:
            t0 = time.perf_counter()
            act = policy.act(obs)
            act_time += time.perf_counter() - t0
        t0 = time.perf_counter()
        obs, *_ = env.step(act)
        step_time += time.perf_counter() - t0
    return steps / step_time, act_time / steps


def measure(steps: int = 20_000, rounds: int = 5) -> dict:
    from agents.reference import ReferenceController

    rng = np.random.default_rng(0)
    _parallel("nominal", 200, rng, ReferenceController.from_env)  # compile / warm caches
    _parallel("ring16", 200, rng)
    _acrobot(200, rng)
    rows: dict[str, list[float]] = {"Acrobot-v1": []}
    rows.update({label: [] for label, _ in SCENARIOS})
    rows["parallel, 4 robots, reference controller"] = []
    act_us = []
    for _ in range(rounds):
        rows["Acrobot-v1"].append(_acrobot(steps, rng))
        for label, scenario in SCENARIOS:
            rows[label].append(_parallel(scenario, steps, rng)[0])
        sps, act = _parallel("nominal", steps, rng, ReferenceController.from_env)
        rows["parallel, 4 robots, reference controller"].append(sps)
        act_us.append(act * 1e6)
    med = {k: float(np.median(v)) for k, v in rows.items()}
    base = med["Acrobot-v1"]
    step_us = 1e6 / med["parallel, 4 robots, reference controller"]
    return {
        "steps_per_s": med,
        "ratio_to_acrobot": {k: v / base for k, v in med.items()},
        "reference_act_us": float(np.median(act_us)),
        "env_step_us_4_robots": step_us,
        "act_over_step": float(np.median(act_us)) / step_us,
        "steps": steps,
        "rounds": rounds,
    }


def run(args) -> int:
    if args.steps < 100 or args.rounds < 1:
        raise ValueError(f"--steps must be >= 100 and --rounds >= 1, got {args.steps}, {args.rounds}")
    res = measure(args.steps, args.rounds)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"median of {args.rounds} interleaved rounds of {args.steps} steps\n")
    print(f"| {'case':<42} | {'steps/s':>9} | {'x Acrobot-v1':>12} |")
    print(f"|{'-' * 44}|{'-' * 11}|{'-' * 14}|")
    for k, v in res["steps_per_s"].items():
        print(f"| {k:<42} | {v:>9.0f} | {res['ratio_to_acrobot'][k]:>12.2f} |")
    print(
        f"\nreference controller act(): {res['reference_act_us']:.1f} us per call, "
        f"env step {res['env_step_us_4_robots']:.1f} us (act/step = {res['act_over_step']:.2f})"
    )
    return 0
