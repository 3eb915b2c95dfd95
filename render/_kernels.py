"""Warp kernels of the tile rasterizer (one module, compiled once per device on first launch).

Pipeline, one kernel per step (see ``render.rasterize``):

1. ``project_gaussians``   per Gaussian: camera depth, pixel centre, inverse 2D covariance, tile rectangle,
                           effective opacity (times the antialiasing compensation when asked).
2. (host) ``radix_sort_pairs`` of the depths -> Gaussians in front-to-back order.
3. ``gather_tile_counts``  tile counts in depth order (+ number of visible Gaussians, by bisection).
4. (host) ``array_scan``   exclusive offsets; one host read of the intersection total.
5. ``write_intersections`` one (tile id, Gaussian id) pair per overlapped tile, in depth order.
6. (host) stable ``radix_sort_pairs`` by tile id: depth order is kept inside every tile.
7. ``find_tile_bounds``    start of every tile's list (bisection), so tile t owns [bounds[t], bounds[t+1]).
8. ``pack_splats``         per intersection: the compositing inputs of its Gaussian, contiguous.
9. ``composite_pixels``    one thread per pixel, front-to-back alpha compositing; also writes the
                           uint8 video frame when asked, exactly as ``render.video.to_uint8`` does it.
   (CUDA: ``composite_pixels_batched``, the same per pixel, with each tile's list staged through
   shared memory in batches; the same image bit for bit.)

No step needs a zeroed buffer, so the rasterizer reuses its scratch arrays from frame to frame.
``rgb_to_uint8`` converts a float image on its own (the same rule, for tests and tools).
``sh_colors`` evaluates SH colours per Gaussian on the device, in each Gaussian's rotated frame
(``render.sh.colors_from_sh_device``; before step 1, its output is the ``colors`` input).

Cutoffs shared with the NumPy twin ``render.reference`` (keep them in sync):
near plane, low-pass, 3-sigma extent, alpha clamp, alpha floor, transmittance floor.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from gaussians.core.sh_rotation import SH_C0 as _C0
from gaussians.core.sh_rotation import SH_C1 as _C1
from gaussians.core.sh_rotation import SH_C2 as _C2
from gaussians.core.sh_rotation import SH_C3 as _C3

wp.set_module_options({"enable_backward": False})

#: Side of a square screen tile [px].
TILE_SIZE = wp.constant(16)
#: Pixels of a tile = threads of a compositing block = splats per shared-memory batch.
PIXELS_PER_TILE = wp.constant(256)
#: Gaussians with camera depth below this are culled [m].
NEAR_PLANE = wp.constant(0.01)
#: Added to the diagonal of every projected covariance (anti-aliasing low-pass) [px^2].
LOW_PASS = wp.constant(0.3)
#: A pixel sees a Gaussian only inside its 3-sigma ellipse: squared Mahalanobis distance <= 9.
EXTENT_SIGMA = wp.constant(3.0)
#: Per-Gaussian alpha is clamped to this.
ALPHA_MAX = wp.constant(0.99)
#: Contributions with alpha below this are skipped.
ALPHA_MIN = wp.constant(1.0 / 255.0)
#: Compositing stops before the transmittance would drop below this.
TRANSMITTANCE_MIN = wp.constant(1.0e-4)
#: Depth-sort key of culled Gaussians (sorts them last).
CULLED_DEPTH = wp.constant(3.0e38)


@wp.kernel
def project_gaussians(
    means: wp.array(dtype=wp.vec3),
    covariances: wp.array(dtype=wp.mat33),
    rotation: wp.mat33,
    translation: wp.vec3,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    lim_x: float,
    lim_y: float,
    width: int,
    height: int,
    opacities: wp.array(dtype=float),
    antialiased: int,
    depths: wp.array(dtype=float),
    depth_keys: wp.array(dtype=float),
    order: wp.array(dtype=int),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    tile_rects: wp.array(dtype=wp.vec4i),
    tile_counts: wp.array(dtype=int),
    effective_opacities: wp.array(dtype=float),
):
    """EWA-project Gaussian i; write its depth, pixel centre, conic, tile rectangle, tile count, opacity.

    With ``antialiased`` != 0 the opacity is scaled by ``sqrt(det(S) / det(S + LOW_PASS I))`` (S the
    projected 2D covariance before the low-pass), the "mip" rule of gsplat's antialiased mode.
    """
    i = wp.tid()
    p = rotation * means[i] + translation
    z = p[2]
    depths[i] = z
    depth_keys[i] = CULLED_DEPTH
    order[i] = i
    means2d[i] = wp.vec2(0.0, 0.0)
    conics[i] = wp.vec3(0.0, 0.0, 0.0)
    tile_rects[i] = wp.vec4i(0, 0, -1, -1)
    tile_counts[i] = 0
    effective_opacities[i] = 0.0
    if not (z >= NEAR_PLANE):  # also rejects NaN
        return

    # Jacobian of the perspective projection at the (3DGS-clamped) camera-space point.
    tx = wp.clamp(p[0] / z, -lim_x, lim_x) * z
    ty = wp.clamp(p[1] / z, -lim_y, lim_y) * z
    j0 = wp.vec3(fx / z, 0.0, -fx * tx / (z * z))
    j1 = wp.vec3(0.0, fy / z, -fy * ty / (z * z))
    cov_cam = rotation * covariances[i] * wp.transpose(rotation)
    a_raw = wp.dot(j0, cov_cam * j0)
    b = wp.dot(j0, cov_cam * j1)
    c_raw = wp.dot(j1, cov_cam * j1)
    a = a_raw + LOW_PASS
    c = c_raw + LOW_PASS
    det = a * c - b * b
    if not (det > 0.0):
        return
    opacity = opacities[i]
    if antialiased != 0:
        opacity *= wp.sqrt(wp.max(a_raw * c_raw - b * b, 0.0) / det)
    # Bounding box of the 3-sigma ellipse (half-extents 3 sqrt(a), 3 sqrt(c), rounded up to whole
    # pixels); the compositing cutoff is that ellipse, so the box misses no pixel it reaches.
    extent_x = wp.ceil(EXTENT_SIGMA * wp.sqrt(a))
    extent_y = wp.ceil(EXTENT_SIGMA * wp.sqrt(c))

    # Pixel (ix, iy) has its centre at (ix + 0.5, iy + 0.5); keep pixels whose centre is in the box.
    u = fx * p[0] / z + cx
    v = fy * p[1] / z + cy
    x0 = wp.max(wp.ceil(u - extent_x - 0.5), 0.0)
    x1 = wp.min(wp.floor(u + extent_x - 0.5), float(width - 1))
    y0 = wp.max(wp.ceil(v - extent_y - 0.5), 0.0)
    y1 = wp.min(wp.floor(v + extent_y - 0.5), float(height - 1))
    if not (x0 <= x1 and y0 <= y1):
        return
    t0x = int(x0) // TILE_SIZE
    t1x = int(x1) // TILE_SIZE
    t0y = int(y0) // TILE_SIZE
    t1y = int(y1) // TILE_SIZE

    depth_keys[i] = z
    means2d[i] = wp.vec2(u, v)
    conics[i] = wp.vec3(c / det, -b / det, a / det)
    tile_rects[i] = wp.vec4i(t0x, t0y, t1x, t1y)
    tile_counts[i] = (t1x - t0x + 1) * (t1y - t0y + 1)
    effective_opacities[i] = opacity


@wp.func
def count_below(keys: wp.array(dtype=Any), count: int, value: Any) -> int:
    """Number of entries of the ascending ``keys[:count]`` that are < ``value`` (bisection; int or float keys)."""
    lo = int(0)
    hi = count
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


@wp.kernel
def gather_tile_counts(
    order: wp.array(dtype=int),
    tile_counts: wp.array(dtype=int),
    sorted_depth_keys: wp.array(dtype=float),
    count: int,
    sorted_counts: wp.array(dtype=int),
    num_visible: wp.array(dtype=int),
):
    """sorted_counts[r] = tile count of the r-th nearest Gaussian, sorted_counts[count] = 0 (so an
    exclusive scan of count + 1 entries ends with the total); num_visible[0] = Gaussians not culled
    (culled ones have the key ``CULLED_DEPTH`` and sort last)."""
    r = wp.tid()
    sorted_counts[r] = tile_counts[order[r]]
    if r == 0:
        sorted_counts[count] = 0
        num_visible[0] = count_below(sorted_depth_keys, count, CULLED_DEPTH)


@wp.kernel
def write_intersections(
    order: wp.array(dtype=int),
    offsets: wp.array(dtype=int),
    tile_rects: wp.array(dtype=wp.vec4i),
    tiles_x: int,
    tile_keys: wp.array(dtype=int),
    gaussian_ids: wp.array(dtype=int),
):
    """Write (tile id, Gaussian id) for every tile the r-th nearest Gaussian overlaps."""
    r = wp.tid()
    g = order[r]
    rect = tile_rects[g]
    k = offsets[r]
    for ty in range(rect[1], rect[3] + 1):
        for tx in range(rect[0], rect[2] + 1):
            tile_keys[k] = ty * tiles_x + tx
            gaussian_ids[k] = g
            k += 1


@wp.kernel
def find_tile_bounds(
    tile_keys: wp.array(dtype=int),
    count: int,
    tile_bounds: wp.array(dtype=int),
):
    """tile_bounds[t] = first index of tile t in the tile-sorted ``tile_keys[:count]`` (for t in
    [0, num_tiles]): tile t's list is [tile_bounds[t], tile_bounds[t + 1]), empty tiles included."""
    t = wp.tid()
    tile_bounds[t] = count_below(tile_keys, count, t)


