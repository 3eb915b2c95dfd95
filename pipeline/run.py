"""The whole pipeline: config -> scene -> simulation per frame -> deformed Gaussians -> frames -> video, metrics.

``run(cfg, out_dir)`` writes into ``out_dir``:

* ``video.mp4`` (first camera; further cameras as ``<name>.mp4``): H.264, yuv420p, one frame per
  simulated frame, at ``1 / sim.frame_dt_s`` fps;
* ``metrics.json``: per evaluated frame the avatar's mean distance, RMSE and PCK@1/2/3 cm against
  its LBS target and, per camera, the silhouette IoU and PSNR of its image against the target's
  (``pipeline.image_fidelity``; rendered frames, ``eval.image_metrics``), the objects' centre of mass and speed per frame, per avatar the BVH -> rig joint
  map its motion used (``avatars[i].motion_joint_map``), an automatic template fit's summary
  (``avatars[i].template_fit``), and where the time went;
* ``template_fit/``: for a ``ply`` avatar fitted automatically, the fit's ``template.npz``,
  ``fit_report.json`` and ``fit_preview.png`` (from the cache);
* ``config.resolved.yaml``: the full config actually used.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ._io import write_atomic
from .config import Config, ConfigError, config_to_dict, solver_options
from .frame_renderer import FrameRenderer
from .image_fidelity import ImageFidelity
from .recorder import RunMetrics, RunRecorder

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
    solver = MPMSolver(scene.particles, scene.grid, SolverOptions(method=s.method, **solver_options(cfg)), scene.rigs,
                       device=device)
    deformer = GaussianDeformer(scene, solver)
    recorder = RunRecorder(scene, solver, cfg.eval_frames())
    renderer = FrameRenderer(cfg, scene, solver, out, device) if do_render else None
    eval_frames = set(cfg.eval_frames())
    fidelity = (ImageFidelity(scene, 0, cfg.render.background, device)
                if renderer is not None and cfg.eval.image_metrics and scene.avatars else None)
    t_first_frame = None

    def metrics(error: str | None = None) -> RunMetrics:
        return recorder.metrics(method=s.method, device=device, render_s=renderer.seconds if renderer else 0.0,
                                scene_s=t_scene, cache_hit=cache_hit, first_frame_s=t_first_frame,
                                total_s=time.perf_counter() - t_start, error=error)

    try:
        bar = tqdm(total=s.frames, desc=f"{cfg.name} ({device})", unit="frame", disable=not progress)
        for frame in range(s.frames):
            t0 = time.perf_counter()
            solver.begin_frame()
            x = solver.positions()
            recorder.record(frame, x, solver.velocities())
            if renderer is not None:
                gaussians = renderer.render(frame, x, deformer)
                if fidelity is not None and frame in eval_frames:
                    recorder.record_image(frame, fidelity.measure(frame, gaussians, renderer.last_cameras))
            n = solver.finish_frame()
            if t_first_frame is None:
                t_first_frame = time.perf_counter() - t0
            bar.set_postfix(substeps=n)
            bar.update(1)
        bar.close()
        recorder.record(s.frames, solver.positions(), solver.velocities(), recovered=False)
        if renderer is not None:
            renderer.close()
    except SimulationError as e:  # keep what was written: the video so far and the metrics recorded so far
        if renderer is not None:
            renderer.keep_partial()
        metrics(error=str(e)).write(out)
        log.error("simulation stopped: %s; kept %s and metrics.json", e, renderer.summary() if renderer else "no video")
        raise
    except BaseException:
        if renderer is not None:
            renderer.abort()
        raise
    wp.synchronize_device(device)
    result = metrics()
    result.write(out)
    return RunResult(out, result.to_dict(), renderer.videos if renderer else [])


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
