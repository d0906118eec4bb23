"""The robosync simulator: dynamics, scenarios, the simulator and the environments."""

from envs.robosync import kernel_cache  # noqa: F401 - first: it says where the kernels below are cached
from envs.robosync.dynamics import ArmParams
from envs.robosync.episode import (
    InitialState,
    ParameterChange,
    Perturbation,
    RandomPerturbations,
    RandomTrajectory,
    Spread,
    Trajectory,
)
from envs.robosync.scenario import PRESETS, Scenario, coupling_matrix

__all__ = [
    "PRESETS", "ArmParams", "InitialState", "ParameterChange", "Perturbation", "RandomPerturbations",
    "RandomTrajectory", "Scenario", "Spread", "Trajectory", "coupling_matrix",
]  # fmt: skip
