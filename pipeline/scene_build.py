"""Stages 1-3: config -> scene assets (avatar particles, bone particles, motion targets, objects).

``prepare_scene(cfg)`` builds the avatars (``gaussians``: body, automatic template fit, filling,
bones, motion), their materials (``pipeline.region_materials``) and the objects, and returns a
``pipeline.scene.Scene``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim import GridSpec, KinematicRig, ParticleSet
from sim.materials import material_codes

from .region_materials import avatar_materials
from .scene import AvatarTrack, ObjectTrack, RenderGroup, Scene

if TYPE_CHECKING:
    from .config import AvatarConfig, Config, MotionConfig, ObjectConfig

log = logging.getLogger(__name__)

__all__ = ["prepare_scene"]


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
                                                          "surface_to_gaussian", "seconds", "ply_to_canonical")}
                                  | ({"cache_entry": report["cache_entry"]} if "cache_entry" in report else {}))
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
    from gaussians.core.skinning import lbs_numpy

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
                                          (("naming", "joint_naming"), ("joint_map", "joint_map"), ("unmatched_rig", "unmatched_rig"),
                                           ("ignored_bvh", "ignored_bvh"), ("fingers_limited", "fingers_limited"),
                                           ("fingers_ignored", "fingers_ignored"))}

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
    mat = avatar_materials(cfg.material, particles, avatar, spacing)
    E, poisson, densities, model = mat.youngs_modulus, mat.poisson_ratio, mat.densities, mat.model
    yield_stress, kinematic_scale, region = mat.yield_stress, mat.kinematic_scale, mat.region
    from gaussians.avatars.regions import REGION_NAMES

    avatar_set = ParticleSet(
        positions=x0, velocities=np.zeros((n_av, 3), np.float32), volumes=particles.volumes,
        densities=densities, youngs_modulus=E, poisson_ratio=poisson,
        gravity_scale=np.full(n_av, 1.0 if s.avatar_gravity else 0.0, np.float32),
        kinematic_field=np.full(n_av, index, np.int32),
        contact_field=np.full(n_av, index if s.contact == "multi_field" else 0, np.int32), material=model,
        yield_stress=yield_stress,
        labels=region, label_names=REGION_NAMES, body=np.full(n_av, index, np.int32))
    bone_rows = np.flatnonzero(is_bone).astype(np.int32)
    rig = KinematicRig(
        driven_particles=start + np.arange(n_av, dtype=np.int32), canonical=particles.positions,
        skin_indices=particles.skin_indices, skin_weights=particles.skin_weights,
        parents=avatar.rig.parents, bone_particles=bone_rows, bone_joints=particles.bone_ids[bone_rows],
        targets=targets, heads=avatar.rig.heads.astype(np.float32),
        kinematic_scale=kinematic_scale if cfg.material.regions else None)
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
    from .foot_contact import foot_joints
    from .hand_contact import hand_joints

    track = AvatarTrack(avatar.name, index, n_surface, provenance=provenance, foot_joints=foot_joints(avatar.rig.joint_names),
                        hand_joints=hand_joints(avatar.rig.joint_names))
    return _PreparedAvatar(avatar_set, rig, groups, track, swept, avatar.rig, motion, W)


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
        density = o.mass_kg / float(vol.sum())
        k = len(pos)
        parts.append(ParticleSet(
            positions=pos.astype(np.float32), velocities=np.tile(np.asarray(o.velocity_mps, np.float32), (k, 1)),
            volumes=vol.astype(np.float32), densities=np.full(k, density, np.float32),
            youngs_modulus=np.full(k, o.youngs_modulus(density), np.float32),
            poisson_ratio=np.full(k, o.poisson_ratio, np.float32), gravity_scale=np.ones(k, np.float32),
            kinematic_field=np.full(k, -1, np.int32),
            contact_field=np.full(k, n_fields + i if s.contact == "multi_field" else 0, np.int32),
            material=material_codes(o.model, k), yield_stress=np.full(k, o.yield_stress_pa, np.float32),
            labels=np.zeros(k, np.int32), label_names=(o.name or f"{o.type}{i}",),
            body=np.full(k, len(prepared) + i, np.int32)))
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

