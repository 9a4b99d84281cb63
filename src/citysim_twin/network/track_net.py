"""A SUMO network from lanes and movements observed in the trajectories (no OSM needed).

Inputs are lane polygons in the recording's pixel frame (the CitySim ``.npy`` layout: a site's
lane file, or lanes inferred from the tracks by :mod:`citysim_twin.lane_inference`) and the
tracks themselves:

* each polygon's **travel direction** is the mean heading of the vehicles inside it
  (:func:`lane_directions`), so ramps and one-way roads need no opposite carriageway; its
  **speed limit** the top of the observed speeds (:func:`lane_speeds`); a lane drawn in
  consecutive pieces is one lane (:func:`citysim_twin.network.polygon_net.stitch_strips`);
* **movements** (:func:`observed_movements`): per vehicle, its stable runs of polygons; a step
  from one carriageway to another (approach → departure through a junction, ramp → auxiliary
  lane) is a movement, counted per (entry polygon, exit polygon) pair, with a representative
  path (the point-wise median of the vehicles' paths between the two polygons, resampled by arc
  length);
* **freeways** are laid by :func:`citysim_twin.network.polygon_net.plain_net` with these
  directions (ramps become branches); **intersections** by :func:`intersection_net`: every
  approach carriageway a chain of edges into one junction node, every departure one out of it,
  connections from the observed movements (the busiest lane pair per entry lane and exit edge,
  none crossing: :func:`lane_pairs`; internal lanes shaped by the representative paths:
  :func:`connection_shape_patch`), the node a traffic light when the site is signalised.

:class:`TrackNetwork` plugs this into :func:`citysim_twin.network.build.build_site` in place of
the OSM import, so lane refinement, signal programs and the report stay those of every build;
:func:`movement_check` then reports the movements the final net connects against those
observed.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from lxml import etree
from shapely.geometry import Polygon

from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.io.lanes import lane_id_at, site_lane_polygons
from citysim_twin.network import netconvert as nc
from citysim_twin.network.geometry import nearest_on_polyline
from citysim_twin.network.netxml import read_net
from citysim_twin.network.polygon_net import (
    EDGE_AT_FRAME_M,
    EXTEND_M,
    MAIN_SPEED,
    PLAIN_OPTIONS,
    Chain,
    LaidChain,
    PlainNet,
    carriageway_groups,
    chain_speed,
    lay_chain,
    make_chain,
    plain_net,
    split_branches,
    stitch_strips,
    unique_label,
)
from citysim_twin.network.reconstruction import bearing_of, compass, frame_exit_distance, frame_rectangle_m
from citysim_twin.network.strips import LaneStrip, strips_from_pixels
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

MIN_LANE_ROWS = 30
"""A polygon needs this many track rows inside it for a travel direction [-]."""
MIN_RUN_ROWS = 5
"""A vehicle's stay in a polygon counts when it lasts at least this many rows [-]."""
MIN_MOVEMENT_VEHICLES = 1
"""A movement observed fewer times than this is left out (noise, a mis-assigned lane) [-]."""
PATH_POINTS = 48
"""Points of a movement's representative path [-]."""
PATH_MARGIN_M = 40.0
"""A movement's path reaches this far back into its entry and on into its exit polygon [m]
(so that it covers the junction as SUMO lays it, whose edges may stop short of the
polygons)."""
LANES_SOURCE_FILE = "lane file"
LANES_SOURCE_TRACKS = "inferred from tracks"


@dataclass(frozen=True)
class Movement:
    """Vehicles going from polygon ``entry`` to polygon ``exit`` (laneIds): ``count`` vehicles,
    ``path`` (N, 2) site [m] the representative path from leaving ``entry`` to reaching
    ``exit`` (with :data:`PATH_MARGIN_M` of each polygon's centre when observed here)."""

    entry: int
    exit: int
    count: int
    path: np.ndarray

    def describe(self) -> dict:
        return {"entry_lane": self.entry, "exit_lane": self.exit, "vehicles": self.count}


def track_lane_ids(polygons_px: list[np.ndarray], tracks: pd.DataFrame,
                   georef: Georeference) -> np.ndarray:
    """laneId (polygon index, official rule; −1 outside) of every track row's box centre."""
    X, Y = georef.site_to_px(tracks["x"].to_numpy(), tracks["y"].to_numpy())
    return lane_id_at(polygons_px, X, Y)


def lane_directions(lane_ids: np.ndarray, heading: np.ndarray, n_lanes: int
                    ) -> dict[int, np.ndarray]:
    """Travel direction (unit vector, site frame) of each polygon: the mean heading of the rows
    inside it; polygons with fewer than :data:`MIN_LANE_ROWS` rows are left out."""
    ok = lane_ids >= 0
    c = np.bincount(lane_ids[ok], np.cos(heading[ok]), minlength=n_lanes)
    s = np.bincount(lane_ids[ok], np.sin(heading[ok]), minlength=n_lanes)
    n = np.bincount(lane_ids[ok], minlength=n_lanes)
    out = {}
    for i in range(n_lanes):
        norm = math.hypot(c[i], s[i])
        if n[i] >= MIN_LANE_ROWS and norm > 0:
            out[i] = np.array([c[i], s[i]]) / norm
    return out


SPEED_PERCENTILE = 99.0
"""A lane's speed limit is this percentile of the speeds observed in its polygon [%] (free-flow
drivers' desired speeds spread around the limit; the top of the observed ones is close to it)."""
MIN_SPEED = 5.0
"""Lowest speed limit set from observed speeds [m/s]."""


