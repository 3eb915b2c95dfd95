"""Stage 5: simulation state -> deformed Gaussians (means, covariances, colours) per frame.

Each Gaussian follows its particle: ``mean = x_p``, ``Sigma = M Sigma_0 M^T``. With the basic
method ``F`` already holds the commanded motion, so ``M = F``. With the decoupled method ``F`` is
only the elastic (physical) part, so the limb's rotation is composed in: ``M = F R_lbs`` where
``R_lbs`` is the polar rotation of the blended linear part of the recovered bone transforms.
Higher SH bands are evaluated with the view direction rotated into the Gaussian's rest frame by
the rotation (polar factor) of ``M``, on the device (``render.sh.colors_from_sh_device``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from sim import MPMSolver, rotation_part

from .scene import RenderGroup, Scene

__all__ = ["DeformedGaussians", "GaussianDeformer"]

wp.set_module_options({"enable_backward": False})


@wp.func
def polar_rotation(A: wp.mat33) -> wp.mat33:
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(A, U, s, V)
    return U * wp.transpose(V)


@wp.kernel
def deformed_covariances(
    F: wp.array(dtype=wp.mat33),
    particle: wp.array(dtype=int),
    rest_covariance: wp.array(dtype=wp.mat33),
    transforms: wp.array(dtype=wp.mat44),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    use_skinning_rotation: int,
    covariance: wp.array(dtype=wp.mat33),
    rotation: wp.array(dtype=wp.mat33),
):
    """``Sigma = M Sigma_0 M^T`` with ``M = F`` or ``M = F R_lbs`` (decoupled: F excludes the pose).

    ``R_lbs`` is the rotation (polar factor) of the blended linear part of the skinning transforms.
    ``rotation`` receives the rotation of ``M`` (for rotating SH view directions).
    """
    g = wp.tid()
    M = F[particle[g]]
    if use_skinning_rotation != 0:
        A = wp.mat33()
        for k in range(skin_indices.shape[1]):
            T = transforms[skin_indices[g, k]]
            A += skin_weights[g, k] * rotation_part(T)
        M = M * polar_rotation(A)
    covariance[g] = M * rest_covariance[g] * wp.transpose(M)
    rotation[g] = polar_rotation(M)


@dataclass
class DeformedGaussians:
    """Gaussians of one frame, ready for ``render.rasterize``.

    On the host: means (G, 3) [m], sh (G, K, 3), opacities (G,), float32. On the solver's device:
    covariances (G,) wp.mat33 [m^2], rotations (G,) wp.mat33 (the rotation of ``M``, rest frame ->
    world), device_means (G,) wp.vec3 [m], device_sh (G, K) wp.vec3, device_opacities (G,) float32
    (the last three the same values as their host twins; feed ``render.sh.colors_from_sh_device``).
    """

    means: np.ndarray
    covariances: wp.array
    rotations: wp.array
    sh: np.ndarray
    opacities: np.ndarray
    device_means: wp.array
    device_sh: wp.array
    device_opacities: wp.array

    def rotations_host(self) -> np.ndarray:
        return self.rotations.numpy().reshape(-1, 3, 3)


class GaussianDeformer:
    """Device buffers that turn the solver's ``x`` and ``F`` into deformed Gaussians."""

    def __init__(self, scene: Scene, solver: MPMSolver) -> None:
        self.solver = solver
        dev = solver.device
        groups: list[RenderGroup] = scene.render_groups
        self.index = np.concatenate([g.particle_index for g in groups]).astype(np.int32)
        self.sh = np.concatenate([self._pad_sh(g.sh, max(g.sh.shape[1] for g in groups)) for g in groups])
        self.opacities = np.concatenate([g.opacities for g in groups]).astype(np.float32)
        self.use_rotation = solver.options.method == "decoupled" and solver.num_rigs > 0
        self._groups = []
        start = 0
        for g in groups:
            n = len(g.particle_index)
            skinned = self.use_rotation and g.rig >= 0 and g.skin_indices is not None
            if skinned:
                offset = solver.joint_offset(g.rig)
                idx = wp.array((g.skin_indices + offset).astype(np.int32), dtype=int, device=dev)
                w = wp.array(g.skin_weights.astype(np.float32), dtype=float, device=dev)
            else:
                idx = wp.zeros((n, 1), dtype=int, device=dev)
                w = wp.zeros((n, 1), dtype=float, device=dev)
            self._groups.append(dict(
                start=start, n=n, skinned=int(skinned), skin_indices=idx, skin_weights=w,
                particle=wp.array(g.particle_index.astype(np.int32), dtype=int, device=dev),
                rest=wp.array(g.rest_covariances.astype(np.float32), dtype=wp.mat33, device=dev)))
            start += n
        total = start
        self.covariances = wp.zeros(total, dtype=wp.mat33, device=dev)
        self.rotations = wp.zeros(total, dtype=wp.mat33, device=dev)
        self.device_means = wp.zeros(total, dtype=wp.vec3, device=dev)
        self.device_sh = wp.array(self.sh, dtype=wp.vec3, device=dev)  # (G, K), uploaded once
        self.device_opacities = wp.array(self.opacities, dtype=float, device=dev)
        self._device_index = wp.array(self.index, dtype=int, device=dev)
        self._dummy_transforms = wp.array(np.eye(4, dtype=np.float32)[None], dtype=wp.mat44, device=dev)

    @staticmethod
    def _pad_sh(sh: np.ndarray, k: int) -> np.ndarray:
        return np.concatenate([sh, np.zeros((len(sh), k - sh.shape[1], 3), np.float32)], 1).astype(np.float32)

    def __call__(self, positions: np.ndarray | None = None) -> DeformedGaussians:
        """Deformed Gaussians for the solver's current state (``positions``: a host copy of x, if at hand)."""
        s = self.solver
        transforms = s.device_bone_transforms()
        transforms = self._dummy_transforms if transforms is None else transforms
        for g in self._groups:
            cov = self.covariances[g["start"]: g["start"] + g["n"]]
            rot = self.rotations[g["start"]: g["start"] + g["n"]]
            wp.launch(deformed_covariances, g["n"], device=s.device, inputs=[
                s.device_deformation_gradients(), g["particle"], g["rest"], transforms, g["skin_indices"], g["skin_weights"], g["skinned"],
                cov, rot])
        if len(self.index):
            wp.copy(self.device_means, s.device_positions()[self._device_index])  # gather on the device
        x = positions if positions is not None else s.positions()
        return DeformedGaussians(x[self.index], self.covariances, self.rotations, self.sh, self.opacities,
                                 self.device_means, self.device_sh, self.device_opacities)
