"""Tuned policies: the paper's controller with gains found by ``robosync tune``.

A gain set is the ``"gains"`` object of a ``gains.json`` written by ``robosync tune``: the observer's
``L`` and ``kappa`` (13), the feedback's ``rho`` (15) and ``K_scale`` times the scenario's coupling (6)
(``agents.gainset``: the format, the file, the parameters and the versions). The factories:

| factory | gains | leaderboard name |
|---|---|---|
| ``make`` | ``agents/artifacts/tuned/gains.json`` (one set for the whole suite) | ``tuned`` |
| ``make_per_scenario`` | ``agents/artifacts/tuned/per-scenario/<scenario>/gains.json`` | ``tuned-per-scenario`` |
| ``from_file`` | the file named by ``$ROBOSYNC_GAINS`` (or a ``gains=`` argument) | ``agents.tuned:from_file`` |

``make_per_scenario`` picks its set by ``env.scenario.name``: it knows which scenario it is in,
which a deployed controller does not (``scenario_aware = True``, the leaderboard marks it).

**How a set runs** is the file's ``"controller"``, which ``robosync tune`` writes (``baselines.tune.CONTROLLERS``):
``"guarded"`` (``tune --guarded``) runs the set under ``agents.adaptive``'s torque-limit guard
(:func:`agents.adaptive.guarded`: one set, no regime blend, the guard softening the bandwidth while
the predicted feedback torque would pass the limit), as it was tuned; ``"tuned"``, or no
``"controller"`` (files written before tune had ``--guarded``), runs it as fixed gains
(:func:`controller`); any other value is an error. The rule is :func:`policy_of`'s, and every factory
here follows it, so ``tuned-per-scenario`` may hold fixed and guarded sets side by side. Both kinds
have a batched form (``ReferenceController.batched``, ``AdaptiveController.batched``). Each
factory's ``version()`` is a hash of the gains it loads and, for a guarded set, of its controller,
so a re-tuned set, or the same gains under the guard, is re-evaluated.

**How its torque is allocated** is the file's ``"allocation"``, which ``robosync tune --allocation``
writes: ``"prioritized"`` runs a fixed set with ``agents.reference``'s saturation-aware allocation (when
a joint's torque passes the limit, the robot's other joints are re-solved for their own desired
accelerations given the clipped torque, instead of carrying eq. (14)'s inertial feedforward for an
acceleration the clipped joint cannot make); ``"plain"``, or no ``"allocation"`` (every file written
before the option), is eq. (14) as the paper has it. A guarded set allocates the same way once the guard has
scaled its feedback (as ``adaptive`` does). The version of a set with an allocation other than ``"plain"`` hashes it
too; a set without one keeps the hash it had, so its committed records are reused.

>>> from envs import robosync_v0
>>> env = robosync_v0.parallel_env("nominal", duration=1.0)
>>> kind, gains, allocation = read_set(SUITE_GAINS)  # the committed suite set: one set under the guard
>>> kind, allocation, type(make(env)).__name__
('guarded', 'prioritized', 'AdaptiveController')
"""

from __future__ import annotations

import os
from pathlib import Path

from agents.adaptive import guarded
from agents.gainset import (  # noqa: F401 - GainSet ... read_gains: this module's public names, at home in gainset
    CONTROLLER_KINDS,
    FIXED_GAINS,
    GAIN_KEYS,
    GUARDED,
    GainSet,
    check_gain_set,
    check_run,
    gains_version,
    read_gains,
    read_set,
    set_version,
)
from agents.reference import PLAIN, ReferenceController, scenario_of
from envs.robosync.portable import text_digest

GAINS_ENV_VAR = "ROBOSYNC_GAINS"
ARTIFACTS = Path(__file__).resolve().parent / "artifacts" / "tuned"
"""the committed gain sets, beside the code that loads them"""
SUITE_GAINS = ARTIFACTS / "gains.json"
V2_GAINS = ARTIFACTS / "v2" / "gains.json"
"""the set tuned on suite v2's train seeds (real sensors, actuators, networks), chosen on its dev seeds"""
PER_SCENARIO = ARTIFACTS / "per-scenario"


def controller(env, gains: dict, allocation: str = PLAIN) -> ReferenceController:
    """The reference controller for ``env`` with ``gains`` (coupling = K_scale x the scenario's K_cp) and the
    torque ``allocation`` (``agents.reference.ALLOCATIONS``)."""
    g = check_gain_set(gains)
    K = g["K_scale"] * scenario_of(env).coupling_array
    return ReferenceController.from_env(env, L=g["L"], kappa=tuple(g["kappa"]), rho=tuple(g["rho"]), coupling=K,
                                        allocation=allocation)  # fmt: skip


def policy_of(env, path: str | os.PathLike):
    """The policy for ``env`` of the ``gains.json`` at ``path``, run as its ``"controller"`` and
    ``"allocation"`` say: a :class:`ReferenceController` with fixed gains, or ``agents.adaptive.guarded``'s
    ``AdaptiveController``."""
    kind, gains, allocation = read_set(path)
    if kind == FIXED_GAINS:
        return controller(env, gains, allocation)
    return guarded(env, gains, allocation)


def _file_version(path: str | os.PathLike) -> str:
    return set_version(*read_set(path))


def make(env):
    """``tuned``: one committed gain set for the whole suite."""
    return policy_of(env, SUITE_GAINS)


def make_v2(env):
    """``tuned-v2``: one committed gain set for suite v2 (:data:`V2_GAINS`)."""
    return policy_of(env, V2_GAINS)


def per_scenario_file(name: str) -> Path:
    """The committed gains file of scenario ``name``; ValueError naming the tuned ones if none."""
    path = PER_SCENARIO / name / "gains.json"
    if not path.is_file():
        known = sorted(p.parent.name for p in PER_SCENARIO.glob("*/gains.json"))
        raise ValueError(f"no tuned gains for scenario {name!r} (looked for {path}); tuned: {', '.join(known)}")
    return path


def make_per_scenario(env):
    """``tuned-per-scenario``: the committed gain set of ``env.scenario.name`` (scenario-aware), fixed or
    guarded as its file says."""
    return policy_of(env, per_scenario_file(scenario_of(env).name))


def _gains_path(gains=None) -> Path:
    path = gains if gains is not None else os.environ.get(GAINS_ENV_VAR)
    if not path:
        raise ValueError(f"set {GAINS_ENV_VAR} to a gains.json written by `robosync tune` (or pass gains=PATH)")
    return Path(path)


def from_file(env, gains: str | os.PathLike | None = None):
    """The set of the file ``gains``, else of ``$ROBOSYNC_GAINS``, fixed or guarded as it says:
    ``ROBOSYNC_GAINS=out/gains.json robosync leaderboard --policy agents.tuned:from_file``."""
    return policy_of(env, _gains_path(gains))


def _from_file_version() -> str:
    return _file_version(_gains_path()) if os.environ.get(GAINS_ENV_VAR) else "unset"


def _per_scenario_version() -> str:
    files = sorted(PER_SCENARIO.glob("*/gains.json"))
    return text_digest("".join(f.parent.name + _file_version(f) for f in files))


make.version = lambda: _file_version(SUITE_GAINS)
make_v2.version = lambda: _file_version(V2_GAINS)
make_per_scenario.version = _per_scenario_version
make_per_scenario.scenario_aware = True
from_file.version = _from_file_version
make.batched = make_v2.batched = make_per_scenario.batched = from_file.batched = True  # Reference- and AdaptiveController.batched
