"""Runs that survive (``pipeline.checkpoint``): a run stopped by Ctrl-C or killed with SIGKILL resumes from
its last checkpoint and ends bit-identical (metrics but wall times, final particle state) to a run that was
never stopped, with a continuous video; no output is ever half-written; one run per output folder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.checkpoint import CHECKPOINT_DIR, RunLock
from pipeline.config import ConfigError, load_config
from pipeline.run import run
from render import VideoReader, read_video_frame_count

REPO = Path(__file__).resolve().parents[2]
FRAMES = 12
SMALL = ["avatar.num_gaussians=1500", "sim.dx_m=0.05", "sim.device=cpu", f"sim.frames={FRAMES}", "eval.frames=[6,12]",
         "render.width=96", "render.height=96", "sim.checkpoint_every_frames=3"]


def _cfg(*extra: str):
    return load_config(REPO / "configs" / "default.yaml", SMALL + list(extra))


def _without_wall_times(metrics: dict) -> dict:
    m = json.loads(json.dumps(metrics))
    m.pop("timing")
    return m


def _assert_same_run(a, b) -> None:
    """Two ``RunResult``s: metrics (but wall times) equal, final solver state bit-identical, same video frames."""
    assert _without_wall_times(a.metrics) == _without_wall_times(b.metrics)
    assert a.metrics["timing"]["substeps"] == b.metrics["timing"]["substeps"]
    for name, value in a.solver_state.items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, b.solver_state[name]), name
    va, vb = a.out_dir / "video.mp4", b.out_dir / "video.mp4"
    assert read_video_frame_count(va) == read_video_frame_count(vb) == FRAMES
    for fa, fb in zip(VideoReader(va), VideoReader(vb)):
        assert np.array_equal(fa, fb)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    return run(_cfg(), tmp_path_factory.mktemp("straight"), progress=False)


def test_ctrl_c_keeps_the_last_checkpoint_and_resume_ends_as_an_uninterrupted_run(tmp_path, uninterrupted, monkeypatch):
    import sim

    out = tmp_path / "stopped"
    calls = {"n": 0}
    finish = sim.MPMSolver.finish_frame

    def interrupted(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 8:  # frame 7: checkpoints were written after frames 3 and 6
            raise KeyboardInterrupt
        return finish(self, *a, **k)

    monkeypatch.setattr(sim.MPMSolver, "finish_frame", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run(_cfg(), out, progress=False)
    monkeypatch.setattr(sim.MPMSolver, "finish_frame", finish)
    assert not (out / "video.mp4").exists() and not (out / "metrics.json").exists() and not (out / ".lock").exists()
    assert (out / CHECKPOINT_DIR / "checkpoint.pkl").is_file()
    resumed = run(_cfg(), out, progress=False, resume=True)
    assert resumed.resumed_from_frame == 6
    _assert_same_run(resumed, uninterrupted)
    assert not (out / CHECKPOINT_DIR).exists()  # a finished run keeps no checkpoint
    again = run(_cfg(), out, progress=False, resume=True)  # complete: nothing is recomputed
    assert again.solver_state is None and again.metrics == json.loads((out / "metrics.json").read_text())


def _script(out: Path, *extra: str) -> list[str]:
    sets = [a for o in SMALL for a in ("--set", o)]
    return [sys.executable, str(REPO / "scripts" / "simulate_and_render.py"), "--out", str(out), *sets, *extra]


def test_sigkill_mid_run_then_resume_ends_as_an_uninterrupted_run_and_nothing_is_half_written(tmp_path, uninterrupted):
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_script(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    ckpt = out / CHECKPOINT_DIR / "checkpoint.pkl"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if ckpt.is_file() and len(list((out / CHECKPOINT_DIR).glob("0.*.mp4"))) >= 2:  # two checkpoints
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # Killed: the outputs are either absent or whole (they are written by rename), never half-written.
    assert not (out / "video.mp4").exists() and not (out / "metrics.json").exists()
    assert json.loads(json.dumps(__import__("yaml").safe_load((out / "config.resolved.yaml").read_text())))
    assert (out / ".lock").exists()  # left by the killed run: the resume takes it over (its pid is gone)
    done = subprocess.run(_script(out, "--resume"), capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "resuming" in done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert _without_wall_times(metrics) == _without_wall_times(uninterrupted.metrics)
    assert read_video_frame_count(out / "video.mp4") == FRAMES
    for fa, fb in zip(VideoReader(out / "video.mp4"), VideoReader(uninterrupted.out_dir / "video.mp4")):
        assert np.array_equal(fa, fb)
    assert not (out / ".lock").exists() and not (out / CHECKPOINT_DIR).exists()


def test_a_checkpoint_of_another_config_is_refused_and_a_new_run_starts_over(tmp_path, monkeypatch):
    import sim

    out = tmp_path / "run"
    finish = sim.MPMSolver.finish_frame
    calls = {"n": 0}

    def stop(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return finish(self, *a, **k)

    monkeypatch.setattr(sim.MPMSolver, "finish_frame", stop)
    with pytest.raises(KeyboardInterrupt):
        run(_cfg("render.enabled=false"), out, progress=False)
    monkeypatch.setattr(sim.MPMSolver, "finish_frame", finish)
    with pytest.raises(ConfigError, match=r"made with another config; differs in objects, sim.settle_time_s"):
        run(_cfg("render.enabled=false", "sim.settle_time_s=0.2", "objects=[]"), out, progress=False, resume=True)
    fresh = run(_cfg("render.enabled=false", "sim.frames=4", "eval.frames=[4]"), out, progress=False)
    assert fresh.resumed_from_frame is None and fresh.metrics["timing"]["substeps"] > 0


def test_one_run_per_output_folder(tmp_path):
    with RunLock(tmp_path):
        with pytest.raises(ConfigError, match=rf"another run \(pid {os.getpid()}\) is writing into this folder"):
            with RunLock(tmp_path):
                pass
    assert not (tmp_path / ".lock").exists()
    (tmp_path / ".lock").write_text("999999999 " + __import__("socket").gethostname() + "\n")  # a pid that is gone
    with RunLock(tmp_path):
        assert (tmp_path / ".lock").read_text().startswith(str(os.getpid()))


def test_an_interrupted_evaluation_resumes_with_the_same_tables(tmp_path, monkeypatch):
    import sim
    from pipeline.evaluate import evaluate_methods
    from pipeline.scene_build import prepare_scene

    scene = prepare_scene(_cfg("objects=[]", "render.enabled=false"))
    kw = dict(methods=["basic", "decoupled"], frames=[4, 8], device="cpu", progress=False, image_size=0,
              checkpoint_every_frames=2)
    straight = evaluate_methods(scene, checkpoint=tmp_path / "a.pkl", **kw)
    finish = sim.MPMSolver.finish_frame
    calls = {"n": 0}

    def stop(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 8 + 3:  # basic done (8 frames), decoupled at frame 3 (its checkpoint at 2)
            raise KeyboardInterrupt
        return finish(self, *a, **k)

    monkeypatch.setattr(sim.MPMSolver, "finish_frame", stop)
    with pytest.raises(KeyboardInterrupt):
        evaluate_methods(scene, checkpoint=tmp_path / "b.pkl", **kw)
    monkeypatch.setattr(sim.MPMSolver, "finish_frame", finish)
    assert (tmp_path / "b.pkl").is_file() and not (tmp_path / "a.pkl").exists()
    resumed = evaluate_methods(scene, checkpoint=tmp_path / "b.pkl", **kw)
    for method in kw["methods"]:
        for table in ("table1", "table2"):
            assert resumed["methods"][method][table] == straight["methods"][method][table], (method, table)
        assert resumed["methods"][method]["substeps"] == straight["methods"][method]["substeps"]
    from pipeline.evaluate import _save_eval_checkpoint

    _save_eval_checkpoint(tmp_path / "c.pkl", {"key": {"methods": ["basic"]}, "results": {}})
    with pytest.raises(ConfigError, match="an evaluation checkpoint of other methods"):
        evaluate_methods(scene, checkpoint=tmp_path / "c.pkl", **kw)
    (tmp_path / "d.pkl").write_bytes(b"\x80\x05truncated")
    with pytest.raises(ConfigError, match="unreadable evaluation checkpoint"):
        evaluate_methods(scene, checkpoint=tmp_path / "d.pkl", **kw)


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["ctrl_c", "sigterm"])
def test_ctrl_c_on_the_command_line_stops_cleanly_and_prints_how_to_resume(tmp_path, stop):
    """Ctrl-C, and SIGTERM (what a batch scheduler sends before it kills): exit 130, the resume command, no
    traceback, no lock left, no finished video."""
    out = tmp_path / "ctrl_c"
    # 60 frames: the interrupt lands well inside the run even when this test's polling is starved (a loaded
    # machine), not after the last frame, when the run has removed its checkpoint and exited with 0
    # SIGINT back to its default in the child: a test run started as a background job (CI in a script)
    # inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler at all
    proc = subprocess.Popen(_script(out, "--set", "sim.frames=60"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None and not (out / CHECKPOINT_DIR / "checkpoint.pkl").is_file():
        time.sleep(0.05)
    proc.send_signal(stop)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "interrupted;" in err and "--resume" in err, err[-2000:]
    assert not (out / ".lock").exists() and not (out / "video.mp4").exists()


def test_sigkill_while_a_checkpoint_is_written_keeps_the_previous_one(tmp_path, uninterrupted):
    from pipeline.checkpoint import load_checkpoint

    out = tmp_path / "mid_write"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PIAVATAR_TEST_CHECKPOINT_PAUSE_S": "2"}  # each write takes 2 s
    proc = subprocess.Popen(_script(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    folder = out / CHECKPOINT_DIR
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:  # the first checkpoint is there, the second being written
        if (folder / "checkpoint.pkl").is_file() and list(folder.glob(".checkpoint.pkl.*")):
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    saved = load_checkpoint(out)  # the previous checkpoint, whole: the half-written one never took the name
    assert saved is not None and saved.frames_done == 3
    done = subprocess.run(_script(out, "--resume"), capture_output=True, text=True,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert "at frame 3 of" in done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert _without_wall_times(metrics) == _without_wall_times(uninterrupted.metrics)
    assert read_video_frame_count(out / "video.mp4") == FRAMES
    assert not folder.exists() and not list(out.glob(".*.tmp"))


def test_a_stop_signal_inside_a_frame_loop_is_kept_until_the_frame_boundary():
    """``stop_on_signals``: inside ``frame_loop`` a SIGTERM is recorded, not raised (a raise there can land in
    a callback that swallows it), and the next ``raise_if_stop_requested`` stops; outside it raises at once."""
    from pipeline import checkpoint as ck

    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        ck.stop_on_signals()
        with ck.frame_loop():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)  # the handler has run: nothing raised
            with pytest.raises(KeyboardInterrupt, match="stop requested"):
                ck.raise_if_stop_requested()
        ck.stop_on_signals()  # a new request list
        ck.raise_if_stop_requested()  # nothing pending
        with pytest.raises(KeyboardInterrupt, match="signal"):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])
        ck._stop_signal.clear()
