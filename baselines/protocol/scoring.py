"""The leaderboard's score: J ratios to the reference, their geometric mean, bootstrap intervals.

Per episode ``J`` comes from ``baselines.protocol.episodes`` (``min(e_track + e_sync, 1 rad)``, 1 rad for
a failed or diverged episode). Per scenario, ``J_rel`` = the policy's mean J over the seeds /
the reference's mean J over the same seeds (a ratio of means, so a seed where both are tiny does
not dominate). ``score`` = geometric mean of ``J_rel`` over the scenarios: the reference is
exactly 1.00, lower is better, and a factor 2 better on one scenario is cancelled by a factor 2
worse on another. ``worst_ratio`` = the largest ``J_rel``: what the geometric mean lets a policy
hide.

**Scoring version 2** (suite v2, :data:`SUITE_SCORING`): ``J_rel`` is instead the interquartile mean of
the paired per-seed ratios ``J / J_reference`` (:func:`column`), which one seed cannot make (on v0's
``saturated`` one seed in ten made the ratio of means of every top row); each cell also carries the
same statistic without its worst seed (:func:`without_worst`) and its diverged episodes, which the
IQM may trim. The score, the intervals and the statistics below are as in version 1.

**Intervals.** A 95 % stratified bootstrap: each replicate resamples the seeds with replacement
within each scenario, the same draw for every policy (the episodes are paired: policy and
reference meet the same robots, trajectories and disturbances on a seed), recomputes every mean,
``J_rel`` and score, and the interval is the 2.5 and 97.5 percentiles over ``REPLICATES``
replicates drawn from a fixed seed (the same records give the same intervals, bitwise). The
reference's ratios are 1 in every replicate, so its interval is [1, 1]: the intervals say how
sure each ratio *to the reference* is. Two policies whose score intervals overlap are reported
as not separated. With one seed per scenario nothing can be resampled and every interval is a
point.

**Beside the geometric mean** (the statistics of Agarwal et al., "Deep Reinforcement Learning at the
Edge of the Statistical Precipice", 2021), each with its interval from the same replicates:

- ``iqm``: the interquartile mean of the per-episode ratios ``J / J_reference`` of the same episode
  (scenario and seed), pooled over every scenario's episodes: the mean of their middle half (a 25 %
  trimmed mean, as ``rliable.metrics.aggregate_iqm``). Per episode and paired, so the reference is
  exactly 1 as in the score; unlike the geometric mean, a quarter of the episodes at either end
  (a few diverged seeds, or a few easy ones) moves it little.
- ``p_improvement[other]``: the probability that the policy's episode costs less than ``other``'s on
  the same scenario and seed, ``P(J < J_other)`` with ties counted 1/2, averaged over the scenarios
  (each scenario has the same seeds, so this is also the mean over all episodes), against each of
  ``IMPROVEMENT_OVER`` that is on the board. 0.5 is a coin flip; 1 means better on every episode.
  Paired, so unlike rliable's ``probability_of_improvement`` (a Mann-Whitney count over all pairs of
  runs) it compares only episodes that met the same robots and disturbances.
"""

from __future__ import annotations

import math

import numpy as np

from baselines.protocol.episodes import METRICS
from envs.robosync.portable import elementwise
from envs.robosync.suites import ENV_VERSION, SUITES

IQM_CUT = 0.25
"""the share of the episode ratios cut from each end for the interquartile mean"""
SCORING_VERSION = 1
"""Version of the scoring rules: the episode metrics and J of ``baselines.protocol.episodes`` (window,
cap, failure cost) and the aggregation here; stored episodes are keyed by it. Suites v0 and v1 are
scored by version 1; a suite in :data:`SUITE_SCORING` by its own (:func:`scoring_version`)."""
SUITE_SCORING = {"v2": 2}
"""suites scored by a later version than ``SCORING_VERSION``, by name. Version 2 keeps the episode
metrics and J; its column statistic is the IQM of the paired per-seed ratios (:func:`column`)."""
COLUMN = {
    1: "the policy's mean J over the seeds / the reference's mean J over the same seeds (a ratio of means)",
    2: f"the interquartile mean ({IQM_CUT:g} cut from each end) of the per-seed ratios J / J_reference of the "
    "same scenario and seed (paired)",
}
"""each scoring version's per-scenario statistic ``J_rel``, as its board says"""

