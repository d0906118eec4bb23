"""Suite v2: v1's scenarios on real sensors and actuators, and three over a lossy network."""

import numpy as np
import pytest

from agents.reference import ReferenceController
from baselines.protocol.episodes import check_scenario, run_policy
from baselines.protocol.policies import load_policy
from baselines.protocol.rollout import batched_rollouts
from envs import robosync_v0
from envs.robosync.scenario import FIELDBUS, JOINT_ENCODER, Scenario, real_hardware
from envs.robosync.suites import SUITES

V2 = SUITES["v2"]
NETWORKED = ("latency16", "bursty", "switching16")


def test_v2_is_v1_on_real_hardware_plus_three_networked_scenarios():
    assert V2.names == (*SUITES["v1"].names, *NETWORKED)
    for name in V2.names:
        sc = V2.scenario(name)
        assert sc.encoder_resolution is not None and sc.encoder_resolution <= JOINT_ENCODER
        assert sc.sensor_delay_steps >= 1
        assert sc.actuator is not None and not sc.actuator.ideal and sc.actuator.bandwidth is not None
        assert sc.network is not None
    for name in SUITES["v1"].names:  # the harsher of v1's own and the real hardware's
        v1, v2 = SUITES["v1"].scenario(name), V2.scenario(name)
        assert v2.sensor_delay_steps == max(v1.sensor_delay_steps, 1)
        assert v2.network == FIELDBUS and v2.robots == v1.robots and v2.perturbations == v1.perturbations
    assert V2.scenario("delayed").sensor_delay_steps == 2 and V2.scenario("noisy").encoder_resolution == 2**14
    assert all(V2.scenario(n).network.latency_steps > 0 for n in NETWORKED)


def test_real_hardware_keeps_a_network_and_actuator_it_is_given():
    sc = Scenario.preset("latency16")
    assert real_hardware(sc) == sc


def _reference_J(scenario, seeds):
    records = run_policy("reference", load_policy("reference"), scenario.name, scenario, seeds, {})
    assert not any(r["diverged"] for r in records)
    return np.mean([r["J"] for r in records])


@pytest.mark.slow
def test_the_network_changes_the_reference_by_more_than_ten_percent():
    """On latency16 the reference's J differs from the same scenario on the fieldbus by >= 10 %."""
    sc = check_scenario("latency16", {"duration": 4.0}, V2)
    networked, fieldbus = _reference_J(sc, [0, 1]), _reference_J(sc.with_overrides(network=FIELDBUS), [0, 1])
    assert abs(networked / fieldbus - 1) >= 0.1, (networked, fieldbus)


def test_reference_through_the_networked_pettingzoo_env_is_its_batched_form():
    """The reference acting through the PettingZoo env on a v2 scenario (network, actuator noise, encoder)
    is its batched form (the compiled closed loop of the leaderboard), bit for bit."""
    sc = check_scenario("bursty", {"duration": 1.5}, V2)
    env = robosync_v0.parallel_env(sc)
    obs, _ = env.reset(seed=4)
    ctl = ReferenceController.from_env(env)
    q = []
    for _ in range(sc.n_steps):
        obs, *_ = env.step(ctl.act(obs))
        q.append(env.unwrapped.task.world.x[0, :, :2].copy())
    (batched,) = batched_rollouts(sc, ctl.batched(1), [4])
    np.testing.assert_array_equal(np.array(q), batched.q)
