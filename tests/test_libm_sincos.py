"""The C library's ``sincos`` returns the bits of its ``sin`` and ``cos``: where the RK4 of two robots
(``dynamics.rk4_pair``) takes the sine and the cosine of one angle in one basic block, LLVM calls ``sincos``
once instead of ``sin`` and ``cos``, and the committed records hold the bits of ``sin`` and ``cos``."""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import re

import numba
import numpy as np
import pytest

LIBM = ctypes.util.find_library("m")


def _bits(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).view(np.uint64)


def _inputs(rng: np.random.Generator, n: int) -> np.ndarray:
    """About ``12 n`` doubles, both signs: every binade from the subnormals to the largest double (the C
    library reduces large arguments in several ways, a multi-word reduction from about 1e8 on), uniform
    draws of the angles a plant meets, the doubles next to multiples of pi/2 (where the reduction cancels),
    random bit patterns (NaN payloads, infinities) and zeros, infinities and NaNs."""
    binades = np.ldexp(rng.uniform(1.0, 2.0, 2 * n), rng.integers(-1074, 1024, 2 * n))
    angles = np.concatenate([rng.uniform(0.0, 2 * math.pi, n), rng.uniform(0.0, 200.0, n), rng.uniform(0, 1e9, n)])
    quarter_turns = rng.integers(1, 2**40, n // 2) * (math.pi / 2)
    near = (quarter_turns.view(np.int64) + rng.integers(-3, 4, n // 2)).view(np.float64)
    patterns = rng.integers(0, 2**64, n // 2, dtype=np.uint64).view(np.float64)
    special = np.array([0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, np.inf, np.nan, 1e22, 2.0**1023])
    magnitudes = np.concatenate([binades, angles, near, special])
    return np.concatenate([magnitudes, -magnitudes, patterns])


@numba.njit
def _sin_and_cos(x, s, c):
    """Both of each ``x``, in one block: LLVM makes the pair one ``sincos`` call."""
    for i in range(x.shape[0]):
        v = x[i]
        s[i], c[i] = np.sin(v), np.cos(v)


@numba.njit
def _sin(x, s):
    for i in range(x.shape[0]):
        s[i] = np.sin(x[i])


@numba.njit
def _cos(x, c):
    for i in range(x.shape[0]):
        c[i] = np.cos(x[i])


def _calls(kernel) -> set[str]:
    """The C library's trigonometric functions ``kernel``'s machine code calls."""
    asm = "".join(kernel.inspect_asm().values())
    return set(re.findall(r"\$(sin|cos|sincos),", asm))


def _differ(got, want) -> int:
    return int(np.count_nonzero(_bits(got) != _bits(want)))


@pytest.mark.skipif(LIBM is None, reason="no C math library to load")
def test_sincos_gives_the_bits_of_sin_and_cos():
    """The C library's ``sincos`` itself (the symbol the compiled kernels call), through ctypes, against
    ``math.sin`` and ``math.cos`` (the C library's ``sin`` and ``cos``), on 1.2e5 inputs."""
    sincos = ctypes.CDLL(LIBM).sincos
    sincos.argtypes = [ctypes.c_double, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double)]
    sincos.restype = None
    x = _inputs(np.random.default_rng(20261224), 10_000)
    s, c = ctypes.c_double(), ctypes.c_double()
    got_s, got_c = np.empty_like(x), np.empty_like(x)
    for i, v in enumerate(x.tolist()):
        sincos(v, ctypes.byref(s), ctypes.byref(c))
        got_s[i], got_c[i] = s.value, c.value
    finite = np.isfinite(x)  # math.sin(inf) raises; the C library gives NaN
    assert np.isnan(got_s[~finite]).all() and np.isnan(got_c[~finite]).all()
    angles = x[finite].tolist()
    assert _differ(got_s[finite], [math.sin(v) for v in angles]) == 0
    assert _differ(got_c[finite], [math.cos(v) for v in angles]) == 0


def test_a_fused_sine_and_cosine_are_the_separate_ones():
    """A sine and a cosine of the same value in one block compile to one ``sincos`` call, and give the bits
    of a lone ``sin`` and a lone ``cos`` (each a call of its own) on 1.2e7 inputs, NaN payloads included."""
    x = _inputs(np.random.default_rng(7), 1_000_000)
    s, c, s1, c1 = (np.empty_like(x) for _ in range(4))
    _sin_and_cos(x, s, c)
    _sin(x, s1)
    _cos(x, c1)
    assert _calls(_sin_and_cos) == {"sincos"} and _calls(_sin) == {"sin"} and _calls(_cos) == {"cos"}
    assert _differ(s, s1) == 0 and _differ(c, c1) == 0
    sample = x[np.isfinite(x)][::101]
    assert _bits([math.sin(v) for v in sample.tolist()]).tolist() == _bits(s[np.isfinite(x)][::101]).tolist()
