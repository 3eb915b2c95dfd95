"""Rig files and avatar folders: exact round trips and errors."""

from __future__ import annotations

import numpy as np
import pytest

from gaussians import Avatar, GaussianCloud, Rig, load_avatar, read_rig, save_avatar, write_rig


def _rig() -> Rig:
    rest = np.tile(np.eye(4, dtype=np.float32), (3, 1, 1))
    rest[:, :3, 3] = [[0, 1, 0], [0, 0.5, 0], [0, 0.1, 0.05]]
    c, s = np.cos(0.3), np.sin(0.3)
    rest[2, :3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    return Rig(["root", "knee", "foot"], np.array([-1, 0, 1], np.int32), rest, np.float32([[0, 0.5, 0], [0, 0.1, 0.05], [0, 0, 0.2]]))


def _avatar(with_mesh: bool) -> Avatar:
    rng = np.random.default_rng(1)
    n = 40
    cloud = GaussianCloud(
        rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32),
        rng.normal(size=(n, 4)).astype(np.float32), rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, 1, 3)).astype(np.float32),
    )
    idx = rng.integers(0, 3, size=(n, 2)).astype(np.int32)
    w = rng.random((n, 2)).astype(np.float32)
    w /= w.sum(1, keepdims=True)
    mesh = {}
    if with_mesh:
        mesh = dict(
            mesh_vertices=rng.normal(size=(4, 3)).astype(np.float32),
            mesh_faces=np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]], np.int32),
            mesh_skin_indices=np.zeros((4, 2), np.int32),
            mesh_skin_weights=np.tile(np.float32([1, 0]), (4, 1)),
        )
    return Avatar(cloud, _rig(), idx, w, name="tester", **mesh)


def test_rig_roundtrip_exact(tmp_path):
    rig = _rig()
    idx = np.array([[0, 1], [2, 0]], np.int32)
    w = np.float32([[0.25, 0.75], [1.0, 0.0]])
    write_rig(tmp_path / "rig.npz", rig, idx, w)
    back, idx2, w2 = read_rig(tmp_path / "rig.npz")
    assert back.joint_names == rig.joint_names
    for name in ("parents", "rest_transforms", "tails"):
        a, b = getattr(rig, name), getattr(back, name)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name
    assert idx2.tobytes() == idx.tobytes() and w2.tobytes() == w.tobytes()
    with np.load(tmp_path / "rig.npz", allow_pickle=False) as data:
        assert int(data["format_version"]) == 1


def test_rig_errors(tmp_path):
    rig = _rig()
    with pytest.raises(ValueError, match=r"skin_indices must be in \[0, 3\), got range \[0, 7\]"):
        write_rig(tmp_path / "r.npz", rig, np.array([[0, 7]], np.int32), np.float32([[0.5, 0.5]]))
    with pytest.raises(ValueError, match="same \\(N, k\\) shape"):
        write_rig(tmp_path / "r.npz", rig, np.zeros((2, 2), np.int32), np.zeros((2, 3), np.float32))
    np.savez(tmp_path / "old.npz", format_version=np.int32(99), joint_names=np.array(["a"]), parents=np.int32([-1]),
             rest_transforms=np.eye(4, dtype=np.float32)[None], tails=np.zeros((1, 3), np.float32),
             skin_indices=np.zeros((1, 1), np.int32), skin_weights=np.ones((1, 1), np.float32))
    with pytest.raises(ValueError, match=r"old\.npz: format_version must be 1, got 99"):
        read_rig(tmp_path / "old.npz")
    np.savez(tmp_path / "partial.npz", format_version=np.int32(1), joint_names=np.array(["a"]))
    with pytest.raises(ValueError, match=r"partial\.npz: key 'parents' must be present"):
        read_rig(tmp_path / "partial.npz")


@pytest.mark.parametrize("with_mesh", [False, True])
def test_avatar_folder_roundtrip(tmp_path, with_mesh):
    avatar = _avatar(with_mesh)
    folder = save_avatar(tmp_path / "av", avatar)
    expected = {"gaussians.ply", "rig.npz"} | ({"mesh.npz"} if with_mesh else set())
    assert {p.name for p in folder.iterdir()} == expected
    back = load_avatar(folder)
    assert back.name == "tester"
    for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        assert getattr(back.cloud, name).tobytes() == getattr(avatar.cloud, name).tobytes()
    assert back.skin_indices.tobytes() == avatar.skin_indices.tobytes()
    assert back.skin_weights.tobytes() == avatar.skin_weights.tobytes()
    for name in ("mesh_vertices", "mesh_faces", "mesh_skin_indices", "mesh_skin_weights"):
        a, b = getattr(avatar, name), getattr(back, name)
        assert (a is None and b is None) or a.tobytes() == b.tobytes(), name


def test_load_avatar_errors(tmp_path):
    with pytest.raises(ValueError, match="avatar folder must contain gaussians.ply"):
        load_avatar(tmp_path)
    avatar = _avatar(False)
    save_avatar(tmp_path / "av", avatar)
    write_rig(tmp_path / "av" / "rig.npz", avatar.rig, avatar.skin_indices[:5], avatar.skin_weights[:5])
    with pytest.raises(ValueError, match="skin_indices must have 40 rows"):
        load_avatar(tmp_path / "av")
