"""What a run records per frame, and the ``RunMetrics`` it ends with (``metrics.json``).

``RunRecorder.record(frame, x, v)`` appends, per object, its centre of mass [m] and speed [m/s]; per
avatar, the mean distance of its simulated surface Gaussians to their LBS target [m] and the offset
of its recovered root from the commanded one [m]; at the evaluated frames, the first avatar's
tracking metrics (mean, RMSE, PCK@1/2/3 cm; ``pipeline.metrics.tracking_metrics``). ``metrics()``
turns the tracks and the run's timings into a ``RunMetrics``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._io import write_atomic
from .deformation_metrics import DeformationTracks
from .metrics import tracking_metrics

__all__ = ["RunMetrics", "RunRecorder"]


@dataclass
class RunMetrics:
    """The contents of ``metrics.json``.

    Attributes:
        method: The F update (``sim.method``).
        device: Where the run simulated (``cpu``, ``cuda``, ...).
        per_frame: At each evaluated frame, ``{"frame", "mean_m", "rmse_m", "pck_1cm", ...}`` of the first avatar,
            and, for a rendered frame, ``"image": {camera: {"iou", "psnr_db"}}`` (``pipeline.image_fidelity``).
        objects: Per object ``{"name", "com_m": [[x, y, z] per frame], "speed_mps": [per frame]}``, and its
            volumetric strain ``|det F - 1|`` (``volumetric_strain_per_frame``, ``max_volumetric_strain``, ...;
            ``pipeline.deformation_metrics``).
        avatars: Per avatar ``{"name", "mean_m", "root_offset_m", "motion_joint_map"[, "template_fit"], "feet",
            "max_foot_slip_m"}`` (``feet``: per ankle its stance phases and the slip in each, ``foot_slip``).
            Per body region ``regions: {name: {"max_strain", "mean_strain_per_frame", "mean_distance_m_per_frame",
            "skeleton_distance_m_per_frame"[, "jiggle"], ...}}`` and ``landing_frame`` (``pipeline.deformation_metrics``).
            Avatar-to-avatar interaction (``pipeline.hand_contact``, ``MPMSolver.take_contact_impulses``),
            one entry per recorded frame: ``contact_impulse_Ns``, ``[x, y, z]`` [N s], the momentum the
            avatar's physics field received from the other fields through multi-field contact during the
            frame that ended at that record (0 at frame 0; all 0 with ``contact: shared``, where the bodies
            share one velocity per node and no exchange between them is resolved), and
            ``contact_impulse_total_Ns``, their sum over the run; with two bodies the projection is
            momentum-conserving, so the two avatars' impulses are equal and opposite. With two or more
            avatars that have hands: ``hand_gap_m``, the gap [m] between its hands' particles and the
            nearest other avatar's, ``min |x_p - x_q| - (r_p + r_q)`` with ``r`` the radius of a particle's
            rest volume (< 0: the two hands' material overlaps), ``hand_gap_target_m``, the same for the
            commanded (LBS target) pose, ``hand_distance_m``, the minimum centre distance [m], and
            ``hand_separation_m`` / ``hand_separation_target_m``, how far [m] each hand's centroid stays on
            its own avatar's side of the other avatar's hands (< 0: a hand crossed over, through or past).
        timing: Substeps, simulation / render / scene / first-frame / total seconds, ms per substep, dt range.
        skip_idle: With ``sim.skip_idle`` (``sim.idle``): ``bodies`` (the avatars' and objects' names),
            per frame ``simulated`` (a bool per body) and ``reasons`` (per body: ``contact``, ``unsettled``,
            ``ground``, ``awake``, ``fast``, ``always`` when simulated; ``settled``, ``asleep``,
            ``ballistic`` when not),
            ``frames_simulated`` (per body name), ``frames_without_substeps``, ``avatar_deviation_m`` (per
            frame, per avatar: mean and largest particle distance from its pose [m] and largest response
            speed times the frame time [m]; skipped when below 1, 10 and 10 ``sim.skip_idle_tolerance_m``), and
            ``particle_frames_simulated``, the fraction of particle-frames that were simulated (1 for
            the always-simulate run); None without it.
        environment: What made the run: versions of piavatar, warp, torch, numpy, python, the device's
            name, the git commit (and whether the tree had changes) when run from a checkout.
        scene: Particle, Gaussian and bone counts, grid shape and spacing, escaped particle updates.
        error: Why the run stopped early (None when it finished).
        frames_completed: Frames simulated before the error (with ``error`` only).
    """

    method: str
    device: str
    per_frame: list = field(default_factory=list)
    objects: list = field(default_factory=list)
    avatars: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    scene: dict = field(default_factory=dict)
    error: str | None = None
    frames_completed: int | None = None
    skip_idle: dict | None = None
    environment: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = {"method": self.method, "device": self.device, "per_frame": self.per_frame, "objects": self.objects,
               "avatars": self.avatars, "timing": self.timing, "scene": self.scene, "skip_idle": self.skip_idle,
               "environment": self.environment}
        if self.error is not None:
            out["error"] = self.error
            out["frames_completed"] = self.frames_completed
        return out

    def write(self, out_dir: str | Path) -> Path:
        """Write ``out_dir/metrics.json`` atomically; returns its path."""
        path = Path(out_dir) / "metrics.json"
        write_atomic(path, json.dumps(self.to_dict(), indent=2))
        return path


def run_environment(device) -> dict:
    """Versions, device name and git commit of this run (``RunMetrics.environment``)."""
    import importlib.metadata
    import platform
    import subprocess
    import sys

    def version(name: str) -> str | None:
        module = sys.modules.get(name)
        if module is not None and hasattr(module, "__version__"):
            return str(module.__version__)
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return None

    out = {"piavatar": version("piavatar"), "warp": version("warp") or version("warp-lang"), "torch": version("torch"),
           "numpy": np.__version__, "python": platform.python_version(), "device": getattr(device, "name", str(device))}
    repo = Path(__file__).resolve().parents[1]
    if (repo / ".git").exists():
        try:
            commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
            dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10)
            if commit.returncode == 0:
                out["git_commit"] = commit.stdout.strip()
                out["git_dirty"] = bool(dirty.stdout.strip())
        except (OSError, subprocess.SubprocessError):
            pass
    return out


class RunRecorder:
    """Per-frame tracks of a run (module docstring).

    Args:
        scene: The prepared ``pipeline.scene.Scene``.
        solver: The ``sim.MPMSolver`` (its recovered bone transforms give the root offset).
        eval_frames: Frames at which the first avatar's tracking metrics are kept.
    """

    def __init__(self, scene, solver, eval_frames) -> None:
        self.scene, self.solver = scene, solver
        self.eval_frames = set(eval_frames)
        self._deformation = DeformationTracks(scene, solver)  # strain per object and body region (own module)
        self.per_frame: list[dict] = []
        self.objects = [{"name": o.name, "com_m": [], "speed_mps": []} for o in scene.objects]
        self._ankles = [{side: [] for side in a.foot_joints} for a in scene.avatars]  # recovered ankles per frame
        self.avatars = [{"name": a.name, "mean_m": [], "root_offset_m": [],
                         "motion_joint_map": a.provenance.get("motion_joint_map"),
                         **({"template_fit": a.provenance["template_fit"]} if "template_fit" in a.provenance else {})}
                        for a in scene.avatars]
        self._init_interactions()

    # ---- avatar-to-avatar interaction: contact impulses and hand gaps (pipeline.hand_contact)
    def _init_interactions(self) -> None:
        from .hand_contact import HandGaps

        for track in self.avatars:
            track["contact_impulse_Ns"], track["contact_impulse_total_Ns"] = [], [0.0, 0.0, 0.0]
        self._hand_gaps = HandGaps(self.scene) if len(self.scene.avatars) > 1 else None
        if self._hand_gaps is not None and self._hand_gaps.active:
            for track, h in zip(self.avatars, self._hand_gaps.hands):
                if h is not None:
                    track.update(hand_gap_m=[], hand_gap_target_m=[], hand_distance_m=[], hand_separation_m=[],
                                 hand_separation_target_m=[])

    def _record_interactions(self, frame: int, x: np.ndarray) -> None:
        """Append the contact impulse of the frame just ended (read once per frame) and the hand gaps."""
        scene = self.scene
        take = getattr(self.solver, "take_contact_impulses", None)
        impulses = take() if take is not None else np.zeros((1, 3))
        for a, track in zip(scene.avatars, self.avatars):
            rig = scene.rigs[a.rig]
            body = int(scene.particles.contact_field[rig.driven_particles[0]]) if len(rig.driven_particles) else 0
            dp = impulses[body] if body < len(impulses) else np.zeros(3)
            track["contact_impulse_Ns"].append([float(c) for c in dp])
            track["contact_impulse_total_Ns"] = [float(t + c) for t, c in zip(track["contact_impulse_total_Ns"], dp)]
        gaps = self._hand_gaps
        if gaps is None or not gaps.active:
            return
        sim, target = gaps.measure(x), gaps.measure(None, frame)
        for track, s_, t_ in zip(self.avatars, sim, target):
            if "hand_gap_m" in track and s_ is not None:
                track["hand_gap_m"].append(s_[0])
                track["hand_distance_m"].append(s_[1])
                track["hand_gap_target_m"].append(t_[0])
                track["hand_separation_m"].append(s_[2])
                track["hand_separation_target_m"].append(t_[2])

    def record(self, frame: int, x: np.ndarray, v: np.ndarray, recovered: bool = True) -> None:
        """Record the state at the start of ``frame``: positions ``x`` [m] and velocities ``v`` [m/s],
        (N, 3); ``recovered``: the bones were just recovered for this state (root offset recorded)."""
        scene, solver = self.scene, self.solver
        masses = scene.particles.masses
        for o, track in zip(scene.objects, self.objects):
            sl = slice(o.start, o.start + o.count)
            m = masses[sl, None]
            track["com_m"].append(((x[sl] * m).sum(0) / m.sum()).tolist())
            track["speed_mps"].append(float(np.linalg.norm((v[sl] * m).sum(0) / m.sum())))
        bones = recovered and solver.num_rigs > 0
        targets = [scene.target_positions(i, frame) for i in range(len(scene.avatars))]  # LBS once per frame
        for a_index, (a, track) in enumerate(zip(scene.avatars, self.avatars)):
            rig = scene.rigs[a.rig]
            m = tracking_metrics(x[rig.driven_particles[: a.num_surface]], targets[a_index])
            track["mean_m"].append(m["mean_m"])
            if bones and rig.heads is not None:
                transforms = solver.bone_transforms(a.rig)
                for side, j in a.foot_joints.items():
                    self._ankles[a_index][side].append(transforms[j, :3, :3] @ rig.heads[j] + transforms[j, :3, 3])
                root = int(np.flatnonzero(rig.parents < 0)[0])
                S = transforms[root]
                T = rig.targets[frame, root]
                h = rig.heads[root]
                track["root_offset_m"].append(float(np.linalg.norm((S[:3, :3] - T[:3, :3]) @ h + S[:3, 3] - T[:3, 3])))
            if frame in self.eval_frames and a_index == 0:
                self.per_frame.append({"frame": frame, **m})
        self._record_interactions(frame, x)
        self._deformation.record(frame, x, targets, recovered)

    def record_image(self, frame: int, per_camera: dict) -> None:
        """Attach the first avatar's image-space fidelity at ``frame`` (``pipeline.image_fidelity``:
        ``{camera: {"iou", "psnr_db"}}``) to that frame's evaluated entry."""
        for entry in self.per_frame:
            if entry["frame"] == frame:
                entry["image"] = per_camera

    def foot_slip(self) -> list[dict]:
        """Per avatar ``{side: {"stance_phases": [[start, end], ...], "slip_m": [per phase]}}`` from the
        frames recorded so far (``pipeline.foot_contact``)."""
        from .foot_contact import phase_slips, stance_phases

        out = []
        for a, ankles in zip(self.scene.avatars, self._ankles):
            rig = self.scene.rigs[a.rig]
            sides = {}
            for side, sim in ankles.items():
                if not sim:
                    continue
                j = a.foot_joints[side]
                T = np.asarray(rig.targets[:, j], np.float64)
                target = T[:, :3, :3] @ rig.heads[j] + T[:, :3, 3]  # the commanded ankle, every frame of the motion
                phases = stance_phases(target, self.scene.frame_dt)
                phases = [(s_, min(e, len(sim) - 1)) for s_, e in phases if s_ < len(sim) - 1]
                sides[side] = {"stance_phases": [list(p) for p in phases],
                               "slip_m": phase_slips(np.asarray(sim), target[: len(sim)], phases)}
            out.append(sides)
        return out

    def metrics(self, *, method: str, device: str, render_s: float, scene_s: float, cache_hit: bool,
                first_frame_s: float | None, total_s: float, error: str | None = None) -> RunMetrics:
        """The ``RunMetrics`` of what was recorded, with the solver's timing and the run's wall times [s]."""
        scene, solver = self.scene, self.solver
        timing = solver.timing
        self._deformation.summarise(self.objects, self.avatars)
        for track, feet in zip(self.avatars, self.foot_slip()):
            slips = [v for f in feet.values() for v in f["slip_m"]]
            track["feet"] = feet
            track["max_foot_slip_m"] = max(slips) if slips else None
        return RunMetrics(
            method=method, device=device, per_frame=self.per_frame, objects=self.objects, avatars=self.avatars,
            timing={
                "substeps": timing.substeps,
                "sim_s": timing.substep_s + timing.kinematic_s,
                "render_s": render_s,
                "ms_per_substep": 1000.0 * timing.substep_s / max(timing.substeps, 1),
                "kinematic_ms_per_frame": 1000.0 * timing.kinematic_s / max(timing.frames, 1),
                "scene_s": scene_s,
                "scene_cache_hit": cache_hit,
                "first_frame_s": first_frame_s or 0.0,
                "total_s": total_s,
                "dt_s": {"min": min(timing.dt_history, default=0.0), "max": max(timing.dt_history, default=0.0)},
            },
            scene={
                "particles": len(scene.particles),
                "surface_gaussians": [a.num_surface for a in scene.avatars],
                "bone_particles": [len(r.bone_particles) for r in scene.rigs],
                "grid_shape": list(scene.grid.shape),
                "dx_m": scene.grid.dx,
                "escaped_particle_updates": solver.escaped_count,
            },
            error=error, frames_completed=timing.frames if error is not None else None,
            skip_idle=self.skip_idle_summary(), environment=run_environment(solver.device),
        )

    def skip_idle_summary(self) -> dict | None:
        """``RunMetrics.skip_idle`` from the solver's per-frame plans (None without ``skip_idle``)."""
        idle = self.solver.idle
        if idle is None:
            return None
        names = [a.name for a in self.scene.avatars] + [o.name for o in self.scene.objects]
        if len(names) != idle.num_bodies:  # a scene prepared before objects had their own bodies
            names = names[: idle.num_rigs] + ["objects"] * (idle.num_bodies - idle.num_rigs)
        counts = np.bincount(self.solver.model.body.numpy(), minlength=idle.num_bodies)
        live = np.array([p.live for p in idle.history], bool).reshape(-1, idle.num_bodies)
        steps = self.solver.timing
        return {
            "bodies": names,
            "simulated": live.tolist(),
            "reasons": [p.reasons for p in idle.history],
            "frames_simulated": {name: int(n) for name, n in zip(names, live.sum(0))},
            "frames_without_substeps": int((~live.any(1)).sum()) if steps.frames else 0,
            "avatar_deviation_m": [np.round(p.deviation, 6).tolist() for p in idle.history],
            "particle_frames_simulated": float((live * counts).sum() / max(counts.sum() * len(live), 1)),
        }
