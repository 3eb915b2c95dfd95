"""Active grid region: the node box each grid field's particles wrote in the latest P2G, and the kernels that
find, reset and clear them.

Boxes of grid nodes are rows of six ints, ``(lo_i, lo_j, lo_k, hi_i, hi_j, hi_k)`` inclusive; a box with
``hi < lo`` is empty. Row ``f`` is physics field ``f``'s box (``f < B``, the physics fields), row ``B + g``
kinematic field ``g``'s: every field is zero outside its own box, so the grid work of a scene of many bodies
follows each body's box, not the box around all of them. P2G finds the boxes (``fold_block_boxes``, reduced per
thread block, on CUDA; per particle on the CPU), ``clear_region`` / ``clear_region_box`` zero each field inside
its box, ``region_reset`` (or ``clear_region_box`` on the way) empties the rows of the other of two buffers for
the next P2G (``MPMSolver.clear_grids``).
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

from .structs import Grids, ParticleModel, ParticleState

REGION_EMPTY_LO = 2147483647
REGION_EMPTY_HI = -1


@wp.func
def empty_row(region: wp.array2d(dtype=int), r: int):
    for d in range(3):
        region[r, d] = REGION_EMPTY_LO
        region[r, d + 3] = REGION_EMPTY_HI


@wp.kernel
def region_reset(region: wp.array2d(dtype=int), first_row: int):
    """Empty row ``first_row + tid`` of ``region``; launched over the rows to empty (on the CPU, before P2G
    folds the boxes into them)."""
    empty_row(region, first_row + wp.tid())


@wp.func
def in_region(region: wp.array2d(dtype=int), row: int, i: int, j: int, k: int) -> bool:
    """Whether node ``(i, j, k)`` lies in the box ``region[row]`` (never for an empty box)."""
    return (region[row, 0] <= i and i <= region[row, 3] and region[row, 1] <= j and j <= region[row, 4]
            and region[row, 2] <= k and k <= region[row, 5])


@wp.func
def in_any_region(region: wp.array2d(dtype=int), rows: int, i: int, j: int, k: int) -> bool:
    """Whether node ``(i, j, k)`` lies in one of the boxes ``region[0:rows]``."""
    for r in range(rows):
        if in_region(region, r, i, j, k):
            return True
    return False


@wp.func
def box_count(region: wp.array2d(dtype=int), row: int) -> int:
    """Nodes in the box ``region[row]`` (0 when empty)."""
    ni = region[row, 3] - region[row, 0] + 1
    nj = region[row, 4] - region[row, 1] + 1
    nk = region[row, 5] - region[row, 2] + 1
    if ni <= 0 or nj <= 0 or nk <= 0:
        return 0
    return ni * nj * nk


@wp.func
def box_node(region: wp.array2d(dtype=int), row: int, n: int) -> wp.vec3i:
    """Node ``n`` of the box ``region[row]`` in row-major order (k fastest: neighbouring threads of a
    box-strided launch take neighbouring nodes)."""
    nj = region[row, 4] - region[row, 1] + 1
    nk = region[row, 5] - region[row, 2] + 1
    return wp.vec3i(region[row, 0] + n // (nj * nk), region[row, 1] + (n // nk) % nj, region[row, 2] + n % nk)


@wp.func
def clear_node(region: wp.array2d(dtype=int), num_kinematic_fields: int, node: wp.array4d(dtype=wp.vec4),
               kinematic_node: wp.array4d(dtype=wp.vec4), i: int, j: int, k: int):
    """Zero each physics field at node ``(i, j, k)`` if the node lies in that field's box, and each kinematic
    field (with kinematic grids) if it lies in its box."""
    physics_fields = node.shape[0]
    for f in range(physics_fields):
        if in_region(region, f, i, j, k):
            node[f, i, j, k] = wp.vec4()
    for g in range(num_kinematic_fields):
        if in_region(region, physics_fields + g, i, j, k):
            kinematic_node[g, i, j, k] = wp.vec4()


@wp.kernel
def clear_region(
    region: wp.array2d(dtype=int),
    offset: wp.vec3i,
    num_kinematic_fields: int,
    node: wp.array4d(dtype=wp.vec4),
    kinematic_node: wp.array4d(dtype=wp.vec4),
):
    """``clear_node`` at node ``offset + tid``. Launched (on the CPU) over a box holding every row's box."""
    a, b, c = wp.tid()
    clear_node(region, num_kinematic_fields, node, kinematic_node, a + offset[0], b + offset[1], c + offset[2])


@wp.kernel
def clear_region_box(
    region: wp.array2d(dtype=int),
    num_kinematic_fields: int,
    stride: int,
    node: wp.array4d(dtype=wp.vec4),
    kinematic_node: wp.array4d(dtype=wp.vec4),
    next_region: wp.array2d(dtype=int),
):
    """Zero each field inside its own box as the boxes are on the device: ``stride`` threads whatever the boxes,
    thread ``tid`` taking nodes ``tid, tid + stride, ...`` of each field's box (``box_node``). A fixed launch a
    CUDA graph replays; its cost follows the fields' boxes, not the box around them. Empties the rows of
    ``next_region`` (the other buffer, which the coming P2G folds its boxes into) on the way, so that takes no
    launch of its own."""
    tid = wp.tid()
    if tid < next_region.shape[0]:
        empty_row(next_region, tid)
    physics_fields = node.shape[0]
    for f in range(physics_fields):
        for n in range(tid, box_count(region, f), stride):
            ijk = box_node(region, f, n)
            node[f, ijk[0], ijk[1], ijk[2]] = wp.vec4()
    for g in range(num_kinematic_fields):
        row = physics_fields + g
        for n in range(tid, box_count(region, row), stride):
            ijk = box_node(region, row, n)
            kinematic_node[g, ijk[0], ijk[1], ijk[2]] = wp.vec4()


