"""``adaptive``: a hand-written, scenario-blind gain scheduler of the paper's controller.

The controller is the reference controller, eqs. (6), (13)-(15), whose gains a rule resets every
decision period (10 ms) from what the controller itself has. It reads of the env only what a
deployed controller knows (``agents.reference.scenario_of``: ``n_robots``, ``control_dt``,
``torque_limit``, ``t_on``, ``coupling_array``, ``nominal``), never a scenario's name, its true
robots or its perturbations. Two parts, applied in this order:

**Regime: sensor noise, from the innovation.** Per period and robot, the RMS of the observer's
innovation ``y_k - (z1^ + dt z2^)_{k-1}`` (``agents.loop``'s period statistics); its median over
the robots (a disturbance hits one robot, noise all of them), then the smallest over the last
``NOISE_WINDOW`` periods (a transient, a step or a burst of oscillation passes; noise is in every
period). On a quiet plant the innovation is 1e-8 to 1e-5 rad once the transient has passed (99 %
of the periods below 1e-5 on four train seeds of every scenario but ``noisy``), under the
``noisy`` preset's sensor (1e-4 rad noise, 14-bit encoder) never below 1.7e-4, with either set;
the rule turns to the noisy set once the estimate passes ``NOISE_HIGH`` and back below
``NOISE_LOW`` (a hysteresis: turning between two sets itself stirs the innovation up for a while),
deciding only once a full window has been gathered (the switch-on transient has passed by then).
The noisy set's weight ``u`` moves by ``NOISE_STEP`` per period while it turns (100 ms; so the
observer gains come from eleven cached discretizations). The gains are the blend of the two sets in ``(log L, log w, z, K_scale)``:
``L`` and the bandwidth ``w = sqrt(rho2)`` geometrically, the damping ``z = rho1 / (2 w)`` and the
coupling factor linearly. The observer keeps its estimate through every change (``ControllerBank.set_gains``).

**Guard: the command fits the torque limit.** Stiff sets drive the arms through the initial
error at 85-100 rad/s (the fixed-gain tuned sets' divergences, all 17-25 ms after the switch-on):
the feedback then asks for 50 times the torque the motors give, and clipping each joint on its own
turns the command's direction. Per robot, the feedback's bandwidth is scaled by ``s`` in
``[S_MIN, 1]`` (``rho1 s``, ``rho2 s^2``), the largest ``s`` for which the predicted feedback torque
``M_nominal(y) (s^2 rho2 e + s rho1 de)`` stays within ``EXCESS`` times the limit in every joint, with ``e = y -
y_ref`` and ``de = z2^ - dy_ref`` of eq. (6) at the decision. ``s`` falls at once and rises by at
most ``RISE`` per period; with small errors (after the transient, under the disturbances of the
suite) it is 1 and the gains are the blend's. The guard's rule and constants are ``agents.guard``'s.

**Allocation.** Where the limit still binds, the torque is shared between the joints by
``ALLOCATION`` (``prioritized``, see there).

The two sets (``agents/artifacts/adaptive/sets.json``) are tuned by ``robosync tune --guarded`` on
train seeds, under this guard: ``quiet`` on the six scenarios without sensor noise or a low torque
limit, ``noisy`` on ``noisy``, each chosen on the dev seeds; the board's numbers come from the test
seeds. :func:`guarded` is one set under the guard (what ``tune --guarded`` runs). ``adaptive-v2``
(:func:`make_v2`) is the same rule and allocation with both sets re-tuned the same way on suite v2's train
seeds (``quiet`` on its twelve scenarios without 1e-4 rad of sensor noise, ``noisy`` on ``noisy`` and ``delayed``;
``agents/artifacts/adaptive/v2/sets.json``) and the low noise threshold raised above v2's encoder floor
(:data:`NOISE_V2`).

>>> from envs import robosync_v0
>>> env = robosync_v0.parallel_env("nominal", duration=1.5)
>>> from baselines.protocol.rollout import rollout
>>> r = rollout(env, make(env), seed=0)
>>> bool(r.diverged), len(r.t)
(False, 1500)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from agents import loop
from agents.control import CHAIN
from agents.gainset import bandwidth_of, check_gain_set, rho_of
from agents.guard import EXCESS, RISE, S_MIN, feedback_torques, guard_scale  # noqa: F401 - the guard's constants
from agents.loop import ACC_INNOVATION, ACC_STEPS, Period
from agents.reference import PLAIN, PRIORITIZED, ControllerBank, scenario_of
from envs.robosync.layout import agent_names
from envs.robosync.portable import exp, json_digest

ARTIFACTS = Path(__file__).resolve().parent / "artifacts" / "adaptive"
SETS = ARTIFACTS / "sets.json"
"""the committed gain sets of the regimes, beside the code that loads them"""
SETS_V2 = ARTIFACTS / "v2" / "sets.json"
"""the regime sets re-tuned on suite v2's train seeds, chosen on its dev seeds (``adaptive-v2``)"""
REGIMES = ("quiet", "noisy")
DECISION_DT = 0.01
"""[s] the decision period: gains are reset every 10 control steps"""
NOISE_WINDOW = 20
"""periods whose smallest innovation is the noise estimate (200 ms): noise is in every period"""
NOISE_LOW, NOISE_HIGH = 1e-5, 1.5e-4
"""[rad] the noise estimate below which the rule turns to the quiet set, and above which to the noisy one"""
NOISE_V2 = (8e-5, NOISE_HIGH)
"""[rad] ``adaptive-v2``'s thresholds. Suite v2's 16-bit encoders put a floor of 3.5e-5 to 4.5e-5 rad under the
innovation of every scenario (the median estimate on train seeds 10000-10001 with ``adaptive``'s sets), above
``NOISE_LOW``: the switch-on transient passes ``NOISE_HIGH`` on every v2 scenario and the rule, never seeing the
estimate fall below ``NOISE_LOW`` again, ran the noisy set 97 % of the time everywhere. ``noisy`` and ``delayed``
(1e-4 rad noise, 14-bit encoders) stay above 1.3e-4 (their 1st percentile); the low threshold goes between."""
NOISE_STEP = 0.1
"""the change of the noisy set's weight per period while it turns"""
ALLOCATION = PRIORITIZED
"""how ``adaptive`` shares eq. (14)'s torque between a robot's joints once one would pass the limit
(``agents.reference.ALLOCATIONS``). The guard keeps the feedback within ``EXCESS`` times the limit, not
within it, so a joint still saturates where the limit binds (``saturated``: a 3 N m step on one robot
against 5 N m). ``prioritized`` then re-solves the other joint for its own acceleration. Against
``plain``, on ``saturated`` with the committed sets: J summed over train seeds 10000-10299 2.323 ->
2.074, over the dev seeds 0.0639 -> 0.0491. It leaves the other scenarios' dev J as it was to four
digits (nothing saturates there after the guard). :func:`guarded` (one set, what ``tune --guarded``
tunes) takes its set's own allocation, ``plain`` by default."""


