"""Grid update: momentum to velocity on the physics and kinematic grids, multi-field contact, ground
and walls. Grids are node-centred: node ``(i, j, k)`` sits at ``origin + dx * (i, j, k)``; each field's
node is a ``vec4`` (momentum, then velocity, in xyz; mass in w: ``structs.Grids``).
Units: metres, seconds, kilograms.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

from .region import box_count, box_node, in_any_region, in_region
from .structs import Grids, StepParams, node_value, node_xyz

# Ground / wall behaviour codes.
BOUNDARY_SLIP = 0  # remove the inward normal velocity, keep the tangential one (Coulomb friction)
BOUNDARY_STICKY = 1  # zero the whole velocity on contact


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
def mass_gradient(node: wp.array4d(dtype=wp.vec4), f: int, i: int, j: int, k: int, shape: wp.vec3i) -> wp.vec3:
    """Central-difference gradient of field ``f``'s nodal mass (one-sided at the grid's edge)."""
    i0 = wp.max(i - 1, 0)
    i1 = wp.min(i + 1, shape[0] - 1)
    j0 = wp.max(j - 1, 0)
    j1 = wp.min(j + 1, shape[1] - 1)
    k0 = wp.max(k - 1, 0)
    k1 = wp.min(k + 1, shape[2] - 1)
    return wp.vec3(
        (node[f, i1, j, k][3] - node[f, i0, j, k][3]) / float(wp.max(i1 - i0, 1)),
        (node[f, i, j1, k][3] - node[f, i, j0, k][3]) / float(wp.max(j1 - j0, 1)),
        (node[f, i, j, k1][3] - node[f, i, j, k0][3]) / float(wp.max(k1 - k0, 1)),
    )


@wp.func
def field_node(node: wp.array4d(dtype=wp.vec4), region: wp.array2d(dtype=int), row: int, f: int, i: int, j: int,
               k: int) -> wp.vec4:
    """Field ``f``'s node ``(i, j, k)``, read only inside the field's box ``region[row]`` (outside it the field is
    zero: ``clear_region``)."""
    if in_region(region, row, i, j, k):
        return node[f, i, j, k]
    return wp.vec4()


@wp.func
def update_node(grids: Grids, params: StepParams, num_kinematic_fields: int, region: wp.array2d(dtype=int), i: int,
                j: int, k: int):
    """``grid_update``'s work at node ``(i, j, k)`` (its docstring says what); a field is read and written only
    inside its box ``region[f]`` (a kinematic field ``g``: ``region[B + g]``)."""
    node, kinematic_node, kinematic_body = grids.node, grids.kinematic_node, grids.kinematic_body
    origin, dx, ground_y = grids.origin, grids.dx, params.ground_y
    ground_friction, ground_mode, wall_cells = params.ground_friction, params.ground_mode, params.wall_cells
    contact_friction = params.contact_friction
    num_bodies = node.shape[0]
    shape = wp.vec3i(node.shape[1], node.shape[2], node.shape[3])
    total_mass = float(0.0)
    total_momentum = wp.vec3()
    occupied = int(0)
    for f in range(num_bodies):
        q = field_node(node, region, f, f, i, j, k)
        if q[3] > 0.0:
            total_mass += q[3]
            total_momentum += node_xyz(q)
            occupied += 1
    on_ground = origin[1] + dx * float(j) <= ground_y
    num_kinematic = int(0)
    if params.ground_on_response != 0:
        num_kinematic = num_kinematic_fields
    total_gradient = wp.vec3()
    if occupied > 1:
        for f in range(num_bodies):
            total_gradient += mass_gradient(node, f, i, j, k, shape)
    for f in range(num_bodies):
        q = field_node(node, region, f, f, i, j, k)
        m = q[3]
        if m > 0.0:
            momentum = node_xyz(q)
            vel = momentum / m
            if occupied > 1:
                v_cm = total_momentum / total_mass
                # Outward normal of body f toward the others: grad(m_others) - grad(m_f). With two
                # bodies the normals are exactly opposite, so the correction conserves momentum.
                grad = total_gradient - 2.0 * mass_gradient(node, f, i, j, k, shape)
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
                        wp.atomic_add(grids.contact_impulse, f, m * vel - momentum)
            if on_ground:
                v_ref = wp.vec3()
                for kf in range(num_kinematic):
                    if kinematic_body[kf] == f:
                        v_ref += node_xyz(field_node(kinematic_node, region, num_bodies + kf, kf, i, j, k)) / m
                vel = v_ref + ground_contact(vel - v_ref, wp.vec3(0.0, 1.0, 0.0), ground_friction, ground_mode)
            vel = wall_contact(vel, i, j, k, shape, wall_cells)
            node[f, i, j, k] = node_value(vel, m)
    for f in range(num_kinematic_fields):
        if in_region(region, num_bodies + f, i, j, k):
            qk = kinematic_node[f, i, j, k]
            mk = qk[3]
            if params.kinematic_mass_shared != 0:
                mk = node[f, i, j, k][3]  # kinematic field f holds exactly contact field f's particles
            if mk > 0.0:
                kinematic_node[f, i, j, k] = node_value(node_xyz(qk) / mk, qk[3])


@wp.kernel
def grid_update(
    grids: Grids,
    params: StepParams,
    num_kinematic_fields: int,
    offset: wp.vec3i,
    check_region: int,
    region: wp.array2d(dtype=int),
):
    """Turn grid momentum into velocity in place (every field, both grids); contact; ground and walls.

    Thread ``tid`` updates node ``offset + tid``; with ``check_region`` only if it lies in a physics
    field's box ``region[f]`` (the nodes the latest P2G wrote): every node outside them has no mass on
    either grid, where this update would do nothing. Without ``active_region`` every row is the whole grid.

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
    freely, so there is no tension between bodies. The momentum this projection gives body ``f`` at
    the node, ``m_f (v_f,after - v_f,before)`` (before the ground and the walls), is added to
    ``grids.contact_impulse[f]``; with two bodies the normals are opposite and the two bodies' shares
    cancel, so what one body receives the other loses. The kinematic grids get no boundary conditions:
    they carry the commanded motion only.
    """
    a, b, c = wp.tid()
    i = a + offset[0]
    j = b + offset[1]
    k = c + offset[2]
    if check_region != 0:
        if not in_any_region(region, grids.node.shape[0], i, j, k):
            return
    update_node(grids, params, num_kinematic_fields, region, i, j, k)


@wp.kernel
def grid_update_box(
    grids: Grids,
    params: StepParams,
    num_kinematic_fields: int,
    region: wp.array2d(dtype=int),
    stride: int,
):
    """``grid_update`` over the physics fields' boxes as they are on the device, each node once: a launch of
    ``stride`` threads whatever the boxes, thread ``tid`` taking nodes ``tid, tid + stride, ...`` of each box
    (``box_node``) that no earlier box holds. A fixed launch the boxes size on the device: a CUDA graph replays
    it, and its cost follows the fields' boxes, not the grid or the box around them."""
    tid = wp.tid()
    for f in range(grids.node.shape[0]):
        for n in range(tid, box_count(region, f), stride):
            ijk = box_node(region, f, n)
            if not in_any_region(region, f, ijk[0], ijk[1], ijk[2]):
                update_node(grids, params, num_kinematic_fields, region, ijk[0], ijk[1], ijk[2])


@wp.kernel
def fold_contact_impulse(part: wp.array(dtype=wp.vec3), total: wp.array(dtype=wp.vec3)):
    """Add a CPU slab's contact impulses (``grid_update`` on part of the box) into the solver's, and zero the
    slab's; one thread per physics field."""
    f = wp.tid()
    total[f] = total[f] + part[f]
    part[f] = wp.vec3()
