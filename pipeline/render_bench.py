"""CPU/GPU timing of ``render.rasterize`` on a synthetic avatar-like cloud.

Run: ``python -m pipeline.render_bench --gaussians 25000 --size 512 --frames 10 [--device cpu]``;
``--width 1920 --height 1080 --ground 5 --antialiased`` for a full-HD frame with a checkerboard ground
of half-size 5 m (its Gaussians count towards ``--gaussians``); ``--threads N`` composites on N CPU
threads (default: all usable cores). Logs per-stage medians.

``--modes host8,full,rgb8,device`` times what the frame returns, interleaved frame by frame: ``full``
(float RGB, alpha and depth to the host; the default, and the only mode unless asked), ``host8``
(``full`` plus ``render.video.to_uint8`` of the RGB on the host: the video frame as ``pipeline.run``
made it before ``outputs=``), ``rgb8`` (only the uint8 RGB, converted on the device: the video frame
as ``pipeline.run`` makes it now), ``device`` (the uint8 RGB left on the device, no download). Each
mode's frame ends with a device synchronisation; one line per mode, its stage split included
(``host8`` adds ``host_to_uint8_ms`` to it and to ``total_ms``).

``--kernel-times`` (CUDA) adds, per mode, the GPU time of every kernel, sort, scan, copy and memset
of one frame (``wp.timing_begin``: CUDA events around each activity, averaged over the frames),
their sum, and the frame's wall time in the same frames: the difference is host-side launch work.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np
import warp as wp

from render import concatenate_gaussians, frame_points, ground_checkerboard, orbit_camera, rasterize, to_uint8

logger = logging.getLogger(__name__)

# Body parts as axis-aligned ellipsoids: centre [m], semi-axes [m]; a 1.8 m figure facing +z.
_PARTS = np.array(
    [
        [0.0, 1.65, 0.0, 0.10, 0.12, 0.11],  # head
        [0.0, 1.25, 0.0, 0.20, 0.28, 0.12],  # torso
        [0.0, 0.92, 0.0, 0.18, 0.12, 0.11],  # hips
        [-0.32, 1.20, 0.0, 0.05, 0.28, 0.05],  # arms
        [0.32, 1.20, 0.0, 0.05, 0.28, 0.05],
        [-0.10, 0.45, 0.0, 0.07, 0.42, 0.07],  # legs
        [0.10, 0.45, 0.0, 0.07, 0.42, 0.07],
    ]
)


def avatar_like_cloud(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    """Flat Gaussians on the surface of a few ellipsoids: means (N,3), covariances (N,3,3), colours (N,3), opacities (N,)."""
    rng = np.random.default_rng(seed)
    area = _PARTS[:, 3] * _PARTS[:, 4] + _PARTS[:, 4] * _PARTS[:, 5] + _PARTS[:, 3] * _PARTS[:, 5]
    part = rng.choice(len(_PARTS), size=n, p=area / area.sum())
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    semi = _PARTS[part, 3:]
    means = _PARTS[part, :3] + d * semi
    normal = d / semi
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tangent = np.cross(normal, rng.normal(size=(n, 3)))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    frame = np.stack([tangent, np.cross(normal, tangent), normal], axis=2)  # columns
    spacing = np.sqrt(2.0 * area.sum() * 4.0 * np.pi / 3.0 / n)  # rough mean spacing on the surface [m]
    scales = np.stack([rng.uniform(0.6, 1.2, n) * spacing, rng.uniform(0.4, 0.8, n) * spacing, np.full(n, 1e-3)], 1)
    covariances = np.einsum("nij,nj,nkj->nik", frame, scales**2, frame)
    colors = np.clip(0.5 + 0.3 * rng.normal(size=(n, 3)), 0.0, 1.0)
    opacities = rng.uniform(0.5, 1.0, n)
    return tuple(a.astype(np.float32) for a in (means, covariances, colors, opacities))


def bench_inputs(gaussians: int, width: int, height: int, ground: float = 0.0) -> tuple:
    """The benchmark's Gaussians and camera: an avatar-like cloud (plus a checkerboard ground of
    half-size ``ground`` [m], its Gaussians counted in ``gaussians``) framed by the camera.

    Returns:
        ``(means (N, 3), covariances (N, 3, 3), colors (N, 3), opacities (N,), camera, num_ground)``,
        float32 host arrays.
    """
    parts = []
    if ground > 0.0:
        parts.append(ground_checkerboard(ground, 0.5))
    num_ground = sum(len(p[0]) for p in parts)
    num_avatar = gaussians - num_ground
    if num_avatar <= 0:
        raise ValueError(f"gaussians must exceed the {num_ground} ground Gaussians, got {gaussians}")
    parts.insert(0, avatar_like_cloud(num_avatar))
    means, covariances, colors, opacities = concatenate_gaussians(*parts)
    if ground > 0.0:
        camera = orbit_camera((0.0, 0.9, 0.0), 3.0, 30.0, 15.0, 45.0, width, height)
    else:
        camera = frame_points(parts[0][0], width=width, height=height)
    return means, covariances, colors, opacities, camera, num_ground


#: ``--modes``: name -> ``rasterize`` keywords (``host8`` also converts the float RGB on the host).
MODES = {
    "full": {},
    "host8": {},
    "rgb8": {"outputs": ("rgb8",)},
    "device": {"outputs": ("rgb8",), "device_arrays": True},
}


def _frame(mode: str, inputs: list, camera, device, antialiased: bool, stats: dict | None = None) -> None:
    """One frame of ``mode`` (see the module docstring), ending with a device synchronisation."""
    out = rasterize(*inputs, camera, device=device, antialiased=antialiased, stats=stats, **MODES[mode])
    if mode == "host8":
        t0 = time.perf_counter()
        to_uint8(out.rgb)
        if stats is not None:
            total = stats.pop("total_ms")  # keep total_ms the last stage
            stats["host_to_uint8_ms"] = 1e3 * (time.perf_counter() - t0)
            stats["total_ms"] = total + stats["host_to_uint8_ms"]
    wp.synchronize_device(device)


def _modes(text: str) -> list[str]:
    names = [m.strip() for m in text.split(",") if m.strip()]
    unknown = [m for m in names if m not in MODES]
    if not names or unknown or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"must be distinct names from {', '.join(MODES)}, got {text!r}")
    return names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--gaussians", type=int, default=25000, help="total, ground included")
    parser.add_argument("--size", type=int, default=512, help="square image side (unless --width/--height)")
    parser.add_argument("--width", type=int, default=None)
    parser.add_argument("--height", type=int, default=None)
    parser.add_argument("--ground", type=float, default=0.0, help="ground half-size [m]; 0 = no ground")
    parser.add_argument("--antialiased", action="store_true")
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--device", default=None)
    parser.add_argument("--threads", type=int, default=None, help="CPU compositing threads (default: all cores)")
    parser.add_argument("--kernel-times", action="store_true",
                        help="CUDA: GPU time per kernel / memcpy / memset of a frame (wp.timing_begin)")
    parser.add_argument("--modes", type=_modes, default=["full"],
                        help=f"comma-separated outputs to time, from {', '.join(MODES)} (default: full)")
    args = parser.parse_args()
    if args.threads is not None:
        if args.threads < 1:
            raise SystemExit(f"--threads must be >= 1, got {args.threads}")
        os.environ["PIAVATAR_RENDER_THREADS"] = str(args.threads)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    wp.config.quiet = True
    device = wp.get_device(args.device)
    width, height = args.width or args.size, args.height or args.size
    try:
        means, covariances, colors, opacities, camera, num_ground = bench_inputs(args.gaussians, width, height,
                                                                                 args.ground)
    except ValueError as e:
        raise SystemExit(f"--{e}") from None
    num_avatar = len(means) - num_ground
    inputs = [wp.array(means, dtype=wp.vec3, device=device), wp.array(covariances, dtype=wp.mat33, device=device),
              wp.array(colors, dtype=wp.vec3, device=device), wp.array(opacities, dtype=float, device=device)]
    out = rasterize(*inputs, camera, device=device, antialiased=args.antialiased)  # compile / load
    if any("outputs" in MODES[m] for m in args.modes):
        rgb8 = rasterize(*inputs, camera, device=device, antialiased=args.antialiased, outputs="rgb8").rgb8
        logger.info("rgb8 from the device equals to_uint8(rgb) on the host: %s",
                    bool(np.array_equal(rgb8, to_uint8(out.rgb))))
    times = {m: [] for m in args.modes}
    stages = {m: [] for m in args.modes}
    for _ in range(args.frames):
        for m in args.modes:
            wp.synchronize_device(device)
            t0 = time.perf_counter()
            _frame(m, inputs, camera, device, args.antialiased)
            times[m].append(time.perf_counter() - t0)
    for _ in range(args.frames):
        for m in args.modes:
            stages[m].append({})
            _frame(m, inputs, camera, device, args.antialiased, stats=stages[m][-1])
    logger.info(
        "%s (%s compositing threads): %d Gaussians (%d ground; %d rendered, %d tile intersections), %dx%d, "
        "coverage %.0f%%",
        device, os.environ.get("PIAVATAR_RENDER_THREADS", "all") if device.is_cpu else "-", len(means),
        len(means) - num_avatar, out.num_rendered, out.num_intersections, width, height,
        100.0 * float((out.alpha > 0.5).mean()),
    )
    for m in args.modes:
        logger.info("%-6s median %.1f ms/frame, min %.1f ms over %d frames; stage medians [ms] (synchronised): %s",
                    m, 1e3 * np.median(times[m]), 1e3 * min(times[m]), args.frames,
                    ", ".join(f"{k} {np.median([s[k] for s in stages[m]]):.2f}" for k in stages[m][0]))
    if args.kernel_times and device.is_cuda:
        for m in args.modes:
            log_kernel_times(m, inputs, camera, device, args.antialiased, args.frames)


def log_kernel_times(mode: str, inputs: list, camera, device, antialiased: bool, frames: int) -> dict[str, float]:
    """Log and return the mean GPU time [ms] per frame of each activity of ``mode``'s frame (CUDA)."""
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    t0 = time.perf_counter()
    for _ in range(frames):
        _frame(mode, inputs, camera, device, antialiased)
    wall_ms = 1e3 * (time.perf_counter() - t0) / frames
    results = wp.timing_end()
    per_activity: dict[str, float] = {}
    for r in results:
        per_activity[r.name] = per_activity.get(r.name, 0.0) + r.elapsed / frames
    gpu_ms = sum(per_activity.values())
    logger.info("%-6s GPU activities per frame (ms): %s; sum %.3f ms, wall %.3f ms (timed with events)", mode,
                ", ".join(f"{name} {ms:.3f}" for name, ms in sorted(per_activity.items(), key=lambda x: -x[1])),
                gpu_ms, wall_ms)
    return per_activity


if __name__ == "__main__":
    main()