@wp.kernel
def pack_splats(
    gaussian_ids: wp.array(dtype=int),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    colors: wp.array(dtype=wp.vec3),
    depths: wp.array(dtype=float),
    splat_geometry: wp.array(dtype=wp.vec4),
    splat_conic_opacity: wp.array(dtype=wp.vec2),
    splat_color_depth: wp.array(dtype=wp.vec4),
):
    """Copy what compositing needs of intersection j's Gaussian into contiguous per-intersection rows.

    Rows: (u, v, conic_xx, 2 conic_xy), (conic_yy, opacity), (r, g, b, depth). Each tile then
    reads its list as one sequential run instead of scattered gathers (~1.4x faster on CPU).
    """
    j = wp.tid()
    g = gaussian_ids[j]
    m = means2d[g]
    q = conics[g]
    c = colors[g]
    splat_geometry[j] = wp.vec4(m[0], m[1], q[0], 2.0 * q[1])
    splat_conic_opacity[j] = wp.vec2(q[2], opacities[g])
    splat_color_depth[j] = wp.vec4(c[0], c[1], c[2], depths[g])


@wp.func
def unit_to_byte(v: float) -> int:
    """``render.video.to_uint8`` of one float32 value, bit for bit: NaN -> 0, clamp to [0, 1],
    ``trunc(float32(float32(v * 255) + 0.5))``.

    Checked on every float32 in [0, 1]: the result is the same whether or not the compiler fuses
    the multiply-add into one FMA (one rounding instead of two), so CPU and CUDA builds agree.
    """
    if wp.isnan(v):
        v = 0.0
    return int(wp.clamp(v, 0.0, 1.0) * 255.0 + 0.5)


