"""A recurrent actor's mean action in float64 loops of a fixed order: a GRU or LSTM layer and an MLP head,
the same bits on every CPU, as ``agents.actor.MLPActor`` is for an MLP.

A recurrent policy reads one frame a step and keeps a memory, the hidden state ``h`` (and the LSTM's
cell ``c``): what an observer's estimate is to the paper's controller. torch's recurrent kernels, like
its linear ones, pick code by CPU and differ in the last bits; :class:`RecurrentActor` runs the cell's
equations (those of ``torch.nn.GRU`` and ``torch.nn.LSTM``, gates in torch's order) in float64 numba loops
and then the head (``agents.actor``'s tanh MLP, linear output), within 1e-5 of torch's float32 forward
pass over whole episodes (tested).

GRU (``torch.nn.GRU``, gates r, z, n)::

    r = sigmoid(W_ir x + b_ir + W_hr h + b_hr)
    z = sigmoid(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r (W_hn h + b_hn))
    h' = (1 - z) n + z h

LSTM (``torch.nn.LSTM``, gates i, f, g, o): ``c' = f c + i g``, ``h' = o tanh(c')``.

An actor may read its frame through a tanh MLP before the cell (``pre``: every layer followed by tanh), as
RLlib's LSTM encoder does (its tokenizer, ``fcnet_hiddens``; ``baselines.train.rllib_models``).

:meth:`RecurrentActor.from_torch` takes a one-layer ``torch.nn.GRU`` or ``LSTM``, the head's ``Linear`` layers
and those of the MLP before the cell, if any; :meth:`RecurrentActor.from_recurrent_ppo` takes an sb3-contrib
``RecurrentPPO`` model (its actor LSTM, ``mlp_extractor.policy_net`` and ``action_net``). ``predict`` mimics
``RecurrentPPO``'s: ``predict(obs, state, episode_start)`` returns the actions and the new state; without
``state`` the actor keeps its own, one row per observation row, zeroed by :meth:`reset` and where
``episode_start`` is true.
"""

from __future__ import annotations

import copy

import numba
import numpy as np

from agents.mlp import mlp_forward

CELLS = {"gru": 3, "lstm": 4}
"""the recurrent cells and their gate count (the rows of ``W_ih`` are ``gates x hidden``)"""


@numba.njit(cache=True)
def _sigmoid(a):
    return 1.0 / (1.0 + np.exp(-a))


@numba.njit(cache=True)
def _affine(W, b, x, out):
    """``out = W x + b`` summed in index order (no BLAS)."""
    for i in range(W.shape[0]):
        acc = b[i]
        for j in range(W.shape[1]):
            acc += W[i, j] * x[j]
        out[i] = acc


@numba.njit(cache=True)
def _cell(x, h, c, W_ih, W_hh, b_ih, b_hh):
    """One step of every row: ``h`` (rows, H) float64 moves on in place from inputs ``x`` (rows, in); an LSTM
    where ``W_ih`` has 4 H rows (``c`` (rows, H) its cell state, moved on too), else a GRU (``c`` unused)."""
    H = h.shape[1]
    lstm = W_ih.shape[0] == 4 * H
    gi, gh = np.empty(W_ih.shape[0]), np.empty(W_ih.shape[0])
    for r in range(x.shape[0]):
        _affine(W_ih, b_ih, x[r].astype(np.float64), gi)
        _affine(W_hh, b_hh, h[r].copy(), gh)
        for k in range(H):
            if lstm:  # gates i, f, g, o
                i = _sigmoid(gi[k] + gh[k])
                f = _sigmoid(gi[H + k] + gh[H + k])
                g = np.tanh(gi[2 * H + k] + gh[2 * H + k])
                o = _sigmoid(gi[3 * H + k] + gh[3 * H + k])
                c[r, k] = f * c[r, k] + i * g
                h[r, k] = o * np.tanh(c[r, k])
            else:  # gates r, z, n
                reset = _sigmoid(gi[k] + gh[k])
                update = _sigmoid(gi[H + k] + gh[H + k])
                new = np.tanh(gi[2 * H + k] + reset * gh[2 * H + k])
                h[r, k] = (1.0 - update) * new + update * h[r, k]


