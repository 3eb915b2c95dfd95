"""Per-frame Gaussian export (``render.export_ply``, ``pipeline.export``): a frame's PLYs load with plyfile
and our reader and, rendered by our rasterizer with the run's camera, give the run's frame (PSNR >= 45 dB
against its lossless PNG), SH colours included (a Gaussian's SH rotated with its limb)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gaussians.core.ply import read_ply
from gaussians.core.sh_rotation import rotate_sh, rotate_sh_each
from pipeline.config import load_config
from pipeline.run import run
from render import Camera, colors_from_sh, rasterize

REPO = Path(__file__).resolve().parents[2]
EYE, TARGET = [0.4, 1.1, 3.0], [0.0, 0.8, 0.3]


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def test_exported_frames_render_as_the_run_drew_them(tmp_path):
    import imageio.v3 as iio
    import plyfile

    cfg = load_config(REPO / "configs" / "default.yaml", [
        "avatar.num_gaussians=1500", "sim.dx_m=0.05", "sim.device=cpu", "sim.frames=8", "eval.frames=[8]",
        "render.width=128", "render.height=128", "render.ground=false", "render.save_frames=true",
        f"render.cameras=[{{name: front, eye_m: {EYE}, target_m: {TARGET}, fov_deg: 40.0}}]",
        "render.export_ply.every=3", "render.export_ply.what=all"])
    run(cfg, tmp_path, progress=False)
    for name in ("anny", "ball"):
        assert sorted(p.name for p in (tmp_path / "ply" / name).iterdir()) == ["00000.ply", "00003.ply", "00006.ply"]
    camera = Camera.look_at(EYE, TARGET, fov_deg=40.0, width=128, height=128)
    for frame in (3, 6):
        clouds = [read_ply(tmp_path / "ply" / name / f"{frame:05d}.ply") for name in ("anny", "ball")]
        vertex = plyfile.PlyData.read(str(tmp_path / "ply" / "anny" / f"{frame:05d}.ply"))["vertex"]
        assert {"x", "scale_0", "rot_0", "opacity", "f_dc_0"} <= set(vertex.data.dtype.names)
        k = max(c.sh.shape[1] for c in clouds)
        means = np.concatenate([c.means for c in clouds])
        sh = np.concatenate([np.pad(c.sh, ((0, 0), (0, k - c.sh.shape[1]), (0, 0))) for c in clouds])
        image = rasterize(means, np.concatenate([c.covariances() for c in clouds]),
                          colors_from_sh(sh, means, camera.position), np.concatenate([c.opacities for c in clouds]),
                          camera, (1.0, 1.0, 1.0), device="cpu", outputs=("rgb8",)).rgb8
        drawn = iio.imread(tmp_path / "frames" / "front" / f"{frame:05d}.png")[..., :3]
        assert _psnr(image, drawn) >= 45.0, _psnr(image, drawn)


def test_sh_rotated_per_gaussian_equals_the_one_rotation_version_and_keeps_colours():
    from scipy.spatial.transform import Rotation

    from render.sh import eval_sh

    rng = np.random.default_rng(3)
    sh = rng.normal(size=(6, 16, 3)).astype(np.float32)
    R = Rotation.random(6, random_state=4).as_matrix()
    each = rotate_sh_each(sh, R)
    one = np.stack([rotate_sh(sh[i:i + 1], R[i])[0] for i in range(6)])
    np.testing.assert_allclose(each, one, atol=1e-6)
    d = rng.normal(size=(6, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(eval_sh(each, np.einsum("nij,nj->ni", R, d)), eval_sh(sh, d), atol=1e-5)
    with pytest.raises(ValueError, match=r"rotations must have shape \(6, 3, 3\)"):
        rotate_sh_each(sh, R[:2])


def test_exported_particles_are_the_runs_particles_with_their_kinds_labels_and_stress(tmp_path):
    """``render.export_particles``: every particle of the exported frames as a point-cloud PLY; positions
    equal the run's (the next frame's export of a resting ball: where it lies), the kinds count what the
    scene holds (a surface particle per sampled Gaussian's carrier, the rig's bone particles, the ball's),
    labels name the body regions and the ball, stress is zero at rest and positive once the kick loads."""
    import plyfile

    from pipeline.export import PARTICLE_KINDS
    from pipeline.scene_build import prepare_scene

    overrides = ["avatar.num_gaussians=1500", "sim.dx_m=0.05", "sim.device=cpu", "sim.frames=5", "eval.frames=[5]",
                 "render.enabled=false", "render.export_particles=2"]
    cfg = load_config(REPO / "configs" / "default.yaml", overrides)
    run(cfg, tmp_path, progress=False)
    assert sorted(p.name for p in (tmp_path / "particles").iterdir()) == ["00000.ply", "00002.ply", "00004.ply"]
    scene = prepare_scene(cfg)
    data = plyfile.PlyData.read(str(tmp_path / "particles" / "00000.ply"))
    v = data["vertex"].data
    assert set(v.dtype.names) == {"x", "y", "z", "vx", "vy", "vz", "label", "kind", "body", "stress"}
    assert len(v) == len(scene.particles)
    np.testing.assert_allclose(np.c_[v["x"], v["y"], v["z"]], scene.particles.positions, atol=1e-6)
    rig = scene.rigs[0]
    counts = np.bincount(v["kind"], minlength=len(PARTICLE_KINDS))
    surface = len(np.unique(np.concatenate([g.particle_index for g in scene.render_groups if g.rig == 0])))
    assert counts[PARTICLE_KINDS.index("bone")] == len(rig.bone_particles)
    assert counts[PARTICLE_KINDS.index("surface")] == surface
    assert counts[PARTICLE_KINDS.index("object")] == scene.objects[0].count
    assert counts.sum() == len(rig.driven_particles) + scene.objects[0].count
    comments = " ".join(data.comments)
    assert "kinds surface interior bone object" in comments and "ball" in comments and "left_leg" in comments
    assert v["stress"].max() < 1.0  # frame 0: F = I everywhere
    later = plyfile.PlyData.read(str(tmp_path / "particles" / "00004.ply"))["vertex"].data
    assert np.all(np.isfinite(later["stress"])) and later["stress"].max() > 1.0
    assert np.all(later["body"][later["kind"] == PARTICLE_KINDS.index("object")] == 1)
