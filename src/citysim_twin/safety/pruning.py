"""Spatial pruning: which pairs of boxes are worth an exact test (vectorised, no Python loops).

* :func:`overlapping_pairs` — all pairs of axis-aligned rectangles that overlap and share a
  group (e.g. the same frame): sweep-and-prune along x on keys sorted by (group, x_min).
* :func:`expand_ranges` — the ``np.repeat`` idiom that turns variable-length ranges into index
  arrays (used by the pair joins here and in :mod:`citysim_twin.safety.pet`).
* :func:`swept_aabb` — the axis-aligned bounds of a box translating for a given time: the union of
  its bounds at the start and at the end (exact for a translating convex shape).
"""

from __future__ import annotations

import numpy as np


def box_half_extents(cos_h, sin_h, half_length, half_width) -> tuple[np.ndarray, np.ndarray]:
    """Half extents [m] along x and y of rotated boxes' axis-aligned bounds."""
    ac, as_ = np.abs(cos_h), np.abs(sin_h)
    return half_length * ac + half_width * as_, half_length * as_ + half_width * ac


def swept_aabb(x, y, ex, ey, dx, dy) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bounds (xmin, xmax, ymin, ymax) [m] of a box with half extents ex, ey moved by (dx, dy)."""
    return (
        x - ex + np.minimum(dx, 0.0), x + ex + np.maximum(dx, 0.0),
        y - ey + np.minimum(dy, 0.0), y + ey + np.maximum(dy, 0.0),
    )


def expand_ranges(starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For ranges ``[starts[k], starts[k] + counts[k])``: (owner k, index) of every element."""
    counts = np.asarray(counts, np.int64)
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(counts)), counts)
    if total == 0:
        return owner, np.zeros(0, np.int64)
    offsets = np.cumsum(counts) - counts
    within = np.arange(total, dtype=np.int64) - np.repeat(offsets, counts)
    return owner, np.repeat(np.asarray(starts, np.int64), counts) + within


def overlapping_pairs(group, xmin, xmax, ymin, ymax) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), i ≠ j, of rectangles in the same ``group`` whose bounds overlap.

    Each unordered pair appears once. ``group`` is an integer array (frame, cell, ...).
    """
    group = np.asarray(group, np.int64)
    n = len(group)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.lexsort((xmin, group))
    g, x0, x1 = group[order], xmin[order] , xmax[order]
    # one sortable float key: group offset + x; the offset exceeds any x span
    span = float(np.max(xmax) - np.min(xmin)) + 1.0
    base = float(np.min(xmin))
    gi = (g - g.min()).astype(np.float64)
    key = gi * span + (x0 - base)
    end = np.searchsorted(key, gi * span + (x1 - base), side="right")
    start = np.arange(n) + 1
    counts = np.maximum(end - start, 0)
    owner, other = expand_ranges(start, counts)
    i, j = order[owner], order[other]
    keep = (ymin[j] <= ymax[i]) & (ymin[i] <= ymax[j]) & (group[i] == group[j])
    return i[keep], j[keep]
