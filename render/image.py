"""Atomic PNG writing and a contact-sheet gallery of videos (first / middle / last frames).

``imageio`` (with its Pillow plugin) and ``imageio_ffmpeg`` are imported on first use.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from gaussians.core.atomic import atomic_path

from .video import VideoReader, read_video_frame_count, to_uint8

__all__ = ["write_png", "gallery", "tile_grid", "video_frames", "video_key_frames"]

logger = logging.getLogger(__name__)


def _as_rgb_uint8(name: str, image) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name} must have shape (H, W, 3) or (H, W, 4), got {a.shape}")
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating):
            raise ValueError(f"{name} must be uint8 or float in [0, 1], got dtype {a.dtype}")
        a = to_uint8(a)
    return np.ascontiguousarray(a)


def write_png(path, image) -> Path:
    """Write ``image`` as a PNG at ``path`` atomically (temporary file + ``os.replace``).

    Args:
        path: Output file; its folder is created if missing.
        image: RGB(A), shape (H, W, 3) or (H, W, 4): uint8, or float in [0, 1] (clipped, rounded).

    Returns:
        The path written.
    """
    import imageio.v3 as iio  # noqa: PLC0415

    image = _as_rgb_uint8("image", image)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        iio.imwrite(tmp, image, extension=".png")
    logger.info("wrote %s (%dx%d)", path, image.shape[1], image.shape[0])
    return path


def _key_indices(count: int) -> list[int]:
    return [0, (count - 1) // 2, count - 1]


def video_frames(path, indices: Sequence[int]) -> list[np.ndarray]:
    """Frames ``indices`` (0-based, any order, repeats allowed) of the video at ``path``: uint8 arrays (H, W, 3).

    Decodes up to the largest index, holding only the frames asked for.

    Raises:
        ValueError: when ``path`` is missing or an index is outside ``[0, frame count)``.
    """
    wanted = sorted({int(i) for i in indices})
    picked: dict[int, np.ndarray] = {}
    count = 0  # frames decoded (the whole video when an index is out of range)
    with VideoReader(path) as video:
        for frame in video:
            if not wanted:
                break
            if count in wanted:
                picked[count] = frame
            count += 1
            if count > wanted[-1]:
                break
    missing = [i for i in wanted if i not in picked]
    if missing:
        raise ValueError(f"video {path} has {count} frames; frames {missing} must be in [0, {count})")
    return [picked[int(i)] for i in indices]


def video_key_frames(path) -> list[np.ndarray]:
    """First, middle and last frame of the video at ``path``: three uint8 arrays (H, W, 3).

    Decodes the video twice (count, then pick), holding only the three frames.
    """
    if not Path(path).is_file():
        raise ValueError(f"video {path} must be an existing file")
    count = read_video_frame_count(path)
    if count == 0:
        raise ValueError(f"video {path} must have at least one frame, got 0")
    return video_frames(path, _key_indices(count))


def _key_frames_of(name: str, item) -> list[np.ndarray]:
    if isinstance(item, (str, os.PathLike)):
        return video_key_frames(item)
    frames = item if isinstance(item, np.ndarray) and item.ndim == 4 else list(item)
    if len(frames) == 0:
        raise ValueError(f"{name} must hold at least one frame, got 0")
    return [_as_rgb_uint8(f"{name} frame {i}", frames[i])[..., :3] for i in _key_indices(len(frames))]


def gallery(videos_or_frames, out_png, gap_px: int = 4, pad_color=(255, 255, 255), cell_width: int | None = None) -> Path:
    """Tile the first, middle and last frame of every camera into one PNG: one row per camera.

    Args:
        videos_or_frames: A sequence (or a mapping name -> item, rows in its order) whose items are
            each an MP4 path, or frames: an array (T, H, W, 3) or a sequence of (H, W, 3) images,
            uint8 or float in [0, 1].
        out_png: Output PNG, written atomically.
        gap_px: Gap between cells [px], >= 0.
        pad_color: uint8 RGB of gaps and of padding around cells smaller than the largest.
        cell_width: If given, every frame is resized to this width [px] (aspect kept) first.

    Returns:
        The path written.
    """
    items = list(videos_or_frames.items()) if isinstance(videos_or_frames, Mapping) else None
    if items is None:
        if isinstance(videos_or_frames, (str, os.PathLike)) or not isinstance(videos_or_frames, Sequence):
            raise ValueError(f"videos_or_frames must be a sequence or mapping of videos / frame lists, got "
                             f"{type(videos_or_frames).__name__}")
        items = [(f"videos_or_frames[{i}]", v) for i, v in enumerate(videos_or_frames)]
    if not items:
        raise ValueError("videos_or_frames must hold at least one camera, got none")
    if int(gap_px) < 0:
        raise ValueError(f"gap_px must be >= 0, got {gap_px!r}")
    if cell_width is not None and int(cell_width) <= 0:
        raise ValueError(f"cell_width must be a positive number of pixels, got {cell_width!r}")
    rows = [_key_frames_of(str(name), item) for name, item in items]
    if cell_width is not None:
        from PIL import Image  # noqa: PLC0415

        def resize(f: np.ndarray) -> np.ndarray:
            h = max(1, round(f.shape[0] * int(cell_width) / f.shape[1]))
            return np.asarray(Image.fromarray(f).resize((int(cell_width), h), Image.Resampling.LANCZOS))

        rows = [[resize(f) for f in row] for row in rows]
    return write_png(out_png, tile_grid(rows, gap_px, pad_color))


def tile_grid(rows: Sequence[Sequence[np.ndarray]], gap_px: int = 4, pad_color=(255, 255, 255),
              cell_size: tuple[int, int] | None = None) -> np.ndarray:
    """Tile images into one: ``rows[r][c]`` in cell (r, c), centred, with ``gap_px`` around every cell.

    Args:
        rows: Rows of uint8 RGB images, each (h, w, 3); rows may be of different lengths.
        gap_px: Gap between cells and around the border [px], >= 0.
        pad_color: uint8 RGB of the gaps and of the padding of images smaller than their cell.
        cell_size: ``(cell_h, cell_w)`` [px]; None = the largest image's height and width.

    Returns:
        uint8 (R (cell_h + gap) + gap, C (cell_w + gap) + gap, 3), C = the longest row's length.
    """
    gap = int(gap_px)
    if cell_size is None:
        cell_h = max(f.shape[0] for row in rows for f in row)
        cell_w = max(f.shape[1] for row in rows for f in row)
    else:
        cell_h, cell_w = (int(v) for v in cell_size)
    cols = max(len(row) for row in rows)
    sheet = np.empty((len(rows) * (cell_h + gap) + gap, cols * (cell_w + gap) + gap, 3), np.uint8)
    sheet[:] = np.asarray(pad_color, np.uint8)
    for r, row in enumerate(rows):
        for c, f in enumerate(row):
            if f.shape[0] > cell_h or f.shape[1] > cell_w:
                raise ValueError(f"image ({r}, {c}) of shape {f.shape} must fit the cell {cell_h}x{cell_w}")
            y = gap + r * (cell_h + gap) + (cell_h - f.shape[0]) // 2
            x = gap + c * (cell_w + gap) + (cell_w - f.shape[1]) // 2
            sheet[y : y + f.shape[0], x : x + f.shape[1]] = f
    return sheet
