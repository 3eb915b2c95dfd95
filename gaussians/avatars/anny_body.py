"""Anny's rest body as a torch function of the phenotype, for the template fit; and its export.

The fit (``gaussians.avatars.template_fit``) needs three things from Anny: the phenotype -> blendshape
coefficients map (piecewise-linear in each phenotype value, then products), the linear blendshapes
with the vertex skinning weights, and the full rest model (bone heads, tails and frames) once the shape
is known. ``AnnyBody`` takes the first and the last from Anny itself and evaluates them on the CPU in
float64 (they are a few hundred numbers); the blendshapes of the vertex rows the objective sees and
the skinning run on the fit's device, so gradients flow CPU <-> device through torch.

``export_fit_body(path)`` writes the same body as one TorchScript file (the two maps traced from
Anny, its buffers, faces, visible vertices, joint names and parents) that ``AnnyBody(source=path)``
loads with torch alone: the fit then runs where ``anny`` is not installed (a GPU node) and gives the
results it gives with ``anny`` (tested, exact in float64). Export from the command line with
``python -m gaussians.avatars.anny_body FILE.pt``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from gaussians.avatars.anny import ANNY_TO_WORLD

__all__ = ["AnnyBody", "export_fit_body", "BODY_FORMAT"]

#: Written in the exported file's ``meta.json``; a file of another format is refused.
BODY_FORMAT = "piavatar-anny-fit-body/1"


def _live_parts(rig: str = "cmu_mb"):
    """(traceable module, meta, faces, visible) from the installed ``anny``."""
    import torch

    from gaussians.avatars.anny import _anny_model, _triangles

    model = _anny_model(rig)

    class _Maps(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.model = model

        def coefficients(self, phenotype):
            m = self.model
            local = torch.zeros((1, len(m.local_change_labels)), dtype=phenotype.dtype)
            facial = torch.zeros((1, len(m.facial_action_labels)), dtype=phenotype.dtype)
            return m._get_phenotype_blendshape_coefficients(phenotype, local, facial)

        def rest_model(self, coefficients):
            out = self.model.get_rest_model(coefficients)
            tails = out.get("rest_bone_tails", out["rest_bone_heads"])
            return out["rest_vertices"], out["rest_bone_heads"], tails, out["rest_bone_poses"]

    faces = _triangles(model.faces.cpu().numpy().astype(np.int64))
    meta = {"format": BODY_FORMAT, "rig": rig, "names": [str(s) for s in model.bone_labels],
            "parents": [int(p) for p in model.bone_parents], "labels": [str(s) for s in model.phenotype_labels],
            "anny_version": _anny_version()}
    return _Maps().eval(), meta, faces, _visible_vertices(model, faces)


def _anny_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("anny")
    except PackageNotFoundError:
        return "unknown"


def _visible_vertices(model, faces: np.ndarray) -> np.ndarray:
    """Indices of the vertices on visible faces (no mouth / eye cavities)."""
    import anny

    from gaussians.avatars._appearance import visible_face_mask

    uv = model.texture_coordinates.double().cpu().numpy()
    fuv = model.face_texture_coordinate_indices.cpu().numpy().astype(np.int64)
    if fuv.shape != faces.shape:
        return np.unique(faces)
    mask = visible_face_mask(uv[fuv].mean(axis=1), Path(anny.__file__).parent / "data")
    return np.unique(faces[mask])


def export_fit_body(path: str | os.PathLike, rig: str = "cmu_mb") -> Path:
    """Write Anny's fit body (module docstring) to ``path`` (TorchScript, ~48 MB), atomically."""
    import torch

    maps, meta, faces, visible = _live_parts(rig)
    phenotype = torch.full((1, len(meta["labels"])), 0.5, dtype=torch.float64)
    import warnings

    with warnings.catch_warnings():  # the traced maps have no data-dependent branches (tested against anny)
        warnings.simplefilter("ignore")
        traced = torch.jit.trace_module(maps, {"coefficients": (phenotype,),
                                               "rest_model": (maps.coefficients(phenotype),)}, check_trace=False)
    extra = {"meta.json": json.dumps(meta), "faces.npy": _npy(faces.astype(np.int64)),
             "visible.npy": _npy(visible.astype(np.int64))}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.jit.save(traced, str(tmp), _extra_files=extra)
    os.replace(tmp, path)
    return path


