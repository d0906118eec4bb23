"""The robots' network (envs.robosync.network): what a receiver holds, when, and how batched runs agree."""

import numpy as np
import pytest

from agents.reference import ReferenceController
from envs import robosync_v0
from envs.robosync.layout import ObsLayout
from envs.robosync.network import Network
from envs.robosync.scenario import Scenario
from envs.robosync.world import World

DT = 1e-3


def _scenario(network, name="nominal", **kw):
    return Scenario.preset(name).with_overrides(network=network, duration=kw.pop("duration", 0.3), **kw)


def _run(scenario, n_envs=1, seed=0, steps=None, record=None):
    """Step a world under zero torque; ``record(world, step)`` after reset and each step."""
    w = World(scenario, n_envs)
    for e in range(n_envs):
        w.reset_env(e, np.random.default_rng(seed + e))
    if record:
        record(w, 0)
    for k in range(steps or scenario.n_steps):
        w.step(np.zeros((n_envs, scenario.n_robots, scenario.n_joints)))
        if record:
            record(w, k + 1)
    return w


def _slots(w, e=0):
    return w.obs[e][:, w.layout.slots].reshape(w.n, w.layout.degree, -1)


def test_latency_delivers_the_measurement_of_d_steps_before():
    d = 7
    sc = _scenario(Network(latency_steps=d), sensor_noise=1e-3)  # noise: every step's measurement differs
    measured, received, ages = [], [], []

    def record(w, k):
        measured.append(w.measured[0].copy())
        s = _slots(w)
        received.append(s[:, :, :2].copy())
        ages.append(s[:, :, 2].copy())

    w = _run(sc, record=record)
    senders = w.senders
    for k in range(len(measured)):
        sent = max(k - d, 0)
        for i in range(w.n):
            for m, j in enumerate(senders[i]):
                np.testing.assert_array_equal(received[k][i, m], measured[sent][j].astype(np.float32))
                assert ages[k][i, m] == np.float32(k * DT if k < d else d * DT)


def test_a_lost_packet_keeps_the_last_value_and_its_age_grows():
    sc = _scenario(Network(loss=1.0), sensor_noise=1e-3)
    first = {}

    def record(w, k):
        s = _slots(w)
        if k == 0:
            first["q"] = s[:, :, :2].copy()
        np.testing.assert_array_equal(s[:, :, :2], first["q"])
        np.testing.assert_array_equal(s[:, :, 2], np.float32(k * DT))
        assert (s[:, :, 3] == 1.0).all()  # lost, not failed: the link is up

    _run(sc, record=record)


def test_a_failed_link_is_seen_as_such():
    # a failure rate of 1e9/s fails every link at the first step; a recovery rate of 1e-9/s never recovers it
    sc = _scenario(Network(failure_rate=1e9, recovery_rate=1e-9))

    def record(w, k):
        up = _slots(w)[:, :, 3]
        assert (up == (1.0 if k == 0 else 0.0)).all()
        if k:
            assert (_slots(w)[:, :, 2] == np.float32(k * DT)).all()  # nothing arrives over a failed link

    _run(sc, steps=20, record=record)


def test_both_directions_of_a_link_fail_together():
    sc = _scenario(Network(failure_rate=20.0, recovery_rate=50.0), name="ring16", duration=1.0)
    ups = []
    w = _run(sc, record=lambda w, k: ups.append(_slots(w)[:, :, 3].copy()))
    up = np.array(ups)  # (T, l, D)
    assert 0.1 < 1 - up.mean() < 0.6  # links do fail and recover
    for i in range(w.n):
        for m, j in enumerate(w.senders[i]):
            back = list(w.senders[j]).index(i)
            np.testing.assert_array_equal(up[:, i, m], up[:, j, back])


def test_gilbert_elliott_loss_rate_matches_its_stationary_value():
    net = Network(loss=0.01, burst_enter=0.02, burst_exit=0.2, burst_loss=0.8)
    sc = _scenario(net, name="ring16", duration=4.0)
    fresh = []
    w = _run(sc, record=lambda w, k: fresh.append(_slots(w)[:, :, 2] == 0.0) if k else None)
    bad = net.burst_enter / (net.burst_enter + net.burst_exit)
    expected = bad * net.burst_loss + (1 - bad) * net.loss
    lost = 1 - np.mean(fresh)
    assert abs(lost - expected) < 0.1 * expected, (lost, expected)
    assert w.n_envs == 1


