"""Tracking evaluation (the paper's Tables 1 and 2): the same scene once per method.

Table 1, per method and evaluated frame: mean distance (the paper's "MSE"), RMSE, PCK@1/2/3 cm of
the avatar's surface Gaussians against the LBS of their canonical positions under the target pose,
and the image-space silhouette IoU and PSNR of the avatar against its target (``pipeline.image_fidelity``).
Table 2, per method and frame: root rotation error [deg], root translation error [m], mean relative
(parent-local) rotation error [deg] and translation error [m] over the non-root joints, and the mean
bone-particle distance error [m] ``|T_rec a - T_target a|`` over bone particles ``a``, all between
the Kabsch-recovered bone transforms and the target pose at the start of the frame.

NumPy + Warp only: runs from a prepared scene ``.npz`` (e.g. on the GPU machine).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import time
from pathlib import Path

import numpy as np

from ._io import write_atomic
from .checkpoint import frame_loop, raise_if_stop_requested
from .metrics import tracking_metrics

log = logging.getLogger(__name__)

__all__ = ["skeleton_errors", "evaluate_methods", "evaluate_methods_on", "EvaluationFailed", "write_tables",
           "write_comparison_video"]

TABLE1_KEYS = ["mean_m", "rmse_m", "pck_1cm", "pck_2cm", "pck_3cm"]
#: Table 1's image-space columns (``pipeline.image_fidelity``), when ``image_size`` > 0.
IMAGE_KEYS = ["iou", "psnr_db"]
TABLE2_KEYS = ["root_rot_deg", "root_trl_m", "rel_rot_deg", "rel_trl_m", "bone_dist_m"]


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angle [deg] of ``Ra^T Rb`` for stacks of 3x3 matrices, computed stably."""
    M = np.einsum("...ji,...jk->...ik", Ra, Rb)
    s = 0.5 * np.linalg.norm(np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                                       M[..., 1, 0] - M[..., 0, 1]], -1), axis=-1)
    c = 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1.0)
    return np.degrees(np.arctan2(s, c))


def skeleton_errors(recovered: np.ndarray, target: np.ndarray, parents: np.ndarray,
                    bone_canonical: np.ndarray, bone_joints: np.ndarray) -> dict[str, float]:
    """Table-2 errors between recovered and target joint transforms (both (J, 4, 4), skinning form).

    Global joint frames are ``S @ rest``; for the rotation and translation errors we compare the
    skinning transforms themselves (the rest frame cancels in ``R_pred^T R_gt`` and in the relative
    transforms ``S_parent^-1 S_joint``).
    """
    rec = np.asarray(recovered, np.float64)
    tgt = np.asarray(target, np.float64)
    roots = np.flatnonzero(parents < 0)
    out = {"root_rot_deg": float(_angle_deg(rec[roots, :3, :3], tgt[roots, :3, :3]).mean()),
           "root_trl_m": float(np.linalg.norm(rec[roots, :3, 3] - tgt[roots, :3, 3], axis=1).mean())}
    child = np.flatnonzero(parents >= 0)
    if len(child):
        rel_rec = np.linalg.inv(rec[parents[child]]) @ rec[child]
        rel_tgt = np.linalg.inv(tgt[parents[child]]) @ tgt[child]
        out["rel_rot_deg"] = float(_angle_deg(rel_rec[:, :3, :3], rel_tgt[:, :3, :3]).mean())
        out["rel_trl_m"] = float(np.linalg.norm(rel_rec[:, :3, 3] - rel_tgt[:, :3, 3], axis=1).mean())
    else:
        out["rel_rot_deg"] = out["rel_trl_m"] = 0.0
    if len(bone_joints):
        a = np.concatenate([bone_canonical, np.ones((len(bone_canonical), 1))], 1)
        d = np.einsum("nij,nj->ni", rec[bone_joints] - tgt[bone_joints], a)[:, :3]
        out["bone_dist_m"] = float(np.linalg.norm(d, axis=1).mean())
    else:
        out["bone_dist_m"] = float("nan")
    return out


#: Wall time [s] between the evaluation's checkpoints (``evaluate_methods(checkpoint=...)``).
EVAL_CHECKPOINT_INTERVAL_S = 60.0


