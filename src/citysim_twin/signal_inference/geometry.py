"""Where the stop lines are: incoming approach lanes of an intersection from its lane polygons.

An *incoming* lane is an ``approach``-role polygon (scenario ``[lanes]``) whose observed traffic
moves towards the junction centre; its travel direction ``u`` is the circular mean heading of the
rows inside it, and its stop line is the polygon's junction-side end: the largest projection
``s0 = max(vertex · u)`` [m, site frame]. Lanes nobody drives on get no stop line (nothing can
be inferred from them). Everything is in site metres; no SUMO here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin.geo import Georeference
from citysim_twin.network.reconstruction import compass

MIN_LANE_ROWS = 10
"""Rows a lane needs before its travel direction is trusted."""


@dataclass(frozen=True)
class StopLine:
    """One incoming lane: ``lane`` (CitySim laneId), unit travel direction ``u`` (site frame),
    stop-line position ``s0`` along ``u`` [m] and the compass ``approach`` (NB, EB, SB, WB)."""

    lane: int
    u: tuple[float, float]
    s0: float
    approach: str

    def along(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Position along the travel direction, relative to the stop line [m] (> 0: past it)."""
        return x * self.u[0] + y * self.u[1] - self.s0


def lane_directions(tracks: pd.DataFrame, lanes: list[int]) -> dict[int, tuple[float, float]]:
    """laneId → unit mean travel direction (site frame) of the rows inside it (moving rows)."""
    moving = tracks[(tracks["speed"] > 1.0) & tracks["lane_id"].isin(lanes)]
    out: dict[int, tuple[float, float]] = {}
    for lane, rows in moving.groupby("lane_id"):
        if len(rows) < MIN_LANE_ROWS:
            continue
        c, s = np.cos(rows["heading"]).mean(), np.sin(rows["heading"]).mean()
        norm = float(np.hypot(c, s))
        if norm > 0.5:  # a coherent direction (not a lane driven both ways)
            out[int(lane)] = (float(c / norm), float(s / norm))
    return out


def incoming_stop_lines(tracks: pd.DataFrame, polygons_site: dict[int, np.ndarray],
                        approach_lanes: list[int], centre: tuple[float, float],
                        georef: Georeference) -> dict[int, StopLine]:
    """laneId → :class:`StopLine` of each approach lane whose traffic heads for ``centre``."""
    directions = lane_directions(tracks, approach_lanes)
    out: dict[int, StopLine] = {}
    for lane, u in directions.items():
        poly = polygons_site.get(lane)
        if poly is None or len(poly) < 3:
            continue
        proj = poly[:, 0] * u[0] + poly[:, 1] * u[1]
        centroid = poly.mean(axis=0)
        to_centre = (centre[0] - centroid[0]) * u[0] + (centre[1] - centroid[1]) * u[1]
        if to_centre <= 0:  # leaving the junction
            continue
        bearing = float(georef.site_heading_to_bearing(np.arctan2(u[1], u[0])))
        out[lane] = StopLine(lane, u, float(proj.max()), compass(bearing))
    return out
