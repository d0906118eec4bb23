"""The PettingZoo environment: the official checkers on every preset, the registry, rendering,
determinism, pickling, and the documented contract of the environments (observation layout,
reset options, rewards, infos, episode end, torque gating, saturation, perturbations, bad input,
divergence)."""

from __future__ import annotations

import collections
import gc
import pickle
import warnings
import weakref

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test, seed_test

from envs import robosync_v0
from envs.robosync.episode import Perturbation
from envs.robosync.parallel import ROW_KINDS, RowStacker, stack_actions, stack_in_order
from envs.robosync.render import PALETTE, TARGET
from envs.robosync.scenario import PRESETS

INFO_KEYS = {"t", "tracking_error", "sync_error", "applied_torque", "saturated", "controller_on", "diverged"}


def random_actions(env, rng, scale=None):
    scale = env.scenario.torque_limit if scale is None else scale
    return {a: rng.uniform(-scale, scale, 2) for a in env.agents}


def paper_reference(t):
    """The paper's trajectory ``y_d(t) = (0.2 + 0.5 sin(0.5 t), 0.4 cos(0.7 t))`` and its derivatives, (3, 2)."""
    return np.array([
        [0.2 + 0.5 * np.sin(0.5 * t), 0.4 * np.cos(0.7 * t)],
        [0.25 * np.cos(0.5 * t), -0.28 * np.sin(0.7 * t)],
        [-0.125 * np.sin(0.5 * t), -0.196 * np.cos(0.7 * t)],
    ])  # fmt: skip


# --- the ecosystem's checkers --------------------------------------------------------------------


@pytest.mark.parametrize("name", list(PRESETS))
def test_parallel_api_and_seed_tests(name, short, only_expected_warnings):
    with only_expected_warnings():
        parallel_api_test(robosync_v0.parallel_env(name, **short(name)), num_cycles=100)
        parallel_seed_test(lambda: robosync_v0.parallel_env(name, **short(name)), num_cycles=100)


@pytest.mark.parametrize("name", ["paper", "noisy"])
def test_aec_api_and_seed_tests(name, short, only_expected_warnings):
    with only_expected_warnings():
        api_test(robosync_v0.env(name, **short(name, 0.02)), num_cycles=30)
        seed_test(lambda: robosync_v0.env(name, **short(name, 0.02)), num_cycles=30)


def test_render_test(short, only_expected_warnings):
    with only_expected_warnings():
        render_test(lambda render_mode=None: robosync_v0.env("nominal", render_mode=render_mode, **short("nominal")))


def test_pettingzoo_registry():
    par = pettingzoo.make("parallel", "robosync/RoboSync-v0", scenario="nominal", duration=0.01)
    aec = pettingzoo.make("aec", "robosync/RoboSync-v0", scenario="nominal", duration=0.01)
    assert isinstance(par, robosync_v0.raw_env) and isinstance(aec, pettingzoo.AECEnv)
    assert par.metadata["name"] == "robosync_v0" and par.scenario.name == "nominal"
    par.reset(seed=0)
    aec.reset(seed=0)
    assert par.agents == aec.agents == [f"robot_{i}" for i in range(4)]
    assert isinstance(robosync_v0.parallel_env(), pettingzoo.ParallelEnv)  # default: the paper preset
    assert robosync_v0.parallel_env().scenario.name == "paper"


def test_spaces(short):
    env = robosync_v0.parallel_env("saturated", **short("saturated"))
    for agent in env.possible_agents:
        act, obs = env.action_space(agent), env.observation_space(agent)
        assert act.shape == (2,) and act.dtype == np.float32 and np.all(act.high == 5.0) and np.all(act.low == -5.0)
        assert obs.shape == (2 * 4 + 6,) and obs.dtype == np.float32
        assert env.action_space(agent) is act and env.observation_space(agent) is obs
    with pytest.raises(ValueError, match="robot_4"):
        env.action_space("robot_4")


