"""The paper's eqs. (1)-(2) for planar n-link arms in JAX: pure, element-wise over any leading axes.

One kernel serves every arm, the paper's 2-link one included (as ``ChainParams.from_arm``): the
composite-rigid-body ``M(q)``, ``C(q, dq) dq + g(q)`` by the recursive Newton-Euler algorithm with
``ddq = 0``, the friction of eq. (2) and a Cholesky solve, the recursions of ``envs.robosync.chain``
unrolled over the (static) number of joints. Positions and velocities travel as tuples of ``n``
arrays, one per joint, each of the batch's shape (environments x robots), so XLA sees one fused
element-wise program over the batch and no gathers. The numba kernels keep their own operation
order (the boards' bits); this one agrees with them to rounding (``docs/jax.md``).

A robot's link table is ``(..., n, LINK_COLS)``, columns ``envs.robosync.chain.LINK_COLUMNS``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.robosync.chain import BF1, BF2, BV, COM, GRAV, INERTIA, LENGTH, MASS, W1, W2


def link_columns(P) -> list[tuple]:
    """Per link ``k``: ``(m, l, lc, I, g)`` of table ``P`` (..., n, LINK_COLS) as arrays of the batch shape."""
    return [tuple(P[..., k, c] for c in (MASS, LENGTH, COM, INERTIA, GRAV)) for k in range(P.shape[-2])]


def angles(q) -> tuple[list, list]:
    """Sines and cosines of the absolute link angles ``th_k = q_1 + ... + q_k``."""
    th, s, c = 0.0, [], []
    for qk in q:
        th = th + qk
        s.append(jnp.sin(th))
        c.append(jnp.cos(th))
    return s, c


def mass_matrix(links, s, c) -> list[list]:
    """``M(q)`` as an ``n x n`` nested list of arrays: the composite bodies beyond each joint (mass,
    first moment, rotational inertia about the joint), shifted inwards one link at a time."""
    n = len(links)
    M = [[None] * n for _ in range(n)]
    first = [None] * n
    mass, sx, sy, D = 0.0, 0.0, 0.0, 0.0
    for j in range(n - 1, -1, -1):
        m, length, lc, inertia, _ = links[j]
        dx, dy = length * s[j], -length * c[j]
        D = D + 2.0 * (dx * sx + dy * sy) + mass * length * length + inertia + m * lc * lc
        sx = sx + mass * dx + m * lc * s[j]
        sy = sy + mass * dy - m * lc * c[j]
        mass = mass + m
        first[j] = (sx, sy)
        M[j][j] = D
    for j in range(n):
        rx, ry = 0.0, 0.0
        for i in range(j - 1, -1, -1):
            rx = rx + links[i][1] * s[i]
            ry = ry - links[i][1] * c[i]
            M[i][j] = M[j][i] = M[j][j] + rx * first[j][0] + ry * first[j][1]
    return M


def bias(links, s, c, dq) -> list:
    """``C(q, dq) dq + g(q)`` per joint by RNEA with ``ddq = 0`` (outwards: accelerations; inwards: torques)."""
    n = len(links)
    ax, ay, omega = 0.0, 0.0, 0.0
    acc = []
    for k in range(n):
        _, length, lc, _, _ = links[k]
        omega = omega + dq[k]
        w2 = omega * omega
        tx, ty = -w2 * s[k], w2 * c[k]  # alpha = 0: only the centripetal part
        acc.append((ax + lc * tx, ay + lc * ty))
        ax, ay = ax + length * tx, ay + length * ty
    fx, fy, t = 0.0, 0.0, 0.0
    tau = [None] * n
    for k in range(n - 1, -1, -1):
        m, length, lc, _, grav = links[k]
        mx, my = m * acc[k][0], m * (acc[k][1] + grav)
        t = t + lc * (s[k] * my + c[k] * mx) + length * (s[k] * fy + c[k] * fx)
        fx, fy = fx + mx, fy + my
        tau[k] = t
    return tau


def friction(P, dq) -> list:
    """Eq. (2) per joint: ``Bv dq + Bf1 tanh(w1 dq) + Bf2 tanh(w2 dq)``."""
    return [P[..., k, BV] * v + P[..., k, BF1] * jnp.tanh(P[..., k, W1] * v) + P[..., k, BF2] * jnp.tanh(P[..., k, W2] * v)
            for k, v in enumerate(dq)]  # fmt: skip


def cholesky_solve(M, b) -> list:
    """``M^-1 b`` for a symmetric positive definite ``M`` (nested lists), unrolled."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    r = [None] * n  # 1 / L_jj
    for j in range(n):
        d = M[j][j]
        for k in range(j):
            d = d - L[j][k] * L[j][k]
        r[j] = 1.0 / jnp.sqrt(d)
        for i in range(j + 1, n):
            v = M[i][j]
            for k in range(j):
                v = v - L[i][k] * L[j][k]
            L[i][j] = v * r[j]
    x = [None] * n
    for i in range(n):
        v = b[i]
        for k in range(i):
            v = v - L[i][k] * x[k]
        x[i] = v * r[i]
    for i in range(n - 1, -1, -1):
        v = x[i]
        for k in range(i + 1, n):
            v = v - L[k][i] * x[k]
        x[i] = v * r[i]
    return x


