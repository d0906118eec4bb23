"""How many test seeds a board needs: the power of its separation rule, estimated from committed records.

Two rows are *separated* when their 95 % score intervals do not overlap (``scoring.overlapping``). The
question a suite's test split answers is: with ``n`` seeds per scenario, how often are two rows whose
true scores differ by a factor ``factor`` (1.2: 20 %) separated? This module answers it by simulation
from a committed board's paired episodes:

1. take two rows ``a`` and ``b`` of the store and the reference's episodes on the same seeds; scale
   ``b``'s J by the constant that makes its score exactly ``factor`` times ``a``'s on the stored seeds
   (both column statistics are homogeneous: a factor on every J of a row is the same factor on each
   ``J_rel`` and on the score), so the pair differs by ``factor`` and keeps the seed-to-seed spread and
   the pairing of real rows;
2. draw a synthetic test split: per scenario ``n`` of the stored seeds with replacement (each draw
   takes the reference's, ``a``'s and ``b``'s episode of the same seed together);
3. score it as the board does (``scoring.bootstrap``: the stratified, paired percentile bootstrap, with
   ``replicates`` replicates instead of the board's 2000, for speed) and record whether the intervals
   of ``a`` and ``b`` are disjoint;
4. the power is the fraction of ``trials`` such splits that separate them.

Resampling the stored seeds treats their spread as the population's (the bootstrap's assumption); a
suite whose scenarios spread more per seed (suite v2's sensors and networks) needs more seeds than this
says, so the chosen split (``episodes.V2_TEST_SEEDS``) sits above the smallest ``n`` that reaches the
target power. ``python -m baselines.protocol.power`` prints the table quoted in docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from baselines.protocol.scoring import REFERENCE, bootstrap, column, geometric_mean

STORE = Path(__file__).resolve().parents[1] / "results" / "leaderboard" / "results.jsonl"
"""the committed v0 board's episodes"""
TOP = ("ppo-gains", "tuned-per-scenario", "oracle", "adaptive")
"""the v0 board's top four rows, not separated from each other on its ten test seeds"""


def stored_J(path: Path = STORE, policies=(REFERENCE, *TOP)) -> dict:
    """``{policy: {scenario: J over the stored seeds, in seed order}}`` from a results store."""
    records = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    out: dict = {}
    for r in sorted(records, key=lambda r: r["seed"]):
        if r["policy"] in policies:
            out.setdefault(r["policy"], {}).setdefault(r["scenario"], []).append(r["J"])
    return {p: {s: np.array(v, dtype=float) for s, v in out[p].items()} for p in policies}


def score(J: dict, policy: str, version: int) -> float:
    """The board's score of ``policy`` under scoring ``version`` on the seeds ``J`` holds."""
    return geometric_mean(float(column(J[policy][s], J[REFERENCE][s], version)) for s in J[REFERENCE])


def separated(J: dict, a: str, b: str, version: int, rng: np.random.Generator, replicates: int) -> bool:
    """Whether the board's bootstrap (``replicates`` replicates drawn from ``rng``) separates ``a`` and ``b``."""
    n = len(next(iter(J[REFERENCE].values())))
    draws = {s: rng.integers(0, n, size=(replicates, n)) for s in J[REFERENCE]}
    ci = bootstrap({p: J[p] for p in (REFERENCE, a, b)}, REFERENCE, draws, version)
    (a_lo, a_hi), (b_lo, b_hi) = ci[a][0], ci[b][0]
    return a_hi < b_lo or b_hi < a_lo


def power(J: dict, a: str, b: str, n: int, version: int, factor: float = 1.2, trials: int = 100,
          replicates: int = 500, seed: int = 0) -> float:  # fmt: skip
    """The fraction of ``trials`` synthetic splits of ``n`` seeds per scenario on which rows ``a`` and
    ``b`` (``b`` scaled to ``factor`` times ``a``'s score) are separated (module docstring)."""
    scale = factor * score(J, a, version) / score(J, b, version)
    rows = {REFERENCE: J[REFERENCE], a: J[a], b: {s: J[b][s] * scale for s in J[b]}}
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(trials):
        pick = {s: rng.integers(0, len(v), size=n) for s, v in J[REFERENCE].items()}
        split = {p: {s: per[s][pick[s]] for s in pick} for p, per in rows.items()}
        hits += separated(split, a, b, version, rng, replicates)
    return hits / trials


def table(sizes=(10, 24, 40, 64, 96), versions=(1, 2), factor: float = 1.2, trials: int = 100,
          replicates: int = 500, path: Path = STORE, rows=TOP) -> dict:  # fmt: skip
    """``{version: {n: {"a vs b": power}}}`` for every pair of ``rows``."""
    J = stored_J(path, (REFERENCE, *rows))
    return {v: {n: {f"{a} vs {b}": power(J, a, b, n, v, factor, trials, replicates)
                    for a, b in itertools.combinations(rows, 2)} for n in sizes} for v in versions}  # fmt: skip


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m baselines.protocol.power", description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="10,24,40,64,96", help="seeds per scenario to try")
    parser.add_argument("--factor", type=float, default=1.2, help="the ratio of the two rows' true scores")
    parser.add_argument("--trials", type=int, default=100, help="synthetic splits per size and pair")
    parser.add_argument("--replicates", type=int, default=500, help="bootstrap replicates per split")
    parser.add_argument("--versions", default="1,2", help="scoring versions to score the splits by")
    args = parser.parse_args(argv)
    sizes = tuple(int(s) for s in args.sizes.split(","))
    versions = tuple(int(v) for v in args.versions.split(","))
    result = table(sizes, versions, factor=args.factor, trials=args.trials, replicates=args.replicates)
    pairs = list(next(iter(next(iter(result.values())).values())))
    print(f"P(separated) of two rows {args.factor:g}x apart, {args.trials} splits x {args.replicates} replicates, "
          f"from {STORE.relative_to(STORE.parents[3])}")  # fmt: skip
    for v, by_n in result.items():
        print(f"\nscoring version {v} (J_rel: {'ratio of means' if v == 1 else 'IQM of paired ratios'})")
        print("| seeds | " + " | ".join(pairs) + " | smallest |")
        print("|---:|" + "---:|" * (len(pairs) + 1))
        for n, p in by_n.items():
            print(f"| {n} | " + " | ".join(f"{x:.2f}" for x in p.values()) + f" | {min(p.values()):.2f} |")


if __name__ == "__main__":
    main()
