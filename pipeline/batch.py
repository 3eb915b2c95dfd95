"""Many runs: one simulation per config x grid point, here or on a Ray cluster (``pipeline.backends``).

``plan_batch(configs, grid, overrides)`` loads and validates every combination before anything runs and
names each task's folder ``runs/<config stem>-<config hash>`` (the hash of the fully loaded config, so
the same command finds its finished runs again). ``run_many(tasks, out_dir, ...)`` then:

1. skips every task whose folder already holds a complete run of its config (``metrics.json`` without an
   error), so re-running a command recomputes nothing that finished;
2. prepares each distinct scene once (``pipeline.cache.scene_cache_key``) as a task of its own and
   shares the prepared ``.npz`` with the runs that need it (Ray's object store), so a cluster prepares
   a scene once, not once per task, with or without a shared folder;
3. runs every task into ``runs/<name>.partial/`` with ``pipeline.run.run(..., resume=True)`` and renames
   the folder to ``runs/<name>/`` when the run is complete, so a task folder is either complete or
   marked partial. A task whose worker dies is run again (``BackendOptions.max_retries``) and continues
   from its last checkpoint (``sim.checkpoint_every_frames``); one that fails for a bad config or input,
   or whose simulation stops (``SimulationError``), is reported with its error and not retried;
4. keeps ``runs.csv`` / ``runs.json`` (one row per task: config, hash, overrides, status, wall time, the
   key metrics, the error) up to date as tasks finish (written atomically), with a progress bar of done /
   failed / running tasks.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import math
import os
import shutil
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ._io import csv_cell, write_atomic
from .backends import BackendOptions, TaskOutcome, make_executor
from .grid import expand_grid, override_string

__all__ = ["BatchTask", "BatchResult", "RUN_COLUMNS", "plan_batch", "run_many", "config_hash", "run_row",
           "share_scenes", "ensure_cached_scene", "quiet_worker"]

log = logging.getLogger(__name__)

#: The columns of ``runs.csv`` after ``name`` (units in the names).
RUN_COLUMNS = ["config", "config_hash", "overrides", "status", "attempts", "resumed_from_frame", "host", "wall_s",
               "eval_frame", "mean_m", "pck_2cm", "peak_mean_m", "min_iou", "object_max_speed_mps", "sim_s",
               "ms_per_substep", "substeps", "particles", "device", "error", "out_dir"]

#: The file a task writes into its folder when it starts (pid, host, attempt): who is running it.
TASK_FILE = "task.json"


@dataclass(frozen=True)
class BatchTask:
    """One run of a batch: ``config`` (a path) with ``overrides`` (``--set`` strings: the common ones, then
    the grid point's ``setting``); ``name`` is its folder under ``runs/``."""

    name: str
    config: str
    overrides: tuple[str, ...]
    setting: dict
    config_hash: str
    scene_key: str


@dataclass
class BatchResult:
    """The rows of ``runs.csv`` (``name`` then ``RUN_COLUMNS``) and the summary files written."""

    rows: list[dict]
    paths: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["status"] != "ok"]


def config_hash(cfg) -> str:
    """A 12-hex-digit hash of a loaded config (every key, defaults included)."""
    from .config import config_to_dict

    payload = json.dumps(config_to_dict(cfg), sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:12]


def plan_batch(configs: Sequence[str | os.PathLike | None], grid: dict[str, list] | None = None,
               overrides: Sequence[str] = ()) -> list[BatchTask]:
    """One task per config x point of ``grid`` (``pipeline.grid.parse_grid``: dotted keys, list indices
    included, the last key varying fastest), ``overrides`` applied before the grid's.

    Every combination is loaded and validated first: a bad key or value raises ``ConfigError`` listing
    every problem once, and nothing runs. Two combinations that load to the same config run once.
    """
    from .cache import scene_cache_key
    from .config import ConfigError, load_config

    tasks, problems, seen = [], [], set()
    for config in configs or [None]:
        path = Path(config).resolve() if config is not None else Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
        for setting in expand_grid(grid or {}):
            ovr = tuple(overrides) + tuple(override_string(k, v) for k, v in setting.items())
            try:
                cfg = load_config(path, list(ovr))
            except ConfigError as e:
                lines = str(e).splitlines()
                problems += [f"{path.name}: {ln.strip()}" for ln in (lines[1:] or lines)
                             if f"{path.name}: {ln.strip()}" not in problems]
                continue
            h = config_hash(cfg)
            if h in seen:
                log.info("%s with %s loads to a config already in the batch: run once", path.name, setting)
                continue
            seen.add(h)
            tasks.append(BatchTask(f"{path.stem}-{h}", str(path), ovr, setting, h, scene_cache_key(cfg)))
    if problems:
        raise ConfigError("batch: invalid settings:\n  " + "\n  ".join(problems))
    return tasks


