"""Junction areas: where the travel directions of moving vehicles disperse.

On a grid of ``cell_m`` cells, each moving sample adds its weight [m] and the unit vector of its
*doubled* travel direction (so opposite directions agree: a two-way road is not a junction);
after a 3 x 3 box average, a cell with enough traffic whose mean doubled-direction vector is
shorter than ``coherence`` carries crossing or turning traffic. Those cells, closed, cleared of
specks smaller than ``min_area_m2`` and grown by one cell, are the junction areas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull


@dataclass(frozen=True)
class JunctionMask:
    """Boolean grid over the site frame: cell (r, c) covers x0 + c·cell .. , y0 + r·cell .."""

    x0: float
    y0: float
    cell: float
    grid: np.ndarray  # bool (rows, cols)
    density: np.ndarray  # float32 (rows, cols): weight [m] of moving samples per cell
    polygons: list[np.ndarray]  # outline of each junction area [m]

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where (x, y) [m] falls in a junction cell."""
        c = np.floor((np.asarray(x) - self.x0) / self.cell).astype(np.int64)
        r = np.floor((np.asarray(y) - self.y0) / self.cell).astype(np.int64)
        h, w = self.grid.shape
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out = np.zeros(np.shape(x), bool)
        out[ok] = self.grid[r[ok], c[ok]]
        return out


def _outline(component: np.ndarray, x0: float, y0: float, cell: float) -> np.ndarray:
    """Convex hull [m] of a component's cell corners."""
    r, c = np.nonzero(component)
    xs = np.concatenate([c, c + 1, c, c + 1]) * cell + x0
    ys = np.concatenate([r, r, r + 1, r + 1]) * cell + y0
    pts = np.unique(np.column_stack([xs, ys]), axis=0)
    hull = ConvexHull(pts)
    return pts[hull.vertices]


def junction_mask(x: np.ndarray, y: np.ndarray, theta: np.ndarray, w: np.ndarray, *,
                  cell_m: float = 2.0, coherence: float = 0.85, min_weight_m: float = 20.0,
                  min_area_m2: float = 16.0, window: int = 3, grow: int = 1) -> JunctionMask:
    """The junction areas of moving samples at (x, y) [m] travelling along ``theta`` [rad] with
    weights ``w`` [m] (see the module docstring)."""
    x0 = float(np.floor(x.min() / cell_m) * cell_m) - cell_m
    y0 = float(np.floor(y.min() / cell_m) * cell_m) - cell_m
    cols = int((x.max() - x0) / cell_m) + 2
    rows = int((y.max() - y0) / cell_m) + 2
    c = ((x - x0) / cell_m).astype(np.int64)
    r = ((y - y0) / cell_m).astype(np.int64)
    flat = r * cols + c
    size = rows * cols
    W = np.bincount(flat, w, size).reshape(rows, cols)
    C = np.bincount(flat, w * np.cos(2 * theta), size).reshape(rows, cols)
    S = np.bincount(flat, w * np.sin(2 * theta), size).reshape(rows, cols)
    Ws = ndimage.uniform_filter(W, window)
    Cs = ndimage.uniform_filter(C, window)
    Ss = ndimage.uniform_filter(S, window)
    with np.errstate(divide="ignore", invalid="ignore"):
        R = np.where(Ws > 0, np.hypot(Cs, Ss) / Ws, 1.0)
    busy = Ws * window * window >= min_weight_m
    grid = busy & (R < coherence)
    grid = ndimage.binary_closing(grid, np.ones((3, 3), bool))
    labels, n = ndimage.label(grid)
    polygons: list[np.ndarray] = []
    keep = np.zeros_like(grid)
    if n:
        areas = ndimage.sum(np.ones_like(grid, float), labels, np.arange(1, n + 1)) * cell_m**2
        for big in np.flatnonzero(areas >= min_area_m2) + 1:
            keep |= labels == big
    if grow > 0:
        keep = ndimage.binary_dilation(keep, np.ones((3, 3), bool), iterations=grow)
    labels, n_keep = ndimage.label(keep)
    for j in range(1, int(n_keep) + 1):
        polygons.append(_outline(labels == j, x0, y0, cell_m))
    return JunctionMask(x0, y0, cell_m, keep, W.astype(np.float32), polygons)