def _npy(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def _load_parts(path: str | os.PathLike):
    import io

    import torch

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such exported Anny body (write one with python -m gaussians.avatars.anny_body FILE)")
    extra = {"meta.json": "", "faces.npy": "", "visible.npy": ""}
    import warnings

    try:
        with warnings.catch_warnings():  # TorchScript is deprecated in torch 2.13 but loads everywhere torch does
            warnings.simplefilter("ignore", DeprecationWarning)
            maps = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        meta = json.loads(extra["meta.json"])
        faces = np.load(io.BytesIO(extra["faces.npy"]), allow_pickle=False)
        visible = np.load(io.BytesIO(extra["visible.npy"]), allow_pickle=False)
    except Exception as e:  # a truncated or foreign file: say which and what it should be
        raise ValueError(f"{path}: not an exported Anny fit body ({type(e).__name__}: {str(e)[:120]})") from None
    if meta.get("format") != BODY_FORMAT:
        raise ValueError(f"{path}: body format {meta.get('format')!r}, expected {BODY_FORMAT!r}")
    return maps, meta, faces, visible


class AnnyBody:
    """Anny's rest model as a torch function of the phenotype, posed by our FK and its skinning weights.

    Args:
        device: torch device of the per-vertex work (blendshapes of the fitted rows, skinning).
        source: ``None`` for the installed ``anny`` (rig ``cmu_mb``), or the path of a file written by
            ``export_fit_body``.
    """

    def __init__(self, device: str, source: str | os.PathLike | None = None):
        import torch

        self.torch = torch
        maps, meta, faces, visible = _live_parts() if source is None else _load_parts(source)
        self.maps = maps
        self.source = "anny" if source is None else str(source)
        self.device = torch.device(device)
        self.dtype = torch.float64
        self.names = list(meta["names"])
        self.parents = list(meta["parents"])
        self.labels = list(meta["labels"])
        self.faces = np.asarray(faces, np.int64)
        self.visible = np.asarray(visible, np.int64)
        m = maps.model
        on = dict(device=self.device, dtype=self.dtype)
        self.template_vertices = m.template_vertices.to(**on)
        self.blendshapes = m.blendshapes.to(**on)
        self.template_heads = m.template_bone_heads.to(**on)
        self.head_blendshapes = m.bone_heads_blendshapes.to(**on)
        self.vidx = m.vertex_bone_indices.to(self.device).long()  # (V, k)
        self.vw = m.vertex_bone_weights.to(**on)  # (V, k)
        self.to_world = torch.tensor(ANNY_TO_WORLD, **on)
        self.hips = self.names.index("Hips")
        # The same weights dense, (V, J): LBS as one matmul whose backward is one too. Gathering transforms[vidx]
        # instead makes the backward an index-accumulate of V k entries onto J = 31 bones, serialised on a GPU.
        self.weights = torch.zeros((len(self.vidx), len(self.names)), **on).scatter_add_(1, self.vidx, self.vw)
        self._bottom = torch.tensor([[0.0, 0.0, 0.0, 1.0]], **on)  # the homogeneous row, made once (no copy per call)
        self._rows_key = None

    def phenotype_tensor(self, values: "dict[str, object]"):
        """(1, P) phenotype in Anny's label order on the device; missing labels 0.5."""
        t = self.torch
        cols = [t.as_tensor(values[k], dtype=self.dtype, device=self.device).reshape(()) if k in values
                else t.tensor(0.5, dtype=self.dtype, device=self.device) for k in self.labels]
        return t.stack(cols)[None]

    def coefficients(self, phenotype):
        """(1, K) blendshape coefficients on the device (the map runs on the CPU; gradients flow through)."""
        return self.maps.coefficients(phenotype.to("cpu", self.torch.float64)).to(self.device)

    def _offset(self, v, h):
        t = self.torch
        return t.stack([-h[self.hips, 0], -v[:, 1].min(), -h[self.hips, 2]])

    def rest(self, phenotype):
        """Rest vertices (V, 3), heads (J, 3), tails (J, 3) in our world (feet on y = 0, hips above
        x = z = 0) and Anny's rest bone poses (J, 4, 4), all on the device."""
        coeffs = self.maps.coefficients(phenotype.to("cpu", self.torch.float64))
        v, h, tails, poses = (x[0].to(self.device) for x in self.maps.rest_model(coeffs))
        v, h, tails = v @ self.to_world.T, h @ self.to_world.T, tails @ self.to_world.T
        offset = self._offset(v, h)
        return v + offset, h + offset, tails + offset, poses

    def rest_rows(self, phenotype, rows):
        """Rest vertices of ``rows`` (R, 3) and heads (J, 3) in our world, as ``rest`` but only those rows
        (the feet offset from the rows' lowest point)."""
        t = self.torch
        template, blendshapes, _ = self._rows(rows)
        c = self.coefficients(phenotype)[0]
        v = (template + t.einsum("k,kvd->vd", c, blendshapes)) @ self.to_world.T
        h = (self.template_heads + t.einsum("k,kjd->jd", c, self.head_blendshapes)) @ self.to_world.T
        offset = self._offset(v, h)
        return v + offset, h + offset

    def skinning(self, heads, local_rotations):
        """FK (J, 4, 4): ``S_j = S_parent (T(h_j) R_j T(-h_j))``; the local transforms in one batch, then one
        product per joint down the chain (every op here is a kernel launch on a GPU)."""
        t = self.torch
        offsets = heads - (local_rotations @ heads[:, :, None])[:, :, 0]
        local = t.cat([t.cat([local_rotations, offsets[:, :, None]], dim=2), self._bottom.expand(len(heads), 1, 4)], dim=1)
        s = [None] * len(self.names)
        for j, p in enumerate(self.parents):
            s[j] = local[j] if p < 0 else s[p] @ local[j]
        return t.stack(s)

    def _rows(self, rows):
        """``rows``' template vertices (R, 3), blendshapes (K, R, 3) and dense weights (R, J), sliced once
        for the ``rows`` a fit reuses every iteration."""
        key = (rows.data_ptr(), len(rows))
        if self._rows_key != key:
            self._rows_key = key
            self._rows_slices = (self.template_vertices[rows], self.blendshapes[:, rows], self.weights[rows])
        return self._rows_slices

    def posed(self, verts, transforms, rows=None, normals=None):
        """LBS of vertices (V, 3) (the ``rows`` of the mesh, all when None) by transforms (J, 4, 4),
        with Anny's weights; with rest ``normals`` (V, 3) also their blended rotation (not renormalised)."""
        weights = self.weights if rows is None else self._rows(rows)[2]
        blended = (weights @ transforms.reshape(len(transforms), 16)).reshape(-1, 4, 4)  # (V, 4, 4)
        out = (blended[:, :3, :3] @ verts[:, :, None])[:, :, 0] + blended[:, :3, 3]
        if normals is None:
            return out
        return out, (blended[:, :3, :3] @ normals[:, :, None])[:, :, 0]


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m gaussians.avatars.anny_body",
                                     description="Export Anny's fit body (TorchScript) for fits where anny is not installed.")
    parser.add_argument("out", help="file to write (.pt)")
    args = parser.parse_args(argv)
    path = export_fit_body(args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
