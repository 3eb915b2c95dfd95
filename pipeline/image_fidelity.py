"""Image-space fidelity: an avatar rendered from its simulated Gaussians against its LBS target.

Mean distance averages holes, tearing and floaters away; an image does not. Per evaluated frame and
camera the avatar alone (no ground, no objects, no other avatar) is rendered twice with the same
camera: from its simulated surface Gaussians (``pipeline.deform``: means at the particles,
``Sigma = M Sigma_0 M^T``, SH in the rotation of ``M``) and from its target (the canonical Gaussians
skinned by the target pose: means by LBS, ``Sigma = R Sigma_0 R^T`` and SH in ``R``, the polar
rotation of the blended bone rotations). Reported:

* ``iou``: intersection over union of the two silhouettes (alpha > 0.5);
* ``psnr_db``: PSNR of the RGB over the pixels of either silhouette (the background, the same in both,
  would inflate a whole-image PSNR), colours in [0, 1]; ``inf`` when they are identical.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ImageFidelity", "silhouette_iou", "masked_psnr", "target_surface_gaussians", "ghost_overlay", "GHOST_RGB"]

#: Alpha above which a pixel belongs to the silhouette.
SILHOUETTE_ALPHA = 0.5


def silhouette_iou(alpha_a: np.ndarray, alpha_b: np.ndarray, threshold: float = SILHOUETTE_ALPHA) -> float:
    """IoU of ``alpha > threshold`` of two (H, W) alpha images; 1 when both are empty."""
    a, b = np.asarray(alpha_a) > threshold, np.asarray(alpha_b) > threshold
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def masked_psnr(rgb_a: np.ndarray, rgb_b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR [dB] of two (H, W, 3) images in [0, 1] over the pixels of ``mask`` (H, W); inf when equal
    there (or the mask is empty)."""
    m = np.asarray(mask, bool)
    if not m.any():
        return float("inf")
    d = np.asarray(rgb_a, np.float64)[m] - np.asarray(rgb_b, np.float64)[m]
    mse = float(np.mean(d * d))
    return float("inf") if mse == 0.0 else float(10.0 * np.log10(1.0 / mse))


def _polar(a: np.ndarray) -> np.ndarray:
    """Rotation (polar factor) of each (…, 3, 3) matrix, float64."""
    u, _, vt = np.linalg.svd(a)
    r = u @ vt
    flip = np.linalg.det(r) < 0
    if flip.any():
        u = u.copy()
        u[flip, :, 2] *= -1.0
        r = u @ vt
    return r


