"""Compile and cache the package's numba kernels now: ``python -m baselines.warm``.

The kernels (the plants, the observer, the controllers' per-step code) compile on their first call
and are cached (``cache=True``, in ``envs.robosync.kernel_cache``'s folder), so a fresh clone's or
install's first episode of each kind costs seconds of compiling. This runs one short episode of every built-in policy on a
2-link and a 3-link scenario, on the batched path (one and several envs) and the per-step path, and
steps the PettingZoo and the batched Gymnasium env, and calls the array helpers that no episode
calls (the arms' dynamics over rows, a trajectory, the per-robot observer, the torque features, the
bench's bare kernel), so that what follows (the tests, a tune or a leaderboard run on several
processes) starts from a warm cache instead of compiling the same kernels in every process.
Nothing is written but numba's cache.
"""

from __future__ import annotations

import time
import warnings

import gymnasium
import numpy as np

from agents.learned import torque_features
from agents.observer import HighGainObserver
from baselines.bench.cases import _bare_rk4
from baselines.protocol.episodes import check_scenario, run_episode, run_policy
from baselines.protocol.policies import builtins_for, load_policy
from envs import robosync_v0
from envs.robosync import chain, dynamics
from envs.robosync.episode import Trajectory
from envs.robosync.scenario import PAPER_ROBOTS, Scenario

SCENARIOS = ("nominal", "nominal3")
"""a 2-link and a 3-link scenario: the two plant kernels (the paper's arm, the unrolled 3-link chain)"""
DURATION = 1.2
"""seconds: the shortest episode whose metric window is not empty"""


def warm() -> list[str]:
    """Run what compiles the kernels; returns what it ran, one line each."""
    done = []
    for name in SCENARIOS:
        scenario = check_scenario(name, {"duration": DURATION})
        for spec in builtins_for("v1"):  # the built-ins that run both scenarios (suite v1 holds them)
            factory = load_policy(spec)
            start = time.perf_counter()
            run_policy(spec, factory, name, scenario, [0, 1], {})  # batched (where it can be), two envs
            run_episode(spec, factory, name, scenario, 0, {})  # the per-step path
            done.append(f"{spec:20s} {name:10s} {time.perf_counter() - start:6.1f} s")
        env = robosync_v0.parallel_env(name, duration=0.01)
        env.reset(seed=0)
        while env.agents:
            env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        venv = gymnasium.make_vec("envs:RoboSync-v0", num_envs=16, scenario="nominal", duration=0.01)
        venv.reset(seed=0)
        for _ in range(3):
            venv.step(venv.action_space.sample())
        venv.close()
    start = time.perf_counter()
    _array_helpers()
    done.append(f"{'array helpers':31s} {time.perf_counter() - start:6.1f} s")
    return done


def _array_helpers() -> None:
    """The kernels behind the array helpers that an episode does not call (the tests', the docs' and a
    user's scripts do): the paper arm's and the chain's dynamics over rows, RK4 over rows, a trajectory,
    the per-robot observer, the torque features and the bench's bare kernel."""
    paper = Scenario.preset("paper")
    table = dynamics.param_table(PAPER_ROBOTS)
    links = chain.link_table([chain.ChainParams.from_arm(r) for r in PAPER_ROBOTS])
    x, u = np.full((len(table), 4), 0.1), np.full((len(table), 2), 0.1)
    dynamics.state_derivative(x, u, table)
    dynamics.rk4_advance(x, u, table, paper.physics_dt, 1)
    _bare_rk4(x, u, table, paper.physics_dt, 1)
    chain.state_derivative(x, u, links)
    chain.mass_matrix(x[:, :2], links)
    chain.energy(x, links)
    chain.rk4_chain_advance(x, u, links, paper.physics_dt, 1)
    Trajectory.paper()(0.5)
    HighGainObserver((1, 2), paper.control_dt).update(np.zeros(2))
    obs = np.zeros((paper.n_robots, 2 * paper.n_robots + 6), dtype=np.float32)
    torque_features(obs, np.zeros((paper.n_robots, 2)), paper.coupling_weights, paper.control_dt)


def main() -> int:
    start = time.perf_counter()
    for line in warm():
        print(line, flush=True)
    print(f"kernels compiled and cached in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