def evaluate_methods(scene, methods: list[str], frames: list[int], device: str = "cpu", progress: bool = True,
                     solver_options: dict | None = None, image_size: int = 256, checkpoint: Path | None = None,
                     checkpoint_every_frames: int | None = None, video_dir: Path | None = None, video_size: int = 256,
                     ghost: bool = False) -> dict:
    """Run ``scene`` once per method; Table 1 and 2 rows at each of ``frames`` (state at that frame's start).

    Args:
        scene: A ``pipeline.scene.Scene`` with one driven avatar (the first is evaluated).
        methods: e.g. ``["basic", "decoupled"]``.
        frames: Evaluated frames, each in [0, scene.frames - 1] (Table 2 needs a frame to begin).
        device: Warp device.
        solver_options: Extra ``SolverOptions`` fields (e.g. ``pose_recovery_alpha``).
        image_size: Side [px] of the square images of the image-space columns (``iou``, ``psnr_db``:
            the avatar from its simulated vs its target Gaussians, ``pipeline.image_fidelity``, seen by the
            automatic camera that frames the whole motion); 0 leaves them out.
        checkpoint: A file the evaluation keeps its progress in (the methods done, the current one's
            solver state and rows; written atomically every ``checkpoint_every_frames`` frames, None:
            about every 60 s) and continues from when it exists and was made with the same methods,
            frames and options (else ``pipeline.config.ConfigError``); removed at the end. None: no checkpoints. On the
            CPU a resumed evaluation's rows are bit-identical to an uninterrupted one's.
        video_dir: Where each method's panel video goes, ``video_dir/<method>.mp4``: the avatar alone, every
            frame from 0 to the last evaluated one, seen by the automatic camera (``video_size`` [px] square);
            ``ghost`` lays its LBS target over it as a translucent tint (``image_fidelity.ghost_overlay``).
            ``write_comparison_video`` puts the panels side by side. A method interrupted mid-way restarts
            from frame 0 on resume when a video is asked for (its panel is one continuous encoding).

    Returns:
        ``{"methods": {method: {"table1": [...], "table2": [...], "sim_s": float, "substeps": int}}}``.
    """
    from render import auto_camera
    from sim import MPMSolver, SolverOptions

    from .checkpoint import checkpoint_due
    from .deform import GaussianDeformer
    from .image_fidelity import ImageFidelity

    camera = auto_camera(scene.camera_points, width=image_size, height=image_size) if image_size else None
    video_camera = auto_camera(scene.camera_points, width=video_size, height=video_size) if video_dir else None
    frames = sorted(set(int(f) for f in frames))
    if not frames or frames[0] < 0 or frames[-1] >= scene.frames:
        raise ValueError(f"frames must lie in [0, {scene.frames - 1}] (the scene's frames minus one), got {frames}")
    avatar = scene.avatars[0]
    rig = scene.rigs[avatar.rig]
    n = avatar.num_surface
    bone_canonical = rig.canonical[rig.bone_particles]
    results = {}
    progress_key = {"methods": list(methods), "frames": frames, "options": repr(sorted((solver_options or {}).items())),
                    "particles": len(scene.particles), "image_size": image_size}
    saved = _load_eval_checkpoint(checkpoint, progress_key) if checkpoint is not None else None
    if saved is not None:
        results = saved["results"]
    last_save = time.perf_counter()
    for method in methods:
        if method in results:  # done before the checkpoint
            continue
        # Tables 1 and 2 measure how the simulation tracks the pose: every frame simulated (skip_idle off).
        options = SolverOptions(method=method, frame_dt=scene.frame_dt, **{**(solver_options or {}), "skip_idle": False})
        solver = MPMSolver(scene.particles, scene.grid, options, scene.rigs, device=device)
        images = camera is not None or video_camera is not None
        deformer = GaussianDeformer(scene, solver) if images else None
        fidelity = ImageFidelity(scene, 0, device=device) if images else None
        table1, table2 = [], []
        t0 = time.perf_counter()
        first = 0
        if saved is not None and saved.get("method") == method and video_dir is not None:
            log.info("evaluation of %s restarts at frame 0: its video panel is one continuous encoding", method)
        elif saved is not None and saved.get("method") == method:
            solver.load_state_dict(saved["solver"])
            table1, table2, first = saved["table1"], saved["table2"], saved["next_frame"]
            t0 -= saved["sim_s"]
        iterator = range(first, frames[-1] + 1)
        if progress:
            try:
                from tqdm import tqdm
            except ImportError:  # e.g. on a bare GPU machine: run without a bar
                tqdm = None
            if tqdm is not None:
                iterator = tqdm(iterator, desc=f"evaluate {method}", unit="frame", mininterval=5.0)
        panel = _panel_writer(video_dir, method, scene.frame_dt)
        with frame_loop(), panel:  # a stop signal is honoured at the next frame boundary
            for f in iterator:
                raise_if_stop_requested()
                solver.begin_frame()
                x_all = solver.positions() if video_camera is not None or f in frames else None
                deformed = None
                if video_camera is not None:
                    deformed = deformer(x_all)
                    panel.append(_panel_frame(fidelity, f, deformed, video_camera, ghost))
                if f in frames:
                    x = x_all[rig.driven_particles[:n]]
                    row = {"frame": f, **tracking_metrics(x, scene.target_positions(0, f))}
                    if camera is not None:
                        deformed = deformed if deformed is not None else deformer(x_all)
                        row.update(fidelity.measure(f, deformed, [("auto", camera)])["auto"])
                    table1.append(row)
                    current = solver.bone_transforms(avatar.rig)
                    table2.append({"frame": f, **skeleton_errors(current, rig.targets[f], rig.parents, bone_canonical,
                                                                  rig.bone_joints)})
                if f < frames[-1]:
                    solver.finish_frame()
                    if checkpoint is not None and checkpoint_due(f + 1, checkpoint_every_frames,
                                                                 time.perf_counter() - last_save, EVAL_CHECKPOINT_INTERVAL_S):
                        _save_eval_checkpoint(checkpoint, {
                            "key": progress_key, "results": results, "method": method, "next_frame": f + 1,
                            "solver": solver.state_dict(), "table1": table1, "table2": table2,
                            "sim_s": time.perf_counter() - t0})
                        last_save = time.perf_counter()
        results[method] = {"table1": table1, "table2": table2, "sim_s": time.perf_counter() - t0,
                           "substeps": solver.timing.substeps, "device": str(solver.device)}
        if checkpoint is not None:
            _save_eval_checkpoint(checkpoint, {"key": progress_key, "results": results})
    if checkpoint is not None:
        Path(checkpoint).unlink(missing_ok=True)
    return {"frames": frames, "methods": results}


