"""Channelised right turns as edges of their own: a right-turn channel polygon becomes an edge.

A site's ``[lanes] right_turn_channels`` polygons (an inclusive ``[first, last]`` range) are the
corner channels that right-turning traffic takes around an island instead of crossing the
junction. For each one, the right-turn connection whose internal lane runs through the polygon
names the approach lane and the exit lane. The approach edge is split :data:`CHANNEL_DIVERGE_M`
before its end (its right-turn lane ends there), the exit edge :data:`CHANNEL_MERGE_M` after its
start, and a one-lane edge ``ch<polygon>`` joins the two new nodes along the approach lane's end,
the old right-turn path and the exit lane's start; its connections run from the approach edge to
the channel and from the channel to the exit edge (where it yields). Two netconvert passes on the
net: the splits (``-e``), then the channel edges and their connections (``-e``, ``-x``). No SUMO
library here, only netconvert.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from lxml import etree
from shapely import contains_xy
from shapely.geometry import Polygon

from citysim_twin.geo import Georeference
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.network import netconvert as nc
from citysim_twin.network.geometry import nearest_on_polyline
from citysim_twin.network.netxml import (
    NetConnection,
    NetLane,
    parse_shape,
    read_connections,
    read_net,
)

log = logging.getLogger(__name__)

CHANNEL_DIVERGE_M = 20.0
"""The channel leaves the approach this far before the junction [m] ..."""
CHANNEL_MERGE_M = 6.0
"""... and joins the exit this far after it (short: along it the channel lies on the exit's
lane, and vehicles going straight there must still be nearest their own lane) [m] ..."""
CHANNEL_DIVERGE_FRACTION = 0.4
"""... but at most this fraction of the approach / exit edge's length [-]."""
CHANNEL_MIN_INSIDE = 0.5
"""A right turn is the channel's when at least this fraction of its path lies in the polygon
(grown by :data:`CHANNEL_BUFFER_M`) [-]."""
CHANNEL_BUFFER_M = 1.0
SAMPLE_M = 1.0
"""Spacing of the points at which a path is tested against a polygon [m]."""


@dataclass
class Channel:
    """One right-turn channel: its polygon, the connection it replaces and its new edge."""

    polygon: int
    edge: str
    from_edge: str
    from_lane: int
    to_edge: str
    to_lane: int
    inside_fraction: float
    shape: np.ndarray
    width: float
    speed: float
    lanes_kept: list[int]  # lanes of the approach that go on into the junction
    split_in: float  # split positions along the approach / exit edge geometry [m]
    split_out: float
    onward: list[tuple[int, str, int]]  # the approach's other connections: (lane, to edge, lane)

    def describe(self) -> dict:
        length = float(np.sum(np.linalg.norm(np.diff(self.shape, axis=0), axis=1)))
        return {"polygon": self.polygon, "edge": self.edge, "from_edge": self.from_edge,
                "from_lane": self.from_lane, "to_edge": self.to_edge, "to_lane": self.to_lane,
                "inside_fraction": round(self.inside_fraction, 3), "length_m": round(length, 2),
                "width_m": round(self.width, 2)}


def channel_indices(scenario) -> list[int]:
    """The ``[lanes] right_turn_channels`` polygon indices (inclusive range) of a scenario."""
    rng = scenario.section("lanes").get("right_turn_channels")
    if not rng:
        return []
    lo, hi = (int(v) for v in rng)
    return list(range(lo, hi + 1))


