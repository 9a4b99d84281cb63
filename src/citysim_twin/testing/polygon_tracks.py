"""SYNTHETIC trajectories driven along a site's real CitySim lane polygons (no SUMO).

A kinematic generator for checking lane inference against real lane geometry: each lane polygon
of the scenario's lane file is taken into the recording's metric site frame (the scenario
georeference, :mod:`citysim_twin.geo`), its **centre-line** is the longest path of the medial
axis (Voronoi edges of the densified border inside the polygon) without its forks into the end
caps' corners, run on straight to 1 m short of the end caps and re-centred between the two long
borders along the local normal. Vehicles then
drive these centre-lines:

* arrivals per polygon with a minimum time headway and Newell's simplified car following
  (a follower's position is at most its leader's ``TAU_S`` earlier minus ``JAM_GAP_M``), so
  queues behind stopped vehicles form and headways stay realistic;
* free speeds by site kind (freeway ≈ 28 m/s, intersection ≈ 12 m/s, sd 10 %), vehicle
  length/width drawn per class (cars, a few trucks);
* a per-vehicle lateral offset from the centre-line (sd :data:`LATERAL_SD_M` = 0.3 m) plus a
  slow sway (sd 0.1 m);
* some vehicles (:data:`LANE_CHANGE_SHARE`) change to an adjacent polygon of the same direction
  over 4 s (these do not take part in car following);
* a few vehicles stop for 15-40 s (the lane's followers queue behind them);
* a vehicle starts where its polygon's centre-line starts (a centre-line ending within 4 m of the
  frame border runs on straight to it: vehicles are tracked from the border), and some (5 %) at a
  random point of it (vehicles appearing mid-frame); it vanishes where its path ends.

**Direction of travel** (the assumption): right-hand traffic. Polygons whose long axes are
parallel (within 25°) and overlap along that axis form a road; sorted across the road, the
largest gap between neighbouring polygons (at least 1.3 × the median spacing) is the median:
polygons on the right of the axis direction travel along it, those on its left against it (in
the right-handed site frame). Where a road has no such gap, or a polygon is a curved channel,
:data:`DIRECTION_TABLE` gives the direction as a site-frame sign vector (the centre-line is
oriented so that end − start has a positive dot product with it), read off the polygon plot.
Polygons whose role is ``junction`` get no traffic.

Where a centre-line ends inside the frame the vehicle goes on (:func:`connections`): into a
polygon starting there (a successor, e.g. a ramp into its auxiliary lane) or, at intersections,
through the junction on a cubic Bézier curve into another road's centre-line (turns up to 110°
either way and straight through; a polygon fed so gets no vehicles of its own unless it starts
at the frame border). Known simplifications: no signals and no conflict resolution in the
junction (turning paths cross freely), lane changers, vehicles appearing mid-polygon and the
junction movements' vehicles in their target lane ignore car following, and the choice among a
lane's movements is uniform (no lane-use rules: a left lane may turn right).

Output: canonical tracks (:mod:`citysim_twin.tracks`), ``attrs["synthetic"] = True``;
:func:`write_citysim_recording` writes CitySim CSV rows that ``citysim-twin lanes infer FOLDER``
reads. Deterministic by ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely import contains_xy, segmentize, voronoi_polygons
from shapely.geometry import LineString, MultiPoint, Point, Polygon

from citysim_twin import tracks as tr
from citysim_twin.io.citysim_writer import citysim_table, write_citysim_csv
from citysim_twin.io.lanes import lane_id_at, site_lane_polygons
from citysim_twin.lane_inference.geometry import left_normals, ray_widths, resample, smooth
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.scenario import Scenario, load_scenario

LATERAL_SD_M = 0.3
"""Per-vehicle lateral offset from the centre-line [m] (sd)."""
SWAY_SD_M = 0.1
LANE_CHANGE_SHARE = 0.08
STOP_SHARE = 0.01
TAU_S = 1.3
"""Newell reaction time [s]."""
JAM_GAP_M = 7.5
"""Newell jam spacing (front to front) [m]."""
PARALLEL_DEG = 25.0
GAP_FACTOR = 1.3

DIRECTION_TABLE: dict[str, dict[int, tuple[float, float]]] = {
    # intersection_b (T junction, side road to the south): the side road's three polygons have
    # no median gap. 9 flares to +x at its top (a right-turn taper into the near carriageway,
    # which travels +x): northbound; 8 beside it northbound (left turns); 7 flares to -x at its
    # top, under the +x carriageway's right-turn bay 6: southbound.
    "intersection_b": {7: (0.0, -1.0), 8: (0.0, 1.0), 9: (0.0, 1.0)},
    # intersection_a: the four right-turn channels (curved, one per corner), each from an
    # approach leg's right side into the next leg's exit side (right-hand traffic)
    "intersection_a": {35: (-1.0, -1.0), 36: (1.0, -1.0), 37: (-1.0, 1.0), 38: (1.0, 1.0)},
}


@dataclass
class LanePath:
    """One polygon's oriented centre-line [m] (site frame), resampled every metre."""

    polygon: int
    xy: np.ndarray
    width_m: float
    road: int = -1