@wp.func
def fold_box(region: wp.array2d(dtype=int), row: int, lo: wp.vec3i, hi: wp.vec3i):
    for d in range(3):
        wp.atomic_min(region, row, d, lo[d])
        wp.atomic_max(region, row, d + 3, hi[d])


@wp.func
def stencil_box(base: wp.vec3i, node: wp.array4d(dtype=wp.vec4)):
    """The nodes of a stencil with base node ``base`` (base + 0..2 per axis), clamped to the grid, as ``lo, hi``."""
    lo = wp.vec3i()
    hi = wp.vec3i()
    for d in range(3):
        top = node.shape[d + 1] - 1
        lo[d] = wp.clamp(base[d], 0, top)
        hi[d] = wp.clamp(base[d] + 2, 0, top)
    return lo, hi


@wp.func
def particle_box(model: ParticleModel, state: ParticleState, grids: Grids, num_kinematic_fields: int, p: int):
    """Particle ``p``'s stencil box (base node + 0..2 per axis, clamped to the grid) as ``lo, hi``, its physics
    field and its kinematic field (-1: none, or no kinematic grids in use); an empty box and field -1 for a
    particle that does not count (past the end, its body not live, or its position not finite)."""
    lo = wp.vec3i(REGION_EMPTY_LO, REGION_EMPTY_LO, REGION_EMPTY_LO)
    hi = wp.vec3i(REGION_EMPTY_HI, REGION_EMPTY_HI, REGION_EMPTY_HI)
    field = int(-1)
    kinematic = int(-1)
    if p < state.x.shape[0]:
        x = state.x[p]
        if state.body_live[model.body[p]] == 1 and wp.isfinite(x):
            xg = (x - grids.origin) * grids.inv_dx
            base = wp.vec3i(int(wp.floor(xg[0] - 0.5)), int(wp.floor(xg[1] - 0.5)), int(wp.floor(xg[2] - 0.5)))
            lo, hi = stencil_box(base, grids.node)
            field = model.contact_field[p]
            if num_kinematic_fields > 0:
                kinematic = model.kinematic_field[p]
    return lo, hi, field, kinematic


@wp.func
def fold_block_boxes(model: ParticleModel, state: ParticleState, grids: Grids, num_kinematic_fields: int,
                     region: wp.array2d(dtype=int), p: int, fold_physics: bool, fold_kinematic: bool):
    """Fold each live particle's stencil box (base node + 0..2 per axis, clamped to the grid) into the row of its
    physics field (``fold_physics``) and, with kinematic grids, of its kinematic field (``fold_kinematic``). Per
    thread block the box is reduced in shared memory; a block whose particles all feed one field (particles are
    stored body by body, so nearly every block) folds it into that row with one set of atomics, any other block
    particle by particle. Called by every thread of a launch over the particle count rounded up to whole blocks,
    before any thread leaves (the reductions are block-wide); live particles with a finite position count
    (``particle_box``). CUDA's P2G calls it (``transfer.p2g``'s ``REGION_BLOCKS``); on the CPU P2G folds each
    particle's box itself (``REGION_PARTICLES``), cheaper there than the reductions.

    Returns the block's box ``lo, hi`` (the same in every thread), the one physics field of its counted particles
    (-1: none, or several) and their one kinematic field (-1: none of them on one, or no kinematic grids in use;
    -2: several, or some on one and some not)."""
    physics_fields = grids.node.shape[0]
    lo, hi, field, kinematic = particle_box(model, state, grids, num_kinematic_fields, p)
    block_lo = wp.vec3i()
    block_hi = wp.vec3i()
    for d in range(3):
        block_lo[d] = wp.tile_extract(wp.tile_min(wp.tile(lo[d])), 0)
        block_hi[d] = wp.tile_extract(wp.tile_max(wp.tile(hi[d])), 0)
    # the block's fields: the smallest and largest of its counted particles (an uncounted one neither)
    first_field = wp.tile_extract(wp.tile_min(wp.tile(wp.where(field >= 0, field, REGION_EMPTY_LO))), 0)
    last_field = wp.tile_extract(wp.tile_max(wp.tile(field)), 0)
    counted = lo[0] <= hi[0]
    lane = p % wp.block_dim()
    if fold_physics:
        if first_field == last_field:
            if lane == 0:
                fold_box(region, first_field, block_lo, block_hi)
        elif counted:
            fold_box(region, field, lo, hi)
    block_field = wp.where(first_field == last_field, first_field, -1)
    block_kinematic = int(-1)
    if num_kinematic_fields > 0:
        # -1 (a counted particle on no kinematic grid) takes part in the minimum, so a block is one kinematic
        # field's only if each of its counted particles feeds that field
        first_kinematic = wp.tile_extract(wp.tile_min(wp.tile(wp.where(counted, kinematic, REGION_EMPTY_LO))), 0)
        last_kinematic = wp.tile_extract(wp.tile_max(wp.tile(kinematic)), 0)
        block_kinematic = wp.where(first_kinematic == last_kinematic, first_kinematic, -2)
        if fold_kinematic:
            if first_kinematic == last_kinematic and first_kinematic >= 0:
                if lane == 0:
                    fold_box(region, physics_fields + first_kinematic, block_lo, block_hi)
            elif last_kinematic >= 0 and kinematic >= 0:
                fold_box(region, physics_fields + kinematic, lo, hi)
    return block_lo, block_hi, block_field, block_kinematic
