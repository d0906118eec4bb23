"""Score policies on suite v0 against the paper's controller and write the leaderboard.

``robosync leaderboard [--policies a,b,...] [--policy package.module:factory ...] [--scenarios
a,b] [--seeds dev|test|1000,1001|0-4] [--out DIR] [--workers N] [--duration S]``. Defaults: every
built-in policy, the eight v0 presets, the ``test`` seeds 1000-1009, all cores, ``./leaderboard``.
The reference is always evaluated: every score is relative to it.

**Score.** Per episode ``J = min(e_track + e_sync, 1 rad)`` over ``[t_on + 1 s, duration]``
(1 rad if it diverged or the policy failed; ``baselines.evaluate``). Per scenario, ``J_rel`` = the policy's
mean J over the seeds / the reference's mean J over the same seeds (a ratio of means, so a
seed where both are tiny does not dominate). ``score`` = geometric mean of ``J_rel`` over the
scenarios: the paper's controller is exactly 1.00, lower is better, and a factor 2 better on
one scenario is cancelled by a factor 2 worse on another.

**Store.** ``DIR/results.jsonl`` holds one JSON record per (policy, scenario, seed), appended
(one ``write`` on an ``O_APPEND`` file, then ``fsync``) as each episode finishes, so an
interrupted run loses only the episodes in flight; a partial last line is dropped on the next
load. A record is reused only if its ``policy_version`` and ``scenario_version`` match: hashes of
the policy spec, its target, the package version and the sources of the package defining the
factory (``agents/`` for the built-ins) and the factory's own ``version()`` if it has one (a
model file's hash, say), and of ``repr`` of the scenario with its overrides, the
package version, the sources of ``envs/`` and of the episode scoring (``baselines/evaluate.py``,
``baselines/rollout.py``). A changed definition is re-evaluated, never
silently reused; at the end of a run the file is rewritten (atomically) sorted, without the
records it superseded. ``leaderboard.md``, ``.csv``, ``.json`` and ``.png`` are written atomically
too (temporary file, then ``os.replace``). Episodes are deterministic in the seed, so a resumed
run gives the same outputs as an uninterrupted one.

Loading a policy imports and runs its code: put only code you trust on the leaderboard.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import importlib.metadata
import importlib.util
import io
import json
import math
import multiprocessing
import os
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from tqdm import tqdm

from baselines.evaluate import METRICS, SETTLE, evaluate_episode
from baselines.policies import BUILTIN, is_privileged, load_policy, resolve
from envs.robosync.scenario import PRESETS, Scenario

SUITE = "v0"
SEED_SETS = {"dev": tuple(range(5)), "test": tuple(range(1000, 1010))}
"""``dev`` for tuning and training, ``test`` for the leaderboard"""
REFERENCE = "reference"
RESULTS = "results.jsonl"
OUTPUTS = ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.png")


# --- arguments ---------------------------------------------------------------------------------
def parse_seeds(text: str) -> tuple[int, ...]:
    """``dev``, ``test``, a comma list ``1000,1001`` or a range ``0-4`` (inclusive)."""
    if text in SEED_SETS:
        return SEED_SETS[text]
    seeds = []
    try:
        for part in text.split(","):
            lo, dash, hi = part.strip().partition("-")
            seeds.extend(range(int(lo), int(hi) + 1) if dash else [int(lo)])
    except ValueError:
        seeds = []
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(
            f"--seeds must be {' or '.join(SEED_SETS)}, a list like 1000,1001 or a range 0-4; got {text!r}"
        )
    return tuple(dict.fromkeys(seeds))


def check_scenarios(names, overrides: dict) -> list[str]:
    """The scenario names, validated (known presets, overrides valid, metric window not empty)."""
    names = list(dict.fromkeys(names))
    for name in names:
        if name not in PRESETS:
            raise ValueError(f"unknown scenario {name!r}; suite v0 scenarios: {', '.join(PRESETS)}")
        try:
            sc = Scenario.preset(name).with_overrides(**overrides)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"scenario {name!r} with overrides {overrides}: {exc}") from None
        if sc.t_on + SETTLE >= sc.duration:
            raise ValueError(f"scenario {name!r}: duration {sc.duration} s leaves no metric window after "
                             f"t_on + {SETTLE} s = {sc.t_on + SETTLE} s")  # fmt: skip
    return names


# --- definition versions -----------------------------------------------------------------------
def source_hash(module: str) -> str:
    """sha256 of the ``.py`` sources of the top-level package (or single module) of ``module``."""
    top = module.split(".")[0]
    spec = importlib.util.find_spec(top)
    if spec is None:
        raise ValueError(f"cannot find the sources of module {module!r}")
    h = hashlib.sha256()
    if spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            for f in sorted(Path(loc).rglob("*.py")):
                h.update(f.relative_to(loc).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    elif spec.origin and os.path.isfile(spec.origin):
        h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()


def module_hash(module: str) -> str:
    """sha256 of one module's source file."""
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.origin or not os.path.isfile(spec.origin):
        raise ValueError(f"cannot find the source of module {module!r}")
    return hashlib.sha256(Path(spec.origin).read_bytes()).hexdigest()


