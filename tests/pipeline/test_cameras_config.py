"""Configured cameras: static / orbit / follow per frame, fx/fy/cx/cy intrinsics, config errors, and a
short rendered run writing one MP4 per camera, PNG frames and a gallery (CPU, tiny scenes)."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import imageio.v3 as iio
import numpy as np
import pytest

from pipeline.config import ConfigError, config_from_dict, load_config
from pipeline.frame_renderer import FrameCameras, avatar_root_position
from pipeline.run import run
from render import Camera, FollowCamera, OrbitPath, framing_distance, rasterize, read_video_frame_count, with_intrinsics

REPO = Path(__file__).resolve().parents[2]
SMALL = ["avatar.num_gaussians=3000", "sim.dx_m=0.04", "render.width=96", "render.height=96"]


def _cfg(cameras: list[dict], width: int = 128, height: int = 96, frame_dt: float = 0.04):
    return config_from_dict({"sim": {"frame_dt_s": frame_dt},
                             "render": {"width": width, "height": height, "cameras": cameras}})


def _fake_scene(points, heads=True):
    """Two joints (root 0), four driven particles: rows 0-1 bone particles of the root, 2-3 of joint 1."""
    rig = SimpleNamespace(parents=np.array([-1, 0]), heads=np.array([[0.0, 1.0, 0.0], [0.0, 1.5, 0.0]]) if heads else None,
                          driven_particles=np.array([0, 1, 2, 3]), bone_particles=np.array([0, 1, 2, 3]),
                          bone_joints=np.array([0, 0, 1, 1]))
    positions = np.array([[-0.1, 0.9, 0.0], [0.1, 1.1, 0.0], [0.0, 1.4, 0.0], [0.0, 1.7, 0.0]], np.float32)
    return SimpleNamespace(camera_points=np.asarray(points, np.float32), avatars=[SimpleNamespace(rig=0, num_surface=4)],
                           rigs=[rig], particles=SimpleNamespace(positions=positions))


class _FakeDriver:
    """Recovered joint transforms (as ``solver.driver``): both joints translated by ``shift``."""

    def __init__(self):
        self.joint_offsets = np.array([0])
        self.shift = np.zeros(3)

    @property
    def current(self):
        t = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
        t[:, :3, 3] = self.shift
        return SimpleNamespace(numpy=lambda: t)


class _FakeSolver:
    """The solver's read-outs the cameras use (``num_rigs``, ``bone_transforms``), from a fake driver."""

    def __init__(self, driver):
        self.driver = driver
        self.num_rigs = 0 if driver is None else 1

    def bone_transforms(self, rig: int) -> np.ndarray:
        return self.driver.current.numpy()


# ---------------------------------------------------------------------------------------- orbit


def test_orbit_path_keeps_radius_and_elevation_and_advances_azimuth():
    center = np.array([0.3, 0.9, -0.2])
    path = OrbitPath(center, 2.5, azimuth_deg=10.0, elevation_deg=20.0, azimuth_speed_dps=45.0, frame_dt=0.1,
                     fov_deg=40.0, width=64, height=48)
    for frame in range(6):
        d = path.camera(frame).position.astype(np.float64) - center
        assert np.linalg.norm(d) == pytest.approx(2.5, abs=1e-5)
        assert math.degrees(math.asin(d[1] / np.linalg.norm(d))) == pytest.approx(20.0, abs=1e-4)
        # y-up: azimuth 0 on the +z side, 90 on the +x side
        assert math.degrees(math.atan2(d[0], d[2])) == pytest.approx(10.0 + 4.5 * frame, abs=1e-4)
        uv, _ = path.camera(frame).project(center[None])
        np.testing.assert_allclose(uv[0], [32.0, 24.0], atol=1e-3)  # always looks at the centre


