"""The C library's ``sin`` and ``cos``, bit for bit, as arithmetic on SIMD lanes: sines and cosines side by side.

Each stage of the 2-link RK4 takes ``cos q2``, ``sin q1``, ``sin q2`` and ``sin(q1 + q2)`` (paper eq. 1's
inertia, Coriolis and gravity terms); a call into the C library for each was about a sixth of a 16-robot
step. As for ``tanh`` (:mod:`envs.robosync.libm_tanh`), every trajectory bit is pinned, so this module writes
down the C library's operations in its order, on one vector whose lanes are sines or cosines.

What the C library computes (glibc 2.36 on x86-64; IBM's accurate tables, simplified since glibc 2.28), with
``a = |x|``, the bounds read off the high word of ``a``:

- ``sin x = x`` below ``2**-26``, ``cos x = 1`` below ``2**-27``;
- below 0.85546875 (:data:`TABLE_END`), ``do_sin(x, 0)`` and ``do_cos(x, 0)``;
- below 2.426265 (:data:`QUARTER`), ``sin x = copysign(do_cos(y, hp1), x)`` and ``cos x = do_sin(ya, (y - ya) +
  hp1)`` with ``y = hp0 - a``, ``ya = y + hp1`` (pi/2 as ``hp0 + hp1``, two doubles);
- beyond, a reduction by multiples of pi/2 (four parts of it, or multi-precision), and ``x / x`` for
  infinities and NaN.

``do_sin(x, dx)`` is the sine of ``x + dx`` written as ``k/128 + r``: the table ``__sincostab`` holds ``sin``
and ``cos`` of ``k/128``, each as a double and its rounding error, and short polynomials in ``r`` (odd, to
``r^5``, for the sine, even, to ``r^6``, for the cosine) combine with them; below 0.126 a Taylor polynomial
to ``x^11`` takes over. ``do_cos`` is its twin, the table's pairs swapped and a sign flipped. ``k`` comes from
rounding: ``u = a + 3 * 2**44`` holds ``round(128 a)`` in its low mantissa bits. glibc selects its FMA build when
the library loads (this CPU has FMA and AVX2), and the contractions (``a b + c`` rounded once) are part of the
result's bits: the sequences here are read off that build's machine code (``__sin_fma``, ``__cos_fma``); the
constants and the table (``libm_sin_table``) are the library's own doubles, by their bits.

Every lane computes every case below :data:`QUARTER` and keeps its own (selects, not branches), so lanes run
together: one ``do_sin``-or-``do_cos`` a lane, its row of the table one 32-byte load. A vector with a lane from
:data:`QUARTER` on, or NaN, takes one branch, rare for joint angles (the reference policy's episodes of suite v1's
scenarios stay below 1.8 rad, ``q1 + q2 + q3`` of 3-link arms included): the C library computes its lanes. The
operations are LLVM IR without fast-math flags (:mod:`envs.robosync.lanes`, as ``libm_tanh``'s), four lanes to an
AVX2 vector. :func:`sin6_cos2` is two robots' sines (``q1``, ``q2``, ``q1 + q2`` each) and cosines (``q2`` each)
on eight lanes; :func:`sin3_cos1` is one robot's; :func:`sin3_cos3` is a 3-link arm's sines and cosines of its
link angles ``q1``, ``q1 + q2``, ``q1 + q2 + q3`` (``chain3``'s RK4) on six lanes, two vectors; :func:`sin` and
:func:`cos` are one lane. ``tests/test_libm_sin.py`` checks them against ``math.sin``/``math.cos`` and a compiled
``sincos`` on more than 1e7 inputs covering every branch, and on vectors that mix far lanes with near ones: equal
in every bit. On another C library the plant still computes these bits (below :data:`QUARTER`), the ones the
committed records hold.

>>> import math, numba
>>> pair = numba.njit(lambda a, b: sin3_cos1(a, b, a + b, b))
>>> pair(0.5, -3.0) == (math.sin(0.5), math.sin(-3.0), math.sin(-2.5), math.cos(-3.0))
True
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from envs.robosync.lanes import DOUBLE, INDEX, INT64, Lanes, Mask, fabs, fma, from_bits, splat, tuple_signature
from envs.robosync.libm_sin_table import SINCOSTAB_BITS

BIG = from_bits(0x42C8000000000000)
"""``3 * 2**44``: ``a + BIG`` rounds ``a`` to a multiple of 1/128, the table's step"""
HP0, HP1 = from_bits(0x3FF921FB54442D18), from_bits(0x3C91A62633145C07)
"""pi/2 in two doubles"""
SN3, SN5 = from_bits(0xBFC5555555555515), from_bits(0x3F811110E829872F)
"""``do_sin``'s polynomial in the remainder: ``-1/3!``, ``1/5!`` tuned"""
CS2, CS4, CS6 = from_bits(0x3FE0000000000000), from_bits(0xBFA5555555555535), from_bits(0x3F56C16BEDD9E239)
"""``do_cos``'s: ``1/2!``, ``-1/4!``, ``1/6!`` tuned (the sign flipped: ``cos r = 1 - r^2 CS(r^2)``)"""
S1, S2, S3, S4, S5 = (
    from_bits(b)
    for b in (0xBFC5555555555555, 0x3F81111111110ECE, 0xBF2A01A019DB08B8, 0x3EC71DE27B9A7ED9, 0xBE5ADDFFC2FCDF59)
)
"""the Taylor polynomial's ``-1/3!``, ``1/5!``, ... ``1/11!`` (tuned) below :data:`TAYLOR`"""
TAYLOR = from_bits(0x3FC020C49BA5E354)
"""0.126: ``do_sin`` below it uses the Taylor polynomial"""
SIN_TINY, COS_TINY = 2.0**-26, 2.0**-27
TABLE_END = from_bits(0x3FEB600000000000)
"""0.85546875, where the table ends (``do_sin(x, 0)``/``do_cos(x, 0)`` below it)"""
TABLE_BELOW = from_bits(0x3FEB5FFFFFFFFFFF)
"""the double below :data:`TABLE_END`"""
QUARTER = from_bits(0x400368FD00000000)
"""about 2.426265: from :data:`TABLE_END` up to it, the one-step reduction ``pi/2 - |x|``; from it on, the C
library itself"""


