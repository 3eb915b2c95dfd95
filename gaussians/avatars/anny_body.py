"""Anny's rest body as a torch function of the phenotype, for the template fit; and its export.

The fit (``gaussians.avatars.template_fit``) needs three things from Anny: the phenotype -> blendshape
coefficients map (piecewise-linear in each phenotype value, then products), the linear blendshapes
with the vertex skinning weights, and the full rest model (bone heads, tails and frames) once the shape
is known. ``AnnyBody`` takes the last from Anny itself and evaluates it on the CPU in float64 (it runs a
few times per fit, without gradient). The first, which the fit differentiates every iteration, is
``PhenotypeMap``: Anny's tables (anchors, product mask, projection) evaluated on the fit's device by
Anny's own rule, so an iteration never leaves the device (a CUDA graph can replay it); it equals
Anny's map in value and gradient (tested). The blendshapes of the vertex rows the objective sees and
the skinning run on the fit's device too.

``export_fit_body(path)`` writes the same body as one TorchScript file (the two maps traced from
Anny, its buffers, the phenotype map's tables, faces, visible vertices, joint names and parents) that
``AnnyBody(source=path)``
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

__all__ = ["AnnyBody", "PhenotypeMap", "export_fit_body", "BODY_FORMAT"]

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
    spec, tables = _phenotype_map_tables(model)
    meta = {"format": BODY_FORMAT, "rig": rig, "names": [str(s) for s in model.bone_labels],
            "parents": [int(p) for p in model.bone_parents], "labels": [str(s) for s in model.phenotype_labels],
            "anny_version": _anny_version(), "phenotype_map": spec}
    return _Maps().eval(), meta, faces, _visible_vertices(model, faces), tables


# The features Anny interpolates between anchors, in the order its phenotype map reads them; race is
# a normalised mix instead (``anny.models.phenotype.phenotype_blendshape_weights``).
_INTERPOLATED = ("age", "gender", "muscle", "weight", "height", "proportions", "cupsize", "firmness")
_RACE = ("african", "asian", "caucasian")


def _phenotype_map_tables(model) -> tuple[dict, dict]:
    """Anny's phenotype map as data: (JSON spec, {"mask": (K0, W), "projection": (K0, K) or absent})."""
    from anny.models.phenotype import PHENOTYPE_VARIATIONS

    spec = {"anchors": {f: [float(a) for a in getattr(model.anchors, f).cpu().numpy()] for f in _INTERPOLATED},
            "variations": [[f, [str(v) for v in names]] for f, names in PHENOTYPE_VARIATIONS.items()],
            "extrapolate": bool(model.extrapolate_phenotypes),
            # Local changes and facial actions are held at zero by the fit: their columns are zeros.
            "zero_columns": len(model.facial_action_labels) + 2 * len(model.local_change_labels)}
    tables = {"mask": model.stacked_phenotype_blend_shapes_mask.double().cpu().numpy()}
    if model.phenotype_blendshape_projection is not None:
        tables["projection"] = model.phenotype_blendshape_projection.double().cpu().numpy()
    return spec, tables


