"""Rigid-body dynamics of planar n-link arms: the paper's eqs. (1)-(2) for any number of joints.

Nothing here knows about Gymnasium, the world or the controllers. An arm is a serial chain of
``n`` links joined by revolute joints whose axes are normal to the vertical plane; ``q_k`` is the
angle of link ``k`` relative to link ``k - 1`` (``q = 0``: the whole arm hanging down), so link
``k`` points along ``e_k = (sin th_k, -cos th_k)`` with ``th_k = q_1 + ... + q_k``. Eq. (1),

    M(q) ddq + C(q, dq) dq + g(q) + p(dq) = u,

with the friction of eq. (2) per joint, ``p_k = Bv_k dq_k + Bf1_k tanh(w1_k dq_k) + Bf2_k tanh(w2_k dq_k)``.

* ``C(q, dq) dq + g(q)`` comes from the recursive Newton-Euler algorithm (RNEA) written in the
  plane: link velocities and accelerations outwards from the base, link forces and joint
  torques inwards from the tip, the weight of each link applied at its centre of mass.
* ``M(q)`` comes from the composite-rigid-body recursion of a planar chain: the subtree from
  joint ``j`` outwards has a mass, a first moment and a rotational inertia about joint ``j``,
  each obtained from the next joint's by a shift along link ``j``; then
  ``M_ij = D_j + (p_j - p_i) . S_j`` for ``i <= j``.
* Motor rotors (``ChainParams.Ir``, ``gr``): the motor of joint ``k`` sits on its axis, carried by
  link ``k - 1`` (joint 1's by the base), its rotor turning at ``th_{k-1}' + gr_k dq_k``. Its kinetic
  energy adds ``Ir_k`` to ``M_ij`` for ``i, j < k``, ``gr_k Ir_k`` to ``M_ik`` (``i < k``) and
  ``gr_k^2 Ir_k`` to ``M_kk``; constant in ``q``, so nothing to C or g. They are added after the link
  terms, so zero rotors leave the link terms' bits alone.
* ``ddq = M^-1 (u - C dq - g - p)`` is a Cholesky solve with a fixed loop order.

A robot's parameters are a table ``(n, LINK_COLS)``: row ``k`` holds link ``k``'s body and joint
``k``'s friction (columns ``LINK_COLUMNS``, ``ChainParams.table``). Batched functions take a
leading axis of rows ``R`` (environments x robots flattened): ``q``, ``dq``, ``u`` ``(R, n)``,
``x = [q, dq]`` ``(R, 2 n)``, tables ``(R, n, LINK_COLS)``.

The paper's 2-link arm is ``ChainParams.from_arm(ArmParams())``; through this generic path it
agrees with ``envs.robosync.dynamics`` (the suite-v0 kernel, kept for its bits) to about 1e-14.

>>> arm = ChainParams.preset("arm3")
>>> P = arm.table()[None]                 # one robot: (R, n, LINK_COLS) = (1, 3, 12)
>>> q, dq, u = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))
>>> acceleration(q, dq, u, P)             # hanging down at rest, no torque: it stays
array([[0., 0., 0.]])
>>> q[0] = (0.5, 0.0, 0.0)                # the whole arm swung up by 0.5 rad: joint 1 holds every link's weight
>>> bool(gravity_torque(q, P)[0, 0] > gravity_torque(q, P)[0, 1] > 0)
True
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numba
import numpy as np

from envs.robosync.dynamics import ArmParams
from envs.robosync.libm_tanh import tanh2

LINK_COLUMNS = ("m", "l", "lc", "I", "g", "Bv", "Bf1", "w1", "Bf2", "w2", "Ir", "gr")
"""Columns of a link row: link k's mass [kg], length [m], joint-to-centre-of-mass distance [m],
inertia about its centre of mass [kg m^2], the gravitational acceleration on it [m/s^2] (the same
in every row), joint k's friction (eq. 2: Bv [N m s/rad], Bf1, Bf2 [N m], w1, w2 [s/rad]) and joint
k's motor: rotor inertia [kg m^2] and signed gear ratio."""
LINK_COLS = len(LINK_COLUMNS)
MASS, LENGTH, COM, INERTIA, GRAV, BV, BF1, W1, BF2, W2, ROTOR, GEAR = range(LINK_COLS)

