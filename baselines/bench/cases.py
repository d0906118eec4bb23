"""The cases of ``robosync bench`` (the package's docstring says what each measures): the PettingZoo, batched,
gains and bare-kernel timings beside Acrobot-v1 and VMAS, ``--profile``'s split of a step, ``--eval`` and ``--soak``."""

from __future__ import annotations

import os
import sys
import time

import gymnasium
import numba
import numpy as np
from tqdm import tqdm

import envs  # noqa: F401 - registers the envs
from agents.reference import ReferenceController
from agents.tuned import SUITE_GAINS, read_set
from baselines.protocol.episodes import SEED_SETS, check_scenario, run_episode, run_policy
from baselines.protocol.policies import load_policy
from baselines.tune import gains_factory
from envs import robosync_v0
from envs.robosync.actuator import SERVO_DRIVE
from envs.robosync.dynamics import rk4_advance, rk4_robot
from envs.robosync.network import Network
from envs.robosync.parallel import RowStacker
from envs.robosync.scenario import Scenario
from envs.robosync.suites import SUITES

SCENARIOS = (("parallel, 4 robots", "nominal"), ("parallel, 16 robots", "ring16"))
THREE_LINK = "batched torque env, 1024 x 4 3-link robots"
ACTUATED = "batched torque env, 1024 x 4 robots, servo actuator"
RING, NETWORKED = "batched torque env, 256 x 16 robots (ring16)", "batched torque env, 256 x 16 robots, networked"
NETWORK = Network(latency_steps=20, jitter_steps=10, loss=0.02, burst_enter=0.01, burst_exit=0.2, failure_rate=0.5,
                  recovery_rate=2.0)  # fmt: skip
"""the network of the networked case: every mechanism on (``envs.robosync.network``)"""
BATCH_SIZES = (1, 64, 1024)
LONG = 1e6  # [s] episodes that do not end inside a timing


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