def test_orbit_from_config_defaults_to_the_scene_centre_and_a_framing_radius():
    points = np.array([[-0.5, 0.0, -0.3], [0.5, 1.8, 0.3], [0.1, 0.9, 0.0]])
    cfg = _cfg([{"name": "orbit", "type": "orbit", "elevation_deg": 30.0, "azimuth_speed_dps": 60.0}], frame_dt=0.05)
    cams = FrameCameras(cfg, _fake_scene(points), solver=None)
    centre = np.array([0.0, 0.9, 0.0])
    radius = framing_distance(points, centre, fov_deg=40.0, width=128, height=96, margin=1.05)
    for frame in (0, 1, 7):
        (name, cam), = cams.camera_for_frame(frame, None)
        d = cam.position.astype(np.float64) - centre
        assert name == "orbit" and np.linalg.norm(d) == pytest.approx(radius, rel=1e-5)
        assert math.degrees(math.asin(d[1] / radius)) == pytest.approx(30.0, abs=1e-4)
        assert math.degrees(math.atan2(d[0], d[2])) == pytest.approx(3.0 * frame, abs=1e-4)
        uv, depth = cam.project(points)  # framed: every point inside the image
        assert np.all(depth > 0) and np.all((uv >= 0) & (uv <= [128, 96]))


# ---------------------------------------------------------------------------------------- follow


def test_follow_camera_lags_a_constant_velocity_root_by_the_exponential_smoothing_lag():
    a, v, p0 = 0.75, np.array([0.02, 0.0, 0.05]), np.array([0.0, 1.0, 0.0])
    offset = np.array([0.5, 0.4, 3.0])
    follow = FollowCamera(offset, fov_deg=40.0, width=64, height=64, smoothing=a)
    for k in range(40):
        cam = follow.update(p0 + k * v)
        # s_k = s_{k-1} + (1 - a)(p_k - s_{k-1}), s_0 = p_0  =>  p_k - s_k = v a (1 - a^k) / (1 - a)
        lag = v * a * (1.0 - a**k) / (1.0 - a)
        np.testing.assert_allclose(follow.tracked, p0 + k * v - lag, atol=1e-9)
        np.testing.assert_allclose(cam.position, p0 + k * v - lag + offset, atol=1e-5)
    np.testing.assert_allclose(p0 + 39 * v - follow.tracked, v * a / (1.0 - a), rtol=1e-4)  # steady-state lag


@pytest.mark.parametrize("heads", [True, False])
def test_follow_from_config_tracks_the_simulated_root(heads):
    a, v = 0.5, np.array([0.0, 0.0, 0.1])
    offset = np.array([1.0, 0.5, 3.0])
    cfg = _cfg([{"name": "front"}, {"name": "follow", "type": "follow", "offset_m": offset.tolist(), "smoothing": a}])
    scene, driver = _fake_scene([[-0.5, 0.0, -0.3], [0.5, 1.8, 0.3]], heads=heads), _FakeDriver()
    solver = _FakeSolver(driver if heads else None)
    cams = FrameCameras(cfg, scene, solver)
    # the root: its pivot (0, 1, 0) under the recovered transform, else the mean of its bone particles
    root0 = np.array([0.0, 1.0, 0.0])
    static = cams.camera_for_frame(0, scene.particles.positions)[0][1].position
    for k in range(12):
        driver.shift = k * v
        x = scene.particles.positions + (k * v).astype(np.float32)
        np.testing.assert_allclose(avatar_root_position(scene, solver, 0, x), root0 + k * v, atol=1e-6)
        (_, front), (_, cam) = cams.camera_for_frame(k, x)
        lag = v * a * (1.0 - a**k) / (1.0 - a)
        np.testing.assert_allclose(cam.position, root0 + k * v - lag + offset, atol=1e-5)
        np.testing.assert_allclose(front.position, static, atol=1e-6)  # the static camera does not move


def test_follow_without_offset_frames_the_avatar():
    cfg = _cfg([{"name": "follow", "type": "follow"}])
    scene = _fake_scene([[0.0, 0.0, 0.0]])
    (_, cam), = FrameCameras(cfg, scene, _FakeSolver(_FakeDriver())).camera_for_frame(0, scene.particles.positions)
    uv, depth = cam.project(scene.particles.positions)
    assert np.all(depth > 0) and np.all((uv >= 0) & (uv <= [128, 96]))
    np.testing.assert_allclose(cam.project(np.array([[0.0, 1.0, 0.0]]))[0][0], [64.0, 48.0], atol=1e-3)


