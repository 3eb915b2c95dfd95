"""``sim.domain_lower_m`` / ``sim.domain_upper_m``: the domain grows to the given coordinates on the
axes set, never shrinks below box + margin, and a ball launched along +z rolls past where the
margin-only wall would have stopped it."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import ConfigError, config_from_dict
from pipeline.scene_build import prepare_scene

BASE = {
    "avatar": {"num_gaussians": 1500},
    "motion": {"type": "procedural", "name": "idle"},
    "objects": [{"type": "sphere", "name": "ball", "radius_m": 0.1, "mass_kg": 0.5, "num_gaussians": 200,
                 "position_m": [0.0, 0.1, 0.5]}],
    "sim": {"dx_m": 0.1, "frames": 2, "domain_margin_m": 0.3, "device": "cpu"},
    "render": {"enabled": False},
}


def _grid(**sim):
    cfg = config_from_dict({**BASE, "sim": {**BASE["sim"], **sim}})
    grid = prepare_scene(cfg).grid
    return np.asarray(grid.lower), np.asarray(grid.upper)


def test_the_domain_grows_on_the_axes_given_and_only_there():
    lo0, hi0 = _grid()
    lo, hi = _grid(domain_upper_m=[None, None, 4.0], domain_lower_m=[-2.0, None, None])
    assert hi[2] >= 4.0 > hi0[2] + 1.0
    assert lo[0] <= -2.0 + 1e-9 and -2.0 < lo0[0] - 0.5
    np.testing.assert_allclose([lo[1], lo[2], hi[0], hi[1]], [lo0[1], lo0[2], hi0[0], hi0[1]], atol=0.1 + 1e-6)
    # inside box + margin: nothing changes (the domain never shrinks)
    lo_in, hi_in = _grid(domain_upper_m=[0.0, 0.5, 0.5])
    np.testing.assert_array_equal(hi_in, hi0)
    np.testing.assert_array_equal(lo_in, lo0)


def test_bad_domain_bounds_name_the_key():
    with pytest.raises(ConfigError, match=r"sim\.domain_lower_m\[1\]: the ground"):
        config_from_dict({**BASE, "sim": {**BASE["sim"], "domain_lower_m": [None, -1.0, None]}})
    with pytest.raises(ConfigError, match=r"sim\.domain_lower_m\[2\]: must be below sim\.domain_upper_m\[2\]"):
        config_from_dict({**BASE, "sim": {**BASE["sim"], "domain_lower_m": [None, None, 3.0],
                                          "domain_upper_m": [None, None, 2.0]}})
    with pytest.raises(ConfigError, match=r"sim\.domain_upper_m\[0\]: must be a number"):
        config_from_dict({**BASE, "sim": {**BASE["sim"], "domain_upper_m": ["far", None, None]}})


@pytest.mark.parametrize("upper_z", [None, 3.0], ids=["margin only", "extended"])
def test_a_ball_rolling_along_z_is_stopped_by_the_wall_only_where_the_domain_ends(tmp_path, upper_z):
    import json

    from pipeline.run import run

    sim = {**BASE["sim"], "frames": 12, "avatar_gravity": False, "ground_friction": 0.0,
           "domain_upper_m": [None, None, upper_z]}
    ball = {**BASE["objects"][0], "position_m": [0.0, 0.1, 0.6], "velocity_mps": [0.0, 0.0, 3.0]}
    cfg = config_from_dict({**BASE, "objects": [ball], "sim": sim})
    run(cfg, tmp_path, render=False, progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    z = np.array(metrics["objects"][0]["com_m"])[:, 2]
    wall = metrics["scene"]["escaped_particle_updates"]
    if upper_z is None:  # the margin-only domain ends ~0.3 m past the ball: the wall stops it
        assert z[-1] < 1.2 and wall > 0
    else:  # 12 frames at 3 m/s on a frictionless floor: ~1.2 m further, no wall contact
        assert z[-1] == pytest.approx(0.6 + 3.0 * 12 / 30, abs=0.1) and wall == 0
