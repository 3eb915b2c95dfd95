"""The browser viewer (``pipeline.viewer``, ``scripts/view.py``): what it reads from a run folder equals what the
run exported, and in a real headless Chromium it shows the avatar and follows its frame slider."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gaussians.core.ply import read_ply
from pipeline.config import load_config
from pipeline.run import run
from pipeline.viewer import camera_poses, particle_arrays, scan_run, splat_arrays
from render import Camera

REPO = Path(__file__).resolve().parents[2]
EYE, TARGET = [1.2, 1.3, 2.6], [0.0, 0.9, 0.2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def exported_run(tmp_path_factory):
    """A short kick (frames 0-40: the kicking leg swings) exported every 20 frames: Gaussians, particles, cameras."""
    out = tmp_path_factory.mktemp("viewed")
    cfg = load_config(REPO / "configs" / "default.yaml", [
        "avatar.num_gaussians=1500", "sim.dx_m=0.06", "sim.device=cpu", "sim.frames=41", "eval.frames=[40]",
        "render.width=64", "render.height=64", "eval.image_metrics=false", "render.gallery=false",
        f"render.cameras=[{{name: front, eye_m: {EYE}, target_m: {TARGET}, fov_deg: 40.0}}]",
        "render.export_ply.every=20", "render.export_particles=20"])
    run(cfg, out, progress=False)
    return out


def test_scan_finds_the_exported_frames_and_the_loaders_match_the_exports(exported_run):
    view = scan_run(exported_run)
    assert view.frames == [0, 20, 40] and view.frame_step == 20 and list(view.splats) == ["anny"]
    assert sorted(view.particles) == sorted(view.cameras) == [0, 20, 40]
    assert view.frame_dt_s == pytest.approx(1.0 / 30.0, rel=1e-6) and view.ground
    cloud = read_ply(view.splats["anny"][20])
    s = splat_arrays(view.splats["anny"][20])
    assert np.array_equal(s["centers"], cloud.means)
    np.testing.assert_allclose(s["covariances"], cloud.covariances(), rtol=1e-6, atol=1e-12)
    assert s["rgbs"].shape == (len(cloud), 3) and s["rgbs"].min() >= 0 and s["rgbs"].max() <= 1
    assert s["opacities"].shape == (len(cloud), 1)
    positions, kinds, names = particle_arrays(view.particles[20])
    assert names == ["surface", "interior", "bone", "object"] and positions.shape == (len(kinds), 3)
    assert {names[k] for k in np.unique(kinds)} == set(names)
    # the frustum's pose is the render camera's: its centre at the eye, its z axis towards the target
    (pose,) = camera_poses(view.cameras[20])
    camera = Camera.look_at(EYE, TARGET, fov_deg=40.0, width=64, height=64)
    from scipy.spatial.transform import Rotation

    w, x, y, z = pose["wxyz"]
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    np.testing.assert_allclose(R, camera.world_to_camera[:3, :3].T, atol=1e-5)
    np.testing.assert_allclose(pose["position"], EYE, atol=1e-5)
    assert pose["fov"] == pytest.approx(np.radians(40.0), rel=1e-5) and pose["aspect"] == 1.0


def test_scan_of_a_run_without_exports_says_how_to_make_them(tmp_path, capsys):
    with pytest.raises(ValueError, match="--export-ply"):
        scan_run(tmp_path)
    from pipeline.cli import main_view

    if __import__("pipeline.viewer", fromlist=["viser_missing"]).viser_missing() is None:
        assert main_view([str(tmp_path)]) == 2
        assert "no exported frames" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _avatar_pixels(png: bytes) -> np.ndarray:
    """Mask of coloured (skin, shirt) pixels of the 3D view, left of the GUI panel and below the notice."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)[160:, :440]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (np.abs(r - g) + np.abs(g - b) + np.abs(r - b)) > 90  # the grid, frustum and background are grey


def test_the_viewer_in_a_real_browser_shows_the_avatar_and_follows_the_slider(exported_run):
    pytest.importorskip("viser", reason="the viewer extra is not installed (pip install -e '.[viewer]')")
    pytest.importorskip("playwright", reason="playwright is not installed (the dev extra)")
    if CHROMIUM is None:
        pytest.skip("no Chromium (Debian's chromium package; .ci/run installs it)")
    from playwright.sync_api import sync_playwright

    port = _free_port()
    viewer = subprocess.Popen([sys.executable, str(REPO / "scripts" / "view.py"), str(exported_run), "--port", str(port)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 30
        line = ""
        while "viewing" not in line and time.time() < deadline and viewer.poll() is None:
            line = viewer.stdout.readline()
        assert "viewing" in line and f"127.0.0.1:{port}" in line, line
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
                "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"])
            page = browser.new_page(viewport={"width": 800, "height": 600})
            page.goto(f"http://127.0.0.1:{port}")
            page.wait_for_selector("canvas", timeout=30000)
            page.get_by_text("frame 0 of 40").wait_for(timeout=30000)
            page.wait_for_timeout(1500)  # the splats sort and draw
            first = page.screenshot()
            frame_box = page.locator("input[type=text]").first  # the frame slider's number field
            frame_box.fill("40")
            frame_box.press("Enter")
            page.get_by_text("frame 40 of 40").wait_for(timeout=30000)
            page.wait_for_timeout(1500)
            second = page.screenshot()
            browser.close()
    finally:
        viewer.terminate()
        viewer.communicate(timeout=10)
    a, b = _avatar_pixels(first), _avatar_pixels(second)
    assert a.sum() > 1500 and b.sum() > 1500, (a.sum(), b.sum())  # the avatar is drawn
    assert (a ^ b).sum() > 300, (a ^ b).sum()  # and moved with the slider: the kicking leg is up at frame 40