def medial_centreline(ring: np.ndarray, spacing: float = 0.5) -> np.ndarray:
    """Centre-line [m] of a lane polygon: longest medial-axis path without the corner forks,
    extended to 1 m short of the end caps, re-centred between the borders (twice)."""
    poly = Polygon(ring).buffer(0)
    border = np.asarray(segmentize(poly.exterior, spacing).coords)[:-1]
    edges = voronoi_polygons(MultiPoint(border), only_edges=True)
    segs = [np.asarray(g.coords) for g in getattr(edges, "geoms", [edges])]
    segs = [s for s in segs if len(s) == 2]
    a = np.array([s[0] for s in segs])
    b = np.array([s[1] for s in segs])
    keep = contains_xy(poly, a[:, 0], a[:, 1]) & contains_xy(poly, b[:, 0], b[:, 1])
    a, b = a[keep], b[keep]
    nodes, inv = np.unique(np.round(np.vstack([a, b]), 6), axis=0, return_inverse=True)
    inv = inv.ravel()
    i, j = inv[:len(a)], inv[len(a):]
    w = np.hypot(*(a - b).T) + 1e-9
    n = len(nodes)
    graph = coo_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    d0 = dijkstra(graph, indices=0)
    far = int(np.nanargmax(np.where(np.isfinite(d0), d0, -1)))
    d1, pred = dijkstra(graph, indices=far, return_predecessors=True)
    end = int(np.nanargmax(np.where(np.isfinite(d1), d1, -1)))
    path = [end]
    while path[-1] != far:
        path.append(int(pred[path[-1]]))
    xy = nodes[path]
    # the medial axis forks into the end caps' corners: keep the part at least 0.8 x the median
    # half-width from the border, then run it on straight to the end caps (less 1 m)
    clear = np.array([poly.exterior.distance(Point(*q)) for q in xy])
    core = xy[clear >= 0.8 * float(np.median(clear))]
    xy = resample(core if len(core) >= 2 else xy, 1.0)
    ring_a = np.asarray(poly.exterior.coords)[:-1]
    if len(xy) >= 3:
        ends = []
        for tip, back in ((xy[0], xy[min(3, len(xy) - 1)]), (xy[-1], xy[max(-4, -len(xy))])):
            t = tip - back
            t = t / max(float(np.hypot(*t)), 1e-9)
            ahead, _ = ray_widths(ring_a, tip[None, :], t[None, :], reach=50.0)
            run = float(ahead[0]) - 1.0 if np.isfinite(ahead[0]) else 0.0
            ends.append(tip + t * max(run, 0.0))
        xy = resample(np.vstack([ends[0], xy, ends[1]]), 1.0)
    for _ in range(2):
        nrm = left_normals(xy)
        dl, dr = ray_widths(ring_a, xy, nrm)
        shift = np.where(np.isfinite(dl) & np.isfinite(dr), (dl - dr) / 2.0, 0.0)
        xy = xy + nrm * shift[:, None]
        xy = np.column_stack([smooth(xy[:, 0], 2.0), smooth(xy[:, 1], 2.0)])
        xy = resample(xy, 1.0)
    return xy


