"""Config schema: strict loading, every error reported, dotted overrides, resolved output."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from pipeline.config import ConfigError, ObjectConfig, apply_overrides, config_from_dict, config_to_dict, load_config

REPO = Path(__file__).resolve().parents[2]


def test_default_config_loads_and_has_a_ball_and_a_kick():
    cfg = load_config()
    assert cfg.name == "default"
    assert cfg.motion.name == "kick" and cfg.objects[0].mass_kg == 0.5
    assert cfg.sim.frames * cfg.sim.frame_dt_s >= 2.0 and 1 / cfg.sim.frame_dt_s >= 30 - 1e-6
    assert (cfg.render.width, cfg.render.height) == (512, 512)


def test_every_config_in_configs_loads(tmp_path):
    shared = (REPO.parent / "shared" / "data").is_dir()
    for path in sorted((REPO / "configs").glob("*.yaml")):
        if not shared and "shared/data" in path.read_text():
            continue  # needs the real data in ../shared/data (tested where it is present)
        if "my_trained_avatar.ply" in path.read_text():  # the bring-your-own example names a file the user has
            with pytest.raises(ConfigError, match="avatar.path: .*my_trained_avatar.ply does not exist"):
                load_config(path)
            stand_in = tmp_path / "mine.ply"
            stand_in.write_bytes(b"")  # loading checks the path only; the file is read when the scene is built
            assert load_config(path, [f"avatar.path={stand_in}"]).avatar.template is None
            continue
        load_config(path)


def test_unknown_key_and_wrong_types_are_all_reported():
    with pytest.raises(ConfigError) as e:
        config_from_dict({"sim": {"dx_m": "coarse", "bogus": 1}, "render": {"width": 1.5},
                          "objects": [{"type": "cone"}]})
    msg = str(e.value)
    assert "sim.dx_m: must be a number, got 'coarse'" in msg
    assert "sim.bogus: unknown key" in msg
    assert "render.width: must be an integer" in msg
    assert "objects[0].type: must be one of 'sphere', 'box', 'capsule', 'ply', got 'cone'" in msg


def test_an_object_s_stiffness_as_a_wave_speed_follows_its_mass():
    """``objects[i].wave_speed_mps``: E = rho c^2, so the default ball (10.57 m/s) is 1e4 Pa at 0.5 kg and 16 times
    stiffer at 8 kg; ``youngs_modulus_pa`` fixes the modulus instead; both at once are refused."""
    ball = load_config().objects[0]
    assert ball.youngs_modulus_pa is None and ball.wave_speed_mps == 10.57
    rho = 0.5 / 0.0055873  # the ball's particle volume at the default fill spacing [m^3]
    assert ball.youngs_modulus(rho) == pytest.approx(1.0e4, rel=1e-3)
    assert ball.youngs_modulus(16 * rho) == pytest.approx(1.6e5, rel=1e-3)
    fixed = load_config(overrides=["objects.0.wave_speed_mps=null", "objects.0.youngs_modulus_pa=2.0e4"]).objects[0]
    assert fixed.youngs_modulus(16 * rho) == 2.0e4
    plain = load_config(overrides=["objects.0.wave_speed_mps=null"]).objects[0]
    assert plain.youngs_modulus(rho) == ObjectConfig.DEFAULT_YOUNGS_MODULUS_PA
    with pytest.raises(ConfigError, match=r"objects\[0\].wave_speed_mps: give either youngs_modulus_pa or wave_speed_mps"):
        load_config(overrides=["objects.0.youngs_modulus_pa=1.0e4"])
    with pytest.raises(ConfigError, match=r"objects\[0\].wave_speed_mps: must be > 0, got 0"):
        load_config(overrides=["objects.0.wave_speed_mps=0"])


def test_value_ranges_are_checked():
    with pytest.raises(ConfigError, match=r"material.poisson_ratio: must lie in \[0, 0.5\), got 0.5"):
        config_from_dict({"material": {"poisson_ratio": 0.5}})
    with pytest.raises(ConfigError, match=r"sim.frames: must be > 0"):
        config_from_dict({"sim": {"frames": 0}})
    with pytest.raises(ConfigError, match=r"eval.frames: must lie in \[0, sim.frames=5\]"):
        config_from_dict({"sim": {"frames": 5}, "eval": {"frames": [3, 9]}})
    with pytest.raises(ConfigError, match=r"sim.device: must be auto, cpu, cuda"):
        config_from_dict({"sim": {"device": "tpu"}})


def test_overrides_use_dotted_paths_and_list_indices():
    data = yaml.safe_load((REPO / "configs" / "default.yaml").read_text())
    apply_overrides(data, ["sim.frames=3", "objects.0.mass_kg=8", "material.youngs_modulus_pa=2e5",
                           "render.cameras.0.fov_deg=30"])
    cfg = config_from_dict(data)
    assert cfg.sim.frames == 3 and cfg.objects[0].mass_kg == 8.0
    assert cfg.material.youngs_modulus_pa == 2e5 and cfg.render.cameras[0].fov_deg == 30.0
    with pytest.raises(ConfigError, match="not an index"):
        apply_overrides(data, ["objects.5.mass_kg=1"])
    with pytest.raises(ConfigError, match="key.path=value"):
        apply_overrides(data, ["sim.frames"])


def test_resolved_config_round_trips():
    cfg = load_config(overrides=["sim.frames=12"])
    again = config_from_dict(yaml.safe_load(yaml.safe_dump(config_to_dict(cfg))))
    assert again == cfg
    assert cfg.eval_frames() == [10, 12]


def test_missing_config_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")


def test_the_config_reference_is_up_to_date():
    """docs/config.md is generated from the dataclasses (``python -m pipeline.config_reference --write docs/config.md``)."""
    from pipeline.config_reference import config_reference

    text = config_reference()
    assert (REPO / "docs" / "config.md").read_text() == text, "regenerate docs/config.md"
    for key in ("`dx_m`", "`fit_pose_hint`", "`kinematic_interpolation`", "`azimuth_speed_dps`", "`mass_kg`"):
        assert key in text


def test_every_solver_option_is_a_config_key_or_solver_only():
    """``solver_options`` is derived from the ``sim`` fields' metadata: each ``SolverOptions`` field is set
    by exactly one config key, except the few that are the solver's own."""
    import dataclasses

    from pipeline.config import SCENE_KEYS, SimConfig, solver_options
    from sim import SolverOptions

    solver_only = {"method", "max_substeps", "ground_sticky"}  # method: sim.method, passed apart
    from_avatars = {"rig_servo"}  # the avatars' servo overrides (avatar.settle_time_s, ...)
    options = {f.name for f in dataclasses.fields(SolverOptions)}
    from_config = [f.metadata["solver"] for f in dataclasses.fields(SimConfig) if "solver" in f.metadata]
    assert len(from_config) == len(set(from_config)), "two config keys set one solver option"
    assert set(from_config) | solver_only | from_avatars == options, \
        sorted(options ^ (set(from_config) | solver_only | from_avatars))
    cfg = config_from_dict({"sim": {"substeps": 7, "ground": False, "gravity_mps2": [0.0, -1.0, 0.0]}})
    opts = solver_options(cfg)
    assert opts["substeps"] == 7 and opts["ground_y"] == float("-inf") and opts["gravity"] == (0.0, -1.0, 0.0)
    assert solver_options(config_from_dict({}))["substeps"] is None
    assert "dx_m" in SCENE_KEYS and "cfl" not in SCENE_KEYS


