"""Score policies on the scenarios of a suite against the paper's controller; write the leaderboard.

  robosync leaderboard                                    # every built-in policy, suite v0, test seeds
  robosync leaderboard --policy mypol:make                # your policy (./mypol.py) beside the built-ins
  robosync leaderboard --policy runs/small/best           # a trained model, the row "small"
  robosync leaderboard --policies pd --scenarios paper,noisy --seeds dev --out quick

Defaults: every built-in policy that runs the suite, every scenario of suite v0, the suite's ``test`` seeds (1000-1009
on v0 and v1; suite v2 has its own, ``baselines.protocol.episodes.SUITE_TEST``), all cores, the
folder ``./leaderboard``. The reference controller is always evaluated: every score is relative to it. A run writes ``leaderboard.md``, ``.csv``, ``.json``, ``.png`` (the chart) and
``.html`` (a sortable page, self-contained) into the folder, prints the table and, when the
output is not a terminal, a progress line every 5 %. A policy whose episodes fail is scored 1 rad
on them; the run then ends with one line per such policy (how many failed, the first error and
the line of the policy's code that raised it; ``--debug`` raises it with its traceback) and exit
status 2.

**Score.** Per episode ``J = min(e_track + e_sync, 1 rad)`` over ``[t_on + 1 s, duration]``
(1 rad if it diverged or the policy failed). Per scenario, ``J_rel`` = the policy's mean J over
the seeds / the reference's. ``score`` = geometric mean of ``J_rel`` over the scenarios: the
reference is 1.00, lower is better. ``worst`` = the largest ``J_rel``; a scenario where a policy
is worse than the reference is marked. Every score and ratio carries a 95 % bootstrap interval
(seeds resampled within each scenario); two policies whose score intervals overlap are reported
as not separated. Suite v2 is scored by scoring version 2: its ``J_rel`` is the interquartile mean
of the paired per-seed ratios ``J / J_reference`` (``baselines.protocol.scoring.column``), and each
cell shows in brackets the same statistic without the column's worst seed.

**A policy** is a factory ``make(env)`` returning an object with ``reset(seed=None)`` and
``act(observations) -> dict`` of joint torques [N m], given as ``module:factory`` (the working
folder is importable). Optional attributes of the factory: ``privileged = True`` (it reads the
true state; marked †), ``scenario_aware = True`` (configured per scenario; marked ‡), and
``version()`` (a string that changes when what it loads changes, e.g. a model file's hash). A
factory with neither marker is given a blind view of the env (``envs.robosync.blind``: the agents,
their spaces, the control period, torque limit, ``t_on``, coupling and nominal model, nothing more).
A run folder of ``robosync train`` is a policy too: ``--policy runs/small/best`` is the row
``small`` (named after the run folder); ``--policy NAME=POLICY`` names any policy's row. Loading a
policy imports and runs its code: put only code you trust on the leaderboard.

**Storage.** The folder's ``results.jsonl`` keeps one record per (policy, scenario, seed),
appended as each episode ends: an interrupted run resumes where it stopped, and a re-run
evaluates only what is missing. Records are keyed by versions: the env's, the suite's and the
scoring rules' version, and the policy's (a built-in's version number; for another policy its
factory's ``version()``, else a hash of its module's source file). A changed policy or scenario
is re-evaluated, never silently re-used; a comment or refactor that keeps behaviour re-uses
everything. A row that another model made (the same name, another ``version()``: a second run
scored as ``agents.learned:make``, say) is refused, naming both: give the new one its own name, or
``--replace`` the stored row. Episodes are deterministic in the seed, so a resumed run gives the
same outputs as an uninterrupted one. The episodes the committed board holds under the current versions (every
built-in on the test seeds of suite v0) are copied into the folder's store instead of being run
again, so ``--policy mypol:make`` evaluates only mypol's episodes; ``--no-reuse`` runs them all.
Under ``--suite v1``, suite v1's committed board (its built-ins, those that drive arms of any
number of joints) is re-used the same way, and under ``--suite v2`` suite v2's.

**On a cluster.** ``--ray [ADDRESS]`` (the ``[ray]`` extra) runs the same tasks as Ray tasks instead
of a process pool: ``--ray`` alone uses ``RAY_ADDRESS`` or starts a local Ray of ``--workers`` CPUs,
``--ray auto`` the cluster that ``ray start`` runs on this machine (see ``docs/cluster.md``). This
process stays the only writer of the store: resume, versions and failures are as above, and the
store and board are the same as a local run's. A task whose worker dies is run again (up to
``baselines.distributed.MAX_RETRIES`` times); one that dies on every try is recorded as failed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from baselines.distributed import TaskLost, connect, default_workers, local_unordered, map_unordered
from baselines.protocol.episodes import (
    SEED_SETS,
    SUITE_TEST,
    check_scenario,
    check_seed,
    failed_records,
    parse_seeds,
    run_policy,
    seed_sets,
)
from baselines.protocol.outputs import output_folder
from baselines.protocol.policies import (
    BUILTIN,
    builtins_for,
    describe,
    load_policy,
    policy_name,
    run_folder,
    runs_on,
    split_name,
)
from baselines.protocol.progress import Progress
from baselines.protocol.report import OUTPUTS, terminal_summary, write_outputs
from baselines.protocol.scoring import REFERENCE, scoring_version, summarize
from baselines.protocol.store import RESULTS, ResultStore, scenario_version, version_key, write_atomic
from baselines.robustness.report import section
from envs.robosync.suites import SUITES, Suite

__all__ = ["REFERENCE", "RESULTS", "SEED_SETS", "check_scenarios", "leaderboard", "parse_seeds", "run_episodes",
           "summarize", "write_atomic"]  # fmt: skip


# --- arguments ---------------------------------------------------------------------------------
def suite_named(name) -> Suite:
    """``SUITES[name]`` (a Suite passes through); ValueError naming the suites."""
    if not isinstance(name, str):
        return name
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; suites: {', '.join(SUITES)}")
    return SUITES[name]


def checked_scenarios(names, overrides: dict, suite="v0") -> dict:
    """``{name: Scenario}`` for the names (in order, once each) of ``suite``'s scenarios with
    ``overrides``, each checked as ``evaluate`` checks one (``check_scenario``)."""
    suite = suite_named(suite)
    return {name: check_scenario(name, overrides, suite) for name in dict.fromkeys(names)}


def check_scenarios(names, overrides: dict, suite="v0") -> list[str]:
    """The scenario names, validated (in ``suite``, overrides valid, metric window not empty)."""
    return list(checked_scenarios(names, overrides, suite))


# --- running -----------------------------------------------------------------------------------
_FACTORIES: dict = {}
"""factories loaded in this process, by spec: a worker process loads each policy once"""


def _factory(spec: str):
    if spec not in _FACTORIES:
        _FACTORIES[spec] = load_policy(spec)
    return _FACTORIES[spec]


def _job(spec: str, name: str, scenario, seeds: tuple, overrides: dict) -> list[dict]:
    return run_policy(policy_name(spec), _factory(spec), name, scenario, seeds, overrides)


def tasks(jobs, factories: dict) -> list[tuple[str, str, tuple]]:
    """``(policy, scenario, seeds)`` tasks for the ``(policy, scenario, seed)`` jobs: all seeds of a
    scenario in one task for a policy with a batched form (one world), a seed per task otherwise."""
    grouped: dict = {}
    for spec, name, seed in jobs:
        key = (spec, name) if getattr(factories[spec], "batched", False) else (spec, name, seed)
        grouped.setdefault(key, []).append(check_seed(seed))
    return [(key[0], key[1], tuple(seeds)) for key, seeds in grouped.items()]


def run_episodes(jobs, overrides: dict, workers: int, suite="v0", policies: dict | None = None, ray=False):
    """Yield the record of each ``(policy, scenario, seed)`` job as its task finishes (:func:`tasks`);
    ``workers`` > 1 maps the tasks over spawned processes (each loads a policy once and numba's
    on-disk cache of the kernels). ``policies``: already loaded factories by spec (the others are
    loaded here). ``ray``: False, or the address of a Ray cluster (None: ``RAY_ADDRESS`` or a new
    local Ray of ``workers`` CPUs; see ``baselines.distributed``) to run the tasks on; the records are
    the same, and a task whose worker died on every retry gives failed records."""
    jobs = list(jobs)
    scenarios = checked_scenarios([s for _, s, _ in jobs], overrides, suite)
    for spec, factory in (policies or {}).items():
        _FACTORIES[spec] = factory
    work = tasks(jobs, {spec: _factory(spec) for spec in dict.fromkeys(spec for spec, _, _ in jobs)})
    if ray is not False:
        yield from _ray_episodes(work, scenarios, overrides, ray, workers)
        return
    yield from local_unordered(_job, [(spec, name, scenarios[name], seeds, overrides) for spec, name, seeds in work],
                               workers)  # fmt: skip


def _ray_episodes(work, scenarios: dict, overrides: dict, address: str | None, workers: int):
    connect(address, num_cpus=workers)
    calls = [(spec, name, scenarios[name], seeds, overrides) for spec, name, seeds in work]
    for (spec, name, _, seeds, _), records in map_unordered(_job, calls):
        if isinstance(records, TaskLost):
            records = failed_records(policy_name(spec), name, seeds, overrides, records.error)
        yield from records


def _cost(scenario) -> float:
    return scenario.n_robots * scenario.duration


RESULTS_DIR = Path(__file__).resolve().parent / "results"
COMMITTED_STORES = {"v0": RESULTS_DIR / "leaderboard" / RESULTS, "v1": RESULTS_DIR / "leaderboard-v1" / RESULTS,
                    "v2": RESULTS_DIR / "leaderboard-v2" / RESULTS}
"""each suite's committed board's store: the built-ins' test-seed episodes, re-used by default"""
COMMITTED = COMMITTED_STORES["v0"]
ROBUSTNESS = RESULTS_DIR / "robustness" / "robustness.json"
"""the committed robustness profiles (``robosync robustness``: suite v0's nominal scenario, dev seeds)"""
SUITE_ROBUSTNESS = {"v2": RESULTS_DIR / "robustness-v2" / "robustness.json"}
"""a suite's own committed profiles (``robosync robustness --suite v2``: its nominal scenario, dev seeds)"""


