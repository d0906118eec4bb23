"""The classical baselines' batched forms (``agents.classical_loop``) give the per-step records bit for bit,
and every controller that couples through received positions keeps the one neighbour-slot rule
(``agents.control.slot_heard``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents import control, guard, schedule
from agents.classical_loop import pd_received
from agents.control import BankArrays, slot_heard
from agents.reference import ControllerBank
from baselines.protocol.episodes import run_episode, run_policy
from baselines.protocol.policies import load_policy
from envs.robosync.episode import ParameterChange, Perturbation
from envs.robosync.layout import ObsLayout, obs_offsets, slot_width
from envs.robosync.suites import SUITES

STALE = "bursty+stale"
"""bursty's network with a timeout of 2 steps under a latency of 2-4: most slots are up and stale"""
CASES = {
    "v0/disturbance": ("v0", "disturbance", {}),
    "v0/payload+change": ("v0", "payload", {"parameter_changes": (ParameterChange(0.3, "m2", 1.5),)}),
    "v2/paper+early": ("v2", "paper", {"t_on": 0.2, "perturbations": (Perturbation("step", 0.3, 0.5, (5.0, 5.0)),)}),
    "v2/latency16": ("v2", "latency16", {}),
    "v2/bursty": ("v2", "bursty", {}),
    "v2/switching16": ("v2", "switching16", {}),
    "v2/ring3link": ("v2", "ring3link", {}),
    STALE: ("v2", "bursty", {}),
}
DURATION = 0.8


def _scenario(case: str):
    suite, name, overrides = CASES[case]
    sc = SUITES[suite].scenario(name, duration=DURATION, **overrides)
    if case == STALE:
        sc = sc.with_overrides(network=dataclasses.replace(sc.network, timeout_steps=2))
    return name, sc


def _without_wall(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


@pytest.mark.parametrize("spec", ["pd", "oracle", "oracle-v2"])
@pytest.mark.parametrize("case", list(CASES))
def test_batched_records_are_the_per_step_ones(spec, case):
    factory = load_policy(spec)
    assert factory.batched
    name, sc = _scenario(case)
    seeds = [5000, 7]
    batched = run_policy(spec, factory, name, sc, seeds, {})
    alone = [run_episode(spec, factory, name, sc, s, {}) for s in seeds]
    assert all(r["error"] is None for r in alone)
    assert _without_wall(batched) == _without_wall(alone)


# --- one owner of the neighbour-slot rule ---------------------------------------------------------------
# Each user couples robot 0 to its neighbour slot 0 in each state below; the slot must count exactly when
# slot_heard says so: the user's eq. (6) then differs from the one where the slot names no sender.

SLOT_STATES = [(True, 0), (True, 1), (True, 100), (True, 101), (True, 500), (False, 0), (False, 100)]
"""(link up, age in control steps) of the slot under test; bursty's timeout is 100 steps (horizon 101)"""


def _setup():
    sc = SUITES["v2"].scenario("bursty", duration=1.0)
    bank = ControllerBank(sc, 1)
    nj = bank.n_joints
    layout = ObsLayout(bank.n, n_joints=nj, degree=bank.senders.shape[1])
    rng = np.random.default_rng(3)
    y, dy = rng.normal(size=(bank.n, nj)), rng.normal(size=(bank.n, nj))
    ref = rng.normal(size=(3, nj))
    return sc, bank, layout, y, dy, ref, rng


def _obs(layout, bank, sc, y, ref, up, age, rng):
    """Observations (l, width) float32 with every slot up and fresh but slot 0 of robot 0 in ``(up, age)``."""
    nj = bank.n_joints
    o = np.zeros((bank.n, layout.agent_size), dtype=np.float32)
    own, y_d = obs_offsets(nj)[:2]
    o[:, own : own + nj] = y
    o[:, y_d : y_d + 3 * nj] = ref.ravel()
    base, width = obs_offsets(nj)[4], slot_width(nj)
    for m in range(bank.senders.shape[1]):
        s = base + width * m
        o[:, s : s + nj] = rng.normal(size=(bank.n, nj))
        o[:, s + nj + 1] = 1.0
    o[0, base + nj] = age * sc.control_dt
    o[0, base + nj + 1] = 1.0 if up else 0.0
    return o


def _silenced(senders):
    out = senders.copy()
    out[0, 0] = -1
    return out


def _users(sc, bank, layout, y, dy, ref, o, age, up):
    """Each user's eq. (6) (or its disagreement) for robot 0, with slot 0 as given and with it silenced."""
    nj = bank.n_joints
    H = bank.z2_hist.shape[1]
    out = {}
    for silent in (False, True):
        senders = _silenced(bank.senders) if silent else bank.senders
        y_ref, dy_ref = np.empty_like(y), np.empty_like(y)
        history = np.ones((H, bank.n, nj))
        pd_received(o, bank.K[0], senders, history, 200, y, dy, ref, sc.control_dt, y_ref, dy_ref)
        out.setdefault("pd", []).append(np.concatenate([y_ref[0], dy_ref[0]]))
        b = BankArrays(*bank.bundle)._replace(senders=senders)
        b.rx[0, 0, 0] = o[0, obs_offsets(nj)[4] : obs_offsets(nj)[4] + nj]
        b.rx_age[0, 0, 0], b.rx_up[0, 0, 0] = age, up
        b.rx_up[0, 0, 1:] = True
        b.steps[0] = 200
        control.received_reference(0, y, dy, ref, b, y_ref, dy_ref)
        out.setdefault("reference", []).append(np.concatenate([y_ref[0], dy_ref[0]]))
        Kn = np.ones((bank.n, bank.n))
        out.setdefault("gains observation", []).append(np.array(schedule.received_disagreement(o[0], 0, 0, 0, y[0, 0],
                                                                                               Kn, b)))  # fmt: skip
        guard.received_positions(o, bank.K[0], senders, y, dy, ref, y_ref, dy_ref)
        out.setdefault("guard", []).append(y_ref[0].copy())
    return {name: not np.array_equal(*pair) for name, pair in out.items()}


@pytest.mark.parametrize("up, age", SLOT_STATES)
def test_every_user_counts_a_slot_exactly_when_slot_heard_says_so(up, age):
    sc, bank, layout, y, dy, ref, rng = _setup()
    o = _obs(layout, bank, sc, y, ref, up, age, rng)
    counted = _users(sc, bank, layout, y, dy, ref, o, age, up)
    H = bank.z2_hist.shape[1]
    j = int(bank.senders[0, 0])
    want = slot_heard(j, up, age, H)
    assert counted == {"pd": want, "reference": want, "gains observation": want,
                       "guard": slot_heard(j, up, 0, 1)}  # fmt: skip  # the guard reads no age


def test_slot_heard_is_the_rule():
    H = 101
    assert slot_heard(2, True, 0, H) and slot_heard(2, True, H - 1, H)
    assert not slot_heard(2, True, H, H)
    assert not slot_heard(2, False, 0, H)
    assert not slot_heard(-1, True, 0, H)
