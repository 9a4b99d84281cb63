"""Networks from lane polygons alone (no OSM): plain ``.nod.xml``/``.edg.xml``/``.con.xml`` →
netconvert.

For sites without any map the lane polygons are the only geometry. Each carriageway (parallel
adjacent polygons with one travel direction) becomes a :class:`Chain` of edges along its inner
(left) border with ``spreadType="right"``, so lanes added or dropped on the outside keep the
chain continuous: where a shorter polygon starts or ends the lane count changes there
(:func:`lay_chain`). The travel direction comes from right-hand traffic (a carriageway lies
right of the road centre) or, when known, from the vehicles (``directions``, e.g.
:func:`citysim_twin.network.track_net.lane_directions`).

Freeways (:func:`plain_xml`): main lines continue :data:`EXTEND_M` beyond the drone frame. A
shorter polygon reaching the frame edge is continued outside by a one-lane ramp (an on-ramp
upstream, an off-ramp downstream) that meets the main line :data:`RAMP_JOIN_M` beyond the frame.
With ``directions``, a polygon that belongs to no carriageway (a curved ramp) is a *branch*: an
edge along its own centre-line, continued straight to beyond the frame, that joins the
carriageway where its added (or dropped) lane starts (or ends). Intersections lay approach and
departure chains into one junction node (:mod:`citysim_twin.network.track_net`). Everything
beyond the frame is an assumption. Coordinates are written as lon/lat and projected by
netconvert with the site's local transverse Mercator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.network import netconvert as nc
from citysim_twin.network.reconstruction import (
    bearing_of,
    compass,
    frame_exit_distance,
    frame_rectangle_m,
)
from citysim_twin.network.refine import refine_strips, strip_directions
from citysim_twin.network.strips import LaneStrip, group_carriageways
from citysim_twin.scenario import Scenario

EXTEND_M = 300.0
RAMP_JOIN_M = 60.0
RAMP_LENGTH_M = 250.0
RAMP_OFFSET_M = 25.0
EDGE_AT_FRAME_M = 5.0
"""A polygon end closer than this to the frame boundary counts as reaching it [m]."""
THROUGH_FRACTION = 0.8
"""A polygon at least this fraction of the carriageway's longest is a through lane [-]."""
BRANCH_REACH_M = 60.0
"""A branch joins a lane-count change at most this far (along and across) from its end [m]."""
BRANCH_ANGLE_DEG = 60.0
"""A single short polygon within this angle of a carriageway's direction may branch off it [°]."""
NODE_HALF_M = 1.0
"""Half the length of the junction where a branch joins a carriageway [m] (its custom shape:
a strip across the carriageway, so SUMO does not stretch it over tens of metres)."""
MAIN_SPEED = 27.78
RAMP_SPEED = 16.67

PLAIN_OPTIONS: tuple[str, ...] = (
    "--proj.plain-geo", "true",
    "--ramps.guess", "false",
    "--junctions.corner-detail", "5",
    "--output.street-names", "true",
)


