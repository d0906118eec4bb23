"""The forward pass of a tanh MLP in float64 loops, summed in index order: the same bits on every CPU, where
torch's and BLAS's kernels differ in the last bits. ``agents.actor``'s MLP actors and the heads of
``agents.recurrent``'s recurrent ones (and the MLP before their cell) run it."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def mlp_forward(x, weights, biases, out, tanh_last=False):
    """``out`` (rows, n_out) of a tanh MLP on ``x`` (rows, n_in): every layer but the last is
    followed by tanh, the last one too where ``tanh_last`` (the MLP before a recurrent cell); sums in
    index order, float64."""
    for r in range(x.shape[0]):
        h = x[r].astype(np.float64)
        for layer in range(len(weights)):
            W, b = weights[layer], biases[layer]
            nxt = np.empty(W.shape[0])
            for i in range(W.shape[0]):
                acc = b[i]
                for j in range(W.shape[1]):
                    acc += W[i, j] * h[j]
                nxt[i] = np.tanh(acc) if tanh_last or layer < len(weights) - 1 else acc
            h = nxt
        out[r] = h
