"""Tables 1 and 2: skeleton errors on known transforms; a small no-contact evaluation end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.evaluate import evaluate_methods, skeleton_errors, write_tables
from pipeline.scene_build import prepare_scene


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def test_skeleton_errors_on_known_transforms():
    parents = np.array([-1, 0, 1])
    target = np.stack([np.eye(4)] * 3)
    assert all(v == pytest.approx(0.0, abs=1e-9) for v in
               skeleton_errors(target, target, parents, np.zeros((1, 3)), np.array([2])).values())
    recovered = target.copy()
    recovered[0] = rot_z(5.0)
    recovered[0, :3, 3] = [0.0, 0.0, 0.02]
    recovered[1:] = recovered[0]  # the children follow the root rigidly: no relative error
    e = skeleton_errors(recovered, target, parents, np.array([[0.1, 0.0, 0.0]]), np.array([2]))
    assert e["root_rot_deg"] == pytest.approx(5.0, abs=1e-6) and e["root_trl_m"] == pytest.approx(0.02)
    assert e["rel_rot_deg"] == pytest.approx(0.0, abs=1e-6) and e["rel_trl_m"] == pytest.approx(0.0, abs=1e-9)
    expected = np.linalg.norm(recovered[0, :3, :3] @ [0.1, 0, 0] + [0, 0, 0.02] - [0.1, 0, 0])
    assert e["bone_dist_m"] == pytest.approx(expected)


def test_small_walk_evaluation_writes_tables_and_decoupled_wins(tmp_path):
    cfg = load_config("configs/eval_walk.yaml", ["avatar.num_gaussians=3000", "sim.dx_m=0.04", "sim.frames=21",
                                                 "eval.frames=[10,20]"])
    scene = prepare_scene(cfg)
    result = evaluate_methods(scene, ["basic", "decoupled"], [10, 20], device="cpu", progress=False,
                              solver_options={"ground_y": float("-inf")})
    paths = write_tables(result, tmp_path)
    from pipeline.plots import matplotlib_missing

    figure = set() if matplotlib_missing("table1.png") else {"table1.png"}  # the plots extra (in dev)
    assert {p.name for p in paths} == {f"table{i}.{e}" for i in (1, 2) for e in ("md", "csv", "json")} | figure
    t1 = json.loads((tmp_path / "table1.json").read_text())["methods"]
    for b, d in zip(t1["basic"]["rows"], t1["decoupled"]["rows"]):
        assert d["mean_m"] < b["mean_m"] and d["pck_1cm"] >= b["pck_1cm"]
    assert t1["decoupled"]["rows"][-1]["mean_m"] < 0.005
    # image space: the decoupled avatar's silhouette is its target's; basic MPM's drifts from it
    for b, d in zip(t1["basic"]["rows"], t1["decoupled"]["rows"]):
        assert d["iou"] >= 0.97 and d["iou"] > b["iou"] and d["psnr_db"] > b["psnr_db"], (b, d)
    assert "| decoupled | iou |" in (tmp_path / "table1.md").read_text()
    t2 = json.loads((tmp_path / "table2.json").read_text())["methods"]
    assert t2["decoupled"]["rows"][-1]["root_rot_deg"] < t2["basic"]["rows"][-1]["root_rot_deg"]
    assert "| decoupled | mean_m |" in (tmp_path / "table1.md").read_text()


@pytest.mark.slow
def test_full_400_frame_walk_decoupled_beats_basic_on_every_metric_and_the_gap_grows(tmp_path):
    """The paper's protocol at full size (400 frames, the shipped config): ~20 min on the 2-core CPU,
    so it is marked slow (``pytest -m slow``); the reduced run above covers the same code in CI."""
    cfg = load_config("configs/eval_walk.yaml")
    scene = prepare_scene(cfg)
    frames = cfg.eval.frames
    result = evaluate_methods(scene, ["basic", "decoupled"], frames, device="cpu", progress=False,
                              solver_options={"ground_y": float("-inf")})
    write_tables(result, tmp_path)
    rows = {m: result["methods"][m]["table1"] for m in ("basic", "decoupled")}
    gaps = []
    for b, d in zip(rows["basic"], rows["decoupled"]):
        assert d["mean_m"] < b["mean_m"] and d["rmse_m"] < b["rmse_m"] and d["pck_2cm"] >= b["pck_2cm"]
        gaps.append(b["mean_m"] - d["mean_m"])
    assert all(later > earlier for earlier, later in zip(gaps, gaps[1:]))
    assert rows["decoupled"][-1]["mean_m"] <= 0.01 and rows["decoupled"][-1]["pck_2cm"] >= 0.95


def test_comparison_video_puts_the_methods_side_by_side_with_the_target_as_a_ghost(tmp_path):
    from pipeline.evaluate import write_comparison_video
    from pipeline.gallery import LABEL_PX
    from pipeline.image_fidelity import GHOST_RGB, ImageFidelity
    from render import VideoReader, auto_camera, read_video_frame_count, to_uint8

    cfg = load_config("configs/eval_walk.yaml", ["avatar.num_gaussians=1500", "sim.dx_m=0.05", "sim.frames=9",
                                                 "eval.frames=[8]"])
    scene = prepare_scene(cfg)
    options = {"ground_y": float("-inf")}
    plain = evaluate_methods(scene, ["basic", "decoupled"], [4, 8], progress=False, solver_options=options, image_size=0,
                             video_dir=tmp_path / "plain", video_size=96)
    ghost = evaluate_methods(scene, ["decoupled"], [4, 8], progress=False, solver_options=options, image_size=0,
                             video_dir=tmp_path / "ghost", video_size=96, ghost=True)
    assert plain["methods"]["decoupled"]["table1"] == ghost["methods"]["decoupled"]["table1"]  # video changes no number
    for m in ("basic", "decoupled"):
        assert read_video_frame_count(tmp_path / "plain" / f"{m}.mp4") == 9  # frames 0-8
    frames, (h, w) = write_comparison_video(tmp_path / "plain", ["basic", "decoupled"], tmp_path / "methods.mp4",
                                            {"basic": "basic | 1 cm"})
    assert frames == 9 and h == LABEL_PX + 96 + 8 and w == 2 * (96 + 4) + 4
    # a panel is the avatar alone through the automatic camera: its frame 8 is the fidelity render (H.264-close)
    from pipeline.deform import GaussianDeformer
    from sim import MPMSolver, SolverOptions

    solver = MPMSolver(scene.particles, scene.grid, SolverOptions(method="decoupled", frame_dt=scene.frame_dt, skip_idle=False,
                                                                  **options), scene.rigs, device="cpu")
    for _ in range(8):
        solver.begin_frame()
        solver.finish_frame()
    solver.begin_frame()
    camera = auto_camera(scene.camera_points, width=96, height=96)
    rgb, _, _, target_alpha = ImageFidelity(scene, 0).render_pair(8, GaussianDeformer(scene, solver)(solver.positions()),
                                                                  camera)
    with VideoReader(tmp_path / "plain" / "decoupled.mp4") as r:
        panel = list(r)[8].astype(float)
    expected = to_uint8(rgb).astype(float)
    assert 10 * np.log10(255.0**2 / np.mean((panel - expected) ** 2)) > 30.0
    with VideoReader(tmp_path / "ghost" / "decoupled.mp4") as r:
        tinted = list(r)[8].astype(float)
    inside = target_alpha > 0.5
    # the ghost tints the target's silhouette towards its colour and leaves the background
    towards = np.abs(tinted[inside] - 255 * np.array(GHOST_RGB)).mean() < np.abs(panel[inside] - 255 * np.array(GHOST_RGB)).mean()
    assert towards and np.abs(tinted[~inside] - panel[~inside]).mean() < 2.0
