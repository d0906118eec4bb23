"""The 3-link arm's RK4 step unrolled: ``envs.robosync.chain``'s generic kernels (``rk4_chain``) for
``n = 3``, the same operations in the same order (so the same bits, ``tests/test_nlink.py``), on scalars
instead of the scratch arrays: 1.6x faster; the six sines and cosines of the link angles on SIMD lanes
(``libm_sin.sin3_cos3``, the C library's bits without its calls). The world steps 3-link arms with
:func:`rk4_chain3`; the helpers name the generic kernel whose step each one is (``_mass_matrix``, ``_rnea``,
``_cholesky_solve``)."""

from __future__ import annotations

import math

import numba

from envs.robosync.chain import COM, GEAR, GRAV, INERTIA, LENGTH, MASS, ROTOR, joint_friction
from envs.robosync.libm_sin import sin3_cos3


@numba.njit(cache=True, inline="always")
def _link(P, k):
    return P[k, MASS], P[k, LENGTH], P[k, COM], P[k, INERTIA], P[k, GRAV]


@numba.njit(cache=True, inline="always")
def _shift(mass, sx, sy, D, s, c, link):
    """One step of ``chain._mass_matrix``'s inward recursion: the links beyond joint j + 1 moved to joint j,
    then link j added; returns the new (mass, sx, sy, D)."""
    m, length, lc, inertia, _ = link
    dx, dy = length * s, -length * c
    D += 2.0 * (dx * sx + dy * sy) + mass * length * length
    sx += mass * dx
    sy += mass * dy
    D += inertia + m * lc * lc
    sx += m * lc * s
    sy -= m * lc * c
    return mass + m, sx, sy, D


@numba.njit(cache=True, inline="always")
def _outward(ax, ay, omega, alpha, dq, s, c, link):
    """One step of ``chain._rnea``'s outward pass with ``ddq = 0``: the centre-of-mass acceleration of link
    k and the acceleration and rates at the next joint."""
    _, length, lc, _, _ = link
    omega += dq
    alpha += 0.0
    tx, ty = alpha * c - omega * omega * s, alpha * s + omega * omega * c
    return ax + lc * tx, ay + lc * ty, alpha, ax + length * tx, ay + length * ty, omega


@numba.njit(cache=True, inline="always")
def _inward(fx, fy, t, acx, acy, alpha, s, c, link):
    """One step of ``chain._rnea``'s inward pass (weight 1): the force and joint torque inside link k."""
    m, length, lc, inertia, grav = link
    mx, my = m * acx, m * (acy + 1.0 * grav)
    t = t + inertia * alpha + lc * (s * my + c * mx) + length * (s * fy + c * fx)
    return fx + mx, fy + my, t


