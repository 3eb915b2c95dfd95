"""Kernels of the idle planner (``sim.idle``): which bodies can interact in the coming frame, whether a
driven avatar's response has settled, and the LBS-only advance of an avatar that is skipped.

A body is an avatar (its rig) or an object; ``body[p]`` names particle ``p``'s. ``occupancy[b, i, j, k]``
flags the grid nodes that are the base of body ``b``'s particles' quadratic stencils (node ``(i, j, k)``
at ``origin + dx (i, j, k)``): two particles write a common node iff their bases differ by at most 2 on
every axis. Units: metres, seconds.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

from .kinematics import blend
from .structs import ParticleState

#: Most samples along one particle's path through a frame (a faster particle is sampled more sparsely).
MAX_PATH_SAMPLES = 64
#: ``State.body_live`` values: skipped (an avatar by LBS, an object asleep), simulated, in free flight.
BODY_SKIPPED = 0
BODY_SIMULATED = 1
BODY_BALLISTIC = 2


@wp.kernel
def driven_deviation(
    targets: wp.array(dtype=wp.mat44),
    driven_particle: wp.array(dtype=int),
    canonical: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    rig_of_driven: wp.array(dtype=int),
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    kinematic_velocity: wp.array(dtype=wp.vec3),
    deviation: wp.array2d(dtype=float),
):
    """Per rig, from its driven particles' distances [m] to their LBS targets ``targets`` (the frame's
    pose) and their response speeds ``|v - v_k|`` [m/s]: ``deviation[rig] = (largest distance, sum of
    distances, largest response speed)`` (atomic max and add; zero it first)."""
    d = wp.tid()
    p = driven_particle[d]
    r = rig_of_driven[d]
    distance = wp.length(x[p] - blend(targets, skin_indices, skin_weights, d, canonical[d]))
    wp.atomic_max(deviation, r, 0, distance)
    wp.atomic_add(deviation, r, 1, distance)
    wp.atomic_max(deviation, r, 2, wp.length(v[p] - kinematic_velocity[p]))


@wp.kernel
def body_motion(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    mass: wp.array(dtype=float),
    body: wp.array(dtype=int),
    speed: wp.array(dtype=float),
    moment: wp.array(dtype=wp.vec4),
    momentum: wp.array(dtype=wp.vec3),
):
    """Per body ``b``: ``speed[b]`` <- its largest particle speed [m/s] (atomic max), ``moment[b]`` +=
    ``(m x, m)`` [kg m, kg] (its centre of mass is ``xyz / w``), ``momentum[b]`` += ``m v`` [kg m/s];
    zero all three first."""
    p = wp.tid()
    b = body[p]
    wp.atomic_max(speed, b, wp.length(v[p]))
    m = mass[p]
    wp.atomic_add(moment, b, wp.vec4(m * x[p][0], m * x[p][1], m * x[p][2], m))
    wp.atomic_add(momentum, b, m * v[p])


@wp.kernel
def body_rigidity(
    v: wp.array(dtype=wp.vec3),
    F: wp.array(dtype=wp.mat33),
    body: wp.array(dtype=int),
    mean_velocity: wp.array(dtype=wp.vec3),
    out: wp.array2d(dtype=float),
):
    """Per body ``b``: ``out[b] = (largest |v_p - v_b|, largest entry of |F - I|)`` (atomic max; zero it
    first), ``v_b`` its mass-weighted mean velocity: how far it is from a stress-free translation."""
    p = wp.tid()
    b = body[p]
    wp.atomic_max(out, b, 0, wp.length(v[p] - mean_velocity[b]))
    E = F[p] - wp.identity(n=3, dtype=float)
    strain = float(0.0)
    for i in range(3):
        for j in range(3):
            strain = wp.max(strain, wp.abs(E[i, j]))
    wp.atomic_max(out, b, 1, strain)


@wp.func
def stencil_base_clamped(point: wp.vec3, origin: wp.vec3, inv_dx: float, dims: wp.vec3i) -> wp.vec3i:
    """The base node of ``point``'s stencil (``K.transfer.stencil_base``), clamped into the grid."""
    g = (point - origin) * inv_dx - wp.vec3(0.5)
    return wp.vec3i(wp.clamp(int(wp.floor(g[0])), 0, dims[0] - 1), wp.clamp(int(wp.floor(g[1])), 0, dims[1] - 1),
                    wp.clamp(int(wp.floor(g[2])), 0, dims[2] - 1))


