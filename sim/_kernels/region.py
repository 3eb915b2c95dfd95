"""Active grid region: node boxes written by P2G, and the kernels that reset, reduce and clear them.

Boxes of grid nodes are rows of six ints, ``(lo_i, lo_j, lo_k, hi_i, hi_j, hi_k)`` inclusive; a box with
``hi < lo`` is empty. ``transfer.p2g`` folds each particle's stencil box into ``REGION_SLOTS`` slots,
``region_reduce`` combines them into the rows, ``clear_region`` zeroes the grids inside the rows.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

from .structs import Grids, ParticleModel, ParticleState

REGION_PHYSICS = 0  # row of the nodes the latest P2G wrote on the physics grid (grid work is limited to it)
REGION_KINEMATIC = 1  # row of the nodes the latest P2G that fed the kinematic grids wrote on them
REGION_ROWS = 2
REGION_SLOTS = 64  # P2G folds particle p into slot p % REGION_SLOTS first (spreads the atomics' contention)
REGION_EMPTY_LO = 2147483647
REGION_EMPTY_HI = -1
REGION_BLOCK = 256  # threads per block of ``region_from_particles`` (one reduction, one set of atomics each)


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


@wp.func
def clear_node(region: wp.array2d(dtype=int), num_kinematic_fields: int, node: wp.array4d(dtype=wp.vec4),
               kinematic_node: wp.array4d(dtype=wp.vec4), i: int, j: int, k: int):
    """Zero every physics field at node ``(i, j, k)`` if it lies in the physics box, and every kinematic
    field (with kinematic grids) if it lies in the kinematic box."""
    if in_region(region, REGION_PHYSICS, i, j, k):
        for f in range(node.shape[0]):
            node[f, i, j, k] = wp.vec4()
    if num_kinematic_fields > 0:
        if in_region(region, REGION_KINEMATIC, i, j, k):
            for f in range(num_kinematic_fields):
                kinematic_node[f, i, j, k] = wp.vec4()


@wp.kernel
def clear_region(
    region: wp.array2d(dtype=int),
    offset: wp.vec3i,
    num_kinematic_fields: int,
    node: wp.array4d(dtype=wp.vec4),
    kinematic_node: wp.array4d(dtype=wp.vec4),
):
    """``clear_node`` at node ``offset + tid``. Launched over the whole grid (``offset`` 0) or over a box
    holding both rows."""
    a, b, c = wp.tid()
    clear_node(region, num_kinematic_fields, node, kinematic_node, a + offset[0], b + offset[1], c + offset[2])


@wp.func
def box_lo(region: wp.array2d(dtype=int), num_kinematic_fields: int, d: int) -> int:
    lo = region[REGION_PHYSICS, d]
    if num_kinematic_fields > 0:
        lo = wp.min(lo, region[REGION_KINEMATIC, d])
    return lo


@wp.func
def box_hi(region: wp.array2d(dtype=int), num_kinematic_fields: int, d: int) -> int:
    hi = region[REGION_PHYSICS, d + 3]
    if num_kinematic_fields > 0:
        hi = wp.max(hi, region[REGION_KINEMATIC, d + 3])
    return hi


@wp.func
def box_node(lo: wp.vec3i, nj: int, nk: int, n: int) -> wp.vec3i:
    """Node ``n`` of a box with corner ``lo`` and ``nj x nk`` nodes per x slice, in row-major order (k fastest:
    neighbouring threads of a box-strided launch take neighbouring nodes)."""
    return wp.vec3i(lo[0] + n // (nj * nk), lo[1] + (n // nk) % nj, lo[2] + n % nk)


@wp.kernel
def clear_region_box(
    region: wp.array2d(dtype=int),
    num_kinematic_fields: int,
    stride: int,
    node: wp.array4d(dtype=wp.vec4),
    kinematic_node: wp.array4d(dtype=wp.vec4),
):
    """``clear_region`` over the box holding both rows, sized on the device: ``stride`` threads whatever
    the box, thread ``tid`` taking its nodes ``tid, tid + stride, ...`` (``box_node``), each cleared by
    ``clear_node`` (a fixed launch a CUDA graph replays; its cost follows the box)."""
    tid = wp.tid()
    lo = wp.vec3i(box_lo(region, num_kinematic_fields, 0), box_lo(region, num_kinematic_fields, 1),
                  box_lo(region, num_kinematic_fields, 2))
    nj = box_hi(region, num_kinematic_fields, 1) - lo[1] + 1
    nk = box_hi(region, num_kinematic_fields, 2) - lo[2] + 1
    count = (box_hi(region, num_kinematic_fields, 0) - lo[0] + 1) * nj * nk
    if nj <= 0 or nk <= 0 or count <= 0:
        return
    for n in range(tid, count, stride):
        ijk = box_node(lo, nj, nk, n)
        clear_node(region, num_kinematic_fields, node, kinematic_node, ijk[0], ijk[1], ijk[2])


@wp.kernel
def region_from_particles(model: ParticleModel, state: ParticleState, grids: Grids, num_kinematic_fields: int,
                          region: wp.array2d(dtype=int)):
    """The box P2G's stencils write (what ``p2g`` with ``track_region`` folds into the slots), reduced per
    block of ``REGION_BLOCK`` particles in shared memory and folded into the rows with one set of atomics
    per block instead of one per particle (on CUDA; a CPU block is one lane, so there it is one per particle).
    Launched over the particle count rounded up to whole blocks; live particles with a finite position count."""
    p = wp.tid()
    shape = wp.vec3i(grids.node.shape[1], grids.node.shape[2], grids.node.shape[3])
    lo = wp.vec3i(REGION_EMPTY_LO, REGION_EMPTY_LO, REGION_EMPTY_LO)
    hi = wp.vec3i(REGION_EMPTY_HI, REGION_EMPTY_HI, REGION_EMPTY_HI)
    if p < state.x.shape[0]:
        x = state.x[p]
        if state.body_live[model.body[p]] == 1 and wp.isfinite(x):
            xg = (x - grids.origin) * grids.inv_dx
            for d in range(3):
                base = int(wp.floor(xg[d] - 0.5))
                lo[d] = wp.clamp(base, 0, shape[d] - 1)
                hi[d] = wp.clamp(base + 2, 0, shape[d] - 1)
    lane = p % wp.block_dim()
    for d in range(3):
        block_lo = wp.tile_extract(wp.tile_min(wp.tile(lo[d])), 0)
        block_hi = wp.tile_extract(wp.tile_max(wp.tile(hi[d])), 0)
        if lane == 0 and block_hi >= block_lo:
            wp.atomic_min(region, REGION_PHYSICS, d, block_lo)
            wp.atomic_max(region, REGION_PHYSICS, d + 3, block_hi)
            if num_kinematic_fields > 0:
                wp.atomic_min(region, REGION_KINEMATIC, d, block_lo)
                wp.atomic_max(region, REGION_KINEMATIC, d + 3, block_hi)
