"""Benchmark tools: Table 3 (``scripts/benchmark.py --avatars``) and the gsplat comparison (ours only on CPU)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import benchmark as bench
from pipeline.cli import main_benchmark

REPO = Path(__file__).resolve().parents[2]

TINY = """\
avatar: {num_gaussians: 1500}
motion: {type: procedural, name: kick, params: {side: right}}
objects:
  - {type: sphere, name: ball, radius_m: 0.11, mass_kg: 0.5, youngs_modulus_pa: 1.0e4, poisson_ratio: 0.3, num_gaussians: 300}
sim: {dx_m: 0.1, frames: 3, domain_margin_m: 0.3, device: cpu}
render: {width: 64, height: 48}
"""

NUMERIC = ["particles", "basic_ms_per_substep", "decoupled_ms_per_substep", "kinematic_velocity_ms_per_frame",
           "kinematic_velocity_ms_per_substep", "kinematic_grid_ms_per_substep", "p2g_ms", "g2p_ms", "grid_update_ms",
           "clear_ms", "kabsch_ms", "render_ms_per_frame", "peak_memory_mb", "decoupled_minus_basic_ms_per_substep"]


@pytest.fixture(scope="module")
def table3(tmp_path_factory):
    """Table 3 of a tiny config for 1 and 2 avatars on the CPU; the scenes it prepared."""
    tmp = tmp_path_factory.mktemp("table3")
    (tmp / "tiny.yaml").write_text(TINY)
    rc = main_benchmark([str(tmp / "tiny.yaml"), "--avatars", "1,2", "--device", "cpu", "--frames", "2",
                         "--warmup", "1", "--repeats", "2", "--save-scene", str(tmp / "scene_n{n}.npz"),
                         "--out", str(tmp / "out")])
    assert rc == 0
    return tmp


def _check_table(out: Path, counts: list[int]) -> list[dict]:
    result = json.loads((out / "table3.json").read_text())
    rows = result["rows"]
    assert [r["avatars"] for r in rows] == counts
    for r in rows:
        for key in NUMERIC:
            assert math.isfinite(r[key]), (r["avatars"], key, r[key])
        for key in ("basic_ms_per_substep", "decoupled_ms_per_substep", "p2g_ms", "g2p_ms", "grid_update_ms",
                    "kabsch_ms", "render_ms_per_frame", "peak_memory_mb"):
            assert r[key] > 0.0, (key, r[key])
        assert r["render"]["size"] == [64, 48] and r["render"]["gaussians"] > 0
        assert r["kinematic_fields"] == {"basic": 0, "decoupled": r["avatars"]}
    md = (out / "table3.md").read_text().splitlines()
    header = next(i for i, line in enumerate(md) if line.startswith("| avatars"))
    assert md[header] == "| " + " | ".join(bench.TABLE3_COLUMNS) + " |"
    body = md[header + 2: header + 2 + len(counts)]
    assert [line.split("|")[1].strip() for line in body] == [str(n) for n in counts]
    assert all(len(line.strip("|").split("|")) == len(bench.TABLE3_COLUMNS) for line in body)
    return rows


def test_table3_has_one_row_per_avatar_count_with_finite_numbers(table3):
    rows = _check_table(table3 / "out", [1, 2])
    one, two = rows
    assert two["particles"] == 2 * one["particles"] and two["scene_avatars"] == 2
    assert two["grid"][0] > one["grid"][0] and two["grid"][1:] == one["grid"][1:]  # side by side along x
    assert two["render"]["gaussians"] == 2 * one["render"]["gaussians"]


def test_prepared_scenes_carry_their_settings_and_load_without_yaml_or_asset_libraries(table3, tmp_path):
    scene, settings = bench.load_bench_scene(table3 / "scene_n2.npz")
    assert len(scene.avatars) == 2 and [o.name for o in scene.objects] == ["ball0", "ball1"]
    assert settings["avatars"] == 2 and settings["gap_m"] > 0
    assert settings["solver_options"]["kinematic_interpolation"] == "frame"
    assert settings["render"]["camera"]["width"] == 64 and settings["render"]["camera"]["height"] == 48
    out = tmp_path / "out"
    blocked = ["anny", "trimesh", "plyfile", "yaml", "scipy", "imageio", "imageio_ffmpeg", "tqdm", "torch"]
    code = (f"import sys\nfor m in {blocked!r}: sys.modules[m] = None\n"
            "from pipeline.cli import main_benchmark\n"
            f"rc = main_benchmark([{str(table3 / 'scene_n{n}.npz')!r}, '--avatars', '1,2', '--device', 'cpu', "
            f"'--frames', '2', '--warmup', '1', '--repeats', '1', '--out', {str(out)!r}])\n"
            f"loaded = [m for m in {blocked!r} if sys.modules.get(m) is not None]\n"
            "assert not loaded, loaded\nsys.exit(rc)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_table(out, [1, 2])


def test_single_scene_benchmark_keeps_its_json(table3, tmp_path):
    out = tmp_path / "one.json"
    assert main_benchmark([str(table3 / "scene_n1.npz"), "--device", "cpu", "--frames", "1", "--warmup", "1",
                           "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["method"] == "decoupled" and result["kinematic_fields"] == 1
    assert result["ms_per_substep"] > 0 and set(result["regions_ms"]) == {"clear", "p2g", "grid_update", "g2p"}
    assert result["particle_order"] == "input"
    # the same scene stored in grid order: the same simulation (the same substeps), timed
    assert main_benchmark([str(table3 / "scene_n1.npz"), "--device", "cpu", "--frames", "1", "--warmup", "1",
                           "--particle-order", "cell", "--out", str(out)]) == 0
    cell = json.loads(out.read_text())
    assert cell["particle_order"] == "cell" and cell["substeps_per_frame"] == result["substeps_per_frame"]


def test_a_solver_option_overrides_the_scenes(table3, tmp_path, capsys):
    """``--solver-option NAME=VALUE`` (an A/B of one option): a known name runs with it, an unknown one is one
    error line naming the allowed names, a value the option refuses one line with its reason."""
    out = tmp_path / "one.json"
    args = [str(table3 / "scene_n1.npz"), "--device", "cpu", "--frames", "1", "--warmup", "1", "--out", str(out)]
    assert main_benchmark(args + ["--solver-option", "active_region=false"]) == 0
    assert json.loads(out.read_text())["ms_per_substep"] > 0
    capsys.readouterr()
    assert main_benchmark(args + ["--solver-option", "active_regoin=false"]) == 2
    err = capsys.readouterr().err
    assert "--solver-option 'active_regoin=false'" in err and "active_region" in err and "Traceback" not in err
    assert main_benchmark(args + ["--kernel-times"]) == 0  # per-kernel GPU times: CUDA only, none on the CPU
    assert json.loads(out.read_text())["kernel_ms"] is None
    capsys.readouterr()
    assert main_benchmark(args + ["--solver-option", "kinematic_gradient=bones"]) == 2  # a known name, a bad value
    err = capsys.readouterr().err
    assert "--solver-option 'kinematic_gradient=bones'" in err and "'grid' or 'analytic'" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    for item, expected in (("active_region=maybe", "expected bool or null, got 'maybe'"),
                           ("cuda_block_dim=abc", "expected int or null, got 'abc'"),
                           ("substeps=true", "expected int or null, got True"), ("cfl=fast", "expected float, got 'fast'")):
        assert main_benchmark(args + ["--solver-option", item]) == 2
        err = capsys.readouterr().err
        assert f"--solver-option '{item}': {expected}" in err and len(err.strip().splitlines()) == 1, err


def test_a_truncated_scene_is_one_error_line(table3, tmp_path, capsys):
    cut = tmp_path / "cut.npz"
    cut.write_bytes((table3 / "scene_n1.npz").read_bytes()[:4000])
    assert main_benchmark([str(cut), "--device", "cpu", "--frames", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{cut}: not a readable scene .npz" in err and "Traceback" not in err


def test_copies_config_shifts_avatars_and_objects_along_x():
    from pipeline.config import config_from_dict

    cfg = config_from_dict({"avatar": {"num_gaussians": 500, "position_m": [0.2, 0.0, 0.1]},
                            "objects": [{"type": "sphere", "name": "ball"}], "name": "one"})
    three = bench.copies_config(cfg, 3, 1.5, object_centres=[(0.3, 0.11, 0.5)])
    assert [e.avatar.position_m for e in three.avatars] == [(0.2, 0.0, 0.1), (1.7, 0.0, 0.1), (3.2, 0.0, 0.1)]
    assert [o.position_m for o in three.objects] == [(0.3, 0.11, 0.5), (1.8, 0.11, 0.5), (3.3, 0.11, 0.5)]
    assert [o.name for o in three.objects] == ["ball0", "ball1", "ball2"] and three.name == "one_x3"
    with pytest.raises(ValueError, match="objects.0..position_m is automatic"):
        bench.copies_config(cfg, 2, 1.0)


def test_avatar_counts_and_scene_paths_are_checked(tmp_path):
    assert bench.parse_counts("4,1,4") == [1, 4]
    for bad in ("1,x", "0,2", ""):
        with pytest.raises(ValueError, match="--avatars must be comma-separated integers >= 1"):
            bench.parse_counts(bad)
    assert bench.scene_paths("b/t_n{n}.npz", [1, 4]) == {1: Path("b/t_n1.npz"), 4: Path("b/t_n4.npz")}
    assert bench.scene_paths(tmp_path, [2]) == {2: tmp_path / "scene_n2.npz"}
    with pytest.raises(ValueError, match=r"one .npz holds one avatar count"):
        bench.scene_paths("b/t.npz", [1, 4])
    assert main_benchmark([str(tmp_path / "missing_n{n}.npz"), "--avatars", "1", "--device", "cpu"]) == 2


# ------------------------------------------------------------------------------------ compare_gsplat


def test_compare_gsplat_times_ours_alone_without_gsplat(tmp_path, capsys):
    from pipeline import compare_gsplat

    out = tmp_path / "cmp.json"
    assert compare_gsplat.main(["--no-gsplat", "--device", "cpu", "--gaussians", "3000", "--width", "64",
                                "--height", "48", "--frames", "2", "--out", str(out)]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line == json.loads(out.read_text())
    assert line["gaussians"] == 3000 and (line["width"], line["height"]) == (64, 48)
    assert line["ours_ms"] > 0 and 0 < line["ours_no_download_ms"] <= line["ours_stages_ms"]["total_ms"] + 1e-9
    assert set(line["ours_stages_ms"]) == {"upload_ms", "projection_ms", "binning_sort_ms", "composite_ms",
                                           "download_ms", "total_ms"}
    assert line["ours_num_rendered"] > 0 and "gsplat_ms" not in line


def test_compare_gsplat_exits_2_when_gsplat_is_missing(monkeypatch, capsys):
    from pipeline import compare_gsplat

    monkeypatch.setitem(sys.modules, "gsplat", None)
    assert compare_gsplat.main(["--gaussians", "100", "--size", "32", "--frames", "1"]) == 2
    assert "gsplat is not importable" in capsys.readouterr().err


def test_psnr():
    from pipeline.compare_gsplat import psnr

    a = np.zeros((4, 4, 3))
    assert psnr(a, a) == math.inf
    assert psnr(a, np.full_like(a, 0.1)) == pytest.approx(20.0)
    with pytest.raises(ValueError, match="same shape"):
        psnr(a, a[:2])


def _our_projection(means, covariances, camera):
    """``render._kernels.project_gaussians`` on the CPU: depths, pixel centres, conics."""
    import warp as wp

    from render import _kernels as k

    n = len(means)
    dev = "cpu"
    outs = [wp.empty(n, dtype=float, device=dev), wp.empty(2 * n, dtype=float, device=dev),
            wp.empty(2 * n, dtype=int, device=dev), wp.empty(n, dtype=wp.vec2, device=dev),
            wp.empty(n, dtype=wp.vec3, device=dev), wp.empty(n, dtype=wp.vec4i, device=dev),
            wp.empty(n, dtype=int, device=dev), wp.empty(n, dtype=float, device=dev)]
    tan_x, tan_y = camera.tan_half_fov
    wp.launch(k.project_gaussians, dim=n, device=dev, inputs=[
        wp.array(means, dtype=wp.vec3, device=dev), wp.array(covariances, dtype=wp.mat33, device=dev),
        wp.mat33(camera.rotation.astype(np.float32)), wp.vec3(camera.world_to_camera[:3, 3].astype(np.float32)),
        camera.fx, camera.fy, camera.cx, camera.cy, 1.3 * tan_x, 1.3 * tan_y, camera.width, camera.height,
        wp.array(np.ones(n, np.float32), dtype=float, device=dev), 0], outputs=outs)
    return outs[0].numpy(), outs[3].numpy(), outs[4].numpy()


def test_gsplat_camera_projects_like_ours():
    from pipeline.compare_gsplat import gsplat_camera
    from pipeline.render_bench import avatar_like_cloud
    from render.camera import frame_points

    means, covariances, _, _ = avatar_like_cloud(200, seed=3)
    camera = frame_points(means, width=80, height=60)
    depth, means2d, conics = _our_projection(means, covariances, camera)
    viewmat, K = gsplat_camera(camera)
    cam = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    uv = (cam @ K.T)[:, :2] / cam[:, 2:3]
    np.testing.assert_allclose(depth, cam[:, 2], rtol=1e-5)
    np.testing.assert_allclose(means2d, uv, rtol=1e-4, atol=1e-3)
    impl = pytest.importorskip("gsplat.cuda._torch_impl", reason="gsplat (its PyTorch reference) is not installed")
    import torch

    from render import _kernels as k

    t = lambda a: torch.as_tensor(np.asarray(a, np.float32))  # noqa: E731
    radii, g_means2d, g_depths, g_conics, _ = impl._fully_fused_projection(
        t(means), t(covariances), t(viewmat)[None], t(K)[None], camera.width, camera.height,
        eps2d=float(k.LOW_PASS), near_plane=float(k.NEAR_PLANE))
    np.testing.assert_allclose(g_means2d[0].numpy(), means2d, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(g_depths[0].numpy(), depth, rtol=1e-5)
    np.testing.assert_allclose(g_conics[0].numpy(), conics, rtol=1e-3, atol=1e-5)


# ------------------------------------------------------------------------------------ the plain reference

FAKE_REFERENCE = """import sys
dev, n, grid = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
print("device", dev)
for dec, ms in ((0, 0.5), (1, 0.75)):
    for graph in ((False, True) if dev.startswith("cuda") else (False,)):
        print(f"N={n:8d} grid={grid}^3 decoupled={dec} graph={graph}: {ms / (2 if graph else 1) * n / 1000:.3f} ms/step finite=True")