def package_version() -> str:
    try:
        return importlib.metadata.version("robosync")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _digest(*parts: str) -> str:
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:16]


def policy_version(spec: str) -> str:
    """The policy's definition: spec, target, package version, the sources of its package and,
    where the factory has one, ``factory.version()`` (what it loads besides code, e.g. a model
    file: ``agents.learned:make`` hashes the model it reads)."""
    target = resolve(spec)
    extra = getattr(load_policy(spec), "version", None)
    extra = str(extra()) if callable(extra) else ""
    return _digest(spec, target, package_version(), source_hash(target.partition(":")[0]), extra)


def scenario_version(name: str, overrides: dict) -> str:
    scenario = Scenario.preset(name).with_overrides(**overrides)
    scoring = (module_hash("baselines.evaluate"), module_hash("baselines.rollout"))
    return _digest(repr(scenario), package_version(), source_hash("envs"), *scoring)


# --- the store ---------------------------------------------------------------------------------
class ResultStore:
    """``results.jsonl``: one JSON record per line, appended atomically per episode."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def load(self) -> list[dict]:
        """Every readable record; a partial last line (an interrupted write) is cut off the file."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        lines = data[:end].splitlines()
        if end < len(data):
            os.truncate(self.path, end)
            print(f"{self.path}: dropped a partial last line (interrupted write)", file=sys.stderr)
        records = []
        for n, line in enumerate(lines, 1):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                rec = None
            if isinstance(rec, dict) and "policy_version" in rec:
                records.append(rec)
            elif line.strip():
                print(f"{self.path}:{n}: skipped an unreadable record", file=sys.stderr)
        return records

    def append(self, record: dict) -> None:
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)

    def rewrite(self, records: list[dict]) -> None:
        write_atomic(self.path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in records))


def write_atomic(path: Path, content: str | bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(content.encode() if isinstance(content, str) else content)
    os.replace(tmp, path)


def _version_key(r: dict) -> tuple:
    return (r["policy"], r["scenario"], r["seed"], r["policy_version"], r["scenario_version"])


def _episode_key(r: dict) -> tuple:
    return (r["policy"], r["scenario"], r["seed"], json.dumps(r.get("overrides", {}), sort_keys=True))


# --- running -----------------------------------------------------------------------------------
def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_episodes(jobs: list[tuple[str, str, int]], overrides: dict, workers: int):
    """Yield the record of each ``(policy, scenario, seed)`` job as it finishes; ``workers`` > 1
    maps them over spawned processes (each loads numba's on-disk cache of the kernels)."""
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield evaluate_episode(*job, **overrides)
        return
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding tqdm's thread
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx)
    try:
        pending = {pool.submit(evaluate_episode, *job, **overrides) for job in jobs}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _cost(job: tuple[str, str, int]) -> float:
    sc = Scenario.preset(job[1])
    return sc.n_robots * sc.duration


def leaderboard(policies, scenarios, seeds, out, workers: int | None = None, overrides: dict | None = None,
                progress: bool | None = None) -> dict:  # fmt: skip
    """Evaluate what ``out/results.jsonl`` lacks, then write and return the leaderboard (the
    JSON schema). ``policies``: built-in names or ``module:factory`` specs (the reference is
    added first); ``progress``: tqdm's ``disable`` is ``not progress`` (None: only on a tty)."""
    overrides = dict(overrides or {})
    policies = list(dict.fromkeys([REFERENCE, *policies]))
    for spec in policies:
        load_policy(spec)  # unknown names and failed imports stop the run before any episode
    scenarios = check_scenarios(scenarios, overrides)
    seeds = tuple(int(s) for s in seeds)
    pv = {p: policy_version(p) for p in policies}
    sv = {s: scenario_version(s, overrides) for s in scenarios}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out / RESULTS)
    stored = store.load()
    index = {_version_key(r): r for r in stored}
    key = lambda p, s, seed: (p, s, seed, pv[p], sv[s])  # noqa: E731
    wanted = [(p, s, seed) for p in policies for s in scenarios for seed in seeds]
    missing = sorted((w for w in wanted if key(*w) not in index), key=_cost, reverse=True)
    bar = tqdm(total=len(missing), desc="episodes", unit="ep", disable=None if progress is None else not progress)
    with bar:
        for rec in run_episodes(missing, overrides, workers or default_workers()):
            rec.update(policy_version=pv[rec["policy"]], scenario_version=sv[rec["scenario"]])
            store.append(rec)
            index[_version_key(rec)] = rec
            bar.update()
    current = {w: index[key(*w)] for w in wanted}
    live = {_version_key(r) for r in current.values()}
    episodes = {_episode_key(r) for r in current.values()}
    kept = [r for r in index.values() if _version_key(r) in live or _episode_key(r) not in episodes]
    if missing or len(kept) != len(stored):
        store.rewrite(sorted(kept, key=lambda r: (*_episode_key(r), r["policy_version"], r["scenario_version"])))
    board = summarize(current, policies, scenarios, seeds, {p: is_privileged(p) for p in policies}, overrides)
    write_outputs(board, out)
    board["evaluated"] = len(missing)
    return board


