"""The robosync simulator: dynamics, scenarios, the simulator and the environments."""

from envs.robosync.dynamics import ArmParams
from envs.robosync.scenario import (
    PRESETS,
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

__all__ = [
    "PRESETS", "ArmParams", "InitialState", "ParameterChange", "Perturbation", "RandomPerturbations",
    "RandomTrajectory", "Scenario", "Spread", "Trajectory", "coupling_matrix",
]  # fmt: skip