def _blend_space(gains: dict) -> np.ndarray:
    """``(log L, log w, z, K_scale)`` of a gain set (``agents.gainset`` form)."""
    g = check_gain_set(gains)
    w, z = bandwidth_of(g["rho"])
    return np.array([math.log(g["L"]), math.log(w), z, g["K_scale"]])


class Scheduler:
    """The batched form: ``n_envs`` envs' controllers (``bank``, a ``ControllerBank``), the period's
    statistics (``period``) and the rule's state; ``decide(obs)`` resets the gains from the
    observations ``(N, l, width)`` and the period just gathered (``agents.loop.run_scheduled``).

    ``sets``: ``{"quiet": gains}`` and optionally ``"noisy"`` (``agents.gainset`` form; ``kappa``
    shared). ``trace``: keep, per decision, ``(t, L, rho1, rho2, K_scale, u, s)`` of every env
    (arrays ``(N, l)``; ``u`` is per env) for plots. ``noise``: the thresholds ``(low, high)`` of the
    regime's hysteresis (``NOISE_LOW``, ``NOISE_HIGH``; ``adaptive-v2``'s are ``NOISE_V2``)."""

    def __init__(self, view, n_envs: int, sets: dict, trace: bool = False, allocation: str = PLAIN,
                 noise: tuple[float, float] = (NOISE_LOW, NOISE_HIGH)):  # fmt: skip
        quiet = check_gain_set(sets["quiet"], "the quiet set")
        kappas = {tuple(check_gain_set(g)["kappa"]) for g in sets.values()}
        if len(kappas) != 1:
            raise ValueError(f"the sets must share kappa (the bank's observer polynomial), got {sorted(kappas)}")
        self.n_envs, self.n = N, l = int(n_envs), view.n_robots
        self.agents = agent_names(l)
        self.coupling = np.asarray(view.coupling_array, dtype=float)
        self.limit, self.dt = view.torque_limit, view.control_dt
        self.decision_steps = max(1, int(round(DECISION_DT / view.control_dt)))
        self.space = {name: _blend_space(g) for name, g in sets.items()}
        self.noise_low, self.noise_high = noise
        self.bank = ControllerBank(view, N, L=quiet["L"], kappa=tuple(quiet["kappa"]), rho=tuple(quiet["rho"]),
                                   coupling=quiet["K_scale"] * self.coupling, allocation=allocation)  # fmt: skip
        self.nj = self.bank.n_joints
        self.period = Period.zeros(N, l, self.nj)
        self.trace = [] if trace else None
        self.reset()

    def reset(self) -> None:
        """Forget every env's episode: the observer restarts, the rule starts quiet and unguarded."""
        self.bank.reset()
        self.period.clear()
        self.innovation = np.zeros((self.n_envs, NOISE_WINDOW))
        self.u = np.zeros(self.n_envs)
        self.noisy = np.zeros(self.n_envs, dtype=bool)
        self.s = np.ones((self.n_envs, self.n))
        self.decisions = 0
        if self.trace is not None:
            self.trace.clear()

    # --- the rule ----------------------------------------------------------------------------------
    def noise_weight(self) -> np.ndarray:
        """The noisy set's weight per env after the period just gathered (module docstring)."""
        if "noisy" not in self.space:
            return self.u
        count = np.maximum(self.period.env[:, ACC_STEPS], 1.0)[:, None]
        rms = np.sqrt(self.period.robot[:, :, ACC_INNOVATION : ACC_INNOVATION + self.nj].mean(axis=2) / count)
        self.innovation = np.roll(self.innovation, -1, axis=1)
        self.innovation[:, -1] = np.median(rms, axis=1)
        if self.decisions <= NOISE_WINDOW:  # every env decides together: the window fills at once
            return self.u
        level = self.innovation.min(axis=1)
        self.noisy = np.where(level > self.noise_high, True, np.where(level < self.noise_low, False, self.noisy))
        return np.clip(np.where(self.noisy, 1.0, 0.0), self.u - NOISE_STEP, self.u + NOISE_STEP)

    def blend(self, u: np.ndarray) -> np.ndarray:
        """``(log L, log w, z, K_scale)`` per env (N, 4) for the noisy set's weights ``u`` (N,)."""
        quiet = self.space["quiet"]
        if "noisy" not in self.space:
            return np.broadcast_to(quiet, (self.n_envs, 4)).copy()
        return (1.0 - u)[:, None] * quiet + u[:, None] * self.space["noisy"]

    def guard(self, obs: np.ndarray, w: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
        """The largest scale ``s`` (N, l) of the bandwidth ``w`` (N,) whose predicted feedback torque
        stays within ``EXCESS`` times the limit (module docstring), rate-limited upwards; ``K`` (N, l, l) in force."""
        bank = self.bank
        A, B = np.empty((self.n_envs, self.n, self.nj)), np.empty((self.n_envs, self.n, self.nj))
        feedback_torques(obs, bank.est, K, w, z, bank.P_nominal, bank.links_nominal, bank.ccfg[CHAIN] != 0.0, A, B,
                         bank.senders)  # fmt: skip
        return guard_scale(A, B, self.limit, self.s)

    def decide(self, obs: np.ndarray) -> None:
        """Reset every env's gains from the observations ``obs`` (N, l, width) and the period just
        gathered: the regime's blend, then the guard."""
        self.u = self.noise_weight() if self.decisions else self.u
        x = self.blend(self.u)
        L, w, z, K_scale = exp(x[:, 0]), exp(x[:, 1]), x[:, 2], x[:, 3]
        K = K_scale[:, None, None] * self.coupling
        self.s = self.guard(obs, w, z, K)
        ws = w[:, None] * self.s
        rho = np.stack(rho_of(ws, z[:, None]), axis=-1)
        self.bank.set_gains(L=np.repeat(L[:, None], self.n, axis=1), rho=rho, K=K)
        if self.trace is not None:
            t = self.bank.steps * self.dt
            self.trace.append((t.copy(), self.bank.L.copy(), rho[..., 0].copy(), rho[..., 1].copy(),
                               np.repeat(K_scale[:, None], self.n, axis=1), self.u.copy(), self.s.copy()))  # fmt: skip
        self.decisions += 1

    def run_batched(self, world, rec: loop.Recording) -> None:
        """The batched form's run path (``baselines.protocol.rollout.BatchedForm``): every env of ``world``
        to the end of its episode under this scheduler, recording into ``rec`` (``agents.loop.run_scheduled``)."""
        loop.run_scheduled(world, self, rec)


class AdaptiveController:
    """The per-step policy: one env's :class:`Scheduler`, deciding every ``decision_steps`` steps
    before the step, as ``agents.loop.run_scheduled`` runs the batched form (bit for bit)."""

    def __init__(self, view, sets: dict, trace: bool = False, allocation: str = PLAIN,
                 noise: tuple[float, float] = (NOISE_LOW, NOISE_HIGH)):  # fmt: skip
        self.view, self.sets, self.allocation, self.noise = view, sets, allocation, noise
        self.scheduler = Scheduler(view, 1, sets, trace=trace, allocation=allocation, noise=noise)
        nj = self.scheduler.nj
        self._tau = np.empty((view.n_robots, nj))
        self._y = np.empty((view.n_robots, nj))
        self._ref = np.empty((3, nj))

    def reset(self, seed=None) -> None:
        """Forget the episode (deterministic: ``seed`` is accepted for the policy interface)."""
        self.scheduler.reset()

    def act(self, observations: dict) -> dict:
        sch = self.scheduler
        obs = np.stack([observations[a] for a in sch.agents])[None]
        if sch.bank.steps[0] % sch.decision_steps == 0:
            sch.decide(obs)
            sch.period.clear()
        loop.scheduled_step_one(obs[0], self._y, self._ref, sch.bank.bundle, tuple(sch.period), self._tau)
        return dict(zip(sch.agents, self._tau.astype(np.float32)))

    def batched(self, n_envs: int) -> Scheduler:
        """The batched form: a fresh scheduler for ``n_envs`` envs (``agents.loop.run_scheduled``)."""
        return Scheduler(self.view, n_envs, self.sets, allocation=self.allocation, noise=self.noise)


def read_sets(path=SETS) -> dict:
    """``{regime: gains}`` of a sets file (``{"sets": {"quiet": {"gains": ...}, "noisy": ...}}``)."""
    try:
        doc = json.loads(Path(path).read_text())
        sets = {name: check_gain_set(doc["sets"][name]["gains"], f"{path}: {name}") for name in doc["sets"]}
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"cannot read the adaptive sets {path}: {exc!r}") from None
    if "quiet" not in sets or not set(sets) <= set(REGIMES):
        raise ValueError(f"{path}: the sets must be quiet and optionally noisy, got {sorted(sets)}")
    return sets