def lane_speeds(lane_ids: np.ndarray, speed: np.ndarray, polygons: list[int]) -> dict[int, float]:
    """Speed limit [m/s] per polygon from the speeds of the rows inside it
    (:data:`SPEED_PERCENTILE`, at least :data:`MIN_SPEED`; polygons with fewer than
    :data:`MIN_LANE_ROWS` rows left out)."""
    out = {}
    for p in polygons:
        v = speed[lane_ids == p]
        v = v[np.isfinite(v)]
        if len(v) >= MIN_LANE_ROWS:
            out[p] = max(MIN_SPEED, float(np.percentile(v, SPEED_PERCENTILE)))
    return out


def _resample(path: np.ndarray, n: int = PATH_POINTS) -> np.ndarray | None:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    total = float(seg.sum())
    if total < 1e-6:
        return None
    cum = np.r_[0.0, np.cumsum(seg)]
    at = np.linspace(0.0, total, n)
    return np.c_[np.interp(at, cum, path[:, 0]), np.interp(at, cum, path[:, 1])]


def _widen(xy: np.ndarray, start: int, stop: int, first: int, last: int) -> tuple[int, int]:
    """Row range ``start..stop`` widened by :data:`PATH_MARGIN_M` of travel each way, within
    ``first..last`` (the vehicle's rows)."""
    step = np.linalg.norm(np.diff(xy[first:last + 1], axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(step)]
    lo = int(np.searchsorted(cum, cum[start - first] - PATH_MARGIN_M)) + first
    hi = int(np.searchsorted(cum, cum[stop - first] + PATH_MARGIN_M, side="right")) - 1 + first
    return min(lo, start), max(hi, stop)


def _vehicle_rows(tracks: pd.DataFrame, lane_ids: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ordered by vehicle and frame: their polygon (``lane_ids`` reordered), site
    positions [m] and the bounds of each vehicle's block (``bounds[i]:bounds[i + 1]``)."""
    order = np.lexsort((tracks["frame"].to_numpy(), tracks["track_id"].to_numpy(),
                        tracks["segment"].to_numpy()))
    veh = (tracks["segment"].to_numpy().astype(np.int64)[order] << 32) + \
        tracks["track_id"].to_numpy().astype(np.int64)[order]
    xy = np.c_[tracks["x"].to_numpy()[order], tracks["y"].to_numpy()[order]]
    return lane_ids[order], xy, np.flatnonzero(np.r_[True, veh[1:] != veh[:-1], True])


def observed_movements(tracks: pd.DataFrame, lane_ids: np.ndarray, group_of: dict[int, int]
                       ) -> list[Movement]:
    """Movements between carriageways (``group_of``: polygon → carriageway number) from each
    vehicle's stable polygon runs (at least :data:`MIN_RUN_ROWS` rows); a lane change within a
    carriageway is not a movement. Sorted by (entry, exit)."""
    lane, xy, bounds = _vehicle_rows(tracks, lane_ids)
    paths: dict[tuple[int, int], list[np.ndarray]] = {}
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        la = lane[a:b]
        change = np.flatnonzero(np.r_[True, la[1:] != la[:-1], True])
        runs = [(int(la[i]), a + i, a + j - 1) for i, j in zip(change[:-1], change[1:], strict=True)
                if la[i] >= 0 and la[i] in group_of and j - i >= MIN_RUN_ROWS]
        for (l0, _, e0), (l1, s1, _) in zip(runs[:-1], runs[1:], strict=True):
            if group_of[l0] == group_of[l1]:
                continue
            lo, hi = _widen(xy, e0, s1, a, b - 1)
            path = _resample(xy[lo:hi + 1])
            if path is not None:
                paths.setdefault((l0, l1), []).append(path)
    out = []
    for (l0, l1), ps in sorted(paths.items()):
        if len(ps) >= MIN_MOVEMENT_VEHICLES:
            out.append(Movement(l0, l1, len(ps), np.median(np.stack(ps), axis=0)))
    return out


OUTSIDE_STEP_M = 4.0
"""Spacing of the points of a path beyond a polygon's free end [m]."""
OUTSIDE_SHARE = 0.3
"""A point of such a path needs this share of the vehicles (and at least 3) reaching it [-]."""


def _away_median(pieces: list[np.ndarray]) -> np.ndarray | None:
    """Point-wise median, at equal arc length from their first point, of paths ordered away
    from a polygon; as far as :data:`OUTSIDE_SHARE` of them reach."""
    need = max(3, int(math.ceil(OUTSIDE_SHARE * len(pieces))))
    if len(pieces) < need:
        return None
    lengths, curves = [], []
    for piece in pieces:
        cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(piece, axis=0), axis=1))]
        lengths.append(cum[-1])
        curves.append((cum, piece))
    reach = float(np.sort(lengths)[::-1][need - 1])
    if reach < 2 * OUTSIDE_STEP_M:
        return None
    at = np.arange(0.0, reach, OUTSIDE_STEP_M)
    pts = []
    for d in at:
        here = [(np.interp(d, cum, pc[:, 0]), np.interp(d, cum, pc[:, 1]))
                for cum, pc in curves if cum[-1] >= d]
        pts.append(np.median(np.array(here), axis=0))
    return np.array(pts)


def outside_paths(tracks: pd.DataFrame, lane_ids: np.ndarray, polygons: list[int]
                  ) -> dict[int, np.ndarray]:
    """For each polygon in ``polygons``: the median path vehicles take outside every polygon
    beyond its free end (the end where they enter from, or leave to, no polygon over the
    longer stretch), ordered away from the polygon (site [m], :data:`OUTSIDE_STEP_M` apart)."""
    lane, xy, bounds = _vehicle_rows(tracks, lane_ids)
    wanted = set(polygons)
    before: dict[int, list[np.ndarray]] = {p: [] for p in polygons}
    after: dict[int, list[np.ndarray]] = {p: [] for p in polygons}
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        la = lane[a:b]
        for p in wanted.intersection(np.unique(la).tolist()):
            inside = np.flatnonzero(la == p)
            i0, i1 = int(inside[0]), int(inside[-1])
            j = i0
            while j > 0 and la[j - 1] < 0:
                j -= 1
            if i0 - j >= 2:
                before[p].append(xy[a + j:a + i0 + 1][::-1])
            k = i1
            while k < len(la) - 1 and la[k + 1] < 0:
                k += 1
            if k - i1 >= 2:
                after[p].append(xy[a + i1:a + k + 1])
    out = {}
    for p in polygons:
        up, down = _away_median(before[p]), _away_median(after[p])
        longer = max((q for q in (up, down) if q is not None), default=None,
                     key=lambda q: float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()))
        if longer is not None:
            out[p] = longer
    return out


