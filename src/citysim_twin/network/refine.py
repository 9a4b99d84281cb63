"""Lane refinement: match CitySim lane polygons to SUMO lanes, patch the lanes, re-run netconvert.

1. **Measure** each refined polygon (approach lanes at intersections, all lanes on freeways) as a
   :class:`~citysim_twin.network.strips.LaneStrip` in SUMO net coordinates; its travel direction
   comes from right-hand traffic (:func:`strip_directions`), or from the lane it overlaps when the
   polygon has no opposite carriageway (ramps).
2. **Match** every centre-line sample to the nearest SUMO lane running the same way (within
   30°); a polygon is matched when most of its samples find a lane within
   :data:`MATCH_RADIUS_M`. Metrics per polygon: matched lanes, centre-line offset mean/p95 [m],
   width error [m].
3. **Patch**: an edge whose lane count differs from the polygons along it gets the polygon
   count, with pockets (:mod:`~citysim_twin.network.lane_counts`); tapering one-lane edges are
   split into pieces; each matched lane gets the polygon centre-line as its shape (outside the
   polygon, its old shape shifted by the offset at the polygon's end) and width; at
   intersections the junction takes the shape the polygons' inner ends outline (stop lines where
   the polygons end). netconvert
   applies the plain-XML patch to the net (``-s net -e patch.edg.xml``) and recomputes junctions
   and internal lanes; the metrics are measured again on the result.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np
import pandas as pd
from shapely import contains_xy, union_all
from shapely.geometry import LineString, MultiPoint, Polygon, box

from citysim_twin.errors import CitySimTwinError, display_path
from citysim_twin.geo import Georeference
from citysim_twin.io.citysim import find_recording, read_file
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.network import netconvert as nc
from citysim_twin.network.channels import Channel, make_channels
from citysim_twin.network.geometry import DIRECTION_TOL_DEG, nearest_on_polyline, strip_in_net
from citysim_twin.network.lane_counts import (
    LaneCountDecision,
    apply_lane_counts,
    decide_lane_count,
    lane_count_changes,
    lanes_for_width,
    reference_lane_width,
    split_strip,
)
from citysim_twin.network.netxml import NetLane, NetSummary, read_net
from citysim_twin.network.strips import (
    SUB_LANE_STRIDE,
    LaneStrip,
    check_inside_frame,
    group_carriageways,
    orient_right_hand,
    strips_from_pixels,
)

log = logging.getLogger(__name__)

MATCH_RADIUS_M = 2.5
"""A centre-line sample matches a lane closer than this [m]."""
SHAPE_GAP_M = 6.0
"""Measured points further apart than this along a lane keep the lane's own shape between [m]."""
MATCH_FRACTION = 0.6
"""A polygon is matched when at least this fraction of its samples match a lane [-]."""
LANE_COUNT_ROUNDS = 3
"""Lane-count patch rounds at most (each may bring more polygons within reach) [-]."""
TAPER_SPREAD_M = 0.6
"""A one-lane edge is split into pieces when its polygon's width varies more than this [m]."""
TAPER_PIECE_M = 6.0
"""Shortest piece a tapering edge is split into [m] (each piece gets its own widths)."""
TAPER_MIN_FRACTION = 0.6
"""A lane beside others tapers when its polygon narrows below this fraction of its median
width (a merge or diverge taper) [-]."""
TAPER_MAX_PIECES = 12
"""Most pieces over one taper [-] (long freeway tapers get longer pieces)."""


def strip_directions(strips: list[LaneStrip], *, gap_m: float = 1.5) -> dict[int, np.ndarray]:
    """Travel direction (unit vector) of each strip that has an opposite carriageway: groups of
    parallel lanes are paired with their nearest parallel neighbour group, and each lies to the
    right of the road centre between them (right-hand traffic). Unpaired strips are left out."""
    groups = group_carriageways(strips, gap_m=gap_m)
    out: dict[int, np.ndarray] = {}
    for g in groups:
        axis = g[0].axis
        normal = np.array([-axis[1], axis[0]])
        mid = np.mean([s.midpoint for s in g], axis=0)
        best, best_d = None, math.inf
        for h in groups:
            if h is g or abs(float(np.dot(h[0].axis, axis))) < 0.95:
                continue
            hmid = np.mean([s.midpoint for s in h], axis=0)
            along = abs(float(np.dot(hmid - mid, axis)))
            lat = abs(float(np.dot(hmid - mid, normal)))
            extent = max(s.length for s in g + h)
            if along < 0.5 * extent and lat < best_d:
                best, best_d = h, lat
        if best is None:
            continue
        lat_g = [float(np.dot(s.midpoint, normal)) for s in g]
        lat_h = [float(np.dot(s.midpoint, normal)) for s in best]
        if np.mean(lat_g) > np.mean(lat_h):
            centre_lat = 0.5 * (min(lat_g) + max(lat_h))
        else:
            centre_lat = 0.5 * (max(lat_g) + min(lat_h))
        road_centre = mid + (centre_lat - float(np.dot(mid, normal))) * normal
        cw = orient_right_hand(g, road_centre)
        for s in cw.strips:
            out[s.index] = cw.direction
    return out


