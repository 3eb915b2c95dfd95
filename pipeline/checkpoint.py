"""Runs that survive: checkpoints, ``--resume`` and one run per output folder.

A run (``pipeline.run.run``) with checkpoints on (``sim.checkpoint_every_frames``) keeps in
``OUT/.checkpoint/``:

* ``checkpoint.pkl``: at the last checkpointed frame boundary, the solver's state
  (``MPMSolver.state_dict``), the recorder's tracks so far (``pipeline.recorder.RunRecorder``), the
  cameras' state (a follow camera's smoothing), the finished video segments and the run's wall times,
  with the resolved config it belongs to. Written to a temporary file, fsynced, renamed: a kill at
  any moment leaves the previous checkpoint or the new one, never half of one.
* ``<camera>.<k>.mp4``: the video in segments, one finished at every checkpoint; the run's videos are
  the segments joined without re-encoding (``render.concat_videos``) when it ends.

``run(..., resume=True)`` continues from ``checkpoint.pkl`` when its config equals the run's; on the
CPU the resumed run's ``metrics.json`` (but its wall times) and final particle state are bit-identical
to an uninterrupted run's. The folder is removed when the run has written its outputs.

``RunLock`` keeps a second run out of a folder one is writing into (``OUT/.lock`` holds the owner's
pid; a lock whose process is gone is taken over).

``stop_on_signals()`` turns Ctrl-C and SIGTERM into a stop request. Inside a frame loop (``frame_loop()``)
the handler only records it and the loop stops at its next frame boundary (``raise_if_stop_requested``):
Python runs a signal handler wherever the main thread is, and a ``KeyboardInterrupt`` raised inside a
callback whose exceptions are ignored (logging's at-fork hook, run each time ffmpeg starts for a video
segment; a finaliser) would be lost, printed as "Exception ignored". Outside one (preparing the scene)
it raises at once.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import pickle
import shutil
import signal
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from gaussians.core.atomic import atomic_open

from .config import ConfigError

__all__ = ["CHECKPOINT_DIR", "RunCheckpoint", "RunLock", "save_checkpoint", "load_checkpoint", "remove_checkpoint",
           "config_differences", "write_pickle", "read_pickle", "checkpoint_due"]

log = logging.getLogger(__name__)

CHECKPOINT_DIR = ".checkpoint"
_FILE = "checkpoint.pkl"
_FORMAT = 1


@dataclass
class RunCheckpoint:
    """One checkpoint of a run, at a frame boundary.

    Attributes:
        frames_done: Frames simulated (the frame the run continues with).
        config: The run's resolved config (``pipeline.config.config_to_dict``).
        solver: ``MPMSolver.state_dict()``.
        recorder: The pickled ``RunRecorder`` (scene and solver by reference, see ``_Pickler``).
        cameras: The pickled camera paths of the renderer (None without rendering).
        segments: Per camera, the finished video segments' file names in ``CHECKPOINT_DIR``.
        elapsed_s: Wall time of the run so far [s] (scene, first frame, render).
    """

    frames_done: int
    config: dict
    solver: dict
    recorder: bytes
    cameras: bytes | None
    segments: list
    elapsed_s: dict


class _Pickler(pickle.Pickler):
    """Pickles the recorder's tracks; the scene and the solver it refers to are named, not copied."""

    def __init__(self, file, shared: dict) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._ids = {id(obj): name for name, obj in shared.items()}

    def persistent_id(self, obj):
        return self._ids.get(id(obj))


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, shared: dict) -> None:
        super().__init__(file)
        self._shared = shared

    def persistent_load(self, pid):
        return self._shared[pid]


def dumps_shared(obj, shared: dict) -> bytes:
    """``obj`` pickled with the objects of ``shared`` (name -> object) left as references."""
    buf = io.BytesIO()
    _Pickler(buf, shared).dump(obj)
    return buf.getvalue()


def loads_shared(data: bytes, shared: dict):
    """``dumps_shared``'s object, its references resolved to ``shared``'s objects of the same names."""
    return _Unpickler(io.BytesIO(data), shared).load()


#: Fault injection for the kill tests: seconds to wait between writing a checkpoint and renaming it
#: onto its name, so a test can kill the run mid-write (``tests/pipeline/test_checkpoint_resume.py``).
_PAUSE_ENV = "PIAVATAR_TEST_CHECKPOINT_PAUSE_S"


def write_pickle(path: Path, obj) -> Path:
    """``obj`` pickled into ``path`` atomically (temporary file, fsync, rename); folders made as needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
        pause = float(os.environ.get(_PAUSE_ENV, "0") or 0)
        if pause > 0:
            f.flush()
            time.sleep(pause)
    return path


def read_pickle(path: Path, what: str):
    """``write_pickle``'s object (None when ``path`` does not exist); ``ConfigError`` naming the file
    and ``what`` it should hold when it cannot be read."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same message
        raise ConfigError(f"{path}: unreadable {what} ({e}); remove it to start again") from None


