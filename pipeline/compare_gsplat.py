"""Our Warp tile rasterizer against gsplat on the same Gaussians: PSNR between the images, time per frame.

Run (on a CUDA machine with gsplat; third-party imports: numpy, warp, torch, gsplat)::

    python3 -m pipeline.compare_gsplat --gaussians 300000 --width 1920 --height 1080 --frames 20 [--scene SCENE.npz]
    python3 -m pipeline.compare_gsplat --no-gsplat --device cpu --gaussians 5000 --size 128   # ours only

Both renderers get identical inputs: world means, world covariances (gsplat's ``covars=``, so no
quaternion round trip), post-activation RGB, opacities, one pinhole camera (gsplat's world-to-camera
``viewmats`` and ``Ks`` are ``render.Camera``'s OpenCV convention, pixel centres at +0.5), the same
near plane (``render._kernels.NEAR_PLANE``), background and low-pass (``LOW_PASS`` = gsplat's
``eps2d``); gsplat in ``classic`` mode with ``packed=False``. The Gaussians are the synthetic
avatar-like cloud of ``pipeline.render_bench`` or, with ``--scene``, a prepared scene's render groups at
frame 0 (particle positions, rest covariances, SH colours seen from the camera).

Known differences that bound the PSNR: we cut each Gaussian at its 3-sigma ellipse and clamp
alpha at 0.99 (the INRIA rasterizer); gsplat bins by an opacity-aware 3.33-sigma box, evaluates
every pixel of those tiles and clamps alpha at 0.999.

Timings (medians over ``--frames`` after a warm-up that compiles both): ours as one
``render.rasterize`` call on device-resident inputs (it returns host images, so it includes the
download of RGB, alpha and depth), ours without the download (the stage-timed run's total minus
its download stage; stages synchronised at their edges), ours with RGB and alpha left on the device
(``device_arrays=True``, then a device synchronisation: like gsplat's timing), ours downloading only
the uint8 RGB (``outputs=("rgb8",)``, as ``pipeline.run``), our per-stage split, and gsplat on device
tensors between ``torch.cuda.synchronize()`` calls (and with ``.cpu()`` of its RGB and alpha).
Prints one JSON line; exit status 2 when gsplat or a CUDA device for it is missing.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import numpy as np
import warp as wp

from render import LOW_PASS, NEAR_PLANE, Camera, colors_from_sh, frame_points, rasterize

from .render_bench import bench_inputs

__all__ = ["gsplat_camera", "psnr", "scene_inputs", "time_ours", "time_gsplat", "main"]

logger = logging.getLogger(__name__)


def gsplat_camera(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """gsplat's ``(viewmat, K)`` of ``camera``: world-to-camera (4, 4) and intrinsics (3, 3), float32."""
    K = np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]], np.float32)
    return np.asarray(camera.world_to_camera, np.float32).copy(), K


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR [dB] between two images with values in [0, 1] (clipped); inf when identical."""
    a = np.clip(np.asarray(a, np.float64), 0.0, 1.0)
    b = np.clip(np.asarray(b, np.float64), 0.0, 1.0)
    if a.shape != b.shape:
        raise ValueError(f"images must have the same shape, got {a.shape} and {b.shape}")
    mse = float(np.mean((a - b) ** 2))
    return float("inf") if mse == 0.0 else 10.0 * float(np.log10(1.0 / mse))


def scene_inputs(path: str, width: int, height: int) -> tuple:
    """A prepared scene's render groups at frame 0: ``(means, covariances, colors, opacities, camera)``.

    Means are the particles' frame-0 positions, covariances the rest ones (the first pose's limb
    rotation is not applied: both renderers see the same Gaussians either way), colours the SH
    evaluated from the camera (framing all the Gaussians from the front, slightly above).
    """
    from .scene import load_scene

    scene = load_scene(path)
    if not scene.render_groups:
        raise ValueError(f"{path}: the scene has no render groups")
    x = scene.particles.positions
    means = np.concatenate([x[g.particle_index] for g in scene.render_groups]).astype(np.float32)
    covariances = np.concatenate([g.rest_covariances for g in scene.render_groups]).astype(np.float32)
    opacities = np.concatenate([g.opacities for g in scene.render_groups]).astype(np.float32)
    camera = frame_points(means, width=width, height=height)
    colors = np.concatenate([colors_from_sh(g.sh, x[g.particle_index], camera.position) for g in scene.render_groups])
    return means, covariances, np.clip(colors, 0.0, 1.0).astype(np.float32), opacities, camera


def time_ours(means, covariances, colors, opacities, camera: Camera, background, device, frames: int) -> dict:
    """Our rasterizer on device-resident Warp arrays: image, median ms per frame with and without
    the host download, with the uint8 RGB only, and the stage split (see the module docstring)."""
    device = wp.get_device(device)
    inputs = [wp.array(means, dtype=wp.vec3, device=device), wp.array(covariances, dtype=wp.mat33, device=device),
              wp.array(colors, dtype=wp.vec3, device=device), wp.array(opacities, dtype=float, device=device)]
    out = rasterize(*inputs, camera, background, device=device)  # compile / load the kernels
    times = []
    for _ in range(frames):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        out = rasterize(*inputs, camera, background, device=device)
        times.append(time.perf_counter() - t0)
    on_device, rgb8 = [], []
    for _ in range(frames):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        rasterize(*inputs, camera, background, device=device, outputs=("rgb", "alpha"), device_arrays=True)
        wp.synchronize_device(device)
        on_device.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rasterize(*inputs, camera, background, device=device, outputs=("rgb8",))
        rgb8.append(time.perf_counter() - t0)
    stages = []
    for _ in range(frames):
        stages.append({})
        rasterize(*inputs, camera, background, device=device, stats=stages[-1])
    return {
        "image": out.rgb, "alpha": out.alpha,
        "ms": 1e3 * float(np.median(times)),
        "no_download_ms": float(np.median([s["total_ms"] - s["download_ms"] for s in stages])),
        "device_ms": 1e3 * float(np.median(on_device)), "rgb8_ms": 1e3 * float(np.median(rgb8)),
        "stages_ms": {name: float(np.median([s[name] for s in stages])) for name in stages[0]},
        "num_rendered": int(out.num_rendered), "num_intersections": int(out.num_intersections),
    }


def time_gsplat(gsplat, torch, means, covariances, colors, opacities, camera: Camera, background,
                frames: int) -> dict:
    """gsplat's ``rasterization`` on CUDA tensors (classic, unpacked, covariances given): image and
    median ms per frame without and with the host copy of RGB and alpha."""
    dev = torch.device("cuda")
    viewmat, K = gsplat_camera(camera)

    def t(a):
        return torch.as_tensor(np.ascontiguousarray(a, np.float32), device=dev)

    args = dict(means=t(means), quats=None, scales=None, opacities=t(opacities), colors=t(colors),
                viewmats=t(viewmat)[None], Ks=t(K)[None], width=camera.width, height=camera.height,
                near_plane=float(NEAR_PLANE), eps2d=float(LOW_PASS), packed=False,
                backgrounds=t(np.asarray(background, np.float32))[None], render_mode="RGB",
                rasterize_mode="classic", covars=t(covariances))
    with torch.no_grad():
        for _ in range(2):  # the first call compiles gsplat's CUDA extension
            rgb, alpha, _ = gsplat.rasterization(**args)
        torch.cuda.synchronize()
        times, with_copy = [], []
        for _ in range(frames):
            torch.cuda.synchronize()
            t0 = time.perf_counter()
            rgb, alpha, _ = gsplat.rasterization(**args)
            torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
        for _ in range(frames):
            torch.cuda.synchronize()
            t0 = time.perf_counter()
            rgb, alpha, _ = gsplat.rasterization(**args)
            host = (rgb.cpu(), alpha.cpu())
            with_copy.append(time.perf_counter() - t0)
    return {"image": host[0][0].numpy(), "alpha": host[1][0, ..., 0].numpy(),
            "ms": 1e3 * float(np.median(times)), "with_download_ms": 1e3 * float(np.median(with_copy))}


def _import_gsplat():
    """``(gsplat, torch)``, or a reason why gsplat cannot run here."""
    try:
        import torch
    except ImportError as e:
        return None, f"torch is not importable ({e})"
    try:
        import gsplat
    except ImportError as e:
        return None, f"gsplat is not importable ({e}); install it (see ../shared/gpu/README.md) or pass --no-gsplat"
    if not torch.cuda.is_available():
        return None, "gsplat needs a CUDA device, and torch sees none; pass --no-gsplat to time ours only"
    return (gsplat, torch), None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m pipeline.compare_gsplat", description=__doc__.split("\n\n")[0])
    parser.add_argument("--gaussians", type=int, default=300000, help="synthetic Gaussians (ignored with --scene)")
    parser.add_argument("--size", type=int, default=512, help="square image side (unless --width/--height)")
    parser.add_argument("--width", type=int, default=None)
    parser.add_argument("--height", type=int, default=None)
    parser.add_argument("--frames", type=int, default=20, help="timed frames of each renderer")
    parser.add_argument("--scene", default=None, help="prepared scene .npz: render its groups at frame 0 instead")
    parser.add_argument("--device", default=None,
                        help="Warp device for ours (default: cuda:0 with gsplat, else Warp's preferred)")
    parser.add_argument("--no-gsplat", action="store_true", help="time ours only (no torch / gsplat needed)")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    wp.config.quiet = True
    if args.frames < 1:
        parser.error(f"--frames must be >= 1, got {args.frames}")
    gs = None
    if not args.no_gsplat:
        gs, why = _import_gsplat()
        if gs is None:
            print(f"error: {why}", file=sys.stderr)
            return 2
    device = wp.get_device(args.device or ("cuda:0" if gs is not None else None))
    width, height = args.width or args.size, args.height or args.size
    background = (1.0, 1.0, 1.0)
    if args.scene:
        means, covariances, colors, opacities, camera = scene_inputs(args.scene, width, height)
        source = args.scene
    else:
        try:
            means, covariances, colors, opacities, camera, _ = bench_inputs(args.gaussians, width, height)
        except ValueError as e:
            parser.error(str(e))
        source = "pipeline.render_bench.avatar_like_cloud"
    ours = time_ours(means, covariances, colors, opacities, camera, background, device, args.frames)
    result = {
        "source": source, "gaussians": int(len(means)), "width": width, "height": height, "frames": args.frames,
        "device": str(device), "warp": wp.__version__,
        "ours_ms": ours["ms"], "ours_no_download_ms": ours["no_download_ms"], "ours_device_ms": ours["device_ms"],
        "ours_rgb8_ms": ours["rgb8_ms"], "ours_stages_ms": ours["stages_ms"],
        "ours_num_rendered": ours["num_rendered"], "ours_num_intersections": ours["num_intersections"],
    }
    if gs is not None:
        gsplat, torch = gs
        theirs = time_gsplat(gsplat, torch, means, covariances, colors, opacities, camera, background, args.frames)
        diff = np.abs(np.clip(ours["image"], 0, 1) - np.clip(theirs["image"], 0, 1))
        result.update({
            "gsplat": getattr(gsplat, "__version__", "?"), "torch": torch.__version__,
            "gpu": torch.cuda.get_device_name(0),
            "gsplat_ms": theirs["ms"], "gsplat_with_download_ms": theirs["with_download_ms"],
            "psnr_rgb_db": psnr(ours["image"], theirs["image"]), "psnr_alpha_db": psnr(ours["alpha"], theirs["alpha"]),
            "max_abs_diff": float(diff.max()), "mean_abs_diff": float(diff.mean()),
            "ours_no_download_over_gsplat": ours["no_download_ms"] / theirs["ms"],
            "ours_device_over_gsplat": ours["device_ms"] / theirs["ms"],
        })
    line = json.dumps(result)
    print(line)
    if args.out:
        from pathlib import Path

        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(line + "\n")
        tmp.replace(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
