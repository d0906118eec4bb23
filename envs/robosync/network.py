"""The robots' network: who hears whom, and how late, lossy and fragile the links are.

Without a network (``Scenario.network = None``, suites v0 and v1) every agent observes every robot's
measured position at once, as if the robots shared a perfect bus. With a :class:`Network`, robot ``i``
hears only the robots of its row of the ``hears`` graph (by default the coupling graph: its neighbours
of eq. (6)), and each control step every robot sends its measurement (what its own sensor gives it:
noise, encoder and sensor delay included) to those that hear it, over a directed link that

* delays the packet by ``latency_steps`` control steps plus a jitter uniform in ``0 .. jitter_steps``
  (packets may overtake each other; a receiver keeps the most recently *sent* one it has),
* loses it with probability ``loss``, or ``burst_loss`` while the link is in the bad state of a
  Gilbert-Elliott channel (good -> bad with probability ``burst_enter`` per step, bad -> good with
  ``burst_exit``),
* fails and recovers at random times (``failure_rate``, ``recovery_rate`` [1/s] per undirected link:
  both directions fail together; a packet that reaches a failed link is lost, and the receiver knows
  the link is down).

Agent ``i`` observes, per neighbour (slot ``m`` of its row of :meth:`Network.senders`, ascending robot
order, padded to the graph's largest in-degree), the last position received, its age [s] and whether
the link is up: ``envs.robosync.layout.ObsLayout`` with ``degree > 0``. Until a first packet arrives a
receiver holds the sender's measurement at reset (age counted from it), as the sensor delay repeats the
first measurement.

Every random event is a counter-based draw (``envs.robosync.counter_rng``) from the episode's network
seed, the link and the control step, so an env's network does the same whatever batch it runs in.

>>> net = Network(latency_steps=20, loss=0.05)
>>> net.senders(np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0.]])).tolist()
[[1, -1], [0, 2], [1, -1]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from envs.robosync.counter_rng import uniform
from envs.robosync.coupling import GRAPHS, coupling_matrix

HELD_SEND, DOWN, BAD = 0, 1, 2
"""columns of a link's state row: the send step of the packet held, link failed (1) or up (0), the
Gilbert-Elliott channel in its bad state (1)"""
LINK_STATE = 3
ARRIVAL, SENT = 0, 1
"""columns of a packet in flight (then the position, one entry per joint); arrival -1: an empty slot"""
FAIL_STREAM, BURST_STREAM, LOSS_STREAM, JITTER_STREAM = 0, 1, 2, 3

# the network's columns of the world's configuration vector (``envs.robosync.state``), from NET_CFG on
N_LATENCY, N_JITTER, N_LOSS, N_ENTER, N_EXIT, N_BURST_LOSS, N_FAIL, N_RECOVER, N_TIMEOUT = range(9)
NET_COLS = 9


def _probability(name: str, value) -> float:
    if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
        raise ValueError(f"Network.{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


def _steps(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"Network.{name} must be an int >= {low} control steps, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class Network:
    """How the robots exchange their measured positions (module docstring). Steps are control steps,
    rates per second; the defaults are a perfect network over the coupling graph."""

    hears: str | tuple | None = None
    """who hears whom: None (the coupling graph), a graph name (``complete``, ``ring``, ``chain``,
    ``star``) or an (l, l) 0/1 matrix whose row i marks the robots robot i hears"""
    latency_steps: int = 0
    """fixed one-way latency of every packet"""
    jitter_steps: int = 0
    """extra latency, uniform in 0 .. jitter_steps, drawn per packet"""
    loss: float = 0.0
    """probability that a packet is lost (the channel's good state)"""
    burst_enter: float = 0.0
    """per step, probability that a link's channel goes from good to bad (bursts of loss)"""
    burst_exit: float = 1.0
    """per step, probability that it comes back from bad to good (mean burst: 1 / burst_exit steps)"""
    burst_loss: float = 1.0
    """probability that a packet is lost while the channel is bad"""
    failure_rate: float = 0.0
    """[1/s] rate at which an up link fails (both directions)"""
    recovery_rate: float = 1.0
    """[1/s] rate at which a failed link comes back"""
    timeout_steps: int = 100
    """a neighbour not heard from for longer than this is stale: the reference controller drops it"""

    def __post_init__(self):
        hears = self.hears
        if isinstance(hears, str):
            if hears not in GRAPHS:
                raise ValueError(f"Network.hears {hears!r} names no graph; valid: {', '.join(GRAPHS)}, None (the "
                                 "coupling graph) or an (l, l) 0/1 matrix")  # fmt: skip
        elif hears is not None:
            arr = np.asarray(hears, dtype=float)
            if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or not np.isin(arr, (0.0, 1.0)).all():
                raise ValueError(f"Network.hears must be None, a graph name or a square 0/1 matrix, got {hears!r}")
            if np.diag(arr).any():
                raise ValueError("Network.hears must have a zero diagonal (a robot does not send to itself)")
            object.__setattr__(self, "hears", tuple(tuple(int(v) for v in row) for row in arr))
        for name in ("latency_steps", "jitter_steps"):
            object.__setattr__(self, name, _steps(name, getattr(self, name), 0))
        object.__setattr__(self, "timeout_steps", _steps("timeout_steps", self.timeout_steps, 1))
        for name in ("loss", "burst_enter", "burst_exit", "burst_loss"):
            object.__setattr__(self, name, _probability(name, getattr(self, name)))
        if self.burst_enter > 0 and self.burst_exit == 0:
            raise ValueError("Network.burst_exit must be > 0 when burst_enter > 0 (a burst that never ends)")
        for name in ("failure_rate", "recovery_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"Network.{name} must be a finite rate >= 0 [1/s], got {v!r}")
        if self.failure_rate > 0 and self.recovery_rate == 0:
            raise ValueError("Network.recovery_rate must be > 0 when failure_rate > 0 (links that never recover)")

    @property
    def max_delay(self) -> int:
        """The longest a packet can travel [control steps]."""
        return self.latency_steps + self.jitter_steps

    def hears_matrix(self, coupling: np.ndarray) -> np.ndarray:
        """The (l, l) 0/1 matrix of who hears whom for the coupling ``K_cp`` (l, l); ValueError if a
        matrix ``hears`` has another size."""
        l = len(coupling)
        if self.hears is None:
            return (np.asarray(coupling) != 0).astype(float)
        if isinstance(self.hears, str):
            return coupling_matrix(l, 1.0, self.hears)
        arr = np.array(self.hears, dtype=float)
        if arr.shape != (l, l):
            raise ValueError(f"Network.hears is {arr.shape[0]}x{arr.shape[1]}, the scenario has {l} robots")
        return arr

    def senders(self, coupling: np.ndarray) -> np.ndarray:
        """``(l, D)`` int64: row i lists the robots robot i hears, ascending, padded with -1 to ``D``, the
        graph's largest in-degree (at least 1)."""
        hears = self.hears_matrix(coupling)
        rows = [np.flatnonzero(row).tolist() for row in hears]
        D = max(1, max(len(r) for r in rows))
        out = np.full((len(rows), D), -1, dtype=np.int64)
        for i, r in enumerate(rows):
            out[i, : len(r)] = r
        return out

    def config(self, control_dt: float) -> np.ndarray:
        """The network's columns of the world's configuration vector (``N_*``): per-step probabilities
        from the rates (``1 - exp(-rate dt)``)."""
        cfg = np.zeros(NET_COLS)
        cfg[N_LATENCY], cfg[N_JITTER], cfg[N_TIMEOUT] = self.latency_steps, self.jitter_steps, self.timeout_steps
        cfg[N_LOSS], cfg[N_ENTER], cfg[N_EXIT], cfg[N_BURST_LOSS] = (self.loss, self.burst_enter, self.burst_exit,
                                                                     self.burst_loss)  # fmt: skip
        cfg[N_FAIL] = 1.0 - math.exp(-self.failure_rate * control_dt)
        cfg[N_RECOVER] = 1.0 - math.exp(-self.recovery_rate * control_dt)
        return cfg


@numba.njit(cache=True)
def network_reset(e, senders, measured, link, held, ring):
    """Env ``e``'s links at reset: up, good channel, nothing in flight, each receiver holding its
    senders' measurement at reset (``measured`` (l, n), sent at step 0)."""
    for i in range(senders.shape[0]):
        for m in range(senders.shape[1]):
            j = senders[i, m]
            link[e, i, m, :] = 0.0
            ring[e, i, m, :, ARRIVAL] = -1.0
            if j >= 0:
                for k in range(measured.shape[1]):
                    held[e, i, m, k] = measured[j, k]


@numba.njit(cache=True)
def _deliver(e, i, m, sent, ring_row, link, held):
    """Keep the packet ``ring_row`` (sent at ``sent``) if it is newer than the one held."""
    if sent > link[e, i, m, HELD_SEND]:
        link[e, i, m, HELD_SEND] = sent
        for k in range(held.shape[3]):
            held[e, i, m, k] = ring_row[SENT + 1 + k]


@numba.njit(cache=True)
def network_step(e, step, seed, net, senders, measured, link, held, ring, packet):
    """One control step of env ``e``'s network at step ``step``: links fail or recover, channels go
    bad or good, the packets due now arrive (a failed link loses them), then every robot sends its
    measurement ``measured`` (l, n) (lost, delivered now or put in flight). ``net``: the ``N_*`` columns;
    ``packet``: a scratch row (2 + n,)."""
    l, D = senders.shape
    nj = measured.shape[1]
    R = ring.shape[3]
    latency, jitter = int(net[N_LATENCY]), int(net[N_JITTER])
    p_fail, p_recover = net[N_FAIL], net[N_RECOVER]
    p_enter, p_exit = net[N_ENTER], net[N_EXIT]
    for i in range(l):
        for m in range(D):
            j = senders[i, m]
            if j < 0:
                continue
            st = link[e, i, m]
            if p_fail > 0.0:  # one draw per undirected link: both directions fail and recover together
                u = uniform(seed, FAIL_STREAM, min(i, j) * l + max(i, j), step)
                if st[DOWN] == 0.0:
                    if u < p_fail:
                        st[DOWN] = 1.0
                elif u < p_recover:
                    st[DOWN] = 0.0
            if p_enter > 0.0:
                u = uniform(seed, BURST_STREAM, i * l + j, step)
                if st[BAD] == 0.0:
                    if u < p_enter:
                        st[BAD] = 1.0
                elif u < p_exit:
                    st[BAD] = 0.0
            slot = ring[e, i, m, step % R]
            if slot[ARRIVAL] == step:
                slot[ARRIVAL] = -1.0
                if st[DOWN] == 0.0:
                    _deliver(e, i, m, slot[SENT], slot, link, held)
            if st[DOWN] != 0.0:
                continue
            p_loss = net[N_BURST_LOSS] if st[BAD] != 0.0 else net[N_LOSS]
            if p_loss > 0.0 and uniform(seed, LOSS_STREAM, i * l + j, step) < p_loss:
                continue
            delay = latency
            if jitter > 0:
                delay += int(uniform(seed, JITTER_STREAM, i * l + j, step) * (jitter + 1))
            packet[ARRIVAL], packet[SENT] = step + delay, step
            for k in range(nj):
                packet[SENT + 1 + k] = measured[j, k]
            if delay == 0:
                _deliver(e, i, m, step, packet, link, held)
            else:
                ring[e, i, m, (step + delay) % R, :] = packet
