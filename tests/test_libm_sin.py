"""``envs.robosync.libm_sin`` against the C library's ``sin`` and ``cos``: every bit, on more than 1e7 inputs that
reach every branch of glibc's ``sin``/``cos`` (tiny, Taylor, table, the one-step reduction; beyond it, through
the fallback to the C library, the four-part and multi-precision reductions and NaN/infinity), in every lane
of the one-, four-, six- and eight-lane forms; and vectors that mix lanes from :data:`QUARTER` on (or NaN) with
near ones."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from envs.robosync.libm_sin import (
    COS_TINY,
    HP0,
    QUARTER,
    SIN_TINY,
    TABLE_END,
    TAYLOR,
    cos,
    sin,
    sin3_cos1,
    sin3_cos3,
    sin6_cos2,
)

MULTI_PRECISION = 105414350.0
"""about where glibc's reduction turns multi-precision (both sides of it go through the C library here)"""


@numba.njit(cache=True)
def _libm(x, s, c):
    for i in range(x.shape[0]):
        s[i] = math.sin(x[i])
        c[i] = math.cos(x[i])


@numba.njit(cache=True)
def _sincos(x, out):
    """``np.sin`` and ``np.cos`` of one angle, side by side (LLVM may join them into one ``sincos`` call)."""
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1] = np.sin(x[i]), np.cos(x[i])


@numba.njit(cache=True)
def _one_lane(x, s, c):
    for i in range(x.shape[0]):
        s[i] = sin(x[i])
        c[i] = cos(x[i])


@numba.njit(cache=True)
def _four_lanes(x, out):
    """A window of four inputs slid one at a time: lane ``k`` of the call at ``i`` takes ``x[i + k]`` into ``out[k]``."""
    for i in range(x.shape[0] - 3):
        t = sin3_cos1(x[i], x[i + 1], x[i + 2], x[i + 3])
        for k in range(4):
            out[k, i + k] = t[k]


@numba.njit(cache=True)
def _six_lanes(x, out):
    """The same with six lanes (two vectors, the second with two spare lanes)."""
    for i in range(x.shape[0] - 5):
        t = sin3_cos3(x[i], x[i + 1], x[i + 2], x[i + 3], x[i + 4], x[i + 5])
        for k in range(6):
            out[k, i + k] = t[k]


@numba.njit(cache=True)
def _eight_lanes(x, out):
    """The same with eight lanes: every input in every lane once."""
    for i in range(x.shape[0] - 7):
        t = sin6_cos2(x[i], x[i + 1], x[i + 2], x[i + 3], x[i + 4], x[i + 5], x[i + 6], x[i + 7])
        for k in range(8):
            out[k, i + k] = t[k]


def _around(points, ulps: int) -> np.ndarray:
    """The doubles within ``ulps`` of each of ``points`` (positive)."""
    steps = np.arange(-ulps, ulps + 1, dtype=np.int64)
    return np.concatenate([(np.float64(p).view(np.int64) + steps).view(np.float64) for p in points])


def _inputs() -> np.ndarray:
    """About 1.1e7 doubles, both signs: every binade, uniform draws over each range the code distinguishes
    (and the joint angles' few turns), random bit patterns (NaN payloads, infinities), and the doubles next
    to every threshold: the ranges' bounds, the table's rounding midpoints ``(k + 1/2)/128`` (its index) and
    the multiples of pi/4 (the reduction's quadrant) up to 1e3, and near large multiples of pi/2."""
    rng = np.random.default_rng(20261224)
    binades = np.ldexp(rng.uniform(1.0, 2.0, 1_000_000), rng.integers(-1074, 1024, 1_000_000))
    edges = [SIN_TINY, COS_TINY, TAYLOR, TABLE_END, HP0, QUARTER, MULTI_PRECISION, 5e-324, 2.2250738585072014e-308]
    midpoints = (np.arange(0, 111) + 0.5) / 128
    quadrants = np.arange(1, 1300) * (math.pi / 4)
    magnitudes = np.concatenate(
        [
            binades,
            rng.uniform(0.0, TAYLOR, 1_000_000),
            rng.uniform(TAYLOR, TABLE_END, 1_500_000),
            rng.uniform(TABLE_END, QUARTER, 1_500_000),
            rng.uniform(QUARTER, 4 * math.pi, 1_500_000),
            rng.uniform(0.0, 1e3, 1_500_000),
            rng.uniform(1e3, MULTI_PRECISION * 1.01, 500_000),
            np.exp(rng.uniform(math.log(1e-9), math.log(1e9), 500_000)),
            _around(edges, 2000),
            _around(midpoints, 600),
            _around(quadrants, 200),
            _around(rng.integers(1, 60_000_000, 500) * (math.pi / 2), 100),
            [0.0, math.inf, math.nan],
        ]
    )
    signs = rng.choice([-1.0, 1.0], magnitudes.size)
    patterns = rng.integers(0, 2**63, 300_000, dtype=np.int64).view(np.float64)
    x = np.concatenate([magnitudes * signs, -magnitudes[-200_000:], patterns, [-0.0]])
    return x[: x.size - x.size % 8]


