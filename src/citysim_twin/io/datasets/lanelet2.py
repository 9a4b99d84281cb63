"""Lanelet2 maps (``.osm``) → lane polygons in a dataset's local metric frame.

A Lanelet2 map is OSM XML: nodes (WGS84 ``lat``/``lon``, sometimes ``local_x``/``local_y``
tags in metres), ways (line strings) and relations ``type=lanelet`` with a ``left`` and a
``right`` way member and a ``subtype`` (``road``, ``highway``, ``crosswalk``, ``walkway``…). A
lanelet's polygon is its left bound followed by its right bound reversed. Nodes are placed in the
local frame by their ``local_x``/``local_y`` tags when every node has them, else by projecting
lat/lon with the dataset's projection (:class:`~.common.LocalGeoref`: CRS coordinates minus the
local origin's). Parsing is streaming (``iterparse``); a file that is not OSM XML, a lanelet
whose way is missing, or a map with no lanelet raise ``DataValidationError`` naming the file and
the relation.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from citysim_twin.errors import DataValidationError, Problem, display_path
from citysim_twin.io.datasets.checks import MAX_ABS_POSITION
from citysim_twin.io.datasets.common import LocalGeoref

VEHICLE_SUBTYPES = ("road", "highway", "play_street", "emergency_lane", "bus_lane",
                    "bicycle_lane", "")
"""Lanelet subtypes kept as lanes (crosswalks and walkways are not vehicle lanes)."""


@dataclass(frozen=True)
class Lanelet:
    """One lanelet: its relation id, subtype and polygon (n, 2) [m] in the local frame."""

    id: int
    subtype: str
    polygon: np.ndarray
    left: np.ndarray
    right: np.ndarray

    @property
    def centreline(self) -> np.ndarray:
        """Mid-points of the bounds resampled to the same number of points."""
        n = max(len(self.left), len(self.right), 2)
        return 0.5 * (_resample(self.left, n) + _resample(self.right, n))


def _resample(line: np.ndarray, n: int) -> np.ndarray:
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.r_[0.0, np.cumsum(seg)]
    if s[-1] <= 0:
        return np.repeat(line[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])])


def read_lanelet2(path: str | Path, projection: LocalGeoref | None, *,
                  subtypes: tuple[str, ...] | None = VEHICLE_SUBTYPES) -> list[Lanelet]:
    """The lanelets of a Lanelet2 map, in the local frame (file order of the relations).

    ``subtypes``: keep only these (None: every lanelet)."""
    path = Path(path)
    source = display_path(path)
    nodes_ll: dict[int, tuple[float, float]] = {}
    nodes_local: dict[int, tuple[float, float]] = {}
    ways: dict[int, list[int]] = {}
    relations: list[tuple[int, dict[str, str], dict[str, int]]] = []
    try:
        for _, el in ET.iterparse(path, events=("end",)):
            tag = el.tag
            if tag == "node":
                nid = int(el.get("id", "0"))
                tags = {t.get("k"): t.get("v") for t in el.findall("tag")}
                if el.get("lat") is not None and el.get("lon") is not None:
                    nodes_ll[nid] = (float(el.get("lon", "nan")), float(el.get("lat", "nan")))
                if "local_x" in tags and "local_y" in tags:
                    nodes_local[nid] = (float(tags["local_x"] or "nan"),
                                        float(tags["local_y"] or "nan"))
                el.clear()
            elif tag == "way":
                ways[int(el.get("id", "0"))] = [int(n.get("ref", "0")) for n in el.findall("nd")]
                el.clear()
            elif tag == "relation":
                tags = {t.get("k") or "": t.get("v") or "" for t in el.findall("tag")}
                if tags.get("type") == "lanelet":
                    members = {m.get("role") or "": int(m.get("ref", "0"))
                               for m in el.findall("member") if m.get("type") == "way"}
                    relations.append((int(el.get("id", "0")), tags, members))
                el.clear()
    except (ET.ParseError, ValueError) as exc:
        raise DataValidationError([Problem(source, f"not a Lanelet2 OSM XML map: {exc}")]) from None
    _check_nodes(source, nodes_ll, nodes_local)
    all_nodes = set(nodes_ll) | set(nodes_local)
    if nodes_local and set(nodes_local) >= all_nodes:
        coords = nodes_local
    else:
        if projection is None:
            raise DataValidationError([Problem(source, "the map's nodes have lat/lon only and "
                                               "the dataset gives no projection for them")])
        coords = _project(nodes_ll, projection)
    problems: list[Problem] = []
    out: list[Lanelet] = []
    for rid, tags, members in relations:
        subtype = tags.get("subtype", "")
        if subtypes is not None and subtype not in subtypes:
            continue
        bounds = []
        for role in ("left", "right"):
            wid = members.get(role)
            refs = ways.get(wid) if wid is not None else None
            if refs is None or any(r not in coords for r in refs) or len(refs) < 2:
                dangling = [r for r in refs or [] if r not in coords][:3]
                problems.append(Problem(source, f"lanelet relation {rid}: its {role} way "
                                        f"{wid} is missing or has missing nodes"
                                        + (f" (node {', '.join(map(str, dangling))} not in "
                                           "the map)" if dangling else "")))
                break
            bounds.append(np.array([coords[r] for r in refs], np.float64))
        if len(bounds) != 2:
            continue
        left, right = align(*bounds)
        polygon = np.vstack([left, right[::-1]])
        out.append(Lanelet(rid, subtype, polygon, left, right))
    if problems:
        raise DataValidationError(problems)
    if not out:
        raise DataValidationError([Problem(source, "no lanelet (relation type=lanelet with "
                                           "left and right ways) of a vehicle subtype in the map")])
    return out


def _check_nodes(source: str, nodes_ll: dict[int, tuple[float, float]],
                 nodes_local: dict[int, tuple[float, float]]) -> None:
    """Refuse nodes whose lat/lon is off the Earth or whose ``local_x``/``local_y`` [m] is not
    finite or beyond :data:`~.checks.MAX_ABS_POSITION` (an absurd node would size the site's
    frame), naming the first few."""
    problems = []
    for nid, (lon, lat) in nodes_ll.items():
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
            problems.append(Problem(source, f"node {nid}: lat {lat:.6g}, lon {lon:.6g} are not "
                                    "on the Earth", column="lat/lon"))
    for nid, (x, y) in nodes_local.items():
        if not (abs(x) <= MAX_ABS_POSITION and abs(y) <= MAX_ABS_POSITION):
            problems.append(Problem(source, f"node {nid}: local_x {x:.6g}, local_y {y:.6g} [m] "
                                    f"are not finite positions within {MAX_ABS_POSITION:g} m",
                                    column="local_x/local_y"))
    if problems:
        raise DataValidationError(problems[:5])


def signed_distance(line: np.ndarray, p: np.ndarray) -> float:
    """Distance [m] of point ``p`` from the polyline ``line`` (n, 2), positive when ``p`` lies
    to its left (seen along the line), negative to its right."""
    a, b = line[:-1], line[1:]
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(np.einsum("ij,ij->i", d, d),
                                                              1e-12), 0.0, 1.0)
    foot = a + t[:, None] * d
    k = int(np.argmin(np.hypot(*(p - foot).T)))
    side = d[k, 0] * (p[1] - a[k, 1]) - d[k, 1] * (p[0] - a[k, 0])
    return float(math.copysign(np.hypot(*(p - foot[k])), side))


def align(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of a lanelet oriented in its driving direction, as Lanelet2 reads them
    (``lanelet::geometry::align``): a way is stored in either direction (one way may bound two
    lanelets of opposite directions), so the left bound is inverted unless the right bound's
    middle point lies to its right, then the right bound unless the left's lies to its left."""
    def middle(line: np.ndarray) -> np.ndarray:
        return line[len(line) // 2] if len(line) > 2 else 0.5 * (line[0] + line[-1])

    if signed_distance(left, middle(right)) >= 0:
        left = left[::-1]
    if signed_distance(right, middle(left)) <= 0:
        right = right[::-1]
    return left, right


def _project(nodes_ll: dict[int, tuple[float, float]], projection: LocalGeoref
             ) -> dict[int, tuple[float, float]]:
    from pyproj import Transformer  # noqa: PLC0415 (heavy; only when a map is read)

    ids = list(nodes_ll)
    ll = np.array([nodes_ll[i] for i in ids], np.float64).reshape(-1, 2)
    tf = Transformer.from_crs("EPSG:4326", projection.crs, always_xy=True)
    e, n = tf.transform(ll[:, 0], ll[:, 1])
    dx = (np.asarray(e) - projection.offset[0]) * projection.unit_m
    dy = (np.asarray(n) - projection.offset[1]) * projection.unit_m
    c, s = np.cos(-projection.rotation_rad), np.sin(-projection.rotation_rad)
    x, y = c * dx - s * dy, s * dx + c * dy
    return {i: (float(a), float(b)) for i, a, b in zip(ids, x, y)}


def lanelets_osm(lanelets: list[Lanelet], to_wgs84, *, snap_m: float = 1.0,
                 highway: str = "primary", frame: np.ndarray | None = None) -> str:
    """An OSM XML reconstruction of the lanelets for netconvert: one one-way, one-lane way per
    lanelet along its centre-line (``width`` = its mean width), the end points of lanelets that
    meet (within ``snap_m``) shared as one node so successors connect. ``to_wgs84(x, y) ->
    (lon, lat)`` places local metres on the Earth; ``frame`` (k, 2) adds untagged corner nodes so
    the reconstruction's extent covers the drone frame."""
    nodes: list[tuple[float, float]] = []
    ends: list[int] = []  # node index of each snapped end point

    def end_node(p: np.ndarray) -> int:
        for i in ends:
            if math.hypot(nodes[i][0] - p[0], nodes[i][1] - p[1]) <= snap_m:
                return i
        nodes.append((float(p[0]), float(p[1])))
        ends.append(len(nodes) - 1)
        return len(nodes) - 1

    ways: list[tuple[list[int], float]] = []
    for ll in lanelets:
        c = ll.centreline
        if len(c) < 2 or np.hypot(*(c[-1] - c[0])) < 0.5:
            continue
        first, last = end_node(c[0]), end_node(c[-1])
        inner = []
        for p in c[1:-1]:
            nodes.append((float(p[0]), float(p[1])))
            inner.append(len(nodes) - 1)
        n = min(len(ll.left), len(ll.right), 8)
        width = float(np.mean(np.hypot(*(_resample(ll.left, n) - _resample(ll.right, n)).T)))
        ways.append(([first, *inner, last], width))
    if frame is not None:
        nodes += [(float(a), float(b)) for a, b in np.asarray(frame, np.float64)]
    xy = np.array(nodes, np.float64).reshape(-1, 2)
    lon, lat = to_wgs84(xy[:, 0], xy[:, 1])
    lines = ["<?xml version='1.0' encoding='UTF-8'?>",
             "<osm version='0.6' generator='citysim-twin lanelet2 reconstruction'>"]
    for i, (la, lo) in enumerate(zip(np.atleast_1d(lat), np.atleast_1d(lon))):
        lines.append(f"  <node id='{i + 1}' version='1' lat='{la:.9f}' lon='{lo:.9f}'/>")
    for k, (refs, width) in enumerate(ways):
        nds = "".join(f"<nd ref='{r + 1}'/>" for r in refs)
        lines.append(f"  <way id='{k + 1}' version='1'>{nds}<tag k='highway' v='{highway}'/>"
                     f"<tag k='oneway' v='yes'/><tag k='lanes' v='1'/>"
                     f"<tag k='width' v='{width:.2f}'/></way>")
    lines.append("</osm>")
    return "\n".join(lines) + "\n"


def corridors(lanelets: list[Lanelet], *, tol_m: float = 0.5, straight_deg: float = 20.0
              ) -> list[tuple[np.ndarray, list[int]]]:
    """Lanes as a vehicle drives them: chains of lanelets joined where one continues another
    straight on (its bounds start where the other's end, within ``tol_m``, and its direction
    turns by less than ``straight_deg``). Returns ``(polygon (n, 2), lanelet ids)`` per chain:
    single lanelets (turns) first, then the joined lanes, each group in the file order of its
    first lanelet — so that where a turn overlaps a through lane inside a junction, the through
    lane's id wins (the laneId rule: the last polygon containing a point).
    Lane polygons of whole lanes give following episodes their real length (a Lanelet2 map cuts
    a lane into 10–50 m pieces at every junction and marking change)."""
    n = len(lanelets)

    def direction(line: np.ndarray, at_end: bool) -> np.ndarray:
        seg = line[-1] - line[-2] if at_end else line[1] - line[0]
        return seg / max(float(np.hypot(*seg)), 1e-9)

    straight_next: dict[int, int] = {}
    for i, a in enumerate(lanelets):
        best, best_turn = None, math.radians(straight_deg)
        d_end = direction(a.centreline, True)
        for j, b in enumerate(lanelets):
            if j == i or np.hypot(*(a.left[-1] - b.left[0])) > tol_m or \
                    np.hypot(*(a.right[-1] - b.right[0])) > tol_m:
                continue
            whole = b.centreline[-1] - b.centreline[0]
            whole = whole / max(float(np.hypot(*whole)), 1e-9)
            turn = math.acos(float(np.clip(d_end @ whole, -1.0, 1.0)))
            if turn < best_turn:
                best, best_turn = j, turn
        if best is not None:
            straight_next[i] = best
    continued = set(straight_next.values())
    used: set[int] = set()
    out = []

    def walk(start: int) -> None:
        """The chain from ``start`` along straight continuations not yet used, kept in ``out``."""
        chain = [start]
        while chain[-1] in straight_next and straight_next[chain[-1]] not in used \
                and straight_next[chain[-1]] not in chain:
            chain.append(straight_next[chain[-1]])
        used.update(chain)
        out.append(chain)

    for start in range(n):
        if start not in used and start not in continued:
            walk(start)
    for i in range(n):  # loops (a roundabout's ring): every lanelet in some chain
        if i not in used:
            walk(i)
    out.sort(key=lambda c: (len(c) > 1, c[0]))  # joined lanes last: they win where they overlap
    result = []
    for chain in out:
        left = np.vstack([lanelets[k].left if m == 0 else lanelets[k].left[1:]
                          for m, k in enumerate(chain)])
        right = np.vstack([lanelets[k].right if m == 0 else lanelets[k].right[1:]
                           for m, k in enumerate(chain)])
        result.append((np.vstack([left, right[::-1]]), [lanelets[k].id for k in chain]))
    return result
