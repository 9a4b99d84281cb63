"""Inferred lanes against reference lane polygons (a CitySim lane file).

The reference set is every polygon outside the junction areas (role other than ``junction``)
that the recording travels (at least ``min_vehicles`` moving vehicles with that laneId). Each
inferred centre-line is sampled every metre; a sample *belongs* to the polygon that contains it.

* a polygon is **matched** when one inferred lane covers at least ``min_coverage`` of its length
  (length of a strip of the polygon's area and perimeter) with samples inside it, travelling
  along the polygon's traffic;
* an inferred lane is **without polygon** when fewer than half of its samples lie in any
  polygon;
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
from shapely.geometry import Polygon

from citysim_twin.lane_inference.geometry import left_normals, ray_widths, resample
from citysim_twin.lane_inference.infer import InferredLane

AREA_FACTOR = 1.5
"""A polygon wider (area / length) than this times the median reference polygon is an *area*
(a right-turn channel island, a ramp taper or gore), not a lane: it counts for matching, but its
offset and width error are reported apart (traffic shows a lane in it, not its outline)."""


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
        }


def strip_length(poly: Polygon) -> float:
    """Length [m] of the rectangle with ``poly``'s area and perimeter (its long side)."""
    half = poly.length / 2.0
    disc = max(half * half - 4.0 * poly.area, 0.0)
    return (half + np.sqrt(disc)) / 2.0


def evaluate(lanes: list[InferredLane], polygons_m: list[np.ndarray], reference: list[int], *,
             min_coverage: float = 0.5, end_margin_m: float = 2.0) -> Evaluation:
    """Compare inferred lanes with polygons [m] (site frame); ``reference`` the polygon indices
    that count (travelled, outside junctions). See the module docstring."""
    shapes = [Polygon(p) if len(p) >= 3 else Polygon() for p in polygons_m]
    samples = [resample(lane.centreline_m, 1.0) for lane in lanes]
    inside = np.zeros((len(lanes), len(polygons_m)), np.int64)
    any_inside = np.zeros(len(lanes), float)
    for i, pts in enumerate(samples):
        hit = np.zeros(len(pts), bool)
        for k, shape in enumerate(shapes):
            if shape.is_empty:
                continue
            m = contains_xy(shape, pts[:, 0], pts[:, 1])
            inside[i, k] = int(m.sum())
            hit |= m
        any_inside[i] = hit.mean() if len(pts) else 0.0
    without = [i for i in range(len(lanes)) if any_inside[i] < 0.5]
    matched: dict[int, int] = {}
    offsets: list[np.ndarray] = []
    werr: dict[int, float] = {}
    per: dict[int, dict] = {}
    by: dict[int, np.ndarray] = {}
    for k in reference:
        shape = shapes[k]
        if shape.is_empty:
            continue
        length = strip_length(shape)
        cover = inside[:, k] / max(length, 1.0)
        if not len(lanes) or cover.max() < min_coverage:
            per[k] = {"coverage": float(cover.max()) if len(lanes) else 0.0}
            continue
        i = int(np.argmax(cover))
        matched[k] = i
        pts = samples[i]
        m = contains_xy(shape, pts[:, 0], pts[:, 1])
        nrm = left_normals(pts)
        # away from the polygon's end caps
        boundary = shape.exterior
        idx = np.flatnonzero(m)
        dl, dr = ray_widths(np.asarray(polygons_m[k], float), pts[idx], nrm[idx])
        local = dl + dr
        ok = np.isfinite(local)
        if ok.sum() >= 3:
            med = np.median(local[ok])
            ok &= local <= 1.5 * med
        sel = idx[ok]
        if end_margin_m > 0 and sel.size:
            # drop samples within end_margin of the first/last inside sample (end caps)
            pos = np.arange(len(pts))[sel]
            lo, hi = pos.min(), pos.max()
            keep = (pos >= lo + end_margin_m) & (pos <= hi - end_margin_m)
            if keep.sum() >= 3:
                ok_idx = np.flatnonzero(ok)[keep]
                sel = idx[ok_idx]
                dl_s, dr_s = dl[ok_idx], dr[ok_idx]
            else:
                dl_s, dr_s = dl[ok], dr[ok]
        else:
            dl_s, dr_s = dl[ok], dr[ok]
        del boundary
        off = np.abs(dl_s - dr_s) / 2.0
        offsets.append(off)
        by[k] = off
        true_w = float(np.median(dl_s + dr_s)) if off.size else float("nan")
        werr[k] = abs(lanes[i].width_m - true_w) if off.size else float("nan")
        per[k] = {"lane": i, "coverage": float(cover[i]), "offset_mean_m": float(off.mean())
                  if off.size else None, "width_m": true_w, "inferred_width_m": lanes[i].width_m}
    all_off = np.concatenate(offsets) if offsets else np.zeros(0)
    werr = {k: v for k, v in werr.items() if np.isfinite(v)}
    widths = {k: shapes[k].area / max(strip_length(shapes[k]), 1.0) for k in reference
              if not shapes[k].is_empty}
    typical = float(np.median(list(widths.values()))) if widths else 0.0
    areas = {k for k, w in widths.items() if w > AREA_FACTOR * typical}
    return Evaluation(list(reference), matched, without, all_off, werr, per, by, areas)