@wp.kernel
def mark_paths(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    body: wp.array(dtype=int),
    gravity_scale: wp.array(dtype=float),
    gravity: wp.vec3,
    frame_dt: float,
    origin: wp.vec3,
    inv_dx: float,
    ground_y: float,
    occupancy: wp.array4d(dtype=wp.int8),
    boxes: wp.array2d(dtype=int),
    below_ground: wp.array(dtype=int),
):
    """Flag the stencil base of every point particle ``p`` passes through in the coming frame, on its
    body's layer of ``occupancy`` (B, nx, ny, nz): the path ``x + t v + t^2 g / 2`` for ``t`` in
    ``[0, frame_dt]``, sampled at most a cell apart (up to ``MAX_PATH_SAMPLES``); ``boxes[b]`` <- the
    flagged nodes' box ``(lo xyz, hi xyz)`` (atomic min / max). ``below_ground[b]`` <- 1 where a
    particle of body ``b`` ends the frame below ``ground_y`` (the ground would stop it)."""
    p = wp.tid()
    b = body[p]
    x0 = x[p]
    if not wp.isfinite(x0):
        return
    dims = wp.vec3i(occupancy.shape[1], occupancy.shape[2], occupancy.shape[3])
    acc = gravity_scale[p] * gravity
    x1 = x0 + frame_dt * v[p] + (0.5 * frame_dt * frame_dt) * acc
    samples = wp.min(int(wp.ceil(wp.length(x1 - x0) * inv_dx)) + 1, MAX_PATH_SAMPLES)
    for s in range(samples + 1):
        t = frame_dt * float(s) / float(samples)
        c = stencil_base_clamped(x0 + t * v[p] + (0.5 * t * t) * acc, origin, inv_dx, dims)
        occupancy[b, c[0], c[1], c[2]] = wp.int8(1)
        for d in range(3):
            wp.atomic_min(boxes, b, d, c[d])
            wp.atomic_max(boxes, b, d + 3, c[d])
    if x1[1] < ground_y:
        below_ground[b] = 1


@wp.kernel
def neighbour_pairs(occupancy: wp.array4d(dtype=wp.int8), reach: int, offset: wp.vec3i, pairs: wp.array2d(dtype=int)):
    """``pairs[a, b]`` <- 1 where bodies ``a != b`` flag nodes at most ``reach`` apart on every axis:
    they may meet in the coming frame. Thread ``tid`` looks at node ``offset + tid``."""
    a0, b0, c0 = wp.tid()
    i = a0 + offset[0]
    j = b0 + offset[1]
    k = c0 + offset[2]
    nb = occupancy.shape[0]
    for a in range(nb):
        if occupancy[a, i, j, k] != wp.int8(0):
            for di in range(-reach, reach + 1):
                for dj in range(-reach, reach + 1):
                    for dk in range(-reach, reach + 1):
                        ni = i + di
                        nj = j + dj
                        nk = k + dk
                        inside = ni >= 0 and nj >= 0 and nk >= 0
                        inside = inside and ni < occupancy.shape[1] and nj < occupancy.shape[2] and nk < occupancy.shape[3]
                        if inside:
                            for b in range(nb):
                                if b != a and occupancy[b, ni, nj, nk] != wp.int8(0):
                                    pairs[a, b] = 1


@wp.kernel
def advance_idle(
    body: wp.array(dtype=int),
    body_live: wp.array(dtype=int),
    num_rigs: int,
    state: ParticleState,
    gravity_scale: wp.array(dtype=float),
    gravity: wp.vec3,
    frame_dt: float,
    lower: wp.vec3,
    upper: wp.vec3,
    ground_y: float,
):
    """A frame for the particles of bodies that are not simulated: a skipped avatar's particle moves
    with its commanded velocity (``x += frame_dt v_k``, its LBS target at the frame's end; the box and
    the ground stop it as in ``g2p``), ``v = v_k`` and ``C = C_k`` (the two grids see the same momentum
    when it is simulated again) and keeps its F (with ``v = v_k`` the decoupled update leaves F as it
    is); a sleeping object's particle stays at rest (``v = 0``, ``C = 0``); an object in free flight
    (``BODY_BALLISTIC``) moves as a stress-free body under gravity, ``x += T v + T^2 g / 2``, ``v += T g``
    (exact; the substeps' symplectic Euler lands ``T^2 g / (2 n)`` lower over ``n`` substeps)."""
    p = wp.tid()
    b = body[p]
    mode = body_live[b]
    if mode == BODY_SIMULATED:
        return
    if mode == BODY_BALLISTIC:
        g = gravity_scale[p] * gravity
        state.x[p] = state.x[p] + frame_dt * state.v[p] + (0.5 * frame_dt * frame_dt) * g
        state.v[p] = state.v[p] + frame_dt * g
        return
    if b >= num_rigs:
        state.v[p] = wp.vec3()
        state.C[p] = wp.mat33()
        return
    vk = state.kinematic_velocity[p]
    x = state.x[p] + frame_dt * vk
    state.x[p] = wp.vec3(wp.clamp(x[0], lower[0], upper[0]), wp.clamp(x[1], wp.max(lower[1], ground_y), upper[1]),
                         wp.clamp(x[2], lower[2], upper[2]))
    state.v[p] = vk
    state.C[p] = state.kinematic_C[p]
