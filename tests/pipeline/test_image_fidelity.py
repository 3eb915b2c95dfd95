"""Image-space fidelity (pipeline.image_fidelity): silhouette IoU and masked PSNR, simulated vs target."""

from __future__ import annotations

import numpy as np

from pipeline.config import load_config
from pipeline.image_fidelity import masked_psnr, silhouette_iou
from pipeline.run import run

SMALL = ["avatar.num_gaussians=3000", "sim.dx_m=0.04", "render.width=96", "render.height=96", "sim.device=cpu",
         "render.ground=false", "render.gallery=false"]


def test_iou_and_psnr_on_known_images():
    a = np.zeros((10, 10))
    b = np.zeros((10, 10))
    a[0:4, 0:5] = 1.0  # 20 pixels
    b[2:6, 0:5] = 1.0  # 20 pixels, 10 shared
    assert silhouette_iou(a, b) == 10 / 30
    assert silhouette_iou(a, a) == 1.0 and silhouette_iou(np.zeros((3, 3)), np.zeros((3, 3))) == 1.0
    x = np.full((4, 4, 3), 0.5)
    y = x.copy()
    y[0, 0] += 0.1  # one pixel off by 0.1 in each channel: mse over 2 masked pixels = 0.01 / 2
    mask = np.zeros((4, 4), bool)
    mask[0, :2] = True
    assert np.isclose(masked_psnr(x, y, mask), 10 * np.log10(2 / 0.01))
    assert masked_psnr(x, x, mask) == float("inf")


def test_a_driven_avatar_looks_like_its_target_and_basic_mpm_does_not(tmp_path):
    """Decoupled without contact renders like the LBS target (IoU >= 0.97 at every evaluated frame, the
    first frame exactly); the basic method's stress fights the pose and shows in the image."""
    image = {}
    for method in ("decoupled", "basic"):
        cfg = load_config(overrides=SMALL + ["sim.frames=25", f"sim.method={method}", "objects=[]",
                                             "eval.frames=[0,12,24]"])
        metrics = run(cfg, tmp_path / method, progress=False).metrics
        image[method] = {m["frame"]: m["image"]["front"] for m in metrics["per_frame"]}
    d, b = image["decoupled"], image["basic"]
    assert d[0]["iou"] > 0.995 and d[0]["psnr_db"] > 35, d
    assert all(v["iou"] >= 0.97 for v in d.values()), d
    assert b[24]["iou"] < d[24]["iou"] and b[24]["psnr_db"] < d[24]["psnr_db"], (b, d)
