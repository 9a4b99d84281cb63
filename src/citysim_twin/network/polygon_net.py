"""Freeway networks from lane polygons alone (no OSM): plain ``.nod.xml``/``.edg.xml`` → netconvert.

For sites without any map (Freeway B, Freeway C) the lane polygons are the only geometry. Each
carriageway (parallel adjacent polygons; travel direction from right-hand traffic) becomes a chain
of edges along its inner (left) border with ``spreadType="right"``, so lanes added or dropped on the
outside keep the chain continuous. Polygons shorter than the carriageway are auxiliary lanes:
where one starts or ends inside the frame the lane count changes there; where one reaches the
frame edge it is continued outside by a one-lane ramp (an on-ramp upstream, an off-ramp
downstream) that meets the main line :data:`RAMP_JOIN_M` beyond the frame. Everything beyond the
frame is an assumption; main lines continue :data:`EXTEND_M` beyond it. Coordinates are written
as lon/lat and projected by netconvert with the site's local transverse Mercator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from citysim_twin.errors import UserInputError
from citysim_twin.network import netconvert as nc
from citysim_twin.network.reconstruction import (
    bearing_of,
    compass,
    frame_exit_distance,
    frame_rectangle_m,
)
from citysim_twin.network.refine import refine_strips, strip_directions
from citysim_twin.network.strips import LaneStrip
from citysim_twin.scenario import Scenario

EXTEND_M = 300.0
RAMP_JOIN_M = 60.0
RAMP_LENGTH_M = 250.0
RAMP_OFFSET_M = 25.0
EDGE_AT_FRAME_M = 5.0
"""A polygon end closer than this to the frame boundary counts as reaching it [m]."""

PLAIN_OPTIONS: tuple[str, ...] = (
    "--proj.plain-geo", "true",
    "--ramps.guess", "false",
    "--junctions.corner-detail", "5",
    "--output.street-names", "true",
)


def _carriageways(scenario: Scenario, settings: dict) -> dict[str, tuple[list[LaneStrip], np.ndarray]]:
    """Lane strips per carriageway (compass label), oriented along its travel direction."""
    strips = refine_strips(scenario, settings)
    directions = strip_directions(strips, gap_m=float(settings.get("carriageway_gap_m", 1.5)))
    missing = [s.index for s in strips if s.index not in directions]
    if missing:
        raise UserInputError(f"{scenario.lanes_path}: lanes {missing} have no opposite "
                             "carriageway, so their travel direction is unknown")
    groups: dict[str, list[LaneStrip]] = {}
    for s in strips:
        label = compass(bearing_of(directions[s.index], scenario.georef))
        groups.setdefault(label, []).append(s.oriented(directions[s.index]))
    return {k: (v, directions[v[0].index]) for k, v in sorted(groups.items())}


def plain_xml(scenario, settings) -> tuple[str, str]:
    """(nodes XML, edges XML) of the site's freeway from its polygons."""
    georef = scenario.georef
    frame = frame_rectangle_m(scenario.frame_size_px, georef)
    nodes: list[tuple[str, np.ndarray]] = []
    edges: list[str] = []

    def node(xy) -> str:
        nid = f"n{len(nodes)}"
        nodes.append((nid, np.asarray(xy, float)))
        return nid

    def shape_attr(*points) -> str:
        lon, lat = georef.site_to_wgs84(np.array([p[0] for p in points]),
                                        np.array([p[1] for p in points]))
        return " ".join(f"{a:.9f},{b:.9f}" for a, b in zip(lon, lat, strict=True))

    for label, (strips, u) in _carriageways(scenario, settings).items():
        left = np.array([-u[1], u[0]])
        longest = max(s.length for s in strips)
        through = [s for s in strips if s.length > 0.8 * longest]
        partial = [s for s in strips if s.length <= 0.8 * longest]
        origin = np.mean([s.midpoint for s in through], axis=0)
        # inner border (left of the leftmost through lane) as the reference line
        inner = max(float((s.midpoint - origin) @ left) + s.width / 2 for s in through)
        ref = origin + inner * left
        s0 = min(float(((s.outline - ref) @ u).min()) for s in through)
        s1 = max(float(((s.outline - ref) @ u).max()) for s in through)
        width = float(np.median([s.width for s in through]))
        events: list[tuple[float, int, str | None]] = []  # (station, +1/-1 lanes, ramp kind or None)
        for p in partial:
            st = (p.outline - ref) @ u
            a, b = float(st.min()), float(st.max())
            if a - s0 <= EDGE_AT_FRAME_M:  # comes from upstream of the frame: on-ramp
                events.append((s0 - RAMP_JOIN_M, +1, "on"))
            else:
                events.append((a, +1, None))
            if s1 - b <= EDGE_AT_FRAME_M:  # leaves downstream of the frame: off-ramp
                events.append((s1 + RAMP_JOIN_M, -1, "off"))
            else:
                events.append((b, -1, None))
        events.sort()
        far0 = s0 - frame_exit_distance(ref + s0 * u, -u, frame) - EXTEND_M
        far1 = s1 + frame_exit_distance(ref + s1 * u, u, frame) + EXTEND_M
        stations = [far0] + [e[0] for e in events] + [far1]
        ids = [node(ref + s * u) for s in stations]
        lanes = len(through)
        for k in range(len(stations) - 1):
            if k > 0:
                lanes += events[k - 1][1] if events[k - 1][2] is None else 0
                if events[k - 1][2] == "on":
                    lanes += 1
                elif events[k - 1][2] == "off":
                    lanes -= 1
            edges.append(
                f'    <edge id="{label}_{k}" from="{ids[k]}" to="{ids[k + 1]}" priority="10" '
                f'numLanes="{lanes}" speed="27.78" width="{width:.2f}" spreadType="right" '
                f'shape="{shape_attr(ref + stations[k] * u, ref + stations[k + 1] * u)}"/>')
        for (station, _, kind), nid in zip(events, ids[1:-1], strict=True):
            if kind is None:
                continue
            away = -1.0 if kind == "on" else 1.0
            far = ref + (station + away * RAMP_LENGTH_M) * u - (RAMP_OFFSET_M + inner) * left
            fid = node(far)
            from_id, to_id = (fid, nid) if kind == "on" else (nid, fid)
            pa, pb = (far, ref + station * u) if kind == "on" else (ref + station * u, far)
            edges.append(
                f'    <edge id="{label}_{kind}ramp_{nid}" from="{from_id}" to="{to_id}" priority="5" '
                f'numLanes="1" speed="16.67" width="{width:.2f}" shape="{shape_attr(pa, pb)}"/>')
    node_lines = ["<nodes>"]
    for nid, xy in nodes:
        lon, lat = georef.site_to_wgs84(xy[0], xy[1])
        node_lines.append(f'    <node id="{nid}" x="{float(lon):.9f}" y="{float(lat):.9f}" '
                          'type="priority"/>')
    node_lines.append("</nodes>")
    return "\n".join(node_lines) + "\n", "<edges>\n" + "\n".join(edges) + "\n</edges>\n"


def plain_from_polygons(scenario, stage: Path, extra: list[str]) -> tuple[Path, list[str]]:
    """Write the plain files into ``stage`` and build ``<site>.imported.net.xml`` from them."""
    nod, edg = plain_xml(scenario, scenario.section("build"))
    (stage / f"{scenario.name}.nod.xml").write_text(nod, encoding="utf-8")
    (stage / f"{scenario.name}.edg.xml").write_text(edg, encoding="utf-8")
    out = stage / f"{scenario.name}.imported.net.xml"
    options = ["--node-files", f"{scenario.name}.nod.xml", "--edge-files",
               f"{scenario.name}.edg.xml", "--proj", scenario.georef.proj4, *PLAIN_OPTIONS,
               *extra, "--output-file", out.name]
    nc.run_netconvert(options, cwd=stage, what=f"{scenario.name} plain network from polygons")
    nc.make_deterministic(out)
    return out, options
