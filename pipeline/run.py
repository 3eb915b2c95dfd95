"""The whole pipeline: config -> scene -> simulation per frame -> deformed Gaussians -> frames -> video, metrics.

``run(cfg, out_dir)`` writes into ``out_dir``:

* ``video.mp4`` (first camera; further cameras as ``<name>.mp4``): H.264, yuv420p, one frame per
  simulated frame, at ``1 / sim.frame_dt_s`` fps;
* ``metrics.json``: per evaluated frame the avatar's mean distance, RMSE and PCK@1/2/3 cm against
  its LBS target, the objects' centre of mass and speed per frame, per avatar the BVH -> rig joint
  map its motion used (``avatars[i].motion_joint_map``), an automatic template fit's summary
  (``avatars[i].template_fit``), and where the time went;
* ``template_fit/``: for a ``ply`` avatar fitted automatically, the fit's ``template.npz``,
  ``fit_report.json`` and ``fit_preview.png`` (from the cache);
* ``config.resolved.yaml``: the full config actually used.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ._io import write_atomic
from .config import Config, ConfigError, config_to_dict, solver_options
from .metrics import tracking_metrics

__all__ = ["RunResult", "resolve_device", "run"]

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    out_dir: Path
    metrics: dict
    videos: list[Path] = field(default_factory=list)


def resolve_device(name: str) -> str:
    """``auto`` -> ``cuda`` when Warp sees a CUDA device, else ``cpu``; other names pass through."""
    import warp as wp

    if name == "auto":
        return "cuda" if wp.is_cuda_available() else "cpu"
    if name.startswith("cuda") and not wp.is_cuda_available():
        raise ValueError(f"sim.device: {name!r} requested but Warp sees no CUDA device; use cpu or auto")
    return name


def avatar_root_position(scene, solver, avatar: int, x: np.ndarray) -> np.ndarray:
    """World position [m] of ``avatar``'s root joint in the simulated state, shape (3,), float64
    (``sim.kinematics.rig_root_position``: the solver's recovered root transform on the root's pivot
    when the solver drives rigs, else the mean of the root's bone particles in ``x`` [m], (N, 3))."""
    from sim.kinematics import rig_root_position

    a = scene.avatars[avatar]
    transforms = solver.bone_transforms(a.rig) if solver.num_rigs > 0 else None
    return rig_root_position(scene.rigs[a.rig], transforms, x)


class _FrameCameras:
    """The configured cameras (``render.cameras``), one ``render.Camera`` each per frame.

    ``static``: fixed; ``orbit``: ``render.OrbitPath`` (azimuth advancing by ``azimuth_speed_dps *
    sim.frame_dt_s`` per frame); ``follow``: ``render.FollowCamera`` fed the avatar's simulated root
    (``avatar_root_position``), so ``camera_for_frame`` must be called once per frame, in order.
    ``fx``/``fy``/``cx``/``cy`` replace the fov's intrinsics (``render.with_intrinsics``).
    """

    def __init__(self, cfg: Config, scene, solver) -> None:
        from render import AUTO_DIRECTION, Camera, FollowCamera, OrbitPath, auto_camera, framing_distance

        self.scene, self.solver = scene, solver
        r = cfg.render
        self.names = [c.name for c in r.cameras]
        self.configs = list(r.cameras)
        self.paths = []
        points = scene.camera_points
        centre = 0.5 * (points.min(0) + points.max(0))
        direction = np.asarray(AUTO_DIRECTION) / np.linalg.norm(AUTO_DIRECTION)
        for i, c in enumerate(r.cameras):
            view = dict(fov_deg=c.fov_deg, width=r.width, height=r.height)
            intrinsics = dict(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy)
            if c.type == "static":
                if c.eye_m is None:
                    self.paths.append(auto_camera(points, up=c.up, target=c.target_m, **view, **intrinsics))
                else:
                    target = c.target_m if c.target_m is not None else points.mean(0)
                    self.paths.append(Camera.look_at(c.eye_m, target, up=c.up, **view))
            elif c.type == "orbit":
                center = centre if c.center_m is None else np.asarray(c.center_m, dtype=np.float64)
                radius = c.radius_m if c.radius_m is not None else framing_distance(
                    points, center, margin=1.05, **view, **intrinsics)
                self.paths.append(OrbitPath(center, radius, c.azimuth_deg, c.elevation_deg, c.azimuth_speed_dps,
                                            cfg.sim.frame_dt_s, up=c.up, **view))
            else:
                if not 0 <= c.avatar < len(scene.avatars):
                    raise ValueError(f"render.cameras[{i}].avatar: must lie in [0, {len(scene.avatars) - 1}] "
                                     f"(the scene's avatars), got {c.avatar}")
                offset = c.offset_m
                if offset is None:
                    x0 = scene.particles.positions
                    root = avatar_root_position(scene, solver, c.avatar, x0)
                    a = scene.avatars[c.avatar]
                    body = x0[scene.rigs[a.rig].driven_particles[: a.num_surface]]
                    offset = framing_distance(body, root, margin=1.1, **view, **intrinsics) * direction
                self.paths.append(FollowCamera(offset, smoothing=c.smoothing, up=c.up, **view))

    def camera_for_frame(self, frame: int, x: np.ndarray) -> list[tuple[str, object]]:
        """``(name, Camera)`` of every camera for ``frame``; ``x``: the frame's particle positions [m], (N, 3)."""
        from render import with_intrinsics

        cams = []
        for c, path in zip(self.configs, self.paths):
            if c.type == "orbit":
                cam = path.camera(frame)
            elif c.type == "follow":
                cam = path.update(avatar_root_position(self.scene, self.solver, c.avatar, x))
            else:
                cam = path
            cams.append((c.name, with_intrinsics(cam, c.fx, c.fy, c.cx, c.cy)))
        return cams


def run(cfg: Config, out_dir: str | os.PathLike, *, render: bool | None = None, progress: bool = True,
        cache_dir: str | os.PathLike | None = None) -> RunResult:
    """Run the configured scene end to end and write the outputs (see the module docstring).

    ``cache_dir``: where prepared scenes are cached (``pipeline.cache``); None prepares every time.
    """
    import copy

    import warp as wp
    from tqdm import tqdm

    from sim import MPMSolver, SimulationError, SolverOptions

    from .cache import prepare_scene_cached
    from .deform import GaussianDeformer

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = copy.deepcopy(cfg)  # the resolved device and render switch go into our copy, not the caller's config
    device = resolve_device(cfg.sim.device)
    cfg.sim.device = device
    do_render = cfg.render.enabled if render is None else render
    cfg.render.enabled = do_render
    write_atomic(out / "config.resolved.yaml", yaml.safe_dump(config_to_dict(cfg), sort_keys=False))

    t_start = time.perf_counter()
    try:
        scene, cache_hit = prepare_scene_cached(cfg, cache_dir)
    except ValueError as e:  # a bad input file or value met while building: one message naming it
        raise ConfigError(f"preparing the scene: {e}") from None
    _copy_template_fits(scene, out)
    t_scene = time.perf_counter() - t_start

    s = cfg.sim
    options = SolverOptions(method=s.method, **solver_options(cfg))
    solver = MPMSolver(scene.particles, scene.grid, options, scene.rigs, device=device)
    deformer = GaussianDeformer(scene, solver)
    eval_frames = set(cfg.eval_frames())

    writers = []
    cameras = None
    ground = None
    if do_render:
        from render import VideoWriter, ground_checkerboard

        cameras = _FrameCameras(cfg, scene, solver)
        if cfg.render.ground:
            lo, hi = scene.grid.lower, scene.grid.upper
            ground = ground_checkerboard(tile_m=cfg.render.ground_tile_m, box=(lo[0], hi[0], lo[2], hi[2]))
            ground = tuple(wp.array(a, dtype=t, device=device)  # uploaded once, concatenated on the device
                           for a, t in zip(ground, (wp.vec3, wp.mat33, wp.vec3, float)))
        fps = 1.0 / s.frame_dt_s
        for i, name in enumerate(cameras.names):
            writers.append(VideoWriter(out / ("video.mp4" if i == 0 else f"{name}.mp4"), fps))

    per_frame: list[dict] = []
    objects = [{"name": o.name, "com_m": [], "speed_mps": []} for o in scene.objects]
    avatars = [{"name": a.name, "mean_m": [], "root_offset_m": [],
                "motion_joint_map": a.provenance.get("motion_joint_map"),
                **({"template_fit": a.provenance["template_fit"]} if "template_fit" in a.provenance else {})}
               for a in scene.avatars]
    masses = scene.particles.masses
    t_render = 0.0
    t_first_frame = None

    def record(frame: int, x: np.ndarray, v: np.ndarray, recovered: bool = True) -> None:
        """Per-frame object and avatar tracks; ``recovered``: the bones were just recovered for this state."""
        for o, track in zip(scene.objects, objects):
            sl = slice(o.start, o.start + o.count)
            m = masses[sl, None]
            track["com_m"].append(((x[sl] * m).sum(0) / m.sum()).tolist())
            track["speed_mps"].append(float(np.linalg.norm((v[sl] * m).sum(0) / m.sum())))
        bones = recovered and solver.num_rigs > 0
        for a_index, (a, track) in enumerate(zip(scene.avatars, avatars)):
            rig = scene.rigs[a.rig]
            sim_x = x[rig.driven_particles[: a.num_surface]]
            m = tracking_metrics(sim_x, scene.target_positions(a_index, frame))
            track["mean_m"].append(m["mean_m"])
            if bones and rig.heads is not None:
                root = int(np.flatnonzero(rig.parents < 0)[0])
                S = solver.bone_transforms(a.rig)[root]
                T = rig.targets[frame, root]
                h = rig.heads[root]
                track["root_offset_m"].append(float(np.linalg.norm((S[:3, :3] - T[:3, :3]) @ h + S[:3, 3] - T[:3, 3])))
            if frame in eval_frames and a_index == 0:
                per_frame.append({"frame": frame, **m})

    try:
        bar = tqdm(total=s.frames, desc=f"{cfg.name} ({device})", unit="frame", disable=not progress)
        for frame in range(s.frames):
            t0 = time.perf_counter()
            solver.begin_frame()
            x = solver.positions()
            record(frame, x, solver.velocities())
            if do_render:
                from render import colors_from_sh_device, concatenate_gaussians, rasterize, write_png

                tr = time.perf_counter()
                g = deformer(x)
                rot = g.rotations if g.sh.shape[1] > 1 else None
                for (name, cam), writer in zip(cameras.camera_for_frame(frame, x), writers):
                    # SH colours on the device, each Gaussian's view direction in the rotation of its M
                    colors = colors_from_sh_device(g.device_sh, g.device_means, cam.position, rot)
                    parts = [(g.device_means, g.covariances, colors, g.device_opacities)]
                    if ground is not None:
                        parts.append(ground)
                    # only the uint8 frame leaves the device (converted there exactly as render.to_uint8)
                    splats = concatenate_gaussians(*parts) if len(parts) > 1 else parts[0]
                    frame_rgb = rasterize(*splats, cam, cfg.render.background, device=device,
                                          outputs=("rgb8",)).rgb8
                    writer.append(frame_rgb)
                    if cfg.render.save_frames:
                        write_png(out / "frames" / name / f"{frame:05d}.png", frame_rgb)
                t_render += time.perf_counter() - tr
            n = solver.finish_frame()
            if t_first_frame is None:
                t_first_frame = time.perf_counter() - t0
            bar.set_postfix(substeps=n)
            bar.update(1)
        bar.close()
        record(s.frames, solver.positions(), solver.velocities(), recovered=False)
        for w in writers:
            w.close()
        if writers and cfg.render.gallery:
            from render import gallery

            gallery({name: w.path for name, w in zip(cameras.names, writers)}, out / "gallery.png")
    except SimulationError as e:  # keep what was written: the video so far and the metrics recorded so far
        for w in writers:
            w.close() if w.num_frames else w.abort()
        _write_metrics(out, cfg, device, scene, solver, per_frame, objects, avatars, t_render, t_scene, cache_hit,
                       t_first_frame, time.perf_counter() - t_start, error=str(e))
        log.error("simulation stopped: %s; kept %s and metrics.json", e,
                  ", ".join(f"{w.path.name} ({w.num_frames} frames)" for w in writers if w.num_frames) or "no video")
        raise
    except BaseException:
        for w in writers:
            w.abort()
        raise
    wp.synchronize_device(device)
    metrics = _write_metrics(out, cfg, device, scene, solver, per_frame, objects, avatars, t_render, t_scene, cache_hit,
                             t_first_frame, time.perf_counter() - t_start)

    videos = [w.path for w in writers]
    return RunResult(out, metrics, videos)


def _copy_template_fits(scene, out: Path) -> None:
    """Copy each automatic template fit (``template.npz``, ``fit_report.json``, ``fit_preview.png``) from its
    cache folder (``avatars[i].provenance["template_fit"]["cache_entry"]``) into ``out/template_fit/``
    (``out/template_fit_<i>/`` with several avatars)."""
    import shutil

    for i, a in enumerate(scene.avatars):
        entry = a.provenance.get("template_fit", {}).get("cache_entry")
        if entry is None:
            continue
        dest = out / ("template_fit" if len(scene.avatars) == 1 else f"template_fit_{i}")
        for name in ("template.npz", "fit_report.json", "fit_preview.png"):
            if (Path(entry) / name).is_file():
                dest.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(Path(entry) / name, dest / (name + ".tmp"))
                os.replace(dest / (name + ".tmp"), dest / name)


def _write_metrics(out: Path, cfg: Config, device: str, scene, solver, per_frame, objects, avatars, t_render: float,
                   t_scene: float, cache_hit: bool, t_first_frame, t_total: float, error: str | None = None) -> dict:
    """Write ``metrics.json`` (atomically) from what the run recorded; ``error`` = why it stopped early."""
    s = cfg.sim
    timing = solver.timing
    metrics = {
        "method": s.method,
        "device": device,
        "per_frame": per_frame,
        "objects": objects,
        "avatars": avatars,
        "timing": {
            "substeps": timing.substeps,
            "sim_s": timing.substep_s + timing.kinematic_s,
            "render_s": t_render,
            "ms_per_substep": 1000.0 * timing.substep_s / max(timing.substeps, 1),
            "kinematic_ms_per_frame": 1000.0 * timing.kinematic_s / max(timing.frames, 1),
            "scene_s": t_scene,
            "scene_cache_hit": cache_hit,
            "first_frame_s": t_first_frame or 0.0,
            "total_s": t_total,
            "dt_s": {"min": min(timing.dt_history, default=0.0), "max": max(timing.dt_history, default=0.0)},
        },
        "scene": {
            "particles": len(scene.particles),
            "surface_gaussians": [a.num_surface for a in scene.avatars],
            "bone_particles": [len(r.bone_particles) for r in scene.rigs],
            "grid_shape": list(scene.grid.shape),
            "dx_m": scene.grid.dx,
            "escaped_particle_updates": solver.escaped_count,
        },
    }
    if error is not None:
        metrics["error"] = error
        metrics["frames_completed"] = timing.frames
    write_atomic(out / "metrics.json", json.dumps(metrics, indent=2))
    return metrics
