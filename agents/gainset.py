"""Gain sets of the reference controller: their format, their files, their parameters and their versions.

Every module that reads, writes, maps or versions a gain set (``agents.tuned``, ``agents.adaptive``,
``agents.space``, ``agents.schedule``, ``robosync tune``) calls this one.

**The format.** A gain set is a dict with exactly ``GAIN_KEYS``::

    {"L": 40.0, "kappa": [60.0, 1200.0, 8000.0], "rho": [50.0, 625.0], "K_scale": 0.5}

``L`` and ``kappa`` are the observer's (13), ``rho`` = (rho1, rho2) the feedback's (15), and the
coupling (6) is ``K_scale`` times the scenario's own ``K_cp`` (so one set fits every graph and robot
count). :func:`check_gain_set` checks one (floats, sizes, ``K_scale >= 0``).

**The file.** A ``gains.json`` (``robosync tune`` writes it) holds the set under ``"gains"``, how it
runs under ``"controller"`` (``CONTROLLER_KINDS``: ``"tuned"``, :data:`FIXED_GAINS`, the reference
controller with these gains fixed, also when absent; ``"guarded"``, :data:`GUARDED`, the set under
``agents.adaptive``'s torque-limit guard) and how its torque is allocated under ``"allocation"``
(``agents.reference.ALLOCATIONS``, absent: ``"plain"``). :func:`read_set` reads all three.

**The parameters.** ``robosync tune`` and the tuner space (``agents.space``) search a set as four
physical parameters ``(p, w, z, K_scale)``:

| parameter | meaning | gains |
|---|---|---|
| ``p`` [rad/s] | the observer's poles, all at ``-p`` | ``kappa = (3 a, 3 a^2, a^3)``, ``a = KAPPA_ROOT``; ``L = p / a`` |
| ``w`` [rad/s] | the feedback's bandwidth | ``rho2 = w^2`` |
| ``z`` | the feedback's damping: eq. (15)'s error poles at ``-z w +- w sqrt(z^2 - 1)`` | ``rho1 = 2 z w`` |
| ``K_scale`` | the coupling's scale | ``K_scale`` |

:func:`gains_from_params` maps parameters to a set, :func:`params_from_gains` a set (of the default
kappa) back, :func:`rho_of` and :func:`bandwidth_of` the feedback's part alone.

**The versions.** A leaderboard record of a set is keyed by :func:`gains_version` (a digest of the
set's checked values, not of its file: notes beside the gains do not re-score) and, for a set run
otherwise than with fixed gains and the plain allocation, :func:`set_version`.

>>> g = gains_from_params(400.0, 10.0, 1.0, 1.0)
>>> g
{'L': 20.0, 'kappa': [60.0, 1200.0, 8000.0], 'rho': [20.0, 100.0], 'K_scale': 1.0}
>>> params_from_gains(g).tolist()
[400.0, 10.0, 1.0, 1.0]
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from agents.reference import ALLOCATIONS, PLAIN
from envs.robosync.portable import json_digest, text_digest

GAIN_KEYS = ("L", "kappa", "rho", "K_scale")
"""the keys of a gain set, all required"""
KAPPA_ROOT = 20.0
"""``a`` of ``kappa = (3 a, 3 a^2, a^3)``, the paper's ``(s + a)^3`` (the default kappa): ``L = p / a``"""
FIXED_GAINS, GUARDED = "tuned", "guarded"
"""a ``gains.json``'s ``"controller"``: ``"tuned"`` is the file's word for the reference controller with the
set's gains fixed (what ``tuned`` ran before ``tune --guarded``), ``"guarded"`` the set under ``agents.adaptive``'s
torque-limit guard"""
CONTROLLER_KINDS = (FIXED_GAINS, GUARDED)


def check_gain_set(gains, where: str = "gains") -> dict:
    """A gain set with exactly ``GAIN_KEYS``, as floats; ValueError naming what is wrong (``where``: whose)."""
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


# --- the parameters ------------------------------------------------------------------------------
def kappa_of(a: float = KAPPA_ROOT) -> list:
    """``[3 a, 3 a^2, a^3]``: the observer polynomial ``(s + a)^3``."""
    return [3 * a, 3 * a**2, a**3]