# ---- plain XML -----------------------------------------------------------------------------
@dataclass
class PlainNet:
    """Nodes, edges and connections of a plain-XML network, in site metres until written."""

    georef: Georeference
    nodes: list[tuple[str, np.ndarray, str]] = field(default_factory=list)
    node_shapes: dict[str, np.ndarray] = field(default_factory=dict)
    edges: list[str] = field(default_factory=list)
    connections: list[str] = field(default_factory=list)

    def node(self, xy, kind: str = "priority") -> str:
        nid = f"n{len(self.nodes)}"
        self.nodes.append((nid, np.asarray(xy, float), kind))
        return nid

    def geo(self, points) -> str:
        """Site points [m] → ``"lon,lat lon,lat …"`` (9 decimals)."""
        pts = np.asarray(points, float).reshape(-1, 2)
        lon, lat = self.georef.site_to_wgs84(pts[:, 0], pts[:, 1])
        return " ".join(f"{a:.9f},{b:.9f}" for a, b in zip(lon, lat, strict=True))

    def edge(self, eid: str, frm: str, to: str, points, *, lanes: int, width: float,
             speed: float = MAIN_SPEED, priority: int = 10, spread: str | None = "right") -> str:
        spread_attr = f' spreadType="{spread}"' if spread else ""
        self.edges.append(
            f'    <edge id="{eid}" from="{frm}" to="{to}" priority="{priority}" '
            f'numLanes="{lanes}" speed="{speed:.2f}" width="{width:.2f}"{spread_attr} '
            f'shape="{self.geo(points)}"/>')
        return eid

    def connection(self, frm: str, to: str, from_lane: int, to_lane: int) -> None:
        self.connections.append(f'    <connection from="{frm}" to="{to}" fromLane="{from_lane}" '
                                f'toLane="{to_lane}"/>')

    def node_xml(self) -> str:
        lines = ["<nodes>"]
        for nid, xy, kind in self.nodes:
            lon, lat = self.georef.site_to_wgs84(xy[0], xy[1])
            shape = (f' shape="{self.geo(self.node_shapes[nid])}"' if nid in self.node_shapes
                     else "")
            lines.append(f'    <node id="{nid}" x="{float(lon):.9f}" y="{float(lat):.9f}" '
                         f'type="{kind}"{shape}/>')
        return "\n".join([*lines, "</nodes>"]) + "\n"

    def edge_xml(self) -> str:
        return "<edges>\n" + "\n".join(self.edges) + "\n</edges>\n"

    def connection_xml(self) -> str | None:
        if not self.connections:
            return None
        return "<connections>\n" + "\n".join(self.connections) + "\n</connections>\n"

    def convert(self, stage: Path, name: str, proj4: str, extra: list[str], *,
                options: tuple[str, ...] = PLAIN_OPTIONS, what: str = "plain network"
                ) -> tuple[Path, list[str]]:
        """Write the plain files into ``stage`` and build ``<name>.imported.net.xml``."""
        files = {f"{name}.nod.xml": self.node_xml(), f"{name}.edg.xml": self.edge_xml()}
        inputs = ["--node-files", f"{name}.nod.xml", "--edge-files", f"{name}.edg.xml"]
        con = self.connection_xml()
        if con is not None:
            files[f"{name}.con.xml"] = con
            inputs += ["--connection-files", f"{name}.con.xml"]
        for file_name, text in files.items():
            (stage / file_name).write_text(text, encoding="utf-8")
        out = stage / f"{name}.imported.net.xml"
        argv = [*inputs, "--proj", proj4, *options, *extra, "--output-file", out.name]
        nc.run_netconvert(argv, cwd=stage, what=f"{name} {what}")
        nc.make_deterministic(out)
        return out, argv


# ---- carriageway chains --------------------------------------------------------------------
@dataclass
class Chain:
    """One carriageway laid along its inner border: ``ref + s·u`` is the reference line
    (left border of the leftmost through lane), stations ``s`` [m] along the travel direction
    ``u``; ``s0``/``s1`` the through lanes' extent; ``events`` (station, ±1 lanes, kind) where
    shorter polygons start or end (kind ``None`` inside the frame; ``on``/``off`` for a
    polygon reaching the frame edge, continued by a ramp)."""

    label: str
    strips: list[LaneStrip]
    u: np.ndarray
    ref: np.ndarray
    inner: float
    s0: float
    s1: float
    width: float
    through: int
    events: list[tuple[float, int, str | None]]
    start_lanes: tuple[int, ...] = ()
    """Polygons present at the start (``s0``) when ``ramps_at_frame`` is off, SUMO lane order."""
    end_lanes: tuple[int, ...] = ()
    """Polygons present at the end (``s1``) when ``ramps_at_frame`` is off, SUMO lane order."""

    @property
    def left(self) -> np.ndarray:
        return np.array([-self.u[1], self.u[0]])

    def point(self, station: float) -> np.ndarray:
        return self.ref + station * self.u

    def span(self, strip: LaneStrip) -> tuple[float, float]:
        st = (strip.outline - self.ref) @ self.u
        return float(st.min()), float(st.max())