def target_surface_gaussians(scene, avatar: int, frame: int, skin_indices: np.ndarray, skin_weights: np.ndarray,
                             rest_covariances: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The avatar's surface Gaussians under the target pose of ``frame``: means (G, 3) [m], covariances
    (G, 3, 3) [m^2] and rotations (G, 3, 3) (rest -> world), float64; ``skin_indices`` / ``skin_weights``
    (G, k) and ``rest_covariances`` (G, 3, 3) are the avatar's render group's."""
    a = scene.avatars[avatar]
    targets = np.asarray(scene.rigs[a.rig].targets[frame], np.float64)  # (J, 4, 4)
    blended = np.einsum("gk,gkab->gab", np.asarray(skin_weights, np.float64), targets[np.asarray(skin_indices), :3, :3])
    rot = _polar(blended)
    cov = rot @ np.asarray(rest_covariances, np.float64) @ np.transpose(rot, (0, 2, 1))
    return scene.target_positions(avatar, frame).astype(np.float64), cov, rot


class ImageFidelity:
    """Silhouette IoU and masked PSNR of one avatar, simulated vs target (module docstring).

    Args:
        scene: The run's ``pipeline.scene.Scene``.
        avatar: Which avatar.
        background: Background colour (RGB in [0, 1]).
        device: Warp device of the rasterizer.
    """

    def __init__(self, scene, avatar: int = 0, background=(1.0, 1.0, 1.0), device: str = "cpu") -> None:
        a = scene.avatars[avatar]
        start, group = 0, None
        for g in scene.render_groups:  # the avatar's surface group: its rig, its first num_surface particles
            if g.rig == a.rig and len(g.particle_index) == a.num_surface and g.skin_indices is not None:
                group = g
                break
            start += len(g.particle_index)
        if group is None:
            raise ValueError(f"avatar {avatar} has no render group of its {a.num_surface} surface Gaussians")
        self.scene, self.avatar, self.group, self.start = scene, avatar, group, start
        self.background, self.device = tuple(background), device

    def _render(self, means, covariances, rotations, camera):
        from render import colors_from_sh, rasterize

        g = self.group
        colors = colors_from_sh(g.sh, means, camera.position, rotations if g.sh.shape[1] > 1 else None)
        img = rasterize(means.astype(np.float32), covariances.astype(np.float32), colors.astype(np.float32),
                        g.opacities.astype(np.float32), camera, self.background, device=self.device,
                        outputs=("rgb", "alpha"))
        return np.asarray(img.rgb), np.asarray(img.alpha)

    def _simulated(self, deformed):
        n, s = self.scene.avatars[self.avatar].num_surface, self.start
        return (np.asarray(deformed.means[s:s + n], np.float64), deformed.covariances.numpy()[s:s + n].reshape(n, 3, 3),
                deformed.rotations.numpy()[s:s + n].reshape(n, 3, 3))

    def _target(self, frame: int):
        g = self.group
        return target_surface_gaussians(self.scene, self.avatar, frame, g.skin_indices, g.skin_weights,
                                        g.rest_covariances)

    def render_pair(self, frame: int, deformed, camera, target: bool = True):
        """The avatar alone through ``camera``: ``(rgb (H, W, 3), alpha (H, W))`` of its simulated Gaussians and,
        with ``target``, of its LBS target (else None, None)."""
        rgb_s, alpha_s = self._render(*self._simulated(deformed), camera)
        if not target:
            return rgb_s, alpha_s, None, None
        rgb_t, alpha_t = self._render(*self._target(frame), camera)
        return rgb_s, alpha_s, rgb_t, alpha_t

    def measure(self, frame: int, deformed, cameras) -> dict:
        """``{camera name: {"iou", "psnr_db"}}`` for ``frame``; ``deformed``: the frame's
        ``pipeline.deform.DeformedGaussians``; ``cameras``: ``(name, render.Camera)`` pairs."""
        simulated, target = self._simulated(deformed), self._target(frame)
        out = {}
        for name, cam in cameras:
            rgb_s, alpha_s = self._render(*simulated, cam)
            rgb_t, alpha_t = self._render(*target, cam)
            union = (alpha_s > SILHOUETTE_ALPHA) | (alpha_t > SILHOUETTE_ALPHA)
            out[name] = {"iou": silhouette_iou(alpha_s, alpha_t), "psnr_db": masked_psnr(rgb_s, rgb_t, union)}
        return out


#: Colour (RGB in [0, 1]) and strength of the LBS-target ghost drawn over a comparison panel.
GHOST_RGB = (0.85, 0.1, 0.55)
GHOST_STRENGTH = 0.35


def ghost_overlay(rgb: np.ndarray, target_alpha: np.ndarray, strength: float = GHOST_STRENGTH,
                  color=GHOST_RGB) -> np.ndarray:
    """``rgb`` (H, W, 3) in [0, 1] with the target's silhouette (alpha (H, W)) laid over it as a translucent
    tint: ``rgb (1 - s a) + s a color``; where the simulation left its pose, the ghost shows beside it."""
    a = strength * np.clip(np.asarray(target_alpha, np.float64), 0.0, 1.0)[..., None]
    return (np.asarray(rgb, np.float64) * (1.0 - a) + a * np.asarray(color, np.float64)).astype(np.float32)