class EvaluationFailed(RuntimeError):
    """A method's evaluation task failed on its backend (it raised, or its worker died after its retries)."""


def _evaluate_task(scene, method: str, frames: list[int], device: str, solver_options: dict | None, image_size: int,
                   checkpoint: str | None, video: dict | None) -> dict:
    """One method's evaluation (``evaluate_methods`` with one method) on a backend's worker."""
    from .batch import quiet_worker
    from .dry_run import resolve_device

    quiet_worker()
    return evaluate_methods(scene, [method], frames, device=resolve_device(device), progress=False,
                            solver_options=solver_options, image_size=image_size,
                            checkpoint=None if checkpoint is None else Path(checkpoint),
                            **(video or {}))["methods"][method]


def evaluate_methods_on(backend, scene, methods: list[str], frames: list[int], device: str = "auto",
                        solver_options: dict | None = None, image_size: int = 256,
                        checkpoint_dir: Path | None = None, progress: bool = True, video_dir: Path | None = None,
                        video_size: int = 256, ghost: bool = False) -> dict:
    """``evaluate_methods`` with one task per method on ``backend`` (``pipeline.backends.BackendOptions``):
    the scene travels once (Ray's object store), each method keeps its own checkpoint
    ``checkpoint_dir/evaluate-<method>.pkl``, so a method whose worker died continues where it stopped.

    Rows equal ``evaluate_methods``' (each method's simulation is independent); ``sim_s`` is each task's
    own time, measured while other methods ran beside it. ``device`` is resolved on the worker (``auto``:
    CUDA where the worker has it). Raises ``EvaluationFailed`` naming the methods that failed.
    """
    from tqdm import tqdm

    from .backends import make_executor

    frames = sorted(set(int(f) for f in frames))
    if not frames or frames[0] < 0 or frames[-1] >= scene.frames:
        raise ValueError(f"frames must lie in [0, {scene.frames - 1}] (the scene's frames minus one), got {frames}")
    executor = make_executor(backend)
    bar = tqdm(total=len(methods), desc=f"evaluate ({executor.name})", unit="method", disable=not progress)
    try:
        shared = executor.put(scene)
        video = None if video_dir is None else {"video_dir": Path(video_dir), "video_size": video_size, "ghost": ghost}
        calls = [(shared, m, frames, device, solver_options, image_size,
                  None if checkpoint_dir is None else str(Path(checkpoint_dir) / f"evaluate-{m}.pkl"), video)
                 for m in methods]
        outcomes = executor.map(_evaluate_task, calls, on_done=lambda i, o: bar.update(1))
    finally:
        bar.close()
        executor.close()
    failed = [f"{m}: {o.error}" for m, o in zip(methods, outcomes) if not o.ok]
    if failed:
        raise EvaluationFailed("evaluation failed for " + "; ".join(failed))
    return {"frames": frames, "methods": {m: o.value for m, o in zip(methods, outcomes)}}


class _NoPanel:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def append(self, frame) -> None:
        pass


