"""Rigid-body dynamics of planar 2-DOF arms (paper eqs. 1, 2 and the M, C, g of section 3).

Nothing here knows about Gymnasium or PettingZoo. Arrays carry a leading batch axis of robots
(and, flattened into it, environments): positions ``q`` and velocities ``dq`` are ``(n, 2)``,
the state ``x = [q1, q2, dq1, dq2]`` is ``(n, 4)``.

The paper's M, C and g depend on the physical parameters only through lumped constants,

    a1 = m1 lc1^2 + m2 (l1^2 + lc2^2) + I1 + I2 + gr1^2 Ir1 + Ir2     M11 = a1 + 2 a2 cos q2
    a2 = m2 l1 lc2                                                    M12 = M21 = a4 + a2 cos q2
    a3 = m2 lc2^2 + I2 + gr2^2 Ir2                                    M22 = a3
    a4 = m2 lc2^2 + I2 + gr2 Ir2
    b1 = g (m1 lc1 + m2 l1)                           g1 = b1 sin q1 + b2 sin(q1 + q2)
    b2 = g m2 lc2                                     g2 = b2 sin(q1 + q2)

and ``C dq = (-a2 sin q2 (2 dq1 dq2 + dq2^2), a2 sin q2 dq1^2)``. The ``Ir``/``gr`` terms are the
motors' rotors (``ArmParams.Ir``): motor k sits at joint k, carried by link k - 1 (motor 1 by the
base), its rotor turning at ``gr_k dq_k`` relative to its carrier; its kinetic energy
``Ir_k (th_{k-1}' + gr_k dq_k)^2 / 2`` adds the constants above and nothing else (no gravity, no
Coriolis term). Without rotors ``a4 = a3``, the paper's model. A parameter row ``P`` holds the six
inertial and gravity constants and the ten friction coefficients (``PARAM_COLUMNS``; ``a4`` last, so
that the older columns keep their places). The scalar kernels below use
only arithmetic, ``np.sin``/``np.cos`` and :func:`friction_tanh`, so the same source runs element-wise on
NumPy arrays (the controllers' model) and compiled by numba inside the RK4 loop (the plant), where the
friction's four ``tanh`` run on four SIMD lanes with the C library's bits (``envs.robosync.libm_tanh``).
The plant advances its robots two at a time (:func:`rk4_pair`): the same operations per robot, so the
same bits, with two robots' work interleaved.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import types
from numba.extending import overload

from envs.robosync.libm_sin import sin3_cos1, sin6_cos2
from envs.robosync.libm_tanh import tanh4, tanh8

PARAM_COLUMNS = (
    "a1", "a2", "a3", "b1", "b2",
    "Bv1", "Bv2", "Bf1_1", "Bf1_2", "w1_1", "w1_2", "Bf2_1", "Bf2_2", "w2_1", "w2_2", "a4",
)  # fmt: skip
N_PARAMS = len(PARAM_COLUMNS)
# named columns of a parameter row, for the kernels (numba reads module-level ints as constants)
A1, A2, A3, B1, B2 = 0, 1, 2, 3, 4
BV1, BV2, BF1_1, BF1_2, W1_1, W1_2, BF2_1, BF2_2, W2_1, W2_2 = range(5, 15)
A4 = 15

Pair = tuple[float, float]
JOINT_PAIRS = ("Bv", "Bf1", "w1", "Bf2", "w2", "Ir", "gr")
"""the per-joint fields of a 2-link arm: friction (eq. 2) and motors"""


def _pair(owner: str, name: str, value) -> Pair:
    arr = np.asarray(value, dtype=float)
    if arr.shape == ():
        arr = np.array([arr, arr])
    if arr.shape != (2,):
        raise ValueError(f"{owner}.{name} must be a number or a pair (joint 1, joint 2), got {value!r}")
    return (float(arr[0]), float(arr[1]))


def _scalars(arm, names) -> None:
    """Check that the fields ``names`` of the frozen dataclass ``arm`` are finite numbers; store them as floats."""
    for f in names:
        v = getattr(arm, f)
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise TypeError(f"{type(arm).__name__}.{f} must be a finite number, got {v!r}")
        object.__setattr__(arm, f, float(v))


def _joint_pairs(arm) -> None:
    """Store the per-joint fields of ``arm`` (:data:`JOINT_PAIRS`) as float pairs and check their signs:
    rotor inertia, viscous and Coulomb levels >= 0, sharpness > 0, |Bf2| <= Bf1."""
    owner = type(arm).__name__
    for f in JOINT_PAIRS:
        object.__setattr__(arm, f, _pair(owner, f, getattr(arm, f)))
    checks = (
        ("Ir", lambda v: v >= 0, ">= 0"),
        ("gr", lambda v: True, "a number"),
        ("Bv", lambda v: v >= 0, ">= 0"),
        ("Bf1", lambda v: v >= 0, ">= 0"),
        ("w1", lambda v: v > 0, "> 0"),
        ("w2", lambda v: v > 0, "> 0"),
    )
    for f, ok, what in checks:
        if not all(ok(v) and math.isfinite(v) for v in getattr(arm, f)):
            raise ValueError(f"{owner}.{f} must be finite and {what} on both joints, got {getattr(arm, f)}")
    if any(abs(b2) > b1 or not math.isfinite(b2) for b1, b2 in zip(arm.Bf1, arm.Bf2)):
        raise ValueError(f"{owner}.Bf2 must satisfy |Bf2| <= Bf1 per joint, got Bf2={arm.Bf2}, Bf1={arm.Bf1}")


def _friction_row(arm) -> list[float]:
    return [*arm.Bv, *arm.Bf1, *arm.w1, *arm.Bf2, *arm.w2]


class _TwoLink:
    """What a drawing and a scenario ask of either form of 2-link arm."""

    @property
    def n_links(self) -> int:
        """Joints (and links) of the arm: 2."""
        return 2

    @property
    def link_lengths(self) -> tuple[float, float]:
        """``(l1, l2)`` [m]: what a drawing of the arm needs."""
        return (self.l1, self.l2)


@dataclass(frozen=True)
class ArmParams(_TwoLink):
    """Physical parameters of one 2-DOF arm. Friction fields are per joint ``(joint1, joint2)``.

    Friction on joint k (paper eq. 2, written with tanh):
    ``p_k = Bv_k dq_k + Bf1_k tanh(w1_k dq_k) + Bf2_k tanh(w2_k dq_k)``.
    """

    m1: float = 0.6
    """mass of link 1 [kg] (not given in the paper; slender-rod estimate from I1)"""
    m2: float = 0.5
    """mass of link 2 [kg]"""
    l1: float = 0.35
    """length of link 1 [m]"""
    l2: float = 0.3
    """length of link 2 [m] (enters only the drawing, not the dynamics)"""
    lc1: float = 0.175
    """joint 1 to centre of mass of link 1 [m]"""
    lc2: float = 0.145
    """joint 2 to centre of mass of link 2 [m]"""
    I1: float = 0.0064
    """moment of inertia of link 1 about its centre of mass [kg m^2]"""
    I2: float = 0.004
    """moment of inertia of link 2 about its centre of mass [kg m^2]"""
    g: float = 9.81
    """gravitational acceleration [m/s^2]"""
    Bv: Pair = (0.05, 0.05)
    """viscous friction [N m s/rad], >= 0"""
    Bf1: Pair = (0.1, 0.1)
    """Coulomb-like friction level [N m], >= 0"""
    w1: Pair = (20.0, 20.0)
    """sharpness of the Coulomb term [s/rad], > 0"""
    Bf2: Pair = (0.05, 0.05)
    """second tanh term [N m], |Bf2| <= Bf1 (negative with w2 < w1: a Stribeck drop)"""
    w2: Pair = (2.0, 2.0)
    """sharpness of the second term [s/rad], > 0"""
    Ir: Pair = (0.0, 0.0)
    """rotor inertia of each joint's motor about its own axis [kg m^2], >= 0 (0: no motor model)"""
    gr: Pair = (1.0, 1.0)
    """gear ratio of each joint's motor, signed: its rotor turns at ``gr dq`` relative to the link that
    carries it (negative: against the joint); enters as ``gr^2 Ir`` and, for motor 2, ``gr Ir`` in M12"""

    def __post_init__(self):
        _scalars(self, ("m1", "m2", "l1", "l2", "lc1", "lc2", "I1", "I2", "g"))
        for f in ("m1", "m2", "l1", "l2", "I1", "I2"):
            if getattr(self, f) <= 0:
                raise ValueError(f"ArmParams.{f} must be > 0, got {getattr(self, f)}")
        if self.g < 0:
            raise ValueError(f"ArmParams.g must be >= 0, got {self.g}")
        for f, link in (("lc1", "l1"), ("lc2", "l2")):
            if not 0 <= getattr(self, f) <= getattr(self, link):
                raise ValueError(f"ArmParams.{f} must lie in [0, {link}={getattr(self, link)}], got {getattr(self, f)}")
        _joint_pairs(self)

    def scaled(self, mass: float = 1.0, friction: float = 1.0) -> ArmParams:
        """A copy with both masses times ``mass`` and every friction level times ``friction``.

        The inertias scale with the masses (same geometry, denser links); the motors' rotors stay."""
        fr = lambda p: (p[0] * friction, p[1] * friction)  # noqa: E731
        return dataclasses.replace(
            self, m1=self.m1 * mass, m2=self.m2 * mass, I1=self.I1 * mass, I2=self.I2 * mass,
            Bv=fr(self.Bv), Bf1=fr(self.Bf1), Bf2=fr(self.Bf2),
        )  # fmt: skip

    def with_factor(self, field: str, factor: float) -> ArmParams:
        """A copy with the scalar field ``field`` (``m2``, ``I1``, ``g`` ...) times ``factor``: a parameter change."""
        return dataclasses.replace(self, **{field: getattr(self, field) * factor})

    def row(self) -> np.ndarray:
        """The lumped parameter row ``P`` (``PARAM_COLUMNS``), float64 ``(N_PARAMS,)``. Without rotors
        (``Ir`` 0) the link terms are the bits they always were: the rotor terms add exact zeros."""
        m1, m2, l1, lc1, lc2 = self.m1, self.m2, self.l1, self.lc1, self.lc2
        (ir1, ir2), (gr1, gr2) = self.Ir, self.gr
        a3 = m2 * lc2**2 + self.I2
        return np.array([
            m1 * lc1**2 + m2 * (l1**2 + lc2**2) + self.I1 + self.I2 + (gr1 * gr1 * ir1 + ir2),
            m2 * l1 * lc2,
            a3 + gr2 * gr2 * ir2,
            self.g * (m1 * lc1 + m2 * l1),
            self.g * m2 * lc2,
            *_friction_row(self),
            a3 + gr2 * ir2,
        ])  # fmt: skip