@dataclass
class LaneMatch:
    """How one polygon matches the net."""

    index: int
    role: str
    lanes: list[str]
    matched: bool
    offset_mean_m: float | None
    offset_p95_m: float | None
    width_error_m: float | None
    samples: np.ndarray | None = None  # per-sample offsets of matched samples

    def describe(self) -> dict:
        polygon, sub = self.index % SUB_LANE_STRIDE, self.index // SUB_LANE_STRIDE
        return {"polygon": polygon, **({"sub_lane": sub} if sub else {}),
                "role": self.role, "sumo_lanes": self.lanes,
                "matched": self.matched, "offset_mean_m": _r(self.offset_mean_m),
                "offset_p95_m": _r(self.offset_p95_m), "width_error_m": _r(self.width_error_m)}


def _r(v):
    return None if v is None else round(float(v), 4)


def match_strip(strip: LaneStrip, direction: np.ndarray | None, net: NetSummary,
                georef: Georeference) -> tuple[LaneMatch, list[tuple[NetLane, np.ndarray]]]:
    """Match one strip to normal and internal lanes; returns the match and, per matched lane,
    the mask of its samples. Reported lanes are the normal ones (internal lanes in junctions
    between them count for the offsets)."""
    centre, axis_dir = strip_in_net(strip, georef)
    if direction is not None:
        tip = np.array(georef.site_to_sumo(*(strip.midpoint + direction)))
        base = np.array(georef.site_to_sumo(*strip.midpoint))
        want = (tip - base) / np.linalg.norm(tip - base)
    else:
        want = None
    cos_tol = math.cos(math.radians(DIRECTION_TOL_DEG))
    best_d = np.full(len(centre), np.inf)
    best_lane = np.full(len(centre), -1)
    candidates = net.lanes + net.internal_lanes
    for li, lane in enumerate(candidates):
        lo, hi = lane.shape.min(axis=0) - MATCH_RADIUS_M, lane.shape.max(axis=0) + MATCH_RADIUS_M
        near = np.all((centre >= lo) & (centre <= hi), axis=1)
        if not near.any():
            continue
        hit = nearest_on_polyline(centre, lane.shape)
        cos = hit.tangent @ (want if want is not None else axis_dir)
        ok = near & hit.interior & (hit.distance < MATCH_RADIUS_M) & (
            cos > cos_tol if want is not None else np.abs(cos) > cos_tol)
        better = ok & (hit.distance < best_d)
        best_d[better] = hit.distance[better]
        best_lane[better] = li
    matched = best_lane >= 0
    lanes_used: list[tuple[NetLane, np.ndarray]] = []
    for li in dict.fromkeys(best_lane[matched].tolist()):
        lanes_used.append((candidates[li], best_lane == li))
    names = [ln.id for ln, _ in lanes_used if not ln.edge.startswith(":")]
    ok = matched.mean() >= MATCH_FRACTION and bool(names)
    if not ok:
        return LaneMatch(strip.index, strip.role, names, False, None, None, None), lanes_used
    d = best_d[matched]
    widths = np.array([candidates[li].width for li in best_lane[matched]])
    werr = float(np.mean(np.abs(strip.widths[matched] - widths)))
    return LaneMatch(strip.index, strip.role, names, True,
                     float(d.mean()), float(np.percentile(d, 95)), werr, d), lanes_used


def evaluate(strips, directions, net, georef) -> tuple[list[LaneMatch], dict]:
    """Match all strips; (per-polygon matches, aggregate metrics)."""
    matches, used = [], {}
    for s in strips:
        m, lanes = match_strip(s, directions.get(s.index), net, georef)
        matches.append(m)
        used[s.index] = lanes
    ok = [m for m in matches if m.matched]
    pooled = np.concatenate([m.samples for m in ok]) if ok else np.array([])
    agg = {
        "matched_fraction": len(ok) / len(matches) if matches else 0.0,
        "offset_mean_m": float(np.mean([m.offset_mean_m for m in ok])) if ok else None,
        "offset_p95_m": float(np.percentile(pooled, 95)) if len(pooled) else None,
        "width_error_mean_m": float(np.mean([m.width_error_m for m in ok])) if ok else None,
    }
    return matches, agg | {"_used": used}


# ---- patch ---------------------------------------------------------------------------------
def _fmt_shape(points: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)


