"""The C library's ``tanh``, bit for bit, as arithmetic that runs on SIMD lanes: two or four at once.

The plant's friction (paper eq. 2) takes four ``tanh`` per evaluation of the 2-link dynamics, 1024 per
control period of 16 robots, and a call into the C library for each was over half of the RK4's time.
Every trajectory bit is pinned (the golden rollouts, the committed boards), so a cheaper approximation
is not an option; the same operations in the same order are. This module writes them down.

What the C library computes (glibc 2.36 on x86-64, this project's platform; fdlibm's algorithm): with
``a = |x|``, ``tanh(x) = x (1 + x)`` below ``2**-55``, ``-t / (t + 2)`` with ``t = expm1(-2 a)`` below 1,
``1 - 2 / (t + 2)`` with ``t = expm1(2 a)`` below 22, and 1 beyond (``x + x`` for a NaN), the sign of ``x``
put back. glibc picks its ``expm1`` when the library loads: on a CPU with FMA and AVX2 a build compiled
with FMA, whose contractions (``a b + c`` rounded once) are part of the result's bits; :func:`_expm1` is
that build's operation sequence, read off its machine code: the reduction ``x = k ln2 + r``
(``k = trunc(x / ln2 +- 1/2)``, ``k = 0`` below ``ln2 / 2``, ``+-1`` below ``3 ln2 / 2``, ``r`` and its rounding
error ``c`` from ``ln2`` split in two), the rational approximation of ``expm1(r)`` with the polynomial in
``r^2 / 2`` evaluated in pairs, and the reconstruction, one formula per range of ``k``, scaled by ``2**k``.
Branches become selects: every lane computes every case and keeps its own, so lanes run together.

The operations are emitted as LLVM IR (no fast-math flags: IEEE semantics, and a fused multiply-add only
where the C library has one) on a vector of 2, 4 or 8 doubles; :func:`tanh2`, :func:`tanh4` and :func:`tanh8` are
numba intrinsics (one call, one vector), :func:`tanh` the one-lane form. ``tests/test_libm_tanh.py`` checks all
four against ``math.tanh`` on more than 1e7 inputs covering every branch: equal in every bit. On another
C library the plant still computes these bits, the ones the committed records hold.

>>> import math, numba
>>> pair = numba.njit(lambda a, b: tanh2(a, b))
>>> pair(0.5, -30.0) == (math.tanh(0.5), -1.0)
True
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from envs.robosync.lanes import (
    DOUBLE,
    INDEX,
    Lanes,
    Mask,
    fabs,
    fma,
    from_bits,
    tuple_signature,
)

LN2_HI = from_bits(0x3FE62E42FEE00000)
"""ln 2's leading 32 bits: ``k LN2_HI`` is exact for the ``k`` of a double's range"""
LN2_LO = from_bits(0x3DEA39EF35793C76)
"""ln 2 - LN2_HI"""
INV_LN2 = from_bits(0x3FF71547652B82FE)
Q = tuple(
    from_bits(b)
    for b in (0xBFA11111111110F4, 0x3F5A01A019FE5585, 0xBF14CE199EAADBB7, 0x3ED0CFCA86E65239, 0xBE8AFDB76E09C32D)
)
"""fdlibm's Q1..Q5: ``expm1``'s rational approximation on [-ln2/2, ln2/2]"""
NO_REDUCTION = from_bits(0x3FD62E4300000000)
"""``|x|`` below it: ``k = 0`` (the C code's high-word test ``<= 0x3fd62e42``, about ln2 / 2)"""
ONE_STEP = from_bits(0x3FF0A2B200000000)
"""``|x|`` below it (and above :data:`NO_REDUCTION`): ``k = +-1`` (about 3 ln2 / 2)"""
TINY = 2.0**-55
"""``|x|`` below it: ``tanh(x) = x (1 + x)``"""
SATURATED = 22.0
"""``|x|`` from it on: ``tanh(x) = +-1``"""
def _trunc(x: Lanes) -> Lanes:
    """``x`` rounded toward zero to an integer (the C code's conversion to ``int``)."""
    return x.intrinsic("trunc", x)


def _expm1(x: Lanes) -> Lanes:
    """glibc's FMA build of ``expm1`` on the arguments ``tanh`` gives it, [2, 44) and (-2, -2**-54]."""
    u = fabs(x)
    negative = x < 0.0
    k = _trunc(x * INV_LN2 + negative.pick(-0.5, 0.5))
    k = (u < ONE_STEP).pick(negative.pick(-1.0, 1.0), k)
    k = (u < NO_REDUCTION).pick(0.0, k)
    hi = fma(-k, LN2_HI, x)
    lo = k * LN2_LO
    r = hi - lo
    c = (hi - r) - lo
    half_r = 0.5 * r
    s = r * half_r
    s2 = s * s
    q1, q2, q3, q4, q5 = Q
    r1 = fma(s2 * s2, fma(s, q5, q4), fma(s2, fma(s, q3, q2), fma(s, q1, 1.0)))
    t = fma(-r1, half_r, 3.0)
    e = s * ((r1 - t) / fma(-r, t, 6.0))
    unreduced = r - fma(e, r, -s)
    e = fma(e - c, r, -c) - s
    scale, inverse = k.power_of_two(), (-k).power_of_two()
    y = (k < 20.0).pick(((1.0 - inverse) - (e - r)) * scale, ((r - (e + inverse)) + 1.0) * scale)
    y = ((k <= -2.0) | (k > 56.0)).pick((1.0 - (e - r)) * scale - 1.0, y)
    y = k.equals(-1.0).pick(fma(r - e, 0.5, -0.5), y)
    return k.equals(0.0).pick(unreduced, y)


def _tanh(x: Lanes) -> Lanes:
    """glibc's ``tanh`` on each lane (module docstring)."""
    a = fabs(x)
    big = a >= 1.0
    t = _expm1(big.pick(a + a, a * -2.0))
    q = big.pick(2.0, -t) / (t + 2.0)
    z = big.pick(1.0 - q, q)
    z = (a >= SATURATED).pick(1.0, z)
    z = (x < 0.0).pick(-z, z)
    z = (a < TINY).pick(x * (1.0 + x), z)
    nan = Mask(x, x.builder.fcmp_unordered("uno", x.value, x.value))
    return nan.pick(x + x, z)


def _lanes_codegen(context, builder, signature, args):
    """Pack the arguments into one vector, take its tanh, unpack into the returned tuple."""
    n = len(args)
    packed = ir.Constant(ir.VectorType(DOUBLE, n), ir.Undefined)
    for i, a in enumerate(args):
        packed = builder.insert_element(packed, a, ir.Constant(INDEX, i))
    result = _tanh(Lanes(builder, packed)).value
    out = context.get_constant_undef(signature.return_type)
    for i in range(n):
        out = builder.insert_value(out, builder.extract_element(result, ir.Constant(INDEX, i)), i)
    return out


@intrinsic
def tanh2(typingctx, a, b):
    """``(tanh(a), tanh(b))`` of two float64, the C library's bits, on two lanes at once."""
    return tuple_signature(2), _lanes_codegen


@intrinsic
def tanh4(typingctx, a, b, c, d):
    """``(tanh(a), tanh(b), tanh(c), tanh(d))`` of four float64, the C library's bits, on four lanes at once."""
    return tuple_signature(4), _lanes_codegen


@intrinsic
def tanh8(typingctx, a, b, c, d, e, f, g, h):
    """The ``tanh`` of eight float64, the C library's bits, on eight lanes at once (two AVX2 vectors, their
    operations interleaved: two robots' friction in one dependency chain's time)."""
    return tuple_signature(8), _lanes_codegen


@intrinsic
def tanh(typingctx, x):
    """``tanh(x)`` of one float64, the C library's bits, without the call (a loop over it vectorizes)."""

    def codegen(context, builder, signature, args):
        return _tanh(Lanes(builder, args[0])).value

    return types.float64(types.float64), codegen