def _table() -> tuple[float, ...]:
    """:data:`_TABLE` from ``__sincostab``'s bits."""
    rows = [from_bits(b) for b in SINCOSTAB_BITS] + [0.0] * (4 * _ROWS - len(SINCOSTAB_BITS))
    cosines = []
    for k in range(0, len(rows), 4):
        sn, ssn, cs, ccs = rows[k : k + 4]
        cosines += [cs, ccs, -sn, -ssn]
    return tuple(rows + cosines)


_ROWS = 128
_TABLE = _table()
"""``__sincostab`` in rows of ``(lead, its error, other, its error)``, the terms ``do_sin`` and ``do_cos`` combine
(``(ssn + s ccs - c sn) + s cs`` added to ``sn``, ``(ccs - s ssn - c cs) - s sn`` added to ``cs``): rows k = 0..127
of ``(sin(k/128), its error, cos(k/128), its error)`` for ``do_sin``, then of ``(cos, its error, -sin, -its
error)`` for ``do_cos`` (k = 110..127 zeros, reached only by far lanes)"""


def _constant(like: Lanes, values) -> Lanes:
    """A constant of ``like``'s type from one number per lane."""
    t = like.value.type
    if isinstance(t, ir.VectorType):
        return Lanes(like.builder, ir.Constant(t, [ir.Constant(DOUBLE, float(v)) for v in values]))
    return Lanes(like.builder, ir.Constant(DOUBLE, float(values[0])))


def _flags(like: Lanes, flags) -> Mask:
    """A constant mask, one boolean per lane."""
    t, bit = like.value.type, ir.IntType(1)
    if isinstance(t, ir.VectorType):
        return Mask(like, ir.Constant(ir.VectorType(bit, t.count), [ir.Constant(bit, int(f)) for f in flags]))
    return Mask(like, ir.Constant(bit, int(flags[0])))