LUMPED_FIELDS = ("a1", "a2", "a3", "a4", "b1", "b2")


@dataclass(frozen=True)
class LumpedArm(_TwoLink):
    """A 2-DOF arm given by its lumped constants (module docstring), the form identification yields;
    it steps with the same kernel as ``ArmParams`` (whose ``row`` it is when built ``from_arm``).

    No mass distribution is needed, nor must one exist with positive inertias about the centres: it is
    validated for what makes eq. (1) well-posed, ``M(q)`` positive definite for every ``q`` (``a3 > 0``
    and ``det M > 0`` at ``cos q2 = +-1``, where the concave determinant is least), and the friction's
    signs, as ``ArmParams``'s.

    >>> arm = LumpedArm.from_joint_axis(m=(0.64, 0.56), l=(0.2, 0.3), r=(0.2, 0.32), J=(0.027, 0.054),
    ...                                 Ir=1e-4, gr=(6.0, -6.0))
    >>> round(arm.a3 - arm.a4, 6)      # the rotor of motor 2: gr^2 Ir - gr Ir
    0.0042
    >>> LumpedArm(a1=0.1, a2=0.2, a3=0.05, a4=0.05, b1=1.0, b2=0.5)
    Traceback (most recent call last):
    ...
    ValueError: LumpedArm: M(q) is not positive definite at q2 = 0: det M = a3 (a1 + 2 a2) - (a4 + a2)^2 = -0.0375 <= 0
    """

    a1: float
    """M11's constant part [kg m^2]: ``M11 = a1 + 2 a2 cos q2``"""
    a2: float
    """the coupling of the links [kg m^2]: ``m2 l1 lc2``"""
    a3: float
    """``M22`` [kg m^2], > 0"""
    a4: float
    """M12's constant part [kg m^2]: ``M12 = a4 + a2 cos q2`` (``a3`` without rotors)"""
    b1: float
    """gravity on joint 1 [N m]: ``g1 = b1 sin q1 + b2 sin(q1 + q2)``"""
    b2: float
    """gravity on joint 2 [N m]: ``g2 = b2 sin(q1 + q2)``"""
    Bv: Pair = ArmParams.Bv
    """viscous friction [N m s/rad], >= 0 (as ``ArmParams``)"""
    Bf1: Pair = ArmParams.Bf1
    """Coulomb-like friction level [N m], >= 0"""
    w1: Pair = ArmParams.w1
    """sharpness of the Coulomb term [s/rad], > 0"""
    Bf2: Pair = ArmParams.Bf2
    """second tanh term [N m], |Bf2| <= Bf1"""
    w2: Pair = ArmParams.w2
    """sharpness of the second term [s/rad], > 0"""
    Ir: Pair = (0.0, 0.0)
    """rotor inertias [kg m^2], already inside ``a1, a3, a4``: kept for the record only"""
    gr: Pair = (1.0, 1.0)
    """gear ratios, already inside ``a1, a3, a4``: kept for the record only"""
    l1: float = ArmParams.l1
    """length of link 1 [m], for drawings only"""
    l2: float = ArmParams.l2
    """length of link 2 [m], for drawings only"""

    def __post_init__(self):
        _scalars(self, LUMPED_FIELDS + ("l1", "l2"))
        _joint_pairs(self)
        if self.a3 <= 0:
            raise ValueError(f"LumpedArm: M(q) is not positive definite: M22 = a3 = {self.a3} <= 0")
        for cos, at, sign in ((1.0, "0", "+"), (-1.0, "pi", "-")):
            det = self.a3 * (self.a1 + 2.0 * self.a2 * cos) - (self.a4 + self.a2 * cos) ** 2
            if not det > 0:
                raise ValueError(f"LumpedArm: M(q) is not positive definite at q2 = {at}: det M = "
                                 f"a3 (a1 {sign} 2 a2) - (a4 {sign} a2)^2 = {det:.4g} <= 0")  # fmt: skip

    @classmethod
    def from_arm(cls, arm: ArmParams) -> LumpedArm:
        """The lumped constants of a mass-distribution arm: the same row, the same bits."""
        row = arm.row()
        lumped = dict(zip(LUMPED_FIELDS, row[[A1, A2, A3, A4, B1, B2]].tolist()))
        return cls(**lumped, **{f: getattr(arm, f) for f in JOINT_PAIRS}, l1=arm.l1, l2=arm.l2)

    @classmethod
    def from_joint_axis(cls, m, l, r, J, Ir=0.0, gr=1.0, g: float = 9.81, **friction) -> LumpedArm:
        """An arm from joint-axis parameters, as identification reports them: per link ``(link 1, link 2)``
        the mass ``m``, length ``l``, centre-of-mass distance ``r`` from its joint and inertia ``J`` about its
        joint (``J = I + m r^2``; ``J2 < m2 r2^2`` is allowed), the motors' rotor inertias ``Ir`` and signed
        gear ratios ``gr``; ``friction``: ``Bv, Bf1, w1, Bf2, w2`` as ``ArmParams``'s."""
        (m1, m2), (l1, l2), (r1, r2), (J1, J2) = (_pair("LumpedArm", k, v) for k, v in
                                                  (("m", m), ("l", l), ("r", r), ("J", J)))  # fmt: skip
        (ir1, ir2), (gr1, gr2) = _pair("LumpedArm", "Ir", Ir), _pair("LumpedArm", "gr", gr)
        return cls(a1=J1 + J2 + m2 * l1 * l1 + gr1 * gr1 * ir1 + ir2, a2=m2 * l1 * r2, a3=J2 + gr2 * gr2 * ir2,
                   a4=J2 + gr2 * ir2, b1=g * (m1 * r1 + m2 * l1), b2=g * m2 * r2, Ir=(ir1, ir2), gr=(gr1, gr2),
                   l1=l1, l2=l2, **friction)  # fmt: skip

    def scaled(self, mass: float = 1.0, friction: float = 1.0) -> LumpedArm:
        """A copy with every inertial and gravity constant times ``mass`` (rotors included: they are
        inside the constants) and every friction level times ``friction``."""
        fr = lambda p: (p[0] * friction, p[1] * friction)  # noqa: E731
        return dataclasses.replace(self, **{f: getattr(self, f) * mass for f in LUMPED_FIELDS},
                                   Bv=fr(self.Bv), Bf1=fr(self.Bf1), Bf2=fr(self.Bf2))  # fmt: skip

    def with_factor(self, field: str, factor: float) -> LumpedArm:
        """A copy with one lumped constant (``a1`` .. ``b2``) times ``factor``: a parameter change."""
        if field not in LUMPED_FIELDS:
            raise ValueError(f"unknown parameter {field!r} of a LumpedArm; valid: {', '.join(LUMPED_FIELDS)}")
        return dataclasses.replace(self, **{field: getattr(self, field) * factor})

    def row(self) -> np.ndarray:
        """The parameter row ``P`` (``PARAM_COLUMNS``), float64 ``(N_PARAMS,)``."""
        a1, a2, a3, a4, b1, b2 = (getattr(self, f) for f in LUMPED_FIELDS)
        return np.array([a1, a2, a3, b1, b2, *_friction_row(self), a4])


