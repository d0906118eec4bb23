"""A study: its settings (:class:`Config`, what it is defined by), its Optuna storage, its sampler and
pruner, and how a run creates it or joins it.

Storage (``--storage``): a file path, or ``journal:PATH``, is an Optuna journal file (the default,
``DIR/study.journal``), which any number of processes on one machine (or on a file system with
working locks) share safely; ``postgresql://...`` (or any SQLAlchemy URL) is a database server, for
processes on several machines (``docs/cluster.md``); ``sqlite:///x.db`` is for one process only:
Optuna's SQLite storage loses updates between concurrent processes (``UpdateFinishedTrialError``),
so :func:`check_workers` refuses ``--workers`` above 1 on it and :func:`check_sqlite_alone` a second
process.
"""

from __future__ import annotations

import os
import re
import socket
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from agents.gainset import GainSet
from agents.reference import PLAIN
from baselines.protocol.episodes import METRICS
from baselines.protocol.scoring import REFERENCE
from baselines.tune.objective import SPACE, SPEED_CAP, TAIL, WARM_START, leaderboard_records, objective_text

FINISHED = ("COMPLETE", "PRUNED")
JOURNAL = "journal:"
"""the prefix of an explicit journal file path (``--storage journal:PATH``; a bare path is one too)"""
SHARED = ("a journal file on one machine (--storage DIR/study.journal, the default) or a PostgreSQL database "
          "across machines (--storage postgresql+psycopg2://...; docs/cluster.md)")  # fmt: skip
"""what several processes should share instead of a SQLite file"""


def require_optuna():
    """The ``optuna`` module, imported here rather than at the top so that ``robosync tune --help`` and the
    rest of ``baselines`` work without the ``[tune]`` extra; ValueError naming the extra without it."""
    try:
        import optuna
    except ImportError:
        raise ValueError(
            "this needs optuna, which is not installed; install the [tune] extra: pip install -e '.[tune]'"
        ) from None
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # a failed trial re-raises; no log traceback
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)  # RDB heartbeat
    return optuna


@dataclass(frozen=True)
class Config:
    """One study's settings (picklable: worker processes get a copy)."""

    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    trials: int
    storage: str
    study: str
    out: str
    overrides: dict
    sampler: str = "tpe"
    seed: int = 0
    workers: int = 1
    confirm: int = 3
    warm_start: tuple = ()
    transients: tuple[int, ...] = ()
    controller: str = "tuned"
    suite: str = "v0"
    """the suite the scenarios are of (``--suite``; every episode runs the suite's scenario of that name)"""
    speed_cap: float = SPEED_CAP
    """[rad/s] where the margin starts (``--speed-cap``; part of the objective, so of the study's identity)"""
    tail: int = TAIL
    """train seeds per scenario past the transients' run through the transient for each confirmation
    candidate (``--tail``; the choice, not the search: not part of the identity)"""
    ray: object = False
    """False, or where the trials' episodes run as Ray tasks (``--ray``; not part of the study's identity)"""
    seeds_for: tuple = ()
    """``((scenario, seeds), ...)``: scenarios searched on their own train seeds instead of ``seeds``
    (``--seeds-for``; part of the identity when given)"""
    allocation: str = PLAIN
    """how the set's torque is allocated (``--allocation``: ``agents.reference.ALLOCATIONS``; part of the
    identity when not ``plain``, so the studies made before the option resume)"""

    def run(self, gains: dict) -> GainSet:
        """``gains`` as this study runs them: as ``controller``, with ``allocation``."""
        return GainSet(self.controller, gains, self.allocation)

    def seeds_of(self, scenario: str) -> tuple[int, ...]:
        """The train seeds ``scenario``'s episodes are searched on: its ``--seeds-for``, else ``seeds``."""
        return dict(self.seeds_for).get(scenario, self.seeds)

    def pairs(self) -> list[tuple[str, int]]:
        """Every searched ``(scenario, seed)``."""
        return [(s, seed) for s in self.scenarios for seed in self.seeds_of(s)]

    def identity(self) -> dict:
        """What a study is defined by: a re-run must match it to resume."""
        own = {"seeds_for": {s: list(seeds) for s, seeds in self.seeds_for}} if self.seeds_for else {}
        own |= {"allocation": self.allocation} if self.allocation != PLAIN else {}
        return {"scenarios": list(self.scenarios), "seeds": list(self.seeds), **own,
                "transients": list(self.transients), "controller": self.controller, "overrides": self.overrides,
                "space": {k: list(v) for k, v in SPACE.items()},
                "objective": objective_text(self.speed_cap)}  # fmt: skip