# --- scoring -----------------------------------------------------------------------------------
def _mean(values) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return math.fsum(vals) / len(vals) if vals else None


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else (1.0 if a == b else math.inf)


def geometric_mean(values) -> float:
    values = list(values)
    if any(v <= 0 for v in values):
        return 0.0
    return math.exp(math.fsum(math.log(v) for v in values) / len(values))


def summarize(records: dict, policies, scenarios, seeds, privileged: dict, overrides: dict | None = None) -> dict:
    """The leaderboard from ``records[(policy, scenario, seed)]``: per-scenario means over the
    seeds, ``J_rel`` against the reference, ``score``; entries sorted by score."""
    entries = []
    for p in policies:
        per = {}
        for s in scenarios:
            recs = [records[(p, s, seed)] for seed in seeds]
            per[s] = {k: _mean(r[k] for r in recs) for k in METRICS}
        entries.append({"policy": p, "privileged": bool(privileged.get(p, False)), "scenarios": per})
    ref = next(e for e in entries if e["policy"] == REFERENCE)["scenarios"]
    for e in entries:
        for s, m in e["scenarios"].items():
            m["J_rel"] = _ratio(m["J"], ref[s]["J"])
        e["score"] = geometric_mean(m["J_rel"] for m in e["scenarios"].values())
    entries.sort(key=lambda e: (e["score"], e["policy"]))
    entries = [{"policy": e["policy"], "score": e["score"], "privileged": e["privileged"],
                "scenarios": e["scenarios"]} for e in entries]  # fmt: skip
    failures = [
        {"policy": r["policy"], "scenario": r["scenario"], "seed": r["seed"], "error": r["error"]}
        for r in records.values()
        if r.get("error")
    ]
    return {"suite": SUITE, "seeds": list(seeds), "overrides": dict(overrides or {}), "entries": entries,
            "failures": sorted(failures, key=lambda f: (f["policy"], f["scenario"], f["seed"]))}  # fmt: skip


# --- outputs -----------------------------------------------------------------------------------
def _num(x: float | None, digits: int = 3) -> str:
    if x is None:
        return "-"
    if not math.isfinite(x):
        return str(x)
    s = f"{x:#.{digits}g}"
    return s.rstrip(".") if "e" not in s else f"{x:.{digits - 1}e}"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.3g}%"


def _name(e: dict) -> str:
    return f"{e['policy']} †" if e["privileged"] else e["policy"]


def _seeds_text(seeds) -> str:
    named = next((k for k, v in SEED_SETS.items() if tuple(seeds) == v), None)
    span = (
        f"{seeds[0]}-{seeds[-1]}" if list(seeds) == list(range(seeds[0], seeds[-1] + 1)) else ", ".join(map(str, seeds))
    )
    return f"{span} ({named})" if named else span