def param_table(robots) -> np.ndarray:
    """Stack the rows of a sequence of ``ArmParams`` (or ``LumpedArm``) into ``(n, N_PARAMS)``."""
    return np.stack([r.row() for r in robots])


# --- kernels: scalar in the RK4 loop, element-wise on arrays for the controllers' models ------
# ``P`` is indexed on its first axis: a row ``(N_PARAMS,)`` inside the loop, ``table.T`` (N_PARAMS, n) outside.


def friction_tanh(x11, x21, x12, x22):
    """The four ``tanh`` of eq. (2), ``tanh(w1_k dq_k)`` and ``tanh(w2_k dq_k)`` of joints 1 and 2: ``np.tanh``
    of each. Compiled on four float64 (the RK4's scalars), one :func:`~envs.robosync.libm_tanh.tanh4` on four
    SIMD lanes, the same bits."""
    return np.tanh(x11), np.tanh(x21), np.tanh(x12), np.tanh(x22)


@overload(friction_tanh)
def _friction_tanh(x11, x21, x12, x22):
    if all(x == types.float64 for x in (x11, x21, x12, x22)):
        return lambda x11, x21, x12, x22: tanh4(x11, x21, x12, x22)
    return lambda x11, x21, x12, x22: (np.tanh(x11), np.tanh(x21), np.tanh(x12), np.tanh(x22))


