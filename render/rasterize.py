"""Tile-based 3D Gaussian splat rasterizer in Warp (forward only), same code on CPU and CUDA.

The algorithm is the one of the INRIA 3DGS rasterizer: EWA projection with a 0.3 px low-pass,
16x16 screen tiles, per-tile depth-sorted lists and per-pixel front-to-back compositing. Two
deliberate differences make the image independent of the tiling (so ``render.reference`` matches
it without tiles) and cut the work: a pixel only sees a Gaussian inside the Gaussian's 3-sigma
ellipse (squared Mahalanobis distance <= 9), where 3DGS lets it reach every pixel of every tile
touched; and Gaussians are binned by that ellipse's bounding box (half-extents
``ceil(3 sqrt(cov2d_xx))``, ``ceil(3 sqrt(cov2d_yy))``) instead of the square of side
``2 ceil(3 sqrt(lambda_max))``, which is never smaller and much larger for thin Gaussians.

On CPU, Warp runs a launch on one thread; the compositing launch is therefore split into tile
ranges launched from a small thread pool (the launches release the GIL and write disjoint pixels,
so the image does not depend on the thread count; ``$PIAVATAR_RENDER_THREADS`` sets it). On CUDA
the compositing kernel stages each tile's list through shared memory in 256-row batches
(``composite_pixels_batched``); the per-pixel arithmetic is shared with the CPU kernel and the
images are the same bit for bit (tested through Warp's CPU emulation of tile blocks).

Scratch arrays live in a per-device workspace reused from frame to frame, and each kernel's launch
is recorded once and replayed with only its changed parameters re-packed: at 1920x1080 the host
work is then well under a millisecond. The returned images are always fresh arrays.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from . import _kernels as k
from ._arrays import resolve_device as _resolve_device
from ._arrays import to_warp as _to_warp
from .camera import Camera
from .sh import colors_from_sh

__all__ = ["RenderOutput", "rasterize", "render_cloud", "TILE_SIZE", "OUTPUT_NAMES", "DEFAULT_OUTPUTS"]

logger = logging.getLogger(__name__)

#: Side of a screen tile [px].
TILE_SIZE = 16
_PIXELS_PER_TILE = TILE_SIZE * TILE_SIZE

#: Images ``rasterize`` can return (``outputs=``): float RGB, uint8 RGB, alpha, depth.
OUTPUT_NAMES = ("rgb", "rgb8", "alpha", "depth")
#: What ``rasterize`` returns unless told otherwise.
DEFAULT_OUTPUTS = ("rgb", "alpha", "depth")

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


@dataclass(frozen=True, eq=False)
class RenderOutput:
    """One rendered frame: host NumPy arrays, or Warp arrays on the render device when
    ``rasterize(..., device_arrays=True)``; an image not asked for (``outputs=``) is None.

    Attributes:
        rgb: Composited colour over the background, shape (H, W, 3), float32 (as a Warp array:
            ``wp.vec3`` of shape (H, W)).
        alpha: Accumulated opacity ``1 - T_final``, shape (H, W), float32, in [0, 1).
        depth: Expected camera depth ``sum(w_i z_i) / sum(w_i)`` [m], shape (H, W), float32;
            0 where nothing was composited.
        num_rendered: Gaussians that survived culling (in front of the near plane, bounding box
            of the 3-sigma ellipse overlapping a pixel centre of the image).
        num_intersections: (tile, Gaussian) pairs composited.
        rgb8: ``rgb`` as a video frame, shape (H, W, 3), uint8: ``render.video.to_uint8(rgb)``
            bit for bit (NaN -> 0, clipped to [0, 1], ``* 255 + 0.5`` truncated), converted on the device.
    """

    rgb: np.ndarray | wp.array | None
    alpha: np.ndarray | wp.array | None
    depth: np.ndarray | wp.array | None
    num_rendered: int
    num_intersections: int
    rgb8: np.ndarray | wp.array | None = None

    def numpy(self) -> RenderOutput:
        """This frame with every Warp array copied to the host (NumPy arrays and None kept as they are)."""
        images = {name: getattr(self, name) for name in OUTPUT_NAMES}
        return replace(self, **{name: a.numpy() for name, a in images.items() if isinstance(a, wp.array)})


def _output_set(outputs) -> frozenset[str]:
    """The names in ``outputs`` (one name, or an iterable of names from ``OUTPUT_NAMES``)."""
    if isinstance(outputs, str):
        outputs = (outputs,)
    if not isinstance(outputs, Iterable):
        raise TypeError(f"outputs must be a name or a sequence of names from {OUTPUT_NAMES}, "
                        f"got {type(outputs).__name__}")
    names = tuple(outputs)
    unknown = [n for n in names if n not in OUTPUT_NAMES]
    if unknown:
        raise ValueError(f"outputs must be names from {OUTPUT_NAMES}, got unknown {unknown}")
    return frozenset(names)


def _cpu_workers() -> int:
    """Compositing threads on CPU: ``$PIAVATAR_RENDER_THREADS`` if set (>= 1), else the usable cores."""
    env = os.environ.get("PIAVATAR_RENDER_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise ValueError(f"PIAVATAR_RENDER_THREADS must be a positive integer, got {env!r}") from None
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _thread_pool() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=_cpu_workers(), thread_name_prefix="render-composite")
        return _pool


class _Workspace:
    """Scratch arrays of one device, reused by the next frame: grown when too small, never shrunk.

    ``array(name, shape, dtype)`` returns a buffer with at least ``shape`` elements (more, from an
    earlier larger frame), or with ``exact`` a view of exactly ``shape`` (kept, so the next frame of
    the same size gets the same view without building one). Nothing the rasterizer reads from
    scratch depends on earlier contents (every kernel writes before it reads).
    """

    def __init__(self, device) -> None:
        self.device = device
        self.buffers: dict[str, wp.array] = {}
        self.capacity: dict[str, int] = {}
        self.views: dict[tuple, wp.array] = {}
        self.launches: dict[str, tuple] = {}
        self.lock = threading.Lock()

    def array(self, name: str, shape: int | tuple[int, ...], dtype, exact: bool = False) -> wp.array:
        if exact:
            view = self.views.get((name, shape))
            if view is not None:
                return view
        size = max(1, shape if isinstance(shape, int) else math.prod(shape))
        buffer = self.buffers.get(name)
        if buffer is None or self.capacity[name] < size:
            buffer = wp.empty(size + size // 4, dtype=dtype, device=self.device)  # room to grow
            self.buffers[name], self.capacity[name] = buffer, size + size // 4
            self.views = {key: v for key, v in self.views.items() if key[0] != name}
        if not exact:
            return buffer
        view = buffer[:size] if isinstance(shape, int) else buffer[:size].reshape(shape)
        self.views[(name, shape)] = view
        return view

    def launch(self, kernel, dim: int, params: list, block_dim: int = 256) -> None:
        """``wp.launch(kernel, dim, inputs=params)`` through a recorded ``wp.Launch`` kept per kernel:
        only the parameters that changed since the last frame are re-packed (the same scratch array
        objects come back every frame), which costs a fraction of a full launch's host work. The last
        frame's parameters (input arrays included) stay referenced until the next frame replaces them."""
        if dim == 0:
            return
        cached = self.launches.get(kernel.key)
        if cached is None or cached[2] != block_dim:
            command = wp.launch(kernel, dim, inputs=params, device=self.device, block_dim=block_dim, record_cmd=True)
            self.launches[kernel.key] = (command, list(params), block_dim, dim)
        else:
            command, previous, _, previous_dim = cached
            for i, p in enumerate(params):
                old = previous[i]
                if p is old or (type(p) in (int, float) and type(old) is type(p) and p == old):
                    continue
                command.set_param_at_index(i, p)
                previous[i] = p
            if dim != previous_dim:
                command.set_dim(dim)
                self.launches[kernel.key] = (command, previous, block_dim, dim)
        command.launch()


