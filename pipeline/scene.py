"""The prepared scene: its types and its ``.npz`` file (NumPy and ``sim`` only, no asset libraries).

A ``Scene`` holds only NumPy arrays and small dataclasses, so it can be saved to one ``.npz``
and simulated without the asset libraries (anny, trimesh, plyfile) installed. It is built from a
config by ``pipeline.scene_build.prepare_scene``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim import GridSpec, KinematicRig, ParticleSet

from ._io import atomic_open

__all__ = ["RenderGroup", "AvatarTrack", "ObjectTrack", "Scene", "reorder_particles", "save_scene", "load_scene"]

log = logging.getLogger(__name__)


@dataclass
class RenderGroup:
    """Gaussians rendered from simulated particles.

    Attributes:
        particle_index: Global particle carrying each Gaussian, shape (G,), int32.
        rest_covariances: Canonical covariances [m^2], shape (G, 3, 3), float32.
        sh: SH coefficients, shape (G, K, 3), float32.
        opacities: Opacity in (0, 1), shape (G,), float32.
        rig: Index of the driving rig (avatar) or -1 for objects.
        skin_indices: Rig-local joint indices for the limb rotation, shape (G, k), int32, or None.
        skin_weights: Matching weights, shape (G, k), float32, or None.
    """

    particle_index: np.ndarray
    rest_covariances: np.ndarray
    sh: np.ndarray
    opacities: np.ndarray
    rig: int = -1
    skin_indices: np.ndarray | None = None
    skin_weights: np.ndarray | None = None


@dataclass
class AvatarTrack:
    """How to evaluate one avatar: its surface Gaussians are rows ``0..num_surface-1`` of its rig."""

    name: str
    rig: int
    num_surface: int
    root_joint: int = 0
    provenance: dict = field(default_factory=dict)
    """JSON-ready facts of how the avatar was made, for ``metrics.json``: ``motion_joint_map`` (a BVH
    motion's ``{naming, joint_map, unmatched_rig}``) and ``template_fit`` (an automatic fit's summary)."""
    foot_joints: dict = field(default_factory=dict)
    """``{"left": j, "right": j}``: the rig's ankle joints (``pipeline.foot_contact.foot_joints``), for the
    foot-slip metric; empty when the rig's names have none."""
    hand_joints: dict = field(default_factory=dict)
    """``{"left": [j, ...], "right": [j, ...]}``: the rig's hand joints (``pipeline.hand_contact.hand_joints``),
    for the hand-gap metric of avatar-to-avatar scenes; empty when the rig's names have none."""


@dataclass
class ObjectTrack:
    """An object's particles: global indices ``start .. start + count - 1``."""

    name: str
    start: int
    count: int


@dataclass
class Scene:
    """Everything the simulation and rendering need, as plain arrays."""

    particles: ParticleSet
    grid: GridSpec
    rigs: list[KinematicRig]
    render_groups: list[RenderGroup]
    avatars: list[AvatarTrack]
    objects: list[ObjectTrack]
    frame_dt: float
    frames: int
    camera_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    """Points the automatic camera frames [m], shape (M, 3)."""

    def target_positions(self, avatar: int, frame: int) -> np.ndarray:
        """LBS of the avatar's canonical surface Gaussians under the target pose of ``frame``, (N, 3)."""
        from gaussians.core.skinning import lbs_numpy

        a = self.avatars[avatar]
        r = self.rigs[a.rig]
        n = a.num_surface
        return lbs_numpy(r.canonical[:n], r.skin_indices[:n], r.skin_weights[:n], r.targets[frame])



