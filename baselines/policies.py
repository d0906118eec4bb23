"""Policies by name: the built-in registry and ``package.module:factory`` specs.

A factory takes the env and returns a policy with ``reset(seed=None)`` and ``act(observations:
dict) -> dict``. **Loading a policy imports and runs its code**: evaluate only code you trust.
Nothing is unpickled.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class PolicyEntry:
    """A built-in policy: its ``module:factory`` target, a line on what it is and its version.

    ``version`` changes whenever the policy's behaviour does (new gains, a fixed bug), never for a
    comment or a refactor: the leaderboard keys stored episodes by it, and the golden rollouts
    (``tests/test_golden.py``) fail when behaviour changes without a bump."""

    target: str
    description: str = ""
    version: int = 1


BUILTIN = {
    "reference": PolicyEntry("agents.reference:make", description="the paper's observer-based controller"),
    "reference-no-eso": PolicyEntry("agents.reference:make_no_eso", description="ablation: eta^ = 0"),
    "zero": PolicyEntry("agents.classical:make_zero", description="zero torque (the floor)"),
    "pd": PolicyEntry("agents.classical:make_pd", description="PD + nominal gravity compensation"),
    "oracle": PolicyEntry("agents.classical:make_oracle", description="computed torque on the true state and model"),
}
"""Built-in policy names -> entries; ``reference`` is the one every score is relative to."""


def resolve(spec: str) -> str:
    """The ``module:factory`` target of a built-in name or a spec; ValueError for anything else."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a policy must be a built-in name or 'package.module:factory', got {spec!r}")
    if spec in BUILTIN:
        return BUILTIN[spec].target
    module, sep, attr = spec.partition(":")
    if not sep or not module or not attr.isidentifier():
        raise ValueError(
            f"unknown policy {spec!r}; built-in policies: {', '.join(BUILTIN)}, "
            "or give a factory as 'package.module:factory'"
        )
    return spec


def load_policy(spec: str) -> Callable:
    """The factory ``make(env) -> policy`` for a built-in name or a ``package.module:factory`` spec.

    Imports the module, which **runs its code**: load only policies you trust. Raises ValueError
    naming the valid built-ins for an unknown name, and saying why for a failed import or a
    missing or non-callable factory."""
    target = resolve(spec)
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import-time failure of user code: say which and why
        raise ValueError(
            f"cannot import policy module {module_name!r} (from {spec!r}): {type(exc).__name__}: {exc}"
        ) from exc
    factory = getattr(module, attr, None)
    if not callable(factory):
        found = "not found" if factory is None else f"not callable ({type(factory).__name__})"
        raise ValueError(f"policy factory {attr!r} in module {module_name!r} is {found}; expected make(env) -> policy")
    return factory


def is_privileged(spec: str) -> bool:
    """Whether a policy reads privileged state: its factory's ``privileged`` attribute (False when
    absent), for built-ins and specs alike. Imports the module."""
    return bool(getattr(load_policy(spec), "privileged", False))
