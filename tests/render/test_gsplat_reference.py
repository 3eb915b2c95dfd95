"""Optional: our rasterizer against gsplat on the same Gaussians (PSNR >= 35 dB), on a CUDA machine
where gsplat is installed (see ../shared/gpu/README.md); skipped elsewhere, with the reason.

Both get world means, world covariances (gsplat's ``covars=``), post-activation RGB and opacities,
one pinhole camera, the same near plane, low-pass and background (``pipeline.compare_gsplat``).
Recorded runs: ``bench/NOTES.md`` (56.6 dB at 300k Gaussians, 1920x1080, H100).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is not installed")
gsplat = pytest.importorskip("gsplat", reason="gsplat is not installed (CUDA machines only)")
if not torch.cuda.is_available():
    pytest.skip("gsplat needs a CUDA device and torch sees none", allow_module_level=True)


from pipeline.compare_gsplat import psnr, time_gsplat  # noqa: E402
from pipeline.render_bench import bench_inputs  # noqa: E402
from render import Camera, rasterize  # noqa: E402
from render.camera import frame_points  # noqa: E402
from render.sh import colors_from_sh  # noqa: E402

DEVICE = "cuda:0"
BACKGROUND = (1.0, 1.0, 1.0)
PLY = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ply" / "udon_sh3.ply"


def _compare(means, covariances, colors, opacities, camera) -> tuple[float, float]:
    ours = rasterize(means, covariances, colors, opacities, camera, background=BACKGROUND, device=DEVICE,
                     outputs=("rgb", "alpha"))
    theirs = time_gsplat(gsplat, torch, means, covariances, colors, opacities, camera, BACKGROUND, frames=1)
    return psnr(ours.rgb, theirs["image"]), psnr(ours.alpha, theirs["alpha"])


def _random_overlapping(n: int, seed: int):
    """Anisotropic, overlapping, partly transparent Gaussians in front of a 320x240 camera."""
    rng = np.random.default_rng(seed)
    means = rng.uniform([-1.0, -0.8, -1.0], [1.0, 0.8, 1.0], (n, 3))
    axes = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    scales = rng.uniform(0.005, 0.12, (n, 3))
    covariances = np.einsum("nij,nj,nkj->nik", axes, scales**2, axes)
    colors = rng.uniform(0.0, 1.0, (n, 3))
    opacities = rng.uniform(0.05, 0.99, n)
    camera = Camera.look_at((0.0, 0.3, 3.5), (0.0, 0.0, 0.0), fov_deg=50.0, width=320, height=240)
    return [a.astype(np.float32) for a in (means, covariances, colors, opacities)] + [camera]


@pytest.mark.parametrize("seed", [0, 1])
def test_random_overlapping_gaussians_match_gsplat(seed):
    rgb_db, alpha_db = _compare(*_random_overlapping(2000, seed))
    print(f"seed {seed}: PSNR RGB {rgb_db:.1f} dB, alpha {alpha_db:.1f} dB")
    assert rgb_db >= 35.0 and alpha_db >= 35.0


def test_an_avatar_like_cloud_at_full_hd_matches_gsplat():
    means, covariances, colors, opacities, camera, _ = bench_inputs(100_000, 1920, 1080)
    rgb_db, alpha_db = _compare(means, covariances, colors, opacities, camera)
    print(f"100k avatar-like cloud, 1920x1080: PSNR RGB {rgb_db:.1f} dB, alpha {alpha_db:.1f} dB")
    assert rgb_db >= 35.0 and alpha_db >= 35.0


def test_the_trained_ply_matches_gsplat():
    if not PLY.is_file():
        pytest.skip(f"{PLY} is absent (../shared/data)")
    pytest.importorskip("plyfile", reason="plyfile is not installed")
    from gaussians.core.ply import read_ply

    cloud = read_ply(PLY)
    camera = frame_points(cloud.means, width=640, height=480)
    colors = np.clip(colors_from_sh(cloud.sh, cloud.means, camera.position), 0.0, 1.0)
    rgb_db, alpha_db = _compare(cloud.means.astype(np.float32), cloud.covariances().astype(np.float32),
                                colors.astype(np.float32), cloud.opacities.astype(np.float32), camera)
    print(f"{PLY.name}: PSNR RGB {rgb_db:.1f} dB, alpha {alpha_db:.1f} dB")
    assert rgb_db >= 35.0 and alpha_db >= 35.0
