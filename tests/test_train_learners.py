"""``robosync train --algo recurrent-ppo`` (an LSTM torque policy, evaluated through agents.recurrent) and
``--privileged-critic`` (PPO's critic reads the true state, the actor the blind features): their checks (and those
of the RLlib backend's LSTM and ``--centralized-critic``, whose runs tests/test_rllib.py makes), the
asymmetric policy on constructed inputs, and tiny runs whose folders load as leaderboard policies."""

import json

import numpy as np
import pytest

from baselines.cli import main
from baselines.train import Args, check


def test_the_learners_options_are_checked_before_anything_is_built(tmp_path, capsys):
    out = tmp_path / "run"
    refused = [
        (["--algo", "recurrent-ppo"], "--algo recurrent-ppo trains --mode torque with --backend sb3"),  # gains mode
        (["--algo", "recurrent-ppo", "--mode", "residual"], "got --mode residual --backend sb3"),
        (["--algo", "recurrent-ppo", "--mode", "torque", "--lstm-hidden", "0"], "--lstm-hidden must be >= 1"),
        (["--algo", "recurrent-ppo", "--mode", "torque", "--teacher", "pd"], "--teacher clones a torque policy"),
        (["--privileged-critic"], "--privileged-critic trains --mode torque --algo ppo with --backend sb3"),
        (["--privileged-critic", "--mode", "torque", "--algo", "sac"], "got --mode torque --algo sac --backend sb3"),
        (["--privileged-critic", "--mode", "torque", "--algo", "recurrent-ppo"], "--algo recurrent-ppo --backend"),
        (["--privileged-critic", "--mode", "torque", "--init-from", str(tmp_path)], "give no --init-from"),
        (["--centralized-critic"], "--centralized-critic trains --backend rllib --algo ppo"),  # sb3
        (["--centralized-critic", "--backend", "rllib", "--algo", "recurrent-ppo"], "not yet with RLlib's LSTM"),
        (["--backend", "rllib", "--algo", "sac"], "--backend rllib trains --mode gains --algo ppo or recurrent-ppo"),
        (["--backend", "rllib", "--algo", "recurrent-ppo", "--max-seq-len", "0"], "--max-seq-len must be >= 1"),
    ]
    for extra, message in refused:
        assert main(["train", *extra, "--out", str(out)]) == 2, extra
        assert message in capsys.readouterr().err, extra
    assert not out.exists()
    for good in (Args(mode="torque", algo="recurrent-ppo", history=2), Args(mode="torque", privileged_critic=True),
                 Args(mode="torque", privileged_critic=True, teacher="pd"), Args(backend="rllib", algo="recurrent-ppo"),
                 Args(backend="rllib", centralized_critic=True)):  # fmt: skip
        check(good)  # the combinations that train pass


