"""Where an avatar's silhouette differs from its target: a run that also saves, per evaluated frame and
camera, the simulated render | the target render | their silhouette difference (red: simulated only,
blue: target only) as ``OUT/f<frame>_<camera>.png``, besides the run's usual outputs.

    python bench/silhouette_diff.py CONFIG OUT [KEY=VALUE ...]
    python bench/silhouette_diff.py configs/default.yaml /tmp/iou/default sim.frames=46 'eval.frames=[36,38,40,42,44]'

Rendering is switched on (the image metrics need it); the PNGs come from ``pipeline.image_fidelity``'s
own renders, so what they show is what ``metrics.json``'s ``iou`` / ``psnr_db`` measured.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    from PIL import Image

    import pipeline.image_fidelity as fidelity
    from pipeline.config import load_config
    from pipeline.run import run

    config, out, overrides = argv[0], Path(argv[1]), argv[2:]
    measure = fidelity.ImageFidelity.measure

    def measure_and_save(self, frame, deformed, cameras):
        result = measure(self, frame, deformed, cameras)
        n, s = self.scene.avatars[self.avatar].num_surface, self.start
        sim = (np.asarray(deformed.means[s:s + n], np.float64), deformed.covariances.numpy()[s:s + n].reshape(n, 3, 3),
               deformed.rotations.numpy()[s:s + n].reshape(n, 3, 3))
        g = self.group
        target = fidelity.target_surface_gaussians(self.scene, self.avatar, frame, g.skin_indices, g.skin_weights,
                                                   g.rest_covariances)
        for name, cam in cameras:
            rgb_s, alpha_s = self._render(*sim, cam)
            rgb_t, alpha_t = self._render(*target, cam)
            in_s, in_t = alpha_s > fidelity.SILHOUETTE_ALPHA, alpha_t > fidelity.SILHOUETTE_ALPHA
            diff = np.zeros_like(rgb_s)
            diff[..., 0], diff[..., 2] = in_s & ~in_t, in_t & ~in_s
            panel = np.clip(np.concatenate([rgb_s, rgb_t, diff], 1), 0.0, 1.0)
            Image.fromarray((panel * 255).astype(np.uint8)).save(out / f"f{frame:03d}_{name}.png")
        return result

    fidelity.ImageFidelity.measure = measure_and_save  # the run's instance calls it through the class
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_config(config, overrides + ["render.enabled=true"])
    run(cfg, out, progress=True, cache_dir=Path(__file__).resolve().parents[1] / "outputs" / "cache")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