def default_robustness(suite) -> Path | None:
    """The profiles a board's page shows by default: the suite's own committed ones (else suite v0's),
    except on the frozen boards of scoring version 1 (suites v0 and v1), whose committed pages stay as they
    are."""
    suite = suite_named(suite)
    if scoring_version(suite) == 1:
        return None
    return SUITE_ROBUSTNESS.get(suite.name, ROBUSTNESS)


def robustness_sections(path, policies) -> tuple[str, ...]:
    """The page's robustness section for the board's ``policies`` from the summary at ``path`` (a
    ``robustness.json`` or the folder of ``robosync robustness --out``); none for None. ValueError naming
    a path that holds no summary."""
    if path is None:
        return ()
    path = Path(path)
    path = path / "robustness.json" if path.is_dir() else path
    expected = "give a robustness.json (or the folder of robosync robustness --out), or none"
    if not path.is_file():
        raise ValueError(f"--robustness {path}: no robustness summary there; {expected}")
    try:
        summary = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"--robustness {path}: not JSON ({exc}); {expected}") from None
    if not isinstance(summary, dict) or "robustness_scoring_version" not in summary:
        raise ValueError(f"--robustness {path}: not a robustness summary (no robustness_scoring_version); {expected}")
    return (section(summary, list(policies)),)