@wp.func
def splat_alpha(pxf: float, pyf: float, geometry: wp.vec4, conic_opacity: wp.vec2) -> float:
    """Alpha of one splat at the pixel centre (pxf, pyf): ``min(ALPHA_MAX, opacity exp(-m / 2))``,
    m the squared Mahalanobis distance; 0 outside the 3-sigma ellipse and below ``ALPHA_MIN``.

    Rows as ``pack_splats`` writes them: geometry (u, v, conic_xx, 2 conic_xy), conic_opacity
    (conic_yy, opacity).
    """
    dx = pxf - geometry[0]
    dy = pyf - geometry[1]
    mahalanobis = geometry[2] * dx * dx + geometry[3] * dx * dy + conic_opacity[0] * dy * dy
    if mahalanobis > EXTENT_SIGMA * EXTENT_SIGMA:
        return 0.0
    a = wp.min(ALPHA_MAX, conic_opacity[1] * wp.exp(-0.5 * mahalanobis))
    if a < ALPHA_MIN:
        return 0.0
    return a


@wp.func
def write_pixel(
    px: int,
    py: int,
    color_depth_sum: wp.vec4,
    transmittance: float,
    weight_sum: float,
    background: wp.vec3,
    write_rgb8: int,
    rgb: wp.array2d(dtype=wp.vec3),
    alpha: wp.array2d(dtype=float),
    depth: wp.array2d(dtype=float),
    rgb8: wp.array3d(dtype=wp.uint8),
):
    """Write one composited pixel: colour (the first three of ``color_depth_sum``) over the background,
    alpha, expected depth (its fourth over ``weight_sum``; 0 where nothing was composited) and, with
    ``write_rgb8`` != 0, the uint8 frame (``unit_to_byte`` per channel)."""
    final = wp.vec3(color_depth_sum[0], color_depth_sum[1], color_depth_sum[2]) + transmittance * background
    rgb[py, px] = final
    if write_rgb8 != 0:
        for c in range(3):
            rgb8[py, px, c] = wp.uint8(unit_to_byte(final[c]))
    alpha[py, px] = 1.0 - transmittance
    if weight_sum > 0.0:
        depth[py, px] = color_depth_sum[3] / weight_sum
    else:
        depth[py, px] = 0.0


