"""The tuner's gains space: it holds every committed gain set, its zero action is the base set, and a
jump between its extreme gains keeps the arms finite and the observer's estimate continuous."""

import json

import numpy as np
import pytest

from agents import adaptive, tuned
from agents.gainset import params_from_gains
from agents.schedule import DEFAULT_GAINS, GAIN_OBS, GainsCore, log_reward
from agents.space import EXTRA_OBS, HISTORY, LOWER, MAX_STEP, UPPER, TunerSpace

PAPER = {"L": 20.0, "kappa": [60.0, 1200.0, 8000.0], "rho": [20.0, 100.0], "K_scale": 1.0}


def committed_sets() -> dict:
    sets = {"paper": PAPER, "tuned": tuned.read_gains(tuned.SUITE_GAINS)}
    sets |= {f"per-scenario/{f.parent.name}": tuned.read_gains(f) for f in tuned.PER_SCENARIO.glob("*/gains.json")}
    sets |= {f"adaptive/{name}": g for name, g in adaptive.read_sets().items()}
    return sets


@pytest.mark.parametrize("name", sorted(committed_sets()))
def test_the_box_holds_every_committed_set_and_reaches_it(name):
    gains = committed_sets()[name]
    space = TunerSpace.from_gains(PAPER)
    a = space.action(gains)
    assert np.all(np.abs(a) < 1.0), (name, a)
    L, rho1, rho2, K = space.gains(a)
    assert abs(np.log(L / gains["L"])) <= 0.5 / 64 + 1e-12  # L on its grid
    np.testing.assert_allclose([rho1, rho2, K], [*gains["rho"], gains["K_scale"]], rtol=1e-9)


def test_the_zero_action_is_the_base_set_and_the_ends_are_the_box():
    quiet = adaptive.read_sets()["quiet"]
    space = TunerSpace.from_gains(quiet)
    np.testing.assert_array_equal(space.gains(np.zeros(4))[[0, 3]], [quiet["L"], quiet["K_scale"]])
    np.testing.assert_allclose(space.gains(np.zeros(4))[1:3], quiet["rho"], rtol=1e-12)
    np.testing.assert_allclose(space.params(-np.ones(4)), LOWER)
    np.testing.assert_allclose(space.params(np.ones(4)), UPPER)
    np.testing.assert_allclose(params_from_gains(quiet), space.base)
    paper = TunerSpace.from_gains(PAPER).gains(np.zeros((3, 4)))
    np.testing.assert_allclose(paper, np.broadcast_to(DEFAULT_GAINS, (3, 4)), rtol=1e-12)


def test_changes_are_rate_limited():
    space = TunerSpace.from_gains(PAPER, max_step=0.5)
    a = np.zeros(4)
    for _ in range(3):
        a = space.limit(a, np.array([1.0, -1.0, 9.0, 0.2]))
    assert a.tolist() == [1.0, -1.0, 1.0, 0.2]