def test_env_is_garbage_collected():
    env = robosync_v0.parallel_env("nominal", duration=0.01)
    env.observation_space("robot_0")
    env.action_space("robot_0")
    ref = weakref.ref(env)
    del env
    gc.collect()
    assert ref() is None


# --- rendering -----------------------------------------------------------------------------------


def test_rgb_array_shows_every_arm_and_the_target(short):
    env = robosync_v0.parallel_env("paper", render_mode="rgb_array", **short("paper"))
    q0 = np.array([[-1.2, 0.3], [0.0, 0.8], [1.2, -0.6], [2.5, 0.2]])
    env.reset(seed=0, options={"q0": q0, "dq0": np.zeros((4, 2))})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 50
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert tuple(TARGET) in colours and all(tuple(PALETTE[i]) in colours for i in range(4))
    assert np.count_nonzero(np.any(frame != 255, axis=-1)) > 500
    env.reset(seed=0, options={"q0": -q0, "dq0": np.zeros((4, 2))})
    assert np.count_nonzero(np.any(env.render() != frame, axis=-1)) > 500
    env.reset(seed=0, options={"q0": q0, "dq0": np.full((4, 2), 5.0)})
    for _ in range(20):
        env.step({a: np.zeros(2) for a in env.agents})
    assert np.count_nonzero(np.any(env.render() != frame, axis=-1)) > 100


def test_render_without_mode_warns_and_returns_none():
    env = robosync_v0.parallel_env("nominal", duration=0.01)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        robosync_v0.parallel_env("nominal", render_mode="ansi")


# --- determinism and pickling --------------------------------------------------------------------


def run(env, seed, n_steps, action_seed=0, options=None):
    out = [env.reset(seed=seed, options=options)]
    rng = np.random.default_rng(action_seed)
    for _ in range(n_steps):
        out.append(env.step(random_actions(env, rng, 3.0)) + (env.state(),))
    return out


@pytest.mark.parametrize("name", ["paper", "noisy", "disturbance"])
def test_seeded_runs_are_bitwise_identical(name, short, assert_identical):
    a = robosync_v0.parallel_env(name, **short(name))
    b = robosync_v0.parallel_env(name, **short(name))
    assert_identical(run(a, 7, 40), run(b, 7, 40))
    assert_identical(run(a, 7, 5), run(a, 7, 5))  # re-seeding the same env starts over
    a.reset(seed=7)
    b.reset(seed=7)
    assert_identical(a.reset(), b.reset())  # an unseeded reset continues the seeded stream
    other = run(b, 8, 1)[0][0]["robot_0"]
    assert not np.array_equal(run(a, 7, 1)[0][0]["robot_0"], other)


def test_sensor_noise_is_seeded_and_random(short):
    q0 = np.full((4, 2), 0.5 * 2 * np.pi / 2**14)  # half an encoder count: noise decides the rounding
    env = robosync_v0.parallel_env("noisy", **short("noisy"))
    obs = [env.reset(seed=s, options={"q0": q0, "dq0": 0 * q0})[0]["robot_0"][:2] for s in (1, 1, 2, 3, 4, 5)]
    np.testing.assert_array_equal(obs[0], obs[1])
    assert len({tuple(o) for o in obs[1:]}) > 1  # the same true state, measured differently


def test_pickle_mid_episode(short, assert_identical):
    env = robosync_v0.parallel_env("noisy", **short("noisy"))
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step(random_actions(env, rng))
    clone = pickle.loads(pickle.dumps(env))
    assert_identical(clone.state(), env.state())
    for _ in range(15):
        actions = random_actions(env, rng)
        assert_identical(env.step(actions), clone.step(actions))
    assert_identical(clone.state(), env.state())


# --- observation, state, reset options -----------------------------------------------------------


