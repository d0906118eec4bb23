"""The gains observation's network columns (agents.schedule.NetworkView, ``robosync train --network-obs``): a
perfect network or none reads (0, 0, 1); a latent, a lossy or a failed link reads the ages and the fraction
heard it should; the evaluated policy builds them as the training env does; ``--suite v2`` trains on v2."""

from types import SimpleNamespace

import numpy as np
import pytest

from agents.gainset import read_gains
from agents.schedule import NETWORK_OBS, GainsCore, NetworkView, gain_obs_size
from agents.space import TunerSpace, extra_obs
from baselines.train.config import Args, all_names, check
from envs import robosync_v0
from envs.robosync.layout import ObsLayout
from envs.robosync.network import Network
from envs.robosync.scenario import Scenario
from envs.robosync.suites import SUITES
from tests.test_history import _Recorder  # a gains model that records its inputs, acting the zero action

QUIET = read_gains("agents/artifacts/adaptive/quiet/gains.json")


def _network_columns(core):
    return core.robot_observations()[..., -NETWORK_OBS:]


def _decisions(scenario, n, **kw):
    """The network columns of a gains env at reset and after each of ``n`` zero-action decisions."""
    core = GainsCore(scenario, 1, per_robot=True, network_obs=True, **kw)
    core.reset(0, np.random.default_rng(0))
    seen = [_network_columns(core)[0].copy()]
    for _ in range(n):
        core.step(np.zeros((1, core.n_robots, 4)), np.ones(1, dtype=bool))
        seen.append(_network_columns(core)[0].copy())
    return core, np.array(seen)


@pytest.mark.parametrize("suite, name", [("v0", "nominal"), ("v0", "ring16"), ("v2", "nominal"), ("v2", "ring16")])
def test_no_network_or_a_perfect_one_reads_the_constant(suite, name):
    core, seen = _decisions(SUITES[suite].scenario(name).with_overrides(duration=0.3), 4)
    assert core.obs.shape[2] == gain_obs_size(2) + NETWORK_OBS
    assert np.all(seen == np.array([0.0, 0.0, 1.0], np.float32)), seen


def _latent(network, **kw):
    return Scenario.preset("nominal").with_overrides(network=network, duration=kw.pop("duration", 0.4), **kw)


def test_a_latent_link_reads_its_latency_as_every_neighbour_s_age():
    """20 steps of latency: until the first packet the receiver holds the reset measurement (its age grows
    from 0); from step 20 on every packet is 20 ms old when it is read."""
    _, seen = _decisions(_latent(Network(latency_steps=20)), 3)
    assert np.all(seen[0] == np.array([0.0, 0.0, 1.0], np.float32))
    for after in seen[1:]:  # one decision = 50 control steps
        np.testing.assert_array_equal(after, np.broadcast_to(np.float32([0.02, 0.02, 1.0]), after.shape))


def test_lost_packets_age_until_the_timeout_then_are_not_heard():
    """Every packet lost: the ages grow by 50 ms a decision; past the timeout (100 steps) the controller no
    longer hears a neighbour, and the age is read capped at the timeout + 1 step."""
    _, seen = _decisions(_latent(Network(loss=1.0, timeout_steps=100)), 3)
    np.testing.assert_allclose(seen[1], np.broadcast_to([0.05, 0.05, 1.0], seen[1].shape), rtol=1e-6)
    np.testing.assert_allclose(seen[2], np.broadcast_to([0.1, 0.1, 1.0], seen[2].shape), rtol=1e-6)  # 100 < 101
    np.testing.assert_allclose(seen[3], np.broadcast_to([0.101, 0.101, 0.0], seen[3].shape), rtol=1e-6)