@pytest.fixture(scope="module")
def inputs():
    x = _inputs()
    assert x.size > 1e7
    s, c = np.empty_like(x), np.empty_like(x)
    _libm(x, s, c)
    return x, s.view(np.uint64), c.view(np.uint64)


def _check(name, x, got, want):
    bad = got.view(np.uint64) != want
    assert not bad.any(), f"{name}: {bad.sum()} differ, e.g. x = {x[bad][:4].tolist()}"


def test_one_lane_matches_libm_bit_for_bit(inputs):
    x, s_want, c_want = inputs
    s, c = np.empty_like(x), np.empty_like(x)
    _one_lane(x, s, c)
    _check("sin", x, s, s_want)
    _check("cos", x, c, c_want)


FORMS = [(_four_lanes, 4, (3,)), (_six_lanes, 6, (3, 4, 5)), (_eight_lanes, 8, (6, 7))]
"""each form, its lanes and which of them are cosines"""


def _check_lanes(form, lanes, cosines, x, s_want, c_want):
    out = np.empty((lanes, x.size))
    form(x, out)
    for k in range(lanes):
        part = slice(k, x.size - lanes + 1 + k)
        want = c_want if k in cosines else s_want
        _check(f"{form.__name__} lane {k}", x[part], out[k, part], want[part])


@pytest.mark.parametrize("form, lanes, cosines", FORMS)
def test_every_lane_matches_libm_bit_for_bit(inputs, form, lanes, cosines):
    _check_lanes(form, lanes, cosines, *inputs)


FAR = [QUARTER, -QUARTER, float(np.nextafter(QUARTER, 0.0)), float(np.nextafter(QUARTER, 4.0)), 3.0, -3.5,
       1e3, MULTI_PRECISION * 2, math.inf, -math.inf, math.nan, -math.nan]  # fmt: skip
"""lanes the fast path leaves to the C library (and the double just below :data:`QUARTER`, which it keeps)"""


def _mixed(rng) -> np.ndarray:
    """Near angles (uniform below :data:`QUARTER`) with a value of :data:`FAR` at about one place in eight:
    sliding windows put far lanes beside near ones, in every lane of every vector."""
    x = rng.uniform(-QUARTER, QUARTER, 400_000)
    at = rng.random(x.size) < 1 / 8
    x[at] = rng.choice(FAR, at.sum())
    return x


@pytest.mark.parametrize("form, lanes, cosines", FORMS)
def test_far_lanes_beside_near_ones(form, lanes, cosines):
    """A vector with a far lane (or NaN) is the C library's on every lane, the near ones included: the bits
    of each lane as ``math.sin``/``math.cos`` give them, whichever of the vector's lanes is far."""
    x = _mixed(np.random.default_rng(5))
    far = ~(np.abs(x) < QUARTER)
    windows = np.lib.stride_tricks.sliding_window_view(far, 4)
    mixed = windows.any(1) & ~windows.all(1)
    assert mixed.mean() > 0.3 and (windows.sum(1) == 1).sum() > 10_000
    s, c = np.empty_like(x), np.empty_like(x)
    _libm(x, s, c)
    _check_lanes(form, lanes, cosines, x, s.view(np.uint64), c.view(np.uint64))


def test_compiled_sincos_gives_the_same_bits(inputs):
    """What the RK4 used before: a sine and cosine of one angle, compiled together (one ``sincos``)."""
    x, s_want, c_want = inputs
    out = np.empty((x.size, 2))
    _sincos(x, out)
    _check("sincos sin", x, out[:, 0].copy(), s_want)
    _check("sincos cos", x, out[:, 1].copy(), c_want)


def test_inputs_reach_every_range(inputs):
    """Each range of glibc's code (and the fallback) holds many of the inputs, of both signs."""
    x = inputs[0]
    a = np.abs(x)
    bounds = [0.0, COS_TINY, SIN_TINY, TAYLOR, TABLE_END, QUARTER, MULTI_PRECISION, math.inf]
    for lo, hi in zip(bounds, bounds[1:]):
        inside = (a >= lo) & (a < hi)
        assert (inside & (x > 0)).sum() > 1000 and (inside & (x < 0)).sum() > 1000, (lo, hi)
    assert np.isnan(x).sum() > 100 and np.isinf(x).sum() >= 2
