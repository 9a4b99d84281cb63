"""Inferred lanes against reference lane polygons (a CitySim lane file).

The reference set is every polygon outside the junction areas (role other than ``junction``)
that the recording travels (at least ``min_vehicles`` moving vehicles with that laneId). Each
inferred centre-line is sampled every metre; a sample *belongs* to the polygon that contains it.

* **junction areas** (:func:`junction_areas`): the lane file's own junction polygons, or, when it
  draws none, the inferred junction areas. Lanes are inferred outside them, so each reference
  polygon is clipped by them into *pieces*; pieces shorter than :data:`MIN_PIECE_M` (slivers at a
  junction's edge) do not count, and a polygon with no piece that long counts whole, as does
  an *area* (below: its length is no lane length, clipped or not);
* a polygon is **matched** when each of its pieces is covered, for at least ``min_coverage`` of
  the piece's length (length of a strip of its area and perimeter), by one inferred lane's
  samples inside it (a through polygon crossing a junction: one lane on each side);
* the **annotated extent** is the convex hull of all the file's polygons: an inferred lane with
  less than :data:`MIN_PIECE_M` of its centre-line inside it is *beyond the extent* (traffic the
  reference does not cover, reported apart); any other lane is **without polygon** when fewer
  than half of its samples inside the extent lie in a polygon;
* polygons more than :data:`AREA_FACTOR` times as wide as the median are *areas*; offsets and
  width errors are over the other (lane-shaped) polygons, the areas' reported beside;
* at each sample of a matched lane inside its polygon (away from the polygon's ends), rays
  along the lane's normal meet the polygon's sides at ``dl`` (left) and ``dr`` (right): the
  **offset** is ``|dl − dr| / 2`` (centre-line to the polygon's middle) and the polygon's local
  width ``dl + dr``; the **width error** of a match is ``|inferred width − median local width|``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely import contains_xy
from shapely.geometry import MultiPoint, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from citysim_twin.lane_inference.geometry import left_normals, ray_widths, resample
from citysim_twin.lane_inference.infer import InferredLane

AREA_FACTOR = 1.5
"""A polygon wider (area / length) than this times the median reference polygon is an *area*
(a right-turn channel island, a ramp taper or gore), not a lane: it counts for matching, but its
offset and width error are reported apart (traffic shows a lane in it, not its outline)."""

MIN_PIECE_M = 10.0
"""A reference polygon's piece outside the junction areas counts when at least this long [m]
(strip length); inferred lanes are kept from 8 m, so a counted piece can hold one. Also the
length of centre-line [m] a lane needs inside the annotated extent to be judged against it."""


@dataclass
class Evaluation:
    """Figures of one comparison (lengths [m])."""

    reference: list[int]
    matched: dict[int, int]  # polygon -> inferred lane
    without_polygon: list[int]
    offsets: np.ndarray
    width_errors: dict[int, float]
    per_polygon: dict[int, dict] = field(default_factory=dict)
    offsets_by: dict[int, np.ndarray] = field(default_factory=dict)
    areas: set[int] = field(default_factory=set)
    beyond_extent: list[int] = field(default_factory=list)
    clipped: list[int] = field(default_factory=list)
    """Reference polygons the junction areas cut into more than one counted piece."""

    def figures(self) -> dict:
        """The report figures (``lanes_matched_fraction``, ``offset_mean_m``, ...): offsets and
        width errors over the lane-shaped polygons; ``area_polygons`` (wider than a lane) and
        their figures beside."""
        lanes_only = [k for k in self.matched if k not in self.areas]
        off = (np.concatenate([self.offsets_by[k] for k in lanes_only]) if lanes_only
               else np.zeros(0))
        werr = np.array([self.width_errors[k] for k in lanes_only if k in self.width_errors])
        areas = [k for k in self.matched if k in self.areas]
        a_off = np.concatenate([self.offsets_by[k] for k in areas]) if areas else np.zeros(0)
        n_ref = len(self.reference)
        return {
            "area_polygons": sorted(k for k in self.reference if k in self.areas),
            "area_offset_mean_m": float(a_off.mean()) if a_off.size else None,
            "area_width_error_mean_m": (float(np.mean([self.width_errors[k] for k in areas
                                                       if k in self.width_errors]))
                                        if areas else None),
            "reference_polygons": n_ref,
            "lanes_matched": len(self.matched),
            "lanes_matched_fraction": len(self.matched) / n_ref if n_ref else None,
            "lanes_without_polygon": len(self.without_polygon),
            "offset_mean_m": float(off.mean()) if off.size else None,
            "offset_p95_m": float(np.percentile(off, 95)) if off.size else None,
            "width_error_mean_m": float(werr.mean()) if werr.size else None,
            "unmatched_polygons": sorted(set(self.reference) - set(self.matched)),
            "inferred_without_polygon": self.without_polygon,
            "lanes_beyond_extent": len(self.beyond_extent),
            "inferred_beyond_extent": self.beyond_extent,
            "junction_clipped_polygons": self.clipped,
        }


def strip_length(poly: Polygon) -> float:
    """Length [m] of the rectangle with ``poly``'s area and perimeter (its long side)."""
    half = poly.length / 2.0
    disc = max(half * half - 4.0 * poly.area, 0.0)
    return (half + np.sqrt(disc)) / 2.0