def test_the_view_on_constructed_slots_leaves_the_padding_out():
    """A chain of three robots (the middle one hears two, the ends one, padded): a failed link is not heard,
    a message past the timeout is capped and not heard, the padding's slot (garbage in it) counts for nothing."""
    senders = np.array([[1, -1], [0, 2], [1, -1]])
    view = NetworkView(SimpleNamespace(n_robots=3, nominal=SimpleNamespace(n_links=2), senders=senders,
                                       control_dt=1e-3, network=Network(timeout_steps=100)))  # fmt: skip
    layout = ObsLayout(3, degree=2)
    obs = np.zeros((1, 3, layout.agent_size), np.float32)
    slot = layout.slot
    obs[0, 0, slot(0)] = [0.1, 0.2, 0.003, 0.0]  # link down
    obs[0, 0, slot(1)] = [9.0, 9.0, 9.0, 1.0]  # padding
    obs[0, 1, slot(0)] = [0.1, 0.2, 0.005, 1.0]
    obs[0, 1, slot(1)] = [0.1, 0.2, 0.5, 1.0]  # 500 steps old: past the timeout
    obs[0, 2, slot(0)] = [0.1, 0.2, 0.0, 1.0]
    got = view(obs)[0]
    np.testing.assert_allclose(got[0], [0.003, 0.003, 0.0], rtol=1e-6)
    np.testing.assert_allclose(got[1], [(0.005 + 0.101) / 2, 0.101, 0.5], rtol=1e-6)
    np.testing.assert_allclose(got[2], [0.0, 0.0, 1.0])
    alone = NetworkView(SimpleNamespace(n_robots=2, nominal=SimpleNamespace(n_links=2), senders=np.full((2, 1), -1),
                                        control_dt=1e-3, network=Network()))  # fmt: skip
    assert alone(np.zeros((1, 2, ObsLayout(2, degree=1).agent_size), np.float32)).tolist() == [[[0.0, 0.0, 1.0]] * 2]


def test_the_evaluated_policy_sees_the_training_env_s_network_columns():
    """On a lossy, latent, failing network the policy (through the blind view, as the leaderboard builds it)
    is given at every decision exactly the observation the training env gives its slots, ages included."""
    from agents.learned import GainScheduledPolicy
    from baselines.protocol.policies import env_for

    net = Network(latency_steps=5, jitter_steps=3, loss=0.2, burst_enter=0.05, burst_exit=0.2, burst_loss=0.9,
                  failure_rate=5.0, recovery_rate=5.0, timeout_steps=30)  # fmt: skip
    sc = _latent(net, duration=0.6)
    space = TunerSpace.from_gains(QUIET, guard=True)
    width = gain_obs_size(2) + extra_obs(2) + NETWORK_OBS
    core = GainsCore(sc, 1, per_robot=True, space=space, network_obs=True)
    core.reset(0, np.random.default_rng(3))
    env = robosync_v0.parallel_env(sc)
    model = _Recorder(width)

    def make(env):
        return GainScheduledPolicy(env, model, space=space, network_obs=True)

    policy = make(env_for(make, env))
    obs, _ = env.reset(seed=3)
    policy.reset(seed=3)
    seen = [core.robot_observations()[0]]
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
        if policy.steps % policy.steps_per_decision == 0 and env.agents:
            core.step(np.zeros((1, 4, 4)), np.ones(1, dtype=bool))
            seen.append(core.robot_observations()[0])
    assert len(model.inputs) == len(seen) == 12
    for given, trained in zip(model.inputs, seen):
        np.testing.assert_array_equal(given, trained)
    ages = np.array(seen)[:, :, -NETWORK_OBS:]
    assert ages[:, :, 1].max() > 0.005 and ages[:, :, 2].min() < 1.0  # the network did something
    with pytest.raises(ValueError, match="this gains model"):
        GainScheduledPolicy(env, _Recorder(width), space=space)  # a model with the ages, a policy without