def test_an_avatar_can_override_the_pose_servo():
    """``avatar.settle_time_s`` (and the two fractions): ``inherit`` = the ``sim`` key, a number = this avatar's
    own servo, null = none for this avatar; they reach ``SolverOptions.rig_servo`` and not the scene cache key."""
    from pipeline.cache import scene_cache_key
    from pipeline.config import solver_options
    from sim import SolverOptions

    two = {"avatars": [{"avatar": {"settle_time_s": 0.05}}, {"avatar": {}}, {"avatar": {"settle_time_s": None}}]}
    opts = solver_options(config_from_dict(two))
    assert opts["rig_servo"] == ({"settle_time_s": 0.05}, {}, {"settle_time_s": None})
    o = SolverOptions(**opts)
    assert o.servo_gains(0)[0] > o.servo_gains(1)[0] > 0 and o.servo_gains(2) == (0.0, 0.0)
    assert solver_options(config_from_dict({}))["rig_servo"] == ()
    free = config_from_dict({"avatar": {"settle_time_s": None, "response_damping": 0.2}})
    assert SolverOptions(**solver_options(free)).servo_gains(0) == (0.0, 0.2)
    # a servo of its own replaces the sim section's fractions for that avatar
    own = config_from_dict({"sim": {"settle_time_s": None, "pose_tracking_gain": 0.1}, "avatar": {"settle_time_s": 0.3}})
    assert SolverOptions(**solver_options(own)).servo_gains(0)[0] == pytest.approx(1 - math.exp(-1 / 9))
    assert scene_cache_key(config_from_dict({"avatar": {"settle_time_s": 0.4}})) == scene_cache_key(config_from_dict({}))
    for data, message in (
            ({"avatar": {"settle_time_s": "soon"}}, r"avatar.settle_time_s: must be float or one of 'inherit', got 'soon'"),
            ({"avatars": [{"avatar": {}}, {"avatar": {"settle_time_s": 0}}]}, r"avatars\[1\].avatar.settle_time_s: must be > 0"),
            ({"avatar": {"pose_tracking_gain": 0.2}}, r"avatar.pose_tracking_gain: set by the pose servo \(sim.settle_time_s "
                                                      r"= 0.15\); must be 0 or inherit, or turn the servo off with "
                                                      r"avatar.settle_time_s: null, got 0.2"),
            ({"avatar": {"settle_time_s": 0.2, "response_damping": 0.1}}, r"avatar.response_damping: set by the pose servo "
                                                                          r"\(avatar.settle_time_s = 0.2\)"),
            ({"avatar": {"settle_time_s": None, "response_damping": 1.0}}, r"avatar.response_damping: must lie in \[0, 1\)")):
        with pytest.raises(ConfigError, match=message):
            config_from_dict(data)