def make(env) -> AdaptiveController:
    """``adaptive``: the committed sets under the rule (scenario-blind), with the ``ALLOCATION``."""
    return AdaptiveController(scenario_of(env), read_sets(), allocation=ALLOCATION)


def guarded(env, gains: dict, allocation: str = PLAIN) -> AdaptiveController:
    """One gain set under the guard, no regime blend, with the torque ``allocation`` (``plain`` by default):
    what ``robosync tune --guarded`` tunes, and the guarded sets of ``tuned`` and ``tuned-per-scenario`` run."""
    return AdaptiveController(scenario_of(env), {"quiet": gains}, allocation=allocation)


def make_v2(env) -> AdaptiveController:
    """``adaptive-v2``: the same rule and allocation with the sets re-tuned on suite v2 (:data:`SETS_V2`) and the
    noise thresholds re-set for v2's encoders (:data:`NOISE_V2`)."""
    return AdaptiveController(scenario_of(env), read_sets(SETS_V2), allocation=ALLOCATION, noise=NOISE_V2)


def _version() -> str:
    sets = read_sets()
    own = {"allocation": ALLOCATION} if ALLOCATION != PLAIN else {}  # the sets alone while it was plain
    return json_digest({**sets, **own})


def _version_v2() -> str:
    return json_digest({**read_sets(SETS_V2), "allocation": ALLOCATION, "noise": list(NOISE_V2)})


make.version = _version
make_v2.version = _version_v2
make.batched = make_v2.batched = True
