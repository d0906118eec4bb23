"""Run the paper's experiment with the reference controller and write its figures and metrics.

The ``paper`` preset by default: four different robots, complete coupling K = 10, the controller
switched on at t_on = 5 s, a 10 N m perturbation on both joints of every robot in [10, 15) s.
Writes to ``--out``: ``fig1_outputs.png`` (y_d and every robot's output per joint, as the paper's
Fig. 1), ``fig2_torques.png`` (tau_pert and every robot's torque, as Fig. 2), ``errors.png``
(tracking and synchronization error over time, log scale), ``metrics.json`` and
``rollout.npz`` (the recorded arrays), and prints the metrics table; while the episode runs, a
progress bar (a line every 5 % of the steps when the output is not a terminal).
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from agents.reference import ReferenceController
from baselines.protocol.episodes import check_seed
from baselines.protocol.outputs import output_folder, write_atomic
from baselines.protocol.progress import Progress
from baselines.protocol.rollout import Rollout, pair_differences, rollout, sync_rms, tracking_rms, window
from envs import robosync_v0


def add_parser(p) -> None:
    p.add_argument("--scenario", default="paper", help="preset name (default: paper)")
    p.add_argument("--seed", type=int, default=0, help="episode seed (initial state; default 0)")
    p.add_argument(
        "--n-robots", type=int, help="number of robots (default: the scenario's; paper's four repeat in order)"
    )
    p.add_argument("--ablation", action="store_true", help="drop the extended state (eta^ = 0 in the control law)")
    p.add_argument("--out", default="reference_run", help="output folder (default: ./reference_run)")
    p.add_argument("--L", type=float, help="observer gain L (default 20)")
    p.add_argument("--kappa", type=float, nargs=3, metavar=("K1", "K2", "K3"), help="observer coefficients")
    p.add_argument("--rho", type=float, nargs=2, metavar=("RHO1", "RHO2"), help="feedback gains (default 20 100)")
    p.add_argument("--K", type=float, help="coupling gain on the scenario's graph (default: the scenario's)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")


def phases(scenario, episode) -> dict[str, tuple[float, float]]:
    """Evaluation windows: with one finite perturbation window [a, b) (the paper's experiment),
    ``before`` [t_on + 2, a), ``under`` [a + 1, b), ``after`` [b + 2, duration); otherwise
    ``controlled`` [t_on + 1, duration)."""
    finite = [p for p in episode.perturbations if math.isfinite(p.stop)]
    t_on, end = scenario.t_on, scenario.duration
    if len(finite) == 1 and finite[0].start >= t_on + 2 and finite[0].stop + 2 < end:
        a, b = finite[0].start, finite[0].stop
        return {"before": (t_on + 2, a), "under": (a + 1, b), "after": (b + 2, end)}
    return {"controlled": (t_on + 1, end)}


def phase_metrics(r: Rollout, windows: dict) -> dict:
    out = {}
    for name, (a, b) in windows.items():
        m = window(r, a, b)
        out[name] = {
            "window_s": [a, b],
            "tracking_rms_rad": tracking_rms(r, m),
            "sync_rms_rad": sync_rms(r, m),
            "tracking_max_rad": float(np.max(np.abs(r.q[m] - r.y_d[m][:, None]))),
            "mean_torque_Nm": r.applied[m].mean(axis=(0, 1)).tolist(),
            "mean_perturbation_Nm": r.perturbation[m].mean(axis=(0, 1)).tolist(),
            "saturated_fraction": float(r.saturated[m].mean()),
        }
    return out


def _shade(ax, r: Rollout) -> None:
    if r.t_on > 0:
        ax.axvspan(0, r.t_on, color="0.9", label="controller off")
    on = np.abs(r.perturbation).sum(axis=(1, 2)) > 0
    if on.any():
        ax.axvspan(r.t[on][0], r.t[on][-1], color="#f6d5d5", label="perturbation on")


def _save_png(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    write_atomic(path, buf.getvalue())


def plot(r: Rollout, out: Path, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, joints = r.q.shape[1:]

    def per_joint(robots, ref, ref_label, ylabel, what, name):
        fig, axes = plt.subplots(joints, 1, figsize=(9, 3 * joints), sharex=True)
        for k, ax in enumerate(axes):
            _shade(ax, r)
            for i in range(n):
                ax.plot(r.t, robots[:, i, k], lw=1, label=f"robot {i}" if n <= 8 else None)
            ax.plot(r.t, ref[:, k], "k--", lw=1.2, label=ref_label)
            ax.set_ylabel(ylabel.format(k + 1))
        axes[0].set_title(f"{title}: {what}")
        axes[0].legend(loc="upper right", fontsize=7, ncol=3)
        axes[-1].set_xlabel("t [s]")
        fig.tight_layout()
        _save_png(fig, out / name)
        return out / name

    files = [
        per_joint(r.q, r.y_d, "$y_d$", "$q_{}$ [rad]", "outputs and desired trajectory (cf. paper Fig. 1)",
                  "fig1_outputs.png"),
        per_joint(r.applied, r.perturbation.mean(1), r"$\tau_{pert}$ (mean)", r"$\tau_{}$ [N m]",
                  "applied torques and perturbation (cf. paper Fig. 2)", "fig2_torques.png"),
    ]  # fmt: skip
    e = r.q - r.y_d[:, None]
    track = np.sqrt((e * e).mean(axis=(1, 2)))
    d = pair_differences(r.q)
    sync = np.sqrt((d * d).mean(axis=(1, 2))) if d.shape[1] else np.zeros_like(track)
    fig, ax = plt.subplots(figsize=(9, 3.6))
    _shade(ax, r)
    ax.semilogy(r.t, np.maximum(track, 1e-9), lw=1, label="tracking RMS $|q - y_d|$")
    ax.semilogy(r.t, np.maximum(sync, 1e-9), lw=1, label="synchronization RMS $|q_i - q_j|$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[rad]")
    ax.set_title(f"{title}: errors over time")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    files.append(out / "errors.png")
    _save_png(fig, files[-1])
    return files


def run_reference(scenario: str = "paper", seed: int = 0, ablation: bool = False, progress: bool = True,
                  overrides: dict | None = None, **gains):  # fmt: skip
    """One episode of the reference controller: ``(rollout, windows, metrics dict)``; ``overrides``
    are Scenario fields (and ``n_robots``)."""
    env = robosync_v0.parallel_env(scenario, **(overrides or {}))
    if ablation:
        gains["extended_state"] = False
    ctl = ReferenceController.from_env(env, **gains)
    bar = Progress(env.scenario.n_steps, None if progress else False, unit=f"{scenario} seed {seed}: steps")
    try:
        r = rollout(env, ctl, seed, progress=bar.update)
    finally:
        bar.close()
    windows = phases(env.scenario, env.task.sim.episode)
    metrics = {
        "scenario": scenario,
        "seed": seed,
        "n_robots": env.scenario.n_robots,
        "extended_state": ctl.extended_state,
        "gains": {
            "L": ctl.L,
            "kappa": np.asarray(ctl.bank.kappa).tolist(),
            "rho": ctl.bank.rho[0, 0].tolist(),
            "coupling": ctl.K.tolist(),
        },  # fmt: skip
        "diverged": r.diverged,
        "phases": phase_metrics(r, windows),
    }
    return r, windows, metrics


def print_table(metrics: dict) -> None:
    print(f"\n{metrics['scenario']} seed {metrics['seed']}, extended state: {metrics['extended_state']}, "
          f"diverged: {metrics['diverged']}")  # fmt: skip
    print(f"| {'phase':<10} | {'window [s]':<12} | {'tracking RMS [rad]':>18} | {'sync RMS [rad]':>14} | "
          f"{'mean torque [N m]':>18} | {'mean tau_pert [N m]':>19} |")  # fmt: skip
    print("|" + "|".join("-" * (w + 2) for w in (10, 12, 18, 14, 18, 19)) + "|")
    for name, m in metrics["phases"].items():
        a, b = m["window_s"]
        tq = ", ".join(f"{v:+.2f}" for v in m["mean_torque_Nm"])
        tp = ", ".join(f"{v:+.2f}" for v in m["mean_perturbation_Nm"])
        print(f"| {name:<10} | {f'[{a:g}, {b:g})':<12} | {m['tracking_rms_rad']:>18.2e} | "
              f"{m['sync_rms_rad']:>14.2e} | {tq:>18} | {tp:>19} |")  # fmt: skip


def run(args) -> int:
    gains = {}
    if args.L is not None:
        gains["L"] = args.L
    if args.kappa is not None:
        gains["kappa"] = tuple(args.kappa)
    if args.rho is not None:
        gains["rho"] = tuple(args.rho)
    if args.K is not None:
        gains["coupling"] = args.K
    overrides = {} if args.n_robots is None else {"n_robots": args.n_robots}
    check_seed(args.seed)  # numpy's own refusal names no seed
    with output_folder(args.out) as out:  # before the run: a bad --out fails at once, and leaves nothing
        r, windows, metrics = run_reference(args.scenario, args.seed, args.ablation, overrides=overrides, **gains)
        write_atomic(out / "metrics.json", json.dumps(metrics, indent=2))
        buf = io.BytesIO()
        np.savez_compressed(buf, t=r.t, q=r.q, y_d=r.y_d, applied=r.applied, perturbation=r.perturbation,
                            saturated=r.saturated)  # fmt: skip
        write_atomic(out / "rollout.npz", buf.getvalue())
        files = [] if args.no_plots else plot(r, out, f"{args.scenario}{' (no ESO)' if args.ablation else ''}")
    print_table(metrics)
    print(f"\nwrote {out / 'metrics.json'}, {out / 'rollout.npz'}" + "".join(f", {f}" for f in files))
    return 0