def test_bad_spaces_and_actions_say_what_was_expected():
    with pytest.raises(ValueError, match="inside the box"):
        TunerSpace(base=(100.0, 10.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="max_step"):
        TunerSpace.from_gains(PAPER, max_step=0.0)
    with pytest.raises(ValueError, match="kappa"):
        TunerSpace.from_gains({**PAPER, "kappa": [3.0, 3.0, 1.0]})
    with pytest.raises(ValueError, match="last axis of 4"):
        TunerSpace.from_gains(PAPER).gains(np.zeros(3))
    with pytest.raises(ValueError, match="outside the tuner space"):
        TunerSpace.from_gains(PAPER).action({**PAPER, "L": 1000.0})
    with pytest.raises(ValueError, match="not both"):
        GainsCore("nominal", 1, base=PAPER, space=TunerSpace.from_gains(PAPER))
    with pytest.raises(ValueError, match="unknown reward"):
        GainsCore("nominal", 1, reward="cubic")


def jump_between_the_extremes(max_step: float, check=None) -> GainsCore:
    """Two ``heterogeneous`` envs whose every robot commands the box's upper corner, then its lower
    corner, alternately for 0.2 s each, deciding every 10 ms, for 3 s (or until one diverges)."""
    space = TunerSpace.from_gains(adaptive.read_sets()["quiet"], max_step=max_step)
    core = GainsCore("heterogeneous", 2, decision_dt=0.01, per_robot=True, space=space, duration=3.0)
    for e, seed in enumerate((3, 4)):
        core.reset(e, np.random.default_rng(seed))
    command = np.ones((2, 4, 4))
    for k in range(300):
        if check:
            check(k, core, command)
        core.step(command, np.ones(2, bool))
        command = -command if k % 20 == 19 else command
        if core.world.diverged.any():
            break
    return core


def test_a_jump_between_the_extreme_gains_keeps_arms_finite_and_the_estimate_continuous():
    changes = []

    def check(k, core, command):
        before, L = core.bank.est.copy(), core.bank.L.copy()
        core._apply(np.arange(2), core.space.limit(core.action, command))  # what step() sets, observed alone
        np.testing.assert_array_equal(core.bank.est, before)  # a change of gains keeps the estimate
        changes.append(np.any(core.bank.L != L))
        if k >= 50:  # past the switch-on transient the observer follows the arms through every change
            z1 = core.bank.est[:, 0].reshape(2, 4, 2)
            assert np.max(np.abs(z1 - core.world.x[..., :2])) < 0.05, k

    core = jump_between_the_extremes(MAX_STEP, check)
    assert np.all(np.isfinite(core.world.x)) and not core.world.diverged.any() and core.world.truncated.all()
    assert sum(changes) >= 100


def test_without_the_rate_limit_the_same_jump_diverges():
    assert jump_between_the_extremes(2.0).world.diverged.any()


def test_tuner_observation_has_the_innovation_in_decades_and_its_recent_minimum():
    space = TunerSpace.from_gains(PAPER)
    noisy = GainsCore("noisy", 1, per_robot=True, space=space, duration=1.0)
    quiet = GainsCore("nominal", 1, per_robot=True, space=space, duration=1.0)
    for core in (noisy, quiet):
        core.reset(0, np.random.default_rng(0))
        assert core.robot_observation_space.shape == (GAIN_OBS + EXTRA_OBS,)
        for _ in range(HISTORY + 10):
            core.step(np.zeros((1, 4, 4)), np.ones(1, bool))
    n, q = noisy.robot_observations()[0], quiet.robot_observations()[0]
    assert np.all(n[:, 6:8] > -4.0) and np.all(q[:, 18:20] < -5.0) and np.all(n[:, 18:20] <= n[:, 6:8])


def test_the_log_reward_counts_halving_an_error_alike_at_any_size():
    seconds = np.array([[0.05]])
    big, small = log_reward(-0.05 * np.array([[1e-2]]), seconds), log_reward(-0.05 * np.array([[1e-6]]), seconds)
    halved = log_reward(-0.05 * np.array([[0.25e-2, 0.25e-6]]), seconds)
    np.testing.assert_allclose(halved - np.hstack([big, small]), np.log10(4), atol=1e-5)
    assert log_reward(np.array([[-0.05]]), seconds)[0, 0] == pytest.approx(0.0, abs=1e-9)


def test_a_tuner_space_run_saves_its_space(tmp_path):
    from baselines.train import Args, saved_args

    args = Args(space="tuner", base_gains=str(tuned.SUITE_GAINS), max_step=0.5)
    doc = json.loads(saved_args(args))
    space = TunerSpace.from_json(doc["space"])
    assert doc["base"] is None and space.max_step == 0.5
    np.testing.assert_allclose(space.base, params_from_gains(tuned.read_gains(tuned.SUITE_GAINS)))


def test_the_guard_softens_a_stiff_set_at_the_switch_on_and_lets_it_be_after():
    """ring16 train seed 10007 diverges in the switch-on transient under the unguarded ``adaptive`` quiet set
    (a learned policy's zero action); under the guard the bandwidth starts scaled down, comes back to
    the set's own within 0.5 s, and nothing diverges."""
    quiet = adaptive.read_sets()["quiet"]
    runs = {}
    for guard in (False, True):
        core = GainsCore("ring16", 1, per_robot=True, space=TunerSpace.from_gains(quiet, guard=guard), duration=1.0)
        core.reset(0, np.random.default_rng(10007))
        scales = []
        while not (core.terminated() | core.truncated())[0]:
            core.step(np.zeros((1, 16, 4)), np.ones(1, bool))
            scales.append(None if core.guard is None else core.guard.s[0].copy())
        runs[guard] = (core.world.diverged[0], scales)
    assert runs[False][0] and not runs[True][0]
    scales = np.array(runs[True][1])
    assert scales[0].min() < 0.6 and np.all(scales[10:] == 1.0)
