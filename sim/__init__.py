"""The Warp MPM solver (state, kernels, boundaries) and the Kabsch/LBS kinematic driver.

Importing this package compiles nothing; kernels compile on first launch.
"""

from .kinematics import KinematicDriver, KinematicRig, kabsch_numpy, lbs_numpy
from .solver import GridSpec, MPMSolver, ParticleSet, SimulationError, SolverOptions, lame_parameters

__all__ = [
    "GridSpec", "MPMSolver", "ParticleSet", "SolverOptions", "SimulationError", "lame_parameters",
    "KinematicRig", "KinematicDriver", "kabsch_numpy", "lbs_numpy",
]