# ---------------------------------------------------------------------------------------- intrinsics


def test_fx_fy_cx_cy_override_the_fov():
    # eye on +z looking at the origin, world y up: camera x = world +x, camera y = world -y, depth 5 m
    cfg = _cfg([{"name": "k", "eye_m": [0.0, 0.0, 5.0], "target_m": [0.0, 0.0, 0.0], "fov_deg": 40.0,
                 "fx": 400.0, "fy": 300.0, "cx": 100.0, "cy": 80.0}], width=256, height=192)
    (_, cam), = FrameCameras(cfg, _fake_scene([[0.0, 0.0, 0.0]]), None).camera_for_frame(0, None)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (400.0, 300.0, 100.0, 80.0)
    point = np.array([[40.5 / 400.0 * 5.0, -14.5 / 300.0 * 5.0, 0.0]])  # u = 100 + 40.5, v = 80 + 14.5
    uv, depth = cam.project(point)
    np.testing.assert_allclose(uv[0], [140.5, 94.5], atol=1e-4)
    assert depth[0] == pytest.approx(5.0, abs=1e-5)
    # and the rasterizer draws it there: the centre of pixel (140, 94)
    out = rasterize(point, np.eye(3)[None] * 1e-6, [[1.0, 0.0, 0.0]], [0.9], cam, (0.0, 0.0, 0.0), device="cpu")
    assert np.unravel_index(np.argmax(out.alpha), out.alpha.shape) == (94, 140)


def test_with_intrinsics_single_focal_and_unchanged():
    cam = Camera.look_at((0.0, 1.0, 3.0), (0.0, 1.0, 0.0), width=64, height=32)
    assert with_intrinsics(cam) is cam
    k = with_intrinsics(cam, fx=100.0)
    assert (k.fx, k.fy, k.cx, k.cy) == (100.0, 100.0, 32.0, 16.0)
    np.testing.assert_array_equal(k.world_to_camera, cam.world_to_camera)
    k = with_intrinsics(cam, cy=10.0)
    assert (k.fx, k.fy, k.cy) == (cam.fx, cam.fy, 10.0)


# ---------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "camera, message",
    [
        ({"type": "spin"}, r"render\.cameras\[1\]\.type: must be one of 'static', 'orbit', 'follow', got 'spin'"),
        ({"fx": -5.0}, r"render\.cameras\[1\]\.fx: must be > 0, got -5\.0"),
        ({"fy": 0}, r"render\.cameras\[1\]\.fy: must be > 0, got 0"),
        ({"cx": "left"}, r"render\.cameras\[1\]\.cx: must be a number, got 'left'"),
        ({"type": "orbit", "elevation_deg": 90}, r"render\.cameras\[1\]\.elevation_deg: must lie in \(-90, 90\), got 90"),
        ({"type": "orbit", "radius_m": 0.0}, r"render\.cameras\[1\]\.radius_m: must be > 0, got 0\.0"),
        ({"type": "orbit", "eye_m": [0, 1, 3]}, r"render\.cameras\[1\]\.eye_m: only for type 'static', got type 'orbit'"),
        ({"type": "follow", "center_m": [0, 1, 0]}, r"render\.cameras\[1\]\.center_m: only for type 'orbit', got type 'follow'"),
        ({"offset_m": [0, 1, 3]}, r"render\.cameras\[1\]\.offset_m: only for type 'follow', got type 'static'"),
        ({"type": "follow", "smoothing": 1.0}, r"render\.cameras\[1\]\.smoothing: must lie in \[0, 1\), got 1\.0"),
        ({"type": "follow", "avatar": -1}, r"render\.cameras\[1\]\.avatar: must be >= 0 \(an avatar index\), got -1"),
        ({"azimuth_speed": 10}, r"render\.cameras\[1\]\.azimuth_speed: unknown key; allowed keys are .*azimuth_speed_dps"),
    ],
)
def test_camera_config_errors_name_the_key(camera, message):
    with pytest.raises(ConfigError, match=message):
        _cfg([{"name": "front"}, {"name": "second", **camera}])


