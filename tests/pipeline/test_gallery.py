"""scripts/make_gallery.py: the contact sheet (layout, tiles = downscaled video frames, auto key frames) and the
MP4 montage of run folders, synthesised here (video.mp4 + metrics.json) so no simulation runs."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest

from pipeline.cli import main_gallery
from pipeline.gallery import LABEL_PX, key_frames, load_runs, make_gallery
from render import read_video_frame_count, video_frames, write_video
from render.video import probe_video


def _frame(i: int, h: int, w: int) -> np.ndarray:
    """Four coloured quadrants whose values change with the frame index ``i`` (so frames differ)."""
    f = np.empty((h, w, 3), np.uint8)
    f[: h // 2, : w // 2] = (200, 40 + 10 * i, 40)
    f[: h // 2, w // 2 :] = (40, 200, 40 + 10 * i)
    f[h // 2 :, : w // 2] = (40 + 10 * i, 40, 200)
    f[h // 2 :, w // 2 :] = (230 - 10 * i, 230 - 10 * i, 230 - 10 * i)
    return f


def _run_folder(path, frames: int, h: int, w: int, mean_m=None):
    path.mkdir()
    write_video(path / "video.mp4", [_frame(i, h, w) for i in range(frames)], fps=30, crf=0)
    metrics = {"per_frame": [], "avatars": [{"name": "avatar", "mean_m": mean_m}] if mean_m is not None else []}
    (path / "metrics.json").write_text(json.dumps(metrics))
    return path


def _halve(frame: np.ndarray) -> np.ndarray:
    """2x2 box average, float."""
    f = frame.astype(np.float64)
    return 0.25 * (f[0::2, 0::2] + f[1::2, 0::2] + f[0::2, 1::2] + f[1::2, 1::2])


@pytest.fixture()
def runs(tmp_path):
    # kick: 12 frames of 64x48 with its peak deviation at frame 7 (frame 12 is the state after the last frame);
    # walk: 8 frames of 96x48 (wider), no avatar track.
    peak = [0.001 * i for i in range(8)] + [0.003, 0.002, 0.001, 0.001, 0.0]
    return [_run_folder(tmp_path / "kick", 12, 48, 64, peak), _run_folder(tmp_path / "walk", 8, 48, 96)]


def test_auto_key_frames_are_evenly_spaced_with_the_peak():
    assert key_frames(12) == [0, 3, 6, 8, 11]
    assert key_frames(12, peak=7) == [0, 3, 7, 8, 11]  # the interior frame nearest the peak moves to it
    assert key_frames(12, peak=0) == [0, 3, 6, 8, 11] and key_frames(12, peak=6) == [0, 3, 6, 8, 11]
    assert key_frames(3, peak=1) == [0, 1, 2]


def test_contact_sheet_layout_tiles_and_montage(runs, tmp_path):
    result = make_gallery(runs, tmp_path / "gallery", height=24)
    sheet = iio.imread(result.sheet_path)
    gap, cell_w = 4, 48  # tiles 24 px high: kick 32 px wide, walk 48 px wide (the cell)
    assert sheet.shape == (gap + 2 * (LABEL_PX + 24 + gap), gap + 5 * (cell_w + gap), 3)
    np.testing.assert_array_equal(sheet, result.sheet.image)
    assert result.sheet.frames == [[0, 3, 7, 8, 11], [0, 2, 4, 5, 7]]
    assert result.sheet.labels[0] == "kick | peak deviation 7.0 mm at frame 7 | frames 0,3,7,8,11"
    assert result.sheet.labels[1] == "walk | frames 0,2,4,5,7"
    assert (sheet[LABEL_PX // 2 - 2 : LABEL_PX // 2 + 2, 6:40] < 128).any(), "the label is drawn"
    for r, run in enumerate(runs):
        decoded = video_frames(run / "video.mp4", result.sheet.frames[r])
        for c, (y, x, h, w) in enumerate(result.sheet.tiles[r]):
            assert (h, w) == (24, (32, 48)[r]) and y == gap + LABEL_PX + r * (LABEL_PX + 24 + gap)
            tile = sheet[y : y + h, x : x + w].astype(np.float64)
            want = _halve(decoded[c])
            assert np.abs(tile - want).mean() < 2.0, (r, c, np.abs(tile - want).mean())
            inner = (slice(2, 10), slice(2, w // 2 - 2))  # away from the quadrant edges (Lanczos ringing)
            np.testing.assert_allclose(tile[inner], want[inner], atol=3)
            if c:  # and it is not its neighbour's frame
                assert np.abs(tile - _halve(decoded[c - 1])).mean() > 5.0
    # The montage: both runs side by side, labelled cells, 12 frames (the walk holds its last frame).
    mp4 = result.montage_path
    cell_h = LABEL_PX + 24
    assert result.montage_size == (cell_h + 2 * gap, 2 * (cell_w + gap) + gap) == (48, 108)
    meta = probe_video(mp4)
    assert (meta["height"], meta["width"]) == result.montage_size and meta["codec"] == "h264"
    assert read_video_frame_count(mp4) == result.montage_frames == 12
    first, last = video_frames(mp4, [0, 11])
    walk = (slice(gap + LABEL_PX, gap + cell_h), slice(2 * gap + cell_w, 2 * gap + 2 * cell_w))
    walk_frames = video_frames(runs[1] / "video.mp4", [0, 7])
    for got, src in ((first, walk_frames[0]), (last, walk_frames[1])):
        assert np.abs(got[walk].astype(np.float64) - _halve(src)).mean() < 4.0
    assert sorted(p.name for p in (tmp_path / "gallery").iterdir()) == ["gallery.png", "montage.mp4"]


def test_cli_explicit_frames_and_input_errors(runs, tmp_path, capsys):
    assert main_gallery([*map(str, runs), "--out", str(tmp_path / "g"), "--frames", "1,5", "--height", "24",
                         "--no-montage"]) == 0
    assert iio.imread(tmp_path / "g" / "gallery.png").shape == (4 + 2 * (LABEL_PX + 24 + 4), 4 + 2 * (48 + 4), 3)
    assert not (tmp_path / "g" / "montage.mp4").exists()
    capsys.readouterr()
    no_video = tmp_path / "empty"
    no_video.mkdir()
    assert main_gallery([str(runs[0]), str(tmp_path / "missing"), str(no_video), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    assert f"{tmp_path / 'missing'}: no such run folder" in err and f"{no_video}: no video.mp4" in err
    assert not (tmp_path / "x").exists()
    assert main_gallery([str(runs[1]), "--out", str(tmp_path / "x"), "--frames", "2,9"]) == 2
    assert "--frames 9 is beyond its video's 8 frames" in capsys.readouterr().err
    assert main_gallery([str(runs[1]), "--out", str(tmp_path / "x"), "--frames", "two"]) == 2
    assert "--frames must be auto or comma-separated frame indices" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no run folders given"):
        load_runs([])
    assert main_gallery(["--out", str(tmp_path / "x"), "--configs", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml does not exist" in capsys.readouterr().err