def junction_areas(polygons_m: list[np.ndarray], roles, inferred: list[np.ndarray]
                   ) -> list[np.ndarray]:
    """Junction areas [m] to clip reference polygons by: the lane file's polygons whose role
    (``roles.role(k)``, :func:`citysim_twin.safety.lanes.lane_roles`) is ``junction``, or the
    ``inferred`` junction areas when the file draws none."""
    own = [np.asarray(polygons_m[k], float) for k in range(len(polygons_m))
           if roles.role(k) == "junction"]
    return own if own else [np.asarray(p, float) for p in inferred]


def _shape(ring: np.ndarray) -> BaseGeometry:
    """A valid polygon of a ring (a self-touching outline repaired), empty when degenerate."""
    if len(ring) < 3:
        return Polygon()
    shape = Polygon(ring)
    return shape if shape.is_valid else shape.buffer(0)


def _pieces(shape: BaseGeometry, junctions: BaseGeometry | None, min_m: float) -> list:
    """``shape`` less the junction areas: its parts at least ``min_m`` long (strip length), or
    ``shape`` itself when none is."""
    if junctions is None or junctions.is_empty or not shape.intersects(junctions):
        return [shape]
    rest = shape.difference(junctions)
    parts = list(getattr(rest, "geoms", [rest]))
    kept = [g for g in parts if isinstance(g, Polygon) and not g.is_empty
            and strip_length(g) >= min_m]
    return kept or [shape]


