"""Many runs (``pipeline.batch``, ``scripts/run_many.py``) on the local backend and on a Ray cluster started
on loopback by the tests: planning, one preparation per scene, finished runs not recomputed, failures
reported and not retried, a worker killed mid-run whose task resumes from its checkpoint, and sweeps and
evaluations on Ray equal to the local backend."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from pipeline.backends import BackendOptions, LocalExecutor
from pipeline.batch import RUN_COLUMNS, plan_batch, run_many
from pipeline.config import ConfigError

REPO = Path(__file__).resolve().parents[2]
DEFAULT = str(REPO / "configs" / "default.yaml")
FRAMES = 12
SMALL = ["avatar.num_gaussians=1500", "sim.dx_m=0.05", "sim.device=cpu", f"sim.frames={FRAMES}", "eval.frames=[6,12]",
         "render.width=96", "render.height=96", "sim.checkpoint_every_frames=2"]
#: Columns that are wall times or where a run went: they differ between backends.
TIMING = {"wall_s", "sim_s", "ms_per_substep", "out_dir", "attempts", "resumed_from_frame", "reused"}


def _same_row(ra: dict, rb: dict, skip=TIMING) -> None:
    """Equal in every column but ``skip``, NaN equal to NaN."""
    for k in set(ra) | set(rb):
        if k in skip:
            continue
        va, vb = ra.get(k), rb.get(k)
        if isinstance(va, float) and math.isnan(va):
            assert isinstance(vb, float) and math.isnan(vb), (k, va, vb)
        else:
            assert va == vb, (k, va, vb)


def _same_rows(a: list[dict], b: list[dict]) -> None:
    assert [r["name"] for r in a] == [r["name"] for r in b]
    for ra, rb in zip(a, b):
        _same_row(ra, rb)


def _metrics_without_timing(run_dir: Path) -> dict:
    m = json.loads((Path(run_dir) / "metrics.json").read_text())
    m.pop("timing")
    m.pop("environment")
    return m


# ------------------------------------------------------------------------------------------ planning

def test_plan_is_the_product_of_configs_and_grid_with_stable_names():
    grid = {"objects.0.mass_kg": [0.5, 8.0], "sim.pose_recovery_alpha": [0.0, 0.2]}
    tasks = plan_batch([DEFAULT, str(REPO / "configs" / "kick_masses.yaml")], grid, SMALL)
    assert len(tasks) == 8
    assert [t.setting for t in tasks[:4]] == [{"objects.0.mass_kg": 0.5, "sim.pose_recovery_alpha": 0.0},
                                              {"objects.0.mass_kg": 0.5, "sim.pose_recovery_alpha": 0.2},
                                              {"objects.0.mass_kg": 8.0, "sim.pose_recovery_alpha": 0.0},
                                              {"objects.0.mass_kg": 8.0, "sim.pose_recovery_alpha": 0.2}]
    assert tasks[0].overrides[-2:] == ("objects.0.mass_kg=0.5", "sim.pose_recovery_alpha=0.0")
    assert all(t.name == f"{Path(t.config).stem}-{t.config_hash}" for t in tasks)
    assert len({t.name for t in tasks}) == 8
    # the ball's mass shapes the scene, the recovery gain does not
    assert tasks[0].scene_key == tasks[1].scene_key != tasks[2].scene_key
    again = plan_batch([DEFAULT, str(REPO / "configs" / "kick_masses.yaml")], grid, SMALL)
    assert [t.name for t in again] == [t.name for t in tasks]  # the same command finds the same folders
    # two settings that load to the same config run once
    same = plan_batch([DEFAULT], {"sim.dx_m": [0.05, 0.05000]}, SMALL)
    assert len(same) == 1


def test_plan_lists_every_bad_setting_before_anything_runs():
    with pytest.raises(ConfigError, match="invalid settings") as info:
        plan_batch([DEFAULT], {"sim.dx_m": [0.05, -1.0], "sim.bogus": [1]}, SMALL)
    text = str(info.value)
    assert "sim.bogus: unknown key" in text and "default.yaml" in text
    with pytest.raises(ConfigError, match="is not an index of a list"):
        plan_batch([DEFAULT], {"objects.5.mass_kg": [1.0]}, SMALL)


def test_backend_options_are_checked():
    with pytest.raises(ValueError, match="backend 'slurm': must be one of local, ray"):
        BackendOptions(backend="slurm")
    with pytest.raises(ValueError, match="gpus per task must be >= 0"):
        BackendOptions(gpus_per_task=-1)


def test_local_executor_reports_a_raising_task_and_goes_on():
    def fn(x):
        if x == 1:
            raise ValueError("bad input 1\nsecond line")
        return x * 2

    seen = []
    outcomes = LocalExecutor().map(fn, [(0,), (1,), (2,)], on_done=lambda i, o: seen.append(i))
    assert [o.ok for o in outcomes] == [True, False, True] and outcomes[2].value == 4
    assert outcomes[1].error == "ValueError: bad input 1" and seen == [0, 1, 2]


# --------------------------------------------------------------------------------- the local backend

def test_local_batch_prepares_each_scene_once_skips_finished_runs_and_reports_failures(tmp_path, monkeypatch):
    import pipeline.scene_build as scene_build

    prepared = []
    real = scene_build.prepare_scene
    monkeypatch.setattr(scene_build, "prepare_scene", lambda cfg, *a, **k: prepared.append(1) or real(cfg, *a, **k))
    grid = {"objects.0.mass_kg": [0.5, 1.0], "sim.pose_recovery_alpha": [0.0, 0.2]}
    tasks = plan_batch([DEFAULT], grid, SMALL + ["sim.frames=6", "eval.frames=[6]"])
    # a run whose simulation stops (a ball thrown faster than the speed bound): reported, the others go on
    bad = plan_batch([DEFAULT], {}, SMALL + ["sim.frames=6", "eval.frames=[6]", "objects.0.position_m=[0.0, 0.6, 1.2]",
                                             "objects.0.velocity_mps=[0.0, 0.0, 12.0]", "sim.max_speed_mps=11.0",
                                             "sim.substeps=40"])
    result = run_many(tasks + bad, tmp_path, render=False, progress=False)
    assert len(prepared) == 3  # two ball masses: two scenes, each prepared once for its two runs; the thrown ball
    assert len(list((tmp_path / ".scene_cache").glob("scene-*.npz"))) == 3
    assert [r["status"] for r in result.rows] == ["ok"] * 4 + ["failed"]
    assert result.rows[4]["error"].startswith("simulation:") and "speed" in result.rows[4]["error"]
    assert result.rows[4]["attempts"] == 1
    assert (tmp_path / "runs" / f"{bad[0].name}.partial" / "metrics.json").is_file()  # what it did is kept
    for task, row in zip(tasks, result.rows):
        assert (tmp_path / "runs" / task.name / "metrics.json").is_file()
        assert not (tmp_path / "runs" / f"{task.name}.partial").exists()
        assert row["attempts"] == 1 and row["eval_frame"] == 6 and row["mean_m"] < 0.01
    with open(tmp_path / "runs.csv") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["name"] + RUN_COLUMNS and [r["status"] for r in table] == ["ok"] * 4 + ["failed"]
    assert json.loads((tmp_path / "runs.json").read_text())["runs"][0]["name"] == tasks[0].name
    # the same command again: finished runs are not recomputed, the failed one runs again
    prepared.clear()
    again = run_many(tasks, tmp_path, render=False, progress=False)
    assert prepared == [] and all(r.get("reused") for r in again.rows)
    _same_rows(result.rows[:4], again.rows)


# ------------------------------------------------------------------------------------------------ Ray

@pytest.fixture(scope="module")
def ray_cluster():
    """A two-CPU Ray cluster on loopback, for this module's tests; stopped at the end."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _kill_first_checkpointed_worker(out: Path, killed: list, stop: threading.Event) -> None:
    """SIGKILL the worker of the first task that has written a checkpoint (mid-run)."""
    while not stop.is_set():
        for partial in (out / "runs").glob("*.partial"):
            if (partial / ".checkpoint" / "checkpoint.pkl").is_file():
                try:
                    pid = json.loads((partial / "task.json").read_text())["pid"]
                except (OSError, ValueError, KeyError):
                    continue
                os.kill(pid, signal.SIGKILL)
                killed.append((partial.name.removesuffix(".partial"), pid))
                return
        time.sleep(0.02)


