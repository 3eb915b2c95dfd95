"""Stage 1-3: config -> scene assets (avatar particles, bone particles, motion targets, objects).

A ``Scene`` holds only NumPy arrays and small dataclasses, so it can be saved to one ``.npz``
and simulated without the asset libraries (anny, trimesh, plyfile) installed.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim import GridSpec, KinematicRig, ParticleSet
from sim.materials import material_codes

from ._io import atomic_open


if TYPE_CHECKING:  # the config (and its YAML dependency) is not needed to load and simulate a saved scene
    from .config import AvatarConfig, Config, MotionConfig, ObjectConfig

__all__ = ["RenderGroup", "AvatarTrack", "ObjectTrack", "Scene", "prepare_scene", "save_scene", "load_scene"]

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
        from gaussians.skinning import lbs_numpy

        a = self.avatars[avatar]
        r = self.rigs[a.rig]
        n = a.num_surface
        return lbs_numpy(r.canonical[:n], r.skin_indices[:n], r.skin_weights[:n], r.targets[frame])


# ------------------------------------------------------------------------------------ building


def _yaw_transform(position_m, yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    W = np.eye(4)
    W[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    W[:3, 3] = position_m
    return W


def _build_avatar(a: "AvatarConfig", key: str = "avatar", cache_dir=None):
    import gaussians

    if a.type == "ply":
        transform = np.asarray(a.ply_transform, np.float64) if a.ply_transform is not None else None
        if a.template in (None, "auto"):  # fit Anny to the Gaussians (cached by PLY bytes and fit options)
            from .fit_template import fit_options, fitted_template

            template, transform, report = fitted_template(a.path, fit_options(a), transform=transform,
                                                          cache_dir=cache_dir, progress=True)
            log.info("%stemplate: auto fit, pose %s, frame up %s / unit %s, Gaussian->surface mean %.1f mm",
                     key, report["pose_hypothesis"], report["frame"]["up"], report["frame"]["unit"],
                     1e3 * report["gaussian_to_surface"]["mean_m"])
            from .fit_template import _json_ready

            summary = _json_ready({k: report[k] for k in ("pose_hypothesis", "frame", "phenotype", "scale", "gaussian_to_surface",
                                                          "surface_to_gaussian", "seconds", "ply_to_canonical")})
            return gaussians.build_ply_avatar(a.path, template, transform=transform), {"template_fit": summary}
        return gaussians.build_ply_avatar(a.path, a.template, transform=transform), {}
    return _build_body_avatar(a, key), {}


def _build_body_avatar(a: "AvatarConfig", key: str):
    import gaussians

    if a.type == "smplx":
        return gaussians.build_smplx_avatar(a.model_path, gender=a.gender, betas=a.betas or None,
                                            num_gaussians=a.num_gaussians, seed=a.seed)
    if a.path is not None:
        path = Path(a.path)
        if not path.is_dir():
            raise ValueError(f"{key}.path: {path} is not a folder holding gaussians.ply and rig.npz")
        return gaussians.load_avatar(path)
    return gaussians.build_anny_avatar(num_gaussians=a.num_gaussians, rig=a.rig, phenotype=a.phenotype or None, seed=a.seed)


def _fill_mode(a: "AvatarConfig") -> str:
    """``avatar.fill`` resolved: ``auto`` is the Gaussians for PLY avatars, the mesh otherwise."""
    if a.fill != "auto":
        return a.fill
    return "gaussians" if a.type == "ply" else "auto"


def _interior_group(particles, rows: np.ndarray, cloud, spacing: float, start: int, rig: int) -> RenderGroup:
    """Rendered interior particles: the SH and opacity of the nearest surface Gaussian (canonical
    space), an isotropic standard deviation of half the fill spacing."""
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(cloud.means.astype(np.float64)).query(particles.positions[rows].astype(np.float64), workers=-1)
    cov = np.tile((0.5 * spacing) ** 2 * np.eye(3, dtype=np.float32), (len(rows), 1, 1))
    return RenderGroup(rows + start, cov, cloud.sh[nearest], cloud.opacities[nearest], rig=rig,
                       skin_indices=particles.skin_indices[rows], skin_weights=particles.skin_weights[rows])


def _build_motion(cfg: "Config", m: "MotionConfig", rig, key: str = "motion"):
    import gaussians

    try:
        if m.type == "procedural":
            return gaussians.procedural_motion(m.name, rig, **m.params)
        if m.type == "bvh":
            return gaussians.bvh_motion(m.path, rig, joint_map=m.joint_map or None, fps=1.0 / cfg.sim.frame_dt_s,
                                        **m.params)
        if m.type == "anny_walk":
            return gaussians.anny_walk_motion(rig, fps=1.0 / cfg.sim.frame_dt_s, **m.params)
        if m.type == "amass":
            return gaussians.amass_motion(m.path, rig, fps=1.0 / cfg.sim.frame_dt_s, **m.params)
    except TypeError as e:  # an unknown entry in motion.params
        raise ValueError(f"{key}.params: {e}") from None
    raise ValueError(f"{key}.type: {m.type!r} is not supported; allowed: procedural, bvh, anny_walk, amass")


def _ply_object_cloud(o: "ObjectConfig", index: int):
    """The Gaussians of a ``ply`` object, oriented, scaled and centred at the origin (``gaussians.ply_object_cloud``)."""
    import gaussians

    try:
        return gaussians.ply_object_cloud(o.path, scale=o.scale, rotation_deg=o.rotation_deg, up_axis=o.up_axis,
                                          min_opacity=o.min_opacity)
    except ValueError as e:
        raise ValueError(f"objects[{index}]: {e}") from None


def _object_half_extents(o: "ObjectConfig", ply_cloud=None) -> np.ndarray:
    """Half extents [m] of the object's world bounding box, shape (3,), float64 (the ``ply`` one from
    its prepared Gaussians, ``ply_cloud``)."""
    import gaussians

    if o.type == "sphere":
        return np.full(3, float(o.radius_m))
    rotation = gaussians.euler_xyz_matrix(o.rotation_deg)
    if o.type == "box":
        return np.abs(rotation) @ (0.5 * np.asarray(o.size_m, np.float64))
    if o.type == "capsule":
        axis = rotation @ np.asarray(o.axis, np.float64)
        return 0.5 * o.length_m * np.abs(axis) / np.linalg.norm(axis) + o.radius_m
    means = ply_cloud.means.astype(np.float64)
    return 0.5 * (means.max(axis=0) - means.min(axis=0))


def _object_particles(o: "ObjectConfig", index: int, center: np.ndarray, spacing: float, ply_cloud=None):
    """``(cloud, positions, volumes, is_surface)`` of object ``index`` centred at ``center`` [m]."""
    import gaussians

    if o.type == "sphere":
        cloud, positions, volumes, is_surface = gaussians.make_sphere(
            radius_m=o.radius_m, center_m=center, color_rgb=o.color, num_surface_gaussians=o.num_gaussians,
            fill_spacing_m=spacing)
    elif o.type == "box":
        cloud, positions, volumes, is_surface = gaussians.make_box(
            size_m=o.size_m, center_m=center, color_rgb=o.color, num_surface_gaussians=o.num_gaussians,
            fill_spacing_m=spacing, rotation_deg=o.rotation_deg)
    elif o.type == "capsule":
        cloud, positions, volumes, is_surface = gaussians.make_capsule(
            radius_m=o.radius_m, length_m=o.length_m, center_m=center,
            axis=gaussians.euler_xyz_matrix(o.rotation_deg) @ np.asarray(o.axis, np.float64), color_rgb=o.color,
            num_surface_gaussians=o.num_gaussians, fill_spacing_m=spacing)
    elif o.type == "ply":
        cloud, positions, volumes, is_surface = gaussians.object_from_cloud(
            ply_cloud if ply_cloud is not None else _ply_object_cloud(o, index), center_m=center,
            fill_spacing_m=spacing, min_opacity=o.min_opacity)
    else:  # pragma: no cover - rejected by the config schema
        raise ValueError(f"objects[{index}].type: {o.type!r} is not supported")
    return cloud, positions, volumes, is_surface


@dataclass
class _PreparedAvatar:
    particles: ParticleSet
    rig: KinematicRig
    groups: list[RenderGroup]
    track: AvatarTrack
    swept: np.ndarray
    rig_model: object
    motion: object
    world: np.ndarray


def _prepare_avatar(cfg: "Config", a: "AvatarConfig", mc: "MotionConfig", index: int, start: int, prefix: str,
                    spacing: float, cache_dir=None) -> _PreparedAvatar:
    """Avatar ``index`` (its particles starting at global row ``start``): particles, materials, rig, render groups."""
    import gaussians
    from gaussians.skinning import lbs_numpy

    s = cfg.sim
    avatar, provenance = _build_avatar(a, prefix + "avatar", cache_dir)
    bone_meshes = gaussians.read_bone_meshes(a.bone_meshes, avatar.rig) if a.bone_meshes else None
    particles = gaussians.fill_avatar(avatar, spacing_m=spacing, bone_spacing_m=a.bone_spacing_m or spacing,
                                      bone_radius_cap_m=a.bone_radius_cap_m, bone_meshes=bone_meshes,
                                      bone_downsample=a.bone_downsample, interior=_fill_mode(a),
                                      fill_min_opacity=a.fill_min_opacity, render_interior=a.render_interior)
    # Motions are made for the rest rig; a fitted canonical pose (star, T, ...) is undone: S(t) C^-1.
    motion = gaussians.rebase_motion(_build_motion(cfg, mc, avatar.motion_rig or avatar.rig, prefix + "motion"),
                                     avatar.canonical_pose)
    meta = getattr(motion, "meta", None) or {}
    if "joint_map" in meta:
        provenance["motion_joint_map"] = {k: meta.get(src) for k, src in
                                          (("naming", "joint_naming"), ("joint_map", "joint_map"), ("unmatched_rig", "unmatched_rig"))}

    # Motion targets per frame, placed in the world: S'(t) = W S(t).
    W = _yaw_transform(a.position_m, a.yaw_deg)
    times = np.arange(s.frames + 1) * s.frame_dt_s
    targets = np.einsum("ij,tnjk->tnik", W, motion.sample(times).astype(np.float64)).astype(np.float32)

    n_av = len(particles)
    x0 = lbs_numpy(particles.positions, particles.skin_indices, particles.skin_weights, targets[0])
    sink = -float(x0[:, 1].min())
    if sink > 0.0 and s.ground:  # the first pose dips below the ground: lift the whole motion so it starts on it
        log.info("motion: first pose is %.1f mm below the ground; lifting the motion by that much", 1000 * sink)
        targets[:, :, 1, 3] += sink
        x0[:, 1] += sink
    is_bone = particles.kinds == gaussians.ParticleKind.BONE
    m = cfg.material
    E = np.full(n_av, m.youngs_modulus_pa, np.float32)
    if m.bone_youngs_modulus_pa is not None:
        E[is_bone] = m.bone_youngs_modulus_pa
    densities = np.full(n_av, m.density_kgpm3, np.float32)
    poisson = np.full(n_av, m.poisson_ratio, np.float32)
    model = material_codes(m.model, n_av)
    kinematic_scale = np.ones(n_av, np.float32)
    yield_stress = np.zeros(n_av, np.float32)
    from gaussians.regions import GARMENT_REGIONS, REGION_NAMES, garment_labels, label_regions

    # Body region of every particle: for region materials, and named by solver errors.
    region = label_regions(particles.skin_indices, particles.skin_weights, avatar.rig.joint_names,
                           positions=particles.positions, heads=avatar.rig.heads)
    if m.regions:
        garment = np.full(n_av, -1, np.int32)
        if avatar.garments is not None:
            garment = garment_labels(particles.positions, avatar.cloud.means, avatar.garments, avatar.garment_names,
                                     depth_m=1.5 * spacing, num_surface=len(avatar.cloud))
        # The torso includes the belly; a belly entry, applied after the torso's, overrides it there;
        # garment entries (shirt, shorts, shoes, hair) come last and override the body region's.
        order = {name: (name in GARMENT_REGIONS, name == "belly") for name in m.regions}
        for name, values in sorted(m.regions.items(), key=lambda item: order[item[0]]):
            if name in GARMENT_REGIONS:
                sel = (garment == REGION_NAMES.index(name)) & ~is_bone
                if avatar.garments is None:
                    log.warning("material.regions.%s: avatar %r has no garment labels; the entry selects nothing",
                                name, avatar.name)
            else:
                ids = [REGION_NAMES.index(name)] + ([REGION_NAMES.index("belly")] if name == "torso" else [])
                sel = np.isin(region, ids) & ~is_bone
            E[sel] = values.get("youngs_modulus_pa", E[sel])
            poisson[sel] = values.get("poisson_ratio", poisson[sel])
            densities[sel] = values.get("density_kgpm3", densities[sel])
            yield_stress[sel] = values.get("yield_stress_pa", yield_stress[sel])
            if "model" in values:
                model[sel] = material_codes(values["model"], int(sel.sum()))
            kinematic_scale[sel] = 1.0 - values.get("kinematic_attenuation", 0.0)
            log.info("material region %s: %d particles, %s", name, int(sel.sum()), values)
    avatar_set = ParticleSet(
        positions=x0, velocities=np.zeros((n_av, 3), np.float32), volumes=particles.volumes,
        densities=densities, youngs_modulus=E, poisson_ratio=poisson,
        gravity_scale=np.full(n_av, 1.0 if s.avatar_gravity else 0.0, np.float32),
        kinematic_field=np.full(n_av, index, np.int32),
        contact_field=np.full(n_av, index if s.contact == "multi_field" else 0, np.int32), material=model,
        yield_stress=yield_stress,
        labels=region, label_names=REGION_NAMES)
    bone_rows = np.flatnonzero(is_bone).astype(np.int32)
    rig = KinematicRig(
        driven_particles=start + np.arange(n_av, dtype=np.int32), canonical=particles.positions,
        skin_indices=particles.skin_indices, skin_weights=particles.skin_weights,
        parents=avatar.rig.parents, bone_particles=bone_rows, bone_joints=particles.bone_ids[bone_rows],
        targets=targets, heads=avatar.rig.heads.astype(np.float32),
        kinematic_scale=kinematic_scale if m.regions else None)
    n_surface = len(avatar.cloud)
    cloud = avatar.cloud
    groups = [RenderGroup(start + np.arange(n_surface, dtype=np.int32), cloud.covariances(), cloud.sh, cloud.opacities,
                          rig=index,
                          skin_indices=avatar.skin_indices, skin_weights=avatar.skin_weights)]
    shown = np.flatnonzero(particles.visible[n_surface:]).astype(np.int32) + n_surface
    if len(shown):
        groups.append(_interior_group(particles, shown, cloud, spacing, start, index))

    # Path of the motion (for the domain and the camera): skinned surface samples at every frame.
    sample = x0[:n_surface][:: max(1, n_surface // 2000)]
    sample_idx = np.arange(0, n_surface, max(1, n_surface // 2000))
    swept = np.concatenate([lbs_numpy(particles.positions[sample_idx], particles.skin_indices[sample_idx],
                                      particles.skin_weights[sample_idx], targets[f])
                            for f in range(0, s.frames + 1, max(1, s.frames // 20))] + [sample])

    log.info("avatar %d %r: %d particles (%d surface, %d bone)", index, avatar.name, n_av, n_surface, len(bone_rows))
    return _PreparedAvatar(avatar_set, rig, groups, AvatarTrack(avatar.name, index, n_surface, provenance=provenance), swept, avatar.rig, motion, W)


def prepare_scene(cfg: "Config", cache_dir=None) -> Scene:
    """Build the avatars (particles, bones, motion targets per frame) and the objects.

    ``cache_dir``: where automatic template fits are cached (None = not cached)."""
    import gaussians

    s = cfg.sim
    spacing = s.fill_spacing_m or s.dx_m / 2.0
    entries = cfg.avatar_entries()
    prepared: list[_PreparedAvatar] = []
    start = 0
    for index, (a, mc) in enumerate(entries):
        prefix = f"avatars[{index}]." if cfg.avatars else ""
        prepared.append(_prepare_avatar(cfg, a, mc, index, start, prefix, spacing, cache_dir))
        start += len(prepared[-1].particles)
    n_av = start
    names = [p.track.name for p in prepared]
    for i, p in enumerate(prepared):  # metrics and cameras name avatars: keep the names apart
        if names.count(p.track.name) > 1:
            p.track.name = f"{p.track.name}{i}"
    first = prepared[0]
    avatar_rig, motion, W = first.rig_model, first.motion, first.world
    groups = [g for p in prepared for g in p.groups]
    swept = np.concatenate([p.swept for p in prepared])
    n_fields = len(prepared) if s.contact == "multi_field" else 1

    parts = [p.particles for p in prepared]
    objects: list[ObjectTrack] = []
    start = n_av
    object_points = []
    for i, o in enumerate(cfg.objects):
        ply_cloud = _ply_object_cloud(o, i) if o.type == "ply" else None
        if o.position_m is None:  # on the ground (centre at the half-height) in front of the kicking foot
            contact = np.asarray(gaussians.kick_contact_point(avatar_rig, motion), np.float64)
            contact_world = W[:3, :3] @ contact + W[:3, 3]
            forward = W[:3, :3] @ np.array([0.0, 0.0, 1.0])
            half = _object_half_extents(o, ply_cloud)
            center = np.array([contact_world[0], half[1], contact_world[2]]) + 0.6 * float(np.linalg.norm(forward * half)) * forward
        else:
            center = np.asarray(o.position_m, np.float64)
        ocloud, pos, vol, is_surface = _object_particles(o, i, center, spacing, ply_cloud)
        mass_volume = float(vol.sum())
        k = len(pos)
        parts.append(ParticleSet(
            positions=pos.astype(np.float32), velocities=np.tile(np.asarray(o.velocity_mps, np.float32), (k, 1)),
            volumes=vol.astype(np.float32), densities=np.full(k, o.mass_kg / mass_volume, np.float32),
            youngs_modulus=np.full(k, o.youngs_modulus_pa, np.float32),
            poisson_ratio=np.full(k, o.poisson_ratio, np.float32), gravity_scale=np.ones(k, np.float32),
            kinematic_field=np.full(k, -1, np.int32),
            contact_field=np.full(k, n_fields + i if s.contact == "multi_field" else 0, np.int32),
            material=material_codes(o.model, k), yield_stress=np.full(k, o.yield_stress_pa, np.float32),
            labels=np.zeros(k, np.int32), label_names=(o.name or f"{o.type}{i}",)))
        surf = np.flatnonzero(is_surface).astype(np.int32)
        groups.append(RenderGroup(start + surf, ocloud.covariances(), ocloud.sh, ocloud.opacities))
        objects.append(ObjectTrack(o.name or f"{o.type}{i}", start, k))
        object_points.append(pos)
        start += k
    all_particles = ParticleSet.concatenate(parts)

    pts = np.concatenate([swept, all_particles.positions])
    lo, hi = pts.min(0), pts.max(0)
    margin = s.domain_margin_m
    lower = np.array([lo[0] - margin, 0.0 if s.ground else lo[1] - margin, lo[2] - margin])
    upper = np.array([hi[0] + margin, hi[1] + margin, hi[2] + margin])
    for axis, value in enumerate(s.domain_lower_m or ()):
        if value is not None:
            lower[axis] = min(lower[axis], value)
    for axis, value in enumerate(s.domain_upper_m or ()):
        if value is not None:
            upper[axis] = max(upper[axis], value)
    grid = GridSpec.from_bounds(lower, upper, s.dx_m)
    log.info("scene: %d avatar(s) with %d particles, %d object particles, grid %s",
             len(prepared), n_av, len(all_particles) - n_av, grid.shape)
    camera_points = np.concatenate([swept] + object_points).astype(np.float32)
    return Scene(all_particles, grid, [p.rig for p in prepared], groups, [p.track for p in prepared], objects,
                 s.frame_dt_s, s.frames, camera_points)


# ------------------------------------------------------------------------------------ npz I/O

_SCENE_FORMAT = 1


def save_scene(path: str | os.PathLike, scene: Scene) -> Path:
    """Write the scene to one ``.npz`` (atomically)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for f in ParticleSet.__dataclass_fields__:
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
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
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
