"""Which optional extras this venv has, for tests that need one: they skip without it, and say which."""

from __future__ import annotations

import importlib.util

import pytest


def installed(module: str) -> bool:
    """Whether ``module`` can be imported here (without importing it)."""
    try:
        return importlib.util.find_spec(module) is not None
    except ImportError:  # a parent package that is missing or refuses to load
        return False


HAVE_RL = installed("stable_baselines3") and installed("torch")
needs_rl = pytest.mark.skipif(not HAVE_RL, reason="needs the [rl] extra (stable-baselines3, torch)")
"""a test that trains, or loads a learned built-in's model (its weights are read through torch)"""


def with_rl_marks(specs) -> list:
    """Built-in policy names as test parameters, the learned ones (``ppo-*``) marked :data:`needs_rl`."""
    return [pytest.param(s, marks=needs_rl) if s.startswith("ppo-") else s for s in specs]
