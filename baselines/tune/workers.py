"""Trials and the processes that run them: a trial's objective with its pruning points, the loop
each worker process runs on the shared storage, the run that starts ``--workers`` processes, and the
signal handling that keeps a study whole when a run is stopped (Ctrl-C, SIGTERM)."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import socket

from baselines.protocol.progress import Progress
from baselines.protocol.scoring import geometric_mean, relative
from baselines.tune.objective import episodes, gains_of, objective_of, record_peak, suggest, transient_peak
from baselines.tune.study import (
    FINISHED,
    Config,
    check_sqlite_alone,
    create_or_join,
    fail_dead_trials,
    load,
    reference_cache,
    require_optuna,
    started,
    worker_id,
)


def trial_objective(trial, cfg: Config, reference: dict) -> float:
    """Run the scenarios in order (each: its episodes on the searched seeds, then its transients),
    reporting the partial objective after each (pruning point)."""
    optuna = require_optuna()
    trial.set_user_attr("worker", worker_id())
    run = cfg.run(gains_of(suggest(trial)))
    records, done, peak = {}, [], 0.0
    for step, s in enumerate(cfg.scenarios):
        with interruptible():
            pairs = [(s, seed) for seed in cfg.seeds_of(s)]
            records.update(episodes(run, pairs, cfg.overrides, 1, suite=cfg.suite))
            peak = max(peak, transient_peak(run, s, cfg.transients, cfg.overrides, cfg.suite))
        done.append(s)
        J_rel, score = searched_relative(records, reference, done, cfg)
        peak = max(peak, *(record_peak(r) for r in records.values()))
        value = objective_of(J_rel, peak, cfg.speed_cap)
        trial.set_user_attr("J_rel", J_rel)
        trial.set_user_attr("score", score)
        trial.set_user_attr("peak_speed", peak)
        trial.report(value, step)
        if step + 1 < len(cfg.scenarios) and trial.should_prune():
            raise optuna.TrialPruned(f"partial objective {value:.4g} after {', '.join(done)}")
    return value


def searched_relative(records: dict, reference: dict, scenarios, cfg: Config) -> tuple[dict, float]:
    """Per-scenario ``J_rel`` (each over its own searched seeds, ``cfg.seeds_of``) and their geometric mean."""
    J_rel = {s: relative(records, reference, [s], cfg.seeds_of(s))[0][s] for s in scenarios}
    return J_rel, geometric_mean(J_rel.values())


def work(cfg: Config, index: int = 0, on_trial=None) -> int:
    """Run trials until the study has ``cfg.trials`` started; returns how many this process ran."""
    study = load(cfg, index)
    with interruptible():
        reference = reference_cache(study, cfg)
    ran = 0
    while started(study) < cfg.trials:
        raise_pending()
        study.optimize(lambda t: trial_objective(t, cfg, reference), n_trials=1, gc_after_trial=False)
        ran += 1
        if on_trial is not None:
            on_trial(study)
    raise_pending()
    return ran


def raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


_PENDING: list = []
"""signals that arrived while the study's storage was being written, raised once the write is done"""
_OPEN = [False]
"""whether a signal may interrupt now (inside a trial's episodes)"""


def _deferred(signum, frame):
    if _OPEN[0]:
        raise KeyboardInterrupt(f"signal {signum}")
    _PENDING.append(signum)


def raise_pending() -> None:
    if _PENDING:
        raise KeyboardInterrupt(f"signal {_PENDING[0]}")


@contextlib.contextmanager
def interruptible():
    """Ctrl-C and SIGTERM interrupt the body (episodes) at once; elsewhere in :func:`deferring_signals`
    (Optuna writing a trial to its storage: a journal file's lock, a database row) they wait until the
    write is done, so a study is never left with a half-written trial or a stale lock."""
    raise_pending()
    _OPEN[0] = True
    try:
        yield
    finally:
        _OPEN[0] = False


@contextlib.contextmanager
def deferring_signals():
    """SIGINT and SIGTERM held outside :func:`interruptible` bodies (restored afterwards)."""
    _PENDING.clear()
    previous = {sig: signal.signal(sig, _deferred) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _PENDING.clear()


def _child(cfg: Config, index: int) -> None:
    with contextlib.suppress(KeyboardInterrupt), deferring_signals():  # the parent reports the interruption
        work(cfg, index)


def optimize(cfg: Config, progress: bool | None = None) -> tuple[object, int]:
    """Run the study to ``cfg.trials`` with ``cfg.workers`` processes (this one and K - 1 spawned);
    returns the study and the number of trials this run's processes finished. KeyboardInterrupt
    stops every worker (their running trials end as FAIL; finished ones stay) and is re-raised."""
    study = create_or_join(cfg)
    fail_dead_trials(study)
    check_sqlite_alone(study, cfg)
    count = lambda: sum(t.state.name in FINISHED for t in study.get_trials(deepcopy=False))  # noqa: E731
    bar = Progress(cfg.trials, progress, unit=f"{cfg.study}: trials", initial=count())

    def refresh(_=None):
        best = [t.value for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
        bar.set(count(), note=f"best objective {min(best):.4g}" if best else "")

    ctx = multiprocessing.get_context("spawn")
    # with --ray the trials run here, one after another, and each spreads its scenarios over the cluster
    children = [] if cfg.ray is not False else [ctx.Process(target=_child, args=(cfg, i), daemon=False)
                                                for i in range(1, cfg.workers)]  # fmt: skip
    try:
        with deferring_signals():
            for c in children:
                c.start()
            work(cfg, 0, on_trial=refresh)
            while any(c.is_alive() for c in children):
                for c in children:
                    c.join(timeout=2.0)
                raise_pending()
                refresh()
    except KeyboardInterrupt:
        for c in children:
            if c.is_alive():
                os.kill(c.pid, signal.SIGTERM)  # the child's running trial ends as FAIL
        for c in children:
            c.join()
        raise
    finally:
        bar.close()
    ours = {worker_id(), *(f"{socket.gethostname()}:{c.pid}" for c in children)}
    trials = study.get_trials(deepcopy=False)
    return study, sum(t.state.name in FINISHED and t.user_attrs.get("worker") in ours for t in trials)
