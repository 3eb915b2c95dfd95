"""Particle-grid transfers (MLS-MPM / APIC, quadratic B-splines): P2G with stress, G2P with the F
update, plastic return mapping and the device-side health check; per-particle scans.

Units: metres, seconds, kilograms, pascals. Node ``(i, j, k)`` sits at ``origin + dx * (i, j, k)``.
"""

from __future__ import annotations

import os
import warnings

import warp as wp

wp.set_module_options({"enable_backward": False})

from .constitutive import MATERIAL_VON_MISES, kirchhoff_stress, von_mises_return
from .region import fold_block_boxes, fold_box, stencil_box
from .structs import Grids, Health, ParticleModel, ParticleState, StepParams, node_value, node_xyz

# Health-check codes (``g2p`` records the first bad particle of a frame; see ``report_bad``).
HEALTH_POSITION = 1  # non-finite x
HEALTH_VELOCITY = 2  # non-finite v
HEALTH_DEFORMATION = 3  # non-finite F
HEALTH_SPEED = 4  # |v| above the speed bound
HEALTH_CODES = 8  # the recorded key is particle * HEALTH_CODES + code
P2G_BOTH, P2G_PHYSICS, P2G_KINEMATIC = 0, 1, 2  # ``p2g``'s ``part``
# ``p2g``'s ``region_mode``: no boxes; each particle folds its own (the CPU); each thread block folds its particles'
# reduced box (CUDA; the launch rounded up to whole blocks, ``region.fold_block_boxes``)
REGION_OFF, REGION_PARTICLES, REGION_BLOCKS = 0, 1, 2
#: Register cap (``__maxnreg__``) of P2G and G2P on CUDA, None: the compiler's choice. Uncapped, ptxas gives each ~146
#: registers for sm_90, so only one block of 256 threads fits a multiprocessor (12.5 % occupancy); the cap trades
#: occupancy for spills (bench/NOTES.md, session 16). ``$PIAVATAR_CUDA_MAX_REGISTERS`` (0: none) overrides it at
#: import, for measuring.
def _max_registers(value: str) -> int | None:
    if not value.strip().isdigit():
        warnings.warn(f"PIAVATAR_CUDA_MAX_REGISTERS={value!r} is not a whole number of registers (0: none); ignored",
                      stacklevel=2)
        return None
    return int(value) or None


CUDA_MAX_REGISTERS = _max_registers(os.environ.get("PIAVATAR_CUDA_MAX_REGISTERS", "0"))


@wp.func_native("""
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
    atomicAdd(reinterpret_cast<float4*>(&wp::index(grid, f, i, j, k)), make_float4(value[0], value[1], value[2], value[3]));
#else
    wp::atomic_add(&wp::index(grid, f, i, j, k), value);
#endif
""")
def add_node(grid: wp.array4d(dtype=wp.vec4), f: int, i: int, j: int, k: int, value: wp.vec4):
    """``grid[f, i, j, k] += value`` atomically per component: one vector atomic on sm_90 and later (Hopper's
    ``atomicAdd(float4*)``: a third of the scalar atomics' time for P2G's scatter on an H200, bench/NOTES.md),
    four scalar ones on older GPUs, a plain add on the CPU (whose launches write a grid from one thread)."""
    ...


# The shared-memory window of a thread block's P2G (``scatter_window``): 4 nodes a thread, at least 256, so 128 B of
# shared memory a thread (32 KiB for a block of 256; static, so under CUDA's 48 KiB without an opt-in). A block of
# particles stored in grid order (``sim.cell_order``) spans a few hundred nodes (bench/NOTES.md, session 16).
_WINDOW_NODES = "((4 * WP_TILE_BLOCK_DIM < 256) ? 256 : 4 * WP_TILE_BLOCK_DIM)"


@wp.func_native(f"return {_WINDOW_NODES};")
def window_capacity() -> int:
    """Nodes ``scatter_window``'s shared window holds, for the launch's block size."""
    ...


