"""The recurrent actor's portable float64 forward pass (agents.recurrent) against torch's, step by step."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agents.actor import load_actor, save_actor  # noqa: E402
from agents.recurrent import RecurrentActor  # noqa: E402


def _torch_actor(cell: str, n_in=7, hidden=16, head=(32,), n_out=2, seed=0):
    torch.manual_seed(seed)
    rnn = {"gru": torch.nn.GRU, "lstm": torch.nn.LSTM}[cell](n_in, hidden, batch_first=True)
    widths = [hidden, *head, n_out]
    linear = [torch.nn.Linear(a, b) for a, b in zip(widths, widths[1:])]
    return rnn, linear


def _torch_forward(rnn, linear, xs):
    """torch's float32 actions (steps, rows, n_out) of the sequences ``xs`` (steps, rows, n_in)."""
    with torch.no_grad():
        out, _ = rnn(torch.as_tensor(xs).transpose(0, 1))  # (rows, steps, H)
        h = out
        for k, layer in enumerate(linear):
            h = layer(h)
            if k < len(linear) - 1:
                h = torch.tanh(h)
    return h.transpose(0, 1).numpy()


@pytest.mark.parametrize("cell", ["gru", "lstm"])
def test_portable_forward_equals_torch_over_an_episode(cell):
    rnn, linear = _torch_actor(cell)
    xs = np.random.default_rng(1).normal(0.0, 2.0, (200, 3, 7)).astype(np.float32)
    want = _torch_forward(rnn, linear, xs)
    actor = RecurrentActor.from_torch(rnn, linear)
    got = np.stack([actor.predict(x)[0] for x in xs])
    assert np.abs(got - want).max() < 1e-5
    assert np.abs(want[-1]).max() > 1e-2  # the check compares actions that are not all near zero
    # the state matters: the last step from a zero state is another action
    fresh = RecurrentActor.from_torch(rnn, linear).predict(xs[-1])[0]
    assert np.abs(fresh - got[-1]).max() > 1e-3


def test_episode_start_and_reset_zero_the_state():
    rnn, linear = _torch_actor("gru")
    actor = RecurrentActor.from_torch(rnn, linear)
    xs = np.random.default_rng(2).normal(size=(5, 2, 7)).astype(np.float32)
    first = actor.predict(xs[0])[0]
    for x in xs[1:]:
        actor.predict(x)
    again, _ = actor.predict(xs[0], episode_start=np.array([True, False]))
    assert np.array_equal(again[0], first[0]) and not np.array_equal(again[1], first[1])
    actor.reset()
    assert np.array_equal(actor.predict(xs[0])[0], first)
    # an explicit state is used and returned, not the kept one
    _, state = actor.predict(xs[1], state=actor.initial_state(2))
    assert np.array_equal(actor.predict(xs[0], state=actor.initial_state(2))[0], first)
    assert state[0].shape == (2, 16)


@pytest.mark.parametrize("cell", ["gru", "lstm"])
def test_actor_npz_round_trip_is_exact(tmp_path, cell):
    rnn, linear = _torch_actor(cell, seed=3)
    actor = RecurrentActor.from_torch(rnn, linear)
    save_actor(tmp_path / "actor.npz", actor, np.zeros(7), np.ones(7))
    loaded, normalizer = load_actor(tmp_path / "actor.npz")
    assert isinstance(loaded, RecurrentActor) and loaded.cell == cell
    xs = np.random.default_rng(4).normal(size=(20, 1, 7)).astype(np.float32)
    assert all(np.array_equal(actor.predict(x)[0], loaded.predict(x)[0]) for x in xs)


def test_refuses_what_it_cannot_run():
    with pytest.raises(ValueError, match="one-layer"):
        RecurrentActor.from_torch(torch.nn.GRU(3, 4, num_layers=2), [torch.nn.Linear(4, 1)])
    with pytest.raises(ValueError, match="cell must be"):
        RecurrentActor("rnn", np.zeros((4, 3)), np.zeros((4, 4)), np.zeros(4), np.zeros(4), [np.zeros((1, 4))],
                       [np.zeros(1)])  # fmt: skip


def test_recurrent_ppo_model_acts_the_same_through_the_portable_actor():
    sb3_contrib = pytest.importorskip("sb3_contrib")
    import gymnasium

    env = gymnasium.make("Pendulum-v1")
    model = sb3_contrib.RecurrentPPO("MlpLstmPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu",
                                     policy_kwargs={"lstm_hidden_size": 8, "net_arch": [16]})  # fmt: skip
    model.learn(32)  # weights moved off their initialization
    actor = RecurrentActor.from_recurrent_ppo(model)
    obs, _ = env.reset(seed=0)
    state, start = None, np.array([True])
    for t in range(60):
        want, state = model.predict(obs[None], state=state, episode_start=start, deterministic=True)
        got, _ = actor.predict(obs[None], episode_start=start)
        assert np.abs(np.clip(got, -2.0, 2.0) - want).max() < 1e-5, t
        obs, *_ = env.step(want[0])
        start = np.array([t == 30])  # a new episode mid-way zeroes both states
