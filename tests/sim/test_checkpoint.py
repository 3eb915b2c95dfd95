"""``MPMSolver.state_dict`` / ``load_state_dict``: a solver restored at a frame boundary continues exactly
(bit-identical on the CPU) as the one that was saved; a checkpoint of another scene is refused."""

from __future__ import annotations

import numpy as np
import pytest
from test_skip_idle import _scene


@pytest.mark.parametrize("skip_idle", [True, False])
def test_a_restored_solver_continues_bit_identically(skip_idle):
    frames, cut = 24, 13  # the thrown ball meets the block at ~frame 8 and leaves; skipping resumes after
    kw = dict(frames=frames, ball_velocity=(-3.0, 0.0, 0.0), ball_x=0.6, spin=True, settle_time_s=0.05)
    straight, _ = _scene(skip_idle, **kw)
    for _ in range(frames):
        straight.advance_frame()

    first, _ = _scene(skip_idle, **kw)
    for _ in range(cut):
        first.advance_frame()
    saved = first.state_dict()
    resumed, _ = _scene(skip_idle, **kw)  # a fresh process would build it from the same scene
    resumed.load_state_dict(saved)
    assert resumed.frame_index == cut
    for _ in range(frames - cut):
        resumed.advance_frame()

    for name in ("positions", "velocities", "deformation_gradients"):
        a, b = getattr(straight, name)(), getattr(resumed, name)()
        assert np.array_equal(a, b), (name, np.abs(a - b).max())
    assert np.array_equal(straight.bone_transforms(0), resumed.bone_transforms(0))
    assert straight.timing.substeps == resumed.timing.substeps
    if skip_idle:
        assert [p.reasons for p in straight.idle.history] == [p.reasons for p in resumed.idle.history]


def test_a_checkpoint_of_another_scene_is_refused():
    small, _ = _scene(True, frames=4, ball_x=1.2)
    other, _ = _scene(True, frames=4, ball_x=0.6)
    saved = small.state_dict()
    saved["state.x"] = saved["state.x"][:-3]
    with pytest.raises(ValueError, match=r"checkpoint array state.x: shape \("):
        other.load_state_dict(saved)