def test_ray_batch_survives_a_killed_worker_and_equals_the_local_backend(ray_cluster, tmp_path):
    tasks = plan_batch([DEFAULT], {"sim.pose_recovery_alpha": [0.0, 0.2], "sim.settle_time_s": [0.1, 0.3]}, SMALL)
    assert len(tasks) == 4
    local = run_many(tasks, tmp_path / "local", render=False, progress=False)
    out = tmp_path / "ray"
    killed, stop = [], threading.Event()
    killer = threading.Thread(target=_kill_first_checkpointed_worker, args=(out, killed, stop), daemon=True)
    killer.start()
    try:
        remote = run_many(tasks, out, render=False, progress=False, backend=BackendOptions(backend="ray", max_retries=2))
    finally:
        stop.set()
        killer.join(5)
    assert len(killed) == 1, "no worker was killed mid-run"
    assert [r["status"] for r in remote.rows] == ["ok"] * 4, [r["error"] for r in remote.rows]
    victim = next(r for r in remote.rows if r["name"] == killed[0][0])
    assert victim["attempts"] == 2 and victim["resumed_from_frame"] >= 2  # continued from its checkpoint
    _same_rows(local.rows, remote.rows)
    for task in tasks:  # every result equals the local backend's, the resumed one included
        assert _metrics_without_timing(out / "runs" / task.name) == \
            _metrics_without_timing(tmp_path / "local" / "runs" / task.name)


