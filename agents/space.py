"""The tuner's gains space: a box in log space that holds every tuned gain set, and safe gain changes.

``robosync tune`` searches the reference controller's gains as four physical parameters: the
observer pole ``p`` (``kappa = (3 a, 3 a^2, a^3)`` with ``a = 20``, ``L = p / a``: the observer's
poles at ``-p``), the feedback's bandwidth ``w`` and damping ``z`` (``rho = (2 z w, w^2)``: eq. (15)
places both poles of the error at ``-z w +- w sqrt(z^2 - 1)``) and the coupling scale ``K_scale``
(``K_cp`` of eq. (6) times it). :class:`TunerSpace` maps an action ``a`` in ``[-1, 1]`` per parameter
to that parameter, log-linearly in two pieces: ``a = -1`` is the box's lower end, ``a = 0`` the
``base`` set, ``a = +1`` the upper end. The default box:

| index | parameter | lower end | upper end | paper's value |
|---|---|---:|---:|---:|
| 0 | ``p`` observer pole [rad/s] | 200 (L = 10) | 5000 (L = 250) | 400 (L = 20) |
| 1 | ``w`` bandwidth [rad/s] | 5 | 120 | 10 |
| 2 | ``z`` damping | 0.5 | 4 | 1 |
| 3 | ``K_scale`` | 0.005 | 2 | 1 |

It holds the paper's gains, the suite set of ``tuned``, every per-scenario set of
``tuned-per-scenario`` (L 11-147, w 65-79, z 1.2-3.0, K_scale 0.010-0.086) and ``adaptive``'s two
sets (L 18 and 145). ``tests/test_space.py`` checks the committed sets against it.

**Safe changes.** The gains in force move towards the commanded ones by at most ``max_step`` (in
action units) per decision, a rate limit: from one end of a parameter's range to the other takes
``2 / max_step`` decisions. The observer keeps its estimate across a change (it is in unscaled
coordinates, ``agents.reference.ControllerBank.set_gains``); ``L`` is rounded to a grid of
``L_GRID`` steps per factor e (1.6 %) through the base's ``L`` (the zero action's ``L`` is the base's), so the observer's exact discretization comes from a cache of a
few hundred matrices, not a matrix exponential per robot and decision. Every ``exp``/``log`` here
goes through the C library (``math``), not NumPy's SIMD paths, so a policy's gains have the same
bits on every CPU.

**Observation.** A policy in this space observes the per-robot quantities of ``agents.schedule``
(``GAIN_OBS``) with the innovation in decades (``log10(RMS + 1e-12)``, columns 6-7: sensor noise
is 1.7e-4 rad and up, a quiet plant's 1e-8 to 1e-5 once the transient has passed) and, in columns
18-19, the smallest of those over the last ``HISTORY`` decisions (a disturbance's burst passes,
noise stays), the action in force in columns 12-15. Those are the columns of the paper's 2-joint
arms; for ``n`` joints each per-joint block has ``n`` columns (``agents.schedule.gain_offsets``), the
innovation's are :func:`innovation_columns` and the history adds :func:`extra_obs` = ``n`` at the end.

>>> space = TunerSpace.from_gains({"L": 20.0, "kappa": [60.0, 1200.0, 8000.0], "rho": [20.0, 100.0],
...                                "K_scale": 1.0})
>>> space.gains(np.zeros(4)).round(6).tolist()
[20.0, 20.0, 100.0, 1.0]
>>> space.params(np.array([-1.0, 1.0, -1.0, 1.0])).round(6).tolist()
[200.0, 120.0, 0.5, 2.0]
>>> space.limit(np.zeros(4), np.array([1.0, -1.0, 0.1, 2.0])).tolist()
[0.25, -0.25, 0.1, 0.25]
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from agents.gainset import KAPPA_ROOT, check_gain_set, params_from_gains, rho_of
from agents.guard import feedback_torques, guard_scale
from agents.observer import DEFAULT_KAPPA
from agents.reference import nominal_arrays
from envs.robosync.portable import exp, log, log10

PARAM_NAMES = ("p", "w", "z", "K_scale")
LOWER = (200.0, 5.0, 0.5, 0.005)
UPPER = (5000.0, 120.0, 4.0, 2.0)
"""the default box (module docstring)"""
MAX_STEP = 0.25
"""the default rate limit: action units per decision"""
L_GRID = 64
"""``L`` is rounded to ``L_base exp(k / L_GRID)``, k an integer"""
HISTORY = 4
"""decisions whose smallest log innovation is observed"""
LOG_FLOOR = 1e-12
"""[rad] added to the RMS innovation before its log"""
EXTRA_OBS = 2
"""columns the tuner space adds to ``agents.schedule.GAIN_OBS`` (the paper's 2-joint arms: :func:`extra_obs`)"""
INNOVATION = slice(6, 8)
"""the innovation's columns (``agents.schedule.G_INNOVATION``) for 2 joints (:func:`innovation_columns`)"""


def extra_obs(n_joints: int = 2) -> int:
    """Columns the tuner space adds to the gains observation of arms of ``n_joints`` joints: the smallest
    recent log innovation of each joint."""
    return int(n_joints)


def innovation_columns(n_joints: int = 2) -> slice:
    """The innovation's columns of the gains observation of arms of ``n_joints`` joints."""
    return slice(3 * n_joints, 4 * n_joints)


@dataclass(frozen=True)
class TunerSpace:
    """The box of ``(p, w, z, K_scale)`` around ``base`` (module docstring); validated on construction."""

    base: tuple
    """``(p, w, z, K_scale)`` at the zero action"""
    lower: tuple = LOWER
    """the parameters at ``a = -1``"""
    upper: tuple = UPPER
    """the parameters at ``a = +1``"""
    max_step: float = MAX_STEP
    """the largest change of an action in force per decision [action units]"""
    guard: bool = False
    """scale each robot's bandwidth down where its feedback would ask for far more torque than the
    motors give (:class:`TorqueGuard`)"""

    def __post_init__(self):
        for name in ("base", "lower", "upper"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 4 or not all(math.isfinite(v) and v > 0 for v in value):
                raise ValueError(f"TunerSpace.{name} must be four finite numbers > 0 {PARAM_NAMES}, got {value}")
            object.__setattr__(self, name, value)
        outside = [n for n, lo, b, hi in zip(PARAM_NAMES, self.lower, self.base, self.upper) if not lo < b < hi]
        if outside:
            raise ValueError(f"TunerSpace: the base must lie strictly inside the box (lower < base < upper); "
                             f"{', '.join(outside)} do not: lower {self.lower}, base {self.base}, upper {self.upper}")  # fmt: skip
        if not (math.isfinite(self.max_step) and 0 < self.max_step <= 2):
            raise ValueError(f"TunerSpace.max_step must be in (0, 2] action units per decision, got {self.max_step}")
        object.__setattr__(self, "max_step", float(self.max_step))
        object.__setattr__(self, "guard", bool(self.guard))

    @classmethod
    def from_gains(cls, gains: dict, **box) -> TunerSpace:
        """The space around a gain set (``agents.gainset`` form), which must use the default kappa."""
        g = check_gain_set(gains, "the tuner space's base")
        if tuple(g["kappa"]) != DEFAULT_KAPPA:
            raise ValueError(f"the tuner space's base needs kappa = {DEFAULT_KAPPA} (poles at -p), got {g['kappa']}")
        return cls(base=tuple(params_from_gains(g).tolist()), **box)

    def to_json(self) -> dict:
        return asdict(self) | {"base": list(self.base), "lower": list(self.lower), "upper": list(self.upper)}

    @classmethod
    def from_json(cls, doc: dict) -> TunerSpace:
        return cls(**doc)

    def params(self, action) -> np.ndarray:
        """``(p, w, z, K_scale)`` (..., 4) of actions (..., 4), clipped to ``[-1, 1]``."""
        a = _check(action)
        lo, b, hi = log(self.lower), log(self.base), log(self.upper)
        return exp(b + np.where(a >= 0, a * (hi - b), a * (b - lo)))

    def gains(self, action, scale=None) -> np.ndarray:
        """``(L, rho1, rho2, K_scale)`` (..., 4) of actions (..., 4), as ``agents.schedule.gain_schedule``
        gives them; ``L`` on its grid (module docstring); ``scale`` (...): the bandwidth ``w`` times it
        (:class:`TorqueGuard`)."""
        x = self.params(action)
        base_L = self.base[0] / KAPPA_ROOT
        L = base_L * exp(np.round(log(x[..., 0] / self.base[0]) * L_GRID) / L_GRID)
        w, z = x[..., 1] if scale is None else x[..., 1] * scale, x[..., 2]
        return np.stack([L, *rho_of(w, z), x[..., 3]], axis=-1)

    def action(self, gains: dict) -> np.ndarray:
        """The action (4,) whose parameters are those of a gain set (``agents.gainset`` form, default kappa);
        ValueError for a set outside the box."""
        x = log(params_from_gains(check_gain_set(gains)))
        lo, b, hi = log(self.lower), log(self.base), log(self.upper)
        a = np.where(x >= b, (x - b) / (hi - b), (x - b) / (b - lo))
        if np.any(np.abs(a) > 1.0):
            raise ValueError(f"gain set {gains} lies outside the tuner space {self.lower} - {self.upper} {PARAM_NAMES}")
        return a

    def limit(self, in_force: np.ndarray, command) -> np.ndarray:
        """The actions in force after a decision: ``command`` (clipped to ``[-1, 1]``) approached from
        ``in_force`` by at most ``max_step`` each."""
        a = _check(command)
        return in_force + np.clip(a - in_force, -self.max_step, self.max_step)


def _check(action) -> np.ndarray:
    a = np.asarray(action, dtype=np.float64)
    if a.shape[-1:] != (4,) or not np.all(np.isfinite(a)):
        raise ValueError(f"tuner-space actions must be finite with a last axis of 4 {PARAM_NAMES}, got shape {a.shape}")
    return np.clip(a, -1.0, 1.0)


class InnovationHistory:
    """The observation of the tuner space (module docstring) from ``agents.schedule``'s: the innovation
    in decades and its smallest value over the last ``HISTORY`` decisions, per env and robot."""

    def __init__(self, n_envs: int, n_robots: int, n_joints: int = 2):
        self.n_joints = int(n_joints)
        self.columns = innovation_columns(self.n_joints)
        self.log = np.zeros((n_envs, HISTORY, n_robots, self.n_joints), dtype=np.float32)

    def observe(self, gobs: np.ndarray, envs, fresh: bool) -> np.ndarray:
        """``gobs`` (N, l, gain_obs_size(n)) float32 -> (N, l, gain_obs_size(n) + extra_obs(n)) for the envs
        ``envs`` (indices); ``fresh``: they just reset (their history restarts at this value), else it is pushed."""
        extra = extra_obs(self.n_joints)
        out = np.concatenate([gobs, np.zeros((*gobs.shape[:2], extra), np.float32)], axis=2)
        raw = gobs[envs][..., self.columns].astype(np.float64)
        logs = log10(raw + LOG_FLOOR).astype(np.float32)
        if fresh:
            self.log[envs] = logs[:, None]
        else:
            self.log[envs] = np.concatenate([self.log[envs][:, 1:], logs[:, None]], axis=1)
        out[..., self.columns] = self.latest()
        out[..., -extra:] = self.log.min(axis=1)
        return out

    def latest(self) -> np.ndarray:
        return self.log[:, -1]


class TorqueGuard:
    """``adaptive``'s torque-limit guard for the tuner space, per robot: the largest scale ``s`` in
    ``[S_MIN, 1]`` of the bandwidth (``rho1 s``, ``rho2 s^2``) for which the feedback torque predicted
    at the decision, ``|M_nominal(y) (s^2 w^2 e + s 2 z w de)|`` per joint (``e = y - y_ref``, ``de = z2^ -
    dy_ref`` of eq. (6)), stays within ``EXCESS`` times the torque limit; ``s`` falls at once and rises by
    at most ``RISE`` per decision (``agents.guard``'s rule and constants). Stiff sets otherwise drive the arms
    through a large initial error at 50-100 rad/s and can diverge within 20 ms of the switch-on; with
    small errors ``s = 1`` and the gains are the policy's. One env's estimate ``est`` (3, n l) with
    ``started`` false is read as the observer will start: ``z2^ = 0``."""

    def __init__(self, view, n_envs: int):
        self.P, self.links, self.chain = nominal_arrays(view.nominal)
        # who each robot hears on a network (none without one, or for a view that does not say)
        self.senders = np.asarray(getattr(view, "senders", ()), dtype=np.int64).reshape(view.n_robots, -1)
        self.n_joints, self.limit = view.nominal.n_links, float(view.torque_limit)
        self.s = np.ones((int(n_envs), view.n_robots))

    def reset(self, envs) -> None:
        self.s[envs] = 1.0

    def scale(self, envs, obs, est, started, K, w, z) -> np.ndarray:
        """``s`` (len(envs), l) for the observations ``obs``, estimates ``est`` and observer flags
        ``started`` of those envs, the coupling ``K`` (., l, l) and the bandwidth ``w`` and damping
        ``z`` (., l) about to be set."""
        n_sel = len(envs)
        est = np.where(np.asarray(started)[:, None, None], est, 0.0)
        A, B = np.empty((n_sel, obs.shape[1], self.n_joints)), np.empty((n_sel, obs.shape[1], self.n_joints))
        # |M e|, |M de|
        feedback_torques(obs, est, K, np.ones(n_sel), np.full(n_sel, 0.5), self.P, self.links, self.chain, A, B,
                         self.senders)  # fmt: skip
        A, B = A * (w * w)[..., None], B * (2.0 * z * w)[..., None]
        self.s[envs] = guard_scale(A, B, self.limit, self.s[envs])
        return self.s[envs]


def guarded_gains(space: TunerSpace, guard: TorqueGuard | None, envs, actions, obs, bank, K0) -> np.ndarray:
    """``space.gains`` of ``actions`` (len(envs), l, 4) of the envs ``envs`` of a ``ControllerBank``
    ``bank``, their bandwidth under ``guard`` (None: unguarded) at the observations ``obs`` (len(envs), l,
    width); ``K0`` the scenario's coupling. The gains envs and ``agents.learned`` both set gains with it."""
    if guard is None:
        return space.gains(actions)
    x = space.params(actions)
    K = K0 * x[..., 3:4]
    return space.gains(actions, guard.scale(envs, obs, bank.est[envs], bank.started[envs], K, x[..., 1], x[..., 2]))
