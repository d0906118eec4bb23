"""The saturation-aware ("prioritized") torque allocation of the reference controller
(``agents.reference.ALLOCATIONS``): off, it is today's controller bit for bit; on, a joint that does not
saturate gets the torque of its own desired acceleration given the clipped one (by hand on the 2-link
arm, as a property of the first step on the 2-link arm and the 3-link chain); batched as per step; a
gains.json's ``"allocation"`` and ``robosync tune --allocation`` carry it, and a bad value is refused."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from agents import gainset, tuned
from agents.reference import (
    ALLOCATIONS,
    PLAIN,
    PRIORITIZED,
    ReferenceController,
    saturation_aware,
    saturation_aware_chain,
)
from baselines.protocol.episodes import check_scenario, run_episode, run_policy
from envs import robosync_v0
from envs.robosync import chain
from envs.robosync.dynamics import mass_matrix
from envs.robosync.suites import SUITES

M2 = (2.0, 0.5, 1.0)  # m11, m12, m22: det = 1.75, W = M^-1 = [[1, -0.5], [-0.5, 2]] / 1.75
LIMIT = 5.0


@pytest.mark.parametrize(
    "v, before, after",
    [
        ((4.0, -1.0), (7.5, 1.0), (7.5, 0.375)),  # joint 0 clipped at 5: tau1 = (1.75 (-1) + 0.5 5) / 2
        ((-1.0, 6.0), (1.0, 5.5), (0.75, 5.5)),  # joint 1 clipped at 5: tau0 = (1.75 (-1) + 0.5 5) / 1
        ((10.0, 10.0), (25.0, 15.0), (25.0, 15.0)),  # both past the limit: nothing to re-solve
        ((1.0, 1.0), (2.5, 1.5), (2.5, 1.5)),  # neither: eq. (14) as it is
    ],
)
def test_the_two_link_allocation_by_hand(v, before, after):
    m11, m12, m22 = M2
    tau = np.array([m11 * v[0] + m12 * v[1], m12 * v[0] + m22 * v[1]])  # eq. (14)
    assert tuple(tau) == before
    saturation_aware(tau, np.array(v), m11, m12, m22, LIMIT)
    assert tuple(tau) == after
    W = np.linalg.inv([[m11, m12], [m12, m22]])
    ddq = W @ np.clip(tau, -LIMIT, LIMIT)
    for k in range(2):
        if abs(before[k]) <= LIMIT and abs(before[1 - k]) > LIMIT:  # the free joint gets its own acceleration
            assert ddq[k] == pytest.approx(v[k], rel=1e-12)


def test_the_chain_form_is_the_closed_form_on_two_links():
    m11, m12, m22 = M2
    M = np.array([[m11, m12], [m12, m22]])
    for v in ((4.0, -1.0), (-1.0, 6.0), (10.0, 10.0), (1.0, 1.0)):
        v = np.array(v)
        closed, general = M @ v, M @ v
        saturation_aware(closed, v, m11, m12, m22, LIMIT)
        saturation_aware_chain(M.copy(), general, v, LIMIT)
        np.testing.assert_allclose(general, closed, rtol=1e-13)


def _nominal_M(scenario, y) -> np.ndarray:
    """``M_nominal(y)`` (2, 2) or (n, n) of one robot, from the models' own code."""
    nominal = scenario.nominal
    if isinstance(nominal, chain.ChainParams):
        return chain.mass_matrix(y[None], nominal.table()[None])[0]
    m11, m12, m22 = mass_matrix(y[1], nominal.row())
    return np.array([[m11, m12], [m12, m22]])


