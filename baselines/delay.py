"""``robosync delay [--policy reference] [--scenarios nominal,noisy] [--delays 0,1,2,5,10,20] [--seeds dev]
[--out delay.png]``: how a policy's J grows with the sensor delay.

Each scenario runs with ``sensor_delay_steps = d`` for every ``d`` of ``--delays`` (control steps;
at ``control_dt = 1 ms`` a step is 1 ms): the ``delay`` axis of ``robosync robustness`` on the
undelayed scenario, which that command sweeps beside the other axes. Each seed through the evaluation protocol
(``baselines.protocol.episodes.run_policy``: the leaderboard's J, batched where the policy has a
batched form). Prints a Markdown table of the mean J over the seeds and its ratio to the
undelayed J, writes the plot to ``--out`` and the table beside it (``.json``).

``robosync delay --out docs/delay.png`` made the figure in ``docs/choices.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from baselines.protocol.episodes import check_scenario, parse_seeds, run_policy
from baselines.protocol.outputs import save_png, write_atomic
from baselines.protocol.policies import BUILTIN, load_policy
from baselines.robustness.axes import AXES
from baselines.robustness.sweep import mean_J

DELAYS = (0, 1, 2, 5, 10, 20)
"""the default delays [control steps]"""


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", default="reference", help=f"built-in name ({', '.join(BUILTIN)}) or "
                        "package.module:factory or a run folder of robosync train (default reference)")  # fmt: skip
    parser.add_argument("--scenarios", default="nominal,noisy", help="comma list of presets (default nominal,noisy)")
    parser.add_argument("--delays", default=",".join(map(str, DELAYS)),
                        help=f"comma list of delays in control steps (default {','.join(map(str, DELAYS))})")  # fmt: skip
    parser.add_argument("--seeds", default="dev", help="dev (0-4, default), 1000,1001 or 0-4")
    parser.add_argument("--duration", type=float, default=None, help="override every episode's length [s] (quick runs)")
    parser.add_argument(
        "--out", default="delay.png", help="the plot (default ./delay.png); the table goes beside it as .json"
    )


def _delays(text: str) -> list[int]:
    try:
        delays = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        delays = []
    if not delays or any(d < 0 for d in delays):
        raise ValueError(f"--delays must be a comma list of integers >= 0 (control steps), got {text!r}")
    return sorted(set(delays))


def sweep(policy: str, scenarios: list[str], delays: list[int], seeds, duration: float | None = None) -> dict:
    """Mean J over ``seeds`` per scenario and delay, with the diverged episodes counted."""
    factory = load_policy(policy)
    rows = []
    for d in delays:
        row = {"delay_steps": d, "J": {}, "diverged": {}}
        for name in scenarios:
            overrides = {"sensor_delay_steps": d, **({} if duration is None else {"duration": duration})}
            undelayed = check_scenario(name, {**overrides, "sensor_delay_steps": 0})
            sc = check_scenario(AXES["delay"].scenario(undelayed, d))
            records = run_policy(policy, factory, name, sc, seeds, overrides)
            row["delay_ms"] = d * sc.control_dt * 1e3
            row["J"][name] = mean_J(records)
            row["diverged"][name] = sum(bool(r["diverged"]) for r in records)
        rows.append(row)
    return {"policy": policy, "scenarios": scenarios, "seeds": list(seeds), "duration": duration, "rows": rows}


def table(result: dict) -> str:
    """The Markdown table: per scenario, the mean J and its ratio to the smallest delay's."""
    names = result["scenarios"]
    head = "| delay [ms] | " + " | ".join(f"{n} J [rad] | {n} J / J(0)" for n in names) + " |"
    lines = [head, "|---:|" + "---:|---:|" * len(names)]
    first = result["rows"][0]["J"]
    for row in result["rows"]:
        cells = []
        for n in names:
            J, div = row["J"][n], row["diverged"][n]
            cells += [f"{J:.3g}" + (f" ({div} diverged)" if div else ""), f"{J / first[n]:.3g}"]
        lines.append(f"| {row['delay_ms']:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(result: dict, path: Path) -> None:
    import matplotlib  # when a figure is drawn (tenths of a second --help need not pay), Agg before pyplot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=110)
    x = [row["delay_ms"] for row in result["rows"]]
    for name in result["scenarios"]:
        ax.plot(x, [row["J"][name] for row in result["rows"]], "o-", label=name)
    ax.axhline(1.0, color="k", ls=":", lw=1, label="1 rad: the cost of failing")
    ax.set_yscale("log")
    ax.set_xlabel("sensor delay [ms]")
    ax.set_ylabel("mean J [rad]")
    ax.set_title(f"{result['policy']}: J against the sensor delay (seeds {', '.join(map(str, result['seeds']))})",
                 fontsize=9)  # fmt: skip
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_png(fig, path)


def run(args: argparse.Namespace) -> int:
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    result = sweep(args.policy, scenarios, _delays(args.delays), parse_seeds(args.seeds), args.duration)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot(result, out)
    write_atomic(out.with_suffix(".json"), json.dumps(result, indent=2) + "\n")
    print(table(result))
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 0