def lane_patch_shape(lane: NetLane, centre: np.ndarray) -> np.ndarray:
    """New shape of ``lane``: the measured centre points where they cover the lane, the old
    shape shifted by the measured offset elsewhere (so the lane keeps its full length)."""
    hit = nearest_on_polyline(centre, lane.shape)
    keep = hit.interior
    if keep.sum() == 1:  # a short piece with one sample: shift the lane onto it
        return lane.shape + (centre[keep][0] - hit.foot[keep][0])
    if keep.sum() < 2:
        return lane.shape
    c, st = centre[keep], hit.station[keep]
    order = np.argsort(st)
    c, st = c[order], st[order]
    shift = c - hit.foot[keep][order]
    seg = np.linalg.norm(np.diff(lane.shape, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    before = lane.shape[cum < st[0] - 1.0] + shift[0]
    after = lane.shape[cum > st[-1] + 1.0] + shift[-1]
    parts = [before, c[:1]]
    for k in range(1, len(c)):  # a gap between measured parts (a lane drawn in two polygons,
        # a channel between its approach and exit lanes) keeps the old shape there, shifted
        if st[k] - st[k - 1] > SHAPE_GAP_M:
            inner = (cum > st[k - 1] + 1.0) & (cum < st[k] - 1.0)
            w = ((cum[inner] - st[k - 1]) / (st[k] - st[k - 1]))[:, None]
            parts.append(lane.shape[inner] + (1 - w) * shift[k - 1] + w * shift[k])
        parts.append(c[k:k + 1])
    return np.vstack([*parts, after])


def build_patch(strips: list[LaneStrip], evaluation: dict, net: NetSummary,
                georef: Georeference, piece_widths: dict[tuple[str, int], float] | None = None
                ) -> tuple[str, dict]:
    """Plain-XML edge patch (lane shapes and widths) from the matched strips; ``piece_widths``
    gives the lane widths on the pieces of split tapering edges, by (piece, lane index)."""
    piece_widths = piece_widths or {}
    by_strip = {s.index: s for s in strips}
    per_lane: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for idx, lanes in evaluation["_used"].items():
        s = by_strip[idx]
        centre, _ = strip_in_net(s, georef)
        thinned, _ = strip_in_net(s, georef, thinned=True)
        for lane, mask in lanes:
            if not mask.any() or lane.edge.startswith(":"):
                continue  # internal lanes follow from the patched normal lanes
            # the thinned centre-line over the stretch where this lane was the match
            seg = centre[mask]
            part = seg
            if len(seg) >= 2:
                hit = nearest_on_polyline(thinned, seg)
                thin = thinned[(hit.distance < MATCH_RADIUS_M) & hit.interior]
                part = thin if len(thin) >= 2 else seg
            per_lane.setdefault(lane.id, []).append((part, s.widths[mask]))
    edges: dict[str, list[str]] = {}
    for lane_id in sorted(per_lane):
        lane = net.lane(lane_id)
        pieces = per_lane[lane_id]
        # one polygon per lane in the normal case; several (e.g. a lane drawn in two parts):
        # concatenate along the lane
        centre = np.vstack([p[0] for p in pieces])
        widths = np.concatenate([p[1] for p in pieces])
        shape = lane_patch_shape(lane, centre)
        width = piece_widths.get((lane.edge, lane.index), float(np.median(widths)))
        edges.setdefault(lane.edge, []).append(
            f'        <lane index="{lane.index}" width="{width:.2f}" '
            f'shape="{_fmt_shape(shape)}"/>')
    patched = {(lane_id.rsplit("_", 1)[0], int(lane_id.rsplit("_", 1)[1])) for lane_id in per_lane}
    for (edge, index), width in sorted(piece_widths.items()):
        if (edge, index) not in patched and edge in net.edge_nodes:
            edges.setdefault(edge, []).append(f'        <lane index="{index}" width="{width:.2f}"/>')
    lines = ["<edges>"]
    for edge in sorted(edges):
        lines.append(f'    <edge id="{edge}">')
        lines += edges[edge]
        lines.append("    </edge>")
    lines.append("</edges>")
    return "\n".join(lines) + "\n", {"edges_patched": len(edges), "lanes_patched": len(per_lane)}


def taper_splits(strips: list[LaneStrip], evaluation: dict, net: NetSummary,
                 georef: Georeference, multi_lane: bool = False
                 ) -> tuple[str | None, dict[tuple[str, int], float]]:
    """Plain-XML patch splitting edges with a tapering polygon (a ramp fanning out towards its
    gore; with ``multi_lane`` also a merge/diverge taper lane beside others, see
    :data:`TAPER_MIN_FRACTION`) into pieces of at
    least :data:`TAPER_PIECE_M` (at most :data:`TAPER_MAX_PIECES` over the taper), and the
    measured width of every matched lane on each piece (median of its polygon's cross-sections
    over the piece, interpolated where none falls inside); (None, {}) when no edge needs it.
    Piece ``k`` of edge ``E`` is ``E.tK``; widths are keyed by (piece, lane index)."""
    by_strip = {s.index: s for s in strips}
    profiles: dict[str, list[tuple[int, np.ndarray, np.ndarray]]] = {}  # edge -> lane profiles
    cuts: dict[str, list[float]] = {}
    for idx, lanes in evaluation["_used"].items():
        s = by_strip[idx]
        centre, _ = strip_in_net(s, georef)
        for lane, mask in lanes:
            n_lanes = len(net.edge_lanes(lane.edge)) if not lane.edge.startswith(":") else 0
            if n_lanes == 0 or mask.sum() < 4:
                continue
            st = nearest_on_polyline(centre[mask], lane.shape).station
            order = np.argsort(st)
            st, w = st[order], s.widths[mask][order]
            # the polygon with the most samples on a lane defines that lane's widths
            edge_profiles = profiles.setdefault(lane.edge, [])
            known = next((p for p in edge_profiles if p[0] == lane.index), None)
            if known is None or len(known[1]) < len(st):
                if known is not None:
                    edge_profiles.remove(known)
                edge_profiles.append((lane.index, st, w))
            tapering = float(w.max() - w.min()) > TAPER_SPREAD_M
            if n_lanes > 1:  # beside other lanes only a real taper (towards a point) counts
                tapering = multi_lane and float(w.min()) < TAPER_MIN_FRACTION * float(np.median(w))
            if not tapering or lane.edge in cuts:
                continue
            length = float(np.sum(np.linalg.norm(np.diff(lane.shape, axis=0), axis=1)))
            piece_m = max(TAPER_PIECE_M, float(st.max() - st.min()) / TAPER_MAX_PIECES)
            edge_cuts = [float(c) for c in np.arange(st.min() + piece_m, st.max(), piece_m)
                         if 1.0 < c < length - 1.0]
            if edge_cuts:
                cuts[lane.edge] = edge_cuts
    for edge, edge_cuts in list(cuts.items()):
        # every piece must hold samples of every lane measured on the edge
        spans: dict[int, list[float]] = {}
        for index, st, _ in profiles[edge]:
            span = spans.setdefault(index, [math.inf, -math.inf])
            span[0], span[1] = min(span[0], float(st.min())), max(span[1], float(st.max()))
        taper = edge_cuts[-1] - edge_cuts[0]
        full = [sp for sp in spans.values() if sp[1] - sp[0] >= 0.5 * taper]
        lo = max(sp[0] for sp in full)
        hi = min(sp[1] for sp in full)
        kept = [c for c in edge_cuts if lo + 1.0 < c < hi - 1.0]
        if kept:
            cuts[edge] = kept
        else:
            del cuts[edge]
    if not cuts:
        return None, {}
    widths: dict[tuple[str, int], float] = {}
    for edge, edge_cuts in cuts.items():
        length = float(np.sum(np.linalg.norm(np.diff(net.edge_lanes(edge)[0].shape, axis=0),
                                             axis=1)))
        bounds = [0.0, *edge_cuts, max(length, edge_cuts[-1] + 1.0)]
        for index, st, w in profiles[edge]:
            for k, (a, b) in enumerate(pairwise(bounds)):
                inside = (st >= a) & (st < b)
                piece = edge if k == 0 else f"{edge}.t{k}"
                widths[(piece, index)] = float(np.median(w[inside]) if inside.any()
                                               else np.interp(0.5 * (a + b), st, w))
    lines = ["<edges>"]
    for edge in sorted(cuts):
        lines.append(f'    <edge id="{edge}">')
        lines += [f'        <split pos="{p:.2f}" idBefore="{edge if k == 1 else f"{edge}.t{k - 1}"}" '
                  f'idAfter="{edge}.t{k}"/>' for k, p in enumerate(cuts[edge], start=1)]
        lines.append("    </edge>")
    lines.append("</edges>")
    return "\n".join(lines) + "\n", widths


def junction_shapes(strips: list[LaneStrip], directions: dict, evaluation: dict,
                    net: NetSummary, georef: Georeference) -> tuple[str | None, dict]:
    """Plain-XML node patch: each junction that at least three matched edges enter gets the
    convex hull of its polygons' inner ends (stop lines of the approaches, starts of the
    departures) as its shape, so SUMO's stop lines sit where the polygons end."""
    ends: dict[str, list[np.ndarray]] = {}
    entering: dict[str, set[str]] = {}
    by_strip = {s.index: s for s in strips}
    for idx, lanes in evaluation["_used"].items():
        d = directions.get(idx)
        if d is None:
            continue
        s = by_strip[idx].oriented(d)
        normal = np.array([-d[1], d[0]])
        for lane, _ in lanes:
            if lane.edge.startswith(":"):
                continue
            frm, to = net.edge_nodes[lane.edge]
            for node, k in ((to, -1), (frm, 0)):
                half = 0.5 * s.widths[k] * normal
                pts = np.array([s.centre[k] + half, s.centre[k] - half])
                ends.setdefault(node, []).append(np.c_[georef.site_to_sumo(pts[:, 0], pts[:, 1])])
            entering.setdefault(to, set()).add(lane.edge)
    lines, facts = [], {}
    for node in sorted(n for n, edges in entering.items() if len(edges) >= 3):
        pts = np.unique(np.round(np.vstack(ends[node]), 3), axis=0)
        if len(pts) < 3:
            continue
        poly = MultiPoint([tuple(p) for p in pts]).convex_hull
        if poly.geom_type != "Polygon":
            continue
        hull = np.asarray(poly.exterior.coords)[:-1]
        shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in hull)
        lines.append(f'    <node id="{node}" shape="{shape}"/>')
        facts[node] = len(hull)
    if not lines:
        return None, {}
    return "<nodes>\n" + "\n".join(lines) + "\n</nodes>\n", facts


def _apply_patch(net_path: Path, patch_text: str, patch: Path, out: Path,
                 node_text: str | None = None) -> Path:
    patch.write_text(patch_text, encoding="utf-8")
    nodes = []
    if node_text is not None:
        node_file = patch.with_name(patch.name.replace(".edg.xml", ".nod.xml"))
        node_file.write_text(node_text, encoding="utf-8")
        nodes = ["--node-files", node_file.name]
    nc.run_netconvert(["--sumo-net-file", net_path.name, "--edge-files", patch.name, *nodes,
                       "--output-file", out.name], cwd=out.parent, what=f"lane patch {patch.name}")
    nc.make_deterministic(out)
    return out


# ---- lanes as drawn ------------------------------------------------------------------------
def net_directions(strips: list[LaneStrip], directions: dict, net: NetSummary,
                   georef: Georeference) -> dict[int, np.ndarray]:
    """Travel directions of the strips without an opposite carriageway (ramps, channels): the
    way the net's lanes within :data:`MATCH_RADIUS_M` of their centre-line run."""
    out: dict[int, np.ndarray] = {}
    for s in strips:
        if s.index in directions:
            continue
        centre, axis_dir = strip_in_net(s, georef)
        votes = 0.0
        for lane in net.lanes:
            hit = nearest_on_polyline(centre, lane.shape)
            ok = hit.interior & (hit.distance < MATCH_RADIUS_M)
            votes += float(np.sum(hit.tangent[ok] @ axis_dir))
        if votes != 0.0:
            out[s.index] = s.axis if votes > 0 else -s.axis
    return out


@dataclass(frozen=True)
class LaneEvidence:
    """A recording's tracks (site frame) that may show how many lanes a wide polygon holds."""

    tracks: pd.DataFrame  # track_id, x, y (site frame [m])
    source: str
    synthetic: bool


def site_lane_evidence(scenario) -> LaneEvidence | None:
    """The site's bundled recording (``[data] sample``) as lane evidence, or None. A SYNTHETIC
    sample is read and reported, but never decides (it shows the net it was simulated on)."""
    sample = scenario.section("data").get("sample")
    if not sample:
        return None
    folder = scenario.resolve(sample)
    try:
        rec = find_recording(folder, scenario)
        frames = [read_file(p, scenario, segment=i)[0]
                  for i, p in enumerate(rec.trajectory_files)]
    except (CitySimTwinError, OSError) as exc:
        log.info("no lane evidence from %s: %s", display_path(folder), exc)
        return None
    if not frames:
        return None
    tracks = pd.concat(frames, ignore_index=True)[["track_id", "x", "y"]]
    return LaneEvidence(tracks, f"the bundled sample {sample}", bool(rec.synthetic))


def lateral_offsets(strip: LaneStrip, direction: np.ndarray, lane_width_m: float, lanes: int,
                    evidence: LaneEvidence) -> tuple[np.ndarray, int]:
    """Per vehicle, its median lateral position [m] from the right border of ``strip`` over the
    cross-sections wide enough for ``lanes`` lanes; (positions, vehicles)."""
    s = strip.oriented(direction)
    df = evidence.tracks
    poly = Polygon(s.outline).buffer(0)
    x, y = df["x"].to_numpy(float), df["y"].to_numpy(float)
    lo, hi = s.outline.min(axis=0), s.outline.max(axis=0)
    box = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
    inside = np.zeros(len(df), dtype=bool)
    inside[box] = contains_xy(poly, x[box], y[box])
    if not inside.any():
        return np.array([]), 0
    pts = np.c_[x[inside], y[inside]]
    ids = df["track_id"].to_numpy()[inside]
    hit = nearest_on_polyline(pts, s.centre)
    stations = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(s.centre, axis=0), axis=1))])
    w = np.interp(hit.station, stations, s.widths)
    left = np.c_[-hit.tangent[:, 1], hit.tangent[:, 0]]
    lat = np.einsum("ij,ij->i", pts - hit.foot, left) + 0.5 * w
    wide = lanes_for_width(w, lane_width_m) >= lanes
    per_track = [float(np.median(lat[wide & (ids == k)])) for k in np.unique(ids[wide])]
    return np.asarray(per_track), len(per_track)