def _roads(axes: list[np.ndarray], cents: list[np.ndarray], spans: list[tuple]) -> list[int]:
    """Road index per polygon: parallel axes overlapping along them, centroids ≤ 40 m apart."""
    n = len(axes)
    road = list(range(n))

    def find(k: int) -> int:
        while road[k] != k:
            k = road[k]
        return k
    cos_lim = np.cos(np.radians(PARALLEL_DEG))
    for p in range(n):
        for q in range(p + 1, n):
            if abs(float(axes[p] @ axes[q])) < cos_lim:
                continue
            u = axes[p]
            lo_p, hi_p = spans[p][0], spans[p][1]
            proj_q = (spans[q][2] @ u)
            if proj_q.max() < lo_p or proj_q.min() > hi_p:
                continue
            lat = abs(float((cents[q] - cents[p]) @ np.array([-u[1], u[0]])))
            if lat <= 40.0:
                road[find(q)] = find(p)
    return [find(k) for k in range(n)]


def lane_paths(scenario: Scenario) -> list[LanePath]:
    """Oriented centre-lines of the scenario's non-junction lane polygons (see the module
    docstring for the direction rule)."""
    georef = scenario.georef
    polys = site_lane_polygons(scenario)
    roles = lane_roles(scenario)
    table = DIRECTION_TABLE.get(scenario.name, {})
    paths: list[LanePath] = []
    for k, p in enumerate(polys):
        if roles.role(k) == "junction":
            continue
        ring = np.column_stack(georef.px_to_site(p[:, 0].astype(float), p[:, 1].astype(float)))
        xy = medial_centreline(ring)
        poly = Polygon(ring).buffer(0)
        width = poly.area / max(float(np.hypot(*np.diff(xy, axis=0).T).sum()) + 0.0, 1.0)
        paths.append(LanePath(k, xy, float(width)))
    axes, cents, spans = [], [], []
    for lp in paths:
        d = lp.xy[-1] - lp.xy[0]
        u = d / max(np.hypot(*d), 1e-9)
        if u[0] < 0 or (abs(u[0]) < 1e-9 and u[1] < 0):
            u = -u
        axes.append(u)
        cents.append(lp.xy.mean(axis=0))
        proj = lp.xy @ u
        spans.append((proj.min(), proj.max(), lp.xy))
    road = _roads(axes, cents, spans)
    for r in set(road):
        members = [i for i in range(len(paths)) if road[i] == r]
        ref = max(members, key=lambda i: len(paths[i].xy))
        u = axes[ref]
        nrm = np.array([-u[1], u[0]])
        # signed distance of each member's middle from the road's longest centre-line
        line = LineString(paths[ref].xy)
        lat = np.empty(len(members))
        for m, i in enumerate(members):
            mid = paths[i].xy[len(paths[i].xy) // 2]
            foot = np.asarray(line.interpolate(line.project(Point(*mid))).coords[0])
            lat[m] = float((mid - foot) @ nrm)
        lat_of = dict(zip(members, lat, strict=True))
        order = np.argsort(lat)
        gaps = np.diff(lat[order])
        split = None
        if len(gaps) >= 1:
            g = int(np.argmax(gaps))
            med = float(np.median(gaps)) if len(gaps) > 1 else 0.0
            if len(gaps) == 1 or gaps[g] >= GAP_FACTOR * med:
                split = lat[order][g]  # lanes at or below travel +u (right of +u)
        for i in members:
            lp = paths[i]
            lp.road = r
            if lp.polygon in table:
                sign = np.asarray(table[lp.polygon])
                forward = float((lp.xy[-1] - lp.xy[0]) @ sign) > 0
            elif split is None:
                forward = True  # undecided road: kept as is (a table entry should decide)
            else:
                along = float((lp.xy[-1] - lp.xy[0]) @ u) > 0
                forward = along == bool(lat_of[i] <= split + 1e-9)
            if not forward:
                lp.xy = lp.xy[::-1].copy()
    frame = _frame_ring(scenario)
    for lp in paths:
        lp.xy = _to_frame_border(lp.xy, frame)
    return paths


def _frame_ring(scenario: Scenario) -> np.ndarray:
    """The video frame's border [m] (site frame), counter-clockwise or not."""
    w, h = scenario.frame_size_px
    x, y = scenario.georef.px_to_site(np.array([0.0, w, w, 0.0]), np.array([0.0, 0.0, h, h]))
    return np.column_stack([x, y])


def _to_frame_border(xy: np.ndarray, frame: np.ndarray, within_m: float = 4.0) -> np.ndarray:
    """A centre-line whose end lies within ``within_m`` of the frame border runs on straight to
    0.2 m inside it (a tracker sees vehicles from the border, not from the polygon's end)."""
    out = xy
    for at_end in (False, True):
        tip = out[-1] if at_end else out[0]
        t = _heading(out, at_end) * (1.0 if at_end else -1.0)
        ahead, _ = ray_widths(frame, tip[None, :], t[None, :], reach=within_m)
        if not np.isfinite(ahead[0]) or ahead[0] <= 0.2:
            continue
        run = np.arange(1.0, float(ahead[0]) - 0.2, 1.0)
        ext = np.vstack([tip + t * d for d in run] + [tip + t * (float(ahead[0]) - 0.2)])
        out = np.vstack([out, ext]) if at_end else np.vstack([ext[::-1], out])
    return out


def _arc(xy: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]


def _neighbours(paths: list[LanePath]) -> dict[int, list[int]]:
    """Adjacent same-direction polygons (index into ``paths``): headings within 25°, centre-lines
    3-5.5 m apart over at least 20 m."""
    out: dict[int, list[int]] = {i: [] for i in range(len(paths))}
    lines = [LineString(p.xy) for p in paths]
    for i, a in enumerate(paths):
        for j, b in enumerate(paths):
            if i == j or a.road != b.road:
                continue
            s = np.linspace(0, 1, 21)[1:-1]
            pts = a.xy[(s * (len(a.xy) - 1)).astype(int)]
            dist = np.array([lines[j].distance(_pt(p)) for p in pts])
            near = (dist > 2.5) & (dist < 5.5)
            if near.sum() * (len(a.xy) / 20.0) < 20.0:
                continue
            ta = a.xy[-1] - a.xy[0]
            tb = b.xy[-1] - b.xy[0]
            if ta @ tb > np.cos(np.radians(25.0)) * np.hypot(*ta) * np.hypot(*tb):
                out[i].append(j)
    return out


def _pt(p) -> Point:
    return Point(float(p[0]), float(p[1]))


def _lane_change_path(a: np.ndarray, b: np.ndarray, rng: np.random.Generator,
                      length_m: float) -> np.ndarray | None:
    """Path along ``a`` that blends into ``b`` over ``length_m`` where both run side by side."""
    line_b = LineString(b)
    dist = np.array([line_b.distance(_pt(p)) for p in a])
    ok = np.flatnonzero((dist > 2.5) & (dist < 5.5))
    if ok.size < length_m + 10:
        return None
    start = int(rng.integers(ok[0], max(ok[0] + 1, ok[-1] - int(length_m))))
    stop = start + int(length_m)
    proj = np.array([line_b.project(_pt(p)) for p in a[start:stop + 1]])
    target = np.array([np.asarray(line_b.interpolate(s).coords[0]) for s in proj])
    wgt = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, stop - start + 1))
    blend = a[start:stop + 1] * (1 - wgt[:, None]) + target * wgt[:, None]
    sb = _arc(b)
    rest = b[sb > proj[-1] + 0.5]
    return np.vstack([a[:start], blend, rest])


