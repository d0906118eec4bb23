"""A command that compiles kernels says so first, once, and its time-left estimate leaves compiling out."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from baselines.protocol import progress
from envs.robosync import kernel_cache

COMPILE_ONE_KERNEL = """
import numba
import numpy as np
from envs.robosync import kernel_cache
from envs.robosync.layout import obs_offsets
compiled_at_import = kernel_cache.compile_seconds()
with kernel_cache.compile_notices():
    obs_offsets(np.int32(3))  # a small kernel, in a signature that no import compiles
    print(round(kernel_cache.compile_seconds() - compiled_at_import, 3))
    numba.typed.List([np.zeros(2)])  # numba's own helpers: never cached, compiled in every process, not ours
"""


def _run(cache_dir, code=COMPILE_ONE_KERNEL) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "PYTHONPATH": str(kernel_cache.ROOT)}
    env.pop(kernel_cache.NOTICE_ENV, None)
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300, check=True
    )


def test_a_cold_cache_says_it_compiles_and_a_warm_one_says_nothing(tmp_path):
    cold = _run(tmp_path)
    assert cold.stderr.splitlines() == [kernel_cache.NOTICE]
    assert float(cold.stdout) > 0  # the compile was timed
    warm = _run(tmp_path)  # the same kernel, now loaded from the cache folder; numba's typed list compiles
    assert warm.stderr == "" and float(warm.stdout) == 0.0


def test_without_the_command_a_compile_prints_nothing(tmp_path):
    quiet = _run(tmp_path, COMPILE_ONE_KERNEL.replace("with kernel_cache.compile_notices():\n    ", "if True:\n    "))
    assert quiet.stderr == "" and float(quiet.stdout) > 0


def test_the_notice_is_said_once_per_command_across_its_processes(monkeypatch, capsys):
    with kernel_cache.compile_notices():
        said = os.environ[kernel_cache.NOTICE_ENV]
        kernel_cache._announce()  # this process's first compile
        kernel_cache._announce()  # a worker's (it inherits the variable): already said
    assert capsys.readouterr().err.splitlines() == [kernel_cache.NOTICE]
    assert kernel_cache.NOTICE_ENV not in os.environ and not os.path.exists(said)  # cleaned up after the command
    kernel_cache._announce()
    assert capsys.readouterr().err == ""


class Clock:
    """A monotonic clock and a compile counter that the test advances."""

    def __init__(self, monkeypatch):
        self.now, self.compiled = 0.0, 0.0
        monkeypatch.setattr(progress.time, "monotonic", lambda: self.now)
        monkeypatch.setattr(progress, "compile_seconds", lambda: self.compiled)


def test_the_time_left_is_paced_after_the_first_update_and_leaves_compiling_out(monkeypatch, capsys):
    clock = Clock(monkeypatch)
    bar = progress.Progress(100, None, unit="steps")  # capsys' stdout is not a terminal: lines
    clock.now = clock.compiled = 47.0  # the first step took 47 s, all of it compiling
    bar.update()
    clock.now = 51.0  # then one step per second
    bar.update(4)
    clock.now, clock.compiled = 65.0, 57.0  # 10 s of these 14 went to compiling another kernel
    bar.update(5)
    assert bar.seconds_left(clock.now, 10) == pytest.approx((65.0 - 47.0 - 10.0) / 9 * 90)
    assert capsys.readouterr().out.splitlines() == [
        "steps 5/100 (5%), 51 s, about 95 s left",  # 4 steps in 4 s since the first: 95 left, not 47/5 x 95
        "steps 10/100 (10%), 65 s, about 80 s left",  # 9 steps in 8 s of work
    ]


def test_no_estimate_before_there_is_a_pace_nor_after_the_end(monkeypatch):
    clock = Clock(monkeypatch)
    bar = progress.Progress(10, False)
    clock.now = 30.0
    bar.update(5)
    assert bar.seconds_left(clock.now, 5) is None  # one update: no pace yet
    clock.now = 35.0
    bar.update(5)
    assert bar.seconds_left(clock.now, 10) is None
    resumed = progress.Progress(10, False, initial=4)
    clock.now = 40.0
    resumed.update(2)
    clock.now = 44.0
    resumed.update(2)
    assert resumed.seconds_left(clock.now, 8) == pytest.approx(4.0)  # 2 in 4 s since the first update, 2 left