def _not(m: Mask) -> Mask:
    return Mask(m.like, m.like.builder.not_(m.value))


def _copysign(x: Lanes, sign: Lanes) -> Lanes:
    return x.intrinsic("copysign", x, sign)


def _rows(u: Lanes, kind: Mask) -> list[ir.Value]:
    """Each lane's row of :data:`_TABLE` as a vector of four doubles, one 32-byte load a lane: ``k`` is the low
    word of ``u`` (``|x| + BIG``), the row ``k`` of the ``do_sin`` half, or of the ``do_cos`` half on ``kind``'s
    lanes."""
    b, module = u.builder, u.builder.module
    name = "robosync_glibc_sincostab"
    table = module.globals.get(name)
    if table is None:
        values = ir.Constant(ir.ArrayType(DOUBLE, len(_TABLE)), [ir.Constant(DOUBLE, v) for v in _TABLE])
        table = cgutils.global_constant(module, name, values)
    t = u.value.type
    n = t.count if isinstance(t, ir.VectorType) else 1
    ints = ir.VectorType(INT64, n) if n > 1 else INT64

    def integers(v: int):
        return splat(ints, ir.Constant(INT64, v))

    # k < 110 below QUARTER; the mask keeps a far lane's row (garbage, recomputed) inside the padded table
    k = b.shl(b.and_(b.bitcast(u.value, ints), integers(_ROWS - 1)), integers(2))
    k = b.add(k, b.select(kind.value, integers(4 * _ROWS), integers(0)))
    row = ir.VectorType(DOUBLE, 4)
    rows = []
    for i in range(n):
        index = b.extract_element(k, ir.Constant(INDEX, i)) if n > 1 else k
        address = b.gep(table, [ir.Constant(INT64, 0), index], inbounds=True)
        load = b.load(b.bitcast(address, row.as_pointer()))
        load.align = 8
        rows.append(load)
    return rows


def _shuffle(b: ir.IRBuilder, x: ir.Value, y: ir.Value, indices) -> ir.Value:
    mask = ir.Constant(ir.VectorType(INDEX, len(indices)), [ir.Constant(INDEX, i) for i in indices])
    return b.shuffle_vector(x, y, mask)


def _columns(u: Lanes, kind: Mask) -> tuple[Lanes, ...]:
    """The four columns of each lane's row (:func:`_rows`), each a value of ``u``'s type (the rows transposed,
    four lanes at a time)."""
    b, rows = u.builder, _rows(u, kind)
    if len(rows) == 1:
        return tuple(Lanes(b, b.extract_element(rows[0], ir.Constant(INDEX, j))) for j in range(4))
    groups = []
    for g in range(0, len(rows), 4):
        r0, r1, r2, r3 = rows[g : g + 4]
        even01, odd01 = _shuffle(b, r0, r1, [0, 4, 2, 6]), _shuffle(b, r0, r1, [1, 5, 3, 7])
        even23, odd23 = _shuffle(b, r2, r3, [0, 4, 2, 6]), _shuffle(b, r2, r3, [1, 5, 3, 7])
        groups.append([_shuffle(b, lo, hi, idx) for lo, hi, idx in (
            (even01, even23, [0, 1, 4, 5]), (odd01, odd23, [0, 1, 4, 5]),
            (even01, even23, [2, 3, 6, 7]), (odd01, odd23, [2, 3, 6, 7]),
        )])  # fmt: skip
    if len(groups) == 1:
        return tuple(Lanes(b, c) for c in groups[0])
    return tuple(Lanes(b, _shuffle(b, lo, hi, list(range(8)))) for lo, hi in zip(*groups))


def _taylor(a: Lanes, da: Lanes) -> Lanes:
    """``TAYLOR_SIN``: ``a + da`` small, the FMA build's ``a + (P(a^2) a - da/2) a^2 + da``."""
    aa = a * a
    p = fma(aa, fma(aa, fma(aa, fma(aa, S5, S4), S3), S2), S1)
    return a + fma(aa, fma(p, a, -(0.5 * da)), da)


