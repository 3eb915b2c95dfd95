"""H.264 (yuv420p) MP4 writing through imageio-ffmpeg, streamed and atomic.

``imageio_ffmpeg`` is imported on first use, so ``import render`` works where it is absent.
"""

from __future__ import annotations

import logging
import os
import re
import subprocess
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from gaussians.core.atomic import temporary_sibling

__all__ = ["VideoWriter", "VideoReader", "write_video", "read_video_frame_count", "probe_video", "to_uint8"]

logger = logging.getLogger(__name__)


def to_uint8(rgb) -> np.ndarray:
    """Float RGB in [0, 1] (any shape) -> uint8 in [0, 255], clipped and rounded (no gamma applied)."""
    rgb = np.asarray(rgb, dtype=np.float32)
    return (np.clip(np.nan_to_num(rgb, nan=0.0), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _pad_even(frame: np.ndarray) -> np.ndarray:
    """Replicate the last row / column so both dimensions are even (yuv420p needs it)."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


class VideoWriter:
    """Stream frames into an H.264 yuv420p MP4.

    Frames go to a temporary file next to ``path``, renamed onto ``path`` by ``close()``; on error
    (or ``abort()``) the temporary file is removed and ``path`` is left untouched. Odd frame sizes
    are padded to even by edge replication.

    Example::

        with VideoWriter("out.mp4", fps=30) as writer:
            for frame in frames:
                writer.append(frame)

    Args:
        path: Output ``.mp4`` path; its folder is created if missing.
        fps: Frames per second, > 0.
        crf: x264 constant rate factor (0 = lossless, 51 = worst).
        preset: x264 preset.
    """

    def __init__(self, path, fps: float, crf: int = 18, preset: str = "medium") -> None:
        fps = float(fps)
        if not (np.isfinite(fps) and fps > 0.0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if not (0 <= int(crf) <= 51):
            raise ValueError(f"crf must be in [0, 51], got {crf!r}")
        self.path = Path(path)
        self.fps = fps
        self.crf = int(crf)
        self.preset = str(preset)
        self.num_frames = 0
        self._shape: tuple[int, ...] | None = None
        self._gen = None
        self._closed = False
        self._tmp = temporary_sibling(self.path)

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def append(self, frame) -> None:
        """Add one frame: uint8 RGB, shape (H, W, 3) (same shape for every frame)."""
        if self._closed:
            raise ValueError(f"VideoWriter for {self.path} is closed")
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            self.abort()
            raise ValueError(f"frame must be uint8 of shape (H, W, 3), got {frame.dtype} {frame.shape}")
        if self._shape is None:
            self._shape = frame.shape
            h, w = _pad_even(frame).shape[:2]
            import imageio_ffmpeg  # noqa: PLC0415

            self._gen = imageio_ffmpeg.write_frames(
                str(self._tmp), (w, h), fps=self.fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
                quality=None, macro_block_size=1, ffmpeg_log_level="error",
                output_params=["-crf", str(self.crf), "-preset", self.preset, "-movflags", "+faststart", "-f", "mp4"],
            )
            self._gen.send(None)
        elif frame.shape != self._shape:
            self.abort()
            raise ValueError(f"frame {self.num_frames} has shape {frame.shape}, expected {self._shape} like frame 0")
        try:
            self._gen.send(np.ascontiguousarray(_pad_even(frame)))
        except BaseException:
            self.abort()
            raise
        self.num_frames += 1

    def close(self) -> None:
        """Finish the file and move it onto ``path``. Raises ``ValueError`` if no frame was appended."""
        if self._closed:
            return
        if self._gen is None:
            self.abort()
            raise ValueError(f"no frames were written to {self.path}")
        try:
            self._gen.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._closed = True
        logger.info("wrote %s (%d frames at %g fps)", self.path, self.num_frames, self.fps)

    def abort(self) -> None:
        """Stop ffmpeg and delete the temporary file; ``path`` is not touched."""
        if self._closed:
            return
        self._closed = True
        if self._gen is not None:
            try:
                self._gen.close()
            except Exception:  # ffmpeg may already have failed; the file goes anyway
                logger.debug("ffmpeg did not close cleanly while aborting %s", self.path, exc_info=True)
        self._tmp.unlink(missing_ok=True)


def concat_videos(parts, path) -> int:
    """Join MP4 files made by ``VideoWriter`` with the same size and fps into ``path``, stream-copied
    (no re-encoding: every frame of every part, in order), atomically. Returns the frame count."""
    import imageio_ffmpeg  # noqa: PLC0415

    parts = [Path(p) for p in parts]
    if not parts:
        raise ValueError(f"no videos to join into {path}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_sibling(path)
    listing = temporary_sibling(path.with_suffix(".txt"))
    try:
        listing.write_text("".join(f"file '{p.resolve().as_posix()}'\n" for p in parts))
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-y", "-f", "concat", "-safe", "0", "-i", str(listing),
               "-c", "copy", "-movflags", "+faststart", "-f", "mp4", str(tmp)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"joining {len(parts)} videos into {path} failed: {done.stderr.strip()[-500:]}")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        listing.unlink(missing_ok=True)
    return read_video_frame_count(path)


def write_video(path, frames: Iterable, fps: float, crf: int = 18) -> int:
    """Write uint8 RGB frames, each (H, W, 3), as an H.264 yuv420p MP4 at ``path``, atomically.

    Returns:
        The number of frames written.
    """
    with VideoWriter(path, fps, crf=crf) as writer:
        for frame in frames:
            writer.append(frame)
    return writer.num_frames


class VideoReader:
    """Decode a video frame by frame (one frame held at a time), through imageio-ffmpeg.

    Example::

        with VideoReader("video.mp4") as video:
            for frame in video:  # uint8 (H, W, 3)
                ...

    Attributes:
        path: The video file.
        fps: Frames per second, as the container states it.
        width, height: Frame size [px].

    Raises:
        ValueError: when ``path`` is not an existing file.
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"video {path} must be an existing file")
        import imageio_ffmpeg  # noqa: PLC0415

        self._gen = imageio_ffmpeg.read_frames(str(self.path))
        meta = next(self._gen)
        self.fps = float(meta["fps"])
        self.width, self.height = (int(v) for v in meta["size"])

    def __iter__(self) -> Iterator[np.ndarray]:
        for raw in self._gen:
            yield np.frombuffer(raw, np.uint8).reshape(self.height, self.width, 3).copy()

    def close(self) -> None:
        """Stop the decoder (also when frames are left)."""
        self._gen.close()

    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_video_frame_count(path) -> int:
    """Decode the whole video at ``path`` and count its frames."""
    import imageio_ffmpeg  # noqa: PLC0415

    gen = imageio_ffmpeg.read_frames(str(path))
    try:
        next(gen)  # metadata
        return sum(1 for _ in gen)
    finally:
        gen.close()


def probe_video(path) -> dict:
    """Codec, pixel format and size of the first video stream, from ``ffmpeg -i`` (no ffprobe needed).

    Returns:
        ``{"codec": str, "pix_fmt": str, "width": int, "height": int}``.
    """
    if not Path(path).is_file():
        raise ValueError(f"video {path} does not exist")
    import imageio_ffmpeg  # noqa: PLC0415

    result = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True
    )
    match = re.search(r"Stream #\S+.*?Video: (\w+).*?, (\w+)(?:\([^)]*\))?, (\d+)x(\d+)", result.stderr)
    if match is None:
        raise ValueError(f"no video stream found in {path}: {result.stderr.strip()[-300:]}")
    return {"codec": match[1], "pix_fmt": match[2], "width": int(match[3]), "height": int(match[4])}
