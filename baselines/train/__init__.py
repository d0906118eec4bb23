"""Train a shared policy with stable-baselines3 on the batched envs, scored by the leaderboard on the dev seeds.

``--mode gains``: every robot of every env is a slot of one shared policy that schedules its own
reference controller's ``L``, ``rho1``, ``rho2`` and coupling-row scale every ``--decision-dt``
(``agents.schedule``; the zero action is the paper's controller); ``--space tuner`` gives it the tuner's
parameters instead (observer pole, bandwidth, damping, coupling scale: ``agents.space``), around
``--base-gains``, rate-limited by ``--max-step``, optionally under the torque guard (``--guard``), and
``--reward log`` rewards each period with the log of its cost. ``--mode residual``: the shared policy
adds a bounded torque (``--residual-limit``) to the reference controller's every ``--decision-dt``
(``agents.residual``; the zero action is the paper's controller). ``--mode torque``: the shared
policy commands the robot's joint torques from position-only features (``agents.learned``);
``--teacher pd`` first clones a teacher's torques (behaviour cloning with DAgger, ``baselines.imitate``)
and scores the clone before RL (timestep 0 of the curve); ``--algo recurrent-ppo`` trains an LSTM policy
(sb3-contrib's ``RecurrentPPO``, ``--lstm-hidden`` units), evaluated through the portable float64 LSTM of
``agents.recurrent``; ``--privileged-critic`` (PPO) trains an asymmetric actor-critic, the critic reading each
robot's true state and disturbance beside the blind actor's features, and saves the blind actor alone as the
run's model (``baselines.train.privileged``). The
training envs are a mixture of ``--suite``'s scenarios (``--scenarios``; by default suite v0's eight), ``--num-envs`` batched envs each
(``--scenario-weights NAME=W``: round(W x num-envs) for NAME, so it gives that share of the samples),
on episodes of the ``train`` seed split (:func:`training_seeds`: a block of it chosen by ``--seed``), never
a dev or test seed.

What makes it learn (see docs/experiments.md, "Learning"): the policy starts at the reference (zero-mean
output, small ``--log-std-init``), observations and rewards are normalized (``VecNormalize``, saved
with the model), and rewards count from ``t_on + --reward-start`` s, where the leaderboard's window
starts.

Every ``--eval-every`` timesteps the leaderboard's own evaluation code scores the policy on the
dev seeds (``--eval-seeds``) of ``--eval-scenarios`` (the run prints which, and why); the best checkpoint so far
is kept in ``best/``. Writes to ``--out`` (default ``runs/{mode}__{algo}__{seed}__{YYYYmmdd-HHMMSS}``):
``args.json``, ``metadata.json`` (command, versions, seed, the train and dev seeds used, wall time), ``model.zip`` +
``vecnormalize.pkl`` (also every ``--save-every`` timesteps and on Ctrl-C), ``best/``, ``eval.csv``,
``curve.png`` (dev score vs env steps, with the reference = 1 and ``tuned``) and TensorBoard logs in
``tb/`` (``charts/``, ``losses/``, ``eval/``). An ``--out`` that is a file or a non-empty folder is
refused before any work; ``--overwrite`` replaces a previous run there. Enter a run on the leaderboard with
``ROBOSYNC_MODEL=<out>/best robosync leaderboard --policy agents.learned:make``.
"""

# The jobs of a run, one module each: config (the arguments and what they derive), dev (the dev score), runfolder
# (what a run writes), cli (the command), sb3 and rllib (the backends, imported only by the run that uses one).
from baselines.train.cli import add_parser, run, train
from baselines.train.config import Args, check, training_seeds
from baselines.train.dev import DevScore, tuned_dev_score
from baselines.train.runfolder import saved_args

__all__ = ["Args", "DevScore", "add_parser", "check", "run", "saved_args", "train", "training_seeds", "tuned_dev_score"]