@numba.njit(cache=True, inline="always")
def mass_given(c, P):
    """:func:`mass_matrix` given ``c = cos q2``."""
    return P[A1] + 2.0 * P[A2] * c, P[A4] + P[A2] * c, P[A3] + 0.0 * c


@numba.njit(cache=True)
def mass_matrix(q2, P):
    """Entries ``(M11, M12, M22)`` of the inertia matrix M(q) (paper section 3); M21 = M12."""
    return mass_given(np.cos(q2), P)


@numba.njit(cache=True, inline="always")
def sines(q1, q2):
    """``(sin q1, sin q2, sin(q1 + q2))``, the sines that C and g take."""
    return np.sin(q1), np.sin(q2), np.sin(q1 + q2)


@numba.njit(cache=True, inline="always")
def friction_arguments(dq1, dq2, P):
    """The arguments of eq. (2)'s four ``tanh``: ``w1_k dq_k`` and ``w2_k dq_k`` of joints 1 and 2."""
    return P[W1_1] * dq1, P[W2_1] * dq1, P[W1_2] * dq2, P[W2_2] * dq2


@numba.njit(cache=True, inline="always")
def bias_given(dq1, dq2, P, s, t):
    """:func:`bias_torque` given ``s``, the :func:`sines`, and ``t``, the ``tanh`` of the :func:`friction_arguments`."""
    s1, s2, s12 = s
    coriolis = P[A2] * s2
    n1 = -coriolis * (2.0 * dq1 * dq2 + dq2 * dq2) + P[B1] * s1 + P[B2] * s12
    n2 = coriolis * dq1 * dq1 + P[B2] * s12
    t11, t21, t12, t22 = t
    n1 = n1 + P[BV1] * dq1 + P[BF1_1] * t11 + P[BF2_1] * t21
    n2 = n2 + P[BV2] * dq2 + P[BF1_2] * t12 + P[BF2_2] * t22
    return n1, n2