def make_chain(label: str, strips: list[LaneStrip], u: np.ndarray, *,
               ramps_at_frame: bool = True, keep_start: float | None = None,
               keep_end: float | None = None) -> Chain:
    """The :class:`Chain` of oriented ``strips`` travelling along ``u``.

    ``ramps_at_frame``: a shorter polygon reaching the through lanes' start (end) is an on-ramp
    (off-ramp) continued beyond the frame; otherwise ``keep_start``/``keep_end`` [m]: a shorter
    polygon starting (ending) within this of the through lanes' start (end) is a lane that
    exists there (no event: e.g. lanes of staggered stop lines), None: a lane starts (ends)
    where its polygon does. :attr:`Chain.start_lanes` / :attr:`Chain.end_lanes` list the
    polygons present at either end."""
    left = np.array([-u[1], u[0]])
    longest = max(s.length for s in strips)
    through = [s for s in strips if s.length > THROUGH_FRACTION * longest]
    partial = [s for s in strips if s.length <= THROUGH_FRACTION * longest]
    origin = np.mean([s.midpoint for s in through], axis=0)
    s0 = min(float(((s.outline - origin) @ u).min()) for s in through)
    s1 = max(float(((s.outline - origin) @ u).max()) for s in through)
    width = float(np.median([s.width for s in through]))
    events: list[tuple[float, int, str | None]] = []
    first, last = list(through), list(through)
    for p in partial:
        st = (p.outline - origin) @ u
        a, b = float(st.min()), float(st.max())
        at_start, at_end = a - s0 <= EDGE_AT_FRAME_M, s1 - b <= EDGE_AT_FRAME_M
        if at_start and ramps_at_frame:  # comes from upstream of the frame: on-ramp
            events.append((s0 - RAMP_JOIN_M, +1, "on"))
        elif not ramps_at_frame and keep_start is not None and a - s0 <= keep_start:
            first.append(p)
        else:
            events.append((a, +1, None))
        if at_end and ramps_at_frame:  # leaves downstream of the frame: off-ramp
            events.append((s1 + RAMP_JOIN_M, -1, "off"))
        elif not ramps_at_frame and keep_end is not None and s1 - b <= keep_end:
            last.append(p)
        else:
            events.append((b, -1, None))
    events.sort(key=lambda e: e[0])
    # the reference line: the left border of the leftmost lane there at either end (a shorter
    # lane kept at the junction may lie left of the through lanes); it runs along u through
    # the origin's offset, so the stations above are its own
    inner = max(float((s.midpoint - origin) @ left) + s.width / 2 for s in first + last)
    ref = origin + inner * left

    def order(members: list[LaneStrip]) -> tuple[int, ...]:
        return tuple(s.index for s in sorted(members, key=lambda s: float((s.midpoint - ref) @ left)))

    return Chain(label, strips, u, ref, inner, s0, s1, width, len(first), events,
                 order(first), order(last))


@dataclass
class LaidChain:
    """The edges of a laid chain: ids, (start, end) stations, lane counts, node ids."""

    chain: Chain
    edges: list[str]
    stations: list[float]
    lanes: list[int]
    nodes: list[str]
    events: list[tuple[float, int, str | None]] = field(default_factory=list)

    def node_at_event(self, k: int) -> str:
        """Node of event ``k`` (between edge k and k + 1)."""
        return self.nodes[k + 1]


def lay_chain(net: PlainNet, chain: Chain, far0: float, far1: float, *,
              start: str | None = None, end: str | None = None, speed: float = MAIN_SPEED,
              start_xy: np.ndarray | None = None, end_xy: np.ndarray | None = None) -> LaidChain:
    """Edges ``<label>_<k>`` from station ``far0`` to ``far1`` with the lane count changing at
    the chain's events; ``start``/``end`` join existing nodes (their edge shapes then stop at
    ``start_xy``/``end_xy``, where the edge enters the junction, default the stations)."""
    events = [e for e in chain.events if far0 < e[0] < far1]  # (joined chains: a part only)
    stations = [far0] + [e[0] for e in events] + [far1]
    ids = [start or net.node(chain.point(far0))]
    ids += [net.node(chain.point(s)) for s in stations[1:-1]]
    ids.append(end or net.node(chain.point(far1)))
    lanes = chain.through + sum(e[1] for e in chain.events if e[0] <= far0)
    counts, edges = [], []
    for k in range(len(stations) - 1):
        if k > 0:
            lanes += events[k - 1][1]
        a = start_xy if (k == 0 and start_xy is not None) else chain.point(stations[k])
        b = end_xy if (k == len(stations) - 2 and end_xy is not None) else chain.point(stations[k + 1])
        edges.append(net.edge(f"{chain.label}_{k}", ids[k], ids[k + 1], [a, b],
                              lanes=max(lanes, 1), width=chain.width, speed=speed))
        counts.append(max(lanes, 1))
    return LaidChain(chain, edges, stations, counts, ids, events)


