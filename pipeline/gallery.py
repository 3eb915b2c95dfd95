"""A gallery of finished runs: one contact sheet (a row per run, its key frames) and a tiled MP4 montage.

Input: run folders as ``pipeline.run.run`` writes them (``video.mp4``, ``metrics.json``). Stages:

1. ``load_runs(folders)``: checks every folder at once; the scene name is the folder's name.
2. ``key_frames(count, peak)``: which video frames go on the sheet (``auto``: evenly spaced from the first
   to the last, the interior one nearest to the frame of peak avatar deviation replaced by that frame).
3. ``contact_sheet(runs, ...)``: the sheet, each row under a label band (name, peak deviation, frames).
4. ``write_montage(runs, path, ...)``: all videos played at once in a grid, each cell labelled; a video
   that ends holds its last frame.

``make_gallery`` runs 3 and 4 into ``gallery.png`` and ``montage.mp4``; ``run_missing_configs`` first runs
the configs that have no run folder yet. Both outputs are written atomically.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["GalleryRun", "ContactSheet", "GalleryResult", "load_runs", "peak_deviation", "key_frames", "parse_frames",
           "contact_sheet", "write_montage", "make_gallery", "run_missing_configs", "LABEL_PX"]

log = logging.getLogger(__name__)

#: Height of the label band above each sheet row and montage cell [px].
LABEL_PX = 16
_BACKGROUND = (255, 255, 255)
_TEXT = (20, 20, 20)


@dataclass(frozen=True)
class GalleryRun:
    """One run folder: ``name`` (the folder's name), ``video`` (``video.mp4``), ``metrics`` (``metrics.json``,
    ``{}`` when absent) and ``frame_count`` (frames in the video)."""

    name: str
    folder: Path
    video: Path
    metrics: dict
    frame_count: int


@dataclass(frozen=True)
class ContactSheet:
    """The sheet, uint8 (H, W, 3); per row its label, the video frames shown, and each tile's box
    ``(y, x, h, w)`` [px] in the sheet."""

    image: np.ndarray
    labels: list[str]
    frames: list[list[int]]
    tiles: list[list[tuple[int, int, int, int]]]


@dataclass
class GalleryResult:
    sheet_path: Path
    montage_path: Path | None
    sheet: ContactSheet
    montage_frames: int = 0
    montage_size: tuple[int, int] = (0, 0)  # (height, width) [px], as encoded (even)
    runs: list[GalleryRun] = field(default_factory=list)


# ------------------------------------------------------------------------------------------------ inputs


def load_runs(folders: Sequence[str | os.PathLike]) -> list[GalleryRun]:
    """Check the run folders and read their metrics.

    Raises:
        ValueError: one message naming every folder that is missing, has no ``video.mp4`` (or one without
            frames) or an unreadable ``metrics.json``.
    """
    from render import read_video_frame_count

    if not folders:
        raise ValueError("no run folders given (pass RUN_DIR... or --configs)")
    runs, problems = [], []
    for f in folders:
        folder = Path(f)
        video = folder / "video.mp4"
        if not folder.is_dir():
            problems.append(f"{folder}: no such run folder")
            continue
        if not video.is_file():
            problems.append(f"{folder}: no video.mp4 (was it run with rendering on?)")
            continue
        metrics: dict = {}
        if (folder / "metrics.json").is_file():
            try:
                metrics = json.loads((folder / "metrics.json").read_text())
            except (OSError, json.JSONDecodeError) as e:
                problems.append(f"{folder / 'metrics.json'}: not readable JSON ({e})")
                continue
        count = read_video_frame_count(video)
        if count == 0:
            problems.append(f"{video}: has no frames")
            continue
        runs.append(GalleryRun(folder.resolve().name, folder, video, metrics, count))
    if problems:
        raise ValueError("; ".join(problems))
    return runs


def peak_deviation(metrics: dict, count: int) -> tuple[int, float] | None:
    """Frame and value [m] of the first avatar's largest mean distance to its pose among the video's
    ``count`` frames (``metrics["avatars"][0]["mean_m"][i]`` is video frame ``i``); None without one."""
    try:
        mean = np.asarray(metrics["avatars"][0]["mean_m"][:count], np.float64)
    except (KeyError, IndexError, TypeError, ValueError):
        return None
    mean = np.where(np.isfinite(mean), mean, -np.inf)
    if mean.size == 0 or not np.isfinite(mean.max()):
        return None
    i = int(np.argmax(mean))
    return i, float(mean[i])


def key_frames(count: int, peak: int | None = None, k: int = 5) -> list[int]:
    """``k`` sorted, distinct video frames out of ``count``: evenly spaced from the first to the last,
    the interior one nearest to ``peak`` replaced by ``peak`` (first and last always shown)."""
    if count <= k:
        return list(range(count))
    frames = [round(i * (count - 1) / (k - 1)) for i in range(k)]
    if peak is not None and 0 < peak < count - 1 and peak not in frames:
        nearest = min(range(1, k - 1), key=lambda i: abs(frames[i] - peak))
        frames[nearest] = int(peak)
        frames.sort()
    return frames


def parse_frames(text: str) -> str | list[int]:
    """``"auto"`` or comma-separated frame indices ``"i,j,k"`` (>= 0) for ``--frames``."""
    if text.strip() == "auto":
        return "auto"
    try:
        frames = [int(v) for v in text.split(",")]
    except ValueError:
        frames = []
    if not frames or min(frames) < 0:
        raise ValueError(f"--frames must be auto or comma-separated frame indices >= 0 (e.g. 0,30,60), got {text!r}")
    return frames


# ------------------------------------------------------------------------------------------------ drawing


def _fit_height(frame: np.ndarray, height: int) -> np.ndarray:
    """``frame`` resized (Lanczos, aspect kept) to ``height`` [px]; unchanged when already that tall."""
    if frame.shape[0] == height:
        return frame
    from PIL import Image

    width = max(1, round(frame.shape[1] * height / frame.shape[0]))
    return np.asarray(Image.fromarray(frame).resize((width, height), Image.Resampling.LANCZOS))


def _label_band(text: str, width: int) -> np.ndarray:
    """A white band (LABEL_PX, width, 3) with ``text`` in PIL's default font (clipped at the right)."""
    from PIL import Image, ImageDraw, ImageFont

    band = Image.new("RGB", (width, LABEL_PX), _BACKGROUND)
    ImageDraw.Draw(band).text((3, 2), text, fill=_TEXT, font=ImageFont.load_default())
    return np.asarray(band)


