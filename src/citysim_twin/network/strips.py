"""Lane polygons as measured lane strips: centre-line, width and axis, in site metres.

A CitySim lane polygon is an outline in pixels without a travel direction. :func:`lane_strip`
turns it into a :class:`LaneStrip`: the long axis (principal axis of the outline), a centre-line
sampled at cross-sections perpendicular to that axis (midpoint of each cut) and the width of each
cut [m]. :func:`group_carriageways` then collects parallel, adjacent strips into carriageways and
gives each a travel direction from right-hand traffic (a carriageway lies to the right of the road
centre when seen in its direction of travel). No SUMO here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from itertools import pairwise

import numpy as np
from shapely.geometry import LineString, Polygon

from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference

CUT_SPACING_M = 2.0
"""Spacing of the cross-sections that sample a strip's centre-line and width [m]."""
END_TRIM_FRACTION = 0.04
"""Fraction of a strip's length ignored at each end (ragged polygon ends) [-] ..."""
END_TRIM_MAX_M = 2.0
"""... but no more than this [m] (slanted end caps are dropped by :func:`_trim_ragged_ends`)."""
SUB_LANE_STRIDE = 1000
"""Strip index of lane ``j`` (from the right) of polygon ``p`` drawn several lanes wide:
``p + j * SUB_LANE_STRIDE`` (lane 0 keeps ``p``)."""
CUT_ITERATIONS = 3
"""Re-cuts perpendicular to the smoothed centre-line (curved strips converge in 2-3) [-]."""


def _fit_degree(length_m: float, n: int) -> int:
    return min(3 if length_m > 100.0 else 2, n - 1)