def test_observation_layout_against_state_and_trajectory(short):
    env = robosync_v0.parallel_env("paper", **short("paper"))
    obs, infos = env.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(12):
        state, t = env.state(), infos["robot_0"]["t"]
        assert state.dtype == np.float64 and state.shape == (4, 4)
        for i, agent in enumerate(env.agents):
            o = obs[agent]
            assert o.dtype == np.float32 and o.shape == (14,)
            np.testing.assert_array_equal(o[:2], state[i, :2].astype(np.float32))
            np.testing.assert_allclose(o[2:8], paper_reference(t).ravel(), rtol=1e-6, atol=1e-7)
            others = [state[(i + k) % 4, :2] for k in range(1, 4)]
            np.testing.assert_array_equal(o[8:], np.concatenate(others).astype(np.float32))
        obs, _, _, _, infos = env.step(random_actions(env, rng))


def test_cyclic_order_with_sixteen_robots(short):
    env = robosync_v0.parallel_env("ring16", **short("ring16"))
    obs, _ = env.reset(seed=2)
    q = env.state()[:, :2].astype(np.float32)
    for i in (0, 5, 15):
        o = obs[f"robot_{i}"]
        assert o.shape == (2 * 16 + 6,)
        np.testing.assert_array_equal(o[:2], q[i])
        for k in range(1, 16):
            np.testing.assert_array_equal(o[6 + 2 * k : 8 + 2 * k], q[(i + k) % 16])


def test_noisy_measurement_is_close_to_but_not_the_state(short):
    env = robosync_v0.parallel_env("noisy", **short("noisy"))
    obs, _ = env.reset(seed=0)
    measured = np.array([obs[a][:2] for a in env.agents])
    assert np.all(np.abs(measured - env.state()[:, :2]) < 1e-3) and not np.allclose(measured, env.state()[:, :2])


def test_full_state_appends_true_velocities_in_cyclic_order(short):
    env = robosync_v0.parallel_env("heterogeneous", observe="full_state", **short("heterogeneous"))
    assert env.observation_space("robot_0").shape == (4 * 4 + 6,)
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(random_actions(env, np.random.default_rng(0)))
    state = env.state()
    for i, agent in enumerate(env.agents):
        dq = np.concatenate([state[(i + k) % 4, 2:] for k in range(4)])
        np.testing.assert_array_equal(obs[agent][14:], dq.astype(np.float32))
    with pytest.raises(ValueError, match="observe mode 'velocity'.*position, full_state"):
        robosync_v0.parallel_env("nominal", observe="velocity")


def test_reset_options_set_the_state(short):
    env = robosync_v0.parallel_env("heterogeneous", **short("heterogeneous"))
    rng = np.random.default_rng(0)
    q0, dq0 = rng.uniform(-2, 2, (4, 2)), rng.uniform(-2, 2, (4, 2))
    obs, _ = env.reset(seed=0, options={"q0": q0, "dq0": dq0})
    np.testing.assert_array_equal(env.state(), np.concatenate([q0, dq0], axis=1))
    np.testing.assert_array_equal(obs["robot_3"][:2], q0[3].astype(np.float32))
    env.reset(seed=0)
    drawn = env.state()
    env.reset(seed=0, options={"q0": q0})  # dq0 still drawn from the seed
    np.testing.assert_array_equal(env.state(), np.concatenate([q0, drawn[:, 2:]], axis=1))
    for bad in ({"q0": np.zeros((3, 2))}, {"dq0": np.full((4, 2), np.nan)}):
        with pytest.raises(ValueError, match=rf"{next(iter(bad))}.*\(4, 2\)"):
            env.reset(seed=0, options=bad)


