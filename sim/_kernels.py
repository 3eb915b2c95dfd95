"""Warp kernels of the MPM solver and of the kinematic driver (no state lives here).

All kernels are defined at import, in this one module, with backward code generation off.
Units: metres, seconds, kilograms, pascals. Grids are node-centred: node ``(i, j, k)`` sits at
``origin + dx * (i, j, k)``. Transfers use quadratic B-splines (MLS-MPM / APIC).
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

# Ground / wall behaviour codes.
BOUNDARY_SLIP = 0  # remove the inward normal velocity, keep the tangential one (Coulomb friction)
BOUNDARY_STICKY = 1  # zero the whole velocity on contact

# Particle-material codes (dispatch integer per particle); names in ``sim.materials``.
MATERIAL_FIXED_COROTATED = 0
MATERIAL_NEO_HOOKEAN = 1
MATERIAL_LINEAR_COROTATED = 2
MATERIAL_VON_MISES = 3  # StVK-Hencky elasticity + von Mises plasticity (return mapping in G2P)
NUM_MATERIALS = 4

# Health-check codes (``g2p`` records the first bad particle of a frame; see ``report_bad``).
HEALTH_POSITION = 1  # non-finite x
HEALTH_VELOCITY = 2  # non-finite v
HEALTH_DEFORMATION = 3  # non-finite F
HEALTH_SPEED = 4  # |v| above the speed bound
HEALTH_CODES = 8  # the recorded key is particle * HEALTH_CODES + code

# Active grid region: boxes of grid nodes, one row of six ints each, ``(lo_i, lo_j, lo_k, hi_i, hi_j,
# hi_k)`` inclusive; a box with ``hi < lo`` is empty (reset: lo = REGION_EMPTY_LO, hi = REGION_EMPTY_HI).
REGION_PHYSICS = 0  # row of the nodes the latest P2G wrote on the physics grid (grid work is limited to it)
REGION_KINEMATIC = 1  # row of the nodes the latest P2G that fed the kinematic grids wrote on them
REGION_ROWS = 2
REGION_SLOTS = 64  # P2G folds particle p into slot p % REGION_SLOTS first (spreads the atomics' contention)
REGION_EMPTY_LO = 2147483647
REGION_EMPTY_HI = -1


@wp.func
def quadratic_weights(fx: wp.vec3) -> wp.mat33:
    """Quadratic B-spline weights: row ``a`` holds the weights of stencil offset ``a`` per axis.

    ``fx`` is the particle position relative to the stencil's base node, in cells, in [0.5, 1.5).
    """
    w0 = wp.vec3(0.5 * (1.5 - fx[0]) * (1.5 - fx[0]), 0.5 * (1.5 - fx[1]) * (1.5 - fx[1]), 0.5 * (1.5 - fx[2]) * (1.5 - fx[2]))
    w1 = wp.vec3(0.75 - (fx[0] - 1.0) * (fx[0] - 1.0), 0.75 - (fx[1] - 1.0) * (fx[1] - 1.0), 0.75 - (fx[2] - 1.0) * (fx[2] - 1.0))
    w2 = wp.vec3(0.5 * (fx[0] - 0.5) * (fx[0] - 0.5), 0.5 * (fx[1] - 0.5) * (fx[1] - 0.5), 0.5 * (fx[2] - 0.5) * (fx[2] - 0.5))
    return wp.mat33(w0[0], w0[1], w0[2], w1[0], w1[1], w1[2], w2[0], w2[1], w2[2])


@wp.func
def fixed_corotated_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress ``tau = P F^T`` of the fixed-corotated model [Pa].

    ``tau = 2 mu (F - R) F^T + lam (J - 1) J I``, computed from the SVD as
    ``2 mu U (S^2 - S) U^T + lam (J - 1) J I`` so it is exactly symmetric. Warp's ``svd3`` keeps
    ``det U = det V = +1`` and lets the smallest singular value go negative for inverted ``F``;
    the formula stays finite there (it pushes the element back out of inversion).
    """
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    J = s[0] * s[1] * s[2]
    d = wp.mat33(s[0] * s[0] - s[0], 0.0, 0.0, 0.0, s[1] * s[1] - s[1], 0.0, 0.0, 0.0, s[2] * s[2] - s[2])
    return 2.0 * mu * (U * d * wp.transpose(U)) + wp.identity(n=3, dtype=float) * (lam * (J - 1.0) * J)


@wp.func
def neo_hookean_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress of compressible Neo-Hookean: ``mu (F F^T - I) + lam log(J) I`` [Pa].

    ``J`` is clamped to at least 1e-4, so inverted or collapsed elements get a large finite push
    back instead of NaN.
    """
    J = wp.max(wp.determinant(F), 1.0e-4)
    identity = wp.identity(n=3, dtype=float)
    return mu * (F * wp.transpose(F) - identity) + (lam * wp.log(J)) * identity


@wp.func
def linear_corotated_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress of corotated linear elasticity: ``P = 2 mu (F - R) + lam tr(R^T F - I) R``, ``tau = P F^T``.

    From the SVD ``F = U S V^T`` this is ``2 mu U (S^2 - S) U^T + lam (tr S - 3) U S U^T``: symmetric.
    """
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    d = wp.mat33(s[0] * s[0] - s[0], 0.0, 0.0, 0.0, s[1] * s[1] - s[1], 0.0, 0.0, 0.0, s[2] * s[2] - s[2])
    stretch = wp.mat33(s[0], 0.0, 0.0, 0.0, s[1], 0.0, 0.0, 0.0, s[2])
    return 2.0 * mu * (U * d * wp.transpose(U)) + (lam * (s[0] + s[1] + s[2] - 3.0)) * (U * stretch * wp.transpose(U))