def _row_label(run: GalleryRun, frames: list[int]) -> str:
    peak = peak_deviation(run.metrics, run.frame_count)
    parts = [run.name]
    if peak is not None:
        parts.append(f"peak deviation {1000 * peak[1]:.1f} mm at frame {peak[0]}")
    parts.append("frames " + ",".join(str(f) for f in frames))
    return " | ".join(parts)


def contact_sheet(runs: Sequence[GalleryRun], frames: str | Sequence[int] = "auto", height: int = 160, k: int = 5,
                  gap_px: int = 4) -> ContactSheet:
    """One row per run: a label band, then its key frames resized to ``height`` [px], centred in cells as
    wide as the widest.

    Args:
        runs: From ``load_runs``.
        frames: ``"auto"`` (``key_frames`` with the run's peak deviation) or the same video frames for every run.
        height: Tile height [px], > 0.
        k: Key frames per row with ``"auto"``.
        gap_px: Gap around tiles [px].

    Returns:
        The sheet (H, W, 3) uint8 with H = gap + R (LABEL_PX + height + gap), W = gap + C (cell_w + gap).

    Raises:
        ValueError: a bad ``height`` or an explicit frame beyond a video's end (naming the run).
    """
    from render import tile_grid, video_frames

    if int(height) <= 0:
        raise ValueError(f"height must be a positive number of pixels, got {height!r}")
    shown, tiles = [], []
    for run in runs:
        if frames == "auto":
            peak = peak_deviation(run.metrics, run.frame_count)
            idx = key_frames(run.frame_count, peak[0] if peak else None, k)
        else:
            idx = [int(f) for f in frames]
            if max(idx) >= run.frame_count:
                raise ValueError(f"{run.folder}: --frames {max(idx)} is beyond its video's {run.frame_count} frames")
        shown.append(idx)
        tiles.append([_fit_height(f, int(height)) for f in video_frames(run.video, idx)])
    cell = (int(height), max(t.shape[1] for row in tiles for t in row))
    labels = [_row_label(run, idx) for run, idx in zip(runs, shown)]
    gap = int(gap_px)
    parts, boxes = [], []
    y = 0
    for row, label in zip(tiles, labels):
        block = tile_grid([row], gap, _BACKGROUND, cell)  # gap + cell + gap high
        if not parts:
            parts.append(np.full((gap, block.shape[1], 3), 255, np.uint8))
            y = gap
        parts += [_label_band(label, block.shape[1]), block[gap:]]  # the row's own top gap gives way to the label
        y += LABEL_PX
        boxes.append([(y, gap + c * (cell[1] + gap) + (cell[1] - t.shape[1]) // 2, t.shape[0], t.shape[1])
                      for c, t in enumerate(row)])
        y += block.shape[0] - gap
    widths = {p.shape[1] for p in parts}
    if len(widths) > 1:  # rows with fewer tiles (short videos) are padded to the widest
        w = max(widths)
        parts = [np.pad(p, ((0, 0), (0, w - p.shape[1]), (0, 0)), constant_values=255) for p in parts]
    return ContactSheet(np.concatenate(parts, axis=0), labels, shown, boxes)


def write_montage(runs: Sequence[GalleryRun], path: str | os.PathLike, height: int | None = 160, gap_px: int = 4,
                  fps: float | None = None, cols: int | None = None) -> tuple[int, tuple[int, int]]:
    """All runs' videos at once in a near-square grid (row-major), each cell a label band over the frame
    resized to ``height`` [px]; a video that has ended shows its last frame. Streamed: one frame per video
    held. Videos of another frame rate are resampled by time (nearest earlier frame).

    Args:
        runs: From ``load_runs``.
        path: Output ``.mp4`` (H.264, written atomically).
        height: Frame height in a cell [px]; None = the first video's own.
        gap_px: Gap between cells [px].
        fps: Output rate [1/s]; None = the first video's.
        cols: Cells per row; None = near square (``len(runs)``: one row, side by side).

    Returns:
        ``(frames written, (height, width))`` of the encoded video [px] (odd sizes padded to even).
    """
    from render import VideoReader, VideoWriter, tile_grid

    readers = [VideoReader(r.video) for r in runs]
    try:
        rate = float(fps or readers[0].fps)
        height = readers[0].height if height is None else height
        widths = [max(1, round(v.width * height / v.height)) for v in readers]
        cell = (LABEL_PX + int(height), max(widths))
        bands = [_label_band(r.name, cell[1]) for r in runs]
        cols = math.ceil(math.sqrt(len(runs))) if cols is None else max(1, int(cols))
        total = max(round(r.frame_count * rate / v.fps) for r, v in zip(runs, readers))
        streams = [iter(v) for v in readers]
        current: list[np.ndarray | None] = [None] * len(runs)
        done = [0] * len(runs)  # frames decoded per video
        with VideoWriter(path, rate) as writer:
            for n in range(total):
                cells = []
                for i, (run, v) in enumerate(zip(runs, readers)):
                    want = min(int(n * v.fps / rate + 1e-9), run.frame_count - 1)
                    while done[i] <= want:
                        frame = next(streams[i], None)
                        if frame is None:  # fewer frames than counted: hold the last
                            break
                        current[i] = _fit_height(frame, int(height))
                        done[i] += 1
                    f = current[i]
                    pad = cell[1] - f.shape[1]
                    f = np.pad(f, ((0, 0), (pad // 2, pad - pad // 2), (0, 0)), constant_values=255)
                    cells.append(np.concatenate([bands[i], f], axis=0))
                grid = [cells[r : r + cols] for r in range(0, len(cells), cols)]
                writer.append(tile_grid(grid, gap_px, _BACKGROUND, cell))
        rows, gap = math.ceil(len(runs) / cols), int(gap_px)
        h, w = rows * (cell[0] + gap) + gap, min(cols, len(runs)) * (cell[1] + gap) + gap
        return writer.num_frames, (h + h % 2, w + w % 2)
    finally:
        for v in readers:
            v.close()


# ------------------------------------------------------------------------------------------------ stages


def make_gallery(folders: Sequence[str | os.PathLike], out_dir: str | os.PathLike, frames: str | Sequence[int] = "auto",
                 height: int = 160, montage: bool = True) -> GalleryResult:
    """Write ``out_dir/gallery.png`` (``contact_sheet``) and ``out_dir/montage.mp4`` (``write_montage``)."""
    from render import write_png

    runs = load_runs(folders)
    sheet = contact_sheet(runs, frames, height)
    out = Path(out_dir)
    result = GalleryResult(write_png(out / "gallery.png", sheet.image), None, sheet, runs=runs)
    if montage:
        result.montage_path = out / "montage.mp4"
        result.montage_frames, result.montage_size = write_montage(runs, result.montage_path, height)
    return result


def run_missing_configs(configs: Sequence[str | os.PathLike], overrides: Sequence[str], run_dir: str | os.PathLike,
                        cache_dir: str | os.PathLike | None = None, progress: bool = True) -> list[Path]:
    """Run (rendering on) each config whose folder ``run_dir/<config name>`` has no ``video.mp4`` and
    ``metrics.json`` yet; an existing one is reused as it is (delete it to run again). ``progress``: each
    run's progress bar.

    Every config is loaded (with ``overrides``) before anything runs, so a typo fails at once.

    Returns:
        The run folders, in the order of ``configs``.

    Raises:
        ConfigError: every config that does not load, or two configs with the same name.
    """
    from .config import ConfigError, load_config
    from .run import run

    cfgs, problems = [], []
    for c in configs:
        try:
            cfgs.append(load_config(c, list(overrides)))
        except ConfigError as e:
            problems.append(str(e))
    names = [c.name for c in cfgs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        problems.append(f"configs must have distinct names (their run folders), got {dup} more than once")
    if problems:
        raise ConfigError("; ".join(problems))
    folders = []
    for cfg in cfgs:
        folder = Path(run_dir) / cfg.name
        if (folder / "video.mp4").is_file() and (folder / "metrics.json").is_file():
            log.info("%s: reusing %s (delete it to run again)", cfg.name, folder)
        else:
            log.info("%s: running into %s", cfg.name, folder)
            run(cfg, folder, render=True, cache_dir=cache_dir, progress=progress)
        folders.append(folder)
    return folders