_workspaces: dict[str, _Workspace] = {}
_workspaces_lock = threading.Lock()


class _workspace:
    """``with _workspace(device) as ws``: the device's shared workspace, or a private one while
    another thread is rendering on the same device."""

    def __init__(self, device) -> None:
        self.device = device
        self.shared = None

    def __enter__(self) -> _Workspace:
        with _workspaces_lock:
            shared = _workspaces.setdefault(str(self.device), _Workspace(self.device))
        if shared.lock.acquire(blocking=False):
            self.shared = shared
            return shared
        return _Workspace(self.device)

    def __exit__(self, *exc) -> None:
        if self.shared is not None:
            self.shared.lock.release()
            self.shared = None


def _batched_composite(device) -> bool:
    """Whether ``device`` composites with ``composite_pixels_batched`` (shared-memory batches: CUDA)."""
    return device.is_cuda


def _launch_composite(ws: _Workspace, num_tiles: int, inputs: list, outputs: list) -> None:
    """Launch the compositing over all tiles: on CUDA one block per tile with shared-memory batches;
    on CPU ``composite_pixels`` as tile ranges on a thread pool."""
    device = ws.device
    if _batched_composite(device):
        ws.launch(k.composite_pixels_batched, num_tiles * _PIXELS_PER_TILE, [0, *inputs, *outputs], _PIXELS_PER_TILE)
        return
    workers = _cpu_workers() if device.is_cpu else 1
    if workers == 1 or num_tiles < 2:
        wp.launch(k.composite_pixels, dim=num_tiles * _PIXELS_PER_TILE, inputs=[0, *inputs],
                  outputs=outputs, device=device, block_dim=_PIXELS_PER_TILE)
        return
    # More chunks than workers balances tiles of very different list lengths.
    bounds = np.linspace(0, num_tiles, min(num_tiles, 8 * workers) + 1).astype(int)

    def launch(begin: int, end: int) -> None:
        wp.launch(k.composite_pixels, dim=(end - begin) * _PIXELS_PER_TILE, inputs=[begin, *inputs],
                  outputs=outputs, device=device, block_dim=_PIXELS_PER_TILE)

    futures = [_thread_pool().submit(launch, int(b), int(e)) for b, e in zip(bounds[:-1], bounds[1:]) if e > b]
    for f in futures:
        f.result()