@wp.func
def hencky_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress of StVK on the Hencky strain: ``tau = U (2 mu eps + lam tr(eps) I) U^T`` [Pa].

    ``eps = log(S)`` from ``F = U S V^T``. As in PhysGaussian, the first Piola stress is evaluated at
    singular values clamped to at least 0.01, ``P = U diag(t_i / max(s_i, 0.01)) V^T`` with
    ``t = 2 mu eps + lam tr(eps)``, and ``tau = P F^T = U diag(t_i s_i / max(s_i, 0.01)) U^T``: the
    same as above for ``s_i >= 0.01``, and for an inverted ``F`` (Warp's ``svd3`` makes the smallest
    singular value negative) a finite stress of the sign that drives it back out of inversion (as
    fixed corotated does). Symmetric by construction.
    """
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    c = wp.vec3(wp.max(s[0], 0.01), wp.max(s[1], 0.01), wp.max(s[2], 0.01))
    e = wp.vec3(wp.log(c[0]), wp.log(c[1]), wp.log(c[2]))
    tr = lam * (e[0] + e[1] + e[2])
    d = wp.mat33((2.0 * mu * e[0] + tr) * s[0] / c[0], 0.0, 0.0, 0.0, (2.0 * mu * e[1] + tr) * s[1] / c[1], 0.0, 0.0,
                 0.0, (2.0 * mu * e[2] + tr) * s[2] / c[2])
    return U * d * wp.transpose(U)


@wp.func
def von_mises_return(F: wp.mat33, mu: float, yield_stress: float) -> wp.mat33:
    """Project an elastic trial ``F`` back onto the von Mises yield surface (Hencky strain).

    ``F = U S V^T``, ``eps = log|S|``, ``dev = eps - tr(eps) / 3``. If ``|dev| > yield_stress / (2 mu)``
    (i.e. the deviatoric Kirchhoff stress ``|2 mu dev|`` exceeds ``yield_stress``), ``dev`` is scaled
    back onto that radius, keeping ``tr(eps)`` (plastic flow is isochoric), and ``F = U exp(eps) V^T``
    (the signs of ``S`` kept, so an inverted element stays inverted and its stress pushes it back).
    Below yield, or with ``yield_stress <= 0`` or ``mu <= 0``, ``F`` is returned unchanged.
    """
    if yield_stress <= 0.0 or mu <= 0.0:
        return F
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    e = wp.vec3(wp.log(wp.max(wp.abs(s[0]), 1.0e-6)), wp.log(wp.max(wp.abs(s[1]), 1.0e-6)),
                wp.log(wp.max(wp.abs(s[2]), 1.0e-6)))
    mean = (e[0] + e[1] + e[2]) / 3.0
    dev = e - wp.vec3(mean, mean, mean)
    norm = wp.length(dev)
    radius = yield_stress / (2.0 * mu)
    if norm <= radius:
        return F
    e = wp.vec3(mean, mean, mean) + dev * (radius / norm)
    d = wp.mat33(wp.copysign(wp.exp(e[0]), s[0]), 0.0, 0.0, 0.0, wp.copysign(wp.exp(e[1]), s[1]), 0.0, 0.0, 0.0,
                 wp.copysign(wp.exp(e[2]), s[2]))
    return U * d * wp.transpose(V)


@wp.func
def kirchhoff_stress(F: wp.mat33, mu: float, lam: float, model: int) -> wp.mat33:
    """Kirchhoff stress of particle material ``model`` (``MATERIAL_*``); zero when ``mu = lam = 0``."""
    if mu == 0.0 and lam == 0.0:
        return wp.mat33()
    if model == MATERIAL_NEO_HOOKEAN:
        return neo_hookean_kirchhoff(F, mu, lam)
    if model == MATERIAL_LINEAR_COROTATED:
        return linear_corotated_kirchhoff(F, mu, lam)
    if model == MATERIAL_VON_MISES:
        return hencky_kirchhoff(F, mu, lam)
    return fixed_corotated_kirchhoff(F, mu, lam)


@wp.func
def stencil_base(xg: wp.vec3) -> wp.vec3i:
    return wp.vec3i(int(wp.floor(xg[0] - 0.5)), int(wp.floor(xg[1] - 0.5)), int(wp.floor(xg[2] - 0.5)))


@wp.kernel
def p2g(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    C: wp.array(dtype=wp.mat33),
    F: wp.array(dtype=wp.mat33),
    mass: wp.array(dtype=float),
    volume: wp.array(dtype=float),
    mu: wp.array(dtype=float),
    lam: wp.array(dtype=float),
    gravity_scale: wp.array(dtype=float),
    material: wp.array(dtype=int),
    apic: int,
    contact_field: wp.array(dtype=int),
    kinematic_field: wp.array(dtype=int),
    kinematic_velocity: wp.array(dtype=wp.vec3),
    kinematic_C: wp.array(dtype=wp.mat33),
    origin: wp.vec3,
    inv_dx: float,
    dt: float,
    gravity: wp.vec3,
    grid_mass: wp.array4d(dtype=float),
    grid_momentum: wp.array4d(dtype=wp.vec3),
    kinematic_mass: wp.array4d(dtype=float),
    kinematic_momentum: wp.array4d(dtype=wp.vec3),
    track_region: int,
    region_slots: wp.array2d(dtype=int),
):
    """Scatter mass, momentum and stress to the physics grid; kinematic velocity to the kinematic grid.

    ``material[p]`` picks the stress model; ``apic = 0`` drops the affine momentum term (PIC).
    ``contact_field[p]`` is the physics-grid field particle ``p`` belongs to (one field for the
    shared, sticky grid; one per body for multi-field contact). ``kinematic_field[p]`` is the index
    of the kinematic grid particle ``p`` feeds, or -1.
    Gravity enters here, per particle, scaled by ``gravity_scale`` (0 switches it off).
    A particle whose position is not finite is skipped (it would index outside the grid); ``g2p``
    reports it. A particle with ``mu = lam = 0`` (Young's modulus 0) carries no stress: its stress
    is not evaluated (nor its F read).
    With ``track_region`` the particle's stencil box (base node + 0..2 per axis, clamped to the
    grid) is folded into ``region_slots[p % slots]`` by atomic min/max (``region_reduce`` then
    combines the slots into the active region).
    """
    p = wp.tid()
    if not wp.isfinite(x[p]):
        return
    dx = 1.0 / inv_dx
    xg = (x[p] - origin) * inv_dx
    base = stencil_base(xg)
    fx = xg - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    w = quadratic_weights(fx)
    if track_region != 0:
        slot = p % region_slots.shape[0]
        for d in range(3):
            top = grid_mass.shape[d + 1] - 1
            wp.atomic_min(region_slots, slot, d, wp.clamp(base[d], 0, top))
            wp.atomic_max(region_slots, slot, d + 3, wp.clamp(base[d] + 2, 0, top))

    m = mass[p]
    tau = wp.mat33()
    if mu[p] != 0.0 or lam[p] != 0.0:
        tau = kirchhoff_stress(F[p], mu[p], lam[p], material[p])
    affine = (-dt * volume[p] * 4.0 * inv_dx * inv_dx) * tau
    if apic != 0:
        affine = affine + m * C[p]
    mv = m * (v[p] + (dt * gravity_scale[p]) * gravity)

    body = contact_field[p]
    field = kinematic_field[p]
    vk = wp.vec3()
    Ck = wp.mat33()
    if field >= 0:
        vk = kinematic_velocity[p]
        Ck = kinematic_C[p]

    for a in range(3):
        for b in range(3):
            for c in range(3):
                weight = w[a, 0] * w[b, 1] * w[c, 2]
                dpos = (wp.vec3(float(a), float(b), float(c)) - fx) * dx
                i = base[0] + a
                j = base[1] + b
                k = base[2] + c
                wp.atomic_add(grid_momentum, body, i, j, k, weight * (mv + affine * dpos))
                wp.atomic_add(grid_mass, body, i, j, k, weight * m)
                if field >= 0:
                    wp.atomic_add(kinematic_momentum, field, i, j, k, (weight * m) * (vk + Ck * dpos))
                    wp.atomic_add(kinematic_mass, field, i, j, k, weight * m)


@wp.kernel
def region_reset(num_kinematic_fields: int, region: wp.array2d(dtype=int)):
    """Empty the physics row of ``region`` (and the kinematic row when the kinematic grids are in
    use); one thread, launched after the grids were cleared inside these rows."""
    for d in range(3):
        region[REGION_PHYSICS, d] = REGION_EMPTY_LO
        region[REGION_PHYSICS, d + 3] = REGION_EMPTY_HI
        if num_kinematic_fields > 0:
            region[REGION_KINEMATIC, d] = REGION_EMPTY_LO
            region[REGION_KINEMATIC, d + 3] = REGION_EMPTY_HI


@wp.kernel
def region_reduce(region_slots: wp.array2d(dtype=int), num_kinematic_fields: int, region: wp.array2d(dtype=int)):
    """Fold slot ``s`` of P2G's per-slot boxes into the physics row of ``region`` (and the
    kinematic row when P2G fed the kinematic grids), then empty the slot. One thread per slot."""
    s = wp.tid()
    if region_slots[s, 3] >= region_slots[s, 0]:
        for d in range(3):
            wp.atomic_min(region, REGION_PHYSICS, d, region_slots[s, d])
            wp.atomic_max(region, REGION_PHYSICS, d + 3, region_slots[s, d + 3])
            if num_kinematic_fields > 0:
                wp.atomic_min(region, REGION_KINEMATIC, d, region_slots[s, d])
                wp.atomic_max(region, REGION_KINEMATIC, d + 3, region_slots[s, d + 3])
    for d in range(3):
        region_slots[s, d] = REGION_EMPTY_LO
        region_slots[s, d + 3] = REGION_EMPTY_HI


@wp.func
def in_region(region: wp.array2d(dtype=int), row: int, i: int, j: int, k: int) -> bool:
    """Whether node ``(i, j, k)`` lies in the box ``region[row]`` (never for an empty box)."""
    return (region[row, 0] <= i and i <= region[row, 3] and region[row, 1] <= j and j <= region[row, 4]
            and region[row, 2] <= k and k <= region[row, 5])


@wp.kernel
def clear_region(
    region: wp.array2d(dtype=int),
    offset: wp.vec3i,
    num_kinematic_fields: int,
    grid_mass: wp.array4d(dtype=float),
    grid_momentum: wp.array4d(dtype=wp.vec3),
    kinematic_mass: wp.array4d(dtype=float),
    kinematic_momentum: wp.array4d(dtype=wp.vec3),
):
    """Zero every physics field at node ``offset + tid`` if it lies in the physics box, and every
    kinematic field (with kinematic grids) if it lies in the kinematic box. Launched over the whole
    grid (``offset`` 0) or over a box holding both."""
    a, b, c = wp.tid()
    i = a + offset[0]
    j = b + offset[1]
    k = c + offset[2]
    if in_region(region, REGION_PHYSICS, i, j, k):
        for f in range(grid_mass.shape[0]):
            grid_mass[f, i, j, k] = 0.0
            grid_momentum[f, i, j, k] = wp.vec3()
    if num_kinematic_fields > 0:
        if in_region(region, REGION_KINEMATIC, i, j, k):
            for f in range(num_kinematic_fields):
                kinematic_mass[f, i, j, k] = 0.0
                kinematic_momentum[f, i, j, k] = wp.vec3()


@wp.func
def ground_contact(v: wp.vec3, normal: wp.vec3, friction: float, mode: int) -> wp.vec3:
    """Velocity after contact with a static plane of outward ``normal`` (Coulomb friction)."""
    vn = wp.dot(v, normal)
    if vn >= 0.0:
        return v
    if mode == BOUNDARY_STICKY:
        return wp.vec3()
    vt = v - vn * normal
    vt_len = wp.length(vt)
    if vt_len <= -friction * vn:
        return wp.vec3()
    return vt * ((vt_len + friction * vn) / vt_len)


@wp.func
def wall_contact(vel: wp.vec3, i: int, j: int, k: int, shape: wp.vec3i, wall_cells: int) -> wp.vec3:
    """Remove the velocity components that point out of the domain in the wall layers."""
    v = vel
    if (i < wall_cells and v[0] < 0.0) or (i >= shape[0] - wall_cells and v[0] > 0.0):
        v = wp.vec3(0.0, v[1], v[2])
    if (j < wall_cells and v[1] < 0.0) or (j >= shape[1] - wall_cells and v[1] > 0.0):
        v = wp.vec3(v[0], 0.0, v[2])
    if (k < wall_cells and v[2] < 0.0) or (k >= shape[2] - wall_cells and v[2] > 0.0):
        v = wp.vec3(v[0], v[1], 0.0)
    return v


@wp.func
def mass_gradient(grid_mass: wp.array4d(dtype=float), f: int, i: int, j: int, k: int, shape: wp.vec3i) -> wp.vec3:
    """Central-difference gradient of field ``f``'s nodal mass (one-sided at the grid's edge)."""
    i0 = wp.max(i - 1, 0)
    i1 = wp.min(i + 1, shape[0] - 1)
    j0 = wp.max(j - 1, 0)
    j1 = wp.min(j + 1, shape[1] - 1)
    k0 = wp.max(k - 1, 0)
    k1 = wp.min(k + 1, shape[2] - 1)
    return wp.vec3(
        (grid_mass[f, i1, j, k] - grid_mass[f, i0, j, k]) / float(wp.max(i1 - i0, 1)),
        (grid_mass[f, i, j1, k] - grid_mass[f, i, j0, k]) / float(wp.max(j1 - j0, 1)),
        (grid_mass[f, i, j, k1] - grid_mass[f, i, j, k0]) / float(wp.max(k1 - k0, 1)),
    )


@wp.kernel
def grid_update(
    grid_mass: wp.array4d(dtype=float),
    grid_momentum: wp.array4d(dtype=wp.vec3),
    kinematic_mass: wp.array4d(dtype=float),
    kinematic_momentum: wp.array4d(dtype=wp.vec3),
    num_kinematic_fields: int,
    origin: wp.vec3,
    dx: float,
    ground_y: float,
    ground_friction: float,
    ground_mode: int,
    wall_cells: int,
    contact_friction: float,
    kinematic_body: wp.array(dtype=int),
    ground_on_response: int,
    offset: wp.vec3i,
    check_region: int,
    region: wp.array2d(dtype=int),
):
    """Turn grid momentum into velocity in place (every field, both grids); contact; ground and walls.

    Thread ``tid`` updates node ``offset + tid``; with ``check_region`` only if it lies in the
    physics box ``region[REGION_PHYSICS]`` (the nodes the latest P2G wrote): every node outside it
    has no mass on either grid, where this update would do nothing.

    Ground: with ``ground_on_response`` the ground acts on the physical response of a node, its
    velocity minus the commanded velocity of the driven mass there, ``v_ref = sum_g p_g^k / m_f``
    over the kinematic fields ``g`` whose particles belong to body ``f`` (``kinematic_body[g] ==
    f``; undriven mass counts with a commanded velocity of 0). A foot landing on the ground as its
    pose commands is then not stopped a cell early by the ground nodes under it (that stop became
    a lasting upward response), while anything the simulation adds that would push into the ground
    is still removed, with Coulomb friction on the tangential part. Without it (or with no
    kinematic grids) the plain velocity meets the ground.

    With several physics fields (multi-field contact), a node where two or more bodies have mass
    resolves each body's velocity against the centre-of-mass velocity along the body's outward
    normal (from the mass gradients of the body and of the others): approaching bodies lose their relative normal velocity
    (with Coulomb friction ``contact_friction`` on the tangential part), separating bodies move
    freely, so there is no tension between bodies. The kinematic grids get no boundary conditions:
    they carry the commanded motion only.
    """
    a, b, c = wp.tid()
    i = a + offset[0]
    j = b + offset[1]
    k = c + offset[2]
    if check_region != 0:
        if not in_region(region, REGION_PHYSICS, i, j, k):
            return
    num_bodies = grid_mass.shape[0]
    shape = wp.vec3i(grid_mass.shape[1], grid_mass.shape[2], grid_mass.shape[3])
    total_mass = float(0.0)
    total_momentum = wp.vec3()
    occupied = int(0)
    for f in range(num_bodies):
        m = grid_mass[f, i, j, k]
        if m > 0.0:
            total_mass += m
            total_momentum += grid_momentum[f, i, j, k]
            occupied += 1
    on_ground = origin[1] + dx * float(j) <= ground_y
    num_kinematic = int(0)
    if ground_on_response != 0:
        num_kinematic = num_kinematic_fields
    total_gradient = wp.vec3()
    if occupied > 1:
        for f in range(num_bodies):
            total_gradient += mass_gradient(grid_mass, f, i, j, k, shape)
    for f in range(num_bodies):
        m = grid_mass[f, i, j, k]
        if m > 0.0:
            vel = grid_momentum[f, i, j, k] / m
            if occupied > 1:
                v_cm = total_momentum / total_mass
                # Outward normal of body f toward the others: grad(m_others) - grad(m_f). With two
                # bodies the normals are exactly opposite, so the correction conserves momentum.
                grad = total_gradient - 2.0 * mass_gradient(grid_mass, f, i, j, k, shape)
                g = wp.length(grad)
                if g > 0.0:
                    normal = grad / g
                    relative = vel - v_cm
                    approach = wp.dot(relative, normal)
                    if approach > 0.0:
                        tangential = relative - approach * normal
                        t_len = wp.length(tangential)
                        if t_len <= contact_friction * approach:
                            tangential = wp.vec3()
                        else:
                            tangential = tangential * ((t_len - contact_friction * approach) / t_len)
                        vel = v_cm + tangential
            if on_ground:
                v_ref = wp.vec3()
                for kf in range(num_kinematic):
                    if kinematic_body[kf] == f:
                        v_ref += kinematic_momentum[kf, i, j, k] / m
                vel = v_ref + ground_contact(vel - v_ref, wp.vec3(0.0, 1.0, 0.0), ground_friction, ground_mode)
            grid_momentum[f, i, j, k] = wall_contact(vel, i, j, k, shape, wall_cells)
    for f in range(num_kinematic_fields):
        mk = kinematic_mass[f, i, j, k]
        if mk > 0.0:
            kinematic_momentum[f, i, j, k] = kinematic_momentum[f, i, j, k] / mk


@wp.func
def report_bad(health: wp.array(dtype=int), health_speed: wp.array(dtype=float), substep: int, p: int, code: int,
               speed: float):
    """Record a bad particle: ``health[0]`` <- the first substep with one, ``health[1]`` <- the
    smallest ``p * HEALTH_CODES + code`` of that substep, ``health_speed[0]`` <- its largest
    offending speed [m/s]. Substeps after the first bad one leave the record alone (launches run in
    order, so ``health[0]`` is final once a later substep reads it). No host round trip; the solver
    reads the record once per frame. Reset: ``health = (INT_MAX, INT_MAX)``, ``health_speed = 0``.
    """
    if health[0] >= substep:
        wp.atomic_min(health, 0, substep)
        wp.atomic_min(health, 1, p * HEALTH_CODES + code)
        if code == HEALTH_SPEED:
            wp.atomic_max(health_speed, 0, speed)


@wp.kernel
def g2p(
    grid_velocity: wp.array4d(dtype=wp.vec3),
    kinematic_grid_velocity: wp.array4d(dtype=wp.vec3),
    contact_field: wp.array(dtype=int),
    kinematic_field: wp.array(dtype=int),
    kinematic_velocity: wp.array(dtype=wp.vec3),
    decoupled: int,
    exact_kinematics: int,
    origin: wp.vec3,
    inv_dx: float,
    dt: float,
    lower: wp.vec3,
    upper: wp.vec3,
    ground_y: float,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    C: wp.array(dtype=wp.mat33),
    F: wp.array(dtype=wp.mat33),
    kinematic_C: wp.array(dtype=wp.mat33),
    escaped: wp.array(dtype=int),
    material: wp.array(dtype=int),
    mu: wp.array(dtype=float),
    yield_stress: wp.array(dtype=float),
    substep: int,
    max_speed: float,
    health: wp.array(dtype=int),
    health_speed: wp.array(dtype=float),
):
    """Gather velocity and its affine part; update F (decoupled or basic), plastic return, advect, check.

    Decoupled: ``F <- (I + dt grad v)(I + dt grad v_k)^-1 F`` for particles on a kinematic field;
    basic: ``F <- (I + dt grad v) F``. With ``exact_kinematics`` a driven particle's velocity is
    its own commanded velocity plus the physical response, the difference of the two grid fields:
    ``v_p = v_k,p + sum_i w_ip (v_i - v_i^k)`` (instead of ``sum_i w_ip v_i``), so commanded
    motion is not smoothed by the grid while contact, stress and gravity act as usual. Particles that would leave ``[lower, upper]`` are stopped at
    the wall and counted in ``escaped[0]``; none ends below ``ground_y``.

    ``MATERIAL_VON_MISES`` particles with ``yield_stress > 0`` get the von Mises return mapping
    after the F update. A particle whose new x, v or F is not finite, or whose speed exceeds
    ``max_speed`` [m/s], is recorded in ``health`` (``report_bad``) with this ``substep`` index.
    """
    p = wp.tid()
    if not wp.isfinite(x[p]):
        report_bad(health, health_speed, substep, p, HEALTH_POSITION, 0.0)
        return
    dx = 1.0 / inv_dx
    xg = (x[p] - origin) * inv_dx
    base = stencil_base(xg)
    fx = xg - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    w = quadratic_weights(fx)
    body = contact_field[p]
    field = kinematic_field[p]
    use_kinematic = field >= 0 and decoupled != 0

    new_v = wp.vec3()
    B = wp.mat33()
    Bk = wp.mat33()
    vk_grid = wp.vec3()
    for a in range(3):
        for b in range(3):
            for c in range(3):
                weight = w[a, 0] * w[b, 1] * w[c, 2]
                dpos = (wp.vec3(float(a), float(b), float(c)) - fx) * dx
                i = base[0] + a
                j = base[1] + b
                k = base[2] + c
                gv = grid_velocity[body, i, j, k]
                new_v += weight * gv
                B += weight * wp.outer(gv, dpos)
                if use_kinematic:
                    gvk = kinematic_grid_velocity[field, i, j, k]
                    vk_grid += weight * gvk
                    Bk += weight * wp.outer(gvk, dpos)

    new_C = (4.0 * inv_dx * inv_dx) * B
    identity = wp.identity(n=3, dtype=float)
    new_F = F[p]
    if use_kinematic:
        Ck = (4.0 * inv_dx * inv_dx) * Bk
        new_F = (identity + dt * new_C) * wp.inverse(identity + dt * Ck) * new_F
        kinematic_C[p] = Ck
        if exact_kinematics != 0:
            new_v = new_v - vk_grid + kinematic_velocity[p]
    else:
        new_F = (identity + dt * new_C) * new_F
    if material[p] == MATERIAL_VON_MISES:
        new_F = von_mises_return(new_F, mu[p], yield_stress[p])
    F[p] = new_F

    speed = wp.length(new_v)  # checked before the wall stop below: a particle flung into a wall counts
    new_x = x[p] + dt * new_v
    # Leaving the grid's box is an escape; going below a ground plane inside the box is a contact.
    outside = new_x[1] > upper[1] or (new_x[1] < lower[1] and ground_y < lower[1])
    for d in range(0, 3, 2):
        if new_x[d] < lower[d] or new_x[d] > upper[d]:
            outside = True
    if outside:
        wp.atomic_add(escaped, 0, 1)
    clamped = wp.vec3(
        wp.clamp(new_x[0], lower[0], upper[0]),
        wp.clamp(new_x[1], wp.max(lower[1], ground_y), upper[1]),
        wp.clamp(new_x[2], lower[2], upper[2]),
    )
    for d in range(3):
        if clamped[d] != new_x[d] and new_v[d] * (new_x[d] - clamped[d]) > 0.0:
            new_v[d] = 0.0
    x[p] = clamped
    v[p] = new_v
    C[p] = new_C
    code = int(0)
    if not wp.isfinite(speed):
        code = HEALTH_VELOCITY
    elif not wp.isfinite(new_x):
        code = HEALTH_POSITION
    elif not wp.isfinite(new_F):
        code = HEALTH_DEFORMATION
    elif speed > max_speed:
        code = HEALTH_SPEED
    if code != 0:
        report_bad(health, health_speed, substep, p, code, speed)


@wp.kernel
def max_speed(v: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    p = wp.tid()
    wp.atomic_max(out, 0, wp.length(v[p]))


@wp.kernel
def find_nonfinite(
    x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), F: wp.array(dtype=wp.mat33), first_bad: wp.array(dtype=int)
):
    """``first_bad[0]`` <- the smallest index whose x, v or F is NaN/Inf (left as is when none)."""
    p = wp.tid()
    ok = wp.isfinite(x[p]) and wp.isfinite(v[p]) and wp.isfinite(F[p])
    if not ok:
        wp.atomic_min(first_bad, 0, p)


# --------------------------------------------------------------------------------------------
# Kinematic driver: per-bone Kabsch, incremental target pose, linear blend skinning.
# Joint indices are global over all avatars (each avatar's joints offset by its first joint).


@wp.kernel
def bone_sums(
    x: wp.array(dtype=wp.vec3),
    bone_particle: wp.array(dtype=int),
    bone_joint: wp.array(dtype=int),
    sums: wp.array(dtype=wp.vec3),
):
    """Sum current positions of bone particles per joint (for the centroids)."""
    b = wp.tid()
    wp.atomic_add(sums, bone_joint[b], x[bone_particle[b]])


@wp.kernel
def bone_covariance(
    x: wp.array(dtype=wp.vec3),
    bone_particle: wp.array(dtype=int),
    bone_joint: wp.array(dtype=int),
    bone_canonical: wp.array(dtype=wp.vec3),
    canonical_centroid: wp.array(dtype=wp.vec3),
    sums: wp.array(dtype=wp.vec3),
    counts: wp.array(dtype=int),
    covariance: wp.array(dtype=wp.mat33),
):
    """Cross-covariance ``H_j = sum (a - a_mean)(b - b_mean)^T`` of canonical ``a``, current ``b``."""
    bi = wp.tid()
    j = bone_joint[bi]
    b_mean = sums[j] / float(counts[j])
    a = bone_canonical[bi] - canonical_centroid[j]
    b = x[bone_particle[bi]] - b_mean
    wp.atomic_add(covariance, j, wp.outer(a, b))


@wp.func
def rotation_part(T: wp.mat44) -> wp.mat33:
    """The upper-left 3x3 block of a 4x4 transform."""
    return wp.mat33(T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2])


@wp.func
def rigid(R: wp.mat33, t: wp.vec3) -> wp.mat44:
    return wp.mat44(
        R[0, 0], R[0, 1], R[0, 2], t[0],
        R[1, 0], R[1, 1], R[1, 2], t[1],
        R[2, 0], R[2, 1], R[2, 2], t[2],
        0.0, 0.0, 0.0, 1.0,
    )


@wp.func
def rigid_inverse(T: wp.mat44) -> wp.mat44:
    R = rotation_part(T)
    Rt = wp.transpose(R)
    t = wp.vec3(T[0, 3], T[1, 3], T[2, 3])
    return rigid(Rt, -(Rt * t))


@wp.func
def rotation_angle(R: wp.mat33) -> float:
    """Angle of a rotation matrix [rad], robust near 0 and pi."""
    c = wp.clamp(0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0), -1.0, 1.0)
    s = 0.5 * wp.length(wp.vec3(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]))
    return wp.atan2(s, c)


@wp.kernel
def kabsch_solve(
    covariance: wp.array(dtype=wp.mat33),
    sums: wp.array(dtype=wp.vec3),
    counts: wp.array(dtype=int),
    canonical_centroid: wp.array(dtype=wp.vec3),
    commanded: wp.array(dtype=wp.mat44),
    max_deviation_rad: float,
    estimated: wp.array(dtype=wp.mat44),
):
    """Per joint with >= 3 bone particles: the rotation minimising ``sum |R a - b|^2`` and its translation.

    With Warp's SVD (``det U = det V = +1``, sign carried by the last singular value) the
    reflection-corrected Kabsch rotation is ``V U^T``. If ``max_deviation_rad > 0`` the rotation may
    differ from the one commanded for this frame (``commanded[j]``, the previous frame's target) by at
    most that angle: a bone whose particles were scattered by an impact cannot flip in one frame.
    The translation keeps the bone particles' centroid where it is.
    """
    j = wp.tid()
    if counts[j] >= 3:
        U = wp.mat33()
        s = wp.vec3()
        V = wp.mat33()
        wp.svd3(covariance[j], U, s, V)
        R = V * wp.transpose(U)
        if max_deviation_rad > 0.0:
            C = commanded[j]
            Rc = rotation_part(C)
            relative = wp.transpose(Rc) * R
            angle = rotation_angle(relative)
            if angle > max_deviation_rad:
                q = wp.quat_from_matrix(relative)
                R = Rc * wp.quat_to_matrix(wp.quat_slerp(wp.quat_identity(), q, max_deviation_rad / angle))
        b_mean = sums[j] / float(counts[j])
        estimated[j] = rigid(R, b_mean - R * canonical_centroid[j])


@wp.kernel
def next_pose(
    estimated: wp.array(dtype=wp.mat44),
    counts: wp.array(dtype=int),
    parents: wp.array(dtype=int),
    heads: wp.array(dtype=wp.vec3),
    attach_to_parent: int,
    tracking_gain: float,
    target: wp.array2d(dtype=wp.mat44),
    frame: int,
    num_joints: int,
    current: wp.array(dtype=wp.mat44),
    following: wp.array(dtype=wp.mat44),
):
    """One thread walks the joints in topological order.

    ``current[j]``: the Kabsch estimate of joint ``j``, or for a joint without bone particles its
    target pose relative to its parent's estimate. With ``attach_to_parent`` a child joint keeps its
    recovered rotation but its pivot (canonical head ``heads[j]``) is put where the parent's
    transform carries it, so the recovered skeleton stays connected. ``following[j] = current[j] @
    target_t[j]^-1 @ target_t+1[j]``: the target's incremental transform applied in the joint's
    canonical frame. With ``tracking_gain`` g > 0 the recovered rotation is first turned the fraction g
    of the way back to the target's (slerp), and the root's translation likewise: the skeleton's
    deviation from the target pose then decays by (1 - g) per frame, like a muscle that pulls the
    body back to its pose (g = 0 keeps every deviation, as the paper does).
    """
    for j in range(num_joints):
        cur = estimated[j]
        parent = parents[j]
        if counts[j] >= 3 and tracking_gain > 0.0:
            T = target[frame, j]
            Rt = rotation_part(T)
            Re = rotation_part(cur)
            q = wp.quat_from_matrix(wp.transpose(Re) * Rt)
            R = Re * wp.quat_to_matrix(wp.quat_slerp(wp.quat_identity(), q, tracking_gain))
            # keep the bone particles' centroid's image consistent: rotate about the joint's pivot
            pivot = wp.transform_point(cur, heads[j])
            if parent < 0:
                pivot = pivot + tracking_gain * (wp.transform_point(T, heads[j]) - pivot)
            cur = rigid(R, pivot - R * heads[j])
        if counts[j] < 3:
            if parent < 0:
                cur = target[frame, j]
            else:
                cur = current[parent] * rigid_inverse(target[frame, parent]) * target[frame, j]
        elif parent >= 0 and attach_to_parent != 0:
            R = rotation_part(cur)
            pivot = wp.transform_point(current[parent], heads[j])
            cur = rigid(R, pivot - R * heads[j])
        current[j] = cur
        following[j] = cur * rigid_inverse(target[frame, j]) * target[frame + 1, j]


@wp.func
def blend(
    transforms: wp.array(dtype=wp.mat44),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    p: int,
    point: wp.vec3,
) -> wp.vec3:
    out = wp.vec3()
    for k in range(skin_indices.shape[1]):
        out += skin_weights[p, k] * wp.transform_point(transforms[skin_indices[p, k]], point)
    return out


@wp.kernel
def lbs(
    transforms: wp.array(dtype=wp.mat44),
    canonical: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    out: wp.array(dtype=wp.vec3),
):
    """Linear blend skinning: ``out[p] = sum_k w_pk transforms[idx_pk] @ canonical[p]``."""
    p = wp.tid()
    out[p] = blend(transforms, skin_indices, skin_weights, p, canonical[p])


@wp.func
def driven_velocity(v: wp.vec3, vk_old: wp.vec3, vk_new: wp.vec3, scale: float, damping: float) -> wp.vec3:
    """A driven particle's velocity after its commanded velocity changes from ``vk_old`` to ``vk_new``:
    the physical response ``v - vk_old`` kept (less the fraction ``damping``), plus ``scale`` of the change."""
    return vk_old + (1.0 - damping) * (v - vk_old) + scale * (vk_new - vk_old)


@wp.kernel
def kinematic_velocity_update(
    current: wp.array(dtype=wp.mat44),
    following: wp.array(dtype=wp.mat44),
    driven_particle: wp.array(dtype=int),
    canonical: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    pose_recovery_alpha: wp.array(dtype=float),
    kinematic_scale: wp.array(dtype=float),
    response_damping: float,
    inv_frame_dt: float,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    kinematic_velocity: wp.array(dtype=wp.vec3),
    recovery_velocity: wp.array(dtype=wp.vec3),
):
    """``v_k = (x_next - (1 - a) x_kin,now - a x_sim,now) / frame_dt``; ``v += s (v_k,new - v_k,old)``.

    ``a`` is per driven particle (e.g. 1 for bone particles: they return onto their bone's rigid fit).
    ``s = kinematic_scale`` (1 - attenuation) weakens the drive of a region (the paper's soft belly):
    its particles get only ``s`` of the commanded change of velocity, while ``kinematic_velocity``
    (what the kinematic grid sees) keeps the full commanded motion. The lag then shows up as
    ``grad v != grad v_k`` in the decoupled F update, i.e. as elastic stress that pulls the region
    along with its neighbours. ``recovery_velocity[d]`` receives the pose-recovery part
    ``a (x_kin,now - x_sim,now) / frame_dt`` (held over the frame by the per-substep interpolation).
    ``response_damping`` (b in [0, 1)) removes that fraction of the physical response ``v - v_k,old``
    first: with b = 0 (the paper) a response persists until stress undoes it.
    """
    d = wp.tid()
    p = driven_particle[d]
    x_now = blend(current, skin_indices, skin_weights, d, canonical[d])
    x_next = blend(following, skin_indices, skin_weights, d, canonical[d])
    a = pose_recovery_alpha[d]
    vk = (x_next - (1.0 - a) * x_now - a * x[p]) * inv_frame_dt
    v[p] = driven_velocity(v[p], kinematic_velocity[p], vk, kinematic_scale[d], response_damping)
    kinematic_velocity[p] = vk
    recovery_velocity[d] = (a * inv_frame_dt) * (x_now - x[p])


@wp.func
def partial_increment(D: wp.mat44, pivot: wp.vec3, s: float) -> wp.mat44:
    """The fraction ``s`` in [0, 1] of the rigid increment ``D``: its rotation slerped about ``pivot``,
    the pivot's image moved on the straight line from ``pivot`` to ``D pivot``. ``s = 1`` gives ``D``;
    a rotation about ``pivot`` is followed along its arc."""
    q = wp.quat_from_matrix(rotation_part(D))
    R = wp.quat_to_matrix(wp.quat_slerp(wp.quat_identity(), q, s))
    moved = pivot + s * (wp.transform_point(D, pivot) - pivot)
    return rigid(R, moved - R * pivot)


@wp.kernel
def interpolate_transforms(
    current: wp.array(dtype=wp.mat44),
    following: wp.array(dtype=wp.mat44),
    parents: wp.array(dtype=int),
    pivots: wp.array(dtype=wp.vec3),
    num_joints: int,
    s0: float,
    s1: float,
    out0: wp.array(dtype=wp.mat44),
    out1: wp.array(dtype=wp.mat44),
):
    """Each joint's transform at fractions ``s0`` and ``s1`` of the frame (one thread walks the
    joints in topological order, like ``next_pose``).

    A root moves by ``current @ partial_increment(current^-1 @ following, pivot, s)``. A child
    composes its parent's interpolated transform with its own local (parent-relative) motion,
    ``A = current_p^-1 current_j`` at the frame's start and ``B = following_p^-1 following_j`` at its
    end, interpolated about its pivot: ``T_j(s) = T_p(s) @ A @ partial_increment(A^-1 B, pivot_j, s)``.
    So a joint rotating about its head while its parent turns follows both arcs, and ``s = 0`` and
    ``s = 1`` give ``current`` and ``following`` exactly.
    """
    for j in range(num_joints):
        parent = parents[j]
        cur = current[j]
        if parent < 0:
            D = rigid_inverse(cur) * following[j]
            out0[j] = cur * partial_increment(D, pivots[j], s0)
            out1[j] = cur * partial_increment(D, pivots[j], s1)
        else:
            A = rigid_inverse(current[parent]) * cur
            B = rigid_inverse(following[parent]) * following[j]
            D = rigid_inverse(A) * B
            out0[j] = out0[parent] * A * partial_increment(D, pivots[j], s0)
            out1[j] = out1[parent] * A * partial_increment(D, pivots[j], s1)


@wp.kernel
def kinematic_velocity_substep(
    start: wp.array(dtype=wp.mat44),
    end: wp.array(dtype=wp.mat44),
    driven_particle: wp.array(dtype=int),
    canonical: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    kinematic_scale: wp.array(dtype=float),
    recovery_velocity: wp.array(dtype=wp.vec3),
    inv_dt: float,
    v: wp.array(dtype=wp.vec3),
    kinematic_velocity: wp.array(dtype=wp.vec3),
):
    """Per-substep ``v_k = (LBS(end) - LBS(start)) / dt + recovery``; ``v += s (v_k,new - v_k,old)``
    (``s = kinematic_scale``, see ``kinematic_velocity_update``)."""
    d = wp.tid()
    p = driven_particle[d]
    x0 = blend(start, skin_indices, skin_weights, d, canonical[d])
    x1 = blend(end, skin_indices, skin_weights, d, canonical[d])
    vk = inv_dt * (x1 - x0) + recovery_velocity[d]
    v[p] = driven_velocity(v[p], kinematic_velocity[p], vk, kinematic_scale[d], 0.0)
    kinematic_velocity[p] = vk


@wp.func
def polar_rotation(A: wp.mat33) -> wp.mat33:
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(A, U, s, V)
    return U * wp.transpose(V)


@wp.kernel
def deformed_covariances(
    F: wp.array(dtype=wp.mat33),
    particle: wp.array(dtype=int),
    rest_covariance: wp.array(dtype=wp.mat33),
    transforms: wp.array(dtype=wp.mat44),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    use_skinning_rotation: int,
    covariance: wp.array(dtype=wp.mat33),
    rotation: wp.array(dtype=wp.mat33),
):
    """``Sigma = M Sigma_0 M^T`` with ``M = F`` or ``M = F R_lbs`` (decoupled: F excludes the pose).

    ``R_lbs`` is the rotation (polar factor) of the blended linear part of the skinning transforms.
    ``rotation`` receives the rotation of ``M`` (for rotating SH view directions).
    """
    g = wp.tid()
    M = F[particle[g]]
    if use_skinning_rotation != 0:
        A = wp.mat33()
        for k in range(skin_indices.shape[1]):
            T = transforms[skin_indices[g, k]]
            A += skin_weights[g, k] * rotation_part(T)
        M = M * polar_rotation(A)
    covariance[g] = M * rest_covariance[g] * wp.transpose(M)
    rotation[g] = polar_rotation(M)


@wp.kernel
def evaluate_stress(
    F: wp.array(dtype=wp.mat33),
    mu: float,
    lam: float,
    material: int,
    out: wp.array(dtype=wp.mat33),
):
    """Kirchhoff stress of ``material`` for each ``F`` (tests and diagnostics)."""
    i = wp.tid()
    out[i] = kirchhoff_stress(F[i], mu, lam, material)


@wp.kernel
def evaluate_return_mapping(
    F: wp.array(dtype=wp.mat33),
    mu: float,
    yield_stress: float,
    out: wp.array(dtype=wp.mat33),
):
    """``von_mises_return`` of each ``F`` (tests and diagnostics)."""
    i = wp.tid()
    out[i] = von_mises_return(F[i], mu, yield_stress)