def _heading(xy: np.ndarray, at_end: bool) -> np.ndarray:
    d = xy[-1] - xy[max(-4, -len(xy))] if at_end else xy[min(3, len(xy) - 1)] - xy[0]
    return d / max(float(np.hypot(*d)), 1e-9)


def _at_frame_edge(scenario: Scenario, point: np.ndarray, within_m: float = 4.0) -> bool:
    """Whether ``point`` [m] lies within ``within_m`` of the video frame's border (or out)."""
    X, Y = scenario.georef.site_to_px(np.array([point[0]]), np.array([point[1]]))
    w, h = scenario.frame_size_px
    m = within_m * scenario.georef.px_per_m
    return bool(X[0] < m or Y[0] < m or X[0] > w - m or Y[0] > h - m)


def _bezier(p: np.ndarray, h: np.ndarray, q: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Cubic Bézier [m] from ``p`` leaving along ``h`` to ``q`` arriving along ``g`` (1 m)."""
    d = float(np.hypot(*(q - p))) / 3.0
    c1, c2 = p + h * d, q - g * d
    u = np.linspace(0.0, 1.0, max(3, int(3 * d * 3)))[:, None]
    pts = ((1 - u) ** 3) * p + 3 * ((1 - u) ** 2) * u * c1 + 3 * (1 - u) * u * u * c2 + u ** 3 * q
    return resample(pts, 1.0)


def connections(scenario: Scenario, paths: list[LanePath], junction_movements: bool = True
                ) -> dict[int, list[tuple[int, int, np.ndarray]]]:
    """Where a vehicle can go at the end of each path: ``(path k, entry index j on k, connector
    xy)``. *Successors* (any site): k's start within 6 m of the end, headings within 35°.
    *Junction movements* (intersections and roundabouts, ends inside the frame): a Bézier curve
    into another road's centre-line at its first point where the turn (≤ 110°, either way) and
    the chord agree (the chord of a turn bisects it, ± 12°), 6-70 m away."""
    out: dict[int, list[tuple[int, int, np.ndarray]]] = {i: [] for i in range(len(paths))}
    junction = junction_movements and scenario.kind != "freeway"
    for i, a in enumerate(paths):
        p, h = a.xy[-1], _heading(a.xy, True)
        if _at_frame_edge(scenario, p):
            continue
        for k, b in enumerate(paths):
            if k == i:
                continue
            if (float(np.hypot(*(b.xy[0] - p))) < 6.0
                    and float(_heading(b.xy, False) @ h) > np.cos(np.radians(35.0))):
                out[i].append((k, 0, np.zeros((0, 2))))
                continue
            if not junction or b.road == a.road:
                continue
            tang = np.gradient(b.xy, axis=0)
            g_ang = np.arctan2(tang[:, 1], tang[:, 0])
            c = b.xy - p
            dist = np.hypot(c[:, 0], c[:, 1])
            turn = np.angle(np.exp(1j * (g_ang - np.arctan2(h[1], h[0]))))
            chord = np.angle(np.exp(1j * (np.arctan2(c[:, 1], c[:, 0])
                                          - np.arctan2(h[1], h[0]) - turn / 2)))
            ok = ((dist > 6.0) & (dist < 70.0) & ((c @ h) > 0) & (np.abs(turn) <= np.radians(110))
                  & (np.abs(chord) < np.radians(12.0)) & (np.arange(len(b.xy)) < len(b.xy) - 10))
            if ok.any():
                j = int(np.flatnonzero(ok)[0])
                g = np.array([np.cos(g_ang[j]), np.sin(g_ang[j])])
                out[i].append((k, j, _bezier(p, h, b.xy[j], g)))
    return out


def _vehicle_size(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    truck = rng.random(n) < 0.06
    length = np.where(truck, rng.uniform(9.0, 16.0, n), rng.normal(4.7, 0.4, n).clip(3.6, 6.0))
    width = np.where(truck, rng.uniform(2.4, 2.6, n), rng.normal(1.85, 0.1, n).clip(1.6, 2.1))
    return length, width


def generate(site: str | Scenario, *, minutes: float = 10.0, seed: int = 0,
             headway_s: float | None = None, junction_movements: bool = True) -> pd.DataFrame:
    """SYNTHETIC canonical tracks of ``minutes`` on the site's lane polygons (see the module
    docstring); ``headway_s`` the mean time headway per lane [s] (default by site kind);
    ``junction_movements=False``: no turns through junctions (every polygon its own traffic,
    vehicles vanish at the end of their polygon's centre-line or its successor's)."""
    scenario = site if isinstance(site, Scenario) else load_scenario(site)
    rng = np.random.default_rng(seed)
    fps = float(scenario.fps)
    freeway = scenario.kind == "freeway"
    v_mean = 28.0 if freeway else 12.0
    mean_h = headway_s if headway_s is not None else (3.0 if freeway else 5.0)
    paths = lane_paths(scenario)
    nb = _neighbours(paths)
    conn = connections(scenario, paths, junction_movements)
    fed = {k for links in conn.values() for k, _, _ in links}
    duration = minutes * 60.0
    frames = np.arange(int(duration * fps))
    times = frames / fps
    rows: list[pd.DataFrame] = []
    car = 0
    for i, lp in enumerate(paths):
        s_lane = _arc(lp.xy)
        if s_lane[-1] < 10.0:
            continue
        # a polygon that starts inside the frame and is fed by others gets no vehicles of its own
        own = i not in fed or _at_frame_edge(scenario, lp.xy[0])
        leader_s: np.ndarray | None = None
        t_arr = -float(rng.uniform(0, s_lane[-1] / v_mean))  # vehicles already on the lane
        while True:
            t_arr += max(1.5, float(rng.exponential(mean_h)))
            if t_arr >= duration or not own:
                break
            car += 1
            v = v_mean * float(rng.normal(1.0, 0.1))
            path = lp.xy
            follows = True
            here = i
            if nb[i] and rng.random() < LANE_CHANGE_SHARE:
                other = int(rng.choice(nb[i]))
                alt = _lane_change_path(lp.xy, paths[other].xy, rng, 4.0 * v)
                if alt is not None:
                    path, follows, here = alt, False, other
            first_len = float(_arc(lp.xy)[-1])
            for _hop in range(2):  # on through the junction / into a successor
                if not conn[here]:
                    break
                k, j, link = conn[here][int(rng.integers(len(conn[here])))]
                path = np.vstack([path, link[1:-1], paths[k].xy[j:]]) if len(link) else \
                    np.vstack([path, paths[k].xy[1:]])
                here = k
            s_path = _arc(path)
            s0 = 0.0
            if rng.random() < 0.05:  # appears mid-polygon
                s0, follows = float(rng.uniform(0, 0.6 * s_path[-1])), False
            free = s0 + v * (times - t_arr)
            if rng.random() < STOP_SHARE:
                s_stop = float(rng.uniform(0.2, 0.8) * first_len)
                t_stop = t_arr + (s_stop - s0) / v
                dwell = float(rng.uniform(15.0, 40.0))
                free = np.where(times < t_stop, free,
                                np.where(times < t_stop + dwell, s_stop,
                                         s_stop + v * (times - t_stop - dwell)))
            pos = free
            if follows and leader_s is not None:
                lag = np.interp(times - TAU_S, times, leader_s, left=-np.inf)
                pos = np.minimum(free, lag - JAM_GAP_M)
                pos = np.maximum.accumulate(np.where(np.isfinite(pos), pos, -np.inf))
            if follows:
                leader_s = pos
            on = (pos >= max(s0, 0.0)) & (pos <= s_path[-1]) & (times >= t_arr)
            if on.sum() < 10:
                continue
            s = pos[on]
            x = np.interp(s, s_path, path[:, 0])
            y = np.interp(s, s_path, path[:, 1])
            tx = np.interp(s + 1.0, s_path, path[:, 0]) - np.interp(s - 1.0, s_path, path[:, 0])
            ty = np.interp(s + 1.0, s_path, path[:, 1]) - np.interp(s - 1.0, s_path, path[:, 1])
            heading = np.arctan2(ty, tx)
            sway_phase = rng.uniform(0, 2 * np.pi)
            lateral = (rng.normal(0.0, LATERAL_SD_M)
                       + SWAY_SD_M * np.sqrt(2) * np.sin(2 * np.pi * times[on] / 12.0 + sway_phase))
            x = x - np.sin(heading) * lateral
            y = y + np.cos(heading) * lateral
            speed = np.gradient(s, 1.0 / fps) if len(s) > 1 else np.zeros(len(s))
            length, width = _vehicle_size(rng, 1)
            rows.append(pd.DataFrame({
                "t": times[on], "frame": frames[on], "car_id": car, "x": x, "y": y,
                "heading": heading, "speed": speed.clip(0.0, None),
                "length": float(length[0]), "width": float(width[0])}))
    out = pd.concat(rows, ignore_index=True)
    polys = site_lane_polygons(scenario)
    X, Y = scenario.georef.site_to_px(out["x"].to_numpy(), out["y"].to_numpy())
    out["lane_id"] = lane_id_at(polys, X, Y)
    out = tr.conform(out)
    out.attrs = {"site": scenario.name, "source": f"polygon_tracks SYNTHETIC seed={seed}",
                 "synthetic": True, "fps": fps, "frame": "site"}
    return out


def write_citysim_recording(root: str | Path, site: str = "intersection_b", *,
                            name: str | None = None, **kwargs) -> Path:
    """A CitySim-layout folder ``root/Trajectories/<name>-01.csv`` of :func:`generate`'s
    SYNTHETIC tracks (laneId by the real polygons)."""
    scenario = load_scenario(site)
    tracks = generate(scenario, **kwargs)
    frame = citysim_table(tracks, scenario.georef, site_lane_polygons(scenario), with_latlon=True)
    stem = name or scenario.section("data").get("folder_names", [scenario.name])[0]
    root = Path(root)
    write_citysim_csv(root / "Trajectories" / f"{stem}-01.csv", frame.reset_index(drop=True))
    return root