def _composite_kernel(batched: bool):
    """The compositing kernel: ``batched`` stages each tile's list through shared memory (CUDA),
    otherwise rows are read straight from global memory (CPU). One source, so both do the same
    arithmetic in the same order and give the same image bit for bit."""

    def composite(
        tile_offset: int,
        tile_bounds: wp.array(dtype=int),
        splat_geometry: wp.array(dtype=wp.vec4),
        splat_conic_opacity: wp.array(dtype=wp.vec2),
        splat_color_depth: wp.array(dtype=wp.vec4),
        background: wp.vec3,
        width: int,
        height: int,
        tiles_x: int,
        write_rgb8: int,
        rgb: wp.array2d(dtype=wp.vec3),
        alpha: wp.array2d(dtype=float),
        depth: wp.array2d(dtype=float),
        rgb8: wp.array3d(dtype=wp.uint8),
    ):
        tid = wp.tid()
        tile = tile_offset + tid // PIXELS_PER_TILE
        local = tid % PIXELS_PER_TILE
        px = (tile % tiles_x) * TILE_SIZE + local % TILE_SIZE
        py = (tile // tiles_x) * TILE_SIZE + local // TILE_SIZE
        inside = px < width and py < height
        if wp.static(not batched):
            if not inside:
                return
        pxf = float(px) + 0.5
        pyf = float(py) + 0.5
        transmittance = float(1.0)
        color_depth_sum = wp.vec4(0.0, 0.0, 0.0, 0.0)  # sum of w_i (r, g, b, z)_i
        weight_sum = float(0.0)
        done = int(0)
        if not inside:
            done = 1
        end = tile_bounds[tile + 1]
        for batch_start in range(tile_bounds[tile], end, PIXELS_PER_TILE):
            if wp.static(batched):  # the block loads the batch's rows into shared memory together
                geometry_rows = wp.tile_load(splat_geometry, shape=PIXELS_PER_TILE, offset=batch_start,
                                             storage="shared")
                conic_opacity_rows = wp.tile_load(splat_conic_opacity, shape=PIXELS_PER_TILE, offset=batch_start,
                                                  storage="shared")
                color_depth_rows = wp.tile_load(splat_color_depth, shape=PIXELS_PER_TILE, offset=batch_start,
                                                storage="shared")
                first = int(0)
            else:
                geometry_rows = splat_geometry
                conic_opacity_rows = splat_conic_opacity
                color_depth_rows = splat_color_depth
                first = batch_start
            if done == 0:
                for j in range(first, first + wp.min(PIXELS_PER_TILE, end - batch_start)):
                    a = splat_alpha(pxf, pyf, geometry_rows[j], conic_opacity_rows[j])
                    if a == 0.0:
                        continue
                    next_transmittance = transmittance * (1.0 - a)
                    if next_transmittance < TRANSMITTANCE_MIN:
                        done = 1
                        break
                    w = a * transmittance
                    color_depth_sum += w * color_depth_rows[j]
                    weight_sum += w
                    transmittance = next_transmittance
            if wp.static(batched):
                # Finished pixels of the block (a block-wide sum, so also the barrier before the next
                # batch overwrites the shared rows): stop once all are done.
                if wp.tile_extract(wp.tile_sum(wp.tile(done)), 0) == PIXELS_PER_TILE:
                    break
            else:
                if done != 0:
                    break
        if inside:
            write_pixel(px, py, color_depth_sum, transmittance, weight_sum, background, write_rgb8, rgb, alpha,
                        depth, rgb8)

    return wp.Kernel(composite, key="composite_pixels_batched" if batched else "composite_pixels")


#: Front-to-back alpha compositing of one pixel over its tile's depth-sorted splat list (CPU).
#: Threads are tile-major (256 consecutive threads = one 16x16 tile); ``tile_offset`` shifts the
#: launch to a range of tiles (the CPU thread pool launches tile ranges).
composite_pixels = _composite_kernel(batched=False)

#: ``composite_pixels`` with the list staged through shared memory (CUDA). Launched with
#: ``block_dim = PIXELS_PER_TILE``: one block per tile, one thread per pixel. The block loads its
#: list cooperatively in batches of ``PIXELS_PER_TILE`` rows, each pixel walks the batch from shared
#: memory, and the block stops loading once all its pixels are done (transmittance floor), as the
#: 3DGS and gsplat rasterizers do. Every thread reaches every batch load, so pixels outside the
#: image (right and bottom edge tiles) take part in the loads and write nothing. On CPU, Warp
#: emulates the block in one thread with one static shared arena per kernel: correct, but slow and
#: not safe to launch from two threads at once (tests only).
composite_pixels_batched = _composite_kernel(batched=True)


@wp.kernel
def rgb_to_uint8(rgb: wp.array2d(dtype=wp.vec3), rgb8: wp.array3d(dtype=wp.uint8)):
    """rgb8[y, x, c] = unit_to_byte(rgb[y, x][c]): the video frame, converted where the image is."""
    y, x = wp.tid()
    color = rgb[y, x]
    for c in range(3):
        rgb8[y, x, c] = wp.uint8(unit_to_byte(color[c]))


# ------------------------------------------------------------------------------------------- SH colours

# The 3DGS real-SH constants, from their one home (``gaussians.core.sh_rotation``).
SH_C0 = wp.constant(_C0)
SH_C1 = wp.constant(_C1)
SH_C2_0, SH_C2_1, SH_C2_2, SH_C2_3, SH_C2_4 = (wp.constant(c) for c in _C2)
SH_C3_0, SH_C3_1, SH_C3_2, SH_C3_3, SH_C3_4, SH_C3_5, SH_C3_6 = (wp.constant(c) for c in _C3)


@wp.kernel
def sh_colors(
    sh: wp.array2d(dtype=wp.vec3),
    means: wp.array(dtype=wp.vec3),
    camera_position: wp.vec3,
    rotations: wp.array(dtype=wp.mat33),
    use_rotations: int,
    colors: wp.array(dtype=wp.vec3),
):
    """colors[i] = max(0, 0.5 + sum_k sh[i, k] Y_k(d)), ``render.sh.colors_from_sh`` per Gaussian.

    ``d`` is the unit direction from ``camera_position`` to ``means[i]`` (0 if they coincide), taken
    into the Gaussian's rest frame as ``R^T d`` with ``R = rotations[i]`` when ``use_rotations`` != 0.
    ``sh`` is (N, K) with K in {1, 4, 9, 16} (degree 0 to 3), the 3DGS basis and band order.
    """
    i = wp.tid()
    d = means[i] - camera_position
    length = wp.length(d)
    if length > 0.0:
        d = d / length
    else:
        d = wp.vec3(0.0, 0.0, 0.0)
    if use_rotations != 0:
        d = wp.transpose(rotations[i]) * d
    k = sh.shape[1]
    c = SH_C0 * sh[i, 0]
    if k > 1:
        x = d[0]
        y = d[1]
        z = d[2]
        c += -SH_C1 * y * sh[i, 1] + SH_C1 * z * sh[i, 2] - SH_C1 * x * sh[i, 3]
        if k > 4:
            xx = x * x
            yy = y * y
            zz = z * z
            c += (SH_C2_0 * x * y * sh[i, 4] + SH_C2_1 * y * z * sh[i, 5]
                  + SH_C2_2 * (2.0 * zz - xx - yy) * sh[i, 6] + SH_C2_3 * x * z * sh[i, 7]
                  + SH_C2_4 * (xx - yy) * sh[i, 8])
            if k > 9:
                c += (SH_C3_0 * y * (3.0 * xx - yy) * sh[i, 9] + SH_C3_1 * x * y * z * sh[i, 10]
                      + SH_C3_2 * y * (4.0 * zz - xx - yy) * sh[i, 11]
                      + SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[i, 12]
                      + SH_C3_4 * x * (4.0 * zz - xx - yy) * sh[i, 13] + SH_C3_5 * z * (xx - yy) * sh[i, 14]
                      + SH_C3_6 * x * (xx - 3.0 * yy) * sh[i, 15])
    colors[i] = wp.vec3(wp.max(c[0] + 0.5, 0.0), wp.max(c[1] + 0.5, 0.0), wp.max(c[2] + 0.5, 0.0))