def open_storage(url: str, attempts: int = 5):
    """An Optuna storage: ``scheme://...`` is an RDB URL (stale trials failed by heartbeat), anything
    else (a path, or ``journal:PATH``) a journal file. ValueError if it cannot be opened. Processes that
    start together on a new database race to create its tables: the losers retry (the tables are there
    by then)."""
    optuna = require_optuna()
    rdb = "://" in url and not url.startswith(JOURNAL)
    for attempt in range(attempts):
        try:
            if rdb:
                return optuna.storages.RDBStorage(url, heartbeat_interval=60, grace_period=300)
            path = Path(url.removeprefix(JOURNAL))
            path.parent.mkdir(parents=True, exist_ok=True)
            return optuna.storages.JournalStorage(journal_file(optuna, str(path)))
        except Exception as exc:  # SQLAlchemy and the file backends raise many types; all mean "bad storage"
            if rdb and type(exc).__name__ in ("IntegrityError", "OperationalError") and attempt + 1 < attempts:
                time.sleep(0.5 * (attempt + 1))
                continue
            raise ValueError(
                f"cannot open the storage {redact(url)!r}: {type(exc).__name__}: {exc}".split("\n")[0]
                + driver_hint(url, exc)
            ) from None


def driver_hint(url: str, exc: Exception) -> str:
    """How to get a driver where a PostgreSQL URL that names none found none: SQLAlchemy 2.1 reads a
    plain ``postgresql://`` as psycopg 3, 2.0 as psycopg2; naming the driver works with either."""
    if not (url.startswith("postgresql://") and isinstance(exc, ImportError)):
        return ""
    return ("; name the driver: pip install psycopg2-binary and write postgresql+psycopg2://..., or pip install "
            "'psycopg[binary]' and write postgresql+psycopg://...")  # fmt: skip


def journal_file(optuna, path: str):
    """Optuna's journal file backend at ``path``: ``journal.JournalFileBackend`` (Optuna 4.0 on) or, before
    it, ``JournalFileStorage`` (deprecated since 4.0); both lock the file around every write."""
    backend = getattr(getattr(optuna.storages, "journal", None), "JournalFileBackend", None)
    return (backend or optuna.storages.JournalFileStorage)(path)


def is_sqlite(url: str) -> bool:
    """Whether ``url`` is a SQLite database (``sqlite:///x.db``, ``sqlite+pysqlite:///x.db``)."""
    return url.startswith("sqlite")


def check_workers(storage: str, workers: int) -> None:
    """ValueError for several ``--workers`` on a SQLite file: Optuna's SQLite storage loses updates between
    concurrent processes (two of them can pop and finish the same trial)."""
    if workers > 1 and is_sqlite(storage):
        raise ValueError(f"--storage {redact(storage)} with --workers {workers}: a SQLite file holds one process's "
                         f"trials (concurrent processes lose updates there); use {SHARED}")  # fmt: skip


def check_sqlite_alone(study, cfg: Config) -> None:
    """ValueError where a SQLite study has trials running in another process (one that is alive: run
    after :func:`fail_dead_trials`), as :func:`check_workers` says why; nothing for other storages."""
    if not is_sqlite(cfg.storage):
        return
    running = study.get_trials(deepcopy=False, states=(require_optuna().trial.TrialState.RUNNING,))
    others = sorted({str(t.user_attrs.get("worker", "?")) for t in running} - {worker_id()})
    if others:
        raise ValueError(f"study {cfg.study!r} in {redact(cfg.storage)} has trials running in {', '.join(others)}: "
                         f"a SQLite file holds one process's trials; wait for it to end, or use {SHARED}")  # fmt: skip