def test_api_test_prints_no_warn_and_a_typo_in_a_reset_option_warns(capfd):
    """PettingZoo's API test passes ``options={"options": 1}`` to check reset's signature: not ours, so
    ignored without a word (a WARN there read as a failure); a near miss of ``q0``/``dq0`` still warns."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(robosync_v0.parallel_env("nominal", duration=0.02), num_cycles=5)
        env = robosync_v0.parallel_env("nominal", duration=0.02)
        env.reset(seed=0, options={"reset_mask": None, "mine": 1})  # keys of other layers: silent
    assert [str(w.message) for w in caught if "WARN" in str(w.message)] == []
    assert "WARN" not in capfd.readouterr().err
    for typo, meant in (("q_0", "q0"), ("Q0", "q0"), ("dq", "dq0")):
        with pytest.warns(UserWarning, match=rf"ignoring reset option '{typo}': did you mean '{meant}'"):
            env.reset(seed=0, options={typo: np.zeros((4, 2))})


# --- rewards, infos, episode end -----------------------------------------------------------------


@pytest.mark.parametrize(("w_sync", "w_u"), [(1.0, 0.01), (3.0, 0.5)])
def test_rewards_zero_before_t_on_then_spec_formula(w_sync, w_u):
    env = robosync_v0.parallel_env("paper", duration=0.03, t_on=0.01, w_sync=w_sync, w_u=w_u)
    _, infos = env.reset(seed=4)
    assert all(info.keys() == INFO_KEYS for info in infos.values())
    K, dt, limit = env.scenario.coupling_array, 1e-3, 25.0
    rng = np.random.default_rng(2)
    for k in range(30):
        actions = random_actions(env, rng, 10.0)
        _, rewards, _, _, infos = env.step(actions)
        q, y_d = env.state()[:, :2], paper_reference(infos["robot_0"]["t"])[0]
        for i, agent in enumerate(env.possible_agents):
            info = infos[agent]
            assert info.keys() == INFO_KEYS and info["t"] == pytest.approx((k + 1) * dt)
            assert info["controller_on"] == (k >= 10) and info["diverged"] is False and info["saturated"] is False
            track2 = np.sum((q[i] - y_d) ** 2)
            sync2 = np.sum(K[i] * np.sum((q[i] - q) ** 2, axis=1)) / K[i].sum()
            assert info["tracking_error"] == pytest.approx(np.sqrt(track2), rel=1e-9)
            assert info["sync_error"] == pytest.approx(np.sqrt(sync2), rel=1e-9)
            if k < 10:
                assert rewards[agent] == 0.0
                np.testing.assert_array_equal(info["applied_torque"], 0.0)
            else:
                np.testing.assert_array_equal(info["applied_torque"], actions[agent])
                expected = -dt * (track2 + w_sync * sync2 + w_u * np.sum((actions[agent] / limit) ** 2))
                assert rewards[agent] == pytest.approx(expected, rel=1e-9) and rewards[agent] < 0


def test_torque_is_zero_before_t_on_whatever_the_action(assert_identical):
    pushed = robosync_v0.parallel_env("paper", duration=0.03, t_on=0.01)
    idle = robosync_v0.parallel_env("paper", duration=0.03, t_on=0.01)
    pushed.reset(seed=0)
    idle.reset(seed=0)
    for k in range(12):
        _, _, _, _, infos = pushed.step({a: np.array([25.0, -25.0]) for a in pushed.agents})
        idle.step({a: np.zeros(2) for a in idle.agents})
        if k < 10:
            assert_identical(pushed.state(), idle.state())
            assert not any(info["controller_on"] for info in infos.values())
    assert not np.array_equal(pushed.state(), idle.state())


@pytest.mark.parametrize("control_dt", [1e-3, 2e-3])
def test_truncation_at_duration(control_dt):
    env = robosync_v0.parallel_env("nominal", duration=0.05, control_dt=control_dt)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, terminations, truncations, infos = env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
        assert not any(terminations.values())
        assert all(truncations.values()) == (steps == round(0.05 / control_dt))
        assert not any(truncations.values()) or all(truncations.values())
    assert steps == round(0.05 / control_dt) and infos["robot_0"]["t"] == pytest.approx(0.05)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    assert len(env.agents) == 4


def test_saturation_is_clipped_and_reported(assert_identical):
    env = robosync_v0.parallel_env("nominal", duration=0.02, torque_limit=5.0)
    twin = robosync_v0.parallel_env("nominal", duration=0.02, torque_limit=5.0)
    env.reset(seed=1)
    twin.reset(seed=1)
    commands = {"robot_0": [7.0, -1.0], "robot_1": [-60.0, 80.0], "robot_2": [4.9, -5.0], "robot_3": [0.0, 0.0]}
    clipped = {a: np.clip(c, -5.0, 5.0) for a, c in commands.items()}
    _, _, terminations, _, infos = env.step({a: np.array(c) for a, c in commands.items()})
    twin.step(clipped)
    assert not any(terminations.values())
    assert [infos[a]["saturated"] for a in env.agents] == [True, True, False, False]
    for a in env.agents:
        np.testing.assert_array_equal(infos[a]["applied_torque"], clipped[a])
    assert_identical(env.state(), twin.state())


def test_perturbation_adds_to_the_joint_torque(assert_identical):
    kick = Perturbation("step", start=0.0, stop=0.01, amplitude=(1.0, -2.0), robots=(1,))
    perturbed = robosync_v0.parallel_env("nominal", duration=0.02, perturbations=(kick,))
    pushed = robosync_v0.parallel_env("nominal", duration=0.02)
    free = robosync_v0.parallel_env("nominal", duration=0.02)
    for env in (perturbed, pushed, free):
        env.reset(seed=2)
    zero = {a: np.zeros(2) for a in free.agents}
    for _ in range(10):
        _, _, _, _, infos = perturbed.step(zero)
        pushed.step(dict(zero, robot_1=np.array([1.0, -2.0])))
        free.step(zero)
        np.testing.assert_array_equal(infos["robot_1"]["applied_torque"], 0.0)  # external, not applied
    assert_identical(perturbed.state(), pushed.state())
    assert not np.array_equal(perturbed.state()[1], free.state()[1])
    np.testing.assert_array_equal(np.delete(perturbed.state(), 1, 0), np.delete(free.state(), 1, 0))


# --- bad input -----------------------------------------------------------------------------------

BAD_ACTIONS = {
    "nan": ("robot_2", lambda acts: dict(acts, robot_2=np.array([np.nan, 0.0]))),
    "inf": ("robot_1", lambda acts: dict(acts, robot_1=np.array([0.0, -np.inf]))),
    "too long": ("robot_3", lambda acts: dict(acts, robot_3=np.zeros(3))),
    "matrix": ("robot_0", lambda acts: dict(acts, robot_0=np.zeros((1, 2)))),
    "scalar": ("robot_2", lambda acts: dict(acts, robot_2=1.0)),
    "text": ("robot_1", lambda acts: dict(acts, robot_1=np.array(["1.0", "x"]))),
    "none": ("robot_0", lambda acts: dict(acts, robot_0=None)),
    "nan beside a huge value": ("robot_2", lambda acts: dict(acts, robot_2=np.array([1e308, np.nan]))),
    "long beside short": ("robot_1", lambda acts: dict(acts, robot_1=np.zeros(3), robot_2=np.zeros(1))),  # 4 numbers
    "missing": ("robot_3", lambda acts: {a: v for a, v in acts.items() if a != "robot_3"}),
    "unknown": ("robot_9", lambda acts: dict(acts, robot_9=np.zeros(2))),
}


@pytest.mark.parametrize("case", list(BAD_ACTIONS))
def test_bad_action_raises_and_changes_nothing(case, short, assert_identical):
    agent, corrupt = BAD_ACTIONS[case]
    env = robosync_v0.parallel_env("noisy", **short("noisy"))
    twin = robosync_v0.parallel_env("noisy", **short("noisy"))
    rng = np.random.default_rng(0)
    for e in (env, twin):
        e.reset(seed=9)
    for _ in range(3):
        actions = random_actions(env, rng)
        env.step(actions)
        twin.step(actions)
    before = env.state()
    good = random_actions(env, rng)
    with pytest.raises(ValueError, match=rf"{agent}.*\(2,\)|\(2,\).*{agent}"):
        env.step(corrupt(good))
    assert_identical(env.state(), before)
    assert env.agents == twin.agents
    assert_identical(env.step(good), twin.step(good))


def test_stack_actions_accepts_every_valid_form_alike():
    agents = ["robot_0", "robot_1"]
    want = np.array([[1e308, 1e308], [-2.5, 3.0]])  # finite, though their sum is not
    forms = [
        {"robot_0": want[0], "robot_1": want[1].astype(np.float32)},
        {"robot_1": [-2.5, 3.0], "robot_0": (1e308, 1e308)},
        {"robot_0": want[0].copy(), "robot_1": np.array([-2.5, 3.0], dtype=np.float16)},
    ]
    for actions in forms:
        got = stack_actions(actions, agents, (2,))
        assert got.dtype == np.float64 and got.tobytes() == want.tobytes()


def test_stack_in_order_is_stack_actions_on_the_usual_actions_and_declines_the_rest():
    """The step's fast path stacks what ``stack_actions`` would (float32 kept), and hands everything else back."""
    agents = ["robot_0", "robot_1"]
    rows = np.array([[3e4, -1.5], [-2.5, 3.0]])
    usual = [
        dict(zip(agents, rows)),
        dict(zip(agents, rows.astype(np.float32))),
        {"robot_0": [3e4, -1.5], "robot_1": (-2.5, 3.0)},
        {"robot_0": np.array([np.nan, 0.0]), "robot_1": rows[1]},  # finiteness is the kernel's check
    ]
    for actions in usual:
        got = stack_in_order(actions, agents, (2, 2))
        want = stack_actions(actions, agents, (2,), check_finite=False, keep_float32=True)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
    declined = [
        {"robot_1": rows[1], "robot_0": rows[0]},  # another order
        dict(zip(agents, rows.astype(np.float16))),  # another dtype: stack_actions casts it
        dict(zip(agents, rows.astype(np.int64))),
        {"robot_0": rows[0], "robot_1": np.zeros(3)},
        {"robot_0": rows[0], "robot_1": np.zeros((1, 2))},
        {"robot_0": rows[0], "robot_1": None},
        {"robot_0": rows[0], "robot_1": np.array(["1.0", "x"])},
        {"robot_0": rows[0]},
        collections.OrderedDict(zip(agents, rows)),
        rows,
    ]
    for actions in declined:
        assert stack_in_order(actions, agents, (2, 2)) is None