@pytest.mark.parametrize("suite, name", [("v0", "nominal"), ("v1", "nominal3")])
def test_on_the_first_step_a_free_joint_gets_its_own_acceleration(suite, name):
    """Fresh observers (z2^ = eta^ = 0): eq. (15)'s ``v`` is the plain torque's ``M^-1 tau``. With the
    prioritized allocation a clipped joint keeps its command, the free ones are re-solved so that under
    the clipped torque their nominal accelerations are ``v``, a robot with none (or all) clipped keeps
    eq. (14)'s torque bit for bit, and the observer is fed ``M^-1`` of the torque the plant receives."""
    sc = SUITES[suite].scenario(name, torque_limit=3.0, t_on=0.0)
    rng = np.random.default_rng(0)
    cases = set()
    for _ in range(40):
        y = rng.normal(0.0, 0.05, (sc.n_robots, sc.n_joints))
        ddy_d = rng.normal(0.0, 4.0, sc.n_joints) * rng.choice([0.2, 1.0, 8.0], sc.n_joints)  # each joint may lead
        ref = np.vstack([np.zeros(sc.n_joints), np.zeros(sc.n_joints), ddy_d])
        plain = ReferenceController(sc).torque(y, ref)
        ctl = ReferenceController(sc, allocation=PRIORITIZED)
        got = ctl.torque(y, ref)
        for i in range(sc.n_robots):
            M = _nominal_M(sc, y[i])
            v = np.linalg.solve(M, plain[i])
            C = np.abs(plain[i]) > sc.torque_limit
            cases.add(tuple(C))
            assert np.array_equal(got[i, C], plain[i, C])
            if C.all() or not C.any():
                assert np.array_equal(got[i], plain[i])
            elif np.all(np.abs(got[i, ~C]) <= sc.torque_limit):
                ddq = np.linalg.solve(M, np.clip(got[i], -sc.torque_limit, sc.torque_limit))
                np.testing.assert_allclose(ddq[~C], v[~C], rtol=1e-9, atol=1e-9)
            u = ctl.bank.u[0, sc.n_joints * i : sc.n_joints * (i + 1)]
            np.testing.assert_allclose(u, np.linalg.solve(M, np.clip(got[i], -3.0, 3.0)), rtol=1e-9, atol=1e-12)
    mixed = [c for c in cases if any(c) and not all(c)]
    assert mixed and (False,) * sc.n_joints in cases  # the property was tested where it says something


def test_off_it_is_todays_controller_and_without_saturation_it_changes_nothing():
    sc = SUITES["v0"].scenario("saturated", duration=2.0)
    env = robosync_v0.parallel_env(sc)
    from baselines.protocol.rollout import rollout

    default, plain = ReferenceController(sc), ReferenceController(sc, allocation=PLAIN)
    assert np.array_equal(rollout(env, default, 3).q, rollout(env, plain, 3).q)
    wide = sc.with_overrides(torque_limit=1e6)  # never clips: the allocation has nothing to do
    env = robosync_v0.parallel_env(wide)
    q = [rollout(env, ReferenceController(wide, allocation=a), 3).q for a in ALLOCATIONS]
    assert np.array_equal(q[0], q[1])


def _records(allocation: str, seeds, overrides):
    gains = tuned.read_gains(tuned.SUITE_GAINS)
    factory = functools.partial(tuned.controller, gains=gains, allocation=allocation)
    factory.batched = True
    sc = check_scenario("nominal", overrides)
    batched = run_policy("t", factory, "nominal", sc, seeds, overrides)
    alone = [run_episode("t", factory, "nominal", sc, s, overrides) for s in seeds]
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    return strip(batched), strip(alone)


def test_batched_runs_the_allocation_as_per_step():
    overrides = {"duration": 1.6, "torque_limit": 4.0}  # the switch-on transient saturates
    batched, alone = _records(PRIORITIZED, [1000, 7], overrides)
    assert batched == alone
    plain, _ = _records(PLAIN, [1000, 7], overrides)
    assert all(p["J"] != r["J"] for p, r in zip(plain, batched))  # the allocation acted on every episode


def test_a_bad_allocation_is_refused_naming_the_valid_ones(tmp_path):
    sc = SUITES["v0"].scenario("nominal")
    with pytest.raises(ValueError, match="allocation must be one of 'plain', 'prioritized', got 'greedy'"):
        ReferenceController(sc, allocation="greedy")
    path = tmp_path / "gains.json"
    gains = tuned.read_gains(tuned.SUITE_GAINS)
    path.write_text(json.dumps({"gains": gains, "allocation": "greedy"}))
    with pytest.raises(ValueError, match="'allocation' must be one of 'plain', 'prioritized'.*got 'greedy'"):
        tuned.read_set(path)


