"""End-to-end: config -> scene -> decoupled MPM -> Gaussians -> MP4 + metrics (CPU, reduced sizes)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.config import load_config
from pipeline.run import run
from pipeline.scene import load_scene, save_scene
from pipeline.scene_build import prepare_scene
from render import read_video_frame_count
from render.video import probe_video

REPO = Path(__file__).resolve().parents[2]

SMALL = ["avatar.num_gaussians=3000", "sim.dx_m=0.04", "render.width=96", "render.height=96"]


def test_scene_npz_round_trip(tmp_path):
    cfg = load_config(overrides=SMALL + ["sim.frames=3"])
    scene = prepare_scene(cfg)
    path = save_scene(tmp_path / "scene.npz", scene)
    again = load_scene(path)
    assert again.grid == scene.grid and again.frames == 3 and again.objects == scene.objects
    for f in scene.particles.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(again.particles, f), getattr(scene.particles, f))
    np.testing.assert_array_equal(again.rigs[0].targets, scene.rigs[0].targets)
    np.testing.assert_array_equal(again.render_groups[1].sh, scene.render_groups[1].sh)
    # the avatar starts exactly at its target pose
    x0 = scene.particles.positions[scene.rigs[0].driven_particles[: scene.avatars[0].num_surface]]
    np.testing.assert_allclose(x0, scene.target_positions(0, 0), atol=1e-6)


def test_default_command_writes_video_and_metrics(tmp_path):
    out = tmp_path / "default"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "simulate_and_render.py"), "--set", "sim.frames=4",
                           "--device", "cpu", "--out", str(out)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    video = out / "video.mp4"
    assert read_video_frame_count(video) == 4
    meta = probe_video(video)
    assert meta["codec"] == "h264" and meta["pix_fmt"] == "yuv420p"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["method"] == "decoupled"
    assert [m["frame"] for m in metrics["per_frame"]] == [4]
    values = [v for m in metrics["per_frame"] for v in m.values()] + list(metrics["timing"].values())[:4]
    assert all(np.isfinite(v) for v in values)
    assert metrics["timing"]["substeps"] >= 4 and metrics["timing"]["ms_per_substep"] > 0
    assert (out / "config.resolved.yaml").is_file() and (out / "gallery.png").is_file()
    avatar, ball = metrics["avatars"][0], metrics["objects"][0]
    assert len(avatar["mean_m"]) == 5 and len(avatar["root_offset_m"]) == 4 and ball["name"] == "ball"
    assert len(ball["com_m"]) == 5 and all(len(c) == 3 for c in ball["com_m"]) and len(ball["speed_mps"]) == 5
    assert avatar["mean_m"][0] < 1e-5 and max(avatar["root_offset_m"]) < 0.01
    resolved = load_config(out / "config.resolved.yaml")
    assert resolved.sim.frames == 4 and resolved.objects[0].mass_kg == 0.5


def test_decoupled_follows_the_pose_better_than_basic_without_contact(tmp_path):
    means = {}
    for method in ("decoupled", "basic"):
        cfg = load_config(overrides=SMALL + ["sim.frames=24", f"sim.method={method}", "objects=[]",
                                             "eval.frames=[8,16,24]", "sim.device=cpu"])
        result = run(cfg, tmp_path / method, render=False, progress=False)
        means[method] = [m["mean_m"] for m in result.metrics["per_frame"]]
    assert all(d < b for d, b in zip(means["decoupled"], means["basic"])), means
    assert means["decoupled"][-1] < 0.02, means


@pytest.mark.parametrize("name", sorted(p.stem for p in (REPO / "configs").glob("*.yaml")))
def test_every_config_simulates_two_frames(name, tmp_path):
    path = REPO / "configs" / f"{name}.yaml"
    if "shared/data" in path.read_text() and not (REPO.parent / "shared" / "data").is_dir():
        pytest.skip("needs the real data in ../shared/data")
    overrides = SMALL + ["sim.frames=2", "sim.device=cpu", "eval.frames=[2]"]
    several = (yaml.safe_load(path.read_text()) or {}).get("avatars")
    if several:  # an `avatars:` scene: the reduced Gaussian count per avatar
        overrides = [f"avatars.{i}.avatar.num_gaussians=1500" for i in range(len(several))] + [
            o for o in overrides if not o.startswith("avatar.")]
    if "my_trained_avatar.ply" in path.read_text():  # bring-your-own example: a synthetic trained splat stands in
        from gaussians import write_ply
        from gaussians.avatars.synthetic_human import synthetic_splat

        ply = write_ply(tmp_path / "trained.ply", synthetic_splat("star", "z_up_cm", num_gaussians=3000, seed=7).cloud)
        overrides.append(f"avatar.path={ply}")
    cfg = load_config(path, overrides)
    result = run(cfg, tmp_path / "out", render=False, progress=False, cache_dir=tmp_path / "cache")
    assert result.metrics["per_frame"][0]["frame"] == 2
    assert np.isfinite(result.metrics["per_frame"][0]["mean_m"])
    if cfg.avatar.type == "ply" and cfg.avatar.template is None:  # the automatic fit: reported and copied out
        fit = result.metrics["avatars"][0]["template_fit"]
        assert fit["pose_hypothesis"] == "star" and fit["frame"]["unit"] == "cm"
        assert {p.name for p in (tmp_path / "out" / "template_fit").iterdir()} == {"template.npz", "fit_report.json",
                                                                                   "fit_preview.png"}
        assert result.metrics["per_frame"][0]["mean_m"] < 0.02


def test_a_run_that_blows_up_keeps_its_video_and_metrics_so_far(tmp_path):
    """An error stops the run (SimulationError) but the frames and metrics before it are kept."""
    import json

    from pipeline.config import load_config
    from pipeline.run import run
    from sim import SimulationError

    # A ball thrown far faster than the speed bound allows: the bound trips in the third frame.
    cfg = load_config(overrides=["avatar.num_gaussians=2000", "sim.dx_m=0.05", "sim.frames=6", "eval.frames=[6]",
                                 "render.width=64", "render.height=64", "render.gallery=false",
                                 "objects.0.position_m=[0.0, 0.6, 1.2]", "objects.0.velocity_mps=[0.0, 0.0, 12.0]",
                                 "sim.max_speed_mps=11.0", "sim.substeps=40"])
    with pytest.raises(SimulationError, match="speed"):
        run(cfg, tmp_path, progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert "speed" in metrics["error"] and metrics["frames_completed"] == 0
    assert (tmp_path / "video.mp4").is_file()


def test_run_leaves_the_callers_config_as_it_was(tmp_path):
    import copy

    cfg = load_config(overrides=SMALL + ["sim.frames=1", "eval.frames=[1]", "sim.device=auto"])
    before = copy.deepcopy(cfg)
    run(cfg, tmp_path, render=False, progress=False)
    assert cfg == before, "run() must not write the resolved device or render switch into the caller's config"
    assert "  device: cpu" in (tmp_path / "config.resolved.yaml").read_text()


def test_a_broken_avatar_file_is_one_error_line_from_the_command(tmp_path, capsys):
    from pipeline.cli import main_simulate

    bad = tmp_path / "broken.ply"
    bad.write_text("not a ply\n")
    rc = main_simulate([str(REPO / "configs" / "trained_avatar.yaml"), "--set", f"avatar.path={bad}", "--no-render",
                        "--no-cache", "--out", str(tmp_path / "out"), "--device", "cpu"])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert rc == 2 and len(err) == 1 and "broken.ply: not a readable PLY" in err[0]


def test_particle_storage_order_does_not_change_the_run(tmp_path):
    """Scenes are stored in grid order (``sim.cell_order``); another order within each body is the same
    simulation: a shuffled copy of the cached scene gives the same metrics, avatar and ball."""
    from pipeline.cache import scene_cache_key, scene_cache_path
    from pipeline.scene import reorder_particles

    cfg = load_config(overrides=SMALL + ["sim.frames=6", "eval.frames=[6]", "render.enabled=false", "objects.0.position_m=[0.1, 0.3, 0.3]",
                                         "objects.0.velocity_mps=[0.0, 0.0, -1.0]"])
    cache = tmp_path / "cache"
    first = run(cfg, tmp_path / "a", render=False, progress=False, cache_dir=cache).metrics
    entry = scene_cache_path(cache, scene_cache_key(cfg))
    scene = load_scene(entry)
    body = scene.particles.body
    order = np.lexsort((np.random.default_rng(1).random(len(body)), body))  # random within each body
    shuffled = reorder_particles(scene, order)
    assert np.mean(np.all(shuffled.particles.positions == scene.particles.positions, axis=1)) < 0.01
    for r0, r1 in zip(scene.rigs, shuffled.rigs):  # every index follows the rows
        np.testing.assert_array_equal(shuffled.particles.positions[r1.driven_particles], scene.particles.positions[r0.driven_particles])
    for g0, g1 in zip(scene.render_groups, shuffled.render_groups):
        np.testing.assert_array_equal(shuffled.particles.positions[g1.particle_index], scene.particles.positions[g0.particle_index])
    save_scene(entry, shuffled)
    second = run(cfg, tmp_path / "b", render=False, progress=False, cache_dir=cache).metrics
    means = [[f["mean_m"] for f in m["per_frame"]] for m in (first, second)]
    assert means[0][-1] > 1e-4  # the avatar moved off its pose (the ball falls onto it), so there is something to compare
    np.testing.assert_allclose(means[1], means[0], rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(second["objects"][0]["com_m"], first["objects"][0]["com_m"], atol=1e-5)
    with pytest.raises(ValueError, match="permutation"):
        reorder_particles(scene, order[:-1])
    if scene.objects:
        o = scene.objects[0]
        swap = np.arange(len(body))
        swap[[0, o.start]] = swap[[o.start, 0]]
        with pytest.raises(ValueError, match="out of rows"):
            reorder_particles(scene, swap)
