"""The robustness score of one axis, from a policy's curve: pure, versioned, deterministic.

A curve is, per level of the axis (the first is the nominal one), the policy's mean J over the seeds on
each scenario and whether any of those episodes diverged (or failed). A level **holds** when no
episode of it diverged and, on every scenario, its mean J is at most ``HOLD_FACTOR`` times the
policy's own mean J at the nominal level, or the reference's there if that is larger (the *floor*),
and below ``FAIL_J`` (half the 1 rad cost of failure). The
nominal level holds by the same rule against itself: a policy that diverges or costs ``FAIL_J`` there
breaks at the nominal level and scores 0. The axis's **score** is the fraction of the levels past the
nominal one that hold; its **breaking level** the first that does not (None: it holds at every level
of the sweep). The overall score is the mean of the scores of the axes the policy can run: an axis it
cannot run at all (``baselines.robustness.sweep``: it refuses the axis's scenarios, as the learned
torque policies refuse a network) is *not applicable*, neither 0 nor 1, and the
outputs show over how many axes the overall is.

Why so (``docs/robustness.md`` has the argument in full): relative to the policy's *own* nominal J, a
score says how much of the axis a policy stands, not how good it is (the table's ``J / J_ref`` says
that), so a loose policy is not rewarded for being poor; the floor keeps a policy tuned tight from being
called fragile for being good at nominal (``tuned``'s nominal J is 1 % of the reference's: 5e-5 rad of
sensor noise doubles it, yet leaves it far better than the reference without noise); a factor of 2 is far above the seed-to-seed spread of a mean over five seeds
(a few %) and far below the jump of a loop that breaks (100x and more); a diverged episode fails its
level whatever its J, since J is capped at 1 rad and a policy already poor at nominal could
otherwise diverge within its factor 2. The levels of every axis are spaced about geometrically, so
the fraction of levels is the fraction of the log range of the axis that the policy stands: an area
under a step curve. It is bounded (0 to 1), the same levels are used for every policy, and it moves by
one level's share (1/7 with the default 8 levels) when one more level holds.
"""

from __future__ import annotations

import math

from baselines.protocol.episodes import DIVERGED_COST

ROBUSTNESS_SCORING_VERSION = 2
"""Version of these rules (``HOLD_FACTOR``, what fails a level, what the overall is over); the outputs carry it.
Version 2: the overall is over the axes the policy can run (version 1 had every policy run every axis)."""
HOLD_FACTOR = 2.0
"""a level holds while its mean J stays within this factor of the nominal level's (and nothing diverged)"""
FAIL_J = DIVERGED_COST / HOLD_FACTOR
"""[rad] a mean J at or above this fails its level whatever the nominal J: half the cost of failure"""


def holds(nominal: dict, level: dict, diverged: int, floor: dict | None = None) -> bool:
    """Whether a level holds: ``diverged`` == 0 and, per scenario, ``level[s] <= HOLD_FACTOR * max(nominal[s],
    floor[s])`` and ``level[s] < FAIL_J`` (``nominal``, ``level``, ``floor``: mean J by scenario; no floor: 0)."""
    bound = {s: max(nominal[s], (floor or {}).get(s, 0.0)) for s in nominal}
    return diverged == 0 and all(level[s] <= HOLD_FACTOR * bound[s] and level[s] < FAIL_J for s in nominal)


def axis_score(curve: list[dict], floor: dict | None = None) -> dict:
    """``score`` (fraction of the levels past the first that hold), ``breaks_at`` (index of the first level
    that does not; None if none) and ``holds`` per level, for ``curve``: one ``{"J": {scenario: mean J},
    "diverged": n}`` per level, the nominal first; ``floor``: the reference's nominal mean J by scenario
    (a policy better than it at nominal holds while within ``HOLD_FACTOR`` of it).

    >>> ok, broken = {"J": {"a": 0.01}, "diverged": 0}, {"J": {"a": 0.5}, "diverged": 0}
    >>> axis_score([ok, ok, broken, ok])["score"], axis_score([ok, ok, broken, ok])["breaks_at"]
    (0.6666666666666666, 2)
    """
    if len(curve) < 2:
        raise ValueError(f"a robustness curve needs the nominal level and at least one more, got {len(curve)} level(s)")
    nominal = curve[0]["J"]
    flags = [holds(nominal, c["J"], c["diverged"], floor) for c in curve]
    past = flags[1:]
    breaks = next((k for k, ok in enumerate(flags) if not ok), None)
    return {"score": sum(past) / len(past), "breaks_at": breaks, "holds": flags}


def overall(scores: list[float]) -> float:
    """The mean of the axis scores, those of the axes the policy can run (``math.fsum``: the same scores give
    the same digits)."""
    return math.fsum(scores) / len(scores)