# -- the tasks (module level: Ray ships them by reference) ---------------------------------------------

def quiet_worker() -> None:
    """What a CLI sets up for Warp, in a worker process (Ray's workers start bare): no banner, one
    kernel cache."""
    os.environ.setdefault("WARP_CACHE_PATH", str(Path(__file__).resolve().parents[1] / ".cache" / "warp"))
    import warp as wp

    wp.config.quiet = True


def _prepare_task(config: str, overrides: Sequence[str], cache_dir: str, ship: bool) -> bytes | None:
    """Prepare (or find in ``cache_dir``) the scene of one config; its ``.npz`` bytes to share with other
    processes when ``ship`` (None in-process: the runs read the cache file itself)."""
    from .cache import prepare_scene_cached, scene_cache_key, scene_cache_path
    from .config import load_config

    quiet_worker()
    cfg = load_config(config, list(overrides))
    prepare_scene_cached(cfg, cache_dir)
    return scene_cache_path(cache_dir, scene_cache_key(cfg)).read_bytes() if ship else None


def ensure_cached_scene(cache_dir: str | os.PathLike, key: str, data: bytes | None) -> None:
    """Write a shared scene's ``.npz`` bytes into this worker's ``cache_dir`` unless it is there (another
    node without the shared folder, or a fresh cache), atomically."""
    if data is None:
        return
    from .cache import scene_cache_path

    path = scene_cache_path(cache_dir, key)
    if path.is_file() and path.stat().st_size == len(data):
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def share_scenes(executor, cfgs_by_key: dict[str, tuple[str | None, Sequence[str]]], cache_dir: str | os.PathLike,
                 progress: bool = False) -> tuple[dict[str, Any], dict[str, str]]:
    """Prepare each distinct scene once (one task per key of ``cfgs_by_key``: key -> (config, overrides)).

    Returns ``(shared, errors)``: per key the executor's handle of the scene's ``.npz`` bytes (pass it to
    the runs, which call ``ensure_cached_scene``), and per key that failed its one-line error.
    """
    keys = list(cfgs_by_key)
    if not keys:
        return {}, {}
    from tqdm import tqdm

    bar = tqdm(total=len(keys), desc="prepare scenes", unit="scene", disable=not progress or len(keys) < 2)
    ship = executor.name != "local"  # locally the runs find the cache file: no bytes to pass around
    outcomes = executor.map(_prepare_task, [(c, list(o), str(cache_dir), ship) for c, o in cfgs_by_key.values()],
                            on_done=lambda i, o: bar.update(1))
    bar.close()
    shared, errors = {}, {}
    for key, outcome in zip(keys, outcomes):
        if outcome.ok:
            shared[key] = executor.put(outcome.value)
        else:
            errors[key] = outcome.error
    return shared, errors


def _empty_row(task: BatchTask, out_dir: Path) -> dict:
    return {"name": task.name, "config": task.config, "config_hash": task.config_hash,
            "overrides": list(task.overrides), "status": "pending", "attempts": 0, "resumed_from_frame": None, "host": None,
            "wall_s": math.nan, "eval_frame": None, "mean_m": math.nan, "pck_2cm": math.nan,
            "peak_mean_m": math.nan, "min_iou": math.nan, "object_max_speed_mps": math.nan, "sim_s": math.nan,
            "ms_per_substep": math.nan, "substeps": None, "particles": None, "device": None, "error": None,
            "out_dir": str(out_dir / "runs" / task.name)}


