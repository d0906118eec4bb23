"""The paper's eqs. (1)-(2) for planar n-link arms in JAX: pure, element-wise over any leading axes.

One kernel serves every arm, the paper's 2-link one included (as ``ChainParams.from_arm``): the
composite-rigid-body ``M(q)``, ``C(q, dq) dq + g(q)`` by the recursive Newton-Euler algorithm with
``ddq = 0``, the friction of eq. (2) and an ``L D L^T`` solve, the recursions of ``envs.robosync.chain``
unrolled over the (static) number of joints. Positions and velocities travel as lists of ``n``
arrays, one per joint; :func:`advance` flattens every leading axis (under ``jax.vmap`` the batch's too:
environments x robots) into one contiguous axis per joint and link column, so XLA sees one fused
element-wise program over a flat batch and no gathers. The numba kernels keep their own operation
order (the boards' bits); this one agrees with them to rounding (``docs/jax.md``).

A robot's link table is ``(..., n, LINK_COLS)``, columns ``envs.robosync.chain.LINK_COLUMNS``.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

from envs.robosync.chain import BF1, BF2, BV, COM, GEAR, GRAV, INERTIA, LENGTH, MASS, ROTOR, W1, W2
from envs.robosync.jax import fastmath


def columns(P):
    """The link table ``P`` (..., n, LINK_COLS) as ``(n, LINK_COLS, ...)``: ``columns(P)[k, c]`` is column ``c``
    of link ``k`` over the batch, contiguous (the kernels read every column at every stage)."""
    return jnp.moveaxis(P, (-2, -1), (0, 1))


def link_columns(C) -> list[tuple]:
    """Per link ``k``: ``(m, l, lc, I, g, Ir, gr)`` of the :func:`columns` ``C`` as arrays of the batch shape
    (the last two: joint k's motor)."""
    return [tuple(C[k, c] for c in (MASS, LENGTH, COM, INERTIA, GRAV, ROTOR, GEAR)) for k in range(C.shape[0])]


def libm_sincos(x) -> tuple:
    """XLA's own ``(sin x, cos x)``: the C library's to rounding, one element at a time on the CPU."""
    return jnp.sin(x), jnp.cos(x)


def angles(q, one=None, sincos=fastmath.sincos) -> tuple[list, list]:
    """Sines and cosines of the absolute link angles ``th_k = q_1 + ... + q_k`` (by ``sincos``).

    ``one``: a 1 that XLA cannot see is one (a traced value), each sine and cosine divided by it, which
    leaves them as they are (``x / 1 == x`` bit for bit) and keeps each in a loop of its own: XLA's CPU
    fusion copies cheap element-wise producers, such as the polynomials, into every consumer, but not a
    division (an expensive one), so the RK4 stage's four consumers read it once (float64 1.6x, float32
    1.15x the plant's rate)."""
    th, s, c = 0.0, [], []
    for qk in q:
        th = th + qk
        sk, ck = sincos(th)
        if one is not None:
            sk, ck = sk / one, ck / one
        s.append(sk)
        c.append(ck)
    return s, c


def mass_matrix(links, s, c) -> list[list]:
    """``M(q)`` as an ``n x n`` nested list of arrays: the composite bodies beyond each joint (mass,
    first moment, rotational inertia about the joint), shifted inwards one link at a time; then the
    motors' rotors (``envs.robosync.chain``)."""
    n = len(links)
    M = [[None] * n for _ in range(n)]
    first = [None] * n
    mass, sx, sy, D = 0.0, 0.0, 0.0, 0.0
    for j in range(n - 1, -1, -1):
        m, length, lc, inertia = links[j][:4]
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
    outer = 0.0
    for j in range(n - 1, -1, -1):
        ir, gr = links[j][5:]
        M[j][j] = M[j][j] + (outer + gr * gr * ir)
        for i in range(j):
            M[i][j] = M[j][i] = M[i][j] + (outer + gr * ir)
        outer = outer + ir
    return M


def bias(links, s, c, dq) -> list:
    """``C(q, dq) dq + g(q)`` per joint by RNEA with ``ddq = 0`` (outwards: accelerations; inwards: torques)."""
    n = len(links)
    ax, ay, omega = 0.0, 0.0, 0.0
    acc = []
    for k in range(n):
        length, lc = links[k][1:3]
        omega = omega + dq[k]
        w2 = omega * omega
        tx, ty = -w2 * s[k], w2 * c[k]  # alpha = 0: only the centripetal part
        acc.append((ax + lc * tx, ay + lc * ty))
        ax, ay = ax + length * tx, ay + length * ty
    fx, fy, t = 0.0, 0.0, 0.0
    tau = [None] * n
    for k in range(n - 1, -1, -1):
        m, length, lc, _, grav = links[k][:5]
        mx, my = m * acc[k][0], m * (acc[k][1] + grav)
        t = t + lc * (s[k] * my + c[k] * mx) + length * (s[k] * fy + c[k] * fx)
        fx, fy = fx + mx, fy + my
        tau[k] = t
    return tau


def friction_tanh(C, dq) -> list:
    """The two tanh of eq. (2) per joint, ``(tanh(w1 dq), tanh(w2 dq))`` (``C``: :func:`columns`)."""
    return [(jnp.tanh(C[k, W1] * v), jnp.tanh(C[k, W2] * v)) for k, v in enumerate(dq)]


def friction(C, dq, th) -> list:
    """Eq. (2) per joint: ``Bv dq + Bf1 tanh(w1 dq) + Bf2 tanh(w2 dq)``, the tanh given (``friction_tanh``)."""
    return [C[k, BV] * v + C[k, BF1] * t1 + C[k, BF2] * t2 for k, (v, (t1, t2)) in enumerate(zip(dq, th))]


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
    return substitute(L, substitute(L, b, after=r), after=r, transposed=True)


def substitute(L, b, before=None, after=None, transposed: bool = False) -> list:
    """``x`` with ``x_i = (before_i b_i - sum_k L_ik x_k) after_i`` in order (``k < i``: the forward substitution of
    the strictly lower triangle of ``L``), or with ``L_ki`` in reverse order (``k > i``, ``transposed``: the backward
    substitution of ``L^T``); ``before``, ``after``: per-row factors, none for 1."""
    n = len(b)
    x = [None] * n
    for i in range(n - 1, -1, -1) if transposed else range(n):
        v = b[i] if before is None else b[i] * before[i]
        for k in range(i + 1, n) if transposed else range(i):
            v = v - (L[k][i] if transposed else L[i][k]) * x[k]
        x[i] = v if after is None else v * after[i]
    return x


def ldl_solve(M, b) -> list:
    """``M^-1 b`` for a symmetric positive definite ``M`` (nested lists) by ``M = L D L^T``, unrolled: the
    plant's solve. Unlike :func:`cholesky_solve` it takes no square root: XLA's CPU backend left every
    float64 loop that evaluated one on scalars (LLVM did not vectorize it), float32's not."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    d, r = [None] * n, [None] * n  # D_jj, 1 / D_jj
    for j in range(n):
        v = M[j][j]
        for k in range(j):
            v = v - L[j][k] * L[j][k] * d[k]
        d[j], r[j] = v, 1.0 / v
        for i in range(j + 1, n):
            v = M[i][j]
            for k in range(j):
                v = v - L[i][k] * L[j][k] * d[k]
            L[i][j] = v * r[j]
    return substitute(L, substitute(L, b), before=r, transposed=True)


def acceleration(q, dq, u, C, one=None) -> list:
    """Eq. (1): ``ddq = M(q)^-1 (u - C(q, dq) dq - g(q) - p(dq))``; ``q``, ``dq``, ``u`` lists of n arrays,
    ``C`` the :func:`columns` of the link tables (``one``: :func:`angles`)."""
    links = link_columns(C)
    s, c = angles(q, one)
    nb = bias(links, s, c, dq)
    p = friction(C, dq, friction_tanh(C, dq))
    return ldl_solve(mass_matrix(links, s, c), [uk - bk - fk for uk, bk, fk in zip(u, nb, p)])


# RK4 as a loop over stage evaluations: stage s evaluates the acceleration at
# q + ALPHA_s h (v + h a_{s-2} / 2), v + ALPHA_s h a_{s-1} (a_{-1} = a_0 = 0), which are the stages of
# ``envs.robosync.dynamics.rk4_robot``; the positions gather a1 + a2 + a3, the velocities a1 + 2 a2 + 2 a3 + a4
ALPHA, POSITION_WEIGHT, VELOCITY_WEIGHT = (0.0, 0.5, 0.5, 1.0), (1.0, 1.0, 1.0, 0.0), (1.0, 2.0, 2.0, 1.0)


def rk4(q, dq, u, P, h: float, n_sub: int) -> tuple[list, list]:
    """``n_sub`` classic RK4 steps of ``h`` seconds under the held torque ``u`` (the stages of
    ``envs.robosync.dynamics.rk4_robot``: velocities enter the positions analytically).

    The ``4 n_sub`` evaluations of eq. (1) run as one ``jax.lax.fori_loop`` whose iteration ``j`` first
    folds the acceleration of stage ``j - 1`` (carried) into the stage sums and, after a substep's
    fourth stage, into ``q`` and ``dq``, then evaluates stage ``j``'s acceleration, the only value it
    carries out that eq. (1) produces. XLA's CPU fusion makes one loop per output and recomputes in
    each everything it reads that the carry does not hold: every other output of the iteration is a
    few operations on carried arrays, so eq. (1) is evaluated about once per joint and stage (folding
    it in the same iteration recomputed it in each of the 20 outputs, twice the operations; writing the
    substeps out recomputed every sine 14 times)."""
    n = len(q)
    dtype = q[0].dtype
    zero = [jnp.zeros_like(x) for x in q]
    C = columns(P)
    weight = lambda table, s: jnp.asarray(table, dtype)[s]  # noqa: E731 - a stage's entry of a table above

    def fold(j, q, v, a_p, a_pp, sq, sv, a):
        """The carry after stage ``j``'s acceleration ``a`` (``j = -1``: none yet, ``a`` is zero)."""
        s = j % 4
        sq = [sq[k] + weight(POSITION_WEIGHT, s) * a[k] for k in range(n)]
        sv = [sv[k] + weight(VELOCITY_WEIGHT, s) * a[k] for k in range(n)]
        last = (s == 3) & (j >= 0)
        q = [jnp.where(last, q[k] + h * (v[k] + h * sq[k] / 6.0), q[k]) for k in range(n)]
        v = [jnp.where(last, v[k] + h * sv[k] / 6.0, v[k]) for k in range(n)]
        a_pp, a_p, sq, sv = ([jnp.where(last, 0.0, x) for x in xs] for xs in (a_p, a, sq, sv))
        return q, v, a_p, a_pp, sq, sv

    def stage(j, carry):
        q, v, a_p, a_pp, sq, sv = fold(j - 1, *carry)
        alpha = weight(ALPHA, j % 4)
        qs = [q[k] + alpha * h * (v[k] + 0.5 * h * a_pp[k]) for k in range(n)]
        vs = [v[k] + alpha * h * a_p[k] for k in range(n)]
        return q, v, a_p, a_pp, sq, sv, acceleration(qs, vs, u, C, (j >= 0).astype(dtype))

    carry = jax.lax.fori_loop(0, 4 * n_sub, stage, (list(q), list(dq), zero, zero, zero, zero, zero))
    q, v, *_ = fold(4 * n_sub - 1, *carry)
    return q, v


CACHE_LINE, CACHE_WAY = 64, 4096
"""bytes of a cache line, and of one way of the L1 data cache (its sets x its lines: 64 x 64 bytes on x86)"""


def padded_length(m: int, itemsize: int) -> int:
    """The length the flat loop runs at for ``m`` elements of ``itemsize`` bytes: ``m`` rounded up to whole cache
    lines, an odd number of them, when the arrays span a cache way or more (else ``m``).

    Arrays of a power-of-two size (``N = 8192`` envs x 4 robots) start at the same offset within a cache way,
    so that a loop reading 20 of them at once maps every stream to one set of the L1 cache (8 ways) and evicts
    its own lines: at ``N = 8192`` the plant ran 1.5-1.7x faster padded (``docs/jax.md``). An odd number of lines
    per array spreads consecutive arrays over every set."""
    if m * itemsize < CACHE_WAY:
        return m
    per_line = max(1, CACHE_LINE // itemsize)
    return (-(-m // per_line) | 1) * per_line


def _advance(q, dq, u, P, h: float, n_sub: int):
    """:func:`rk4` on arrays ``q``, ``dq``, ``u`` (..., n) and tables ``P`` (..., n, LINK_COLS), every leading
    axis flattened into one, contiguous per joint and link column (the loop reads ``(M,)`` arrays), padded to
    :func:`padded_length` with copies of the last element (which the result leaves out)."""
    n, lead = q.shape[-1], q.shape[:-1]
    m = math.prod(lead)
    pad = padded_length(m, jnp.dtype(q.dtype).itemsize) - m
    padded = lambda a: jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, pad)], mode="edge")  # noqa: E731
    per_joint = lambda a: list(padded(jnp.moveaxis(a, -1, 0).reshape(n, m)))  # noqa: E731
    C = padded(jnp.moveaxis(P, (-2, -1), (0, 1)).reshape(n, P.shape[-1], m))  # (n, LINK_COLS, M + pad)
    q, v = rk4(per_joint(q), per_joint(dq), per_joint(u), jnp.moveaxis(C, (0, 1), (-2, -1)), h, n_sub)
    back = lambda xs: jnp.moveaxis(jnp.stack(xs)[:, :m], 0, -1).reshape(*lead, n)  # noqa: E731
    return back(q), back(v)


@functools.cache
def _advance_op(h: float, n_sub: int):
    """:func:`_advance` of ``h`` and ``n_sub`` whose batching (``jax.vmap``) folds the mapped axis into the
    flat one instead of keeping it apart (custom_vmap), differentiable (custom_jvp: the JVP of
    :func:`_advance`, which JAX also transposes for reverse mode)."""
    plain = functools.partial(_advance, h=h, n_sub=n_sub)
    batched = custom_vmap(plain)

    @batched.def_vmap
    def _rule(axis_size, in_batched, *args):
        args = [a if b else jnp.broadcast_to(a, (axis_size, *a.shape)) for a, b in zip(args, in_batched)]
        return batched(*args), (True, True)

    op = jax.custom_jvp(batched)
    op.defjvp(lambda primals, tangents: jax.jvp(plain, primals, tangents))
    return op


def advance(q, dq, u, P, h: float, n_sub: int):
    """``n_sub`` RK4 steps (:func:`rk4`) of ``q``, ``dq`` under ``u`` (..., n) [rad, rad/s, N m] with link tables
    ``P`` (..., n, LINK_COLS): the new ``(q, dq)``, of ``q``'s shape.

    Written for any leading shape, and so for one environment (``(l, n)``); under ``jax.vmap`` (the batch of
    :func:`envs.robosync.jax.world.step_batch`) the loop runs on one flat axis of environments x robots per
    joint instead of ``(N, l)`` arrays, which XLA's CPU backend vectorizes better (an inner axis of 4 robots
    is half a float32 AVX2 vector), with the same numbers bit for bit (``docs/jax.md``, Throughput)."""
    return _advance_op(float(h), int(n_sub))(q, dq, u, P)


def joints(a) -> list:
    """The per-joint arrays of ``a`` (..., n)."""
    return [a[..., k] for k in range(a.shape[-1])]


def stacked(parts) -> jnp.ndarray:
    """Per-joint arrays back into ``(..., n)``."""
    return jnp.stack(parts, axis=-1)


def mass_matrix_of(q, P) -> list[list]:
    """``M(q)`` of positions ``q`` (..., n) and tables ``P`` (..., n, LINK_COLS), nested lists (the controller's model).

    With XLA's sine and cosine (:func:`libm_sincos`), as the numba controller's: once per control step it
    costs nothing, and the float64 closed loop's J follows the numba loop's closer (``saturated`` seed 1001:
    5e-7 relative, 1.6e-6 with the plant's polynomials)."""
    s, c = angles(joints(q), sincos=libm_sincos)
    return mass_matrix(link_columns(columns(P)), s, c)