def test_jitter_keeps_the_newest_packet_sent():
    sc = _scenario(Network(latency_steps=2, jitter_steps=6), name="ring16", duration=0.5)
    ages = []
    _run(sc, record=lambda w, k: ages.append(np.rint(_slots(w)[:, :, 2] / DT)))
    sent = np.arange(len(ages))[:, None, None] - np.array(ages)  # the send step of the packet held
    assert (np.diff(sent, axis=0) >= 0).all()  # never replaced by an older packet
    assert np.array(ages)[10:].min() >= 2 and np.array(ages)[10:].max() <= 8
    assert len(np.unique(np.array(ages)[10:])) > 3  # jitter does vary


LOSSY = Network(latency_steps=3, jitter_steps=4, loss=0.05, burst_enter=0.01, burst_exit=0.1, failure_rate=2.0,
                recovery_rate=10.0)  # fmt: skip


def test_batched_equals_single_bitwise():
    sc = _scenario(LOSSY, name="ring16", duration=0.4, sensor_noise=1e-4, encoder_resolution=2**14)
    batched = _run(sc, n_envs=3, seed=11)
    for e in range(3):
        single = _run(sc, n_envs=1, seed=11 + e)
        np.testing.assert_array_equal(batched.obs[e], single.obs[0])
        np.testing.assert_array_equal(batched.state[e], single.state[0])


def test_reset_reproduces_the_network():
    sc = _scenario(LOSSY, name="ring16", duration=0.2)
    a, b = _run(sc, seed=5), _run(sc, seed=5)
    np.testing.assert_array_equal(a.obs, b.obs)
    assert not np.array_equal(a.obs, _run(sc, seed=6).obs)


def test_layout_of_a_networked_observation():
    sc = _scenario(Network(), name="ring16")
    env = robosync_v0.parallel_env(sc)
    obs, _ = env.reset(seed=0)
    layout = ObsLayout(16, degree=2)
    assert env.observation_space("robot_0").shape == (layout.agent_size,) == (8 + 2 * 4,)
    assert obs["robot_0"].shape == (16,)
    assert sc.senders[0].tolist() == [1, 15]
    np.testing.assert_array_equal(obs["robot_0"][layout.slot(1)][:2], obs["robot_15"][layout.own_q])
    with pytest.raises(ValueError, match="neighbour slots"):
        layout.other_q(1)


def test_a_star_graph_pads_to_the_largest_degree():
    sc = Scenario.preset("nominal").with_overrides(network=Network(hears="star"))
    assert sc.senders.tolist() == [[1, 2, 3], [0, -1, -1], [0, -1, -1], [0, -1, -1]]
    w = _run(sc.with_overrides(duration=0.01))
    assert (_slots(w)[1, 1:] == 0.0).all()  # padded slots: zeros, link "down"


def test_reference_on_a_perfect_network_is_the_reference_without_one():
    base = Scenario.preset("ring16").with_overrides(duration=0.5)
    runs = []
    for sc in (base, base.with_overrides(network=Network())):
        env = robosync_v0.parallel_env(sc)
        obs, _ = env.reset(seed=3)
        ctl = ReferenceController.from_env(env)
        for _ in range(sc.n_steps):
            obs, *_ = env.step(ctl.act(obs))
        runs.append(env.unwrapped.task.world.state[0].copy())
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"latency_steps": -1}, "latency_steps must be an int >= 0"),
        ({"jitter_steps": 1.5}, "jitter_steps must be an int"),
        ({"loss": 1.5}, r"loss must be a probability in \[0, 1\]"),
        ({"burst_enter": 0.1, "burst_exit": 0.0}, "a burst that never ends"),
        ({"failure_rate": -1.0}, "failure_rate must be a finite rate"),
        ({"failure_rate": 1.0, "recovery_rate": 0.0}, "never recover"),
        ({"timeout_steps": 0}, "timeout_steps must be an int >= 1"),
        ({"hears": "grid"}, "names no graph"),
        ({"hears": ((0, 2), (1, 0))}, "0/1 matrix"),
        ({"hears": ((1, 1), (1, 0))}, "zero diagonal"),
    ],
)
def test_bad_networks_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Network(**kwargs)


def test_a_hears_matrix_of_another_size_is_refused():
    with pytest.raises(ValueError, match="Network.hears is 2x2, the scenario has 4 robots"):
        Scenario.preset("nominal").with_overrides(network=Network(hears=((0, 1), (1, 0))))
    with pytest.raises(TypeError, match="Scenario.network must be a Network"):
        Scenario.preset("nominal").with_overrides(network="ring")
