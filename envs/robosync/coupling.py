"""The mutual coupling of eq. (6): the matrix ``K_cp`` from a gain and a graph, parsed from what a
scenario or an override gives, its rows normalized, and the graph named back from a matrix."""

from __future__ import annotations

import math

import numpy as np

GRAPHS = ("complete", "ring", "chain", "star")


def check_n_robots(where: str, n) -> None:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{where}: n_robots must be an integer >= 1, got {n!r}")


def coupling_matrix(n_robots: int, K: float, graph: str = "complete") -> np.ndarray:
    """The ``(n, n)`` coupling matrix ``K_cp`` of eq. (6): ``K`` on every edge of ``graph``.

    ``complete``: all pairs; ``ring``: i ~ i +- 1 (cyclic); ``chain``: i ~ i + 1 (open);
    ``star``: robot 0 ~ every other robot. Symmetric, zero diagonal."""
    check_n_robots("coupling_matrix", n_robots)
    if graph not in GRAPHS:
        raise ValueError(f"unknown coupling graph {graph!r}; valid graphs: {', '.join(GRAPHS)}")
    if not (isinstance(K, (int, float)) and math.isfinite(K) and K >= 0):
        raise ValueError(f"coupling gain K must be a finite number >= 0, got {K!r}")
    A = np.zeros((n_robots, n_robots))
    idx = np.arange(n_robots)
    if graph == "complete":
        A[:] = 1.0
    elif graph == "ring" and n_robots > 1:
        A[idx, (idx + 1) % n_robots] = A[(idx + 1) % n_robots, idx] = 1.0
    elif graph == "chain":
        A[idx[:-1], idx[1:]] = A[idx[1:], idx[:-1]] = 1.0
    elif graph == "star":
        A[0, 1:] = A[1:, 0] = 1.0
    np.fill_diagonal(A, 0.0)
    return K * A


def parse_coupling(coupling, n_robots: int, what: str = "Scenario.coupling") -> np.ndarray:
    """K_cp ``(n, n)`` float64 from a scalar K (complete graph), ``(K, graph)`` or a matrix; ValueError
    naming ``what`` unless it is ``(n, n)``, finite, >= 0 with a zero diagonal."""
    K = coupling
    if isinstance(K, (int, float)):
        K = coupling_matrix(n_robots, float(K))
    elif isinstance(K, tuple) and len(K) == 2 and isinstance(K[1], str):
        K = coupling_matrix(n_robots, float(K[0]), K[1])
    K = np.asarray(K, dtype=float)
    if K.shape != (n_robots, n_robots):
        raise ValueError(f"{what} must be ({n_robots}, {n_robots}) for {n_robots} robots (a matrix, a scalar K or "
                         f"(K, graph)), got shape {K.shape}")  # fmt: skip
    if not np.all(np.isfinite(K)) or np.any(K < 0) or np.any(np.diag(K) != 0):
        raise ValueError(f"{what} must be finite, >= 0 with a zero diagonal, got {K.tolist()}")
    return K


def normalized_rows(K: np.ndarray) -> np.ndarray:
    """``Kn``: the rows of a coupling matrix ``K`` (l, l) normalized to sum 1; a row without
    neighbours stays zero."""
    ksum = K.sum(1)
    return np.divide(K, ksum[:, None], out=np.zeros_like(K), where=ksum[:, None] > 0)


def coupling_graph(K: np.ndarray) -> tuple[float, str] | None:
    """``(K, graph)`` such that ``coupling_matrix(l, K, graph)`` is the ``(l, l)`` matrix ``K``, or None
    when it is no named graph with one gain. Where graphs coincide (2 robots: all; 3: complete and
    ring) the first of ``GRAPHS`` is named; an all-zero matrix is ``(0.0, "complete")``.

    >>> coupling_graph(coupling_matrix(16, 10.0, "ring"))
    (10.0, 'ring')
    """
    K = np.asarray(K, dtype=float)
    gain = float(K.max(initial=0.0))
    for graph in GRAPHS:
        if np.array_equal(coupling_matrix(len(K), gain, graph), K):
            return gain, graph
    return None
