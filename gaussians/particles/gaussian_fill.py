"""Interior filling from the Gaussians alone (no mesh): a density grid plus bounded ray parity.

A trained 3DGS avatar or object is a shell of Gaussians with nothing inside. To simulate it as a
solid, the cells of the world-aligned lattice ``cell = floor(x / spacing)`` that lie inside the
shell get interior particles:

1. **Density grid.** Gaussians with opacity >= ``min_opacity`` mark the cells their
   ``splat_sigma``-sigma ellipsoid covers (``shell``; small Gaussians just their mean's cell). The shell is closed by ``close_cells`` steps of 6-neighbour dilation, so gaps
   between sparse Gaussians up to ~``2 * close_cells`` cells wide do not leak.
2. **Flood fill.** Empty cells that no empty path links to the border of the grid are inside.
   This is exact when the closed shell is watertight; a remaining hole lets the flood into that
   part of the body, which step 3 then recovers.
3. **Ray parity.** From every empty cell, six axis-aligned rays count how often they enter the
   closed shell within ``max_ray_cells`` cells (the search radius is bounded, and the counting is
   vectorised with cumulative sums over the grid: O(cells), it cannot hang). A ray that enters an
   odd number of times starts inside. A cell is inside when at least ``min_votes`` of the six
   rays say so (a majority vote is robust to the remaining holes and to open necklines). Rays
   that graze a bumpy shell can flip cells just outside it; those touch an outside cell, which a
   true inside cell never does, so up to ``peel_cells`` such layers are taken back.
4. **Give back the dilation.** The inner layers that dilation took are returned to the interior
   (inside cells grown back by ``close_cells`` steps, never into a cell holding a Gaussian).

Interior particles sit at the centres of the inside cells that hold no Gaussian. Volumes follow
``gaussians._lattice.cell_volumes``: a particle's volume is its share of its cell's
``spacing^3 * fraction``, with fraction 1 for inside cells and for Gaussian cells whose six
neighbours are all inside or shell, and 0.5 for the other shell cells (a surface cuts them).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from gaussians.core.types import GaussianCloud
from gaussians.particles.lattice import cell_volumes

__all__ = ["GaussianFill", "fill_from_gaussians"]

logger = logging.getLogger(__name__)

_MAX_CELLS = 6.0e7


@dataclass
class GaussianFill:
    """The result of ``fill_from_gaussians``.

    Attributes:
        interior: Interior particle positions (cell centres) [m], shape (M, 3), float32.
        volumes: Rest volume [m^3] of the N used Gaussians followed by the M interior particles,
            shape (N + M,), float32 (the Gaussians in ``used`` order).
        used: Indices of the Gaussians that took part (opacity >= ``min_opacity``), shape (N,), int64.
        shell_cells: Number of lattice cells holding a used Gaussian.
        inside_cells: Number of inside cells (including the dilation given back).
        seconds: Wall time of the fill [s].
        spacing: The lattice spacing [m].
        origin_cell: Lattice index of grid cell (0, 0, 0), shape (3,), int64.
        inside_mask: Inside cells, a bool grid.
        full_mask: Cells counted fully inside for the volumes (inside, or a shell cell whose six
            neighbours are all inside or shell), a bool grid of the same shape.
        shell_mask: Cells holding a used Gaussian, a bool grid of the same shape.
    """

    interior: np.ndarray
    volumes: np.ndarray
    used: np.ndarray
    shell_cells: int
    inside_cells: int
    seconds: float
    spacing: float
    origin_cell: np.ndarray
    inside_mask: np.ndarray
    full_mask: np.ndarray
    shell_mask: np.ndarray

    def _lookup(self, mask: np.ndarray, cells: np.ndarray) -> np.ndarray:
        q = np.asarray(cells, np.int64) - self.origin_cell
        ok = np.all((q >= 0) & (q < mask.shape), axis=1)
        out = np.zeros(len(q), bool)
        out[ok] = mask[q[ok, 0], q[ok, 1], q[ok, 2]]
        return out

    def inside_fraction(self, cells: np.ndarray) -> np.ndarray:
        """Volume fraction of lattice cells (C, 3) int: 1 for inside / full cells, 0.5 for the
        other cells holding a Gaussian (and for any cell off the grid, which holds none), (C,)."""
        return np.where(self._lookup(self.full_mask, cells) | self._lookup(self.inside_mask, cells), 1.0, 0.5)

    def contains(self, points: np.ndarray, include_shell: bool = False) -> np.ndarray:
        """Whether points [m] (P, 3) fall in an inside cell (or, with ``include_shell``, in a cell
        holding a Gaussian), shape (P,), bool."""
        cells = np.floor(np.asarray(points, np.float64).reshape(-1, 3) / self.spacing)
        out = self._lookup(self.inside_mask, cells)
        return out | self._lookup(self.shell_mask, cells) if include_shell else out

    def surrounded(self, points: np.ndarray, max_m: float) -> np.ndarray:
        """Whether all six axis rays from each point [m] (P, 3) meet a cell holding a Gaussian
        within ``max_m`` [m], shape (P,), bool (a local "inside" for points on a thin limb's axis)."""
        cells = np.floor(np.asarray(points, np.float64).reshape(-1, 3) / self.spacing).astype(np.int64)
        n = max(1, int(np.ceil(max_m / self.spacing)))
        out = np.ones(len(cells), bool)
        for axis in range(3):
            for sign in (-1, 1):
                step = np.zeros(3, np.int64)
                step[axis] = sign
                hit = np.zeros(len(cells), bool)
                for k in range(n + 1):
                    hit |= self._lookup(self.shell_mask, cells + k * step)
                out &= hit
        return out


def _dilate(mask: np.ndarray, steps: int) -> np.ndarray:
    """6-neighbour binary dilation, ``steps`` times (cells beyond the border count as empty)."""
    out = mask.copy()
    for _ in range(steps):
        grown = out.copy()
        grown[1:] |= out[:-1]
        grown[:-1] |= out[1:]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        grown[:, :, 1:] |= out[:, :, :-1]
        grown[:, :, :-1] |= out[:, :, 1:]
        out = grown
    return out


def _footprint_points(cloud: GaussianCloud, spacing: float, sigma: float, max_per_axis: int = 6) -> np.ndarray:
    """Points [m] (M, 3) covering each Gaussian's ``sigma``-sigma ellipsoid at about half-cell steps
    (Gaussians smaller than half a cell give none: their mean is enough). At most
    ``(2 max_per_axis + 1)^3`` points per Gaussian, grouped by stencil size so it stays vectorised."""
    if sigma <= 0.0 or len(cloud) == 0:
        return np.zeros((0, 3))
    reach = sigma * cloud.scales.astype(np.float64)  # (N, 3) semi-axes [m]
    steps = np.clip(np.ceil(reach / (0.5 * spacing)), 0, max_per_axis).astype(np.int64)  # stencil half-width per axis
    big = np.flatnonzero(steps.max(axis=1) > 0)
    if big.size == 0:
        return np.zeros((0, 3))
    rot = cloud.rotations.astype(np.float64)
    out = []
    keys, inverse = np.unique(steps[big], axis=0, return_inverse=True)
    for g, (a, b, c) in enumerate(keys):  # a few dozen stencil shapes at most
        rows = big[inverse.ravel() == g]
        u = np.stack(np.meshgrid(*[np.arange(-n, n + 1) / max(n, 1) for n in (a, b, c)], indexing="ij"), -1).reshape(-1, 3)
        u = u[np.einsum("ij,ij->i", u, u) <= 1.0 + 1e-9]  # inside the unit ball
        local = u[None] * reach[rows, None, :]  # (R, S, 3) in each Gaussian's frame
        out.append((np.einsum("rij,rsj->rsi", rot[rows], local) + cloud.means[rows, None].astype(np.float64)).reshape(-1, 3))
    return np.concatenate(out)


def _ray_votes(shell: np.ndarray, max_ray_cells: int) -> np.ndarray:
    """Per cell, how many of the six axis rays enter ``shell`` an odd number of times within
    ``max_ray_cells`` cells, shape = shell.shape, uint8."""
    votes = np.zeros(shell.shape, np.uint8)
    r = int(max_ray_cells)
    for axis in range(3):
        occ = np.moveaxis(shell, axis, -1)
        n = occ.shape[-1]
        prev = np.concatenate([np.zeros_like(occ[..., :1]), occ[..., :-1]], axis=-1)
        nxt = np.concatenate([occ[..., 1:], np.zeros_like(occ[..., :1])], axis=-1)
        starts = (occ & ~prev).astype(np.int32)  # a +axis ray enters the shell here
        ends = (occ & ~nxt).astype(np.int32)  # a -axis ray enters the shell here
        cs_s = np.concatenate([np.zeros_like(starts[..., :1]), np.cumsum(starts, axis=-1)], axis=-1)  # cs[i] = sum [0, i)
        cs_e = np.concatenate([np.zeros_like(ends[..., :1]), np.cumsum(ends, axis=-1)], axis=-1)
        i = np.arange(n)
        hi = np.minimum(i + r, n - 1)
        lo = np.maximum(i - r, 0)
        forward = cs_s[..., hi + 1] - cs_s[..., i + 1]  # starts in (i, i + r]
        backward = cs_e[..., i] - cs_e[..., lo]  # ends in [i - r, i)
        votes += np.moveaxis((forward % 2 == 1).astype(np.uint8) + (backward % 2 == 1).astype(np.uint8), -1, axis)
    return votes


def fill_from_gaussians(
    cloud: GaussianCloud,
    spacing_m: float,
    min_opacity: float = 0.05,
    close_cells: int = 1,
    min_votes: int = 4,
    max_ray_m: float | None = None,
    peel_cells: int = 2,
    splat_sigma: float = 1.5,
) -> GaussianFill:
    """Interior particles of a closed shell of Gaussians (method in the module docstring).

    Args:
        cloud: The Gaussians, N0 of them, in the frame to be filled [m].
        spacing_m: Lattice spacing and volume cell size [m] > 0.
        min_opacity: Gaussians below this opacity are ignored (floaters, transparent fuzz).
        close_cells: Dilation steps that close holes in the shell (0-3).
        min_votes: Rays (of 6) that must find the cell inside (1-6).
        max_ray_m: Search radius of the rays [m]; None = the whole grid. A bound keeps far-away
            floaters from flipping the parity of cells inside.
        peel_cells: Layers of inside cells touching an outside cell that are taken back (0-4).
        splat_sigma: A Gaussian marks the cells its ``splat_sigma``-sigma ellipsoid covers, not
            only its mean's (0 = means only): a sparse trained shell of large Gaussians then
            closes as its footprints do.

    Returns:
        The interior positions and volumes (see ``GaussianFill``).

    Raises:
        ValueError: for a bad argument, a cloud without Gaussians above ``min_opacity``, or a
            lattice over 6e7 cells (the message gives the cell count and the spacing).
    """
    t0 = time.perf_counter()
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be a positive number of metres, got {spacing_m}")
    if not 0.0 <= min_opacity < 1.0:
        raise ValueError(f"min_opacity must be in [0, 1), got {min_opacity}")
    if not (isinstance(close_cells, (int, np.integer)) and 0 <= close_cells <= 3):
        raise ValueError(f"close_cells must be an integer in [0, 3], got {close_cells}")
    if not (isinstance(min_votes, (int, np.integer)) and 1 <= min_votes <= 6):
        raise ValueError(f"min_votes must be an integer in [1, 6], got {min_votes}")
    if not (isinstance(peel_cells, (int, np.integer)) and 0 <= peel_cells <= 4):
        raise ValueError(f"peel_cells must be an integer in [0, 4], got {peel_cells}")
    if not (np.isfinite(splat_sigma) and 0.0 <= splat_sigma <= 3.0):
        raise ValueError(f"splat_sigma must be in [0, 3], got {splat_sigma}")
    if max_ray_m is not None and not (np.isfinite(max_ray_m) and max_ray_m > 0):
        raise ValueError(f"max_ray_m must be a positive number of metres or None, got {max_ray_m}")
    s = float(spacing_m)
    used = np.flatnonzero((cloud.opacities >= min_opacity) & np.all(np.isfinite(cloud.means), axis=1))
    if used.size == 0:
        raise ValueError(f"cloud must have Gaussians with opacity >= min_opacity={min_opacity}, got none of {len(cloud)}")
    means = cloud.means[used].astype(np.float64)
    footprint = _footprint_points(cloud.subset(used), s, splat_sigma)
    cells = np.floor(np.concatenate([means, footprint]) / s).astype(np.int64)
    pad = close_cells + 2
    lo = cells.min(axis=0) - pad
    shape = cells.max(axis=0) - lo + pad + 1
    n_cells = float(np.prod(shape.astype(np.float64)))
    if n_cells > _MAX_CELLS:
        raise ValueError(f"spacing_m must give at most {_MAX_CELLS:.0e} lattice cells over the cloud, got {n_cells:.3g} "
                         f"(grid {tuple(int(v) for v in shape)}) for {s} m; raise spacing_m or drop far floaters")
    local = cells - lo
    shell = np.zeros(tuple(int(v) for v in shape), bool)
    shell[local[:, 0], local[:, 1], local[:, 2]] = True

    closed = _dilate(shell, close_cells)
    # (a) Flood fill: the cells no empty path links to the grid border are inside (exact when the
    # closed shell is watertight; a hole lets the flood into that part of the body).
    from scipy import ndimage

    labels, _ = ndimage.label(~closed)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(), labels[:, :, [0, -1]].ravel()]))
    enclosed = ~closed & ~np.isin(labels, border[border > 0])
    # (b) Ray parity for the parts a hole opened to the flood.
    max_ray_cells = int(shape.max()) if max_ray_m is None else max(1, int(np.ceil(max_ray_m / s)))
    inside = (_ray_votes(closed, max_ray_cells) >= min_votes) & ~closed
    # Rays grazing a bumpy shell can flip the parity of cells just outside it. A true inside cell
    # touches only the shell and other inside cells, so peel the inside cells that touch an
    # outside cell (a bounded number of layers: a leak through a hole costs at most that many).
    outside = ~inside & ~closed & ~enclosed
    for _ in range(peel_cells):
        touching = _dilate(outside, 1) & inside & ~enclosed
        if not touching.any():
            break
        inside &= ~touching
        outside |= touching
    inside |= enclosed
    if close_cells:
        inside = (_dilate(inside, close_cells) & ~shell) | inside
    interior = ((np.argwhere(inside) + lo) + 0.5) * s

    solid = inside | shell
    full = solid.copy()  # shell cells with all six neighbours solid are fully inside
    full[1:-1, 1:-1, 1:-1] &= (solid[:-2, 1:-1, 1:-1] & solid[2:, 1:-1, 1:-1] & solid[1:-1, :-2, 1:-1]
                               & solid[1:-1, 2:, 1:-1] & solid[1:-1, 1:-1, :-2] & solid[1:-1, 1:-1, 2:])
    full[[0, -1]] = False
    full[:, [0, -1]] = False
    full[:, :, [0, -1]] = False
    result = GaussianFill(interior.astype(np.float32), np.zeros(0, np.float32), used, int(shell.sum()),
                          int(inside.sum()), 0.0, s, lo, inside, full, shell)
    positions = np.concatenate([means, interior]).astype(np.float32)
    result.volumes = cell_volumes(positions, s, result.inside_fraction)
    result.seconds = time.perf_counter() - t0
    logger.info("filled %d Gaussians (of %d) at %.4f m: %d shell cells, %d interior particles, volume %.4f m^3, %.2f s",
                len(used), len(cloud), s, result.shell_cells, len(interior), float(result.volumes.astype(np.float64).sum()),
                result.seconds)
    return result