def _privileged_model(tmp_path, scenario="disturbance"):
    """An untrained privileged-critic PPO on 2 envs of ``scenario``, behind a normalization that has seen a few
    steps, and the last (raw) observations."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines.train.sb3 import build_model, make_vec_env

    args = Args(mode="torque", scenarios=scenario, num_envs=2, duration=1.2, reward_start=0.1, batch_size=256,
                privileged_critic=True)
    venv = VecNormalize(make_vec_env(args, [scenario]), gamma=args.gamma)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(600):  # past the switch-on and into the disturbance: the true state is not the initial one
        venv.step(rng.uniform(-0.3, 0.3, (venv.num_envs, 2)).astype(np.float32))
    return build_model(args, venv, tmp_path), venv, venv.get_original_obs()


def test_the_privileged_columns_are_the_true_state_and_only_the_critic_reads_them(tmp_path):
    import torch

    model, venv, raw = _privileged_model(tmp_path)
    world = venv.venv.parts[0].core.world
    blind = model.policy.blind
    assert blind == 16 and raw.shape == (8, blind + 6)  # feature set 2 of 2-joint arms, then q, dq, tau_ext
    truth = np.concatenate([world.x, world.perturbation], axis=-1).reshape(8, 6).astype(np.float32)
    np.testing.assert_array_equal(raw[:, blind:], truth)
    assert np.abs(truth[:, 4:]).max() > 0  # the disturbance acts: the torque columns are not all zero

    def act_and_value(obs):
        x = torch.as_tensor(venv.normalize_obs(obs))
        with torch.no_grad():
            return model.policy.get_distribution(x).mode().numpy(), model.policy.predict_values(x).numpy()

    action, value = act_and_value(raw)
    other = raw.copy()
    other[:, blind:] += np.random.default_rng(1).normal(0.0, 3.0, other[:, blind:].shape).astype(np.float32)
    other_action, other_value = act_and_value(other)
    np.testing.assert_array_equal(other_action, action)  # the actor never reads the true state
    assert np.abs(other_value - value).min() > 1e-4  # the critic does, for every slot
    seen = raw.copy()
    seen[:, 0] += 1.0  # a blind column: the actor reads it
    assert np.abs(act_and_value(seen)[0] - action).min() > 1e-6


def test_the_exported_actor_is_an_ordinary_blind_ppo_model_acting_as_the_privileged_one(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    from agents.learned import Actor, Normalizer
    from baselines.train.sb3 import save

    model, venv, raw = _privileged_model(tmp_path)
    blind = model.policy.blind
    save(model, venv, tmp_path / "run", Args(mode="torque", scenarios="disturbance", privileged_critic=True))
    exported = PPO.load(tmp_path / "run" / "model.zip", device="cpu")
    assert type(exported.policy) is ActorCriticPolicy and exported.observation_space.shape == (blind,)
    whole = PPO.load(tmp_path / "run" / "privileged" / "model.zip", device="cpu")  # the critic kept beside it
    assert whole.policy.blind == blind and whole.observation_space.shape == (blind + 6,)
    normalize = Normalizer(tmp_path / "run" / "vecnormalize.pkl")
    np.testing.assert_array_equal(normalize.rms.mean, venv.obs_rms.mean[:blind])  # the blind columns' statistics
    np.testing.assert_array_equal(normalize.rms.var, venv.obs_rms.var[:blind])
    want, _ = model.predict(venv.normalize_obs(raw), deterministic=True)
    got, _ = Actor(exported).predict(normalize(raw[:, :blind]))
    np.testing.assert_allclose(np.clip(got, -1, 1), want, atol=1e-6)
    assert np.abs(want).max() > 1e-3  # actions that are not all zero are compared


TINY = ["--mode", "torque", "--scenarios", "nominal", "--num-envs", "4", "--total-timesteps", "512", "--n-steps",
        "16", "--batch-size", "128", "--net-arch", "16", "--duration", "0.5", "--reward-start", "0.1",
        "--eval-every", "0", "--eval-seeds", "0", "--eval-scenarios", "nominal", "--save-every", "100000"]  # fmt: skip


def _tiny_run(out, *extra):
    pytest.importorskip("stable_baselines3")
    assert main(["train", *TINY, "--out", str(out), *extra]) == 0
    for name in ("args.json", "metadata.json", "model.zip", "vecnormalize.pkl", "eval.csv", "curve.png",
                 "best/model.zip"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    assert len((out / "eval.csv").read_text().splitlines()) == 2  # the header and the final dev score
    return out


def _blind_records(run, seeds=(0, 1)):
    """The leaderboard's records of the run's policy on a short ``nominal`` (its blind view; batched and per step)."""
    from agents.learned import load
    from baselines.protocol.episodes import check_scenario, run_episode, run_policy

    factory = load(run)
    sc = check_scenario("nominal", {"duration": 1.2})
    batched = run_policy("learned", factory, "nominal", sc, list(seeds), {})
    alone = [run_episode("learned", factory, "nominal", sc, s, {}) for s in seeds]
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in batched], [
        {k: v for k, v in r.items() if k != "wall_s"} for r in alone]  # fmt: skip


@pytest.mark.slow
def test_a_privileged_critic_run_saves_a_blind_torque_policy(tmp_path):
    from stable_baselines3 import PPO

    out = _tiny_run(tmp_path / "run", "--privileged-critic")
    assert (out / "privileged" / "model.zip").is_file() and (out / "best" / "privileged" / "model.zip").is_file()
    assert PPO.load(out / "model.zip", device="cpu").observation_space.shape == (16,)
    batched, alone = _blind_records(out)
    assert batched == alone and all(r["error"] is None and np.isfinite(r["J"]) for r in batched)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["args"]["privileged_critic"] is True and meta["timesteps"] >= 512


def _as_trained_recurrent(run, scenario: str, duration: float):
    """The run's RecurrentPPO (torch) and one env of ``scenario`` as the training env builds its features, behind
    the saved normalization, frozen; actions in N m."""
    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines.sb3 import robot_vec_env

    features = json.loads((run / "args.json").read_text())["torque_features"]
    venv = robot_vec_env("RoboSync-v0", 1, seed=1, torque_features=features, normalize_actions=False,
                         scenario=scenario, duration=duration)  # fmt: skip
    venv = VecNormalize.load(str(run / "vecnormalize.pkl"), venv)
    venv.training = False
    return RecurrentPPO.load(run / "model.zip", device="cpu"), venv


@pytest.mark.slow
def test_a_recurrent_run_s_evaluated_policy_is_the_model_s_predict_over_episodes(tmp_path):
    """Two episodes back to back: every step the evaluated policy's torque (agents.recurrent's float64 LSTM) is
    RecurrentPPO's deterministic predict on the training env's features times the torque limit, within 1e-5 of
    the limit, its hidden state zeroed at each episode's start (episode_start, as SB3 passes it)."""
    from agents.learned import load
    from envs import robosync_v0

    out = _tiny_run(tmp_path / "run", "--algo", "recurrent-ppo", "--lstm-hidden", "8")
    assert json.loads((out / "args.json").read_text())["algo"] == "recurrent-ppo"
    env = robosync_v0.parallel_env("nominal", duration=0.3)
    policy = load(out)(env)
    model, venv = _as_trained_recurrent(out, "nominal", 0.3)
    limit, worst, moved = env.scenario.torque_limit, 0.0, 0.0
    for seed in (1, 2):
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        venv.seed(seed)
        features, state, start = venv.reset(), None, np.ones(venv.num_envs, dtype=bool)
        first = None
        while env.agents:
            action, state = model.predict(features, state=state, episode_start=start, deterministic=True)
            tau = np.stack(list(policy.act(obs).values()))
            worst = max(worst, float(np.abs(tau / limit - action).max()))
            first = action if first is None else first
            moved = max(moved, float(np.abs(action - first).max()))
            obs, *_ = env.step(dict(zip(env.agents, tau)))
            features, _, dones, _ = venv.step(tau)
            start = dones
        assert dones.all()  # the training env's episode ended at the same step
    assert worst < 1e-5, worst
    assert moved > 1e-4  # the compared actions change over the episode
    batched, alone = _blind_records(out)  # the batched form keeps one hidden state per robot of every env
    assert batched == alone and all(r["error"] is None for r in batched)