def reorder_particles(scene: Scene, order: np.ndarray) -> Scene:
    """The same scene with its particles stored in ``order`` (shape (P,): new row ``i`` holds old particle
    ``order[i]``, e.g. ``sim.cell_order``). Everything that names particles by global index
    follows: the rigs' ``driven_particles`` and the render groups' ``particle_index``; rig rows (so an
    avatar's surface Gaussians, rows ``0..num_surface-1`` in their file's order), group rows and
    object ranges stay as they are. The order must keep each object's particles in its own range."""
    order = np.asarray(order, np.int64)
    n = len(scene.particles)
    if order.shape != (n,) or not np.array_equal(np.sort(order), np.arange(n)):
        raise ValueError(f"order must be a permutation of 0..{n - 1}")
    new_row = np.empty(n, np.int64)
    new_row[order] = np.arange(n)
    for o in scene.objects:
        rows = new_row[o.start:o.start + o.count]
        if o.count and (rows.min() != o.start or rows.max() != o.start + o.count - 1):
            raise ValueError(f"order moves object {o.name!r}'s particles out of rows {o.start}..{o.start + o.count - 1}")
    rigs = [dataclasses.replace(r, driven_particles=new_row[r.driven_particles].astype(np.int32)) for r in scene.rigs]
    groups = [dataclasses.replace(g, particle_index=new_row[g.particle_index].astype(np.int32)) for g in scene.render_groups]
    return dataclasses.replace(scene, particles=scene.particles.take(order), rigs=rigs, render_groups=groups)


# ------------------------------------------------------------------------------------ file


_SCENE_FORMAT = 1


def save_scene(path: str | os.PathLike, scene: Scene) -> Path:
    """Write the scene to one ``.npz`` (atomically)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for f in ParticleSet.__dataclass_fields__:
        if getattr(scene.particles, f) is not None:
            arrays[f"particles.{f}"] = getattr(scene.particles, f)
    for i, r in enumerate(scene.rigs):
        for f in KinematicRig.__dataclass_fields__:
            if getattr(r, f) is not None:
                arrays[f"rig{i}.{f}"] = getattr(r, f)
    for i, g in enumerate(scene.render_groups):
        for f in ("particle_index", "rest_covariances", "sh", "opacities", "skin_indices", "skin_weights"):
            if getattr(g, f) is not None:
                arrays[f"group{i}.{f}"] = getattr(g, f)
    arrays["camera_points"] = scene.camera_points
    meta = {
        "format": _SCENE_FORMAT, "frame_dt": scene.frame_dt, "frames": scene.frames,
        "grid": {"origin": list(scene.grid.origin), "dx": scene.grid.dx, "shape": list(scene.grid.shape),
                 "wall_cells": scene.grid.wall_cells},
        "num_rigs": len(scene.rigs), "groups": [{"rig": g.rig} for g in scene.render_groups],
        "avatars": [a.__dict__ for a in scene.avatars], "objects": [o.__dict__ for o in scene.objects],
    }
    arrays["meta"] = np.array(json.dumps(meta))
    with atomic_open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def load_scene(path: str | os.PathLike) -> Scene:
    """Read a scene written by ``save_scene`` (NumPy only: no asset libraries needed)."""
    import zipfile

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError) as e:  # truncated or not an .npz: a ValueError, as the cache expects
        raise ValueError(f"{path}: not a readable scene .npz ({e}); prepare it again") from None
    if "meta" not in data:
        raise ValueError(f"{path}: not a scene .npz (no 'meta' entry); prepare it with save_scene")
    meta = json.loads(str(data["meta"]))
    if meta.get("format") != _SCENE_FORMAT:
        raise ValueError(f"{path}: scene format must be {_SCENE_FORMAT}, got {meta.get('format')}")
    particles = ParticleSet(*[data.get(f"particles.{f}") for f in ParticleSet.__dataclass_fields__])  # newer fields default
    rigs = [KinematicRig(*[data.get(f"rig{i}.{f}") for f in KinematicRig.__dataclass_fields__]) for i in range(meta["num_rigs"])]
    groups = []
    for i, g in enumerate(meta["groups"]):
        get = lambda f: data.get(f"group{i}.{f}")  # noqa: E731
        groups.append(RenderGroup(get("particle_index"), get("rest_covariances"), get("sh"), get("opacities"), g["rig"],
                                  get("skin_indices"), get("skin_weights")))
    gm = meta["grid"]
    grid = GridSpec(tuple(gm["origin"]), gm["dx"], tuple(gm["shape"]), gm["wall_cells"])
    return Scene(particles, grid, rigs, groups, [AvatarTrack(**a) for a in meta["avatars"]],
                 [ObjectTrack(**o) for o in meta["objects"]], meta["frame_dt"], meta["frames"], data["camera_points"])
