"""PLY I/O: exact round trips (synthetic and real), layout, validation errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gaussians import GaussianCloud, read_ply, write_ply

plyfile = pytest.importorskip("plyfile")


def _random_cloud(n: int, degree: int, seed: int = 0) -> GaussianCloud:
    rng = np.random.default_rng(seed)
    k = (degree + 1) ** 2
    cloud = GaussianCloud(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        log_scales=rng.normal(-4.0, 1.0, size=(n, 3)).astype(np.float32),
        quats=rng.normal(size=(n, 4)).astype(np.float32),
        opacity_logits=rng.normal(size=n).astype(np.float32),
        sh=rng.normal(size=(n, k, 3)).astype(np.float32),
    )
    # Awkward but valid values must survive bit-exactly too.
    cloud.means[0] = [-0.0, 1e-38, 3.4e38]
    cloud.sh[1, 0] = [np.float32(1) / 3, -0.0, 1e-45]
    return cloud


def _assert_identical(a: GaussianCloud, b: GaussianCloud) -> None:
    for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype == np.float32, name
        assert x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"{name} differs"


def _write_raw(path: Path, columns: dict[str, np.ndarray]) -> Path:
    data = np.empty(len(next(iter(columns.values()))), dtype=[(k, "<f4") for k in columns])
    for k, v in columns.items():
        data[k] = v
    plyfile.PlyData([plyfile.PlyElement.describe(data, "vertex")], text=False, byte_order="<").write(str(path))
    return path


def _raw_columns(cloud: GaussianCloud) -> dict[str, np.ndarray]:
    from gaussians.core.ply import _cloud_columns

    return dict(_cloud_columns(cloud))


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_roundtrip_is_bit_exact(tmp_path, degree):
    cloud = _random_cloud(257, degree)
    path = write_ply(tmp_path / "c.ply", cloud)
    back = read_ply(path)
    assert back.sh_degree == degree
    _assert_identical(cloud, back)
    # Writing the read cloud again gives the same bytes.
    write_ply(tmp_path / "d.ply", back)
    assert (tmp_path / "c.ply").read_bytes() == (tmp_path / "d.ply").read_bytes()
    assert not list(tmp_path.glob("*.tmp")), "temporary files must not be left behind"


def test_header_layout_and_f_rest_channel_major(tmp_path):
    n, k = 3, 16
    sh = np.zeros((n, k, 3), np.float32)
    for c in range(3):
        sh[:, 1:, c] = 100 * c + np.arange(k - 1)
    cloud = GaussianCloud(
        np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32), np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
        np.zeros(n, np.float32), sh,
    )
    path = write_ply(tmp_path / "c.ply", cloud)
    ply = plyfile.PlyData.read(str(path))
    assert not ply.text and ply.byte_order == "<"
    names = [p.name for p in ply["vertex"].properties]
    expected = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(45)]
    expected += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert names == expected
    assert all(p.val_dtype in ("f4", "float32", "<f4") or np.dtype(p.val_dtype) == np.float32 for p in ply["vertex"].properties)
    v = ply["vertex"].data
    for c in range(3):
        for i in range(k - 1):
            assert v[f"f_rest_{c * (k - 1) + i}"][0] == 100 * c + i


def test_real_trained_ply_roundtrip(shared_data, tmp_path):
    src = shared_data / "ply" / "udon_sh3.ply"
    if not src.is_file():
        pytest.skip(f"{src} is absent")
    cloud = read_ply(src)
    assert len(cloud) == 2153 and cloud.sh_degree == 3
    raw = plyfile.PlyData.read(str(src))["vertex"].data
    assert np.array_equal(cloud.means[:, 1], raw["y"])
    assert np.array_equal(cloud.sh[:, 5, 2], raw[f"f_rest_{2 * 15 + 4}"])
    assert np.array_equal(cloud.quats[:, 0], raw["rot_0"])
    back = read_ply(write_ply(tmp_path / "udon.ply", cloud))
    _assert_identical(cloud, back)


def test_properties_in_any_order_and_extras_ignored(tmp_path):
    cloud = _random_cloud(20, 1)
    cols = _raw_columns(cloud)
    order = list(cols)[::-1]
    shuffled = {name: cols[name] for name in order}
    shuffled["extra_confidence"] = np.arange(20, dtype=np.float32)
    del shuffled["nx"]  # normals are optional
    back = read_ply(_write_raw(tmp_path / "s.ply", shuffled))
    _assert_identical(cloud, back)


def test_missing_field_error_names_file_and_field(tmp_path):
    cols = _raw_columns(_random_cloud(5, 0))
    del cols["opacity"]
    path = _write_raw(tmp_path / "missing.ply", cols)
    with pytest.raises(ValueError, match=r"missing\.ply.*'opacity' must be present"):
        read_ply(path)


def test_wrong_f_rest_count(tmp_path):
    cols = _raw_columns(_random_cloud(5, 1))
    del cols["f_rest_8"]
    path = _write_raw(tmp_path / "rest.ply", cols)
    with pytest.raises(ValueError, match=r"rest\.ply.*f_rest_\*' count must be 0, 9, 24 or 45, got 8"):
        read_ply(path)


@pytest.mark.parametrize(
    "field,index,value,pattern",
    [
        ("x", 3, np.nan, r"'x' must be a finite value, got nan at index 3"),
        ("f_rest_2", 1, np.inf, r"'f_rest_2' must be a finite value, got inf at index 1"),
        ("opacity", 4, -np.inf, r"'opacity' must be a finite value, got -inf at index 4"),
        ("scale_1", 2, np.inf, r"'scale_1' must be a finite scale, got inf at index 2"),
        ("scale_0", 0, np.nan, r"'scale_0' must be a finite scale, got nan at index 0"),
    ],
)
def test_non_finite_values(tmp_path, field, index, value, pattern):
    cols = _raw_columns(_random_cloud(6, 1))
    cols[field] = cols[field].copy()
    cols[field][index] = value
    path = _write_raw(tmp_path / "bad.ply", cols)
    with pytest.raises(ValueError, match=r"bad\.ply.*" + pattern):
        read_ply(path)


def test_zero_quaternion(tmp_path):
    cols = _raw_columns(_random_cloud(6, 0))
    for i in range(4):
        cols[f"rot_{i}"] = cols[f"rot_{i}"].copy()
        cols[f"rot_{i}"][2] = 0.0
    path = _write_raw(tmp_path / "quat.ply", cols)
    with pytest.raises(ValueError, match=r"quat\.ply.*must be a non-zero quaternion, got .* at index 2"):
        read_ply(path)


def test_write_rejects_invalid_cloud_without_leaving_files(tmp_path):
    cloud = _random_cloud(6, 0)
    cloud.log_scales[5, 2] = np.nan
    with pytest.raises(ValueError, match=r"cannot write .*out\.ply.*'scale_2' must be a finite scale, got nan at index 5"):
        write_ply(tmp_path / "out.ply", cloud)
    assert list(tmp_path.iterdir()) == []


def test_truncated_missing_and_non_ply_files_are_one_clear_error(tmp_path, capsys):
    whole = write_ply(tmp_path / "c.ply", _random_cloud(300, 3)).read_bytes()
    (tmp_path / "cut.ply").write_bytes(whole[: len(whole) // 2])
    (tmp_path / "text.ply").write_text("hello\n")
    with pytest.raises(ValueError, match=r"cut.ply: not a readable PLY: .*early end-of-file"):
        read_ply(tmp_path / "cut.ply")
    with pytest.raises(ValueError, match=r"text.ply: not a readable PLY: .*expected 'ply'"):
        read_ply(tmp_path / "text.ply")
    with pytest.raises(ValueError, match=r"nowhere.ply: no such file"):
        read_ply(tmp_path / "nowhere.ply")
    # the fitting command turns it into one line on stderr and exit code 2, no traceback
    from pipeline.cli import main_fit_template

    assert main_fit_template([str(tmp_path / "cut.ply"), "--out", str(tmp_path / "fit")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "early end-of-file" in err[0]
