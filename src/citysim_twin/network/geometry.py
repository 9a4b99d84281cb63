"""Polyline geometry shared by lane refinement and lane counting, in SUMO net coordinates [m].

:func:`nearest_on_polyline` projects points onto a lane shape; :func:`strip_in_net` puts a
measured lane polygon (:class:`~citysim_twin.network.strips.LaneStrip`) into net coordinates;
:data:`DIRECTION_TOL_DEG` is how far a lane's direction may differ from a polygon's to match.
Both :mod:`~citysim_twin.network.refine` and :mod:`~citysim_twin.network.lane_counts` use them,
so they live here, below both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from citysim_twin.geo import Georeference
from citysim_twin.network.strips import LaneStrip

DIRECTION_TOL_DEG = 30.0
"""A SUMO lane runs "the same way" as a polygon when their directions differ by less than this [°]."""


@dataclass
class PolylineHit:
    """Nearest point of a polyline to each query point."""

    distance: np.ndarray   # (M,) [m]
    station: np.ndarray    # (M,) arc length along the polyline [m]
    tangent: np.ndarray    # (M,2) unit direction of the nearest segment
    interior: np.ndarray   # (M,) bool: the foot is not clamped to an end of the polyline
    foot: np.ndarray       # (M,2)


def nearest_on_polyline(points: np.ndarray, line: np.ndarray) -> PolylineHit:
    """Vectorised point-to-polyline projection."""
    a, b = line[:-1], line[1:]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    seg_len = np.where(seg_len > 1e-12, seg_len, 1e-12)
    rel = points[:, None, :] - a[None, :, :]
    t = np.einsum("mkd,kd->mk", rel, ab) / seg_len[None, :] ** 2
    tc = np.clip(t, 0.0, 1.0)
    foot = a[None] + tc[..., None] * ab[None]
    dist = np.linalg.norm(points[:, None, :] - foot, axis=2)
    k = np.argmin(dist, axis=1)
    m = np.arange(len(points))
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    station = cum[k] + tc[m, k] * seg_len[k]
    interior = ~(((k == 0) & (t[m, k] < 0)) | ((k == len(ab) - 1) & (t[m, k] > 1)))
    return PolylineHit(dist[m, k], station, ab[k] / seg_len[k, None], interior, foot[m, k])


def strip_in_net(strip: LaneStrip, georef: Georeference, thinned: bool = False
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(centre points (M,2), axis direction) of a strip in net coordinates: the measured
    cross-section midpoints, or (``thinned``) the thinned centre-line used for patching."""
    pts = strip.patch_centre() if thinned else strip.centre
    x, y = georef.site_to_sumo(pts[:, 0], pts[:, 1])
    c = np.c_[x, y]
    d = c[-1] - c[0]
    return c, d / np.linalg.norm(d)
