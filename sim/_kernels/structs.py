"""Device views the transfer and grid kernels take instead of long argument lists.

Each is a ``wp.struct`` of array handles and scalars, filled on the host from the solver's ``Model``,
``State`` and grids (``sim.solver``) and passed by value at launch, so a captured CUDA graph keeps
pointing at the same buffers (which stay in place).
"""

from __future__ import annotations

import warp as wp


@wp.struct
class ParticleModel:
    """Static per-particle data (``sim.Model``): mass [kg], rest volume [m^3], Lamé mu and lambda [Pa],
    gravity multiplier, material code, von Mises yield stress [Pa], physics-grid field, kinematic grid (-1: none),
    body (the avatar or object the particle belongs to; ``sim.idle``), decay rate of a driven particle's
    physical response [1/s] (0: none)."""

    mass: wp.array(dtype=float)
    volume: wp.array(dtype=float)
    mu: wp.array(dtype=float)
    lam: wp.array(dtype=float)
    gravity_scale: wp.array(dtype=float)
    material: wp.array(dtype=int)
    yield_stress: wp.array(dtype=float)
    contact_field: wp.array(dtype=int)
    kinematic_field: wp.array(dtype=int)
    body: wp.array(dtype=int)
    response_rate: wp.array(dtype=float)


@wp.struct
class ParticleState:
    """Time-varying per-particle data (``sim.State``): x [m], v [m/s], C [1/s], F, and the commanded
    velocity [m/s] and affine velocity [1/s]; per body, whether it is simulated this frame (``body_live``:
    the transfers take the particles of a body with 1 only; ``sim._kernels.idle.BODY_*``)."""

    x: wp.array(dtype=wp.vec3)
    v: wp.array(dtype=wp.vec3)
    C: wp.array(dtype=wp.mat33)
    F: wp.array(dtype=wp.mat33)
    kinematic_velocity: wp.array(dtype=wp.vec3)
    kinematic_C: wp.array(dtype=wp.mat33)
    body_live: wp.array(dtype=int)


@wp.struct
class Grids:
    """The physics grid (a field per body) and the kinematic grids (one per avatar): node ``(i, j, k)``
    at ``origin + dx (i, j, k)`` [m], one ``vec4`` per field and node: momentum [kg m/s] in xyz (velocity
    [m/s] after the grid update), mass [kg] in w (``node``, ``kinematic_node``; a kinematic grid's w stays 0
    where its mass is the physics field's, ``StepParams.kinematic_mass_shared``). Mass beside momentum lets
    P2G add a node's four values with one vector atomic (sm_90; ``transfer.add_node``) and the grid kernels
    read them with one load. Particles stay inside ``[lower, upper]`` [m]; ``kinematic_body[g]``: the physics field of
    kinematic grid ``g``'s particles; ``contact_impulse[f]``: the momentum [kg m/s] (= N s) field ``f`` has
    received from the other fields through multi-field contact, summed over nodes and substeps until
    the host reads and zeroes it (``MPMSolver.take_contact_impulses``)."""

    origin: wp.vec3
    dx: float
    inv_dx: float
    lower: wp.vec3
    upper: wp.vec3
    node: wp.array4d(dtype=wp.vec4)
    kinematic_node: wp.array4d(dtype=wp.vec4)
    kinematic_body: wp.array(dtype=int)
    contact_impulse: wp.array(dtype=wp.vec3)


@wp.func
def node_xyz(node: wp.vec4) -> wp.vec3:
    """A ``Grids`` node's momentum (velocity after the grid update)."""
    return wp.vec3(node[0], node[1], node[2])


@wp.func
def node_value(xyz: wp.vec3, w: float) -> wp.vec4:
    """A ``Grids`` node from its momentum (or velocity) and its mass."""
    return wp.vec4(xyz[0], xyz[1], xyz[2], w)


@wp.struct
class StepParams:
    """The solver options the kernels read (``sim.SolverOptions``), as device scalars: transfer (``apic``
    0/1), F update (``decoupled`` 0/1, ``exact_kinematics`` 0/1), gravity [m/s^2], ground height [m],
    friction and mode, whether the ground acts on the response only, wall thickness [cells], contact
    friction between bodies, the speed bound of the health check [m/s], whether the kinematic grids'
    mass is the physics grid's (``kinematic_mass_shared`` 0/1: P2G then scatters it once); ``analytic_kinematics``
    1: no kinematic grid, ``grad v_k`` is the driver's per-particle ``kinematic_C`` (the ablation of
    ``SolverOptions.kinematic_gradient``)."""

    apic: int
    decoupled: int
    exact_kinematics: int
    gravity: wp.vec3
    ground_y: float
    ground_friction: float
    ground_mode: int
    ground_on_response: int
    wall_cells: int
    contact_friction: float
    max_speed: float
    kinematic_mass_shared: int
    analytic_kinematics: int


@wp.struct
class Health:
    """The first bad particle of a frame (``transfer.report_bad``): ``record`` = [substep, particle *
    codes + code], ``speed`` = its largest offending speed [m/s]; ``escaped``: particle updates stopped at
    the domain's walls; ``first_particle``: the index of the launch's particle 0 (a CPU chunk's start,
    so the record names the particle of the whole set)."""

    record: wp.array(dtype=int)
    speed: wp.array(dtype=float)
    escaped: wp.array(dtype=int)
    first_particle: int
