"""Automatic template fit of a trained human splat: frame, unit, pose hypothesis, shape, weights, refusals.

Ground truth is synthetic (``gaussians.avatars.synthetic_human``): Anny's own Gaussians with a random
phenotype in a canonical pose, moved to another frame and unit, with a skirt layer and 10 %
floaters. The fitted template must recover the pose hypothesis, the body surface, the joints and
the skinning weights, and play motions from the canonical pose.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gaussians import (
    FitError,
    FitOptions,
    NotAHumanError,
    build_ply_avatar,
    detect_frame,
    fit_template,
    posed_rig,
    rebase_motion,
    write_ply,
)
from gaussians.avatars.synthetic_human import FILE_FRAMES, fit_errors, random_phenotype, synthetic_splat
from gaussians.core.skinning import lbs_numpy

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
UDON = SHARED / "ply" / "udon_sh3.ply"

# (pose, file frame, seed): each hypothesis once, each in another frame and unit.
CASES = [("t", "z_up_cm", 1), ("a", "y_down_m", 2), ("star", "z_up_mm", 3), ("da", "y_up_m", 4)]


def _fit_case(pose: str, frame: str, seed: int, **kw):
    syn = synthetic_splat(pose=pose, frame=frame, phenotype=random_phenotype(seed), num_gaussians=6000, seed=seed,
                          yaw_deg=float(np.random.default_rng(seed).uniform(-8, 8)), **kw)
    return syn, fit_template(syn.cloud, FitOptions(device="cpu", seed=seed), where=f"synthetic {pose}/{frame}")


@pytest.fixture(scope="module")
def fits():
    return {case: _fit_case(*case) for case in CASES}


@pytest.mark.parametrize("case", CASES, ids=[f"{p}-{f}" for p, f, _ in CASES])
def test_fit_recovers_pose_surface_joints_and_weights(fits, case):
    syn, fit = fits[case]
    pose, frame, _ = case
    assert fit.pose == pose, fit.report["pose_angles"]
    assert fit.frame.unit == {"z_up_cm": "cm", "y_down_m": "m", "z_up_mm": "mm", "y_up_m": "m"}[frame]
    # the detected frame undoes the file's rotation up to the small yaw of the case
    r = fit.transform[:3, :3] / np.cbrt(np.linalg.det(fit.transform[:3, :3]))
    world_rot = r @ (syn.world_to_file[:3, :3] / FILE_FRAMES[frame][1])
    assert world_rot[1, 1] > np.cos(np.radians(3.0)), "up axis"
    assert world_rot[2, 2] > np.cos(np.radians(12.0)), "facing"

    e = fit_errors(syn, fit)
    assert e["surface_mean_m"] <= 0.005, f"Gaussian->surface mean {e['surface_mean_m']:.4f} m on the body Gaussians"
    assert e["joint_mean_m"] <= 0.02, f"joint error mean {e['joint_mean_m']:.4f} m"
    assert e["weights_within_0.1"] >= 0.95, f"{e['weights_within_0.1']:.3f} of the Gaussians within L1 0.1"

    rep = fit.report
    assert rep["pose_hypothesis"] == pose and set(rep["phenotype"]) >= {"gender", "age", "height", "weight"}
    assert rep["surface_to_gaussian"]["coverage_2cm"] > 0.9
    assert {"torso", "head", "left_arm", "right_leg"} <= set(rep["gaussian_to_surface"]["per_part"])
    json.dumps(rep)  # JSON-ready


def test_posed_gaussians_stay_on_the_posed_fitted_mesh(fits, tmp_path):
    """Skinned to walk frames from the star pose, the Gaussians lie on the fitted mesh posed the same way."""
    from gaussians import anny_walk_motion
    from gaussians.particles.mesh_query import MeshQuery

    syn, fit = fits[("star", "z_up_mm", 3)]
    write_ply(tmp_path / "star.ply", syn.cloud)
    avatar = build_ply_avatar(tmp_path / "star.ply", fit.template, transform=fit.transform)
    assert avatar.motion_rig is not None and np.allclose(avatar.rig.heads, posed_rig(fit.template.rig,
                                                                                     fit.template.canonical_pose).heads)
    motion = rebase_motion(anny_walk_motion(avatar.motion_rig, fps=30.0), avatar.canonical_pose)
    tpl = fit.template
    for t in (0.3, 0.7):
        s = motion.skinning_transforms(t)
        g = lbs_numpy(avatar.cloud.means, avatar.skin_indices, avatar.skin_weights, s)[syn.body]
        mesh = lbs_numpy(tpl.vertices, tpl.skin_indices, tpl.skin_weights, s)
        d = MeshQuery(mesh, tpl.faces).unsigned_distance(g)
        assert float(np.mean(d)) <= 0.01, f"t={t}: mean distance {np.mean(d):.4f} m"


def test_idle_brings_the_arms_down_from_a_star_pose(fits):
    """An idle motion of the rest rig, played from the fitted star pose, puts every joint at its rest head."""
    from gaussians import procedural_motion
    from gaussians.core.skinning import posed_heads

    _, fit = fits[("star", "z_up_mm", 3)]
    rest = fit.template.rig
    canonical = posed_rig(rest, fit.template.canonical_pose)
    motion = rebase_motion(procedural_motion("idle", rest), fit.template.canonical_pose)
    heads = posed_heads(canonical.heads, motion.sample([0.0, 1.0]))
    np.testing.assert_allclose(heads[1], rest.heads, atol=1e-5)
    arm = rest.index("LeftArm"), rest.index("LeftForeArm")
    d = heads[1][arm[1]] - heads[1][arm[0]]
    assert np.degrees(np.arctan2(d[1], d[0])) < -30.0, "the arm hangs down (rest A-pose), not out (star)"
    assert canonical.heads[arm[1], 1] - canonical.heads[arm[0], 1] > -0.03, "in the canonical star pose it is out"


def test_detect_frame_on_every_file_frame(avatar):
    for name, (rot, scale) in FILE_FRAMES.items():
        w2f = np.eye(4)
        w2f[:3, :3] = scale * rot
        w2f[:3, 3] = [0.3 * scale, -0.2 * scale, 1.0 * scale]
        means = avatar.cloud.means @ w2f[:3, :3].T + w2f[:3, 3]
        f = detect_frame(means, avatar.cloud.opacities)
        np.testing.assert_allclose(f.rotation @ rot, np.eye(3), atol=1e-9, err_msg=name)
        assert f.scale == pytest.approx(1.0 / scale) and f.unit == {1.0: "m", 100.0: "cm", 1000.0: "mm"}[scale]
        back = means @ f.transform[:3, :3].T + f.transform[:3, 3]
        assert abs(back[:, 1].min()) < 0.01 and f.height_m == pytest.approx(avatar.cloud.means[:, 1].max(), abs=0.02)
        assert f.up_confidence > 0.3 and f.facing_confidence > 0.02


@pytest.mark.skipif(not UDON.is_file(), reason=f"{UDON} absent (the shared trained PLY)")
def test_the_udon_scan_is_refused_with_the_numbers():
    from gaussians import read_ply

    with pytest.raises(NotAHumanError, match=r"does not look like a standing human: width/height .* depth/height"):
        fit_template(read_ply(UDON), FitOptions(device="cpu"), where=str(UDON))


def test_empty_and_degenerate_clouds_are_refused():
    from gaussians import GaussianCloud

    def cloud(means):
        n = len(means)
        return GaussianCloud(means.astype(np.float32), np.zeros((n, 3), np.float32), np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
                             np.full(n, 3.0, np.float32), np.zeros((n, 1, 3), np.float32))

    with pytest.raises(NotAHumanError, match="at least 200 finite Gaussians"):
        fit_template(cloud(np.zeros((0, 3))), where="empty.ply")
    rng = np.random.default_rng(0)
    line = np.zeros((500, 3))
    line[:, 1] = rng.uniform(0, 1.7, 500)
    with pytest.raises(NotAHumanError, match="line or a plane"):
        fit_template(cloud(line), where="line.ply")
    nan = rng.normal(size=(500, 3))
    nan[:400] = np.nan
    with pytest.raises(NotAHumanError, match="got 100 of 500"):
        fit_template(cloud(nan), where="nan.ply")


def test_a_fit_that_leaves_many_gaussians_far_is_an_error():
    """Half the Gaussians floating off the body: the gate names the fraction and the options."""
    syn = synthetic_splat(pose="a", frame="y_up_m", num_gaussians=3000, floaters=0.8, skirt=False, seed=5)
    quick = FitOptions(device="cpu", pose_hint="a", coarse_iterations=10, iterations=10)
    with pytest.raises(FitError, match=r"leaves \d+ % of the Gaussians over 5 cm away .* --pose-hint"):
        fit_template(syn.cloud, quick, where="floaty.ply")