def test_response_time_reaches_the_solver_per_avatar_and_needs_the_decoupled_method():
    """``sim.response_time_s`` and ``avatar.response_time_s`` (the within-frame damping of a contact's
    response): the avatar's own value goes to ``rig_servo``, the scene cache key ignores both, bad values
    are refused with the key named."""
    from pipeline.cache import scene_cache_key
    from pipeline.config import solver_options
    from sim import SolverOptions

    cfg = config_from_dict({"sim": {"response_time_s": 0.01},
                            "avatars": [{"avatar": {"response_time_s": 0.002}}, {"avatar": {"response_time_s": None}}]})
    o = SolverOptions(**solver_options(cfg))
    assert (o.response_time(0), o.response_time(1)) == (0.002, None) and o.response_time_s == 0.01
    assert scene_cache_key(config_from_dict({"sim": {"response_time_s": 0.01}})) == scene_cache_key(config_from_dict({}))
    for data, message in (({"sim": {"response_time_s": 0.0}}, r"sim.response_time_s: must be > 0"),
                          ({"avatar": {"response_time_s": "fast"}}, r"avatar.response_time_s: must be float")):
        with pytest.raises(ConfigError, match=message):
            config_from_dict(data)
    # the default scene (which sets it) compares methods unchanged: basic simply runs without it
    default = load_config().sim.response_time_s
    assert default is not None
    assert SolverOptions(**solver_options(load_config(overrides=["sim.method=basic"]))).response_time_s == default
