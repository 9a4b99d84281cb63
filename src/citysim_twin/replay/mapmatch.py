"""Map matching: observed tracks → a SUMO route (edge sequence) and a lane per sample.

Owns the geometric link between drone tracks and a SUMO network. It reads the net with
:mod:`sumolib` (no simulation) and indexes every lane segment (normal and junction-internal
lanes) in a :class:`scipy.spatial.cKDTree`.

Matching one vehicle (all positions are the **front-bumper centre** in SUMO coordinates, since
that is the point SUMO places on a lane):

1. *Candidates* — for every sample, the nearest lane whose direction agrees with the vehicle's
   heading (``max_angle_deg``) within ``max_distance_m``; farther samples are *unmatched*.
2. *Route* — the sequence of normal edges the samples lie on, with short blips (fewer than
   ``min_run`` samples, jitter at lane ends) dropped and gaps closed by the shortest connected
   path in the edge graph. A track that starts or ends inside a junction gets the junction's
   entry/exit edge added so that the route always starts and ends on normal edges.
3. *Lanes* — on normal edges the nearest lane of the routed edge, with lane-change flicker
   shorter than ``min_lane_run`` samples removed unless the sample lies outside the smoothed
   lane (then the geometric lane wins, which is also what SUMO's ``moveToXY`` accepts); inside
   a junction the internal lanes of the connection (from-edge → to-edge) that fits the samples
   best, in driving order.

A vehicle whose route cannot be built (no samples near the network, edges that no path
connects) is returned with ``ok=False`` and a reason; callers report it and skip it.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import sumolib

from citysim_twin.tracks import front_from_centre

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

log = logging.getLogger(__name__)


def _kdtree(points: np.ndarray) -> cKDTree:
    """A KD-tree over ``points`` [m] (scipy.spatial loaded on first use: ~0.3 s of CLI start-up)."""
    from scipy.spatial import cKDTree  # noqa: PLC0415 (scipy.spatial: CLI start-up)

    return cKDTree(points)


SEGMENT_MAX_M = 2.0
"""Lane shapes are split into pieces no longer than this [m] before indexing."""


# ---------------------------------------------------------------------------------------------
# network index
# ---------------------------------------------------------------------------------------------
@dataclass
class LaneIndex:
    """Every drivable lane of a SUMO net, its connections, and a KD-tree over its segments."""

    lane_ids: list[str]
    edge_ids: list[str]
    lane_number: np.ndarray  # index of the lane within its edge
    internal: np.ndarray  # bool: junction-internal lane
    width: np.ndarray  # [m]
    length: np.ndarray  # [m]
    seg_a: np.ndarray  # (M, 2) segment start [m]
    seg_d: np.ndarray  # (M, 2) segment vector [m]
    seg_len: np.ndarray  # (M,) [m]
    seg_off: np.ndarray  # (M,) offset of the segment start along its lane [m]
    seg_lane: np.ndarray  # (M,) lane index
    tree: cKDTree
    seg_reach: float  # half the longest segment [m]
    lanes_of_edge: dict[str, list[int]]
    edge_successors: dict[str, set[str]]  # normal edge → normal edges reachable through a junction
    connections: dict[tuple[str, str], list[tuple[int, int, tuple[int, ...]]]]
    """(from edge, to edge) → [(from lane idx, to lane idx, internal lane chain)]"""
    lane_pos: dict[str, int] = field(default_factory=dict)
    _seg_start: np.ndarray | None = field(default=None, repr=False)
    _seg_end: np.ndarray | None = field(default=None, repr=False)
    _lane_trees: dict = field(default_factory=dict, repr=False)
    _seg_bearing: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def from_net(cls, net_file: str | Path, vclass: str = "passenger") -> LaneIndex:
        """Index the lanes of ``net_file`` that allow ``vclass``."""
        net = sumolib.net.readNet(str(net_file), withInternal=True)
        lane_ids: list[str] = []
        edge_ids: list[str] = []
        numbers, internal, widths, lengths = [], [], [], []
        seg_a, seg_b, seg_off, seg_lane = [], [], [], []
        lanes_of_edge: dict[str, list[int]] = {}
        lane_obj = []
        for edge in net.getEdges(withInternal=True):
            func = edge.getFunction()
            if func not in ("", "normal", "internal"):
                continue  # crossings, walking areas
            for lane in edge.getLanes():
                if not lane.allows(vclass):
                    continue
                shape = np.asarray(lane.getShape(), float)[:, :2]
                if len(shape) < 2:
                    continue
                k = len(lane_ids)
                lane_ids.append(lane.getID())
                edge_ids.append(edge.getID())
                lanes_of_edge.setdefault(edge.getID(), []).append(k)
                numbers.append(lane.getIndex())
                internal.append(func == "internal")
                widths.append(lane.getWidth())
                lane_obj.append(lane)
                a, b, off = _split_polyline(shape, SEGMENT_MAX_M)
                lengths.append(float(off[-1] + np.hypot(*(b[-1] - a[-1]))))
                seg_a.append(a)
                seg_b.append(b)
                seg_off.append(off)
                seg_lane.append(np.full(len(a), k, np.int32))
        if not lane_ids:
            raise ValueError(f"{net_file}: no lane allows vehicle class '{vclass}'")
        a = np.concatenate(seg_a)
        d = np.concatenate(seg_b) - a
        seg_len = np.hypot(d[:, 0], d[:, 1])
        pos = {lid: i for i, lid in enumerate(lane_ids)}
        successors: dict[int, list[int]] = {}
        for k, lane in enumerate(lane_obj):
            nxt = []
            for con in lane.getOutgoing():
                via = con.getViaLaneID()
                target = via if via else con.getToLane().getID()
                if target in pos:
                    nxt.append(pos[target])
            successors[k] = nxt
        edge_succ: dict[str, set[str]] = {}
        connections: dict[tuple[str, str], list] = {}
        internal_arr = np.asarray(internal, bool)
        for k in range(len(lane_ids)):
            if internal_arr[k]:
                continue
            for first in successors[k]:
                chain, end = _follow_internal(first, successors, internal_arr)
                if end is None:
                    continue
                fe, te = edge_ids[k], edge_ids[end]
                edge_succ.setdefault(fe, set()).add(te)
                connections.setdefault((fe, te), []).append(
                    (k, end, tuple(chain))
                )
        return cls(
            lane_ids=lane_ids,
            edge_ids=edge_ids,
            lane_number=np.asarray(numbers, np.int32),
            internal=internal_arr,
            width=np.asarray(widths, float),
            length=np.asarray(lengths, float),
            seg_a=a,
            seg_d=d,
            seg_len=seg_len,
            seg_off=np.concatenate(seg_off),
            seg_lane=np.concatenate(seg_lane),
            tree=_kdtree(a + d / 2.0),
            seg_reach=float(seg_len.max() / 2.0),
            lanes_of_edge=lanes_of_edge,
            edge_successors=edge_succ,
            connections=connections,
            lane_pos=pos,
        )

    # ---- geometry queries -------------------------------------------------------------
    def project(self, xy: np.ndarray, segs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance [m] and lane offset [m] of points ``xy`` (n, 2) on segments ``segs`` (n, k)."""
        a = self.seg_a[segs]
        d = self.seg_d[segs]
        ln = np.maximum(self.seg_len[segs], 1e-9)
        rel = xy[:, None, :] - a
        u = np.clip((rel[..., 0] * d[..., 0] + rel[..., 1] * d[..., 1]) / (ln * ln), 0.0, 1.0)
        ex = rel[..., 0] - u * d[..., 0]
        ey = rel[..., 1] - u * d[..., 1]
        return np.sqrt(ex * ex + ey * ey), self.seg_off[segs] + u * ln

    def segments_of(self, lanes) -> np.ndarray:
        """Indices of the segments of ``lanes`` (segments of a lane are contiguous)."""
        if self._seg_start is None or self._seg_end is None:
            change = np.flatnonzero(np.diff(self.seg_lane)) + 1
            self._seg_start = np.r_[0, change]
            self._seg_end = np.r_[change, len(self.seg_lane)]
        seg_start, seg_end = self._seg_start, self._seg_end
        return np.concatenate([np.arange(seg_start[k], seg_end[k]) for k in np.atleast_1d(lanes)])

    def lane_tree(self, k: int) -> tuple[cKDTree, np.ndarray]:
        """KD-tree over the segment midpoints of lane ``k`` and those segments' indices."""
        cached = self._lane_trees.get(k)
        if cached is None:
            segs = self.segments_of([k])
            cached = (_kdtree(self.seg_a[segs] + self.seg_d[segs] / 2.0), segs)
            self._lane_trees[k] = cached
        return cached

    def distance_to_lane(self, xy: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Distance [m] and lane offset [m] of each point to lane ``k`` (nearest segment)."""
        tree, segs = self.lane_tree(k)
        kk = min(3, len(segs))
        _, near = tree.query(xy, k=kk)
        near = segs[np.asarray(near).reshape(len(xy), kk)]
        dist, off = self.project(xy, near)
        j = dist.argmin(axis=1)
        rows = np.arange(len(xy))
        return dist[rows, j], off[rows, j]

    def nearest_on_lanes(
        self, xy: np.ndarray, lanes: list[int] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each point, the nearest of ``lanes``: (lane idx, distance [m], lane offset [m])."""
        lanes = [int(k) for k in np.atleast_1d(lanes)]
        if len(xy) == 0:
            return np.zeros(0, int), np.zeros(0), np.zeros(0)
        d, o = self.distances_to_lanes(xy, lanes)
        j = d.argmin(axis=1)
        rows = np.arange(len(xy))
        return np.asarray(lanes)[j], d[rows, j], o[rows, j]

    def distances_to_lanes(self, xy: np.ndarray, lanes) -> tuple[np.ndarray, np.ndarray]:
        """Distance [m] and lane offset [m] of each point to each of ``lanes``: two (n, L) arrays."""
        d = np.empty((len(xy), len(lanes)))
        o = np.empty((len(xy), len(lanes)))
        for j, k in enumerate(lanes):
            d[:, j], o[:, j] = self.distance_to_lane(xy, int(k))
        return d, o

    def candidates(
        self,
        xy: np.ndarray,
        bearing_deg: np.ndarray,
        *,
        max_distance_m: float,
        max_angle_deg: float,
        k: int = 8,
        chunk: int = 100_000,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest heading-compatible lane per point: (lane idx or −1, distance [m], offset [m]).

        The ``k`` nearest segments are tried first; points without a compatible one among them
        are retried with ``6·k`` segments.
        """
        n = len(xy)
        lane = np.full(n, -1, np.int64)
        dist = np.full(n, np.inf)
        off = np.zeros(n)
        for c0 in range(0, n, chunk):
            sl = slice(c0, min(c0 + chunk, n))
            lane[sl], dist[sl], off[sl] = self._candidates(
                xy[sl], bearing_deg[sl], max_distance_m, max_angle_deg, k
            )
        retry = np.flatnonzero(lane < 0)
        if len(retry) and k < len(self.seg_a):
            lane[retry], dist[retry], off[retry] = self._candidates(
                xy[retry], bearing_deg[retry], max_distance_m, max_angle_deg, 6 * k
            )
        return lane, dist, off

    def _candidates(self, xy, bearing_deg, max_distance_m, max_angle_deg, k):
        n = len(xy)
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        if self._seg_bearing is None:
            self._seg_bearing = np.degrees(np.arctan2(self.seg_d[:, 0], self.seg_d[:, 1]))
        k = min(k, len(self.seg_a))
        _, segs = self.tree.query(xy, k=k, distance_upper_bound=max_distance_m + self.seg_reach)
        segs = np.asarray(segs).reshape(n, k)
        valid = segs < len(self.seg_a)
        segs = np.where(valid, segs, 0)
        dist, off = self.project(xy, segs)
        dang = np.abs((self._seg_bearing[segs] - bearing_deg[:, None] + 180.0) % 360.0 - 180.0)
        score = np.where(valid & (dang <= max_angle_deg) & (dist <= max_distance_m), dist, np.inf)
        j = score.argmin(axis=1)
        rows = np.arange(n)
        found = np.isfinite(score[rows, j])
        lane = np.where(found, self.seg_lane[segs[rows, j]], -1)
        return lane, np.where(found, dist[rows, j], np.inf), off[rows, j]

    def edge_path(self, start: str, goal: str, max_edges: int = 6) -> list[str] | None:
        """Shortest (fewest edges) connected path ``start … goal`` through junctions, or None."""
        if start == goal:
            return [start]
        prev: dict[str, str | None] = {start: None}
        queue = deque([(start, 0)])
        while queue:
            e, depth = queue.popleft()
            if depth >= max_edges:
                continue
            for nxt in sorted(self.edge_successors.get(e, ())):
                if nxt in prev:
                    continue
                prev[nxt] = e
                if nxt == goal:
                    path = [goal]
                    while (before := prev[path[-1]]) is not None:
                        path.append(before)
                    return path[::-1]
                queue.append((nxt, depth + 1))
        return None


def _split_polyline(shape: np.ndarray, max_len: float):
    """Segments (start, end, offset of start [m]) of a polyline, each at most ``max_len``."""
    starts, ends, offs = [], [], []
    acc = 0.0
    for p, q in zip(shape[:-1], shape[1:]):
        seg = float(np.hypot(*(q - p)))
        if seg <= 1e-9:
            continue
        n = max(1, int(np.ceil(seg / max_len)))
        t = np.linspace(0.0, 1.0, n + 1)
        pts = p + t[:, None] * (q - p)
        starts.append(pts[:-1])
        ends.append(pts[1:])
        offs.append(acc + t[:-1] * seg)
        acc += seg
    if not starts:  # degenerate shape: keep one zero-length segment
        return shape[:1], shape[:1], np.zeros(1)
    return np.concatenate(starts), np.concatenate(ends), np.concatenate(offs)


def _follow_internal(first: int, successors: dict, internal: np.ndarray):
    """Internal lane chain from ``first`` to the next normal lane: (chain, normal lane or None)."""
    chain: list[int] = []
    k = first
    for _ in range(8):
        if not internal[k]:
            return chain, k
        chain.append(k)
        nxt = successors.get(k, [])
        if not nxt:
            return chain, None
        k = nxt[0]
    return chain, None


# ---------------------------------------------------------------------------------------------
# matching
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MatchOptions:
    """Tuning of :func:`match_vehicle` (distances [m], angles [deg], runs in samples)."""

    max_distance_m: float = 5.0
    max_angle_deg: float = 60.0
    min_run: int = 4
    min_lane_run: int = 10
    min_matched_fraction: float = 0.5


@dataclass
class VehicleMatch:
    """Result for one vehicle: route and per-sample lane (indices into the :class:`LaneIndex`)."""

    ok: bool
    route: list[str]
    lane: np.ndarray  # (n,) lane idx per sample
    lane_pos: np.ndarray  # (n,) [m] offset of the front bumper along its lane
    distance: np.ndarray  # (n,) [m] front bumper to the lane centre-line
    matched: np.ndarray  # (n,) bool: within max_distance_m of the network
    reason: str = ""

    @property
    def unmatched_samples(self) -> int:
        return int((~self.matched).sum())


def match_vehicle(
    index: LaneIndex,
    xy: np.ndarray,
    bearing_deg: np.ndarray,
    options: MatchOptions = MatchOptions(),
    candidates: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> VehicleMatch:
    """Match one vehicle's samples (front bumper [m, SUMO], bearing [deg]) in time order.

    ``candidates`` = :meth:`LaneIndex.candidates` of these samples when already computed.
    """
    n = len(xy)
    if candidates is None:
        candidates = index.candidates(
            xy, bearing_deg, max_distance_m=options.max_distance_m,
            max_angle_deg=options.max_angle_deg,
        )
    lane, dist, off = candidates
    matched = lane >= 0

    def fail(reason: str) -> VehicleMatch:
        return VehicleMatch(False, [], lane, off, dist, matched, reason)

    if n == 0:
        return fail("no samples")
    if matched.mean() < options.min_matched_fraction:
        return fail(
            f"only {matched.sum()} of {n} samples lie within {options.max_distance_m:g} m of a "
            "lane in the driving direction"
        )
    # 1) runs of normal edges -------------------------------------------------------------
    normal = matched & ~index.internal[np.where(matched, lane, 0)]
    idx = np.flatnonzero(normal)
    edges = [index.edge_ids[lane[i]] for i in idx]
    runs = _runs(edges, idx)
    long_runs = [r for r in runs if r[2] - r[1] + 1 >= options.min_run] or runs
    merged: list[list] = []
    for r in long_runs:
        if merged and merged[-1][0] == r[0]:
            merged[-1][2] = r[2]
        else:
            merged.append(list(r))
    # 2) route ---------------------------------------------------------------------------
    route: list[str] = []
    run_of_edge: list[tuple[int, int]] = []  # per route edge: sample span (or (-1,-1))
    for k, (e, s0, s1) in enumerate(merged):
        if route and e == route[-1]:  # back on the edge after a skipped grazing run
            run_of_edge[-1] = (run_of_edge[-1][0], s1)
            continue
        if route:
            path = index.edge_path(route[-1], e)
            if path is None:
                # a run on a neighbouring edge the vehicle only grazed (where a channel and
                # an exit stub end side by side): skipped when the next run connects
                after = merged[k + 1][0] if k + 1 < len(merged) else None
                if after is not None and index.edge_path(route[-1], after) is not None:
                    continue
                return fail(f"no connection in the network from edge '{route[-1]}' to '{e}'")
            for mid in path[1:-1]:
                route.append(mid)
                run_of_edge.append((-1, -1))
        route.append(e)
        run_of_edge.append((s0, s1))
    out_lane = np.full(n, -1, int)
    out_off = off.copy()
    out_dist = dist.copy()
    # track entirely inside a junction or starting/ending inside one
    first_s = run_of_edge[0][0] if route else n
    last_s = run_of_edge[-1][1] if route else -1
    if not route:
        conn = _best_connection(index, xy[matched], None, None)
        if conn is None:
            return fail("samples lie only inside a junction and fit no connection")
        route = [conn[0], conn[1]]
        run_of_edge = [(-1, -1), (-1, -1)]
    else:
        head = np.arange(0, first_s)
        if len(head) and _enters_junction(index, lane, off, head, options.min_run):
            conn = _best_connection(index, xy[head], None, route[0])
            if conn is not None:
                route.insert(0, conn[0])
                run_of_edge.insert(0, (-1, -1))
        tail = np.arange(last_s + 1, n)
        if len(tail) and _enters_junction(index, lane, off, tail, options.min_run):
            conn = _best_connection(index, xy[tail], route[-1], None)
            if conn is not None:
                route.append(conn[1])
                run_of_edge.append((-1, -1))
    # 3) lanes on normal edges: nearest lane of the edge, lane-change flicker removed ---------
    spans = [(i, s) for i, s in enumerate(run_of_edge) if s[0] >= 0]
    covered = np.zeros(n, bool)
    for (i, (s0, s1)) in spans:
        sl = slice(s0, s1 + 1)
        covered[sl] = True
        lanes = index.lanes_of_edge[route[i]]
        geo, gd, go = lane[sl].copy(), dist[sl].copy(), off[sl].copy()
        # blips onto other edges, unmatched samples: the nearest lane along the route nearby
        # (SUMO's own rule, so a point just past the stop line may be on the junction lane)
        near = _route_lanes(index, route[max(i - 1, 0) : i + 2])
        foreign = ~np.isin(geo, near)
        if foreign.any():
            geo[foreign], gd[foreign], go[foreign] = index.nearest_on_lanes(xy[sl][foreign], near)
        smooth = _drop_short_runs(geo, options.min_lane_run)
        own = np.isin(geo, lanes) & np.isin(smooth, lanes)  # smoothing only among this edge's lanes
        differs = np.flatnonzero((smooth != geo) & own)
        pick, pd_, po = geo, gd, go
        if len(differs):
            sd, so = np.empty(len(differs)), np.empty(len(differs))
            for k in np.unique(smooth[differs]):
                sel = smooth[differs] == k
                sd[sel], so[sel] = index.distance_to_lane(xy[sl][differs[sel]], int(k))
            # the smoothed lane wins unless the point lies outside it
            inside = sd <= index.width[smooth[differs]] / 2.0
            take = differs[inside]
            pick[take] = smooth[take]
            pd_[take], po[take] = sd[inside], so[inside]
        out_lane[sl], out_dist[sl], out_off[sl] = pick, pd_, po
    # 4) everything else (junctions, blips): the nearest lane along the route, SUMO's own rule
    span_at = np.full(n, -1)
    for (i, (s0, s1)) in spans:
        span_at[s0 : s1 + 1] = i
    for g0, g1 in _blocks(~covered):
        before = span_at[g0 - 1] if g0 > 0 else 0
        after = span_at[g1] if g1 < n else len(route) - 1
        lanes = _route_lanes(index, route[before : after + 1])
        out_lane[g0:g1], out_dist[g0:g1], out_off[g0:g1] = index.nearest_on_lanes(
            xy[g0:g1], lanes
        )
    return VehicleMatch(True, route, out_lane, out_off, out_dist, matched, "")


def _blocks(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges of the True runs of ``mask``."""
    m = np.r_[False, mask, False].astype(np.int8)
    edges = np.flatnonzero(np.diff(m))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _route_lanes(index: LaneIndex, edges: list[str]) -> list[int]:
    """All lanes of ``edges`` and of the junction-internal lanes between consecutive ones."""
    lanes: list[int] = []
    for a, b in zip(edges[:-1], edges[1:]):
        lanes += index.lanes_of_edge.get(a, [])
        for _f, _t, chain in index.connections.get((a, b), []):
            lanes += [k for k in chain if k not in lanes]
    lanes += index.lanes_of_edge.get(edges[-1], [])
    return lanes


def _enters_junction(index: LaneIndex, lane, off, samples, min_run: int) -> bool:
    """True when at least ``min_run`` of ``samples`` lie clearly (> 0.5 m) inside a junction lane."""
    ln = lane[samples]
    inside = (ln >= 0) & index.internal[np.where(ln >= 0, ln, 0)] & (off[samples] > 0.5)
    return int(inside.sum()) >= min_run


def _best_connection(index: LaneIndex, pts: np.ndarray, from_edge, to_edge):
    """The connection (from, to, chain) whose internal lanes fit ``pts`` best (mean distance)."""
    best: tuple[str, str, tuple[int, ...]] | None = None
    best_cost = np.inf
    for (fe, te), conns in index.connections.items():
        if (from_edge is not None and fe != from_edge) or (to_edge is not None and te != to_edge):
            continue
        for _fl, _tl, chain in conns:
            lanes = list(chain) if chain else []
            if not lanes:
                if best is None:
                    best = (fe, te, ())
                continue
            _, d, _ = index.nearest_on_lanes(pts, lanes)
            cost = float(np.mean(d)) if len(pts) else 0.0
            if cost < best_cost:
                best_cost, best = cost, (fe, te, tuple(chain))
    return best


def _runs(values: list, positions: np.ndarray) -> list[tuple]:
    """Runs of equal consecutive values: (value, first position, last position)."""
    runs: list[list] = []
    for v, p in zip(values, positions):
        if runs and runs[-1][0] == v:
            runs[-1][2] = int(p)
        else:
            runs.append([v, int(p), int(p)])
    return [tuple(r) for r in runs]


def _drop_short_runs(values: np.ndarray, min_run: int) -> np.ndarray:
    """Replace runs shorter than ``min_run`` by the preceding run's value (first run: next)."""
    values = np.asarray(values).copy()
    if len(values) == 0 or min_run <= 1:
        return values
    change = np.flatnonzero(np.diff(values)) + 1
    starts = np.r_[0, change]
    ends = np.r_[change, len(values)]
    keep = (ends - starts) >= min_run
    if not keep.any():
        return np.full_like(values, np.bincount(values - values.min()).argmax() + values.min())
    out = values.copy()
    last = None
    first_kept = values[starts[np.argmax(keep)]]
    for s, e, k in zip(starts, ends, keep):
        if k:
            last = values[s]
        else:
            out[s:e] = last if last is not None else first_kept
    return out


# ---------------------------------------------------------------------------------------------
# whole tables
# ---------------------------------------------------------------------------------------------
@dataclass
class MatchReport:
    """Matching summary over all vehicles (for replay_report.json)."""

    vehicles: int = 0
    matched_vehicles: int = 0
    unmatched: dict[int, str] = field(default_factory=dict)  # track_id → reason
    samples: int = 0
    unmatched_samples: int = 0

    def describe(self) -> dict:
        return {
            "vehicles": self.vehicles,
            "matched_vehicles": self.matched_vehicles,
            "unmatched_vehicles": [
                {"track_id": int(k), "reason": v} for k, v in sorted(self.unmatched.items())
            ],
            "samples": self.samples,
            "unmatched_samples": self.unmatched_samples,
        }


def match_tracks(tracks, georef, index: LaneIndex, options: MatchOptions = MatchOptions()):
    """Match every vehicle of a canonical track table.

    Returns ``(matches, report)`` with ``matches[track_id] = VehicleMatch`` (samples in the
    table's row order for that vehicle; the table must be sorted by track and frame, as
    :func:`citysim_twin.tracks.conform` leaves it).
    """
    report = MatchReport()
    matches: dict[int, VehicleMatch] = {}
    tid = tracks["track_id"].to_numpy()
    bounds = np.flatnonzero(np.diff(tid)) + 1
    starts = np.r_[0, bounds]
    ends = np.r_[bounds, len(tid)]
    fx, fy = front_from_centre(
        tracks["x"].to_numpy(), tracks["y"].to_numpy(), tracks["heading"].to_numpy(),
        tracks["length"].to_numpy(np.float64),
    )
    sx, sy = georef.site_to_sumo(fx, fy)
    bearing = georef.site_heading_to_bearing(tracks["heading"].to_numpy())
    xy = np.c_[sx, sy]
    lane, dist, off = index.candidates(
        xy, bearing, max_distance_m=options.max_distance_m, max_angle_deg=options.max_angle_deg
    )
    for s, e in zip(starts, ends):
        vid = int(tid[s])
        m = match_vehicle(index, xy[s:e], bearing[s:e], options,
                          candidates=(lane[s:e], dist[s:e], off[s:e]))
        report.vehicles += 1
        report.samples += e - s
        report.unmatched_samples += m.unmatched_samples
        if m.ok:
            report.matched_vehicles += 1
        else:
            report.unmatched[vid] = m.reason
            log.warning("vehicle %s not matched: %s", vid, m.reason)
        matches[vid] = m
    return matches, report
