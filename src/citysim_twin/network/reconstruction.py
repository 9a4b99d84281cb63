"""OSM-format RECONSTRUCTIONS of CitySim sites, laid out from their lane polygons.

No real OpenStreetMap extract of the CitySim sites is available offline. This module draws one
at the fidelity of a real extract: one oneway way per carriageway, ``lanes``/``turn:lanes``/
``oneway``/``maxspeed``/``name`` tags, ``traffic_signals`` nodes at a signalised junction and
approach roads reaching far beyond the drone frame. Positions come from the lane polygons and the
scenario's (approximate) georeference; names, speed limits, turn arrows and what lies outside the
frame come from a small spec file (``networks/<site>/reconstruction.toml``). Everything is labelled
a reconstruction. Output is deterministic (sequential ids, fixed number formats).

Used by ``tools/make_reconstruction_osm.py``; the build reads the committed ``.osm`` files.
Since a reconstruction's geometry comes from the lane polygons (pixels), it is tied to the
recording's pixel frame, not to the Earth: a build in another georeference (one fitted to a
recording's Lat/Lon) re-places it with :func:`replace_reconstruction`, so that its roads lie
where the polygons are in that frame. A real OSM extract is never moved.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from lxml import etree

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.fileio import atomic_write_text
from citysim_twin.geo import Georeference
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.network.lane_counts import (
    decide_lane_count,
    lanes_for_width,
    reference_lane_width,
)
from citysim_twin.network.refine import strip_directions
from citysim_twin.network.strips import (
    Carriageway,
    LaneStrip,
    group_carriageways,
    orient_right_hand,
    strips_from_pixels,
)
from citysim_twin.paths import networks_dir
from citysim_twin.scenario import load_scenario

RECONSTRUCTION_NOTE = (
    "RECONSTRUCTION, not OpenStreetMap data: drawn by citysim-twin from the CitySim lane polygons "
    "and an APPROXIMATE georeference; names, speed limits, turn arrows and everything outside the "
    "drone frame are assumptions"
)


def compass(bearing_deg: float) -> str:
    """Travel direction label of a compass bearing: NB, EB, SB or WB."""
    return ("NB", "EB", "SB", "WB")[int(((bearing_deg + 45.0) % 360.0) // 90.0)]


def bearing_of(direction: np.ndarray, georef: Georeference) -> float:
    """Compass bearing [deg] of a site-frame direction vector."""
    heading = math.atan2(float(direction[1]), float(direction[0]))
    return float(georef.site_heading_to_bearing(heading))


@dataclass
class OsmDocument:
    """Accumulates nodes and ways; ids are sequential so output is deterministic."""

    georef: Georeference
    nodes: list[tuple[int, float, float, dict]] = field(default_factory=list)
    ways: list[tuple[int, list[int], dict]] = field(default_factory=list)

    def node(self, xy_site: np.ndarray, tags: dict | None = None) -> int:
        lon, lat = self.georef.site_to_wgs84(float(xy_site[0]), float(xy_site[1]))
        nid = len(self.nodes) + 1
        self.nodes.append((nid, float(lat), float(lon), dict(tags or {})))
        return nid

    def way(self, node_ids: list[int], tags: dict) -> int:
        wid = len(self.ways) + 1
        self.ways.append((wid, list(node_ids), dict(tags)))
        return wid

    def to_xml(self, title: str) -> str:
        lats = [n[1] for n in self.nodes]
        lons = [n[2] for n in self.nodes]
        out = [
            "<?xml version='1.0' encoding='UTF-8'?>",
            '<osm version="0.6" generator="citysim-twin make_reconstruction_osm (RECONSTRUCTION)">',
            f"  <!-- {title}: {RECONSTRUCTION_NOTE}. -->",
            (f'  <bounds minlat="{min(lats):.8f}" minlon="{min(lons):.8f}" '
             f'maxlat="{max(lats):.8f}" maxlon="{max(lons):.8f}"/>'),
        ]
        for nid, lat, lon, tags in self.nodes:
            head = f'  <node id="{nid}" version="1" lat="{lat:.8f}" lon="{lon:.8f}"'
            if not tags:
                out.append(head + "/>")
                continue
            out.append(head + ">")
            out += [f"    <tag k={quoteattr(k)} v={quoteattr(str(v))}/>" for k, v in tags.items()]
            out.append("  </node>")
        for wid, refs, tags in self.ways:
            out.append(f'  <way id="{wid}" version="1">')
            out += [f'    <nd ref="{r}"/>' for r in refs]
            out += [f"    <tag k={quoteattr(k)} v={quoteattr(str(v))}/>"
                    for k, v in sorted(tags.items())]
            out.append("  </way>")
        out.append("</osm>")
        return "\n".join(out) + "\n"


REPLACED_DECIMALS = 10
"""Decimals of the lat/lon [deg] of re-placed nodes (1e-10 deg is about 0.01 mm)."""


def replace_reconstruction(path: Path, drawn: Georeference, target: Georeference,
                           frame_size_px: tuple[int, int]) -> dict:
    """Re-place the reconstruction ``path`` (plain OSM XML, rewritten in place) from the frame
    it was drawn in (``drawn``, the scenario's estimate) to ``target`` (a fitted georeference):
    every node goes where its pixel — the one ``drawn`` gives its lat/lon — is in ``target``, so
    the roads keep their place relative to the lane polygons (pixel-exact, as px → local is a
    similarity in both); ``<bounds>`` follows. Returns facts: nodes moved, their shift [m]
    (max, mean; in ``target``'s local frame) and the shift of the drone frame (``frame_size_px``)
    itself, corners and centre (max [m]): the far ends of the approaches move more."""
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                             huge_tree=False)
    try:
        tree = etree.parse(str(path), parser)
    except etree.XMLSyntaxError as exc:
        raise UserInputError(f"{display_path(path)}: not a readable OSM XML file ({exc})") from None
    nodes = tree.getroot().findall("node")
    if not nodes:
        raise UserInputError(f"{display_path(path)}: the reconstruction has no nodes")
    lon = np.array([float(n.get("lon")) for n in nodes])
    lat = np.array([float(n.get("lat")) for n in nodes])
    X, Y = drawn.site_to_px(*drawn.wgs84_to_site(lon, lat))
    new_lon, new_lat = target.site_to_wgs84(*target.px_to_site(X, Y))
    fmt = f"{{:.{REPLACED_DECIMALS}f}}"
    for n, a, b in zip(nodes, new_lat, new_lon, strict=True):
        n.set("lat", fmt.format(float(a)))
        n.set("lon", fmt.format(float(b)))
    bounds = tree.getroot().find("bounds")
    if bounds is not None:
        for key, value in (("minlat", new_lat.min()), ("minlon", new_lon.min()),
                           ("maxlat", new_lat.max()), ("maxlon", new_lon.max())):
            bounds.set(key, fmt.format(float(value)))
    tree.write(str(path), xml_declaration=True, encoding="UTF-8")
    e0, n0 = target.wgs84_to_local(lon, lat)
    e1, n1 = target.wgs84_to_local(new_lon, new_lat)
    shift = np.hypot(e1 - e0, n1 - n0)
    w, h = frame_size_px
    fx, fy = np.array([0.0, w, w, 0.0, w / 2]), np.array([0.0, 0.0, h, h, h / 2])
    fe0, fn0 = drawn.site_to_local(*drawn.px_to_site(fx, fy))
    fe1, fn1 = target.site_to_local(*target.px_to_site(fx, fy))
    return {"replaced": True, "nodes": len(nodes), "shift_max_m": round(float(shift.max()), 4),
            "shift_mean_m": round(float(shift.mean()), 4),
            "shift_in_frame_max_m": round(float(np.hypot(fe1 - fe0, fn1 - fn0).max()), 4)}


def _line_intersection(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Intersection of lines p + s·d and q + t·e."""
    m = np.array([[d[0], -e[0]], [d[1], -e[1]]])
    s, _ = np.linalg.solve(m, q - p)
    return p + s * d


def frame_exit_distance(point: np.ndarray, direction: np.ndarray, frame_m: tuple) -> float:
    """Distance from ``point`` along ``direction`` to the boundary of the site-frame image
    rectangle ``(xmin, xmax, ymin, ymax)`` [m] (0 when already outside)."""
    xmin, xmax, ymin, ymax = frame_m
    ts = []
    for lo, hi, p, d in ((xmin, xmax, point[0], direction[0]), (ymin, ymax, point[1], direction[1])):
        if abs(d) > 1e-12:
            ts.append(max((lo - p) / d, (hi - p) / d))
    return max(0.0, min(ts)) if ts else 0.0


def frame_rectangle_m(frame_size_px: tuple[int, int], georef: Georeference) -> tuple:
    """The drone frame as a site-frame rectangle (xmin, xmax, ymin, ymax) [m]."""
    w, h = frame_size_px
    x, y = georef.px_to_site(np.array([0.0, w]), np.array([0.0, h]))
    return float(min(x)), float(max(x)), float(min(y)), float(max(y))


@dataclass
class Leg:
    """One junction leg: its approach and departure carriageways and compass labels."""

    approach: Carriageway
    departure: Carriageway
    approach_dir: str  # travel direction of the approach, e.g. "NB" for the south leg


def intersection_legs(strips: list[LaneStrip], centre: np.ndarray, georef: Georeference,
                      gap_m: float = 1.5) -> list[Leg]:
    """Four legs of a four-way junction from its approach-lane strips (right-hand traffic)."""
    groups = group_carriageways(strips, gap_m=gap_m)
    if len(groups) != 8:
        raise UserInputError(
            f"expected 8 carriageways (4 legs x 2 directions) in the approach lanes, found "
            f"{len(groups)}: " + "; ".join(str([s.index for s in g]) for g in groups)
        )

    def leg_angle(g):
        mid = np.mean([s.midpoint for s in g], axis=0) - centre
        return math.atan2(mid[1], mid[0])

    ordered = sorted(groups, key=leg_angle)
    # neighbours in angle form the legs; rotate until pairs share an axis
    for shift in (0, 1):
        pairs = [(ordered[(2 * k + shift) % 8], ordered[(2 * k + 1 + shift) % 8]) for k in range(4)]
        if all(abs(float(np.dot(a[0].axis, b[0].axis))) > 0.95 for a, b in pairs):
            break
    else:
        raise UserInputError("could not pair carriageways into four legs")
    legs = []
    for a, b in pairs:
        axis = a[0].axis
        normal = np.array([-axis[1], axis[0]])
        la = [float(np.dot(s.midpoint, normal)) for s in a]
        lb = [float(np.dot(s.midpoint, normal)) for s in b]
        if np.mean(la) > np.mean(lb):
            inner_a = min(la) - a[int(np.argmin(la))].width / 2
            inner_b = max(lb) + b[int(np.argmax(lb))].width / 2
        else:
            inner_a = max(la) + a[int(np.argmax(la))].width / 2
            inner_b = min(lb) - b[int(np.argmin(lb))].width / 2
        mid_all = np.mean([s.midpoint for s in a + b], axis=0)
        road_centre = mid_all + (0.5 * (inner_a + inner_b) - float(np.dot(mid_all, normal))) * normal
        cw = [orient_right_hand(g, road_centre) for g in (a, b)]
        towards = [float(np.dot(c.direction, centre - c.origin)) for c in cw]
        approach, departure = (cw[0], cw[1]) if towards[0] > 0 else (cw[1], cw[0])
        legs.append(Leg(approach, departure, compass(bearing_of(approach.direction, georef))))
    return legs


def _turn_lane_count(turn_lanes: str) -> int:
    return len(turn_lanes.split("|"))


def intersection_osm(polygons_px, georef: Georeference, frame_size_px, spec: dict,
                     approach_indices: list[int]) -> str:
    """OSM XML of a reconstructed four-way signalised junction of dual carriageways.

    ``spec`` keys: ``title``; ``extend_beyond_frame_m``; ``pocket_length_m`` (from the stop line);
    ``roads`` {"NS"/"EW": {name, ref?, highway, maxspeed, far_lanes}}; ``turn_lanes``
    {"NB": "left|left|through|...", ...} left-to-right as in OSM.
    """
    strips = strips_from_pixels(polygons_px, georef, approach_indices)
    centre = np.array(georef.px_to_site(*spec["centre_px"]), float) if "centre_px" in spec else \
        np.mean([s.midpoint for s in strips], axis=0)
    legs = {leg.approach_dir: leg for leg in intersection_legs(
        strips, centre, georef, float(spec.get("carriageway_gap_m", 1.5)))}
    if sorted(legs) != ["EB", "NB", "SB", "WB"]:
        raise UserInputError(f"approach directions found: {sorted(legs)}; expected NB, EB, SB, WB")
    frame = frame_rectangle_m(frame_size_px, georef)
    extend = float(spec.get("extend_beyond_frame_m", 350.0))
    pocket = float(spec.get("pocket_length_m", 120.0))
    opposite = {"NB": "SB", "SB": "NB", "EB": "WB", "WB": "EB"}

    # each travel direction crosses the junction on one line: approach stop point -> departure start
    routes = {}
    for d, leg in legs.items():
        app = leg.approach
        dep = legs[opposite[d]].departure  # departure of the opposite leg has the same direction
        stop = app.centre_point + app.end_station(app.direction) * app.direction
        exit_ = dep.centre_point + dep.start_station() * dep.direction
        routes[d] = (app, dep, stop, exit_)

    doc = OsmDocument(georef)
    crossing_ids: dict[frozenset, int] = {}
    for d1 in ("NB", "SB"):
        for d2 in ("EB", "WB"):
            s1, e1 = routes[d1][2], routes[d1][3]
            s2, e2 = routes[d2][2], routes[d2][3]
            x = _line_intersection(s1, e1 - s1, s2, e2 - s2)
            crossing_ids[frozenset((d1, d2))] = doc.node(x, {"highway": "traffic_signals"})

    for d in ("NB", "EB", "SB", "WB"):
        app, dep, stop, exit_ = routes[d]
        road = spec["roads"]["NS" if d in ("NB", "SB") else "EW"]
        tags = {"highway": road.get("highway", "primary"), "oneway": "yes",
                "name": road["name"], "maxspeed": road["maxspeed"],
                "note": "RECONSTRUCTION (citysim-twin), not surveyed"}
        if road.get("ref"):
            tags["ref"] = road["ref"]
        turn = spec["turn_lanes"][d]
        n_app = len(app.strips)
        if _turn_lane_count(turn) != n_app:
            raise UserInputError(f"turn_lanes for {d} has {_turn_lane_count(turn)} entries but the "
                                 f"polygons show {n_app} approach lanes ({app.indices})")
        u = app.direction
        in_frame = -app.start_station() + app.end_station(u)  # length of the lanes in the frame
        pocket_len = max(pocket, in_frame + 20.0)
        to_edge = frame_exit_distance(stop, -u, frame)
        far = stop - (to_edge + extend) * u
        pocket_start = stop - pocket_len * u
        far_id = doc.node(far)
        pocket_id = doc.node(pocket_start)
        stop_id = doc.node(stop)
        cross = sorted(
            ((float(np.dot(doc_xy - stop, u)), crossing_ids[frozenset((d, o))])
             for o in (("EB", "WB") if d in ("NB", "SB") else ("NB", "SB"))
             for doc_xy in [_node_xy(doc, crossing_ids[frozenset((d, o))])]),
        )
        far_lanes = int(road.get("far_lanes", 3))
        doc.way([far_id, pocket_id], tags | {"lanes": str(far_lanes)})
        doc.way([pocket_id, stop_id, cross[0][1]],
                tags | {"lanes": str(n_app), "turn:lanes": turn})
        n_dep = len(dep.strips)
        doc.way([cross[0][1], cross[1][1]], tags | {"lanes": str(n_dep)})
        v = dep.direction
        to_edge = frame_exit_distance(exit_, v, frame)
        exit_id = doc.node(exit_)
        far_dep = doc.node(exit_ + (to_edge + extend) * v)
        doc.way([cross[1][1], exit_id, far_dep], tags | {"lanes": str(n_dep)})
    return doc.to_xml(spec.get("title", "reconstruction"))


def _node_xy(doc: OsmDocument, nid: int) -> np.ndarray:
    _, lat, lon, _ = doc.nodes[nid - 1]
    x, y = doc.georef.wgs84_to_site(lon, lat)
    return np.array([float(x), float(y)])


def load_spec(site: str) -> tuple[dict, Path]:
    """The reconstruction spec of a bundled site and its folder."""
    folder = networks_dir() / site
    path = folder / "reconstruction.toml"
    if not path.is_file():
        raise UserInputError(f"{path}: no reconstruction spec for site '{site}'")
    return tomllib.loads(path.read_text(encoding="utf-8")), folder


def reconstruction_xml(site: str) -> tuple[str, Path]:
    """(OSM XML text, output path) of a site's reconstruction."""
    scenario = load_scenario(site)
    spec, folder = load_spec(site)
    if scenario.lanes_path is None:
        raise UserInputError(f"{scenario.path}: site {site} has no lanes file; a reconstruction is "
                             "drawn from its lane polygons")
    polygons = site_lane_polygons(scenario)
    if spec["kind"] == "intersection":
        lo, hi = spec["approach_lanes"]
        spec = dict(spec)
        spec.setdefault("centre_px", list(scenario.section("georeference")["anchor_px"]))
        text = intersection_osm(polygons, scenario.georef, scenario.frame_size_px, spec,
                                list(range(lo, hi + 1)))
    elif spec["kind"] == "weaving":
        text = weaving_osm(polygons, scenario.georef, scenario.frame_size_px, spec)
    else:
        raise UserInputError(f"{folder / 'reconstruction.toml'}: unknown kind {spec['kind']!r}")
    return text, folder / spec["output"]


def write_reconstruction(site: str) -> Path:
    """Write a site's reconstruction .osm (atomically) and return its path."""
    text, path = reconstruction_xml(site)
    return atomic_write_text(path, text)


def weaving_osm(polygons_px, georef: Georeference, frame_size_px, spec: dict) -> str:
    """OSM XML of a reconstructed freeway weaving section (two directions, each with an
    on-ramp feeding an auxiliary lane that ends in an off-ramp).

    ``spec`` keys: ``title``, ``extend_beyond_frame_m``, ``ramp_extend_m``, ``mainline`` and
    ``ramp`` tag tables (name, highway, maxspeed), ``mainline_lanes`` [ids], ``auxiliary`` [ids],
    ``ramps`` [ids].
    """
    main_ids = [int(i) for i in spec["mainline_lanes"]]
    aux_ids = [int(i) for i in spec["auxiliary"]]
    ramp_ids = [int(i) for i in spec["ramps"]]
    strips = {s.index: s for s in strips_from_pixels(polygons_px, georef,
                                                       main_ids + aux_ids + ramp_ids)}
    lane_w = reference_lane_width(list(strips.values()))
    directions = strip_directions([strips[i] for i in main_ids + aux_ids])
    frame = frame_rectangle_m(frame_size_px, georef)
    extend = float(spec.get("extend_beyond_frame_m", 350.0))
    ramp_extend = float(spec.get("ramp_extend_m", 300.0))
    doc = OsmDocument(georef)
    main_tags = {"oneway": "yes", "note": "RECONSTRUCTION (citysim-twin), not surveyed"} | {
        k: str(v) for k, v in spec["mainline"].items()}
    ramp_tags = {"oneway": "yes",
                 "note": "RECONSTRUCTION (citysim-twin), not surveyed"} | {
        k: str(v) for k, v in spec["ramp"].items()}

    # carriageways: main lanes grouped by direction; the auxiliary lane joins its neighbours
    by_dir: dict[str, list[LaneStrip]] = {}
    for i in main_ids + aux_ids:
        if i not in directions:
            raise UserInputError(f"lane {i}: no opposite carriageway to infer its direction")
        by_dir.setdefault(compass(bearing_of(directions[i], georef)), []).append(
            strips[i].oriented(directions[i]))
    for _label, lanes in sorted(by_dir.items()):
        u = directions[lanes[0].index]
        through = [s for s in lanes if s.index in main_ids]
        aux = [s for s in lanes if s.index in aux_ids]
        centre = np.mean([s.midpoint for s in through], axis=0)
        left = np.array([-u[1], u[0]])
        # mainline way along the centre of the through lanes
        stations = np.concatenate([(s.outline - centre) @ u for s in through])
        start, end = centre + stations.min() * u, centre + stations.max() * u
        far_start = start - (frame_exit_distance(start, -u, frame) + extend) * u
        far_end = end + (frame_exit_distance(end, u, frame) + extend) * u
        ramps = _ramps_of(aux, [strips[i] for i in ramp_ids], centre, u, left)
        cut = []  # (station along the mainline, kind, ramp strip)
        for a in aux:
            st = (a.outline - centre) @ u
            cut += [(float(st.min()), "merge"), (float(st.max()), "diverge")]
        cut.sort()
        node_ids = [doc.node(far_start)] + [doc.node(centre + s * u) for s, _ in cut] + \
            [doc.node(far_end)]
        n_main = len(through)
        for k in range(len(node_ids) - 1):
            inside_aux = k % 2 == 1  # between a merge and the following diverge
            tags = main_tags | {"lanes": str(n_main + (1 if inside_aux else 0))}
            doc.way([node_ids[k], node_ids[k + 1]], tags)
        for (station, kind), nid in zip(cut, node_ids[1:-1], strict=True):
            ramp = ramps.get(kind)
            if ramp is None:
                continue
            pts = ramp.patch_centre()[::2]
            # order the ramp's points from the mainline outwards
            if np.linalg.norm(pts[0] - (centre + station * u)) > \
                    np.linalg.norm(pts[-1] - (centre + station * u)):
                pts = pts[::-1]
            tangent = pts[-1] - pts[-2]
            tangent /= np.linalg.norm(tangent)
            far = pts[-1] + ramp_extend * tangent
            n_lanes, k_split = _ramp_lanes(ramp, pts, lane_w)
            inner = [doc.node(p) for p in pts[1:]]
            ids = [nid] + inner + [doc.node(far)]
            # the ramp is as many lanes as its polygon is wide (lanes_as_drawn), from where it
            # is that wide outwards; near the gore, where it is narrower, one lane
            parts = [(ids, 1)] if n_lanes == 1 else [(ids[:k_split + 1], 1), (ids[k_split:], n_lanes)]
            for part, n in parts:
                if kind == "merge":  # on-ramp: travels towards the mainline
                    part = part[::-1]
                doc.way(part, ramp_tags | {"lanes": str(n)})
    return doc.to_xml(spec.get("title", "reconstruction"))


def _ramp_lanes(ramp: LaneStrip, pts: np.ndarray, lane_width_m: float) -> tuple[int, int]:
    """(lanes of the ramp by :func:`decide_lane_count` on its width, index into ``pts`` — the
    way's points from the gore outwards, ``pts[0]`` on the mainline — of the point from which the
    polygon is that many lanes wide); (1, 0) for a one-lane ramp."""
    lanes = decide_lane_count(ramp, lane_width_m).lanes
    if lanes == 1:
        return 1, 0
    wide = lanes_for_width(ramp.widths, lane_width_m) >= lanes
    first, last = np.flatnonzero(wide)[[0, -1]]
    gore = ramp.centre[0] if np.linalg.norm(ramp.centre[0] - pts[0]) < \
        np.linalg.norm(ramp.centre[-1] - pts[0]) else ramp.centre[-1]
    start = ramp.centre[first] if np.linalg.norm(ramp.centre[first] - gore) < \
        np.linalg.norm(ramp.centre[last] - gore) else ramp.centre[last]
    k = int(np.argmin(np.linalg.norm(pts - start, axis=1)))
    return lanes, min(max(k, 1), len(pts) - 1)


def _ramps_of(aux: list[LaneStrip], ramps: list[LaneStrip], centre, u, left) -> dict:
    """The on-ramp ("merge") and off-ramp ("diverge") of a carriageway: ramps on its right side
    (right-hand traffic) whose mainline end is nearest the upstream / downstream end of the
    auxiliary lane."""
    out = {}
    for a in aux:
        st = (a.outline - centre) @ u
        ends = {"merge": centre + st.min() * u, "diverge": centre + st.max() * u}
        lat_aux = float((a.midpoint - centre) @ left)
        for kind, point in ends.items():
            best, best_d = None, math.inf
            for r in ramps:
                if float((r.midpoint - centre) @ left) > lat_aux:  # left of the aux lane
                    continue
                d = float(min(np.linalg.norm(r.centre[0] - point), np.linalg.norm(r.centre[-1] - point)))
                if d < best_d:
                    best, best_d = r, d
            if best is not None and best_d < 40.0:
                out[kind] = best
    return out
