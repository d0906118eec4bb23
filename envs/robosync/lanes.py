"""LLVM IR on SIMD lanes, for numba intrinsics that compute the C library's bits: a double or a vector of
doubles under construction (:class:`Lanes`), whose every operator is one IEEE operation rounded once (no
fast-math flags), per-lane masks and selects (:class:`Mask`), and a fused multiply-add only where it is
written (:func:`fma`). ``envs.robosync.libm_tanh`` and ``envs.robosync.libm_sin`` write glibc's ``tanh``,
``sin`` and ``cos`` with it."""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils

DOUBLE = ir.DoubleType()
INT64 = ir.IntType(64)
INDEX = ir.IntType(32)


def from_bits(bits: int) -> float:
    """The double whose IEEE 754 bits are ``bits``."""
    return float(np.uint64(bits).view(np.float64))


INTEGER_BITS = 6755399441055744.0  # 1.5 * 2**52: k + this holds the integer k in its low mantissa bits


def splat(t: ir.Type, scalar: ir.Constant) -> ir.Constant:
    """``scalar`` as a constant of type ``t``: itself, or in every lane of a vector type."""
    return ir.Constant(t, [scalar] * t.count) if isinstance(t, ir.VectorType) else scalar


class Lanes:
    """An LLVM double or vector of doubles under construction, with the operators the algorithm uses
    (each one IEEE operation, rounded once)."""

    def __init__(self, builder: ir.IRBuilder, value):
        self.builder, self.value = builder, value

    def same(self, v) -> ir.Value:
        """``v`` (a number or lanes) as a value of this type (a number: splat over the lanes)."""
        return v.value if isinstance(v, Lanes) else splat(self.value.type, ir.Constant(DOUBLE, float(v)))

    def _op(self, name, a, b) -> Lanes:
        return Lanes(self.builder, getattr(self.builder, name)(self.same(a), self.same(b)))

    def __add__(self, o):
        return self._op("fadd", self, o)

    def __radd__(self, o):
        return self._op("fadd", o, self)

    def __sub__(self, o):
        return self._op("fsub", self, o)

    def __rsub__(self, o):
        return self._op("fsub", o, self)

    def __mul__(self, o):
        return self._op("fmul", self, o)

    def __rmul__(self, o):
        return self._op("fmul", o, self)

    def __truediv__(self, o):
        return self._op("fdiv", self, o)

    def __neg__(self):
        return Lanes(self.builder, self.builder.fneg(self.value))

    def _compare(self, op, o) -> Mask:
        return Mask(self, self.builder.fcmp_ordered(op, self.value, self.same(o)))

    def __lt__(self, o):
        return self._compare("<", o)

    def __le__(self, o):
        return self._compare("<=", o)

    def __gt__(self, o):
        return self._compare(">", o)

    def __ge__(self, o):
        return self._compare(">=", o)

    def equals(self, o) -> Mask:
        return self._compare("==", o)

    def intrinsic(self, name: str, *args) -> Lanes:
        """``llvm.<name>`` of ``args`` (numbers or lanes of this type)."""
        t = self.value.type
        suffix = f"v{t.count}f64" if isinstance(t, ir.VectorType) else "f64"
        fn = cgutils.get_or_insert_function(
            self.builder.module, ir.FunctionType(t, [t] * len(args)), f"llvm.{name}.{suffix}"
        )
        return Lanes(self.builder, self.builder.call(fn, [self.same(a) for a in args]))

    def power_of_two(self) -> Lanes:
        """``2**k`` for these lanes' integers ``k`` in [-1022, 1023], exactly: ``k + 1023`` into the exponent bits."""
        t, b = self.value.type, self.builder
        ints = ir.VectorType(INT64, t.count) if isinstance(t, ir.VectorType) else INT64
        k = b.bitcast((self + INTEGER_BITS).value, ints)
        n = b.add(b.shl(k, splat(ints, ir.Constant(INT64, 52))), splat(ints, ir.Constant(INT64, 1023 << 52)))
        return Lanes(b, b.bitcast(n, t))


class Mask:
    """Per-lane booleans of a comparison, and the select they drive."""

    def __init__(self, like: Lanes, value):
        self.like, self.value = like, value

    def __or__(self, o):
        return Mask(self.like, self.like.builder.or_(self.value, o.value))

    def pick(self, yes, no) -> Lanes:
        """``yes`` where the mask holds, else ``no``, lane by lane (a select, not a branch)."""
        return Lanes(self.like.builder, self.like.builder.select(self.value, self.like.same(yes), self.like.same(no)))


def fma(a: Lanes, b, c) -> Lanes:
    """``a b + c`` rounded once."""
    return a.intrinsic("fma", a, b, c)


def fabs(x: Lanes) -> Lanes:
    return x.intrinsic("fabs", x)


def tuple_signature(n: int):
    return types.UniTuple(types.float64, n)(*([types.float64] * n))