# Every lane of the block calls it, in uniform control flow (it has barriers). Shared layout: component-major
# (acc[e * cap + n]), so lanes on neighbouring nodes hit different banks. On the CPU a block's lanes are fibers
# (Warp's ``enable_cpu_blocks``; one lane otherwise) that switch only at WP_TILE_SYNC (__syncthreads on CUDA), so a
# static array stands for shared memory and plain adds for the atomics.
_SCATTER_WINDOW = f"    constexpr int cap = {_WINDOW_NODES};\n" + """
#if defined(__CUDA_ARCH__)
    __shared__ float acc[8 * cap];
#else
    static float acc[8 * cap];  // one launch at a time uses it: the CPU solver folds boxes per particle (tests emulate CUDA)
#endif
    const int lane = WP_TILE_THREAD_IDX, lanes = WP_TILE_BLOCK_DIM;
    const int nj = extent[1], nk = extent[2], count = extent[0] * nj * nk;
    const int values = g < 0 ? 4 : (kinematic_mass ? 8 : 7);  // no kinematic mass where it is the physics field's
    for (int n = lane; n < count; n += lanes)
        for (int e = 0; e < values; ++e)
            acc[e * cap + n] = 0.0f;
    WP_TILE_SYNC();
    if (has) {
        const int o = ((base[0] - lo[0]) * nj + (base[1] - lo[1])) * nk + (base[2] - lo[2]);
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) {
                const float wab = w.data[a][0] * w.data[b][1];
                for (int c = 0; c < 3; ++c) {
                    const float weight = wab * w.data[c][2];
                    const int n = o + (a * nj + b) * nk + c;
                    for (int e = 0; e < values; ++e) {
                        const float value = e < 4 ? q0[e] + a * qx[e] + b * qy[e] + c * qz[e]
                                                  : k0[e - 4] + a * kx[e - 4] + b * ky[e - 4] + c * kz[e - 4];
#if defined(__CUDA_ARCH__)
                        atomicAdd(&acc[e * cap + n], weight * value);
#else
                        acc[e * cap + n] += weight * value;
#endif
                    }
                }
            }
    }
    WP_TILE_SYNC();
    for (int n = lane; n < count; n += lanes) {
        if (acc[3 * cap + n] != 0.0f) {  // a node no particle of the block touches has no mass
            const int i = lo[0] + n / (nj * nk), j = lo[1] + (n / nk) % nj, k = lo[2] + n % nk;
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)  // as add_node
            atomicAdd(reinterpret_cast<float4*>(&wp::index(node, f, i, j, k)),
                      make_float4(acc[n], acc[cap + n], acc[2 * cap + n], acc[3 * cap + n]));
            if (g >= 0)
                atomicAdd(reinterpret_cast<float4*>(&wp::index(kinematic_node, g, i, j, k)),
                          make_float4(acc[4 * cap + n], acc[5 * cap + n], acc[6 * cap + n], kinematic_mass ? acc[7 * cap + n] : 0.0f));
#else
            wp::atomic_add(&wp::index(node, f, i, j, k), wp::vec4(acc[n], acc[cap + n], acc[2 * cap + n], acc[3 * cap + n]));
            if (g >= 0)
                wp::atomic_add(&wp::index(kinematic_node, g, i, j, k),
                               wp::vec4(acc[4 * cap + n], acc[5 * cap + n], acc[6 * cap + n], kinematic_mass ? acc[7 * cap + n] : 0.0f));
#endif
        }
    }
    WP_TILE_SYNC();  // before the block's lanes take another block (a grid-stride launch) and zero acc again
"""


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
def stencil_base(xg: wp.vec3) -> wp.vec3i:
    return wp.vec3i(int(wp.floor(xg[0] - 0.5)), int(wp.floor(xg[1] - 0.5)), int(wp.floor(xg[2] - 0.5)))


@wp.func
def stencil(x: wp.vec3, origin: wp.vec3, inv_dx: float):
    """The 3x3x3 stencil of a particle at ``x`` [m]: its base node, its offset from it in cells (``fx``,
    in [0.5, 1.5) per axis) and the quadratic weights (``quadratic_weights``). Shared by P2G and G2P."""
    xg = (x - origin) * inv_dx
    base = stencil_base(xg)
    fx = xg - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    return base, fx, quadratic_weights(fx)


@wp.func_native(_SCATTER_WINDOW)
def scatter_window(node: wp.array4d(dtype=wp.vec4), kinematic_node: wp.array4d(dtype=wp.vec4), f: int, g: int,
                   base: wp.vec3i, w: wp.mat33, q0: wp.vec4, qx: wp.vec4, qy: wp.vec4, qz: wp.vec4, k0: wp.vec4,
                   kx: wp.vec4, ky: wp.vec4, kz: wp.vec4, lo: wp.vec3i, extent: wp.vec3i, has: int, kinematic_mass: int):
    """P2G's scatter of a thread block whose particles all feed physics field ``f`` and kinematic field ``g`` (-1:
    none) and whose stencils lie in the window ``lo + [0, extent)`` (at most ``window_capacity()`` nodes): each
    lane's particle (``has``) adds ``w_abc (q0 + a qx + b qy + c qz)`` (and the kinematic ``k``'s) to its stencil's
    nodes in shared memory, then each node of the window with mass goes to the grids with one ``add_node`` per
    grid; the kinematic field's mass (``k0``'s w) only with ``kinematic_mass`` (else it is the physics field's and
    stays 0: ``StepParams.kinematic_mass_shared``). Called by every lane of the block."""
    ...