def test_suite_v2_trains_on_its_own_scenarios():
    """``--suite v2``: ``all`` is v2's twelve scenarios of 2-joint arms (the networked three among them), the dev
    ones too; v1 (the default) keeps v0's eight; the torque mode and RLlib refuse v2 and the ages."""
    v2 = check(Args(suite="v2", mode="gains", space="tuner"))
    assert v2["train"] == v2["eval"] == all_names("v2") == [n for n in SUITES["v2"].names if n not in
                                                            ("nominal3", "ring3link")]  # fmt: skip
    assert check(Args(suite="v2", scenarios="nominal3"))["eval"] == ["nominal3", "ring3link"]
    assert check(Args())["train"] == list(SUITES["v0"].names)
    for bad, match in (({"suite": "v3"}, "unknown --suite"), ({"suite": "v2", "mode": "torque"}, "--suite v2 trains"),
                       ({"network_obs": True, "mode": "torque"}, "--network-obs is a gains-mode")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            check(Args(**bad))


def test_a_v2_training_env_is_v2_s_scenario():
    from baselines.train.sb3 import make_vec_env

    venv = make_vec_env(Args(suite="v2", scenarios="bursty", num_envs=1, space="tuner", network_obs=True,
                             base_gains="agents/artifacts/adaptive/quiet/gains.json"), ["bursty"])  # fmt: skip
    core = venv.parts[0].core
    assert core.scenario.network == SUITES["v2"].scenario("bursty").network and core.scenario.network.loss > 0
    assert venv.observation_space.shape == (gain_obs_size(2) + extra_obs(2) + NETWORK_OBS,)


def _random_model(width: int, seed: int = 0):
    """A small tanh MLP of random weights (``agents.actor.MLPActor``): actions that move every gain."""
    from agents.actor import MLPActor

    rng = np.random.default_rng(seed)
    return MLPActor([rng.normal(0, 0.3, (16, width)), rng.normal(0, 0.3, (4, 16))], [np.zeros(16), np.zeros(4)])


@pytest.mark.parametrize("scenario, history", [("bursty", 1), ("switching16", 2), ("noisy", 1)])
def test_a_gains_policy_runs_batched_with_the_per_step_records(scenario, history):
    """``GainScheduledPolicy.batched``: every seed of a scenario as one world gives each seed's per-step
    records, bit for bit (tuner space, guard, rate limit, the network's ages and a frame stack)."""
    from agents.learned import GainScheduledPolicy
    from baselines.protocol.episodes import run_episode, run_policy

    space = TunerSpace.from_gains(QUIET, guard=True)
    sc = SUITES["v2"].scenario(scenario).with_overrides(duration=1.6)
    model = _random_model((gain_obs_size(2) + extra_obs(2) + NETWORK_OBS) * history)

    def make(env):
        return GainScheduledPolicy(env, model, space=space, history=history, network_obs=True)

    make.batched = True
    seeds = [0, 1, 2]
    together = run_policy("net", make, scenario, sc, seeds, {})
    make.batched = False
    alone = [run_episode("net", make, scenario, sc, s, {}) for s in seeds]
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in together] == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in alone]  # fmt: skip
    assert len({r["J"] for r in together}) == 3


@pytest.mark.parametrize("model, scenario", [("ppo-gains", "latency16"), ("ppo-gains-3link", "ring3link"),
                                             ("ppo-gains-v2", "bursty"), ("ppo-gains-v2-3link", "ring3link")])
def test_the_committed_gains_models_run_batched_with_the_per_step_records(model, scenario):
    pytest.importorskip("stable_baselines3")
    from agents.learned import ARTIFACTS, load
    from baselines.protocol.episodes import run_episode, run_policy

    factory = load(ARTIFACTS / model)
    assert factory.batched
    sc = SUITES["v2"].scenario(scenario).with_overrides(duration=1.3)
    together = run_policy(model, factory, scenario, sc, [5000, 5001], {})
    alone = [run_episode(model, factory, scenario, sc, s, {}) for s in (5000, 5001)]
    for a, b in zip(together, alone):
        assert {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}
