"""Counter-based random numbers for the compiled kernels: a draw is a pure function of ``(seed, stream,
key, counter)``, so an env's random events (packet losses and latencies, torque noise) are the same
whichever batch it runs in and in whatever order the envs are stepped, with no generator state to carry
between kernel calls, nothing to rewind when an episode ends early and nothing drawn ahead of time.

The mixing function is SplitMix64's finalizer (Steele, Lea and Flood, "Fast splittable pseudorandom
number generators", OOPSLA 2014) applied to a combination of the four words; uniforms take its top 53
bits. Only integer arithmetic and one exact float multiply: the same bits on every CPU. An env draws its
``seed`` once at reset from its own generator (only scenarios that use these draws do, so the episodes
of scenarios without them are unchanged).

>>> a = uniform(np.uint64(7), 1, 2, 3)
>>> 0.0 <= a < 1.0 and a == uniform(np.uint64(7), 1, 2, 3) and a != uniform(np.uint64(7), 1, 2, 4)
True
"""

from __future__ import annotations

import numba
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_K_STREAM = np.uint64(0xD6E8FEB86659FD93)
_K_KEY = np.uint64(0xA0761D6478BD642F)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TO_UNIT = 2.0**-53


@numba.njit(cache=True)
def mix64(z):
    """SplitMix64's finalizer of the uint64 ``z`` (a bijection of the 64-bit words)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@numba.njit(cache=True)
def uniform(seed, stream, key, counter):
    """A uniform draw in ``[0, 1)`` from the uint64 ``seed`` and the non-negative integers ``stream`` (what
    the draw is for), ``key`` (which link or joint) and ``counter`` (which control step)."""
    z = mix64(seed + _GOLDEN * np.uint64(stream + 1))
    z = mix64(z ^ (_K_STREAM * np.uint64(key + 1)))
    z = mix64(z + _K_KEY * np.uint64(counter + 1))
    return np.float64(z >> _S11) * _TO_UNIT


@numba.njit(cache=True)
def centred(seed, stream, key, counter):
    """A zero-mean draw of unit variance: the sum of four uniforms, centred and scaled (Irwin-Hall, bounded
    by +-2 sqrt(3)); integer and exact arithmetic only, no transcendental function."""
    s = 0.0
    for r in range(4):
        s += uniform(seed, stream, key, 4 * counter + r)
    return (s - 2.0) * 1.7320508075688772


def episode_seed(rng: np.random.Generator) -> np.uint64:
    """The counter-based seed of an episode, drawn from its generator (one 64-bit draw)."""
    return np.uint64(rng.integers(0, 2**63, dtype=np.int64))