class PhenotypeMap:
    """Anny's phenotype -> blendshape coefficients map on any torch device: each interpolated feature's
    value spread over its two nearest anchors (clamped to their range unless Anny extrapolates), race
    as a normalised mix, then each blendshape the product of its masked variations (and Anny's
    projection onto the compact basis). Anny's rule, its values to the last bit or two (the product's
    order differs) and its gradients, with no index writes and no host round trip.

    Args:
        spec, tables: from ``_phenotype_map_tables`` (``meta.json`` and the ``.npy`` files of an export).
        labels: The phenotype labels of the input's columns; others are 0.5, as in Anny.
    """

    def __init__(self, spec: dict, tables: dict, labels: list[str], device, dtype):
        import torch

        self.torch = torch
        on = dict(device=device, dtype=dtype)
        self.labels = list(labels)
        self.extrapolate = bool(spec["extrapolate"])
        self.anchors = {f: torch.tensor(a, **on) for f, a in spec["anchors"].items()}
        self.variations = [(f, list(names)) for f, names in spec["variations"]]
        self._names = dict(self.variations)
        self.zero_columns = int(spec["zero_columns"])
        mask = torch.as_tensor(tables["mask"], **on)  # (K0, W): the variations each blendshape is a product of
        self.projection = torch.as_tensor(tables["projection"], **on) if "projection" in tables else None
        # Anny's blendshapes take at most one variation of each feature, so the product over the masked
        # variations is one per feature, each a (B, n_f) x (n_f, K0) matmul (plus 1 where the feature is not
        # in the product). torch.prod would do it in one op, but its backward asks the host whether any factor
        # is 0 (a synchronisation, which breaks a CUDA graph capture).
        self.groups = []  # (first column, column count, mask_f^T (n_f, K0), 1 where no variation of f (K0,))
        col = 0
        for _, names in self.variations:
            m = mask[:, col:col + len(names)]
            if float(m.sum(1).max()) > 1.0:
                raise ValueError("Anny's phenotype mask takes two variations of one feature; PhenotypeMap assumes one")
            self.groups.append((col, len(names), m.T.contiguous(), 1.0 - m.sum(1)))
            col += len(names)

    def _value(self, phenotype, label):
        if label in self.labels:
            return phenotype[:, self.labels.index(label)]
        return phenotype.new_full((phenotype.shape[0],), 0.5)

    def _interpolation(self, value, anchors):
        t = self.torch
        if not self.extrapolate:  # where, not clamp: a value on a bound keeps its one-sided gradient (as Anny)
            value = t.where(value < anchors[0], anchors[0], value)
            value = t.where(value > anchors[-1], anchors[-1], value)
        n = len(anchors)
        idx = t.searchsorted(anchors, value.contiguous(), side="left").clamp(1, n - 1)
        lower, upper = anchors[idx - 1], anchors[idx]
        alpha = (value - lower) / (upper - lower)
        slots = t.arange(n, device=value.device)
        return (1.0 - alpha)[:, None] * (slots == (idx - 1)[:, None]) + alpha[:, None] * (slots == idx[:, None])

    def __call__(self, phenotype):
        """(B, P) phenotype in ``labels`` order -> (B, K) coefficients."""
        t = self.torch
        weights = {}
        for f, anchors in self.anchors.items():
            w = self._interpolation(self._value(phenotype, f), anchors)
            weights.update({name: w[:, i] for i, name in enumerate(self._names[f])})
        race = t.stack([self._value(phenotype, r) for r in _RACE], dim=1)
        race = t.nan_to_num(race / race.sum(dim=1, keepdim=True), 1 / 3, 1 / 3, 1 / 3)
        weights.update({r: race[:, i] for i, r in enumerate(_RACE)})
        phens = t.stack([weights[name] for _, names in self.variations for name in names], dim=1)  # (B, W)
        coeffs = None
        for col, n, mask_t, none in self.groups:
            factor = phens[:, col:col + n] @ mask_t + none  # exact: one product by 1, the rest by 0
            coeffs = factor if coeffs is None else coeffs * factor
        if self.projection is not None:
            coeffs = coeffs @ self.projection
        if self.zero_columns:
            coeffs = t.cat([coeffs, coeffs.new_zeros((coeffs.shape[0], self.zero_columns))], dim=1)
        return coeffs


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

    maps, meta, faces, visible, tables = _live_parts(rig)
    phenotype = torch.full((1, len(meta["labels"])), 0.5, dtype=torch.float64)
    import warnings

    with warnings.catch_warnings():  # the traced maps have no data-dependent branches (tested against anny)
        warnings.simplefilter("ignore")
        traced = torch.jit.trace_module(maps, {"coefficients": (phenotype,),
                                               "rest_model": (maps.coefficients(phenotype),)}, check_trace=False)
    extra = {"meta.json": json.dumps(meta), "faces.npy": _npy(faces.astype(np.int64)),
             "visible.npy": _npy(visible.astype(np.int64))}
    extra.update({f"phenotype_{k}.npy": _npy(v) for k, v in tables.items()})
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
    extra = {"meta.json": "", "faces.npy": "", "visible.npy": "", "phenotype_mask.npy": "", "phenotype_projection.npy": ""}
    import warnings

    try:
        with warnings.catch_warnings():  # TorchScript is deprecated in torch 2.13 but loads everywhere torch does
            warnings.simplefilter("ignore", DeprecationWarning)
            maps = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        meta = json.loads(extra["meta.json"])
        faces = np.load(io.BytesIO(extra["faces.npy"]), allow_pickle=False)
        visible = np.load(io.BytesIO(extra["visible.npy"]), allow_pickle=False)
        tables = {k: np.load(io.BytesIO(extra[f"phenotype_{k}.npy"]), allow_pickle=False)
                  for k in ("mask", "projection") if extra[f"phenotype_{k}.npy"]}
    except Exception as e:  # a truncated or foreign file: say which and what it should be
        raise ValueError(f"{path}: not an exported Anny fit body ({type(e).__name__}: {str(e)[:120]})") from None
    if meta.get("format") != BODY_FORMAT:
        raise ValueError(f"{path}: body format {meta.get('format')!r}, expected {BODY_FORMAT!r}")
    return maps, meta, faces, visible, tables