def leaderboard(policies, scenarios=None, seeds=None, out="leaderboard", workers: int | None = None,
                overrides: dict | None = None, progress: bool | None = None, suite="v0",
                reuse: Path | None = COMMITTED, ray=False, replace: bool = False,
                robustness: Path | str | None = "default") -> dict:  # fmt: skip
    """Evaluate what ``out/results.jsonl`` lacks, then write and return the leaderboard (the
    JSON schema, plus ``evaluated``: the episodes run, and ``reused``: those copied from ``reuse``).
    ``policies``: built-in names, ``module:factory`` specs or run folders, each maybe ``NAME=``-named
    (``baselines.protocol.policies``; the reference is added first), each loaded once; ``scenarios``:
    names in ``suite`` (default: all of them); ``seeds``: default the suite's test split
    (``episodes.seed_sets``: 1000-1009 on v0 and v1); ``progress``: see :class:`Progress`; ``reuse``: a results
    store whose records of the same versions are copied into ``out``'s instead of being evaluated again
    (default: the committed board's; None: none); ``ray``: False (a process pool), or the Ray address to
    run the episodes on (:func:`run_episodes`); the store and the board are the same either way.
    ``replace``: a row of ``out``'s store that another model of the same name made is dropped instead
    of refused (:func:`check_same_models`). ``robustness``: the robustness summary whose profiles of the
    board's rows the page shows (:func:`robustness_sections`; ``"default"``: :func:`default_robustness`)."""
    suite = suite_named(suite)
    overrides = dict(overrides or {})
    policies = list(dict.fromkeys([REFERENCE, *policies]))
    loaded = {p: describe(p) for p in policies}  # unknown names and failed imports stop the run here
    named = rows(loaded.values())
    checked = checked_scenarios(suite.names if scenarios is None else scenarios, overrides, suite)
    sections = robustness_sections(default_robustness(suite) if robustness == "default" else robustness, named)
    seeds = tuple(check_seed(s) for s in (seed_sets(suite)["test"] if seeds is None else seeds))
    sv = scenario_version(suite, overrides)
    with output_folder(out) as out:  # a path that is a file, or unwritable, stops the run here
        store = ResultStore(out / RESULTS)
    stored = store.load()
    kept = check_same_models(stored, named, store.path, replace)
    index = {version_key(r): r for r in kept}
    key = lambda p, s, seed: (loaded[p].name, s, seed, loaded[p].version, sv)  # noqa: E731
    wanted = [(p, s, seed) for p in policies for s in checked for seed in seeds]
    missing = [w for w in wanted if key(*w) not in index]
    reused = _reuse(missing, key, reuse, store, index)
    missing = sorted((w for w in missing if key(*w) not in index), key=lambda w: _cost(checked[w[1]]), reverse=True)
    bar = Progress(len(missing), progress)
    try:
        factories = {p: info.factory for p, info in loaded.items()}
        for rec in run_episodes(missing, overrides, workers or default_workers(), suite, factories, ray):
            info = named[rec["policy"]]
            rec.update(policy_version=info.version, scenario_version=sv)
            if run_folder(info.spec):
                rec["model"] = run_folder(info.spec)  # which model a message about this row can name
            store.append(rec)
            index[version_key(rec)] = rec
            bar.update()
    finally:
        bar.close()
    current = {(loaded[p].name, s, seed): index[key(p, s, seed)] for p, s, seed in wanted}
    merged = store.merge(kept, list(current.values()))
    if missing or reused or len(merged) != len(stored):
        store.rewrite(merged)
    markers = {i.name: {"privileged": i.privileged, "scenario_aware": i.scenario_aware} for i in loaded.values()}
    board = summarize(current, list(named), list(checked), seeds, markers, overrides, suite)
    write_outputs(board, out, sections)
    board["evaluated"], board["reused"] = len(missing), reused
    return board


