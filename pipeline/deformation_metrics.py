"""How much objects and body regions deform, and how a region jiggles: the strain parts of ``metrics.json``.

``DeformationTracks.record(frame, x, targets)`` reads the solver's deformation gradients ``F`` once per frame and
keeps, per object, the volumetric strain ``|det F - 1|`` of its particles (largest and 90th percentile per
frame); per avatar and body region (``gaussians.avatars.regions``, bone particles left out), the
largest principal strain ``max_i |sigma_i - 1|`` (``sigma``: singular values of ``F``, rotation-free; the
elastic ``F`` with ``sim.method: decoupled``) as a mean and 99th percentile per frame, and the mean
distance of the region's surface Gaussians to their LBS target [m] and to the LBS under the recovered
skeleton [m] (the soft tissue's own motion about the bones: a drift of the whole body, which moves the
skeleton too, is left out). ``summarise`` adds to the object and avatar entries (``pipeline.recorder``):

* ``objects[i]``: ``volumetric_strain_per_frame``, ``volumetric_strain_p90_per_frame``,
  ``max_volumetric_strain`` (max over frames of max over particles), ``max_volumetric_strain_p90``;
* ``avatars[i]["regions"][name]``: ``particles``, ``surface_gaussians``, ``mean_strain_per_frame``,
  ``strain_p99_per_frame``, ``max_strain`` (max over frames of the 99th percentile: a robust maximum),
  ``mean_distance_m_per_frame``, ``skeleton_distance_m_per_frame`` (None where the bones were not
  recovered for that state: the final one) and, after a landing (``landing_frame``), ``jiggle``
  (``jiggle`` of ``skeleton_distance_m_per_frame``);
* ``avatars[i]["landing_frame"]``: the first frame on the ground after the motion's last flight (the
  target's lowest surface Gaussian more than ``AIRBORNE_M`` above its lowest over the run), or None.
"""

from __future__ import annotations

import numpy as np

__all__ = ["AIRBORNE_M", "JIGGLE_FLOOR_M", "DeformationTracks", "jiggle", "landing_frame"]

#: Height [m] of the target's lowest surface Gaussian above its lowest over the run that counts as airborne.
AIRBORNE_M = 0.02
#: A peak deviation [m] below this is no jiggle (its decay time is 0): below it the 1/e crossing times noise.
JIGGLE_FLOOR_M = 1.0e-3