@wp.func
def scatter_affine(grid: wp.array4d(dtype=wp.vec4), f: int, base: wp.vec3i, w: wp.mat33, q0: wp.vec4, qx: wp.vec4,
                   qy: wp.vec4, qz: wp.vec4):
    """Add ``w_abc (q0 + a qx + b qy + c qz)`` to node ``base + (a, b, c)`` of ``grid``'s field ``f``, over the
    3x3x3 stencil (``p2g``'s scatter into one grid)."""
    for a in range(3):
        qa = q0 + float(a) * qx
        for b in range(3):
            qb = qa + float(b) * qy
            wab = w[a, 0] * w[b, 1]
            for c in range(3):
                add_node(grid, f, base[0] + a, base[1] + b, base[2] + c, (wab * w[c, 2]) * (qb + float(c) * qz))


@wp.kernel(cuda_max_registers=CUDA_MAX_REGISTERS)
def p2g(
    model: ParticleModel,
    state: ParticleState,
    grids: Grids,
    params: StepParams,
    dt: float,
    region_mode: int,
    region: wp.array2d(dtype=int),
    num_kinematic_fields: int,
    part: int,
    windowed: int,
):
    """Scatter mass, momentum and stress to the physics grid; kinematic velocity to the kinematic grid.

    ``part`` selects the grids: ``P2G_BOTH``, or ``P2G_PHYSICS`` / ``P2G_KINEMATIC`` alone (the CPU runs the
    two as launches on two threads: they write different arrays, each in particle order, so the sums are
    those of ``P2G_BOTH`` bit for bit).

    ``material[p]`` picks the stress model; ``apic = 0`` drops the affine momentum term (PIC).
    ``contact_field[p]`` is the physics-grid field particle ``p`` belongs to (one field for the
    shared, sticky grid; one per body for multi-field contact). ``kinematic_field[p]`` is the index
    of the kinematic grid particle ``p`` feeds, or -1.
    Gravity enters here, per particle, scaled by ``gravity_scale`` (0 switches it off). With
    ``params.kinematic_mass_shared`` the kinematic grids' mass is the physics grid's own (every kinematic
    field holding exactly one contact field's particles), so it is not scattered twice: the kinematic
    nodes' w stays 0. Each node takes one ``add_node`` per grid (momentum and mass together).
    A particle whose position is not finite is skipped (it would index outside the grid); ``g2p``
    reports it. A particle with ``mu = lam = 0`` (Young's modulus 0) carries no stress: its stress
    is not evaluated (nor its F read).
    With ``region_mode`` the particles' stencil boxes (base node + 0..2 per axis, clamped to the grid) are folded
    into their fields' rows of ``region`` (the module ``region`` says what they are): ``REGION_PARTICLES`` (the
    CPU) particle by particle, ``REGION_BLOCKS`` (CUDA) reduced per thread block first (``fold_block_boxes``: a
    box pass fused into P2G; the launch covers the particle count rounded up to whole blocks). The physics rows
    are folded by the physics scatter, the kinematic rows by the kinematic one, so the two can run as two
    launches at once; ``num_kinematic_fields``: the kinematic grids in use (0: no kinematic rows).
    With ``windowed`` (and ``REGION_BLOCKS``) a block whose particles feed one physics and at most one kinematic
    field, and whose box fits ``window_capacity()`` nodes, sums them in shared memory first and adds each node of
    its box to the grids once (``scatter_window``: about a tenth of the global atomics for particles stored in grid
    order); any other block scatters particle by particle.
    """
    tid = wp.tid()
    x = state.x
    num_particles = x.shape[0]
    in_window = False
    window_lo, window_extent, window_field, window_kinematic = wp.vec3i(), wp.vec3i(), int(-1), int(-1)
    if region_mode == REGION_BLOCKS:  # every thread of the block, before any leaves
        window_lo, window_hi, window_field, window_kinematic = fold_block_boxes(
            model, state, grids, num_kinematic_fields, region, tid, part != P2G_KINEMATIC, part != P2G_PHYSICS)
        window_extent = window_hi - window_lo + wp.vec3i(1, 1, 1)
        in_window = (windowed != 0 and part == P2G_BOTH and window_field >= 0 and window_kinematic >= -1
                     and window_extent[0] * window_extent[1] * window_extent[2] <= window_capacity())  # block-uniform
        if tid >= num_particles and not in_window:
            return
    p = wp.min(tid, num_particles - 1)  # a lane past the end reads the last particle and adds nothing
    live = tid < num_particles and state.body_live[model.body[p]] == 1 and wp.isfinite(x[p])
    if not live and not in_window:
        return
    v, C, F = state.v, state.C, state.F
    mass, volume, mu, lam, material = model.mass, model.volume, model.mu, model.lam, model.material
    origin, inv_dx, gravity = grids.origin, grids.inv_dx, params.gravity
    dx = 1.0 / inv_dx
    base, fx, w = stencil(x[p], origin, inv_dx)
    field = model.kinematic_field[p]
    physics = part != P2G_KINEMATIC
    kinematic = part != P2G_PHYSICS and field >= 0 and params.analytic_kinematics == 0
    if not physics and not kinematic:
        return
    m = mass[p]
    # Momentum at stencil node (a, b, c) of an affine field q0 + A (node - x) is q0' + a qx + b qy + c qz
    # (qx, qy, qz: dx times A's columns): built up along the loops instead of a matrix-vector product per node.
    # Each is a vec4 whose w is the mass term (m, then 0 for the affine parts), the node's layout (``Grids``).
    q0, qx, qy, qz = wp.vec4(), wp.vec4(), wp.vec4(), wp.vec4()
    body = model.contact_field[p]
    if region_mode == REGION_PARTICLES:
        lo, hi = stencil_box(base, grids.node)
        if physics:
            fold_box(region, body, lo, hi)
        if kinematic:
            fold_box(region, grids.node.shape[0] + field, lo, hi)
    if physics:
        tau = wp.mat33()
        if mu[p] != 0.0 or lam[p] != 0.0:
            tau = kirchhoff_stress(F[p], mu[p], lam[p], material[p])
        affine = (-dt * volume[p] * 4.0 * inv_dx * inv_dx) * tau
        if params.apic != 0:
            affine = affine + m * C[p]
        q0 = node_value(m * (v[p] + (dt * model.gravity_scale[p]) * gravity) - affine * (fx * dx), m)
        qx = node_value(dx * wp.vec3(affine[0, 0], affine[1, 0], affine[2, 0]), 0.0)
        qy = node_value(dx * wp.vec3(affine[0, 1], affine[1, 1], affine[2, 1]), 0.0)
        qz = node_value(dx * wp.vec3(affine[0, 2], affine[1, 2], affine[2, 2]), 0.0)
    # Driven: the commanded momentum m (vk + Ck (node - x)) to the kinematic grid, built up the same way; its
    # mass only where that grid is not the physics field's own mass (``kinematic_mass_shared``).
    k0, kx, ky, kz = wp.vec4(), wp.vec4(), wp.vec4(), wp.vec4()
    if kinematic:
        Ck = m * state.kinematic_C[p]
        kinematic_mass = m
        if params.kinematic_mass_shared != 0:
            kinematic_mass = 0.0
        k0 = node_value(m * state.kinematic_velocity[p] - Ck * (fx * dx), kinematic_mass)
        kx = node_value(dx * wp.vec3(Ck[0, 0], Ck[1, 0], Ck[2, 0]), 0.0)
        ky = node_value(dx * wp.vec3(Ck[0, 1], Ck[1, 1], Ck[2, 1]), 0.0)
        kz = node_value(dx * wp.vec3(Ck[0, 2], Ck[1, 2], Ck[2, 2]), 0.0)
    node, kinematic_node = grids.node, grids.kinematic_node
    if in_window:
        scatter_window(node, kinematic_node, window_field, window_kinematic, base, w, q0, qx, qy, qz, k0, kx, ky, kz,
                       window_lo, window_extent, int(live), 1 - params.kinematic_mass_shared)
    elif physics and not kinematic:
        scatter_affine(node, body, base, w, q0, qx, qy, qz)
    elif kinematic and not physics:
        scatter_affine(kinematic_node, field, base, w, k0, kx, ky, kz)
    else:  # both grids in one pass over the stencil (the weights once)
        for a in range(3):
            qa = q0 + float(a) * qx
            ka = k0 + float(a) * kx
            for b in range(3):
                qb = qa + float(b) * qy
                kb = ka + float(b) * ky
                wab = w[a, 0] * w[b, 1]
                for c in range(3):
                    weight = wab * w[c, 2]
                    i = base[0] + a
                    j = base[1] + b
                    k = base[2] + c
                    add_node(node, body, i, j, k, weight * (qb + float(c) * qz))
                    add_node(kinematic_node, field, i, j, k, weight * (kb + float(c) * kz))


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


