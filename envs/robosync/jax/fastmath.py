"""Sine and cosine for the JAX plant as plain arithmetic, which XLA's CPU backend vectorizes.

XLA's CPU backend evaluates ``jnp.sin`` and ``jnp.cos`` one element at a time (on the 2-core AVX2
machine the docs were measured on, a float32 sine ran at about NumPy's float64 rate), while
multiplies and adds run over the vector lanes. :func:`sincos` computes both from one range
reduction and two polynomials, within 2.5 units in the last place in float32 and float64
(``tests/test_jax.py`` measures the largest error against NumPy's float64 ``sin`` and ``cos`` over
the whole documented range: 2.3 in float32, 2.0 in float64, 1.5 in float32 for ``|x| <= 4``):

* range reduction by ``pi / 2`` in four parts in float32, three in float64 (Cody and Waite):
  ``x = k pi/2 + r``, ``|r| <= pi/4``, ``k`` rounded to the nearest integer. All parts but the last
  carry few bits (12 in float32, 33 in float64), so ``k`` times them is exact while ``|k| < 2^12``
  (float32: ``|x| <= 6434``) or ``2^20``
  (float64: ``|x| <= 1.6e6``); beyond, the reduction loses bits.
* ``sin r = r + r t P(t)`` and ``cos r = 1 - t/2 + t^2 Q(t)`` with ``t = r^2``: ``P``, ``Q`` of degree
  2 (float32) or 5 (float64), the near-minimax (Chebyshev) fits on ``[0, (pi/4)^2]`` of
  ``(sin r - r) / r^3`` and ``(cos r - 1 + t/2) / t^2`` that ``mpmath.chebyfit`` returns, at 50 digits.
* the quadrant ``k mod 4`` swaps and negates the two.

The plant's friction keeps ``jnp.tanh``: XLA's CPU backend already evaluates it as a vectorized
rational function (6-15x the sine's rate, ``docs/jax.md``). Only the JAX engine uses this
module; the numba world keeps the C library's functions (and the boards their bits).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

HALF_PI_PARTS = {
    "float32": (1.5703125, 4.837512969970703125e-4, 7.549533620476723e-8, 2.5633440682570896e-12),
    "float64": (1.5707963267341256, 6.077100506303966e-11, 2.0222662487959506e-21),
}
"""``pi / 2`` as a sum of parts per dtype: each but the last truncated to 12 (float32) or 33 (float64)
significant bits, the last the rest rounded"""
SIN_COEFFICIENTS = {
    "float32": (-0.1666666466231437862, 0.0083327482706297494849, -0.00019587890880412385786),
    "float64": (-0.16666666666666664624, 0.0083333333333309484855, -0.00019841269836758574323,
                2.7557316102552440119e-6, -2.5051131845003624417e-8, 1.5918129294866608667e-10),
}  # fmt: skip
"""``P(t) = sum_i P_i t^i`` of ``sin r = r + r t P(t)`` on ``t in [0, (pi/4)^2]``"""
COS_COEFFICIENTS = {
    "float32": (0.041666664659502206772, -0.0013888303035894866037, 0.000024547942085071572513),
    "float64": (0.041666666666666665389, -0.0013888888888887397237, 0.000024801587298765687927,
                -2.7557317271729792882e-7, 2.0876146268403197893e-9, -1.1382632425521718005e-11),
}  # fmt: skip
"""``Q(t) = sum_i Q_i t^i`` of ``cos r = 1 - t/2 + t^2 Q(t)``"""
EXACT_REDUCTION = {"float32": 2**12 * np.pi / 2, "float64": 2**20 * np.pi / 2}
"""``|x|`` up to which the reduction's products with all parts but the last are exact (the range the
accuracy holds in)"""


def _horner(coefficients, t):
    out = coefficients[-1]
    for c in coefficients[-2::-1]:
        out = out * t + c
    return out


def sincos(x) -> tuple:
    """``(sin x, cos x)`` of a float32 or float64 array, element-wise (module docstring)."""
    x = jnp.asarray(x)
    name = jnp.dtype(x.dtype).name
    if name not in HALF_PI_PARTS:
        raise ValueError(f"sincos takes float32 or float64 arrays, got {name}")
    k = jnp.round(x * (2.0 / np.pi))
    r = x
    for part in HALF_PI_PARTS[name]:
        r = r - k * part
    t = r * r
    s = r + r * t * _horner(SIN_COEFFICIENTS[name], t)
    c = 1.0 - 0.5 * t + t * t * _horner(COS_COEFFICIENTS[name], t)
    quadrant = k.astype(jnp.int32)
    odd = (quadrant & 1) == 1
    sin, cos = jnp.where(odd, c, s), jnp.where(odd, s, c)
    return jnp.where((quadrant & 2) != 0, -sin, sin), jnp.where(((quadrant + 1) & 2) != 0, -cos, cos)