ShapeKey = tuple[str, int, str, int]
"""A connection: (from edge, from lane, to edge, to lane)."""
JUNCTION_REACH_M = 15.0
"""A lane of an approach (departure) ending (starting) this close to the junction end of its
carriageway's through lanes reaches the junction [m]: stop lines are staggered, and an inferred
lane stops where queued vehicles were no moving samples; at the frame end of a leg a lane within
:data:`~citysim_twin.network.polygon_net.EDGE_AT_FRAME_M` of the others' end goes on beyond the
frame with them."""


# ---- intersections -------------------------------------------------------------------------
@dataclass
class Leg:
    """An approach or departure carriageway laid as a chain."""

    chain: Chain
    approach: bool
    laid: LaidChain | None = None

    def lane_of(self, polygon: int) -> int | None:
        """SUMO lane index of ``polygon`` on the edge at the junction; for a polygon that
        stops short of it (more than :data:`JUNCTION_REACH_M`: a lane piece), the junction
        lane laterally nearest to it."""
        order = list(self.chain.end_lanes if self.approach else self.chain.start_lanes)
        if polygon in order:
            return order.index(polygon)
        strips = {s.index: s for s in self.chain.strips}
        if polygon not in strips or not order:
            return None
        left = self.chain.left

        def across(index: int) -> float:
            return float((strips[index].midpoint - self.chain.ref) @ left)

        here = across(polygon)
        return int(np.argmin([abs(across(i) - here) for i in order]))

    @property
    def junction_edge(self) -> str:
        assert self.laid is not None
        return self.laid.edges[-1] if self.approach else self.laid.edges[0]

    @property
    def junction_lanes(self) -> int:
        assert self.laid is not None
        return self.laid.lanes[-1] if self.approach else self.laid.lanes[0]


@dataclass
class IntersectionPlan:
    """The plain network of an intersection and what it was made of."""

    net: PlainNet
    legs: list[Leg]
    junction: str
    connections: list[dict] = field(default_factory=list)
    shapes: dict[ShapeKey, tuple[int, np.ndarray]] = field(default_factory=dict)