REFERENCE = "reference"
IMPROVEMENT_OVER = (REFERENCE, "tuned")
"""the policies every policy's probability of improvement is measured against, where on the board"""
STATISTICS = {
    "iqm": f"mean of the middle half ({IQM_CUT:g} cut from each end) of the per-episode J / J_reference of the same "
    "scenario and seed, pooled over the scenarios",
    "p_improvement": "P(J < J_other) over the paired episodes (same scenario and seed), ties 1/2, mean over the "
    "scenarios",
}
"""what the board's statistics beside the score are, as its JSON says"""
REPLICATES = 2000
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95


def scoring_version(suite) -> int:
    """The scoring version ``suite`` (a Suite or its name) is scored by: ``SUITE_SCORING``'s, else 1.

    >>> scoring_version("v0"), scoring_version("v2")
    (1, 2)
    """
    return SUITE_SCORING.get(getattr(suite, "name", suite), SCORING_VERSION)


def mean(values) -> float | None:
    """Exact mean of the values that are not None (None if there are none)."""
    vals = [float(v) for v in values if v is not None]
    return math.fsum(vals) / len(vals) if vals else None


def ratio(a, b):
    """``a / b``, with ``0 / 0 = 1`` and ``x / 0 = inf``; scalars or arrays."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(b > 0, a / np.where(b > 0, b, 1.0), np.where(a == b, 1.0, np.inf))
    return float(out) if out.ndim == 0 else out


def J_rel(policy_J, reference_J) -> float:
    """A scenario's ratio: the policy's mean J over the seeds / the reference's over the same seeds."""
    return ratio(mean(policy_J), mean(reference_J))


def relative(records: dict, reference: dict, scenarios, seeds, version: int = 1) -> tuple[dict, float]:
    """Per-scenario ``J_rel`` and the score (geometric mean) from the policy's and the reference's
    records keyed ``(scenario, seed)``: the leaderboard's rules (scoring ``version``: 1, v0 and v1's; 2,
    :func:`column`'s IQM, suite v2's), for tuning and training's dev score."""
    pairs = {s: ([records[(s, seed)]["J"] for seed in seeds], [reference[(s, seed)]["J"] for seed in seeds])
             for s in scenarios}  # fmt: skip
    rel = {s: J_rel(*pair) if version == 1 else float(column(*pair, version)) for s, pair in pairs.items()}
    return rel, geometric_mean(rel.values())


def geometric_mean(values) -> float:
    """Geometric mean; 0 if any value is 0."""
    values = list(values)
    if any(v <= 0 for v in values):
        return 0.0
    return math.exp(math.fsum(math.log(v) for v in values) / len(values))


# ``_log`` and ``_exp`` go through ``envs.robosync.portable.elementwise``: the C library's result on every CPU,
# so the committed board reproduces wherever it is scored.
def _log(x: float) -> float:
    return math.log(x) if x > 0 else -math.inf


def _exp(x: float) -> float:
    return math.exp(x) if x < 709.0 else math.inf


def _interval(samples: np.ndarray) -> list[float]:
    tail = 100 * (1 - CONFIDENCE) / 2
    lo, hi = np.percentile(samples, [tail, 100 - tail])
    return [float(lo), float(hi)]


def resamples(scenarios, n_seeds: int) -> dict:
    """The bootstrap's draws: per scenario, ``REPLICATES`` resamples of the seed indices with replacement
    ``(REPLICATES, n_seeds)``, from ``BOOTSTRAP_SEED``; every policy and statistic uses the same ones."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    return {s: rng.integers(0, n_seeds, size=(REPLICATES, n_seeds)) for s in scenarios}


def bootstrap(J: dict, reference: str, draws: dict, version: int = 1) -> dict:
    """Percentile intervals of ``J_rel`` per scenario and of the score, per policy, from
    ``J[policy][scenario]`` (arrays over the same seeds) and the :func:`resamples` ``draws``, under
    scoring ``version``'s column statistic (:func:`column`): ``{policy: (score_ci, {scenario: J_rel_ci})}``."""
    scenarios = list(draws)
    ref = {s: J[reference][s][draws[s]].mean(axis=1) for s in scenarios}
    out = {}
    for p, per in J.items():
        if version == 1:
            rel = {s: ratio(per[s][draws[s]].mean(axis=1), ref[s]) for s in scenarios}
        else:
            rel = {s: iqm(ratio(per[s], J[reference][s])[draws[s]], axis=1) for s in scenarios}  # column()'s
        logs = np.mean([elementwise(_log, rel[s]) for s in scenarios], axis=0)
        out[p] = (_interval(elementwise(_exp, logs)), {s: _interval(rel[s]) for s in scenarios})
    return out