def lanes_as_drawn(strips: list[LaneStrip], directions: dict, evidence: LaneEvidence | None
                   ) -> tuple[list[LaneStrip], dict, list[LaneCountDecision], float]:
    """Every polygon's lane-count decision (:func:`decide_lane_count`) and the strips with each
    polygon drawn several lanes wide replaced by one strip per lane; (strips, directions,
    decisions, the site's lane width [m])."""
    lane_w = reference_lane_width(strips)
    out: list[LaneStrip] = []
    dirs: dict[int, np.ndarray | None] = dict(directions)
    decisions: list[LaneCountDecision] = []
    for s in strips:
        d = directions.get(s.index)
        decision = decide_lane_count(s, lane_w)
        if decision.lanes > 1 and evidence is not None and d is not None:
            offsets, n = lateral_offsets(s, d, lane_w, decision.lanes, evidence)
            decision = decide_lane_count(s, lane_w, offsets, n, evidence.source,
                                         evidence=not evidence.synthetic)
        if decision.lanes > 1 and d is None:
            decision.reason += "; kept as one lane: no travel direction known to order its lanes"
            decision.lanes, decision.widths = 1, [decision.width_m]
        decisions.append(decision)
        parts = split_strip(s, decision, d, lane_w) if decision.lanes > 1 and d is not None \
            else [s]
        for p in parts:
            dirs[p.index] = d
        out += parts
    return out, {k: v for k, v in dirs.items() if v is not None}, decisions, lane_w