def _offsets(ring: np.ndarray, piece: BaseGeometry, pts: np.ndarray,
             end_margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(offsets [m], local widths [m]) of a lane's 1 m samples ``pts`` inside ``piece`` against
    the polygon ``ring`` (rays along the lane's normal), away from the piece's ends."""
    m = contains_xy(piece, pts[:, 0], pts[:, 1])
    idx = np.flatnonzero(m)
    if idx.size == 0:
        return np.zeros(0), np.zeros(0)
    nrm = left_normals(pts)
    dl, dr = ray_widths(np.asarray(ring, float), pts[idx], nrm[idx])
    local = dl + dr
    ok = np.isfinite(local)
    if ok.sum() >= 3:
        ok &= local <= 1.5 * np.median(local[ok])
    if end_margin_m > 0 and ok.any():
        pos = idx[ok]
        keep = (pos >= pos.min() + end_margin_m) & (pos <= pos.max() - end_margin_m)
        if keep.sum() >= 3:
            ok[np.flatnonzero(ok)[~keep]] = False
    return np.abs(dl[ok] - dr[ok]) / 2.0, local[ok]


def evaluate(lanes: list[InferredLane], polygons_m: list[np.ndarray], reference: list[int], *,
             junctions_m: list[np.ndarray] | None = None, min_coverage: float = 0.5,
             end_margin_m: float = 2.0, min_piece_m: float = MIN_PIECE_M) -> Evaluation:
    """Compare inferred lanes with polygons [m] (site frame); ``reference`` the polygon indices
    that count (travelled, outside junctions), ``junctions_m`` the junction areas to clip them
    by (:func:`junction_areas`; none: not clipped). See the module docstring."""
    shapes = [_shape(np.asarray(p, float)) for p in polygons_m]
    samples = [resample(lane.centreline_m, 1.0) for lane in lanes]
    drawn = [g for g in shapes if not g.is_empty]
    extent = (MultiPoint(np.vstack([np.asarray(g.exterior.coords) for g in drawn
                                    if isinstance(g, Polygon)])).convex_hull
              if drawn else None)
    without: list[int] = []
    beyond: list[int] = []
    for i, pts in enumerate(samples):
        hit = np.zeros(len(pts), bool)
        for shape in drawn:
            hit |= contains_xy(shape, pts[:, 0], pts[:, 1])
        within = (contains_xy(extent, pts[:, 0], pts[:, 1]) if extent is not None
                  else np.ones(len(pts), bool))
        if within.sum() < min_piece_m:
            beyond.append(i)
        elif hit[within].mean() < 0.5:
            without.append(i)
    jun = [_shape(np.asarray(j, float)) for j in (junctions_m or [])]
    jun_area = unary_union([g for g in jun if not g.is_empty]) if jun else None
    widths = {k: shapes[k].area / max(strip_length(shapes[k]), 1.0) for k in reference
              if not shapes[k].is_empty}
    typical = float(np.median(list(widths.values()))) if widths else 0.0
    areas = {k for k, w in widths.items() if w > AREA_FACTOR * typical}
    matched: dict[int, int] = {}
    offsets: list[np.ndarray] = []
    werr: dict[int, float] = {}
    per: dict[int, dict] = {}
    by: dict[int, np.ndarray] = {}
    clipped: list[int] = []
    for k in reference:
        shape = shapes[k]
        if shape.is_empty:
            continue
        # an area's length is no lane length (nor a clipped area's): areas count whole
        pieces = [shape] if k in areas else _pieces(shape, jun_area, min_piece_m)
        if len(pieces) > 1:
            clipped.append(k)
        best: list[tuple[int, float, float]] = []  # (lane, coverage, piece length) per piece
        for piece in pieces:
            length = strip_length(piece)
            cover = np.array([contains_xy(piece, p[:, 0], p[:, 1]).sum() for p in samples],
                             float) / max(length, 1.0)
            i = int(np.argmax(cover)) if len(lanes) else -1
            best.append((i, float(cover[i]) if i >= 0 else 0.0, length))
        worst = min(c for _, c, _ in best)
        info: dict = {"coverage": worst, "pieces": [
            {"lane": i, "coverage": c, "length_m": n} for i, c, n in best]}
        if not len(lanes) or worst < min_coverage:
            per[k] = info
            continue
        main = max(range(len(best)), key=lambda j: best[j][2])
        matched[k] = best[main][0]
        offs, locs, wts = [], [], []
        for piece, (i, _, _) in zip(pieces, best, strict=True):
            off, local = _offsets(polygons_m[k], piece, samples[i], end_margin_m)
            offs.append(off)
            locs.append(local)
            wts.append((lanes[i].width_m, off.size))
        off = np.concatenate(offs)
        offsets.append(off)
        by[k] = off
        true_w = float(np.median(np.concatenate(locs))) if off.size else float("nan")
        n_all = sum(n for _, n in wts)
        werr[k] = (sum(abs(w - true_w) * n for w, n in wts) / n_all if n_all
                   else float("nan"))
        per[k] = info | {"lane": best[main][0], "offset_mean_m": float(off.mean())
                         if off.size else None, "width_m": true_w,
                         "inferred_width_m": lanes[best[main][0]].width_m}
    all_off = np.concatenate(offsets) if offsets else np.zeros(0)
    werr = {k: v for k, v in werr.items() if np.isfinite(v)}
    return Evaluation(list(reference), matched, without, all_off, werr, per, by, areas,
                      beyond, clipped)
