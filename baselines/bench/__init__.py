"""Benchmark: steps per second of the robosync envs beside Gymnasium's Acrobot-v1 and VMAS, in one run.

Acrobot-v1 is a 2-link arm integrated with RK4 in pure Python/NumPy: the natural yardstick for
one robosync arm. Every figure is the median over ``--rounds`` interleaved rounds with pre-sampled
actions (episodes reset as they end, outside the timed region for robosync's single envs, inside
for Acrobot as Gymnasium does it; the batched envs run long episodes). Quote the ratios: this
machine is shared, and every case of a round sees the same load.

Cases: the PettingZoo env (4 and 16 robots, random torques; 4 robots with the reference
controller in the loop), the batched torque env (``gymnasium.make_vec("envs:RoboSync-v0")``) at
``N = 1, 64, 1024`` envs of 4 robots, the same at ``N = 1024`` with 3-link arms (``nominal3``: the
generic n-link kernel, reported as a ratio of robot-steps to the 2-link figure) and with the servo actuator
(``envs.robosync.actuator.SERVO_DRIVE``: current-loop lag, ripple and torque noise; the same ratio), a bare loop of the
same RK4 kernel over ``1024 x 4`` robots (on every core, as the batched env), ``256 x 16`` robots of
``ring16`` without and with a network (:data:`NETWORK`, reported as the ratio of their robot-steps), VMAS ``transport`` (4 agents, 1024 envs, CPU; when ``vmas`` is
installed) and the gains env, one env against the batched one at ``N = 64`` (decisions/s).
``--profile`` instead splits a PettingZoo step (4 and 16 robots) into the kernel call (and its RK4), the
actions dict -> array and the agents' outputs, beside Acrobot-v1's step. ``--soak`` instead runs 1e6 steps of the single and of the batched env and reports the resident
memory at the start and the end. ``--jax`` instead measures the JAX engine (``envs.robosync.jax``,
the ``[jax]`` extra): robot-steps/s at ``N = 1024, 8192, 65536`` envs of 4 robots (``nominal``, random
torques) in float32 and float64, on one CPU device, with the batch split over one CPU device per numba
thread, and on a GPU when JAX sees one, beside the numba batched env (and VMAS ``transport`` when
installed) at the same ``N``, interleaved rounds; then the rates of the plant's elementary functions
(``docs/jax.md``). ``--jax-sizes`` and ``--jax-platforms`` choose the ``N`` and where JAX runs (``gpu``: a GPU's rows
alone, beside the numba env's and VMAS's on CUDA); ``--save FILE`` writes any mode's figures as JSON.
"""

from __future__ import annotations

import json
from pathlib import Path

from baselines.bench.cases import evaluation, host_devices, measure, profile, soak