def redact(url: str) -> str:
    """``url`` without a password."""
    return re.sub(r"(//[^:/@]+):[^@/]*@", r"\1:***@", url)


def make_sampler(name: str, seed: int):
    optuna = require_optuna()
    if name == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=len(WARM_START) + 5)


def load(cfg: Config, index: int = 0):
    """The study with this process's sampler (seeded ``seed + index``) and the median pruner."""
    optuna = require_optuna()
    pruner = optuna.pruners.MedianPruner(n_startup_trials=len(WARM_START) + 3, n_warmup_steps=0)
    return optuna.load_study(study_name=cfg.study, storage=open_storage(cfg.storage),
                             sampler=make_sampler(cfg.sampler, cfg.seed + index), pruner=pruner)  # fmt: skip


def _key(scenario: str, seed: int) -> str:
    return f"{scenario}/{seed}"


def reference_cache(study, cfg: Config) -> dict:
    """The reference's records ``(scenario, seed) -> record`` for the searched pairs (``cfg.pairs()``),
    computed once per study (the leaderboard's ``evaluate_episode``) and kept in its user attributes."""
    cached = dict(study.user_attrs.get("reference", {}))
    missing = [(s, seed) for s, seed in cfg.pairs() if _key(s, seed) not in cached]
    if missing:
        for (s, seed), rec in leaderboard_records(
            REFERENCE, missing, cfg.overrides, cfg.workers, cfg.ray, cfg.suite
        ).items():
            cached[_key(s, seed)] = {k: rec[k] for k in METRICS}
        study.set_user_attr("reference", cached)
    return {(s, seed): cached[_key(s, seed)] for s, seed in cfg.pairs()}


def create_or_join(cfg: Config):
    """Create the study (reference cache, warm-start trials) or join the existing one after checking
    that it is the same search; wait for a creator running elsewhere to finish setting it up."""
    optuna = require_optuna()
    storage = open_storage(cfg.storage)
    try:
        study = optuna.create_study(study_name=cfg.study, storage=storage, direction="minimize")
    except optuna.exceptions.DuplicatedStudyError:
        study = load(cfg)
        deadline = time.monotonic() + 600
        while "identity" not in study.user_attrs:
            if time.monotonic() > deadline:
                raise ValueError(f"study {cfg.study!r} exists but was never set up (its creator died?); "
                                 "use another --study") from None  # fmt: skip
            time.sleep(1.0)
        if study.user_attrs["identity"] != cfg.identity():
            raise ValueError(f"study {cfg.study!r} in this storage was made for {study.user_attrs['identity']}; "
                             f"this run asks {cfg.identity()}: use another --study or the same settings") from None  # fmt: skip
        return study
    reference_cache(study, cfg)
    for name, params in (*WARM_START, *cfg.warm_start):
        study.enqueue_trial(params, user_attrs={"warm_start": name}, skip_if_exists=True)
    study.set_user_attr("identity", cfg.identity())
    return study


def started(study) -> int:
    """Trials finished (complete or pruned) or running: what counts towards ``--trials``."""
    return sum(t.state.name in (*FINISHED, "RUNNING") for t in study.get_trials(deepcopy=False))


def fail_dead_trials(study) -> int:
    """Mark FAIL the RUNNING trials whose worker process on this host is gone (killed, not
    interrupted), so they stop counting as started. Returns how many."""
    optuna = require_optuna()
    host, n = socket.gethostname(), 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        worker_host, _, pid = str(t.user_attrs.get("worker", "")).rpartition(":")
        if worker_host == host and pid.isdigit() and not _alive(int(pid)):
            study._storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
            n += 1
    return n


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"