@numba.njit(cache=True)
def bias_torque(q1, q2, dq1, dq2, P):
    """``C(q, dq) dq + g(q) + p(dq)``: Coriolis/centrifugal, gravity and friction (eqs. 1, 2)."""
    x11, x21, x12, x22 = friction_arguments(dq1, dq2, P)
    return bias_given(dq1, dq2, P, sines(q1, q2), friction_tanh(x11, x21, x12, x22))


@numba.njit(cache=True, inline="always")
def acceleration_given(dq1, dq2, u1, u2, P, c, s, t):
    """:func:`acceleration` given ``c = cos q2``, ``s``, the :func:`sines`, and ``t``, the friction's ``tanh``."""
    m11, m12, m22 = mass_given(c, P)
    n1, n2 = bias_given(dq1, dq2, P, s, t)
    r1 = u1 - n1
    r2 = u2 - n2
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@numba.njit(cache=True)
def acceleration(q1, q2, dq1, dq2, u1, u2, P):
    """Paper eq. (1): ``ddq = M(q)^-1 (u - C(q, dq) dq - g(q) - p(dq))``."""
    x11, x21, x12, x22 = friction_arguments(dq1, dq2, P)
    return acceleration_given(dq1, dq2, u1, u2, P, np.cos(q2), sines(q1, q2), friction_tanh(x11, x21, x12, x22))


