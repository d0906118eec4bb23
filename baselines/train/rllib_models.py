"""The RLModules of ``robosync train --backend rllib`` (RLlib's new API stack) and their portable actors.

Needs the ``[ray]`` extra: this module imports Ray and torch at its top (``baselines.train.rllib`` imports it
once a run starts; the doctests leave it out where Ray is not installed).

* ``--algo ppo``: RLlib's default PPO module, a tanh MLP of ``--net-arch`` for the actor and another for the
  critic; the actor is an ``agents.actor.MLPActor``.
* ``--algo recurrent-ppo``: RLlib's LSTM model (``use_lstm``): each of actor and critic reads its frame through a
  tanh MLP of ``--net-arch`` (RLlib's tokenizer, every layer followed by tanh), then a one-layer LSTM of
  ``--lstm-hidden`` cells (batch-first, gates i, f, g, o as ``torch.nn.LSTM``'s), then a linear head; trained
  on stretches of ``--max-seq-len`` decisions, its state zero at each episode's start. The actor is an
  ``agents.recurrent.RecurrentActor`` with that MLP before its cell (:func:`recurrent_actor_of`).
* ``--centralized-critic`` (MAPPO's centralized value function): every slot's training observation is its own
  gains observation followed by those of the other robots of its env (``baselines.train.rllib.with_others``);
  :class:`CentralCriticModule` is the default module whose actor encoder reads the first ``blind`` columns
  (the robot's own, what the evaluated policy computes) and whose critic encoder reads them all. Only the
  actor is exported: ``actor.npz`` is an ordinary MLP gains actor of the blind width.

The MLP modules' policy head outputs the mean only (``free_log_std``: the log std is a parameter of its own);
the LSTM module's outputs the means and then the log stds (RLlib 2.61's free log std head takes no time axis),
and the exported actor keeps the mean rows of its last layer. Either way the exported actor's output is the
module's mean action: the first half of its action distribution's inputs (tested).
"""

from __future__ import annotations

import dataclasses

import torch
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from agents.actor import MLPActor
from agents.recurrent import RecurrentActor


def model_config(args, blind: int = 0) -> dict:
    """The module's model config of ``args`` (module docstring); ``blind``: with ``--centralized-critic``, the
    actor's columns."""
    model = {"fcnet_hiddens": [int(w) for w in args.net_arch.split(",")], "fcnet_activation": "tanh",
             "vf_share_layers": False, "free_log_std": True}  # fmt: skip
    if args.algo == "recurrent-ppo":  # RLlib's free log std head takes no time axis: the head gives the log stds
        model |= {"use_lstm": True, "lstm_cell_size": args.lstm_hidden, "max_seq_len": args.max_seq_len,
                  "free_log_std": False}  # fmt: skip
    if args.centralized_critic:
        model["blind"] = int(blind)
    return model


def module_spec(args, module: str, blind: int = 0) -> MultiRLModuleSpec:
    """The one shared module ``module`` of every robot: RLlib's default PPO module or :class:`CentralCriticModule`."""
    kind = {"module_class": CentralCriticModule} if args.centralized_critic else {}
    return MultiRLModuleSpec(rl_module_specs={module: RLModuleSpec(model_config=model_config(args, blind), **kind)})


class CentralCriticModule(DefaultPPOTorchRLModule):
    """RLlib's default PPO module (MLP encoders) whose actor reads the first ``model_config["blind"]`` columns of
    the observation and whose critic reads all of them (module docstring): a value function over every robot of
    the env, a policy of the robot's own observation."""

    def setup(self):
        super().setup()  # the catalog's encoders, both of the whole observation's width
        self.blind = int(self.model_config["blind"])
        config = self.catalog.actor_critic_encoder_config.base_encoder_config
        if config.input_dims[0] <= self.blind:
            raise ValueError(f"a centralized critic reads more than the actor's {self.blind} columns; the observation "
                             f"has {config.input_dims[0]}")  # fmt: skip
        self.encoder.actor_encoder = dataclasses.replace(config, input_dims=(self.blind,)).build(framework="torch")

    def _forward(self, batch: dict, **kwargs) -> dict:
        """The action inputs from the blind columns only (inference, exploration and training alike); the values
        come from ``compute_values``' critic encoder on the whole observation."""
        seen = {**batch, Columns.OBS: batch[Columns.OBS][..., : self.blind]}
        return {Columns.ACTION_DIST_INPUTS: self.pi(self.encoder.actor_encoder(seen)[ENCODER_OUT])}

    def _forward_train(self, batch: dict, **kwargs) -> dict:
        return self._forward(batch, **kwargs)


