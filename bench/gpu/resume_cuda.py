"""Issue 15 on CUDA: a run stopped (Ctrl-C in-process, SIGKILL of the command) and resumed ends within float32
tolerance of an uninterrupted run; two uninterrupted runs give the CUDA run-to-run spread to compare with.

    python bench/gpu/resume_cuda.py [CONFIG] --cache-dir DIR --out DIR [--set KEY=VALUE ...]

The scene comes from the prepared-scene cache (the GPU machine has no body model): prepare it here with
``python scripts/simulate_and_render.py CONFIG --dry-run`` (fills outputs/cache). Rendering is off (no
ffmpeg there); the video's continuity is covered by the CPU tests. Prints and writes ``resume_cuda.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def _leaves(obj, prefix=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k not in ("timing",):
                yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{prefix}[{i}]")
    else:
        yield prefix, obj


def metric_differences(a: dict, b: dict) -> dict:
    """Largest absolute and relative difference over the numeric leaves of two metrics dicts (timing aside),
    the leaf where the relative one is largest, and the non-numeric leaves that differ."""
    la, lb = dict(_leaves(a)), dict(_leaves(b))
    worst_abs, worst_rel, where, other = 0.0, 0.0, None, []
    for key in sorted(set(la) | set(lb)):
        x, y = la.get(key), lb.get(key)
        if isinstance(x, bool) or isinstance(y, bool) or not isinstance(x, (int, float)) or not isinstance(y, (int, float)):
            if x != y:
                other.append(key)
            continue
        if math.isnan(x) and math.isnan(y):
            continue
        d = abs(x - y)
        rel = d / max(abs(x), abs(y), 1e-6)
        worst_abs = max(worst_abs, d)
        if rel > worst_rel:
            worst_rel, where = rel, key
    return {"max_abs": worst_abs, "max_rel": worst_rel, "max_rel_at": where, "other_differences": other[:20]}


def state_differences(a: dict, b: dict) -> dict:
    """Per solver-state array: the largest absolute difference (positions in m, velocities in m/s, F, C)."""
    out = {}
    for name, x in a.items():
        if isinstance(x, np.ndarray) and x.dtype.kind == "f":
            out[name] = float(np.max(np.abs(x.astype(np.float64) - b[name]))) if x.size else 0.0
        elif isinstance(x, np.ndarray):
            out[name] = int(np.count_nonzero(x != b[name]))
    return out


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("config", nargs="?", default=str(REPO / "configs" / "default.yaml"))
    parser.add_argument("--cache-dir", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--stop-at-frame", type=int, default=45, help="Ctrl-C after this many frames")
    parser.add_argument("--every", type=int, default=10, help="sim.checkpoint_every_frames")
    parser.add_argument("--device", default="cuda", help="cuda (what this is for) or cpu (to try the script)")
    args = parser.parse_args()

    import warp as wp

    wp.config.quiet = True
    import sim
    from pipeline.checkpoint import CHECKPOINT_DIR
    from pipeline.config import load_config
    from pipeline.run import run

    overrides = [f"sim.device={args.device}", f"sim.checkpoint_every_frames={args.every}", *args.overrides]
    cfg = lambda: load_config(args.config, overrides)  # noqa: E731
    out = Path(args.out)
    report: dict = {"config": args.config, "overrides": overrides, "device": wp.get_device(args.device).name}

    t0 = time.perf_counter()
    a = run(cfg(), out / "straight_a", render=False, progress=False, cache_dir=args.cache_dir)
    report["straight_s"] = time.perf_counter() - t0
    b = run(cfg(), out / "straight_b", render=False, progress=False, cache_dir=args.cache_dir)
    report["straight_b_vs_a"] = {"metrics": metric_differences(a.metrics, b.metrics),
                                 "state": state_differences(a.solver_state, b.solver_state)}

    # Ctrl-C in-process after --stop-at-frame frames, then resume
    finish, calls = sim.MPMSolver.finish_frame, {"n": 0}

    def interrupted(self, *x, **k):
        calls["n"] += 1
        if calls["n"] == args.stop_at_frame + 1:
            raise KeyboardInterrupt
        return finish(self, *x, **k)

    sim.MPMSolver.finish_frame = interrupted
    try:
        run(cfg(), out / "ctrl_c", render=False, progress=False, cache_dir=args.cache_dir)
        raise SystemExit("the run was not interrupted")
    except KeyboardInterrupt:
        pass
    finally:
        sim.MPMSolver.finish_frame = finish
    t0 = time.perf_counter()
    c = run(cfg(), out / "ctrl_c", render=False, progress=False, cache_dir=args.cache_dir, resume=True)
    report["ctrl_c"] = {"resumed_from_frame": c.resumed_from_frame, "resume_s": time.perf_counter() - t0,
                        "metrics": metric_differences(a.metrics, c.metrics),
                        "state": state_differences(a.solver_state, c.solver_state)}

    # SIGKILL of the command once two checkpoints exist, then the same command with --resume
    sets = [x for o in overrides for x in ("--set", o)]
    cmd = [sys.executable, str(REPO / "scripts" / "simulate_and_render.py"), args.config, "--no-render",
           "--out", str(out / "killed"), *sets]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    kill_cache = REPO / "outputs" / "cache"  # the command's own cache
    if Path(args.cache_dir).resolve() != kill_cache.resolve():
        shutil.copytree(args.cache_dir, kill_cache, dirs_exist_ok=True)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    ckpt = out / "killed" / CHECKPOINT_DIR / "checkpoint.pkl"
    seen, last, deadline = 0, None, time.time() + 300
    while time.time() < deadline and proc.poll() is None and seen < 2:
        if ckpt.is_file() and ckpt.stat().st_mtime_ns != last:
            last, seen = ckpt.stat().st_mtime_ns, seen + 1
        time.sleep(0.01)
    if proc.poll() is not None:
        report["killed"] = {"error": "finished before two checkpoints", "stderr": proc.stderr.read().decode()[-2000:]}
    else:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        half = [p.name for p in (out / "killed").glob("*") if p.name in ("metrics.json", "video.mp4")]
        done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env)
        metrics = json.loads((out / "killed" / "metrics.json").read_text()) if done.returncode == 0 else None
        report["killed"] = {"returncode": done.returncode, "outputs_present_after_kill": half,
                            "resumed": "resuming" in done.stderr, "stderr_tail": done.stderr[-600:],
                            "metrics": metric_differences(a.metrics, metrics) if metrics else None}
    out.mkdir(parents=True, exist_ok=True)
    (out / "resume_cuda.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
