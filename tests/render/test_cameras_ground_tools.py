"""Tests of render/ additions: intrinsics / orbit / follow cameras, ground, gallery, antialiased mode,
stage timings, rigid-motion SH invariance, the real udon PLY and scripts/render_ply.py."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from render import (
    Camera,
    FollowCamera,
    colors_from_sh,
    concatenate_gaussians,
    default_view,
    gallery,
    ground_checkerboard,
    orbit_camera,
    rasterize,
    rasterize_reference,
    render_ply,
    write_png,
    write_video,
)

DEVICE = "cpu"
REPO = Path(__file__).resolve().parents[2]


def _psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)


def _rotation(axis, angle_deg):
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(angle_deg)
    return np.eye(3) + math.sin(a) * k + (1.0 - math.cos(a)) * k @ k


def _scene(rng, n, spread=0.6, scale=(0.01, 0.12)):
    means = rng.uniform(-spread, spread, (n, 3))
    rot = np.stack([_rotation(rng.normal(size=3), rng.uniform(0, 180)) for _ in range(n)])
    s = rng.uniform(*scale, (n, 3))
    covariances = np.einsum("nij,nj,nkj->nik", rot, s**2, rot)
    return tuple(a.astype(np.float32) for a in (means, covariances, rng.uniform(0, 1, (n, 3)), rng.uniform(0.2, 1, n)))


# ----------------------------------------------------------------------------------------------- cameras


def test_from_intrinsics_matches_look_at_and_accepts_3x4():
    ref = Camera.look_at((0.5, 1.0, 2.0), (0.0, 0.8, 0.0), fov_deg=50.0, width=64, height=48)
    cam = Camera.from_intrinsics(ref.fx, ref.fy, ref.cx, ref.cy, 64, 48, ref.world_to_camera[:3])
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (10, 3))
    for a, b in zip(cam.project(points), ref.project(points)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-5)
    off = Camera.from_intrinsics(100.0, 110.0, 10.5, 20.25, 64, 48, np.eye(4))
    (uv,), _ = off.project([[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(uv, [10.5, 20.25])


def test_from_intrinsics_errors():
    with pytest.raises(ValueError, match=r"world_to_camera must have shape \(4, 4\) or \(3, 4\), got \(3, 3\)"):
        Camera.from_intrinsics(1.0, 1.0, 0.0, 0.0, 8, 8, np.eye(3))
    with pytest.raises(ValueError, match="world_to_camera must be rigid"):
        Camera.from_intrinsics(1.0, 1.0, 0.0, 0.0, 8, 8, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="world_to_camera must be rigid"):
        Camera.from_intrinsics(1.0, 1.0, 0.0, 0.0, 8, 8, np.diag([-1.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="world_to_camera must be finite"):
        Camera.from_intrinsics(1.0, 1.0, 0.0, 0.0, 8, 8, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="fx must be a positive finite focal length"):
        Camera.from_intrinsics(0.0, 1.0, 0.0, 0.0, 8, 8, np.eye(4))


def test_orbit_camera_places_and_aims():
    centre = np.array([0.2, 0.9, -0.1])
    for az, el, expected in [(0, 0, [0, 0, 1]), (90, 0, [1, 0, 0]), (180, 0, [0, 0, -1]), (0, 60, [0, 0.866, 0.5])]:
        cam = orbit_camera(centre, 2.5, az, el, fov_deg=40.0, width=96, height=64)
        np.testing.assert_allclose(cam.position, centre + 2.5 * np.array(expected), atol=2e-3)
        (uv,), _ = cam.project(centre[None])
        np.testing.assert_allclose(uv, [48.0, 32.0], atol=1e-3)
        (above,), _ = cam.project((centre + [0, 0.1, 0])[None])
        assert above[1] < 32.0  # y-up world: up is screen up
    # A y-down world: azimuth still measured from +z, up on screen is -y.
    cam = orbit_camera((0, 0, 0), 3.0, 0, 20, up=(0, -1, 0), width=32, height=32)
    assert cam.position[2] > 0 and cam.position[1] < 0
    (uv,), _ = cam.project([[0.0, -0.2, 0.0]])
    assert uv[1] < 16.0


def test_orbit_camera_errors():
    with pytest.raises(ValueError, match="radius must be a positive finite distance"):
        orbit_camera((0, 0, 0), 0.0, 0, 0)
    with pytest.raises(ValueError, match=r"elevation_deg must be in \(-90, 90\), got 90"):
        orbit_camera((0, 0, 0), 1.0, 0, 90)
    with pytest.raises(ValueError, match=r"center must have shape \(3,\)"):
        orbit_camera((0, 0), 1.0, 0, 0)
    with pytest.raises(ValueError, match="up must be non-zero"):
        orbit_camera((0, 0, 0), 1.0, 0, 0, up=(0, 0, 0))


def test_follow_camera_smooths_and_keeps_offset():
    offset = np.array([0.0, 0.5, 3.0])
    follow = FollowCamera(offset, width=1920, height=1080, smoothing=0.75)
    cam = follow.update([1.0, 1.0, 0.0])  # first update snaps
    np.testing.assert_allclose(cam.position, [1.0, 1.5, 3.0], atol=1e-5)
    assert (cam.width, cam.height) == (1920, 1080)
    (uv,), _ = cam.project([[1.0, 1.0, 0.0]])
    np.testing.assert_allclose(uv, [960.0, 540.0], atol=1e-2)
    goal = np.array([3.0, 1.0, -2.0])
    for k in range(1, 6):
        cam = follow.update(goal)
        expected = goal + 0.75**k * (np.array([1.0, 1.0, 0.0]) - goal)
        np.testing.assert_allclose(follow.tracked, expected, atol=1e-9)
        np.testing.assert_allclose(cam.position, expected + offset, atol=1e-5)
    # No bobbing: the vertical part stays at the first value.
    flat = FollowCamera(offset, smoothing=0.0, follow_vertical=False)
    flat.update([0.0, 1.0, 0.0])
    cam = flat.update([0.5, 1.3, 0.2])
    np.testing.assert_allclose(cam.position, [0.5, 1.5, 3.2], atol=1e-5)
    flat.reset()
    np.testing.assert_allclose(flat.update([0.0, 2.0, 0.0]).position, [0.0, 2.5, 3.0], atol=1e-5)


def test_follow_camera_errors():
    with pytest.raises(ValueError, match=r"smoothing must be in \[0, 1\), got 1.0"):
        FollowCamera((0, 0, 3), smoothing=1.0)
    with pytest.raises(ValueError, match="offset and target_offset must differ"):
        FollowCamera((0, 1, 0), target_offset=(0, 1, 0))
    with pytest.raises(ValueError, match="must not be parallel"):
        FollowCamera((0, 3, 0))
    with pytest.raises(ValueError, match=r"point must have shape \(3,\)"):
        FollowCamera((0, 0, 3)).update([0.0, 1.0])
    with pytest.raises(ValueError, match="fov_deg must be in"):
        FollowCamera((0, 0, 3), fov_deg=0.0)


# ------------------------------------------------------------------------------------------------ ground


def test_ground_checkerboard_layout():
    means, covs, colors, opac = ground_checkerboard(1.0, 0.5, height_m=0.1, spacing_m=0.125)
    assert means.shape == (256, 3) and covs.shape == (256, 3, 3) and colors.shape == (256, 3) and opac.shape == (256,)
    assert all(a.dtype == np.float32 for a in (means, covs, colors, opac))
    np.testing.assert_allclose(means[:, 1], 0.1)
    assert means[:, 0].min() == pytest.approx(-0.9375) and means[:, 2].max() == pytest.approx(0.9375)
    assert np.all(covs[:, 1, 1] < 1e-2 * covs[:, 0, 0])  # flat along y
    parity = (np.floor(means[:, 0] / 0.5) + np.floor(means[:, 2] / 0.5)) % 2
    np.testing.assert_allclose(colors[parity == 0], 0.82, atol=1e-6)
    np.testing.assert_allclose(colors[parity == 1], 0.62, atol=1e-6)
    # A box, anchored to the world tiles: 0.3 m spacing rounds to 0.25 m (2 per tile).
    means, *_ = ground_checkerboard(None, 0.5, box=(0.0, 1.0, -0.5, 0.2), spacing_m=0.3)
    assert len(means) == 4 * 3
    assert means[:, 2].min() == pytest.approx(-0.375) and means[:, 2].max() == pytest.approx(0.125)


def test_ground_renders_as_a_continuous_checkerboard():
    ground = ground_checkerboard(4.0, 0.5)
    cam = orbit_camera((0.0, 0.0, 0.0), 3.0, 20.0, 25.0, fov_deg=45.0, width=512, height=512)
    out = rasterize(*ground, cam, background=(0.0, 0.0, 1.0), device=DEVICE)
    floor = out.alpha[256:]  # the lower half sees only ground
    assert floor.min() > 0.98
    blue_leak = out.rgb[256:, :, 2] - out.rgb[256:, :, 0]
    assert blue_leak.max() < 0.02
    grey = out.rgb[256:, :, 0]
    assert np.mean(np.abs(grey - 0.82) < 0.03) > 0.25 and np.mean(np.abs(grey - 0.62) < 0.03) > 0.25


def test_concatenate_gaussians():
    rng = np.random.default_rng(0)
    avatar = _scene(rng, 5)
    ground = ground_checkerboard(0.5, 0.5, spacing_m=0.25)
    means, covs, colors, opac = concatenate_gaussians(avatar, ground)
    assert means.shape == (5 + 16, 3) and covs.shape == (21, 3, 3) and colors.shape == (21, 3) and opac.shape == (21,)
    np.testing.assert_array_equal(means[:5], avatar[0])
    np.testing.assert_array_equal(opac[5:], ground[3])


def test_ground_errors():
    with pytest.raises(ValueError, match="extent_m must be a positive finite half-size"):
        ground_checkerboard(0.0, 0.5)
    with pytest.raises(ValueError, match="tile_m must be a positive finite length"):
        ground_checkerboard(1.0, -0.5)
    with pytest.raises(ValueError, match="spacing_m must be a positive finite length"):
        ground_checkerboard(1.0, 0.5, spacing_m=0.0)
    with pytest.raises(ValueError, match="spacing_m must be coarser"):
        ground_checkerboard(1000.0, 0.5, spacing_m=0.01)
    with pytest.raises(ValueError, match=r"box must be finite \(x_min, x_max, z_min, z_max\)"):
        ground_checkerboard(None, 0.5, box=(1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"colors must be two RGB colours in \[0, 1\]"):
        ground_checkerboard(1.0, 0.5, colors=((1.0, 1.0, 1.0),))
    with pytest.raises(ValueError, match=r"opacity must be in \(0, 1\]"):
        ground_checkerboard(1.0, 0.5, opacity=0.0)
    with pytest.raises(ValueError, match="height_m must be finite"):
        ground_checkerboard(1.0, 0.5, height_m=math.nan)
    with pytest.raises(ValueError, match="parts must hold at least one"):
        concatenate_gaussians()
    with pytest.raises(ValueError, match=r"parts\[0\] must be a \(means, covariances, colors, opacities\) tuple"):
        concatenate_gaussians(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"parts\[1\] colors must have shape \(2, 3\)"):
        g = ground_checkerboard(0.25, 0.5, spacing_m=0.25)
        concatenate_gaussians(g, (np.zeros((2, 3)), np.zeros((2, 3, 3)), np.zeros((3, 3)), np.zeros(2)))


# ----------------------------------------------------------------------------------------------- gallery


def test_gallery_from_frames_and_videos(tmp_path):
    # Camera A: 5 frames of value 10 i (first 0, middle 20, last 40); camera B: a 3-frame MP4.
    frames_a = np.stack([np.full((16, 24, 3), 10 * i, np.uint8) for i in range(5)])
    video = tmp_path / "b.mp4"
    write_video(video, [np.full((16, 24, 3), v, np.uint8) for v in (60, 120, 200)], fps=10, crf=0)
    out = gallery([frames_a, video], tmp_path / "sheet.png", gap_px=2)
    sheet = iio.imread(out)
    assert sheet.shape == (2 * (16 + 2) + 2, 3 * (24 + 2) + 2, 3)
    cells = [[sheet[2 + r * 18 : 18 + r * 18, 2 + c * 26 : 26 + c * 26].mean() for c in range(3)] for r in range(2)]
    np.testing.assert_allclose(cells[0], [0, 20, 40], atol=0.5)
    np.testing.assert_allclose(cells[1], [60, 120, 200], atol=3.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.mp4", "sheet.png"]
    # A mapping of float frame lists, resized to one width.
    sheet = iio.imread(gallery({"a": [np.zeros((10, 20, 3))], "b": list(np.ones((2, 20, 40, 3)))},
                               tmp_path / "s2.png", gap_px=0, cell_width=10))
    assert sheet.shape == (2 * 5, 30, 3)
    assert sheet[:5].max() == 0 and sheet[5:].min() == 255


def test_gallery_and_png_errors(tmp_path):
    with pytest.raises(ValueError, match="videos_or_frames must hold at least one camera"):
        gallery([], tmp_path / "x.png")
    with pytest.raises(ValueError, match="videos_or_frames must be a sequence or mapping"):
        gallery(str(tmp_path / "a.mp4"), tmp_path / "x.png")
    with pytest.raises(ValueError, match="must be an existing file"):
        gallery([tmp_path / "missing.mp4"], tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"videos_or_frames\[0\] must hold at least one frame"):
        gallery([[]], tmp_path / "x.png")
    with pytest.raises(ValueError, match="gap_px must be >= 0"):
        gallery([[np.zeros((4, 4, 3))]], tmp_path / "x.png", gap_px=-1)
    with pytest.raises(ValueError, match="cell_width must be a positive number"):
        gallery([[np.zeros((4, 4, 3))]], tmp_path / "x.png", cell_width=0)
    with pytest.raises(ValueError, match=r"image must have shape \(H, W, 3\) or \(H, W, 4\)"):
        write_png(tmp_path / "x.png", np.zeros((4, 4)))
    with pytest.raises(ValueError, match="image must be uint8 or float"):
        write_png(tmp_path / "x.png", np.zeros((4, 4, 3), np.int32))
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ antialiased mode, timings


@pytest.mark.parametrize("seed", [0, 1])
def test_antialiased_matches_reference(seed):
    rng = np.random.default_rng(seed)
    scene = _scene(rng, 200, scale=(0.002, 0.08))  # many sub-pixel Gaussians: compensation matters
    cam = Camera.look_at((0.3, -0.2, 2.5), (0.0, 0.0, 0.0), width=64, height=48)
    out = rasterize(*scene, cam, background=(0.1, 0.2, 0.3), device=DEVICE, antialiased=True)
    ref = rasterize_reference(*scene, cam, background=(0.1, 0.2, 0.3), antialiased=True)
    plain = rasterize_reference(*scene, cam, background=(0.1, 0.2, 0.3))
    assert _psnr(out.rgb, ref.rgb) >= 40.0
    assert _psnr(out.alpha, ref.alpha) >= 40.0
    assert _psnr(ref.rgb, plain.rgb) < 40.0  # the mode changes the image


def test_antialiased_fades_subpixel_gaussians_only():
    cam = Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), width=32, height=32)

    def total_alpha(sigma_px, antialiased):
        sigma = sigma_px * 2.0 / cam.fy  # world sigma [m] that projects to sigma_px at the image centre
        cov = (np.eye(3) * sigma**2)[None]
        return rasterize(np.zeros((1, 3)), cov, np.ones((1, 3)), [0.5], cam, device=DEVICE,
                         antialiased=antialiased).alpha.sum()

    # Compensation sqrt(det S / det(S + 0.3 I)) = s^2 / (s^2 + 0.3) for S = s^2 I; the 1/255 alpha
    # floor drops a few faint pixels more in the faded case, hence the tolerance.
    assert total_alpha(0.1, True) == pytest.approx(0.01 / 0.31 * total_alpha(0.1, False), rel=0.1)
    assert total_alpha(3.0, True) == pytest.approx(9.0 / 9.3 * total_alpha(3.0, False), rel=0.02)


def test_stats_fill_stage_times():
    rng = np.random.default_rng(4)
    scene = _scene(rng, 300)
    cam = Camera.look_at((0.0, 0.0, 2.5), (0.0, 0.0, 0.0), width=64, height=64)
    stats = {}
    out = rasterize(*scene, cam, device=DEVICE, stats=stats)
    stages = ["upload_ms", "projection_ms", "binning_sort_ms", "composite_ms", "download_ms"]
    assert set(stats) == set(stages) | {"total_ms"}
    assert all(stats[s] >= 0.0 for s in stages)
    assert sum(stats[s] for s in stages) == pytest.approx(stats["total_ms"], rel=1e-6)
    np.testing.assert_array_equal(out.rgb, rasterize(*scene, cam, device=DEVICE).rgb)
    with pytest.raises(TypeError, match="stats must be a dict or None, got list"):
        rasterize(*scene, cam, device=DEVICE, stats=[])


# ---------------------------------------------------------------------------- SH under a rigid rotation


def test_rigidly_rotated_sh_gaussians_render_like_a_counter_rotated_camera():
    rng = np.random.default_rng(11)
    means, covs, _, opac = _scene(rng, 250, spread=0.5, scale=(0.02, 0.1))
    sh = rng.normal(scale=0.35, size=(250, 16, 3)).astype(np.float32)
    centre = np.array([0.1, 0.2, -0.1])
    r = _rotation([0.3, 1.0, -0.4], 65.0)
    cam = Camera.look_at((0.4, 0.6, 2.6), (0.0, 0.0, 0.0), width=64, height=64)

    # The Gaussians rotated about `centre`, SH evaluated in their rest frame.
    moved_means = (means - centre) @ r.T + centre
    moved_covs = np.einsum("ij,njk,lk->nil", r, covs, r)
    rotations = np.broadcast_to(r, (250, 3, 3))
    moved = rasterize(moved_means, moved_covs, colors_from_sh(sh, moved_means, cam.position, view_rotations=rotations),
                      opac, cam, device=DEVICE)

    # The unrotated Gaussians seen by the camera moved by R^T about `centre`.
    w2c = np.eye(4)
    w2c[:3, :3] = cam.rotation.astype(np.float64) @ r
    position = centre + r.T @ (cam.position - centre)
    w2c[:3, 3] = -w2c[:3, :3] @ position
    counter = Camera.from_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy, 64, 64, w2c)
    still = rasterize(means, covs, colors_from_sh(sh, means, counter.position), opac, counter, device=DEVICE)

    assert still.alpha.mean() > 0.2
    assert _psnr(moved.rgb, still.rgb) >= 40.0
    assert np.abs(moved.rgb - still.rgb).max() < 0.05
    # Without view_rotations the SH colours are wrong.
    naive = rasterize(moved_means, moved_covs, colors_from_sh(sh, moved_means, cam.position), opac, cam, device=DEVICE)
    assert _psnr(naive.rgb, still.rgb) < 35.0


# ------------------------------------------------------------------------------------- the real udon PLY


@pytest.fixture(scope="module")
def udon(shared_data):
    from gaussians import read_ply

    path = shared_data / "ply" / "udon_sh3.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path, read_ply(path)


def test_udon_matches_reference_and_is_recognisable(udon):
    _, cloud = udon
    eye, target, up = default_view(cloud.means, width=96, height=72)
    np.testing.assert_allclose(up, [0.0, -1.0, 0.0])  # a y-down trained scene
    cam = Camera.look_at(eye, target, up=up, width=96, height=72)
    colors = colors_from_sh(cloud.sh, cloud.means, cam.position)
    args = (cloud.means, cloud.covariances(), colors, cloud.opacities, cam)
    out = rasterize(*args, device=DEVICE)
    ref = rasterize_reference(*args)
    assert out.num_rendered == ref.num_rendered > 2000
    assert _psnr(out.rgb, ref.rgb) >= 40.0
    assert _psnr(out.alpha, ref.alpha) >= 40.0
    covered = out.alpha > 0.5
    assert 0.05 < covered.mean() < 0.6
    ys, xs = np.nonzero(covered)
    assert abs(xs.mean() - 48) < 15 and abs(ys.mean() - 36) < 12  # roughly centred
    assert xs.min() > 0 and xs.max() < 95  # nothing cut at the left / right edges
    noodle = out.rgb[covered]
    assert noodle[:, 0].mean() > noodle[:, 2].mean() + 0.1  # orange-beige, not grey
    # The chopsticks (the upper, greyer part) are above the noodle in the upright default view.
    rows = np.nonzero(covered.any(axis=1))[0]
    top = out.rgb[rows[0] : rows[0] + 8][covered[rows[0] : rows[0] + 8]]
    assert top[:, 0].mean() - top[:, 2].mean() < noodle[:, 0].mean() - noodle[:, 2].mean()


def test_render_ply_writes_png_and_honours_flags(udon, tmp_path):
    path, cloud = udon
    result = render_ply(path, tmp_path / "udon.png", width=80, height=60, background=(0.0, 0.0, 0.0))
    img = iio.imread(result.png)
    assert img.shape == (60, 80, 3) and result.num_gaussians == len(cloud) == 2153
    np.testing.assert_array_equal(img, (np.clip(result.output.rgb, 0, 1) * 255 + 0.5).astype(np.uint8))
    assert 0.05 < (result.output.alpha > 0.5).mean() < 0.6
    eye, target = result.camera.position, default_view(cloud.means)[1]
    flipped = render_ply(path, tmp_path / "flipped.png", width=80, height=60, eye=eye, target=target, up=(0, 1, 0))
    np.testing.assert_allclose(flipped.up, [0, 1, 0])  # same view rolled by 180 degrees
    np.testing.assert_allclose(flipped.output.alpha, result.output.alpha[::-1, ::-1], atol=1e-4)
    eye = render_ply(path, tmp_path / "eye.png", width=40, height=30, eye=(0, -3, 0), target=(0, -3, 13))
    np.testing.assert_allclose(eye.camera.position, [0, -3, 0], atol=1e-5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eye.png", "flipped.png", "udon.png"]


def test_default_view_of_a_y_up_cloud_near_the_origin():
    rng = np.random.default_rng(0)
    points = np.vstack([rng.uniform([-0.3, 0.0, -0.2], [0.3, 1.8, 0.2], (500, 3)), [[50.0, 0.0, 0.0]]])  # + an outlier
    eye, target, up = default_view(points, width=64, height=64)
    np.testing.assert_allclose(up, [0, 1, 0])
    assert abs(target[0]) < 0.05 and 0.8 < target[1] < 1.0  # the outlier does not move the frame
    assert eye[2] > 1.0 and eye[1] > target[1]  # in front, slightly above
    cam = Camera.look_at(eye, target, up=up, width=64, height=64)
    uv, z = cam.project(points[:-1])
    assert np.all(z > 0) and np.mean((uv >= 0) & (uv <= 64)) > 0.99
    with pytest.raises(ValueError, match=r"means must have shape \(N, 3\) with N >= 1"):
        default_view(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="up must be non-zero"):
        default_view(points, up=(0, 0, 0))


def test_render_ply_errors(tmp_path):
    with pytest.raises(ValueError, match="path must be an existing PLY file"):
        render_ply(tmp_path / "missing.ply", tmp_path / "x.png")


def test_render_ply_script(udon, tmp_path):
    path, _ = udon
    out = tmp_path / "cli.png"
    script = str(REPO / "scripts" / "render_ply.py")
    run = subprocess.run([sys.executable, script, str(path), "--out", str(out), "--width", "48", "--height", "36",
                          "--fov-deg", "50", "--up", "0,-1,0", "--background", "0,0,0", "--antialiased"],
                         capture_output=True, text=True, cwd=REPO)
    assert run.returncode == 0, run.stderr
    assert iio.imread(out).shape == (36, 48, 3)
    assert "udon_sh3.ply: 2153 Gaussians" in run.stderr
    bad = subprocess.run([sys.executable, script, str(path), "--out", str(out), "--eye", "1,2"],
                         capture_output=True, text=True, cwd=REPO)
    assert bad.returncode == 2 and "must be three comma-separated numbers x,y,z" in bad.stderr
