"""The ``robosync identify`` command (``baselines.identify``'s docstring)."""

from __future__ import annotations

import argparse
import pathlib

from baselines.identify import predict
from baselines.identify.armfile import load_arm, save_arm
from baselines.identify.fit import FitOptions, fit
from baselines.identify.logs import load_log
from envs.robosync import hardware


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", help="logs to fit (CSV or NPZ: t, q1, q2, u1, u2, optional dq1, dq2)")
    p.add_argument("--holdout", nargs="*", default=[], help="logs to score on only (default: the fitted ones)")
    p.add_argument("--out", default="arm.json", help="the parameter file to write (default: %(default)s)")
    p.add_argument("--plot", default=None, help="a PNG of predicted against measured positions on the first "
                   "held-out log")  # fmt: skip
    p.add_argument("--compare", default=None, help="an arm to score beside the fit: a parameter file or a hardware "
                   f"preset ({', '.join(hardware.OWNERS)})")  # fmt: skip
    p.add_argument("--start", default=None, help="a parameter file to start the simulation-error fit from "
                   "(default: the regression)")  # fmt: skip
    p.add_argument("--window", type=float, default=FitOptions.window, help="fit window [s] (default: %(default)s)")
    p.add_argument(
        "--stride", type=float, default=FitOptions.stride, help="between fit windows [s] (default: %(default)s)"
    )
    p.add_argument("--sharpness", type=float, default=FitOptions.sharpness,
                   help="the friction's tanh sharpness w1 [s/rad] (default: %(default)s)")  # fmt: skip
    p.add_argument(
        "--max-nfev", type=int, default=FitOptions.max_nfev, help="fit iterations at most (default: %(default)s)"
    )


def _arm(spec: str):
    if spec in hardware.OWNERS:
        return hardware.preset(spec)
    if not pathlib.Path(spec).is_file():
        raise ValueError(f"--compare {spec!r}: no such parameter file nor hardware preset; expected a file written "
                         f"by robosync identify or one of {', '.join(hardware.OWNERS)}")  # fmt: skip
    return load_arm(spec)


def report(logs, models: dict) -> dict:
    """RMS position error [rad] per horizon of each model (``name -> row``) and the constant-velocity predictor."""
    out = {name: predict.rms_by_horizon(logs, predict.model_predictor(row)).tolist() for name, row in models.items()}
    out["constant velocity"] = predict.rms_by_horizon(logs, predict.constant_velocity).tolist()
    return out


def _print(table: dict) -> None:
    head = " ".join(f"{h * 1e3:>8.0f}ms" for h in predict.HORIZONS)
    print(f"{'RMS position error [mrad]':<28}{head}")
    for name, rms in table.items():
        print(f"{name:<28}" + " ".join(f"{v * 1e3:>10.2f}" for v in rms))


def plot(log, row, path, every: float = 0.1) -> None:
    """Measured positions of ``log`` and the model's open-loop predictions over the longest horizon from each
    window start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    starts, offsets = predict.windows(log, predict.HORIZONS, every)
    steps = int(offsets.max())
    pred = predict.rollouts(log, row, starts, steps)
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 5))
    for k, ax in enumerate(axes):
        ax.plot(log.t, log.q[:, k], color="k", lw=1.0, label="measured")
        for w, s in enumerate(starts):
            ax.plot(log.t[s : s + steps + 1], pred[w, :, k], color="tab:red", lw=0.8,
                    label=f"predicted ({max(predict.HORIZONS) * 1e3:.0f} ms open loop)" if w == 0 else None)  # fmt: skip
        ax.set_ylabel(f"q{k + 1} [rad]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("t [s]")
    axes[0].set_title(f"{pathlib.Path(log.name).stem}: open loop from the measured state every {every} s", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args) -> None:
    fitted = [load_log(p) for p in args.logs]
    held = [load_log(p) for p in args.holdout] or fitted
    compare = _arm(args.compare) if args.compare else None  # before the fit: a mistake fails at once
    options = FitOptions(window=args.window, stride=args.stride, sharpness=args.sharpness, max_nfev=args.max_nfev)
    result = fit(fitted, options, start=load_arm(args.start) if args.start else None)
    models = {"identified": result.arm.row(), "regression (start)": result.start.row()}
    if compare is not None:
        models[f"compare: {pathlib.Path(args.compare).name}"] = compare.row()
    table = report(held, models)
    print(f"fitted on {len(fitted)} log(s), scored on {'the same' if not args.holdout else len(held)} log(s); "
          f"fit window {options.window} s: RMS {result.start_rms * 1e3:.2f} -> {result.rms * 1e3:.2f} mrad")  # fmt: skip
    _print(table)
    save_arm(result.arm, args.out, report={"horizons_s": list(predict.HORIZONS), "rms_rad": table,
             "fitted": [str(p) for p in args.logs], "scored": [str(p) for p in args.holdout] or "fitted"})  # fmt: skip
    print(f"wrote {args.out}")
    if args.plot:
        plot(held[0], result.arm.row(), args.plot)
        print(f"wrote {args.plot}")
