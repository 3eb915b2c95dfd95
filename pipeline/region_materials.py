"""Per-particle materials of an avatar: the avatar's material, then ``material.regions`` by body region.

Regions come from the skinning weights (``gaussians.avatars.regions``): torso (with the belly), head, arms,
legs; garments (shirt, shorts, shoes, hair) from the avatar's own labels. Entries apply in order:
body regions, then ``belly`` (inside the torso), then garments, each overriding the one before.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sim.materials import material_codes

log = logging.getLogger(__name__)

__all__ = ["AvatarMaterials", "avatar_materials"]


@dataclass
class AvatarMaterials:
    """Per-particle arrays (P,): ``youngs_modulus`` [Pa], ``poisson_ratio``, ``densities`` [kg/m^3],
    ``model`` (``sim.materials`` codes, int32), ``yield_stress`` [Pa], ``kinematic_scale`` (1 - the
    region's kinematic attenuation) and ``region`` (index into ``gaussians.regions.REGION_NAMES``: the body
    region, or the garment where ``material.regions`` has an entry for that garment)."""

    youngs_modulus: np.ndarray
    poisson_ratio: np.ndarray
    densities: np.ndarray
    model: np.ndarray
    yield_stress: np.ndarray
    kinematic_scale: np.ndarray
    region: np.ndarray


def avatar_materials(m, particles, avatar, spacing: float) -> AvatarMaterials:
    """Materials of ``particles`` (``gaussians.AvatarParticles`` of ``avatar``) from ``m`` (a ``MaterialConfig``).

    ``spacing`` [m]: the fill spacing; a garment covers its surface Gaussians and the filling within
    1.5 spacings under them.
    """
    from gaussians import ParticleKind

    n_av = len(particles)
    is_bone = particles.kinds == ParticleKind.BONE
    E = np.full(n_av, m.youngs_modulus_pa, np.float32)
    if m.bone_youngs_modulus_pa is not None:
        E[is_bone] = m.bone_youngs_modulus_pa
    densities = np.full(n_av, m.density_kgpm3, np.float32)
    poisson = np.full(n_av, m.poisson_ratio, np.float32)
    model = material_codes(m.model, n_av)
    kinematic_scale = np.ones(n_av, np.float32)
    yield_stress = np.zeros(n_av, np.float32)
    from gaussians.avatars.regions import GARMENT_REGIONS, REGION_NAMES, garment_labels, label_regions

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
                region[sel] = REGION_NAMES.index(name)  # a garment with its own material is its own region in metrics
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
    return AvatarMaterials(E, poisson, densities, model, yield_stress, kinematic_scale, region)
