"""Small plane-geometry helpers of lane inference: polylines by arc length, smoothing, offsets.

All coordinates are metres in the site frame (right-handed, y up); angles in radians.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d


def arc_length(xy: np.ndarray) -> np.ndarray:
    """Cumulative arc length [m] of an (n, 2) polyline (0 at its first point)."""
    if len(xy) == 0:
        return np.zeros(0)
    step = np.hypot(*np.diff(xy, axis=0).T)
    return np.r_[0.0, np.cumsum(step)]


def resample(xy: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline resampled every ``spacing`` [m] along its arc length (ends kept)."""
    s = arc_length(xy)
    if len(xy) < 2 or s[-1] <= 0:
        return xy[:1].copy()
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    q = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])])


def smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with ``sigma`` samples; ends held (``nearest``)."""
    if sigma <= 0 or len(values) < 3:
        return values.copy()
    return gaussian_filter1d(values, sigma, axis=0, mode="nearest")


def smooth_trend(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of a 1-D series with ``sigma`` samples that keeps a linear trend at
    the ends (odd reflection about the end values) instead of flattening it."""
    v = np.asarray(values, float)
    n = len(v)
    if sigma <= 0 or n < 3:
        return v.copy()
    pad = min(n - 1, int(np.ceil(4 * sigma)))
    head = 2 * v[0] - v[pad:0:-1]
    tail = 2 * v[-1] - v[-2:-pad - 2:-1]
    out = gaussian_filter1d(np.r_[head, v, tail], sigma, mode="nearest")
    return out[pad:pad + n]


def tangents(xy: np.ndarray) -> np.ndarray:
    """Unit tangent (n, 2) of a polyline (central differences)."""
    if len(xy) < 2:
        return np.tile([1.0, 0.0], (len(xy), 1))
    g = np.gradient(xy, axis=0)
    norm = np.hypot(g[:, 0], g[:, 1])
    norm[norm == 0] = 1.0
    return g / norm[:, None]


def left_normals(xy: np.ndarray) -> np.ndarray:
    """Unit normal (n, 2) pointing to the left of the travel direction (y-up frame)."""
    t = tangents(xy)
    return np.column_stack([-t[:, 1], t[:, 0]])


def offset_polygon(centre: np.ndarray, width: float) -> np.ndarray:
    """The strip of ``width`` [m] around a centre-line: (2n, 2) ring, left side then right side
    reversed (counter-clockwise for a left-to-right travel direction), not closed."""
    n = left_normals(centre)
    left = centre + n * (width / 2.0)
    right = centre - n * (width / 2.0)
    return np.vstack([right, left[::-1]])


def wrap(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to (−π, π]."""
    return np.asarray(np.pi - np.mod(np.pi - np.asarray(a, float), 2 * np.pi))


def mean_heading(xy: np.ndarray) -> float:
    """Mean travel direction [rad] of a polyline: the angle of its summed unit tangents."""
    t = tangents(xy)
    return float(np.arctan2(t[:, 1].sum(), t[:, 0].sum()))


def ray_widths(polygon: np.ndarray, points: np.ndarray, normals: np.ndarray,
               reach: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """Distances [m] from each point to ``polygon``'s boundary along +normal (left) and −normal
    (right): the nearest edge crossing on each side within ``reach``; NaN when none."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    e = b - a  # (k, 2) edges
    # point p + t n meets edge a + u e:  t n - u e = a - p
    px, py = points[:, 0][:, None], points[:, 1][:, None]
    nx, ny = normals[:, 0][:, None], normals[:, 1][:, None]
    ex, ey = e[:, 0][None, :], e[:, 1][None, :]
    rx, ry = a[:, 0][None, :] - px, a[:, 1][None, :] - py
    den = nx * (-ey) - ny * (-ex)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (rx * (-ey) - ry * (-ex)) / den
        u = (nx * ry - ny * rx) / den
    ok = (np.abs(den) > 1e-12) & (u >= 0) & (u <= 1) & (np.abs(t) <= reach)
    pos = np.where(ok & (t > 0), t, np.inf).min(axis=1)
    neg = np.where(ok & (t < 0), -t, np.inf).min(axis=1)
    pos[~np.isfinite(pos)] = np.nan
    neg[~np.isfinite(neg)] = np.nan
    return pos, neg