def to_markdown(board: dict) -> str:
    scenarios = list(board["entries"][0]["scenarios"])
    seeds = board["seeds"]
    lines = [
        f"# robosync leaderboard (suite {board['suite']})",
        "",
        f"Seeds {_seeds_text(seeds)}, {len(scenarios)} scenarios, {len(seeds) * len(scenarios)} episodes per policy"
        + (f"; overrides {board['overrides']}" if board["overrides"] else "")
        + ".",
        "**score** = geometric mean over the scenarios of J / J_reference: the paper's controller is 1.00, "
        "lower is better. J = min(e_track + e_sync, 1) [rad] over [t_on + 1 s, duration] (1 rad for a diverged "
        "episode); "
        "per scenario the table shows J_rel = mean J over the seeds / the reference's mean J. "
        "† privileged: reads the true state and parameters.",
        "",
        "| policy | score | " + " | ".join(scenarios) + " |",
        "|---|---:|" + "---:|" * len(scenarios),
    ]
    for e in board["entries"]:
        cells = [_num(e["scenarios"][s]["J_rel"]) for s in scenarios]
        lines.append(f"| {_name(e)} | {_num(e['score'])} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Raw metrics (means over the seeds)",
        "",
        "| policy | scenario | e_track [rad] | e_sync [rad] | e_max [rad] | u_rms [N m] | saturated | diverged | "
        "J [rad] | J_rel |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for e in board["entries"]:
        for s in scenarios:
            m = e["scenarios"][s]
            lines.append(f"| {_name(e)} | {s} | {_num(m['e_track'])} | {_num(m['e_sync'])} | {_num(m['e_max'])} | "
                         f"{_num(m['u_rms'])} | {_pct(m['saturated'])} | {_pct(m['diverged'])} | {_num(m['J'])} | "
                         f"{_num(m['J_rel'])} |")  # fmt: skip
    if board["failures"]:
        lines += ["", "## Failed episodes (scored as diverged)", "", "| policy | scenario | seed | error |",
                  "|---|---|---:|---|"]  # fmt: skip
        for f in board["failures"]:
            lines.append(f"| {f['policy']} | {f['scenario']} | {f['seed']} | {f['error'].replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def to_csv(board: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["policy", "privileged", "score", "scenario", *METRICS, "J_rel"])
    for e in board["entries"]:
        for s, m in e["scenarios"].items():
            w.writerow([e["policy"], e["privileged"], repr(e["score"]), s, *(m[k] for k in METRICS), m["J_rel"]])
    return buf.getvalue()


def to_png(board: dict) -> bytes:
    """Grouped bars of J_rel per scenario for every policy but the reference (log scale)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, Agg by default

    scenarios = list(board["entries"][0]["scenarios"])
    others = [e for e in board["entries"] if e["policy"] != REFERENCE]
    fig = Figure(figsize=(max(6.0, 1.1 * len(scenarios)) + 2.5, 4.0), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(others))
    for k, e in enumerate(others):
        xs = [i - 0.4 + width * (k + 0.5) for i in range(len(scenarios))]
        ys = [e["scenarios"][s]["J_rel"] for s in scenarios]
        ax.bar(xs, ys, width, label=f"{_name(e)} (score {_num(e['score'])})")
    ax.axhline(1.0, color="k", lw=1, ls="--", label="reference = 1")
    ax.set_yscale("log")
    ax.set_xticks(range(len(scenarios)), scenarios, rotation=20)
    ax.set_ylabel("J / J_reference (lower is better)")
    ax.set_title(f"robosync suite {board['suite']}, seeds {_seeds_text(board['seeds'])}")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    return buf.getvalue()


def write_outputs(board: dict, out: Path) -> None:
    out = Path(out)
    write_atomic(out / "leaderboard.md", to_markdown(board))
    write_atomic(out / "leaderboard.csv", to_csv(board))
    write_atomic(out / "leaderboard.json", json.dumps(board, indent=2) + "\n")
    write_atomic(out / "leaderboard.png", to_png(board))


# --- CLI ---------------------------------------------------------------------------------------
def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policies", default=",".join(BUILTIN),
                        help=f"comma list of built-in policies (default: all: {','.join(BUILTIN)})")  # fmt: skip
    parser.add_argument("--policy", action="append", default=[], metavar="MODULE:FACTORY",
                        help="add a policy factory package.module:factory (repeatable; imports and runs its code)")  # fmt: skip
    parser.add_argument("--scenarios", default=",".join(PRESETS), help="comma list of v0 presets (default: all)")
    parser.add_argument("--seeds", default="test", help="dev (0-4), test (1000-1009, default), 1000,1001 or 0-4")
    parser.add_argument("--out", default="leaderboard", help="output and results folder (default ./leaderboard)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    parser.add_argument("--duration", type=float, default=None, help="override every episode's length [s] (quick runs)")


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def run(args: argparse.Namespace) -> int:
    names = _split(args.policies)
    unknown = [n for n in names if n not in BUILTIN]
    if unknown:
        raise ValueError(f"unknown built-in policy {', '.join(unknown)}; valid: {', '.join(BUILTIN)} "
                         "(give other policies with --policy package.module:factory)")  # fmt: skip
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    overrides = {} if args.duration is None else {"duration": args.duration}
    try:
        board = leaderboard([*names, *args.policy], _split(args.scenarios), parse_seeds(args.seeds), args.out,
                            workers=args.workers, overrides=overrides)  # fmt: skip
    except KeyboardInterrupt:
        print(f"interrupted: finished episodes are in {Path(args.out) / RESULTS}; re-run to resume", file=sys.stderr)
        return 130
    out = Path(args.out)
    print(f"evaluated {board['evaluated']} episode(s); wrote {', '.join(str(out / f) for f in OUTPUTS)}")
    print()
    print(to_markdown(board).split("\n## ")[0].rstrip())
    return 0