def rho_of(w, z):
    """``(rho1, rho2) = (2 z w, w^2)`` of a bandwidth ``w`` and a damping ``z`` (floats or arrays)."""
    return 2.0 * z * w, w * w


def bandwidth_of(rho) -> tuple[float, float]:
    """``(w, z)`` of ``rho = (rho1, rho2)``: ``w = sqrt(rho2)``, ``z = rho1 / (2 w)`` (:func:`rho_of` inverted)."""
    w = math.sqrt(rho[1])
    return w, rho[0] / (2.0 * w)


def gains_from_params(p: float, w: float, z: float, K_scale: float, a: float = KAPPA_ROOT) -> dict:
    """The gain set of the parameters ``(p, w, z, K_scale)`` (module docstring), kappa of the root ``a``."""
    rho1, rho2 = rho_of(w, z)
    return {"L": p / a, "kappa": kappa_of(a), "rho": [rho1, rho2], "K_scale": K_scale}


def params_from_gains(gains: dict, a: float = KAPPA_ROOT) -> np.ndarray:
    """``(p, w, z, K_scale)`` of a checked gain set (its kappa that of the root ``a``): ``p = L a``."""
    w, z = bandwidth_of(gains["rho"])
    return np.array([gains["L"] * a, w, z, gains["K_scale"]])


# --- the file ------------------------------------------------------------------------------------
class GainSet(NamedTuple):
    """A ``gains.json``'s set as it runs (:func:`read_set`)."""

    controller: str
    """how the set runs: one of ``CONTROLLER_KINDS``"""
    gains: dict
    """the checked gain set (:func:`check_gain_set`)"""
    allocation: str = PLAIN
    """how eq. (14)'s torque is allocated: one of ``agents.reference.ALLOCATIONS``"""


def check_run(controller: str, allocation: str, where: str = "gain set") -> None:
    """ValueError unless ``controller`` is one of ``CONTROLLER_KINDS`` and ``allocation`` one of ``ALLOCATIONS``."""
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"{where}: 'controller' must be one of {', '.join(map(repr, CONTROLLER_KINDS))} (as robosync "
                         f"tune writes; absent means {FIXED_GAINS!r}), got {controller!r}")  # fmt: skip
    if allocation not in ALLOCATIONS:
        raise ValueError(f"{where}: 'allocation' must be one of {', '.join(map(repr, ALLOCATIONS))} (as robosync tune "
                         f"--allocation writes; absent means {PLAIN!r}), got {allocation!r}")  # fmt: skip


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
    return check_gain_set(_read_doc(path)["gains"], str(path))


def read_set(path: str | os.PathLike) -> GainSet:
    """The :class:`GainSet` of a ``gains.json``: how its set runs (``"controller"``, absent: ``tuned``), its
    checked gains and its torque allocation (``"allocation"``, absent: ``plain``), by the module
    docstring's rules; ValueError naming the valid values for any other."""
    path = Path(path)
    doc = _read_doc(path)
    kind, allocation = doc.get("controller", FIXED_GAINS), doc.get("allocation", PLAIN)
    check_run(kind, allocation, str(path))
    return GainSet(kind, check_gain_set(doc["gains"], str(path)), allocation)


# --- the versions --------------------------------------------------------------------------------
def gains_version(gains: dict) -> str:
    """sha256 of a gain set's checked values (not of the file: notes beside the gains do not re-score)."""
    return json_digest(check_gain_set(gains))


def set_version(kind: str, gains: dict, allocation: str = PLAIN) -> str:
    """The version of a set run as ``kind`` with ``allocation``: :func:`gains_version` for fixed gains with
    the plain allocation (the hash the sets had before the guarded kind and the allocation option), a
    hash of it, the kind and (when not plain) the allocation otherwise (the same gains run otherwise
    behave differently)."""
    own = gains_version(gains)
    if kind == FIXED_GAINS and allocation == PLAIN:
        return own
    return text_digest(f"{kind}:{own}" if allocation == PLAIN else f"{kind}:{allocation}:{own}")
