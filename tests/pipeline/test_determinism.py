"""Determinism on the CPU: the same config run twice, with 1 and with 2 threads (scene preparation
included: no cache), gives bit-identical metrics (all but wall times) and video files."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SETS = ["avatar.num_gaussians=1500", "sim.dx_m=0.05", "sim.frames=10", "eval.frames=[5,10]", "render.width=96",
        "render.height=96", "sim.device=cpu"]


def _run(out: Path, threads: int) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    cmd = [sys.executable, str(REPO / "scripts" / "simulate_and_render.py"), "--out", str(out), "--no-cache",
           *[a for s in SETS for a in ("--set", s)]]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    metrics.pop("timing")
    return {"metrics": metrics, "video": hashlib.sha256((out / "video.mp4").read_bytes()).hexdigest()}


def test_one_and_two_threads_give_bit_identical_outputs(tmp_path):
    one, two = _run(tmp_path / "one", 1), _run(tmp_path / "two", 2)
    assert one["metrics"] == two["metrics"]
    assert one["video"] == two["video"]