STITCH_ALONG_M = (-30.0, 15.0)
"""A lane polygon continues another when it starts this far behind (overlap) to ahead of the
other's end [m] ..."""
STITCH_ACROSS_M = 1.2
"""... at most this far beside the other's end [m] ..."""
STITCH_ANGLE_DEG = 10.0
"""... both straight along one axis within this angle [°] (a lane drawn in consecutive pieces,
e.g. by inference; a ramp running into an auxiliary lane is not one: its axis turns)."""


def _continues(a: LaneStrip, b: LaneStrip) -> bool:
    """Whether oriented strip ``b`` continues oriented strip ``a`` (:data:`STITCH_ALONG_M`)."""
    cos = math.cos(math.radians(STITCH_ANGLE_DEG))
    if float(a.axis @ b.axis) < cos:
        return False
    for s in (a, b):  # each straight: its ends' tangents along its axis
        for t in (s.centre[min(3, len(s.centre) - 1)] - s.centre[0],
                  s.centre[-1] - s.centre[max(0, len(s.centre) - 4)]):
            if float(t @ s.axis) < cos * float(np.linalg.norm(t)):
                return False
    rel = b.centre[0] - a.centre[-1]
    along = float(rel @ a.axis)
    across = abs(float(rel @ np.array([-a.axis[1], a.axis[0]])))
    beyond = float((b.centre[-1] - a.centre[-1]) @ a.axis)
    return STITCH_ALONG_M[0] <= along <= STITCH_ALONG_M[1] and across <= STITCH_ACROSS_M \
        and beyond > 5.0


def stitch_strips(strips: list[LaneStrip], directions: dict[int, np.ndarray]
                  ) -> tuple[list[LaneStrip], dict[int, int]]:
    """One strip per lane drawn in consecutive pieces: a strip that continues another
    (:func:`_continues`) is joined to it (centre-lines and widths end to end, the overlap from
    the first piece, outlines together). Returns the strips (oriented along travel) and
    {polygon: the index of the strip it is now part of}."""
    pieces = {s.index: s.oriented(directions[s.index]) for s in strips}
    alias = {i: i for i in pieces}
    merged = True
    while merged:
        merged = False
        for ia, ib in ((ia, ib) for ia in sorted(pieces) for ib in sorted(pieces) if ia != ib):
            a, b = pieces[ia], pieces[ib]
            if not _continues(a, b):
                continue
            keep = (b.centre - a.centre[-1]) @ a.axis > 0
            centre = np.vstack([a.centre, b.centre[keep]])
            outline = np.vstack([a.outline, b.outline])
            axis = (centre[-1] - centre[0]) / np.linalg.norm(centre[-1] - centre[0])
            st = outline @ axis
            pieces[ia] = LaneStrip(ia, outline, axis, centre, np.r_[a.widths, b.widths[keep]],
                                   float(st.max() - st.min()), a.role)
            del pieces[ib]
            alias = {k: (ia if v == ib else v) for k, v in alias.items()}
            merged = True
            break
    return [pieces[i] for i in sorted(pieces)], alias


def carriageway_groups(strips: list[LaneStrip], directions: dict[int, np.ndarray], *,
                       gap_m: float = 1.5) -> list[tuple[list[LaneStrip], np.ndarray]]:
    """Parallel adjacent strips that travel the same way, oriented, with their direction (the
    length-weighted mean of the members' directions); one group per carriageway."""
    out = []
    for group in group_carriageways(strips, gap_m=gap_m):
        axis = group[0].axis
        for sign in (1.0, -1.0):
            members = [s for s in group if sign * float(directions[s.index] @ axis) > 0]
            if not members:
                continue
            u = sum((s.length * directions[s.index] for s in members), np.zeros(2))
            u = u / np.linalg.norm(u)
            out.append(([s.oriented(u) for s in members], u))
    return out


def unique_label(base: str, used: set[str]) -> str:
    label, k = base, 1
    while label in used:
        k += 1
        label = f"{base}{k}"
    used.add(label)
    return label