def test_camera_config_reports_every_error_at_once():
    with pytest.raises(ConfigError) as e:
        _cfg([{"name": "a", "type": "orbit", "radius_m": -1.0, "elevation_deg": -95.0, "fx": 0.0}])
    msg = str(e.value)
    for key in ("radius_m", "elevation_deg", "fx"):
        assert f"render.cameras[0].{key}:" in msg


def test_follow_avatar_out_of_range_is_rejected_at_run_time():
    cfg = _cfg([{"name": "front"}, {"name": "f", "type": "follow", "avatar": 1}])
    with pytest.raises(ValueError, match=r"render\.cameras\[1\]\.avatar: must lie in \[0, 0\] \(the scene's avatars\), got 1"):
        FrameCameras(cfg, _fake_scene([[0.0, 0.0, 0.0]]), _FakeSolver(_FakeDriver()))


# ---------------------------------------------------------------------------------------- end to end


def test_two_frame_run_with_static_and_orbit_cameras_writes_two_videos_frames_and_a_gallery(tmp_path):
    cameras = "[{name: front}, {name: orbit, type: orbit, azimuth_speed_dps: 900.0, elevation_deg: 25.0}]"
    cfg = load_config(overrides=SMALL + ["sim.frames=2", "sim.device=cpu", "eval.frames=[2]", "objects=[]",
                                         f"render.cameras={cameras}", "render.save_frames=true"])
    result = run(cfg, tmp_path, progress=False)
    assert [p.name for p in result.videos] == ["video.mp4", "orbit.mp4"]
    assert [read_video_frame_count(p) for p in result.videos] == [2, 2]
    for name in ("front", "orbit"):
        assert sorted(p.name for p in (tmp_path / "frames" / name).iterdir()) == ["00000.png", "00001.png"]
    front = [iio.imread(tmp_path / "frames" / "front" / f"{f:05d}.png").astype(float) for f in (0, 1)]
    orbit = [iio.imread(tmp_path / "frames" / "orbit" / f"{f:05d}.png").astype(float) for f in (0, 1)]
    assert front[0].shape == orbit[0].shape == (96, 96, 3)
    # the orbit turns 900 deg/s * 1/30 s = 30 deg between the frames; the front camera stays put
    assert np.abs(orbit[1] - orbit[0]).mean() > 4.0 * np.abs(front[1] - front[0]).mean()
    sheet = iio.imread(tmp_path / "gallery.png")
    assert sheet.shape[0] > 2 * 96 and sheet.shape[1] > 3 * 96  # 2 cameras x 3 key frames


@pytest.mark.parametrize("name", ["walk_anny", "walk_cmu"])
def test_configs_with_moving_cameras_render_two_frames(name, tmp_path):
    path = REPO / "configs" / f"{name}.yaml"
    if "shared/data" in path.read_text() and not (REPO.parent / "shared" / "data").is_dir():
        pytest.skip("needs the real data in ../shared/data")
    cfg = load_config(path, SMALL + ["sim.frames=2", "sim.device=cpu", "eval.frames=[2]",
                                     "render.width=48", "render.height=48", "render.gallery=false"])
    assert {c.type for c in cfg.render.cameras} >= {"static"} and len(cfg.render.cameras) == 2
    result = run(cfg, tmp_path, progress=False)
    assert [read_video_frame_count(p) for p in result.videos] == [2, 2]


def test_cpu_rendering_does_not_depend_on_the_thread_count(monkeypatch):
    from pipeline.render_bench import avatar_like_cloud

    means, covariances, colors, opacities = avatar_like_cloud(4000, seed=3)
    cam = OrbitPath((0.0, 0.9, 0.0), 3.0, 30.0, 10.0, fov_deg=40.0, width=80, height=72).camera(0)
    images = []
    for threads in ("2", "1", "3"):
        monkeypatch.setenv("PIAVATAR_RENDER_THREADS", threads)
        out = rasterize(means, covariances, colors, opacities, cam, device="cpu")
        images.append((out.rgb, out.alpha, out.depth))
    assert images[0][1].max() > 0.5  # something was drawn
    for other in images[1:]:
        for a, b in zip(images[0], other):
            np.testing.assert_array_equal(a, b)