# columns of a kernel's per-link scratch (n, WORK_COLS)
SIN, COS, ACC_X, ACC_Y, ALPHA, FIRST_X, FIRST_Y, ZERO = range(8)
WORK_COLS = 8
# rows of the RK4 stage scratch (STAGE_ROWS, n)
Q_STAGE, V_STAGE, K1, K2, K3, K4 = range(6)
STAGE_ROWS = 6

LINK_FIELDS = ("m", "l", "lc", "I")
FRICTION_FIELDS = ("Bv", "Bf1", "w1", "Bf2", "w2")
MOTOR_FIELDS = ("Ir", "gr")
JOINT_FIELDS = FRICTION_FIELDS + MOTOR_FIELDS
_ARM = ArmParams()


def _per_link(name: str, value, n: int | None) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 and n is not None:
        arr = np.full(n, float(arr))
    if arr.ndim != 1 or arr.size == 0 or (n is not None and arr.size != n):
        want = "a non-empty sequence" if n is None else f"a number or a sequence of {n} (one per link)"
        raise ValueError(f"ChainParams.{name} must be {want}, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"ChainParams.{name} must be finite, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class ChainParams:
    """Physical parameters of one planar n-link arm; per-link fields are tuples ``(link 1, ..., link n)``,
    friction fields per joint (a number applies to every joint), validated on construction.

    ``ChainParams.from_arm(ArmParams())`` is the paper's 2-link arm; presets by name in :data:`PRESETS`.

    >>> ChainParams(m=(1.0, 1.0), l=(0.5, 0.5), lc=(0.25, 0.25), I=(0.02, 0.02)).Bv
    (0.05, 0.05)
    """

    m: tuple[float, ...]
    """mass of each link [kg], > 0"""
    l: tuple[float, ...]
    """length of each link [m], > 0 (the last one enters only the drawing)"""
    lc: tuple[float, ...]
    """joint k to the centre of mass of link k [m], in [0, l_k]"""
    I: tuple[float, ...]
    """moment of inertia of each link about its centre of mass, normal to the plane [kg m^2], > 0"""
    g: float = _ARM.g
    """gravitational acceleration [m/s^2], >= 0"""
    Bv: tuple[float, ...] = _ARM.Bv[0]
    """viscous friction per joint [N m s/rad], >= 0"""
    Bf1: tuple[float, ...] = _ARM.Bf1[0]
    """Coulomb-like friction level per joint [N m], >= 0"""
    w1: tuple[float, ...] = _ARM.w1[0]
    """sharpness of the Coulomb term [s/rad], > 0"""
    Bf2: tuple[float, ...] = _ARM.Bf2[0]
    """second tanh term [N m], |Bf2| <= Bf1 (negative with w2 < w1: a Stribeck drop)"""
    w2: tuple[float, ...] = _ARM.w2[0]
    """sharpness of the second term [s/rad], > 0"""
    Ir: tuple[float, ...] = _ARM.Ir[0]
    """rotor inertia of each joint's motor about its axis [kg m^2], >= 0 (0: no motor model)"""
    gr: tuple[float, ...] = _ARM.gr[0]
    """gear ratio of each joint's motor, signed: the rotor turns at ``gr dq`` relative to the link carrying it"""

    def __post_init__(self):
        n = len(_per_link("m", self.m, None))
        for f in LINK_FIELDS + JOINT_FIELDS:
            object.__setattr__(self, f, _per_link(f, getattr(self, f), n if f in JOINT_FIELDS else None))
            if len(getattr(self, f)) != n:
                raise ValueError(f"ChainParams.{f} must have one entry per link ({n}, as m), got {getattr(self, f)}")
        for f in ("m", "l", "I", "w1", "w2"):
            if not all(v > 0 for v in getattr(self, f)):
                raise ValueError(f"ChainParams.{f} must be > 0 on every link, got {getattr(self, f)}")
        for f in ("Bv", "Bf1", "Ir"):
            if not all(v >= 0 for v in getattr(self, f)):
                raise ValueError(f"ChainParams.{f} must be >= 0 on every joint, got {getattr(self, f)}")
        if not all(0 <= c <= length for c, length in zip(self.lc, self.l)):
            raise ValueError(f"ChainParams.lc must lie in [0, l] per link, got lc={self.lc}, l={self.l}")
        if any(abs(b2) > b1 for b1, b2 in zip(self.Bf1, self.Bf2)):
            raise ValueError(f"ChainParams.Bf2 must satisfy |Bf2| <= Bf1 per joint, got Bf2={self.Bf2}, Bf1={self.Bf1}")
        if not (isinstance(self.g, (int, float, np.floating, np.integer)) and math.isfinite(self.g) and self.g >= 0):
            raise ValueError(f"ChainParams.g must be a finite number >= 0, got {self.g!r}")
        object.__setattr__(self, "g", float(self.g))

    @property
    def n_links(self) -> int:
        return len(self.m)

    @classmethod
    def from_arm(cls, arm: ArmParams) -> ChainParams:
        """The 2-link chain of a paper arm (``envs.robosync.dynamics.ArmParams``)."""
        return cls(m=(arm.m1, arm.m2), l=(arm.l1, arm.l2), lc=(arm.lc1, arm.lc2), I=(arm.I1, arm.I2), g=arm.g,
                   **{f: getattr(arm, f) for f in JOINT_FIELDS})  # fmt: skip

    @classmethod
    def preset(cls, name: str) -> ChainParams:
        """A named arm of :data:`PRESETS`."""
        if name not in PRESETS:
            raise ValueError(f"unknown arm preset {name!r}; valid presets: {', '.join(PRESETS)}")
        return cls(**dict(zip(LINK_FIELDS, zip(*PRESETS[name]))))

    def scaled(self, mass: float = 1.0, friction: float = 1.0) -> ChainParams:
        """A copy with every mass and inertia times ``mass`` (same geometry, denser links) and every
        friction level (``Bv``, ``Bf1``, ``Bf2``) times ``friction``; the motors' rotors stay."""
        times = lambda v, k: tuple(x * k for x in v)  # noqa: E731
        return dataclasses.replace(self, m=times(self.m, mass), I=times(self.I, mass), Bv=times(self.Bv, friction),
                                   Bf1=times(self.Bf1, friction), Bf2=times(self.Bf2, friction))  # fmt: skip

    @property
    def link_lengths(self) -> tuple[float, ...]:
        """Every link's length [m]: what a drawing of the arm needs."""
        return self.l

    def with_factor(self, field: str, factor: float) -> ChainParams:
        """A copy with one parameter times ``factor`` (a parameter change): ``g``, or a link's ``m``,
        ``l``, ``lc`` or ``I`` named with its number from 1, as ``ArmParams`` names them (``m2``:
        the mass of link 2)."""
        if field not in self.scalar_fields():
            raise ValueError(f"unknown parameter {field!r} of a {self.n_links}-link arm; valid: "
                             f"{', '.join(self.scalar_fields())}")  # fmt: skip
        if field == "g":
            return dataclasses.replace(self, g=self.g * factor)
        name, k = field.rstrip("0123456789"), int(field[len(field.rstrip("0123456789")) :]) - 1
        values = list(getattr(self, name))
        values[k] *= factor
        return dataclasses.replace(self, **{name: tuple(values)})

    def scalar_fields(self) -> tuple[str, ...]:
        """The names :meth:`with_factor` takes: ``m1 .. mn``, ``l1 ..``, ``lc1 ..``, ``I1 ..``, ``g``."""
        return tuple(f"{f}{k + 1}" for f in LINK_FIELDS for k in range(self.n_links)) + ("g",)

    def table(self) -> np.ndarray:
        """The link table ``(n, LINK_COLS)`` float64 the kernels read (columns :data:`LINK_COLUMNS`)."""
        cols = {f: getattr(self, f) for f in LINK_FIELDS + JOINT_FIELDS}
        cols["g"] = (self.g,) * self.n_links
        return np.array([cols[c] for c in LINK_COLUMNS]).T.copy()


PRESETS = {
    # per link: (m [kg], l [m], lc [m], I [kg m^2]); every joint has the default arm's friction
    "arm2": ((_ARM.m1, _ARM.l1, _ARM.lc1, _ARM.I1), (_ARM.m2, _ARM.l2, _ARM.lc2, _ARM.I2)),  # the paper's arm
    "arm3": ((0.6, 0.35, 0.175, 0.0064), (0.5, 0.3, 0.145, 0.004), (0.3, 0.25, 0.125, 0.0016)),
    "arm4": ((0.6, 0.35, 0.175, 0.0064), (0.5, 0.3, 0.145, 0.004), (0.3, 0.25, 0.125, 0.0016), (0.2, 0.2, 0.1, 0.0007)),
}
"""Arms by name: the paper's 2-link arm, and 3- and 4-link arms that extend it with lighter,
shorter outer links (slender-rod inertias ``m l^2 / 12``, rounded as the paper's are). Another
arm is one more entry here."""


def link_table(arms) -> np.ndarray:
    """Stack the tables of a sequence of ``ChainParams`` of equal ``n`` into ``(R, n, LINK_COLS)``."""
    return np.stack([a.table() for a in arms])


# --- kernels of one robot: ``P`` (n, LINK_COLS), scratch ``work`` (n, WORK_COLS) ---------------------
# inline="always": numba inlines them into rk4_chain before LLVM sees the calls; with plain calls
# (array arguments passed as structs, reference counts) the 3-link RK4 step took 1.3x as long.
@numba.njit(cache=True, inline="always")
def _angles(q, P, work):
    """Sine and cosine of every link's absolute angle ``th_k = q_1 + ... + q_k`` into ``work``."""
    th = 0.0
    for k in range(P.shape[0]):
        th += q[k]
        work[k, SIN] = math.sin(th)
        work[k, COS] = math.cos(th)


@numba.njit(cache=True, inline="always")
def _rnea(P, work, dq, ddq, weight, tau):
    """Recursive Newton-Euler: ``tau = M(q) ddq + C(q, dq) dq + weight * g(q)`` (no friction), the
    angles already in ``work``. ``ddq`` is read only in the outward pass, ``tau`` written only inward."""
    n = P.shape[0]
    ax, ay, omega, alpha = 0.0, 0.0, 0.0, 0.0  # acceleration of joint k [m/s^2]; link k's rates
    for k in range(n):
        omega += dq[k]
        alpha += ddq[k]
        s, c = work[k, SIN], work[k, COS]
        # d^2/dt^2 of a unit vector along the link: alpha n_k - omega^2 e_k, n_k = (cos, sin)
        tx, ty = alpha * c - omega * omega * s, alpha * s + omega * omega * c
        work[k, ACC_X] = ax + P[k, COM] * tx
        work[k, ACC_Y] = ay + P[k, COM] * ty
        work[k, ALPHA] = alpha
        ax += P[k, LENGTH] * tx
        ay += P[k, LENGTH] * ty
    fx, fy, t = 0.0, 0.0, 0.0  # force [N] and torque [N m] that link k + 1 takes from link k
    for k in range(n - 1, -1, -1):
        s, c = work[k, SIN], work[k, COS]
        m = P[k, MASS]
        mx, my = m * work[k, ACC_X], m * (work[k, ACC_Y] + weight * P[k, GRAV])  # m (a_c - g), g = (0, -G)
        # moments about joint k, cross(e, v) = s v_y + c v_x: inertia, the link's own force, the outer links'
        t = t + P[k, INERTIA] * work[k, ALPHA] + P[k, COM] * (s * my + c * mx) + P[k, LENGTH] * (s * fy + c * fx)
        fx += mx
        fy += my
        tau[k] = t


@numba.njit(cache=True, inline="always")
def _mass_matrix(P, work, M):
    """``M(q)`` (n, n) by the composite-rigid-body recursion of a planar chain, the angles in ``work``."""
    n = P.shape[0]
    mass, sx, sy, D = 0.0, 0.0, 0.0, 0.0  # of the links j+1..n about joint j+1: mass, first moment, inertia
    for j in range(n - 1, -1, -1):
        s, c = work[j, SIN], work[j, COS]
        length, lc, m = P[j, LENGTH], P[j, COM], P[j, MASS]
        dx, dy = length * s, -length * c  # joint j+1 - joint j
        D += 2.0 * (dx * sx + dy * sy) + mass * length * length  # shifted to joint j
        sx += mass * dx
        sy += mass * dy
        D += P[j, INERTIA] + m * lc * lc  # link j itself
        sx += m * lc * s
        sy -= m * lc * c
        mass += m
        work[j, FIRST_X], work[j, FIRST_Y] = sx, sy
        M[j, j] = D
    for j in range(n):
        rx, ry = 0.0, 0.0  # joint j - joint i
        for i in range(j - 1, -1, -1):
            rx += P[i, LENGTH] * work[i, SIN]
            ry -= P[i, LENGTH] * work[i, COS]
            v = M[j, j] + rx * work[j, FIRST_X] + ry * work[j, FIRST_Y]
            M[i, j] = v
            M[j, i] = v
    outer = 0.0  # rotor inertia of the motors beyond joint j (carried by links j and inwards)
    for j in range(n - 1, -1, -1):
        ir, gr = P[j, ROTOR], P[j, GEAR]
        M[j, j] += outer + gr * gr * ir
        for i in range(j):
            M[i, j] += outer + gr * ir
            M[j, i] = M[i, j]
        outer += ir


@numba.njit(cache=True, inline="always")
def joint_friction(P, k, v):
    """Eq. (2) on joint ``k`` at speed ``v`` (its two ``tanh`` on two SIMD lanes, the C library's bits)."""
    t1, t2 = tanh2(P[k, W1] * v, P[k, W2] * v)
    return P[k, BV] * v + P[k, BF1] * t1 + P[k, BF2] * t2


@numba.njit(cache=True, inline="always")
def _cholesky_solve(A, b, x):
    """``x = A^-1 b`` for a symmetric positive definite ``A``: its lower triangle is overwritten by
    the Cholesky factor L (L L^T = A) with ``1 / L_jj`` on the diagonal; ``x`` may be ``b``. A fixed
    loop order: the same inputs give the same bits."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        r = 1.0 / math.sqrt(d)
        A[j, j] = r
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= A[i, k] * A[j, k]
            A[i, j] = v * r
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= A[i, k] * x[k]
        x[i] = v * A[i, i]
    for i in range(n - 1, -1, -1):
        v = x[i]
        for k in range(i + 1, n):
            v -= A[k, i] * x[k]
        x[i] = v * A[i, i]


@numba.njit(cache=True, inline="always")
def _acceleration(q, dq, u, P, work, M, ddq):
    """Eq. (1): ``ddq = M(q)^-1 (u - C(q, dq) dq - g(q) - p(dq))`` into ``ddq``; ``work[:, ZERO]`` is 0."""
    _angles(q, P, work)
    _mass_matrix(P, work, M)
    _rnea(P, work, dq, work[:, ZERO], 1.0, ddq)
    for k in range(P.shape[0]):
        ddq[k] = u[k] - ddq[k] - joint_friction(P, k, dq[k])
    _cholesky_solve(M, ddq, ddq)


@numba.njit(cache=True)
def rk4_chain(x, u, P, h, n_sub):
    """Advance one robot's state ``x = [q, dq]`` (2 n,) in place by ``n_sub`` classic RK4 steps of
    ``h`` seconds under the held torque ``u`` (n,); ``P`` is its link table (n, LINK_COLS). The
    stages are those of ``dynamics.rk4_robot`` (velocities enter the positions analytically)."""
    n = P.shape[0]
    rk4_chain_in(x, u, P, h, n_sub, np.zeros((n, WORK_COLS)), np.empty((n, n)), np.empty((STAGE_ROWS, n)))


@numba.njit(cache=True)
def rk4_chain_in(x, u, P, h, n_sub, work, M, st):
    """:func:`rk4_chain` with its scratch given (``work`` (n, WORK_COLS) with ``work[:, ZERO]`` = 0,
    ``M`` (n, n), ``st`` (STAGE_ROWS, n)), so that a kernel stepping many robots allocates it once."""
    n = P.shape[0]
    q, v = x[:n], x[n:]
    qs, vs, a1, a2, a3, a4 = st[Q_STAGE], st[V_STAGE], st[K1], st[K2], st[K3], st[K4]
    for _ in range(n_sub):
        _acceleration(q, v, u, P, work, M, a1)
        for k in range(n):
            qs[k] = q[k] + 0.5 * h * v[k]
            vs[k] = v[k] + 0.5 * h * a1[k]
        _acceleration(qs, vs, u, P, work, M, a2)
        for k in range(n):
            qs[k] = q[k] + 0.5 * h * (v[k] + 0.5 * h * a1[k])
            vs[k] = v[k] + 0.5 * h * a2[k]
        _acceleration(qs, vs, u, P, work, M, a3)
        for k in range(n):
            qs[k] = q[k] + h * (v[k] + 0.5 * h * a2[k])
            vs[k] = v[k] + h * a3[k]
        _acceleration(qs, vs, u, P, work, M, a4)
        for k in range(n):
            q[k] += h * (v[k] + h * (a1[k] + a2[k] + a3[k]) / 6.0)
            v[k] += h * (a1[k] + 2.0 * a2[k] + 2.0 * a3[k] + a4[k]) / 6.0


@numba.njit(cache=True)
def mass_matrix_in(q, P, work, M):
    """``M(q)`` (n, n) of one robot into ``M`` (``work``: scratch (n, WORK_COLS)), for compiled controllers."""
    _angles(q, P, work)
    _mass_matrix(P, work, M)


@numba.njit(cache=True)
def gravity_in(q, P, work, out):
    """``g(q)`` (n,) of one robot into ``out`` (``work``: scratch (n, WORK_COLS) with ``work[:, ZERO]`` = 0)."""
    _angles(q, P, work)
    _rnea(P, work, work[:, ZERO], work[:, ZERO], 1.0, out)


@numba.njit(cache=True)
def bias_in(q, dq, P, work, out):
    """``C(q, dq) dq + g(q) + p(dq)`` (n,) of one robot into ``out`` (``work``: scratch (n, WORK_COLS) with
    ``work[:, ZERO]`` = 0), for compiled controllers: :func:`bias_torque`'s operations for one row."""
    _angles(q, P, work)
    _rnea(P, work, dq, work[:, ZERO], 1.0, out)
    for k in range(P.shape[0]):
        out[k] += joint_friction(P, k, dq[k])


@numba.njit(cache=True)
def solve_spd(A, b, x):
    """``x = A^-1 b`` for a symmetric positive definite ``A`` (overwritten by its Cholesky factor)."""
    _cholesky_solve(A, b, x)


# --- batched over rows R (environments x robots) ------------------------------------------------
@numba.njit(cache=True)
def rk4_chain_advance(x, u, P, h, n_sub):
    """Advance every row of ``x`` (R, 2 n) in place by ``n_sub`` RK4 steps of ``h`` seconds, the torque
    ``u`` (R, n) held constant; ``P`` is the (R, n, LINK_COLS) table."""
    for r in range(x.shape[0]):
        rk4_chain(x[r], u[r], P[r], h, n_sub)


@numba.njit(cache=True)
def _mass_matrices(q, P, out):
    work = np.zeros((P.shape[1], WORK_COLS))
    for r in range(q.shape[0]):
        _angles(q[r], P[r], work)
        _mass_matrix(P[r], work, out[r])


@numba.njit(cache=True)
def _rnea_rows(q, dq, ddq, P, weight, friction, out):
    work = np.zeros((P.shape[1], WORK_COLS))
    for r in range(q.shape[0]):
        _angles(q[r], P[r], work)
        _rnea(P[r], work, dq[r], ddq[r], weight, out[r])
        if friction:
            for k in range(P.shape[1]):
                out[r, k] += joint_friction(P[r], k, dq[r, k])


@numba.njit(cache=True)
def _accelerations(q, dq, u, P, out):
    n = P.shape[1]
    work, M = np.zeros((n, WORK_COLS)), np.empty((n, n))
    for r in range(q.shape[0]):
        _acceleration(q[r], dq[r], u[r], P[r], work, M, out[r])


def _rows(*arrays) -> list[np.ndarray]:
    return [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]


def mass_matrix(q: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``M(q)`` (R, n, n) for positions ``q`` (R, n) and tables ``P`` (R, n, LINK_COLS)."""
    q, P = _rows(q, P)
    out = np.empty(q.shape + q.shape[-1:])
    _mass_matrices(q, P, out)
    return out


def inverse_dynamics(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``M(q) ddq + C(q, dq) dq + g(q)`` (R, n) by RNEA, without friction."""
    q, dq, ddq, P = _rows(q, dq, ddq, P)
    out = np.empty_like(q)
    _rnea_rows(q, dq, ddq, P, 1.0, False, out)
    return out


def gravity_torque(q: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``g(q)`` (R, n)."""
    zero = np.zeros_like(q, dtype=np.float64)
    return inverse_dynamics(q, zero, zero, P)


def bias_torque(q: np.ndarray, dq: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``C(q, dq) dq + g(q) + p(dq)`` (R, n): Coriolis/centrifugal, gravity and friction (eqs. 1, 2)."""
    q, dq, P = _rows(q, dq, P)
    out = np.empty_like(q)
    _rnea_rows(q, dq, np.zeros_like(q), P, 1.0, True, out)
    return out


def acceleration(q: np.ndarray, dq: np.ndarray, u: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Eq. (1): ``ddq`` (R, n) under the joint torques ``u`` (R, n)."""
    q, dq, u, P = _rows(q, dq, u, P)
    out = np.empty_like(q)
    _accelerations(q, dq, u, P, out)
    return out


def state_derivative(x: np.ndarray, u: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``dx/dt`` (R, 2 n) of states ``x = [q, dq]`` (R, 2 n) under torques ``u`` (R, n)."""
    n = P.shape[1]
    return np.concatenate([x[:, n:], acceleration(x[:, :n], x[:, n:], u, P)], axis=1)


def potential_energy(q: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``sum_k m_k G (height of link k's centre of mass - its height hanging down)`` [J] (R,)."""
    th = np.cumsum(q, axis=1)
    drop = 1.0 - np.cos(th)  # (R, n): how far each link has swung up, per metre of it
    inner = np.cumsum(P[:, :, LENGTH] * drop, axis=1) - P[:, :, LENGTH] * drop  # joint k's height above its lowest
    return np.sum(P[:, :, MASS] * P[:, :, GRAV] * (inner + P[:, :, COM] * drop), axis=1)


def energy(x: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Kinetic + potential energy [J] per row of ``x`` (R, 2 n); zero at rest hanging down (q = 0)."""
    n = P.shape[1]
    q, dq = x[:, :n], x[:, n:]
    kinetic = 0.5 * np.einsum("ri,rij,rj->r", dq, mass_matrix(q, P), dq)
    return kinetic + potential_energy(q, P)