def iqm(values, axis=None) -> float | np.ndarray:
    """The interquartile mean: the mean of the middle half of ``values`` (``IQM_CUT`` of them cut from
    each end, as ``scipy.stats.trim_mean`` cuts), over ``axis`` (None: all of them; else 0 or 1 of a
    2-d array). The kept values are sorted and summed exactly (``math.fsum``), so the result does not
    depend on the order NumPy would sum them in.

    >>> float(iqm([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]))
    4.5
    """
    a = np.asarray(values, dtype=float)
    if axis is None:
        return float(iqm(a.reshape(1, -1), axis=1)[0])
    rows = np.sort(a if axis in (1, -1) else a.T, axis=1)
    cut = int(IQM_CUT * rows.shape[1])
    kept = rows[:, cut : rows.shape[1] - cut]
    return np.array([math.fsum(r) / kept.shape[1] for r in kept.tolist()])


def column(policy_J, reference_J, version: int = 1):
    """A scenario's ``J_rel`` under scoring ``version`` from the policy's and the reference's J over the
    same seeds (the last axis; a 2-d array gives one value per row, a bootstrap replicate each):
    version 1, the ratio of the means; version 2, the IQM of the paired per-seed ratios.

    >>> ref, pol = [0.01, 0.01, 0.01, 0.2], [0.001, 0.001, 0.001, 0.19]  # one seed where the limit binds
    >>> round(float(column(pol, ref, 1)), 3), round(float(column(pol, ref, 2)), 3)
    (0.839, 0.1)
    """
    policy_J, reference_J = np.asarray(policy_J, dtype=float), np.asarray(reference_J, dtype=float)
    if version == 1:
        return ratio(policy_J.mean(axis=-1), reference_J.mean(axis=-1))
    rel = ratio(policy_J, reference_J)
    return iqm(rel) if rel.ndim == 1 else iqm(rel, axis=1)


def worst_seed(policy_J, reference_J) -> int:
    """The index of the seed whose paired ratio ``J / J_reference`` is the largest (the first such)."""
    return int(np.argmax(ratio(policy_J, reference_J)))


def without_worst(policy_J, reference_J, version: int = 1) -> float | None:
    """:func:`column` over the seeds but :func:`worst_seed`: whether one seed makes the column (None for
    one seed)."""
    if len(policy_J) < 2:
        return None
    keep = np.arange(len(policy_J)) != worst_seed(policy_J, reference_J)
    return float(column(np.asarray(policy_J)[keep], np.asarray(reference_J)[keep], version))


def improvement(J_a: np.ndarray, J_b: np.ndarray) -> np.ndarray:
    """Per paired episode, whether ``a`` costs less than ``b``: 1, 1/2 for a tie, 0."""
    return (J_a < J_b) + 0.5 * (J_a == J_b)


def statistics(J: dict, reference: str, draws: dict) -> dict:
    """``iqm`` and ``p_improvement`` over each of ``IMPROVEMENT_OVER`` on the board (module docstring),
    with their percentile intervals over the :func:`resamples` ``draws``, per policy of ``J[policy][scenario]``
    (arrays over the same seeds): ``{policy: {"iqm", "iqm_ci", "p_improvement", "p_improvement_ci"}}``."""
    scenarios = list(draws)
    out = {}
    for p, per in J.items():
        rel = {s: ratio(per[s], J[reference][s]) for s in scenarios}  # per episode, paired
        replicates = np.concatenate([rel[s][draws[s]] for s in scenarios], axis=1)
        stats = {"iqm": float(iqm(np.concatenate(list(rel.values())))), "iqm_ci": _interval(iqm(replicates, axis=1)),
                 "p_improvement": {}, "p_improvement_ci": {}}  # fmt: skip
        for other in (o for o in IMPROVEMENT_OVER if o in J):
            won = {s: improvement(per[s], J[other][s]) for s in scenarios}
            stats["p_improvement"][other] = float(np.mean([won[s].mean() for s in scenarios]))
            samples = np.mean([won[s][draws[s]].mean(axis=1) for s in scenarios], axis=0)
            stats["p_improvement_ci"][other] = _interval(samples)
        out[p] = stats
    return out


