"""``pipeline.plots``: Table 1's and Table 3's figures (the ``plots`` extra, in ``dev`` too), written from
synthetic results whose lines and bars must show up, and skipped with the reason when matplotlib is absent."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from pipeline.plots import TABLE3_REGIONS, matplotlib_missing, plot_table1, plot_table3


def _image(path) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(path)[..., :3]


def _coloured(image: np.ndarray) -> int:
    """Pixels of a saturated colour (lines and bars; the axes, text and grid are grey)."""
    rgb = image.astype(np.int32)
    return int(((rgb.max(-1) - rgb.min(-1)) > 80).sum())


def test_table1_figure_draws_a_line_per_method(tmp_path):
    pytest.importorskip("matplotlib")
    frames = [0, 10, 20, 30]
    result = {"frames": frames, "methods": {
        m: {"table1": [{"frame": f, "mean_m": (0.0 if f == 0 else scale * f), "pck_2cm": max(0.0, 1 - scale * f)}
                       for f in frames]} for m, scale in (("basic", 0.01), ("decoupled", 0.0005))}}
    one = plot_table1(result, tmp_path / "table1.png")
    alone = dict(result, methods={"basic": result["methods"]["basic"]})
    two = plot_table1(alone, tmp_path / "basic_only.png")
    a, b = _image(one), _image(two)
    assert a.shape[0] > 300 and a.shape[1] > 800
    assert _coloured(a) > 1.5 * _coloured(b) > 0  # the second method's lines are there


def test_table3_figure_stacks_the_regions_per_avatar_count(tmp_path):
    pytest.importorskip("matplotlib")
    rows = [{"avatars": n, "particles": 46_000 * n, "decoupled_ms_per_substep": 0.2 * n, "basic_ms_per_substep": 0.15 * n,
             **{key: 0.04 * n for key, _ in TABLE3_REGIONS}} for n in (1, 4)]
    path = plot_table3({"rows": rows, "device": "cuda:0", "method": "decoupled"}, tmp_path / "table3.png")
    bars = _coloured(_image(path))
    rows[1] = dict(rows[1], **{key: 0.0 for key, _ in TABLE3_REGIONS})
    fewer = _coloured(_image(plot_table3({"rows": rows}, tmp_path / "one_bar.png")))
    assert bars > 1.5 * fewer > 0


def test_without_matplotlib_the_figure_is_skipped_with_the_reason(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises ImportError
    assert matplotlib_missing("table1.png") == ("matplotlib is not installed (pip install -e '.[plots]'): "
                                                "table1.png skipped")
    from pipeline.evaluate import write_tables

    row = {"frame": 10, "mean_m": 0.01, "rmse_m": 0.01, "pck_1cm": 1.0, "pck_2cm": 1.0, "pck_3cm": 1.0,
           "root_rot_deg": 0.0, "root_trl_m": 0.0, "rel_rot_deg": 0.0, "rel_trl_m": 0.0, "bone_dist_m": 0.0}
    result = {"frames": [10], "methods": {"decoupled": {"table1": [row], "table2": [row], "sim_s": 1.0, "substeps": 1,
                                                        "device": "cpu"}}}
    paths = write_tables(result, tmp_path)
    assert (tmp_path / "table1.md").is_file() and not (tmp_path / "table1.png").exists()
    assert all(p.suffix != ".png" for p in paths)