def run_row(metrics: dict) -> dict:
    """The key metrics of a run's ``metrics.json`` (``runs.csv``'s metric columns): the last evaluated
    frame's mean distance [m] and PCK@2cm, the largest mean distance over the run [m], the lowest
    silhouette IoU over evaluated frames and cameras, the first object's largest speed [m/s], timing."""
    last = metrics["per_frame"][-1] if metrics.get("per_frame") else {}
    avatar = metrics["avatars"][0] if metrics.get("avatars") else {}
    obj = metrics["objects"][0] if metrics.get("objects") else {}
    ious = [cam["iou"] for f in metrics.get("per_frame", []) for cam in (f.get("image") or {}).values()
            if isinstance(cam, dict) and "iou" in cam]
    t = metrics.get("timing", {})
    return {"eval_frame": last.get("frame"),
            "mean_m": last.get("mean_m", math.nan), "pck_2cm": last.get("pck_2cm", math.nan),
            "peak_mean_m": max(avatar.get("mean_m") or [math.nan]), "min_iou": min(ious) if ious else math.nan,
            "object_max_speed_mps": max(obj.get("speed_mps") or [math.nan]), "sim_s": t.get("sim_s", math.nan),
            "ms_per_substep": t.get("ms_per_substep", math.nan), "substeps": t.get("substeps"),
            "particles": metrics.get("scene", {}).get("particles"), "device": metrics.get("device")}


def _run_task(task: BatchTask, out_dir: str, cache_dir: str, scene_npz: bytes | None, render: bool) -> dict:
    """Run one task into ``runs/<name>.partial`` (resuming its checkpoint) and rename it when complete.

    A config or input error, or a stopped simulation, is returned as a failed row (not raised, so the
    backend does not retry it); the partial folder keeps what the run wrote.
    """
    from sim import SimulationError

    from .config import ConfigError, load_config
    from .run import run

    quiet_worker()
    t0 = time.perf_counter()
    runs = Path(out_dir) / "runs"
    partial, final = runs / f"{task.name}.partial", runs / task.name
    partial.mkdir(parents=True, exist_ok=True)
    info_path = partial / TASK_FILE
    try:
        attempts = int(json.loads(info_path.read_text()).get("attempts", 0)) + 1
    except (OSError, ValueError, AttributeError):
        attempts = 1
    write_atomic(info_path, json.dumps({"name": task.name, "pid": os.getpid(), "host": socket.gethostname(),
                                        "attempts": attempts, "started": time.time()}))
    # A backend runs one attempt of a task at a time and one batch holds OUT (``run_many``), so a lock left
    # here is a dead attempt's, maybe on another host (where RunLock cannot tell whether its owner is alive).
    (partial / ".lock").unlink(missing_ok=True)
    row = {"attempts": attempts, "host": socket.gethostname()}
    try:
        ensure_cached_scene(cache_dir, task.scene_key, scene_npz)
        cfg = load_config(task.config, list(task.overrides))
        result = run(cfg, partial, render=render, progress=False, cache_dir=cache_dir, resume=True)
    except ConfigError as e:
        return {**row, "status": "failed", "error": f"config: {e}".splitlines()[0],
                "wall_s": time.perf_counter() - t0, "out_dir": str(partial)}
    except SimulationError as e:
        return {**row, "status": "failed", "error": f"simulation: {e}".splitlines()[0],
                "wall_s": time.perf_counter() - t0, "out_dir": str(partial)}
    if final.exists():  # an incomplete folder of an older layout: the complete run replaces it
        shutil.rmtree(final)
    os.replace(partial, final)
    return {**row, "status": "ok", "resumed_from_frame": result.resumed_from_frame,
            "wall_s": time.perf_counter() - t0, **run_row(result.metrics), "out_dir": str(final)}


def _finished_row(task: BatchTask, out_dir: Path, render: bool) -> dict | None:
    """The row of a task whose folder already holds its complete run, else None."""
    from .config import load_config
    from .run import is_complete_run, resolved_config

    final = out_dir / "runs" / task.name
    if not (final / "metrics.json").is_file():
        return None
    _, resolved = resolved_config(load_config(task.config, list(task.overrides)), render)
    if not is_complete_run(final, resolved):
        return None
    metrics = json.loads((final / "metrics.json").read_text())
    try:
        info = json.loads((final / TASK_FILE).read_text())
    except (OSError, ValueError):
        info = {}
    return {"status": "ok", **run_row(metrics), "wall_s": metrics["timing"].get("total_s", math.nan),
            "attempts": info.get("attempts", 0), "host": info.get("host"), "out_dir": str(final), "error": None}


