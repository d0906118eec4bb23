"""``robosync robustness --policy NAME_OR_module:factory [--suite v0] [--scenarios nominal] [--axes ...]
[--levels N] [--seeds dev] [--duration 4] [--out robustness]``: how far each axis of trouble can go before
a policy breaks.

Each axis (``--axes``, default all twelve: mass, mass-light, inertia, friction, sensor-noise, encoder, delay,
torque-noise, actuator-bandwidth, latency, packet-loss, link-failures)
makes the suite's scenario worse over its levels (``--levels N`` of them, the nominal one first; default
all 8), from nominal to well past where the reference controller breaks. Per level, every seed runs
through the evaluation protocol (the leaderboard's J, batched where the policy has a batched form); the
table gives J relative to the reference's J at the nominal level. Per axis the score is the fraction of
the levels past the nominal one that hold (no episode diverged, mean J within 2x the policy's own nominal
J); the breaking level is the first that does not; overall is the mean over the axes. The reference is
always evaluated at the nominal level (every ratio divides by it) and swept too when named.

The folder ``--out`` keeps every episode in ``results.jsonl``: a Ctrl-C loses only the episodes in flight
and a re-run resumes; records are keyed by the policy's, the axis's and the suite's versions. The
committed sweeps' records (``baselines/results/robustness``) of the same versions are copied instead of
evaluated, so naming built-ins beside your policy costs nothing. Writes robustness.json, .md, .png and
.html (one self-contained page). Default cost for a per-step policy: 85 scenarios (the nominal one and 7 levels
on each axis) x 5 seeds = 425 episodes of 4 s on nominal (docs/robustness.md has the measured times).
"""

from baselines.robustness.command import add_parser, run

__all__ = ["add_parser", "run"]
