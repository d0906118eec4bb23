"""Tuned policies: the paper's controller with gains found by ``robosync tune``.

A gain set is the ``"gains"`` object of a ``gains.json`` written by ``robosync tune``::

    {"L": 40.0, "kappa": [60.0, 1200.0, 8000.0], "rho": [50.0, 625.0], "K_scale": 0.5}

``L`` and ``kappa`` are the observer's (13), ``rho`` = (rho1, rho2) the feedback's (15), and the
coupling (6) is ``K_scale`` times the scenario's own ``K_cp`` (so one gain set fits every graph and
robot count). The factories:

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

import hashlib
import json
import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from agents.reference import ALLOCATIONS, PLAIN, ReferenceController, scenario_of

GAINS_ENV_VAR = "ROBOSYNC_GAINS"
ARTIFACTS = Path(__file__).resolve().parent / "artifacts" / "tuned"
"""the committed gain sets, beside the code that loads them"""
SUITE_GAINS = ARTIFACTS / "gains.json"
PER_SCENARIO = ARTIFACTS / "per-scenario"
GAIN_KEYS = ("L", "kappa", "rho", "K_scale")
FIXED, GUARDED = "tuned", "guarded"
CONTROLLER_KINDS = (FIXED, GUARDED)
"""a gains.json's ``"controller"``: fixed gains, or one set under ``agents.adaptive``'s guard"""


def check_gains(gains, where: str = "gains") -> dict:
    """A gain set with exactly ``GAIN_KEYS``, as floats; ValueError naming what is wrong."""
    if not isinstance(gains, dict) or set(gains) != set(GAIN_KEYS):
        got = sorted(gains) if isinstance(gains, dict) else type(gains).__name__
        raise ValueError(f"{where}: a gain set needs exactly the keys {', '.join(GAIN_KEYS)}; got {got}")
    out = {"L": gains["L"], "kappa": gains["kappa"], "rho": gains["rho"], "K_scale": gains["K_scale"]}
    for key, size in (("L", None), ("kappa", 3), ("rho", 2), ("K_scale", None)):
        value = np.asarray(out[key], dtype=float) if not isinstance(out[key], str) else np.array([math.nan])
        if value.shape != (() if size is None else (size,)) or not np.all(np.isfinite(value)):
            raise ValueError(f"{where}: {key} must be {size or 'one'} finite number(s), got {out[key]!r}")
        out[key] = value.tolist()
    if out["K_scale"] < 0:
        raise ValueError(f"{where}: K_scale must be >= 0, got {out['K_scale']}")
    return out


def _read_doc(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read a gains file {path}: {exc}") from None
    if not isinstance(doc, dict) or "gains" not in doc:
        raise ValueError(f"{path}: expected a JSON object with a 'gains' entry, as robosync tune writes")
    return doc


def read_gains(path: str | os.PathLike) -> dict:
    """The checked gain set of a ``gains.json`` (its ``"gains"`` object)."""
    path = Path(path)
    return check_gains(_read_doc(path)["gains"], str(path))


class GainSet(NamedTuple):
    """A ``gains.json``'s set as it runs (:func:`read_set`)."""

    controller: str
    """how the set runs: one of ``CONTROLLER_KINDS``"""
    gains: dict
    """the checked gain set (:func:`check_gains`)"""
    allocation: str = PLAIN
    """how eq. (14)'s torque is allocated: one of ``agents.reference.ALLOCATIONS``"""


def check_run(controller: str, allocation: str, where: str = "gain set") -> None:
    """ValueError unless ``controller`` is one of ``CONTROLLER_KINDS`` and ``allocation`` one of ``ALLOCATIONS``."""
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"{where}: 'controller' must be one of {', '.join(map(repr, CONTROLLER_KINDS))} (as robosync "
                         f"tune writes; absent means {FIXED!r}), got {controller!r}")  # fmt: skip
    if allocation not in ALLOCATIONS:
        raise ValueError(f"{where}: 'allocation' must be one of {', '.join(map(repr, ALLOCATIONS))} (as robosync tune "
                         f"--allocation writes; absent means {PLAIN!r}), got {allocation!r}")  # fmt: skip


def read_set(path: str | os.PathLike) -> GainSet:
    """The :class:`GainSet` of a ``gains.json``: how its set runs (``"controller"``, absent: ``tuned``), its
    checked gains and its torque allocation (``"allocation"``, absent: ``plain``), by the module
    docstring's rules; ValueError naming the valid values for any other."""
    path = Path(path)
    doc = _read_doc(path)
    kind, allocation = doc.get("controller", FIXED), doc.get("allocation", PLAIN)
    check_run(kind, allocation, str(path))
    return GainSet(kind, check_gains(doc["gains"], str(path)), allocation)


def gains_version(gains: dict) -> str:
    """sha256 of a gain set's values (not of the file: notes beside the gains do not re-score)."""
    return hashlib.sha256(json.dumps(check_gains(gains), sort_keys=True).encode()).hexdigest()


def set_version(kind: str, gains: dict, allocation: str = PLAIN) -> str:
    """The version of a set run as ``kind`` with ``allocation``: :func:`gains_version` for fixed gains with
    the plain allocation (the hash the sets had before the guarded kind and the allocation option), a
    hash of it, the kind and (when not plain) the allocation otherwise (the same gains run otherwise
    behave differently)."""
    own = gains_version(gains)
    if kind == FIXED and allocation == PLAIN:
        return own
    tag = f"{kind}:{own}" if allocation == PLAIN else f"{kind}:{allocation}:{own}"
    return hashlib.sha256(tag.encode()).hexdigest()


def controller(env, gains: dict, allocation: str = PLAIN) -> ReferenceController:
    """The reference controller for ``env`` with ``gains`` (coupling = K_scale x the scenario's K_cp) and the
    torque ``allocation`` (``agents.reference.ALLOCATIONS``)."""
    g = check_gains(gains)
    K = g["K_scale"] * scenario_of(env).coupling_array
    return ReferenceController.from_env(env, L=g["L"], kappa=tuple(g["kappa"]), rho=tuple(g["rho"]), coupling=K,
                                        allocation=allocation)  # fmt: skip


def policy_of(env, path: str | os.PathLike):
    """The policy for ``env`` of the ``gains.json`` at ``path``, run as its ``"controller"`` and
    ``"allocation"`` say: a :class:`ReferenceController` with fixed gains, or ``agents.adaptive.guarded``'s
    ``AdaptiveController``."""
    kind, gains, allocation = read_set(path)
    if kind == FIXED:
        return controller(env, gains, allocation)
    from agents.adaptive import guarded  # agents.adaptive imports this module (check_gains)

    return guarded(env, gains, allocation)


def _file_version(path: str | os.PathLike) -> str:
    return set_version(*read_set(path))


def make(env):
    """``tuned``: one committed gain set for the whole suite."""
    return policy_of(env, SUITE_GAINS)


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
    return hashlib.sha256("".join(f.parent.name + _file_version(f) for f in files).encode()).hexdigest()


make.version = lambda: _file_version(SUITE_GAINS)
make_per_scenario.version = _per_scenario_version
make_per_scenario.scenario_aware = True
from_file.version = _from_file_version
make.batched = make_per_scenario.batched = from_file.batched = True  # Reference- and AdaptiveController.batched