def test_ray_sweep_and_evaluation_equal_the_local_backend(ray_cluster, tmp_path):
    from pipeline.config import load_config
    from pipeline.evaluate import evaluate_methods, evaluate_methods_on
    from pipeline.scene_build import prepare_scene
    from pipeline.sweep import parse_grid, run_sweep

    ray = BackendOptions(backend="ray")
    grid = parse_grid(["alpha=0.0,0.3"])
    small = SMALL + ["sim.frames=6", "eval.frames=[6]"]
    a = run_sweep(None, grid, tmp_path / "local", overrides=small, progress=False, cache_dir=tmp_path / "cache")
    b = run_sweep(None, grid, tmp_path / "ray", overrides=small, progress=False, cache_dir=tmp_path / "cache", backend=ray)
    assert len(a.rows) == len(b.rows) == 2
    for ra, rb in zip(a.rows, b.rows):
        _same_row(ra, rb, TIMING | {"run_dir"})
    cfg = load_config(None, small)
    scene = prepare_scene(cfg)
    options = {"ground_y": float("-inf")}
    here = evaluate_methods(scene, ["basic", "decoupled"], [2, 4], progress=False, solver_options=options, image_size=0)
    there = evaluate_methods_on(ray, scene, ["basic", "decoupled"], [2, 4], device="cpu", solver_options=options,
                                image_size=0, progress=False, checkpoint_dir=tmp_path / "ckpt",
                                video_dir=tmp_path / "videos", video_size=64)
    for m in ("basic", "decoupled"):
        assert here["methods"][m]["table1"] == there["methods"][m]["table1"]
        assert here["methods"][m]["table2"] == there["methods"][m]["table2"]
        assert here["methods"][m]["substeps"] == there["methods"][m]["substeps"]
    assert not list((tmp_path / "ckpt").glob("*.pkl"))  # each method's checkpoint goes when it is done
    from render import read_video_frame_count

    assert [read_video_frame_count(tmp_path / "videos" / f"{m}.mp4") for m in ("basic", "decoupled")] == [5, 5]


def test_ray_executor_reports_a_raising_task_once(ray_cluster):
    from pipeline.backends import RayExecutor

    executor = RayExecutor(BackendOptions(backend="ray", max_retries=3))
    outcomes = executor.map(lambda x: 1.0 / x, [(2.0,), (0.0,)])
    assert outcomes[0].ok and outcomes[0].value == 0.5
    assert not outcomes[1].ok and not outcomes[1].worker_died and outcomes[1].error.startswith("ZeroDivisionError")
    executor.close()  # joined an existing cluster: it stays up
    assert ray_cluster.is_initialized()


def test_cli_run_many_checks_its_grid_and_summarises(tmp_path, capsys):
    from pipeline.cli import main_run_many

    sets = [a for s in SMALL + ["sim.frames=4", "eval.frames=[4]"] for a in ("--set", s)]
    assert main_run_many([*sets, "--grid", "sim.bogus=1,2", "--out", str(tmp_path)]) == 2
    assert "sim.bogus: unknown key" in capsys.readouterr().err
    assert main_run_many([*sets, "--grid", "sim.pose_recovery_alpha=0.0,0.2", "--out", str(tmp_path), "--no-render",
                          "--quiet", "--cache-dir", str(tmp_path / "cache")]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 runs ok" in out and out.count(": ok: mean") == 2
    assert main_run_many([*sets, "--grid", "sim.pose_recovery_alpha=0.0,0.2", "--out", str(tmp_path), "--no-render",
                          "--quiet", "--cache-dir", str(tmp_path / "cache")]) == 0
    assert capsys.readouterr().out.count("(finished earlier)") == 2


def test_backend_ray_without_ray_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    import sys

    from pipeline.cli import main_evaluate, main_run_many, main_sweep

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    for main, args in ((main_run_many, []), (main_sweep, ["--grid", "alpha=0,0.1"]), (main_evaluate, [DEFAULT])):
        assert main([*args, "--backend", "ray", "--out", str(tmp_path)]) == 2
        assert "pip install -e '.[ray]'" in capsys.readouterr().err


def test_one_batch_at_a_time_per_output_folder(tmp_path):
    from pipeline.checkpoint import RunLock

    tasks = plan_batch([DEFAULT], {}, SMALL)
    with RunLock(tmp_path):  # another batch (this process stands in for it) holds the folder
        with pytest.raises(ConfigError, match=r"another run \(pid \d+\) is writing into this folder"):
            run_many(tasks, tmp_path, render=False, progress=False)
    assert not (tmp_path / "runs").exists()