def landing_frame(lowest_m: np.ndarray, min_flight_frames: int = 2) -> int | None:
    """First frame on the ground after the last flight of at least ``min_flight_frames`` frames.

    Args:
        lowest_m: Height of the target's lowest surface Gaussian per frame [m], shape (T,).

    Returns:
        The frame index, or None when the motion never leaves the ground (or is still in the air at the end).
    """
    y = np.asarray(lowest_m, np.float64)
    air = y > y.min() + AIRBORNE_M
    # Runs of airborne frames: starts where air turns on, ends where it turns off.
    edges = np.diff(np.r_[0, air.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    long = (ends - starts) >= min_flight_frames
    if not long.any() or ends[long][-1] >= len(y):
        return None
    return int(ends[long][-1])


def jiggle(distance_m: np.ndarray, frame_dt_s: float, start: int, floor_m: float = JIGGLE_FLOOR_M) -> dict:
    """Amplitude and decay of a deviation after ``start`` (a landing).

    Amplitude: the deviation's peak from ``start`` on [m]; decay: the time from that peak until it
    first falls below ``1/e`` of the peak [s] (``decay_censored``: it never did before the run ended,
    and ``decay_s`` is the time to the end, a lower bound; a peak at the last frame gives 0). A peak
    below ``floor_m`` [m] is no jiggle: ``decay_s`` 0.

    Args:
        distance_m: Mean distance of the region's surface Gaussians to their target per frame [m], shape (T,).
        frame_dt_s: Frame duration [s].
        start: First frame of the window (``landing_frame``).
        floor_m: Smallest peak [m] that counts as a jiggle.

    Returns:
        ``{"from_frame", "amplitude_m", "peak_frame", "decay_s", "decay_censored"}``.
    """
    d = np.asarray(distance_m, np.float64)[start:]
    peak = int(np.argmax(d))
    amplitude = float(d[peak])
    below = np.flatnonzero(d[peak:] < amplitude / np.e) if amplitude >= floor_m else np.zeros(1, np.int64)
    censored = len(below) == 0
    frames = (len(d) - 1 - peak) if censored else int(below[0])
    return {"from_frame": int(start), "amplitude_m": amplitude, "peak_frame": int(start + peak),
            "decay_s": float(frames * frame_dt_s), "decay_censored": bool(censored)}


class DeformationTracks:
    """Per-frame strain of objects and body regions, distance to target per region (module docstring).

    Args:
        scene: The prepared ``pipeline.scene.Scene`` (its particle labels name each avatar particle's region).
        solver: The ``sim.MPMSolver`` (``deformation_gradients()``, (P, 3, 3) float32 on the host).
    """

    def __init__(self, scene, solver) -> None:
        self.scene, self.solver = scene, solver
        labels, names = scene.particles.labels, scene.particles.label_names
        self.objects = [{"vol": [], "vol_p90": []} for _ in scene.objects]
        self.avatars = []
        for a in scene.avatars:
            rig = scene.rigs[a.rig]
            rows = np.ones(len(rig.driven_particles), bool)
            rows[rig.bone_particles] = False  # bones are stiff and driven: not the tissue being measured
            label = labels[rig.driven_particles]
            regions = {}
            for code in np.unique(label[rows & (label >= 0)]):
                sel = rows & (label == code)
                regions[names[code]] = {"rows": np.flatnonzero(sel).astype(np.int32),
                                        "surface": np.flatnonzero(sel[: a.num_surface]).astype(np.int32),
                                        "mean": [], "p99": [], "distance": [], "skeleton": []}
            self.avatars.append({"regions": regions, "lowest": []})

    def record(self, frame: int, x: np.ndarray, targets: list[np.ndarray], recovered: bool = True) -> None:
        """Record the strains at the start of ``frame`` (positions ``x`` [m], (P, 3), and per avatar its
        surface Gaussians' LBS target, ``scene.target_positions``, for the distances; ``recovered``: the bones
        were just recovered for this state, so the skeleton distance is kept)."""
        from gaussians.core.skinning import lbs_numpy

        scene = self.scene
        F = np.asarray(self.solver.deformation_gradients(), np.float64)  # (P, 3, 3), read once per frame
        for o, track in zip(scene.objects, self.objects):
            vol = np.abs(np.linalg.det(F[o.start: o.start + o.count]) - 1.0)
            track["vol"].append(float(vol.max()))
            track["vol_p90"].append(float(np.percentile(vol, 90)))
        for a_index, (a, track) in enumerate(zip(scene.avatars, self.avatars)):
            rig = scene.rigs[a.rig]
            Fa = F[rig.driven_particles]
            # Principal stretches from the eigenvalues of F^T F (symmetric): cheaper than an SVD.
            sigma = np.sqrt(np.clip(np.linalg.eigvalsh(np.einsum("pki,pkj->pij", Fa, Fa)), 0.0, None))
            strain = np.abs(sigma - 1.0).max(axis=1)
            target = targets[a_index]
            d = np.linalg.norm(x[rig.driven_particles[: a.num_surface]] - target, axis=1)
            track["lowest"].append(float(target[:, 1].min()))
            skeleton = None
            if recovered and self.solver.num_rigs > 0:
                n = a.num_surface
                on_bones = lbs_numpy(rig.canonical[:n], rig.skin_indices[:n], rig.skin_weights[:n],
                                     self.solver.bone_transforms(a.rig))
                skeleton = np.linalg.norm(x[rig.driven_particles[:n]] - on_bones, axis=1)
            for r in track["regions"].values():
                s = strain[r["rows"]]
                r["mean"].append(float(s.mean()))
                r["p99"].append(float(np.percentile(s, 99)))
                r["distance"].append(float(d[r["surface"]].mean()) if len(r["surface"]) else None)
                r["skeleton"].append(float(skeleton[r["surface"]].mean()) if skeleton is not None and len(r["surface"])
                                     else None)

    def summarise(self, objects: list[dict], avatars: list[dict]) -> None:
        """Add the keys of the module docstring to the recorder's ``objects`` and ``avatars`` entries."""
        for entry, track in zip(objects, self.objects):
            entry["volumetric_strain_per_frame"] = track["vol"]
            entry["volumetric_strain_p90_per_frame"] = track["vol_p90"]
            entry["max_volumetric_strain"] = max(track["vol"], default=None)
            entry["max_volumetric_strain_p90"] = max(track["vol_p90"], default=None)
        for entry, track in zip(avatars, self.avatars):
            land = landing_frame(np.asarray(track["lowest"])) if len(track["lowest"]) > 2 else None
            entry["landing_frame"] = land
            regions = {}
            for name, r in track["regions"].items():
                out = {"particles": int(len(r["rows"])), "surface_gaussians": int(len(r["surface"])),
                       "max_strain": max(r["p99"], default=None), "mean_strain_per_frame": r["mean"],
                       "strain_p99_per_frame": r["p99"], "mean_distance_m_per_frame": r["distance"],
                       "skeleton_distance_m_per_frame": r["skeleton"]}
                kept = [v for v in r["skeleton"] if v is not None]  # only the final state lacks recovered bones
                if land is not None and len(r["surface"]) and len(kept) > land:
                    out["jiggle"] = jiggle(np.asarray(kept), self.scene.frame_dt, land)
                regions[name] = out
            entry["regions"] = regions