def _smooth_fit(points: np.ndarray, axis: np.ndarray, length_m: float, stations=None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Polynomial fit of lateral offset over station along ``axis`` (degree 2, 3 for strips
    longer than 100 m); points and unit tangents at ``stations`` = positions along ``axis`` from
    the coordinate origin (default: those of ``points``), clipped to the points' range."""
    normal = np.array([-axis[1], axis[0]])
    st = points @ axis
    lat = points @ normal
    coef = np.polyfit(st, lat, _fit_degree(length_m, len(st)))
    ss = st if stations is None else np.asarray(stations, float)
    ss = np.unique(np.clip(ss, st.min(), st.max()))
    d = np.polyval(np.polyder(coef), ss)
    tangents = axis[None, :] + d[:, None] * normal[None, :]
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    return ss[:, None] * axis + np.polyval(coef, ss)[:, None] * normal, tangents


@dataclass
class LaneStrip:
    """One lane polygon measured in site metres.

    ``outline`` (N,2) site [m]; ``axis`` unit vector of the long axis (oriented to the travel
    direction once known); ``centre`` (M,2) centre-line points ordered along ``axis``; ``widths``
    (M,) width of each cross-section [m]; ``length`` along the axis [m].
    """

    index: int
    outline: np.ndarray
    axis: np.ndarray
    centre: np.ndarray
    widths: np.ndarray
    length: float
    role: str = "approach"
    sub_lane: int = 0  # 0, or lane j (from the right) of a polygon drawn several lanes wide

    @property
    def polygon(self) -> int:
        """The lane polygon this strip measures (its index without the sub-lane part)."""
        return self.index - self.sub_lane * SUB_LANE_STRIDE

    @property
    def width(self) -> float:
        """Mean measured width [m]."""
        return float(np.mean(self.widths))

    @property
    def midpoint(self) -> np.ndarray:
        return self.centre[len(self.centre) // 2]

    def patch_centre(self) -> np.ndarray:
        """Centre-line points for a lane shape: every other measured cross-section midpoint
        (~4 m apart) plus both ends, so that the samples in between test the fit."""
        keep = list(range(0, len(self.centre), 2))
        if keep[-1] != len(self.centre) - 1:
            keep.append(len(self.centre) - 1)
        return self.centre[keep]

    def oriented(self, direction: np.ndarray) -> LaneStrip:
        """The strip with ``axis`` and ``centre`` ordered along ``direction`` (travel)."""
        if float(np.dot(self.axis, direction)) >= 0:
            return self
        return replace(self, axis=-self.axis, centre=self.centre[::-1].copy(),
                       widths=self.widths[::-1].copy())


def _valid_polygon(outline: np.ndarray) -> Polygon:
    poly = Polygon(outline)
    if not poly.is_valid:
        poly = poly.buffer(0)
        if poly.geom_type == "MultiPolygon":
            poly = max(poly.geoms, key=lambda g: g.area)
    return poly


RAGGED_RATIO = 0.75
"""An end cross-section narrower than this fraction of its inner neighbour cuts a slanted
polygon end (not the lane) and is dropped [-]."""


def _trim_ragged_ends(centres: np.ndarray, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop cross-sections at either end that cut across a slanted polygon end: each is much
    narrower than the next one inwards (a lane narrows gradually, an end cap abruptly)."""
    lo, hi = 0, len(widths)
    while hi - lo > 3 and widths[lo] < RAGGED_RATIO * widths[lo + 1]:
        lo += 1
    while hi - lo > 3 and widths[hi - 1] < RAGGED_RATIO * widths[hi - 2]:
        hi -= 1
    return centres[lo:hi], widths[lo:hi]


def _cross_sections(poly: Polygon, bases: np.ndarray, normals: np.ndarray, reach: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints (M,2) and lengths (M,) of the polygon's cuts through ``bases`` along
    ``normals`` (the longest piece of each cut); cuts that miss the polygon are dropped."""
    centres, widths = [], []
    for base, normal in zip(bases, normals, strict=True):
        cut = LineString([base - reach * normal, base + reach * normal]).intersection(poly)
        if cut.is_empty:
            continue
        segs = list(cut.geoms) if hasattr(cut, "geoms") else [cut]
        seg = max(segs, key=lambda g: g.length)
        if seg.length <= 0:
            continue
        centres.append(np.asarray(seg.coords).mean(axis=0))
        widths.append(seg.length)
    return np.asarray(centres).reshape(-1, 2), np.asarray(widths)


def lane_strip(index: int, outline_site: np.ndarray, *, spacing: float = CUT_SPACING_M,
               role: str = "approach") -> LaneStrip:
    """Measure one polygon (site metres): long axis, centre-line, widths."""
    pts = np.asarray(outline_site, float)
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean, full_matrices=False)
    axis = vt[0] / np.linalg.norm(vt[0])
    if axis[0] < 0 or (axis[0] == 0 and axis[1] < 0):  # deterministic sign before orientation
        axis = -axis
    normal = np.array([-axis[1], axis[0]])
    along = (pts - mean) @ axis
    lo, hi = float(along.min()), float(along.max())
    length = hi - lo
    poly = _valid_polygon(pts)
    trim = min(END_TRIM_FRACTION * length, END_TRIM_MAX_M)
    n_cuts = max(3, math.floor((length - 2 * trim) / spacing) + 1)
    stations = np.linspace(lo + trim, hi - trim, n_cuts)
    reach = float(np.abs((pts - mean) @ normal).max()) + 10.0
    bases = mean + stations[:, None] * axis
    centres, widths = _cross_sections(poly, bases, np.tile(normal, (len(bases), 1)), reach)
    for _ in range(CUT_ITERATIONS):
        if len(centres) < 4:
            break
        # cut again perpendicular to the local direction of a smooth fit of the last centre-line
        # (a curved ramp cut across a straight axis would look too wide and off-centre)
        smooth, tangents = _smooth_fit(centres, axis, length, stations + float(mean @ axis))
        normals = np.c_[-tangents[:, 1], tangents[:, 0]]
        centres, widths = _cross_sections(poly, smooth, normals, reach)
    centres, widths = _trim_ragged_ends(centres, widths)
    if len(centres) < 2:
        raise UserInputError(f"lane polygon {index}: too small or degenerate to measure")
    return LaneStrip(index, pts, axis, np.asarray(centres), np.asarray(widths), length, role)


def strips_from_pixels(polygons_px: list[np.ndarray], georef: Georeference,
                       indices: list[int] | None = None, roles: dict[int, str] | None = None
                       ) -> list[LaneStrip]:
    """Measure the given polygons (pixels) in the site frame of ``georef``."""
    roles = roles or {}
    out = []
    for i in (range(len(polygons_px)) if indices is None else indices):
        p = np.asarray(polygons_px[i], float).reshape(-1, 2)
        x, y = georef.px_to_site(p[:, 0], p[:, 1])
        out.append(lane_strip(i, np.c_[x, y], role=roles.get(i, "approach")))
    return out


def check_inside_frame(polygons_px: list[np.ndarray], frame_size_px: tuple[int, int],
                       source: str, tolerance_px: float = 2.0) -> None:
    """Raise :class:`UserInputError` naming every polygon with vertices outside the image."""
    w, h = frame_size_px
    bad = []
    for i, p in enumerate(polygons_px):
        p = np.asarray(p, float).reshape(-1, 2)
        if (p[:, 0].min() < -tolerance_px or p[:, 1].min() < -tolerance_px
                or p[:, 0].max() > w + tolerance_px or p[:, 1].max() > h + tolerance_px):
            bad.append(f"lane {i} (x {p[:, 0].min():.0f}..{p[:, 0].max():.0f}, "
                       f"y {p[:, 1].min():.0f}..{p[:, 1].max():.0f})")
    if bad:
        raise UserInputError(
            f"{source}: lane polygon(s) outside the {w}x{h} px drone frame: " + "; ".join(bad)
        )


@dataclass
class Carriageway:
    """Parallel adjacent lane strips with one travel direction.

    ``strips`` ordered from the rightmost lane (SUMO lane index 0) to the leftmost, all oriented
    along ``direction`` (unit vector of travel, site frame).
    """

    strips: list[LaneStrip]
    direction: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def indices(self) -> list[int]:
        return [s.index for s in self.strips]

    @property
    def normal_left(self) -> np.ndarray:
        """Unit vector pointing to the left of the travel direction."""
        return np.array([-self.direction[1], self.direction[0]])

    def lateral(self, point: np.ndarray) -> float:
        """Signed offset of a point to the left of the carriageway's reference line [m]."""
        return float(np.dot(np.asarray(point) - self.origin, self.normal_left))

    @property
    def origin(self) -> np.ndarray:
        return np.mean([s.midpoint for s in self.strips], axis=0)

    def borders(self) -> tuple[float, float]:
        """(right, left) lateral extent of the lanes around :attr:`origin` [m]."""
        lats = [self.lateral(s.midpoint) for s in self.strips]
        right = min(lat - s.width / 2 for lat, s in zip(lats, self.strips, strict=True))
        left = max(lat + s.width / 2 for lat, s in zip(lats, self.strips, strict=True))
        return right, left

    @property
    def centre_point(self) -> np.ndarray:
        """A point on the carriageway centre (middle of its outer borders)."""
        right, left = self.borders()
        return self.origin + 0.5 * (right + left) * self.normal_left

    def end_station(self, towards: np.ndarray) -> float:
        """Farthest extent of the lanes along ``direction`` measured from :attr:`origin` [m]."""
        return max(float(np.dot(s.outline - self.origin, self.direction).max())
                   for s in self.strips)

    def start_station(self) -> float:
        return min(float(np.dot(s.outline - self.origin, self.direction).min())
                   for s in self.strips)


def group_carriageways(strips: list[LaneStrip], *, angle_tol_deg: float = 12.0,
                       gap_m: float = 1.5) -> list[list[LaneStrip]]:
    """Cluster strips into carriageways: parallel axes, overlapping along the axis, and lateral
    gaps between neighbouring lanes below ``gap_m`` [m]. Each group is ordered by lateral
    position (left to right across the axis normal); directions are not assigned here."""
    remaining = sorted(strips, key=lambda s: s.index)
    groups: list[list[LaneStrip]] = []
    cos_tol = math.cos(math.radians(angle_tol_deg))
    while remaining:
        seed = remaining.pop(0)
        family = [seed] + [s for s in remaining
                           if abs(float(np.dot(s.axis, seed.axis))) >= cos_tol
                           and _overlap_fraction(seed, s, seed.axis) >= 0.3]
        normal = np.array([-seed.axis[1], seed.axis[0]])
        family.sort(key=lambda s: float(np.dot(s.midpoint, normal)))
        # split the family where the lateral gap is large or the strips do not overlap along the axis
        current = [family[0]]
        members = [current]
        for prev, s in pairwise(family):
            lat_gap = (float(np.dot(s.midpoint - prev.midpoint, normal))
                       - 0.5 * (s.width + prev.width))
            if lat_gap > gap_m or _overlap_fraction(prev, s, seed.axis) < 0.3:
                current = [s]
                members.append(current)
            else:
                current.append(s)
        # keep only the group holding the seed; the others are re-clustered later
        mine = next(g for g in members if seed in g)
        groups.append(mine)
        remaining = [s for s in remaining if s not in mine]
    return groups


def _span(strip: LaneStrip, axis: np.ndarray) -> tuple[float, float]:
    proj = strip.outline @ axis
    return float(proj.min()), float(proj.max())


def _overlap_fraction(a: LaneStrip, b: LaneStrip, axis: np.ndarray) -> float:
    """Overlap of two strips along ``axis`` as a fraction of the shorter one [-]."""
    a0, a1 = _span(a, axis)
    b0, b1 = _span(b, axis)
    return (min(a1, b1) - max(a0, b0)) / max(1e-9, min(a1 - a0, b1 - b0))


def orient_right_hand(group: list[LaneStrip], road_centre: np.ndarray) -> Carriageway:
    """Carriageway from a lateral group: travel direction such that the group lies to the
    right of ``road_centre`` (right-hand traffic); lanes ordered right (index 0) to left.
    The carriageway axis is the length-weighted mean of its strips' axes."""
    ref = max(group, key=lambda s: s.length).axis
    axis = sum((s.length * (s.axis if float(s.axis @ ref) >= 0 else -s.axis) for s in group), np.zeros(2))
    axis = axis / np.linalg.norm(axis)
    mid = np.mean([s.midpoint for s in group], axis=0)
    offset = mid - road_centre
    # right of direction d means cross(d, offset) < 0
    cross = axis[0] * offset[1] - axis[1] * offset[0]
    direction = axis if cross < 0 else -axis
    strips = [s.oriented(direction) for s in group]
    left = np.array([-direction[1], direction[0]])
    strips.sort(key=lambda s: float(np.dot(s.midpoint, left)))
    return Carriageway(strips, direction)