# --- RK4: one robot, or two side by side --------------------------------------------------------
# A state is the tuple (q1, q2, dq1, dq2), a stage's accelerations the tuple (ddq1, ddq2); velocities enter
# the positions analytically. A stage waits on the one before it, and most of its time is the latency of
# the friction's tanh (a long chain of dependent operations) and of the sines: one robot leaves the CPU
# idle. ``rk4_pair`` evaluates two robots' stages together, their eight tanh on eight lanes (two vectors,
# their operations interleaved) and their six sines and two cosines on eight more (``libm_sin.sin6_cos2``,
# glibc's bits without the calls; one robot alone takes ``sin3_cos1``), all in one basic block but for the
# sines' cold branch to the C library (an angle of 2.426265 rad or more, or not finite), with
# ``error_model="numpy"``: no branch to raise ZeroDivisionError on ``det M = 0``, which ``LumpedArm`` rules
# out. Each robot's operations, and so its bits, are those of ``rk4_robot``.


@numba.njit(cache=True, inline="always")
def _stage2(x, k1, h):
    """The state RK4's second stage evaluates at: half a step along the first stage's slope."""
    q1, q2, v1, v2 = x
    return q1 + 0.5 * h * v1, q2 + 0.5 * h * v2, v1 + 0.5 * h * k1[0], v2 + 0.5 * h * k1[1]