# ---- freeways ------------------------------------------------------------------------------
def split_branches(groups: list[tuple[list[LaneStrip], np.ndarray]]
                   ) -> tuple[list[tuple[list[LaneStrip], np.ndarray]], list[LaneStrip]]:
    """(carriageways, branches) of :func:`carriageway_groups`: a branch is a single polygon
    shorter than half the longest, within :data:`BRANCH_ANGLE_DEG` of a multi-lane
    carriageway's direction (a ramp), oriented along its travel direction."""
    longest = max(s.length for members, _ in groups for s in members)
    main, branches = [], []
    for members, u in groups:
        parallel = [g for g, v in groups if g is not members and len(g) > 1
                    and float(v @ u) > math.cos(math.radians(BRANCH_ANGLE_DEG))]
        if len(members) == 1 and parallel and members[0].length < 0.5 * longest:
            branches.append(members[0].oriented(u))
        else:
            main.append((members, u))
    return main, branches


def _carriageways(scenario: Scenario, settings: dict,
                  directions: dict[int, np.ndarray] | None = None,
                  strips: list[LaneStrip] | None = None
                  ) -> tuple[list[tuple[str, list[LaneStrip], np.ndarray]], list[LaneStrip]]:
    """(carriageways as (compass label, oriented strips, direction), branch strips) of
    ``strips`` (default the refined polygons of ``settings``).

    Without ``directions`` every polygon needs an opposite carriageway (right-hand traffic);
    with them, single polygons not parallel to any carriageway are branches (ramps)."""
    strips = strips if strips is not None else refine_strips(scenario, settings)
    gap = float(settings.get("carriageway_gap_m", 1.5))
    if directions is None:
        directions = strip_directions(strips, gap_m=gap)
        missing = [s.index for s in strips if s.index not in directions]
        if missing:
            raise UserInputError(f"{scenario.lanes_path}: lanes {missing} have no opposite "
                                 "carriageway, so their travel direction is unknown")
    missing = [s.index for s in strips if s.index not in directions]
    if missing:
        raise UserInputError(f"{scenario.lanes_path}: no vehicle travelled lanes {missing}, so "
                             "their travel direction is unknown")
    main, branches = split_branches(carriageway_groups(strips, directions, gap_m=gap))
    used: set[str] = set()
    out = [(unique_label(compass(bearing_of(u, scenario.georef)), used), members, u)
           for members, u in sorted(main, key=lambda g: compass(bearing_of(g[1], scenario.georef)))]
    return out, branches


def _frame_far(chain: Chain, frame, station: float, sign: float) -> float:
    """Station ``EXTEND_M`` beyond the frame edge from ``station`` going ``sign·u``."""
    return station + sign * (frame_exit_distance(chain.point(station), sign * chain.u, frame)
                             + EXTEND_M)


def chain_speed(strips: list[LaneStrip], speeds: dict[int, float] | None, default: float) -> float:
    """Speed limit [m/s] of a chain: the median of its polygons' observed speeds (``speeds``),
    else ``default``."""
    known = [speeds[s.index] for s in strips if speeds and s.index in speeds]
    return float(np.median(known)) if known else default


