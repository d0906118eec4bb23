"""robosync environments. Importing this package registers them:

* Gymnasium: ``RoboSync-v0`` (so ``gymnasium.make("envs:RoboSync-v0")`` works without an import) and
  ``RoboSyncGains-v0`` (a policy schedules the reference controller's gains; ``agents.gains``);
* PettingZoo: ``robosync/RoboSync-v0`` in both the parallel and the AEC registry.
"""

import gymnasium
import pettingzoo

from envs.robosync import (  # noqa: F401 - re-exported
    PRESETS,
    ArmParams,
    InitialState,
    ParameterChange,
    Perturbation,
    RandomPerturbations,
    RandomTrajectory,
    Scenario,
    Spread,
    Trajectory,
    coupling_matrix,
)

if "RoboSync-v0" not in gymnasium.registry:
    gymnasium.register(id="RoboSync-v0", entry_point="envs.robosync.single:RoboSyncEnv")
if "RoboSyncGains-v0" not in gymnasium.registry:
    # the reference controller lives in agents/, which imports envs (never the reverse): a lazy entry point
    gymnasium.register(id="RoboSyncGains-v0", entry_point="agents.gains:RoboSyncGainsEnv")

if hasattr(pettingzoo, "register"):  # PettingZoo >= 1.27 has a registry
    if "robosync/RoboSync-v0" not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", "robosync/RoboSync-v0", entry_point="envs.robosync_v0:parallel_env")
        pettingzoo.register("aec", "robosync/RoboSync-v0", entry_point="envs.robosync_v0:env")