def _channel_widths(channels: list[Channel], strips: list[LaneStrip], evaluation: dict
                    ) -> dict[tuple[str, int], float]:
    """Width of each channel lane: that of the approach lane polygon feeding it [m]."""
    by_strip = {s.index: s for s in strips}
    out = {}
    for c in channels:
        feeding = f"{c.from_edge}_{c.from_lane}"
        for idx, lanes in sorted(evaluation["_used"].items()):
            if any(lane.id == feeding for lane, _ in lanes):
                out[(c.edge, 0)] = float(np.median(by_strip[idx].widths))
                c.width = out[(c.edge, 0)]
                break
    return out


def channel_decisions(scenario, channels: list[Channel], skipped: dict[int, str]
                      ) -> list[LaneCountDecision]:
    """The lane-count decisions of the right-turn channel polygons: one lane of its own edge
    per channel made (the lane feeding it), else the reason it stayed in the junction."""
    indices = [c.polygon for c in channels] + sorted(skipped)
    strips = {s.index: s for s in strips_from_pixels(site_lane_polygons(scenario), scenario.georef,
                                                     indices)}
    out = []
    for c in channels:
        w = float(np.median(strips[c.polygon].widths))
        out.append(LaneCountDecision(
            c.polygon, w, 1, [c.width],
            f"1 lane: right-turn channel ([lanes] right_turn_channels), its own edge {c.edge} "
            f"from lane {c.from_lane} of {c.from_edge} to lane {c.to_lane} of {c.to_edge}; one "
            f"lane like the approach lane feeding it (the polygon's {w:.2f} m median width is the "
            "corner's taper, not lanes)", "connections"))
    for p, why in sorted(skipped.items()):
        w = float(np.median(strips[p].widths))
        out.append(LaneCountDecision(p, w, 0, [], f"not an edge of its own: {why}", "connections"))
    return out


