"""robosync environments. Importing this package registers them:

* Gymnasium: ``RoboSync-v0`` (so ``gymnasium.make("envs:RoboSync-v0")`` works without an import) and
  ``RoboSyncGains-v0`` (a policy schedules the reference controller's gains; ``agents.gains``), each
  with a batched ``vector_entry_point`` (``gymnasium.make_vec("envs:RoboSync-v0", num_envs=N)``), and
  ``RoboSyncJax-v0``, the same task on the JAX engine, as a vector env only (``gymnasium.make_vec(
  "envs:RoboSyncJax-v0", num_envs=N)``; needs the ``[jax]`` extra, imported only when made);
* PettingZoo: ``robosync/RoboSync-v0`` in both the parallel and the AEC registry, and
  ``robosync/RoboSyncGains-v0`` (parallel: every robot schedules its own gains).
"""

import gymnasium
import pettingzoo

from envs.robosync import *  # noqa: F403 - the model's public names, re-exported
from envs.robosync import __all__  # noqa: F401

if "RoboSync-v0" not in gymnasium.registry:
    gymnasium.register(id="RoboSync-v0", entry_point="envs.robosync.single:RoboSyncEnv",
                       vector_entry_point="envs.robosync.vector:RoboSyncVectorEnv")  # fmt: skip
if "RoboSyncGains-v0" not in gymnasium.registry:
    # the reference controller lives in agents/, which imports envs (never the reverse): lazy entry points
    gymnasium.register(id="RoboSyncGains-v0", entry_point="agents.gains:RoboSyncGainsEnv",
                       vector_entry_point="agents.gains:RoboSyncGainsVectorEnv")  # fmt: skip
if "RoboSyncJax-v0" not in gymnasium.registry:
    gymnasium.register(id="RoboSyncJax-v0", vector_entry_point="envs.robosync.jax.vector:RoboSyncJaxVectorEnv")

if hasattr(pettingzoo, "register"):  # PettingZoo >= 1.27 has a registry
    if "robosync/RoboSync-v0" not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", "robosync/RoboSync-v0", entry_point="envs.robosync_v0:parallel_env")
        pettingzoo.register("aec", "robosync/RoboSync-v0", entry_point="envs.robosync_v0:env")
    if "robosync/RoboSyncGains-v0" not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", "robosync/RoboSyncGains-v0", entry_point="agents.gains:parallel_env")
