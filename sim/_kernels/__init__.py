"""Warp kernels and functions of the MPM solver and of the kinematic driver (no state lives here).

One Python module per concern, each a Warp module compiled on first launch with backward code
generation off (all kernels are defined at import; importing compiles nothing):

* ``constitutive``: Kirchhoff stress per material code, von Mises return mapping (functions only).
* ``transfer``: P2G, G2P (F update, plastic return, advection, health check), speed and NaN scans.
* ``grid``: grid update (momentum to velocity, multi-field contact, ground, walls).
* ``structs``: the device views (model, state, grids, options, health record) the transfer and grid kernels take.
* ``region``: the active grid region (node boxes written by P2G) and region-limited clearing.
* ``kinematics``: Kabsch per bone, next pose, LBS and kinematic velocities of the driver.
* ``idle``: which bodies may meet in the coming frame, settled responses, the LBS-only advance (``sim.idle``).

Units: metres, seconds, kilograms, pascals.
"""

from . import constitutive, grid, idle, kinematics, region, structs, transfer

__all__ = ["constitutive", "grid", "idle", "kinematics", "region", "structs", "transfer"]