def _layers(modules, what: str, ends_with_tanh: bool) -> list:
    """The Linear layers of ``modules`` (its Linear and Tanh layers in order), ValueError unless they alternate
    Linear, Tanh, ... ending with a Tanh (``ends_with_tanh``) or a Linear."""
    layers = [m for m in modules if isinstance(m, (torch.nn.Linear, torch.nn.Tanh))]
    kinds = [type(m) for m in layers]
    n = kinds.count(torch.nn.Linear)
    want = [torch.nn.Linear, torch.nn.Tanh] * n if ends_with_tanh else [torch.nn.Linear, torch.nn.Tanh] * (n - 1) + [
        torch.nn.Linear]  # fmt: skip
    if not n or kinds != want:
        raise ValueError(f"expected {what} of Linear + Tanh layers, got {kinds}")
    return [m for m in layers if isinstance(m, torch.nn.Linear)]


def _array(t):
    return t.detach().double().numpy()


def _mean_layers(module, linear: list) -> tuple[list, list]:
    """The weights and biases of ``linear``, the policy head's last layers, cut to the mean rows where the head
    also gives the log stds (no ``free_log_std``: the means come first)."""
    weights, biases = [_array(m.weight) for m in linear], [_array(m.bias) for m in linear]
    if not hasattr(module.pi, "log_std"):
        half = len(biases[-1]) // 2
        weights[-1], biases[-1] = weights[-1][:half], biases[-1][:half]
    return weights, biases


def mlp_actor_of(module) -> MLPActor:
    """The mean action of an MLP module as an ``agents.actor.MLPActor`` (its actor encoder's Linear + Tanh
    layers, then the policy head's mean)."""
    linear = _layers([*module.encoder.actor_encoder.modules(), *module.pi.modules()], "an MLP", ends_with_tanh=False)
    return MLPActor(*_mean_layers(module, linear))


def recurrent_actor_of(module) -> RecurrentActor:
    """The mean action of an LSTM module (``use_lstm``) as an ``agents.recurrent.RecurrentActor``: the actor
    encoder's tokenizer (tanh MLP), its one-layer LSTM, then the policy head's mean (module docstring)."""
    encoder = module.encoder.actor_encoder
    lstm = encoder.lstm
    if encoder.tokenizer is None or lstm.num_layers != 1 or not lstm.batch_first or not lstm.bias or lstm.proj_size:
        raise ValueError(f"expected a tokenizer and a one-layer batch-first LSTM with biases, got {encoder}")
    pre = _layers(encoder.tokenizer.modules(), "the tokenizer", ends_with_tanh=True)
    head = _mean_layers(module, _layers(module.pi.modules(), "the policy head", ends_with_tanh=False))
    return RecurrentActor("lstm", _array(lstm.weight_ih_l0), _array(lstm.weight_hh_l0), _array(lstm.bias_ih_l0),
                          _array(lstm.bias_hh_l0), *head, [_array(m.weight) for m in pre],
                          [_array(m.bias) for m in pre])  # fmt: skip


def actor_of(module) -> MLPActor | RecurrentActor:
    """The exported actor of the shared module: :func:`recurrent_actor_of` for an LSTM module, else
    :func:`mlp_actor_of` (a centralized critic's actor: its blind columns only)."""
    return recurrent_actor_of(module) if module.is_stateful() else mlp_actor_of(module)
