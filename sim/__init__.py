"""The Warp MPM solver (model, state, control, kernels, boundaries) and the Kabsch/LBS kinematic driver.

Importing this package compiles nothing; kernels (``sim._kernels``) compile on first launch.
"""

from ._kernels.kinematics import rotation_part
from .kinematics import KinematicDriver, KinematicRig, kabsch_numpy, lbs_numpy
from .solver import (
    Control,
    GridSpec,
    Model,
    MPMSolver,
    ParticleSet,
    SimulationError,
    SolverOptions,
    State,
    cell_order,
    lame_parameters,
)

__all__ = [
    "GridSpec", "MPMSolver", "ParticleSet", "cell_order", "SolverOptions", "SimulationError", "lame_parameters", "Model", "State",
    "Control",
    "KinematicRig", "KinematicDriver", "kabsch_numpy", "lbs_numpy", "rotation_part",
]