def acceleration(q, dq, u, P) -> list:
    """Eq. (1): ``ddq = M(q)^-1 (u - C(q, dq) dq - g(q) - p(dq))``; ``q``, ``dq``, ``u`` tuples of n arrays."""
    links = link_columns(P)
    s, c = angles(q)
    nb = bias(links, s, c, dq)
    fr = friction(P, dq)
    return cholesky_solve(mass_matrix(links, s, c), [uk - bk - fk for uk, bk, fk in zip(u, nb, fr)])


def rk4(q, dq, u, P, h: float, n_sub: int) -> tuple[list, list]:
    """``n_sub`` classic RK4 steps of ``h`` seconds under the held torque ``u`` (the stages of
    ``envs.robosync.dynamics.rk4_robot``: velocities enter the positions analytically). The substeps run
    as a ``jax.lax.fori_loop`` (one substep compiled, not ``n_sub``)."""
    n = len(q)

    def substep(_, x):
        q, v = x
        a1 = acceleration(q, v, u, P)
        a2 = acceleration([q[k] + 0.5 * h * v[k] for k in range(n)], [v[k] + 0.5 * h * a1[k] for k in range(n)], u, P)
        a3 = acceleration([q[k] + 0.5 * h * (v[k] + 0.5 * h * a1[k]) for k in range(n)],
                          [v[k] + 0.5 * h * a2[k] for k in range(n)], u, P)  # fmt: skip
        a4 = acceleration([q[k] + h * (v[k] + 0.5 * h * a2[k]) for k in range(n)],
                          [v[k] + h * a3[k] for k in range(n)], u, P)  # fmt: skip
        q = [q[k] + h * (v[k] + h * (a1[k] + a2[k] + a3[k]) / 6.0) for k in range(n)]
        v = [v[k] + h * (a1[k] + 2.0 * a2[k] + 2.0 * a3[k] + a4[k]) / 6.0 for k in range(n)]
        return q, v

    return jax.lax.fori_loop(0, n_sub, substep, (list(q), list(dq)))


def joints(a) -> list:
    """The per-joint arrays of ``a`` (..., n)."""
    return [a[..., k] for k in range(a.shape[-1])]


def stacked(parts) -> jnp.ndarray:
    """Per-joint arrays back into ``(..., n)``."""
    return jnp.stack(parts, axis=-1)


def mass_matrix_of(q, P) -> list[list]:
    """``M(q)`` of positions ``q`` (..., n) and tables ``P`` (..., n, LINK_COLS), nested lists (the controller's model)."""
    s, c = angles(joints(q))
    return mass_matrix(link_columns(P), s, c)