def plain_net(scenario: Scenario, settings: dict,
              directions: dict[int, np.ndarray] | None = None,
              strips: list[LaneStrip] | None = None,
              outside: dict[int, np.ndarray] | None = None,
              speeds: dict[int, float] | None = None) -> tuple[PlainNet, dict]:
    """The plain network of a freeway site from its polygons (``strips``, default those of
    ``settings``; with ``directions``, also its branches, following ``outside`` paths beyond
    their polygons, see :func:`_join_branch`; ``speeds`` [m/s] per polygon set the limits, else
    :data:`MAIN_SPEED` and :data:`RAMP_SPEED`); (network, facts for the report)."""
    georef = scenario.georef
    frame = frame_rectangle_m(scenario.frame_size_px, georef)
    net = PlainNet(georef)
    carriageways, branches = _carriageways(scenario, settings, directions, strips)
    laid: list[LaidChain] = []
    chains = [make_chain(label, strips, u) for label, strips, u in carriageways]
    follows = chain_joints(chains)
    joint_node: dict[int, tuple[str, float]] = {}  # chain index → (its start node, station)
    for i in _upstream_first(len(chains), follows):
        chain = chains[i]
        far0 = _frame_far(chain, frame, chain.s0, -1.0)
        far1 = _frame_far(chain, frame, chain.s1, +1.0)
        start = end = None
        start_xy = None
        if i in joint_node:  # continues another chain: from the joint
            start, far0 = joint_node[i]
            start_xy = chain.point(far0)
        nxt = follows.get(i)
        if nxt is not None:  # goes on as another chain: up to the joint
            j, station = nxt
            far1 = station
            end = net.node(chain.point(station))
            other = chains[j]
            joint_node[j] = (end, float((chain.point(station) - other.ref) @ other.u))
        lc = lay_chain(net, chain, far0, far1, start=start, end=end, start_xy=start_xy,
                       speed=chain_speed(chain.strips, speeds, MAIN_SPEED))
        laid.append(lc)
        label = chain.label
        for k, (station, _, kind) in enumerate(lc.events):
            if kind is None:
                continue
            nid = lc.node_at_event(k)
            away = -1.0 if kind == "on" else 1.0
            far = chain.point(station + away * RAMP_LENGTH_M) - (RAMP_OFFSET_M + chain.inner) * chain.left
            fid = net.node(far)
            here = chain.point(station)
            frm, to, pts = (fid, nid, [far, here]) if kind == "on" else (nid, fid, [here, far])
            net.edge(f"{label}_{kind}ramp_{nid}", frm, to, pts, lanes=1, width=chain.width,
                     speed=RAMP_SPEED, priority=5, spread=None)
    joined = [_join_branch(net, b, laid, frame, outside,
                           chain_speed([b], speeds, RAMP_SPEED)) for b in branches]
    return net, {"carriageways": [lc.chain.label for lc in laid],
                 "branches": [j for j in joined if j is not None]}


JOINT_ALONG_M = (-40.0, 25.0)
"""A carriageway continues another when it starts this far behind (overlap) to ahead of the
other's end [m] ..."""
JOINT_ACROSS_M = 8.0
"""... with their reference lines at most this far apart across [m] (a carriageway drawn in
pieces, e.g. by lane inference)."""


def chain_joints(chains: list[Chain]) -> dict[int, tuple[int, float]]:
    """{chain: (the chain it goes on as, joint station on the first)}: same direction (within
    10°), the second starting within :data:`JOINT_ALONG_M` of the first's end and
    :data:`JOINT_ACROSS_M` of its reference line; the joint halfway through the overlap (or
    gap). Each chain has at most one successor and one predecessor (the nearest)."""
    out: dict[int, tuple[int, float]] = {}
    taken: set[int] = set()
    for i, a in enumerate(chains):
        best = None
        for j, b in enumerate(chains):
            if i == j or j in taken or float(a.u @ b.u) < math.cos(math.radians(10.0)):
                continue
            start = b.point(b.s0)
            along = float((start - a.ref) @ a.u) - a.s1
            across = abs(float((b.ref - a.ref) @ a.left))
            if JOINT_ALONG_M[0] <= along <= JOINT_ALONG_M[1] and across <= JOINT_ACROSS_M \
                    and b.s1 - b.s0 > 10.0 and (best is None or abs(along) < best[0]):
                best = (abs(along), j, a.s1 + 0.5 * along)
        if best is not None:
            out[i] = (best[1], best[2])
            taken.add(best[1])
    return out


def _upstream_first(n: int, follows: dict[int, tuple[int, float]]) -> list[int]:
    """Chain indices so that every chain comes after the one it continues."""
    successors = {j for j, _ in follows.values()}
    order: list[int] = []
    for i in range(n):
        if i in successors:
            continue
        k: int | None = i
        while k is not None and k not in order:
            order.append(k)
            k = follows[k][0] if k in follows else None
    order += [i for i in range(n) if i not in order]  # a cycle (cannot be: same direction)
    return order


