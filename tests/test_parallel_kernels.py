"""Batches of ``PARALLEL_FROM`` envs or more step on every core (the numba ``prange`` kernels
``world._step_parallel`` and ``loop._run_parallel``): env i of such a batch is the single env
seeded s + i, bit for bit, under sensor noise (a noise block refilled mid-episode, in the gains mode
mid-decision) and across an autoreset."""

from __future__ import annotations

import numpy as np
import pytest

from agents import loop
from envs.robosync import world
from envs.robosync.world import NOISE_BLOCK, PARALLEL_FROM

N = PARALLEL_FROM + 1
DURATION = 0.3
"""[s] episode length: 301 measurements, more than one noise block"""


@pytest.fixture
def calls(monkeypatch):
    """``calls(module, name)``: a list that gets an entry for every call reaching kernel ``module.name``."""

    def spy(module, name: str) -> list:
        kernel, seen = getattr(module, name), []

        def counted(*args):
            seen.append(name)
            return kernel(*args)

        monkeypatch.setattr(module, name, counted)
        return seen

    return spy


def test_torque_batch_on_every_core_is_the_single_env(short, batch_and_singles, lockstep, calls):
    vec, singles = batch_and_singles("RoboSync-v0", N, "noisy", short("noisy", DURATION))
    parallel = calls(world, "_step_parallel")
    n = singles[0].scenario.n_steps
    assert n + 1 > NOISE_BLOCK
    lockstep(vec, singles, n + 3, np.random.default_rng(0), seed=3)  # an episode, the autoreset, two steps more
    assert parallel, f"a batch of {N} envs did not step with the parallel kernel"


def test_gains_batch_on_every_core_is_the_single_env(short, batch_and_singles, lockstep, calls):
    vec, singles = batch_and_singles("RoboSyncGains-v0", N, "noisy", short("noisy", DURATION))
    parallel = calls(loop, "_run_parallel")
    steps = singles[0].scenario.n_steps // singles[0].steps_per_decision + 2  # an episode, the autoreset, one more
    lockstep(vec, singles, steps, np.random.default_rng(0), seed=3)
    assert parallel, f"a gains batch of {N} envs did not run with the parallel kernel"
    assert len(parallel) > steps, "no decision period was resumed after a noise refill"