def overlapping(entries: list[dict]) -> list[list[str]]:
    """Pairs of policies (in board order) whose score intervals overlap: not separated."""
    pairs = []
    for i, a in enumerate(entries):
        for b in entries[i + 1 :]:
            if a["score_ci"][0] <= b["score_ci"][1] and b["score_ci"][0] <= a["score_ci"][1]:
                pairs.append([a["policy"], b["policy"]])
    return pairs


def summarize(records: dict, policies, scenarios, seeds, markers: dict | None = None, overrides: dict | None = None,
              suite=None) -> dict:  # fmt: skip
    """The leaderboard from ``records[(policy, scenario, seed)]``: per-scenario means over the
    seeds, ``J_rel`` against the reference with its interval, ``score`` with ``score_ci``,
    ``worst_ratio``; entries sorted by score. ``markers[policy]``: ``{"privileged": bool,
    "scenario_aware": bool}`` (absent: False); ``suite`` names the header (default v0)."""
    suite = suite if suite is not None else SUITES["v0"]
    version = scoring_version(suite)
    markers = markers or {}
    seeds = [int(s) for s in seeds]
    J = {p: {s: np.array([records[(p, s, seed)]["J"] for seed in seeds], dtype=float) for s in scenarios}
         for p in policies}  # fmt: skip
    draws = resamples(scenarios, len(seeds))
    intervals, stats = bootstrap(J, REFERENCE, draws, version), statistics(J, REFERENCE, draws)
    means = {p: {s: {k: mean(records[(p, s, seed)][k] for seed in seeds) for k in METRICS} for s in scenarios}
             for p in policies}  # fmt: skip
    entries = []
    for p in policies:
        per = {}
        for s in scenarios:
            rel = J_rel(J[p][s], J[REFERENCE][s]) if version == 1 else float(column(J[p][s], J[REFERENCE][s], version))
            per[s] = {**means[p][s], "J_rel": rel, "J_rel_ci": intervals[p][1][s], "worse": rel > 1.0}
            if version > 1:  # what the column is without its worst seed (v0 and v1's boards stay as they were)
                per[s].update(worst_seed=seeds[worst_seed(J[p][s], J[REFERENCE][s])],
                              J_rel_without_worst=without_worst(J[p][s], J[REFERENCE][s], version),
                              diverged_episodes=sum(bool(records[(p, s, seed)]["diverged"]) for seed in seeds))  # fmt: skip
        worst = max(scenarios, key=lambda s: per[s]["J_rel"])
        flags = markers.get(p, {})
        entries.append({
            "policy": p,
            "score": geometric_mean(m["J_rel"] for m in per.values()),
            "score_ci": intervals[p][0],
            "worst_ratio": per[worst]["J_rel"],
            "worst_scenario": worst,
            **stats[p],
            "privileged": bool(flags.get("privileged", False)),
            "scenario_aware": bool(flags.get("scenario_aware", False)),
            "failed": sum(1 for s in scenarios for seed in seeds if records[(p, s, seed)].get("error")),
            "scenarios": per,
        })  # fmt: skip
    entries.sort(key=lambda e: (e["score"], e["policy"]))
    failures = [
        {"policy": r["policy"], "scenario": r["scenario"], "seed": r["seed"], "error": r["error"]}
        for r in records.values()
        if r.get("error")
    ]
    return {
        "suite": suite.name,
        "suite_version": suite.version,
        "env_version": ENV_VERSION,
        "scoring_version": version,
        **({"column": COLUMN[version]} if version > 1 else {}),
        "seeds": seeds,
        "overrides": dict(overrides or {}),
        "bootstrap": {
            "replicates": REPLICATES,
            "seed": BOOTSTRAP_SEED,
            "confidence": CONFIDENCE,
            "method": "percentile, seeds resampled within each scenario, paired across policies",
        },  # fmt: skip
        "statistics": {**STATISTICS, "over": [o for o in IMPROVEMENT_OVER if o in policies]},
        "entries": entries,
        "not_separated": overlapping(entries),
        "failures": sorted(failures, key=lambda f: (f["policy"], f["scenario"], f["seed"])),
    }