@numba.njit(cache=True, inline="always")
def _stage3(x, k1, k2, h):
    """The state of the third stage: half a step along the second stage's slope."""
    q1, q2, v1, v2 = x
    return (q1 + 0.5 * h * (v1 + 0.5 * h * k1[0]), q2 + 0.5 * h * (v2 + 0.5 * h * k1[1]),
            v1 + 0.5 * h * k2[0], v2 + 0.5 * h * k2[1])  # fmt: skip


@numba.njit(cache=True, inline="always")
def _stage4(x, k2, k3, h):
    """The state of the fourth stage: a whole step along the third stage's slope."""
    q1, q2, v1, v2 = x
    return q1 + h * (v1 + 0.5 * h * k2[0]), q2 + h * (v2 + 0.5 * h * k2[1]), v1 + h * k3[0], v2 + h * k3[1]


@numba.njit(cache=True, inline="always")
def _rk4_sum(x, k1, k2, k3, k4, h):
    """The state a substep ends at, from its four stages."""
    q1, q2, v1, v2 = x
    return (q1 + h * (v1 + h * (k1[0] + k2[0] + k3[0]) / 6.0), q2 + h * (v2 + h * (k1[1] + k2[1] + k3[1]) / 6.0),
            v1 + h * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]) / 6.0,
            v2 + h * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]) / 6.0)  # fmt: skip


@numba.njit(cache=True, inline="always")
def _acceleration_at(x, u, p):
    """:func:`acceleration` at state ``x``, torque ``u``: the sines and cosine on four SIMD lanes."""
    s1, s2, s12, c = sin3_cos1(x[0], x[1], x[0] + x[1], x[1])
    a11, a21, a12, a22 = friction_arguments(x[2], x[3], p)
    return acceleration_given(x[2], x[3], u[0], u[1], p, c, (s1, s2, s12), friction_tanh(a11, a21, a12, a22))


@numba.njit(cache=True, inline="always")
def _acceleration_pair(x, u, p, y, w, r):
    """Eq. (1) for two robots (states ``x``, ``y``, torques ``u``, ``w``, parameter rows ``p``, ``r``): both
    robots' sines and cosines, then their friction's eight ``tanh`` on eight SIMD lanes, then the rest."""
    s1, s2, s12, z1, z2, z12, c, d = sin6_cos2(x[0], x[1], x[0] + x[1], y[0], y[1], y[0] + y[1], x[1], y[1])
    s, z = (s1, s2, s12), (z1, z2, z12)
    a11, a21, a12, a22 = friction_arguments(x[2], x[3], p)
    b11, b21, b12, b22 = friction_arguments(y[2], y[3], r)
    t = tanh8(a11, a21, a12, a22, b11, b21, b12, b22)
    return (acceleration_given(x[2], x[3], u[0], u[1], p, c, s, t[:4]),
            acceleration_given(y[2], y[3], w[0], w[1], r, d, z, t[4:]))  # fmt: skip