def _resample(shape: np.ndarray, step: float = SAMPLE_M) -> np.ndarray:
    seg = np.linalg.norm(np.diff(shape, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, cum[-1], max(2, int(cum[-1] / step) + 1))
    return np.c_[np.interp(s, cum, shape[:, 0]), np.interp(s, cum, shape[:, 1])]


def _cut(shape: np.ndarray, start: float, end: float) -> np.ndarray:
    """The part of a polyline between arc lengths ``start`` and ``end`` [m]."""
    seg = np.linalg.norm(np.diff(shape, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    start, end = max(0.0, start), min(cum[-1], end)
    inner = shape[(cum > start) & (cum < end)]
    at = [np.array([np.interp(v, cum, shape[:, 0]), np.interp(v, cum, shape[:, 1])])
          for v in (start, end)]
    return np.vstack([at[0], inner, at[1]])


def _length(shape: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(shape, axis=0), axis=1)))


def find_channels(net_path: Path, scenario, georef: Georeference, indices: list[int]
                  ) -> tuple[list[Channel], dict[int, str]]:
    """The channels found in the net (see the module doc) and, for each polygon that did not
    become one, why."""
    polygons = site_lane_polygons(scenario)
    net = read_net(net_path)
    lanes: dict[str, NetLane] = {ln.id: ln for ln in net.lanes + net.internal_lanes}
    conns = read_connections(net_path)
    by_from: dict[tuple[str, int], list[NetConnection]] = {}
    for c in conns:
        by_from.setdefault((c.from_edge, c.from_lane), []).append(c)
    geometry = _edge_geometry(net_path)
    channels: list[Channel] = []
    skipped: dict[int, str] = {}
    used_edges: set[str] = set()
    for p in indices:
        px = np.asarray(polygons[p], float).reshape(-1, 2)
        x, y = georef.site_to_sumo(*georef.px_to_site(px[:, 0], px[:, 1]))
        poly = Polygon(np.c_[x, y]).buffer(0).buffer(CHANNEL_BUFFER_M)
        best, best_f = None, 0.0
        for c in conns:
            if c.direction not in ("r", "R") or c.via not in lanes:
                continue
            pts = _resample(lanes[c.via].shape)
            f = float(np.mean(contains_xy(poly, pts[:, 0], pts[:, 1])))
            if f > best_f:
                best, best_f = c, f
        if best is None or best_f < CHANNEL_MIN_INSIDE:
            skipped[p] = (f"no right-turn connection runs through it (best {best_f:.0%} inside, "
                          f"needs {CHANNEL_MIN_INSIDE:.0%})")
            continue
        others = [c for c in by_from[(best.from_edge, best.from_lane)] if c.to_edge != best.to_edge]
        if others:
            skipped[p] = (f"lane {best.from_lane} of {best.from_edge} also leads to "
                          f"{sorted({c.to_edge for c in others})}: a channel would take those "
                          "movements off it")
            continue
        if best.from_edge in used_edges or best.to_edge in used_edges:
            skipped[p] = f"{best.from_edge} or {best.to_edge} already has a channel"
            continue
        used_edges |= {best.from_edge, best.to_edge}
        a = lanes[f"{best.from_edge}_{best.from_lane}"]
        b = lanes[f"{best.to_edge}_{best.to_lane}"]
        la, lb = _length(a.shape), _length(b.shape)
        da = min(CHANNEL_DIVERGE_M, CHANNEL_DIVERGE_FRACTION * la)
        db = min(CHANNEL_MERGE_M, CHANNEL_DIVERGE_FRACTION * lb)
        shape = np.vstack([_cut(a.shape, la - da, la), lanes[best.via].shape,
                           _cut(b.shape, 0.0, db)])
        keep = np.r_[True, np.linalg.norm(np.diff(shape, axis=0), axis=1) > 0.05]
        n_from = len(net.edge_lanes(best.from_edge))
        channels.append(Channel(
            polygon=p, edge=f"ch{p}", from_edge=best.from_edge, from_lane=best.from_lane,
            to_edge=best.to_edge, to_lane=best.to_lane, inside_fraction=best_f,
            shape=shape[keep], width=a.width, speed=a.speed,
            lanes_kept=[k for k in range(n_from) if k != best.from_lane],
            split_in=_split_pos(geometry[best.from_edge], a.shape, la - da),
            split_out=_split_pos(geometry[best.to_edge], b.shape, db),
            onward=sorted((c.from_lane, c.to_edge, c.to_lane) for c in conns
                          if c.from_edge == best.from_edge and c.from_lane != best.from_lane)))
    return channels, skipped


def _fmt(points: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)


def _q(value: str) -> str:
    return quoteattr(value)


def apply_channels(net_path: Path, channels: list[Channel], work: Path, site: str) -> Path:
    """Split the approach and exit edges, add the channel edges and their connections; returns
    the new net (in ``work``)."""
    lines = ["<edges>"]
    for ch in channels:
        lines += [f"    <edge id={_q(ch.from_edge)}>",
                  f'        <split pos="{ch.split_in:.2f}" '
                  f'lanes="{" ".join(map(str, ch.lanes_kept))}" id={_q(ch.edge + ".in")} '
                  f"idBefore={_q(ch.from_edge)} idAfter={_q(ch.from_edge + '.' + ch.edge)}/>",
                  "    </edge>",
                  f"    <edge id={_q(ch.to_edge)}>",
                  f'        <split pos="{ch.split_out:.2f}" '
                  f"id={_q(ch.edge + '.out')} idBefore={_q(ch.to_edge + '.' + ch.edge)} "
                  f"idAfter={_q(ch.to_edge)}/>",
                  "    </edge>"]
    lines.append("</edges>")
    split_patch = work / f"{site}.channels.split.edg.xml"
    split_patch.write_text("\n".join(lines) + "\n", encoding="utf-8")
    split_net = work / f"{site}.channels.split.net.xml"
    nc.run_netconvert(["--sumo-net-file", net_path.name, "--edge-files", split_patch.name,
                       "--output-file", split_net.name], cwd=work, what="right-turn channel splits")
    split = read_net(split_net)
    edges, cons = ["<edges>"], ["<connections>"]
    wanted: set[tuple[str, str, int, int]] = set()

    def connect(frm: str, to: str, from_lane: int, to_lane: int) -> None:
        wanted.add((frm, to, from_lane, to_lane))
        cons.append(f"    <connection from={_q(frm)} to={_q(to)} "
                    f'fromLane="{from_lane}" toLane="{to_lane}"/>')

    renamed = {c.to_edge: f"{c.to_edge}.{c.edge}" for c in channels}
    for ch in channels:
        edges.append(f"    <edge id={_q(ch.edge)} from={_q(ch.edge + '.in')} "
                     f"to={_q(ch.edge + '.out')} numLanes=\"1\" priority=\"-1\" "
                     f'speed="{ch.speed:.2f}" width="{ch.width:.2f}" spreadType="center" '
                     f'shape="{_fmt(ch.shape)}"/>')
        before, after = ch.from_edge, f"{ch.from_edge}.{ch.edge}"
        connect(before, ch.edge, ch.from_lane, 0)
        for i, k in enumerate(ch.lanes_kept):
            connect(before, after, k, i)
        # the approach's lanes into the junction keep their movements (exits renamed by splits)
        for k, to, lane in ch.onward:
            connect(after, renamed.get(to, to), ch.lanes_kept.index(k), lane)
        connect(ch.edge, ch.to_edge, 0, ch.to_lane)
        for k in range(len(split.edge_lanes(ch.to_edge))):
            connect(renamed[ch.to_edge], ch.to_edge, k, k)
    edges.append("</edges>")
    # the split pass guessed connections for the new pieces: drop those not wanted
    touched = {w[0] for w in wanted}
    for c in read_connections(split_net):
        key = (c.from_edge, c.to_edge, c.from_lane, c.to_lane)
        if c.from_edge in touched and key not in wanted:
            cons.append(f"    <delete from={_q(c.from_edge)} to={_q(c.to_edge)} "
                        f'fromLane="{c.from_lane}" toLane="{c.to_lane}"/>')
    cons.append("</connections>")
    edg = work / f"{site}.channels.edg.xml"
    con = work / f"{site}.channels.con.xml"
    edg.write_text("\n".join(edges) + "\n", encoding="utf-8")
    con.write_text("\n".join(cons) + "\n", encoding="utf-8")
    out = work / f"{site}.channels.net.xml"
    nc.run_netconvert(["--sumo-net-file", split_net.name, "--edge-files", edg.name,
                       "--connection-files", con.name, "--output-file", out.name], cwd=work,
                      what="right-turn channel edges")
    nc.make_deterministic(out)
    return out


def _edge_geometry(net_path: Path) -> dict[str, np.ndarray]:
    """Geometry (node to node, with the edge's own shape when it has one) of every normal edge;
    split positions are measured along it."""
    root = etree.parse(str(net_path)).getroot()
    nodes = {j.get("id"): (float(j.get("x")), float(j.get("y"))) for j in root.iter("junction")}
    out = {}
    for e in root.iter("edge"):
        if e.get("function") == "internal":
            continue
        if e.get("shape"):
            out[e.get("id")] = parse_shape(e.get("shape"))
        else:
            out[e.get("id")] = np.array([nodes[e.get("from")], nodes[e.get("to")]])
    return out


def _split_pos(geometry: np.ndarray, lane: np.ndarray, station: float) -> float:
    """Position along an edge's ``geometry`` level with arc length ``station`` of ``lane`` [m]."""
    point = _cut(lane, 0.0, station)[-1][None, :]
    return float(nearest_on_polyline(point, geometry).station[0])


def make_channels(net_path: Path, work: Path, site: str, scenario, georef: Georeference
                  ) -> tuple[Path, list[Channel], dict[int, str]]:
    """The net with the site's right-turn channels as edges (``net_path`` itself when it has
    none); (net, channels made, why each other channel polygon was not made one)."""
    indices = channel_indices(scenario)
    if not indices:
        return net_path, [], {}
    channels, skipped = find_channels(net_path, scenario, georef, indices)
    for p, why in sorted(skipped.items()):
        log.warning("%s: right-turn channel polygon %d kept in the junction: %s", site, p, why)
    if not channels:
        return net_path, [], skipped
    return apply_channels(net_path, channels, work, site), channels, skipped