# ---- the step ------------------------------------------------------------------------------
def refine_strips(scenario, settings) -> list[LaneStrip]:
    """The polygons to refine: ``[build] refine_lanes`` (list) or ``approach_lanes`` [lo, hi]
    (inclusive), default all; checked to lie inside the drone frame."""
    polygons = site_lane_polygons(scenario)
    check_inside_frame(polygons, scenario.frame_size_px, str(scenario.lanes_path))
    if "refine_lanes" in settings:
        indices = [int(i) for i in settings["refine_lanes"]]
    elif "approach_lanes" in settings:
        lo, hi = settings["approach_lanes"]
        indices = list(range(int(lo), int(hi) + 1))
    else:
        indices = list(range(len(polygons)))
    roles = {int(k): str(v) for k, v in settings.get("lane_roles", {}).items()}
    return strips_from_pixels(polygons, scenario.georef, indices, roles)


MAP_SHIFT_CELL_M = 0.5
"""Cell of the rasters :func:`map_shift` correlates [m]."""
MAP_SHIFT_SEARCH_M = 20.0
"""Largest map displacement :func:`map_shift` looks for, per axis [m]."""
MAP_SHIFT_MIN_COVER = 0.3
"""Below this share of the polygons' area covered at the best shift, :func:`map_shift` finds
no displacement (the map's lanes are not the polygons' within reach) [-]."""


