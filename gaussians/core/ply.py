"""Gaussian-splat PLY files in the INRIA 3DGS layout.

Layout (one ``vertex`` element, binary little endian, every property ``float``)::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 .. f_rest_{3(K-1)-1} opacity scale_0..2 rot_0..3

* ``f_dc_c`` = ``sh[:, 0, c]``; ``f_rest`` is channel-major: ``f_rest[c*(K-1) + k] = sh[:, 1+k, c]``
  (all R coefficients of bands >= 1, then G, then B). K = (degree + 1)^2, so the number of ``f_rest``
  properties is 0, 9, 24 or 45.
* ``opacity`` is the logit, ``scale_i`` the natural log of the standard deviations [log m],
  ``rot_0..3`` the quaternion (w, x, y, z), not necessarily normalised. Normals are written as 0.

The stored (pre-activation) values are kept as they are, so write -> read is bit-exact.
``plyfile`` is imported inside the functions.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gaussians.core.atomic import atomic_open
from gaussians.core.types import GaussianCloud

__all__ = ["write_ply", "read_ply"]

_F_REST_COUNTS = {0: 1, 9: 4, 24: 9, 45: 16}  # number of f_rest properties -> K


#: Largest |log scale| read: e^40 ~ 2e17 m (beyond it a scale overflows float32 once squared); trained
#: splats stay within about [-15, 3].
MAX_ABS_LOG_SCALE = 40.0


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _validate(where: str, columns: dict[str, np.ndarray], quats: np.ndarray) -> None:
    """Raise ``ValueError`` naming ``where``, the field and the first bad index."""
    for name, col in columns.items():
        bad = ~np.isfinite(col)
        if bad.any():
            i = _first_bad(bad)
            what = "scale" if name.startswith("scale") else "value"
            raise ValueError(f"{where}: field {name!r} must be a finite {what}, got {col[i]} at index {i}")
    for name, col in columns.items():
        if name.startswith("scale_"):
            bad = np.abs(col) > MAX_ABS_LOG_SCALE
            if bad.any():
                i = _first_bad(bad)
                raise ValueError(f"{where}: field {name!r} (a log scale) must lie in [-{MAX_ABS_LOG_SCALE:g}, "
                                 f"{MAX_ABS_LOG_SCALE:g}], got {col[i]} at index {i}")
    zero = np.all(quats == 0, axis=1)
    if zero.any():
        i = _first_bad(zero)
        raise ValueError(f"{where}: field 'rot_0..rot_3' must be a non-zero quaternion, got {tuple(quats[i])} at index {i}")


def _field_names(k: int) -> list[str]:
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (k - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    return names


def _cloud_columns(cloud: GaussianCloud) -> dict[str, np.ndarray]:
    n, k = len(cloud), cloud.sh.shape[1]
    cols: dict[str, np.ndarray] = {}
    for i, c in enumerate("xyz"):
        cols[c] = cloud.means[:, i]
    zeros = np.zeros(n, np.float32)
    cols.update(nx=zeros, ny=zeros, nz=zeros)
    for c in range(3):
        cols[f"f_dc_{c}"] = cloud.sh[:, 0, c]
    rest = np.transpose(cloud.sh[:, 1:, :], (0, 2, 1)).reshape(n, 3 * (k - 1))  # channel-major
    for i in range(rest.shape[1]):
        cols[f"f_rest_{i}"] = rest[:, i]
    cols["opacity"] = cloud.opacity_logits
    for i in range(3):
        cols[f"scale_{i}"] = cloud.log_scales[:, i]
    for i in range(4):
        cols[f"rot_{i}"] = cloud.quats[:, i]
    return cols


def write_ply(path: str | os.PathLike, cloud: GaussianCloud) -> Path:
    """Write ``cloud`` as an INRIA-layout binary PLY, atomically (temp file + ``os.replace``).

    Args:
        path: Destination file; its folder must exist.
        cloud: The Gaussians; every value must be finite and every quaternion non-zero.

    Returns:
        The path written.
    """
    from plyfile import PlyData, PlyElement

    path = Path(path)
    cols = _cloud_columns(cloud)
    _validate(f"cannot write {path}", cols, cloud.quats)
    names = _field_names(cloud.sh.shape[1])
    data = np.empty(len(cloud), dtype=[(name, "<f4") for name in names])
    for name in names:
        data[name] = cols[name]
    element = PlyElement.describe(data, "vertex")
    with atomic_open(path, "wb") as f:
        PlyData([element], text=False, byte_order="<").write(f)
    return path


def read_ply(path: str | os.PathLike) -> GaussianCloud:
    """Read an INRIA-layout Gaussian PLY (properties in any order, extra properties ignored).

    Args:
        path: The PLY file.

    Returns:
        The cloud, float32 arrays (SH degree from the ``f_rest`` count).

    Raises:
        ValueError: naming the file, the field and the first bad index, for a missing field, an
            ``f_rest`` count other than 0, 9, 24, 45, a NaN/Inf value, a zero quaternion, a missing,
            truncated or non-PLY file.
    """
    from plyfile import PlyData, PlyParseError

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file (an INRIA-layout Gaussian .ply)")
    try:
        ply = PlyData.read(str(path))
    except (PlyParseError, EOFError, UnicodeDecodeError, ValueError, OverflowError, MemoryError) as e:
        # truncated, not a PLY, a broken header (e.g. a negative or absurd element count)
        raise ValueError(f"{path}: not a readable PLY: {e}") from None
    if "vertex" not in [e.name for e in ply.elements]:
        raise ValueError(f"{path}: must have a 'vertex' element, got {[e.name for e in ply.elements]}")
    v = ply["vertex"].data
    present = set(v.dtype.names)
    n_rest = sum(1 for name in present if name.startswith("f_rest_"))
    if n_rest not in _F_REST_COUNTS:
        raise ValueError(f"{path}: field 'f_rest_*' count must be 0, 9, 24 or 45, got {n_rest}")
    k = _F_REST_COUNTS[n_rest]
    required = [name for name in _field_names(k) if name not in ("nx", "ny", "nz")]
    for name in required:
        if name not in present:
            raise ValueError(f"{path}: field {name!r} must be present, got properties {list(v.dtype.names)}")
    cols = {name: np.asarray(v[name]).astype(np.float32, copy=False) for name in required}
    n = len(v)
    quats = np.stack([cols[f"rot_{i}"] for i in range(4)], axis=1)
    _validate(str(path), cols, quats)
    means = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
    sh = np.empty((n, k, 3), np.float32)
    sh[:, 0] = np.stack([cols[f"f_dc_{c}"] for c in range(3)], axis=1)
    if k > 1:
        rest = np.stack([cols[f"f_rest_{i}"] for i in range(3 * (k - 1))], axis=1).reshape(n, 3, k - 1)
        sh[:, 1:] = np.transpose(rest, (0, 2, 1))
    log_scales = np.stack([cols[f"scale_{i}"] for i in range(3)], axis=1)
    return GaussianCloud(
        means=np.ascontiguousarray(means),
        log_scales=np.ascontiguousarray(log_scales),
        quats=np.ascontiguousarray(quats),
        opacity_logits=np.ascontiguousarray(cols["opacity"]),
        sh=sh,
    )
