"""``rasterize(outputs=..., device_arrays=...)``: the uint8 frame converted on the device equals the host
conversion bit for bit, partial outputs equal the full call's arrays, and the pipeline's videos do not
change now that it downloads only the uint8 frame (CPU, tiny scenes)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import imageio.v3 as iio
import numpy as np
import pytest
import warp as wp

import render
from render import Camera, rasterize, render_cloud, to_uint8
from render import _kernels as k
from render.rasterize import DEFAULT_OUTPUTS, OUTPUT_NAMES

DEVICE = "cpu"
IMAGES = ("rgb", "alpha", "depth")


def _random_scene(n: int = 300, seed: int = 0):
    """``n`` random Gaussians in front of a 64x48 camera; colours partly outside [0, 1] so the
    uint8 conversion clips on both sides."""
    rng = np.random.default_rng(seed)
    means = rng.uniform([-1.0, -0.8, -1.0], [1.0, 0.8, 1.0], (n, 3))
    axes = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    scales = rng.uniform(0.01, 0.15, (n, 3))
    covariances = np.einsum("nij,nj,nkj->nik", axes, scales**2, axes)
    colors = rng.uniform(-0.3, 1.3, (n, 3))
    opacities = rng.uniform(0.05, 1.0, n)
    camera = Camera.look_at((0.0, 0.0, 3.5), (0.0, 0.0, 0.0), fov_deg=50.0, width=64, height=48)
    return [a.astype(np.float32) for a in (means, covariances, colors, opacities)], camera


@pytest.fixture(scope="module")
def scene():
    arrays, camera = _random_scene()
    return arrays, camera, rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE)


def test_rgb8_from_the_device_equals_the_host_conversion_of_the_float_rgb(scene):
    arrays, camera, full = scene
    out = rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE, outputs=("rgb8",))
    assert out.rgb8.dtype == np.uint8 and out.rgb8.shape == (48, 64, 3)
    assert full.rgb.min() < 0.0 and full.rgb.max() > 1.0  # both clips are exercised
    assert len(np.unique(out.rgb8)) > 100  # and most levels in between
    np.testing.assert_array_equal(out.rgb8, to_uint8(full.rgb))


def test_rgb_to_uint8_kernel_matches_to_uint8_at_every_rounding_edge_and_on_special_values():
    edges = ((np.arange(256) + 0.5) / 255.0).astype(np.float32)
    around = [edges]
    up, down = edges.copy(), edges.copy()
    for _ in range(32):  # 32 float32 steps either side of every (k + 0.5) / 255
        up, down = np.nextafter(up, np.float32(2.0)), np.nextafter(down, np.float32(-1.0))
        around += [up, down]
    special = np.array([np.nan, -np.nan, np.inf, -np.inf, -0.0, 0.0, 1.0, -1e-30, 1e-45, 1.0000001, 3e38, -3e38],
                       np.float32)
    values = np.concatenate(around + [special])
    values = np.concatenate([values, np.zeros(-len(values) % 3, np.float32)]).reshape(1, -1, 3)
    rgb8 = wp.empty(values.shape, dtype=wp.uint8, device=DEVICE)
    wp.launch(k.rgb_to_uint8, dim=values.shape[:2], inputs=[wp.array(values, dtype=wp.vec3, device=DEVICE)],
              outputs=[rgb8], device=DEVICE)
    np.testing.assert_array_equal(rgb8.numpy(), to_uint8(values))


@pytest.mark.parametrize("outputs", [("alpha",), ("depth",), ("rgb",), "depth", ("rgb8", "alpha"), ()])
def test_requesting_some_outputs_gives_the_full_calls_arrays_and_none_for_the_rest(scene, outputs):
    arrays, camera, full = scene
    out = rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE, outputs=outputs)
    wanted = {outputs} if isinstance(outputs, str) else set(outputs)
    for name in IMAGES:
        if name in wanted:
            assert isinstance(getattr(out, name), np.ndarray)
            np.testing.assert_array_equal(getattr(out, name), getattr(full, name))
        else:
            assert getattr(out, name) is None
    assert (out.rgb8 is None) == ("rgb8" not in wanted)
    assert (out.num_rendered, out.num_intersections) == (full.num_rendered, full.num_intersections)


def test_the_default_is_rgb_alpha_depth_on_the_host(scene):
    _, _, full = scene
    assert DEFAULT_OUTPUTS == IMAGES and set(OUTPUT_NAMES) == {*IMAGES, "rgb8"}
    assert all(isinstance(getattr(full, name), np.ndarray) for name in IMAGES) and full.rgb8 is None
    assert full.rgb.shape == (48, 64, 3) and full.alpha.shape == full.depth.shape == (48, 64)
    assert full.alpha.max() > 0.5  # something was drawn


def test_device_arrays_stay_warp_arrays_until_numpy(scene):
    arrays, camera, full = scene
    out = rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE, outputs=("rgb", "rgb8", "depth"),
                    device_arrays=True)
    for name in ("rgb", "rgb8", "depth"):
        assert isinstance(getattr(out, name), wp.array) and getattr(out, name).device == wp.get_device(DEVICE)
    assert out.alpha is None
    assert out.rgb.dtype == wp.vec3 and out.rgb.shape == (48, 64) and out.rgb8.shape == (48, 64, 3)
    host = out.numpy()
    assert isinstance(host, render.RenderOutput) and host.alpha is None
    np.testing.assert_array_equal(host.rgb, full.rgb)
    np.testing.assert_array_equal(host.depth, full.depth)
    np.testing.assert_array_equal(host.rgb8, to_uint8(full.rgb))
    assert host.numpy().rgb is host.rgb  # host arrays are kept as they are


def test_render_cloud_passes_outputs_through(scene):
    (means, covariances, colors, opacities), camera, _ = scene
    sh = ((np.clip(colors, 0.0, 1.0) - 0.5) / 0.28209479177387814)[:, None, :].astype(np.float32)  # degree 0
    cloud = SimpleNamespace(means=means, sh=sh, opacities=opacities, covariances=lambda: covariances)
    full = render_cloud(cloud, camera, device=DEVICE)
    out = render_cloud(cloud, camera, device=DEVICE, outputs=["rgb8"], device_arrays=True)
    assert out.rgb is None and isinstance(out.rgb8, wp.array)
    np.testing.assert_array_equal(out.rgb8.numpy(), to_uint8(full.rgb))


def test_stats_name_the_same_stages_whatever_the_outputs(scene):
    arrays, camera, _ = scene
    plain, rgb8 = {}, {}
    rasterize(*arrays, camera, device=DEVICE, stats=plain)
    rasterize(*arrays, camera, device=DEVICE, stats=rgb8, outputs="rgb8")  # converted while compositing
    assert list(plain) == ["upload_ms", "projection_ms", "binning_sort_ms", "composite_ms", "download_ms", "total_ms"]
    assert list(rgb8) == list(plain)
    assert all(v >= 0.0 for v in rgb8.values())


def test_outputs_errors_name_the_allowed_values(scene):
    arrays, camera, _ = scene
    with pytest.raises(ValueError, match=r"outputs must be names from \('rgb', 'rgb8', 'alpha', 'depth'\), "
                                         r"got unknown \['rgba'\]"):
        rasterize(*arrays, camera, device=DEVICE, outputs=("rgb", "rgba"))
    with pytest.raises(TypeError, match="outputs must be a name or a sequence of names .*, got int"):
        rasterize(*arrays, camera, device=DEVICE, outputs=3)


# ------------------------------------------------------------------------------------ pipeline


def _decoded_frames(path: Path) -> list[np.ndarray]:
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    try:
        return [np.frombuffer(f, np.uint8).reshape(h, w, 3).copy() for f in gen]
    finally:
        gen.close()


def test_two_frame_pipeline_video_and_pngs_are_unchanged_by_the_device_uint8(tmp_path, monkeypatch):
    """The same run twice: as it is (uint8 frame converted on the device), then with ``rasterize``
    forced back to the old host path (float RGB downloaded, ``to_uint8`` on the host)."""
    from pipeline.config import load_config
    from pipeline.run import run

    original = render.rasterize
    asked = []

    def spy(*args, **kwargs):
        asked.append(tuple(kwargs.get("outputs", DEFAULT_OUTPUTS)))
        return original(*args, **kwargs)

    def host_path(*args, outputs=DEFAULT_OUTPUTS, **kwargs):
        out = original(*args, **kwargs)  # rgb, alpha, depth on the host
        return dataclasses.replace(out, rgb8=to_uint8(out.rgb)) if "rgb8" in outputs else out

    cameras = "[{name: front}, {name: orbit, type: orbit, azimuth_speed_dps: 900.0, elevation_deg: 25.0}]"
    overrides = ["avatar.num_gaussians=3000", "sim.dx_m=0.04", "render.width=96", "render.height=90",
                 "sim.frames=2", "sim.device=cpu", "eval.frames=[2]", f"render.cameras={cameras}",
                 "render.save_frames=true", "render.gallery=false"]
    runs = {}
    for label, rasterizer in (("device", spy), ("host", host_path)):
        monkeypatch.setattr(render, "rasterize", rasterizer)
        runs[label] = run(load_config(overrides=overrides), tmp_path / label, progress=False)
    assert asked == [("rgb8",)] * 4  # 2 frames x 2 cameras, only the uint8 frame downloaded

    device, host = runs["device"], runs["host"]
    assert [p.name for p in device.videos] == [p.name for p in host.videos] == ["video.mp4", "orbit.mp4"]
    for a, b in zip(device.videos, host.videos):
        frames_a, frames_b = _decoded_frames(a), _decoded_frames(b)
        assert len(frames_a) == len(frames_b) == 2 and frames_a[0].shape == (90, 96, 3)
        for fa, fb in zip(frames_a, frames_b):
            np.testing.assert_array_equal(fa, fb)
    for name in ("front", "orbit"):
        for f in (0, 1):
            png = f"frames/{name}/{f:05d}.png"
            np.testing.assert_array_equal(iio.imread(device.out_dir / png), iio.imread(host.out_dir / png))


def test_reused_scratch_arrays_do_not_change_a_frame(scene):
    """The rasterizer keeps its scratch arrays between frames: a frame rendered after a larger and a
    smaller one, and one rendered from two threads at once, equal the first render bit for bit."""
    arrays, camera, full = scene
    big = _random_scene(1200, seed=5)
    rasterize(*big[0], big[1], device=DEVICE)  # grows the scratch arrays
    rasterize(*[a[:7] for a in arrays], camera, device=DEVICE)  # leaves stale rows behind
    rasterize(*[a[:0] for a in arrays], camera, device=DEVICE)  # nothing to draw
    again = rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE)
    for name in IMAGES:
        np.testing.assert_array_equal(getattr(again, name), getattr(full, name))
    assert (again.num_rendered, again.num_intersections) == (full.num_rendered, full.num_intersections)

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        frames = list(pool.map(lambda _: rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE),
                               range(4)))
    for frame in frames:
        np.testing.assert_array_equal(frame.rgb, full.rgb)


@pytest.mark.parametrize("size", [(64, 48), (37, 21)], ids=["whole tiles", "partial edge tiles"])
def test_the_cuda_compositing_kernel_gives_the_cpu_kernels_image_bit_for_bit(monkeypatch, size):
    """``composite_pixels_batched`` (shared-memory batches, used on CUDA) run through Warp's CPU tile
    emulation equals ``composite_pixels`` exactly: long lists (several batches), early stops, tiles
    cut by the image edge, the uint8 frame."""
    import importlib

    rasterize_module = importlib.import_module("render.rasterize")  # the module (render.rasterize is the function)

    arrays, camera = _random_scene(1500, seed=7)  # ~1000-splat lists: several 256-row batches per tile
    camera = Camera.look_at((0.0, 0.0, 3.5), (0.0, 0.0, 0.0), fov_deg=50.0, width=size[0], height=size[1])
    outputs = ("rgb", "rgb8", "alpha", "depth")
    plain = rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE, outputs=outputs)
    assert plain.num_intersections > 3 * 256
    monkeypatch.setattr(rasterize_module, "_batched_composite", lambda device: True)
    batched = rasterize(*arrays, camera, background=(0.2, 0.9, 1.0), device=DEVICE, outputs=outputs)
    for name in outputs:
        np.testing.assert_array_equal(getattr(batched, name), getattr(plain, name))
    assert plain.alpha.max() > 0.999  # some pixels stopped early (transmittance floor)