def rows(policies) -> dict:
    """``{row name: Policy}`` of loaded policies (``baselines.protocol.policies.Policy``); ValueError
    when two different specs would share a row."""
    named: dict = {}
    for info in policies:
        other = named.setdefault(info.name, info)
        if other.spec != info.spec:
            raise ValueError(f"policies {other.spec!r} and {info.spec!r} would both be the row {info.name!r}; "
                             f"give one another name: --policy OTHER={info.spec}")  # fmt: skip
    return named


def check_same_models(stored: list[dict], named: dict, path: Path, replace: bool = False) -> list[dict]:
    """The ``stored`` records to keep, refusing (ValueError) a row that another model made: a stored
    record of a non-built-in row of this run whose version is not the loaded policy's, where either
    version is a factory's ``version()`` (``version-``: what it loads, e.g. a model's files). A module
    file's edit (``source-`` both) is the same policy, re-scored in place; ``replace`` drops the other
    model's records instead."""
    clash = {}
    for r in stored:
        info = named.get(r["policy"])
        if info is None or r["policy"] in BUILTIN or r["policy_version"] == info.version:
            continue
        if "version-" in (r["policy_version"][:8], info.version[:8]):
            clash.setdefault(r["policy"], r)
    if clash and not replace:
        row, theirs = next(iter(clash.items()))
        info = named[row]
        theirs = ", ".join(filter(None, (theirs.get("model"), theirs["policy_version"])))
        ours = ", ".join(filter(None, (run_folder(info.spec), info.version)))
        raise ValueError(f"{path} holds the row {row!r} of another model ({theirs}) than this run's ({ours}): "
                         f"scoring it would replace that row. Give this model its own name (--policy "
                         f"NAME={split_name(info.spec)[1]}; a run folder's path alone is named after its folder), "
                         "or pass --replace to replace the stored row")  # fmt: skip
    return [r for r in stored if r["policy"] not in clash]