def test_row_stacker_is_stack_in_order_and_compiles_a_copy_for_each_kind_of_float_rows():
    """The step's stacking (``RowStacker``) gives what ``stack_in_order`` gives, dtype and bits, learning a compiled
    copy for each kind of 1-D float rows it meets (float64, float32, read-only, strided) and handing the rest to
    ``stack_in_order``; rows of the wrong lengths, even of the right total, are declined (``stack_actions`` names
    them); past ``ROW_KINDS`` kinds it learns nothing more and stays right."""
    agents = ["robot_0", "robot_1"]
    rows = np.array([[3e4, -1.5], [-2.5, 3.0]])
    frozen, wide = rows.copy(), np.zeros((2, 4))
    frozen.flags.writeable = False
    wide[:, ::2] = rows
    usual = [dict(zip(agents, rows)), dict(zip(agents, rows.astype(np.float32))), dict(zip(agents, frozen)),
             dict(zip(agents, wide[:, ::2])), {"robot_0": np.array([np.nan, 0.0]), "robot_1": rows[1]},
             {"robot_0": rows[0], "robot_1": rows[1].astype(np.float32)}, {"robot_0": [3e4, -1.5], "robot_1": (-2.5, 3.0)}]  # fmt: skip
    declined = [{"robot_0": np.zeros(3), "robot_1": np.zeros(1)}, {"robot_0": rows[0], "robot_1": np.zeros(3)},
                {"robot_0": rows[0], "robot_1": np.zeros((1, 2))}, {"robot_0": rows[0], "robot_1": None},
                {"robot_0": rows[0], "robot_1": np.array(["1.0", "x"])}, dict(zip(agents, rows.astype(np.float16))),
                {"robot_1": rows[1], "robot_0": rows[0]}, {"robot_0": rows[0]}, collections.OrderedDict(zip(agents, rows)),
                rows]  # fmt: skip
    stacker = RowStacker(agents, (2, 2))
    for _ in range(2):  # learned, then looked up
        for actions in usual:
            got, want = stacker(actions), stack_in_order(actions, agents, (2, 2))
            assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
        for actions in declined:
            assert stacker(actions) is None
    copies = [found for found in stacker._copies.values() if found is not None]
    assert sorted((out.dtype.name, out.shape) for _, out in copies) == [("float32", (2, 2))] + [("float64", (2, 2))] * 3
    full = RowStacker(agents, (2, 2))
    for dtype in (np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64, np.bool_):
        assert full(dict(zip(agents, rows.astype(dtype)))) is None
    assert len(full._copies) == ROW_KINDS
    got = full(dict(zip(agents, rows.astype(np.float32))))
    assert got.dtype == np.float32 and got.tobytes() == rows.astype(np.float32).tobytes()
    assert len(full._copies) == ROW_KINDS


