"""View-dependent colour turns with the limb (issue 11, part 5), end to end through the real solver.

A two-bone arm (upper arm and forearm, MPM particle blocks) is driven by joint transforms that bend
the elbow by 90 degrees; the forearm carries Gaussians with strongly view-dependent SH of degree 3.
After the decoupled solver has run the motion, ``GaussianDeformer`` gives the deformed Gaussians
(``Sigma = M Sigma_0 M^T``, ``M = F R_lbs``) and ``colors_from_sh_device`` evaluates each one's SH
in the rotation of its ``M``. The render must match the rest-pose forearm seen from the camera moved
by the inverse of the commanded elbow motion (colours by the NumPy ``colors_from_sh``).

Device: ``$PIAVATAR_TEST_DEVICE`` (default cpu; ``bench/gpu/render.sh`` runs this file on cuda:0).
"""

from __future__ import annotations

import math
import os

import numpy as np
from blocks import lattice_block

from pipeline.deform import GaussianDeformer
from pipeline.scene import AvatarTrack, RenderGroup, Scene
from render import Camera, colors_from_sh, colors_from_sh_device, rasterize
from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions

DEVICE = os.environ.get("PIAVATAR_TEST_DEVICE", "cpu")

SHOULDER = np.array([0.0, 0.54, 0.0])
ELBOW = np.array([0.3, 0.54, 0.0])
#: Elbow bend per frame [deg] and frames until the bend reaches 90 degrees.
DEG_PER_FRAME, BEND_FRAMES = 18.0, 5


def _psnr(a, b) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)


def _elbow_transform(angle_deg: float) -> np.ndarray:
    """4x4 rotation by ``angle_deg`` about the axis (0.3, 1, 0.5) through the elbow."""
    axis = np.array([0.3, 1.0, 0.5]) / np.linalg.norm([0.3, 1.0, 0.5])
    a = np.radians(angle_deg)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    R = np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * k @ k
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = ELBOW - R @ ELBOW
    return T


def bent_arm():
    """Run the elbow bend through the decoupled solver; return (deformer, forearm rest Gaussians, T).

    Returns the deformer (for the solver's state at the start of frame ``BEND_FRAMES``, bones
    recovered), the forearm's rest means (G, 3) [m], covariances (G, 3, 3) [m^2], SH (G, 16, 3) and
    opacities (G,), and the commanded forearm transform ``T`` (4, 4) of that frame.
    """
    spacing = 0.02
    upper = lattice_block(SHOULDER - [0.0, 0.04, 0.04], [0.3, 0.08, 0.08], spacing, E=1e5, gravity=0.0, field=0)
    fore = lattice_block(ELBOW - [0.0, 0.04, 0.04], [0.3, 0.08, 0.08], spacing, E=1e5, gravity=0.0, field=0)
    ps = ParticleSet.concatenate([upper, fore])
    n, n_upper = len(ps), len(upper)
    joint = np.r_[np.zeros(n_upper), np.ones(len(fore))].astype(np.int32)
    targets = np.stack([np.stack([np.eye(4), _elbow_transform(DEG_PER_FRAME * min(f, BEND_FRAMES))])
                        for f in range(BEND_FRAMES + 2)]).astype(np.float32)
    rig = KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), joint[:, None], np.ones((n, 1), np.float32),
                       np.array([-1, 0], np.int32), np.arange(n, dtype=np.int32), joint, targets,
                       heads=np.stack([SHOULDER, ELBOW]).astype(np.float32))
    grid = GridSpec.from_bounds([-0.25, 0.2, -0.35], [0.85, 1.05, 0.45], 0.025)
    opts = SolverOptions(method="decoupled", frame_dt=0.02, substeps=20, gravity=(0.0, 0.0, 0.0), ground_y=-np.inf)
    solver = MPMSolver(ps, grid, opts, [rig], device=DEVICE)

    # Forearm Gaussians: one per particle, anisotropic, with strongly view-dependent degree-3 SH.
    rng = np.random.default_rng(5)
    index = np.arange(n_upper, n, dtype=np.int32)
    g = len(index)
    q, _ = np.linalg.qr(rng.normal(size=(g, 3, 3)))
    sigma = rng.uniform(0.006, 0.02, (g, 3))
    covs = np.einsum("nij,nj,nkj->nik", q, sigma**2, q).astype(np.float32)
    sh = rng.normal(scale=0.4, size=(g, 16, 3)).astype(np.float32)
    sh[:, 0] = rng.uniform(-0.3, 0.3, (g, 3))
    opacities = rng.uniform(0.5, 0.9, g).astype(np.float32)
    group = RenderGroup(index, covs, sh, opacities, rig=0, skin_indices=np.ones((g, 1), np.int32),
                        skin_weights=np.ones((g, 1), np.float32))
    scene = Scene(ps, grid, [rig], [group], [AvatarTrack("arm", 0, n)], [], opts.frame_dt, BEND_FRAMES + 1)
    deformer = GaussianDeformer(scene, solver)
    for _ in range(BEND_FRAMES):
        solver.advance_frame()
    solver.begin_frame()  # frame BEND_FRAMES starts: the bones are recovered at the 90-degree bend
    assert solver.escaped_count == 0
    return deformer, (ps.positions[index], covs, sh, opacities), targets[BEND_FRAMES, 1].astype(np.float64)


def test_sh_of_a_bent_forearm_render_like_the_rest_pose_from_the_counter_rotated_camera():
    deformer, (rest_means, rest_covs, sh, opacities), T = bent_arm()
    g = deformer()
    moved_centre = rest_means.mean(0) @ T[:3, :3].T + T[:3, 3]
    cam = Camera.look_at(moved_centre + [0.25, 0.15, 0.35], moved_centre, width=80, height=80, fov_deg=50.0)
    # The camera moved by T^-1: world_to_camera' = world_to_camera T sees the rest pose as cam sees the bend.
    counter = Camera.from_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, cam.world_to_camera @ T)

    def render_bent(view_rotations):
        colors = colors_from_sh_device(g.device_sh, g.device_means, cam.position, view_rotations)
        return rasterize(g.device_means, g.covariances, colors, g.device_opacities, cam, device=DEVICE)

    bent = render_bent(g.rotations)
    rest = rasterize(rest_means, rest_covs, colors_from_sh(sh, rest_means, counter.position), opacities, counter,
                     device=DEVICE)
    naive = render_bent(None)  # SH evaluated in the world frame: the colours stay with the camera

    assert rest.alpha.mean() > 0.15 and (rest.alpha > 0.9).mean() > 0.1
    # the device twins of the host means / SH / opacities hold the same values
    np.testing.assert_array_equal(g.device_means.numpy(), g.means)
    np.testing.assert_array_equal(g.device_sh.numpy(), g.sh)
    np.testing.assert_array_equal(g.device_opacities.numpy(), g.opacities)
    # the deformer's rotations are the commanded elbow rotation (F ~ I under the decoupled method)
    rot_err = np.abs(g.rotations.numpy() - T[:3, :3]).max()
    assert rot_err < 5e-3, rot_err
    psnr, psnr_naive = _psnr(bent.rgb, rest.rgb), _psnr(naive.rgb, rest.rgb)
    print(f"PSNR with rotated SH {psnr:.1f} dB, without {psnr_naive:.1f} dB, max |R - R_T| {rot_err:.2g}")
    assert psnr >= 35.0, psnr
    assert psnr_naive < 28.0 and psnr - psnr_naive > 10.0, (psnr, psnr_naive)