def _kind(a: Lanes, cosines) -> Mask:
    """The lanes that evaluate ``do_cos``: a cosine's below :data:`TABLE_END`, a sine's from it on. As one compare
    (AVX2 code does arithmetic on masks poorly): the sign of ``a - TABLE_END`` on a cosine's lane, of
    ``TABLE_BELOW - a`` on a sine's (``a >= TABLE_END`` is ``a > TABLE_BELOW``), each rounded once, exact in sign."""
    w = fma(a, _constant(a, [1.0 if c else -1.0 for c in cosines]), _constant(a, [-TABLE_END if c else TABLE_BELOW
                                                                                    for c in cosines]))  # fmt: skip
    return w < 0.0


def _tabulated(x: Lanes, dx: Lanes, kind: Mask) -> Lanes:
    """``|do_cos(x, dx)|`` on ``kind``'s ``do_cos`` lanes, ``|do_sin(x, dx)|`` on the others (the table forms;
    the caller puts the sign back)."""
    a = fabs(x)
    # do_cos flips dx's sign where x < 0, do_sin where x <= 0: the same here (x = 0 comes with dx = 0, whose sign
    # moves no bit of the result, or as ``y`` with do_cos; ``ya`` is never 0)
    dx = (x < 0.0).pick(-dx, dx)
    u = a + BIG
    r0 = a - (u - BIG)
    r = kind.pick(r0 + dx, r0)
    rr = r * r
    m = r * rr
    p = fma(rr, SN5, SN3)
    s = kind.pick(fma(m, p, r), r + fma(m, p, dx))
    c = rr * fma(rr, fma(rr, CS6, CS4), CS2)
    c = kind.pick(c, fma(r, dx, c))
    # do_sin: (ssn + s ccs - c sn) + s cs, added to sn; do_cos: (ccs - s ssn - c cs) - s sn, added to cs
    lead, lead_error, other, other_error = _columns(u, kind)
    return lead + fma(s, other, fma(-c, lead, fma(s, other_error, lead_error)))


def _sin_cos(x: Lanes, cosines) -> tuple[Lanes, Mask]:
    """glibc's ``cos`` on the lanes flagged in ``cosines``, its ``sin`` on the others, below :data:`QUARTER`;
    and the mask of the lanes from it on (or NaN), which hold garbage."""
    cosine = _flags(x, cosines)
    a = fabs(x)
    table, near = a < TABLE_END, a < QUARTER
    y = HP0 - a
    ya = y + HP1
    # from TABLE_END on: sin x = copysign(do_cos(y, HP1), x), cos x = do_sin(ya, (y - ya) + HP1)
    arg = table.pick(x, cosine.pick(ya, y))
    darg = table.pick(0.0, cosine.pick((y - ya) + HP1, HP1))
    kind = _kind(a, cosines)
    tabulated = _tabulated(arg, darg, kind)
    z = kind.pick(tabulated, (fabs(arg) < TAYLOR).pick(_taylor(arg, darg), tabulated))
    # the sign: a sine's is x's; a cosine's is do_sin's (its argument's), or + (do_cos). Taylor's result
    # has its argument's sign already, do_cos's is positive: one copysign puts back every lane's.
    z = _copysign(z, cosine.pick(table.pick(1.0, arg), x))
    z = (a < _constant(x, [COS_TINY if c else SIN_TINY for c in cosines])).pick(cosine.pick(1.0, x), z)
    return z, _not(near)


def _libm(builder: ir.IRBuilder, x: ir.Value, cosine: bool) -> ir.Value:
    """The C library's own ``cos(x)`` or ``sin(x)`` of one double (numba's ``math.cos``/``math.sin``)."""
    name = "llvm.cos.f64" if cosine else "llvm.sin.f64"
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(DOUBLE, [DOUBLE]), name)
    return builder.call(fn, [x])