@numba.njit(cache=True, inline="always")
def _acceleration3(q0, q1, q2, v0, v1, v2, u0, u1, u2, P):
    """``chain._acceleration`` of a 3-link arm: ``(ddq0, ddq1, ddq2)``."""
    L0, L1, L2 = _link(P, 0), _link(P, 1), _link(P, 2)
    # the absolute link angles, summed as chain._acceleration sums them; their sines and cosines on SIMD lanes
    th0 = 0.0 + q0
    th1 = th0 + q1
    th2 = th1 + q2
    s0, s1, s2, c0, c1, c2 = sin3_cos3(th0, th1, th2, th0, th1, th2)
    # M(q): the composite bodies beyond each joint, then the off-diagonal entries
    mass, sx, sy, D2 = _shift(0.0, 0.0, 0.0, 0.0, s2, c2, L2)
    fx2, fy2 = sx, sy
    mass, sx, sy, D1 = _shift(mass, sx, sy, D2, s1, c1, L1)
    fx1, fy1 = sx, sy
    mass, sx, sy, D0 = _shift(mass, sx, sy, D1, s0, c0, L0)
    rx, ry = 0.0 + L0[1] * s0, 0.0 - L0[1] * c0
    M01 = D1 + rx * fx1 + ry * fy1
    rx, ry = 0.0 + L1[1] * s1, 0.0 - L1[1] * c1
    M12 = D2 + rx * fx2 + ry * fy2
    rx, ry = rx + L0[1] * s0, ry - L0[1] * c0
    M02 = D2 + rx * fx2 + ry * fy2
    # the rotors, in _mass_matrix's order
    ir, gr = P[2, ROTOR], P[2, GEAR]
    D2 += 0.0 + gr * gr * ir
    M12 += 0.0 + gr * ir
    M02 += 0.0 + gr * ir
    outer = 0.0 + ir
    ir, gr = P[1, ROTOR], P[1, GEAR]
    D1 += outer + gr * gr * ir
    M01 += outer + gr * ir
    outer += ir
    ir, gr = P[0, ROTOR], P[0, GEAR]
    D0 += outer + gr * gr * ir
    # C(q, dq) dq + g(q) by RNEA
    acx0, acy0, al0, ax, ay, om = _outward(0.0, 0.0, 0.0, 0.0, v0, s0, c0, L0)
    acx1, acy1, al1, ax, ay, om = _outward(ax, ay, om, al0, v1, s1, c1, L1)
    acx2, acy2, al2, ax, ay, om = _outward(ax, ay, om, al1, v2, s2, c2, L2)
    fx, fy, t2 = _inward(0.0, 0.0, 0.0, acx2, acy2, al2, s2, c2, L2)
    fx, fy, t1 = _inward(fx, fy, t2, acx1, acy1, al1, s1, c1, L1)
    fx, fy, t0 = _inward(fx, fy, t1, acx0, acy0, al0, s0, c0, L0)
    b0 = u0 - t0 - joint_friction(P, 0, v0)
    b1 = u1 - t1 - joint_friction(P, 1, v1)
    b2 = u2 - t2 - joint_friction(P, 2, v2)
    # Cholesky solve in _cholesky_solve's order (r: 1 / the factor's diagonal), forward then back
    r0 = 1.0 / math.sqrt(D0)
    l10, l20 = M01 * r0, M02 * r0
    r1 = 1.0 / math.sqrt(D1 - l10 * l10)
    l21 = (M12 - l20 * l10) * r1
    r2 = 1.0 / math.sqrt(D2 - l20 * l20 - l21 * l21)
    x0 = b0 * r0
    x1 = (b1 - l10 * x0) * r1
    x2 = (b2 - l20 * x0 - l21 * x1) * r2
    x2 = x2 * r2
    x1 = (x1 - l21 * x2) * r1
    x0 = (x0 - l10 * x1 - l20 * x2) * r0
    return x0, x1, x2


@numba.njit(cache=True)
def rk4_chain3(x, u0, u1, u2, P, h, n_sub):
    """``chain.rk4_chain`` of a 3-link arm under the torques ``(u0, u1, u2)``, bit for bit, on scalars (the
    kernel the world steps 3-link arms with)."""
    q0, q1, q2, v0, v1, v2 = x[0], x[1], x[2], x[3], x[4], x[5]
    for _ in range(n_sub):
        a0, a1, a2 = _acceleration3(q0, q1, q2, v0, v1, v2, u0, u1, u2, P)
        b0, b1, b2 = _acceleration3(q0 + 0.5 * h * v0, q1 + 0.5 * h * v1, q2 + 0.5 * h * v2,
                                    v0 + 0.5 * h * a0, v1 + 0.5 * h * a1, v2 + 0.5 * h * a2, u0, u1, u2, P)  # fmt: skip
        c0, c1, c2 = _acceleration3(q0 + 0.5 * h * (v0 + 0.5 * h * a0), q1 + 0.5 * h * (v1 + 0.5 * h * a1),
                                    q2 + 0.5 * h * (v2 + 0.5 * h * a2), v0 + 0.5 * h * b0, v1 + 0.5 * h * b1,
                                    v2 + 0.5 * h * b2, u0, u1, u2, P)  # fmt: skip
        d0, d1, d2 = _acceleration3(q0 + h * (v0 + 0.5 * h * b0), q1 + h * (v1 + 0.5 * h * b1),
                                    q2 + h * (v2 + 0.5 * h * b2), v0 + h * c0, v1 + h * c1, v2 + h * c2,
                                    u0, u1, u2, P)  # fmt: skip
        q0 += h * (v0 + h * (a0 + b0 + c0) / 6.0)
        v0 += h * (a0 + 2.0 * b0 + 2.0 * c0 + d0) / 6.0
        q1 += h * (v1 + h * (a1 + b1 + c1) / 6.0)
        v1 += h * (a1 + 2.0 * b1 + 2.0 * c1 + d1) / 6.0
        q2 += h * (v2 + h * (a2 + b2 + c2) / 6.0)
        v2 += h * (a2 + 2.0 * b2 + 2.0 * c2 + d2) / 6.0
    x[0], x[1], x[2], x[3], x[4], x[5] = q0, q1, q2, v0, v1, v2
