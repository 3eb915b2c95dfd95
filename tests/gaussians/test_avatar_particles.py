"""Avatar particle filling: ordering, inside the body, volumes, skinning, bone particles."""

from __future__ import annotations

import numpy as np
import pytest

from gaussians import Avatar, ParticleKind, fill_avatar
from gaussians.core.geometry import mesh_volume

pytest.importorskip("anny")
pytest.importorskip("torch")
pytest.importorskip("warp")

SPACING = 0.015
MAJOR_BONES = [
    "Hips", "LowerBack", "Spine", "Spine1", "Neck", "Head",
    *[f"{s}{b}" for s in ("Left", "Right") for b in ("UpLeg", "Leg", "Foot", "Shoulder", "Arm", "ForeArm", "Hand")],
]


@pytest.fixture(scope="session")
def particles(avatar):
    return fill_avatar(avatar, SPACING)


def winding_numbers(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact generalised winding numbers (Van Oosterom-Strackee solid angles), an oracle
    independent of the Warp code."""
    tri = vertices[faces].astype(np.float64)
    out = np.empty(len(points))
    for start in range(0, len(points), 32):
        p = points[start : start + 32, None, None, :].astype(np.float64)
        a, b, c = tri[None, :, 0] - p[:, :, 0], tri[None, :, 1] - p[:, :, 0], tri[None, :, 2] - p[:, :, 0]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("ptk,ptk->pt", a, b) * lc + np.einsum("ptk,ptk->pt", a, c) * lb + np.einsum("ptk,ptk->pt", b, c) * la
        out[start : start + 32] = (2 * np.arctan2(num, den)).sum(axis=1) / (4 * np.pi)
    return out


def test_layout_and_dtypes(avatar, particles):
    n = len(avatar.cloud)
    p = particles
    assert p.positions.dtype == np.float32 and p.volumes.dtype == np.float32
    assert np.array_equal(p.positions[:n], avatar.cloud.means)
    assert np.array_equal(p.skin_indices[:n], avatar.skin_indices) and np.array_equal(p.skin_weights[:n], avatar.skin_weights)
    kinds = p.kinds
    assert np.all(kinds[:n] == ParticleKind.SURFACE)
    # Surface, then interior, then bone particles.
    assert np.all(np.diff(kinds) >= 0)
    n_int = int(np.sum(kinds == ParticleKind.INTERIOR))
    n_bone = int(np.sum(kinds == ParticleKind.BONE))
    assert n_int > 5000 and n_bone > 500
    assert np.all(p.bone_ids[kinds != ParticleKind.BONE] == -1)
    assert np.allclose(p.skin_weights.sum(1), 1, atol=1e-6) and np.all(p.skin_weights >= 0)


def test_interior_strictly_inside(avatar, particles):
    interior = particles.positions[particles.kinds == ParticleKind.INTERIOR]
    # Lattice of cell centres at the spacing.
    frac = interior / SPACING - 0.5
    assert np.allclose(frac, np.round(frac), atol=1e-3)
    rng = np.random.default_rng(0)
    pick = interior[rng.choice(len(interior), 96, replace=False)]
    w = winding_numbers(pick, avatar.mesh_vertices, avatar.mesh_faces)
    assert np.all(w > 0.9), w.min()
    from gaussians.particles.mesh_query import MeshQuery

    q = MeshQuery(avatar.mesh_vertices, avatar.mesh_faces)
    assert q.winding_inside(interior).all()
    assert q.unsigned_distance(interior).min() >= 0.2 * SPACING - 1e-6
    bone = particles.positions[particles.kinds == ParticleKind.BONE]
    assert q.winding_inside(bone).all()
    # Complete: lattice centres that were left out (and are not at the skin) are outside.
    lo = np.floor(avatar.mesh_vertices.min(0) / SPACING).astype(int)
    hi = np.floor(avatar.mesh_vertices.max(0) / SPACING).astype(int)
    cells = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
    taken = set(map(tuple, np.round(interior / SPACING - 0.5).astype(int)))
    left = np.array([c for c in map(tuple, cells) if c not in taken], dtype=np.float64)
    centres = (left + 0.5) * SPACING
    d = q.unsigned_distance(centres, max_dist=1.0)
    near_out = centres[(d > 0.3 * SPACING) & (d < 3 * SPACING)]
    pick = near_out[rng.choice(len(near_out), 96, replace=False)]
    assert np.all(winding_numbers(pick, avatar.mesh_vertices, avatar.mesh_faces) < 0.1)


def test_total_volume_matches_mesh(avatar, particles):
    v = avatar.mesh_vertices.astype(np.float64)
    tri = v[avatar.mesh_faces]
    mesh_vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0  # divergence theorem
    assert abs(mesh_vol - mesh_volume(v, avatar.mesh_faces)) < 1e-9
    total = particles.volumes.astype(np.float64).sum()
    assert abs(total / mesh_vol - 1) < 0.10
    assert np.all(particles.volumes > 0) and particles.volumes.max() <= SPACING**3 * (1 + 1e-5)


def test_interior_weights_follow_the_limbs(avatar, particles):
    rig = avatar.rig
    interior = particles.kinds == ParticleKind.INTERIOR
    pos = particles.positions[interior]
    dom = particles.skin_indices[interior, 0]
    for limb, child in (("LeftUpLeg", "LeftLeg"), ("RightForeArm", "RightHand"), ("LeftArm", "LeftForeArm")):
        mid = 0.5 * (rig.heads[rig.index(limb)] + rig.heads[rig.index(child)])
        near = np.linalg.norm(pos - mid, axis=1) < 0.03
        assert near.sum() >= 3, limb
        assert np.mean(dom[near] == rig.index(limb)) > 0.8, limb


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a0, b0 = a - a.mean(0), b - b.mean(0)
    u, _, vt = np.linalg.svd(a0.T @ b0)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1, 1, d]) @ u.T


@pytest.mark.parametrize("bone", MAJOR_BONES)
def test_bone_particles_determine_full_rotation(avatar, particles, bone):
    rig = avatar.rig
    j = rig.index(bone)
    sel = (particles.kinds == ParticleKind.BONE) & (particles.bone_ids == j)
    pts = particles.positions[sel].astype(np.float64)
    assert len(pts) >= 8
    assert np.all(particles.skin_indices[sel, 0] == j) and np.allclose(particles.skin_weights[sel, 0], 1)
    head, tail = rig.heads[j], rig.tails[j]
    axis = (tail - head) / np.linalg.norm(tail - head)
    rel = pts - head
    along = rel @ axis
    assert along.min() > 0 and along.max() < np.linalg.norm(tail - head)
    perp = rel - along[:, None] * axis
    assert np.sqrt(np.mean(np.sum(perp**2, 1))) > 1.5e-3, "spread around the bone axis"
    # Kabsch recovers a rotation about the bone's own axis (the hard case for collinear points).
    from gaussians.core.geometry import matrix_from_quat, quat_from_axis_angle

    r = matrix_from_quat(quat_from_axis_angle(axis, np.radians(35.0)))
    moved = pts @ r.T + [0.1, -0.2, 0.3]
    assert np.allclose(_kabsch(pts, moved), r, atol=1e-6)


def test_every_bone_particle_is_inside_its_capsule(avatar, particles):
    from gaussians.particles.mesh_query import MeshQuery

    q = MeshQuery(avatar.mesh_vertices, avatar.mesh_faces)
    sel = particles.kinds == ParticleKind.BONE
    d = q.unsigned_distance(particles.positions[sel])
    assert d.min() > 1e-3  # at most half-way between the bone and the skin


def test_fill_errors(avatar):
    with pytest.raises(ValueError, match="spacing_m must be a positive number of metres, got 0"):
        fill_avatar(avatar, 0.0)
    with pytest.raises(ValueError, match="bone_spacing_m must be a positive"):
        fill_avatar(avatar, 0.02, bone_spacing_m=-1.0)
    with pytest.raises(ValueError, match="at most 5e7 lattice cells"):
        fill_avatar(avatar, 1e-4)
    meshless = Avatar(avatar.cloud, avatar.rig, avatar.skin_indices, avatar.skin_weights)
    with pytest.raises(ValueError, match="must have a body mesh to be filled from it"):
        fill_avatar(meshless, 0.02, interior="mesh")
    with pytest.raises(ValueError, match="interior must be 'auto', 'mesh' or 'gaussians', got 'voxels'"):
        fill_avatar(avatar, 0.02, interior="voxels")


def test_coarser_spacing_keeps_volume(avatar):
    p = fill_avatar(avatar, 0.02)
    total = p.volumes.astype(np.float64).sum()
    assert abs(total / mesh_volume(avatar.mesh_vertices, avatar.mesh_faces) - 1) < 0.10
