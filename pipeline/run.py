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
* ``ply/``, ``particles/``, ``cameras/``: per exported frame (``render.export_ply``, ``render.export_particles``)
  the deformed Gaussians, the particles and, when rendering, the cameras (``pipeline.export``), which
  ``scripts/view.py`` plays in the browser (``pipeline.viewer``);
* ``config.resolved.yaml``: the full config actually used.

While it runs, ``OUT/.lock`` keeps other runs out of the folder and ``OUT/.checkpoint/`` holds the
latest checkpoint (``pipeline.checkpoint``; ``sim.checkpoint_every_frames``), from which
``run(..., resume=True)`` continues a killed run; it is removed when the run is complete.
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
from .dry_run import check_memory, resolve_device
from .export import export_cameras, export_frame, export_particles, particle_kinds
from .frame_renderer import FrameRenderer
from .image_fidelity import ImageFidelity
from .recorder import RunMetrics, RunRecorder

__all__ = ["RunResult", "resolve_device", "resolved_config", "is_complete_run", "run"]

log = logging.getLogger(__name__)


#: Wall time [s] between checkpoints when ``sim.checkpoint_every_frames`` is null.
CHECKPOINT_INTERVAL_S = 60.0


@dataclass
class RunResult:
    """What ``run`` wrote; ``solver_state``: the solver's final ``state_dict()`` (for comparisons)."""

    out_dir: Path
    metrics: dict
    videos: list[Path] = field(default_factory=list)
    solver_state: dict | None = None
    resumed_from_frame: int | None = None


def run(cfg: Config, out_dir: str | os.PathLike, *, render: bool | None = None, progress: bool = True,
        cache_dir: str | os.PathLike | None = None, resume: bool = False) -> RunResult:
    """Run the configured scene end to end and write the outputs (see the module docstring).

    ``cache_dir``: where prepared scenes are cached (``pipeline.cache``); None prepares every time.
    ``resume``: continue from the checkpoint in ``out_dir`` (made by a run of the same config that was
    killed or interrupted); without one the run starts at frame 0. A run without ``resume`` discards
    any checkpoint there. Raises ``ConfigError`` when another run is writing into ``out_dir``, or when
    its checkpoint belongs to another config.
    """
    from .checkpoint import RunLock

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with RunLock(out):
        return _run(cfg, out, render, progress, cache_dir, resume)