@numba.njit(cache=True)
def rk4_robot(x, u1, u2, p, h, n_sub):
    """Advance one robot's state ``x`` (4,) in place by ``n_sub`` classic RK4 steps of ``h``
    seconds under the held torque ``(u1, u2)``; ``p`` is its parameter row."""
    s, u = (x[0], x[1], x[2], x[3]), (u1, u2)
    for _ in range(n_sub):
        k1 = _acceleration_at(s, u, p)
        k2 = _acceleration_at(_stage2(s, k1, h), u, p)
        k3 = _acceleration_at(_stage3(s, k1, k2, h), u, p)
        k4 = _acceleration_at(_stage4(s, k2, k3, h), u, p)
        s = _rk4_sum(s, k1, k2, k3, k4, h)
    x[0], x[1], x[2], x[3] = s


@numba.njit(cache=True, error_model="numpy")
def rk4_pair(x, y, u1, u2, w1, w2, p, r, h, n_sub):
    """:func:`rk4_robot` of two robots side by side, the same bits: states ``x``, ``y`` (4,) in place, torques
    ``(u1, u2)``, ``(w1, w2)``, parameter rows ``p``, ``r``."""
    s, u, z, w = (x[0], x[1], x[2], x[3]), (u1, u2), (y[0], y[1], y[2], y[3]), (w1, w2)
    for _ in range(n_sub):
        k1, j1 = _acceleration_pair(s, u, p, z, w, r)
        k2, j2 = _acceleration_pair(_stage2(s, k1, h), u, p, _stage2(z, j1, h), w, r)
        k3, j3 = _acceleration_pair(_stage3(s, k1, k2, h), u, p, _stage3(z, j1, j2, h), w, r)
        k4, j4 = _acceleration_pair(_stage4(s, k2, k3, h), u, p, _stage4(z, j2, j3, h), w, r)
        s, z = _rk4_sum(s, k1, k2, k3, k4, h), _rk4_sum(z, j1, j2, j3, j4, h)
    x[0], x[1], x[2], x[3] = s
    y[0], y[1], y[2], y[3] = z


@numba.njit(cache=True)
def rk4_advance(x, u, P, h, n_sub):
    """Advance every row of ``x`` (n, 4) in place by ``n_sub`` classic RK4 steps of ``h`` seconds,
    the torque ``u`` (n, 2) held constant (zero-order hold). ``P`` is the (n, N_PARAMS) table.
    Robots go in pairs (:func:`rk4_pair`), the last one of an odd count alone."""
    n = x.shape[0]
    for i in range(0, n - 1, 2):
        rk4_pair(x[i], x[i + 1], u[i, 0], u[i, 1], u[i + 1, 0], u[i + 1, 1], P[i], P[i + 1], h, n_sub)
    if n % 2:
        rk4_robot(x[n - 1], u[n - 1, 0], u[n - 1, 1], P[n - 1], h, n_sub)


def state_derivative(x: np.ndarray, u: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``dx/dt`` of eq. (4) for states ``x`` (n, 4), torques ``u`` (n, 2), parameters (n, N_PARAMS)."""
    ddq1, ddq2 = acceleration(x[:, 0], x[:, 1], x[:, 2], x[:, 3], u[:, 0], u[:, 1], table.T)
    return np.stack([x[:, 2], x[:, 3], ddq1, ddq2], axis=1)


def energy(x: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Kinetic + potential energy [J] per row of ``x`` (n, 4); zero at rest hanging down (q = 0)."""
    P = table.T
    m11, m12, m22 = mass_matrix(x[:, 1], P)
    v1, v2 = x[:, 2], x[:, 3]
    kinetic = 0.5 * (m11 * v1 * v1 + 2.0 * m12 * v1 * v2 + m22 * v2 * v2)
    potential = P[B1] * (1.0 - np.cos(x[:, 0])) + P[B2] * (1.0 - np.cos(x[:, 0] + x[:, 1]))
    return kinetic + potential
