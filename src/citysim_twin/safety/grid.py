"""The heat grid of conflict maps: square cells [m] over a track table's extent.

The analysis (track density behind the maps), the plots and the observed-vs-simulated
comparison all bin points on this one grid, so it lives below all three.
"""

from __future__ import annotations

import numpy as np


def heat_edges(extent, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Bin edges [m] of the heat grid covering ``extent``."""
    xmin, xmax, ymin, ymax = extent
    nx = max(1, int(np.ceil((xmax - xmin) / cell_m)))
    ny = max(1, int(np.ceil((ymax - ymin) / cell_m)))
    return xmin + cell_m * np.arange(nx + 1), ymin + cell_m * np.arange(ny + 1)


def heat_grid(x, y, extent, cell_m: float) -> np.ndarray:
    """Counts per cell (shape ny, nx) of points x, y [m] on the grid of :func:`heat_edges`."""
    ex, ey = heat_edges(extent, cell_m)
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    counts, _, _ = np.histogram2d(y[ok], x[ok], bins=[ey, ex])
    return counts
