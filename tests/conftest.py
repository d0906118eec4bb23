"""Shared helpers of the environment tests: short episodes of every preset, bitwise comparison, a batch
stepped in lockstep with single envs, checkers whose warnings count."""

from __future__ import annotations

import contextlib
import os
import warnings

import gymnasium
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


def _batch_and_singles(env_id: str, n: int, scenario: str, overrides: dict) -> tuple:
    """``gymnasium.make_vec(env_id, num_envs=n)`` and ``n`` single envs (unwrapped) of the same arguments."""
    vec = gymnasium.make_vec(f"envs:{env_id}", num_envs=n, scenario=scenario, **overrides)
    singles = [gymnasium.make(f"envs:{env_id}", scenario=scenario, **overrides).unwrapped for _ in range(n)]
    return vec, singles


def _lockstep(vec, singles, n_steps: int, rng: np.random.Generator, pending=None, seed: int | None = None) -> list:
    """With ``seed``, first reset the batch with it and single env i with ``seed + i``. Then step the batch
    and the singles with the same random actions (uniform over the action space); a single env whose
    episode ended is reset (no seed) where the batch autoresets (NEXT_STEP). Env i's observation,
    reward, episode end and every info of the single env are the single env's, bitwise. Returns which
    singles are due a reset."""
    if seed is not None:
        obs, _ = vec.reset(seed=seed)
        for i, env in enumerate(singles):
            _assert_identical(obs[i], env.reset(seed=seed + i)[0], f"env {i}: first observation")
    space = vec.single_action_space
    pending = [False] * len(singles) if pending is None else pending
    for _ in range(n_steps):
        actions = rng.uniform(space.low, space.high, vec.action_space.shape).astype(np.float32)
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        for i, env in enumerate(singles):
            if pending[i]:
                (s_obs, s_info), s_rew, s_term, s_trunc = env.reset(), 0.0, False, False
                pending[i] = False
            else:
                s_obs, s_rew, s_term, s_trunc, s_info = env.step(actions[i])
                pending[i] = s_term or s_trunc
            _assert_identical(obs[i], s_obs, f"env {i}: observation")
            assert (rewards[i], terminated[i], truncated[i]) == (s_rew, s_term, s_trunc), f"env {i}"
            for key, value in s_info.items():
                _assert_identical(np.asarray(infos[key][i]), np.asarray(value), f"env {i}: info[{key!r}]")
    return pending


@pytest.fixture
def batch_and_singles():
    """``batch_and_singles(env_id, n, scenario, overrides)``: a batch of ``n`` envs and ``n`` single envs."""
    return _batch_and_singles


@pytest.fixture
def lockstep():
    """``lockstep(vec, singles, n_steps, rng, pending=None, seed=None)``: step both, asserting env i is single env i."""
    return _lockstep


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


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_a_test_folder(tmp_path_factory):
    """stable-baselines3 makes an (empty) ``SB3-<time>`` folder in the system's temp folder for every
    model that learns without a logger of its own (the client tests' models): here, in pytest's."""
    old = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3"))
    yield
    if old is None:
        os.environ.pop("SB3_LOGDIR", None)
    else:
        os.environ["SB3_LOGDIR"] = old


def pytest_collection_modifyitems(config, items):
    """The tests marked ``slow`` (a few seconds each: subprocesses, training runs) run first, so that
    with xdist the last tests a worker takes are short ones and the workers finish together."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: the others keep their order
