"""Shared test fixtures: a fixed Warp kernel cache, the real data folder, device choice."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(REPO / ".cache" / "warp"))

SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real inputs in ``../shared/data``; skips the test when the folder is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent")
    return SHARED_DATA


@pytest.fixture(scope="session")
def avatar():
    """The default Anny avatar (``gaussians.cached_anny_avatar()``, built once per process; do not
    modify it); skips the test where anny or torch is not installed."""
    pytest.importorskip("anny")
    pytest.importorskip("torch")
    from gaussians.avatars.anny import cached_anny_avatar

    return cached_anny_avatar()