def _run(cfg: Config, out: Path, render: bool | None, progress: bool, cache_dir, resume: bool) -> RunResult:
    import warp as wp
    from tqdm import tqdm

    from sim import MPMSolver, SimulationError, SolverOptions

    from . import checkpoint as ckpt
    from .cache import prepare_scene_cached
    from .deform import GaussianDeformer

    cfg, resolved = resolved_config(cfg, render)
    device, do_render = cfg.sim.device, cfg.render.enabled
    saved = ckpt.load_checkpoint(out) if resume else None
    if saved is not None:
        changed = ckpt.config_differences(saved.config, resolved)
        if changed:
            raise ConfigError(f"{out}: its checkpoint (frame {saved.frames_done}) was made with another config; "
                              f"differs in {', '.join(changed[:8])}; run without --resume, or into another --out")
    elif resume and is_complete_run(out, resolved):
        import json

        log.info("%s holds this config's complete run: nothing to resume", out)
        videos = [p for p in [out / "video.mp4", *(out / f"{c.name}.mp4" for c in cfg.render.cameras[1:])] if p.is_file()]
        return RunResult(out, json.loads((out / "metrics.json").read_text()), videos)
    elif resume:
        log.info("no checkpoint in %s: the run starts at frame 0", out)
    else:
        ckpt.remove_checkpoint(out)  # a new run: an old run's checkpoint and segments go
    write_atomic(out / "config.resolved.yaml", yaml.safe_dump(resolved, sort_keys=False))

    t_start = time.perf_counter()
    try:
        scene, cache_hit = prepare_scene_cached(cfg, cache_dir)
    except ValueError as e:  # a bad input file or value met while building: one message naming it
        raise ConfigError(f"preparing the scene: {e}") from None
    _copy_template_fits(scene, out)
    t_scene = time.perf_counter() - t_start

    s = cfg.sim
    options = SolverOptions(method=s.method, **solver_options(cfg))
    check_memory(scene, options, device)  # a scene that cannot fit stops here, naming the keys that shrink it
    solver = MPMSolver(scene.particles, scene.grid, options, scene.rigs, device=device)
    deformer = GaussianDeformer(scene, solver)
    recorder = RunRecorder(scene, solver, cfg.eval_frames())
    every = s.checkpoint_every_frames
    segments = out / ckpt.CHECKPOINT_DIR if do_render and every != 0 else None
    renderer = FrameRenderer(cfg, scene, solver, out, device, segments) if do_render else None
    eval_frames = set(cfg.eval_frames())
    fidelity = (ImageFidelity(scene, 0, cfg.render.background, device)
                if renderer is not None and cfg.eval.image_metrics and scene.avatars else None)
    t_first_frame = None
    earlier = {"total_s": 0.0, "render_s": 0.0}  # wall time of the run before its checkpoint
    first = 0
    shared = {"scene": scene, "solver": solver}
    if saved is not None:
        solver.load_state_dict(saved.solver)
        recorder = ckpt.loads_shared(saved.recorder, shared)
        if renderer is not None:
            renderer.resume(saved.segments, ckpt.loads_shared(saved.cameras, shared))
        first, earlier, t_first_frame = saved.frames_done, saved.elapsed_s, saved.elapsed_s["first_frame_s"]
        log.info("resuming %s at frame %d of %d", out, first, s.frames)

    def render_s() -> float:
        return earlier["render_s"] + (renderer.seconds if renderer else 0.0)

    def metrics(error: str | None = None) -> RunMetrics:
        return recorder.metrics(method=s.method, device=device, render_s=render_s(),
                                scene_s=t_scene, cache_hit=cache_hit, first_frame_s=t_first_frame,
                                total_s=earlier["total_s"] + time.perf_counter() - t_start, error=error)

    def checkpoint(frames_done: int) -> None:
        elapsed = {"total_s": earlier["total_s"] + time.perf_counter() - t_start, "render_s": render_s(),
                   "first_frame_s": t_first_frame}
        ckpt.save_checkpoint(out, ckpt.RunCheckpoint(
            frames_done, resolved, solver.state_dict(), ckpt.dumps_shared(recorder, shared),
            ckpt.dumps_shared(renderer.cameras.paths, shared) if renderer else None,
            renderer.cut_segment() if renderer else [], elapsed))
        log.debug("checkpoint at frame %d", frames_done)

    export = cfg.render.export_ply
    particles_every = cfg.render.export_particles
    kinds = particle_kinds(scene) if particles_every else None
    last_checkpoint = time.perf_counter()
    try:
        bar = tqdm(total=s.frames, initial=first, desc=f"{cfg.name} ({device})", unit="frame", disable=not progress)
        with ckpt.frame_loop():  # a stop signal is honoured at the next frame boundary
            for frame in range(first, s.frames):
                ckpt.raise_if_stop_requested()
                t0 = time.perf_counter()
                solver.begin_frame()
                x = solver.positions()
                recorder.record(frame, x, solver.velocities())
                gaussians = None
                if renderer is not None:
                    gaussians = renderer.render(frame, x, deformer)
                    if fidelity is not None and frame in eval_frames:
                        recorder.record_image(frame, fidelity.measure(frame, gaussians, renderer.last_cameras))
                ply_due = bool(export.every) and frame % export.every == 0
                particles_due = bool(particles_every) and frame % particles_every == 0
                if ply_due:
                    export_frame(out, frame, scene, gaussians if gaussians is not None else deformer(x), export.what)
                if particles_due:
                    export_particles(out, frame, scene, x, solver.velocities(), solver.stress_norms(), kinds)
                if (ply_due or particles_due) and renderer is not None:  # where the cameras were, for a viewer
                    export_cameras(out, frame, renderer.last_cameras)
                n = solver.finish_frame()
                if t_first_frame is None:
                    t_first_frame = time.perf_counter() - t0
                bar.set_postfix(substeps=n)
                bar.update(1)
                done = frame + 1
                if done < s.frames and ckpt.checkpoint_due(done, every, time.perf_counter() - last_checkpoint,
                                                           CHECKPOINT_INTERVAL_S):
                    checkpoint(done)
                    last_checkpoint = time.perf_counter()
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
    ckpt.remove_checkpoint(out)
    return RunResult(out, result.to_dict(), renderer.videos if renderer else [], solver.state_dict(),
                     first if saved is not None else None)


def resolved_config(cfg: Config, render: bool | None = None) -> tuple[Config, dict]:
    """``(copy, resolved)``: a copy of ``cfg`` with its device resolved and the render switch set (``render``
    None keeps ``render.enabled``), and that copy as the dict ``config.resolved.yaml`` holds."""
    import copy

    cfg = copy.deepcopy(cfg)  # the resolved device and render switch go into our copy, not the caller's config
    cfg.sim.device = resolve_device(cfg.sim.device)
    cfg.render.enabled = cfg.render.enabled if render is None else render
    return cfg, config_to_dict(cfg)


def is_complete_run(out: Path, resolved: dict) -> bool:
    """Whether ``out`` holds a finished run (``metrics.json`` without an error) of the config ``resolved``."""
    import json

    from .checkpoint import config_differences

    try:
        metrics = json.loads((out / "metrics.json").read_text())
        previous = yaml.safe_load((out / "config.resolved.yaml").read_text())
    except (OSError, ValueError, yaml.YAMLError):
        return False
    return "error" not in metrics and isinstance(previous, dict) and not config_differences(previous, resolved)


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