def run_many(tasks: Sequence[BatchTask], out_dir: str | os.PathLike, *, backend: BackendOptions | None = None,
             render: bool = True, cache_dir: str | os.PathLike | None = None, progress: bool = True) -> BatchResult:
    """Run ``tasks`` (``plan_batch``) on ``backend`` (default: local) into ``out_dir`` (see the module docstring).

    ``cache_dir``: the prepared-scene cache (default ``out_dir/.scene_cache``); ``render``: write each run's
    videos. Returns the rows of ``runs.csv``; a failed task is a row with its error, not an exception.
    One batch at a time per ``out_dir`` (``OUT/.lock``): a second gets a ``ConfigError`` naming the first's pid.
    """
    from .checkpoint import RunLock

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with RunLock(out):  # so a run folder's lock left behind is always a dead attempt's (``_run_task``)
        return _run_many(tasks, out, backend, render, cache_dir, progress)


def _run_many(tasks, out: Path, backend, render: bool, cache_dir, progress: bool) -> BatchResult:
    from tqdm import tqdm

    cache = Path(cache_dir) if cache_dir is not None else out / ".scene_cache"
    rows = [_empty_row(t, out) for t in tasks]
    todo = []
    for i, task in enumerate(tasks):
        finished = _finished_row(task, out, render)
        if finished is None:
            todo.append(i)
        else:
            rows[i].update(finished, status="ok")
            rows[i]["reused"] = True
    paths = _write_runs(rows, out)
    if todo:
        log.info("%d of %d runs to do (%d finished earlier)", len(todo), len(tasks), len(tasks) - len(todo))
    else:
        log.info("all %d runs finished earlier: nothing to do", len(tasks))
        return BatchResult(rows, paths)
    executor = make_executor(backend or BackendOptions())
    try:
        by_key = {}
        for i in todo:
            by_key.setdefault(tasks[i].scene_key, (tasks[i].config, tasks[i].overrides))
        shared, errors = share_scenes(executor, by_key, cache, progress)
        runnable = []
        for i in todo:
            if tasks[i].scene_key in errors:
                rows[i].update(status="failed", error=f"preparing the scene: {errors[tasks[i].scene_key]}")
            else:
                runnable.append(i)
        counts = {"done": 0, "failed": len(todo) - len(runnable), "submitted": 0, "ended": 0}
        bar = tqdm(total=len(todo), initial=counts["failed"], desc=f"runs ({executor.name})", unit="run",
                   disable=not progress)

        def show() -> None:
            # Ray does not say which submitted task has started: at most as many as the cluster has slots
            running = min(counts["submitted"] - counts["ended"], executor.slots)
            bar.set_postfix(done=counts["done"], failed=counts["failed"], running=running)

        def started(j: int) -> None:
            counts["submitted"] += 1
            rows[runnable[j]]["status"] = "running" if executor.name == "local" else "submitted"
            show()

        def finished(j: int, outcome: TaskOutcome) -> None:
            i = runnable[j]
            if outcome.ok:
                rows[i].update(outcome.value)
            else:
                rows[i].update(status="failed", error=outcome.error, wall_s=outcome.wall_s)
            counts["done" if rows[i]["status"] == "ok" else "failed"] += 1
            counts["ended"] += 1
            if rows[i]["status"] != "ok":
                log.warning("run %s failed: %s", tasks[i].name, rows[i]["error"])
            _write_runs(rows, out)
            bar.update(1)
            show()

        executor.map(_run_task, [(tasks[i], str(out), str(cache), shared.get(tasks[i].scene_key), render)
                                 for i in runnable], on_done=finished, on_start=started)
        bar.close()
    finally:
        executor.close()
    return BatchResult(rows, _write_runs(rows, out))


def _write_runs(rows: list[dict], out: Path) -> list[Path]:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["name"] + RUN_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: csv_cell(row.get(k)) for k in ["name"] + RUN_COLUMNS})
    paths = [out / "runs.csv", out / "runs.json"]
    write_atomic(paths[0], buf.getvalue())
    write_atomic(paths[1], json.dumps({"runs": rows}, indent=2, default=str, allow_nan=True))
    return paths