def _pointer_jumps(parents: list[int]) -> list[np.ndarray]:
    """Ancestor index per joint for each round of pointer-jumping FK: round r points 2^r steps up the
    chain; slot ``J`` (the identity) is every root's parent and its own."""
    J = len(parents)
    ancestor = np.array([p if p >= 0 else J for p in parents] + [J], np.int64)
    rounds = []
    while np.any(ancestor[:J] != J):
        rounds.append(ancestor.copy())
        ancestor = ancestor[ancestor]
    return rounds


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
        maps, meta, faces, visible, tables = _live_parts() if source is None else _load_parts(source)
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
        self._eye4 = torch.eye(4, **on)[None]
        self._jumps = _pointer_jumps(self.parents)
        self._jumps = [torch.as_tensor(a, device=self.device) for a in self._jumps]
        self._rows_key = None
        # Exports before the map's tables were written fall back to the traced map on the CPU.
        self.phenotype_map = (PhenotypeMap(meta["phenotype_map"], tables, self.labels, self.device, self.dtype)
                              if "phenotype_map" in meta and "mask" in tables else None)

    def phenotype_tensor(self, values: "dict[str, object]"):
        """(1, P) phenotype in Anny's label order on the device; missing labels 0.5."""
        t = self.torch
        cols = [t.as_tensor(values[k], dtype=self.dtype, device=self.device).reshape(()) if k in values
                else t.full((), 0.5, dtype=self.dtype, device=self.device) for k in self.labels]  # no host copy
        return t.stack(cols)[None]

    def coefficients(self, phenotype):
        """(1, K) blendshape coefficients on the device (``PhenotypeMap``; for an export without its
        tables, Anny's traced map on the CPU, gradients flowing through the copies)."""
        if self.phenotype_map is not None:
            return self.phenotype_map(phenotype)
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
        """FK (J, 4, 4): ``S_j = S_parent (T(h_j) R_j T(-h_j))``, by pointer jumping: each round multiplies
        every joint's partial product by its current ancestor's, then doubles the ancestor step, so the
        whole tree takes ceil(log2(depth)) batched products (4 for Anny's cmu_mb rig) instead of one
        per joint (every op here is a kernel launch on a GPU, forward and backward)."""
        t = self.torch
        offsets = heads - (local_rotations @ heads[:, :, None])[:, :, 0]
        local = t.cat([t.cat([local_rotations, offsets[:, :, None]], dim=2), self._bottom.expand(len(heads), 1, 4)], dim=1)
        s = t.cat([local, self._eye4])  # slot J: the identity, the root's "parent"
        for ancestor in self._jumps:
            s = s[ancestor] @ s
        return s[:-1]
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