def _pack(builder: ir.IRBuilder, values) -> Lanes:
    """One double, or a vector of the doubles ``values``."""
    if len(values) == 1:
        return Lanes(builder, values[0])
    packed = ir.Constant(ir.VectorType(DOUBLE, len(values)), ir.Undefined)
    for i, v in enumerate(values):
        packed = builder.insert_element(packed, v, ir.Constant(INDEX, i))
    return Lanes(builder, packed)


def _any(builder: ir.IRBuilder, mask: Mask) -> ir.Value:
    """Whether any lane of ``mask`` holds (one i1)."""
    t = mask.value.type
    if not isinstance(t, ir.VectorType):
        return mask.value
    wide = builder.bitcast(mask.value, ir.IntType(t.count))
    return builder.icmp_unsigned("!=", wide, ir.Constant(wide.type, 0))


def _codegen(cosines):
    """The codegen of an intrinsic on ``len(cosines)`` doubles: the cosine of those flagged, else the sine.
    Four lanes make a vector (one AVX2 register); eight are two, written out side by side. More than one
    double but not a multiple of four: the last vector's spare lanes take the sine of 0 (``_columns``
    transposes whole groups of four rows; 0 never takes the branch), their results dropped."""

    def codegen(context, builder, signature, args):
        fast, far = [], None
        for g in range(0, len(args), 4):
            group, flags = list(args[g : g + 4]), cosines[g : g + 4]
            if len(args) > 1:
                spare = 4 - len(group)
                group, flags = group + [ir.Constant(DOUBLE, 0.0)] * spare, tuple(flags) + (False,) * spare
            z, out = _sin_cos(_pack(builder, group), flags)
            lanes = [z.value] if len(args) == 1 else [builder.extract_element(z.value, ir.Constant(INDEX, i))
                                                      for i in range(len(args[g : g + 4]))]  # fmt: skip
            fast += lanes
            far = _any(builder, out) if far is None else builder.or_(far, _any(builder, out))
        fast_end = builder.basic_block
        with cgutils.if_unlikely(builder, far):
            slow = [_libm(builder, a, c) for a, c in zip(args, cosines)]
            slow_end = builder.basic_block
        results = []
        for f, v in zip(fast, slow):
            phi = builder.phi(DOUBLE)
            phi.add_incoming(f, fast_end)
            phi.add_incoming(v, slow_end)
            results.append(phi)
        if len(args) == 1:
            return results[0]
        return context.make_tuple(builder, signature.return_type, results)

    return codegen


@intrinsic
def sin6_cos2(typingctx, a, b, c, d, e, f, g, h):
    """``(sin a, ..., sin f, cos g, cos h)``, the C library's bits, on eight lanes: two robots' ``sin q1``,
    ``sin q2``, ``sin(q1 + q2)`` and their two ``cos q2``."""
    return tuple_signature(8), _codegen((False,) * 6 + (True,) * 2)


@intrinsic
def sin3_cos1(typingctx, a, b, c, d):
    """``(sin a, sin b, sin c, cos d)``, the C library's bits, on four lanes: one robot's sines and cosine."""
    return tuple_signature(4), _codegen((False,) * 3 + (True,))


@intrinsic
def sin3_cos3(typingctx, a, b, c, d, e, f):
    """``(sin a, sin b, sin c, cos d, cos e, cos f)``, the C library's bits, on six lanes (two vectors, the
    second's last two spare): a 3-link arm's sines and cosines of its three absolute link angles."""
    return tuple_signature(6), _codegen((False,) * 3 + (True,) * 3)


@intrinsic
def sin(typingctx, x):
    """``sin(x)`` of one float64, the C library's bits, without the call where ``|x| <`` :data:`QUARTER`."""
    return types.float64(types.float64), _codegen((False,))


@intrinsic
def cos(typingctx, x):
    """``cos(x)`` of one float64, the C library's bits, without the call where ``|x| <`` :data:`QUARTER`."""
    return types.float64(types.float64), _codegen((True,))