def map_shift(strips: list[LaneStrip], net: NetSummary, georef: Georeference) -> dict:
    """How far a map's lanes lie from the lane polygons (``georef``'s frame): the translation
    [m] (net axes = local east/north) that moved onto the polygons makes the map's lane areas
    (lane shapes, buffered by half their width) cover them most, found by cross-correlating
    0.5 m rasters within ±:data:`MAP_SHIFT_SEARCH_M` (whole carriageways decide, so a shift by a
    lane width is not mistaken for a match). Facts: ``shift_m`` [dx, dy], ``distance_m`` (both
    None when even the best shift covers less than :data:`MAP_SHIFT_MIN_COVER`), the fraction
    of the polygons' area the map covers as it is and once moved."""
    outlines = [np.column_stack(georef.site_to_sumo(s.outline[:, 0], s.outline[:, 1]))
                for s in strips]
    polys = union_all([Polygon(o).buffer(0) for o in outlines])
    x0, y0, x1, y1 = polys.bounds
    pad = MAP_SHIFT_SEARCH_M + MAP_SHIFT_CELL_M
    window = box(x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    lanes = union_all([LineString(ln.shape).buffer(ln.width / 2, cap_style="flat")
                       for ln in net.lanes if len(ln.shape) >= 2
                       and LineString(ln.shape).intersects(window)]).intersection(window)
    xs = np.arange(x0 - pad, x1 + pad, MAP_SHIFT_CELL_M) + MAP_SHIFT_CELL_M / 2
    ys = np.arange(y0 - pad, y1 + pad, MAP_SHIFT_CELL_M) + MAP_SHIFT_CELL_M / 2
    X, Y = np.meshgrid(xs, ys)
    a = contains_xy(polys, X, Y).astype(float)
    b = contains_xy(lanes, X, Y).astype(float)
    shape = (2 * a.shape[0], 2 * a.shape[1])  # zero padding: no wrap-around
    corr = np.fft.irfft2(np.fft.rfft2(a, shape) * np.conj(np.fft.rfft2(b, shape)), shape)
    k = int(round(MAP_SHIFT_SEARCH_M / MAP_SHIFT_CELL_M))
    rows = np.r_[0:k + 1, shape[0] - k:shape[0]]
    cols = np.r_[0:k + 1, shape[1] - k:shape[1]]
    sub = corr[np.ix_(rows, cols)]
    i, j = (int(v) for v in np.unravel_index(int(np.argmax(sub)), sub.shape))
    dy = _peak(sub[:, j], i) + (rows[i] if rows[i] <= k else rows[i] - shape[0])
    dx = _peak(sub[i, :], j) + (cols[j] if cols[j] <= k else cols[j] - shape[1])
    area = max(float(a.sum()), 1.0)
    dx, dy = dx * MAP_SHIFT_CELL_M, dy * MAP_SHIFT_CELL_M
    facts: dict = {"shift_m": [round(float(dx), 2), round(float(dy), 2)],
                   "distance_m": round(float(math.hypot(dx, dy)), 2),
                   "covered_as_is": round(max(float(corr[0, 0]), 0.0) / area, 3),
                   "covered_moved": round(max(float(sub[i, j]), 0.0) / area, 3),
                   "cell_m": MAP_SHIFT_CELL_M, "search_m": MAP_SHIFT_SEARCH_M}
    if facts["covered_moved"] < MAP_SHIFT_MIN_COVER:  # no shift within reach lays it on them
        facts |= {"shift_m": None, "distance_m": None}
    return facts


def _peak(values: np.ndarray, i: int) -> float:
    """Sub-cell offset of the maximum ``values[i]`` (a parabola through it and its neighbours,
    wrapping around the ends as the correlation does)."""
    lo, mid, hi = values[i - 1], values[i], values[(i + 1) % len(values)]
    den = lo - 2.0 * mid + hi
    return 0.0 if den >= 0 else float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5))


def polygon_map_shift(scenario, settings, net_path: Path, georef: Georeference) -> dict | None:
    """:func:`map_shift` of the net ``net_path`` against the polygons the build refines (None
    when the site has no lane polygons or refinement is off)."""
    if scenario.lanes_path is None or settings.get("refine", True) is False:
        return None
    return map_shift(refine_strips(scenario, settings), read_net(net_path), georef)


def _by_role(matches: list[LaneMatch]) -> dict:
    """Matched count, mean offset and width error per lane role (after refinement)."""
    out = {}
    for role in sorted({m.role for m in matches}):
        ms = [m for m in matches if m.role == role]
        ok = [m for m in ms if m.matched]
        out[role] = {"polygons": len(ms), "matched": len(ok),
                     "offset_mean_m": _r(np.mean([m.offset_mean_m for m in ok])) if ok else None,
                     "width_error_mean_m": _r(np.mean([m.width_error_m for m in ok])) if ok
                     else None}
    return out


def assign_roles(strips: list[LaneStrip], directions: dict, scenario) -> None:
    """Label strips for the report: at intersections ``approach``/``departure`` (travel towards
    or away from the frame centre); elsewhere the scenario's ``[lanes]`` lists (``mainline``,
    ``auxiliary``, ``ramps``), else ``lane``."""
    lanes = scenario.section("lanes")
    named = {int(i): role for key, role in (("mainline", "mainline"), ("auxiliary", "auxiliary"),
                                            ("ramps", "ramp"))
             for i in lanes.get(key, [])}
    w, h = scenario.frame_size_px
    centre = np.array(scenario.georef.px_to_site(w / 2, h / 2), float)
    for s in strips:
        d = directions.get(s.index)
        if scenario.kind == "intersection" and d is not None:
            s.role = "approach" if float(np.dot(d, centre - s.midpoint)) > 0 else "departure"
        else:
            s.role = named.get(s.index, "lane")