@wp.kernel(cuda_max_registers=CUDA_MAX_REGISTERS)
def g2p(
    model: ParticleModel,
    state: ParticleState,
    grids: Grids,
    params: StepParams,
    dt: float,
    substep: int,
    health: Health,
):
    """Gather velocity and its affine part; update F (decoupled or basic), plastic return, advect, check.

    Decoupled: ``F <- (I + dt grad v)(I + dt grad v_k)^-1 F`` for particles on a kinematic field;
    basic: ``F <- (I + dt grad v) F``. With ``exact_kinematics`` a driven particle's velocity is
    its own commanded velocity plus the physical response, the difference of the two grid fields:
    ``v_p = v_k,p + sum_i w_ip (v_i - v_i^k)`` (instead of ``sum_i w_ip v_i``), so commanded
    motion is not smoothed by the grid while contact, stress and gravity act as usual; a particle with
    ``model.response_rate > 0`` keeps only ``exp(-dt rate)`` of that response and of its affine part
    ``C - C_k`` (before the F update, so F and x see the same motion). Particles that would leave
    ``[lower, upper]`` are stopped at the wall and counted in ``escaped[0]``; none ends below ``ground_y``.
    With ``analytic_kinematics`` (no kinematic grid) ``grad v_k`` is ``state.kinematic_C`` as the driver set
    it from the bones, and the particle's own ``v_k`` stands for the kinematic grid's velocity.

    ``MATERIAL_VON_MISES`` particles with ``yield_stress > 0`` get the von Mises return mapping
    after the F update. A particle whose new x, v or F is not finite, or whose speed exceeds
    ``max_speed`` [m/s], is recorded in ``health`` (``report_bad``) with this ``substep`` index.
    """
    p = wp.tid()
    if state.body_live[model.body[p]] != 1:
        return
    x, v, C, F = state.x, state.v, state.C, state.F
    if not wp.isfinite(x[p]):
        report_bad(health.record, health.speed, substep, p + health.first_particle, HEALTH_POSITION, 0.0)
        return
    origin, inv_dx, lower, upper, ground_y = grids.origin, grids.inv_dx, grids.lower, grids.upper, params.ground_y
    node, kinematic_node = grids.node, grids.kinematic_node  # velocities in xyz after the grid update
    dx = 1.0 / inv_dx
    base, fx, w = stencil(x[p], origin, inv_dx)
    body = model.contact_field[p]
    field = model.kinematic_field[p]
    use_kinematic = field >= 0 and params.decoupled != 0
    gather_kinematic = use_kinematic and params.analytic_kinematics == 0

    # B = sum_i w_i v_i (node_i - x)^T = dx ([S_a S_b S_c] - v fx^T) with S_a = sum_i w_i v_i a_i (a_i: the
    # node's stencil offset along x, ...): partial sums along the loops instead of an outer product per node.
    new_v, Sa, Sb, Sc = wp.vec3(), wp.vec3(), wp.vec3(), wp.vec3()
    vk_grid, Ka, Kb, Kc = wp.vec3(), wp.vec3(), wp.vec3(), wp.vec3()
    for a in range(3):
        va, ka = wp.vec3(), wp.vec3()
        for b in range(3):
            vb, kb = wp.vec3(), wp.vec3()
            wab = w[a, 0] * w[b, 1]
            i = base[0] + a
            j = base[1] + b
            for c in range(3):
                weight = wab * w[c, 2]
                k = base[2] + c
                g = weight * node_xyz(node[body, i, j, k])
                vb += g
                Sc += float(c) * g
                if gather_kinematic:
                    gk = weight * node_xyz(kinematic_node[field, i, j, k])
                    kb += gk
                    Kc += float(c) * gk
            va += vb
            Sb += float(b) * vb
            ka += kb
            Kb += float(b) * kb
        new_v += va
        Sa += float(a) * va
        vk_grid += ka
        Ka += float(a) * ka
    B = dx * (wp.matrix_from_cols(Sa, Sb, Sc) - wp.outer(new_v, fx))
    Bk = dx * (wp.matrix_from_cols(Ka, Kb, Kc) - wp.outer(vk_grid, fx))

    new_C = (4.0 * inv_dx * inv_dx) * B
    identity = wp.identity(n=3, dtype=float)
    new_F = F[p]
    if use_kinematic:
        Ck = (4.0 * inv_dx * inv_dx) * Bk
        if gather_kinematic:
            state.kinematic_C[p] = Ck
        else:  # the ablation: grad v_k from the bones (the driver's), the particle's own v_k for the grid's
            # The driver's A = (D - I) / frame_dt is the gradient at the frame's start. Each particle keeps its
            # v_k over the frame while the particles move on by t A x, so at time t into the frame the field is
            # v(x) = A (I + t A)^-1 x: its gradient is the one P2G / G2P measure on the physics grid.
            A = state.kinematic_C[p]
            Ck = A * wp.inverse(identity + (float(substep) * dt) * A)
            vk_grid = state.kinematic_velocity[p]
        if params.exact_kinematics != 0:
            rate = model.response_rate[p]
            if rate > 0.0:  # the drive's stiffness within a frame: the response decays by exp(-dt rate)
                keep = wp.exp(-dt * rate)
                new_C = Ck + keep * (new_C - Ck)
                new_v = state.kinematic_velocity[p] + keep * (new_v - vk_grid)
            else:
                new_v = new_v - vk_grid + state.kinematic_velocity[p]
        new_F = (identity + dt * new_C) * wp.inverse(identity + dt * Ck) * new_F
    else:
        new_F = (identity + dt * new_C) * new_F
    if model.material[p] == MATERIAL_VON_MISES:
        new_F = von_mises_return(new_F, model.mu[p], model.yield_stress[p])
    F[p] = new_F

    speed = wp.length(new_v)  # checked before the wall stop below: a particle flung into a wall counts
    new_x = x[p] + dt * new_v
    # Leaving the grid's box is an escape; going below a ground plane inside the box is a contact.
    outside = new_x[1] > upper[1] or (new_x[1] < lower[1] and ground_y < lower[1])
    for d in range(0, 3, 2):
        if new_x[d] < lower[d] or new_x[d] > upper[d]:
            outside = True
    if outside:
        wp.atomic_add(health.escaped, 0, 1)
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
    elif speed > params.max_speed:
        code = HEALTH_SPEED
    if code != 0:
        report_bad(health.record, health.speed, substep, p + health.first_particle, code, speed)