def junction_centre(movements: list[Movement], strips: list[LaneStrip]) -> np.ndarray:
    """The junction node's position, site [m]: the median of the movements' path midpoints
    (without movements the mean of the strips' midpoints)."""
    if movements:
        return np.median(np.vstack([m.path[len(m.path) // 2] for m in movements]), axis=0)
    return np.mean([s.midpoint for s in strips], axis=0)


THROUGH_STRIDE = 100_000
"""The part beyond the junction of a lane running through it is lane ``index + THROUGH_STRIDE``."""
THROUGH_BEYOND_M = 10.0
"""A lane runs through the junction when it reaches this far [m] beyond the junction box on
both sides (a major road's lanes at a junction where its traffic does not stop: inferred as
one lane across)."""
BOX_HALF_M = (5.0, 25.0)
"""Bounds of the half-length of the junction box along a road running through it [m]: the
distance from the junction centre to the nearest junction-side lane end of the other legs."""


def _clip_strip(strip: LaneStrip, u: np.ndarray, lo: float, hi: float, index: int
                ) -> LaneStrip | None:
    """The part of oriented ``strip`` between stations ``lo`` and ``hi`` along ``u`` [m]."""
    st = strip.centre @ u
    keep = (st >= lo) & (st <= hi)
    if keep.sum() < 2:
        return None
    left = np.array([-u[1], u[0]])
    reach = 1e4
    box = Polygon([lo * u - reach * left, hi * u - reach * left, hi * u + reach * left,
                   lo * u + reach * left])
    part = Polygon(strip.outline).buffer(0).intersection(box)
    if part.is_empty or part.geom_type != "Polygon":
        return None
    outline = np.asarray(part.exterior.coords)[:-1]
    along = outline @ u
    return replace(strip, index=index, outline=outline, centre=strip.centre[keep],
                   widths=strip.widths[keep], length=float(along.max() - along.min()))


def through_cuts(groups: list[tuple[list[LaneStrip], np.ndarray]], centre: np.ndarray
                 ) -> dict[int, tuple[np.ndarray, float, float]]:
    """{lane: (u, end of its approach part, start of its departure part) [m along u]} for the
    lanes running through the junction at ``centre`` (:data:`THROUGH_BEYOND_M`), whose
    carriageway passes within the junction box's half-length (:data:`BOX_HALF_M`) of it, and
    the other lanes of that carriageway reaching into the box."""
    out: dict[int, tuple[np.ndarray, float, float]] = {}
    for g, (members, u) in enumerate(groups):
        others = [s for h, (ms, _) in enumerate(groups) if h != g for s in ms]
        if not others:
            continue
        near = min(min(float(np.linalg.norm(s.centre[0] - centre)),
                       float(np.linalg.norm(s.centre[-1] - centre))) for s in others)
        half = float(np.clip(near, *BOX_HALF_M))
        left = np.array([-u[1], u[0]])
        if min(float(np.abs((s.centre - centre) @ left).min()) for s in members) > half:
            continue
        a, b = float(centre @ u) - half, float(centre @ u) + half
        spans = {s.index: (float((s.centre @ u).min()), float((s.centre @ u).max()))
                 for s in members}
        if any(lo < a - THROUGH_BEYOND_M and hi > b + THROUGH_BEYOND_M
               for lo, hi in spans.values()):  # the others reaching into the box end at it
            out |= {i: (u, a, b) for i, (lo, hi) in spans.items()
                    if lo < a - THROUGH_BEYOND_M and hi > a}
    return out


def split_through(strips: list[LaneStrip], cuts: dict[int, tuple[np.ndarray, float, float]],
                  lanes: np.ndarray, xy: np.ndarray, directions: dict[int, np.ndarray]
                  ) -> list[LaneStrip]:
    """``strips`` with each lane of ``cuts`` (:func:`through_cuts`) as its approach part (its
    index) and, when it goes on beyond the box for :data:`THROUGH_BEYOND_M`, its departure part
    (index + :data:`THROUGH_STRIDE`); ``lanes`` (each track row's lane) relabelled in place for
    the rows beyond the junction centre, ``directions`` given the new lanes."""
    out = []
    for strip in strips:
        if strip.index not in cuts:
            out.append(strip)
            continue
        u, a, b = cuts[strip.index]
        along = strip.outline @ u
        before = _clip_strip(strip, u, float(along.min()) - 1.0, a, strip.index)
        after = _clip_strip(strip, u, b, float(along.max()) + 1.0, strip.index + THROUGH_STRIDE)
        if before is None:
            out.append(strip)
            continue
        out.append(before)
        if after is not None and after.length >= THROUGH_BEYOND_M:
            out.append(after)
            lanes[(lanes == strip.index) & (xy @ u > 0.5 * (a + b))] = after.index
            directions[after.index] = directions[strip.index]
    return out


def intersection_net(strips: list[LaneStrip], directions: dict[int, np.ndarray],
                     movements: list[Movement], georef: Georeference, frame_size_px,
                     *, signalised: bool, gap_m: float = 1.5,
                     speeds: dict[int, float] | None = None) -> IntersectionPlan:
    """One junction node, approach chains into it, departure chains out of it, a connection per
    observed movement (see the module docstring)."""
    frame = frame_rectangle_m(frame_size_px, georef)
    groups = carriageway_groups(strips, directions, gap_m=gap_m)
    if len(groups) < 2:
        raise UserInputError(f"{len(groups)} carriageway(s) found: an intersection needs "
                             "approaches and departures")
    centre = junction_centre(movements, strips)
    net = PlainNet(georef)
    junction = net.node(centre, "traffic_light" if signalised else "priority")
    used: set[str] = set()
    legs: list[Leg] = []
    for members, u in groups:
        mid = np.mean([s.midpoint for s in members], axis=0)
        approach = float(u @ (centre - mid)) > 0
        label = unique_label(compass(bearing_of(u, georef)) + ("_in" if approach else "_out"),
                             used)
        reach = (EDGE_AT_FRAME_M, JUNCTION_REACH_M) if approach else (JUNCTION_REACH_M,
                                                                      EDGE_AT_FRAME_M)
        chain = make_chain(label, members, u, ramps_at_frame=False, keep_start=reach[0],
                           keep_end=reach[1])
        speed = chain_speed(members, speeds, MAIN_SPEED)
        leg = Leg(chain, approach)
        if approach:
            far0 = chain.s0 - frame_exit_distance(chain.point(chain.s0), -u, frame) - EXTEND_M
            leg.laid = lay_chain(net, chain, far0, chain.s1, end=junction, speed=speed,
                                 end_xy=chain.point(chain.s1))
        else:
            far1 = chain.s1 + frame_exit_distance(chain.point(chain.s1), u, frame) + EXTEND_M
            leg.laid = lay_chain(net, chain, chain.s0, far1, start=junction, speed=speed,
                                 start_xy=chain.point(chain.s0))
        legs.append(leg)
    plan = IntersectionPlan(net, legs, junction)
    leg_of = {s.index: leg for leg in legs for s in leg.chain.strips}
    pairs: dict[ShapeKey, list[Movement]] = {}
    for m in movements:
        a, b = leg_of.get(m.entry), leg_of.get(m.exit)
        if a is None or b is None or not a.approach or b.approach:
            continue
        ia, ib = a.lane_of(m.entry), b.lane_of(m.exit)
        if ia is not None and ib is not None:
            pairs.setdefault((a.junction_edge, ia, b.junction_edge, ib), []).append(m)
    departures = {leg.junction_edge: leg.junction_lanes for leg in legs if not leg.approach}
    for key, observed in lane_pairs(pairs, departures).items():
        net.connection(key[0], key[2], key[1], key[3])
        ms = pairs[observed]
        busiest = max(ms, key=lambda m: m.count)
        plan.shapes[key] = (sum(m.count for m in ms), busiest.path)
        plan.connections += [m.describe() | {"from": f"{key[0]}_{key[1]}",
                                             "to": f"{key[2]}_{key[3]}"} for m in ms]
    return plan


STUB_MAX_M = 25.0
"""A carriageway of lanes no longer than this [m] may be a stub of another's lane ..."""
STUB_JOIN_M = 4.0
"""... when each runs into (or on from) a longer lane of another carriageway: its end this close
to that lane's start (or its start to that lane's end) [m], or its end (start) on that lane
(within one lane width of its centre-line: the stub overlaps it) ..."""
STUB_ANGLE_DEG = 60.0
"""... within this angle of it [°] (the curved start of a departure, the curved end of an
approach, cut from the lane by inference where the curve starts, or a trace of turning
vehicles drawn as a lane of its own over the lane they enter)."""


def _joins(stub: LaneStrip, lane: LaneStrip) -> float | None:
    """How far [m] oriented ``stub`` is from running into (or on from) oriented ``lane``
    (:data:`STUB_JOIN_M`); None when it does not."""
    ends = (float(np.linalg.norm(lane.centre[0] - stub.centre[-1])),
            float(np.linalg.norm(stub.centre[0] - lane.centre[-1])))
    if min(ends) <= STUB_JOIN_M:
        return min(ends)
    on = float(nearest_on_polyline(np.vstack([stub.centre[-1], stub.centre[0]]),
                                   lane.centre).distance.min())
    return on if on <= lane.width else None


def _nearest_join(stub: LaneStrip, lanes: list[LaneStrip]) -> int | None:
    """The lane of ``lanes`` (oriented) longer than oriented ``stub`` and within
    :data:`STUB_ANGLE_DEG` of it that it runs into (or on from) most closely (:func:`_joins`);
    None when there is none."""
    cos = math.cos(math.radians(STUB_ANGLE_DEG))
    best, best_d = None, math.inf
    for o in lanes:
        if o.length <= stub.length or float(stub.axis @ o.axis) < cos:
            continue
        d = _joins(stub, o)
        if d is not None and d < best_d:
            best, best_d = o.index, d
    return best


def junction_stubs(groups: list[tuple[list[LaneStrip], np.ndarray]]) -> dict[int, int]:
    """{stub strip: the lane it is a piece of}: the members of a carriageway whose lanes are all
    at most :data:`STUB_MAX_M` long, when every member runs into (or on from) a longer lane of
    another carriageway (:func:`_nearest_join`): the nearest such lane. A stub laid as a
    carriageway of its own would be a junction leg that leads nowhere."""
    out: dict[int, int] = {}
    for g, (members, _) in enumerate(groups):
        if max(s.length for s in members) > STUB_MAX_M:
            continue
        others = [o for h, (ms, _) in enumerate(groups) if h != g for o in ms]
        found = {s.index: lane for s in members
                 if (lane := _nearest_join(s, others)) is not None}
        if len(found) == len(members):
            out |= found
    return out


def splitting_stubs(strips: list[LaneStrip], directions: dict[int, np.ndarray],
                    groups: list[tuple[list[LaneStrip], np.ndarray]]) -> dict[int, int]:
    """{stub strip: the lane it is a piece of} for a lane of at most :data:`STUB_MAX_M` grouped
    with longer lanes that, left out, let those lanes join another carriageway: the curved trace
    of turning vehicles (e.g. an inferred lane under position noise) then split one carriageway
    in two, as its axis took in some of the lanes it lies over and not the others. The stub is
    a piece of the nearest lane of the carriageway so joined that it runs into
    (:func:`_nearest_join`)."""
    out: dict[int, int] = {}
    for members, _ in groups:
        longer = {s.index for s in members if s.length > STUB_MAX_M}
        if not longer:
            continue
        for s in members:
            if s.length > STUB_MAX_M:
                continue
            rest = [t for t in strips if t.index != s.index and t.index not in out]
            mine = next(ms for ms, _ in carriageway_groups(rest, directions)
                        if longer & {t.index for t in ms})
            if not {t.index for t in mine} - {t.index for t in members}:
                continue  # the carriageway is one without it too: a lane of its own
            lane = _nearest_join(s, mine)
            if lane is not None:
                out[s.index] = lane
    return out


def lane_pairs(pairs: dict[ShapeKey, list[Movement]], to_lanes: dict[str, int] | None = None
               ) -> dict[ShapeKey, ShapeKey]:
    """The lane-to-lane connections to build from the observed lane pairs, each → the
    observed pair it stands for: per from-lane and to-edge the busiest to-lane (a vehicle
    changing lanes inside the junction is not a lane of its own), and no two connections of an
    edge pair crossing (of two, the busier stays), as SUMO lays them; sorted.

    With ``to_lanes`` (edge → lane count), from-lanes of one edge pair sharing a to-lane are
    spread onto neighbouring to-lanes where the to-edge has them, in lane order (two lanes
    turning together enter two lanes: vehicles seen entering one of them first had entered
    where an inferred exit lane begins sooner, and a merge inside the junction would make
    one of the two yield to the other)."""
    count = {k: sum(m.count for m in ms) for k, ms in pairs.items()}
    best: dict[tuple[str, int, str], ShapeKey] = {}
    for key in sorted(count, key=lambda k: (-count[k], k)):
        best.setdefault((key[0], key[1], key[2]), key)
    kept: list[ShapeKey] = []
    for key in sorted(best.values(), key=lambda k: (-count[k], k)):
        crossing = any(k[0] == key[0] and k[2] == key[2]
                       and (k[1] - key[1]) * (k[3] - key[3]) < 0 for k in kept)
        if not crossing:
            kept.append(key)
    built = _spread(kept, to_lanes) if to_lanes else {k: k for k in kept}
    return dict(sorted(built.items()))


def _spread(keys: list[ShapeKey], to_lanes: dict[str, int]) -> dict[ShapeKey, ShapeKey]:
    """Connections of one edge pair onto distinct to-lanes where the to-edge has enough (lane
    order kept; the to-lanes moved as little as possible: first up from the right, then back
    down from the to-edge's leftmost lane)."""
    groups: dict[tuple[str, str], list[ShapeKey]] = {}
    for key in keys:
        groups.setdefault((key[0], key[2]), []).append(key)
    out: dict[ShapeKey, ShapeKey] = {}
    for (_, to), group in sorted(groups.items()):
        group.sort(key=lambda k: (k[1], k[3]))
        n = to_lanes.get(to, 0)
        lanes = [k[3] for k in group]
        if n < len(group) or len(set(lanes)) == len(lanes):
            out |= {k: k for k in group}
            continue
        for i in range(1, len(lanes)):
            lanes[i] = max(lanes[i], lanes[i - 1] + 1)
        lanes[-1] = min(lanes[-1], n - 1)
        for i in range(len(lanes) - 2, -1, -1):
            lanes[i] = min(lanes[i], lanes[i + 1] - 1)
        out |= {(k[0], k[1], k[2], j): k for k, j in zip(group, lanes, strict=True)}
    return out


INTERSECTION_OPTIONS: tuple[str, ...] = (
    *PLAIN_OPTIONS,
    "--no-turnarounds", "true",
    "--tls.default-type", "static",
    "--junctions.internal-link-detail", "8",
)


def connection_shape_patch(shapes: dict[ShapeKey, tuple[int, np.ndarray]], net_path: Path,
                           georef: Georeference) -> str | None:
    """Plain-XML connections with internal-lane shapes from the representative paths (vehicle
    count, path site [m]), in the net's coordinates.

    Per (from edge, to edge) the busiest movement's path, between its from-lane's end and
    to-lane's start, shapes its connection; the other lane pairs of the same edges get that
    path shifted onto their own lane ends (blended along it), so that parallel internal lanes
    stay parallel, as SUMO lays them (a vehicle between two of them is then on the nearer one
    both for the map matching and for SUMO)."""
    net = read_net(net_path)
    links = _net_connections(net_path)
    ends: dict[ShapeKey, tuple[np.ndarray, np.ndarray]] = {}
    for key in shapes:
        frm, i, to, j = key
        if f"{to}_{j}" not in links.get(f"{frm}_{i}", set()):
            continue  # not (or no longer) a connection of the net
        try:
            ends[key] = (net.lane(f"{frm}_{i}").shape[-1], net.lane(f"{to}_{j}").shape[0])
        except KeyError:
            continue
    groups: dict[tuple[str, str], list[ShapeKey]] = {}
    for key in ends:
        groups.setdefault((key[0], key[2]), []).append(key)
    lines = []
    for _, keys in sorted(groups.items()):
        base = max(keys, key=lambda k: (shapes[k][0], k))
        a0, b0 = ends[base]
        path = shapes[base][1]
        x, y = georef.site_to_sumo(path[:, 0], path[:, 1])
        p = np.c_[x, y]
        start = int(np.argmin(np.linalg.norm(p - a0, axis=1)))
        stop = int(np.argmin(np.linalg.norm(p - b0, axis=1)))
        inner = p[start + 1:stop] if stop > start + 1 else p[:0]
        line = np.vstack([a0, inner, b0])
        cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
        t = (cum / cum[-1])[:, None] if cum[-1] > 0 else np.zeros((len(line), 1))
        for key in sorted(keys):
            a, b = ends[key]
            pts = line + (1.0 - t) * (a - a0) + t * (b - b0)
            shape = " ".join(f"{px:.2f},{py:.2f}" for px, py in pts)
            lines.append(f'    <connection from="{key[0]}" to="{key[2]}" fromLane="{key[1]}" '
                         f'toLane="{key[3]}" shape="{shape}"/>')
    if not lines:
        return None
    return "<connections>\n" + "\n".join(lines) + "\n</connections>\n"


def branch_shapes(branches: list[dict], movements: list[Movement]
                  ) -> dict[ShapeKey, tuple[int, np.ndarray]]:
    """The connection of each laid branch (``plain_net`` facts) shaped by the path of the
    busiest movement into (an off-ramp) or out of (an on-ramp) its polygon."""
    out: dict[ShapeKey, tuple[int, np.ndarray]] = {}
    for b in branches:
        mine = [m for m in movements
                if (m.exit if b["kind"] == "off" else m.entry) == b["polygon"]]
        if mine:
            frm, i, to, j = b["connection"]
            best = max(mine, key=lambda m: m.count)
            out[(frm, int(i), to, int(j))] = (best.count, best.path)
    return out


# ---- the build hook ------------------------------------------------------------------------
@dataclass
class Prepared:
    """What the tracks say about a scenario's polygons: the strips laid (those vehicles
    travelled; a lane drawn in consecutive pieces is one strip, named by its first polygon:
    ``joined`` maps the other pieces to it), their directions, the movements (between those
    lanes), and which polygons are refined (not branches; of a lane in pieces the first: the
    refinement counts lanes by polygons side by side)."""

    strips: list[LaneStrip]
    directions: dict[int, np.ndarray]
    movements: list[Movement]
    refined: list[int]
    unused: list[int]
    outside: dict[int, np.ndarray] = field(default_factory=dict)
    speeds: dict[int, float] = field(default_factory=dict)
    joined: dict[int, int] = field(default_factory=dict)


@dataclass
class TrackNetwork:
    """What :func:`citysim_twin.network.build.build_site` calls instead of the OSM import: the
    plain network of ``scenario``'s lane polygons, directed and connected by ``tracks``.

    ``lanes_source`` goes into the report (``"inferred from tracks"`` or ``"lane file"``);
    ``lanes`` limits the polygons used (default the scenario's ``[build]`` refined polygons, else
    all); ``movements`` are used as given (e.g. from lane inference), else observed in
    ``tracks``. Build with the scenario of :meth:`scenario_for`."""

    tracks: pd.DataFrame
    lanes_source: str = LANES_SOURCE_TRACKS
    lanes: list[int] | None = None
    movements: list[Movement] | None = None
    _prepared: dict[str, Prepared] = field(default_factory=dict, repr=False)
    _shapes: dict[ShapeKey, tuple[int, np.ndarray]] = field(default_factory=dict, repr=False)

    def lane_indices(self, scenario: Scenario, n: int) -> list[int]:
        """The polygons to use: ``lanes``, else the scenario's ``[build] refine_lanes`` or
        ``approach_lanes`` [first, last], else all ``n`` but (intersections) the ``[lanes]``
        junction regions and right-turn channels."""
        settings = scenario.section("build")
        if self.lanes is not None:
            return list(self.lanes)
        if "refine_lanes" in settings:
            return [int(i) for i in settings["refine_lanes"]]
        if "approach_lanes" in settings:
            lo, hi = settings["approach_lanes"]
            return list(range(int(lo), int(hi) + 1))
        skip: set[int] = set()
        if scenario.kind != "freeway":  # junction areas and right-turn channels are no legs
            for span in (scenario.lanes.junction_regions, scenario.lanes.right_turn_channels):
                if span:
                    skip |= set(range(int(span[0]), int(span[1]) + 1))
        return [i for i in range(n) if i not in skip]

    def prepare(self, scenario: Scenario) -> Prepared:
        """Strips, travel directions and movements of ``scenario``'s polygons (once per lane
        file)."""
        key = str(scenario.lanes_path)
        if key in self._prepared:
            return self._prepared[key]
        polygons = site_lane_polygons(scenario)
        ids = track_lane_ids(polygons, self.tracks, scenario.georef)
        directions = lane_directions(ids, self.tracks["heading"].to_numpy(), len(polygons))
        wanted = self.lane_indices(scenario, len(polygons))
        indices = [i for i in wanted if i in directions]
        if not indices:
            raise UserInputError(f"{scenario.lanes_path}: no vehicle of the recording travels "
                                 "in any of the lane polygons (wrong lane file or frame?)")
        strips, alias = stitch_strips(strips_from_pixels(polygons, scenario.georef, indices),
                                      directions)
        groups = carriageway_groups(strips, directions)
        stubs = junction_stubs(groups) | splitting_stubs(strips, directions, groups) \
            if scenario.kind != "freeway" else {}
        if stubs:  # a stub is a piece of the lane it runs into (or on from)
            strips = [s for s in strips if s.index not in stubs]
            alias = {p: stubs.get(lane, lane) for p, lane in alias.items()}
            groups = carriageway_groups(strips, directions)
        lookup = np.full(len(polygons) + 1, -1, np.int64)  # polygon (−1: none) → its lane
        for polygon, lane in alias.items():
            lookup[polygon] = lane
        lanes = lookup[ids]
        group_of = {s.index: g for g, (members, _) in enumerate(groups) for s in members}
        movements = self.movements if self.movements is not None else observed_movements(
            self.tracks, lanes, group_of)
        cuts = through_cuts(groups, junction_centre(movements, strips)) \
            if scenario.kind != "freeway" else {}
        if cuts:  # lanes running through the junction: an approach and a departure each
            xy = np.c_[self.tracks["x"].to_numpy(), self.tracks["y"].to_numpy()]
            directions = dict(directions)
            strips = split_through(strips, cuts, lanes, xy, directions)
            groups = carriageway_groups(strips, directions)
            group_of = {s.index: g for g, (members, _) in enumerate(groups) for s in members}
            if self.movements is None:
                movements = observed_movements(self.tracks, lanes, group_of)
        branches = {b.index for b in split_branches(groups)[1]} if scenario.kind == "freeway" \
            else set()
        prepared = Prepared(strips, directions, movements,
                            [p for p, lane in alias.items() if lane not in branches and p == lane],
                            sorted(set(wanted) - set(indices)),
                            outside_paths(self.tracks, lanes, sorted(branches)),
                            lane_speeds(lanes, self.tracks["speed"].to_numpy(),
                                        [s.index for s in strips]),
                            {p: lane for p, lane in alias.items() if p != lane})
        self._prepared[key] = prepared
        return prepared

    def scenario_for(self, scenario: Scenario, *, keep_osm: bool = False) -> Scenario:
        """The scenario to build with: no OSM extract or reconstruction (unless ``keep_osm``:
        the polygons then refine the OSM import), polygon lists of another lane file dropped,
        and without OSM ``[build] refine_lanes`` the polygons laid as carriageways (a branch
        follows its polygon's centre-line already and is not split by refinement)."""
        raw = copy.deepcopy(scenario.raw)
        build = raw.setdefault("build", {})
        if self.lanes_source == LANES_SOURCE_TRACKS:
            build.pop("refine_lanes", None)
            build.pop("approach_lanes", None)
        if not keep_osm:
            for key in ("osm", "reconstruction"):
                build.pop(key, None)
        out = replace(scenario, raw=raw)
        if not keep_osm:
            build["refine_lanes"] = self.prepare(out).refined
            # right turns through channels are movements with paths of their own here
            build["right_turn_channels"] = False
        return out

    def build(self, scenario: Scenario, stage: Path, extra: list[str], report: dict
              ) -> tuple[Path, list[str]]:
        """The plain network of ``scenario`` built into ``stage`` (``<site>.imported.net.xml``);
        fills ``report`` with the lanes source, the carriageways and the movements used."""
        prep = self.prepare(scenario)
        name = scenario.name
        georef = scenario.georef
        if scenario.kind == "freeway":
            net, facts = plain_net(scenario, scenario.section("build"), prep.directions,
                                   prep.strips, prep.outside, prep.speeds)
            imported, options = net.convert(stage, name, georef.proj4, extra,
                                            what="network from tracks")
            self._shapes = branch_shapes(facts["branches"], prep.movements)
        else:
            plan = intersection_net(prep.strips, prep.directions, prep.movements, georef,
                                    scenario.frame_size_px, signalised=scenario.signalized,
                                    speeds=prep.speeds)
            imported, options = plan.net.convert(stage, name, georef.proj4, extra,
                                                 options=INTERSECTION_OPTIONS,
                                                 what="network from tracks")
            self._shapes = plan.shapes
            facts = {"junction": plan.junction,
                     "legs": {leg.chain.label: [s.index for s in leg.chain.strips]
                              for leg in plan.legs},
                     "connections_written": len(plan.shapes)}
        report["lanes_source"] = self.lanes_source
        report["from_tracks"] = facts | {"polygons": len(prep.strips) + len(prep.joined),
                                         "lanes_joined_from_pieces": prep.joined,
                                         "polygons_without_vehicles": prep.unused,
                                         "movements_observed": len(prep.movements)}
        return imported, options

    def check(self, net_path: Path, scenario: Scenario, georef: Georeference, report: dict) -> None:
        """Finish the final net at ``net_path`` (in place: the internal lanes of the observed
        movements shaped by their representative paths) and report the movements it connects
        (``movement_connections``)."""
        report["lanes_source"] = self.lanes_source
        if self._shapes:
            patch = connection_shape_patch(self._shapes, net_path, georef)
            if patch is not None:
                con = net_path.with_name(f"{scenario.name}.shapes.con.xml")
                con.write_text(patch, encoding="utf-8")
                shaped = net_path.with_name(f"{scenario.name}.shaped.net.xml")
                nc.run_netconvert(["--sumo-net-file", net_path.name, "--connection-files",
                                   con.name, "--output-file", shaped.name],
                                  cwd=net_path.parent, what=f"{scenario.name} movement shapes")
                nc.make_deterministic(shaped)
                shaped.replace(net_path)
                con.unlink()
            report.setdefault("from_tracks", {})["connections_shaped"] = len(self._shapes)
        net = read_net(net_path)
        report.setdefault("from_tracks", {}).update(
            sumo_lanes=len(net.lanes),
            lanes_per_edge={e: len(net.edge_lanes(e)) for e in sorted(net.edge_nodes)})
        prep = self.prepare(scenario)
        report["movement_connections"] = movement_check(
            net_path, prep.movements, {s.index: s.oriented(prep.directions[s.index])
                                       for s in prep.strips}, georef,
            lane_level=scenario.kind != "freeway")


def _net_connections(net_path: Path) -> dict[str, set[str]]:
    """Lane → lanes it continues on (``<connection>`` between normal edges), from the net."""
    out: dict[str, set[str]] = {}
    for c in etree.parse(str(net_path)).getroot().iter("connection"):
        frm, to = c.get("from"), c.get("to")
        if frm.startswith(":") or to.startswith(":"):
            continue
        out.setdefault(f"{frm}_{c.get('fromLane')}", set()).add(f"{to}_{c.get('toLane')}")
    return out


def _lane_at(point: np.ndarray, direction: np.ndarray, lanes) -> str | None:
    """The normal lane nearest ``point`` (net coordinates) running along ``direction``."""
    best, best_d = None, 5.0
    for lane in lanes:
        hit = nearest_on_polyline(point[None, :], lane.shape)
        if float(hit.tangent[0] @ direction) > 0.7 and float(hit.distance[0]) < best_d:
            best, best_d = lane.id, float(hit.distance[0])
    return best


def movement_check(net_path: Path, movements: list[Movement], strips: dict[int, LaneStrip],
                   georef: Georeference, *, lane_level: bool) -> dict:
    """Observed movements (entry → exit polygon) that the net connects: ``lane_level`` by one
    connection from the entry polygon's lane to the exit polygon's lane (a junction), else by
    any sequence of connections and lane changes (a freeway). Counts and vehicles made vs
    observed, and the movements missing."""
    net = read_net(net_path)
    succ = _net_connections(net_path)
    by_edge: dict[str, list[str]] = {}
    for lane in net.lanes:
        by_edge.setdefault(lane.edge, []).append(lane.id)

    def sumo_lane(m: Movement, at_end: bool) -> str | None:
        """The normal lane of the entry (exit) polygon where the movement leaves (enters) it:
        under the polygon's centre-line points nearest the path's first (last) point."""
        strip = strips.get(m.exit if at_end else m.entry)
        if strip is None:
            return None
        end = m.path[-1] if at_end else m.path[0]
        x, y = georef.site_to_sumo(strip.centre[:, 0], strip.centre[:, 1])
        centre = np.c_[x, y]
        ex, ey = georef.site_to_sumo(end[0], end[1])
        order = np.argsort(np.linalg.norm(centre - np.array([float(ex), float(ey)]), axis=1))
        for k in order:
            j = min(max(int(k), 1), len(centre) - 1)
            d = centre[j] - centre[j - 1]
            lane = _lane_at(centre[k], d / max(float(np.linalg.norm(d)), 1e-9), net.lanes)
            if lane is not None:
                return lane
        return None

    def reachable(a: str, b: str) -> bool:
        """Through connections (and, not ``lane_level``, lane changes) from lane ``a`` to lane
        ``b`` (``lane_level``: into ``b``'s edge, on any of its lanes)."""
        goal_edge = b.rsplit("_", 1)[0]
        seen, todo = {a}, [a]
        while todo:
            lane = todo.pop()
            edge = lane.rsplit("_", 1)[0]
            if lane == b or (lane_level and edge == goal_edge and lane != a):
                return True
            nxt = set(succ.get(lane, set()))
            if not lane_level:
                nxt |= set(by_edge.get(edge, []))
            for n in nxt - seen:
                seen.add(n)
                todo.append(n)
        return False

    made: list[dict] = []
    missing: list[dict] = []
    exact = 0
    for m in movements:
        a, b = sumo_lane(m, False), sumo_lane(m, True)
        ok = a is not None and b is not None and reachable(a, b)
        exact += int(ok and lane_level and b in succ.get(a or "", set()))
        (made if ok else missing).append(m.describe() | {"sumo_from": a, "sumo_to": b})
    vehicles = sum(m.count for m in movements)
    out = {"observed": len(movements), "made": len(made),
           "vehicles_observed": vehicles,
           "vehicles_made": sum(m["vehicles"] for m in made),
           "how": "connections from the entry lane into the exit lane's edge" if lane_level
           else "connections and lane changes from the entry lane to the exit lane",
           "missing": missing}
    if lane_level:  # lane pairs of vehicles changing lanes inside the junction are not built
        out["lane_pairs_made"] = exact
    return out