def test_float32_actions_step_as_their_exact_float64_values(assert_identical):
    """Float32 actions (as policies give them) reach the world's step as float32, which casts them exactly:
    the episode is bitwise the one of the same values in float64, and of a strided float64 command (which
    takes numba's own dispatch instead of the step compiled for the command's dtype)."""
    envs = [robosync_v0.parallel_env("saturated", duration=0.1, t_on=0.02) for _ in range(3)]
    for env in envs:
        env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(60):  # through the switch-on, past the 5 N m limit
        a32 = {a: rng.uniform(-8, 8, 2).astype(np.float32) for a in envs[0].agents}
        a64 = {a: v.astype(np.float64) for a, v in a32.items()}
        assert_identical(envs[0].step(a32), envs[1].step(a64))
        wide = np.zeros((4, 4))
        wide[:, ::2] = list(a64.values())
        assert envs[2].task.step(wide[:, ::2])  # not C-contiguous
    assert_identical(envs[2].state(), envs[0].state())
    assert envs[0].state()[:, 2:].any()
    compiled = [set(env.task.world._step_one_compiled) for env in envs]
    assert compiled == [{np.dtype(np.float32)}, {np.dtype(np.float64)}, set()]


def test_the_one_env_step_writes_the_arrays_the_world_holds_now():
    """The one-env step takes the world's arrays held by reference (``state.Held``), made again whenever the
    world replaces an array (``World._bundle``, as a longer episode's random levels do): a step after the
    replacement advances the new array and leaves the old one as it was."""
    env = robosync_v0.parallel_env("nominal", duration=0.05)
    env.reset(seed=0)
    world, torque = env.task.world, np.ones((4, 2), np.float32)
    assert world.step_one(torque)
    old = world.state
    world.state = old.copy()
    world._bundle()
    kept = old.copy()
    assert world.step_one(torque)
    assert old.tobytes() == kept.tobytes()
    assert not np.array_equal(world.state[0, :, :4], kept[0, :, :4])


def test_non_dict_action_raises():
    env = robosync_v0.parallel_env("nominal", duration=0.01)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"dict.*\(2,\)"):
        env.step(np.zeros((4, 2)))


@pytest.mark.parametrize(
    ("overrides", "options", "command"),
    [
        ({}, {"dq0": np.full((4, 2), 500.0)}, 0.0),  # faster than the divergence bound
        ({}, {"dq0": np.full((4, 2), 1e150)}, 0.0),  # the state overflows to non-finite
        ({"torque_limit": 1e9}, None, 1e9),  # a huge torque
    ],
)
def test_divergence_terminates_every_agent(overrides, options, command):
    env = robosync_v0.parallel_env("nominal", duration=0.05, **overrides)
    env.reset(seed=0, options=options)
    for _ in range(50):
        _, _, terminations, truncations, infos = env.step({a: np.full(2, command) for a in env.agents})
        if not env.agents:
            break
    assert env.agents == []
    assert all(terminations.values()) and len(terminations) == 4
    assert not any(truncations.values())
    assert all(info["diverged"] for info in infos.values())
    assert np.all(np.isfinite(env.state()))