def _steps_for(n_envs: int, budget: int) -> int:
    """Steps of a batch of ``n_envs`` x 4 robots worth about ``budget`` single-env steps of work."""
    return max(20, budget * 4 // (n_envs * 4))


def batched_rate(n_envs: int, steps: int, rng: np.random.Generator, scenario: str = "nominal", **overrides) -> float:
    """Env steps/s of the batched torque env (``scenario`` with Scenario field ``overrides``; random torques)."""
    vec = gymnasium.make_vec("envs:RoboSync-v0", num_envs=n_envs, scenario=scenario, duration=LONG, **overrides)
    vec.reset(seed=0)
    actions = rng.uniform(-1, 1, (8, *vec.action_space.shape)).astype(np.float32)
    vec.step(actions[0])
    start = time.perf_counter()
    for k in range(steps):
        vec.step(actions[k % 8])
    return steps / (time.perf_counter() - start)


@numba.njit(cache=True, parallel=True)
def _bare_rk4(x, u, P, h, n_sub):
    for i in numba.prange(x.shape[0]):
        rk4_robot(x[i], u[i, 0], u[i, 1], P[i], h, n_sub)


def _bare(n_robots: int, steps: int, rng: np.random.Generator) -> float:
    """Control periods/s of the bare RK4 kernel (4 substeps of 0.25 ms) over ``n_robots`` robots."""
    sc = Scenario.preset("nominal")
    P = np.tile(sc.robots[0].row(), (n_robots, 1))
    x = np.zeros((n_robots, 4))
    x[:, :2] = rng.uniform(-1, 1, (n_robots, 2))
    u = rng.uniform(-1, 1, (n_robots, 2))
    _bare_rk4(x, u, P, sc.physics_dt, sc.substeps)
    start = time.perf_counter()
    for _ in range(steps):
        _bare_rk4(x, u, P, sc.physics_dt, sc.substeps)
    return steps / (time.perf_counter() - start)


def vmas_rate(steps: int, n_envs: int = 1024, device: str = "cpu") -> float | None:
    """Env steps/s of VMAS ``transport`` (4 agents, ``n_envs`` envs, on torch's ``device``), or None without
    vmas."""
    try:
        import torch
        import vmas
    except ImportError:
        return None
    env = vmas.make_env("transport", num_envs=n_envs, device=device, continuous_actions=True, n_agents=4, seed=0)
    env.reset()
    g = torch.Generator().manual_seed(0)
    actions = [[(torch.rand(n_envs, 2, generator=g) * 2 - 1).to(device) for _ in env.agents] for _ in range(8)]
    env.step(actions[0])
    _synchronize(device)
    start = time.perf_counter()
    for k in range(steps):
        env.step(actions[k % 8])
    _synchronize(device)
    return steps / (time.perf_counter() - start)


def _synchronize(device: str) -> None:
    """Wait for torch's queued work on a CUDA ``device`` (a timing's ends)."""
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize(device)


def _gains(n_envs: int | None, decisions: int, rng: np.random.Generator) -> float:
    """Decisions/s of the gains env: ``None`` = the one-env ``RoboSyncGains-v0``, else the batch."""
    if n_envs is None:
        env = gymnasium.make("envs:RoboSyncGains-v0", scenario="nominal", duration=LONG).unwrapped
        env.reset(seed=0)
        actions = rng.uniform(-1, 1, (decisions, 4)).astype(np.float32)
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        return decisions / (time.perf_counter() - start)
    vec = gymnasium.make_vec("envs:RoboSyncGains-v0", num_envs=n_envs, scenario="nominal", duration=LONG)
    vec.reset(seed=0)
    steps = max(3, decisions // n_envs)
    actions = rng.uniform(-1, 1, (steps + 1, n_envs, 4)).astype(np.float32)
    vec.step(actions[0])
    start = time.perf_counter()
    for a in actions[1:]:
        vec.step(a)
    return steps * n_envs / (time.perf_counter() - start)


def measure(steps: int = 20_000, rounds: int = 3, vmas: bool = True) -> dict:
    rng = np.random.default_rng(0)
    # compile / warm caches
    _parallel("nominal", 200, rng, ReferenceController.from_env)
    _parallel("ring16", 200, rng)
    _acrobot(200, rng)
    for n in BATCH_SIZES:
        batched_rate(n, 2, rng)
    batched_rate(1024, 2, rng, "nominal3")
    batched_rate(1024, 2, rng, actuator=SERVO_DRIVE)
    batched_rate(256, 2, rng, "ring16", network=NETWORK)
    _bare(8, 2, rng)
    _gains(None, 2, rng)
    _gains(64, 64, rng)
    rows: dict[str, list[float]] = {}
    robot_rows: dict[str, list[float]] = {}

    def add(label: str, value: float | None, robots: int) -> None:
        if value is not None:
            rows.setdefault(label, []).append(value)
            robot_rows.setdefault(label, []).append(value * robots)

    act_us = []
    use_vmas = vmas and vmas_rate(2) is not None
    for _ in tqdm(range(rounds), desc="bench rounds", unit="round"):
        add("Acrobot-v1", _acrobot(steps, rng), 1)
        for label, scenario in SCENARIOS:
            add(label, _parallel(scenario, steps, rng)[0], 16 if scenario == "ring16" else 4)
        sps, act = _parallel("nominal", steps, rng, ReferenceController.from_env)
        add("parallel, 4 robots, reference controller", sps, 4)
        act_us.append(act * 1e6)
        for n in BATCH_SIZES:
            add(f"batched torque env, {n} x 4 robots", batched_rate(n, _steps_for(n, steps // 2), rng), 4 * n)
        add(THREE_LINK, batched_rate(1024, _steps_for(1024, steps // 2), rng, "nominal3"), 4096)
        add(ACTUATED, batched_rate(1024, _steps_for(1024, steps // 2), rng, actuator=SERVO_DRIVE), 4096)
        add(RING, batched_rate(256, _steps_for(1024, steps // 2), rng, "ring16"), 4096)
        add(NETWORKED, batched_rate(256, _steps_for(1024, steps // 2), rng, "ring16", network=NETWORK), 4096)
        add("bare RK4 kernel, 1024 x 4 robots", _bare(4096, _steps_for(1024, steps // 2), rng), 4096)
        if use_vmas:
            add("VMAS transport, 1024 envs x 4 agents", vmas_rate(max(20, steps // 400)), 4096)
        add("gains env, one env (decisions)", _gains(None, max(20, steps // 200), rng), 1)
        add("batched gains env, 64 envs (decisions)", _gains(64, max(64, steps // 20), rng), 1)
    med = {k: float(np.median(v)) for k, v in rows.items()}
    robot = {k: float(np.median(v)) for k, v in robot_rows.items()}
    base = med["Acrobot-v1"]
    b1024 = robot["batched torque env, 1024 x 4 robots"]
    ratios = {
        "batched 1024 / bare kernel (robot-steps)": b1024 / robot["bare RK4 kernel, 1024 x 4 robots"],
        "batched 1024, 3-link / 2-link arms (robot-steps)": robot[THREE_LINK] / b1024,
        "batched 1024, servo actuator / instant (robot-steps)": robot[ACTUATED] / b1024,
        "batched ring16, network on / off (robot-steps)": robot[NETWORKED] / robot[RING],
        "batched gains 64 / one-env gains (decisions)": med["batched gains env, 64 envs (decisions)"]
        / med["gains env, one env (decisions)"],
    }
    if use_vmas:
        ratios["batched 1024 / VMAS transport (agent-steps)"] = b1024 / robot["VMAS transport, 1024 envs x 4 agents"]
    step_us = 1e6 / med["parallel, 4 robots, reference controller"]
    return {
        "steps_per_s": med,
        "robot_steps_per_s": robot,
        "ratio_to_acrobot": {k: v / base for k, v in med.items() if "decisions" not in k},
        "ratios": ratios,
        "reference_act_us": float(np.median(act_us)),
        "env_step_us_4_robots": step_us,
        "act_over_step": float(np.median(act_us)) / step_us,
        "steps": steps,
        "rounds": rounds,
        "threads": numba.get_num_threads(),
    }


def _step_parts(scenario: str, steps: int, rng: np.random.Generator) -> dict:
    """Timers (each a call: microseconds per step over ``steps`` steps) of the PettingZoo env's step and its parts,
    each timed on its own over the same pre-sampled random torques from the same reset: the whole ``step``, the
    one-env kernel call (``World.step_one`` on the stacked torques), the RK4 of the env's robots alone
    (``dynamics.rk4_advance`` over the same parameter rows), stacking the actions dict (``parallel.RowStacker``, as
    the step does) and the agents' outputs (``SyncTask.outputs``)."""
    env = robosync_v0.parallel_env(scenario, duration=LONG)
    n, agents = env.scenario.n_robots, env.possible_agents
    torques = rng.uniform(-5, 5, (steps, n, env.scenario.n_joints)).astype(np.float32)
    actions = [dict(zip(agents, a)) for a in torques]
    task, world, sc = env.task, env.task.world, env.scenario
    env.reset(seed=0)
    x0, table, u = world.x[0].copy(), world.tables[0, 0].copy(), torques.astype(np.float64)

    def rk4():
        x = x0.copy()  # from the reset state each round, under the same torques: tanh's cost depends on the speeds
        for k in range(steps):
            rk4_advance(x, u[k], table, sc.physics_dt, sc.substeps)

    def timer(run, reset: bool = True):
        def timed() -> float:
            if reset:
                env.reset(seed=0)
            start = time.perf_counter()
            run()
            return (time.perf_counter() - start) / steps * 1e6

        return timed

    def each(call, items):
        """``call`` on every item, each result dropped as a real step drops it (a list of 3000 steps' outputs kept
        alive would charge the allocator's growth to the part that made them)."""

        def run():
            for item in items:
                call(item)

        return run

    return {
        "step": timer(each(env.step, actions)),
        "kernel call": timer(each(world.step_one, torques)),
        "of which RK4": timer(rk4, reset=False),
        "actions -> array": timer(each(RowStacker(agents, (n, sc.n_joints)), actions)),
        "outputs": timer(each(lambda _: task.outputs(agents), actions)),
    }


def profile(steps: int = 20_000, rounds: int = 3) -> dict:
    """Where a PettingZoo step's time goes (:func:`_step_parts`, 4 and 16 robots; ``rest`` is the step less the
    kernel call, the actions and the outputs) beside Acrobot-v1's step, and the step time that 1.2x Acrobot's
    steps/s asks for; each figure the median of ``rounds`` interleaved rounds."""
    rng = np.random.default_rng(0)
    cases = {label: _step_parts(scenario, steps, rng) for label, scenario in SCENARIOS}
    for _, scenario in SCENARIOS:  # compile / warm caches
        for part in _step_parts(scenario, 200, rng).values():
            part()
    _acrobot(200, rng)
    acrobot, times = [], {label: {part: [] for part in parts} for label, parts in cases.items()}
    for _ in range(rounds):
        acrobot.append(1e6 / _acrobot(steps, rng))
        for label, parts in cases.items():
            for part, timed in parts.items():
                times[label][part].append(timed())
    split = {label: {part: float(np.median(v)) for part, v in parts.items()} for label, parts in times.items()}
    for parts in split.values():
        parts["rest"] = parts["step"] - parts["kernel call"] - parts["actions -> array"] - parts["outputs"]
    acrobot_us = float(np.median(acrobot))
    return {"acrobot_step_us": acrobot_us, "step_us_for_1.2x": acrobot_us / 1.2, "split_us": split,
            "steps": steps, "rounds": rounds}  # fmt: skip


def evaluation() -> dict:
    """Wall seconds of the per-step path (one episode at a time through the PettingZoo env) and of the
    batched one (each scenario's seeds as one world) for the ``reference`` and ``tuned`` rows of the
    v0 board and for one tune trial (the tuned gains, 3 dev seeds), in one process, interleaved per
    scenario so both see the same load; the records are checked equal (but ``wall_s``)."""
    committed = read_set(SUITE_GAINS)  # the tuned set, as it runs on the board
    jobs = {
        "board rows reference + tuned (160 episodes)": [
            (p, load_policy(p), SEED_SETS["test"]) for p in ("reference", "tuned")
        ],
        "tune trial (8 scenarios x 3 dev seeds)": [("trial", gains_factory(committed), (0, 1, 2))],
    }
    run_policy(
        "reference", load_policy("reference"), "nominal", check_scenario("nominal", {"duration": 1.5}), [0, 1], {}
    )  # compiles both loop kernels
    out = {}
    for label, policies in jobs.items():
        per_step = batched = 0.0
        for name in tqdm(SUITES["v0"].names, desc=label, unit="scenario"):
            sc = check_scenario(name, {})
            for spec, factory, seeds in policies:
                t0 = time.perf_counter()
                alone = [run_episode(spec, factory, name, sc, seed, {}) for seed in seeds]
                t1 = time.perf_counter()
                together = run_policy(spec, factory, name, sc, seeds, {})
                t2 = time.perf_counter()
                per_step, batched = per_step + t1 - t0, batched + t2 - t1
                for a, b in zip(alone, together):
                    a.pop("wall_s"), b.pop("wall_s")
                    if a != b:
                        raise AssertionError(f"{spec} on {name} seed {a['seed']}: batched record differs")
        out[label] = {"per_step_s": per_step, "batched_s": batched, "speedup": per_step / batched}
    return out


def _rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def soak(steps: int = 1_000_000) -> dict:
    """Resident memory [MB] before and after ``steps`` steps of the single env and of a batch of 64."""
    out = {}
    env = robosync_v0.parallel_env("noisy")
    env.reset(seed=0)
    act = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    for _ in range(2000):  # compile and settle
        env.step(act) if env.agents else env.reset()
    start = _rss_mb()
    for _ in tqdm(range(steps), desc="soak: single env", unit="step", mininterval=2):
        if not env.agents:
            env.reset()
        env.step(act)
    out["single env"] = (start, _rss_mb())
    vec = gymnasium.make_vec("envs:RoboSync-v0", num_envs=64, scenario="noisy")
    vec.reset(seed=0)
    zeros = np.zeros((64, 8), np.float32)
    for _ in range(2000):
        vec.step(zeros)
    start = _rss_mb()
    for _ in tqdm(range(steps // 64), desc="soak: batched env (64)", unit="step", mininterval=2):
        vec.step(zeros)
    out["batched env, 64 envs"] = (start, _rss_mb())
    return out


XLA_CPU_FUSION = "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
"""XLA's multi-output loop fusion on the CPU (off by default in jaxlib 0.10.2; an XLA flag, so only before JAX
starts): the JAX step at N = 8192 ran 1.2-1.3x faster with it (``docs/jax.md``)"""


def host_devices(count: int | None = None) -> None:
    """Ask XLA for ``count`` CPU devices (default: one per numba thread; ``--xla_force_host_platform_device_count``),
    so that the JAX cases can split the batch over the cores as numba's threads split it: XLA runs an element-wise
    program of one device on one core; and for :data:`XLA_CPU_FUSION` unless ``XLA_FLAGS`` sets
    ``xla_backend_extra_options`` itself. Only before JAX is imported (afterwards: the devices and flags it has)."""
    flag = "--xla_force_host_platform_device_count"
    count = numba.get_num_threads() if count is None else count
    if "jax" in sys.modules:
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if flag not in flags:
        flags = f"{flags} {flag}={count}"
    if "xla_backend_extra_options" not in flags:
        flags = f"{flags} {XLA_CPU_FUSION}"
    os.environ["XLA_FLAGS"] = flags.strip()