@wp.kernel
def fold_health(chunk: Health, health: Health):
    """Fold a CPU chunk's health record into the solver's (the earlier substep wins; at the same substep
    the smaller key and the larger speed) and its escape count, then reset the chunk's. One thread."""
    if chunk.record[0] < health.record[0]:
        health.record[0] = chunk.record[0]
        health.record[1] = chunk.record[1]
        health.speed[0] = chunk.speed[0]
    elif chunk.record[0] == health.record[0] and chunk.record[0] != 2147483647:
        health.record[1] = wp.min(health.record[1], chunk.record[1])
        health.speed[0] = wp.max(health.speed[0], chunk.speed[0])
    health.escaped[0] = health.escaped[0] + chunk.escaped[0]
    chunk.record[0] = 2147483647
    chunk.record[1] = 2147483647
    chunk.speed[0] = 0.0
    chunk.escaped[0] = 0


@wp.kernel
def max_speed(v: wp.array(dtype=wp.vec3), body: wp.array(dtype=int), body_live: wp.array(dtype=int),
              out: wp.array(dtype=float)):
    """``out[0]`` <- the largest speed [m/s] of a particle whose body is simulated (atomic max)."""
    p = wp.tid()
    if body_live[body[p]] == 1:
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


@wp.kernel
def kirchhoff_stress_norm(model: ParticleModel, F: wp.array(dtype=wp.mat33), out: wp.array(dtype=float)):
    """``out[p]`` <- the Frobenius norm [Pa] of particle ``p``'s Kirchhoff stress ``tau(F_p)`` (its material's)."""
    p = wp.tid()
    tau = kirchhoff_stress(F[p], model.mu[p], model.lam[p], model.material[p])
    out[p] = wp.sqrt(wp.ddot(tau, tau))