def refine_network(net_path: Path, work: Path, site, scenario, settings, georef: Georeference,
                   report: dict, evidence: LaneEvidence | None = None) -> Path:
    """Refine ``net_path``; returns the refined net (in ``work``) and fills ``report``.
    ``evidence``: a recording whose tracks may show the lanes of wide polygons (default: the
    site's bundled sample, see :func:`site_lane_evidence`)."""
    if scenario.lanes_path is None or settings.get("refine", True) is False:
        for key in ("lanes_matched_fraction", "lane_offset_mean_m", "lane_offset_p95_m",
                    "lane_offset_mean_m_before", "width_error_mean_m"):
            report.setdefault(key, None)
        return net_path
    strips = refine_strips(scenario, settings)
    directions = strip_directions(strips, gap_m=float(settings.get("carriageway_gap_m", 1.5)))
    assign_roles(strips, directions, scenario)
    net = read_net(net_path)
    directions |= net_directions(strips, directions, net, georef)
    if evidence is None:
        evidence = site_lane_evidence(scenario)
    strips, directions, decisions, lane_w = lanes_as_drawn(strips, directions, evidence)
    report["lane_count_decisions"] = [d.describe() for d in decisions]
    report["lane_width_m"] = round(lane_w, 3)
    before, agg_before = evaluate(strips, directions, net, georef)
    current, evaluation = net_path, agg_before
    counts = []
    for rnd in range(LANE_COUNT_ROUNDS):  # a widened edge brings outer polygons into reach
        changes = lane_count_changes(strips, directions, net, georef)
        if not changes:
            break
        current = apply_lane_counts(current, changes, work, f"{site}.r{rnd}")
        net = read_net(current)
        counts += changes
    if counts:
        _, evaluation = evaluate(strips, directions, net, georef)
    split_text, piece_widths = taper_splits(strips, evaluation, net, georef,
                                            multi_lane=scenario.kind == "freeway")
    if split_text is not None:
        current = _apply_patch(current, split_text, work / f"{site}.split.edg.xml",
                               work / f"{site}.split.net.xml")
        net = read_net(current)
        _, evaluation = evaluate(strips, directions, net, georef)
    if settings.get("right_turn_channels", True) is not False:  # before the lane patch: the
        # passes that split edges for the channels do not keep the lanes' own shapes
        current, channels, skipped = make_channels(current, work, site, scenario, georef)
        if channels:
            net = read_net(current)
            _, evaluation = evaluate(strips, directions, net, georef)
            piece_widths |= _channel_widths(channels, strips, evaluation)
        decisions += channel_decisions(scenario, channels, skipped)
        report["right_turn_channels"] = [c.describe() for c in channels]
        report["lane_count_decisions"] = [d.describe() for d in decisions]
    patch_text, patch_facts = build_patch(strips, evaluation, net, georef, piece_widths)
    patch_facts["tapering_edges_split"] = 0 if split_text is None else split_text.count("<edge ")
    patch_facts["lane_count_changes"] = [c.describe() for c in counts]
    node_text = None
    if scenario.kind == "intersection" and settings.get("stop_lines_from_polygons", True):
        node_text, patch_facts["junction_shapes"] = junction_shapes(
            strips, directions, evaluation, net, georef)
    refined = _apply_patch(current, patch_text, work / f"{site}.lanes.edg.xml",
                           work / f"{site}.refined.net.xml", node_text)
    after, agg_after = evaluate(strips, directions, read_net(refined), georef)
    report.update(
        lanes_matched_fraction=agg_after["matched_fraction"],
        lanes_matched_fraction_before=agg_before["matched_fraction"],
        lane_offset_mean_m=agg_after["offset_mean_m"],
        lane_offset_p95_m=agg_after["offset_p95_m"],
        lane_offset_mean_m_before=agg_before["offset_mean_m"],
        lane_offset_p95_m_before=agg_before["offset_p95_m"],
        width_error_mean_m=agg_after["width_error_mean_m"],
        width_error_mean_m_before=agg_before["width_error_mean_m"],
        lane_patch=patch_facts,
        lanes=[{"before": b.describe(), "after": a.describe()}
               for b, a in zip(before, after, strict=True)],
        lanes_by_role=_by_role(after),
    )
    log.info("%s: lanes matched %.0f%%, offset %.2f m -> %.2f m", site,
             100 * agg_after["matched_fraction"], agg_before["offset_mean_m"] or math.nan,
             agg_after["offset_mean_m"] or math.nan)
    return refined