def checkpoint_due(frames_done: int, every: int | None, since_s: float, interval_s: float) -> bool:
    """Whether a checkpoint is due after ``frames_done`` frames: every ``every`` frames, or with ``every``
    None once ``interval_s`` [s] of wall time have passed since the last one (``since_s``); never for 0."""
    if every == 0:
        return False
    return frames_done % every == 0 if every else since_s >= interval_s


def save_checkpoint(out: Path, checkpoint: RunCheckpoint) -> Path:
    """Write ``OUT/.checkpoint/checkpoint.pkl`` atomically (temporary file, fsync, rename)."""
    return write_pickle(Path(out) / CHECKPOINT_DIR / _FILE, {"format": _FORMAT, **checkpoint.__dict__})


def load_checkpoint(out: Path) -> RunCheckpoint | None:
    """The checkpoint in ``OUT/.checkpoint/`` (None when there is none). Raises ``ConfigError`` for one
    this version cannot read."""
    path = Path(out) / CHECKPOINT_DIR / _FILE
    data = read_pickle(path, "checkpoint")
    if data is None:
        return None
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise ConfigError(f"{path}: checkpoint format must be {_FORMAT}; remove {path.parent} to start the run again")
    data.pop("format")
    return RunCheckpoint(**data)


def remove_checkpoint(out: Path) -> None:
    shutil.rmtree(Path(out) / CHECKPOINT_DIR, ignore_errors=True)


def config_differences(saved: dict, current: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two resolved configs (``sim.device`` ignored: a CPU
    checkpoint continues on the CPU only, which ``MPMSolver.load_state_dict`` does not mind)."""
    out = []
    for key in sorted(set(saved) | set(current)):
        a, b = saved.get(key), current.get(key)
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, name + ".")
        elif a != b and name != "sim.device":
            out.append(name)
    return out


class RunLock:
    """``OUT/.lock`` while a run writes into ``OUT``: a second run into the same folder gets a
    ``ConfigError`` naming the owner's pid; a lock left by a process that is gone (killed) is taken over."""

    def __init__(self, out: Path) -> None:
        self.path = Path(out) / ".lock"
        self._held = False

    def __enter__(self) -> "RunLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = f"{os.getpid()} {socket.gethostname()}\n"
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner()
                if owner is not None:
                    raise ConfigError(f"{self.path.parent}: another run (pid {owner}) is writing into this folder; "
                                      f"wait for it, or use another --out") from None
                log.info("taking over %s, left by a run that is gone", self.path)
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                f.write(me)
            self._held = True
            return self
        raise ConfigError(f"{self.path}: could not take the run lock")

    def _owner(self) -> int | None:
        """The pid holding the lock if that process is alive on this host, else None."""
        try:
            pid_text, _, host = self.path.read_text().partition(" ")
            pid = int(pid_text)
        except (OSError, ValueError):
            return None
        if host.strip() and host.strip() != socket.gethostname():
            return pid  # another machine's run (a shared folder): cannot tell, so respect it
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            return pid
        return pid

    def __exit__(self, *exc) -> None:
        if self._held:
            self.path.unlink(missing_ok=True)
            self._held = False


_stop_signal: list[int] = []  # the signal that asked the run to stop (``stop_on_signals``), if any
_frame_loops = [0]  # how many ``frame_loop`` blocks are open (they poll the request themselves)


def stop_on_signals() -> None:
    """Ctrl-C (SIGINT, unless it was ignored when the process started: a background job) and SIGTERM (a batch
    scheduler's stop) request a clean stop: the handler records the request, and raises ``KeyboardInterrupt``
    unless a ``frame_loop`` is running (which stops at its next ``raise_if_stop_requested``)."""
    def stop(signum, frame):
        _stop_signal.append(signum)
        if not _frame_loops[0]:
            raise KeyboardInterrupt(f"signal {signum}")

    _stop_signal.clear()
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)


@contextlib.contextmanager
def frame_loop():
    """The block of a loop that calls ``raise_if_stop_requested`` at every frame boundary: a stop signal
    inside it is only recorded (see the module docstring)."""
    _frame_loops[0] += 1
    try:
        yield
    finally:
        _frame_loops[0] -= 1


def raise_if_stop_requested() -> None:
    """``KeyboardInterrupt`` when a signal asked to stop (``stop_on_signals``): call it at each frame boundary."""
    if _stop_signal:
        raise KeyboardInterrupt(f"signal {_stop_signal[0]} (stop requested)")