"""


def test_compare_plain_runs_the_reference_on_our_particle_and_node_counts(table3, tmp_path, capsys):
    ref = tmp_path / "plain.py"
    ref.write_text(FAKE_REFERENCE)
    scene, settings = bench.load_bench_scene(table3 / "scene_n1.npz")
    n, nodes = len(scene.particles), int(np.prod(scene.grid.shape))
    plain = bench.plain_reference(n, 10, "cpu", ref)
    assert plain["ms_per_substep"] == pytest.approx(0.75 * n / 1000, abs=1e-3) and plain["finite"]
    assert plain["basic_ms_per_substep"] == pytest.approx(0.5 * n / 1000, abs=1e-3)
    assert bench.plain_reference(n, 10, "cuda:0", ref)["ms_per_substep"] == pytest.approx(0.375 * n / 1000, abs=1e-3)
    out = tmp_path / "cmp.json"
    assert main_benchmark([str(table3 / "scene_n1.npz"), "--device", "cpu", "--frames", "1", "--warmup", "1",
                           "--compare-plain", "--rounds", "2", "--plain-reference", str(ref), "--out", str(out)]) == 0
    p = json.loads(out.read_text())["plain"]
    cube = p["grid_nodes"]
    assert cube**3 >= nodes > (cube - 1) ** 3 and p["particles"] == n and len(p["rounds"]) == 2
    for r in p["rounds"]:
        assert r["speedup"] == pytest.approx(r["plain_ms"] / r["ours_ms"])
    assert "x (median of 2 rounds" in capsys.readouterr().err
    (tmp_path / "broken.py").write_text("import sys; sys.exit('no GPU here')")
    with pytest.raises(RuntimeError, match="no GPU here"):
        bench.plain_reference(n, 10, "cpu", tmp_path / "broken.py")
    assert main_benchmark([str(table3 / "scene_n1.npz"), "--device", "cpu", "--frames", "1", "--compare-plain",
                           "--plain-reference", str(tmp_path / "missing.py")]) == 2
    err = capsys.readouterr().err
    assert "plain reference" in err and "missing.py not found" in err


def test_the_shared_plain_reference_runs_on_the_cpu():
    """The real ``../shared/bench/plain_dense_mpm.py`` (skipped where the shared folder is absent): our parser
    reads its output for a small case."""
    if not bench.PLAIN_REFERENCE.is_file():
        pytest.skip(f"{bench.PLAIN_REFERENCE} not found")
    plain = bench.plain_reference(2000, 24, "cpu")
    assert plain["finite"] and plain["ms_per_substep"] > 0 and plain["basic_ms_per_substep"] > 0