class _StageTimer:
    """Wall-clock stage times [ms] into ``stats``; a no-op (no device syncs) when ``stats`` is None."""

    def __init__(self, device, stats: dict | None) -> None:
        self.device = device
        self.stats = stats
        self.start = self.last = time.perf_counter() if stats is not None else 0.0

    def lap(self, name: str) -> None:
        if self.stats is None:
            return
        wp.synchronize_device(self.device)
        now = time.perf_counter()
        self.stats[name] = 1e3 * (now - self.last)
        self.last = now

    def finish(self) -> None:
        if self.stats is not None:
            self.stats["total_ms"] = 1e3 * (self.last - self.start)


def rasterize(
    means,
    covariances,
    colors,
    opacities,
    camera: Camera,
    background=(1.0, 1.0, 1.0),
    device=None,
    antialiased: bool = False,
    stats: dict | None = None,
    outputs: str | Iterable[str] = DEFAULT_OUTPUTS,
    device_arrays: bool = False,
) -> RenderOutput:
    """Render 3D Gaussians with the tile rasterizer.

    Array arguments are NumPy-like (converted to float32 and uploaded) or Warp arrays already on
    ``device`` (used in place, no host copy): ``wp.vec3`` / ``wp.mat33`` / ``float32`` of shape (N,),
    or float32 arrays of the NumPy shapes below.

    Args:
        means: Gaussian centres in the world [m], shape (N, 3), float32.
        covariances: World covariances [m^2], shape (N, 3, 3), float32, symmetric positive semi-definite.
        colors: Linear RGB (already evaluated, e.g. by ``render.sh.colors_from_sh``, or on the device
            by ``render.sh.colors_from_sh_device``), shape (N, 3), float32, in [0, 1].
        opacities: Opacity, shape (N,), float32, in [0, 1].
        camera: The camera (image size, intrinsics, pose).
        background: RGB behind the Gaussians, shape (3,).
        device: Warp device; ``None`` = the device of the Warp inputs, else ``wp.get_preferred_device()``.
        antialiased: Scale each opacity by ``sqrt(det(S) / det(S + 0.3 I))``, S the projected 2D
            covariance [px^2] before the 0.3 px^2 low-pass (gsplat's ``rasterize_mode="antialiased"``):
            sub-pixel Gaussians fade instead of growing to the low-pass size.
        stats: If a dict, it receives wall times [ms] of the stages: ``upload_ms`` (host inputs to
            the device), ``projection_ms``, ``binning_sort_ms`` (depth sort, tile counts, scan,
            intersections, tile sort, bounds, packing), ``composite_ms`` (with the uint8 conversion when
            ``rgb8`` is asked for), ``download_ms`` (the asked-for images to the host) and ``total_ms``.
            The device is synchronised at each stage edge only then.
        outputs: The images to return, names from ``OUTPUT_NAMES``: ``"rgb"`` (float), ``"rgb8"``
            (uint8 video frame converted on the device), ``"alpha"``, ``"depth"``; the others are
            None and never leave the device. Default: rgb, alpha, depth. E.g. ``outputs=("rgb8",)``
            downloads 3 bytes per pixel instead of 20 (float RGB, alpha, depth).
        device_arrays: Return the asked-for images as Warp arrays on ``device`` without any host
            copy (``RenderOutput.numpy()`` makes one later); the compositing may still be running.

    Returns:
        The frame (``RenderOutput``): host NumPy arrays, or Warp arrays with ``device_arrays``.
    """
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a render.Camera, got {type(camera).__name__}")
    bg = np.asarray(background, dtype=np.float32)
    if bg.shape != (3,):
        raise ValueError(f"background must have shape (3,), got {bg.shape}")
    if stats is not None and not isinstance(stats, dict):
        raise TypeError(f"stats must be a dict or None, got {type(stats).__name__}")
    wanted = _output_set(outputs)
    device = _resolve_device(device, (means, covariances, colors, opacities))
    timer = _StageTimer(device, stats)

    means_wp = _to_warp("means", means, wp.vec3, None, device)
    n = means_wp.shape[0]
    covariances_wp = _to_warp("covariances", covariances, wp.mat33, n, device)
    colors_wp = _to_warp("colors", colors, wp.vec3, n, device)
    opacities_wp = _to_warp("opacities", opacities, wp.float32, n, device)

    width, height = camera.width, camera.height
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    num_tiles = tiles_x * tiles_y
    tan_x, tan_y = camera.tan_half_fov
    rotation = wp.mat33(camera.rotation.astype(np.float32))
    translation = wp.vec3(camera.world_to_camera[:3, 3].astype(np.float32))
    timer.lap("upload_ms")

    with wp.ScopedDevice(device), _workspace(device) as ws:
        # 1. Project. Depth keys / order are 2N long: radix_sort_pairs needs the scratch half.
        depths = ws.array("depths", n, float)
        depth_keys = ws.array("depth_keys", 2 * n, float)
        order = ws.array("order", 2 * n, int)
        means2d = ws.array("means2d", n, wp.vec2)
        conics = ws.array("conics", n, wp.vec3)
        tile_rects = ws.array("tile_rects", n, wp.vec4i)
        tile_counts = ws.array("tile_counts", n, int)
        effective_opacities = ws.array("effective_opacities", n, float)
        ws.launch(k.project_gaussians, n, [
            means_wp, covariances_wp, rotation, translation, camera.fx, camera.fy, camera.cx, camera.cy,
            1.3 * tan_x, 1.3 * tan_y, width, height, opacities_wp, int(bool(antialiased)),
            depths, depth_keys, order, means2d, conics, tile_rects, tile_counts, effective_opacities])
        timer.lap("projection_ms")
        # 2. Front-to-back order of all Gaussians (stable: equal depths keep index order).
        wp.utils.radix_sort_pairs(depth_keys, order, n)

        # 3.-4. Tile counts in depth order -> exclusive offsets; offsets[n] is the total.
        counters = ws.array("counters", 2, int)  # [visible Gaussians, intersections]
        sorted_counts = ws.array("sorted_counts", n + 1, int, exact=True)
        offsets = ws.array("offsets", n + 1, int, exact=True)
        if n > 0:
            ws.launch(k.gather_tile_counts, n, [order, tile_counts, depth_keys, n, sorted_counts, counters])
            wp.utils.array_scan(sorted_counts, offsets, inclusive=False)
            wp.copy(counters, offsets, dest_offset=1, src_offset=n, count=1)
            num_visible, total = (int(x) for x in counters.numpy())  # the one host sync before compositing
        else:
            num_visible = total = 0

        # 5.-8. (tile, Gaussian) pairs, stable-sorted by tile -> per-tile bounds -> packed rows.
        tile_bounds = ws.array("tile_bounds", num_tiles + 1, int)
        tile_keys = ws.array("tile_keys", 2 * total, int)
        gaussian_ids = ws.array("gaussian_ids", 2 * total, int)
        splat_geometry = ws.array("splat_geometry", total, wp.vec4)
        splat_conic_opacity = ws.array("splat_conic_opacity", total, wp.vec2)
        splat_color_depth = ws.array("splat_color_depth", total, wp.vec4)
        if total > 0:
            ws.launch(k.write_intersections, n, [order, offsets, tile_rects, tiles_x, tile_keys, gaussian_ids])
            wp.utils.radix_sort_pairs(tile_keys, gaussian_ids, total, 0, max(1, (num_tiles - 1).bit_length()))
            ws.launch(k.pack_splats, total, [gaussian_ids, means2d, conics, effective_opacities, colors_wp, depths,
                                             splat_geometry, splat_conic_opacity, splat_color_depth])
        ws.launch(k.find_tile_bounds, num_tiles + 1, [tile_keys, total, tile_bounds])
        timer.lap("binning_sort_ms")

        # 9. Composite (and convert to the uint8 frame). Images that were not asked for are scratch.
        images = {
            name: (wp.empty(shape, dtype=dtype) if name in wanted else ws.array(name, shape, dtype, exact=True))
            for name, shape, dtype in (("rgb", (height, width), wp.vec3), ("alpha", (height, width), float),
                                       ("depth", (height, width), float), ("rgb8", (height, width, 3), wp.uint8))
        }
        _launch_composite(
            ws, num_tiles,
            inputs=[tile_bounds, splat_geometry, splat_conic_opacity, splat_color_depth, wp.vec3(bg),
                    width, height, tiles_x, int("rgb8" in wanted)],
            outputs=[images["rgb"], images["alpha"], images["depth"], images["rgb8"]],
        )
        timer.lap("composite_ms")
        returned = {name: (images[name] if device_arrays else images[name].numpy()) if name in wanted else None
                    for name in OUTPUT_NAMES}
        out = RenderOutput(num_rendered=num_visible, num_intersections=total, **returned)
        timer.lap("download_ms")
        timer.finish()
    logger.debug("rasterized %d/%d Gaussians, %d tile intersections, %dx%d", num_visible, n, total, width, height)
    return out


def render_cloud(cloud, camera: Camera, background=(1.0, 1.0, 1.0), device=None, antialiased: bool = False,
                 stats: dict | None = None, outputs: str | Iterable[str] = DEFAULT_OUTPUTS,
                 device_arrays: bool = False) -> RenderOutput:
    """Render a ``gaussians.GaussianCloud`` (stored form) with view-dependent SH colours.

    Args:
        cloud: Anything with ``means`` (N, 3), ``sh`` (N, K, 3), ``opacities`` (N,) and
            ``covariances()`` (N, 3, 3), as ``GaussianCloud``.
        camera: The camera.
        background: RGB behind the Gaussians, shape (3,).
        device: Warp device, as in ``rasterize``.
        antialiased: As in ``rasterize``.
        stats: As in ``rasterize``.
        outputs: As in ``rasterize``.
        device_arrays: As in ``rasterize``.
    """
    colors = colors_from_sh(cloud.sh, cloud.means, camera.position)
    return rasterize(cloud.means, cloud.covariances(), colors, cloud.opacities, camera, background, device,
                     antialiased=antialiased, stats=stats, outputs=outputs, device_arrays=device_arrays)