def add_parser(p) -> None:
    p.add_argument("--steps", type=int, default=20_000, help="steps per round of the single-env cases (default 20000)")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the median is reported (default 3)")
    p.add_argument("--no-vmas", action="store_true", help="leave VMAS out even when it is installed")
    p.add_argument(
        "--soak", action="store_true", help="1e6 steps of the single and the batched env; memory at start and end"
    )
    p.add_argument(
        "--eval",
        action="store_true",
        help="instead: the reference and tuned rows of the v0 board (test seeds) and a tune trial (3 dev seeds), "
        "per-step path against batched worlds, records compared",
    )
    p.add_argument(
        "--jax",
        action="store_true",
        help="instead: robot-steps/s of the JAX engine (float32, float64; CPU, and a GPU when JAX sees one) at "
        "N = 1024, 8192, 65536 beside the numba batched env and VMAS at the same N (needs the [jax] extra)",
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="instead: where a PettingZoo step's time goes (4 and 16 robots: kernel call, its RK4, actions dict -> "
        "array, the agents' outputs, the rest) beside Acrobot-v1's step",
    )
    p.add_argument(
        "--jax-sizes",
        default=None,
        metavar="N,N,...",
        help="with --jax: the env counts, comma-separated (default 1024,8192,65536; a GPU fills at larger N)",
    )
    p.add_argument(
        "--jax-platforms",
        default=None,
        metavar="P,P",
        help="with --jax: where JAX runs, cpu and/or gpu, comma-separated (default both; gpu: its rows only where "
        "JAX sees one)",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--save", metavar="FILE", help="also write the figures as JSON to FILE")


def _sizes(text: str) -> tuple[int, ...]:
    """``--jax-sizes``: env counts, comma-separated."""
    try:
        sizes = tuple(int(x) for x in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise ValueError(f"--jax-sizes must be env counts >= 1, comma-separated (e.g. 1024,8192), got {text!r}")
    return sizes


def _platforms(text: str) -> tuple[str, ...]:
    """``--jax-platforms``: cpu and/or gpu, comma-separated."""
    platforms = tuple(text.split(","))
    if not set(platforms) <= {"cpu", "gpu"}:
        raise ValueError(f"--jax-platforms must be cpu and/or gpu, comma-separated, got {text!r}")
    return platforms


def run(args) -> int:
    if args.steps < 100 or args.rounds < 1:
        raise ValueError(f"--steps must be >= 100 and --rounds >= 1, got {args.steps}, {args.rounds}")
    if not args.jax and (args.jax_sizes or args.jax_platforms):
        raise ValueError("--jax-sizes and --jax-platforms go with --jax")
    if args.jax_sizes:
        args.jax_sizes = _sizes(args.jax_sizes)
    if args.jax_platforms:
        args.jax_platforms = _platforms(args.jax_platforms)
    res = _measure(args)
    if args.save:
        Path(args.save).write_text(json.dumps(res, indent=2) + "\n")
    if args.json:
        print(json.dumps(res, indent=2))
    elif args.eval:
        for k, v in res.items():
            print(f"{k}: per-step {v['per_step_s']:.1f} s, batched {v['batched_s']:.1f} s, "
                  f"{v['speedup']:.1f}x (records equal)")  # fmt: skip
    elif args.jax:
        _print_jax(res, args.rounds)
    elif args.profile:
        _print_profile(res, args.rounds, args.steps)
    elif args.soak:
        for k, (a, b) in res.items():
            print(f"{k}: RSS {a:.1f} MB at the start, {b:.1f} MB after 1e6 env steps ({b - a:+.1f} MB)")
    else:
        _print_measure(res, args.rounds)
    return 0


def _measure(args) -> dict:
    """The figures of the mode ``args`` names."""
    if args.eval:
        return evaluation()
    if args.jax:
        host_devices()  # before JAX starts its CPU backend
        from baselines.bench import jax_engine  # the [jax] extra: imported only by --jax

        return jax_engine.jax_measure(args.steps, args.rounds, vmas=not args.no_vmas,
                                      sizes=args.jax_sizes or jax_engine.JAX_SIZES,
                                      platforms=args.jax_platforms or jax_engine.PLATFORMS)  # fmt: skip
    if args.profile:
        return profile(args.steps, args.rounds)
    if args.soak:
        return soak()
    return measure(args.steps, args.rounds, vmas=not args.no_vmas)


def _print_jax(res: dict, rounds: int) -> None:
    print(f"median of {rounds} interleaved rounds; JAX {res['jax']} on {', '.join(res['devices'])} "
          f"({', '.join(res['device_kinds'])}), {res['scan_steps']} steps per jitted call; numba "
          f"{res['numba_threads']} threads; XLA_FLAGS={res['xla_flags']!r}\n")  # fmt: skip
    print(f"| {'case':<44} | {'robot-steps/s':>13} | {'x numba':>8} |")
    print(f"|{'-' * 46}|{'-' * 15}|{'-' * 10}|")
    for k, v in res["robot_steps_per_s"].items():
        ratio = res["x_numba"].get(k)
        print(f"| {k:<44} | {v:>13.3g} | {'' if ratio is None else f'{ratio:.2f}':>8} |")
    print(f"\n| {'function, over 8192 x 4 (elements/s)':<44} | {'elements/s':>13} |\n|{'-' * 46}|{'-' * 15}|")
    for k, v in res["function_rates"].items():
        print(f"| {k:<44} | {v:>13.3g} |")
    for k, v in res["errors"].items():
        print(f"failed: {k}: {v}")


def _print_profile(res: dict, rounds: int, steps: int) -> None:
    print(f"us per step, median of {rounds} interleaved rounds of {steps} steps; Acrobot-v1 "
          f"{res['acrobot_step_us']:.1f} us (1.2x its steps/s: {res['step_us_for_1.2x']:.1f} us)\n")  # fmt: skip
    cols = list(next(iter(res["split_us"].values())))
    print("| case | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for label, split in res["split_us"].items():
        print(f"| {label} | " + " | ".join(f"{split[c]:.1f}" for c in cols) + " |")


def _print_measure(res: dict, rounds: int) -> None:
    print(f"median of {rounds} interleaved rounds ({res['threads']} numba threads)\n")
    print(f"| {'case':<44} | {'steps/s':>9} | {'robot-steps/s':>13} | {'x Acrobot-v1':>12} |")
    print(f"|{'-' * 46}|{'-' * 11}|{'-' * 15}|{'-' * 14}|")
    for k, v in res["steps_per_s"].items():
        ratio = res["ratio_to_acrobot"].get(k)
        print(f"| {k:<44} | {v:>9.0f} | {res['robot_steps_per_s'][k]:>13.3g} | "
              f"{'' if ratio is None else f'{ratio:.2f}':>12} |")  # fmt: skip
    print()
    for k, v in res["ratios"].items():
        print(f"{k}: {v:.2f}")
    print(
        f"\nreference controller act(): {res['reference_act_us']:.1f} us per call, "
        f"env step {res['env_step_us_4_robots']:.1f} us (act/step = {res['act_over_step']:.2f})"
    )