def _join_branch(net: PlainNet, branch: LaneStrip, laid: list[LaidChain], frame,
                 outside: dict[int, np.ndarray] | None = None,
                 speed: float = RAMP_SPEED) -> dict | None:
    """Lay a branch polygon (oriented along travel) as a one-lane edge joining the carriageway
    at the lane-count change nearest its downstream end (an on-ramp, +1) or its upstream end
    (an off-ramp, −1); None when no carriageway change is within :data:`BRANCH_REACH_M`.
    ``outside[polygon]``: the path vehicles take beyond the polygon's free end, from the
    polygon away (site [m]); the edge follows it, then goes straight on."""
    best = None
    for lc in laid:
        ch = lc.chain
        if float(branch.axis @ ch.u) <= 0:
            continue
        lat0, lat1 = (abs(float((c - ch.ref) @ ch.left)) for c in branch.centre[[0, -1]])
        joining = +1 if lat1 < lat0 else -1  # on-ramp: its downstream end nears the chain
        for k, (station, delta, kind) in enumerate(lc.events):
            if kind is not None or delta != joining:
                continue
            end = branch.centre[-1] if delta > 0 else branch.centre[0]
            along = abs(float((end - ch.ref) @ ch.u) - station)
            across = abs(float((end - ch.ref) @ ch.left))
            if along < BRANCH_REACH_M and across < BRANCH_REACH_M and (
                    best is None or along + across < best[0]):
                best = (along + across, lc, k, delta)
    if best is None:
        return None
    _, lc, k, delta = best
    node = lc.node_at_event(k)
    c = branch.centre
    ch = lc.chain
    station = lc.events[k][0]
    reach = max(abs(float((c[-1 if delta > 0 else 0] - ch.ref) @ ch.left)) + branch.width / 2,
                ch.width * max(lc.lanes[k], lc.lanes[k + 1]))
    net.node_shapes[node] = np.array([ch.point(station - NODE_HALF_M), ch.point(station + NODE_HALF_M),
                                      ch.point(station + NODE_HALF_M) - reach * ch.left,
                                      ch.point(station - NODE_HALF_M) - reach * ch.left])
    # beyond the polygon: the observed path (ordered away from it), then straight on
    away = outside.get(branch.index) if outside else None
    if delta > 0:  # on-ramp: from beyond the frame
        tail = np.vstack([away[::-1][:-1], c]) if away is not None and len(away) > 1 else c
        t = tail[0] - tail[1]
        t = t / np.linalg.norm(t)
        far = tail[0] + (frame_exit_distance(tail[0], t, frame) + EXTEND_M) * t
        fid = net.node(far)
        eid = net.edge(f"{lc.chain.label}_branch{branch.index}", fid, node, [far, *tail],
                       lanes=1, width=branch.width, speed=speed, priority=5, spread="center")
    else:
        tail = np.vstack([c, away[1:]]) if away is not None and len(away) > 1 else c
        t = tail[-1] - tail[-2]
        t = t / np.linalg.norm(t)
        far = tail[-1] + (frame_exit_distance(tail[-1], t, frame) + EXTEND_M) * t
        fid = net.node(far)
        eid = net.edge(f"{lc.chain.label}_branch{branch.index}", node, fid, [*tail, far],
                       lanes=1, width=branch.width, speed=speed, priority=5, spread="center")
    before, after = lc.edges[k], lc.edges[k + 1]
    n_before, n_after = lc.lanes[k], lc.lanes[k + 1]
    if delta > 0:  # the added lane is the rightmost: main lane i continues as i + 1
        net.connection(eid, after, 0, 0)
        for i in range(n_before):
            net.connection(before, after, i, min(i + n_after - n_before, n_after - 1))
    else:
        net.connection(before, eid, 0, 0)
        for i in range(n_after):
            net.connection(before, after, min(i + n_before - n_after, n_before - 1), i)
    link = [eid, 0, after, 0] if delta > 0 else [before, 0, eid, 0]
    return {"polygon": branch.index, "edge": eid, "kind": "on" if delta > 0 else "off",
            "connection": link,
            "joins": node}


def plain_xml(scenario, settings, directions: dict[int, np.ndarray] | None = None
              ) -> tuple[str, str]:
    """(nodes XML, edges XML) of the site's freeway from its polygons."""
    net, _ = plain_net(scenario, settings, directions)
    return net.node_xml(), net.edge_xml()


def plain_from_polygons(scenario, stage: Path, extra: list[str]) -> tuple[Path, list[str]]:
    """Write the plain files into ``stage`` and build ``<site>.imported.net.xml`` from them."""
    net, _ = plain_net(scenario, scenario.section("build"))
    return net.convert(stage, scenario.name, scenario.georef.proj4, extra,
                       what="plain network from polygons")
