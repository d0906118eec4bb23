"""The winner and the outputs: the best trials re-scored on the dev seeds after a tail of further
train seeds' transients (:func:`confirm`), ``gains.json``, ``history.png``, ``importance.png`` and the
line a finished study prints."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

from agents.gainset import KAPPA_ROOT
from agents.reference import PLAIN
from baselines.protocol.outputs import png_bytes
from baselines.protocol.scoring import REFERENCE, relative
from baselines.protocol.store import write_atomic as _write_atomic
from baselines.tune.objective import (
    DEV_SEEDS,
    DIVERGED_PRICE,
    SUITE,
    TRANSIENT,
    WORST_CAP,
    episodes,
    gains_of,
    leaderboard_records,
    objective_of,
    objective_text,
    record_peak,
    transient_peak,
    transient_seeds,
)
from baselines.tune.study import Config, redact, require_optuna


def tail_seeds(cfg: Config) -> tuple[int, ...]:
    """The confirmation's tail: the ``cfg.tail`` train seeds after the searched and the transients' seeds.

    >>> tail_seeds(Config(("nominal",), (10000,), 1, "", "s", "", {}, transients=(10001, 10002), tail=2))
    (10003, 10004)
    """
    return transient_seeds(cfg.seeds, len(cfg.transients) + cfg.tail)[len(cfg.transients) :]


def tail_peaks(gains: dict, cfg: Config, stop: float = math.inf) -> dict:
    """``scenario ->`` the fastest joint [rad/s] over the switch-on transients of :func:`tail_seeds`,
    the scenarios in ``cfg.scenarios``' order; once one passes ``stop`` the rest are not run (a
    candidate past the cap on one scenario is past it: its peak is then at least the value given)."""
    seeds, peaks, run = tail_seeds(cfg), {}, cfg.run(gains)
    for s in cfg.scenarios:
        peaks[s] = transient_peak(run, s, seeds, cfg.overrides, cfg.suite)
        if peaks[s] > stop:
            break
    return peaks


LOOK = 5
"""the confirmation looks at up to ``LOOK x --confirm`` of the best trials to find ``--confirm`` that
hold the cap over their tail"""


def confirm(study, cfg: Config) -> dict:
    """The winner: the best complete trials, by search value, that hold the speed cap over a tail of
    ``cfg.tail`` further train seeds per scenario run through the switch-on transient
    (:func:`tail_seeds`), re-scored on the dev seeds (the reference afresh, by the leaderboard's
    ``run_episodes``): choosing among candidates is what dev is for. Down the ranking, each trial
    runs its tail until ``cfg.confirm`` trials hold the cap (peak over the search and the tail at
    most ``cfg.speed_cap``), at most ``LOOK x cfg.confirm`` trials looked at; if none holds, the
    ``cfg.confirm`` best priced at their tail are the candidates. The best by objective on dev wins,
    its margin counted at the largest of the dev episodes' peak speed, the trial's own (its train
    episodes and transients) and the tail's: the cap then bounds the peak over 40 + ``tail`` train
    seeds per scenario, and a trial whose searched seeds happened to run slow (the winner's curse of
    a search that prices the peak) is caught before it is chosen. Returns ``{"trial", "params",
    "J_rel", "score", "peak_speed", "search_peak_speed", "tail_peak_speed", "tail_peaks", "seeds",
    "objective", "search_value", "looked_at"}``. With ``--confirm 0`` the trial's own values (on the
    searched seeds) decide among the trials that hold the cap over the tail, one of them wanted."""
    done = sorted((t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"), key=lambda t: t.value)
    if not done:
        raise ValueError(f"study {cfg.study!r} has no complete trial yet (all pruned or failed); run more --trials")
    want = max(1, cfg.confirm)
    tails, held, looked = {}, [], []
    for t in done[: LOOK * want]:
        tails[t.number] = tail_peaks(gains_of(t.params), cfg, stop=cfg.speed_cap) if cfg.tail else {}
        looked.append(t)
        if max([t.user_attrs["peak_speed"], *tails[t.number].values()]) <= cfg.speed_cap:
            held.append(t)
            if len(held) == want:
                break
    tail = lambda t: max(tails[t.number].values(), default=0.0)  # noqa: E731
    searched = lambda t: objective_of(t.user_attrs["J_rel"], max(t.user_attrs["peak_speed"], tail(t)), cfg.speed_cap)  # noqa: E731
    top = held or sorted(looked, key=lambda t: (searched(t), t.number))[:want]
    if cfg.confirm == 0:
        seeds = cfg.seeds
        rows = [(t, t.user_attrs["J_rel"], t.user_attrs["score"], t.user_attrs["peak_speed"]) for t in top]
    else:
        seeds, pairs = DEV_SEEDS, [(s, seed) for s in cfg.scenarios for seed in DEV_SEEDS]
        reference = leaderboard_records(REFERENCE, pairs, cfg.overrides, cfg.workers, cfg.ray, cfg.suite)
        rows = []
        for t in top:
            records = episodes(cfg.run(gains_of(t.params)), pairs, cfg.overrides, cfg.workers, cfg.ray, cfg.suite)
            J_rel, score = relative(records, reference, cfg.scenarios, DEV_SEEDS)
            rows.append((t, J_rel, score, max(record_peak(r) for r in records.values())))
    worst = lambda r: max(r[3], r[0].user_attrs["peak_speed"], tail(r[0]))  # noqa: E731
    ranked = lambda r: objective_of(r[1], worst(r), cfg.speed_cap)  # noqa: E731
    best = min(rows, key=lambda r: (ranked(r), r[0].number))
    t, J_rel, score, peak = best
    return {"trial": t.number, "params": dict(t.params), "J_rel": J_rel, "score": score, "peak_speed": peak,
            "search_peak_speed": t.user_attrs["peak_speed"], "tail_peak_speed": tail(t),
            "tail_peaks": tails[t.number], "seeds": list(seeds), "objective": ranked(best),
            "search_value": t.value, "looked_at": len(looked)}  # fmt: skip


def summary(study, cfg: Config, best: dict, run_wall_s: float) -> dict:
    """The ``gains.json`` document."""
    trials = study.get_trials(deepcopy=False)
    states = {s: sum(t.state.name == s for t in trials) for s in ("COMPLETE", "PRUNED", "FAIL", "WAITING")}
    timed = [t for t in trials if t.datetime_start and t.datetime_complete]
    trial_s = math.fsum((t.datetime_complete - t.datetime_start).total_seconds() for t in timed)
    span = (max(t.datetime_complete for t in timed) - min(t.datetime_start for t in timed)).total_seconds()
    J_rel = best["J_rel"]
    return {
        "gains": gains_of(best["params"]),
        "params": best["params"],
        "parametrization": f"kappa = (3a, 3a^2, a^3), a = {KAPPA_ROOT}, L = p / a (observer poles at -p); "
        "rho = (2 z w, w^2); coupling = K_scale * the scenario's K_cp",
        "objective": objective_text(cfg.speed_cap),
        "worst_cap": WORST_CAP,
        "speed_cap": cfg.speed_cap,
        "diverged_price": DIVERGED_PRICE,
        "controller": cfg.controller,
        **({"allocation": cfg.allocation} if cfg.allocation != PLAIN else {}),
        "study": cfg.study,
        "storage": redact(cfg.storage),
        "sampler": cfg.sampler,
        "scenarios": list(cfg.scenarios),
        "search_seeds": list(cfg.seeds),
        **({"search_seeds_for": {s: list(seeds) for s, seeds in cfg.seeds_for}} if cfg.seeds_for else {}),
        "transient_seeds": list(cfg.transients),
        "transient_s": TRANSIENT,
        "tail_seeds": _span(tail_seeds(cfg)) if cfg.tail else [],
        "confirm_seeds": list(DEV_SEEDS) if cfg.confirm else [],
        "overrides": cfg.overrides,
        "trial": best["trial"],
        "search_objective": best["search_value"],
        "seeds": best["seeds"],
        "objective_value": best["objective"],
        "score": best["score"],
        "worst": {"scenario": max(J_rel, key=J_rel.get), "J_rel": max(J_rel.values())},
        "J_rel": J_rel,
        "peak_speed": best["peak_speed"],
        "search_peak_speed": best["search_peak_speed"],
        "tail_peak_speed": best["tail_peak_speed"],
        "tail_peaks": best["tail_peaks"],
        "tail_looked_at": best["looked_at"],
        "trials": {**{k.lower(): v for k, v in states.items()}, "total": len(trials)},
        "trial_wall_s": round(trial_s, 1),
        "study_wall_s": round(span, 1),
        "last_run_wall_s": round(run_wall_s, 1),
    }


def _span(seeds: tuple[int, ...]) -> list[int]:
    """``[first, last]`` of a run of consecutive seeds (the tail's 200 would fill a page)."""
    return [seeds[0], seeds[-1]] if seeds else []


def history_png(study, title: str) -> bytes:
    """Objective per trial (complete: dots; pruned: the last partial value, crosses) and the best so far."""
    plt = _pyplot()
    trials = study.get_trials(deepcopy=False)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    complete = [(t.number, t.value) for t in trials if t.state.name == "COMPLETE"]
    pruned = [(t.number, t.intermediate_values[max(t.intermediate_values)]) for t in trials
              if t.state.name == "PRUNED" and t.intermediate_values]  # fmt: skip
    if pruned:
        ax.scatter(*zip(*pruned), marker="x", s=14, color="0.6", label="pruned (partial objective)")
    if complete:
        ax.scatter(*zip(*complete), s=14, color="C0", label="complete")
        best, xs, ys = math.inf, [], []
        for n, v in complete:
            best = min(best, v)
            xs.append(n)
            ys.append(best)
        ax.step(xs, ys, where="post", color="C3", label=f"best so far ({best:.3g})")
    paper = objective_of({s: 1.0 for s in SUITE.names})
    ax.axhline(paper, color="k", lw=0.6, ls=":", label=f"the paper's gains ({paper:g}: J_rel 1 everywhere)")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (lower is better)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def importance_png(study, title: str) -> bytes | None:
    """Optuna's PED-ANOVA importances as bars; None where it has too few complete trials to tell
    (it then warns and returns equal importances, which would read as a finding)."""
    optuna = require_optuna()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            imp = optuna.importance.get_param_importances(
                study, evaluator=optuna.importance.PedAnovaImportanceEvaluator()
            )
        except (RuntimeError, ValueError):
            return None
    if any("too small" in str(w.message) for w in caught):
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 2.6), dpi=110)
    names = list(imp)[::-1]
    ax.barh(names, [imp[n] for n in names], color="C0")
    ax.set_xlabel("importance (PED-ANOVA, normalized to sum 1)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _png(fig)


def _pyplot():
    """matplotlib's pyplot on the Agg backend, imported when a figure is drawn rather than with the module:
    a second of import that the worker processes, which draw nothing, and ``--help`` need not pay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    return png_bytes(fig)


def write_outputs(study, cfg: Config, run_wall_s: float) -> dict:
    """Confirm the winner, then write gains.json, history.png and importance.png atomically."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = summary(study, cfg, confirm(study, cfg), run_wall_s)
    _write_atomic(out / "gains.json", json.dumps(doc, indent=2) + "\n")
    which = ", ".join(cfg.scenarios) if len(cfg.scenarios) <= 3 else f"{len(cfg.scenarios)} scenarios"
    title = f"study {cfg.study}: {which}, seeds {','.join(map(str, cfg.seeds))}"
    _write_atomic(out / "history.png", history_png(study, title))
    png = importance_png(study, title)
    if png is not None:
        _write_atomic(out / "importance.png", png)
    return doc


def report_line(cfg: Config, doc: dict, ran: int) -> str:
    """What a finished study prints: trials, the winner's score and worst scenario, its gains."""
    worst, trials = doc["worst"], doc["trials"]
    return (f"{cfg.study}: ran {ran} trial(s) ({trials['complete']} complete, {trials['pruned']} pruned in all); "
            f"best trial {doc['trial']}: score {doc['score']:.4g} on seeds {','.join(map(str, doc['seeds']))}, "
            f"worst {worst['scenario']} {worst['J_rel']:.3g}, objective {doc['objective_value']:.4g} there (score x "
            f"penalties; peak {max(doc['peak_speed'], doc['search_peak_speed'], doc['tail_peak_speed']):.1f} rad/s over "
            f"dev, search and tail, cap {doc['speed_cap']:g}; search objective {doc['search_objective']:.4g} on the "
            "searched seeds "
            f"{','.join(map(str, doc['search_seeds']))}"
            f"{''.join(f', {s} on {_range(v)}' for s, v in doc.get('search_seeds_for', {}).items())}); "
            f"gains {json.dumps(doc['gains'])}; wrote {Path(cfg.out) / 'gains.json'}")  # fmt: skip


def _range(seeds: list[int]) -> str:
    """``10100-10131`` for a run of consecutive seeds, else the list."""
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))