def _reuse(missing, key, reuse, store: ResultStore, index: dict) -> int:
    """Copy into ``store`` (and ``index``) the records of ``reuse``'s store that have the key of a
    ``missing`` episode; returns how many. The versions in the key make a copy exactly the record
    that evaluating the episode would give (episodes are deterministic in the seed)."""
    if reuse is None or not missing or not Path(reuse).is_file() or Path(reuse).resolve() == store.path.resolve():
        return 0
    found = {version_key(r): r for r in ResultStore(reuse).load()}
    n = 0
    for w in missing:
        rec = found.get(key(*w))
        if rec is not None:
            store.append(rec)
            index[version_key(rec)] = rec
            n += 1
    return n


def failure_lines(board: dict) -> list[str]:
    """One line per policy with failed episodes: how many, and the first error."""
    n = len(board["seeds"]) * len(board["entries"][0]["scenarios"])
    lines = []
    for e in board["entries"]:
        if e["failed"]:
            first = next(f for f in board["failures"] if f["policy"] == e["policy"])
            lines.append(f"{e['policy']}: {e['failed']} of {n} episodes failed (scored 1 rad); first, on "
                         f"{first['scenario']} seed {first['seed']}: {first['error']}")  # fmt: skip
    return lines


# --- CLI ---------------------------------------------------------------------------------------
RAY_DEFAULT = "RAY_ADDRESS or local"
"""what ``--ray`` alone means (``baselines.distributed.connect(None)``)"""


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policies", default=None,
                        help=f"comma list of built-in policies (default: every built-in that runs the suite; on v0: "
                             f"{','.join(builtins_for('v0'))}; any of {','.join(BUILTIN)})")  # fmt: skip
    parser.add_argument("--policy", action="append", default=[], metavar="[NAME=]POLICY",
                        help="add a policy: a factory module:factory (mypol:make for ./mypol.py) or a run folder of "
                             "robosync train (runs/small/best: the row small); NAME= names its row (repeatable; "
                             "imports and runs its code)")  # fmt: skip
    parser.add_argument("--suite", default="v0", help=f"scenario suite: {', '.join(SUITES)} (default v0)")
    parser.add_argument("--scenarios", default=None, help="comma list of the suite's scenarios (default: all)")
    v2 = SUITE_TEST["v2"]
    parser.add_argument("--seeds", default="test", help="test (default: the suite's test split, 1000-1009 on v0 and "
                        f"v1, {v2[0]}-{v2[-1]} on v2), dev (0-4), test:N (its first N), 1000,1001 or 0-4")  # fmt: skip
    parser.add_argument("--out", default="leaderboard", help="output folder, also holding the results store "
                        "(default ./leaderboard)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    parser.add_argument("--duration", type=float, default=None, help="override every episode's length [s] (quick runs)")
    parser.add_argument("--ray", nargs="?", const=RAY_DEFAULT, default=False, metavar="ADDRESS",
                        help="run the episodes as Ray tasks (the [ray] extra): alone, on RAY_ADDRESS or a new local Ray "
                             "of --workers CPUs; auto: the cluster `ray start` runs here; host:port: that head. "
                             "The driver writes the store, as without --ray")  # fmt: skip
    parser.add_argument("--replace", action="store_true", help="replace a row of --out's store that another "
                        "model of the same name made (by default that is refused)")  # fmt: skip
    parser.add_argument("--robustness", default="default", metavar="PATH",
                        help="robustness profiles to show on the page: a robustness.json or the --out folder of "
                             "robosync robustness; none: no section (default: the suite's committed profiles, v0's "
                             "where it has none, except on the frozen v0 and v1 boards)")  # fmt: skip
    parser.add_argument("--no-reuse", action="store_true", help="evaluate every episode, also those the suite's "
                        "committed board holds (by default they are copied into --out's store)")  # fmt: skip


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def default_policies(suite: str) -> tuple[list[str], str]:
    """The built-ins a plain ``--suite`` run scores (those that run every scenario of ``suite``; an
    unknown suite gets all, and its name is refused later) and a line naming those left out."""
    names = builtins_for(suite) if suite in SUITES else list(BUILTIN)
    left_out = [f"{n} (runs {'/'.join(BUILTIN[n].suites)} only)" for n in BUILTIN if not runs_on(n, suite)]
    note = f"suite {suite}: leaving out {', '.join(left_out)}; name them in --policies to score them anyway"
    return names, note if left_out else ""


def run(args: argparse.Namespace) -> int:
    if args.policies is None:
        names, note = default_policies(args.suite)
        if note:
            print(note, file=sys.stderr)
    else:
        names = _split(args.policies)
    unknown = [n for n in names if n not in BUILTIN]
    if unknown:
        raise ValueError(f"unknown built-in policy {', '.join(unknown)}; valid: {', '.join(BUILTIN)} "
                         "(give other policies with --policy package.module:factory)")  # fmt: skip
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    overrides = {} if args.duration is None else {"duration": args.duration}
    scenarios = None if args.scenarios is None else _split(args.scenarios)
    try:
        board = leaderboard([*names, *args.policy], scenarios, parse_seeds(args.seeds, args.suite), args.out, workers=args.workers,
                            overrides=overrides, suite=args.suite,
                            reuse=None if args.no_reuse else COMMITTED_STORES.get(args.suite),
                            ray=None if args.ray == RAY_DEFAULT else args.ray, replace=args.replace,
                            robustness=None if args.robustness == "none" else args.robustness)  # fmt: skip
    except KeyboardInterrupt:
        print(f"interrupted: finished episodes are in {Path(args.out) / RESULTS}; re-run to resume", file=sys.stderr)
        return 130
    out = Path(args.out)
    n = board["reused"]
    reused = f", re-used {n} of the committed board (--no-reuse evaluates them)" if n else ""
    print(f"evaluated {board['evaluated']} episode(s){reused}; wrote {', '.join(str(out / f) for f in OUTPUTS)}")
    print()
    print(terminal_summary(board))
    lines = failure_lines(board)
    for line in lines:  # a policy's own errors: one line each, on stderr; the board above is written
        print(f"robosync leaderboard: error: {line}", file=sys.stderr)
    return 2 if lines else 0
