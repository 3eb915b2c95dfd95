"""Atomic outputs: readable like a plainly written file, never half-written, nothing left behind on error."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from gaussians.core.atomic import atomic_open, atomic_path


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_outputs_get_the_permissions_of_a_plain_open_not_mkstemps(tmp_path, umask_022):
    from pipeline._io import write_atomic
    from render import VideoWriter, write_png

    write_atomic(tmp_path / "a.json", "{}")
    write_png(tmp_path / "a.png", np.zeros((4, 4, 3), np.uint8))
    with VideoWriter(tmp_path / "a.mp4", fps=10) as w:
        w.append(np.zeros((8, 8, 3), np.uint8))
    with open(tmp_path / "plain", "w") as f:
        f.write("x")
    for name in ("a.json", "a.png", "a.mp4"):
        assert _mode(tmp_path / name) == _mode(tmp_path / "plain") == 0o644, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "a.mp4", "a.png", "plain"]  # no temporaries


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_open(target) as f:
            f.write("half")
            raise RuntimeError("interrupted")
    with pytest.raises(RuntimeError):
        with atomic_path(target, suffix=".txt") as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
    with atomic_open(target) as f:
        f.write("new")
    assert target.read_text() == "new"