def test_a_gains_file_carries_its_allocation_and_its_version_changes_with_it(tmp_path, monkeypatch):
    gains = tuned.read_gains(tuned.SUITE_GAINS)
    path = tmp_path / "gains.json"
    monkeypatch.setenv(tuned.GAINS_ENV_VAR, str(path))
    env = robosync_v0.parallel_env("nominal", duration=1.5)
    versions = {}
    for key, doc in (("absent", {}), ("plain", {"allocation": PLAIN}), ("prioritized", {"allocation": PRIORITIZED})):
        path.write_text(json.dumps({"gains": gains, **doc}))
        assert tuned.read_set(path) == (gainset.FIXED_GAINS, gains, doc.get("allocation", PLAIN))
        assert tuned.from_file(env).bank.allocation == doc.get("allocation", PLAIN)
        versions[key] = tuned.from_file.version()
    assert versions["absent"] == versions["plain"] == tuned.gains_version(gains)  # committed records stay valid
    assert versions["prioritized"] != versions["plain"]
    guarded = tuned.set_version(tuned.GUARDED, gains)
    assert guarded == tuned.set_version(tuned.GUARDED, gains, PLAIN) not in versions.values()
    path.write_text(json.dumps({"gains": gains, "controller": tuned.GUARDED, "allocation": PRIORITIZED}))
    assert tuned.read_set(path) == (tuned.GUARDED, gains, PRIORITIZED)
    policy = tuned.from_file(env)
    assert policy.allocation == policy.scheduler.bank.allocation == PRIORITIZED  # the guard, then the allocation
    assert tuned.from_file.version() not in {guarded, *versions.values()}


def test_tune_writes_the_allocation_it_searched_with(tmp_path, capsys):
    pytest.importorskip("optuna")
    from baselines import tune
    from baselines.cli import main

    tiny = ["--scenarios", "nominal", "--seeds", "10000", "--transients", "1", "--duration", "1.5", "--confirm", "0",
            "--tail", "1", "--trials", "2"]  # fmt: skip
    assert main(["tune", *tiny, "--allocation", PRIORITIZED, "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "gains.json").read_text())
    assert doc["allocation"] == PRIORITIZED and tuned.read_set(tmp_path / "gains.json").allocation == PRIORITIZED
    parser = __import__("argparse").ArgumentParser()
    tune.add_parser(parser)
    (cfg,) = tune.configs(parser.parse_args(["--allocation", PRIORITIZED]))
    (old,) = tune.configs(parser.parse_args([]))
    assert cfg.identity()["allocation"] == PRIORITIZED and "allocation" not in old.identity()  # old studies resume
    assert main(["tune", *tiny, "--guarded", "--allocation", PRIORITIZED, "--out", str(tmp_path / "g")]) == 0
    assert tuned.read_set(tmp_path / "g" / "gains.json")[::2] == (tuned.GUARDED, PRIORITIZED)


def test_adaptive_runs_its_sets_prioritized_and_the_binding_dev_episode_costs_less():
    """``adaptive`` (``agents.adaptive.ALLOCATION``) allocates prioritized, per step and batched; one set under
    the guard (``guarded``, what ``tune --guarded`` tunes and ``tuned-per-scenario`` runs) stays plain. On
    ``saturated`` dev seed 1, where the torque limit binds, the rule's own sets cost less prioritized."""
    from agents import adaptive

    env = robosync_v0.parallel_env("saturated", duration=1.5)
    sets = adaptive.read_sets()
    assert adaptive.ALLOCATION == PRIORITIZED
    assert adaptive.make(env).scheduler.bank.allocation == PRIORITIZED
    assert adaptive.make(env).batched(2).bank.allocation == PRIORITIZED
    assert adaptive.guarded(env, sets["quiet"]).scheduler.bank.allocation == PLAIN
    sc = check_scenario("saturated", {})
    plain = functools.partial(adaptive.AdaptiveController, sets=sets)
    rows = {name: run_episode(name, f, "saturated", sc, 1, {})
            for name, f in (("adaptive", adaptive.make), ("plain", lambda e: plain(adaptive.scenario_of(e))))}  # fmt: skip
    assert rows["adaptive"]["J"] < 0.9 * rows["plain"]["J"], rows
