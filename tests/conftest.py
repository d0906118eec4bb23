"""Shared helpers of the environment tests: short episodes of every preset, bitwise comparison,
checkers whose warnings count."""

from __future__ import annotations

import contextlib
import warnings

import numpy as np
import pytest

from envs.robosync.scenario import Scenario


def _short(name: str, duration: float = 0.05) -> dict:
    """Overrides that shorten preset ``name`` to ``duration`` seconds, keeping a switch-on inside
    the episode where the preset has one (``paper``: t_on = 5 s becomes duration / 2)."""
    overrides = {"duration": duration}
    if Scenario.preset(name).t_on > 0:
        overrides["t_on"] = duration / 2
    return overrides


EXPECTED_CHECKER_WARNINGS = (
    "infinity",  # the observation Box is unbounded (angles, velocities)
    "symmetric and normalized",  # the action Box is in N m, +-torque_limit
    "unknown reset option",  # PettingZoo's checkers pass options={"options": 1}
    "no display to draw on",  # render_test opens render_mode="human"; the test machines are headless
)


@contextlib.contextmanager
def _only_expected_warnings():
    """The checkers report many problems as warnings only: any other warning fails the test."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    unexpected = [str(w.message) for w in caught if not any(s in str(w.message) for s in EXPECTED_CHECKER_WARNINGS)]
    assert unexpected == []


def _assert_identical(a, b, path: str = "") -> None:
    """Recursive exact equality: same keys, same dtypes, same bytes (NaN equals NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{path}: keys {list(a)} != {list(b)}"
        for k in a:
            _assert_identical(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), f"{path}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_identical(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, f"{path}: {a!r} != {b!r}"
        assert a.tobytes() == b.tobytes(), f"{path}: {a!r} != {b!r}"
    else:
        assert type(a) is type(b), f"{path}: {type(a)} != {type(b)}"
        assert np.array(a).tobytes() == np.array(b).tobytes(), f"{path}: {a!r} != {b!r}"


@pytest.fixture
def short():
    """``short(name, duration=0.05)``: overrides for a short episode of a preset."""
    return _short


@pytest.fixture
def assert_identical():
    """``assert_identical(a, b)``: bitwise equality of nested step outputs."""
    return _assert_identical


@pytest.fixture
def only_expected_warnings():
    """``with only_expected_warnings(): check_env(env)``."""
    return _only_expected_warnings