class RecurrentActor:
    """The mean action of a one-layer GRU or LSTM (``cell``) followed by a tanh MLP head (linear output),
    from float64 weights in torch's layout (module docstring); ``pre_weights``, ``pre_biases``: the layers of
    a tanh MLP before the cell (none by default)."""

    def __init__(self, cell: str, W_ih, W_hh, b_ih, b_hh, weights, biases, pre_weights=(), pre_biases=()):
        if cell not in CELLS:
            raise ValueError(f"cell must be one of {', '.join(CELLS)}, got {cell!r}")
        self.cell = cell
        self.W_ih, self.W_hh, self.b_ih, self.b_hh = (np.ascontiguousarray(a, dtype=np.float64)
                                                      for a in (W_ih, W_hh, b_ih, b_hh))  # fmt: skip
        self.hidden = self.W_hh.shape[1]
        if self.W_ih.shape[0] != CELLS[cell] * self.hidden or self.W_hh.shape[0] != CELLS[cell] * self.hidden:
            raise ValueError(f"a {cell} of {self.hidden} units has {CELLS[cell] * self.hidden} gate rows; got W_ih "
                             f"{self.W_ih.shape} and W_hh {self.W_hh.shape}")  # fmt: skip
        self.weights = numba.typed.List([np.asarray(w, dtype=np.float64) for w in weights])
        self.biases = numba.typed.List([np.asarray(b, dtype=np.float64) for b in biases])
        self.pre = None
        if len(pre_weights):
            self.pre = (numba.typed.List([np.asarray(w, dtype=np.float64) for w in pre_weights]),
                        numba.typed.List([np.asarray(b, dtype=np.float64) for b in pre_biases]))  # fmt: skip
            if self.pre[0][-1].shape[0] != self.W_ih.shape[1]:
                raise ValueError(f"the MLP before the cell gives {self.pre[0][-1].shape[0]} numbers; the cell reads "
                                 f"{self.W_ih.shape[1]}")  # fmt: skip
        self.n_in = self.W_ih.shape[1] if self.pre is None else self.pre[0][0].shape[1]
        self.n_out = self.weights[-1].shape[0]
        self.state = None

    @classmethod
    def from_torch(cls, rnn, head, pre=()) -> RecurrentActor:
        """From a one-layer, unidirectional ``torch.nn.GRU`` or ``torch.nn.LSTM`` (with biases), the head's
        ``Linear`` layers ``head`` (tanh between them) and the ``Linear`` layers ``pre`` of the MLP before the cell
        (each followed by tanh)."""
        import torch

        cell = {torch.nn.GRU: "gru", torch.nn.LSTM: "lstm"}.get(type(rnn))
        if cell is None or rnn.num_layers != 1 or rnn.bidirectional or not rnn.bias or getattr(rnn, "proj_size", 0):
            raise ValueError(f"RecurrentActor needs a one-layer unidirectional GRU or LSTM with biases, got {rnn}")

        def arr(t):
            return t.detach().double().numpy()

        return cls(cell, arr(rnn.weight_ih_l0), arr(rnn.weight_hh_l0), arr(rnn.bias_ih_l0), arr(rnn.bias_hh_l0),
                   [arr(m.weight) for m in head], [arr(m.bias) for m in head], [arr(m.weight) for m in pre],
                   [arr(m.bias) for m in pre])  # fmt: skip

    @classmethod
    def from_recurrent_ppo(cls, model) -> RecurrentActor:
        """From an sb3-contrib ``RecurrentPPO`` model with an MLP of Linear + Tanh layers after its actor LSTM."""
        import torch

        policy = model.policy
        layers = [*policy.mlp_extractor.policy_net, policy.action_net]
        linear = [m for m in layers if isinstance(m, torch.nn.Linear)]
        if any(not isinstance(m, (torch.nn.Linear, torch.nn.Tanh)) for m in layers) or policy.squash_output:
            raise ValueError(f"RecurrentActor needs Linear + Tanh layers after the LSTM, got {layers}")
        return cls.from_torch(policy.lstm_actor, linear)

    def fresh(self) -> RecurrentActor:
        """The same actor (its weights shared) with a kept state of its own, none yet: one per policy that runs it."""
        other = copy.copy(self)
        other.state = None
        return other

    def reset(self, rows=None) -> None:
        """Zero the kept state (all of it, or the rows of the mask or indices ``rows``)."""
        if self.state is None or rows is None:
            self.state = None
            return
        for s in self.state:
            s[rows] = 0.0

    def step(self, obs: np.ndarray, state: tuple) -> np.ndarray:
        """The actions (rows, n_out) float64 of one step of observations ``obs`` (rows, n_in) from ``state``
        (a tuple of (rows, H) float64 arrays, moved on in place)."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.n_in)
        if self.pre is not None:
            tokens = np.empty((len(x), self.W_ih.shape[1]))
            mlp_forward(x, self.pre[0], self.pre[1], tokens, True)  # every layer followed by tanh
            x = tokens
        _cell(x, state[0], state[-1], self.W_ih, self.W_hh, self.b_ih, self.b_hh)
        out = np.empty((len(x), self.n_out))
        mlp_forward(state[0], self.weights, self.biases, out)
        return out

    def initial_state(self, rows: int) -> tuple:
        return tuple(np.zeros((rows, self.hidden)) for _ in range(1 if self.cell == "gru" else 2))

    def predict(self, obs: np.ndarray, state=None, episode_start=None, deterministic: bool = True):
        """``(actions float32 (rows, n_out), state)``; ``state`` None: the actor's own (module docstring)."""
        rows = len(np.asarray(obs).reshape(-1, self.n_in))
        if state is None:
            if self.state is None or len(self.state[0]) != rows:
                self.state = self.initial_state(rows)
            state = self.state
        else:
            state = tuple(np.array(s, dtype=np.float64).reshape(rows, self.hidden) for s in state)
        if episode_start is not None:
            for s in state:
                s[np.asarray(episode_start, dtype=bool).reshape(rows)] = 0.0
        return self.step(obs, state).astype(np.float32), state

    def arrays(self) -> dict:
        """Its weights as plain arrays (``agents.actor.save_actor``'s ``actor.npz``)."""
        arrays = {"cell": np.array(self.cell), "W_ih": self.W_ih, "W_hh": self.W_hh, "b_ih": self.b_ih,
                  "b_hh": self.b_hh}  # fmt: skip
        if self.pre is not None:  # the MLP before the cell: its layer count, then layer k's PW{k}, Pb{k}
            arrays["pre"] = np.array(len(self.pre[0]))
            for k, (w, b) in enumerate(zip(*self.pre)):
                arrays |= {f"PW{k}": w, f"Pb{k}": b}
        return arrays