def _panel_writer(video_dir: Path | None, method: str, frame_dt: float):
    """A video writer of ``video_dir/<method>.mp4`` (written atomically when the method ends), or a no-op."""
    if video_dir is None:
        return _NoPanel()
    from render import VideoWriter

    Path(video_dir).mkdir(parents=True, exist_ok=True)
    return VideoWriter(Path(video_dir) / f"{method}.mp4", 1.0 / frame_dt)


def _panel_frame(fidelity, frame: int, deformed, camera, ghost: bool) -> np.ndarray:
    """One panel frame, uint8 (H, W, 3): the avatar from its simulated Gaussians, its LBS target as a ghost."""
    from render import to_uint8

    from .image_fidelity import ghost_overlay

    rgb, _, _, target_alpha = fidelity.render_pair(frame, deformed, camera, target=ghost)
    return to_uint8(ghost_overlay(rgb, target_alpha) if ghost else rgb)


def write_comparison_video(video_dir: Path, methods: list[str], path: Path, labels: dict[str, str] | None = None,
                           gap_px: int = 4) -> tuple[int, tuple[int, int]]:
    """The methods' panels (``video_dir/<method>.mp4``) side by side in one MP4 at ``path``, each under a label
    band with its name (``labels`` may add to it, e.g. the last frame's mean distance); ``pipeline.gallery``'s
    montage in one row. Returns ``(frames, (height, width))``."""
    from .gallery import GalleryRun, write_montage

    runs = []
    for m in methods:
        video = Path(video_dir) / f"{m}.mp4"
        from render import read_video_frame_count

        runs.append(GalleryRun(name=(labels or {}).get(m, m), folder=Path(video_dir), video=video, metrics={},
                               frame_count=read_video_frame_count(video)))
    return write_montage(runs, path, height=None, gap_px=gap_px, cols=len(runs))


def _save_eval_checkpoint(path: Path, data: dict) -> None:
    from .checkpoint import write_pickle

    write_pickle(path, data)


def _load_eval_checkpoint(path: Path, key: dict) -> dict | None:
    from .checkpoint import read_pickle
    from .config import ConfigError

    data = read_pickle(path, "evaluation checkpoint")
    if data is None:
        return None
    if not isinstance(data, dict) or data.get("key") != key:
        raise ConfigError(f"{path}: an evaluation checkpoint of other methods, frames or options; remove it, or "
                          "evaluate into another --out")
    return data


def _markdown(result: dict, table: str, keys: list[str], title: str) -> str:
    frames = result["frames"]
    lines = [f"# {title}", "", "| method | metric | " + " | ".join(str(f) for f in frames) + " |",
             "|---|---|" + "---|" * len(frames)]
    for method, r in result["methods"].items():
        rows = {row["frame"]: row for row in r[table]}
        for k in keys:
            lines.append(f"| {method} | {k} | " + " | ".join(f"{rows[f][k]:.4f}" for f in frames) + " |")
    return "\n".join(lines) + "\n"


def _csv(result: dict, table: str, keys: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["method", "frame"] + keys)
    for method, r in result["methods"].items():
        for row in r[table]:
            w.writerow([method, row["frame"]] + [f"{row[k]:.6g}" for k in keys])
    return buf.getvalue()


def write_tables(result: dict, out_dir: str | Path) -> list[Path]:
    """Write ``table1.{md,csv,json}`` and ``table2.{md,csv,json}`` into ``out_dir``, and ``table1.png``
    (``pipeline.plots.plot_table1``) when matplotlib is there (the ``plots`` extra; else logged)."""
    from .plots import matplotlib_missing, plot_table1

    out = Path(out_dir)
    paths = []
    image = all(k in row for r in result["methods"].values() for row in r["table1"] for k in IMAGE_KEYS)
    table1_keys = TABLE1_KEYS + (IMAGE_KEYS if image else [])
    for name, keys, title in [("table1", table1_keys, "Tracking accuracy (surface Gaussians vs LBS target)"),
                              ("table2", TABLE2_KEYS, "Skeleton tracking (Kabsch-recovered bones vs target pose)")]:
        write_atomic(out / f"{name}.md", _markdown(result, name, keys, title))
        write_atomic(out / f"{name}.csv", _csv(result, name, keys))
        payload = {"frames": result["frames"], "methods": {m: {"rows": r[name], "sim_s": r["sim_s"],
                                                                 "substeps": r["substeps"], "device": r["device"]}
                                                             for m, r in result["methods"].items()}}
        write_atomic(out / f"{name}.json", json.dumps(payload, indent=2))
        paths += [out / f"{name}.md", out / f"{name}.csv", out / f"{name}.json"]
    missing = matplotlib_missing("table1.png")
    if missing:
        log.info(missing)
    else:
        paths.append(plot_table1(result, out / "table1.png"))
    return paths
