"""``envs.robosync.libm_tanh`` against the C library's ``tanh``: every bit, on more than 1e7 inputs that
reach every branch of glibc's ``tanh`` and of the ``expm1`` it calls, in the one-, two-, four- and eight-lane forms."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from envs.robosync.libm_tanh import NO_REDUCTION, ONE_STEP, SATURATED, TINY, tanh, tanh2, tanh4, tanh8

FMA_BUILD = [
    (0.11228083211543272, 0x3FBC9FAB501489A3),
    (-0.1537841778313911, 0xBFC387D8E188C49A),
    (0.5230243600125581, 0x3FDEB8D34D0F5981),
    (-0.1119984154205591, 0xBFBC8D643C1BD7C6),
]
"""Inputs whose ``tanh`` glibc's two builds of ``expm1`` (with and without FMA) round differently (about 5
in 10 000 of [-1, 1] do), and the FMA build's bits: the ones the plant computes"""


def _bits(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).view(np.uint64)


@numba.njit(cache=True)
def _libm(x, out):
    for i in range(x.shape[0]):
        out[i] = math.tanh(x[i])


@numba.njit(cache=True)
def _one_lane(x, out):
    for i in range(x.shape[0]):
        out[i] = tanh(x[i])


@numba.njit(cache=True)
def _two_lanes(x, out):
    for i in range(0, x.shape[0], 2):
        out[i], out[i + 1] = tanh2(x[i], x[i + 1])


@numba.njit(cache=True)
def _four_lanes(x, out):
    for i in range(0, x.shape[0], 4):
        out[i], out[i + 1], out[i + 2], out[i + 3] = tanh4(x[i], x[i + 1], x[i + 2], x[i + 3])


@numba.njit(cache=True)
def _eight_lanes(x, out):
    for i in range(0, x.shape[0], 8):
        t = tanh8(x[i], x[i + 1], x[i + 2], x[i + 3], x[i + 4], x[i + 5], x[i + 6], x[i + 7])
        for k in range(8):
            out[i + k] = t[k]


def _around(points, ulps: int) -> np.ndarray:
    """The doubles within ``ulps`` of each of ``points`` (positive)."""
    steps = np.arange(-ulps, ulps + 1, dtype=np.int64)
    return np.concatenate([(np.float64(p).view(np.int64) + steps).view(np.float64) for p in points])


def _inputs() -> np.ndarray:
    """About 1.1e7 doubles, both signs: every binade from the subnormals to the largest, uniform draws where
    tanh is neither x nor +-1, random bit patterns (NaN payloads, infinities), and the doubles next to every
    threshold: tanh's (2**-55, 1, 22), its expm1's at the argument 2|x| (no reduction, k = -1, then each k
    from -3 to 64, where k picks its formula)."""
    rng = np.random.default_rng(20261224)
    binades = np.ldexp(rng.uniform(1.0, 2.0, 1_500_000), rng.integers(-1074, 1024, 1_500_000))
    k_steps = (np.arange(-3, 65) - 0.5) * math.log(2) / 2
    edges = [TINY, 1.0, SATURATED, NO_REDUCTION / 2, ONE_STEP / 2, *np.abs(k_steps), 5e-324, 2.2250738585072014e-308]
    magnitudes = np.concatenate(
        [
            binades,
            rng.uniform(0.0, 1.0, 1_500_000),
            rng.uniform(1.0, 22.0, 1_500_000),
            rng.uniform(0.0, 25.0, 500_000),
            _around(edges, 4000),
            [0.0, np.inf, 1.7976931348623157e308],
        ]
    )
    patterns = rng.integers(0, 2**64, 500_000, dtype=np.uint64, endpoint=False).view(np.float64)
    nans = np.array([0x7FF8000000000000, 0x7FF0000000000001, 0xFFF8000000000123], dtype=np.uint64).view(np.float64)
    x = np.concatenate([magnitudes, -magnitudes, patterns, nans])
    return x[: x.size // 8 * 8]


def _reproduces_fma_build() -> bool:
    return all(_bits(math.tanh(x)) == b for x, b in FMA_BUILD)


def test_the_fma_builds_bits_on_any_platform():
    x = np.array([x for x, _ in FMA_BUILD])
    out = np.empty_like(x)
    _four_lanes(x, out)
    assert _bits(out).tolist() == [b for _, b in FMA_BUILD]


@pytest.mark.skipif(not _reproduces_fma_build(), reason="this C library's tanh is not glibc's with the FMA expm1")
def test_every_bit_of_the_c_library_tanh():
    x = _inputs()
    assert x.size > 10_000_000
    reference = np.empty_like(x)
    _libm(x, reference)
    sample = x[::97]  # numba's math.tanh is the C library's, as Python's is
    assert (_bits([math.tanh(v) for v in sample.tolist()]) == _bits(reference[::97])).all()
    for lanes in (_one_lane, _two_lanes, _four_lanes, _eight_lanes):
        out = np.empty_like(x)
        lanes(x, out)
        wrong = np.flatnonzero(_bits(out) != _bits(reference))
        assert wrong.size == 0, f"{lanes.__name__}: {wrong.size} differ, first tanh({x[wrong[0]]!r})"


def test_branch_values():
    """The branches' own results: x itself below 2**-55 (signed zeros kept), +-1 from 22 on, NaN kept."""
    x = np.array([0.0, -0.0, 5e-324, -TINY / 2, SATURATED, -np.inf, np.inf, np.nan])
    out = np.empty_like(x)
    _four_lanes(x, out)
    assert _bits(out[:4]).tolist() == _bits(x[:4]).tolist()
    assert out[4:7].tolist() == [1.0, -1.0, 1.0]
    assert np.isnan(out[7])
