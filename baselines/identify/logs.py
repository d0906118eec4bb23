"""Robot logs for identification: what ``robosync identify`` reads.

A log is one run of one 2-joint arm, sampled at increasing times (not necessarily evenly):

| column | meaning | unit | required |
| --- | --- | --- | --- |
| ``t`` | time of the sample | s | yes |
| ``q1``, ``q2`` | joint positions (``q = 0``: hanging down, as the plant's) | rad | yes |
| ``u1``, ``u2`` | joint torques applied from this sample to the next (zero-order hold) | N m | yes |
| ``dq1``, ``dq2`` | joint velocities | rad/s | no: else central differences of ``q`` |

A CSV file has a header row with these names (any order, other columns ignored); an NPZ file has one
array per name (or, read by :func:`load_runs`, several runs as ``<run>/<column>``). RealAIGym's double-pendulum records are read as they are: ``time``,
``pos_meas1/2``, ``vel_meas1/2`` and ``tau_meas1/2`` (the measured motor torques) stand for
``t``, ``q``, ``dq`` and ``u``.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import numpy as np

ALIASES = {
    "t": ("t", "time"),
    "q1": ("q1", "pos_meas1"), "q2": ("q2", "pos_meas2"),
    "dq1": ("dq1", "vel_meas1"), "dq2": ("dq2", "vel_meas2"),
    "u1": ("u1", "tau_meas1"), "u2": ("u2", "tau_meas2"),
}  # fmt: skip
"""each column's accepted names, robosync's first"""


@dataclass(frozen=True)
class Log:
    """One run: times ``t`` (T,), positions ``q`` (T, 2), velocities ``dq`` (T, 2), torques ``u`` (T, 2)."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    u: np.ndarray
    name: str = "log"

    def __post_init__(self):
        T = len(self.t)
        if T < 3 or any(np.shape(a) != (T, 2) for a in (self.q, self.dq, self.u)):
            raise ValueError(f"log {self.name!r}: t must be (T,) with T >= 3 and q, dq, u (T, 2), got "
                             f"{np.shape(self.t)}, {np.shape(self.q)}, {np.shape(self.dq)}, {np.shape(self.u)}")  # fmt: skip
        if not np.all(np.diff(self.t) > 0):
            raise ValueError(f"log {self.name!r}: the times must increase strictly")
        if not all(np.all(np.isfinite(a)) for a in (self.t, self.q, self.dq, self.u)):
            raise ValueError(f"log {self.name!r}: every value must be finite")

    def between(self, start: float, stop: float) -> Log:
        """The samples with ``start <= t < stop``."""
        keep = (self.t >= start) & (self.t < stop)
        return Log(self.t[keep], self.q[keep], self.dq[keep], self.u[keep], self.name)


def _column(columns: dict, name: str, source: str):
    for alias in ALIASES[name]:
        if alias in columns:
            return np.asarray(columns[alias], dtype=float)
    if name.startswith("dq"):
        return None
    raise ValueError(f"log {source!r} has no column {name!r} (accepted names: {', '.join(ALIASES[name])}); "
                     f"it has: {', '.join(sorted(columns))}")  # fmt: skip


def from_columns(columns: dict, name: str = "log") -> Log:
    """A :class:`Log` from arrays by column name (``ALIASES``); missing velocities by central differences."""
    t = _column(columns, "t", name)
    q = np.stack([_column(columns, "q1", name), _column(columns, "q2", name)], axis=1)
    u = np.stack([_column(columns, "u1", name), _column(columns, "u2", name)], axis=1)
    v = [_column(columns, "dq1", name), _column(columns, "dq2", name)]
    dq = np.stack(v, axis=1) if all(x is not None for x in v) else np.gradient(q, t, axis=0)
    return Log(t, q, dq, u, name)


def load_log(path) -> Log:
    """Read a CSV or NPZ log (module docstring)."""
    path = pathlib.Path(path)
    if path.suffix not in (".csv", ".npz"):
        raise ValueError(f"log {str(path)!r}: expected a .csv or .npz file")
    if not path.is_file():
        raise ValueError(f"log {str(path)!r}: no such file; expected a .csv or .npz log")
    if path.suffix == ".npz":
        with np.load(path) as data:
            return from_columns(dict(data), path.name)
    data = np.genfromtxt(path, delimiter=",", names=True)
    return from_columns({n: data[n] for n in data.dtype.names}, path.name)


def load_runs(path) -> dict[str, Log]:
    """Several logs in one NPZ file, keyed ``<run>/<column>`` (``design_A.0_00/time`` ...): ``{run: Log}``."""
    path = pathlib.Path(path)
    with np.load(path) as data:
        runs = sorted({k.split("/")[0] for k in data.files if "/" in k})
        if not runs:
            raise ValueError(f"{str(path)!r} has no '<run>/<column>' arrays")
        return {r: from_columns({k.split("/", 1)[1]: data[k] for k in data.files if k.startswith(r + "/")}, r)
                for r in runs}  # fmt: skip


def save_log(log: Log, path) -> None:
    """Write ``log`` as a CSV with robosync's column names."""
    header = "t,q1,q2,dq1,dq2,u1,u2"
    np.savetxt(path, np.column_stack([log.t, log.q, log.dq, log.u]), delimiter=",", header=header, comments="",
               fmt="%.9g")  # fmt: skip
